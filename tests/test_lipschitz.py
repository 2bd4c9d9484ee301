"""The static Lipschitz bounds: exact where the true value is known, sound on random programs,
sound for cell reductions against brute force, explained with spans."""

from __future__ import annotations

import itertools
import json
import math
from pathlib import Path

import numpy as np
import pytest
from conformance import brute_force_spheres, np_rnd
from hypothesis import given, note
from hypothesis import strategies as st
from test_fuzz import fuzz_settings, param_overrides, programs

import sdflang
from sdflang import lipschitz
from sdflang.cli import main
from sdflang.ir import Op
from sdflang.lipschitz import analyze

ROOT = Path(__file__).resolve().parent.parent
EXAMPLES = sorted(ROOT.glob("examples/**/*.sdf"))


def test_gyroid_1d_gets_sqrt3_not_the_sum_rule():
    b = analyze(sdflang.load(ROOT / "examples/dataset/gyroid_1d.sdf"))
    assert b.structural_bound == pytest.approx(3.0)
    assert b.lipschitz == pytest.approx(math.sqrt(3.0), rel=1e-8)
    assert b.lipschitz >= math.sqrt(3.0)


@pytest.mark.parametrize("source,want", [
    ("sdf s(p) = length(p) - 1.0;", 1.0),
    ("sdf s(p) = length(p - vec3(1, 2, 3)) * 2.0;", 2.0),
    ("sdf s(p) = length(rotate_y(0.7) * p) - 0.5;", 1.0),  # an isometry: spectral norm 1
    ("sdf s(p) = length(mat3(3, 0, 0, 0, 1, 0, 0, 0, 2) * p);", 3.0),  # anisotropic scaling: max c
    ("sdf s(p) = length(mat3(1, 1, 0, 0, 1, 0, 0, 0, 1) * p);", (1 + math.sqrt(5)) / 2),  # spectral, not eigenvalue 1
    ("sdf s(p) = min(length(p) - 1.0, p.y + 0.5);", 1.0),
    ("sdf s(p) = abs(p.x) * 3.0;", 3.0),
    ("sdf s(p) = dot(p, vec3(1, 2, 2));", 3.0),
])
def test_known_bounds(source, want):
    b = analyze(sdflang.loads(source))
    assert want <= b.lipschitz <= want * (1 + 1e-6)


def test_bound_depends_on_params():
    prog = sdflang.load(ROOT / "examples/dataset/gyroid_3d.sdf")
    small = analyze(prog, params={"a": 14.0}).lipschitz
    large = analyze(prog, params={"a": 7.0}).lipschitz
    assert small == pytest.approx(large / 2.0, rel=1e-9)  # the bound scales with k = 2 pi / a
    assert analyze(prog, over_ranges=True).lipschitz >= analyze(prog, params={"a": 1.0}).lipschitz


def _finite_difference_max(prog, entry, pts, h=1e-6):
    f0 = prog.evaluate(pts, entry=entry, double=True)
    grads = []
    for axis in range(3):
        d = np.zeros(3)
        d[axis] = h
        grads.append((prog.evaluate(pts + d, entry=entry, double=True) - prog.evaluate(pts - d, entry=entry, double=True))
                     / (2 * h))
    norms = np.linalg.norm(np.stack(grads, axis=1), axis=1)
    return float(np.nanmax(norms[np.isfinite(f0)]))


@pytest.mark.parametrize("path", EXAMPLES, ids=lambda p: p.stem)
def test_examples_have_sound_finite_bounds(path):
    prog = sdflang.load(path)
    pts = np.random.default_rng(4).uniform(-1, 1, (4000, 3))
    for e in prog.entries:
        b = analyze(prog, e.name)
        assert b.lipschitz is not None and math.isfinite(b.lipschitz), b.reason
        assert _finite_difference_max(prog, e.name, pts) <= b.lipschitz * (1 + 1e-4)


def test_check_json_reports_the_bound_at_default_params(capsys):
    path = ROOT / "examples/dataset/gyroid_1d.sdf"
    assert main(["check", str(path), "--json"]) == 0
    doc = json.loads(capsys.readouterr().out)
    assert doc["entries"][0]["lipschitz"] == pytest.approx(math.sqrt(3.0), rel=1e-8)


