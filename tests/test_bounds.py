"""The Lipschitz bound as a function of the params, in the generated code (P_lipschitz) and the
normalized entry f / L: sound at any param values, the same on every backend, exact at the
defaults, +inf where nothing is known."""

from __future__ import annotations

import math
import re
from pathlib import Path

import numpy as np
import pytest
from hypothesis import given, note
from hypothesis import strategies as st
from lipschitz_helpers import _check_pairs, _pairs
from program_gen import fuzz_settings, param_overrides, programs

import sdflang
from sdflang import bounds
from sdflang.backends import Options, emit, runners
from sdflang.cli import main
from sdflang.lipschitz import analyze

ROOT = Path(__file__).resolve().parent.parent
EXAMPLES = sorted(ROOT.glob("examples/**/*.sdf"))
ONE = np.zeros((1, 3))


def _random_values(prog, rng):
    """Param values inside the declared ranges (float32 numbers, as the generated code holds them)."""
    out = {}
    for q in prog.params:
        if q.lo is None:
            out[q.name] = list(q.default)
        else:
            out[q.name] = [float(np.float32(rng.uniform(lo, hi))) for lo, hi in zip(q.lo, q.hi)]
    return {k: v[0] if len(v) == 1 else v for k, v in out.items()}


def _largest_slope(prog, entry, params, rng, n=4000):
    """The largest |f(a) - f(b)| / |a - b| over random close pairs: a lower bound of the true
    Lipschitz constant, found without the analysis."""
    a = rng.uniform(-2, 2, (n, 3))
    d = rng.normal(0, 1, (n, 3))
    d *= 1e-4 / np.linalg.norm(d, axis=1, keepdims=True)
    fa = prog.evaluate(a, entry=entry, params=params, double=True)
    fb = prog.evaluate(a + d, entry=entry, params=params, double=True)
    ok = np.isfinite(fa) & np.isfinite(fb)
    return float(np.max(np.abs(fa[ok] - fb[ok]) / 1e-4, initial=0.0))


@pytest.mark.parametrize("path", EXAMPLES, ids=lambda p: str(p.relative_to(ROOT / "examples")))
def test_runtime_bound_is_sound_at_random_params(path):
    prog = sdflang.load(path)
    rng = np.random.default_rng(5)
    for e in prog.entries:
        fn = bounds.build(prog, e.name)
        for _ in range(4):
            params = _random_values(prog, rng)
            L = fn(prog.param_values(params))
            if not math.isfinite(L):
                assert analyze(prog, e.name, params=params).lipschitz is None or fn.plan is None
                continue
            slope = _largest_slope(prog, e.name, params, rng)
            assert slope <= L * (1 + 1e-6), (e.name, params, slope, L)
            _check_pairs(prog, e.name, L, *_pairs(rng, 200), params=params)


@pytest.mark.parametrize("path", EXAMPLES, ids=lambda p: str(p.relative_to(ROOT / "examples")))
def test_at_the_defaults_it_is_the_static_bound(path):
    """At the defaults the function is the static analysis there, at the float64 defaults and at
    their float32 roundings (which float code holds): the larger of the two."""
    prog = sdflang.load(path)
    rounded = {p.name: tuple(float(np.float32(x)) for x in p.default) for p in prog.params}
    for e in prog.entries:
        static = [analyze(prog, e.name, params=values).lipschitz for values in (None, rounded)]
        want = math.inf if None in static else max(static)
        got = bounds.build(prog, e.name)(prog.param_values(None))
        assert got == pytest.approx(want, rel=1e-6)


@pytest.mark.parametrize("name", ["gyroid_1d", "gyroid_3d", "gyroid_5d", "fibers_2d", "porous_28d"])
def test_interval_code_is_as_tight_as_the_static_analysis_at_those_params(name):
    """The trig family gets the interval code: params are points in it, so k = 2 pi / a and
    eta * (1 / eta) cost nothing; only its uniform angle grid (10^3 boxes) loosens it against the
    static analysis's search over the symmetries' fundamental boxes (gyroid_3d 1.28x, gyroid_5d up
    to 1.4x at anisotropic periods)."""
    prog = sdflang.load(ROOT / f"examples/dataset/{name}.sdf")
    fn = bounds.build(prog)
    assert fn.plan is not None and fn.table is None
    rng = np.random.default_rng(8)
    for _ in range(5):
        params = _random_values(prog, rng)
        static = analyze(prog, params=params).lipschitz
        assert fn(prog.param_values(params)) <= 1.5 * static


