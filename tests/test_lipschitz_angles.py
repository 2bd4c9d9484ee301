"""The angle refinement's symmetry search: the symmetries of |grad| it finds (all of them, none
without a trigonometric polynomial of the angles, none that is broken), the orbit representatives
and search boxes, and bounds that are sound and tight for the TPMS on any budget; regressions found
in review, and the spectral norm of small matrices."""

from __future__ import annotations

import itertools
import math

import numpy as np
import pytest
from lipschitz_helpers import _check_pairs, _finite_difference_max, _pairs

import sdflang
from sdflang import lipschitz
from sdflang.lipschitz import analyze

# --- symmetries: the angle refinement searches the fundamental boxes of |grad|'s symmetries --------
GYROID = "sdf f(p) = sin(p.x) * cos(p.y) + sin(p.y) * cos(p.z) + sin(p.z) * cos(p.x);"
LIDINOID = ("sdf f(p) = 0.5 * (sin(2.0 * p.x) * cos(p.z) * sin(p.y) + sin(2.0 * p.y) * cos(p.x) * sin(p.z)"
            " + sin(2.0 * p.z) * cos(p.y) * sin(p.x)) - 0.5 * (cos(2.0 * p.x) * cos(2.0 * p.y)"
            " + cos(2.0 * p.y) * cos(2.0 * p.z) + cos(2.0 * p.z) * cos(2.0 * p.x)) + 0.15;")
FKS = ("sdf f(p) = cos(2.0 * p.x) * sin(p.y) * cos(p.z) + cos(2.0 * p.y) * sin(p.z) * cos(p.x)"
       " + cos(2.0 * p.z) * sin(p.x) * cos(p.y);")


def _angle_setup(prog, params=None, over_ranges=False):
    """The analysis' view of an entry whose angles are the point's coordinates: the graph, the root,
    the nodes' bounds, the boxed angles and, for each, the axis it reads (from its gradient)."""
    e = prog.entries[0]
    a = lipschitz.Analysis(prog.graph, lipschitz.param_intervals(prog, params, over_ranges))
    a.run(e.root)
    angles = lipschitz.select_angles(prog.graph, e.root, a.nodes)
    axes = [[g.lo for g in a.nodes[x].grad].index(1.0) for x in angles]
    return prog.graph, e.root, a.nodes, angles, axes


def _apply(sym, theta):
    """T(t)_k = s_k t_P(k) + q_k pi / 2, on rows of angles (the convention of angle_symmetries)."""
    perm, signs, q = sym
    return np.stack([signs[k] * theta[:, perm[k]] + q[k] * math.pi / 2 for k in range(len(perm))], axis=1)


def _grad_norm_fd(prog, pts, h=1e-6):
    g = [(prog.evaluate(pts + h * e, double=True) - prog.evaluate(pts - h * e, double=True)) / (2 * h) for e in np.eye(3)]
    return np.linalg.norm(np.stack(g, axis=1), axis=1)


@pytest.mark.parametrize("source", [GYROID, LIDINOID, FKS])
def test_every_symmetry_found_keeps_the_gradient_norm(source):
    """Each map the search returns is a symmetry of |grad f|, checked on random points with finite
    differences of the reference evaluator (nothing of the analysis), and there are 96 of them."""
    prog = sdflang.loads(source)
    g, root, nodes, angles, axes = _angle_setup(prog)
    syms = lipschitz.angle_symmetries(g, root, nodes, angles)
    assert len(syms) == 96 and syms[0] == ((0, 1, 2), (1, 1, 1), (0, 0, 0))
    rng = np.random.default_rng(31)
    theta = rng.uniform(0, 2 * math.pi, (400, 3))
    pts = np.empty_like(theta)
    pts[:, axes] = theta
    base = _grad_norm_fd(prog, pts)
    for sym in syms:
        moved = np.empty_like(theta)
        moved[:, axes] = _apply(sym, theta)
        assert np.allclose(_grad_norm_fd(prog, moved), base, rtol=1e-6, atol=1e-6), sym


