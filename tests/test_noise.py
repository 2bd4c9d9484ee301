"""stdlib/noise.sdf and the analysis it relies on: the noises against independent numpy
implementations of their documented recipes (over every lattice point or impulse in a block, not
the neighbourhoods), continuity where the neighbourhood changes, the static bounds against
difference quotients, and the compact-support rule for sum reductions (what it accepts and what
it refuses) with the univariate subdivision of repeated operands."""

from __future__ import annotations

import itertools
import math
from pathlib import Path

import numpy as np
import pytest
from conformance import np_hash3, np_rnd

import sdflang
from sdflang.lipschitz import analyze
from sdflang.parser import Source
from sdflang.program import load_source

ROOT = Path(__file__).resolve().parent.parent
WRAPPER = ROOT / "spec/conformance/programs/stdlib_noise.sdf"


def _fade(t):
    return t * t * t * (t * (t * 6 - 15) + 10)


def _lattice(x, body):
    """sum over every lattice point q of a 4x4x4 block around each point of body(q, x - q):
    enumerating more points than the 8 corners checks that the weight vanishes beyond them."""
    base = np.floor(x).astype(np.int64)
    total = np.zeros(len(x))
    for o in itertools.product(range(-1, 3), repeat=3):
        q = base + np.array(o)
        total += body(q, x - q)
    return total


def _weight(d):
    return np.prod(_fade(np.maximum(1 - np.abs(d), 0)), axis=1)


def _perlin(x, seed):
    def body(q, d):
        h = np_hash3(q[:, 0], q[:, 1], q[:, 2])
        g = np.stack([2 * np_rnd(h, seed + j) - 1 for j in range(3)], axis=1)
        return np.sum(g * d, axis=1) * _weight(d)
    return _lattice(x, body)


def _value(x, seed):
    def body(q, d):
        h = np_hash3(q[:, 0], q[:, 1], q[:, 2])
        return (2 * np_rnd(h, seed) - 1) * _weight(d)
    return _lattice(x, body)


def _sparse(x, R, seed):
    """Two impulses per cell at c + rand3(seed) and c + rand3(seed + 4) with weights
    2 rand(seed + 3) - 1 and 2 rand(seed + 7) - 1, kernel fade(max(1 - r / R, 0)); every impulse
    of a 5x5x5 block of cells."""
    base = np.floor(x).astype(np.int64)
    total = np.zeros(len(x))
    for o in itertools.product(range(-2, 3), repeat=3):
        q = base + np.array(o)
        h = np_hash3(q[:, 0], q[:, 1], q[:, 2])
        for s, w in ((seed, seed + 3), (seed + 4, seed + 7)):
            centre = q + np.stack([np_rnd(h, s + j) for j in range(3)], axis=1)
            r = np.linalg.norm(x - centre, axis=1)
            total += _fade(np.maximum(1 - r / R, 0)) * (2 * np_rnd(h, w) - 1)
    return total


@pytest.fixture(scope="module")
def prog():
    return sdflang.load(WRAPPER)


def test_noises_match_their_recipes(prog):
    p = np.random.default_rng(11).uniform(-2, 2, (3000, 3))
    ev = lambda e, params=None: prog.evaluate(p, e, params=params, double=True)  # noqa: E731
    np.testing.assert_allclose(ev("perlin_field"), _perlin(p * 3, 0) / 3, atol=1e-12)
    np.testing.assert_allclose(ev("perlin_seeded"), _perlin(p * 2.5 + [0.3, -1.7, 4.1], 6) / 2.5, atol=1e-12)
    np.testing.assert_allclose(ev("value_field"), _value(p * 3, 3) / 3, atol=1e-12)
    np.testing.assert_allclose(ev("sparse_field"), _sparse(p * 3, 0.45, 0) / 3, atol=1e-12)
    np.testing.assert_allclose(ev("sparse_wide"), _sparse(p * 2, 0.9, 9) / 2, atol=1e-12)
    np.testing.assert_allclose(ev("weight_field"), _weight(p * 0.8), atol=1e-12)
    d = p - [0.1, -0.2, 0.05]
    np.testing.assert_allclose(ev("kernel_bump"), _fade(np.maximum(1 - np.linalg.norm(d, axis=1) / 0.7, 0)),
                               atol=1e-12)
    fb = sum(0.5**k * _perlin(p * 3 * 2.0**k, 3 * k) for k in range(4)) / 3
    np.testing.assert_allclose(ev("fbm_field"), fb, atol=1e-12)
    for n in (1, 2, 5, 6):
        fb = sum(0.55**k * _perlin(p * 2 * 1.9**k, 3 + 3 * k) for k in range(n)) / 2
        np.testing.assert_allclose(ev("fbm_param", {"octaves": float(n)}), fb, atol=1e-12)
    amp = 0.05
    warp = p + amp * np.stack([_perlin(p * 3, s) for s in (0, 3, 6)], axis=1)
    np.testing.assert_allclose(ev("noisy_sphere"), np.linalg.norm(warp, axis=1) - 0.6, atol=1e-12)


