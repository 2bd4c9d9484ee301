"""stdlib/warps.sdf: every warp against an independent numpy implementation, the Lipschitz bound of
every wrapper entry (spec/conformance/programs/stdlib_warps.sdf) against random pairs and a local
maximization of the gradient norm, the fields' signs and lower-bound property, and what the
analysis reports for warps over all of space (no bound, with the rule that failed)."""

from __future__ import annotations

import json
import math
from pathlib import Path

import numpy as np
import pytest
from lipschitz_helpers import _check_pairs, _finite_difference_max, _pairs

import sdflang
from sdflang.cli import main
from sdflang.lipschitz import analyze

ROOT = Path(__file__).resolve().parent.parent
WRAPPER = ROOT / "spec/conformance/programs/stdlib_warps.sdf"
S = np.array([0.3, 0.2, 0.6])
B = np.array([0.37, 0.37, 0.6])
BX = np.array([0.3, 0.64, 0.64])
BY = np.array([0.68, 0.2, 0.68])
UNBOUNDED = {"twist_free", "bend_free"}


# --- an independent numpy implementation --------------------------------------------------------
def rot_x(p, a):
    c, s = np.cos(a), np.sin(a)
    return np.stack([p[:, 0], c * p[:, 1] - s * p[:, 2], s * p[:, 1] + c * p[:, 2]], axis=1)


def rot_y(p, a):
    c, s = np.cos(a), np.sin(a)
    return np.stack([c * p[:, 0] + s * p[:, 2], p[:, 1], -s * p[:, 0] + c * p[:, 2]], axis=1)


def rot_z(p, a):
    c, s = np.cos(a), np.sin(a)
    return np.stack([c * p[:, 0] - s * p[:, 1], s * p[:, 0] + c * p[:, 1], p[:, 2]], axis=1)


def twist(p, k):
    return rot_z(p, k * p[:, 2])


def bend(p, k):
    return rot_z(p, k * p[:, 0])


def clamp_box(p, b):
    return np.clip(p, -b, b)


def clamp_xy(p, b):
    return np.concatenate([np.clip(p[:, :2], -b[:2], b[:2]), p[:, 2:]], axis=1)


def box_bound(p, b):
    return np.max(np.abs(p) - b, axis=1)


def sd_box(p, b):
    q = np.abs(p) - b
    return np.linalg.norm(np.maximum(q, 0.0), axis=1) + np.minimum(q.max(axis=1), 0.0)


def sd_sphere(p, r):
    return np.linalg.norm(p, axis=1) - r


def displace_waves(p, amp, freq):
    return p + amp * np.sin(freq * p[:, [1, 2, 0]])


def pile_point(p, theta, h, w):
    return (rot_y(p, theta) + h) / w


def reference(name, p):
    """The wrapper's entries, written from the documented formulas."""
    X, Y, Z = p[:, 0], p[:, 1], p[:, 2]
    if name == "twist_box":
        return np.maximum(sd_box(twist(clamp_xy(p, B), 2.0), S), box_bound(p, B))
    if name == "bend_box":
        return np.maximum(sd_box(bend(clamp_xy(p, B), 1.5), S), box_bound(p, B))
    if name == "twist_free":
        return sd_box(twist(p, 2.0), S)
    if name == "bend_free":
        return sd_box(bend(p, 1.5), S)
    if name == "rotate_x_box":
        q = clamp_box(p, BX)
        return np.maximum(sd_box(rot_x(q, 0.3 + 0.8 * q[:, 0]), S), box_bound(p, BX))
    if name == "rotate_y_box":
        q = clamp_box(p, BY)
        return np.maximum(sd_box(rot_y(q, 0.5 * np.sin(2.0 * q[:, 1])), S), box_bound(p, BY))
    if name == "rotate_z_box":
        q = clamp_xy(p, B)
        return np.maximum(sd_box(rot_z(q, 1.2 * q[:, 2] + 0.5 * q[:, 0]), S), box_bound(p, B))
    if name == "pile_rotation_box":
        q = clamp_box(p, BY)
        return np.maximum(sd_box(rot_y(q, math.radians(15.0) + math.radians(1.0) * q[:, 2]), S), box_bound(p, BY))
    if name == "twist_offset_box":
        q = clamp_xy(p, B)
        return np.maximum(sd_box(rot_z(q, 0.4 - 1.5 * q[:, 2]), S), box_bound(p, B))
    if name == "box_bound_only":
        return box_bound(p, S)
    if name == "scale_aniso_sphere":
        s = np.array([0.8, 0.4, 0.25])
        return sd_sphere(p / s, 1.0) * s.min()
    if name == "displace_sphere":
        h = 0.1 * np.stack([np.sin(3.0 * Y), np.cos(2.0 * Z), np.sin(X + Y)], axis=1)
        return sd_sphere(p + h, 0.5)
    if name == "displace_waves_box":
        return sd_box(displace_waves(p, 0.08, 4.0), S)
    if name == "pile_point_sphere":
        return sd_sphere(pile_point(p, math.radians(15.0), 0.05 * np.sin(5.0 * p[:, [2, 0, 1]]), 0.5), 0.6) * 0.5
    raise KeyError(name)