def test_explain_names_rules_and_spans(capsys):
    path = ROOT / "examples/dataset/gyroid_1d.sdf"
    assert main(["check", str(path), "--explain"]) == 0
    out = capsys.readouterr().out
    assert "gyroid_1d.sdf:5:20: L <= 100" in out and "composition with sin" in out
    assert "sin(p.x * eta)" in out and "bound: 1.73205081" in out


def test_explain_names_each_angle_refinement(capsys):
    """The derivation says which expression the angle refinement bounded, to what, and how: the
    gyroid's sum by the symmetric search; fibers_2d's branches (sums of two squared gyroids, with
    6 angles in the rotated one) as the sums of their operands' bounds, each operand searched but
    the rotated u(T x), which takes the search of its twin u(x)."""
    assert main(["check", str(ROOT / "examples/figures/tpms_gallery.sdf"), "--explain"]) == 0
    out = capsys.readouterr().out
    assert "stdlib/tpms.sdf:11:5: angle refinement: |grad| <= 21.94" in out
    assert "searched from the fundamental boxes of 96 symmetries of |grad|" in out
    assert main(["check", str(ROOT / "examples/dataset/fibers_2d.sdf"), "--explain"]) == 0
    out = capsys.readouterr().out
    lines = [x for x in out.splitlines() if "angle refinement:" in x]
    assert len(lines) == 6
    split = [x for x in lines if "as the sum of its two operands' refined bounds, by the triangle inequality" in x]
    # the two branches of the min (the looser first, by the plain bounds)
    assert sorted(x.split(":")[1:3] for x in split) == [["20", "22"], ["20", "9"]]
    assert sum("searched from the fundamental boxes" in x for x in lines) == 3  # u of each operand
    assert sum("as the same function of its angles as the one searched at" in x for x in lines) == 1
    assert "boxes of 1 angle, searched" in out  # u((x.y, x.y, x.y)) has one


@pytest.mark.parametrize("source,why,col", [
    ("sdf s(p) = floor(p.x) + p.y;", "floor of a value that varies with the point", 12),
    ("sdf s(p) = p.x < 0.0 ? -p.x : p.y;", "a comparison", 12),
    ("sdf s(p) = max c in cells2(p) { length(c.cell - p) };", "a max reduction jumps", 12),
    ("sdf s(p) = mod(p.x, 2.0);", "mod of a value", 12),
])
def test_unbounded_fields_say_why_with_a_span(source, why, col, tmp_path, capsys):
    b = analyze(sdflang.loads(source))
    assert b.lipschitz is None and why in b.reason and b.reason_span.column == col
    path = tmp_path / "s.sdf"
    path.write_text(source)
    assert main(["check", str(path)]) == 0  # a field without a bound is still a valid program
    captured = capsys.readouterr()
    assert f"s.sdf:1:{col}: note: entry 's' has no Lipschitz bound: " in captured.err
    assert "s: no Lipschitz bound" in captured.out


def test_piecewise_constant_uses_of_params_are_fine():
    b = analyze(sdflang.loads("param k: float = 2.5; sdf s(p) = p.x * floor(k) + fract(k);"))
    assert b.lipschitz == pytest.approx(2.0)


# --- soundness ---------------------------------------------------------------------------------
def _pairs(rng, n):
    a = rng.uniform(-3, 3, (n, 3))
    near = a + rng.normal(0, 1e-3, (n, 3))
    far = rng.uniform(-3, 3, (n, 3))
    return np.concatenate([a, a]), np.concatenate([near, far])


def _check_pairs(prog, entry, L, a, b, params=None):
    fa = prog.evaluate(a, entry=entry, params=params, double=True)
    fb = prog.evaluate(b, entry=entry, params=params, double=True)
    ok = np.isfinite(fa) & np.isfinite(fb)
    dist = np.linalg.norm(a - b, axis=1)
    slack = 1e-12 * max(1.0, float(np.max(np.abs(np.concatenate([fa[ok], fb[ok]])), initial=0.0)))
    bad = np.abs(fa[ok] - fb[ok]) > L * dist[ok] * (1 + 1e-6) + slack
    assert not bad.any(), f"|f(a) - f(b)| > L |a - b| at {np.flatnonzero(bad)[:5]}"


@fuzz_settings(120, shrink=False)
@given(gp=programs(), data=st.data())
def test_bound_holds_on_random_programs(gp, data):
    note(gp.text)
    prog = sdflang.loads(gp.text, path="<generated>")
    params = param_overrides(data.draw, gp.params)
    rng = np.random.default_rng(data.draw(st.integers(0, 2**32 - 1), label="seed"))
    a, b = _pairs(rng, 200)
    for entry in gp.entries:
        bound = analyze(prog, entry, params=params)
        if bound.lipschitz is None or not math.isfinite(bound.lipschitz):
            assert bound.reason
            continue
        _check_pairs(prog, entry, bound.lipschitz, a, b, params)


