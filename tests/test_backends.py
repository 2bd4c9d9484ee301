"""The generated C, OpenCL and GLSL: executed against the reference, compiled warning-free,
validated, deterministic, golden.

A backend whose toolchain is missing skips with the reason; in CI (CI=true) conftest turns
every skip into a failure, so CI runs all four evaluators.
"""

from __future__ import annotations

import os
import shutil
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

import sdflang
from sdflang.backends import Options, emit, runners
from sdflang.backends.emitter import default_prefix
from sdflang.backends.runner_wgsl import wgpu_device
from sdflang.diagnostics import SdfError

ROOT = Path(__file__).resolve().parent.parent
GOLDEN = Path(__file__).resolve().parent / "golden"
DATA = Path(__file__).resolve().parent / "data"
EXAMPLES = sorted(ROOT.glob("examples/**/*.sdf"))
BACKENDS = ["c", "opencl", "glsl"]
EXT = {"c": "h", "opencl": "cl", "glsl": "glsl"}


def require(backend: str) -> None:
    """Skip (with the reason) when a backend's toolchain is absent."""
    try:
        {"c": runners.c_compiler, "opencl": runners.opencl_context, "glsl": runners.gl_context,
         "glslang": runners.glslang_validator, "wgsl": wgpu_device}[backend]()
    except runners.BackendUnavailable as exc:
        pytest.skip(f"{backend} unavailable: {exc.diagnostics[0].message}")


def example_points(prog: sdflang.Program, far: bool = True) -> np.ndarray:
    """Random points plus edge points: the origin, cell boundaries and corners, and (with far)
    large coordinates. In float32, large coordinates make eta * x so large that one rounding
    of an intermediate (which targets may contract into an FMA) moves the result by more than
    any fixed tolerance, so float32 comparisons use far=False and float64 ones far=True."""
    rng = np.random.default_rng(7)
    pts = [rng.uniform(-1, 1, (1500, 3)), np.zeros((1, 3))]
    if far:
        pts.append(rng.uniform(-40, 40, (200, 3)))
    eta = next((p.default[0] for p in prog.params if p.name == "eta"), 1.0)
    k = rng.integers(-60, 60, (200, 3))
    pts.append(k / (2.0 * eta))  # integer and half-integer cell coordinates: ties between cells
    pts.append(np.array([[0.5, 0.5, 0.5], [-0.5, 0.5, -0.5], [1e-7, -1e-7, 0.0]]))
    return np.concatenate(pts).astype(np.float32).astype(np.float64)


def example_cases():
    for path in EXAMPLES:
        prog = sdflang.load(path)
        for e in prog.entries:
            yield pytest.param(path, e.name, id=f"{path.stem}-{e.name}")


@pytest.mark.parametrize("backend", BACKENDS)
@pytest.mark.parametrize("path,entry", list(example_cases()))
def test_examples_agree_with_reference_in_float32(backend, path, entry):
    require(backend)
    prog = sdflang.load(path)
    pts = example_points(prog, far=False)
    ref = prog.evaluate(pts, entry=entry)  # the float32 reference: same operations, same precision
    got = runners.evaluate(backend, prog, pts, entry=entry)
    assert got.dtype == np.float32 and got.shape == ref.shape
    scale = max(1.0, float(np.max(np.abs(ref))))
    np.testing.assert_allclose(got, ref, rtol=1e-4, atol=2e-6 * scale)
    # Against float64, only the random points: on a cell boundary float32 rounding may pick the
    # neighbouring cell, which is correct behaviour but a different value.
    exact = prog.evaluate(pts[:1500], entry=entry, double=True)
    np.testing.assert_allclose(got[:1500], exact, rtol=1e-3, atol=1e-5 * scale)


@pytest.mark.parametrize("backend", ["c", "opencl"])
@pytest.mark.parametrize("path,entry", list(example_cases()))
def test_examples_agree_with_reference_in_float64(backend, path, entry):
    require(backend)
    prog = sdflang.load(path)
    pts = example_points(prog)
    ref = prog.evaluate(pts, entry=entry, double=True)
    got = runners.evaluate(backend, prog, pts, entry=entry, double=True)
    assert got.dtype == np.float64
    np.testing.assert_allclose(got, ref, rtol=1e-10, atol=1e-12)


