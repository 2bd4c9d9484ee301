"""sdflang's own float32 math (`--math fast`): the maximum errors that spec/abi.md states, measured
against float64, and bit-identical values from the numpy model (sdflang/fastmath.py) and the C,
OpenCL and GLSL preludes."""

from __future__ import annotations

import numpy as np
import pytest
from test_backends import require

from sdflang import fastmath as fm
from sdflang.backends import dialects, runners

F = np.float32
UNARY = ["sin", "cos", "tan", "exp", "log", "atan", "asin", "acos"]
BINARY = ["atan2", "pow"]
REFERENCE = {"sin": np.sin, "cos": np.cos, "tan": np.tan, "exp": np.exp, "log": np.log, "atan": np.arctan,
             "asin": np.arcsin, "acos": np.arccos, "atan2": np.arctan2, "pow": np.power}


def ulps(got, exact) -> np.ndarray:
    """|got - exact| in units of the float32 spacing at the exact value (float64)."""
    exact32 = np.abs(exact).astype(F)
    spacing = np.spacing(np.where(np.isfinite(exact32), exact32, F(3e38))).astype(np.float64)
    return np.abs(got.astype(np.float64) - exact) / spacing


def finite_exact(exact) -> np.ndarray:
    with np.errstate(over="ignore"):
        return np.isfinite(exact.astype(F))


# --- errors against float64, over the ranges spec/abi.md states -----------------------------------
RNG = np.random.default_rng(11)


def _spread(lo, hi, n):
    return RNG.uniform(lo, hi, n).astype(F)


@pytest.mark.parametrize("name", ["sin", "cos"])
def test_sin_cos_error(name):
    x = np.concatenate([_spread(-65536, 65536, 600_000), _spread(-8, 8, 300_000),
                        # the float32 values nearest multiples of pi / 2: where the result is smallest
                        (np.arange(-41000, 41000, 7) * (np.pi / 2)).astype(F)])
    exact = REFERENCE[name](x.astype(np.float64))
    got = getattr(fm, name)(x)
    err = np.abs(got.astype(np.float64) - exact)
    u = ulps(got, exact)
    assert err.max() <= 1.2e-7  # absolute, everywhere in |x| <= 65536
    assert u[np.abs(exact) >= 2.0**-7].max() <= 3.0
    # near the zeros the reduction's absolute error (about 2e-12) adds to the ulps
    assert np.all(err <= 3 * np.spacing(np.abs(exact).astype(F)) + 4e-12)
    assert np.all(np.abs(got) <= 1)
    huge = np.array([1e30, -3e38, 2.0**24, np.float32(2.0**25) + 2], dtype=F)
    assert np.all(np.abs(getattr(fm, name)(huge)) <= 1)


def test_sincos_clamp_leaves_the_exact_range_alone():
    """sincos clamps the reduced argument to [-0.8, 0.8]. Within |x| <= 65536 it never reaches
    that (at most (0.5 + 0.0037) pi / 2 = 0.7912: the rounding of x * 2/pi moves j by 0.0037), so
    the clamp changes no bit there; beyond, the reduction is inexact and the values stay in [-1, 1]."""
    # the float32 values nearest the midpoints between multiples of pi / 2, where |r| is largest
    mid = ((np.arange(-41722, 41722) + 0.5) * (np.pi / 2)).astype(F)
    x = np.concatenate([mid, np.nextafter(mid, F(np.inf)), np.nextafter(mid, F(-np.inf)),
                        _spread(-65536, 65536, 400_000)])
    r, _ = fm._reduce(x)
    assert float(np.max(np.abs(r))) <= (0.5 + 0.0037) * np.pi / 2 < float(fm.R_MAX)
    assert np.array_equal(fm._clamp_r(r), r)
    far = np.concatenate([_spread(65536, 2.0**30, 200_000), -_spread(65536, 2.0**30, 200_000)])
    s, c = fm.sincos(far)
    assert np.all(np.abs(s) <= 1) and np.all(np.abs(c) <= 1)


def test_tan_error():
    x = np.concatenate([_spread(-100, 100, 400_000), _spread(-1.5, 1.5, 200_000)])
    exact = np.tan(x.astype(np.float64))
    u = ulps(fm.tan(x), exact)
    assert u[np.abs(exact) >= 2.0**-7].max() <= 4.5


def test_exp_error():
    x = np.concatenate([_spread(-103, 88.7, 600_000), _spread(-1, 1, 200_000)])
    exact = np.exp(x.astype(np.float64))
    normal = exact >= 1.2e-38
    assert ulps(fm.exp(x), exact)[normal].max() <= 1.5
    assert np.abs(fm.exp(x)[~normal].astype(np.float64) - exact[~normal]).max() <= 2.0**-149
    assert fm.exp(F(88.73)) == np.inf and fm.exp(F(-104.0)) == 0 and fm.exp(F(-np.inf)) == 0


def test_log_error():
    x = np.concatenate([np.exp(RNG.uniform(-103, 88.7, 600_000)).astype(F), _spread(0.5, 2, 200_000),
                        RNG.integers(1, 2**23, 1000).astype(np.uint32).view(F)])  # subnormals
    exact = np.log(x.astype(np.float64))
    assert ulps(fm.log(x), exact).max() <= 1.5