def test_the_symmetries_of_the_gyroid_are_all_of_them():
    """Brute force over every signed permutation with every quarter shift (3072 maps), with the
    gyroid's gradient written out by hand: exactly the maps the search returns keep |grad|."""
    def grad2(t):
        x, y, z = t[:, 0], t[:, 1], t[:, 2]
        gx = np.cos(x) * np.cos(y) - np.sin(z) * np.sin(x)
        gy = np.cos(y) * np.cos(z) - np.sin(x) * np.sin(y)
        gz = np.cos(z) * np.cos(x) - np.sin(y) * np.sin(z)
        return gx * gx + gy * gy + gz * gz

    rng = np.random.default_rng(32)
    theta = rng.uniform(0, 2 * math.pi, (64, 3))
    truth = set()
    for perm in itertools.permutations(range(3)):
        for signs in itertools.product((1, -1), repeat=3):
            for q in itertools.product(range(4), repeat=3):
                if np.allclose(grad2(_apply((perm, signs, q), theta)), grad2(theta), atol=1e-12):
                    truth.add((perm, signs, q))
    prog = sdflang.loads(GYROID)
    g, root, nodes, angles, axes = _angle_setup(prog)
    assert axes == [0, 1, 2]
    assert set(lipschitz.angle_symmetries(g, root, nodes, angles)) == truth


@pytest.mark.parametrize("source", [
    "sdf f(p) = p.x * sin(p.y) + sin(p.z);",  # the gradient depends on the point, not only the angles
    "param k: float = 1.0 in [0.5, 2.0];\nsdf f(p) = k * sin(p.x) * cos(p.y) + sin(p.y) * cos(p.x);",  # a ranged coefficient
    "sdf f(p) = sin(p.x) * cos(p.y) + max(sin(p.y), 0.2) * cos(p.x);",  # not a trigonometric polynomial
])
def test_no_symmetries_without_a_trigonometric_polynomial_of_the_angles(source):
    prog = sdflang.loads(source)
    g, root, nodes, angles, _ = _angle_setup(prog, over_ranges=True)
    assert lipschitz.angle_symmetries(g, root, nodes, angles) is None


def test_a_broken_symmetry_is_not_used():
    """The gyroid plus a small term in x alone: the maps that swap x with another angle no longer
    keep |grad|, and the search keeps only the ones that still do."""
    prog = sdflang.loads(GYROID.replace(";", " + 0.05 * sin(2.0 * p.x);"))
    g, root, nodes, angles, axes = _angle_setup(prog)
    syms = lipschitz.angle_symmetries(g, root, nodes, angles)
    assert 1 <= len(syms) < 96
    x_axis = axes.index(0)
    assert all(perm[x_axis] == x_axis for perm, _, _ in syms)
    theta = np.random.default_rng(33).uniform(0, 2 * math.pi, (300, 3))
    pts = np.empty_like(theta)
    pts[:, axes] = theta
    for sym in syms:
        moved = np.empty_like(theta)
        moved[:, axes] = _apply(sym, theta)
        assert np.allclose(_grad_norm_fd(prog, moved), _grad_norm_fd(prog, pts), rtol=1e-6, atol=1e-6)


