"""The OpenCL P_gridv kernel (spec/abi.md, "Grids"): 128 consecutive points along x per work-item,
the row prefix once and the rest in 16-lane values. Its helpers (prelude_vec.cl) are their scalar
namesakes lane by lane, and the kernel gives P_grid's values bit for bit."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
from test_backends import require
from test_grid import _grid_programs, same_bits

import sdflang
from sdflang.backends import Options, emit, runners
from sdflang.backends.dialects import opencl_real_prelude, read_prelude

ROOT = Path(__file__).resolve().parent.parent

# every kind of operation in 16-lane values: int and uint arithmetic with zero and -1 divisors,
# shifts, bit operations, casts both ways, bools as masks, selects on lane and scalar conditions,
# every float function, and the three kinds of cell reduction with lane-dependent conditions
LANES = """
param eta: float = 3.7 in [1.0, 50.0];
param r: float = 0.3;

sdf ints(p) {
    let x = eta * p;
    let i = int(x.x * 7.0);
    let u = uint(abs(x.x) * 1000.0);
    let j = int(x.y * 3.0) - 2;
    let idiv = i / j + i % j + i / (i % 3) + (i % 5 - 2) * 7 / (i % 4 - 1) + (i - 2147483647 - 1) / (j % 2 - 1);
    let udiv = u / (u % 3u) + u % (u % 5u) + (u >> (u % 40u)) + (u << uint(i % 37));
    let bits = (i & 1234) | (i ^ -77) | ~i | (i >> (i % 33)) | (i << (j % 31));
    let sg = sign(i) + abs(i) + min(i, j) + int(max(u, 7u)) - -i;
    float(idiv % 1000) * 1e-3 + float(udiv % 1000u) * 1e-4 + float(bits % 100) * 1e-3 + float(sg) + float(uint(i))
        + float(int(u)) + float(bool(i) ? 1 : 2) + float(bool(u))
}

sdf bools(p) {
    let x = eta * p;
    let i = int(x.x * 7.0);
    let b = x.x > 0.2 && !(x.y < -0.1) || i % 2 == 0 || (x.x < 0.0) == (x.y > 0.0) || (x.z > 0.0) != (x.x > 1.0);
    let sel = b ? sin(x.x) : cos(x.y * 3.0 + x.x);
    let t = x.y > 0.0 ? x.x : 2.0;
    sel + float(b) + float(bool(x.x - 0.5)) + t + step(0.3, x.x) + (x.y > 0.1 ? 1.0 : x.x)
}

sdf trig(p) {
    let x = eta * p;
    tan(x.x) * 0.01 + atan(x.x) + atan2(x.x, x.y - 0.3) + asin(clamp(x.x, -1.0, 1.0)) + sin(x.x * 100.0)
        + acos(clamp(x.x * 0.5, -1.0, 1.0)) + exp(x.x) * 0.1 + log(abs(x.x) + 1e-3) + pow(abs(x.x), 1.3)
        + pow(x.x, 3.0) + cos(x.x + x.y) * sin(x.x + x.y) + sin(x.x * 1e6)
}

sdf nans(p) {
    let x = eta * p;
    pow(x.x - 1.0, 0.5) + log(x.x + 0.5) + exp(x.x * 40.0) + pow(x.x, -3.0) + atan2(x.x, 0.0)
}

sdf misc(p) {
    let x = eta * p;
    mod(x.x, 0.7) + fmod(x.x, 0.3) + smin(x.x, x.y, 0.4) + smax(x.x, x.z, r) + floor(x.x) + ceil(x.x)
        + fract(x.x) + sqrt(abs(x.x)) + sign(x.x - 0.5) + length(x) + smin(x.x, x.y, x.x - 0.5)
}

