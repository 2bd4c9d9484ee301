"""stdlib/trig.sdf: the building blocks of the seed's eq. 9 (terms, integer powers, products,
sums), octave matrices and the porous functions of eq. 28-30, each against an independent numpy
formula of its documented recipe; the gyroid and Schwarz P as instances of eq. 9 against
stdlib/tpms.sdf; octave matrix entries within [-1, 1]; constant selections that fold to one
trigonometric call in the emitted C; and the static bounds against random pairs of points and the
steepest sampled points of every wrapper entry."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
from conformance import np_rnd

import sdflang
from sdflang.backends import Options, emit
from sdflang.lipschitz import analyze

ROOT = Path(__file__).resolve().parent.parent
WRAPPER = ROOT / "spec/conformance/programs/stdlib_trig.sdf"
K = 2 * np.pi / 0.5
T1 = np.array([[1.0, 2.0, -1.0], [0.5, 3.0, 1.5], [-2.0, 1.0, 4.0]])
T2 = np.array([[3.0, -1.0, 0.0], [1.0, 2.0, -2.0], [0.0, 1.5, 5.0]])
T3 = np.array([[-1.5, 0.0, 2.0], [4.0, -3.0, 1.0], [2.5, 0.5, -1.0]])
DEFAULTS = {"phase": 0.3, "fsel": 0.0, "axis": 1.0, "kpow": 2.0, "gain": 0.5, "eta": 30.0}
# a second setting: cos on z for term_param, the power 5, another phase and gain
OTHER = {"phase": -0.6, "fsel": 1.0, "axis": 2.0, "kpow": 5.0, "gain": 0.8, "eta": 12.0}


@pytest.fixture(scope="module")
def prog():
    return sdflang.load(WRAPPER)


def _points(n, seed, scale=1.0):
    return np.random.default_rng(seed).uniform(-scale, scale, (n, 3))


# --- independent formulas ---------------------------------------------------------------------
def _t(P, f, axis, A, omega, phi):
    """A f(omega p_d + phi), f 0 sin / else cos, axis 0 x, 1 y, else z."""
    x = omega * P[:, min(axis, 2)] + phi
    return A * (np.sin(x) if f == 0 else np.cos(x))


def _octave(P, m, freq, octaves, lac, gain, seed):
    r = [float(np_rnd(np.array([seed], dtype=np.uint32), 4 * m + i)[0]) for i in range(4)]
    u = 2.0 * np.array(r[:3], dtype=float) - 1.0
    u /= np.linalg.norm(u)
    ph = 2 * np.pi * r[3]
    y = freq * (P @ u)
    n = min(max(octaves, 1), 4)
    s = sum(gain**k * np.sin(lac**k * y + ph + 2.4 * k) for k in range(n))
    return s / sum(abs(gain) ** k for k in range(n))


def _octave_matrix(P, freq, octaves, lac, gain, seed):
    """(N, 3, 3), row-major entries m = 3 i + j."""
    e = [_octave(P, m, freq, octaves, lac, gain, seed) for m in range(9)]
    return np.stack(e, axis=1).reshape(-1, 3, 3)


def _nu(X):
    s = np.sin(X[:, 0]) * np.cos(X[:, 1]) + np.sin(X[:, 1]) * np.cos(X[:, 2]) + np.sin(X[:, 2]) * np.cos(X[:, 0])
    return s**2


def _w(X):
    s = np.sin(X[:, 0]) * np.sin(X[:, 1]) + np.sin(X[:, 1]) * np.sin(X[:, 2]) + np.sin(X[:, 2]) * np.sin(X[:, 0])
    return s**2


def _porous(P, eta, A, B, C, eps):
    """eq. 28 with constant (3, 3) or point-dependent (N, 3, 3) matrices."""
    def mv(M):
        return eta * np.einsum("...ij,nj->ni", M, P) if M.ndim == 2 else eta * np.einsum("nij,nj->ni", M, P)
    return np.minimum(eps, _nu(mv(A)) + _w(mv(B)) * _nu(mv(C))) / eta


def _range(M, lo, hi):
    return lo + (M + 1) * 0.5 * (hi - lo)


def _gyroid(X):
    s, c = np.sin(X), np.cos(X)
    return s[:, 0] * c[:, 1] + s[:, 1] * c[:, 2] + s[:, 2] * c[:, 0]


def _expected(entry, P, q):
    ph, g = q["phase"], q["gain"]
    v, w = np.array([0.3, -0.2, 0.5]), np.array([1.0, -0.5, 0.25])
    return {
        "gyroid_sc_level": lambda: _gyroid(P * K) / K,
        "gyroid_ref": lambda: _gyroid(P * K) / K,
        "schwarz_p_sc_level": lambda: np.cos(P * K).sum(axis=1) / K,
        "schwarz_p_ref": lambda: np.cos(P * K).sum(axis=1) / K,
        "term_sin_x": lambda: _t(P, 0, 0, 0.8, 5.0, ph),
        "term_cos_z": lambda: _t(P, 1, 2, 1.5, 3.0, -0.7),
        "term_param": lambda: _t(P, int(q["fsel"]), int(q["axis"]), 0.6, 4.0, ph),
        "pow_const": lambda: _t(P, 0, 1, 1.0, 3.0, 0.2) ** 5 / 3.0,
        "pow_param": lambda: _t(P, 1, 0, 0.9, 2.0, ph) ** int(q["kpow"]),
        "prod2_powers": lambda: _t(P, 0, 0, 1.0, 3.0, 0.0) ** 2 * _t(P, 1, 1, 1.0, 2.0, 0.5) ** 3,
        "prod3_powers": lambda: (_t(P, 0, 0, 1.0, 3.0, 0.0) ** 3 * _t(P, 1, 1, 1.0, 2.0, 0.0) ** 2
                                 * _t(P, 0, 2, 1.2, 1.0, 0.5)),
        "sum2_width": lambda: _t(P, 0, 0, 1.0, 4.0, 0.0) + _t(P, 1, 2, 0.5, 8.0, 1.0) - 0.2,
        "sum4_fourier": lambda: (_t(P, 0, 0, 1, 5, 0) * _t(P, 0, 1, 1, 5, 0) + _t(P, 1, 1, 1, 5, ph) ** 2 * _t(P, 0, 2, 1, 5, 0)
                                 + _t(P, 1, 2, 0.5, 10, 0) ** 3
                                 + _t(P, 0, 0, 1, 2.5, 0.4) * _t(P, 1, 1, 1, 2.5, 0) * _t(P, 1, 2, 1, 2.5, 0) + 0.25) / 5.0,
        "octave_entry_0": lambda: _octave(P, 0, 3.0, 3, 2.0, 0.5, 0),
        "octave_entry_7": lambda: _octave(P, 7, 2.0, 4, 1.9, g, 5),
        "octave_single": lambda: _octave(P, 4, 4.0, 1, 2.0, 0.5, 2),
        "octave_matrix_form": lambda: (_octave_matrix(P, 2.0, 3, 2.0, g, 1) @ w) @ v,
        "octave_range_form": lambda: (_range(_octave_matrix(P, 1.5, 2, 2.0, 0.5, 3), -4.0, 7.0)
                                      @ np.array([0.2, -0.3, 0.1])) @ np.array([0.1, 0.2, -0.1]),
        "nu_field": lambda: _nu(P * 4.0) / 4.0,
        "w_field": lambda: _w(P * 4.0) / 4.0,
        "porous_const": lambda: _porous(P, q["eta"], T1, T2, T3, 0.1),
        "porous_octave": lambda: _porous(P, 10.0, *(_range(_octave_matrix(P, 0.5, 2, 2.0, 0.5, s), -4.0, 7.0)
                                                    for s in range(3)), 0.1),
    }[entry]()


ENTRIES = [e.name for e in sdflang.load(WRAPPER).entries]


@pytest.mark.parametrize("entry", ENTRIES)
def test_values_against_numpy(prog, entry):
    P = np.concatenate([_points(400, 1), _points(100, 2, scale=20.0)])
    for q in (DEFAULTS, OTHER):
        got = prog.evaluate(P, entry=entry, params=q, double=True)
        np.testing.assert_allclose(got, _expected(entry, P, q), rtol=1e-9, atol=1e-10, err_msg=f"{entry} {q}")
        got32 = prog.evaluate(P[:400], entry=entry, params=q).astype(np.float64)
        want = _expected(entry, P[:400], q)
        np.testing.assert_allclose(got32, want, rtol=1e-3, atol=2e-4 * max(1.0, np.abs(want).max()), err_msg=entry)


def test_eq9_instances_equal_tpms_functions(prog):
    """gyroid and Schwarz P written through trig_term, trig_prod2 / trig_pow and sc_sum3 give
    tpms.sdf's values: bit for bit in float32 and float64 (a zero phase and w add exact zeros)."""
    P = np.concatenate([_points(3000, 3), _points(500, 4, scale=50.0)])
    for a, b in (("gyroid_sc_level", "gyroid_ref"), ("schwarz_p_sc_level", "schwarz_p_ref")):
        for double in (False, True):
            x = prog.evaluate(P, entry=a, double=double)
            y = prog.evaluate(P, entry=b, double=double)
            assert np.array_equal(x, y), (a, double)
        assert analyze(prog, a).lipschitz == pytest.approx(analyze(prog, b).lipschitz, rel=1e-12)


