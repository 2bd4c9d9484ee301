"""sdflang/geometry/proofs.py: the parts of a block proven inside or outside (the box bound, the
centre test) hold samples of that sign only; an occupancy and a mesh through them are the dense
ones, bit for bit; the box bound proves parts the centre test cannot."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
from sizes import size

import sdflang
from sdflang.geometry import mesh, proofs
from sdflang.geometry.lattice import make_lattice
from sdflang.geometry.sampler import Sampler

ROOT = Path(__file__).resolve().parent.parent
BOX = (-1.0, -1.0, -1.0, 1.0, 1.0, 1.0)


def _sampler(path, entry, monkeypatch, box_bound=True):
    monkeypatch.setattr(proofs, "BOX_NODES", 0 if box_bound else 1 << 62)
    return Sampler(sdflang.load(ROOT / path), entry, {}, "c")


def test_the_box_terms_range_is_its_least_and_largest_value():
    rng = np.random.default_rng(0)
    lat = make_lattice((-0.7, -0.4, -1.0, 0.5, 0.9, 0.2), 0.05)
    lo = rng.uniform(-1.5, 1.2, (200, 3))
    hi = lo + rng.uniform(0, 0.8, (200, 3))
    least, most = proofs.box_field_range(lat, lo, hi)
    b0, b1 = np.array(lat.box[:3]), np.array(lat.box[3:])
    for i in range(len(lo)):
        g = [np.linspace(lo[i, a], hi[i, a], 41) for a in range(3)]
        pts = np.stack(np.meshgrid(*g, indexing="ij"), -1).reshape(-1, 3)
        field = np.max(np.maximum(b0 - pts, pts - b1), axis=1)
        assert least[i] <= field.min() + 1e-12 and most[i] >= field.max() - 1e-12
        assert most[i] == pytest.approx(field.max())  # the largest value is at a corner


@pytest.mark.parametrize("path,entry,n", [
    ("examples/figures/noise_pile.sdf", "noise_pile", 96),
    ("examples/figures/noise_pile.sdf", "lattice_only", 96),
    ("examples/figures/rock_pile.sdf", "rock_pile", size(128, 96)),
    ("examples/hello.sdf", "shell", 96),
])
@pytest.mark.parametrize("clamp", [False, True])
def test_every_sample_in_a_proven_sub_block_has_its_sign(path, entry, n, clamp, monkeypatch):
    s = _sampler(path, entry, monkeypatch)
    lat = make_lattice(BOX, 2.0 / n)
    nodes = lat.shape
    sub = 8
    if clamp:  # a mesh's sub-blocks share their faces of nodes
        cuts = [list(range(0, nodes[a] - 1, sub)) + [nodes[a] - 1] for a in range(3)]
        lo, hi = [np.array(c[:-1]) for c in cuts], [np.array(c[1:]) for c in cuts]
    else:
        lo = [np.arange(0, nodes[a], sub) for a in range(3)]
        hi = [np.minimum(v + sub, nodes[a]) - 1 for v, a in zip(lo, range(3))]
    signs = proofs.signs(s, lat, (0, 0, 0), lo, hi, clamp, None)
    v = s.grid(lat, (0, 0, 0), nodes).astype(np.float64)
    if clamp:
        v = np.maximum(v, mesh.box_field(lat, (0, 0, 0), nodes))
    assert (signs != 0).any()
    for i, j, k in np.argwhere(signs != 0):
        part = v[lo[2][k]:hi[2][k] + 1, lo[1][j]:hi[1][j] + 1, lo[0][i]:hi[0][i] + 1]
        assert np.all(part > 0) if signs[i, j, k] > 0 else np.all(part < 0), (i, j, k)


@pytest.mark.parametrize("path,entry", [("examples/figures/noise_pile.sdf", "lattice_only"),
                                        ("examples/figures/rock_pile.sdf", "rock_pile"),
                                        ("examples/dataset/gyroid_3d.sdf", None)])
def test_an_occupancy_through_the_proofs_is_the_dense_one(path, entry, monkeypatch):
    s = _sampler(path, entry, monkeypatch)
    lat = make_lattice(BOX, 2.0 / 128)
    block = (64, 64, 64)
    total = 0
    for start in [(0, 64, 0), (64, 0, 40), (40, 40, 40)]:
        shape = tuple(min(block[a], lat.shape[a] - start[a]) for a in range(3))
        occ, sampled = proofs.occupancy(s, lat, start, shape)
        dense = s.grid(lat, start, shape) <= 0
        assert occ.dtype == bool and np.array_equal(occ, dense), (path, start)
        total += sampled
    if entry == "lattice_only":  # air above the block of grains, and whole grains
        assert total < 0.9 * 3 * np.prod(block)


def test_the_box_bound_proves_parts_the_centre_test_cannot(monkeypatch):
    """The lattice of grains is 1 / cells (0.25) away from the block: the centre test needs a
    sub-block's value to exceed L (r + h / 2), 0.19 here, and proves a tenth of them; the box
    bound encloses each grain and the air, and proves most."""
    lat = make_lattice(BOX, 2.0 / 96)
    lo = [np.arange(0, lat.shape[a], 8) for a in range(3)]
    hi = [np.minimum(v + 8, lat.shape[a]) - 1 for v, a in zip(lo, range(3))]
    path = "examples/figures/noise_pile.sdf"
    with_box = proofs.signs(_sampler(path, "lattice_only", monkeypatch), lat, (0, 0, 0), lo, hi, False, None)
    centre = proofs.signs(_sampler(path, "lattice_only", monkeypatch, False), lat, (0, 0, 0), lo, hi, False, None)
    assert (centre != 0).mean() < 0.2 and (with_box != 0).mean() > 0.5
    assert np.all(with_box[centre != 0] == centre[centre != 0])


def test_a_mesh_is_the_same_with_and_without_the_box_bound(monkeypatch, tmp_path):
    prog = sdflang.load(ROOT / "examples/figures/noise_pile.sdf")
    out = []
    for nodes in (0, 1 << 62):
        monkeypatch.setattr(proofs, "BOX_NODES", nodes)
        path = tmp_path / f"m{nodes}.stl"
        prog.mesh(str(path), entry="lattice_only", resolution=96, backend="c")
        out.append(path.read_bytes())
    assert out[0] == out[1] and len(out[0]) > 84


def test_a_field_that_may_jump_is_sampled_whole(monkeypatch):
    prog = sdflang.loads("sdf j(p) = floor(p.x * 4.0) * 0.25 + p.y;")
    monkeypatch.setattr(proofs, "BOX_NODES", 0)
    s = Sampler(prog, "j", {}, "c")
    lat = make_lattice(BOX, 2.0 / 32)
    occ, sampled = proofs.occupancy(s, lat, (0, 0, 0), lat.shape)
    assert s.lipschitz is None and not s.box_source and sampled == np.prod(lat.shape)
    assert np.array_equal(occ, s.grid(lat, (0, 0, 0), lat.shape) <= 0)
