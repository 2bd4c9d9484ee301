"""The six dataset programs against the seed's formulas (Sec. 3.1, eq. 14-30), written in numpy.

Each reference below is the seed's equation (with the deliberate changes stated in the
example's header comment: spheres_2d measures from eta x and uses the nearest-corner 2x2x2
cells, fibers_2d takes eq. 26 literally), computed independently of sdflang: the multilinear
hash and the PCG random numbers of spheres_2d are re-implemented in numpy uint32 in
tests/conformance.py from the description in sdflang/hashing.py and spec/language.md (only the
constants are imported). Programs are compared in float64 at tight tolerance at the ground
truth (the defaults), at the fits' initial values of Table 3 and at other values, and in
float32 at a tolerance that follows from float32 rounding of the arguments.
"""

from __future__ import annotations

import math
import re
from pathlib import Path

import numpy as np
import pytest
from conformance import neighbourhood, np_hash3, np_reach, np_rnd

import sdflang
from sdflang.ir import Op

DATASET = Path(__file__).resolve().parent.parent / "examples" / "dataset"


# --- the seed's formulas -------------------------------------------------------------------------
def gyroid_1d(P, eta):
    """eq. 14: sum_i sin(x_i eta) / eta."""
    return sum(np.sin(P[:, i] * eta) / eta for i in range(3))


def gyroid_3d(P, eta, a, t):
    """eq. 15-17: g(x eta | k, t) / eta, k = 2 pi / a."""
    k = 2.0 * np.pi / a
    x = P * eta
    g = (np.sin(k * x[:, 0]) * np.cos(k * x[:, 1]) + np.sin(k * x[:, 1]) * np.cos(k * x[:, 2])
         + np.sin(k * x[:, 2]) * np.cos(k * x[:, 0]) + t)
    return g / eta


def gyroid_5d(P, eta, a, t):
    """eq. 18-20: r(x eta | k, t) / eta, k_i = 2 pi / a_i (k1, k2, k3 for x0, x1, x2)."""
    k1, k2, k3 = (2.0 * np.pi / np.asarray(a, dtype=np.float64))
    x = P * eta
    r = (np.sin(k1 * x[:, 0]) * np.cos(k2 * x[:, 1]) + np.sin(k2 * x[:, 1]) * np.cos(k3 * x[:, 2])
         + np.sin(k3 * x[:, 2]) * np.cos(k1 * x[:, 0]) + t)
    return r / eta


def spheres_2d(P, eta, r):
    """eq. 21-24: (min_l ||q_l + PRNG(t_l(q_l)) - eta x|| - r) / eta over the 8 cells around the
    nearest cell corner, t_l the multilinear hash of q_l, PRNG three uniforms of the stream t_l;
    the min is clamped to the reach of the neighbourhood (spec/language.md, Sec. 7)."""
    x = eta * P
    best = np.full(len(P), np.inf)
    for q in neighbourhood(x, 2):
        assert q.shape == (len(P), 3)
        t = np_hash3(q[:, 0], q[:, 1], q[:, 2])
        centre = q + np.stack([np_rnd(t, 0), np_rnd(t, 1), np_rnd(t, 2)], axis=1)
        best = np.minimum(best, np.linalg.norm(centre - x, axis=1))
    best = np.minimum(best, np_reach(x, 2))
    return (best - r) / eta


def spheres_brute_force(P, eta, r, reach=2):
    """The true nearest sphere over the cells floor(eta x) + {-reach..reach}^3."""
    x = eta * P
    base = np.floor(x).astype(np.int64)
    best = np.full(len(P), np.inf)
    rng = range(-reach, reach + 1)
    for dz in rng:
        for dy in rng:
            for dx in rng:
                q = base + np.array([dx, dy, dz])
                t = np_hash3(q[:, 0], q[:, 1], q[:, 2])
                centre = q + np.stack([np_rnd(t, 0), np_rnd(t, 1), np_rnd(t, 2)], axis=1)
                best = np.minimum(best, np.linalg.norm(centre - x, axis=1))
    return (best - r) / eta, best


