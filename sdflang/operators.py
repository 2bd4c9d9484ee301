"""Typing and lowering of the binary operators: GLSL-like broadcasting, matrix products."""

from __future__ import annotations

from typing import TYPE_CHECKING

from . import ast
from .ir import Op, Ty
from .types import Type, Val, unify_scalars

if TYPE_CHECKING:
    from .checker import Elaborator

ARITH = {"+": Op.ADD, "-": Op.SUB, "*": Op.MUL, "/": Op.DIV, "%": Op.REM}
COMPARE = {"<": Op.LT, "<=": Op.LE, ">": Op.GT, ">=": Op.GE, "==": Op.EQ, "!=": Op.NE}
LOGIC = {"&&": Op.AND, "||": Op.OR}
BITWISE = {"&": Op.BAND, "|": Op.BOR, "^": Op.BXOR, "<<": Op.SHL, ">>": Op.SHR}


def binary(elab: Elaborator, e: ast.Binary, a: Val, b: Val) -> Val:
    """Type-check and lower `a OP b`."""
    if Type.CELL in (a.type, b.type):
        return elab.error(f"'{e.op}' cannot be applied to a cell; use its fields", e.op_span)
    if e.op in LOGIC:
        for v, side in ((a, e.left), (b, e.right)):
            if v.type is not Type.BOOL:
                return elab.error(f"'{e.op}' needs bool operands, but this is {v.type}", side.span)
        return Val(Type.BOOL, (elab.g.add(LOGIC[e.op], Ty.B, (a.ids[0], b.ids[0])),))
    if e.op in COMPARE:
        return _compare(elab, e, a, b)
    if e.op in BITWISE:
        return _bitwise(elab, e, a, b)
    return _arith(elab, e, a, b)


def _compare(elab: Elaborator, e: ast.Binary, a: Val, b: Val) -> Val:
    op = COMPARE[e.op]
    if a.type is Type.BOOL and b.type is Type.BOOL and op in (Op.EQ, Op.NE):
        return Val(Type.BOOL, (elab.g.add(op, Ty.B, (a.ids[0], b.ids[0])),))
    for v, side in ((a, e.left), (b, e.right)):
        if not v.type.is_numeric_scalar:
            hint = "; compare components such as v.x" if v.type.is_vector or v.type is Type.MAT3 else ""
            return elab.error(f"'{e.op}' compares numbers, but this is {v.type}{hint}", side.span)
    t = unify_scalars(a.type, b.type)
    a, b = elab.cast_to(a, t), elab.cast_to(b, t)
    return Val(Type.BOOL, (elab.g.add(op, Ty.B, (a.ids[0], b.ids[0])),))


def _bitwise(elab: Elaborator, e: ast.Binary, a: Val, b: Val) -> Val:
    for v, side in ((a, e.left), (b, e.right)):
        if not v.type.is_integer:
            return elab.error(f"'{e.op}' needs int or uint operands, but this is {v.type}", side.span)
    op = BITWISE[e.op]
    if op in (Op.SHL, Op.SHR):
        t = a.type
    else:
        t = Type.UINT if Type.UINT in (a.type, b.type) else Type.INT
    a, b = elab.cast_to(a, t), elab.cast_to(b, t)
    return Val(t, (elab.g.add(op, t.scalar, (a.ids[0], b.ids[0])),))


def _arith(elab: Elaborator, e: ast.Binary, a: Val, b: Val) -> Val:
    op = ARITH[e.op]
    for v, side in ((a, e.left), (b, e.right)):
        if v.type is Type.BOOL:
            return elab.error(f"'{e.op}' needs numbers, but this is a bool", side.span)
    if op is Op.REM:
        for v, side in ((a, e.left), (b, e.right)):
            if not v.type.is_integer:
                return elab.error(f"'%' needs int or uint operands, but this is {v.type}; for floats use "
                                  "mod(x, y) (floored, like GLSL) or fmod(x, y) (truncated, like C)", side.span)
    if a.type.is_numeric_scalar and b.type.is_numeric_scalar:
        t = unify_scalars(a.type, b.type)
        a, b = elab.cast_to(a, t), elab.cast_to(b, t)
        return Val(t, (_scalar_op(elab, op, t.scalar, a.ids[0], b.ids[0], e),))
    a = _float_operand(elab, a)
    b = _float_operand(elab, b)
    if a.type is Type.MAT3 or b.type is Type.MAT3:
        return _matrix(elab, e, op, a, b)
    if a.type.is_vector and b.type.is_vector and a.type is not b.type:
        return elab.error(f"cannot combine {a.type} and {b.type} with '{e.op}'", e.op_span)
    n = max(a.type.size, b.type.size)
    xs = a.ids * n if a.type.size == 1 else a.ids
    ys = b.ids * n if b.type.size == 1 else b.ids
    return Val(a.type if a.type.size == n else b.type, tuple(_scalar_op(elab, op, Ty.F, x, y, e) for x, y in zip(xs, ys)))


def _scalar_op(elab: Elaborator, op: Op, ty: Ty, x: int, y: int, e: ast.Binary) -> int:
    if op in (Op.DIV, Op.REM) and ty is not Ty.F:
        yn = elab.g.nodes[y]
        if yn.op is Op.CONST and yn.attr == 0:
            elab.error(f"integer {'division' if op is Op.DIV else 'remainder'} by zero", e.right.span)
    return elab.g.add(op, ty, (x, y), span=e.span)


def _float_operand(elab: Elaborator, v: Val) -> Val:
    return elab.cast(v, Type.FLOAT) if v.type.is_integer else v


def _matrix(elab: Elaborator, e: ast.Binary, op: Op, a: Val, b: Val) -> Val:
    g = elab.g
    if a.type is Type.MAT3 and b.type is Type.MAT3:
        if op in (Op.ADD, Op.SUB):
            return Val(Type.MAT3, tuple(g.add(op, Ty.F, (x, y)) for x, y in zip(a.ids, b.ids)))
        if op is Op.MUL:
            return Val(Type.MAT3, tuple(dot(g, a.ids[3 * r: 3 * r + 3], b.ids[c::3]) for r in range(3) for c in range(3)))
        return elab.error("matrix division is not defined", e.op_span)
    if op is Op.MUL and a.type is Type.MAT3 and b.type is Type.VEC3:
        return Val(Type.VEC3, tuple(dot(g, a.ids[3 * r: 3 * r + 3], b.ids) for r in range(3)))
    if op is Op.MUL and a.type is Type.VEC3 and b.type is Type.MAT3:
        return Val(Type.VEC3, tuple(dot(g, a.ids, b.ids[c::3]) for c in range(3)))
    if a.type is Type.FLOAT and op in (Op.MUL, Op.ADD, Op.SUB):
        return Val(Type.MAT3, tuple(g.add(op, Ty.F, (a.ids[0], y)) for y in b.ids))
    if b.type is Type.FLOAT and op in (Op.MUL, Op.DIV, Op.ADD, Op.SUB):
        return Val(Type.MAT3, tuple(g.add(op, Ty.F, (x, b.ids[0])) for x in a.ids))
    return elab.error(f"'{e.op}' is not defined between {a.type} and {b.type}", e.op_span)


def dot(g, xs, ys) -> int:
    """IR for the dot product of two equal-length lists of float nodes (left to right)."""
    total = g.add(Op.MUL, Ty.F, (xs[0], ys[0]))
    for x, y in zip(xs[1:], ys[1:]):
        total = g.add(Op.ADD, Ty.F, (total, g.add(Op.MUL, Ty.F, (x, y))))
    return total

