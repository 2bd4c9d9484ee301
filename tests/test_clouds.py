"""stdlib/clouds.sdf: the particle shapes against their formulas, the clouds against brute force
over every particle (never above the true distance), their bounds against difference quotients,
and the expected volume fraction."""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import pytest
from conformance import brute_force_spheres, np_rnd

import sdflang
from sdflang.lipschitz import analyze

ROOT = Path(__file__).resolve().parent.parent
WRAPPER = ROOT / "spec/conformance/programs/stdlib_clouds.sdf"
S = np.array([0.22, 0.15, 0.12])


def _box(q, b):
    d = np.abs(q) - b
    return np.linalg.norm(np.maximum(d, 0), axis=-1) + np.minimum(np.max(d, axis=-1), 0)


def test_particle_shapes_match_their_formulas():
    prog = sdflang.load(WRAPPER)
    q = np.random.default_rng(1).uniform(-0.4, 0.4, (3000, 3))
    ev = lambda e: prog.evaluate(q, e, double=True)  # noqa: E731
    np.testing.assert_allclose(ev("particle_sphere"), np.linalg.norm(q, axis=1) - 0.22, atol=1e-12)
    np.testing.assert_allclose(ev("particle_box"), _box(q, S), atol=1e-12)
    np.testing.assert_allclose(ev("particle_round_box"), _box(q, S - 0.04) - 0.04, atol=1e-12)
    seg = np.stack([q[:, 0], np.maximum(np.abs(q[:, 1]) - 0.18, 0), q[:, 2]], axis=1)
    np.testing.assert_allclose(ev("particle_capsule"), np.linalg.norm(seg, axis=1) - 0.1, atol=1e-12)
    # the ellipsoid and superellipsoid are 1-Lipschitz functions with the right zero set and sign
    for entry, e in (("particle_ellipsoid", 2.0), ("particle_superellipsoid", 4.0)):
        inside = np.sum(np.abs(q / S) ** e, axis=1) < 1
        v = ev(entry)
        assert np.array_equal(v < 0, inside)
        b = q + np.random.default_rng(2).normal(0, 1e-3, q.shape)
        assert np.all(np.abs(prog.evaluate(b, entry, double=True) - v) <= np.linalg.norm(b - q, axis=1) * (1 + 1e-9))


def _truth_spheres(pts, scale, r, vary, seed):
    """The distance to every sphere of the cloud in a 7x7x7 block of cells, from the documented
    recipe: centre c + R + (1 - 2R) rand3(seed), radius r (1 - vary rand(seed + 3))."""
    best = brute_force_spheres(
        pts * scale, lambda q, t: q + r + (1 - 2 * r) * np.stack([np_rnd(t, seed + j) for j in range(3)], axis=1),
        lambda t: r * (1 - vary * np_rnd(t, seed + 3)))
    return best / scale


def test_sphere_cloud_never_exceeds_the_true_distance():
    prog = sdflang.load(WRAPPER)
    pts = np.random.default_rng(3).uniform(-2, 2, (4000, 3))
    got = prog.evaluate(pts, "cloud_spheres", double=True)
    truth = _truth_spheres(pts, 6.0, 0.2, 0.4, 0)
    assert np.all(got <= truth + 1e-12)
    assert np.mean(np.abs(got - truth) < 1e-12) > 0.5  # exact where the nearest particle is in reach


def test_cloud_volume_fraction():
    """Spheres of radius r k, k uniform in [1 - v, 1]: the solid fraction is 4/3 pi r^3 E[k^3]."""
    prog = sdflang.load(WRAPPER)
    pts = np.random.default_rng(4).uniform(-30, 30, (300000, 3))
    frac = float(np.mean(prog.evaluate(pts, "cloud_spheres", double=True) < 0))
    r, v = 0.2, 0.4
    ek3 = (1 - (1 - v) ** 4) / (4 * v)
    want = 4 / 3 * math.pi * r**3 * ek3
    assert abs(frac - want) < 4 * math.sqrt(want * (1 - want) / len(pts)), (frac, want)


@pytest.mark.parametrize("entry", ["cloud_spheres", "cloud_ellipsoids", "cloud_boxes", "cloud_round_boxes",
                                   "cloud_capsules", "cloud_superellipsoids"])
def test_every_cloud_has_a_sound_bound(entry):
    prog = sdflang.load(WRAPPER)
    L = analyze(prog, entry).lipschitz
    assert L is not None and math.isfinite(L)
    rng = np.random.default_rng(5)
    a = rng.uniform(-1, 1, (20000, 3))
    b = a + rng.normal(0, 2e-3, a.shape)
    fa, fb = prog.evaluate(a, entry, double=True), prog.evaluate(b, entry, double=True)
    slope = np.abs(fa - fb) / np.linalg.norm(a - b, axis=1)
    assert slope.max() <= L * (1 + 1e-6), (slope.max(), L)
    assert slope.max() > 0.5  # the sampling reaches particles
