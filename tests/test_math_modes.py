"""`--math precise|fast|native` (spec/abi.md, "Math modes"): what each mode emits on each target,
that the reference evaluator models `fast` bit for bit, shared sincos and common subexpressions,
and the CLI's option."""

from __future__ import annotations

import re
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
from test_backends import require

import sdflang
from sdflang import fastmath
from sdflang.backends import Options, emit, runners
from sdflang.diagnostics import SdfError
from sdflang.ir import Op

ROOT = Path(__file__).resolve().parent.parent
GYROID = ROOT / "examples" / "dataset" / "gyroid_3d.sdf"
TRIG = """
sdf f(p) { sin(p.x) * cos(p.x) + tan(p.y) + atan2(p.y, p.z) + exp(p.z) + log(abs(p.x) + 1.0)
           + pow(abs(p.y) + 0.5, 1.5) + asin(p.z * 0.5) + acos(p.x * 0.5) + atan(p.y) }
"""


def body(text: str, name: str) -> str:
    """The generated entry function (between its signature and the closing brace)."""
    import re

    start = re.search(rf"{name}_eval\((float px|double px|vec3 p)", text).start()
    return text[start:text.index("\n}\n", start)]


def test_fast_is_the_default_and_shares_one_sincos_per_argument():
    prog = sdflang.load(GYROID)
    for target in ("c", "opencl", "glsl"):
        code = body(emit(prog, None, Options(target)), "gyroid_3d")
        assert code.count("sdf_fast_sincos(") == 3, target  # sin and cos of k x, k y, k z
        assert "sdf_fast_sin(" not in code and "sdf_fast_cos(" not in code
        assert "--math fast" in emit(prog, None, Options(target)).splitlines()[1 if target == "glsl" else 0]


@pytest.mark.parametrize("target, mode, present, absent", [
    ("c", "precise", ["sinf(", "cosf(", "tanf(", "expf(", "logf(", "powf(", "atan2f("], ["sdf_fast_"]),
    ("c", "native", ["sdf_fast_sincos(", "sdf_fast_pow(", "sdf_fast_atan2("], ["sinf(", "powf(", "native_"]),
    ("c", "fast", ["sdf_fast_sincos(", "sdf_fast_tan(", "sdf_fast_exp(", "sdf_fast_log(", "sdf_fast_pow(",
                   "sdf_fast_atan2(", "sdf_fast_asin(", "sdf_fast_acos(", "sdf_fast_atan("], ["sinf(", "powf("]),
    ("opencl", "native", ["native_sin(", "native_cos(", "native_tan(", "native_exp(", "native_log(",
                          "sdf_fast_pow(", "sdf_fast_atan2("], ["sdf_fast_sincos("]),
    ("opencl", "precise", [" sin(", " cos(", "pow("], ["sdf_fast_", "native_"]),
    ("glsl", "precise", ["sin(", "sdf_pow(", "sdf_atan2("], ["sdf_fast_"]),
    ("glsl", "fast", ["sdf_fast_sincos(", "sdf_fast_pow("], ["sdf_pow("]),
])
def test_each_mode_spells_the_functions(target, mode, present, absent):
    code = body(emit(sdflang.loads(TRIG), None, Options(target, math=mode)), "f")
    for word in present:
        assert word in code, (target, mode, word)
    for word in absent:
        assert word not in code, (target, mode, word)


def test_native_is_precise_in_glsl():
    """GLSL's builtins are already the hardware's approximations."""
    prog = sdflang.load(GYROID)
    native, precise = (emit(prog, None, Options("glsl", math=m)) for m in ("native", "precise"))
    assert native.replace("--math native", "--math precise") == precise


def _contract_block(code: str) -> list[str]:
    lines = code.splitlines()
    i = next(i for i, line in enumerate(lines) if "fused multiplies and adds" in line)
    return lines[i:lines.index("#endif", i) + 1]


def _bits_block(code: str) -> list[str]:
    """The compile-time note where a mode breaks the bits (fast and precise only), with the blank
    line after it."""
    lines = code.splitlines()
    i = next((i for i, line in enumerate(lines) if "only when evaluated as written" in line), None)
    if i is None:
        return []
    j = lines.index("#if !defined(SDFLANG_NO_BITS_CHECK)", i)
    return lines[i:lines.index("#endif", lines.index("#endif", j) + 1) + 2]


def _without(code: str, block: list[str]) -> str:
    return code.replace("\n".join(block) + "\n", "", 1) if block else code


