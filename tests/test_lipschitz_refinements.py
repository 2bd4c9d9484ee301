"""The refinements of the static Lipschitz bounds beyond the angle searches: sums split into operands
refined apart, selects on param conditions, sums of functions of linear forms and periodic
sub-expressions, min(c, X) with X's slope only where X < c, and the same function of its angles
searched once; each exact or within a known factor where the true value is known, and sound."""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import pytest
from lipschitz_helpers import _check_pairs, _pairs

import sdflang
from sdflang import lipschitz
from sdflang.ir import Op
from sdflang.lipschitz import analyze

ROOT = Path(__file__).resolve().parent.parent


# --- sums split into operands refined apart -----------------------------------------------------
def _fibers_branch_sup(rotated: bool, rng) -> float:
    """sup |grad| of a branch of fibers_2d's h (eta = 1), from its gradient written out by hand,
    over its angles taken as independent (they are dense on the torus: sqrt 2 and the rounding
    residue of cos - sin at pi / 4 are irrational multiples), by sampling then Nelder-Mead."""
    from scipy.optimize import minimize

    def du(x0, x1, x2):
        s = np.sin(x0) * np.cos(x1) + np.sin(x1) * np.cos(x2) + np.sin(x2) * np.cos(x0)
        return (2 * s * (np.cos(x0) * np.cos(x1) - np.sin(x2) * np.sin(x0)),
                2 * s * (np.cos(x1) * np.cos(x2) - np.sin(x0) * np.sin(x1)),
                2 * s * (np.cos(x2) * np.cos(x0) - np.sin(x1) * np.sin(x2)))

    def sq(v):  # |grad|^2; the rotation leaves |grad u(T x)| and the y component alone
        a, b, c, e, w = v
        g0, g1, g2 = du(a, b, c)
        if rotated:  # u(T d) with T d = (sqrt 2 y, y, w)
            h0, h1, _ = du(e, b, w)
            extra = math.sqrt(2.0) * h0 + h1
        else:  # u(y, y, y)
            h0, h1, h2 = du(b, b, b)
            extra = h0 + h1 + h2
        return g0 * g0 + g2 * g2 + (g1 + extra) ** 2

    x = rng.uniform(0, 2 * np.pi, (400000, 5))
    vals = sq(x.T)
    best = 0.0
    for x0 in x[np.argsort(vals)[-10:]]:
        r = minimize(lambda v: -sq(v), x0, method="Nelder-Mead", options={"xatol": 1e-10, "fatol": 1e-12})
        best = max(best, -r.fun)
    return math.sqrt(best)


def test_sums_of_searched_operands_bound_fibers_within_1_5x():
    """fibers_2d is the min of two sums of squared gyroids, one rotated (6 angles, beyond the
    search). Each sum is bounded by the sum of its operands' bounds, each searched by its own
    symmetries: 33.5 became 8.98, within 1.5x of sup |grad| = 6.371 (the unrotated branch's)."""
    prog = sdflang.load(ROOT / "examples/dataset/fibers_2d.sdf")
    rng = np.random.default_rng(11)
    true = max(_fibers_branch_sup(False, rng), _fibers_branch_sup(True, rng))  # eta cancels
    assert true == pytest.approx(6.3711, abs=1e-3)
    b = analyze(prog)
    assert true <= b.lipschitz <= 1.5 * true
    assert sum(how == lipschitz.SPLIT_HOW for _, _, how in b.refinements) == 2


