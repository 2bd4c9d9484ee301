"""stdlib/mesoscale.sdf (seed Sec. 1.4, eq. 6-8): every function against an independent numpy
implementation of the filtered cell reduction, the example rewritten on the library, the
field never above the distance to the filtered particles, and the Lipschitz bound of every entry
of the wrapper (spec/conformance/programs/stdlib_mesoscale.sdf) against random pairs."""

from __future__ import annotations

import json
import math
from pathlib import Path

import numpy as np
import pytest
from conformance import np_hash3, np_rnd
from lipschitz_helpers import _check_pairs, _finite_difference_max, _pairs

import sdflang
from sdflang.cli import main
from sdflang.lipschitz import analyze

ROOT = Path(__file__).resolve().parent.parent
WRAPPER = ROOT / "spec/conformance/programs/stdlib_mesoscale.sdf"
A8 = np.array([[0.0, -0.5, -0.5], [-0.5, 1.0, -0.5], [-0.5, -0.5, 1.0]])
B8 = np.array([2.0, 0.0, 0.0])
AQ = np.array([[1.0, 0.25, 0.0], [0.25, -0.5, 0.125], [0.0, 0.125, 0.75]])
BQ = np.array([0.5, -1.0, 0.25])
UNBOUNDED = {"band_eq8"}  # a 0/1 indicator: it jumps


# --- an independent numpy implementation of eq. 6-8 ---------------------------------------------
def eq8(q):
    x, y, z = q[:, 0], q[:, 1], q[:, 2]
    return 2 * x + y * y + z * z - x * y - y * z - z * x


def quadric(q, A, b, c0):
    return np.einsum("ni,ij,nj->n", q, A, q) + q @ b + c0


def particle(x, q, size, seed):
    """d_q: the sphere of cell q (corner, integer coordinates), x in cell units."""
    t = np_hash3(q[:, 0], q[:, 1], q[:, 2])
    centre = q + 0.5 + (np.stack([np_rnd(t, seed + i) for i in range(3)], axis=1) - 0.5) * 0.4
    return np.linalg.norm(x - centre, axis=1) - min(size, 0.3) * (0.5 + 0.5 * np_rnd(t, seed + 3))


def surface(p, w, P, lo, hi, size, seed, f=None, h=None, clamp=True, block=1):
    """eq. 6-7: f + w min over the cells q_k of floor(x) + {-block..block}^3 with lo < P(q_k) < hi of
    d_qk(x), x = (p + h) / w; w/2 (plus f) where none passes. With clamp, also min with the reach
    (spec/language.md Sec. 7), as the language's min reduction does."""
    x = (p + (0.0 if h is None else h)) / w
    base = np.floor(x)
    best = np.full(len(x), np.inf)
    r = range(-block, block + 1)
    for dz in r:
        for dy in r:
            for dx in r:
                q = base + np.array([dx, dy, dz], dtype=float)
                v = P(q)
                ok = (v > lo) & (v < hi)
                best = np.where(ok, np.minimum(best, particle(x, q.astype(np.int64), size, seed)), best)
    if clamp:
        fr = x - base
        reach = np.min(np.minimum(fr + 1.0, 2.0 - fr), axis=1)
        best = np.minimum(np.minimum(best, reach), 0.5)
    return (0.0 if f is None else f) + w * best


@pytest.fixture(scope="module")
def prog():
    return sdflang.load(WRAPPER)


def _pts(n, lo=-1.0, hi=1.0, seed=0):
    return np.random.default_rng(seed).uniform(lo, hi, (n, 3))


def test_band_and_polynomials_match_their_formulas(prog):
    p = _pts(4000, -2.0, 2.0)
    q = np.clip(p, -1.0, 1.0)
    v = eq8(np.floor(p * 4.0))
    assert np.array_equal(prog.evaluate(p, entry="band_eq8", double=True), ((v > -1) & (v < 3)).astype(float))
    assert np.allclose(prog.evaluate(p, entry="eq8_clamped", double=True), eq8(q), rtol=1e-12, atol=1e-12)
    assert np.allclose(prog.evaluate(p, entry="quadric_clamped", double=True), quadric(q, AQ, BQ, -0.375),
                       rtol=1e-12, atol=1e-12)
    # eq. 8 is the quadric A8, B8: the library's two forms agree exactly at integer cells
    src = "import mesoscale;\nsdf a(p) = macro_eq8(floor(p));\nsdf b(p) = quadric(floor(p), mat3(0.0, -0.5, -0.5, -0.5, 1.0, -0.5, -0.5, -0.5, 1.0), vec3(2.0, 0.0, 0.0), 0.0);"
    two = sdflang.loads(src)
    big = _pts(4000, -300.0, 300.0, 1)
    for dbl in (True, False):
        assert np.array_equal(two.evaluate(big, entry="a", double=dbl), two.evaluate(big, entry="b", double=dbl))


def test_particles_match_their_formula(prog):
    p = _pts(3000)
    x = p * 5.0
    base = np.floor(x)
    best = np.full(len(x), np.inf)
    for d in np.stack(np.meshgrid([-1, 0, 1], [-1, 0, 1], [-1, 0, 1], indexing="ij"), -1).reshape(-1, 3):
        best = np.minimum(best, particle(x, (base + d).astype(np.int64), 0.25, 7))
    fr = x - base
    want = np.minimum(best, np.min(np.minimum(fr + 1.0, 2.0 - fr), axis=1)) / 5.0
    assert np.allclose(prog.evaluate(p, entry="particle_cells", double=True), want, rtol=1e-9, atol=1e-12)


