"""Generated files embedded in real hosts: several in one C translation unit or one OpenCL
program (include guards per content, a second definition of a prefix an #error, float and
double files side by side), and builds that print nothing."""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from sdflang.backends import runners
from sdflang.backends.emitter import Options, emit
from sdflang.program import loads

ROOT = Path(__file__).resolve().parent.parent

# Two files whose entries share a name (and so the default prefix) but not their function.
SMOOTH = """param r: float = 0.3 in [0.1, 0.5];
param k: float = 0.2 in [0.0, 0.5];
sdf spheres_2d(p) = smin(length(mod(p, 1.0) - 0.5) - r, p.y * sign(p.z + 0.3), k);
"""
PLAIN = """param s: float = 0.7 in [0.1, 2.0];
sdf spheres_2d(p) = length(p - vec3(0.25, 0.0, 0.0)) - s;
"""
POINTS = np.random.default_rng(7).uniform(-2.0, 2.0, (257, 3))


def _reference(text: str, double: bool) -> np.ndarray:
    prog = loads(text, "a.sdf")
    return np.asarray(prog.evaluate(POINTS, double=double), dtype=np.float64 if double else np.float32)


# --- C: one translation unit --------------------------------------------------------------------------
def _c_batch(fn: str, prefix: str, real: str) -> str:
    return (f"void {fn}(const {real} *pts, {real} *out, long n);\n"
            f"void {fn}(const {real} *pts, {real} *out, long n) {{\n"
            f"    const {prefix}_params params = {prefix}_defaults();\n"
            f"    for (long i = 0; i < n; ++i) out[i] = {prefix}_eval(pts[3 * i], pts[3 * i + 1], pts[3 * i + 2], &params);\n"
            "}\n")


def _compile(tmp_path: Path, source: str) -> subprocess.CompletedProcess:
    (tmp_path / "tu.c").write_text(source)
    return subprocess.run([runners.c_compiler(), *runners.C_FLAGS, "-o", str(tmp_path / "tu.so"),
                           str(tmp_path / "tu.c"), "-lm"], capture_output=True, text=True)


def _run_c(lib_path: Path, fn: str, double: bool) -> np.ndarray:
    import ctypes

    dtype = np.float64 if double else np.float32
    lib = ctypes.CDLL(str(lib_path))
    f = getattr(lib, fn)
    f.argtypes, f.restype = [ctypes.c_void_p, ctypes.c_void_p, ctypes.c_long], None
    pts = np.ascontiguousarray(POINTS, dtype=dtype)
    out = np.empty(len(pts), dtype=dtype)
    f(pts.ctypes.data, out.ctypes.data, len(pts))
    return out


def test_c_two_files_of_one_prefix_are_an_error_naming_prefix(tmp_path):
    a = emit(loads(SMOOTH, "smooth.sdf"), None, Options("c"))
    b = emit(loads(PLAIN, "plain.sdf"), None, Options("c"))
    proc = _compile(tmp_path, a + b + _c_batch("run", "spheres_2d", "float"))
    assert proc.returncode != 0
    assert "#error" in proc.stderr and "--prefix" in proc.stderr and "'spheres_2d'" in proc.stderr


def test_c_float_and_double_of_one_prefix_are_an_error(tmp_path):
    a = emit(loads(SMOOTH, "smooth.sdf"), None, Options("c"))
    b = emit(loads(SMOOTH, "smooth.sdf"), None, Options("c", double=True))
    proc = _compile(tmp_path, a + b)
    assert proc.returncode != 0 and "--prefix" in proc.stderr


def test_c_same_file_twice_is_read_once(tmp_path):
    a = emit(loads(SMOOTH, "smooth.sdf"), None, Options("c"))
    proc = _compile(tmp_path, a + a + _c_batch("run", "spheres_2d", "float"))
    assert proc.returncode == 0, proc.stderr
    np.testing.assert_array_equal(_run_c(tmp_path / "tu.so", "run", False), _reference(SMOOTH, False))