@pytest.mark.parametrize("source", [
    # four angles in one sum: the whole is beyond the symmetric search, each operand is not
    "sdf s(p) = sin(3.0 * p.x) * cos(2.0 * p.y) + sin(p.z + p.y) * cos(5.0 * p.x - p.z);",
    "sdf s(p) = (sin(p.x) * cos(p.y) + sin(p.y) * cos(p.z)) * (sin(p.x) * cos(p.y) + sin(p.y) * cos(p.z))"
    " - 2.0 * sin(1.5 * p.z - p.x) * sin(0.5 * p.y + p.x);",
])
def test_split_sums_are_sound(source):
    prog = sdflang.loads(source)
    b = analyze(prog)
    assert any(how == lipschitz.SPLIT_HOW for _, _, how in b.refinements)
    rng = np.random.default_rng(12)
    _check_pairs(prog, None, b.lipschitz, *_pairs(rng, 20000))
    # against the largest slope sampled: sound and not loose beyond the triangle inequality's 2x
    a = rng.uniform(-4, 4, (200000, 3))
    d = rng.normal(0, 1, a.shape)
    d /= np.linalg.norm(d, axis=1, keepdims=True)
    slope = np.abs(prog.evaluate(a + 1e-6 * d, double=True) - prog.evaluate(a - 1e-6 * d, double=True)) / 2e-6
    assert slope.max() <= b.lipschitz <= 2.5 * slope.max()


# --- conditions of params: the select is its branch -----------------------------------------------
@pytest.mark.parametrize("k,want", [(2.0, 1.0), (3.0, 3.0), (6.0, 1.0), (7.0, 3.0)])
def test_select_on_a_param_condition_takes_its_branch(k, want):
    """Integer and bool ops of single values are folded to their value (by the reference
    evaluator's ops), so a select whose condition depends on params only is its branch: the bound
    is that branch's, not the larger of both."""
    src = ("param k: float = 2.0 in [0.0, 9.0];\n"
           "sdf s(p) = (int(k) & 1) != 0 ? 3.0 * p.x : p.x;\n"
           "sdf t(p) = ((int(k) << 2) ^ 5) == 13 ? 1.0 * p.y : 4.0 * p.y;")
    prog = sdflang.loads(src)
    assert analyze(prog, "s", params={"k": k}).lipschitz == pytest.approx(want)
    n = int(k)
    assert analyze(prog, "t", params={"k": k}).lipschitz == pytest.approx(1.0 if ((n << 2) ^ 5) == 13 else 4.0)
    # over the declared range the condition is not one value: both branches count
    assert lipschitz.analyze(prog, "s", over_ranges=True).lipschitz == pytest.approx(3.0)


def test_power_selected_by_a_param_is_bounded_as_that_power():
    """stdlib trig_pow picks t^k by the bits of int(k): at k = 2 it is t^2 with t = 0.9 cos(2 x +
    phase), whose slope is at most 0.81 * 2 |sin(2 (2 x + phase))| = 1.62. The selects are its
    branches, so the product rule gives 2 * 0.9 * 1.8 = 3.24 (it was 10.5, every power's hull),
    and the angle refinement, which sees through them too, nearly 1.62."""
    prog = sdflang.load(ROOT / "spec/conformance/programs/stdlib_trig.sdf")
    b = analyze(prog, "pow_param")
    assert 1.62 <= b.lipschitz <= 1.05 * 1.62
    assert b.structural_bound == pytest.approx(3.24, rel=1e-6)


# --- sums of functions of linear forms; periodic sub-expressions ------------------------------------
def test_two_waves_in_different_directions_get_the_longer_diagonal():
    """sin(u . p) + sin(v . p) has gradient cos(a) u + cos(b) v, and a = u . p, b = v . p take every
    pair of values (u, v independent), so sup |grad| = max(|u + v|, |u - v|) = sqrt(2 + 2 |u . v|)
    for unit u, v. The gradient intervals give the corner of the box, sqrt(sum_j (|u_j| + |v_j|)^2)."""
    for u, v, uv in [((0.6, 0.8, 0.0), (0.8, -0.6, 0.0), 0.0), ((0.6, 0.8, 0.0), (0.28, -0.96, 0.0), -0.6)]:
        prog = sdflang.loads(f"sdf s(p) = sin(dot(vec3{u}, p)) + sin(dot(vec3{v}, p) + 0.3);")
        b = analyze(prog)
        want = math.sqrt(2.0 + 2.0 * abs(uv))
        assert want <= b.lipschitz <= want * (1 + 1e-8)
        corner = math.hypot(*(abs(a) + abs(c) for a, c in zip(u, v)))
        assert corner > 1.09 * want  # (what intervals alone say)
        assert f"refinement: |grad| <= {want:.6g} by the directions of its terms" in b.explain()