def test_gyroid_1d_stays_sqrt3_for_every_eta():
    prog = sdflang.load(ROOT / "examples/dataset/gyroid_1d.sdf")
    fn = bounds.build(prog)
    for eta in (1.0, 3.5, 77.0, 499.0):
        assert math.sqrt(3.0) <= fn({"eta": (eta,)}) <= math.sqrt(3.0) * 1.001


def _backend_values(prog, entry, params, function):
    out = {}
    for backend in ("numpy", "c", "opencl", "glsl"):
        out[backend] = runners.evaluate(backend, prog, ONE if function == "lipschitz" else POINTS, entry, params,
                                        function=function).astype(np.float64)
    return out


POINTS = np.random.default_rng(0).uniform(-1.5, 1.5, (64, 3))


@pytest.mark.parametrize("path", EXAMPLES, ids=lambda p: str(p.relative_to(ROOT / "examples")))
def test_every_backend_computes_the_same_bound(path):
    prog = sdflang.load(path)
    rng = np.random.default_rng(3)
    for e in prog.entries:
        for trial in range(3):
            params = None if trial == 0 else _random_values(prog, rng)
            got = {b: float(v[0]) for b, v in _backend_values(prog, e.name, params, "lipschitz").items()}
            ref = got.pop("numpy")
            for backend, L in got.items():
                if math.isinf(ref):
                    assert math.isinf(L) and L > 0, (backend, L)
                else:
                    # float32 interval code, inflated by 1e-4 for its own rounding: never below the model
                    assert ref * (1 - 1e-6) <= L <= ref * (1 + 1e-3), (e.name, backend, params, L, ref)


@pytest.mark.parametrize("path", [ROOT / "examples/dataset/gyroid_3d.sdf", ROOT / "examples/dataset/spheres_2d.sdf",
                                  ROOT / "examples/hello.sdf"], ids=lambda p: p.name)
def test_normalized_entry_is_f_over_L_on_every_backend(path):
    prog = sdflang.load(path)
    params = _random_values(prog, np.random.default_rng(4))
    for e in prog.entries:
        f = prog.evaluate(POINTS, entry=e.name, params=params, double=True)
        vals = _backend_values(prog, e.name, params, "normalized")
        for backend in ("c", "opencl", "glsl"):
            L = float(runners.evaluate(backend, prog, ONE, e.name, params, function="lipschitz")[0])
            np.testing.assert_allclose(vals[backend], f / L, rtol=2e-4, atol=2e-5, err_msg=backend)
        # the normalized field is 1-Lipschitz (in the reference)
        a, b = _pairs(np.random.default_rng(6), 300)
        L = bounds.build(prog, e.name)(prog.param_values(params))
        fa = prog.evaluate(a, entry=e.name, params=params, double=True) / L
        fb = prog.evaluate(b, entry=e.name, params=params, double=True) / L
        assert np.all(np.abs(fa - fb) <= np.linalg.norm(a - b, axis=1) * (1 + 1e-6) + 1e-12)


def test_no_bound_outside_the_declared_ranges_or_for_unranged_params():
    src = ("param r: float = 0.2 in [0.1, 0.3];\nparam s: float = 2.0;\n"
           "sdf f(p) = (min c in cells2(p * s) { length(c.cell + 0.5 - p * s) - r }) / s;\n")
    prog = sdflang.loads(src)
    fn = bounds.build(prog)
    assert fn.plan is None and fn.table is not None  # a cell reduction: the table
    assert fn({"r": (0.2,), "s": (2.0,)}) == pytest.approx(analyze(prog).lipschitz)
    assert math.isfinite(fn({"r": (0.25,), "s": (2.0,)}))
    assert fn({"r": (0.25,), "s": (3.0,)}) == math.inf  # s has no range: only its default is covered
    assert fn({"r": (0.5,), "s": (2.0,)}) == math.inf  # outside [0.1, 0.3]
    assert fn({"r": (math.nan,), "s": (2.0,)}) == math.inf
    for backend in ("c", "opencl", "glsl"):
        for params, want in [({"r": 0.25}, fn({"r": (0.25,), "s": (2.0,)})), ({"r": 0.25, "s": 3.0}, math.inf)]:
            got = float(runners.evaluate(backend, prog, ONE, None, params, function="lipschitz")[0])
            assert got == pytest.approx(want, rel=1e-6), (backend, params)


