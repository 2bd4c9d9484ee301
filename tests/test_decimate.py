"""sdfc mesh --decimate E: closed, oriented, manifold, far smaller, and within E of the surface.

Truth is computed independently of the decimator: distances from the formulas of a sphere and a
box, distances from points to the output mesh by a brute-force point-to-triangle distance written
here (the plane and the three edges), topology by trimesh's checks and V - E + F."""

from __future__ import annotations

import contextlib
import json
import math

import numpy as np
import pytest
import trimesh

import sdflang
from sdflang.cli import main
from sdflang.geometry import mesh_bytes, mesh_program

SHAPES = sdflang.loads(
    "sdf ball(p) = length(p) - 0.7;\n"
    "sdf brick(p) { let q = abs(p) - vec3(0.5, 0.4, 0.3); length(max(q, vec3(0.0))) + min(max(q.x, max(q.y, q.z)), 0.0) }\n"
    "sdf slab(p) = -1.0;\n"
    "fn gy(p: vec3) -> float { sin(p.x) * cos(p.y) + sin(p.y) * cos(p.z) + sin(p.z) * cos(p.x) }\n"
    "sdf sheet(p) = abs(gy(p * 6.2831853)) - 0.4;\n"
    "sdf gyroid(p) = gy(p * 6.0);\n", path="<shapes>")
HALF = np.array([0.5, 0.4, 0.3])


def _brick(p):
    q = np.abs(p) - HALF
    return np.linalg.norm(np.maximum(q, 0), axis=1) + np.minimum(q.max(axis=1), 0)


def _closed(v, f):
    m = trimesh.Trimesh(v, f, process=False)
    assert m.is_watertight and m.is_winding_consistent and m.is_volume
    _, counts = np.unique(np.sort(m.edges, axis=1), axis=0, return_counts=True)
    assert counts.min() == counts.max() == 2  # manifold: every edge in exactly two triangles
    assert m.volume > 0  # normals point out
    areas = np.linalg.norm(np.cross(v[f[:, 1]] - v[f[:, 0]], v[f[:, 2]] - v[f[:, 0]]), axis=1)
    assert areas.min() > 0  # no degenerate triangle
    return m


def _samples(v, f, k):
    """Every triangle's barycentric grid of step 1 / k (corners included), as (m * s, 3)."""
    w = np.array([(i, j, k - i - j) for i in range(k + 1) for j in range(k + 1 - i)], float) / k
    return np.einsum("sk,mkd->msd", w, v[f]).reshape(-1, 3)


def _segment_dist(p, a, b):
    ab = b - a
    t = np.clip(((p - a) @ ab) / (ab @ ab), 0.0, 1.0)
    return np.linalg.norm(p - (a + t[:, None] * ab), axis=1)


def _mesh_dist(points, v, f):
    """The distance from each point to the mesh (v, f): for each triangle, the distance to its plane
    where the point projects inside it, else to the nearest of its edges."""
    best = np.full(len(points), np.inf)
    for a, b, c in v[f]:
        n = np.cross(b - a, c - a)
        n = n / np.linalg.norm(n)
        h = (points - a) @ n
        q = points - h[:, None] * n
        inside = np.ones(len(points), bool)
        for x, y in ((a, b), (b, c), (c, a)):
            inside &= np.cross(y - x, q - x) @ n >= 0
        d = np.where(inside, np.abs(h), np.minimum(np.minimum(_segment_dist(points, a, b), _segment_dist(points, b, c)),
                                                   _segment_dist(points, c, a)))
        best = np.minimum(best, d)
    return best


def test_sphere_is_far_smaller_and_within_the_bound():
    lat, v0, f0 = mesh_program(SHAPES, "ball", resolution=48)
    e = 0.5 * lat.h
    _, v, f, report = mesh_program(SHAPES, "ball", resolution=48, decimate=e)
    m = _closed(v, f)
    assert len(f) < 0.3 * len(f0) and report["triangles_before"] == len(f0) and report["triangles"] == len(f)
    assert len(f) < 0.05 * len(f0)  # a smooth sphere: a few hundred of 10k
    assert np.abs(np.linalg.norm(v, axis=1) - 0.7).max() <= 1e-4 * lat.h  # vertices on the surface
    # the samples the collapses are checked at (step 1/3), and a finer grid between them
    for k in (3, 16):
        assert np.abs(np.linalg.norm(_samples(v, f, k), axis=1) - 0.7).max() <= e
    centroid = v[f].mean(axis=1)
    assert np.all(np.einsum("ij,ij->i", m.face_normals, centroid) > 0)  # outward
    assert _mesh_dist(v0, v, f).max() <= e * (1 + 1e-9)  # every input vertex within E of the output
    truth = 4 / 3 * math.pi * 0.7 ** 3
    assert abs(m.volume - truth) <= m.area * e + 0.005 * truth
    assert 0 < report["error"] <= e and report["vertex_error"] <= e