def test_zonotope_of_many_directions_holds_every_slope():
    """Random sums of waves, of a two-harmonic periodic profile, of atan ramps (each a function of
    one linear form) and of a product of two axes (no direction: its gradient's box is added), with
    random weights: every difference quotient stays below the bound, which is never looser than
    the plain gradient intervals."""
    rng = np.random.default_rng(21)
    prelude = "fn h(t: float) -> float = sin(t) + 0.5 * sin(2.0 * t + 0.7);\n"
    used = 0
    for _ in range(25):
        terms = []
        for _ in range(rng.integers(2, 8)):
            u = rng.normal(size=3)
            lin = f"dot(vec3({u[0]:.4f}, {u[1]:.4f}, {u[2]:.4f}), p) + {rng.uniform(-2, 2):.3f}"
            kind = rng.integers(4)
            w = f"{rng.uniform(-2, 2):.3f}"
            terms.append([f"{w} * sin({lin})", f"{w} * h({lin})", f"{w} * atan({lin})",
                          f"{w} * sin(p.x) * cos(p.y)"][kind])
        prog = sdflang.loads(prelude + f"sdf s(p) = {' + '.join(terms)};")
        b = analyze(prog)
        assert b.lipschitz is not None
        assert b.lipschitz <= b.nodes[b.root].grad_bound * (1 + 1e-9)
        used += any(how == lipschitz.RIDGE_HOW for _, _, how in b.refinements)
        _check_pairs(prog, None, b.lipschitz, *_pairs(rng, 400))
    assert used >= 10  # the rule decided the bound in many of them (13 of 25)


def test_periodic_sub_expression_is_subdivided_over_one_period():
    """sin(3 x) + 0.5 sin(6 x + 1) is 2 pi / 3-periodic: its largest slope max |3 cos 3x + 3 cos(6x + 1)|
    comes from dense sampling of one period, and the subdivision over one period gets within 2% of it
    (intervals, or angles taken as independent, give 3 + 3 = 6)."""
    b = analyze(sdflang.loads("sdf s(p) = sin(3.0 * p.x) + 0.5 * sin(6.0 * p.x + 1.0);"))
    x = np.linspace(0.0, 2.0 * math.pi / 3.0, 2_000_001)
    true = float(np.max(np.abs(3.0 * np.cos(3.0 * x) + 3.0 * np.cos(6.0 * x + 1.0))))
    assert true < 5.8
    assert true <= b.lipschitz <= 1.02 * true
    assert "subdivided over 128 pieces of one period of an operand" in b.explain()


@pytest.mark.parametrize("k", ["6.0000001", "5.9", "6.1 * 1.0"])
def test_frequencies_without_an_integer_ratio_are_not_taken_as_periodic(k):
    """With 3 and a second frequency that is not an exact integer multiple of it, the two phases
    come arbitrarily close to any pair far out, so the slope reaches 3 + 0.5 k: no period may be
    assumed (the ratio is checked in exact rationals of the float constants)."""
    b = analyze(sdflang.loads(f"sdf s(p) = sin(3.0 * p.x) + 0.5 * sin({k} * p.x + 1.0);"))
    kk = eval(k)  # noqa: S307 - the test's own constant expression
    assert b.lipschitz >= (3.0 + 0.5 * kk) * (1 - 1e-9)
    assert "one period" not in b.explain()


def test_octave_forms_are_bounded_by_their_directions():
    """stdlib octave matrices: nine octave entries, each a sum of harmonics (lacunarity 2: periodic)
    of its own direction's linear form; the matrix forms are weighted sums of the nine. Their slopes
    found numerically (bench/lipschitz.py, up to [-100, 100]^3: 1.54 and 3.05) are within 1.2x."""
    prog = sdflang.load(ROOT / "spec/conformance/programs/stdlib_trig.sdf")
    assert 1.5389 <= analyze(prog, "octave_range_form").lipschitz <= 1.2 * 1.5389
    assert 3.0481 <= analyze(prog, "octave_matrix_form").lipschitz <= 1.2 * 3.0481