@pytest.mark.parametrize("backend", BACKENDS)
def test_params_are_runtime_inputs(backend):
    require(backend)
    prog = sdflang.load(ROOT / "examples/dataset/gyroid_5d.sdf")
    pts = example_points(prog)[:300]
    for values in ({}, {"a": (6.0, 6.0, 6.0), "t": 6.0, "eta": 200.0}, {"a": (3.0, 11.0, 19.0)}):
        ref = prog.evaluate(pts, params=values, double=True)
        got = runners.evaluate(backend, prog, pts, params=values)
        np.testing.assert_allclose(got, ref, rtol=1e-3, atol=2e-6)


@pytest.mark.parametrize("backend", BACKENDS)
def test_mat3_params_are_row_major_everywhere(backend):
    require(backend)
    prog = sdflang.load(ROOT / "examples/dataset/porous_28d.sdf")
    pts = example_points(prog)[:300]
    T = np.arange(9, dtype=float).reshape(3, 3) / 4.0 - 1.0  # asymmetric, so a transpose would show
    values = {"T1": T, "T2": T.T, "T3": -T}
    ref = prog.evaluate(pts, params=values, double=True)
    np.testing.assert_allclose(runners.evaluate(backend, prog, pts, params=values), ref, rtol=1e-3, atol=2e-6)


@pytest.mark.parametrize("backend", BACKENDS)
def test_reserved_names_compile_everywhere(backend):
    require(backend)
    prog = sdflang.load(DATA / "reserved_names.sdf")
    pts = example_points(prog)[:400]
    values = {"texture": np.arange(9) * 0.5, "float": 2.0}
    for entry in ("main", "gl_thing", "kernel"):
        ref = prog.evaluate(pts, entry=entry, params=values, double=True)
        got = runners.evaluate(backend, prog, pts, entry=entry, params=values)
        np.testing.assert_allclose(got, ref, rtol=1e-4, atol=1e-5)


def test_reserved_names_are_mangled_consistently():
    prog = sdflang.load(DATA / "reserved_names.sdf")
    for target in BACKENDS:
        text = emit(prog, "main", Options(target))
        for name in ("float", "kernel", "main", "sample", "int", "texture", "half", "restrict"):
            assert f"{name}_" in text
        assert "main_eval" in text and "sdf_gl_thing" in emit(prog, "gl_thing", Options(target))


def test_mangled_field_clash_is_an_error():
    prog = sdflang.loads("param float: float = 1.0; param float_: float = 2.0; sdf s(p) = p.x + float + float_;")
    with pytest.raises(SdfError, match="both become the struct field 'float_'"):
        emit(prog, None, Options("c"))


# --- compilers and validators ----------------------------------------------------------------------
def _compile_c(tmp_path: Path, header: str, compiler: list[str], suffix: str) -> None:
    (tmp_path / "gen.h").write_text(header)
    main = tmp_path / f"main{suffix}"
    main.write_text('#include "gen.h"\nint main(void) { return 0; }\n')
    proc = subprocess.run([*compiler, "-c", str(main), "-o", str(tmp_path / "main.o")], capture_output=True, text=True)
    assert proc.returncode == 0 and not proc.stderr, proc.stderr


@pytest.mark.parametrize("double", [False, True], ids=["float", "double"])
@pytest.mark.parametrize("path", EXAMPLES, ids=lambda p: p.stem)
def test_c_output_is_warning_free_c99_and_cxx17(tmp_path, path, double):
    prog = sdflang.load(path)
    if shutil.which("gcc") is None or shutil.which("g++") is None:
        pytest.skip("gcc and g++ are needed to check the C output")
    for e in prog.entries:
        header = emit(prog, e.name, Options("c", double=double))
        _compile_c(tmp_path, header, ["gcc", "-std=c99", "-Wall", "-Wextra", "-Werror", "-pedantic"], ".c")
        _compile_c(tmp_path, header, ["g++", "-std=c++17", "-Wall", "-Wextra", "-Werror"], ".cpp")


@pytest.mark.parametrize("version", ["450", "300es"])
@pytest.mark.parametrize("path", EXAMPLES, ids=lambda p: p.stem)
def test_glsl_passes_glslang_validator(path, version):
    require("glslang")
    prog = sdflang.load(path)
    for e in prog.entries:
        source = emit(prog, e.name, Options("glsl", glsl_version=version))
        assert source.startswith("#version 450 core\n" if version == "450" else "#version 300 es\n")
        runners.validate_glsl(source, default_prefix(e.name), version)