def test_c_two_prefixes_each_compute_their_own(tmp_path):
    a = emit(loads(SMOOTH, "smooth.sdf"), None, Options("c", prefix="smooth"))
    b = emit(loads(PLAIN, "plain.sdf"), None, Options("c", prefix="plain", double=True))
    src = a + b + _c_batch("run_a", "smooth", "float") + _c_batch("run_b", "plain", "double")
    proc = _compile(tmp_path, src)
    assert proc.returncode == 0, proc.stderr
    np.testing.assert_array_equal(_run_c(tmp_path / "tu.so", "run_a", False), _reference(SMOOTH, False))
    np.testing.assert_array_equal(_run_c(tmp_path / "tu.so", "run_b", True), _reference(PLAIN, True))


def test_guard_is_deterministic_and_differs_by_content():
    a1 = emit(loads(SMOOTH, "smooth.sdf"), None, Options("c"))
    a2 = emit(loads(SMOOTH, "elsewhere/smooth_copy.sdf"), None, Options("c"))
    b = emit(loads(PLAIN, "plain.sdf"), None, Options("c"))

    def guard(text):
        return next(line for line in text.splitlines() if line.startswith("#ifndef SDFLANG_spheres_2d_"))

    assert guard(a1) == guard(a2)  # the same code from another file: the same guard (read once)
    assert guard(a1) != guard(b)


# --- OpenCL: one program ------------------------------------------------------------------------------
def _cl_or_skip():
    try:
        return runners.opencl_context()
    except runners.BackendUnavailable as exc:
        pytest.skip(f"no OpenCL device: {exc}")


def _cl_build(source: str):
    import pyopencl as cl

    ctx, _ = _cl_or_skip()
    return cl.Program(ctx, source).build(options=["-cl-std=CL1.2"])


def _cl_eval(prog, text: str, prefix: str, double: bool) -> np.ndarray:
    import pyopencl as cl

    ctx, queue = _cl_or_skip()
    dtype = np.float64 if double else np.float32
    program = loads(text, "a.sdf")
    pts = np.ascontiguousarray(POINTS, dtype=dtype)
    out = np.empty(len(pts), dtype=dtype)
    mf = cl.mem_flags
    pbuf = cl.Buffer(ctx, mf.READ_ONLY | mf.COPY_HOST_PTR, hostbuf=pts)
    obuf = cl.Buffer(ctx, mf.WRITE_ONLY, out.nbytes)
    kernel = cl.Kernel(prog, f"{prefix}_kernel")
    kernel.set_args(pbuf, obuf, runners.flat_params(program, program.param_values(None), dtype).tobytes(), np.uint32(len(pts)))
    cl.enqueue_nd_range_kernel(queue, kernel, (len(pts),), None)
    cl.enqueue_copy(queue, out, obuf)
    queue.finish()
    return out


def test_opencl_two_files_of_one_prefix_are_an_error_naming_prefix():
    import pyopencl as cl

    _cl_or_skip()
    a = emit(loads(SMOOTH, "smooth.sdf"), None, Options("opencl"))
    b = emit(loads(PLAIN, "plain.sdf"), None, Options("opencl"))
    with pytest.raises(cl.RuntimeError, match="--prefix"):
        _cl_build(a + b)


def test_opencl_same_file_twice_is_read_once():
    a = emit(loads(SMOOTH, "smooth.sdf"), None, Options("opencl"))
    prog = _cl_build(a + "\n" + a)
    np.testing.assert_array_equal(_cl_eval(prog, SMOOTH, "spheres_2d", False), _reference(SMOOTH, False))