def test_porous_equals_the_dataset_example(prog):
    ex = sdflang.load(ROOT / "examples/dataset/porous_28d.sdf")
    P = _points(3000, 5)
    for q in ({}, {"eta": 12.0}):
        for double in (False, True):
            assert np.array_equal(prog.evaluate(P, entry="porous_const", params=q, double=double),
                                  ex.evaluate(P, params=q, double=double))


def test_integer_powers():
    """trig_pow for every power 0..15 (constant and from a param), clamping outside, negative bases."""
    src = "import trig;\nparam k: float = 0.0;\n" + "".join(
        f"sdf c{n}(p) = trig_pow(p.x, {n});\n" for n in range(16)) + (
        "sdf neg(p) = trig_pow(p.x, -3);\nsdf big(p) = trig_pow(p.x, 40);\nsdf dyn(p) = trig_pow(p.x, int(k));\n")
    prog = sdflang.loads(src)
    P = np.zeros((7, 3))
    P[:, 0] = [-1.3, -0.7, -0.1, 0.0, 0.4, 0.9, 1.1]
    x = P[:, 0]
    for n in range(16):
        np.testing.assert_allclose(prog.evaluate(P, entry=f"c{n}", double=True), x**n, rtol=1e-14, atol=0)
        np.testing.assert_allclose(prog.evaluate(P, entry="dyn", params={"k": float(n)}, double=True), x**n,
                                   rtol=1e-14, atol=0)
    np.testing.assert_array_equal(prog.evaluate(P, entry="neg", double=True), np.ones(7))
    np.testing.assert_allclose(prog.evaluate(P, entry="big", double=True), x**15, rtol=1e-14)