def test_native_c_is_fast_with_contraction_allowed():
    """C has no hardware approximations of its own: native is sdflang's own math with fused
    multiply-adds allowed (Clang: a pragma in the header; GCC: -ffp-contract=fast), a division
    by a param as a multiplication by its reciprocal, and min/max without fmin's NaN rule.
    Nothing else differs from fast."""
    prog = sdflang.load(GYROID)
    native, fast = (emit(prog, None, Options("c", math=m)) for m in ("native", "fast"))
    assert _contract_block(native) == [
        "/* --math native: fused multiplies and adds allowed (Clang here; GCC with -ffp-contract=fast) */",
        "#if defined(__clang__) && __clang_major__ >= 13", "#pragma float_control(push)",
        "#pragma clang fp contract(fast)", "#endif"]
    assert _contract_block(fast)[3] == "#pragma STDC FP_CONTRACT OFF"
    block = _contract_block(native)
    strip = [line.replace("--math native", "--math fast") for line in native.splitlines() if line not in block]
    # gyroid_3d's g(p * eta) / eta, in the entry and in the grid (which reads its local copy)
    assert sum("* (1.0f / params->eta))" in line or "* (1.0f / local.eta))" in line for line in strip) == 2
    strip = [re.sub(r"\((v\d+) \* \(1\.0f / ((params->|local\.)eta)\)\)", r"(\1 / \2)", line) for line in strip]

    def unguarded(lines):  # the include guard names a hash of the code, which differs
        return [re.sub(r"SDFLANG_(\w+)_H_[0-9A-F]{16}", r"SDFLANG_\1_H_hash", line) for line in lines]

    assert _bits_block(native) == [] and len(_bits_block(fast)) == 11  # native allows what the note is about
    fast = _without(fast, _bits_block(fast))
    assert unguarded(strip) == unguarded(line for line in fast.splitlines() if line not in _contract_block(fast))
    # the float_control state is popped at the end, so code after the header is unaffected
    assert native.count("#pragma float_control(pop)") == fast.count("#pragma float_control(pop)") == 1
    # double precision is the library's math in every mode, evaluated as written
    assert "FP_CONTRACT OFF" in emit(prog, None, Options("c", math="native", double=True))


NATIVE_OPS = """
param eta: float = 4.0 in [1.0, 8.0];
sdf f(p) = min(p.x / eta, p.y / p.z) + max(p.z, 2.0 / eta) - (p.x + 1.0) / 2.0;
"""


@pytest.mark.parametrize("target", ["c", "opencl"])
def test_native_divides_by_a_params_reciprocal_only(target):
    """Under native, x / d is x * (1 / d) where d is made of params alone and x varies (the
    reciprocal leaves the loop); a divisor that varies, a constant divisor and a division of
    params alone stay divisions. C's min and max lose fmin's NaN rule; fast keeps both."""
    prog = sdflang.loads(NATIVE_OPS)
    native = body(emit(prog, None, Options(target, math="native")), "f")
    fast = body(emit(prog, None, Options(target, math="fast")), "f")
    assert re.search(r"\(px \* \(1\.0f / params->eta\)\)", native)
    assert not re.search(r"1\.0f / params->eta", fast)
    for code in (native, fast):
        assert "(py / pz)" in code                              # a divisor that varies
        assert re.search(r"\(2\.0f / params->eta\)", code)    # params only: once per call anyway
        assert re.search(r"\(v\d+ / 2\.0f\)", code)          # a constant divisor: the compiler's
    if target == "c":
        assert "sdf_nminf(" in native and "sdf_nmaxf(" in native and "sdf_fminf(" not in native
        assert "sdf_fminf(" in fast and "sdf_nminf(" not in fast
    else:
        assert "fmin(" in native and "fmin(" in fast


def _run_c(src: str) -> str:
    """Compile and run a C program with the runner's compiler; its standard output."""
    import tempfile

    with tempfile.TemporaryDirectory() as tmp:
        c, exe = Path(tmp) / "t.c", Path(tmp) / "t"
        c.write_text(src)
        subprocess.run([runners.c_compiler(), "-O2", "-std=c99", str(c), "-o", str(exe), "-lm"], check=True)
        return subprocess.run([str(exe)], capture_output=True, text=True, check=True).stdout