SURFACES = {
    "surface_eq8": lambda p: surface(p, 0.1, eq8, -2.0, 2.0, 0.2, 0),
    "surface_shell": lambda p: surface(p, 0.08, lambda q: np.sum(q * q, axis=1), 64.0, 144.0, 0.26, 3),
    "surface_quadric": lambda p: surface(p, 0.125, lambda q: quadric(q, AQ, BQ, -0.375), -4.0, 4.0, 0.3, 11),
    "surface_warped": lambda p: surface(p, 0.1, eq8, -2.0, 2.0, 0.2, 5, f=0.02 * np.sin(3.0 * p[:, 0]),
                                        h=0.05 * np.sin(4.0 * p[:, [1, 2, 0]])),
}


@pytest.mark.parametrize("entry", sorted(SURFACES))
def test_surfaces_match_eq_6_to_8(prog, entry):
    p = np.concatenate([_pts(6000), _pts(500, -30.0, 30.0, 2)])
    got = prog.evaluate(p, entry=entry, double=True)
    want = SURFACES[entry](p)
    assert np.allclose(got, want, rtol=1e-9, atol=1e-12)
    # both regimes occur: particles (values below the fallback) and the fallback w/2
    assert (got < want.max()).mean() > 0.01


def test_the_example_is_the_library_call():
    ex = sdflang.load(ROOT / "examples/mesoscale.sdf")
    rng = np.random.default_rng(4)
    p = rng.uniform(-2, 2, (5000, 3))
    for params in ({}, {"w": 0.3, "lo": -5.0, "hi": 9.0, "size": 0.27}, {"w": 0.02, "lo": 10.0, "hi": 30.0, "size": 0.05}):
        merged = {"w": 0.1, "lo": -2.0, "hi": 2.0, "size": 0.2} | params
        want = surface(p, merged["w"], eq8, merged["lo"], merged["hi"], merged["size"], 0)
        got = ex.evaluate(p, params=params, double=True)
        assert np.allclose(got, want, rtol=1e-9, atol=1e-12)


@pytest.mark.parametrize("entry", ["surface_eq8", "surface_shell", "surface_quadric"])
def test_field_never_exceeds_the_distance_to_the_filtered_particles(prog, entry):
    """Without the clamps, over the 5x5x5 block (every farther particle is beyond the reach, 1.5 cells)."""
    w, P, lo, hi, size, seed = {
        "surface_eq8": (0.1, eq8, -2.0, 2.0, 0.2, 0),
        "surface_shell": (0.08, lambda q: np.sum(q * q, axis=1), 64.0, 144.0, 0.26, 3),
        "surface_quadric": (0.125, lambda q: quadric(q, AQ, BQ, -0.375), -4.0, 4.0, 0.3, 11),
    }[entry]
    p = _pts(30000, seed=5)
    truth = surface(p, w, P, lo, hi, size, seed, clamp=False, block=2)
    got = prog.evaluate(p, entry=entry, double=True)
    assert np.all(got <= truth + 1e-12)
    inside = truth < 0
    assert inside.any() and np.array_equal(got[inside] < 0, np.ones(inside.sum(), bool))
    assert np.array_equal(got < 0, truth < 0)


BOUNDS = {"eq8_clamped": 6.92820, "quadric_clamped": 4.53459, "particle_cells": 1.0, "surface_eq8": 1.0,
          "surface_shell": 1.0, "surface_quadric": 1.0, "surface_warped": 1.26}


@pytest.mark.parametrize("entry", sorted(BOUNDS))
def test_bound_is_finite_and_sound(prog, entry):
    L = analyze(prog, entry).lipschitz
    assert L == pytest.approx(BOUNDS[entry], rel=1e-5)
    rng = np.random.default_rng(21)
    a, b = _pairs(rng, 20000)  # random pairs in [-3, 3]^3: near (1e-3) and far
    _check_pairs(prog, entry, L, a, b)
    c = rng.uniform(-1.0, 1.0, (20000, 3))
    _check_pairs(prog, entry, L, c, c + rng.normal(0, 1e-4, c.shape))
    assert _finite_difference_max(prog, entry, c) <= L * (1 + 1e-4)


def test_check_json_gives_every_surface_a_finite_bound(capsys):
    assert main(["check", str(WRAPPER), "--json"]) == 0
    doc = json.loads(capsys.readouterr().out)
    names = {e["name"] for e in doc["entries"]}
    assert names == set(BOUNDS) | UNBOUNDED
    for e in doc["entries"]:
        if e["name"] in UNBOUNDED:
            assert e["lipschitz"] is None
        else:
            assert e["lipschitz"] is not None and math.isfinite(e["lipschitz"])
            assert e["lipschitz"] == pytest.approx(BOUNDS[e["name"]], rel=1e-5)
    # the example keeps its bound, over its whole param box too
    assert main(["check", str(ROOT / "examples/mesoscale.sdf"), "--json"]) == 0
    ex = json.loads(capsys.readouterr().out)
    assert ex["entries"][0]["lipschitz"] == pytest.approx(1.0, rel=1e-6)