def _eval_body(text, entry):
    body = text.split(f"static inline float {entry}_eval(")[1]
    return body[: body.index("\n}\n")]


def test_constant_selection_emits_one_trig_call(prog):
    body = _eval_body(emit(prog, "term_sin_x", Options("c")), "term_sin_x")
    assert body.count("sdf_fast_sin(") == 1 and "cos" not in body and "?" not in body
    body = _eval_body(emit(prog, "gyroid_sc_level", Options("c")), "gyroid_sc_level")
    assert "?" not in body and "pow" not in body
    # f and axis from params: both selections stay (sin and cos from one sincos)
    body = _eval_body(emit(prog, "term_param", Options("c")), "term_param")
    assert "sincos" in body and body.count("?") == 3


def test_octave_matrix_entries_are_octave_entries_within_unit_interval():
    rows = []
    for octaves in (1, 2, 3, 4):
        for i in range(3):
            e = "vec3(1.0, 0.0, 0.0)" if i == 0 else ("vec3(0.0, 1.0, 0.0)" if i == 1 else "vec3(0.0, 0.0, 1.0)")
            for j, comp in enumerate("xyz"):
                # (M e_i).comp is row j, column i: the entry m = 3 j + i
                rows.append(f"sdf m{octaves}_{j}{i}(p) = (octave_matrix(p, 7.0, {octaves}, lac, gain, 11) * {e}).{comp};\n"
                            f"sdf e{octaves}_{j}{i}(p) = octave_entry(p, {3 * j + i}, 7.0, {octaves}, lac, gain, 11);\n")
    prog = sdflang.loads("import trig;\nparam gain: float = 0.9;\nparam lac: float = 2.0;\n" + "".join(rows))
    P = np.concatenate([_points(4000, 6), _points(2000, 7, scale=100.0)])
    top = 0.0
    for q in ({"gain": 0.9, "lac": 2.0}, {"gain": -0.7, "lac": 1.7}, {"gain": 1.5, "lac": 2.3}, {"gain": 0.0, "lac": 2.0}):
        for octaves in (1, 2, 3, 4):
            for j in range(3):
                for i in range(3):
                    for double in (False, True):
                        m = prog.evaluate(P, entry=f"m{octaves}_{j}{i}", params=q, double=double)
                        e = prog.evaluate(P, entry=f"e{octaves}_{j}{i}", params=q, double=double)
                        assert np.array_equal(m, e)
                        assert np.all(np.abs(m) <= 1.0)
                        top = max(top, float(np.abs(m).max()))
                    np.testing.assert_allclose(e, _octave(P, 3 * j + i, 7.0, octaves, q["lac"], q["gain"], 11),
                                               rtol=1e-9, atol=1e-9)
    assert top > 0.99  # the entries fill the interval