@pytest.fixture(scope="module")
def prog():
    return sdflang.load(WRAPPER)


def test_wrapper_entries_are_the_documented_ones(prog):
    names = {e.name for e in prog.entries}
    assert names == {"twist_box", "bend_box", "twist_free", "bend_free", "rotate_x_box", "rotate_y_box",
                     "rotate_z_box", "pile_rotation_box", "twist_offset_box", "box_bound_only",
                     "scale_aniso_sphere", "displace_sphere", "displace_waves_box", "pile_point_sphere"}


def test_wrapper_entries_match_numpy(prog):
    rng = np.random.default_rng(11)
    pts = np.concatenate([rng.uniform(-1, 1, (3000, 3)), rng.uniform(-5, 5, (500, 3))])
    for e in prog.entries:
        got = prog.evaluate(pts, entry=e.name, double=True)
        np.testing.assert_allclose(got, reference(e.name, pts), rtol=1e-12, atol=1e-12, err_msg=e.name)


POINT_FUNCTIONS = {
    "rotate_field_x(p, 0.4 * p.y + 0.2)": lambda p: rot_x(p, 0.4 * p[:, 1] + 0.2),
    "rotate_field_y(p, 1.1 - p.x)": lambda p: rot_y(p, 1.1 - p[:, 0]),
    "rotate_field_z(p, sin(p.x))": lambda p: rot_z(p, np.sin(p[:, 0])),
    "rotate_field_y_linear(p, 0.3, -0.7)": lambda p: rot_y(p, 0.3 - 0.7 * p[:, 2]),
    "rotate_field_z_linear(p, 0.3, -0.7)": lambda p: rot_z(p, 0.3 - 0.7 * p[:, 2]),
    "twist(p, 1.3)": lambda p: twist(p, 1.3),
    "bend(p, -0.9)": lambda p: bend(p, -0.9),
    "twist_in(p, 1.3, vec3(0.5, 0.4, 0.1))": lambda p: twist(clamp_xy(p, np.array([0.5, 0.4, 0.1])), 1.3),
    "bend_in(p, 0.8, vec3(0.5, 0.4, 0.1))": lambda p: bend(clamp_xy(p, np.array([0.5, 0.4, 0.1])), 0.8),
    "clamp_box(p, vec3(0.5, 0.4, 0.1))": lambda p: clamp_box(p, np.array([0.5, 0.4, 0.1])),
    "clamp_xy(p, vec3(0.5, 0.4, 0.1))": lambda p: clamp_xy(p, np.array([0.5, 0.4, 0.1])),
    "scale_aniso(p, vec3(0.5, 2.0, 0.25))": lambda p: p / np.array([0.5, 2.0, 0.25]),
    "displace(p, 0.3 * cos(p.zxy))": lambda p: p + 0.3 * np.cos(p[:, [2, 0, 1]]),
    "displace_waves(p, 0.2, 3.0)": lambda p: displace_waves(p, 0.2, 3.0),
    "pile_point(p, 0.26, 0.1 * sin(p), 0.4)": lambda p: pile_point(p, 0.26, 0.1 * np.sin(p), 0.4),
}


