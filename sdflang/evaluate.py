"""The reference evaluator: numpy semantics of every IR op, vectorized over points.

This module is the living definition of what each op means. Constant folding uses the same
:func:`apply_op`, and every backend is tested against :func:`evaluate`. Float work happens in
the requested precision (float32 by default, float64 on request); integers are 32-bit and
wrap around.
"""

from __future__ import annotations

from collections.abc import Callable

import numpy as np

from .ir import Graph, Node, Op, Ty, np_dtype

# Offsets of the cells of a neighbourhood, x fastest: (0,0,0), (1,0,0), (0,1,0), (1,1,0), ...
CELL_OFFSETS = {
    size: [(i % size, (i // size) % size, i // (size * size)) for i in range(size**3)] for size in (2, 3)
}


def _int_div(x, y, dtype):
    """C integer division (truncating); division by zero gives 0."""
    x64, y64 = x.astype(np.int64), y.astype(np.int64)
    safe = np.where(y64 == 0, 1, y64)
    q = np.abs(x64) // np.abs(safe) * np.sign(x64) * np.sign(safe)
    return np.where(y64 == 0, 0, q).astype(np.int64).astype(dtype, casting="unsafe")


def _int_rem(x, y, dtype):
    """C remainder (sign of the dividend); remainder by zero gives 0."""
    q = _int_div(x, y, np.int64)
    r = x.astype(np.int64) - q * y.astype(np.int64)
    return np.where(y.astype(np.int64) == 0, 0, r).astype(dtype, casting="unsafe")


def _smin(a, b, k):
    """Quadratic smooth minimum: min(a, b) - max(k - |a - b|, 0)^2 / (4k); plain min for k <= 0."""
    h = np.fmax(k - np.abs(a - b), 0)
    return np.where(k > 0, np.fmin(a, b) - h * h * 0.25 / k, np.fmin(a, b))


def reach(x, y, z, size: int):
    """Distance from a point (in cell units) to the nearest cell outside its neighbourhood:
    cells2 covers [C - 1, C + 1]^3 around C = floor(x + 0.5), cells3 covers [F - 1, F + 2]^3
    around F = floor(x)."""
    out = None
    for c in (x, y, z):
        if size == 2:
            d = 1 - np.abs(c - np.floor(c + 0.5))
        else:
            f = np.floor(c)
            d = np.fmin(c - f + 1, f + 2 - c)
        out = d if out is None else np.fmin(out, d)
    return out


def _shift_amount(y):
    return (y.astype(np.int64) & 31).astype(np.uint32)


def _cast(x, src: Ty, dst: Ty, float_dtype):
    if dst is Ty.B:
        return x != 0
    if dst is Ty.F:
        return x.astype(float_dtype)
    dtype = np_dtype(dst)
    if src is Ty.F:
        # Truncation toward zero, saturating at the ends of the target's range; NaN gives 0
        # (OpenCL's convert_int_sat_rtz). Clipping happens in float64, where the bounds are exact.
        lo, hi = (-(2.0**31), 2.0**31 - 1) if dst is Ty.I else (0.0, 2.0**32 - 1)
        t = np.clip(np.trunc(x.astype(np.float64)), lo, hi)
        return np.where(np.isnan(t), 0, t).astype(np.int64).astype(dtype)
    return x.astype(np.int64).astype(dtype, casting="unsafe") if src is Ty.B else x.astype(dtype, casting="unsafe")


_FLOAT_UNARY: dict[Op, Callable] = {
    Op.SIN: np.sin, Op.COS: np.cos, Op.TAN: np.tan, Op.ASIN: np.arcsin, Op.ACOS: np.arccos,
    Op.ATAN: np.arctan, Op.EXP: np.exp, Op.LOG: np.log, Op.SQRT: np.sqrt, Op.FLOOR: np.floor,
    Op.CEIL: np.ceil,
}

_COMPARE: dict[Op, Callable] = {
    Op.LT: np.less, Op.LE: np.less_equal, Op.GT: np.greater, Op.GE: np.greater_equal,
    Op.EQ: np.equal, Op.NE: np.not_equal,
}


def _fast_ops() -> dict:
    from . import fastmath as fm

    return {Op.SIN: fm.sin, Op.COS: fm.cos, Op.TAN: fm.tan, Op.ASIN: fm.asin, Op.ACOS: fm.acos, Op.ATAN: fm.atan,
            Op.EXP: fm.exp, Op.LOG: fm.log, Op.ATAN2: fm.atan2, Op.POW: fm.pow}


FAST_OPS = _fast_ops()


def apply_op(node: Node, a: list, arg_types: list[Ty], float_dtype=np.float64, math: str = "precise"):
    """The value of one non-leaf, non-reduction node given its argument arrays. With
    ``math="fast"`` and float32, the float functions are sdflang's own (sdflang.fastmath)."""
    op, ty = node.op, node.ty
    if math == "fast" and float_dtype == np.float32 and op in FAST_OPS:
        return FAST_OPS[op](*a)
    if op in _FLOAT_UNARY:
        return _FLOAT_UNARY[op](a[0])
    if op in _COMPARE:
        return _COMPARE[op](a[0], a[1])
    is_int = ty in (Ty.I, Ty.U)
    if op is Op.NEG:
        return (np.zeros_like(a[0]) - a[0]) if is_int else -a[0]
    if op is Op.ADD:
        return a[0] + a[1]
    if op is Op.SUB:
        return a[0] - a[1]
    if op is Op.MUL:
        return a[0] * a[1]
    if op is Op.DIV:
        return _int_div(a[0], a[1], np_dtype(ty)) if is_int else a[0] / a[1]
    if op is Op.REM:
        return _int_rem(a[0], a[1], np_dtype(ty))
    if op is Op.MIN:
        return np.fmin(a[0], a[1])  # C fmin: a NaN operand is ignored
    if op is Op.MAX:
        return np.fmax(a[0], a[1])
    if op is Op.ABS:
        return np.abs(a[0])
    if op is Op.SIGN:
        if ty is Ty.F:  # 1 or -1, and x itself for zeros and NaN (so -0 and NaN survive)
            return np.where(a[0] > 0, 1, np.where(a[0] < 0, -1, a[0])).astype(a[0].dtype)
        return np.sign(a[0])
    if op is Op.ATAN2:
        return np.arctan2(a[0], a[1])
    if op is Op.POW:
        return np.power(a[0], a[1])
    if op is Op.MOD:
        return a[0] - a[1] * np.floor(a[0] / a[1])
    if op is Op.FMOD:
        return np.fmod(a[0], a[1])
    if op is Op.SMIN:
        return _smin(a[0], a[1], a[2])
    if op is Op.LENGTH:
        total = a[0] * a[0]
        for x in a[1:]:
            total = total + x * x
        return np.sqrt(total)
    if op is Op.AND:
        return np.logical_and(a[0], a[1])
    if op is Op.OR:
        return np.logical_or(a[0], a[1])
    if op is Op.NOT:
        return np.logical_not(a[0])
    if op is Op.SELECT:
        return np.where(a[0], a[1], a[2])
    if op is Op.BAND:
        return a[0] & a[1]
    if op is Op.BOR:
        return a[0] | a[1]
    if op is Op.BXOR:
        return a[0] ^ a[1]
    if op is Op.BNOT:
        return ~a[0]
    if op is Op.SHL:
        return (a[0].astype(np.uint32) << _shift_amount(a[1])).astype(np_dtype(ty), casting="unsafe")
    if op is Op.SHR:
        return (a[0] >> _shift_amount(a[1]).astype(a[0].dtype)).astype(np_dtype(ty), casting="unsafe")
    if op is Op.CAST:
        return _cast(a[0], arg_types[0], ty, float_dtype)
    if op is Op.REACH:
        return reach(a[0], a[1], a[2], node.attr)
    raise AssertionError(f"no reference semantics for {op}")


REFERENCE_OPS = {op for op in Op if op not in (Op.CONST, Op.PARAM, Op.POINT, Op.CELL, Op.REDUCE)}

_REDUCE_COMBINE = {"min": np.fmin, "max": np.fmax, "sum": np.add}


class _Run:
    """One evaluation: the arrays computed so far and the current cell of each reduction."""

    def __init__(self, graph: Graph, points, params: dict, float_dtype, math: str = "precise"):
        self.g = graph
        self.math = math
        self.points = points
        self.params = params
        self.fdt = float_dtype
        self.cell_index: dict[int, int] = {}
        self._body_cache: dict[int, list[int]] = {}

    def leaf(self, node: Node):
        if node.op is Op.CONST:
            return np.array([node.attr], dtype=np_dtype(node.ty, self.fdt))
        if node.op is Op.POINT:
            return self.points[node.attr]
        if node.op is Op.PARAM:
            name, index = node.attr
            return np.array([self.params[name][index]], dtype=self.fdt)
        raise AssertionError(node.op)

    def run(self, ids: list[int], env: dict, active: frozenset[int], free: dict[int, list[int]] | None = None) -> None:
        """Compute the nodes of ids that belong in the loops `active`; free[nid] lists the
        arrays that are dead once nid is computed (the top level drops them, which keeps the
        working set in cache)."""
        for nid in ids:
            if nid in env or not self.g.reductions_of(nid) <= active:
                continue
            node = self.g.nodes[nid]
            if node.op is Op.REDUCE:
                env[nid] = self.reduce(nid, env, active)
            elif node.op is Op.CELL:
                rid, size, axis = node.attr
                env[nid] = env[node.args[0]] + np.int32(CELL_OFFSETS[size][self.cell_index[rid]][axis])
            elif node.op in (Op.CONST, Op.POINT, Op.PARAM):
                env[nid] = self.leaf(node)
            else:
                args = [env[a] for a in node.args]
                env[nid] = apply_op(node, args, [self.g.nodes[a].ty for a in node.args], self.fdt, self.math)
            if free is not None:
                for dead in free.get(nid, ()):
                    del env[dead]

    def reduce(self, nid: int, env: dict, active: frozenset[int]):
        node = self.g.nodes[nid]
        kind, rid, size = node.attr
        value, cond, fallback = node.args
        body = self._body_cache.get(nid)
        if body is None:
            body = [m for m in self.g.reachable(node.args) if rid in self.g.reductions_of(m)]
            self._body_cache[nid] = body
        inner = active | {rid}
        acc = hit = None
        for k in range(size**3):
            self.cell_index[rid] = k
            local = dict(env)
            self.run(body, local, inner)
            v, c = local[value], local[cond]
            if acc is None:
                acc, hit = v, c
            else:
                # The first passing cell starts the accumulator, so no identity (+-inf) is needed.
                acc = np.where(c, np.where(hit, _REDUCE_COMBINE[kind](acc, v), v), acc)
                hit = np.logical_or(hit, c)
        return np.where(hit, acc, env[fallback])


# The float ops whose reference value is one numpy ufunc of the operands (apply_op above): graphs
# made only of these (and leaves) run as a list of ufunc calls into reused buffers (_Compiled).
_UFUNCS: dict[Op, Callable] = {Op.ADD: np.add, Op.SUB: np.subtract, Op.MUL: np.multiply, Op.DIV: np.divide,
                               Op.NEG: np.negative, Op.MIN: np.fmin, Op.MAX: np.fmax, Op.ABS: np.abs,
                               Op.ATAN2: np.arctan2, Op.POW: np.power, Op.FMOD: np.fmod, **_FLOAT_UNARY}


class _Compiled:
    """A float graph without reductions as ufunc calls: each node that varies with the point is
    written into a buffer of the chunk's size, reused once the node is dead (the working set stays in
    cache, no allocation per node), and the nodes constant in p are computed once per call, as
    (1,)-arrays. The same ufuncs on the same operands as apply_op, so the same values, bit for bit
    (tests/test_semantics.py)."""

    def __init__(self, graph: Graph, roots: list[int]):
        ids = graph.reachable(roots)
        self.graph = graph
        self.roots = roots
        varies = set()
        for i in ids:
            n = graph.nodes[i]
            if n.op is Op.POINT or any(a in varies for a in n.args):
                varies.add(i)
        last: dict[int, int] = {}
        for k, i in enumerate(ids):
            for a in graph.nodes[i].args:
                last[a] = k
        self.steps: list[tuple] = []  # (node id, ufunc, arg ids, varies, dead arg ids after it)
        for k, i in enumerate(ids):
            n = graph.nodes[i]
            dead = tuple(a for a in dict.fromkeys(n.args) if last.get(a) == k and a in varies and a not in roots)
            self.steps.append((i, _UFUNCS.get(n.op), n.args, i in varies, dead))

    @staticmethod
    def supports(graph: Graph, roots: list[int]) -> bool:
        for i in graph.reachable(roots):
            n = graph.nodes[i]
            if n.ty is not Ty.F or not (n.op in (Op.CONST, Op.PARAM, Op.POINT) or n.op in _UFUNCS):
                return False
        return True

    def run(self, rows, params: dict, float_dtype) -> list:
        n = rows[0].shape[0] if len(rows) else 0
        env: dict = {}
        free: list = []
        g = self.graph
        for i, f, args, varies, dead in self.steps:
            node = g.nodes[i]
            if f is None:
                if node.op is Op.POINT:
                    env[i] = rows[node.attr]
                elif node.op is Op.CONST:
                    env[i] = np.array([node.attr], dtype=float_dtype)
                else:
                    name, index = node.attr
                    env[i] = np.array([params[name][index]], dtype=float_dtype)
                continue
            a = [env[x] for x in args]
            if varies:
                out = free.pop() if free else np.empty(n, dtype=float_dtype)
                env[i] = f(*a, out=out)
            else:
                env[i] = f(*a)
            for x in dead:
                buf = env.pop(x)
                if buf.base is None and buf.shape == (n,):  # (a buffer of ours, not a row of the points)
                    free.append(buf)
        return [np.broadcast_to(env[r], (n,)).copy() for r in self.roots]


def evaluate_nodes(graph: Graph, roots: list[int], points, params: dict, float_dtype=np.float32,
                   math: str = "precise") -> list:
    """Evaluate the given root nodes at N points; returns one (N,) array per root."""
    pts = np.asarray(points, dtype=float_dtype)
    if math != "fast" or float_dtype != np.float32:
        compiled = _compiled(graph, roots)
        if compiled is not None:
            with np.errstate(all="ignore"):
                return compiled.run(np.ascontiguousarray(pts.T), params, float_dtype)
    run = _Run(graph, np.ascontiguousarray(pts.T), params, float_dtype, math)  # one contiguous row per axis
    ids, free = _plan(graph, roots)
    env: dict = {}
    with np.errstate(all="ignore"):
        run.run(ids, env, frozenset(), free)
    n = pts.shape[0]
    return [np.broadcast_to(env[r], (n,)).copy() for r in roots]


def _compiled(graph: Graph, roots: list[int]) -> _Compiled | None:
    """The graph's compiled form for these roots (kept on the graph, which does not change once
    built), or None when it has another op, a non-float node or a reduction."""
    cache = graph.__dict__.setdefault("_eval_compiled", {})
    key = tuple(roots)
    if key not in cache:
        cache[key] = _Compiled(graph, roots) if _Compiled.supports(graph, roots) else None
    return cache[key]


def _plan(graph: Graph, roots: list[int]) -> tuple[list[int], dict[int, list[int]]]:
    """The nodes to compute for roots, in order, and after which top-level node each top-level
    array is dead (kept on the graph: a program's graph does not change once it is built)."""
    plans = graph.__dict__.setdefault("_eval_plans", {})
    key = tuple(roots)
    if key in plans:
        return plans[key]
    ids = graph.reachable(roots)
    top = [n for n in ids if not graph.reductions_of(n)]
    last: dict[int, int] = {}  # top-level node -> the last top-level node that reads it
    for nid in top:
        for a in graph.nodes[nid].args:
            if not graph.reductions_of(a):  # (a reduction's value and condition live in its loop)
                last[a] = nid
        if graph.nodes[nid].op is Op.REDUCE:  # what runs in its loops (nested ones too) reads top-level nodes
            for m in graph.reachable(graph.nodes[nid].args):
                if graph.reductions_of(m):
                    for a in graph.nodes[m].args:
                        if not graph.reductions_of(a):
                            last[a] = nid
    free: dict[int, list[int]] = {}
    for a, user in last.items():
        if a not in roots:
            free.setdefault(user, []).append(a)
    plans[key] = (ids, free)
    return ids, free
