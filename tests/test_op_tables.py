"""Every IR op has an entry in every table that handles it: reference semantics (both math
modes, both precisions), interval rules and derivative rules (the Lipschitz analysis), and a
spelling in every target, precision and math mode, with the prelude helpers the spelling calls
(the generated file of every op at once compiles in C, OpenCL, GLSL, CUDA and WGSL).

``SIGNATURES`` lists, for every op, the scalar types it is built with; a test checks that it
names every op (so a new op fails here first, naming itself) and every (op, types) that the
examples and the stdlib produce. Each other test names the op, its types and the table that
lacks it.
"""

from __future__ import annotations

import glob
from pathlib import Path

import numpy as np
import pytest

import sdflang
from sdflang.checker import EntryInfo
from sdflang.ir import LEAVES, Graph, Op, Ty
from sdflang.tables import FLOAT_ONLY_TARGETS, MATH_MODES, TARGETS

ROOT = Path(__file__).resolve().parent.parent
F, I, U, B = Ty.F, Ty.I, Ty.U, Ty.B  # noqa: E741 - the IR's own one-letter type names


def _same(types, arity):
    return [(t, (t,) * arity) for t in types]


SIGNATURES: dict[Op, list[tuple[Ty, tuple[Ty, ...]]]] = {
    **{op: _same((F, I, U), 2) for op in (Op.ADD, Op.SUB, Op.MUL, Op.DIV, Op.MIN, Op.MAX)},
    Op.REM: _same((I, U), 2),
    **{op: _same((F, I), 1) for op in (Op.NEG, Op.ABS, Op.SIGN)},
    **{op: _same((F,), 1) for op in (Op.SIN, Op.COS, Op.TAN, Op.ASIN, Op.ACOS, Op.ATAN, Op.EXP, Op.LOG,
                                     Op.SQRT, Op.FLOOR, Op.CEIL)},
    **{op: _same((F,), 2) for op in (Op.ATAN2, Op.POW, Op.MOD, Op.FMOD)},
    Op.SMIN: _same((F,), 3),
    Op.LENGTH: _same((F,), 2) + _same((F,), 3),
    Op.REACH: _same((F,), 3),
    **{op: [(B, (t, t)) for t in (F, I, U)] for op in (Op.LT, Op.LE, Op.GT, Op.GE, Op.EQ, Op.NE)},
    **{op: _same((B,), 2) for op in (Op.AND, Op.OR)},
    Op.NOT: _same((B,), 1),
    Op.SELECT: [(t, (B, t, t)) for t in (F, I, U, B)],
    **{op: _same((I, U), 2) for op in (Op.BAND, Op.BOR, Op.BXOR, Op.SHL, Op.SHR)},
    Op.BNOT: _same((I, U), 1),
    Op.CAST: [(to, (frm,)) for to in (F, I, U) for frm in (F, I, U, B) if to is not frm],
}
CASES = [(op, ty, args) for op, sigs in SIGNATURES.items() for ty, args in sigs]


def _case_id(case) -> str:
    op, ty, args = case
    return f"{op.value}:{ty.value}({','.join(a.value for a in args)})"


def _inputs(g: Graph, ty: Ty, k: int) -> int:
    """A distinct point-dependent value of type ty (k picks the axis and an offset)."""
    x = g.add(Op.ADD, F, (g.add(Op.POINT, F, (), k % 3), g.const(F, 0.125 * (k + 1))))
    if ty is F:
        return x
    if ty is B:
        return g.add(Op.LT, B, (x, g.const(F, 0.3)))
    i = g.add(Op.CAST, I, (g.add(Op.FLOOR, F, (g.add(Op.MUL, F, (x, g.const(F, 8.0))),)),))
    return i if ty is I else g.add(Op.CAST, U, (g.add(Op.ADD, I, (i, g.const(I, 16))),))


def _as_float(g: Graph, node: int, ty: Ty) -> int:
    if ty is F:
        return node
    if ty is B:
        return g.add(Op.SELECT, F, (node, g.const(F, 1.0), g.const(F, 0.0)))
    return g.add(Op.CAST, F, (node,))


def _build(cases) -> sdflang.Program:
    """A program whose one entry sums a float view of every case's node."""
    program = sdflang.loads("sdf t(p) = p.x;")
    g = Graph()
    total = None
    for j, (op, ty, args) in enumerate(cases):
        ins = [_inputs(g, t, 3 * j + a) for a, t in enumerate(args)]
        attr = 2 if op is Op.REACH else None  # REACH: the neighbourhood size
        node = g.add(op, ty, tuple(ins), attr)
        assert g.nodes[node].op is op, f"{_case_id((op, ty, args))}: folded or simplified away in the test's graph"
        value = _as_float(g, node, ty)
        total = value if total is None else g.add(Op.ADD, F, (total, value))
    program.graph = g
    program.entries = [EntryInfo("t", total, program.entries[0].span)]
    return program


def test_signatures_name_every_op():
    assert set(Op) - LEAVES - {Op.REDUCE} == set(SIGNATURES), "an op without signatures in this test"