def test_native_c_min_gives_its_first_operand_at_nan():
    """sdf_nminf / sdf_nmaxf (the C prelude): the smaller / larger of two numbers, the first
    operand where either is NaN, so a min reduction's min(acc, cell) skips a NaN cell."""
    require("c")
    src = "#include <math.h>\n#include <stdio.h>\n" + (ROOT / "backends/c/prelude.h").read_text() + """
int main(void) {
    float n = NAN;
    printf("%g %g %g %g %g %g\\n", sdf_nminf(1.0f, 2.0f), sdf_nminf(2.0f, 1.0f), sdf_nminf(1.0f, n),
           sdf_nmaxf(1.0f, 2.0f), sdf_nmaxf(2.0f, 1.0f), sdf_nmaxf(1.0f, n));
    printf("%d %d\\n", isnan(sdf_nminf(n, 1.0f)), isnan(sdf_nmaxf(n, 1.0f)));
    return 0;
}
"""
    out = _run_c(src)
    assert out.split() == ["1", "1", "1", "2", "2", "1", "1", "1"]


def test_native_opencl_allows_contraction():
    prog = sdflang.load(GYROID)
    assert "#pragma OPENCL FP_CONTRACT ON" in emit(prog, None, Options("opencl", math="native"))
    for mode in ("fast", "precise"):
        assert "#pragma OPENCL FP_CONTRACT OFF" in emit(prog, None, Options("opencl", math=mode))
    assert "#pragma OPENCL FP_CONTRACT OFF" in emit(prog, None, Options("opencl", math="native", double=True))


def _has_fast_fma(cc: list[str]) -> bool:
    """Whether the compiler, for this CPU, has a hardware fused multiply-add for float."""
    proc = subprocess.run([*cc, "-march=native", "-dM", "-E", "-x", "c", "/dev/null"], capture_output=True, text=True)
    assert proc.returncode == 0, proc.stderr
    return any(f"#define {m} " in proc.stdout for m in ("__FP_FAST_FMAF", "__FMA__", "__ARM_FEATURE_FMA"))


def test_native_c_fuses_where_the_cpu_has_fma():
    """Under GCC with the runner's native flags, gyroid_3d's native values differ from fast's
    model in some bits exactly when the CPU has FMA; they stay close either way."""
    require("c")
    prog = sdflang.load(GYROID)
    pts = np.random.default_rng(8).uniform(-1, 1, (4096, 3)).astype(np.float32)
    fast = prog.evaluate(pts, math="fast")
    native = runners.evaluate("c", prog, pts, math="native")
    same = np.array_equal(native.view(np.uint32), fast.view(np.uint32))
    assert same != _has_fast_fma([runners.c_compiler()])
    np.testing.assert_allclose(native, fast, rtol=0, atol=1e-7)


def clang() -> list[str]:
    """A Clang driver, or a skip with the reason (scripts/system-deps.sh installs one)."""
    import glob
    import shutil

    found = shutil.which("clang") or next(iter(sorted(glob.glob("/usr/bin/clang-[0-9]*"), reverse=True)), None)
    if not found:
        pytest.skip("clang unavailable: install Debian's clang (scripts/system-deps.sh does)")
    return [found]


def _build_batch(tmp_path, cc: list[str], header: str, name: str, flags: list[str]):
    import ctypes

    (tmp_path / f"{name}.h").write_text(header)
    (tmp_path / f"{name}.c").write_text(
        f'#include "{name}.h"\n'
        f"void run(const float *p, float *o, long n, const {name}_params *q);\n"
        f"void run(const float *p, float *o, long n, const {name}_params *q) {{\n"
        f"    for (long i = 0; i < n; ++i) o[i] = {name}_eval(p[3 * i], p[3 * i + 1], p[3 * i + 2], q);\n}}\n")
    so = tmp_path / f"{name}-{len(list(tmp_path.iterdir()))}.so"
    proc = subprocess.run([*cc, *flags, "-Wall", "-Wextra", "-Werror", "-pedantic", "-fPIC", "-shared", "-o", str(so),
                           str(tmp_path / f"{name}.c"), "-lm"], capture_output=True, text=True)
    assert proc.returncode == 0, proc.stderr
    fn = ctypes.CDLL(str(so)).run
    fn.argtypes = [ctypes.c_void_p, ctypes.c_void_p, ctypes.c_long, ctypes.c_void_p]
    fn.restype = None

    def run(prog, pts):
        out = np.empty(len(pts), dtype=np.float32)
        struct = runners.flat_params(prog, prog.param_values(None), np.float32)
        fn(pts.ctypes.data, out.ctypes.data, len(pts), struct.ctypes.data)
        return out
    return run