sdf cells(p) {
    let x = eta * p;
    let i = int(x.x * 7.0);
    let c = min c in cells3(x) where c.rand(1) > float(i % 3) * 0.2 { length(c.cell + c.rand3(0) - x) } else x.x;
    let s = sum c in cells2(x) where x.x > 0.1 { c.rand(2) * max(1.0 - length(c.cell + 0.5 - x), 0.0) };
    let m = max c in cells2(x) where c.rand(3) > 0.5 { c.rand(0) - length(c.cell - x) } else -1.0;
    c + s + m - r
}
"""
ORIGIN, SPACING = (-1.3, -0.7, -0.45), (0.037, 0.061, 0.083)
SHAPES = [(37, 11, 7), (300, 3, 2)]  # one partial vector; two runs of 128 points and a partial one


def _programs():
    lanes = sdflang.loads(LANES, "lanes.sdf")
    return _grid_programs() + [(lanes, e.name) for e in lanes.entries]


@pytest.mark.parametrize("math", ["fast", "precise"])
def test_gridv_is_p_grid_bit_for_bit(math):
    """At the defaults, where cell coordinates saturate (eta = 3e9), where float32 squares overflow
    (1e30) and with a NaN param. Under --math precise the library's 16-lane sin and cos may round
    differently from its scalar ones (PoCL: by an ulp, at large arguments), so the entry with
    library trig of large arguments is asked for closeness there; under native see below."""
    require("opencl")
    for prog, entry in _programs():
        for shape in SHAPES:
            for params in (None, {"eta": 3.0e9}, {"eta": 1.0e30}, {"eta": float("nan")}):
                label = f"{prog.path} {entry} {shape} {params}"
                want = runners.evaluate_grid("opencl", prog, ORIGIN, SPACING, shape, entry, params=params, math=math,
                                             vector=False)
                got = runners.evaluate_grid("opencl", prog, ORIGIN, SPACING, shape, entry, params=params, math=math,
                                            vector=True)
                if math == "precise" and entry == "trig":
                    np.testing.assert_allclose(got, want, rtol=1e-6, atol=0, err_msg=label)
                else:
                    assert same_bits(got, want), label
                if params is None and entry != "nans":
                    assert np.isfinite(got).all(), label  # the entries are finite there: the test sees values


def test_gridv_native_is_close():
    """--math native: the hardware approximations of 16 lanes need not be the scalar ones (and
    native_sin of 1e6-radian arguments is noise in both, so the trig entry is left out)."""
    require("opencl")
    for prog, entry in _programs():
        if entry in ("nans", "trig"):
            continue
        want = runners.evaluate_grid("opencl", prog, ORIGIN, SPACING, SHAPES[0], entry, math="native", vector=False)
        got = runners.evaluate_grid("opencl", prog, ORIGIN, SPACING, SHAPES[0], entry, math="native", vector=True)
        np.testing.assert_allclose(got, want, rtol=1e-4, atol=1e-4, err_msg=f"{prog.path} {entry}")


def test_gridv_matches_the_reference():
    """Independently of P_grid: the reference evaluator models --math fast bit for bit."""
    require("opencl")
    prog = sdflang.loads(LANES, "lanes.sdf")
    nx, ny, nz = SHAPES[1]
    o, s = [np.float32(v) for v in ORIGIN], [np.float32(v) for v in SPACING]
    k, j, i = np.meshgrid(np.arange(nz), np.arange(ny), np.arange(nx), indexing="ij")
    pts = np.stack([o[0] + s[0] * i.astype(np.float32), o[1] + s[1] * j.astype(np.float32),
                    o[2] + s[2] * k.astype(np.float32)], axis=-1).reshape(-1, 3)
    for e in prog.entries:
        got = runners.evaluate_grid("opencl", prog, ORIGIN, SPACING, SHAPES[1], e.name, vector=True).reshape(-1)
        assert same_bits(got, prog.evaluate(pts, entry=e.name, math="fast")), e.name


# --- the helpers, lane by lane ----------------------------------------------------------------------
_SPECIAL = [0.0, -0.0, 0.5, -0.5, 1.5, -1.5, 2.5, -2.5, 0.49999997, 1.0, -1.0, 3.0, 1e-3, 1e-40, -1e-40,
            4194303.5, 4194304.5, 8388607.5, -8388607.5, 8388608.0, 8388609.0, 16777217.0, 1e9, -1e9,
            1073741824.0, 3.4028235e38, -3.4028235e38, 1.1754944e-38, 89.5, -104.5, 120.0, -120.0,
            float("inf"), float("-inf"), float("nan"), 3.1415927, 1.5707964, 0.7853982, 2.4142137, 0.41421357]
_INTS = [0, 1, -1, 2, -2, 31, 32, 33, -33, 7, -7, 2**31 - 1, -(2**31), 12345, -12345]
# (name, argument kind: f float, i int, u uint; arity)
_HELPERS = [("mod", "f", 2), ("sign", "f", 1), ("smin", "f", 3), ("reach_axis2", "f", 1), ("reach_axis3", "f", 1),
            ("reach2", "f", 3), ("reach3", "f", 3), ("fast_clamp_r", "f", 1), ("fast_sin", "f", 1),
            ("fast_cos", "f", 1), ("fast_tan", "f", 1), ("fast_exp", "f", 1), ("fast_log", "f", 1),
            ("fast_atan", "f", 1), ("fast_atan2", "f", 2), ("fast_asin", "f", 1), ("fast_acos", "f", 1),
            ("fast_pow", "f", 2), ("rint", "f", 1),
            ("iadd", "i", 2), ("isub", "i", 2), ("imul", "i", 2), ("ineg", "i", 1), ("iabs", "i", 1),
            ("isign", "i", 1), ("idiv", "i", 2), ("irem", "i", 2), ("imin", "i", 2), ("imax", "i", 2),
            ("ishl", "i", 2), ("ishr", "i", 2),
            ("udiv", "u", 2), ("urem", "u", 2), ("umin", "u", 2), ("umax", "u", 2), ("ushl", "u", 2), ("ushr", "u", 2)]
_CL = {"f": ("float", "16"), "i": ("int", "16"), "u": ("uint", "16")}


def _inputs(kind: str, arity: int, n: int, rng) -> list[np.ndarray]:
    if kind == "f":
        special = np.array(_SPECIAL, dtype=np.float32)
        wide = (rng.uniform(-1, 1, n) * 10.0 ** rng.uniform(-6, 6, n)).astype(np.float32)
        ties = (rng.integers(-2**23, 2**23, n) + 0.5 * rng.integers(0, 2, n)).astype(np.float32)
        base = np.concatenate([special, wide, ties])
    else:
        dtype = np.int32 if kind == "i" else np.uint32
        special = np.array(_INTS, dtype=np.int64).astype(dtype)
        base = np.concatenate([special, rng.integers(-2**31, 2**31, 2 * n).astype(dtype),
                               rng.integers(-40, 40, n).astype(dtype)])
    out = []
    for k in range(arity):  # every pair of special values meets, and random partners
        if k == 0:
            out.append(np.concatenate([np.repeat(base[:len(special)], len(special)), base]))
        else:
            partner = np.tile(base[:len(special)], len(special))
            out.append(np.concatenate([partner, rng.permutation(base)]))
    m = -(-len(out[0]) // 16) * 16
    return [np.resize(a, m) for a in out]


def test_vector_helpers_are_their_scalar_namesakes_lane_by_lane():
    require("opencl")
    import pyopencl as cl

    kernels = []
    for name, kind, arity in _HELPERS:
        t, w = _CL[kind]
        args = ", ".join(f"__global const {t} *a{k}" for k in range(arity))
        scalar = "rint" if name == "rint" else f"sdf_{name}"
        s_call = f"{scalar}({', '.join(f'a{k}[g]' for k in range(arity))})"
        v_call = f"sdfv_{name}({', '.join(f'vload{w}(0, a{k} + g)' for k in range(arity))})"
        # the 16-lane call in a kernel of its own, one work-item per 16 values (PoCL on CPUs without
        # AVX-512 crashes on some 16-lane helpers called under a work-item-dependent branch)
        kernels.append(f"__kernel void t_{name}({args}, __global {t} *s) {{\n"
                       f"    const uint g = (uint)get_global_id(0);\n    s[g] = {s_call};\n}}\n"
                       f"__kernel void tv_{name}({args}, __global {t} *v) {{\n"
                       f"    const uint g = 16u * (uint)get_global_id(0);\n    vstore{w}({v_call}, 0, v + g);\n}}\n")
    src = ("#pragma OPENCL FP_CONTRACT OFF\n" + read_prelude("opencl/prelude.cl") + "\n" + opencl_real_prelude(False) + "\n"
           + read_prelude("opencl/prelude_vec.cl") + "\n" + "\n".join(kernels))
    ctx, queue = runners.opencl_context()
    prog = runners.build_opencl(src)
    rng = np.random.default_rng(11)
    for name, kind, arity in _HELPERS:
        ins = _inputs(kind, arity, 4000, rng)
        n = len(ins[0])
        mf = cl.mem_flags
        bufs = [cl.Buffer(ctx, mf.READ_ONLY | mf.COPY_HOST_PTR, hostbuf=a) for a in ins]
        s_buf, v_buf = (cl.Buffer(ctx, mf.WRITE_ONLY, ins[0].nbytes) for _ in range(2))
        cl.Kernel(prog, f"t_{name}")(queue, (n,), None, *bufs, s_buf)
        cl.Kernel(prog, f"tv_{name}")(queue, (n // 16,), None, *bufs, v_buf)
        s_out, v_out = np.empty_like(ins[0]), np.empty_like(ins[0])
        cl.enqueue_copy(queue, s_out, s_buf)
        cl.enqueue_copy(queue, v_out, v_buf)
        queue.finish()
        if kind == "f":
            assert same_bits(v_out, s_out), name
            if name == "rint":  # and the trick is rint itself (numpy's, ties to even)
                assert same_bits(v_out, np.rint(ins[0])), name
        else:
            bad = np.flatnonzero(v_out != s_out)
            assert bad.size == 0, (name, [tuple(int(a[b]) for a in ins) for b in bad[:5]])


def test_the_grid_kernel_choice(monkeypatch):
    """P_gridv on CPU devices in float, P_grid in double; SDFLANG_CL_GRID overrides; the double
    output has no P_gridv (its masks would be 64-bit and sdflang's own math is float32)."""
    require("opencl")
    ctx, _ = runners.opencl_context()
    import pyopencl as cl

    cpu = bool(ctx.devices[0].type & cl.device_type.CPU)
    monkeypatch.delenv("SDFLANG_CL_GRID", raising=False)
    assert runners.use_gridv(ctx.devices[0], False) is cpu
    assert runners.use_gridv(ctx.devices[0], True) is False
    monkeypatch.setenv("SDFLANG_CL_GRID", "scalar")
    assert runners.use_gridv(ctx.devices[0], False) is False
    monkeypatch.setenv("SDFLANG_CL_GRID", "vector")
    assert runners.use_gridv(ctx.devices[0], False) is True
    monkeypatch.setenv("SDFLANG_CL_GRID", "lanes")
    with pytest.raises(sdflang.SdfError, match="SDFLANG_CL_GRID='lanes': choose scalar or vector"):
        runners.use_gridv(ctx.devices[0], False)
    prog = sdflang.load(ROOT / "examples/dataset/spheres_2d.sdf")
    assert "spheres_2d_gridv(" in emit(prog, None, Options("opencl"))
    assert "gridv" not in emit(prog, None, Options("opencl", double=True))



def test_float_to_int_conversions_saturate_and_take_nan_to_zero():
    """sdf_f2i/sdf_f2u and their 16-lane namesakes: truncation, saturation and NaN -> 0 (OpenCL's
    rule, which PoCL's own conversions break on CPUs without AVX-512: INT_MIN for NaN)."""
    require("opencl")
    import pyopencl as cl

    src = ("#pragma OPENCL FP_CONTRACT OFF\n" + read_prelude("opencl/prelude.cl") + "\n" + opencl_real_prelude(False)
           + "\n" + read_prelude("opencl/prelude_vec.cl") + "\n"
           "__kernel void conv(__global const float *x, __global int *si, __global uint *su, __global int *vi,\n"
           "                   __global uint *vu) {\n    const uint g = (uint)get_global_id(0);\n"
           "    si[g] = sdf_f2i(x[g]);\n    su[g] = sdf_f2u(x[g]);\n"
           "    if (g % 16u == 0u) { vstore16(sdfv_f2i(vload16(0, x + g)), 0, vi + g); "
           "vstore16(sdfv_f2u(vload16(0, x + g)), 0, vu + g); }\n}\n")
    x = np.array([np.nan, -np.nan, np.inf, -np.inf, 3e9, -3e9, 5e9, 2.9e9, 1.5, -1.5, 0.0, -0.0, 2.7, -2.7,
                  2147483520.0, -2147483648.0], dtype=np.float32)
    with np.errstate(invalid="ignore"):
        want_i = np.where(np.isnan(x), 0, np.clip(np.trunc(x.astype(np.float64)), -2**31, 2**31 - 1)).astype(np.int64)
        want_u = np.where(np.isnan(x), 0, np.clip(np.trunc(x.astype(np.float64)), 0, 2**32 - 1)).astype(np.int64)
    ctx, queue = runners.opencl_context()
    prog = runners.build_opencl(src)
    mf = cl.mem_flags
    xb = cl.Buffer(ctx, mf.READ_ONLY | mf.COPY_HOST_PTR, hostbuf=x)
    outs = [np.empty(16, dtype=t) for t in (np.int32, np.uint32, np.int32, np.uint32)]
    bufs = [cl.Buffer(ctx, mf.WRITE_ONLY, o.nbytes) for o in outs]
    cl.Kernel(prog, "conv")(queue, (16,), None, xb, *bufs)
    for o, b in zip(outs, bufs):
        cl.enqueue_copy(queue, o, b)
    queue.finish()
    for got, want in zip(outs, (want_i, want_u, want_i, want_u)):
        np.testing.assert_array_equal(got.astype(np.int64), want)


GRIDV_CHILD = """
import sys, numpy as np, sdflang
from sdflang.backends.runners import evaluate_grid
prog = sdflang.load(sys.argv[1])
args = ((-0.9, -0.9, -0.9), (0.01, 0.01, 0.01), (256, 64, 64))
v = evaluate_grid("opencl", prog, *args, vector=True)
w = evaluate_grid("numpy", prog, *args, math="fast")
sys.exit(0 if np.array_equal(v, w) else 3)
"""


def test_gridv_runs_grids_two_work_items_wide():
    """A grid of two or more P_gridv work-items along x, launched with the implementation's own
    work-group (PoCL crashed in the kernel: gyroid_3d on 256 x 64 x 64 points), gives the
    reference's values; run in a child process, so that a crash is a failure here, not a lost
    test worker."""
    require("opencl")
    import subprocess
    import sys

    run = subprocess.run([sys.executable, "-c", GRIDV_CHILD, str(ROOT / "examples/dataset/gyroid_3d.sdf")],
                         capture_output=True, text=True, timeout=300)
    assert run.returncode == 0, (run.returncode, run.stderr[-2000:])