def _u(x):
    """eq. 27 / 29: (sin x0 cos x1 + sin x1 cos x2 + sin x2 cos x0)^2."""
    s = np.sin(x[:, 0]) * np.cos(x[:, 1]) + np.sin(x[:, 1]) * np.cos(x[:, 2]) + np.sin(x[:, 2]) * np.cos(x[:, 0])
    return s * s


def _w(x):
    """eq. 30: (sin x0 sin x1 + sin x1 sin x2 + sin x2 sin x0)^2."""
    s = np.sin(x[:, 0]) * np.sin(x[:, 1]) + np.sin(x[:, 1]) * np.sin(x[:, 2]) + np.sin(x[:, 2]) * np.sin(x[:, 0])
    return s * s


def rotate_y(x, phi):
    """T_phi: (x, y, z) -> (x cos phi + z sin phi, y, -x sin phi + z cos phi)."""
    c, s = math.cos(phi), math.sin(phi)
    return np.stack([x[:, 0] * c + x[:, 2] * s, x[:, 1], -x[:, 0] * s + x[:, 2] * c], axis=1)


def fibers_2d(P, eta, phi):
    """eq. 25-27: h(x eta | phi) / eta, h = min(u(x) + u(x1, x1, x1), u(T x) + u(T (x1, x1, x1)))."""
    x = P * eta
    d = np.repeat(x[:, 1:2], 3, axis=1)
    h = np.minimum(_u(x) + _u(d), _u(rotate_y(x, phi)) + _u(rotate_y(d, phi)))
    return h / eta


def _matvec(m, x):
    m = np.asarray(m, dtype=np.float64).reshape(3, 3)
    return np.stack([m[i, 0] * x[:, 0] + m[i, 1] * x[:, 1] + m[i, 2] * x[:, 2] for i in range(3)], axis=1)


def porous_28d(P, eta, T1, T2, T3, eps=0.1):
    """eq. 28-30: min(eps, nu(eta T1 x) + w(eta T2 x) nu(eta T3 x)) / eta."""
    return np.minimum(eps, _u(_matvec(eta * np.asarray(T1), P)) + _w(_matvec(eta * np.asarray(T2), P))
                      * _u(_matvec(eta * np.asarray(T3), P))) / eta


# Seed ground truth (Sec. 3.1; for porous the repository's fixed matrices, drawn within [-4, 7]).
T1_GT = [[1.0, 2.0, -1.0], [0.5, 3.0, 1.5], [-2.0, 1.0, 4.0]]
T2_GT = [[3.0, -1.0, 0.0], [1.0, 2.0, -2.0], [0.0, 1.5, 5.0]]
T3_GT = [[-1.5, 0.0, 2.0], [4.0, -3.0, 1.0], [2.5, 0.5, -1.0]]

GROUND_TRUTH = {
    "gyroid_1d": {"eta": 100.0},
    "gyroid_3d": {"eta": 100.0, "a": 7.0, "t": 1.2},
    "gyroid_5d": {"eta": 100.0, "a": (7.0, 10.0, 15.0), "t": 1.2},
    "spheres_2d": {"eta": 30.0, "r": 0.08},
    "fibers_2d": {"eta": 100.0, "phi": math.pi / 4},
    "porous_28d": {"eta": 30.0, "T1": T1_GT, "T2": T2_GT, "T3": T3_GT},
}
# Table 3, column Init.
INITIAL = {
    "gyroid_1d": {"eta": 300.0},
    "gyroid_3d": {"eta": 300.0, "a": 6.0, "t": 0.0},
    "gyroid_5d": {"eta": 200.0, "a": (6.0, 6.0, 6.0), "t": 6.0},
    "spheres_2d": {"eta": 150.0, "r": 0.2},
    "fibers_2d": {"eta": 200.0, "phi": math.pi},
    "porous_28d": {"eta": 50.0},
}
# Some other values inside the ranges.
OTHER = {
    "gyroid_1d": {"eta": 37.5},
    "gyroid_3d": {"eta": 12.0, "a": 2.5, "t": -2.0},
    "gyroid_5d": {"eta": 55.0, "a": (1.5, 19.0, 4.0), "t": -7.5},
    "spheres_2d": {"eta": 4.0, "r": 0.45},
    "fibers_2d": {"eta": 17.0, "phi": 2.0},
    "porous_28d": {"eta": 9.0, "T1": np.arange(9.0) - 4.0, "T2": [[7, -4, 0.5], [1, 1, 1], [0, 2, -3]],
                   "T3": [[-4.0, 6.5, 2.0], [0.0, -1.0, 3.0], [5.0, 2.5, -0.5]]},
}
REFERENCES = {
    "gyroid_1d": gyroid_1d, "gyroid_3d": gyroid_3d, "gyroid_5d": gyroid_5d,
    "spheres_2d": spheres_2d, "fibers_2d": fibers_2d, "porous_28d": porous_28d,
}
PARAM_NAMES = {
    "gyroid_1d": ["eta"],
    "gyroid_3d": ["eta", "a", "t"],
    "gyroid_5d": ["eta", "a", "t"],
    "spheres_2d": ["eta", "r"],
    "fibers_2d": ["eta", "phi"],
    "porous_28d": ["eta", "T1", "T2", "T3"],
}
SCALAR_COUNT = {"gyroid_1d": 1, "gyroid_3d": 3, "gyroid_5d": 5, "spheres_2d": 2, "fibers_2d": 2, "porous_28d": 28}
NAMES = list(REFERENCES)


