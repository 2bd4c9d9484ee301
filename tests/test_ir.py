"""The IR's op table is complete, hash-consing merges equal nodes, folding never touches params."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

import sdflang
from sdflang.evaluate import REFERENCE_OPS, apply_op
from sdflang.ir import Graph, Node, Op, Ty

ARITY = {Op.SMIN: 3, Op.SELECT: 3, Op.LENGTH: 3, Op.REACH: 3}
UNARY = {Op.NEG, Op.ABS, Op.SIGN, Op.SIN, Op.COS, Op.TAN, Op.ASIN, Op.ACOS, Op.ATAN, Op.EXP, Op.LOG,
         Op.SQRT, Op.FLOOR, Op.CEIL, Op.NOT, Op.BNOT, Op.CAST}


@pytest.mark.parametrize("op", sorted(REFERENCE_OPS, key=lambda o: o.value), ids=lambda o: o.value)
def test_reference_semantics_exist_for(op):
    n = 1 if op in UNARY else ARITY.get(op, 2)
    if op in (Op.AND, Op.OR, Op.NOT):
        args, types, ty = [np.array([True, False])] * n, [Ty.B] * n, Ty.B
    elif op in (Op.BAND, Op.BOR, Op.BXOR, Op.BNOT, Op.SHL, Op.SHR, Op.REM):
        args, types, ty = [np.array([6, 3], dtype=np.uint32)] * n, [Ty.U] * n, Ty.U
    elif op is Op.SELECT:
        args, types, ty = [np.array([True, False]), np.array([1.0, 2.0]), np.array([3.0, 4.0])], [Ty.B, Ty.F, Ty.F], Ty.F
    else:
        args, types, ty = [np.array([0.25, 0.5])] * n, [Ty.F] * n, Ty.F
    out = apply_op(Node(op, ty, tuple(range(n))), args, types)
    assert np.asarray(out).shape == (2,)


def test_hash_consing_merges_equal_nodes():
    g = Graph()
    x = g.add(Op.POINT, Ty.F, (), 0)
    a = g.add(Op.SIN, Ty.F, (x,))
    assert g.add(Op.SIN, Ty.F, (x,)) == a
    assert g.add(Op.COS, Ty.F, (x,)) != a


def test_folding_uses_reference_semantics_and_keeps_signed_zero():
    g = Graph()
    two = g.const(Ty.F, 2.0)
    assert g.nodes[g.add(Op.MUL, Ty.F, (two, two))].attr == 4.0
    assert g.const(Ty.F, -0.0) != g.const(Ty.F, 0.0)
    big = g.const(Ty.I, 2**31 - 1)
    assert g.nodes[g.add(Op.ADD, Ty.I, (big, g.const(Ty.I, 1)))].attr == -(2**31)


def test_params_are_never_folded():
    prog = sdflang.loads("param k: float = 2.0; sdf s(p) = sin(k * 3.0) + p.x;")
    ops = {prog.graph.nodes[i].op for i in prog.graph.reachable([prog.entry().root])}
    assert Op.PARAM in ops and Op.SIN in ops
    pts = np.zeros((1, 3))
    assert prog.evaluate(pts, params={"k": 1.0}, double=True)[0] == pytest.approx(np.sin(3.0))
    assert prog.evaluate(pts, double=True)[0] == pytest.approx(np.sin(6.0))


def test_node_ids_are_topological():
    prog = sdflang.load(Path(__file__).parent.parent / "examples/dataset/porous_28d.sdf")
    for i, node in enumerate(prog.graph.nodes):
        assert all(a < i for a in node.args)


def test_a_call_repeated_with_the_same_arguments_is_inlined_once(monkeypatch):
    """f_i(x) = f_{i-1}(x) + f_{i-1}(x), 16 deep: the calls of each level share their argument
    nodes, so the second inlines to the first's nodes without walking the body again (2^16 walks
    otherwise); the entry is 2^15 (x + 1), with bound 2^15."""
    from sdflang.checker import Elaborator

    n = 16
    src = "fn f0(x: float) -> float = x + 1.0;\n" + "".join(
        f"fn f{i}(x: float) -> float = f{i - 1}(x) + f{i - 1}(x);\n" for i in range(1, n)) + f"sdf a(p) = f{n - 1}(p.x);\n"
    walks = []
    expr = Elaborator.expr
    monkeypatch.setattr(Elaborator, "expr", lambda self, e, scope: walks.append(1) or expr(self, e, scope))
    prog = sdflang.loads(src)
    assert len(walks) < 40 * n, len(walks)
    pts = np.array([[0.5, 0.0, 0.0], [-2.0, 1.0, 1.0]])
    assert np.allclose(prog.evaluate(pts, double=True), 2.0 ** (n - 1) * (pts[:, 0] + 1.0), rtol=0, atol=0)