def test_a_box_keeps_its_corners_and_edges():
    """Sharp edges: the kink of the distance across an edge is checked where the tangents cross.
    Marching cubes cuts a box's corners by about 0.4 h; at E = h the decimated box is 12 triangles
    or close to it, every sample within E, the true corners and edges within E of the mesh."""
    lat, v0, f0 = mesh_program(SHAPES, "brick", resolution=40)
    e = lat.h
    _, v, f, report = mesh_program(SHAPES, "brick", resolution=40, decimate=e)
    m = _closed(v, f)
    assert len(f) <= 0.05 * len(f0)
    assert np.abs(_brick(v)).max() <= 1e-4 * lat.h
    assert np.abs(_brick(_samples(v, f, 24))).max() <= e
    signs = np.array([(x, y, z) for x in (-1, 1) for y in (-1, 1) for z in (-1, 1)], float)
    corners = signs * HALF
    t = np.linspace(0, 1, 9)[:, None]
    edges = np.concatenate([a + t * (b - a) for a in corners for b in corners if np.sum(a != b) == 1])
    assert _mesh_dist(np.concatenate([corners, edges]), v, f).max() <= e
    assert _mesh_dist(v0, v, f).max() <= e * (1 + 1e-9)
    assert abs(m.volume - 0.48) <= m.area * e
    assert report["error"] <= e


def _euler(v, f):
    edges = np.unique(np.sort(np.concatenate([f[:, [0, 1]], f[:, [1, 2]], f[:, [2, 0]]]), axis=1), axis=0)
    return len(np.unique(f)) - len(edges) + len(f)


def test_a_gyroid_sheet_keeps_its_topology():
    """Collapses under the link condition keep every component's genus: V - E + F and the number
    of components are the input's (a gyroid sheet over one period, cut by the box)."""
    box = (0.0, 0.0, 0.0, 1.0, 1.0, 1.0)
    lat, v0, f0 = mesh_program(SHAPES, "sheet", box=box, resolution=28)
    _, v, f, report = mesh_program(SHAPES, "sheet", box=box, resolution=28, decimate=0.5 * lat.h)
    m = _closed(v, f)
    m0 = trimesh.Trimesh(v0, f0, process=False)
    assert _euler(v, f) == _euler(v0, f0) < 0
    assert len(m.split(only_watertight=False)) == len(m0.split(only_watertight=False))
    assert len(f) < 0.5 * len(f0)
    assert report["error"] <= 0.5 * lat.h * 1.05  # between the samples (spec/geometry.md: measured)