def _points() -> np.ndarray:
    rng = np.random.default_rng(314159)
    unit = rng.uniform(-1.0, 1.0, (2000, 3))
    far = np.vstack([rng.uniform(-50.0, 50.0, (150, 3)), [[50.0, -50.0, 50.0], [-49.9, 0.0, 33.3], [0.0, 0.0, 0.0]]])
    return np.vstack([unit, far]).astype(np.float32).astype(np.float64)  # float32-representable


PTS = _points()
UNIT = PTS[:2000]


@pytest.fixture(scope="module")
def programs() -> dict[str, sdflang.Program]:
    return {name: sdflang.load(DATASET / f"{name}.sdf") for name in NAMES}


def _full(name: str, values: dict) -> dict:
    """Every param's value: the ground truth replaced by the given ones."""
    return {**GROUND_TRUTH[name], **values}


def _scale(name: str, params: dict) -> float:
    """A bound of the magnitude of the values: the functions are O(1) / eta."""
    return {"gyroid_1d": 3.0, "gyroid_3d": 3.0 + 3.0, "gyroid_5d": 3.0 + 10.0, "spheres_2d": 2.0,
            "fibers_2d": 18.0, "porous_28d": 0.1}[name] / params["eta"]


# --- values --------------------------------------------------------------------------------------
@pytest.mark.parametrize("which", ["ground_truth", "initial", "other"])
@pytest.mark.parametrize("name", NAMES)
def test_float64_matches_the_seed(programs, name, which):
    values = {"ground_truth": {}, "initial": INITIAL[name], "other": OTHER[name]}[which]
    full = _full(name, values)
    want = REFERENCES[name](PTS, **full)
    got = programs[name].evaluate(PTS, params=values or None, double=True)
    assert got.dtype == np.float64 and got.shape == (len(PTS),)
    # relative to the size of the values: 1e-12 of it (the references differ only in rounding)
    np.testing.assert_allclose(got, want, rtol=1e-12, atol=1e-12 * _scale(name, full))


@pytest.mark.parametrize("name", NAMES)
def test_defaults_are_the_ground_truth(programs, name):
    """Evaluating without params= equals passing the seed's ground truth explicitly."""
    prog = programs[name]
    np.testing.assert_array_equal(prog.evaluate(PTS, double=True),
                                  prog.evaluate(PTS, params=GROUND_TRUTH[name], double=True))


def _atol32(points) -> float:
    """float32 rounds the arguments eta x of sin/cos (or of the distances) by ~eps32 |eta x|; the
    functions have Lipschitz constants of a few in those arguments and are divided by eta again,
    so the error is ~eps32 |x| L, independent of eta. 10 eps32 |x|max covers L up to ~10."""
    return 10.0 * float(np.finfo(np.float32).eps) * float(np.linalg.norm(points, axis=1).max())