def test_zonotope_with_more_directions_than_enumerated_boxes_the_smallest():
    """16 waves: the 9 largest generators are enumerated, the others go into their bounding box
    (a superset), so the bound still holds every slope, and stays below the intervals' box corner."""
    rng = np.random.default_rng(5)
    assert lipschitz.RIDGE_GENERATORS - 3 < 16
    terms = []
    for _ in range(16):
        u = rng.normal(size=3)
        terms.append(f"{rng.uniform(0.2, 1.0):.3f} * sin(dot(vec3({u[0]:.4f}, {u[1]:.4f}, {u[2]:.4f}), p))")
    prog = sdflang.loads(f"sdf s(p) = {' + '.join(terms)};")
    b = analyze(prog)
    assert any(how == lipschitz.RIDGE_HOW for _, _, how in b.refinements)
    assert b.lipschitz < 0.95 * b.nodes[b.root].grad_bound
    _check_pairs(prog, None, b.lipschitz, *_pairs(rng, 2000))


# --- min(c, X): X's slope only where X < c ------------------------------------------------------------
@pytest.mark.parametrize("src", ["sdf s(p) = min(0.04, sin(p.x) * sin(p.x));",
                                 "sdf s(p) = max(-0.04, -(sin(p.x) * sin(p.x)));"])
def test_min_with_a_constant_has_the_slope_of_its_operand_only_below_it(src):
    """min(0.04, sin^2 x) follows sin^2 x only where |sin x| < 0.2, where the slope |sin 2x| is at
    most 2 * 0.2 * sqrt(1 - 0.04) = 0.392 (at |sin x| = 0.2); the rule bounds it by 2 * 0.2 * 1 (the
    square's root narrowed to [-0.2, 0.2] times its slope). Unconditioned, the slope is 1."""
    b = analyze(sdflang.loads(src))
    assert 2 * 0.2 * math.sqrt(1 - 0.04) <= b.lipschitz <= 0.4 * (1 + 1e-8)
    assert "where its varying operand is" in b.explain()


def test_product_under_a_min_is_split_into_cases_of_one_factor():
    """min(0.05, u^2 v^2), u = sin x, v = sin y: only the product is bounded by the condition, so one
    factor is split into geometric pieces, each of which bounds the other. The true slope, from a
    dense grid of the (x, y) period where u^2 v^2 < 0.05, is within the bound, which is far below the
    unconditioned 2."""
    b = analyze(sdflang.loads("sdf s(p) { let u = sin(p.x); let v = sin(p.y); min(0.05, u * u * (v * v)) }"))
    t = np.linspace(0.0, 2.0 * math.pi, 3001)
    x, y = np.meshgrid(t, t, indexing="ij")
    u, v = np.sin(x), np.sin(y)
    slope = np.hypot(2 * u * np.cos(x) * v * v, 2 * v * np.cos(y) * u * u)
    true = float(np.max(slope[u * u * v * v < 0.05]))
    assert true <= b.lipschitz <= 2.0 * true
    assert b.lipschitz < 0.5 * 2.0
    assert f"over {lipschitz.COND_PIECES} cases" in b.explain()


@pytest.mark.parametrize("c", [0.04, 0.2])
def test_sum_under_a_min_is_split_into_cases_of_one_summand(c):
    """min(c, u^2 + v^2), u = sin x, v = sin y: where the sum is below c, u^2 = a and v^2 < c - a,
    so the squares' slopes are at most 2 sqrt(a) and 2 sqrt(c - a): 2 sqrt(2 c) at most, at
    a = c / 2 (the cases of a find it within their spacing), where each summand taken at c alone
    gives 4 sqrt(c). The true slope, from a dense grid of the (x, y) period, is within."""
    b = analyze(sdflang.loads(f"sdf s(p) {{ let u = sin(p.x); let v = sin(p.y); min({c}, u * u + v * v) }}"))
    t = np.linspace(0.0, 2.0 * math.pi, 2001)
    x, y = np.meshgrid(t, t, indexing="ij")
    u, v = np.sin(x), np.sin(y)
    true = float(np.max(np.hypot(np.sin(2 * x), np.sin(2 * y))[u * u + v * v < c]))
    assert true <= b.lipschitz <= 1.05 * 2.0 * math.sqrt(2.0 * c)
    assert b.lipschitz < 0.75 * 4.0 * math.sqrt(c)
    assert f"over {lipschitz.SUM_PIECES} cases" in b.explain()