def test_table_leaves_are_sound_for_the_whole_box():
    """Every leaf of the k-d tree is at least the pointwise bound anywhere in its box (the grains'
    bound grows with their cells per unit: spheres_2d's is 1 everywhere since its rescaling)."""
    prog = sdflang.load(ROOT / "examples/scenes/multiscale_particles.sdf")
    fn = bounds.build(prog, leaves=8)
    # a table per layer (its grains read their own cells per unit), at most 8 leaves each
    assert isinstance(fn.table, bounds.TableMax) and len(fn.table.tables) == 3
    assert all(1 < len(t.leaves) <= 8 for t in fn.table.tables)
    rng = np.random.default_rng(9)
    for _ in range(30):
        params = _random_values(prog, rng)
        assert fn(prog.param_values(params)) >= analyze(prog, params=params).lipschitz * (1 - 1e-9)


def test_no_params_means_a_constant():
    prog = sdflang.loads("sdf s(p) = length(p) - 1.0;")
    text = emit(prog, None, Options("c"))
    # the static bound 1 (inflated by 1e-9 for rounding), rounded up to a float32: 1 + 2^-23
    assert "s_lipschitz" in text and "return 1.0000001f;" in text.split("s_lipschitz(const")[1]


def test_bound_code_is_deterministic():
    prog = sdflang.load(ROOT / "examples/dataset/porous_28d.sdf")
    for target in ("c", "opencl", "glsl"):
        assert emit(prog, None, Options(target)) == emit(sdflang.load(ROOT / "examples/dataset/porous_28d.sdf"),
                                                          None, Options(target))


def test_double_precision_bound(tmp_path):
    prog = sdflang.load(ROOT / "examples/dataset/gyroid_3d.sdf")
    params = {"a": 3.0, "eta": 20.0}
    ref = bounds.build(prog)(prog.param_values(params))
    for backend in ("c", "opencl"):
        got = float(runners.evaluate(backend, prog, ONE, None, params, double=True, function="lipschitz")[0])
        assert ref * (1 - 1e-9) <= got <= ref * (1 + 1e-6)


def test_cli_eval_function_and_bound_leaves(tmp_path, capsys):
    pts = tmp_path / "p.npy"
    np.save(pts, POINTS.astype(np.float32))
    out = tmp_path / "o.npy"
    path = str(ROOT / "examples/dataset/gyroid_1d.sdf")
    assert main(["eval", path, "--points", str(pts), "-o", str(out), "--function", "lipschitz", "--set", "eta=7"]) == 0
    assert np.load(out) == pytest.approx(math.sqrt(3.0), rel=1e-3)
    assert main(["eval", path, "--points", str(pts), "-o", str(out), "--function", "normalized"]) == 0
    f = sdflang.load(path).evaluate(POINTS.astype(np.float32))
    np.testing.assert_allclose(np.load(out), f / np.float32(math.sqrt(3.0) * (1 + 1e-9)), rtol=1e-6)
    assert main(["compile", str(ROOT / "examples/dataset/spheres_2d.sdf"), "--target", "c", "--bound-leaves", "0"]) == 1
    assert "--bound-leaves 0" in capsys.readouterr().err
    assert main(["compile", str(ROOT / "examples/scenes/multiscale_particles.sdf"), "--target", "c", "--bound-leaves",
                 "2", "-o", str(tmp_path / "s.h")]) == 0
    assert len(re.findall(r"^\s+tb\d = ", (tmp_path / "s.h").read_text(), re.M)) == 6  # two leaves per layer


@fuzz_settings(60, shrink=False)
@given(gp=programs(), data=st.data())
def test_runtime_bound_holds_on_random_programs(gp, data):
    note(gp.text)
    prog = sdflang.loads(gp.text, path="<generated>")
    params = param_overrides(data.draw, gp.params)
    rng = np.random.default_rng(data.draw(st.integers(0, 2**32 - 1), label="seed"))
    a, b = _pairs(rng, 200)
    for entry in gp.entries:
        L = bounds.build(prog, entry, leaves=4)(prog.param_values(params))
        if math.isfinite(L):
            _check_pairs(prog, entry, L, a, b, params)


def test_integer_multiples_of_angles_in_the_interval_code():
    """I-WP and the Lidinoid take cos(2 x): its box is twice x's, in the model and the code alike."""
    prog = sdflang.loads("import tpms;\nparam k: float = 6.0 in [1.0, 20.0];\n"
                         "sdf iwp_k(p) = iwp(p * k) / k;\nsdf lid_k(p) = lidinoid(p * k) / k;\n", path="<tpms>")
    for entry in ("iwp_k", "lid_k"):
        fn = bounds.build(prog, entry)
        assert fn.plan is not None
        for k in (2.5, 13.0):
            ref = fn({"k": (k,)})
            slope = _largest_slope(prog, entry, {"k": k}, np.random.default_rng(2))
            assert slope <= ref
            for backend in ("c", "opencl", "glsl"):
                got = float(runners.evaluate(backend, prog, ONE, entry, {"k": k}, function="lipschitz")[0])
                assert ref * (1 - 1e-6) <= got <= ref * (1 + 1e-3), (entry, backend, got, ref)