@pytest.mark.parametrize("which", ["ground_truth", "initial"])
@pytest.mark.parametrize("name", NAMES)
def test_float32_matches_the_seed(programs, name, which):
    values = {"ground_truth": {}, "initial": INITIAL[name]}[which]
    full = _full(name, values)
    for pts in (UNIT, PTS[2000:]):
        want = REFERENCES[name](pts, **full)
        got = programs[name].evaluate(pts, params=values or None)
        assert got.dtype == np.float32
        np.testing.assert_allclose(got.astype(np.float64), want, rtol=1e-5, atol=_atol32(pts))
    # the tolerance is meaningful: well below the size of the values in the unit cube
    assert _atol32(UNIT) < 1e-3 * np.abs(REFERENCES[name](UNIT, **full)).max()


def test_spheres_nearest_corner_cells_find_every_near_sphere(programs):
    """Wherever the nearest sphere centre lies within 0.5 cells, the 2x2x2 cells around the
    nearest corner find it: the value equals a brute force over 5x5x5 cells; elsewhere the
    clamp to the reach keeps it from exceeding the true distance."""
    for values in ({}, INITIAL["spheres_2d"], OTHER["spheres_2d"]):
        full = _full("spheres_2d", values)
        got = programs["spheres_2d"].evaluate(PTS, params=values or None, double=True)
        truth, nearest = spheres_brute_force(PTS, **full)
        near = nearest < 0.5
        assert near.sum() > 100
        np.testing.assert_allclose(got[near], truth[near], rtol=1e-12, atol=1e-14)
        assert np.all(got <= truth + 1e-12)