@pytest.mark.parametrize("double_first", [False, True], ids=["float-then-double", "double-then-float"])
def test_opencl_float_and_double_files_in_one_program(double_first):
    ctx, _ = _cl_or_skip()
    if "cl_khr_fp64" not in ctx.devices[0].extensions:
        pytest.skip("the OpenCL device has no double precision (cl_khr_fp64)")
    f = emit(loads(SMOOTH, "smooth.sdf"), None, Options("opencl", prefix="f32"))
    d = emit(loads(SMOOTH, "smooth.sdf"), None, Options("opencl", prefix="f64", double=True))
    alone_f = _cl_eval(_cl_build(f), SMOOTH, "f32", False)
    alone_d = _cl_eval(_cl_build(d), SMOOTH, "f64", True)
    both = _cl_build(d + "\n" + f if double_first else f + "\n" + d)
    got_f, got_d = _cl_eval(both, SMOOTH, "f32", False), _cl_eval(both, SMOOTH, "f64", True)
    # bit for bit what each computes alone, and what the reference computes at its precision
    np.testing.assert_array_equal(got_f.view(np.uint32), alone_f.view(np.uint32))
    np.testing.assert_array_equal(got_d.view(np.uint64), alone_d.view(np.uint64))
    np.testing.assert_array_equal(got_d, _reference(SMOOTH, True))
    np.testing.assert_array_equal(got_f, _reference(SMOOTH, False))


# --- builds print nothing -----------------------------------------------------------------------------
EXAMPLES = sorted(str(p.relative_to(ROOT)) for p in (ROOT / "examples").rglob("*.sdf"))


def test_opencl_builds_of_every_example_log_nothing():
    """A normal build has an empty compiler log (PoCL on CPUs without AVX-512 used to warn about the
    16-lane kernel's ABI once per call: '121 warnings generated')."""
    import pyopencl as cl

    from sdflang.program import load

    ctx, _ = _cl_or_skip()
    noisy = {}
    for rel in EXAMPLES:
        prog = load(ROOT / rel)
        for e in prog.entries:
            built = cl.Program(ctx, emit(prog, e.name, Options("opencl"))).build(options=["-cl-std=CL1.2"])
            log = built.get_build_info(ctx.devices[0], cl.program_build_info.LOG).strip()
            if log:
                noisy[f"{rel}:{e.name}"] = log[:300]
    assert not noisy, noisy


def test_sdfc_eval_opencl_prints_nothing_but_verbose_shows_the_log(tmp_path):
    _cl_or_skip()
    np.save(tmp_path / "pts.npy", POINTS)
    (tmp_path / "a.sdf").write_text(SMOOTH)
    cmd = [sys.executable, "-m", "sdflang.cli", "eval", str(tmp_path / "a.sdf"), "--points", str(tmp_path / "pts.npy"),
           "-o", str(tmp_path / "out.npy"), "--backend", "opencl"]
    proc = subprocess.run(cmd, capture_output=True, text=True, cwd=ROOT)
    assert proc.returncode == 0 and proc.stderr == "" and proc.stdout == ""
    np.testing.assert_array_equal(np.load(tmp_path / "out.npy"), _reference(SMOOTH, False))
    # a source whose build does warn: its log appears only when asked for
    warn = '#warning "sdflang-test-warning"\n__kernel void sdf_noisy(__global float *o) { o[0] = 1.0f; }\n'
    code = ("import sys; from sdflang.backends import runners; runners.VERBOSE = sys.argv[1] == '1'; "
            "ctx, _ = runners.opencl_context(); runners.build_cl_program(ctx, sys.stdin.read(), [])")
    quiet = subprocess.run([sys.executable, "-c", code, "0"], input=warn, capture_output=True, text=True, cwd=ROOT)
    loud = subprocess.run([sys.executable, "-c", code, "1"], input=warn, capture_output=True, text=True, cwd=ROOT)
    assert quiet.returncode == 0 and quiet.stderr == ""
    assert loud.returncode == 0 and "OpenCL build log" in loud.stderr and "sdflang-test-warning" in loud.stderr


