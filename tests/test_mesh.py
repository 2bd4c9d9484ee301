"""sdfc mesh: closed, oriented, manifold meshes that match the formulas, stitched across blocks.

Truth is computed independently: volumes and areas from the formulas of a sphere and a box, the
genus of triply periodic surfaces from their known topology, distances to the surface from the
numpy reference in float64; watertightness and winding by trimesh's own checks."""

from __future__ import annotations

import io
import json
import math
from pathlib import Path

import numpy as np
import pytest
import trimesh
from sizes import size

import sdflang
from sdflang.cli import main
from sdflang.geometry import mesh_bytes, mesh_program
from sdflang.geometry.mesh import crossings
from sdflang.geometry.sampler import Sampler

ROOT = Path(__file__).resolve().parent.parent
SHAPES = sdflang.loads(
    "sdf ball(p) = length(p) - 0.7;\n"
    "sdf brick(p) { let q = abs(p) - vec3(0.5, 0.4, 0.3); length(max(q, vec3(0.0))) + min(max(q.x, max(q.y, q.z)), 0.0) }\n"
    "sdf slab(p) = -1.0;\n", path="<shapes>")


def _mesh(entry, resolution, **kw):
    lat, v, f = mesh_program(SHAPES, entry, resolution=resolution, **kw)
    return lat, v, f, trimesh.Trimesh(v, f, process=False)


def _closed(m):
    assert m.is_watertight and m.is_winding_consistent
    edges = np.sort(m.edges, axis=1)
    _, counts = np.unique(edges, axis=0, return_counts=True)
    assert counts.max() == 2  # manifold: every edge in exactly two triangles
    assert m.volume > 0  # normals point out


def test_sphere_volume_area_and_distance_to_the_surface():
    lat, v, f, m = _mesh("ball", 64)
    _closed(m)
    assert abs(m.volume / (4 / 3 * math.pi * 0.7 ** 3) - 1) < 0.005
    assert abs(m.area / (4 * math.pi * 0.49) - 1) < 0.005
    d = np.abs(SHAPES.evaluate(v, entry="ball", double=True))  # slope 1
    assert d.max() <= 1e-3 * lat.h
    normals = m.vertex_normals
    assert np.all(np.einsum("ij,ij->i", normals, v / np.linalg.norm(v, axis=1)[:, None]) > 0.9)


def test_box_volume_and_area():
    """Marching cubes cuts a box's edges: a chamfer whose legs a, b are each at most a voxel h
    loses a + b - sqrt(a^2 + b^2) <= (2 - sqrt 2) h of area per unit length of edge (9.6 here).
    At 512 voxels the area is within 0.5% (make test-full), the volume at 256 already."""
    n = size(512, 256)
    lat, v, f, m = _mesh("brick", n)
    _closed(m)
    area = 2 * (0.8 * 0.6 + 1.0 * 0.6 + 1.0 * 0.8)
    assert abs(m.volume / (1.0 * 0.8 * 0.6) - 1) < 0.005
    assert 0 < area - m.area <= (2 - math.sqrt(2)) * lat.h * 9.6
    if n >= 512:
        assert abs(m.area / area - 1) < 0.005


def test_a_structure_filling_the_box_is_cut_with_closed_faces():
    """The cut faces lie on the box; its edges are chamfered with legs h / 2 (the outermost
    samples are voxel centres): a volume of (h / 2)^2 / 2 per unit length of edge is cut off."""
    box = (-0.3, -0.2, 0.0, 0.5, 0.4, 0.25)
    lat, v, f, m = _mesh("slab", None, box=box, voxel=0.05)
    _closed(m)
    on_a_face = np.min(np.minimum(np.abs(v - np.array(box[:3])), np.abs(v - np.array(box[3:]))), axis=1)
    assert on_a_face.max() <= 1e-5 * lat.h  # the projection's tolerance (spec/geometry.md)
    edges = 4 * (0.8 + 0.6 + 0.25)
    cut = 0.8 * 0.6 * 0.25 - m.volume
    assert 0 < cut <= edges * (lat.h / 2) ** 2 / 2 + 1e-12


