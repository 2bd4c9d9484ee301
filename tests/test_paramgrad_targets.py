"""`sdfc compile --function param-grad` (issue #28, part 2): P_param_grad in every target, the
value and derivatives of sdflang.paramgrad's IR. C and OpenCL run it (in double, against the
reference evaluator's float64 derivatives, which tests/test_paramgrad.py checks against finite
differences); GLSL passes glslangValidator, WGSL wgpu's compiler (naga), CUDA nvcc."""

from __future__ import annotations

import ctypes
import subprocess
from pathlib import Path

import numpy as np
import pytest
from test_backends import require
from test_cuda import nvcc  # noqa: F401 (the fixture: nvcc, or a skip naming what installs it)

import sdflang
from sdflang.backends import Options, emit, runners
from sdflang.backends.emitter import default_prefix, symbol
from sdflang.cli import main
from sdflang.paramgrad import evaluate_param_grad

ROOT = Path(__file__).resolve().parent.parent
PROGRAMS = [ROOT / "examples" / "dataset" / f"{n}.sdf" for n in ("gyroid_3d", "spheres_2d", "fibers_2d", "porous_28d")]
PROGRAMS += [ROOT / "examples" / "scenes" / "multiscale_particles.sdf", ROOT / "examples" / "figures" / "rock_pile.sdf"]


def _points(n=300) -> np.ndarray:
    return np.random.default_rng(5).uniform(-0.5, 0.5, (n, 3))


def _expected(prog, entry):
    v, g = evaluate_param_grad(prog, _points(), entry)
    return np.concatenate([v[:, None], g], axis=1)


def _setup(path):
    """The program, its first entry's name and prefix, and the outputs of P_param_grad (1 + n)."""
    prog = sdflang.load(path)
    e = prog.entries[0].name
    return prog, e, default_prefix(e), 1 + sum(p.type.size for p in prog.params)


def _close(got, want):
    scale = np.maximum(1.0, np.abs(want))
    assert np.all(np.abs(got - want) <= 1e-9 * scale), float(np.max(np.abs(got - want) / scale))


@pytest.mark.parametrize("path", PROGRAMS, ids=lambda p: p.stem)
def test_c_param_grad_matches_the_reference(path):
    require("c")
    prog, e, prefix, n = _setup(path)
    header = emit(prog, e, Options("c", double=True, math="precise", param_grad=True))
    P = symbol(prefix, "params")
    src = (f"{header}\nvoid run(const double *pts, double *out, long n);\n"
           f"void run(const double *pts, double *out, long n) {{\n    const {P} params = {symbol(prefix, 'defaults')}();\n"
           f"    for (long i = 0; i < n; ++i) {{\n        {symbol(prefix, 'param_grad')}(pts[3 * i], pts[3 * i + 1], "
           f"pts[3 * i + 2], &params, out + {n} * i);\n    }}\n}}\n")
    lib = runners.compile_c_source(src)
    pts = np.ascontiguousarray(_points())
    out = np.zeros((len(pts), n))
    lib.run.argtypes = [ctypes.c_void_p, ctypes.c_void_p, ctypes.c_long]
    lib.run(pts.ctypes.data, out.ctypes.data, len(pts))
    _close(out, _expected(prog, e))


@pytest.mark.parametrize("path", PROGRAMS, ids=lambda p: p.stem)
def test_opencl_param_grad_matches_the_reference(path):
    require("opencl")
    import pyopencl as cl

    prog, e, prefix, n = _setup(path)
    src = emit(prog, e, Options("opencl", double=True, math="precise", param_grad=True))
    src += (f"\n__kernel void run(__global const double *pts, __global double *out) {{\n"
            f"    const size_t i = get_global_id(0);\n    const {symbol(prefix, 'params')} params = "
            f"{symbol(prefix, 'defaults')}();\n    double r[{n}];\n"
            f"    {symbol(prefix, 'param_grad')}(pts[3 * i], pts[3 * i + 1], pts[3 * i + 2], &params, r);\n"
            f"    for (int k = 0; k < {n}; ++k) {{ out[{n} * i + k] = r[k]; }}\n}}\n")
    ctx, queue = runners.opencl_context()
    program = runners.build_cl_program(ctx, src, ["-cl-std=CL1.2"])
    pts = np.ascontiguousarray(_points())
    mf = cl.mem_flags
    d_pts = cl.Buffer(ctx, mf.READ_ONLY | mf.COPY_HOST_PTR, hostbuf=pts)
    out = np.zeros((len(pts), n))
    d_out = cl.Buffer(ctx, mf.WRITE_ONLY, out.nbytes)
    program.run(queue, (len(pts),), None, d_pts, d_out)
    cl.enqueue_copy(queue, out, d_out)
    queue.finish()
    _close(out, _expected(prog, e))


@pytest.mark.parametrize("path", PROGRAMS[:3], ids=lambda p: p.stem)
def test_glsl_and_wgsl_param_grad_compile(path):
    prog, e, _, n = _setup(path)
    glsl = emit(prog, e, Options("glsl", param_grad=True))
    assert f"void {symbol(default_prefix(e), 'param_grad')}(vec3 p, " in glsl and f"out float result[{n}]" in glsl
    wgsl = emit(prog, e, Options("wgsl", param_grad=True))
    assert f"-> array<f32, {n}>" in wgsl
    require("glslang")
    runners.validate_glsl(glsl, default_prefix(e), "450")
    runners.validate_glsl(emit(prog, e, Options("glsl", glsl_version="300es", param_grad=True)), default_prefix(e),
                          "300es")
    require("wgsl")
    from sdflang.backends.runner_wgsl import wgpu_device

    wgpu_device().create_shader_module(code=wgsl)   # naga rejects invalid WGSL here


def test_cuda_param_grad_compiles(nvcc, tmp_path):  # noqa: F811 (the fixture imported above)
    prog = sdflang.load(PROGRAMS[0])
    src = emit(prog, None, Options("cuda", param_grad=True))
    assert "static __host__ __device__ inline void gyroid_3d_param_grad(" in src
    (tmp_path / "g.cu").write_text(src + "\nextern \"C\" __global__ void run(const float *p, float *out) {\n"
                                   "    const gyroid_3d_params params = gyroid_3d_defaults();\n"
                                   "    gyroid_3d_param_grad(p[0], p[1], p[2], &params, out);\n}\n")
    proc = subprocess.run([nvcc, "-ptx", "-arch=compute_75", "--fmad=false", "-o", "g.ptx", "g.cu"], cwd=tmp_path,
                          capture_output=True, text=True)
    assert proc.returncode == 0, proc.stderr
    ptx = (tmp_path / "g.ptx").read_text()
    assert ".entry run(" in ptx and ptx.count("st.global") >= 4   # the value and 3 derivatives stored


def test_sdfc_compile_function_param_grad(tmp_path, capsys):
    out = tmp_path / "g.h"
    assert main(["compile", str(PROGRAMS[0]), "--target", "c", "--function", "param-grad", "-o", str(out)]) == 0
    text = out.read_text()
    assert "gyroid_3d_param_grad()" in text.split("*/")[0]      # the interface comment names it
    assert "d/d{eta, a, t}" in text
    assert main(["compile", str(PROGRAMS[0]), "--target", "c", "-o", str(out)]) == 0
    assert "param_grad" not in out.read_text()                  # only when asked for
