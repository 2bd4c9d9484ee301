"""The multiscale rock pile of the seed's Fig. 5 (examples/figures/rock_pile.sdf)."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

import sdflang
from sdflang.lipschitz import analyze

ROOT = Path(__file__).resolve().parent.parent
PATH = ROOT / "examples/figures/rock_pile.sdf"
ENTRIES = ["rock_pile", "rock_pile_twisted"]
B = np.array([2.4, 1.4, 2.4])


@pytest.fixture(scope="module")
def prog():
    return sdflang.load(PATH)


def rotate_points_y(p, a):
    """rotate_y(a) * p for each row p (x cos a + z sin a, y, -x sin a + z cos a), a per row."""
    c, s = np.cos(a), np.sin(a)
    return np.stack([p[:, 0] * c + p[:, 2] * s, p[:, 1], -p[:, 0] * s + p[:, 2] * c], axis=1)


@pytest.mark.parametrize("entry", ENTRIES)
def test_bound_is_finite_and_sound_on_nearby_pairs(prog, entry):
    L = analyze(prog, entry).lipschitz
    assert L is not None and np.isfinite(L) and L > 0
    rng = np.random.default_rng(5)
    # points in and around the pile, and pairs at small distances (within a grain, across grains)
    a = rng.uniform(-1, 1, (6000, 3)) * (B + 0.3)
    a[:3000, 1] = rng.uniform(-1.05, 1.05, 3000)
    a[:3000, [0, 2]] *= 0.6
    for step in (1e-3, 1e-2, 0.1):
        d = rng.normal(size=a.shape)
        b = a + step * rng.uniform(0, 1, (len(a), 1)) * d / np.linalg.norm(d, axis=1, keepdims=True)
        fa = prog.evaluate(a, entry=entry, double=True)
        fb = prog.evaluate(b, entry=entry, double=True)
        dist = np.linalg.norm(a - b, axis=1)
        assert np.all(np.abs(fa - fb) <= L * dist * (1 + 1e-6) + 1e-12)


def solid_runs(prog, y, half, n=4000):
    """Mean length of the solid intervals along horizontal lines at height y."""
    runs = []
    x = np.linspace(-half, half, n)
    for z in np.linspace(-0.4 * half, 0.4 * half, 9):
        for axis in (0, 2):
            pts = np.zeros((n, 3))
            pts[:, axis] = x
            pts[:, 1] = y
            pts[:, 2 - axis] = z
            inside = prog.evaluate(pts, entry="rock_pile", double=True) < 0
            edges = np.flatnonzero(np.diff(inside.astype(int)))
            starts = edges[inside[edges + 1]] + 1
            ends = edges[~inside[edges + 1]] + 1
            for s in starts:
                after = ends[ends > s]
                if len(after):
                    runs.append((after[0] - s) * (x[1] - x[0]))
    return np.mean(runs), len(runs)


def test_grains_are_small_at_the_bottom_and_large_on_top(prog):
    bottom, nb = solid_runs(prog, -8.5 / 12, 1.2)  # fine layer: 12 cells per unit; cell centres
    middle, nm = solid_runs(prog, 0.5 / 6, 0.8)    # medium: 6
    top, nt = solid_runs(prog, 1.5 / 3, 0.45)       # coarse: 3
    assert nb > 50 and nm > 20 and nt > 3
    assert bottom < 0.75 * middle < 0.75 * 0.75 * top
    # the chords are a fraction of the layer's cell size
    assert bottom < 1 / 12 and middle < 1 / 6 and top < 1 / 3
    assert bottom > 0.2 / 12 and top > 0.2 / 3


def test_the_twisted_pile_is_the_pile_rotated_by_p_z_degrees(prog):
    rng = np.random.default_rng(11)
    p = rng.uniform(-1, 1, (20000, 3)) * B
    twisted = prog.evaluate(p, entry="rock_pile_twisted", double=True)
    # theta = 15 + p_z degrees = the pile's 15 degrees after a rotation by p_z degrees
    q = rotate_points_y(p, np.deg2rad(p[:, 2]))
    plain = prog.evaluate(q, entry="rock_pile", double=True)
    box = np.max(np.abs(p) - B, axis=1)   # the `bounded` term; the box holds the pile
    np.testing.assert_allclose(twisted, np.maximum(plain, box), rtol=1e-9, atol=1e-12)
    # and it is not the unrotated pile: the rotation moves grains
    direct = prog.evaluate(p, entry="rock_pile", double=True)
    differs = np.abs(twisted - direct) > 1e-6
    assert differs.mean() > 0.05
    # where p_z = 0 the angle is 15 degrees in both
    p0 = p.copy()
    p0[:, 2] = 0.0
    np.testing.assert_allclose(prog.evaluate(p0, entry="rock_pile_twisted", double=True),
                               np.maximum(prog.evaluate(p0, entry="rock_pile", double=True),
                                          np.max(np.abs(p0) - B, axis=1)), rtol=1e-9, atol=1e-12)


def test_the_pile_lies_in_its_box_and_cone(prog):
    rng = np.random.default_rng(3)
    p = rng.uniform(-1, 1, (40000, 3)) * (B + 0.5)
    for entry in ENTRIES:
        inside = prog.evaluate(p, entry=entry, double=True) < 0
        assert inside.any()
        assert np.all(np.abs(p[inside]) <= B)
        r = np.linalg.norm(p[inside][:, [0, 2]], axis=1)
        assert np.all(p[inside][:, 1] >= -1.0 - 0.2 / 12 - 1e-9)
        assert np.all(p[inside][:, 1] <= 1.0 - r + 0.5)