def test_spheres_seed_floor_cells_would_differ(programs):
    """Sanity check of the reference: the seed's literal eq. 24 (floor(eta x) + {0,1}^3) misses
    nearer spheres at some points, which is why the program uses cells2."""
    full = GROUND_TRUTH["spheres_2d"]
    x = full["eta"] * UNIT
    base = np.floor(x).astype(np.int64)
    best = np.full(len(UNIT), np.inf)
    for k in range(8):
        q = base + np.array([k % 2, (k // 2) % 2, k // 4])
        t = np_hash3(q[:, 0], q[:, 1], q[:, 2])
        best = np.minimum(best, np.linalg.norm(q + np.stack([np_rnd(t, j) for j in range(3)], 1) - x, axis=1))
    seed = (best - full["r"]) / full["eta"]
    got = programs["spheres_2d"].evaluate(UNIT, double=True)
    assert np.any(got < seed - 1e-6)


# --- params --------------------------------------------------------------------------------------
@pytest.mark.parametrize("name", NAMES)
def test_param_interface(programs, name):
    prog = programs[name]
    assert [p.name for p in prog.params] == PARAM_NAMES[name]
    assert sum(p.type.size for p in prog.params) == SCALAR_COUNT[name]
    assert [e.name for e in prog.entries] == [name]
    assert not prog.warnings
    for p in prog.params:
        truth = np.asarray(GROUND_TRUTH[name][p.name], dtype=np.float64).reshape(-1)
        np.testing.assert_array_equal(p.default, truth)
        assert p.lo is not None and p.hi is not None, p.name
        lo, hi = np.asarray(p.lo), np.asarray(p.hi)
        assert np.all(lo <= truth) and np.all(truth <= hi), p.name
        if p.name in INITIAL[name]:
            init = np.asarray(INITIAL[name][p.name], dtype=np.float64).reshape(-1)
            assert np.all(lo <= init) and np.all(init <= hi), (p.name, init, lo, hi)


def test_param_types(programs):
    types = {name: [str(p.type) for p in programs[name].params] for name in NAMES}
    assert types == {
        "gyroid_1d": ["float"], "gyroid_3d": ["float", "float", "float"], "gyroid_5d": ["float", "vec3", "float"],
        "spheres_2d": ["float", "float"], "fibers_2d": ["float", "float"], "porous_28d": ["float", "mat3", "mat3", "mat3"],
    }


def test_fibers_phi_range_is_zero_to_pi(programs):
    phi = programs["fibers_2d"].param("phi")
    assert phi.lo == (0.0,) and phi.hi == (math.pi,)
    assert phi.default == (math.pi / 4,)


def test_porous_ground_truth(programs):
    prog = programs["porous_28d"]
    assert prog.param("eta").default == (30.0,)
    for name, truth in (("T1", T1_GT), ("T2", T2_GT), ("T3", T3_GT)):
        p = prog.param(name)
        assert p.default == tuple(np.asarray(truth).reshape(-1))
        assert p.lo == (-4.0,) * 9 and p.hi == (7.0,) * 9
        assert all(-4.0 <= v <= 7.0 for v in p.default)


def test_porous_epsilon_is_a_const_one_tenth(programs):
    text = (DATASET / "porous_28d.sdf").read_text(encoding="utf-8")
    m = re.search(r"^const\s+(\w+)\s*(?::\s*float\s*)?=\s*([0-9.eE+-]+)\s*;", text, re.MULTILINE)
    assert m and float(m.group(2)) == 0.1
    assert re.search(rf"min\(\s*{m.group(1)}\s*,", text)
    # the value saturates at eps / eta and reaches it somewhere
    prog = programs["porous_28d"]
    for eta in (30.0, 50.0):
        out = prog.evaluate(UNIT, params={"eta": eta}, double=True)
        assert out.max() == pytest.approx(0.1 / eta, rel=1e-15)
        assert np.mean(out == out.max()) > 0.05
    # the epsilon is folded into a constant: a CONST 0.1 feeds the MIN at the top
    g = prog.graph
    consts = {g.nodes[i].attr for i in g.reachable([prog.entry().root]) if g.nodes[i].op is Op.CONST}
    assert 0.1 in consts


def test_porous_matrices_are_row_major(programs):
    """params= takes a mat3 as 9 row-major numbers or as 3 rows; both mean T x with T[i] the rows."""
    prog = programs["porous_28d"]
    m = np.array([[0.5, 2.0, -3.0], [6.0, -1.0, 0.25], [1.0, 4.0, -2.0]])
    want = porous_28d(UNIT, 30.0, m, T2_GT, T3_GT)
    flat = prog.evaluate(UNIT, params={"T1": tuple(m.reshape(-1))}, double=True)
    nested = prog.evaluate(UNIT, params={"T1": m.tolist()}, double=True)
    np.testing.assert_allclose(flat, want, rtol=1e-12, atol=1e-15)
    np.testing.assert_array_equal(flat, nested)
    # the transpose is a different function
    assert not np.allclose(prog.evaluate(UNIT, params={"T1": m.T.tolist()}, double=True), want)


@pytest.mark.parametrize("name", NAMES)
def test_params_change_the_output_without_reloading(programs, name):
    prog = programs[name]
    g = prog.graph
    used = {g.nodes[i].attr[0] for i in g.reachable([prog.entry().root]) if g.nodes[i].op is Op.PARAM}
    assert used == set(PARAM_NAMES[name])
    base = prog.evaluate(UNIT[:200], double=True)
    for pname, value in OTHER[name].items():
        changed = prog.evaluate(UNIT[:200], params={pname: value}, double=True)
        assert not np.allclose(changed, base), pname
    np.testing.assert_array_equal(prog.evaluate(UNIT[:200], double=True), base)


# --- rotate_y ------------------------------------------------------------------------------------
ROT_SRC = """
param phi: float = 0.3;
sdf rx(p) = (rotate_y(phi) * p).x;
sdf ry(p) = (rotate_y(phi) * p).y;
sdf rz(p) = (rotate_y(phi) * p).z;
"""


@pytest.mark.parametrize("phi", [0.3, math.pi / 4, math.pi / 2, math.pi, -1.1, 2.0])
def test_rotate_y_direction(phi):
    prog = sdflang.loads(ROT_SRC)
    pts = UNIT[:300]
    c, s = math.cos(phi), math.sin(phi)
    want = {"rx": pts[:, 0] * c + pts[:, 2] * s, "ry": pts[:, 1], "rz": -pts[:, 0] * s + pts[:, 2] * c}
    for entry, w in want.items():
        np.testing.assert_allclose(prog.evaluate(pts, entry=entry, params={"phi": phi}, double=True), w,
                                   rtol=1e-14, atol=1e-15, err_msg=entry)
    # (1, 0, 0) goes to (cos, 0, -sin): right-handed about +y
    e1 = np.array([[1.0, 0.0, 0.0]])
    got = [prog.evaluate(e1, entry=e, params={"phi": phi}, double=True)[0] for e in ("rx", "ry", "rz")]
    np.testing.assert_allclose(got, [c, 0.0, -s], atol=1e-15)