def test_octave_entry_bound_is_the_documented_formula(prog):
    """freq sum_k |gain lacunarity|^k / sum_k |gain|^k: the largest slope of the normalized sum."""
    for entry, freq, n, lac, gain in (("octave_entry_0", 3.0, 3, 2.0, 0.5), ("octave_single", 4.0, 1, 2.0, 0.5),
                                      ("octave_entry_7", 2.0, 4, 1.9, 0.5)):
        formula = freq * sum((gain * lac) ** k for k in range(n)) / sum(gain**k for k in range(n))
        assert analyze(prog, entry).lipschitz <= formula * (1 + 1e-6)


def _bounded(prog, params):
    out = []
    for e in ENTRIES:
        L = analyze(prog, e, params=params).lipschitz
        if e == "porous_octave":
            # eta T(p) p with a point-dependent T has a Jacobian growing with |p|: no finite bound
            assert L is None
            continue
        assert L is not None and np.isfinite(L), e
        out.append((e, L))
    return out


@pytest.mark.parametrize("params", [DEFAULTS, OTHER], ids=["defaults", "other"])
def test_bounds_hold_on_random_pairs(prog, params):
    rng = np.random.default_rng(8)
    A = rng.uniform(-1.5, 1.5, (20000, 3))
    d = rng.normal(size=A.shape)
    d *= (10.0 ** rng.uniform(-4, 0, (len(A), 1))) / np.linalg.norm(d, axis=1, keepdims=True)
    B = np.concatenate([A[:10000] + d[:10000], rng.uniform(-1.5, 1.5, (10000, 3))])
    dist = np.linalg.norm(A - B, axis=1)
    for entry, L in _bounded(prog, params):
        diff = np.abs(prog.evaluate(A, entry=entry, params=params, double=True)
                      - prog.evaluate(B, entry=entry, params=params, double=True))
        assert np.all(diff <= L * dist * (1 + 1e-6)), (entry, L, float(np.max(diff / dist)))


def _slopes(prog, entry, params, P, h=1e-6):
    g = np.stack([(prog.evaluate(P + h * e, entry=entry, params=params, double=True)
                   - prog.evaluate(P - h * e, entry=entry, params=params, double=True)) / (2 * h)
                  for e in np.eye(3)], axis=1)
    n = np.linalg.norm(g, axis=1)
    u = g / np.where(n > 0, n, 1.0)[:, None]
    q = np.abs(prog.evaluate(P + h * u, entry=entry, params=params, double=True)
               - prog.evaluate(P - h * u, entry=entry, params=params, double=True)) / (2 * h)
    return n, q


def test_bounds_hold_at_the_steepest_sampled_points(prog):
    """Dense sampling, a few rounds of local search from the 16 steepest points, then the difference
    quotient along the gradient there; the schwarz_p, single-term and single-octave bounds are tight,
    so their steepest slopes come close to the bound too."""
    rng = np.random.default_rng(9)
    tight = {"schwarz_p_sc_level", "term_sin_x", "term_cos_z", "term_param", "octave_single", "sum2_width"}
    for entry, L in _bounded(prog, DEFAULTS):
        P = rng.uniform(-1, 1, (20000, 3))
        n, _ = _slopes(prog, entry, DEFAULTS, P)
        best = P[np.argsort(n)[-16:]]
        best_n = n[np.argsort(n)[-16:]]
        step = 1e-2
        for _ in range(15):
            trial = best + rng.normal(0, step, best.shape)
            tn, _ = _slopes(prog, entry, DEFAULTS, trial)
            up = tn > best_n
            best[up], best_n[up] = trial[up], tn[up]
            step *= 0.8
        _, q = _slopes(prog, entry, DEFAULTS, best)
        assert np.all(q <= L * (1 + 1e-6)), (entry, L, float(q.max()))
        if entry in tight:
            assert q.max() >= 0.99 * L, (entry, L, float(q.max()))