def test_the_box_cut_stays_in_the_box_planes():
    """Vertices on the box's planes stay on them: a filled box decimates to its 12 triangles with
    the exact volume, and a gyroid cut by a box keeps its cut faces in the planes."""
    box = (-0.3, -0.2, 0.0, 0.5, 0.4, 0.25)
    lat, v, f, report = mesh_program(SHAPES, "slab", box=box, voxel=0.05, decimate=0.025)
    _closed(v, f)
    assert len(f) == 12 and len(v) == 8
    assert abs(trimesh.Trimesh(v, f, process=False).volume - 0.8 * 0.6 * 0.25) <= 1e-12
    box = (-0.5, -0.4, -0.45, 0.55, 0.5, 0.6)
    lo, hi = np.array(box[:3]), np.array(box[3:])
    lat, v0, f0 = mesh_program(SHAPES, "gyroid", box=box, resolution=32)
    e = lat.h  # above marching cubes' own error where the cut meets the structure (0.58 h here)
    _, v, f, report = mesh_program(SHAPES, "gyroid", box=box, resolution=32, decimate=e)
    _closed(v, f)
    assert np.all(v >= lo - 1e-5 * lat.h) and np.all(v <= hi + 1e-5 * lat.h)
    to_plane = np.minimum(np.abs(v - lo), np.abs(v - hi))  # (n, 3): the distance to each axis's nearer plane
    near = to_plane <= 1e-4 * lat.h
    assert to_plane[near].max() <= 1e-5 * lat.h  # on a plane means on it

    def cut(v, f):
        """The area of the triangles in the box's planes, and the length of their outline."""
        tri = v[f]
        area = 0.5 * np.linalg.norm(np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0]), axis=1)
        flat = np.zeros(len(f), bool)
        for a in range(3):
            for x in (lo[a], hi[a]):
                flat |= np.all(np.abs(tri[:, :, a] - x) <= 1e-5 * lat.h, axis=1)
        edges, count = np.unique(np.sort(np.concatenate([f[flat][:, [0, 1]], f[flat][:, [1, 2]], f[flat][:, [2, 0]]]),
                                         axis=1), axis=0, return_counts=True)
        rim = edges[count == 1]
        return area[flat].sum(), np.linalg.norm(v[rim[:, 0]] - v[rim[:, 1]], axis=1).sum()

    (before, rim), (after, _) = cut(v0, f0), cut(v, f)
    # the cut faces' outline (where they meet the structure) moves by a fraction of E (0.22 E here)
    assert before > 1.0 and abs(after - before) <= rim * e
    assert len(f) < 0.3 * len(f0)
    assert _mesh_dist(v0[::7], v, f).max() <= e * (1 + 1e-9)
    assert report["error"] <= e * 1.05


def test_the_output_is_deterministic_and_the_api_is_the_command(tmp_path, capsys):
    src = tmp_path / "g.sdf"
    src.write_text("sdf g(p) = sin(p.x * 9.0) * cos(p.y * 9.0) + sin(p.y * 9.0) * cos(p.z * 9.0) + "
                   "sin(p.z * 9.0) * cos(p.x * 9.0) + 0.3;\n")
    out = tmp_path / "g.ply"
    argv = ["mesh", str(src), "-o", str(out), "--resolution", "24", "--block", "16", "--decimate", "0.04", "--json"]
    assert main(argv) == 0
    first = out.read_bytes()
    summary = json.loads(capsys.readouterr().out)
    assert main(argv) == 0
    assert out.read_bytes() == first  # byte for byte
    capsys.readouterr()
    rep = summary["decimate"]
    assert rep["triangles"] == summary["triangles"] < rep["triangles_before"]
    assert rep["error_bound"] == 0.04 and 0 < rep["error"] <= 0.04 * 1.05
    assert 0 <= rep["kept_triangles"] < rep["triangles"] and rep["kept_error"] >= 0
    v, f, report = sdflang.load(src).mesh(tmp_path / "g.stl", resolution=24, decimate=0.04)
    assert mesh_bytes(v, f, "ply") == first and (tmp_path / "g.stl").read_bytes() == mesh_bytes(v, f, "stl")
    assert report == rep
    assert main(["mesh", str(src), "-o", str(tmp_path / "g.obj"), "--resolution", "24", "--decimate", "0.04"]) == 0
    assert "decimated from" in capsys.readouterr().err
    assert len(sdflang.load(src).mesh(resolution=16)) == 2  # without decimate: (vertices, faces)


@pytest.mark.parametrize("value, code, message", [
    ("0", 1, "--decimate 0: the error bound must be a positive length"),
    ("-0.1", 1, "--decimate -0.1: the error bound must be a positive length"),
    ("nan", 1, "must be a positive length"),
    ("inf", 1, "must be a positive length"),
    ("abc", 2, "argument --decimate: invalid float value: 'abc'"),
])
def test_a_bad_bound_is_a_diagnostic_and_nothing_is_written(tmp_path, capsys, value, code, message):
    src = tmp_path / "b.sdf"
    src.write_text("sdf ball(p) = length(p) - 0.5;\n")
    with pytest.raises(SystemExit, match="2") if code == 2 else contextlib.nullcontext():  # 2: a usage error
        assert main(["mesh", str(src), "-o", str(tmp_path / "m.stl"), "--resolution", "8",
                     "--decimate=" + value]) == code
    err = capsys.readouterr().err
    assert "error:" in err and message in err and "Traceback" not in err
    assert sorted(p.name for p in tmp_path.iterdir()) == ["b.sdf"]
    with pytest.raises(sdflang.SdfError, match="positive length|must be a number"):
        sdflang.load(src).mesh(resolution=8, decimate=value)