def _torus_euler(field: np.ndarray) -> int:
    """Euler characteristic V - E + F of the surface of a periodic field (one period sampled),
    its faces glued across the period: the surface on the 3-torus."""
    n = field.shape[0]
    w = np.pad(field, ((0, 1), (0, 1), (0, 1)), mode="wrap")
    node, axis, _, faces, _, _, _ = crossings(w)
    node = node % n
    key = ((node[:, 2] * n + node[:, 1]) * n + node[:, 0]) * 4 + axis
    uniq, inv = np.unique(key, return_inverse=True)
    tri = inv[faces]
    edges = np.unique(np.sort(np.concatenate([tri[:, [0, 1]], tri[:, [1, 2]], tri[:, [2, 0]]]), axis=1), axis=0)
    assert 2 * len(edges) == 3 * len(tri)  # closed on the torus
    return len(uniq) - len(edges) + len(tri)


@pytest.mark.parametrize("n", [24, 40])
def test_genus_per_unit_cell_of_gyroid_sheet_and_schwarz_p(n):
    """Gyroid: genus 3 in its primitive (body-centred) cell, so 5 in the cubic cell (chi = 2 - 2g = -8);
    a sheet |g| <= t has two such sides (chi -16); Schwarz P: genus 3 in its cubic cell (chi -4).
    The fields are sampled by the generated C grid kernel over one period."""
    prog = sdflang.loads(
        "param t: float = 0.3 in [0.0, 1.0];\n"
        "fn gy(p: vec3) -> float { sin(p.x) * cos(p.y) + sin(p.y) * cos(p.z) + sin(p.z) * cos(p.x) }\n"
        "sdf gyroid(p) = gy(p);\nsdf sheet(p) = abs(gy(p)) - t;\nsdf schwarz_p(p) = cos(p.x) + cos(p.y) + cos(p.z);\n")
    h = 2 * math.pi / n
    chi = {e: _torus_euler(Sampler(prog, e, {}, "c").grid_at((h / 2,) * 3, (h,) * 3, (n, n, n)).astype(np.float64))
           for e in ("gyroid", "sheet", "schwarz_p")}
    assert chi == {"gyroid": 2 - 2 * 5, "sheet": 2 * (2 - 2 * 5), "schwarz_p": 2 - 2 * 3}


def test_one_block_and_many_blocks_give_the_same_bytes():
    prog = sdflang.load(ROOT / "examples/dataset/gyroid_3d.sdf")
    box = (-0.2, -0.2, -0.2, 0.2, 0.2, 0.2)
    one = mesh_program(prog, box=box, resolution=40, block=128)
    many = mesh_program(prog, box=box, resolution=40, block=7)
    assert len(one[2]) > 1000
    assert mesh_bytes(one[1], one[2], "ply") == mesh_bytes(many[1], many[2], "ply")
    _closed(trimesh.Trimesh(many[1], many[2], process=False))


@pytest.mark.parametrize("fmt", ["stl", "obj", "ply", "glb", "3mf"])
def test_formats_read_back_closed_and_deterministic(tmp_path, fmt):
    out = tmp_path / f"ball.{fmt}"
    src = tmp_path / "ball.sdf"
    src.write_text("sdf ball(p) = length(p - vec3(0.1, 0.0, 0.0)) - 0.6;\n")
    assert main(["mesh", str(src), "-o", str(out), "--resolution", "24"]) == 0
    first = out.read_bytes()
    assert main(["mesh", str(src), "-o", str(out), "--resolution", "24"]) == 0
    assert out.read_bytes() == first
    back = trimesh.load(io.BytesIO(first), file_type=fmt, process=fmt == "stl", force="mesh")
    assert back.is_watertight and back.volume > 0
    assert abs(back.volume / (4 / 3 * math.pi * 0.216) - 1) < 0.03


EXAMPLES = sorted(p for p in (ROOT / "examples").rglob("*.sdf"))
# the dataset's structures are 100 times finer than the scenes (eta = 100); fibres and the porous
# field are sums of squares, never negative: their solid is f <= a small level
SETTINGS = {"dataset": ["--box=-0.1,-0.1,-0.1,0.1,0.1,0.1"], "fibers_2d": ["--level", "0.002"],
            "porous_28d": ["--level", "0.002"]}