@pytest.mark.parametrize("s", [4, 8])
def test_orbit_representatives_cover_every_box(s):
    """Every box of the grid is the image of a representative under one of the maps (the boxes
    mapped here by hand: a sign flips box b to s - 1 - b, a quarter shift adds s / 4)."""
    prog = sdflang.loads(LIDINOID)
    g, root, nodes, angles, _ = _angle_setup(prog)
    syms = lipschitz.angle_symmetries(g, root, nodes, angles)
    reps = lipschitz.orbit_representatives(syms, s, 3)
    assert len(reps) < s**3 / 10
    covered = set()
    for r in reps:
        b = np.unravel_index(r, (s, s, s))
        for perm, signs, q in syms:
            img = tuple(((b[perm[k]] if signs[k] > 0 else s - 1 - b[perm[k]]) + q[k] * s // 4) % s for k in range(3))
            covered.add(img)
    assert len(covered) == s**3


def _search_boxes(s: int, count: int, seed: int) -> tuple[np.ndarray, np.ndarray]:
    """Boxes of one angle as the searches make them: a cell of linspace(0, 2 pi, s + 1), halved
    1 to 40 times, keeping a random half each time (and each cell's own ends)."""
    rng = np.random.default_rng(seed)
    edges = np.linspace(0.0, 2.0 * math.pi, s + 1)
    k = rng.integers(0, s, count)
    lo, hi = edges[k], edges[k + 1]
    depth = rng.integers(0, 41, count)
    for d in range(40):
        mid = 0.5 * (lo + hi)
        go = depth > d
        right = rng.random(count) < 0.5
        lo, hi = np.where(go & right, mid, lo), np.where(go & ~right, mid, hi)
    return lo, hi


@pytest.mark.parametrize("s", [4, 8, 12])
def test_a_sine_over_a_search_box_is_bounded_by_its_ends(s):
    """The searches' boxes lie within quarters of the circle, where sin and cos are monotonic: the
    shortcut gives the ranges of the full classification to the bit, and they hold sin and cos at
    dense points of each box (numpy's, nothing of the analysis) and reach +-1 where an end is a
    quarter point."""
    lo, hi = _search_boxes(s, 3000, s)
    lo, hi = np.concatenate([lo, lo[:50]]), np.concatenate([hi, lo[:50]])  # and some points
    quick = lipschitz.v_sincos_quarter(lo, hi)
    full = lipschitz.v_sincos(lo, hi)
    for q, f in zip(quick, full):
        assert np.array_equal(q[0], f[0]) and np.array_equal(q[1], f[1])
    t = lo[:, None] + (hi - lo)[:, None] * np.linspace(0.0, 1.0, 65)[None, :]
    (s_lo, s_hi), (c_lo, c_hi) = quick
    assert np.all(s_lo[:, None] <= np.sin(t)) and np.all(np.sin(t) <= s_hi[:, None])
    assert np.all(c_lo[:, None] <= np.cos(t)) and np.all(np.cos(t) <= c_hi[:, None])
    edges = np.linspace(0.0, 2.0 * math.pi, s + 1)
    q = s // 4
    (s_lo, s_hi), (c_lo, c_hi) = lipschitz.v_sincos_quarter(edges[:-1], edges[1:])
    assert s_hi[q - 1] == 1.0 and s_hi[q] == 1.0 and s_lo[3 * q - 1] == -1.0 and s_lo[3 * q] == -1.0
    assert c_hi[0] == 1.0 and c_hi[-1] == 1.0 and c_lo[2 * q - 1] == -1.0 and c_lo[2 * q] == -1.0


@pytest.mark.parametrize("source", [
    "sdf f(p) { let x = mat3(1.0, 2.0, -1.0, 0.5, 3.0, 1.5, -2.0, 1.0, 4.0) * p;"
    " let s = sin(x.x) * cos(x.y) + sin(x.y) * cos(x.z) + sin(x.z) * cos(x.x); s * s }",
    "sdf f(p) = abs(sin(p.x) * cos(p.y)) / (2.0 + cos(p.z)) - min(sin(p.y), cos(p.x)) * sin(p.z);",
    "sdf f(p) = length(vec3(sin(p.x) * cos(p.y), max(sin(p.z), 0.5), -cos(p.x))) + sin(p.x - p.y) * 0.5;",
])
def test_box_gradients_skip_only_the_ranges_no_rule_reads(source):
    """With box_fixed's nodes (the searches' way) the gradient bounds over boxes are those of
    evaluating every node's range, to the bit; with quarters, those of the full classification."""
    prog = sdflang.loads(source)
    e = prog.entries[0]
    a = lipschitz.Analysis(prog.graph, lipschitz.param_intervals(prog, None, False))
    a.run(e.root)
    g, root, nodes = prog.graph, e.root, a.nodes
    angles = lipschitz.select_angles(g, root, nodes)
    fixed = lipschitz.box_fixed(g, root, nodes, angles)
    assert len(angles) >= 3 and fixed[3] < set(fixed[2])  # some range is left out
    boxes = [_search_boxes(4, 500, 7 + k) for k in range(len(angles))]
    lows, highs = [b[0] for b in boxes], [b[1] for b in boxes]
    full = lipschitz.box_grad(g, root, nodes, angles, lows, highs)
    for quarters in (False, True):
        got = lipschitz.box_grad(g, root, nodes, angles, lows, highs, fixed, quarters=quarters)
        for a, b in zip(full, got):
            assert np.array_equal(a[0], b[0]) and np.array_equal(a[1], b[1])


@pytest.mark.parametrize("source,true_max,within", [
    (GYROID, math.sqrt(3.0), 1.02),
    (LIDINOID, 1.5 * math.sqrt(3.0), 1.15),
    ("sdf f(p) = sin(p.x) * sin(p.y) * sin(p.z) + sin(p.x) * cos(p.y) * cos(p.z)"
     " + cos(p.x) * sin(p.y) * cos(p.z) + cos(p.x) * cos(p.y) * sin(p.z);", math.sqrt(3.0), 1.05),
])
def test_the_symmetric_search_is_sound_and_tight(source, true_max, within):
    """Known maxima of |grad| (the gyroid and Schwarz D: sqrt 3; the Lidinoid: 3 sqrt(3) / 2 at
    x = y = z = pi / 4), and the bound holds on random pairs and near its steepest points."""
    prog = sdflang.loads(source)
    b = analyze(prog)
    assert true_max <= b.lipschitz <= within * true_max
    assert any("symmetries" in how for _, _, how in b.refinements)
    rng = np.random.default_rng(34)
    _check_pairs(prog, None, b.lipschitz, *_pairs(rng, 4000))
    c = rng.uniform(-3.2, 3.2, (40000, 3))
    assert _finite_difference_max(prog, None, c) <= b.lipschitz


def test_fischer_koch_s_is_within_five_percent_of_its_steepest_point():
    """No closed form: the largest slope found by sampling and climbing is the reference."""
    prog = sdflang.loads(FKS)
    L = analyze(prog).lipschitz
    rng = np.random.default_rng(35)
    pts = rng.uniform(0, 2 * math.pi, (60000, 3))
    norms = _grad_norm_fd(prog, pts)
    best = pts[np.argsort(norms)[-20:]]
    best_n = _grad_norm_fd(prog, best)
    step = 0.05
    for _ in range(60):
        trial = best + rng.normal(0, step, best.shape)
        tn = _grad_norm_fd(prog, trial)
        better = tn > best_n
        best[better], best_n[better] = trial[better], tn[better]
        step *= 0.93
    found = float(best_n.max())
    assert found <= L <= 1.05 * found
    _check_pairs(prog, None, L, *_pairs(rng, 4000))


def test_a_min_of_a_symmetric_and_an_asymmetric_branch_is_sound():
    """The branch refined second starts from the first one's bound (refining below it gains
    nothing); the bound still covers both branches."""
    src = ("sdf f(p) = min(sin(p.x) * cos(p.y) + sin(p.y) * cos(p.z) + sin(p.z) * cos(p.x),"
           " 1.3 * sin(p.x + 0.4 * p.y) * cos(p.z));")
    prog = sdflang.loads(src)
    L = analyze(prog).lipschitz
    assert L >= 1.3 * math.hypot(1.0, 0.4)  # the second branch's slope at x + 0.4 y = 0, z = 0
    rng = np.random.default_rng(36)
    _check_pairs(prog, None, L, *_pairs(rng, 6000))
    assert _finite_difference_max(prog, None, rng.uniform(-3.2, 3.2, (40000, 3))) <= L


@pytest.mark.parametrize("budget", [1, 3, 40, 400])
def test_the_symmetric_search_stays_sound_on_any_budget(budget):
    """Budgets smaller than the first grid's representatives, or than one split, stop the search
    where it stands: the result is still a bound (here of the Lidinoid's 3 sqrt(3) / 2), and more
    boxes never make it looser."""
    prog = sdflang.loads(LIDINOID)
    g, root, nodes, angles, _ = _angle_setup(prog)
    got = lipschitz.refine_tree(g, root, nodes, max_boxes=budget)
    assert got >= 1.5 * math.sqrt(3.0)
    assert lipschitz.refine_tree(g, root, nodes, max_boxes=budget * 10) <= got * (1 + 1e-12)


def test_an_angle_whose_slope_varies_with_the_angles_gets_no_symmetry_search():
    """Found in review: in sin(a) with a = p.x + cos(4 p.y), G holds cos(a) grad a, whose degree
    in p.y (4) the angle's box does not show, so the check grid was too coarse and accepted false
    symmetries (swapping a and p.y): the bound fell to 4.54 where the slope reaches 5.03. Such an
    angle now refuses the search; the grid's bound covers the slope, computed here from the
    gradient (cos a, cos y - 4 sin(4 y) cos a, 0) written out by hand."""
    prog = sdflang.loads("sdf f(p) { let a = p.x + cos(4.0 * p.y); sin(a) + sin(p.y) }")
    g, root, nodes, angles, _ = _angle_setup(prog)
    assert lipschitz.angle_symmetries(g, root, nodes, angles) is None
    y = np.linspace(0.0, 2 * math.pi, 200001)
    true = max(float(np.max(np.hypot(1.0, np.cos(y) - s * 4.0 * np.sin(4.0 * y)))) for s in (1.0, -1.0))
    L = analyze(prog).lipschitz
    assert true > 5.0 and L >= true
    _check_pairs(prog, None, L, *_pairs(np.random.default_rng(37), 4000))


@pytest.mark.parametrize("src,over", [
    ("param k: float = 0.0; sdf f(p) = sin(p.x) / k;", False),
    ("param k: float = 1.0 in [0.0, 1.0]; sdf f(p) = sin(p.x) / k;", True),
])
def test_a_division_by_a_zero_param_in_the_angle_boxes_has_no_bound_and_no_crash(src, over):
    """Found in review: the box evaluator divided Python floats, which raise on zero."""
    assert analyze(sdflang.loads(src), over_ranges=over).lipschitz is None


def test_a_value_shared_by_both_branches_of_a_max_is_refined_once():
    """Found in review: max(d - 0.1, -(d + 0.1)) peels to d in both branches, and a chain of them
    visited 2^N branches. Each branch is refined once now, and the bound still covers the slope."""
    lines = ["let d0 = sin(p.x) * cos(p.y) + sin(p.y) * cos(p.z);"]
    lines += [f"let d{i + 1} = max(d{i} - 0.1, -(d{i} + 0.1));" for i in range(12)]
    prog = sdflang.loads("sdf f(p) {\n" + "\n".join(lines) + "\nd12\n}")
    b = analyze(prog)
    assert len(b.refinements) == 1
    rng = np.random.default_rng(38)
    _check_pairs(prog, None, b.lipschitz, *_pairs(rng, 4000))
    assert _finite_difference_max(prog, None, rng.uniform(-3.2, 3.2, (40000, 3))) <= b.lipschitz


def test_a_long_chain_of_min_does_not_hit_the_recursion_limit():
    """Found in review: 1200 nested unions crashed in the refinement's walk of the min/max tree."""
    lines = ["let d0 = length(p) - 1.0;"]
    lines += [f"let d{i + 1} = min(d{i}, length(p - vec3({i}.0, 0.0, 0.0)) - 0.5);" for i in range(1500)]
    prog = sdflang.loads("sdf f(p) {\n" + "\n".join(lines) + "\nd1500\n}")
    assert analyze(prog).lipschitz == pytest.approx(1.0)


def test_spectral_norm_of_small_matrices():
    """spectral (the analysis's spectral norm) is the largest singular value: the square root of
    the largest eigenvalue of M^T M, for the row counts the analysis uses (1 to 3 components)."""
    from sdflang.lipschitz import spectral

    rng = np.random.default_rng(5)
    for shape in [(1, 3), (2, 3), (3, 3), (3, 1)]:
        for _ in range(50):
            M = rng.normal(size=shape) * rng.uniform(1e-3, 1e3)
            want = math.sqrt(float(np.max(np.linalg.eigvalsh(M.T @ M))))
            assert spectral(M) == pytest.approx(want, rel=1e-12)