def test_lattice_noises_at_lattice_points(prog):
    q = np.random.default_rng(12).integers(-20, 20, (500, 3)).astype(float)
    # gradient noise vanishes at the lattice points; value noise takes the lattice point's value
    assert np.all(np.abs(prog.evaluate(q / 3.0, "perlin_field", double=True)) < 1e-12)
    h = np_hash3(q[:, 0].astype(np.int64), q[:, 1].astype(np.int64), q[:, 2].astype(np.int64))
    np.testing.assert_allclose(prog.evaluate(q / 3.0, "value_field", double=True), (2 * np_rnd(h, 3) - 1) / 3,
                               atol=1e-12)


def test_noise_statistics(prog):
    p = np.random.default_rng(13).uniform(-30, 30, (200000, 3))
    for entry, lo, hi in (("perlin_field", -1, 1), ("value_field", -1, 1)):
        v = prog.evaluate(p, entry, double=True) * 3.0
        assert lo <= v.min() and v.max() <= hi
        assert abs(v.mean()) < 0.01 and 0.05 < v.std() < 0.6, (entry, v.mean(), v.std())
    # sparse convolution: the mean of the kernel times a zero-mean weight is 0; the variance is
    # 2 impulses per unit volume times E[w^2] = 1/3 times the integral of the kernel squared
    v = prog.evaluate(p, "sparse_field", double=True) * 3.0
    r = np.linspace(0, 0.45, 200001)
    k2 = np.trapezoid(_fade(1 - r / 0.45) ** 2 * 4 * np.pi * r * r, r)
    assert abs(v.mean()) < 0.01
    assert abs(v.var() / (2 * k2 / 3) - 1) < 0.05, (v.var(), 2 * k2 / 3)
    # neighbouring cells are uncorrelated: value noise at lattice points one cell apart
    q = np.random.default_rng(14).integers(-10**6, 10**6, (100000, 3))
    a = prog.evaluate(q / 3.0, "value_field", double=True)
    for axis in range(3):
        b = prog.evaluate((q + np.eye(3, dtype=np.int64)[axis]) / 3.0, "value_field", double=True)
        assert abs(np.corrcoef(a, b)[0, 1]) < 0.02


@pytest.mark.parametrize("entry", ["perlin_field", "value_field", "sparse_field", "sparse_wide", "fbm_field",
                                   "noisy_sphere", "fade_curve", "kernel_bump", "weight_field"])
def test_noise_bounds_hold(prog, entry):
    L = analyze(prog, entry).lipschitz
    assert L is not None and math.isfinite(L)
    rng = np.random.default_rng(15)
    a = rng.uniform(-2, 2, (100000, 3))
    for scale in (1e-4, 1e-2, 0.3):
        b = a + rng.normal(0, scale, a.shape)
        fa, fb = prog.evaluate(a, entry, double=True), prog.evaluate(b, entry, double=True)
        assert np.all(np.abs(fa - fb) <= L * np.linalg.norm(a - b, axis=1) * (1 + 1e-6) + 1e-12)


def test_sum_reductions_are_continuous_where_the_neighbourhood_changes(prog):
    """Points just either side of the planes where cells2(x + 0.5) (integers) and cells3 (integers)
    change their cells: the values agree to the bound times the distance."""
    rng = np.random.default_rng(16)
    for entry, freq in (("perlin_field", 3.0), ("value_field", 3.0), ("sparse_field", 3.0)):
        L = analyze(prog, entry).lipschitz
        x = rng.uniform(-5, 5, (20000, 3))
        axis = rng.integers(0, 3, len(x))
        x[np.arange(len(x)), axis] = np.round(x[np.arange(len(x)), axis])
        eps = 1e-9
        lo, hi = x.copy(), x.copy()
        lo[np.arange(len(x)), axis] -= eps
        hi[np.arange(len(x)), axis] += eps
        d = prog.evaluate(hi / freq, entry, double=True) - prog.evaluate(lo / freq, entry, double=True)
        assert np.all(np.abs(d) <= L * 2 * eps / freq * 1.01 + 1e-13), entry