def test_sdfc_verbose_shows_the_opencl_build_log(tmp_path, monkeypatch):
    from sdflang import cli

    _cl_or_skip()
    monkeypatch.setattr(runners, "VERBOSE", False)
    np.save(tmp_path / "pts.npy", POINTS)
    (tmp_path / "v.sdf").write_text(SMOOTH.replace("spheres_2d", "verbose_probe"))
    assert cli.main(["eval", str(tmp_path / "v.sdf"), "--points", str(tmp_path / "pts.npy"), "-o",
                     str(tmp_path / "out.npy"), "--backend", "opencl", "--verbose"]) == 0
    assert runners.VERBOSE is True


# --- C and C++ hosts with strict warnings ---------------------------------------------------------------
STRICT = ["-Wall", "-Wextra", "-Wpedantic", "-Wold-style-cast", "-Wdouble-promotion", "-Wconversion", "-Werror"]
HOST_POINTS = [(0.1, 0.2, 0.3), (-0.35, 0.05, 0.7), (0.0, 0.0, 0.0)]
HOST_EXAMPLES = ["dataset/spheres_2d.sdf", "dataset/porous_28d.sdf", "mesoscale.sdf", "figures/rock_pile.sdf"]


def _cxx(name: str) -> str:
    import glob
    import shutil

    found = shutil.which(name) or next(iter(sorted(glob.glob(f"/usr/bin/{name}-[0-9]*"), reverse=True)), None)
    if found is None:
        pytest.skip(f"{name} unavailable: install Debian's {'clang' if 'clang' in name else 'g++'} "
                    "(scripts/system-deps.sh does)")
    return found


def _host_source(prefixes: list[str], real: str) -> str:
    """A C++ host that includes one header per prefix and prints each entry at HOST_POINTS and
    its bound, in hex."""
    sfx = "f" if real == "float" else ""
    lines = [f'#include "{p}.h"' for p in prefixes] + ["#include <cstdio>", "int main() {"]
    for p in prefixes:
        lines.append(f"    {{ const {p}_params q = {p}_defaults();")
        lines += [f"      std::printf(\"%a\\n\", static_cast<double>({p}_eval({x}{sfx}, {y}{sfx}, {z}{sfx}, &q)));"
                  for x, y, z in HOST_POINTS]
        lines.append(f"      std::printf(\"%a\\n\", static_cast<double>({p}_lipschitz(&q))); }}")
    return "\n".join(lines + ["    return 0;", "}", ""])


# every pair of (compiler, standard, precision) values in four builds, not eight
STRICT_BUILDS = [("g++", "c++17", False), ("g++", "c++20", True), ("clang++", "c++17", True), ("clang++", "c++20", False)]


@pytest.mark.parametrize("compiler, std, double", STRICT_BUILDS,
                         ids=[f"{'double' if d else 'float'}-{s}-{c}" for c, s, d in STRICT_BUILDS])
def test_strict_cxx_hosts_build_quietly_and_compute_the_references_bits(tmp_path, compiler, std, double):
    """A C++ host built with -Wall -Wextra -Wpedantic -Wold-style-cast -Wdouble-promotion
    -Wconversion -Werror takes every header unchanged (four in one translation unit), and in ISO
    mode computes the reference's values bit for bit (float: the fast-math model; double: the
    library's math, to 1e-15)."""
    import sdflang
    from sdflang import bounds

    cxx = _cxx(compiler)
    real = "double" if double else "float"
    progs = [sdflang.load(ROOT / "examples" / rel) for rel in HOST_EXAMPLES]
    prefixes = [f"h{i}" for i in range(len(progs))]
    for prog, p in zip(progs, prefixes):
        (tmp_path / f"{p}.h").write_text(emit(prog, None, Options("c", prefix=p, double=double)))
    (tmp_path / "host.cpp").write_text(_host_source(prefixes, real))
    proc = subprocess.run([cxx, f"-std={std}", *STRICT, "-O1", "-I", str(tmp_path), "-o", str(tmp_path / "host"),
                           str(tmp_path / "host.cpp"), "-lm"], capture_output=True, text=True)
    assert proc.returncode == 0 and not proc.stderr, proc.stderr
    out = subprocess.run([str(tmp_path / "host")], capture_output=True, text=True, check=True).stdout.split()
    got = np.array([float.fromhex(v) for v in out]).reshape(len(progs), len(HOST_POINTS) + 1)
    for rel, prog, row in zip(HOST_EXAMPLES, progs, got):
        want = prog.evaluate(np.array(HOST_POINTS, dtype=np.float64 if double else np.float32), double=double,
                             math="precise" if double else "fast")
        if double:
            np.testing.assert_allclose(row[:-1], want, rtol=1e-15, atol=1e-15, err_msg=rel)
        else:
            assert np.array_equal(row[:-1].astype(np.float32), np.asarray(want, dtype=np.float32)), rel
        assert row[-1] == pytest.approx(bounds.build(prog)(prog.param_values({})), rel=1e-6), rel