def test_signatures_cover_what_the_programs_build():
    files = sorted(glob.glob(str(ROOT / "examples/**/*.sdf"), recursive=True))
    files += sorted(glob.glob(str(ROOT / "spec/conformance/programs/*.sdf")))
    missing = set()
    for f in files:
        g = sdflang.load(f).graph
        for n in g.nodes:
            if n.op in LEAVES or n.op is Op.REDUCE:
                continue
            key = (n.ty, tuple(g.nodes[a].ty for a in n.args))
            if key not in SIGNATURES[n.op]:
                missing.add(_case_id((n.op, *key)))
    assert not missing, f"programs build these, SIGNATURES lacks them: {sorted(missing)}"


@pytest.mark.parametrize("case", CASES, ids=_case_id)
def test_reference_intervals_derivatives_and_spellings(case):
    from sdflang.backends.emitter import Options, emit
    from sdflang.lipschitz import analyze

    program = _build([case])
    pts = np.array([[0.1, 0.2, 0.3], [-0.4, 0.5, 0.05], [0.7, -0.2, 0.9]])
    for double in (True, False):
        for math in ("precise", "fast"):
            try:
                v = program.evaluate(pts if double else pts.astype(np.float32), params={}, double=double, math=math)
            except Exception as exc:  # noqa: BLE001 - the test names the table
                pytest.fail(f"{_case_id(case)}: reference semantics (double={double}, math={math}): {exc!r}")
            assert np.shape(v) == (3,)
    try:
        analyze(program, "t")
    except Exception as exc:  # noqa: BLE001
        pytest.fail(f"{_case_id(case)}: interval or derivative rule: {exc!r}")
    for target in TARGETS:
        for double in ((False, True) if target not in FLOAT_ONLY_TARGETS else (False,)):
            for math in MATH_MODES:
                try:
                    emit(program, "t", Options(target, double=double, math=math))
                except Exception as exc:  # noqa: BLE001
                    pytest.fail(f"{_case_id(case)}: {target} spelling (double={double}, math={math}): {exc!r}")


@pytest.fixture(scope="module")
def every_op():
    return _build(CASES)


@pytest.mark.parametrize("double", [False, True], ids=["float", "double"])
@pytest.mark.parametrize("math", MATH_MODES)
def test_every_op_at_once_compiles_in_c(every_op, math, double):
    from sdflang.backends.emitter import Options, emit
    from sdflang.backends.runners import compile_c_source

    source = emit(every_op, "t", Options("c", double=double, math=math))
    compile_c_source(source + "\nint sdf_ops_probe(void);\nint sdf_ops_probe(void) { return 0; }\n")


@pytest.mark.parametrize("double", [False, True], ids=["float", "double"])
@pytest.mark.parametrize("math", MATH_MODES)
def test_every_op_at_once_builds_in_opencl(every_op, math, double):
    from sdflang.backends import runners
    from sdflang.backends.emitter import Options, emit

    try:
        runners.opencl_context()
    except runners.BackendUnavailable as exc:
        pytest.skip(f"no OpenCL platform: {exc}")
    runners.build_opencl(emit(every_op, "t", Options("opencl", double=double, math=math)))


@pytest.mark.parametrize("version", ["450", "300es"])
@pytest.mark.parametrize("math", MATH_MODES)
def test_every_op_at_once_validates_in_glsl(every_op, math, version):
    from sdflang.backends import runners
    from sdflang.backends.emitter import Options, emit

    try:
        runners.glslang_validator()
    except runners.BackendUnavailable as exc:
        pytest.skip(str(exc))
    runners.validate_glsl(emit(every_op, "t", Options("glsl", math=math, glsl_version=version)), "t", version)


@pytest.mark.parametrize("double", [False, True], ids=["float", "double"])
def test_every_op_at_once_compiles_to_ptx(every_op, double, tmp_path):
    """All math modes in one nvcc run (each file its prefix)."""
    import subprocess

    from sdflang.backends import runners
    from sdflang.backends.emitter import Options, emit

    try:
        nvcc = runners.nvcc()
    except runners.BackendUnavailable as exc:
        pytest.skip(str(exc))
    (tmp_path / "ops.cu").write_text("\n".join(emit(every_op, "t", Options("cuda", prefix=f"t_{m}", double=double, math=m))
                                               for m in MATH_MODES))
    proc = subprocess.run([nvcc, "-ptx", "-arch=compute_75", "-o", str(tmp_path / "ops.ptx"), str(tmp_path / "ops.cu")],
                          capture_output=True, text=True)
    assert proc.returncode == 0 and proc.stdout + proc.stderr == "", proc.stdout + proc.stderr


@pytest.mark.parametrize("math", MATH_MODES)
def test_every_op_at_once_compiles_in_wgsl(every_op, math):
    from sdflang.backends import runners
    from sdflang.backends.emitter import Options, emit
    from sdflang.backends.runner_wgsl import wgpu_device

    try:
        dev = wgpu_device()
    except runners.BackendUnavailable as exc:
        pytest.skip(str(exc))
    module = dev.create_shader_module(code=emit(every_op, "t", Options("wgsl", math=math)))
    dev.create_compute_pipeline(layout="auto", compute={"module": module, "entry_point": "t_kernel"})