def test_bound_holds_on_smooth_random_programs():
    """Programs built only from smooth ops, so the property test above cannot pass by
    declaring everything unbounded."""
    rng = np.random.default_rng(11)
    terms = ["sin({a} * p.x + {b} * p.y)", "cos({a} * p.z) * sin({b} * p.x)", "length(p - vec3({a}, {b}, 0.5))",
             "smin(p.x * {a}, p.y - {b}, 0.3)", "abs(p.z * {a} - {b})", "exp(-abs(p.x * {a})) * {b}",
             "atan(p.y * {a}) + {b}"]
    bounded = 0
    for _ in range(60):
        k = rng.integers(2, 5)
        parts = [terms[rng.integers(len(terms))].format(a=round(rng.uniform(-3, 3), 3), b=round(rng.uniform(-3, 3), 3))
                 for _ in range(k)]
        src = f"sdf s(p) = {' + '.join(parts[:-1])} - min({parts[-1]}, 0.25);"
        prog = sdflang.loads(src)
        b = analyze(prog)
        assert b.lipschitz is not None, (src, b.reason)
        bounded += 1
        _check_pairs(prog, None, b.lipschitz, *_pairs(rng, 300))
    assert bounded == 60


def test_cell_reduction_never_exceeds_the_true_distance_and_keeps_its_bound():
    src = ("param eta: float = 4.0;\nparam r: float = 0.1;\n"
           "sdf s(p) { let x = eta * p;\n"
           "  (min c in cells2(x) { length(c.cell + 0.2 + 0.6 * c.rand3(0) - x) - r * c.rand(3) } ) / eta }\n")
    prog = sdflang.loads(src.replace("0.1;", "0.2;"))  # radius up to 0.2 around centres in [0.2, 0.8]: inside
    pts = np.random.default_rng(2).uniform(-2, 2, (3000, 3))
    got = prog.evaluate(pts, double=True)
    # the true distance to every particle (centre q + rand3, radius r * rand(3)) of a 7x7x7 block
    best = brute_force_spheres(
        4.0 * pts, lambda q, t: q + 0.2 + 0.6 * np.stack([np_rnd(t, j) for j in range(3)], axis=1),
        lambda t: 0.2 * np_rnd(t, 3))
    truth = best / 4.0
    assert np.all(got <= truth + 1e-12)
    near = np.abs(got - truth) < 1e-12
    assert near.mean() > 0.5  # where the nearest particle is within reach, the field is exact
    L = analyze(prog).lipschitz
    assert L == pytest.approx(1.0, rel=1e-6)
    _check_pairs(prog, None, L, *_pairs(np.random.default_rng(3), 3000))


def test_particles_reaching_outside_their_cells_are_reported():
    b = analyze(sdflang.loads("sdf s(p) = min c in cells2(p) { length(c.cell + c.rand3(0) - p) - 0.2 };"))
    assert b.lipschitz is None and "may reach outside their cells" in b.reason and "[-0.2, 1.2]" in b.reason
    moved = analyze(sdflang.loads("sdf s(p) = (min c in cells2(p) { length(c.cell + c.rand3(0) - p) }) - 0.2;"))
    assert moved.lipschitz == pytest.approx(1.0)
    b = analyze(sdflang.loads("sdf s(p) = min c in cells2(p) { float(c.ix) };"))
    assert b.lipschitz is None and "cannot show that each cell's particle stays inside its cell" in b.reason


RANGED_RADIUS = """
param r: float = 0.2 in [LO, HI];
sdf s(p) = min c in cells2(p) { length(c.cell + r + (1.0 - 2.0 * r) * c.rand3(0) - p) - r };
"""