def _notes(tmp_path: Path, flags: list[str], math: str = "fast") -> str:
    import sdflang

    prog = sdflang.load(ROOT / "examples/dataset/gyroid_3d.sdf")
    (tmp_path / "h.h").write_text(emit(prog, None, Options("c", prefix="h", math=math)))
    (tmp_path / "host.cpp").write_text(_host_source(["h"], "float"))
    proc = subprocess.run([_cxx("g++"), *flags, "-I", str(tmp_path), "-c", "-o", str(tmp_path / "host.o"),
                           str(tmp_path / "host.cpp")], capture_output=True, text=True)
    assert proc.returncode == 0, proc.stderr
    return proc.stderr


def test_a_mode_that_breaks_the_bits_is_noted_at_compile_time(tmp_path):
    import platform

    if platform.machine() not in ("x86_64", "AMD64"):
        pytest.skip("the check uses GCC's -mfma, an x86 option")
    fused = "fuses multiplies and adds"
    assert fused in _notes(tmp_path, ["-std=gnu++17", "-mfma"])  # g++'s default mode, a CPU with FMA
    assert "-ffast-math changes the values" in _notes(tmp_path, ["-std=c++17", "-ffast-math"])
    assert _notes(tmp_path, ["-std=c++17", "-mfma"]) == ""  # ISO mode: evaluated as written
    assert _notes(tmp_path, ["-std=gnu++17", "-mfma", "-ffp-contract=off", "-DSDFLANG_NO_BITS_CHECK"]) == ""
    assert _notes(tmp_path, ["-std=gnu++17", "-mfma"], math="native") == ""  # native allows the fusing


def test_the_header_names_its_whole_interface_and_libm():
    import sdflang

    text = emit(sdflang.load(ROOT / "examples/dataset/spheres_2d.sdf"), None, Options("c"))
    head = " ".join(text[:text.index("*/")].split())
    for name in ("spheres_2d_params", "spheres_2d_defaults()", "spheres_2d_eval()", "spheres_2d_lipschitz()",
                 "spheres_2d_normalized()", "spheres_2d_grid()", "-lm"):
        assert name in head