def test_porous_28d_is_bounded_where_its_sum_is_below_epsilon():
    """porous_28d = min(eps, nu1 + w nu3) / eta: only where the sum is below eps = 0.1 does it vary,
    so each squared sum's root is at most sqrt(eps) there, and w nu3 < eps bounds one factor in each
    case of the other; nu3's trigonometric sum has range [-1.5, 1.5], found by a search over its
    angles (intervals say [-3, 3]); and nu1 < a, w nu3 < eps - a in each case of nu1. Its largest
    slope found (bench/lipschitz.py's search, 4 seeds): 15.85."""
    b = analyze(sdflang.load(ROOT / "examples/dataset/porous_28d.sdf"))
    assert 15.85 <= b.lipschitz <= 1.35 * 15.85
    assert "where its varying operand is <= 0.1" in b.explain()


def test_conditioned_bounds_hold_on_random_programs():
    """min / max of a constant and sums and products of squared trigonometric sums, linear terms and
    constants: every difference quotient stays below the bound."""
    rng = np.random.default_rng(31)
    used = 0
    for trial in range(30):
        def wave():
            u = rng.normal(size=3)
            return f"sin(dot(vec3({u[0]:.3f}, {u[1]:.3f}, {u[2]:.3f}), p) + {rng.uniform(-3, 3):.2f})"

        parts = []
        for _ in range(rng.integers(1, 4)):
            s = f"({wave()} + {rng.uniform(-1, 1):.2f} * {wave()})"
            kind = rng.integers(3)
            parts.append([f"{s} * {s}", f"{s} * {s} * ({wave()} * {wave()})", f"{rng.uniform(0.1, 2):.2f} * {s}"][kind])
        x = " + ".join(parts)
        c = f"{rng.uniform(0.01, 0.5):.3f}"
        src = f"sdf s(p) = {'min' if trial % 2 == 0 else 'max'}({c if trial % 2 == 0 else '-' + c}, " \
              f"{'' if trial % 2 == 0 else '-'}({x}));"
        prog = sdflang.loads(src)
        b = analyze(prog)
        assert b.lipschitz is not None
        used += any(how.startswith("where its varying operand") for _, _, how in b.refinements)
        _check_pairs(prog, None, b.lipschitz, *_pairs(rng, 600))
    assert used >= 10  # the rule decided the bound in many of them (14 of 30)


def test_range_search_stops_where_a_quarter_point_reaches_the_plain_range(monkeypatch):
    """w's sum sin a sin b + sin b sin c + sin c sin a is 3 at a = b = c = pi / 2, its interval
    range's end: no search can bound it lower, and refine_range returns 3 without one (porous_28d's
    w leaf), while the gyroid sum, whose quarter points reach 1 only, is still searched (1.5 < 3)."""
    real = lipschitz.angle_symmetries
    for src, want in (("sin(a) * sin(b) + sin(b) * sin(c) + sin(c) * sin(a)", 3.0),
                      ("sin(a) * cos(b) + sin(b) * cos(c) + sin(c) * cos(a)", None)):
        prog = sdflang.loads("sdf s(p) { let a = 2.0 * p.x; let b = 3.0 * p.y; let c = 5.0 * p.z;\n  " + src + " }")
        a = lipschitz.Analysis(prog.graph, lipschitz.param_intervals(prog, None, False))
        root = prog.entry(None).root
        a.run(root)
        angles = lipschitz.select_angles(prog.graph, root, a.nodes)
        searched = []
        monkeypatch.setattr(lipschitz.symmetry, "angle_symmetries",
                            lambda *args, searched=searched, **kw: searched.append(1) or real(*args, **kw))
        m = lipschitz.refine_range(prog.graph, root, a.nodes, angles)
        assert bool(searched) == (want is None)
        if want is not None:
            assert m == want == a.nodes[root].range.mag
        else:
            assert 1.5 <= m < 0.6 * a.nodes[root].range.mag