@pytest.mark.parametrize("std", ["-std=c99", "-std=gnu99"])
def test_fast_c_keeps_its_bits_under_clang(tmp_path, std):
    """Clang fuses multiplies and adds within statements by default (-ffp-contract=on), which
    changed gyroid_3d's bits at -O3 -march=native before the header's float_control pragma."""
    cc = clang()
    prog = sdflang.load(GYROID)
    pts = np.random.default_rng(9).uniform(-1, 1, (20000, 3)).astype(np.float32)
    run = _build_batch(tmp_path, cc, emit(prog, None, Options("c")), "gyroid_3d", [std, "-O3", "-march=native"])
    assert np.array_equal(run(prog, pts).view(np.uint32), prog.evaluate(pts, math="fast").view(np.uint32))


def test_native_c_fuses_under_clang_with_no_flag(tmp_path):
    """The native header's pragma alone lets Clang fuse (with FMA hardware); close to fast."""
    cc = clang()
    prog = sdflang.load(GYROID)
    pts = np.random.default_rng(10).uniform(-1, 1, (20000, 3)).astype(np.float32)
    run = _build_batch(tmp_path, cc, emit(prog, None, Options("c", math="native")), "gyroid_3d",
                       ["-std=c99", "-O3", "-march=native"])
    got, fast = run(prog, pts), prog.evaluate(pts, math="fast")
    assert np.array_equal(got.view(np.uint32), fast.view(np.uint32)) != _has_fast_fma(cc)
    np.testing.assert_allclose(got, fast, rtol=0, atol=1e-7)


def test_double_precision_uses_the_library_in_every_mode():
    prog = sdflang.loads(TRIG)
    for mode in ("fast", "native", "precise"):
        for target in ("c", "opencl"):
            code = body(emit(prog, None, Options(target, double=True, math=mode)), "f")
            assert "sdf_fast_" not in code and "native_" not in code and "sin(" in code


def test_unknown_mode_is_an_error():
    with pytest.raises(SdfError, match="--math 'quick'"):
        emit(sdflang.loads(TRIG), None, Options("c", math="quick"))
    with pytest.raises(SdfError, match="--math 'quick'"):
        runners.evaluate("numpy", sdflang.loads(TRIG), np.zeros((1, 3)), math="quick")


def test_numpy_models_fast_with_sdflangs_own_functions():
    prog = sdflang.loads(TRIG)
    rng = np.random.default_rng(3)
    pts = rng.uniform(-1, 1, (500, 3)).astype(np.float32)
    x, y, z = pts.T
    F = np.float32
    want = (fastmath.sin(x) * fastmath.cos(x) + fastmath.tan(y) + fastmath.atan2(y, z) + fastmath.exp(z)
            + fastmath.log(np.abs(x) + F(1)) + fastmath.pow(np.abs(y) + F(0.5), F(1.5))
            + fastmath.asin(z * F(0.5)) + fastmath.acos(x * F(0.5)) + fastmath.atan(y))
    got = prog.evaluate(pts, math="fast")
    assert np.array_equal(got.view(np.uint32), want.astype(F).view(np.uint32))
    assert not np.array_equal(got, prog.evaluate(pts))  # precise (numpy's functions) differs in some bits


@pytest.mark.parametrize("backend", ["c", "opencl", "glsl"])
def test_generated_fast_code_has_the_models_bits(backend):
    """Whole programs, not just the functions: the trig mix and gyroid_3d at large arguments."""
    require(backend)
    rng = np.random.default_rng(4)
    for prog, scale in ((sdflang.loads(TRIG), 1.0), (sdflang.load(GYROID), 30.0)):
        pts = (rng.uniform(-1, 1, (2048, 3)) * scale).astype(np.float32)
        want = prog.evaluate(pts, math="fast")
        got = runners.evaluate(backend, prog, pts, math="fast")
        assert np.array_equal(got.view(np.uint32), want.view(np.uint32)), backend


def test_commuted_operands_are_one_node():
    prog = sdflang.loads("sdf f(p) { p.x * p.y + p.y * p.x + (p.z + p.x) - (p.x + p.z) }")
    muls = [n for n in prog.graph.nodes if n.op is Op.MUL]
    adds = [n for n in prog.graph.nodes if n.op is Op.ADD and n.args and len(set(n.args)) == 2]
    assert len(muls) == 1
    assert sum(1 for n in adds if {prog.graph.nodes[a].op for a in n.args} == {Op.POINT}) == 1
    assert prog.evaluate(np.array([[1.5, 2.0, 3.0]]))[0] == np.float32(6.0)