def _bound(text: str):
    prog = load_source(Source("<test>", text))
    return analyze(prog, prog.entries[0].name)


TENT = "max(1.0 - abs(x.{a} - c.cell.{a}), 0.0)"


def _tents(width: float = 1.0, shift: str = "0.5") -> str:
    t = " * ".join(f"max({width} - abs(x.{a} - c.cell.{a}), 0.0)" for a in "xyz")
    return f"sdf f(p) {{ let x = p * 2.0; sum c in cells2(x + {shift}) {{ {t} }} }}"


def test_compact_support_rule_accepts_windows_inside_the_neighbourhood():
    # the tents at the lattice points sum to 1 everywhere: a bound exists, and it is sound
    b = _bound(_tents())
    assert b.lipschitz is not None
    assert "vanishes outside the neighbourhood's window" in b.nodes[max(
        k for k, v in b.nodes.items() if v.rule.startswith("sum over cells2"))].rule
    # a filter on cell quantities keeps it (the filtered cells add 0 on both sides)
    text = _tents().replace("sum c in cells2(x + 0.5)", "sum c in cells2(x + 0.5) where c.hash % 3u != 0u")
    assert _bound(text).lipschitz is not None
    # balls of radius R around jittered centres in cells3: the support reaches [-R, 1 + R]
    ball = ("param R: float = 0.5 in [0.1, 1.0];\n"
            "sdf f(p) = sum c in cells3(p) { max(1.0 - length(p - c.cell - c.rand3(0)) / R, 0.0) };")
    prog = load_source(Source("<test>", ball))
    assert analyze(prog, "f").lipschitz is not None
    assert analyze(prog, "f", over_ranges=True).lipschitz is not None


@pytest.mark.parametrize("text, why", [
    (_tents(width=1.2), "leaves [-0.5, 1.5]"),                              # reaches past the window
    (_tents(shift="0.2"), "leaves [-0.5, 1.5]"),                            # the window off-centre
    ("sdf f(p) = sum c in cells2(p) { length(p - c.cell) };", "leaves [-0.5, 1.5]"),  # no window at all
    ("sdf f(p) = sum c in cells3(p) { max(1.0 - length(p - c.cell - c.rand3(0)) / 1.1, 0.0) };", "leaves [-1, 2]"),
    # a filter that depends on the point jumps on its own
    (_tents().replace("cells2(x + 0.5)", "cells2(x + 0.5) where x.x > 0.3"), "a comparison"),
])
def test_compact_support_rule_refuses_what_it_cannot_show(text, why):
    b = _bound(text)
    assert b.lipschitz is None and why in b.reason


def test_refused_supports_really_jump():
    """The refusals are not over-cautious: 1.2-wide tents with random heights jump where the
    cells change (at the integers of x = 2 p)."""
    text = _tents(width=1.2).replace("{ max(", "{ c.rand(0) * max(", 1)
    prog = load_source(Source("<test>", text))
    x = np.array([[1.0 - 1e-9, 0.1, 0.3], [1.0 + 1e-9, 0.1, 0.3]]) / 2.0
    v = prog.evaluate(x, "f", double=True)
    assert abs(v[1] - v[0]) > 1e-3


def test_overlap_count_of_supports():
    """At most ceil(width) supports overlap per axis: radius <= 0.5 in cells3 counts 8 cells, not 27."""
    small = _bound("sdf f(p) = sum c in cells3(p) { max(1.0 - length(p - c.cell - c.rand3(0)) / 0.5, 0.0) };")
    big = _bound("sdf f(p) = sum c in cells3(p) { max(1.0 - length(p - c.cell - c.rand3(0)) / 0.9, 0.0) };")
    rule = lambda b: next(v.rule for v in b.nodes.values() if v.rule.startswith("sum over cells3"))  # noqa: E731
    assert "8 times" in rule(small) and "27 times" in rule(big)
    # the bump has slope 1 / R: 8 / 0.5 = 16 and 27 / 0.9 = 30
    assert small.lipschitz == pytest.approx(16.0, rel=1e-6)
    assert big.lipschitz == pytest.approx(30.0, rel=1e-6)