@pytest.mark.parametrize("path", EXAMPLES, ids=lambda p: str(p.relative_to(ROOT / "examples")))
def test_every_example_meshes_voxelizes_slices_and_measures(path, tmp_path, capsys):
    """Every command on every example (the compiled kernels are shared within the process)."""
    out = tmp_path / "m.ply"
    extra = SETTINGS.get(path.parent.name, []) + SETTINGS.get(path.stem, [])
    assert main(["mesh", str(path), "-o", str(out), "--resolution", "20", "--block", "8", *extra]) == 0
    m = trimesh.load(out, process=False)
    _closed(m)
    capsys.readouterr()
    assert main(["measure", str(path), "--resolution", "20", "--block", "8", "--json", "--entry",
                 sdflang.load(path).entries[0].name, *extra]) == 0
    report = json.loads(capsys.readouterr().out)
    # the mesh's volume is the one measured (cut faces included), its area the surface plus the cut
    assert abs(report["volume"] - m.volume) <= 1e-7 * max(1.0, abs(m.volume))
    assert abs(report["surface_area"] + report["cut_area"] - m.area) <= 1e-7 * max(1.0, m.area)
    vol = tmp_path / "v.npy"
    assert main(["voxelize", str(path), "-o", str(vol), "--resolution", "12", *extra]) == 0
    prog = sdflang.load(path)
    box = [float(x) for x in extra[0].split("=")[1].split(",")] if extra and extra[0].startswith("--box") else \
        [-1.0, -1.0, -1.0, 1.0, 1.0, 1.0]
    h = (box[3] - box[0]) / 12
    x = [box[a] + h * (np.arange(12) + 0.5) for a in range(3)]
    zz, yy, xx = np.meshgrid(x[2], x[1], x[0], indexing="ij")
    dense = prog.evaluate(np.stack([xx, yy, zz], -1).reshape(-1, 3).astype(np.float32), math="fast").reshape(12, 12, 12)
    level = float(extra[extra.index("--level") + 1]) if "--level" in extra else 0.0
    # the lattice is snapped by less than h / 2^11: the centres move by far less than a feature
    assert np.mean(np.abs(np.load(vol) - (dense - np.float32(level)))) <= 1e-3 * np.mean(np.abs(dense)) + 1e-6
    stack = tmp_path / "s"
    assert main(["slice", str(path), "-o", str(stack), "--layer", repr(h), "--pixel", repr(h), *extra[:1]]) == 0
    assert len(list(stack.glob("layer_*.png"))) == json.loads((stack / "slices.json").read_text())["count"] == 12


@pytest.mark.parametrize("argv, message", [
    (["--box", "0,0,0,1,0,1"], "every size must be positive"),
    (["--box", "0,0,0,-1,1,1"], "every size must be positive"),
    (["--voxel", "3"], "larger than the box"),
    (["--resolution", "0"], "at least 1"),
    (["-o", "{tmp}/nodir/m.stl"], "does not exist"),
    (["-o", "{tmp}/m.xyz"], "choose a mesh format"),
    (["--set", "r=2"], "no param 'r'"),
    (["--box", "5,5,5,6,6,6"], "no surface in the box"),
])
def test_bad_input_is_a_diagnostic_and_nothing_is_written(tmp_path, capsys, argv, message):
    src = tmp_path / "b.sdf"
    src.write_text("sdf ball(p) = length(p) - 0.5;\n")
    argv = [a.replace("{tmp}", str(tmp_path)) for a in argv]
    out = ["-o", str(tmp_path / "m.stl")] if "-o" not in argv else []
    assert main(["mesh", str(src), *out, *argv, "--resolution" if "--resolution" not in argv and "--voxel" not in argv
                 else "--block", "16"]) == 1
    err = capsys.readouterr().err
    assert "error:" in err and message in err and "Traceback" not in err
    assert sorted(p.name for p in tmp_path.iterdir()) == ["b.sdf"]


def test_program_methods_are_the_commands(tmp_path):
    prog = sdflang.loads("sdf ball(p) = length(p) - 0.5;\nsdf cube(p) { let q = abs(p) - vec3(0.4); "
                         "length(max(q, vec3(0.0))) + min(max(q.x, max(q.y, q.z)), 0.0) }\n")
    v, f = prog.mesh(tmp_path / "b.stl", resolution=24)
    _, v2, f2 = mesh_program(prog, resolution=24)
    assert np.array_equal(v, v2) and np.array_equal(f, f2)
    assert (tmp_path / "b.stl").read_bytes() == mesh_bytes(v, f, "stl")
    report = prog.measure(["cube"], resolution=24)
    assert abs(report["volume_fraction"] - 0.8 ** 3 / 8) <= report["error_estimate"]["volume_fraction"]
    summary = prog.voxelize(tmp_path / "c.npy", entry="cube", resolution=8)
    dense = np.load(tmp_path / "c.npy")
    assert summary["shape"] == [8, 8, 8] and dense.shape == (8, 8, 8)
    assert dense[4, 4, 4] == np.float32(-0.4 + 0.125)  # the voxel centred at (0.125, 0.125, 0.125)
    with pytest.raises(sdflang.SdfError, match="choose a mesh format"):
        prog.mesh(tmp_path / "b.xyz", resolution=8)


