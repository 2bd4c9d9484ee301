"""marching.py's marching cubes: closed, oriented 2-manifolds for any field; the Lipschitz skip of
empty sub-blocks changes no byte.

Truth is independent of the code under test: the manifold checks count edges and walk each
vertex's star; the volume of a sphere comes from the formula; the skipped path is compared with
sampling every node."""

from __future__ import annotations

import math
from collections import defaultdict

import numpy as np
import pytest

import sdflang
from sdflang.geometry import mesh as meshmod
from sdflang.geometry.lattice import cell_blocks, make_lattice
from sdflang.geometry.marching import CORNERS, EDGES, table
from sdflang.geometry.mesh import crossings
from sdflang.geometry.sampler import Sampler


def _positions(node, axis, t):
    pos = node.astype(np.float64)
    edge = axis < 3
    pos[np.flatnonzero(edge), axis[edge]] += t[edge]
    pos[~edge] += 0.5
    return pos


def _assert_closed_manifold(tri: np.ndarray, nverts: int) -> None:
    """Every undirected edge in exactly two triangles, once in each direction (oriented), and the
    triangles around every vertex form one cycle (no pinched vertex)."""
    directed = np.concatenate([tri[:, [0, 1]], tri[:, [1, 2]], tri[:, [2, 0]]])
    key = directed[:, 0] * nverts + directed[:, 1]
    assert len(np.unique(key)) == len(key)  # no directed edge twice
    back = directed[:, 1] * nverts + directed[:, 0]
    assert np.isin(back, key).all()  # each one's reverse is there: closed and consistently wound
    star = defaultdict(dict)  # vertex -> {next vertex: following vertex} around it
    for a, b, c in tri:
        star[a][b] = c
        star[b][c] = a
        star[c][a] = b
    assert len(star) == len(np.unique(tri))
    for v, ring in star.items():
        start = next(iter(ring))
        seen, x = 1, ring[start]
        while x != start:
            x = ring[x]
            seen += 1
        assert seen == len(ring), f"vertex {v}: its triangles form more than one fan"


def test_the_table_covers_every_case_and_stays_within_its_rows():
    amb, offset, ent = table()
    assert len(EDGES) == 12 and len(CORNERS) == 8
    sizes = np.diff(np.append(offset, len(ent)))
    assert (sizes == 2 ** np.array([bin(int(m)).count("1") for m in amb])).all()
    assert ent[offset[0], 0] == 0 and ent[offset[255], 0] == 0  # all outside, all inside: nothing
    one = ent[offset[1]]  # corner 0 alone inside: one triangle on the three edges at corner 0
    assert one[0] == 1 and sorted(one[1:4]) == [0, 4, 8]


@pytest.mark.parametrize("seed", range(6))
def test_random_fields_give_closed_oriented_manifolds(seed):
    """Noise exercises every ambiguous face and interior; a coarse value set gives exact zeros."""
    rng = np.random.default_rng(seed)
    shape = (9, 10, 11)
    f = rng.standard_normal(shape) if seed % 2 == 0 else rng.integers(-2, 3, shape).astype(np.float64)
    f[0], f[-1], f[:, 0], f[:, -1], f[:, :, 0], f[:, :, -1] = 1, 1, 1, 1, 1, 1  # closed: outside at the border
    node, axis, t, tri, lo, hi, cube = crossings(f)
    _assert_closed_manifold(tri, len(node))
    inside = f <= 0
    # every crossing lattice edge has exactly one vertex, and nothing else does
    want = sum(int((inside[tuple(slice(None, -1) if d == a else slice(None) for d in (2, 1, 0))] !=
                    inside[tuple(slice(1, None) if d == a else slice(None) for d in (2, 1, 0))]).sum())
               for a in range(3))
    assert (axis < 3).sum() == want
    pos = _positions(node, axis, t)
    v0, v1, v2 = pos[tri[:, 0]], pos[tri[:, 1]], pos[tri[:, 2]]
    volume = np.einsum("ij,ij->i", v0, np.cross(v1, v2)).sum() / 6.0
    assert volume > 0  # outward: the enclosed volume is positive
    assert (np.diff(cube) >= 0).all()  # cube by cube


def test_sphere_volume_and_outward_normals():
    n = 48
    g = np.arange(n) - (n - 1) / 2
    z, y, x = np.meshgrid(g, g, g, indexing="ij")
    r = 17.3
    node, axis, t, tri, *_ = crossings(np.sqrt(x * x + y * y + z * z) - r)
    _assert_closed_manifold(tri, len(node))
    pos = _positions(node, axis, t) - (n - 1) / 2
    v0, v1, v2 = pos[tri[:, 0]], pos[tri[:, 1]], pos[tri[:, 2]]
    normal = np.cross(v1 - v0, v2 - v0)
    assert (np.einsum("ij,ij->i", normal, (v0 + v1 + v2) / 3) > 0).all()
    volume = np.einsum("ij,ij->i", v0, np.cross(v1, v2)).sum() / 6.0
    assert abs(volume / (4 / 3 * math.pi * r ** 3) - 1) < 0.01


SPARSE = sdflang.loads(
    "sdf beads(p) = min(length(p - vec3(0.2, 0.1, 0.0)) - 0.06,\n"
    "                   min(length(p + vec3(0.25, 0.0, 0.1)) - 0.05, length(p - vec3(0.0, -0.3, 0.3)) - 0.07));\n",
    path="<beads>")


def test_skipping_empty_sub_blocks_changes_no_byte(monkeypatch):
    """With a cost per node that makes skipping pay, mesh.regions leaves out the sub-blocks the
    bound proves empty; the merged mesh is the one sampled at every node, array for array."""
    box = (-0.5, -0.5, -0.5, 0.5, 0.5, 0.5)
    lat = make_lattice(box, 1.0 / 48, pad=1)
    blocks = cell_blocks(lat, 32)
    skipping = Sampler(SPARSE, "beads", {}, threads=1)
    assert skipping.lipschitz is not None and skipping.lipschitz >= 1.0
    everything = Sampler(SPARSE, "beads", {}, threads=1)
    everything.lipschitz = None
    monkeypatch.setitem(meshmod._NODE_SECONDS, id(skipping.source), 1e-3)
    (x0, x1), (y0, y1), (z0, z1) = blocks[0]
    parts = meshmod.regions(skipping, lat, (x0, y0, z0), (x1 - x0 + 1, y1 - y0 + 1, z1 - z0 + 1))
    nodes = sum(n[0] * n[1] * n[2] for _, n, _ in parts)
    assert 1 < len(parts) and nodes < 0.7 * (x1 - x0 + 1) * (y1 - y0 + 1) * (z1 - z0 + 1)
    ours = meshmod.merge([meshmod.mesh_block(skipping, (lat, b)) for b in blocks])
    full = meshmod.merge([meshmod.mesh_block(everything, (lat, b)) for b in blocks])
    assert len(ours[1]) > 0
    assert np.array_equal(ours[0], full[0]) and np.array_equal(ours[1], full[1])