def test_repeated_operands_are_subdivided():
    """fade(t) over t in [0, 1]: plain intervals give [-5, 10] and slope 51; subdivision gets close
    to the true [0, 1] and 1.875."""
    b = _bound("sdf f(p) { let t = clamp(p.x, 0.0, 1.0); t * t * t * (t * (t * 6.0 - 15.0) + 10.0) }")
    root = b.nodes[b.root]
    assert -0.05 <= root.range.lo <= 0.0 and 1.0 <= root.range.hi <= 1.05
    assert 1.875 <= b.lipschitz <= 1.875 * 1.3  # 2.39
    # x * x is a square
    sq = _bound("sdf f(p) = p.x * p.x;")
    assert sq.nodes[sq.root].range.lo == 0.0


@pytest.mark.parametrize("seed", range(12))
def test_subdivided_polynomials_stay_sound(seed):
    """Random polynomials in one clamped variable: the range contains every sampled value and the
    bound is at least every sampled slope."""
    rng = np.random.default_rng(100 + seed)
    coeffs = [float(c) for c in rng.uniform(-8, 8, rng.integers(2, 7))]
    lo, hi = sorted(float(c) for c in rng.uniform(-2, 2, 2))
    expr = " + ".join([f"{coeffs[0]!r}"] + [f"({c!r}) * " + " * ".join(["t"] * (k + 1))
                                              for k, c in enumerate(coeffs[1:])])
    text = f"sdf f(p) {{ let t = clamp(p.x * 1.5, {lo!r}, {hi!r}); {expr} }}"
    prog = load_source(Source("<test>", text))
    b = analyze(prog, "f")
    x = np.zeros((200001, 3))
    x[:, 0] = np.linspace(lo / 1.5 - 0.1, hi / 1.5 + 0.1, len(x))
    v = prog.evaluate(x, "f", double=True)
    root = b.nodes[b.root]
    assert root.range.lo - 1e-9 <= v.min() and v.max() <= root.range.hi + 1e-9
    slope = np.abs(np.diff(v)) / np.diff(x[:, 0])
    assert slope.max() <= b.lipschitz * (1 + 1e-6)


def test_fig4_noise_pile_against_its_recipe():
    """examples/figures/noise_pile.sdf: the lookup point of eq. 10 computed independently, then the
    field never exceeds the distance (in lookup space) to the nearest kept grain, equals it where
    that grain is within the reduction's reach, and the bound holds on random pairs."""
    fig = sdflang.load(ROOT / "examples/figures/noise_pile.sdf")
    cells, r, level, freq = 4.0, 0.38, 0.12, 6.0
    B = np.array([1.0, 0.5, 0.5])
    p = np.random.default_rng(17).uniform(-1.3, 1.3, (3000, 3))
    th = math.radians(15.0)
    rot = np.stack([p[:, 0] * math.cos(th) + p[:, 2] * math.sin(th), p[:, 1],
                    -p[:, 0] * math.sin(th) + p[:, 2] * math.cos(th)], axis=1)
    control = np.clip((p[:, 0] + B[0]) / (2 * B[0]), 0, 1)
    noise = np.stack([_sparse(p * freq, 0.45, s) for s in (0, 8, 16)], axis=1)
    q = (rot + level * control[:, None] * noise) * cells
    centres = np.array([c for c in itertools.product(*(np.arange(-b * cells, b * cells) for b in B))]) + 0.5
    assert len(centres) == 8 * 4 * 4
    dist = np.linalg.norm(q[:, None, :] - centres[None], axis=2).min(axis=1) - r
    reach = np.min(1 - np.abs(q - np.floor(q + 0.5)), axis=1)
    got = fig.evaluate(p, "noise_pile", double=True) * cells
    assert np.all(got <= dist + 1e-9)
    near = dist + r < reach
    assert near.sum() > 300
    np.testing.assert_allclose(got[near], dist[near], atol=1e-9)
    # undeformed: the same with no noise
    q0 = rot * cells
    d0 = np.linalg.norm(q0[:, None, :] - centres[None], axis=2).min(axis=1) - r
    got0 = fig.evaluate(p, "lattice_only", double=True) * cells
    assert np.all(got0 <= d0 + 1e-9)
    L = analyze(fig, "noise_pile").lipschitz
    b = p + np.random.default_rng(18).normal(0, 1e-3, p.shape)
    assert np.all(np.abs(fig.evaluate(b, "noise_pile", double=True) - got / cells)
                  <= L * np.linalg.norm(b - p, axis=1) * (1 + 1e-6))