# --- OpenCL hosts: every points kernel, and the defaults from the C header ---------------------------------
@pytest.mark.parametrize("double", [False, True], ids=["float", "double"])
@pytest.mark.parametrize("rel", ["dataset/spheres_2d.sdf", "dataset/porous_28d.sdf", "hello.sdf"])
def test_opencl_points_kernels_agree_on_a_rounded_up_global_size(rel, double):
    """P_kernel (interleaved), P_kernel_soa (three arrays) and P_kernel4 (4-vectors) give the
    same values, bit for bit, with a global size rounded up past n (the kernels return there),
    and those are the reference's within the conformance tolerance."""
    import pyopencl as cl

    import sdflang

    ctx, queue = _cl_or_skip()
    prog = sdflang.load(ROOT / "examples" / rel)
    dtype = np.float64 if double else np.float32
    built = cl.Program(ctx, emit(prog, None, Options("opencl", prefix="k", double=double))).build(
        options=["-cl-std=CL1.2"])
    n, size = len(POINTS), 64 * -(-len(POINTS) // 64)
    pts = np.ascontiguousarray(POINTS, dtype=dtype)
    params = runners.flat_params(prog, prog.param_values(None), dtype).tobytes()
    mf = cl.mem_flags

    def buf(a):
        return cl.Buffer(ctx, mf.READ_ONLY | mf.COPY_HOST_PTR, hostbuf=np.ascontiguousarray(a))

    def run(name, *inputs):
        out = np.full(size, np.nan, dtype=dtype)  # the tail past n must stay untouched
        obuf = cl.Buffer(ctx, mf.READ_WRITE | mf.COPY_HOST_PTR, hostbuf=out)
        kernel = cl.Kernel(built, name)
        kernel.set_args(*inputs, obuf, params, np.uint32(n))
        cl.enqueue_nd_range_kernel(queue, kernel, (size,), (64,))
        cl.enqueue_copy(queue, out, obuf)
        queue.finish()
        assert np.isnan(out[n:]).all(), f"{name} wrote past n"
        return out[:n]

    four = np.zeros((n, 4), dtype=dtype)
    four[:, :3] = pts
    a = run("k_kernel", buf(pts))
    b = run("k_kernel_soa", buf(pts[:, 0]), buf(pts[:, 1]), buf(pts[:, 2]))
    c = run("k_kernel4", buf(four))
    bits = np.uint64 if double else np.uint32
    assert np.array_equal(a.view(bits), b.view(bits)) and np.array_equal(a.view(bits), c.view(bits))
    want = prog.evaluate(pts, double=double, math="precise" if double else "fast")
    np.testing.assert_allclose(a, want, rtol=1e-9 if double else 1e-4, atol=1e-12 if double else 2e-6)


@pytest.mark.parametrize("double", [False, True], ids=["float", "double"])
def test_the_c_headers_defaults_are_the_opencl_structs_bytes(tmp_path, double):
    """A host that builds only OpenCL can take its params from the C header of the same entry:
    P_defaults() there has the OpenCL struct's layout (floats or doubles in declaration order, no
    padding), byte for byte."""
    import ctypes

    import sdflang

    prog = sdflang.load(ROOT / "examples/dataset/porous_28d.sdf")
    header = emit(prog, None, Options("c", prefix="k", double=double))
    source = header + ("\n#include <string.h>\nlong k_size(void);\nlong k_size(void) { return (long)sizeof(k_params); }\n"
                       "void k_bytes(unsigned char *out);\n"
                       "void k_bytes(unsigned char *out) { k_params p = k_defaults(); memcpy(out, &p, sizeof p); }\n")
    (tmp_path / "tu.c").write_text(source)
    proc = subprocess.run([runners.c_compiler(), *runners.C_FLAGS, "-o", str(tmp_path / "tu.so"), str(tmp_path / "tu.c"),
                           "-lm"], capture_output=True, text=True)
    assert proc.returncode == 0, proc.stderr
    lib = ctypes.CDLL(str(tmp_path / "tu.so"))
    lib.k_size.restype = ctypes.c_long
    out = np.zeros(lib.k_size(), dtype=np.uint8)
    lib.k_bytes.argtypes = [ctypes.c_void_p]
    lib.k_bytes(out.ctypes.data)
    want = runners.flat_params(prog, prog.param_values(None), np.float64 if double else np.float32).tobytes()
    assert out.tobytes() == want


# --- the params table -----------------------------------------------------------------------------------
TABLE_PROGRAM = """param k: float = 2.0;
param sample: vec3 = vec3(1, 2, 3) in [0, 5];
param eta: float = 30 in [1, 500];
param T: mat3 = mat3(1, 0, 0, 0, 2, 0, 0, 0, 3) in [mat3(-1, -1, -1, -1, 0, -1, -1, -1, -1), mat3(2, 1, 1, 1, 3, 1, 1, 1, 4)];
sdf s(p) = length(T * p) - k * sample.x / eta;
"""


def _check_json(capsys, path: Path) -> list[dict]:
    import json

    from sdflang.cli import main

    assert main(["check", str(path), "--json"]) == 0
    return json.loads(capsys.readouterr().out)["entries"][0]["params"]


def test_check_json_names_each_params_field(tmp_path, capsys):
    path = tmp_path / "t.sdf"
    path.write_text(TABLE_PROGRAM)
    params = _check_json(capsys, path)
    assert [(p["name"], p["field"]) for p in params] == [("k", "k"), ("sample", "sample_"), ("eta", "eta"), ("T", "T")]


@pytest.mark.parametrize("double", [False, True], ids=["float", "double"])
def test_the_c_param_table_is_what_check_reports(tmp_path, capsys, double):
    """P_param_table(&count) lists each param's name, field, type, components, offset (the
    struct's own offsetof, checked against the flat layout), defaults and per-component ranges
    (NAN without one): the values of `sdfc check --json`."""
    import math

    from sdflang import loads

    path = tmp_path / "t.sdf"
    path.write_text(TABLE_PROGRAM)
    params = _check_json(capsys, path)
    header = emit(loads(TABLE_PROGRAM, str(path)), None, Options("c", prefix="t", double=double))
    main = ("\n#include <stdio.h>\nint main(void) {\n    int n = 0, i, c;\n    const t_param_info *rows = t_param_table(&n);\n"
            "    printf(\"%d\\n\", n);\n    for (i = 0; i < n; ++i) {\n"
            "        printf(\"%s %s %s %d %lu\", rows[i].name, rows[i].field, rows[i].type, rows[i].components,"
            " (unsigned long)rows[i].offset);\n"
            "        for (c = 0; c < rows[i].components; ++c) printf(\" %a %a %a\", (double)rows[i].defaults[c],"
            " (double)rows[i].min[c], (double)rows[i].max[c]);\n        printf(\"\\n\");\n    }\n    return 0;\n}\n")
    (tmp_path / "t.c").write_text(header + main)
    proc = subprocess.run([runners.c_compiler(), "-std=c99", "-Wall", "-Wextra", "-Werror", "-pedantic", "-o",
                           str(tmp_path / "t"), str(tmp_path / "t.c"), "-lm"], capture_output=True, text=True)
    assert proc.returncode == 0, proc.stderr
    lines = subprocess.run([str(tmp_path / "t")], capture_output=True, text=True, check=True).stdout.splitlines()
    assert int(lines[0]) == len(params)
    size, at = (8 if double else 4), 0
    for line, p in zip(lines[1:], params):
        name, field, ty, k, offset, *nums = line.split()
        assert (name, field, ty) == (p["name"], p["field"], p["type"]) and int(offset) == at * size
        k = int(k)
        values = np.array([float.fromhex(v) for v in nums]).reshape(k, 3)
        flat = np.ravel(p["default"])
        assert np.array_equal(values[:, 0], flat.astype(np.float64 if double else np.float32))
        for j, key in ((1, "min"), (2, "max")):
            if p[key] is None:
                assert np.isnan(values[:, j]).all()
            else:
                assert np.array_equal(values[:, j], np.broadcast_to(np.ravel(p[key]), (k,)).astype(
                    np.float64 if double else np.float32))
        at += k
        assert math.prod(np.shape(p["default"])) == k or k == 1


@pytest.mark.parametrize("target", ["opencl", "glsl"])
def test_the_opencl_and_glsl_param_tables_are_what_check_reports(tmp_path, capsys, target):
    import json

    from sdflang import loads

    path = tmp_path / "t.sdf"
    path.write_text(TABLE_PROGRAM)
    params = _check_json(capsys, path)
    text = emit(loads(TABLE_PROGRAM, str(path)), None, Options(target))
    line = next(ln for ln in text.splitlines() if "sdflang params (JSON" in ln)
    rows = json.loads(line[line.index("): ") + 3:].removesuffix(" */"))
    at = 0
    for row, p in zip(rows, params, strict=True):
        k = row.pop("components")
        assert k == int(np.prod(np.shape(p["default"]))) or k == 1
        if target == "opencl":
            assert row.pop("offset") == 4 * at
        assert row == p
        at += k


# --- GLSL hosts: --glsl-mode include ---------------------------------------------------------------------
def test_glsl_include_mode_runs_after_a_hosts_own_version_and_uniform():
    """The include output has no #version and no uniform: after the host's #version 450 and its
    own uniform of the params struct, a compute shader gives the standalone output's values bit
    for bit (moderngl on llvmpipe)."""
    import sdflang

    try:
        ctx = runners.gl_context()
    except runners.BackendUnavailable as exc:
        pytest.skip(f"no OpenGL 4.5 context: {exc}")
    prog = sdflang.load(ROOT / "examples/dataset/gyroid_5d.sdf")
    text = emit(prog, None, Options("glsl", glsl_mode="include"))
    lines = text.splitlines()
    assert not any(ln.startswith(("#version", "uniform ", "precision ")) for ln in lines)
    assert "gyroid_5d_sdf" not in text
    pts = np.ascontiguousarray(POINTS[:64], dtype=np.float32)
    values = prog.param_values({"a": [6.0, 9.0, 14.0]})
    want = runners.run_glsl(prog, pts, None, values, False)
    source = ("#version 450 core\n" + text + "\nuniform gyroid_5d_params host_params;\n"
              + runners.COMPUTE_MAIN.format(call="gyroid_5d_eval(p, host_params)"))
    shader = ctx.compute_shader(source)
    shader["host_params.eta"].value = values["eta"][0]
    shader["host_params.a"].value = tuple(values["a"])
    shader["host_params.t"].value = values["t"][0]
    shader["sdf_count"].value = len(pts)
    pbuf, obuf = ctx.buffer(pts.tobytes()), ctx.buffer(reserve=4 * len(pts))
    pbuf.bind_to_storage_buffer(0)
    obuf.bind_to_storage_buffer(1)
    shader.run(group_x=1)
    ctx.finish()
    got = np.frombuffer(obuf.read(), dtype=np.float32)
    assert np.array_equal(got.view(np.uint32), want.view(np.uint32))


@pytest.mark.parametrize("version", ["450", "300es"])
def test_two_included_entries_share_one_shader(version):
    """Two entries' include outputs, one after the other behind a 4.50 or a 3.00 es #version,
    pass glslangValidator (the prelude is guarded, each entry has its own prefix)."""
    import sdflang

    try:
        runners.glslang_validator()
    except runners.BackendUnavailable as exc:
        pytest.skip(str(exc))
    a = emit(sdflang.load(ROOT / "examples/dataset/gyroid_1d.sdf"), None, Options("glsl", glsl_mode="include"))
    b = emit(sdflang.load(ROOT / "examples/dataset/spheres_2d.sdf"), None, Options("glsl", glsl_mode="include"))
    head = "#version 450 core\n" if version == "450" else "#version 300 es\nprecision highp float;\nprecision highp int;\n"
    uniforms = "uniform gyroid_1d_params ga;\nuniform spheres_2d_params sb;\n"
    source = head + a + b + uniforms + "float both_sdf(vec3 p) { return min(gyroid_1d_eval(p, ga), spheres_2d_eval(p, sb)); }\n"
    runners.validate_glsl(source, "both", version)


def test_glsl_mode_is_refused_for_other_targets(tmp_path, capsys):
    from sdflang.cli import main

    rc = main(["compile", str(ROOT / "examples/hello.sdf"), "--target", "c", "--glsl-mode", "include"])
    assert rc == 1 and "--glsl-mode include: only for --target glsl" in capsys.readouterr().err