def _sample_slope(prog, entry, params):
    return _largest_slope(prog, entry, params, np.random.default_rng(12))


@pytest.mark.parametrize("src,params", [
    # sin of a huge argument: the interval helper's reduction mod 2 pi must not lose the bound
    ("param a: float = 0.0 in [0.0, 10000000.0];\nsdf e(p) = sin(a) * sin(p.x);\n", {"a": 9999999.0}),
    # an unranged param whose float32 rounding differs from its float64 value (table leaves)
    ("param q: float = 0.50000003576;\nparam r: float = 0.5 in [0.0, 1.0];\n"
     "sdf e(p) = min(p.x * (q - 0.5) * 10000000.0, 1.0 + 0.1 * cos(r) * atan(p.y));\n", {"r": 0.25}),
])
def test_review_regressions_runtime_bound_soundness(src, params):
    prog = sdflang.loads(src, path="<review>")
    ref = bounds.build(prog)(prog.param_values(params))
    f32 = {k: float(np.float32(v)) for k, v in params.items()}
    assert _sample_slope(prog, None, params) <= ref and _sample_slope(prog, None, f32) <= ref
    for backend in ("c", "opencl", "glsl"):
        got = float(runners.evaluate(backend, prog, ONE, None, params, function="lipschitz")[0])
        assert got >= ref, (backend, got, ref)


def test_review_regressions_rounding_nan_and_names(tmp_path):
    # the literal at the defaults is rounded up: never below sqrt(3) for gyroid_1d
    prog = sdflang.load(ROOT / "examples/dataset/gyroid_1d.sdf")
    for backend in ("c", "opencl", "glsl"):
        assert float(runners.evaluate(backend, prog, ONE, None, None, function="lipschitz")[0]) >= math.sqrt(3.0)
    # NaN params: +inf, and the normalized field is then 0, not the raw field
    prog = sdflang.loads("param a: float = 1.0 in [0.0, 2.0];\nsdf e(p) = sin(p.x * a) / a;\n", path="<nan>")
    assert bounds.build(prog)({"a": (math.nan,)}) == math.inf
    for backend in ("c", "opencl", "glsl"):
        got = runners.evaluate(backend, prog, POINTS[:4], None, {"a": math.nan}, function="lipschitz")
        assert np.all(np.isposinf(got)), backend
    # a param named like the bound code's locals (b0) still gives warning-free C
    prog = sdflang.loads("param b0: float = 2.0 in [1.0, 3.0];\nparam k: float = 1.0 in [0.5, 2.0];\n"
                         "sdf e(p) = sin(k * p.x) * b0;\n", path="<names>")
    assert float(runners.evaluate("c", prog, ONE, None, {"k": 1.5}, function="lipschitz")[0]) >= 1.5 * 2.0


def test_review_regression_table_tries_every_param():
    src = ("param r: vec2 = vec2(0.2, 0.25) in [0.1, 0.3];\nparam s: float = 2.0 in [1.0, 8.0];\n"
           "sdf cells(p) = (min c in cells2(p * s) { length(c.cell + 0.5 - p * s) - r.x - r.y * 0.1 }) / s;\n")
    fn = bounds.build(sdflang.loads(src, path="<kd>"))
    for s in (1.5, 3.0, 7.0):
        assert fn({"r": (0.2, 0.25), "s": (s,)}) <= 1.3  # the truth is 1; one leaf gave 8


def test_model_covers_the_float32_params_of_float_code():
    """Float code holds a param as float32: sin(k p.x) at k = 0.1 has slope float32(0.1) =
    0.10000000149 there, above 0.1. The Python model of the interval code takes the larger of the
    two roundings (and inflates), as the bound at the defaults does (found by a review)."""
    prog = sdflang.loads("param k: float = 1.0 in [0.01, 5.0]; sdf s(p) = sin(k * p.x);")
    fn = bounds.build(prog)
    assert fn.plan is not None
    for k in (0.1, 0.3, 1.7):
        assert fn({"k": (k,)}) >= max(k, float(np.float32(k)))
        assert fn({"k": (k,)}) <= max(k, float(np.float32(k))) * (1 + 1e-8)
