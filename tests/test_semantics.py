"""Conformance of the reference evaluator with the language description, against numpy.

The vectors live in tests/conformance.py so other evaluators can run the same table; this file
runs each of them in float64 (tight) and float32 (loose), and adds the checks that are not
point-wise values: constant folding, CSE, params, imports, compile-time errors.
"""

from __future__ import annotations

import functools
import math
import textwrap

import numpy as np
import pytest
from conformance import CASES, POINTS, Case, np_rnd

import sdflang
from sdflang.ir import Op


@functools.cache
def _load(source: str) -> sdflang.Program:
    return sdflang.loads(source)


def _evaluate(case: Case, double: bool) -> np.ndarray:
    prog = _load(case.source)
    pts = POINTS[case.points]
    names = case.entries if case.entries is not None else (None,)
    outs = [prog.evaluate(pts, entry=n, params=case.params, double=double) for n in names]
    for out in outs:
        assert out.shape == (len(pts),)
        assert out.dtype == (np.float64 if double else np.float32)
    return np.stack(outs, axis=1) if case.entries is not None else outs[0]


def _expected(case: Case, shape) -> np.ndarray:
    with np.errstate(all="ignore"):
        want = np.asarray(case.ref(POINTS[case.points]), dtype=np.float64)
    return np.broadcast_to(want.reshape(shape[0], -1).reshape(shape) if want.ndim else want, shape)


def test_case_table_is_well_formed():
    names = [c.name for c in CASES]
    assert len(names) == len(set(names)), "case names must be unique"
    assert len(CASES) >= 150
    for c in CASES:
        assert c.points in POINTS, c.name


@pytest.mark.parametrize("case", CASES, ids=lambda c: c.name)
def test_conformance_float64(case: Case):
    got = _evaluate(case, double=True)
    want = _expected(case, got.shape)
    np.testing.assert_allclose(got, want, rtol=case.rtol64, atol=case.atol64, err_msg=case.name)


@pytest.mark.parametrize("case", CASES, ids=lambda c: c.name)
def test_conformance_float32(case: Case):
    got = _evaluate(case, double=False)
    want = _expected(case, got.shape)
    np.testing.assert_allclose(got.astype(np.float64), want, rtol=case.rtol32, atol=case.atol32, err_msg=case.name)


# --- constant folding, CSE, simplification ------------------------------------------------------
def _reachable_ops(prog: sdflang.Program, entry: str | None = None) -> list[Op]:
    g = prog.graph
    return [g.nodes[i].op for i in g.reachable([prog.entry(entry).root])]


def test_constant_subexpressions_are_folded():
    prog = sdflang.loads("sdf f(p) = sin(PI / 6.0) * 2.0;\nsdf g(p) = p.x + sin(PI / 6.0) * 2.0 + float(2147483647 + 1);\n")
    root = prog.graph.nodes[prog.entry("f").root]
    assert root.op is Op.CONST
    assert root.attr == pytest.approx(1.0, abs=1e-15)
    ops = _reachable_ops(prog, "g")
    assert Op.SIN not in ops and Op.CAST not in ops
    consts = [prog.graph.nodes[i].attr for i in prog.graph.reachable([prog.entry("g").root])
              if prog.graph.nodes[i].op is Op.CONST]
    assert any(c == pytest.approx(1.0 - 2.0**31) for c in consts)
    pts = POINTS["unit"]
    np.testing.assert_allclose(prog.evaluate(pts, entry="g", double=True), pts[:, 0] + 1.0 - 2.0**31, rtol=1e-15)


def test_params_are_never_folded():
    prog = sdflang.loads("param a: float = 0.5 in [0.0, 2.0];\nsdf f(p) = sin(a * 2.0) + cos(PI) + p.x * 0.0;\n")
    ops = _reachable_ops(prog)
    assert Op.PARAM in ops and Op.SIN in ops
    assert Op.COS not in ops  # cos(PI) is folded
    pts = POINTS["unit"]
    np.testing.assert_allclose(prog.evaluate(pts, double=True), math.sin(1.0) - 1.0, rtol=1e-15)
    np.testing.assert_allclose(prog.evaluate(pts, params={"a": 1.5}, double=True), math.sin(3.0) - 1.0, rtol=1e-15)
    np.testing.assert_allclose(prog.evaluate(pts, params={"a": 0.25}), math.sin(0.5) - 1.0, rtol=1e-6)
    # no state is kept between evaluations: the default comes back
    np.testing.assert_allclose(prog.evaluate(pts, double=True), math.sin(1.0) - 1.0, rtol=1e-15)


