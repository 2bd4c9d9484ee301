"""The builtin functions: their signatures and how each lowers to IR nodes.

Componentwise functions take float, vec2 or vec3 (GLSL's genType); an int argument is
promoted to float and a scalar argument is broadcast against a vector one. min, max, clamp,
abs and sign also have integer forms when every argument is an integer scalar.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from typing import TYPE_CHECKING

from . import ast
from .hashing import multilinear_hash, random01
from .ir import Op, Ty
from .operators import dot
from .types import ERR, VECTOR_OF_SIZE, Type, Val

if TYPE_CHECKING:
    from .checker import Elaborator

BUILTIN_CONSTANTS = {"PI": math.pi, "TAU": 2.0 * math.pi}
Handler = Callable[["Elaborator", ast.Call, list[Val]], Val]
BUILTINS: dict[str, Handler] = {}


def _arity(elab: Elaborator, call: ast.Call, args: list[Val], *counts: int) -> bool:
    if len(args) in counts:
        return True
    want = " or ".join(str(c) for c in counts)
    elab.error(f"'{call.name}' takes {want} argument{'s' * (counts != (1,))}, got {len(args)}", call.span)
    return False


def _gen_args(elab: Elaborator, call: ast.Call, args: list[Val]) -> tuple[Type, list[tuple[int, ...]]] | None:
    """Promote to float genType and broadcast; returns the result type and per-arg id tuples."""
    vals = []
    for v, expr in zip(args, call.args):
        if v.type.is_integer:
            v = elab.cast(v, Type.FLOAT)
        if v.type not in (Type.FLOAT, Type.VEC2, Type.VEC3):
            elab.error(f"'{call.name}' takes float, vec2 or vec3 arguments, but this is {v.type}", expr.span)
            return None
        vals.append(v)
    sizes = {v.type.size for v in vals if v.type.size > 1}
    if len(sizes) > 1:
        elab.error(f"'{call.name}' mixes vectors of different sizes", call.span)
        return None
    n = sizes.pop() if sizes else 1
    return VECTOR_OF_SIZE[n], [v.ids * n if v.type.size == 1 else v.ids for v in vals]


def _int_args(args: list[Val]) -> Type | None:
    """The common integer type when every argument is an int/uint scalar, else None."""
    if args and all(v.type.is_integer for v in args):
        return Type.UINT if any(v.type is Type.UINT for v in args) else Type.INT
    return None


def componentwise(name: str, nargs: int, build: Callable, int_op: Op | None = None) -> None:
    """Register a genType function built per component by build(g, *ids) -> id."""

    def handler(elab: Elaborator, call: ast.Call, args: list[Val]) -> Val:
        if not _arity(elab, call, args, nargs):
            return ERR
        it = _int_args(args) if int_op is not None else None
        if it is Type.UINT and int_op is Op.ABS:
            return elab.cast_to(args[0], Type.UINT)  # a uint is its own absolute value
        if it is not None and not (int_op is Op.SIGN and it is Type.UINT):
            ids = [elab.cast_to(v, it).ids[0] for v in args]
            return Val(it, (_int_build(elab, int_op, it, ids),))
        shaped = _gen_args(elab, call, args)
        if shaped is None:
            return ERR
        t, cols = shaped
        return Val(t, tuple(build(elab.g, *comp) for comp in zip(*cols)))

    BUILTINS[name] = handler


def _int_build(elab: Elaborator, op: Op, t: Type, ids: list[int]) -> int:
    g = elab.g
    if op is Op.MAX and len(ids) == 3:  # clamp
        return g.add(Op.MIN, t.scalar, (g.add(Op.MAX, t.scalar, (ids[0], ids[1])), ids[2]))
    return g.add(op, t.scalar, tuple(ids))


def _op(op: Op) -> Callable:
    return lambda g, *xs: g.add(op, Ty.F, xs)


def _c(g, v: float) -> int:
    return g.const(Ty.F, v)


for _name, _o in [("sin", Op.SIN), ("cos", Op.COS), ("tan", Op.TAN), ("asin", Op.ASIN), ("acos", Op.ACOS),
                  ("atan", Op.ATAN), ("exp", Op.EXP), ("log", Op.LOG), ("sqrt", Op.SQRT),
                  ("floor", Op.FLOOR), ("ceil", Op.CEIL)]:
    componentwise(_name, 1, _op(_o))
componentwise("abs", 1, _op(Op.ABS), Op.ABS)
componentwise("sign", 1, _op(Op.SIGN), Op.SIGN)
componentwise("fract", 1, lambda g, x: g.add(Op.SUB, Ty.F, (x, g.add(Op.FLOOR, Ty.F, (x,)))))
for _name, _o in [("atan2", Op.ATAN2), ("pow", Op.POW), ("mod", Op.MOD), ("fmod", Op.FMOD)]:
    componentwise(_name, 2, _op(_o))
componentwise("min", 2, _op(Op.MIN), Op.MIN)
componentwise("max", 2, _op(Op.MAX), Op.MAX)
componentwise("clamp", 3, lambda g, x, lo, hi: g.add(Op.MIN, Ty.F, (g.add(Op.MAX, Ty.F, (x, lo)), hi)), Op.MAX)
componentwise("mix", 3, lambda g, x, y, a: g.add(Op.ADD, Ty.F, (
    g.add(Op.MUL, Ty.F, (x, g.add(Op.SUB, Ty.F, (_c(g, 1.0), a)))), g.add(Op.MUL, Ty.F, (y, a)))))
componentwise("step", 2, lambda g, edge, x: g.add(Op.SELECT, Ty.F, (
    g.add(Op.LT, Ty.B, (x, edge)), _c(g, 0.0), _c(g, 1.0))))
componentwise("smin", 3, lambda g, a, b, k: g.add(Op.SMIN, Ty.F, (a, b, k)))
componentwise("smax", 3, lambda g, a, b, k: g.add(Op.NEG, Ty.F, (g.add(Op.SMIN, Ty.F, (
    g.add(Op.NEG, Ty.F, (a,)), g.add(Op.NEG, Ty.F, (b,)), k)),)))


def _smoothstep(g, e0, e1, x):
    t = g.add(Op.DIV, Ty.F, (g.add(Op.SUB, Ty.F, (x, e0)), g.add(Op.SUB, Ty.F, (e1, e0))))
    t = g.add(Op.MIN, Ty.F, (g.add(Op.MAX, Ty.F, (t, _c(g, 0.0))), _c(g, 1.0)))
    poly = g.add(Op.SUB, Ty.F, (_c(g, 3.0), g.add(Op.MUL, Ty.F, (_c(g, 2.0), t))))
    return g.add(Op.MUL, Ty.F, (g.add(Op.MUL, Ty.F, (t, t)), poly))


componentwise("smoothstep", 3, _smoothstep)


def _vector_arg(elab: Elaborator, call: ast.Call, v: Val, i: int, sizes=(2, 3)) -> Val | None:
    if v.type.is_integer:
        v = elab.cast(v, Type.FLOAT)
    if v.type.size not in sizes or v.type not in (Type.FLOAT, Type.VEC2, Type.VEC3):
        want = " or ".join({1: "float", 2: "vec2", 3: "vec3"}[s] for s in sizes)
        elab.error(f"'{call.name}' takes {want}, but this is {v.type}", call.args[i].span)
        return None
    return v


def builtin(name: str):
    def register(fn: Handler) -> Handler:
        BUILTINS[name] = fn
        return fn
    return register


def _length_ids(g, ids) -> int:
    """Euclidean length; the length of a single float is its absolute value."""
    return g.add(Op.LENGTH, Ty.F, tuple(ids)) if len(ids) > 1 else g.add(Op.ABS, Ty.F, tuple(ids))


@builtin("length")
def _length(elab, call, args):
    if not _arity(elab, call, args, 1):
        return ERR
    v = _vector_arg(elab, call, args[0], 0, (1, 2, 3))
    return Val(Type.FLOAT, (_length_ids(elab.g, v.ids),)) if v else ERR


@builtin("distance")
def _distance(elab, call, args):
    if not _arity(elab, call, args, 2):
        return ERR
    shaped = _gen_args(elab, call, args)
    if shaped is None:
        return ERR
    _, (xs, ys) = shaped
    diff = [elab.g.add(Op.SUB, Ty.F, (x, y)) for x, y in zip(xs, ys)]
    return Val(Type.FLOAT, (_length_ids(elab.g, diff),))


@builtin("dot")
def _dot(elab, call, args):
    if not _arity(elab, call, args, 2):
        return ERR
    shaped = _gen_args(elab, call, args)
    if shaped is None:
        return ERR
    _, (xs, ys) = shaped
    return Val(Type.FLOAT, (dot(elab.g, xs, ys),))


@builtin("cross")
def _cross(elab, call, args):
    if not _arity(elab, call, args, 2):
        return ERR
    a = _vector_arg(elab, call, args[0], 0, (3,))
    b = _vector_arg(elab, call, args[1], 1, (3,))
    if a is None or b is None:
        return ERR
    g = elab.g

    def term(i, j):
        return g.add(Op.SUB, Ty.F, (g.add(Op.MUL, Ty.F, (a.ids[i], b.ids[j])), g.add(Op.MUL, Ty.F, (a.ids[j], b.ids[i]))))

    return Val(Type.VEC3, (term(1, 2), term(2, 0), term(0, 1)))


@builtin("normalize")
def _normalize(elab, call, args):
    if not _arity(elab, call, args, 1):
        return ERR
    v = _vector_arg(elab, call, args[0], 0, (1, 2, 3))
    if v is None:
        return ERR
    n = _length_ids(elab.g, v.ids)
    return Val(v.type, tuple(elab.g.add(Op.DIV, Ty.F, (x, n)) for x in v.ids))


# --- matrices ------------------------------------------------------------------------------------
@builtin("transpose")
def _transpose(elab, call, args):
    if not _arity(elab, call, args, 1):
        return ERR
    if args[0].type is not Type.MAT3:
        return elab.error(f"'transpose' takes a mat3, but this is {args[0].type}", call.args[0].span)
    m = args[0].ids
    return Val(Type.MAT3, tuple(m[3 * c + r] for r in range(3) for c in range(3)))


def _angle(elab, call, v: Val, i: int) -> int | None:
    if v.type.is_integer:
        v = elab.cast(v, Type.FLOAT)
    if v.type is not Type.FLOAT:
        elab.error(f"the angle of '{call.name}' must be a float (radians), but this is {v.type}", call.args[i].span)
        return None
    return v.ids[0]


def _rotation(axis: int) -> Handler:
    def handler(elab, call, args):
        if not _arity(elab, call, args, 1):
            return ERR
        a = _angle(elab, call, args[0], 0)
        if a is None:
            return ERR
        g = elab.g
        c, s = g.add(Op.COS, Ty.F, (a,)), g.add(Op.SIN, Ty.F, (a,))
        ns, one, zero = g.add(Op.NEG, Ty.F, (s,)), _c(g, 1.0), _c(g, 0.0)
        rows = {
            0: (one, zero, zero, zero, c, ns, zero, s, c),
            1: (c, zero, s, zero, one, zero, ns, zero, c),
            2: (c, ns, zero, s, c, zero, zero, zero, one),
        }[axis]
        return Val(Type.MAT3, rows)
    return handler


BUILTINS["rotate_x"] = _rotation(0)
BUILTINS["rotate_y"] = _rotation(1)
BUILTINS["rotate_z"] = _rotation(2)


@builtin("rotate_axis")
def _rotate_axis(elab, call, args):
    """Rodrigues' rotation about a (normalized here) axis by an angle, right-handed."""
    if not _arity(elab, call, args, 2):
        return ERR
    axis = _vector_arg(elab, call, args[0], 0, (3,))
    a = _angle(elab, call, args[1], 1)
    if axis is None or a is None:
        return ERR
    g = elab.g
    n = _length_ids(g, axis.ids)
    x, y, z = (g.add(Op.DIV, Ty.F, (u, n)) for u in axis.ids)
    c, s = g.add(Op.COS, Ty.F, (a,)), g.add(Op.SIN, Ty.F, (a,))
    t = g.add(Op.SUB, Ty.F, (_c(g, 1.0), c))

    def mul(*xs):
        out = xs[0]
        for v in xs[1:]:
            out = g.add(Op.MUL, Ty.F, (out, v))
        return out

    def add(p, q):
        return g.add(Op.ADD, Ty.F, (p, q))

    def sub(p, q):
        return g.add(Op.SUB, Ty.F, (p, q))

    return Val(Type.MAT3, (
        add(mul(t, x, x), c), sub(mul(t, x, y), mul(s, z)), add(mul(t, x, z), mul(s, y)),
        add(mul(t, x, y), mul(s, z)), add(mul(t, y, y), c), sub(mul(t, y, z), mul(s, x)),
        sub(mul(t, x, z), mul(s, y)), add(mul(t, y, z), mul(s, x)), add(mul(t, z, z), c),
    ))