def test_cells_evaluated_together_tighten_sums_soundly():
    """A sum of tents with random heights (trilinear interpolation of values in [0, 1)) has slope
    at most sqrt(3); evaluating the cells together over pieces of the cell must stay above every
    sampled slope and beat the count-times-body bound (8 times the body's)."""
    text = _tents().replace("{ max(", "{ c.rand(0) * max(", 1)
    prog = load_source(Source("<test>", text))
    b = analyze(prog, "f")
    rng = np.random.default_rng(19)
    a = rng.uniform(-3, 3, (100000, 3))
    c = a + rng.normal(0, 1e-4, a.shape)
    slope = np.abs(prog.evaluate(a, "f", double=True) - prog.evaluate(c, "f", double=True)) / np.linalg.norm(a - c, axis=1)
    assert slope.max() <= b.lipschitz
    # 8 cells times the body's bound over the whole window gives 27.7 (x = 2 p); together: 7.79
    assert b.lipschitz < 8.0
    assert 1.5 < slope.max()
    # gradient noise: the plain rule gave 117.6
    assert analyze(sdflang.load(WRAPPER), "perlin_field").lipschitz < 45


# Two kernels per cell, the same function of random numbers with other seeds, used alike (k1 * k1,
# k2 * k2: one class each way) and not (k1 * k2 is not k1 * k1, although k1 and k2 share a class);
# and a second reduction that differs from the first only in its seeds.
TWINS = """
fn k(d: vec3) -> float = max(1.0 - length(d) / 0.45, 0.0);
fn cells(x: vec3, s: int) -> float = sum c in cells2(x) {
    let k1 = k(x - c.cell - c.rand3(s));
    let k2 = k(x - c.cell - c.rand3(s + 4));
    k1 * k1 * (c.rand(s + 8) - 0.5) + k2 * k2 * (c.rand(s + 9) - 0.5) + 0.5 * k1 * k2
};
sdf twins(p) = cells(p * 2.0, 0) + 0.5 * cells(p * 2.0, 16);
"""


@pytest.mark.parametrize("path,entry", [(WRAPPER, e) for e in ("perlin_field", "value_field", "fbm_field",
                                                                 "noisy_sphere", "sparse_wide")]
                         + [(ROOT / "examples/figures/noise_pile.sdf", "noise_pile"), (None, "twins")])
def test_shared_projections_give_the_bound_of_every_box_evaluated(path, entry, monkeypatch):
    """The cell-by-cell evaluation reuses a body node's bound between the boxes that agree on the
    axes it depends on, or that give its operands the same bounds, and between nodes of one class
    (the same function of inputs with the same bounds: two kernels that differ in their seeds, or
    two reductions); evaluating every node in every box must give the same bound, to the bit."""
    from sdflang import lipschitz

    prog = sdflang.load(path) if path is not None else load_source(Source("<twins>", TWINS))
    lipschitz.clear_caches()
    shared = analyze(prog, entry)
    monkeypatch.setattr(lipschitz.pieces, "SUBWIN_SHARE", False)
    lipschitz.clear_caches()
    every = analyze(prog, entry)
    assert shared.lipschitz == every.lipschitz
    assert shared.gradient_bound == every.gradient_bound
    assert shared.structural_bound == every.structural_bound
    assert shared.work < every.work  # (the sharing happened: fewer node evaluations)


@pytest.mark.parametrize("path,entry", [(WRAPPER, "perlin_field"), (WRAPPER, "sparse_field"), (WRAPPER, "fade_curve"),
                                        (ROOT / "examples/figures/rock_pile.sdf", "rock_pile_twisted")])
def test_pieces_in_arrays_match_the_scalar_subdivision(path, entry, monkeypatch):
    """The univariate subdivision evaluates its pieces in arrays where it can; the scalar path,
    piece by piece through the analysis's own rules, must give the same bounds (to rounding)."""
    from sdflang import lipschitz

    prog = sdflang.load(path)
    used = []
    arrays = lipschitz.Analysis._subdivide_arrays

    def counted(self, *args):
        out = arrays(self, *args)
        used.append(out is not None)
        return out

    monkeypatch.setattr(lipschitz.Analysis, "_subdivide_arrays", counted)
    lipschitz.SUBDIVIDED.clear()
    fast = analyze(prog, entry)
    assert any(used)
    monkeypatch.setattr(lipschitz.subdivide, "VECTOR_PIECES", False)
    lipschitz.SUBDIVIDED.clear()
    slow = analyze(prog, entry)
    lipschitz.SUBDIVIDED.clear()
    assert fast.gradient_bound == pytest.approx(slow.gradient_bound, rel=1e-12)
    assert fast.structural_bound == pytest.approx(slow.structural_bound, rel=1e-12)
    assert fast.lipschitz == pytest.approx(slow.lipschitz, rel=1e-12)
