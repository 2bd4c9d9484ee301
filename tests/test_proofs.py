"""sdflang/geometry/proofs.py: the sub-blocks the centre test proves inside or outside hold samples
of that sign only, and an occupancy through them is the dense one, bit for bit."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
from sizes import FULL, size

import sdflang
from sdflang.geometry import mesh, proofs
from sdflang.geometry.lattice import make_lattice
from sdflang.geometry.sampler import Sampler

ROOT = Path(__file__).resolve().parent.parent
BOX = (-1.0, -1.0, -1.0, 1.0, 1.0, 1.0)


def _sampler(path, entry):
    return Sampler(sdflang.load(ROOT / path), entry, {}, "c")


# (file, entry, lattice size, F with the box term (a mesh's)); make test-full adds two
SIGN_CASES = [("examples/figures/noise_pile.sdf", "lattice_only", 96, False),
              ("examples/figures/noise_pile.sdf", "lattice_only", 96, True),
              ("examples/figures/rock_pile.sdf", "rock_pile", size(128, 96), True),
              ("examples/hello.sdf", "shell", 96, False), ("examples/hello.sdf", "shell", 96, True),
              ("examples/hello.sdf", "ball", 40, False)]
if FULL:
    SIGN_CASES += [("examples/figures/rock_pile.sdf", "rock_pile", 128, False), ("examples/hello.sdf", "ball", 40, True)]


@pytest.mark.parametrize("path,entry,n,clamp", SIGN_CASES, ids=lambda x: str(x))
def test_every_sample_in_a_proven_sub_block_has_its_sign(path, entry, n, clamp):
    s = _sampler(path, entry)
    lat = make_lattice(BOX, 2.0 / n)
    nodes = lat.shape
    sub = 8
    if clamp:  # a mesh's sub-blocks share their faces of nodes
        cuts = [list(range(0, nodes[a] - 1, sub)) + [nodes[a] - 1] for a in range(3)]
        lo, hi = [np.array(c[:-1]) for c in cuts], [np.array(c[1:]) for c in cuts]
    else:
        lo = [np.arange(0, nodes[a], sub) for a in range(3)]
        hi = [np.minimum(v + sub, nodes[a]) - 1 for v, a in zip(lo, range(3))]
    signs = proofs.signs(s, lat, (0, 0, 0), lo, hi, clamp)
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
def test_an_occupancy_through_the_proofs_is_the_dense_one(path, entry):
    s = _sampler(path, entry)
    lat = make_lattice(BOX, 2.0 / 256)
    block = (64, 64, 64)
    total = 0
    for start in [(0, 192, 0), (128, 64, 64), (64, 100, 100)]:
        shape = tuple(min(block[a], lat.shape[a] - start[a]) for a in range(3))
        proofs._NODE_SECONDS.clear()  # no measured cost: no part sampled whole for speed
        occ, sampled = proofs.occupancy(s, lat, start, shape)
        dense = s.grid(lat, start, shape) <= 0
        assert occ.dtype == bool and np.array_equal(occ, dense), (path, start)
        total += sampled
    if entry == "lattice_only":  # air above the block of grains, and whole grains
        assert total < 0.9 * 3 * np.prod(block)


def test_a_field_that_may_jump_is_sampled_whole():
    prog = sdflang.loads("sdf j(p) = floor(p.x * 4.0) * 0.25 + p.y;")
    s = Sampler(prog, "j", {}, "c")
    lat = make_lattice(BOX, 2.0 / 32)
    occ, sampled = proofs.occupancy(s, lat, (0, 0, 0), lat.shape)
    assert s.lipschitz is None and sampled == np.prod(lat.shape)
    assert np.array_equal(occ, s.grid(lat, (0, 0, 0), lat.shape) <= 0)