def test_opencl_device_selection():
    require("opencl")
    assert runners.opencl_device_name()
    env = dict(os.environ, SDFLANG_CL_DEVICE="no-such-device-anywhere")
    code = ("import sdflang.backends.runners as r\n"
            "try:\n    r.opencl_context()\nexcept r.BackendUnavailable as e:\n    print(e.diagnostics[0].message)\n")
    out = subprocess.run([sys.executable, "-c", code], env=env, capture_output=True, text=True).stdout
    assert "matches no OpenCL device" in out and "0:0" in out


# --- determinism and golden files --------------------------------------------------------------------
GOLDEN_CASES = [("dataset/gyroid_1d.sdf", t) for t in BACKENDS] + [("dataset/spheres_2d.sdf", t) for t in BACKENDS] + [
    ("dataset/porous_28d.sdf", "glsl"), ("mesoscale.sdf", "c")]


@pytest.mark.parametrize("rel,target", GOLDEN_CASES, ids=[f"{r}-{t}" for r, t in GOLDEN_CASES])
def test_golden_output(rel, target):
    prog = sdflang.load(ROOT / "examples" / rel)
    text = emit(prog, None, Options(target))
    golden = GOLDEN / f"{Path(rel).stem}.{EXT[target]}"
    if os.environ.get("SDFLANG_UPDATE_GOLDEN"):
        golden.parent.mkdir(exist_ok=True)
        golden.write_text(text)
    assert golden.exists(), f"missing golden file {golden}: run with SDFLANG_UPDATE_GOLDEN=1"
    assert text == golden.read_text(), f"{golden.name} changed: review the diff, then SDFLANG_UPDATE_GOLDEN=1"


def test_output_is_byte_identical_across_processes(tmp_path):
    script = ("import sys, sdflang\nfrom sdflang.backends import emit, Options\n"
              "p = sdflang.load(sys.argv[1])\n"
              "sys.stdout.write(''.join(emit(p, e.name, Options(t, double=d)) for e in p.entries "
              "for t in ('c', 'opencl', 'glsl') for d in (False, True) if not (t == 'glsl' and d)))\n")
    for path in (ROOT / "examples/mesoscale.sdf", ROOT / "examples/dataset/porous_28d.sdf"):
        outs = {subprocess.run([sys.executable, "-c", script, str(path)], capture_output=True,
                               env=dict(os.environ, PYTHONHASHSEED=seed)).stdout for seed in ("0", "1", "12345")}
        assert len(outs) == 1 and len(next(iter(outs))) > 1000


def test_float_literals_round_trip():
    from sdflang.backends.dialects import c_dialect
    from sdflang.backends.emitter import float_literal

    d = c_dialect()
    rng = np.random.default_rng(3)
    for v in np.concatenate([rng.normal(0, 1e3, 500), rng.normal(0, 1e-6, 200), [0.1, 1 / 3, 1e-38, 3.4e38, 2.0**-24]]):
        f32 = np.float32(v)
        lit = float_literal(float(f32), d, double=False).strip("()")
        assert np.float32(float(lit.rstrip("f"))) == f32
        lit64 = float_literal(float(v), d, double=True).strip("()")
        assert float(lit64) == float(v)


# --- the CLI ------------------------------------------------------------------------------------------
def test_sdfc_compile_writes_each_target(tmp_path, capsys):
    from sdflang.cli import main

    src = ROOT / "examples/dataset/gyroid_3d.sdf"
    for target in BACKENDS:
        out = tmp_path / f"g.{EXT[target]}"
        assert main(["compile", str(src), "--target", target, "-o", str(out)]) == 0
        assert out.read_text() == emit(sdflang.load(src), None, Options(target))
    assert main(["compile", str(src), "--target", "c", "--prefix", "gy", "--double"]) == 0
    assert "static inline double gy_eval(double px" in capsys.readouterr().out


@pytest.mark.parametrize("args,message", [
    (["--target", "glsl", "--double"], "--double is not available for GLSL"),
    (["--target", "c", "--prefix", "9bad"], "--prefix '9bad'"),
    (["--target", "c", "--prefix", "a__b"], "--prefix 'a__b'"),
    (["--target", "c", "--entry", "nope"], "no sdf entry 'nope'"),
])
def test_sdfc_compile_errors(tmp_path, capsys, args, message):
    from sdflang.cli import main

    out = tmp_path / "never.h"
    assert main(["compile", str(ROOT / "examples/dataset/gyroid_3d.sdf"), *args, "-o", str(out)]) == 1
    err = capsys.readouterr().err
    assert message in err and "Traceback" not in err
    assert not out.exists()


