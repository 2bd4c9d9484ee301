"""The static Lipschitz bounds: exact where the true value is known, sound on random programs,
sound for cell reductions against brute force, explained with spans; rotations by param and varying
angles. The angle searches' symmetries are in test_lipschitz_angles.py, the refinements (split sums,
param conditions, linear forms, periodic sub-expressions, min(c, X)) in test_lipschitz_refinements.py."""

from __future__ import annotations

import json
import math
from pathlib import Path

import numpy as np
import pytest
from conformance import brute_force_spheres, np_rnd
from hypothesis import given, note
from hypothesis import strategies as st
from lipschitz_helpers import _check_pairs, _finite_difference_max, _pairs
from program_gen import fuzz_settings, param_overrides, programs

import sdflang
from sdflang.cli import main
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