def test_a_ranged_radius_used_twice_keeps_its_particles_in_their_cells():
    """r + (1 - 2 r) u +- r lies in [0, 1] for every r in [0, 0.5]: the two r are one value, which
    the corners of (r, u) see and separate intervals do not ([0.05, 0.45]: -0.4 to 1.4)."""
    prog = sdflang.loads(RANGED_RADIUS.replace("LO", "0.05").replace("HI", "0.45"))
    over = analyze(prog, over_ranges=True)
    assert over.lipschitz == pytest.approx(1.0, rel=1e-6), over.reason
    for r in (0.05, 0.3, 0.45):  # the bound holds at values across the range
        _check_pairs(prog, None, over.lipschitz, *_pairs(np.random.default_rng(int(r * 100)), 1500), params={"r": r})
    from sdflang import bounds

    fn = bounds.build(prog)  # the runtime bound away from the default is finite too (it was +inf)
    assert fn({"r": (0.4,)}) == pytest.approx(1.0, rel=1e-6)
    # where r can pass 0.5, the particles do leave their cells (r = 0.7, u = 1: 0.3 - 0.7 < 0)
    wide = analyze(sdflang.loads(RANGED_RADIUS.replace("LO", "0.05").replace("HI", "0.7")), over_ranges=True)
    assert wide.lipschitz is None and "may reach outside their cells" in wide.reason
    # a radius of degree two (4 r^2, inside the cell for every r <= 0.25) is not multilinear: the
    # separate intervals decide, which cannot show it (sound, conservative); at the default it is
    square = RANGED_RADIUS.replace("LO", "0.05").replace("HI", "0.25").replace("- r }", "- r * r * 4.0 }")
    assert analyze(sdflang.loads(square), over_ranges=True).lipschitz is None
    assert analyze(sdflang.loads(square)).lipschitz == pytest.approx(1.0, rel=1e-6)


def test_warps_are_not_isometries():
    """The seed treats p + h(p) as an isometry (bound 1); its bound is 1 + L(h)."""
    prog = sdflang.loads("sdf s(p) = length(p + 0.5 * sin(p * 2.0)) - 1.0;")
    L = analyze(prog).lipschitz
    a, b = np.array([[0.0, 0.0, 0.0]]), np.array([[1e-6, 0.0, 0.0]])
    slope = abs(prog.evaluate(b, double=True)[0] - prog.evaluate(a, double=True)[0]) / 1e-6
    assert slope == pytest.approx(2.0, rel=1e-4)  # 1 + L(h): the seed's bound 1 would be unsound
    assert L >= slope


def test_point_dependent_matrices_include_their_derivative():
    """p' = p T(p) with the seed's turbulence matrix T = A D(p) (A all ones): the seed bounds it by 3,
    but d(p T(p)) includes p dT, so over all of space there is no bound at all."""
    src = ("sdf s(p) { let D = mat3(sin(p.y), sin(p.z), sin(p.x), sin(p.z), sin(p.x), sin(p.y),"
           " sin(p.x), sin(p.y), sin(p.z)); let T = mat3(1.0) * 0.0 + mat3(1, 1, 1, 1, 1, 1, 1, 1, 1) * D;"
           " (p * T).x }")
    prog = sdflang.loads(src)
    b = analyze(prog)
    assert b.lipschitz is None and "unbounded" in b.reason
    x = np.array([[10.0, 10.0, 10.0]])
    g = [(prog.evaluate(x + d, double=True) - prog.evaluate(x - d, double=True))[0] / 2e-6 for d in np.eye(3) * 1e-6]
    assert np.linalg.norm(g) > 3.0


@pytest.mark.parametrize("source,why", [
    ("sdf f(p) = atan2(p.y, -1.0);", "branch cut"),
    ("sdf f(p) = min c in cells2(p) { length(c.cell + 0.5 - p) - 0.3 + 0.1 * sin(floor(p.x + 0.5)) };", "floor"),
    ("sdf f(p) = min c in cells2(p) where floor(p.x + 0.5) > 1.0 { length(c.cell + 0.5 - p) - 0.3 } else 0.5;",
     "floor"),
    ("sdf f(p) = sum c in cells3(p) { float(c.ix) };", "a sum reduction jumps"),
])
def test_jumps_found_in_review(source, why):
    """A user's floor that CSE shares with a reduction's own cell choice still jumps; atan2's cut jumps."""
    b = analyze(sdflang.loads(source))
    assert b.lipschitz is None and why in b.reason