@pytest.mark.parametrize("backend", BACKENDS)
def test_sdfc_eval_backend(tmp_path, backend):
    require(backend)
    from sdflang.cli import main

    pts = np.random.default_rng(5).uniform(-1, 1, (64, 3)).astype(np.float32)
    np.save(tmp_path / "p.npy", pts)
    src = ROOT / "examples/hello.sdf"
    assert main(["eval", str(src), "--points", str(tmp_path / "p.npy"), "-o", str(tmp_path / "v.npy"),
                 "--backend", backend, "--entry", "ball", "--set", "radius=0.5"]) == 0
    got = np.load(tmp_path / "v.npy")
    np.testing.assert_allclose(got, np.linalg.norm(pts.astype(np.float64), axis=1) - 0.5, atol=1e-6)


def test_missing_toolchains_are_clear_errors(monkeypatch, tmp_path, capsys):
    """No OpenCL platform, no EGL, no compiler: `sdfc: error: ...` and exit 1, never a traceback."""
    pytest.importorskip("pyopencl", reason="pyopencl is needed to simulate a machine without platforms")
    import pyopencl

    from sdflang.cli import main

    np.save(tmp_path / "p.npy", np.zeros((4, 3), np.float32))
    args = ["eval", str(ROOT / "examples/dataset/gyroid_1d.sdf"), "--points", str(tmp_path / "p.npy"),
            "-o", str(tmp_path / "v.npy")]
    monkeypatch.setattr(runners, "_CL", {})
    monkeypatch.setattr(pyopencl, "get_platforms", lambda: [])
    assert main([*args, "--backend", "opencl"]) == 1
    monkeypatch.setattr(runners, "_GL", {})
    monkeypatch.setattr(runners, "_C_PREPARED", {})
    monkeypatch.setenv("CC", "")
    monkeypatch.setattr(shutil, "which", lambda name: None)
    assert main([*args, "--backend", "c"]) == 1
    err = capsys.readouterr().err
    assert "sdfc: error: no OpenCL platform found" in err
    assert "sdfc: error: the C backend needs a C compiler" in err
    assert "Traceback" not in err and not (tmp_path / "v.npy").exists()


SPECIAL = """
sdf f_fmod(p) = fmod(p.x, p.y);
sdf f_pow(p) = pow(p.x, p.y);
sdf f_atan2(p) = atan2(p.x, p.y);
sdf f_sign(p) = sign(p.x / p.y);
sdf f_div0(p) = smoothstep(0.0, 0.0, p.x) + p.y / 0.0;
sdf f_misc(p) = min(p.x, 1e39) + float(abs(uint(p.y)));
"""


@pytest.mark.parametrize("backend", BACKENDS)
def test_special_values_agree(backend):
    """Zeros, signed zeros, infinities, NaN, exact multiples: the same values as the reference
    (GLSL: the sign of a zero result may differ, and fmod is exact only for quotients below 2^24)."""
    require(backend)
    prog = sdflang.loads(SPECIAL)
    vals = [0.0, -0.0, 1.0, -1.0, 0.1, -0.1, 0.3, 3.0, -3.0, 2.5, 7.3, 100.1, np.inf, -np.inf, np.nan, -2.0]
    pts = np.array([[a, b, 0.0] for a in vals for b in vals], dtype=np.float32).astype(np.float64)
    for e in prog.entries:
        ref = prog.evaluate(pts, entry=e.name).astype(np.float64)
        got = runners.evaluate(backend, prog, pts, entry=e.name).astype(np.float64)
        same = np.isclose(got, ref, rtol=1e-5, atol=1e-6) | (np.isnan(got) & np.isnan(ref)) | (got == ref)
        if backend != "glsl":
            same &= (np.signbit(got) == np.signbit(ref)) | np.isnan(ref)
        bad = np.flatnonzero(~same)
        assert not bad.size, f"{e.name}: {[(pts[i, 0], pts[i, 1], ref[i], got[i]) for i in bad[:5]]}"