def test_a_const_may_not_depend_on_a_param():
    with pytest.raises(sdflang.SdfError) as exc:
        sdflang.loads("param a: float = 1.0;\nconst B = a * 2.0;\nsdf f(p) = B + a;\n")
    assert "constant" in str(exc.value)


def test_common_subexpressions_are_shared():
    prog = sdflang.loads(textwrap.dedent("""
        fn s(x: float) = sin(x * 2.0);
        sdf twice(p) = sin(p.x * 2.0) + sin(p.x * 2.0);
        sdf inlined(p) = s(p.x) * s(p.x);
        sdf with_let(p) { let v = sin(p.x * 2.0); v * v }
    """))
    g = prog.graph
    for name in ("twice", "inlined", "with_let"):
        ops = _reachable_ops(prog, name)
        assert ops.count(Op.SIN) == 1, name
        assert ops.count(Op.MUL) == (1 if name == "twice" else 2), name
    # the same expression in two entries is the same node
    assert prog.entry("inlined").root == prog.entry("with_let").root
    everything = g.reachable([e.root for e in prog.entries])
    assert sum(g.nodes[i].op is Op.SIN for i in everything) == 1


def test_exact_identities_are_simplified_and_others_are_not():
    prog = sdflang.loads(textwrap.dedent("""
        sdf times_one(p) = p.x * 1.0;
        sdf div_one(p) = p.x / 1;
        sdf neg_neg(p) = -(-p.x);
        sdf const_select(p) = true ? p.x : p.y;
        sdf times_zero(p) = p.x * 0.0;
        sdf plus_zero(p) = p.x + 0.0;
    """))
    g = prog.graph
    for name in ("times_one", "div_one", "neg_neg", "const_select"):
        node = g.nodes[prog.entry(name).root]
        assert node.op is Op.POINT and node.attr == 0, name
    assert g.nodes[prog.entry("times_zero").root].op is Op.MUL
    assert g.nodes[prog.entry("plus_zero").root].op is Op.ADD
    pts = np.array([[-1.5, 0.0, 0.0], [np.inf, 0.0, 0.0]])
    out = prog.evaluate(pts, entry="times_zero", double=True)
    assert out[0] == 0.0 and math.copysign(1.0, out[0]) == -1.0 and np.isnan(out[1])


def test_literal_zero_divisor_is_a_compile_error():
    for src in ("sdf f(p) = float(int(p.x) / 0);", "sdf f(p) = float(int(p.x) % 0u);"):
        with pytest.raises(sdflang.SdfError) as exc:
            sdflang.loads(src)
        assert "by zero" in str(exc.value)


def test_integer_literal_limits():
    sdflang.loads("sdf f(p) = float(2147483647) + float(4294967295u) + float(0xFFFFFFFFu);")
    for src in ("sdf f(p) = float(2147483648);", "sdf f(p) = float(4294967296u);", "sdf f(p) = float(0xFFFFFFFF);"):
        with pytest.raises(sdflang.SdfError):
            sdflang.loads(src)


def test_float_remainder_operator_is_an_error():
    with pytest.raises(sdflang.SdfError) as exc:
        sdflang.loads("sdf f(p) = p.x % 2.0;")
    assert "mod" in str(exc.value)


# --- random numbers and cells -------------------------------------------------------------------
def test_rnd_is_in_unit_interval_on_a_24_bit_grid():
    rng = np.random.default_rng(7)
    pts = rng.integers(-(2**23), 2**23, (4000, 3)).astype(np.float64)
    prog = sdflang.loads("sdf f(p) = rnd(uint(int(p.x)) * 2654435761u + uint(int(p.y)), int(p.z));")
    want = np_rnd(pts[:, 0].astype(np.int64) * 2654435761 + pts[:, 1].astype(np.int64), pts[:, 2].astype(np.int64))
    for double in (False, True):
        out = prog.evaluate(pts, double=double).astype(np.float64)
        assert out.min() >= 0.0 and out.max() < 1.0
        np.testing.assert_array_equal(out * 2.0**24, np.round(out * 2.0**24))
        np.testing.assert_array_equal(out, want)
    assert 0.45 < want.mean() < 0.55