@pytest.mark.parametrize("name", ["atan", "asin", "acos"])
def test_inverse_trig_error(name):
    if name == "atan":
        x = np.concatenate([_spread(-5, 5, 400_000), np.tan(RNG.uniform(-1.5707, 1.5707, 400_000)).astype(F)])
    else:
        x = _spread(-1, 1, 600_000)
    exact = REFERENCE[name](x.astype(np.float64))
    assert ulps(getattr(fm, name)(x), exact).max() <= 4.0


def test_atan2_error():
    y, x = RNG.normal(size=(2, 600_000)).astype(F)
    exact = np.arctan2(y.astype(np.float64), x.astype(np.float64))
    assert ulps(fm.atan2(y, x), exact).max() <= 4.0


def test_pow_error():
    """Relative error grows with |y ln x| (one float32 rounding of y * log x): spec/abi.md states
    at most 2 + 2 |y ln x| ulp."""
    x = np.exp(RNG.uniform(-6, 6, 600_000)).astype(F)
    y = RNG.uniform(-10, 10, 600_000).astype(F)
    exact = np.power(x.astype(np.float64), y.astype(np.float64))
    ok = finite_exact(exact) & (exact >= 1.2e-38)
    allowed = 2 + 2 * np.abs(y.astype(np.float64) * np.log(x.astype(np.float64)))
    assert np.all(ulps(fm.pow(x, y), exact)[ok] <= allowed[ok])


@pytest.mark.parametrize("x, y", [(-2, 3), (-2, 2), (-2, 0.5), (-0.0, -3), (-0.0, 3), (0.0, -1), (1, np.nan),
                                  (np.nan, 0), (-np.inf, 0.5), (-np.inf, -0.5), (-1, np.inf), (-1, -np.inf), (-np.inf, 3), (-np.inf, -3),
                                  (2, np.inf), (0.5, np.inf), (0.5, -np.inf), (np.inf, -1), (-8, 1 / 3),
                                  (0.0, 0.0), (np.inf, 0.0)])
def test_pow_special_cases_are_c99s(x, y):
    import ctypes
    import ctypes.util

    powf = ctypes.CDLL(ctypes.util.find_library("m")).powf  # C99's powf, independent of numpy's special cases
    powf.argtypes, powf.restype = [ctypes.c_float, ctypes.c_float], ctypes.c_float
    got, want = fm.pow(F(x), F(y)), F(powf(F(x), F(y)))
    assert (np.isnan(got) and np.isnan(want)) or (got == want and np.signbit(got) == np.signbit(want))


@pytest.mark.parametrize("y, x", [(0.0, -0.0), (-0.0, -0.0), (0.0, 0.0), (-0.0, 0.0), (1.0, 0.0), (-1.0, -0.0),
                                  (np.inf, np.inf), (-np.inf, -np.inf), (np.inf, -np.inf), (1.0, -np.inf),
                                  (-1.0, np.inf), (np.inf, 1.0), (3.0, -4.0)])
def test_atan2_special_cases_are_c99s(y, x):
    got, want = fm.atan2(F(y), F(x)), np.arctan2(F(y), F(x))
    assert ulps(np.asarray(got), np.float64(want)) <= 1 and np.signbit(got) == np.signbit(want)


@pytest.mark.parametrize("x", [0.0, -0.0, np.inf, -np.inf, np.nan, 1e-45, -1.0])
def test_special_values(x):
    x = F(x)
    with np.errstate(all="ignore"):
        for name in ("exp", "log", "atan", "sin", "cos"):
            got, want = getattr(fm, name)(x), REFERENCE[name](np.float64(x))
            assert (np.isnan(got) and np.isnan(want)) or got == want or ulps(np.asarray(got), want) <= 1, (name, got, want)
    assert np.signbit(fm.atan(F(-0.0)))  # (sin(-0) is +0: the reduction does not keep the sign of zero)