@pytest.mark.parametrize("call", POINT_FUNCTIONS, ids=lambda c: c.split("(")[0])
def test_point_warps_match_numpy(call):
    """Each component of each point-valued warp, on its own."""
    src = "import warps;\n" + "".join(f"sdf c{i}(p) = ({call}).{a};\n" for i, a in enumerate("xyz"))
    prog = sdflang.loads(src)
    pts = np.random.default_rng(12).uniform(-3, 3, (2000, 3))
    want = POINT_FUNCTIONS[call](pts)
    for i in range(3):
        np.testing.assert_allclose(prog.evaluate(pts, entry=f"c{i}", double=True), want[:, i], rtol=1e-12,
                                   atol=1e-12, err_msg=f"{call} component {i}")


def test_scalar_helpers_match_numpy():
    prog = sdflang.loads("import warps;\n"
                         "sdf bb(p) = box_bound(p, vec3(0.5, 0.4, 0.1));\n"
                         "sdf bd(p) = bounded(p.x * p.y, p, vec3(0.5, 0.4, 0.1));\n"
                         "sdf sd(p) = scale_aniso_dist(p.z, vec3(0.5, 2.0, 0.25));\n")
    pts = np.random.default_rng(13).uniform(-3, 3, (2000, 3))
    b = np.array([0.5, 0.4, 0.1])
    np.testing.assert_allclose(prog.evaluate(pts, entry="bb", double=True), box_bound(pts, b), rtol=1e-12)
    np.testing.assert_allclose(prog.evaluate(pts, entry="bd", double=True),
                               np.maximum(pts[:, 0] * pts[:, 1], box_bound(pts, b)), rtol=1e-12)
    np.testing.assert_allclose(prog.evaluate(pts, entry="sd", double=True), pts[:, 2] * 0.25, rtol=1e-12)


def test_twist_and_bend_preserve_the_radius_and_rotate_the_right_way():
    pts = np.random.default_rng(14).uniform(-2, 2, (500, 3))
    prog = sdflang.loads("import warps;\nsdf tx(p) = twist(p, 0.5).x;\nsdf ty(p) = twist(p, 0.5).y;\n"
                         "sdf bx(p) = bend(p, 0.5).x;\nsdf by(p) = bend(p, 0.5).y;\n")
    for a, b in (("tx", "ty"), ("bx", "by")):
        r = np.hypot(prog.evaluate(pts, entry=a, double=True), prog.evaluate(pts, entry=b, double=True))
        np.testing.assert_allclose(r, np.hypot(pts[:, 0], pts[:, 1]), rtol=1e-12)
    # counterclockwise: (1, 0, z) goes to (cos kz, sin kz, z)
    one = np.array([[1.0, 0.0, math.pi]])
    assert prog.evaluate(one, entry="tx", double=True)[0] == pytest.approx(0.0, abs=1e-12)
    assert prog.evaluate(one, entry="ty", double=True)[0] == pytest.approx(1.0)


# --- Lipschitz bounds -------------------------------------------------------------------------
def _grad_norms(prog, entry, pts, h=1e-6):
    g = []
    for axis in range(3):
        d = np.zeros(3)
        d[axis] = h
        g.append(prog.evaluate(pts + d, entry=entry, double=True) - prog.evaluate(pts - d, entry=entry, double=True))
    g = np.stack(g, axis=1) / (2 * h)
    n = np.linalg.norm(g, axis=1)
    return np.where(np.isfinite(n), n, 0.0), g


def _largest_slope(prog, entry, rng, n=60000, keep=30, rounds=40):
    """Dense sampling of [-1, 1]^3, hill climbing on |grad f| from the best points, then the true
    difference quotient along the gradient there (a lower bound of the Lipschitz constant)."""
    pts = rng.uniform(-1, 1, (n, 3))
    norms, _ = _grad_norms(prog, entry, pts)
    best = pts[np.argsort(norms)[-keep:]]
    best_n, _ = _grad_norms(prog, entry, best)
    step = 1e-2
    for _ in range(rounds):
        trial = best + rng.normal(0, step, best.shape)
        tn, _ = _grad_norms(prog, entry, trial)
        better = tn > best_n
        best[better], best_n[better] = trial[better], tn[better]
        step *= 0.9
    _, g = _grad_norms(prog, entry, best)
    nrm = np.linalg.norm(g, axis=1, keepdims=True)
    d = np.where(nrm > 0, g / np.where(nrm > 0, nrm, 1.0), 0.0)
    h = 1e-6
    q = np.abs(prog.evaluate(best + h * d, entry=entry, double=True)
               - prog.evaluate(best - h * d, entry=entry, double=True)) / (2 * h)
    return float(np.max(q))