def test_review_regressions_for_soundness_and_overflow():
    # pow(2, x) has an unbounded derivative over all of space: no bound, not 0
    b = analyze(sdflang.loads("sdf f(p) = 1.0 / (1.0 + pow(2.0, p.x)) + p.y;"))
    assert b.lipschitz is None or b.lipschitz >= 1.0138
    # huge constants: a huge bound, no OverflowError
    assert analyze(sdflang.loads("sdf f(p) = length(p * 1e200);")).lipschitz == pytest.approx(1e200, rel=1e-6)
    # two min reductions over the same centre share their floor nodes but each is clamped
    src = "sdf f(p) = (min c in cells2(p) { length(c.cell + 0.5 - p) }) + (min c in cells2(p) { length(c.cell + 0.4 - p) });"
    assert analyze(sdflang.loads(src)).lipschitz == pytest.approx(2.0)


def test_tiny_bounds_do_not_underflow_to_zero():
    src = "fn h(x: float) = x * 1e-160;\nsdf f(p) = h(h(p.x));\n"
    b = analyze(sdflang.loads(src))
    assert b.lipschitz == pytest.approx(1e-320, rel=1e-3) and b.lipschitz > 0


@pytest.mark.parametrize("source,true_max", [
    # gyroid: sup |grad| = sqrt(3) k (at points such as x = y = z = pi/4 / k)
    ("sdf s(p) { let q = p * 3.0; (sin(q.x) * cos(q.y) + sin(q.y) * cos(q.z) + sin(q.z) * cos(q.x)) / 3.0 }",
     math.sqrt(3.0)),
    ("sdf s(p) = sin(p.x) * sin(p.y) * sin(p.z) + sin(p.x) * cos(p.y) * cos(p.z)"
     " + cos(p.x) * sin(p.y) * cos(p.z) + cos(p.x) * cos(p.y) * sin(p.z);", math.sqrt(3.0)),
])
def test_angle_refinement_is_sound_and_tight(source, true_max):
    prog = sdflang.loads(source)
    b = analyze(prog)
    assert true_max <= b.lipschitz <= 1.5 * true_max
    _check_pairs(prog, None, b.lipschitz, *_pairs(np.random.default_rng(8), 4000))


def test_box_and_torus_bounds_are_exact():
    """sd_box adds a part that varies only outside and one that varies only inside (the gated-sum
    rule); the torus' outer length has components varying along disjoint axes. Both are 1, and the
    rules do not fire where the terms can vary together."""
    src = "import shapes;\nsdf b(p) = sd_box(p, vec3(0.3, 0.2, 0.5));\nsdf t(p) = sd_torus(p, 0.6, 0.2);\n"
    prog = sdflang.loads(src)
    assert analyze(prog, "b").lipschitz == pytest.approx(1.0)
    assert analyze(prog, "t").lipschitz == pytest.approx(1.0)
    # not gated: the first term also varies where max(q) <= 0
    loose = sdflang.loads("sdf f(p) { let q = abs(p) - 0.3; length(q) + min(max(q.x, max(q.y, q.z)), 0.0) }")
    assert analyze(loose).lipschitz == pytest.approx(2.0)
    # not disjoint: both components vary along x
    shared = sdflang.loads("sdf f(p) = length(vec2(length(p.xz) - 0.5, p.x));")
    b = analyze(shared).lipschitz
    assert b > 1.3
    x = np.random.default_rng(3).normal(size=(20000, 3))
    h = 1e-6
    g = np.stack([(shared.evaluate(x + h * e, double=True) - shared.evaluate(x - h * e, double=True)) / (2 * h)
                  for e in np.eye(3)], axis=1)
    assert np.linalg.norm(g, axis=1).max() <= b


# --- rotations: orthogonal matrices keep the slope of the vector they rotate ------------------
ROTATIONS = """
import shapes;
param a: float = 0.7 in [0.0, 6.3];
param b: float = -0.4 in [-3.0, 3.0];
sdf ball(p) = length(rotate_y(a) * p) - 0.5;
sdf box(p) = sd_box(rotate_z(b) * (rotate_x(a) * (p - vec3(0.1, 0.2, 0.3))), vec3(0.3, 0.2, 0.6));
sdf row(p) = (rotate_x(a) * (rotate_y(2.0 * a) * p)).z;
sdf shear(p) = length(vec2(cos(a) * p.x - sin(a) * p.y, cos(a) * p.x + sin(a) * p.y));
sdf twisted(p) {
    let q = clamp(p, vec3(-1.0, -0.5, -2.0), vec3(1.0, 0.5, 2.0));
    sd_box(rotate_z(0.5 * q.z) * q, vec3(0.3, 0.2, 0.6))
}
"""