# --- constructors and conversions ----------------------------------------------------------------
def _vector_ctor(n: int) -> Handler:
    target = VECTOR_OF_SIZE[n]

    def handler(elab, call, args):
        ids: list[int] = []
        for v, expr in zip(args, call.args):
            if v.type.is_integer:
                v = elab.cast(v, Type.FLOAT)
            if v.type not in (Type.FLOAT, Type.VEC2, Type.VEC3):
                return elab.error(f"'{call.name}' is built from floats and vectors, but this is {v.type}", expr.span)
            ids.extend(v.ids)
        if len(args) == 1 and len(ids) == 1:
            return Val(target, tuple(ids) * n)
        if len(ids) != n:
            return elab.error(f"'{call.name}' needs {n} components, got {len(ids)}", call.span)
        return Val(target, tuple(ids))
    return handler


BUILTINS["vec2"] = _vector_ctor(2)
BUILTINS["vec3"] = _vector_ctor(3)


@builtin("mat3")
def _mat3(elab, call, args):
    """mat3(s): s on the diagonal; mat3(r0, r1, r2): three vec3 rows; mat3(9 floats): row-major."""
    vals = [elab.cast(v, Type.FLOAT) if v.type.is_integer else v for v in args]
    g = elab.g
    if len(vals) == 1 and vals[0].type is Type.MAT3:
        return vals[0]
    if len(vals) == 1 and vals[0].type is Type.FLOAT:
        s, z = vals[0].ids[0], _c(g, 0.0)
        return Val(Type.MAT3, (s, z, z, z, s, z, z, z, s))
    if len(vals) == 3 and all(v.type is Type.VEC3 for v in vals):
        return Val(Type.MAT3, vals[0].ids + vals[1].ids + vals[2].ids)
    if len(vals) == 9 and all(v.type is Type.FLOAT for v in vals):
        return Val(Type.MAT3, tuple(v.ids[0] for v in vals))
    got = ", ".join(str(v.type) for v in args) or "nothing"
    return elab.error(f"'mat3' takes one float, three vec3 rows or nine floats (row-major), got {got}", call.span)