def test_the_reference_evaluates_in_chunks_with_the_same_values():
    from sdflang import program as P

    prog = sdflang.load(GYROID)
    pts = np.random.default_rng(5).uniform(-1, 1, (P.EVAL_CHUNK * 2 + 17, 3)).astype(np.float32)
    whole = prog.evaluate(pts)
    parts = np.concatenate([prog.evaluate(pts[i:i + 1000]) for i in range(0, len(pts), 1000)])
    assert np.array_equal(whole, parts)


def test_cli_math_option(tmp_path):
    pts = tmp_path / "p.npy"
    np.save(pts, np.random.default_rng(6).uniform(-1, 1, (64, 3)).astype(np.float32))
    outs = {}
    for mode in ("fast", "precise"):
        out = tmp_path / f"{mode}.npy"
        proc = subprocess.run([sys.executable, "-m", "sdflang.cli", "eval", str(GYROID), "--points", str(pts),
                               "-o", str(out), "--math", mode], capture_output=True, text=True)
        assert proc.returncode == 0, proc.stderr
        outs[mode] = np.load(out)
    prog = sdflang.load(GYROID)
    assert np.array_equal(outs["fast"], prog.evaluate(np.load(pts), math="fast"))
    assert np.array_equal(outs["precise"], prog.evaluate(np.load(pts)))
    proc = subprocess.run([sys.executable, "-m", "sdflang.cli", "compile", str(GYROID), "--target", "c", "--math",
                           "quick"], capture_output=True, text=True)
    assert proc.returncode != 0 and "invalid choice: 'quick'" in proc.stderr and "Traceback" not in proc.stderr
    proc = subprocess.run([sys.executable, "-m", "sdflang.cli", "compile", str(GYROID), "--target", "opencl",
                           "--math", "native"], capture_output=True, text=True)
    assert proc.returncode == 0 and "native_sin(" in proc.stdout


def test_c_output_builds_with_the_recommended_flags_and_openmp(tmp_path):
    """spec/abi.md's flags, OpenMP on: no warnings, and the grid matches the reference."""
    import ctypes

    require("c")
    prog = sdflang.load(ROOT / "examples" / "dataset" / "spheres_2d.sdf")
    (tmp_path / "g.h").write_text(emit(prog, None, Options("c")))
    (tmp_path / "g.c").write_text('#include "g.h"\nvoid run(float *v, const spheres_2d_params *p) '
                                  "{ spheres_2d_grid(v, p, -1, -1, -1, 0.125f, 0.125f, 0.125f, 17, 17, 17); }\n")
    cmd = [runners.c_compiler(), "-O3", "-march=native", "-std=c99", "-fno-math-errno", "-fno-trapping-math",
           "-fopenmp", "-Wall", "-Wextra", "-Werror", "-pedantic", "-fPIC", "-shared", "-o", str(tmp_path / "g.so"),
           str(tmp_path / "g.c"), "-lm"]
    proc = subprocess.run(cmd, capture_output=True, text=True)
    assert proc.returncode == 0, proc.stderr
    fn = ctypes.CDLL(str(tmp_path / "g.so")).run
    out = np.empty(17**3, dtype=np.float32)
    struct = runners.flat_params(prog, prog.param_values(None), np.float32)
    fn(ctypes.c_void_p(out.ctypes.data), ctypes.c_void_p(struct.ctypes.data))
    c = -1 + 0.125 * np.arange(17, dtype=np.float32)
    z, y, x = np.meshgrid(c, c, c, indexing="ij")
    want = prog.evaluate(np.stack([x, y, z], axis=-1).reshape(-1, 3), math="fast")
    np.testing.assert_allclose(out, want, rtol=1e-6, atol=1e-7)


@pytest.mark.parametrize("shape", [(16, 8, 4), (13, 5, 3)])
def test_opencl_grid_with_and_without_the_default_work_group(shape):
    """(8, 8, 4) divides the first shape (runners.GRID_LOCAL_SIZE), not the second: same values."""
    require("opencl")
    prog = sdflang.load(GYROID)
    got = runners.evaluate_grid("opencl", prog, (-1, -1, -1), (0.1, 0.2, 0.3), shape)
    want = runners.evaluate_grid("numpy", prog, (-1, -1, -1), (0.1, 0.2, 0.3), shape, math="fast")
    assert np.array_equal(got.view(np.uint32), want.view(np.uint32))