# the analysis' bound at the defaults, and the largest slope found (bench/lipschitz.py's method):
# the bound must hold, and the ratio documents how tight it is (spec/stdlib.md, warps)
BOUNDS = {
    "twist_box": (2.04705, 1.344), "bend_box": (1.78489, 1.298), "rotate_x_box": (1.72408, 1.109),
    "rotate_y_box": (1.81977, 1.166), "rotate_z_box": (1.91453, 1.267), "pile_rotation_box": (1.01984, 1.005),
    "twist_offset_box": (1.79780, 1.250), "box_bound_only": (1.0, 1.0), "scale_aniso_sphere": (1.0, 1.0),
    "displace_sphere": (1.24261, 1.197), "displace_waves_box": (1.32, 1.202), "pile_point_sphere": (1.25, 1.249),
}


@pytest.mark.parametrize("entry", sorted(BOUNDS))
def test_bound_is_sound_on_pairs_and_at_the_steepest_points(prog, entry):
    L = analyze(prog, entry).lipschitz
    want, found = BOUNDS[entry]
    assert L == pytest.approx(want, rel=1e-5)
    rng = np.random.default_rng(15)
    a, b = _pairs(rng, 20000)  # random pairs in [-3, 3]^3: near (1e-3) and far
    _check_pairs(prog, entry, L, a, b)
    c = rng.uniform(-0.8, 0.8, (20000, 3))  # the warped shapes' neighbourhood, pairs 1e-4 apart
    _check_pairs(prog, entry, L, c, c + rng.normal(0, 1e-4, c.shape))
    assert _finite_difference_max(prog, entry, c) <= L * (1 + 1e-4)
    slope = _largest_slope(prog, entry, rng)
    assert slope <= L * (1 + 1e-6), (slope, L)
    assert slope >= 0.98 * found  # the search reaches the steep parts; the ratio L / slope is documented


def test_warps_over_all_space_have_no_bound_and_say_which_rule_failed(prog, capsys):
    """A twist's Jacobian has the column k (-y, x) (rotated): it grows with the radius, and the
    analysis reports the product of the rotation matrix's cos(k z) (L = k) with the unbounded p.x."""
    for entry in sorted(UNBOUNDED):
        b = analyze(prog, entry)
        assert b.lipschitz is None
        assert b.reason == "unbounded: product: sup|f| L(g) + sup|g| L(f)"
        span = b.reason_span
        assert span.source.path.endswith("warps.sdf") and span.source.text[span.start:span.end] == "rotate_z(a) * p"
    # the slope really grows with the radius: a twisted slab |y| <= 0.1 has slope about |k| r at radius r
    slab = sdflang.loads("import warps;\nsdf s(p) = abs(twist(p, 2.0).y) - 0.1;\nsdf b(p) = abs(bend(p, 2.0).y) - 0.1;")
    r = 10.0 * math.pi  # the bend's angle k x is then 20 pi: no rotation there, and the slope is k r
    far = np.array([[r, 0.05, 0.0], [-r, 0.05, 0.0]])
    for entry in ("s", "b"):
        assert analyze(slab, entry).lipschitz is None
        assert _finite_difference_max(slab, entry, far) > 2.0 * r * 0.99
    assert main(["check", str(WRAPPER), "--json"]) == 0
    doc = json.loads(capsys.readouterr().out)
    for e in doc["entries"]:
        if e["name"] in UNBOUNDED:
            assert e["lipschitz"] is None
        else:
            assert e["lipschitz"] is not None and math.isfinite(e["lipschitz"]), e["name"]


def test_exact_rules_for_constant_rotations_displacements_and_scales():
    src = ("import warps; import shapes;\n"
           "sdf rz(p) = sd_sphere(rotate_field_z(p, 0.7) - vec3(0.3, 0.0, 0.0), 0.2);\n"
           "sdf ry(p) = sd_sphere(rotate_field_y(p, 0.3) - vec3(0.0, 0.1, 0.3), 0.5);\n"
           "sdf waves(p) = sd_sphere(displace_waves(p, 0.08, 4.0), 0.5);\n"
           "sdf aniso(p) = scale_aniso_dist(sd_sphere(scale_aniso(p, vec3(2.0, 0.5, 1.5)), 1.0), vec3(2.0, 0.5, 1.5));\n"
           "sdf pile(p) = sd_sphere(pile_point(p, 0.26, vec3(0.0), 0.5), 0.6) * 0.5;\n")
    prog = sdflang.loads(src)
    want = {"rz": 1.0, "ry": 1.0, "waves": 1.0 + 0.08 * 4.0, "aniso": 1.0, "pile": 1.0}
    for entry, L in want.items():
        assert analyze(prog, entry).lipschitz == pytest.approx(L, rel=1e-8), entry