def test_rotations_by_params_keep_the_bound_one_over_the_ranges():
    """R p for a rotation R by a param angle (or two nested ones) has slope 1 for every angle:
    the bound is 1 at the defaults and over the params' ranges, where each entry of R ranges over
    [-1, 1] and the entrywise bound was 1.41 (one rotation) or 1.73 (two)."""
    prog = sdflang.loads(ROTATIONS)
    for entry in ("ball", "box", "row"):
        for over in (False, True):
            assert analyze(prog, entry, over_ranges=over).lipschitz == pytest.approx(1.0, rel=1e-8), (entry, over)
    rng = np.random.default_rng(21)
    a, b = _pairs(rng, 5000)
    for angle in (0.0, 1.3, 2.9, 4.4, 6.2):
        for entry in ("ball", "box", "row"):
            _check_pairs(prog, entry, 1.0 + 1e-8, a, b, params={"a": angle, "b": angle - 3.0})


def test_a_matrix_of_sines_that_is_not_a_rotation_keeps_its_larger_bound():
    """(cos a x - sin a y, cos a x + sin a y) looks like a rotation but is not orthogonal: at a = 0
    it is (x, x), of slope sqrt(2), which the bound must cover."""
    prog = sdflang.loads(ROTATIONS)
    L = analyze(prog, "shear", params={"a": 0.0}).lipschitz
    assert L >= math.sqrt(2.0)
    assert analyze(prog, "shear", over_ranges=True).lipschitz >= math.sqrt(2.0)
    x = np.array([[1.0, 0.0, 0.0]])
    slope = (prog.evaluate(x * 1.001, entry="shear", params={"a": 0.0}, double=True)
             - prog.evaluate(x, entry="shear", params={"a": 0.0}, double=True))[0] / 0.001
    assert slope == pytest.approx(math.sqrt(2.0), rel=1e-9)


def test_a_rotation_by_a_varying_angle_adds_the_radius_times_the_angles_slope():
    """R(a(q)) q with a = 0.5 q.z on the clamped box |x| <= 1, |y| <= 0.5: d(R q) = R dq + R' q da,
    so the slope is at most 1 + sup |(q.x, q.y)| L(a) = 1 + 0.5 sqrt(1.25) (the entrywise bound
    was 1 + 2 * 1.5 * 0.5 = 2.5 and more). The bound holds on pairs and where the box is steepest."""
    prog = sdflang.loads(ROTATIONS)
    L = analyze(prog, "twisted").lipschitz
    assert L == pytest.approx(1.0 + 0.5 * math.hypot(1.0, 0.5), rel=1e-8)
    rng = np.random.default_rng(22)
    a, b = _pairs(rng, 20000)
    _check_pairs(prog, "twisted", L, a, b)
    c = rng.uniform(-1.2, 1.2, (20000, 3))
    assert _finite_difference_max(prog, "twisted", c) <= L


@pytest.mark.parametrize("body", [
    "sd_box(rotate_y(0.8 * q.x + 0.3 * q.z) * q, vec3(0.3, 0.2, 0.6))",
    "length(rotate_x(sin(2.0 * q.y)) * (q + 0.2 * sin(q * 3.0))) - 0.4",
    "(rotate_z(q.x * q.y) * q).x + 0.5 * (rotate_z(q.x * q.y) * q).y",
    "sd_box(rotate_x(a) * (rotate_z(1.5 * q.z) * q), vec3(0.5, 0.1, 0.3))",
])
def test_rotations_by_varying_angles_are_sound(body):
    """Rotations whose angle depends on the point (and on a ranged param): the bound holds on
    random pairs, where finite differences are largest, and at several param values."""
    prog = sdflang.loads("import shapes; param a: float = 0.4 in [-3.0, 3.0];\n"
                         "sdf f(p) { let q = clamp(p, vec3(-1.0, -0.7, -1.2), vec3(1.0, 0.7, 1.2)); " + body + " }")
    rng = np.random.default_rng(23)
    a, b = _pairs(rng, 10000)
    c = rng.uniform(-1.3, 1.3, (20000, 3))
    L = analyze(prog, over_ranges=True).lipschitz
    assert L is not None and math.isfinite(L)
    for angle in (-2.9, 0.4, 1.7):
        _check_pairs(prog, "f", L, a, b, params={"a": angle})
        _check_pairs(prog, "f", L, c, c + rng.normal(0, 1e-4, c.shape), params={"a": angle})
    assert _finite_difference_max(prog, "f", c) <= analyze(prog).lipschitz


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