def test_rnd_never_reaches_one_even_in_float32():
    from conformance import T_MAX

    prog = sdflang.loads(f"sdf f(p) = rnd({T_MAX}u, 0) + p.x * 0.0;")
    for double in (False, True):
        out = prog.evaluate(np.zeros((1, 3)), double=double)
        assert out[0] == 1.0 - 2.0**-24 and out[0] < 1.0


def test_cells2_rounds_halves_up():
    # lo via max of -ix: a min reduction would be clamped to the reach
    prog = sdflang.loads("sdf lo(p) = -(max c in cells2(p) { -float(c.ix) });\nsdf hi(p) = max c in cells2(p) { float(c.ix) };\n")
    pts = np.array([[0.5, 0, 0], [-0.5, 0, 0], [0.49, 0, 0], [1.5, 0, 0], [-1.5, 0, 0], [2.0, 0, 0]])
    np.testing.assert_array_equal(prog.evaluate(pts, entry="lo"), [0, -1, -1, 1, -2, 1])
    np.testing.assert_array_equal(prog.evaluate(pts, entry="hi"), [1, 0, 0, 2, -1, 2])


def _ordered_sum(order, marked):
    acc = 0.0
    for off in order:
        acc += 2.0**53 if off == marked else 1.0
    return acc


@pytest.mark.parametrize("marked", [(1, 0, 0), (0, 1, 0), (1, 1, 0), (0, 0, 1)])
def test_cells_are_visited_x_fastest(marked):
    # float addition is not associative: 2^53 + 1 rounds back to 2^53, so the position of the
    # one big term in the visiting order shows in the rounded sum
    src = (f"sdf f(p) = sum c in cells2(p) {{ (c.ix == {marked[0] - 1} && c.iy == {marked[1] - 1} "
           f"&& c.iz == {marked[2] - 1}) ? 9007199254740992.0 : 1.0 }};")
    out = sdflang.loads(src).evaluate(np.array([[0.2, 0.2, 0.2]]), double=True)
    x_fastest = [(i % 2, (i // 2) % 2, i // 4) for i in range(8)]
    z_fastest = [(i // 4, (i // 2) % 2, i % 2) for i in range(8)]
    assert out[0] == _ordered_sum(x_fastest, marked)
    if marked != (0, 1, 0) and marked != (1, 1, 0):
        assert _ordered_sum(x_fastest, marked) != _ordered_sum(z_fastest, marked)


def test_min_with_where_needs_else():
    with pytest.raises(sdflang.SdfError) as exc:
        sdflang.loads("sdf f(p) = min c in cells3(p) where c.ix > 0 { 1.0 };")
    assert "else" in str(exc.value)


# --- functions, entries, params ------------------------------------------------------------------
def test_builtin_shadowing_warns():
    prog = sdflang.loads("fn abs(x: float) -> float = x * 2.0;\nsdf f(p) = abs(p.x);\n")
    assert any("shadows" in w.message for w in prog.warnings)


def test_functions_do_not_see_caller_locals():
    with pytest.raises(sdflang.SdfError) as exc:
        sdflang.loads("fn f() = q;\nsdf e(p) { let q = 1.0; f() }\n")
    assert "unknown name 'q'" in str(exc.value)


def test_recursion_is_an_error():
    with pytest.raises(sdflang.SdfError) as exc:
        sdflang.loads("fn a(x: float) -> float = b(x);\nfn b(x: float) -> float = a(x);\nsdf f(p) = p.x;\n")
    assert "recursi" in str(exc.value)


def test_entries_default_is_first():
    prog = sdflang.loads("sdf first(p) = p.x;\nsdf second(p) = p.y;\n")
    assert [e.name for e in prog.entries] == ["first", "second"]
    pts = POINTS["unit"]
    np.testing.assert_array_equal(prog.evaluate(pts, double=True), pts[:, 0])
    np.testing.assert_array_equal(prog.evaluate(pts, entry="second", double=True), pts[:, 1])
    with pytest.raises(sdflang.SdfError):
        prog.evaluate(pts, entry="third")


PARAMS_SRC = textwrap.dedent("""
    param s: float = 0.5 in [0.0, 1.0];
    param v: vec3 = vec3(7, 10, 15) in [1.0, 20.0];
    param lo: vec3 = vec3(0.0) in [vec3(-1, -2, -3), vec3(1, 2, 3)];
    param M: mat3 = mat3(1, 2, 3, 4, 5, 6, 7, 8, 10);
    sdf f(p) = dot(M * p, v) + s + lo.y;
""")


def test_param_interface():
    prog = sdflang.loads(PARAMS_SRC)
    assert [p.name for p in prog.params] == ["s", "v", "lo", "M"]
    assert [str(p.type) for p in prog.params] == ["float", "vec3", "vec3", "mat3"]
    assert prog.param("v").default == (7.0, 10.0, 15.0)
    assert prog.param("v").lo == (1.0,) * 3 and prog.param("v").hi == (20.0,) * 3
    assert prog.param("lo").lo == (-1.0, -2.0, -3.0) and prog.param("lo").hi == (1.0, 2.0, 3.0)
    assert prog.param("M").default == (1.0, 2.0, 3.0, 4.0, 5.0, 6.0, 7.0, 8.0, 10.0)
    assert prog.param("M").lo is None


def test_param_overrides_shapes_and_sizes():
    prog = sdflang.loads(PARAMS_SRC)
    pts = POINTS["unit"]
    m = np.array([[0.5, -1.0, 2.0], [3.0, 0.0, 1.0], [-2.0, 1.0, 4.0]])
    want = (pts @ m.T) @ [1.0, 2.0, 3.0] + 0.5 + 0.25
    flat = prog.evaluate(pts, params={"M": tuple(m.reshape(-1)), "v": [1, 2, 3], "lo": (0, 0.25, 0)}, double=True)
    nested = prog.evaluate(pts, params={"M": m.tolist(), "v": np.array([1.0, 2.0, 3.0]), "lo": np.array([0, 0.25, 0])},
                           double=True)
    np.testing.assert_allclose(flat, want, rtol=1e-13, atol=1e-13)
    np.testing.assert_array_equal(flat, nested)
    with pytest.raises(sdflang.SdfError):
        prog.evaluate(pts, params={"v": (1.0, 2.0)})
    with pytest.raises(sdflang.SdfError):
        prog.evaluate(pts, params={"nope": 1.0})


def test_points_must_be_n_by_3():
    prog = sdflang.loads("sdf f(p) = p.x;")
    with pytest.raises(sdflang.SdfError):
        prog.evaluate(np.zeros((4, 2)))


# --- imports --------------------------------------------------------------------------------------
def _write(path, text):
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text(textwrap.dedent(text), encoding="utf-8")


def test_file_import_relative_to_importing_file(tmp_path, monkeypatch):
    _write(tmp_path / "lib" / "util.sdf", """
        import "more.sdf";
        const SCALE = 3.0;
        fn twist(p: vec3) -> vec3 = vec3(p.y, -p.x, p.z) * SCALE;
    """)
    _write(tmp_path / "lib" / "more.sdf", "fn sq(x: float) = x * x;\n")
    _write(tmp_path / "main.sdf", """
        import "lib/util.sdf";
        sdf f(p) = sq(twist(p).x) + twist(p).y;
    """)
    pts = POINTS["unit"]
    want = (3.0 * pts[:, 1]) ** 2 - 3.0 * pts[:, 0]
    prog = sdflang.load(tmp_path / "main.sdf")
    np.testing.assert_allclose(prog.evaluate(pts, double=True), want, rtol=1e-13, atol=1e-13)
    # loads: file imports are relative to the current directory
    monkeypatch.chdir(tmp_path)
    prog2 = sdflang.loads('import "lib/util.sdf";\nsdf f(p) = sq(twist(p).x) + twist(p).y;\n')
    np.testing.assert_allclose(prog2.evaluate(pts, double=True), want, rtol=1e-13, atol=1e-13)


def test_module_import_via_sdflang_path(tmp_path, monkeypatch):
    _write(tmp_path / "mods" / "mymod.sdf", "fn bump(x: float) = x + 1.0;\n")
    _write(tmp_path / "mods" / "pkg" / "sub.sdf", "import mymod;\nconst K = 10.0;\n")
    _write(tmp_path / "other" / "extra.sdf", "fn halve(x: float) = x * 0.5;\n")
    monkeypatch.setenv("SDFLANG_PATH", f"{tmp_path / 'mods'}:{tmp_path / 'other'}")
    prog = sdflang.loads("import mymod;\nimport pkg.sub;\nimport extra;\nimport shapes;\n"
                         "sdf f(p) = halve(bump(p.x) * K) + sd_sphere(p, 1.0);\n")
    pts = POINTS["unit"]
    np.testing.assert_allclose(prog.evaluate(pts, double=True),
                               (pts[:, 0] + 1.0) * 5.0 + np.linalg.norm(pts, axis=1) - 1.0, rtol=1e-13, atol=1e-13)


def test_sdflang_path_comes_before_the_stdlib(tmp_path, monkeypatch):
    _write(tmp_path / "shapes.sdf", "fn sd_sphere(p: vec3, r: float) -> float = 42.0;\n")
    monkeypatch.setenv("SDFLANG_PATH", str(tmp_path))
    prog = sdflang.loads("import shapes;\nsdf f(p) = sd_sphere(p, 1.0);\n")
    np.testing.assert_array_equal(prog.evaluate(POINTS["unit"]), 42.0)


def test_diamond_import_is_read_once(tmp_path):
    _write(tmp_path / "d.sdf", "const D = 2.0;\n")
    _write(tmp_path / "b.sdf", 'import "d.sdf";\nfn b(x: float) = x * D;\n')
    _write(tmp_path / "c.sdf", 'import "d.sdf";\nfn c(x: float) = x + D;\n')
    _write(tmp_path / "main.sdf", 'import "b.sdf";\nimport "c.sdf";\nsdf f(p) = b(p.x) + c(p.y);\n')
    prog = sdflang.load(tmp_path / "main.sdf")
    pts = POINTS["unit"]
    np.testing.assert_allclose(prog.evaluate(pts, double=True), 2.0 * pts[:, 0] + pts[:, 1] + 2.0, rtol=1e-15)


def test_missing_module_is_an_error(tmp_path, monkeypatch):
    monkeypatch.setenv("SDFLANG_PATH", str(tmp_path))
    with pytest.raises(sdflang.SdfError) as exc:
        sdflang.loads("import no_such_module;\nsdf f(p) = p.x;\n")
    assert "no_such_module" in str(exc.value)


# --- the compiled path of the reference evaluator ----------------------------------------------
def test_compiled_evaluation_is_the_general_one_bit_for_bit():
    """Float graphs without reductions run as ufunc calls into reused buffers (evaluate._Compiled);
    every such entry of the examples and the conformance programs gives the same bits as the
    general node-by-node path, float32 and float64, at random points and at special ones (zeros,
    huge values, infinities, NaN), and some entries of each kind take each path."""
    from pathlib import Path

    from sdflang import evaluate as ev

    root_dir = Path(__file__).resolve().parent.parent
    files = sorted(root_dir.glob("examples/**/*.sdf")) + sorted((root_dir / "spec/conformance/programs").glob("*.sdf"))
    rng = np.random.default_rng(12)
    pts = np.concatenate([rng.uniform(-3, 3, (300, 3)), rng.uniform(-300, 300, (100, 3)),
                          rng.choice([0.0, -0.0, 1e30, -1e30, np.inf, -np.inf, np.nan, 0.5], (64, 3))])
    compiled = general = 0
    for path in files:
        prog = sdflang.load(path)
        for e in prog.entries:
            root = prog.entry(e.name).root
            if ev._compiled(prog.graph, [root]) is None:
                general += 1
                continue
            compiled += 1
            values = prog.param_values(None)
            for dtype in (np.float32, np.float64):
                (fast,) = ev.evaluate_nodes(prog.graph, [root], pts, values, dtype)
                x = np.asarray(pts, dtype=dtype)
                run = ev._Run(prog.graph, np.ascontiguousarray(x.T), values, dtype)
                ids, free = ev._plan(prog.graph, [root])
                env: dict = {}
                with np.errstate(all="ignore"):
                    run.run(ids, env, frozenset(), free)
                slow = np.broadcast_to(env[root], (len(x),))
                assert fast.dtype == slow.dtype
                np.testing.assert_array_equal(fast.view(np.uint8), np.ascontiguousarray(slow).view(np.uint8),
                                              err_msg=f"{path.name}:{e.name} {dtype.__name__}")
    assert compiled >= 20 and general >= 20, (compiled, general)