def test_bound_grows_with_the_twist_rate():
    src = ("import warps; import shapes;\nparam k: float = 1.0 in [0.0, 4.0];\n"
           "sdf t(p) = bounded(sd_sphere(twist_in(p, k, vec3(0.4, 0.4, 0.5)) - vec3(0.2, 0.0, 0.0), 0.1),"
           " p, vec3(0.4, 0.4, 0.5));\n")
    prog = sdflang.loads(src)
    bounds = [analyze(prog, params={"k": k}).lipschitz for k in (0.0, 1.0, 2.0, 4.0)]
    assert bounds[0] == pytest.approx(1.0, rel=1e-8) and bounds == sorted(bounds)
    ranged = analyze(prog, over_ranges=True).lipschitz
    assert ranged >= bounds[-1] * (1 - 1e-9)
    rng = np.random.default_rng(16)
    a, b = _pairs(rng, 5000)
    _check_pairs(prog, "t", bounds[-1], a, b, params={"k": 4.0})


# --- the fields: sign and lower bound of the distance -----------------------------------------
def _nearest(pts, surf, chunk=100):
    """The distance from each point to the nearest of the surface samples (>= the true distance)."""
    return np.concatenate([np.min(np.linalg.norm(pts[i:i + chunk, None, :] - surf[None, :, :], axis=2), axis=1)
                           for i in range(0, len(pts), chunk)])


def _box_surface(rng, n, s):
    """Uniform-ish points on the surface of the box with half-extents s."""
    q = rng.uniform(-1, 1, (n, 3)) * s
    axis = rng.integers(0, 3, n)
    q[np.arange(n), axis] = np.where(rng.random(n) < 0.5, -1.0, 1.0) * s[axis]
    return q


@pytest.mark.parametrize("entry,inverse", [
    ("twist_box", lambda q: rot_z(q, -2.0 * q[:, 2])),  # the twisted box is {p : twist(p) in box}
    ("bend_box", None),
    ("pile_rotation_box", None),
])
def test_bounded_fields_are_negative_inside_and_below_the_distance(prog, entry, inverse):
    rng = np.random.default_rng(17)
    pts = rng.uniform(-1.5, 1.5, (20000, 3))
    f = prog.evaluate(pts, entry=entry, double=True)
    warped = {"twist_box": lambda p: twist(p, 2.0), "bend_box": lambda p: bend(p, 1.5),
              "pile_rotation_box": lambda p: rot_y(p, math.radians(15.0) + math.radians(1.0) * p[:, 2])}[entry](pts)
    inside = np.all(np.abs(warped) < S, axis=1)
    assert inside.any() and (~inside).any()
    np.testing.assert_array_equal(f < 0, inside)  # the clamp box holds the whole warped shape
    if inverse is not None:  # a lower bound of the distance: f / L <= distance to surface samples
        surf = inverse(_box_surface(rng, 40000, S))
        out = pts[(~inside)][:1000]
        dist = _nearest(out, surf)
        L = analyze(prog, entry).lipschitz
        assert np.all(prog.evaluate(out, entry=entry, double=True) / L <= dist + 1e-9)


def test_anisotropic_scale_is_a_lower_bound_of_the_ellipsoid_distance(prog):
    s = np.array([0.8, 0.4, 0.25])
    rng = np.random.default_rng(18)
    u = rng.normal(size=(40000, 3))
    surf = u / np.linalg.norm(u, axis=1, keepdims=True) * s
    pts = rng.uniform(-1.2, 1.2, (1000, 3))
    f = prog.evaluate(pts, entry="scale_aniso_sphere", double=True)
    dist = _nearest(pts, surf)
    assert np.all(np.abs(f) <= dist + 1e-9)  # the nearest sample is no nearer than the surface
    np.testing.assert_array_equal(f < 0, np.linalg.norm(pts / s, axis=1) < 1.0)