def test_range_of_a_trigonometric_sum_by_its_value_symmetries():
    """The gyroid sum sin a cos b + sin b cos c + sin c cos a of three angles (a = 2 x, b = 3 y,
    c = 5 z) has range [-1.5, 1.5]; intervals say [-3, 3]. Its square has 96 symmetries among the
    signed permutations and quarter shifts of the angles, and the search over their fundamental
    boxes bounds |s| from above: by at least every sampled value, and within 6% with 4096 boxes."""
    prog = sdflang.loads("sdf s(p) { let a = 2.0 * p.x; let b = 3.0 * p.y; let c = 5.0 * p.z;\n"
                         "  sin(a) * cos(b) + sin(b) * cos(c) + sin(c) * cos(a) }")
    a = lipschitz.Analysis(prog.graph, lipschitz.param_intervals(prog, None, False))
    root = prog.entry(None).root
    a.run(root)
    assert a.nodes[root].range.hi == pytest.approx(3.0)
    angles = lipschitz.select_angles(prog.graph, root, a.nodes)
    assert len(lipschitz.angle_symmetries(prog.graph, root, a.nodes, angles, value=True)) == 96
    m = lipschitz.refine_range(prog.graph, root, a.nodes, angles, max_boxes=4096)
    t = np.random.default_rng(3).uniform(0, 2 * np.pi, (400_000, 3))
    s = np.sin(t[:, 0]) * np.cos(t[:, 1]) + np.sin(t[:, 1]) * np.cos(t[:, 2]) + np.sin(t[:, 2]) * np.cos(t[:, 0])
    assert np.abs(s).max() <= 1.5 <= m <= 1.06 * 1.5


# --- the same function of its angles, searched once ---------------------------------------------------
def test_gram_ratio_accepts_isometries_only():
    """gram_ratio(J1, J2) bounds |J^T v| / |mid(J1)^T v| over J in J2: 1 for J2 = J1, sqrt(lam) plus
    the radii's share for a rotated copy, and None for a scaled, sheared or rank-deficient one
    (whose search is not the same)."""
    def iv(M, r=0.0):
        M = np.asarray(M, dtype=np.float64)
        return np.stack([M - r, M + r], axis=-1)

    J = 30.0 * np.array([[1.0, 2.0, 0.5], [0.0, 1.0, -1.0], [2.0, 0.0, 1.0]])
    assert lipschitz.gram_ratio(iv(J), iv(J)) == pytest.approx(1.0, abs=1e-8)
    Q, _ = np.linalg.qr(np.random.default_rng(4).normal(size=(3, 3)))
    k = lipschitz.gram_ratio(iv(J), iv(J @ Q, 1e-9))
    assert k is not None and 1.0 <= k < 1.0 + 1e-6
    v = np.random.default_rng(5).normal(size=(1000, 3))  # |(J Q)^T v| = |J^T v| for every v
    assert np.all(np.linalg.norm(v @ (J @ Q), axis=1) <= k * np.linalg.norm(v @ J, axis=1))
    assert lipschitz.gram_ratio(iv(J), iv(1.01 * J)) is None
    assert lipschitz.gram_ratio(iv(J), iv(J @ np.array([[1.0, 0.1, 0.0], [0.0, 1.0, 0.0], [0.0, 0.0, 1.0]]))) is None
    flat = np.array([[0.0, 1.0, 0.0]] * 3)
    assert lipschitz.gram_ratio(iv(flat), iv(flat)) is None