def _conversion(target: Type) -> Handler:
    def handler(elab, call, args):
        if not _arity(elab, call, args, 1):
            return ERR
        v = args[0]
        if not (v.type.is_numeric_scalar or v.type is Type.BOOL):
            return elab.error(f"'{call.name}' converts a scalar, but this is {v.type}", call.args[0].span)
        return elab.cast_to(v, target)
    return handler


BUILTINS["float"] = _conversion(Type.FLOAT)
BUILTINS["int"] = _conversion(Type.INT)
BUILTINS["uint"] = _conversion(Type.UINT)
BUILTINS["bool"] = _conversion(Type.BOOL)


# --- hashing ---------------------------------------------------------------------------------------
@builtin("hash3")
def _hash3(elab, call, args):
    """hash3(ix, iy, iz): the multilinear hash of integer coordinates (a uint)."""
    if not _arity(elab, call, args, 3):
        return ERR
    ids = []
    for v, expr in zip(args, call.args):
        if not v.type.is_integer:
            return elab.error(f"'hash3' takes int coordinates, but this is {v.type}", expr.span)
        ids.append(elab.cast_to(v, Type.INT).ids[0])
    return Val(Type.UINT, (multilinear_hash(elab.g, *ids),))


@builtin("rnd")
def _rnd(elab, call, args):
    """rnd(t, k): the k-th uniform number in [0, 1) of the stream seeded by the uint t."""
    if not _arity(elab, call, args, 2):
        return ERR
    ids = []
    for v, expr in zip(args, call.args):
        if not v.type.is_integer:
            return elab.error(f"'rnd' takes a uint seed and an int index, but this is {v.type}", expr.span)
        ids.append(elab.cast_to(v, Type.UINT).ids[0])
    return Val(Type.FLOAT, (random01(elab.g, ids[0], ids[1]),))