@pytest.mark.parametrize("fmt", ["stl", "ply"])
def test_streamed_files_are_the_merged_mesh(tmp_path, fmt):
    """sdfc mesh writes STL and PLY slab by slab (memory bounded): the same bytes as the merged
    mesh, whatever the blocks."""
    path = ROOT / "examples/dataset/gyroid_3d.sdf"
    box = (-0.2, -0.2, -0.2, 0.2, 0.2, 0.15)
    _, v, f = mesh_program(sdflang.load(path), box=box, resolution=36, block=64)
    for block in ("5", "13", "64"):
        out = tmp_path / f"g{block}.{fmt}"
        assert main(["mesh", str(path), "-o", str(out), "--resolution", "36", "--block", block,
                     "--box=" + ",".join(map(str, box))]) == 0
        assert out.read_bytes() == mesh_bytes(v, f, fmt)
    back = trimesh.load(out, process=fmt == "stl")
    assert back.is_watertight and len(back.faces) == len(f)


def test_speed_flags_give_the_same_bits(monkeypatch):
    """The samplers' own flags (-O3 -march=native ...) and the tests' -O1 give the same samples."""
    from sdflang.geometry import sampler as sampler_module
    from sdflang.geometry.lattice import make_lattice

    lat = make_lattice((-0.3, -0.3, -0.3, 0.3, 0.3, 0.3), 0.6 / 48)
    out = []
    for flags in (sampler_module.SPEED_FLAGS, ("-std=c99", "-O1", "-fPIC", "-shared")):
        monkeypatch.setattr(sampler_module, "C_GRID_FLAGS", flags)
        for path in ("dataset/spheres_2d.sdf", "figures/rock_pile.sdf"):
            out.append(Sampler(sdflang.load(ROOT / "examples" / path), None, {}, "c").grid(lat, (0, 0, 0), lat.shape))
    assert all(np.array_equal(a, b, equal_nan=True) for a, b in zip(out[:2], out[2:]))


@pytest.mark.parametrize("fmt", ["stl", "ply", "obj"])
def test_a_mesh_the_disk_cannot_hold_is_refused_before_writing(tmp_path, capsys, monkeypatch, fmt):
    """Where the worst case does not fit, a coarse mesh estimates the size (mesh_stream.check_room):
    a filesystem with less room than that is refused and nothing is written; with room for the
    estimate but not the worst case, the mesh is written, and its size is near the estimate."""
    import collections

    from sdflang.geometry import mesh_stream

    src = tmp_path / "b.sdf"
    src.write_text("sdf ball(p) = length(p) - 0.5;\n")
    out = tmp_path / f"m.{fmt}"
    usage = collections.namedtuple("usage", "total used free")
    monkeypatch.setattr(mesh_stream, "COARSE", 24)
    monkeypatch.setattr(mesh_stream.shutil, "disk_usage", lambda path: usage(1 << 40, 0, 20_000))
    assert main(["mesh", str(src), "-o", str(out), "--resolution", "48", "--block", "16"]) == 1
    err = capsys.readouterr().err
    assert "needs about" in err and "triangles, from" in err and "Traceback" not in err
    assert sorted(p.name for p in tmp_path.iterdir()) == ["b.sdf"]
    triangles = float(err.split("(about ")[1].split(" triangles")[0])
    estimate = mesh_stream.file_bytes(fmt, triangles)
    free = int(2 * estimate)
    assert mesh_stream.file_bytes(fmt, mesh_stream.WORST * 50 ** 3) > free  # the estimate is what decides
    monkeypatch.setattr(mesh_stream.shutil, "disk_usage", lambda path: usage(1 << 40, 0, free))
    assert main(["mesh", str(src), "-o", str(out), "--resolution", "48", "--block", "16"]) == 0
    written = int(capsys.readouterr().err.split(": ")[1].split(" triangles")[0])
    assert 0.8 < written / triangles < 1.25