@pytest.mark.parametrize("phi", [0.3, math.pi / 4])
def test_a_rotated_copy_of_a_searched_function_takes_its_bound(phi, monkeypatch):
    """min(u(k p), u(k R p)) with R a rotation: the second is the first's function of its angles,
    whose gradients R maps isometrically, so its sup |grad| is the first's and the search runs once.
    The bound holds on every pair, and is the larger of the two searches' bounds when both are
    searched at most (the first one's: 9.94 and 10.29, where the second's is 9.91 and 10.28)."""
    src = (f"param phi: float = {phi};\n"
           "fn u(x: vec3) -> float { let s = sin(x.x) * cos(x.y) + sin(x.y) * cos(x.z) + sin(x.z) * cos(x.x); s * s }\n"
           "sdf f(p) { let x = 3.0 * p; min(u(x), u(rotate_y(phi) * x)) }")
    prog = sdflang.loads(src)
    b = analyze(prog)
    assert sum(how.startswith("as the same function of its angles") for _, _, how in b.refinements) == 1
    rng = np.random.default_rng(6)
    _check_pairs(prog, None, b.lipschitz, *_pairs(rng, 3000))
    monkeypatch.setattr(lipschitz.tree, "gram_ratio", lambda *args: None)
    both = analyze(prog)
    assert not any(how.startswith("as the same function of its angles") for _, _, how in both.refinements)
    assert 0.9 * both.lipschitz <= b.lipschitz <= both.lipschitz * (1 + 1e-6)


@pytest.mark.parametrize("spec", ["examples/figures/rock_pile.sdf:rock_pile_twisted",
                                  "spec/conformance/programs/stdlib_clouds.sdf:cloud3_round_boxes",
                                  "examples/dataset/porous_28d.sdf:porous_28d"])
def test_arithmetic_of_cell_constants_takes_the_rules_result(spec, monkeypatch):
    """The shortcut for arithmetic whose operands are all constant in p (a cell's random numbers)
    gives every node the range, gradient, structural bound and rule text the rules compute."""
    path, entry = spec.split(":")
    prog = sdflang.load(Path(__file__).resolve().parents[1] / path)
    quick = analyze(prog, entry)
    lipschitz.clear_caches()
    monkeypatch.setattr(lipschitz.analysis, "_SLOPE_FREE", {})
    slow = analyze(prog, entry)
    assert quick.lipschitz == slow.lipschitz and quick.nodes.keys() == slow.nodes.keys()
    hits = 0
    for i, nb in quick.nodes.items():
        ref = slow.nodes[i]
        assert (nb.range, nb.grad, nb.struct, nb.rule, nb.jumps) == (ref.range, ref.grad, ref.struct, ref.rule, ref.jumps), i
        hits += nb.grad is lipschitz.NO_GRAD and prog.graph.nodes[i].op in (Op.ADD, Op.MUL)
    assert hits > 0


@pytest.mark.parametrize("M,m", [(4, 1), (8, 2), (12, 3), (16, 3)])
def test_symmetry_tables_map_each_grid_point_as_defined(M, m):
    """The check grid's tables, point by point from their definitions: T0^-1 i has coordinate P(k)
    equal to s_k i_k mod M, and i + q has coordinate k equal to i_k + q_k M / 4 mod M (flat
    indices in C order)."""
    maps, shifts, inv, shifted_at = lipschitz.symmetry_tables(M, m)
    assert len(maps) == math.factorial(m) * 2**m and len(shifts) == 4**m
    rng = np.random.default_rng(M + m)
    for flat in rng.integers(0, M**m, 40):
        i = np.unravel_index(flat, (M,) * m)
        for c, (perm, signs) in enumerate(maps):
            img = [0] * m
            for k in range(m):
                img[perm[k]] = (signs[k] * i[k]) % M
            assert inv[c, flat] == np.ravel_multi_index(img, (M,) * m)
        for s, q in enumerate(shifts):
            img = [(i[k] + q[k] * (M // 4)) % M for k in range(m)]
            assert shifted_at[s, flat] == np.ravel_multi_index(img, (M,) * m)