# --- the same bits on every target ----------------------------------------------------------------------
def bit_inputs() -> tuple[np.ndarray, np.ndarray]:
    rng = np.random.default_rng(5)
    special = np.array([0, -0.0, np.inf, -np.inf, np.nan, 1e-45, -1e-45, 1.17e-38, 1, -1, 0.5, 2, 3, -3, 89, 88.7,
                        -104, -87.5, 65536, 1e10, -1e30, 3.4e38, np.pi / 2, np.pi, 2.414213562373095, 0.4142135],
                       dtype=F)
    x = np.concatenate([special, rng.integers(0, 2**32, 20000, dtype=np.uint64).astype(np.uint32).view(F),
                        rng.uniform(-1000, 1000, 20000).astype(F), rng.uniform(-2, 2, 10000).astype(F)])
    y = np.concatenate([rng.integers(-5, 6, len(x) // 2).astype(F), np.roll(x, 7)[: len(x) - len(x) // 2]])
    return x, y


def model(name: str, x, y):
    return getattr(fm, name)(x, y) if name in BINARY else getattr(fm, name)(x)


def assert_same_bits(got, want, name):
    same = (got.view(np.uint32) == want.view(np.uint32)) | (np.isnan(got) & np.isnan(want))
    assert same.all(), f"{name}: {np.sum(~same)} values differ, e.g. {got[~same][:3]} vs {want[~same][:3]}"


def _c_source() -> str:
    lines = [dialects.c_dialect().prelude]
    for name in UNARY + BINARY:
        arg = "x[i], y[i]" if name in BINARY else "x[i]"
        lines.append(f"void t_{name}(const float *x, const float *y, float *o, long n) {{ (void)y; "
                     f"for (long i = 0; i < n; ++i) o[i] = sdf_fast_{name}({arg}); }}")
    lines.append("void t_sincos(const float *x, float *s, float *c, long n) { for (long i = 0; i < n; ++i) "
                 "sdf_fast_sincos(x[i], &s[i], &c[i]); }")
    return "\n".join(lines) + "\n"


@pytest.mark.parametrize("name", UNARY + BINARY)
def test_c_has_the_models_bits(name):
    import ctypes

    require("c")
    lib = runners.compile_c_source(_c_source())
    x, y = bit_inputs()
    out = np.empty_like(x)
    ptr = ctypes.c_void_p
    getattr(lib, f"t_{name}")(ptr(x.ctypes.data), ptr(y.ctypes.data), ptr(out.ctypes.data), ctypes.c_long(len(x)))
    assert_same_bits(out, model(name, x, y), name)
    if name == "sin":
        s, c = np.empty_like(x), np.empty_like(x)
        lib.t_sincos(ptr(x.ctypes.data), ptr(s.ctypes.data), ptr(c.ctypes.data), ctypes.c_long(len(x)))
        assert_same_bits(s, fm.sin(x), "sincos")
        assert_same_bits(c, fm.cos(x), "sincos")


def _cl_source() -> str:
    src = ["#pragma OPENCL FP_CONTRACT OFF", dialects.opencl_dialect().prelude]
    for name in UNARY + BINARY:
        arg = "x[i], y[i]" if name in BINARY else "x[i]"
        src.append(f"__kernel void t_{name}(__global const float *x, __global const float *y, __global float *o) "
                   f"{{ const size_t i = get_global_id(0); o[i] = sdf_fast_{name}({arg}); }}")
    return "\n".join(src) + "\n"


@pytest.mark.parametrize("name", UNARY + BINARY)
def test_opencl_has_the_models_bits(name):
    import pyopencl as cl

    require("opencl")
    ctx, queue = runners.opencl_context()
    prog = runners.build_opencl(_cl_source())
    x, y = bit_inputs()
    mf = cl.mem_flags
    xb = cl.Buffer(ctx, mf.READ_ONLY | mf.COPY_HOST_PTR, hostbuf=x)
    yb = cl.Buffer(ctx, mf.READ_ONLY | mf.COPY_HOST_PTR, hostbuf=y)
    ob = cl.Buffer(ctx, mf.WRITE_ONLY, x.nbytes)
    getattr(prog, f"t_{name}")(queue, (len(x),), None, xb, yb, ob)
    out = np.empty_like(x)
    cl.enqueue_copy(queue, out, ob)
    queue.finish()
    assert_same_bits(out, model(name, x, y), name)


_GLSL_MAIN = """
layout(local_size_x = 64) in;
layout(std430, binding = 0) readonly buffer Xs { float xs[]; };
layout(std430, binding = 1) readonly buffer Ys { float ys[]; };
layout(std430, binding = 2) writeonly buffer Os { float os[]; };
void main() {
    uint i = gl_GlobalInvocationID.x;
    float x = xs[i], y = ys[i];
    os[i] = CALL;
}
"""


@pytest.mark.parametrize("name", UNARY + BINARY)
def test_glsl_has_the_models_bits(name):
    require("glsl")
    ctx = runners.gl_context()
    call = f"sdf_fast_{name}(x, y)" if name in BINARY else f"sdf_fast_{name}(x)"
    shader = ctx.compute_shader("#version 450 core\n" + dialects.glsl_dialect().prelude + _GLSL_MAIN.replace("CALL", call))
    x, y = bit_inputs()
    # GLSL promises nothing for NaN, infinities and subnormals (GPUs and llvmpipe flush and fold
    # them): finite normal inputs with finite results only
    want = model(name, x, y)
    keep = [np.isfinite(v) & ((np.abs(v) >= 2.0**-126) | (v == 0)) for v in (x, y, want)]
    keep = keep[0] & keep[1] & np.isfinite(want)
    n = int(keep.sum()) - int(keep.sum()) % 64
    x, y = x[keep][:n], y[keep][:n]
    bufs = [ctx.buffer(x.tobytes()), ctx.buffer(y.tobytes()), ctx.buffer(reserve=x.nbytes)]
    for i, b in enumerate(bufs):
        b.bind_to_storage_buffer(i)
    shader.run(group_x=n // 64)
    ctx.finish()
    out = np.frombuffer(bufs[2].read(), dtype=F).copy()
    for b in bufs:
        b.release()
    assert_same_bits(out, model(name, x, y), name)
