"""Forward-mode derivatives of an entry with respect to its params, as IR (spec/fit.md, "Parameter
gradients").

:func:`param_graph` copies a program's graph and adds, for every float node and every param
component, the node of its derivative (dual numbers through the IR, each rule written with IR
ops, so every evaluator and target that runs the IR runs the derivatives). Integer, unsigned and
boolean nodes are piecewise constant: their derivative is 0, and a float that depends on a param
through one (floor, a conversion, a comparison, a cell's coordinate) may **jump** as the param
changes: :func:`jumps` names where, as ``sdfc fit`` does for its gradient methods. A cell
reduction is differentiated through its selected cell: the derivative of ``min`` over the cells
is the mean of the derivatives of the cells whose value equals the minimum (one cell, except at
ties), computed by a second loop over the cells (a reduction with a fresh id whose body is the
first's, cloned); a sum's is the sum of the derivatives.
"""

from __future__ import annotations

import copy
from dataclasses import dataclass

import numpy as np

from .ir import COMPARISONS, Graph, Op, Ty

_JUMPY = {Op.FLOOR: "floor", Op.CEIL: "ceil", Op.MOD: "mod", Op.FMOD: "fmod", Op.SIGN: "sign",
          Op.CAST: "a conversion", Op.CELL: "a cell reduction's cells", Op.REACH: "a cell neighbourhood's reach"}


@dataclass
class ParamGraph:
    """A graph holding the entry (``root``) and its derivatives (``grads[k]`` for the param
    component ``comps[k]``, a ``(name, index)`` pair)."""

    graph: Graph
    root: int
    comps: list[tuple[str, int]]
    grads: list[int]


class _Builder:
    def __init__(self, g: Graph, comps: list[tuple[str, int]]):
        self.g, self.comps = g, comps
        self.n = len(comps)
        self.index = {c: k for k, c in enumerate(comps)}
        self.zero = g.const(Ty.F, 0.0)
        self.one = g.const(Ty.F, 1.0)
        self.d: dict[int, list[int | None]] = {}

    # arithmetic on node ids, None an exact zero
    def f(self, op: Op, *args: int) -> int:
        return self.g.add(op, Ty.F, args)

    def add(self, a, b):
        if a is None:
            return b
        if b is None:
            return a
        return self.f(Op.ADD, a, b)

    def sub(self, a, b):
        if b is None:
            return a
        if a is None:
            return self.f(Op.NEG, b)
        return self.f(Op.SUB, a, b)

    def scale(self, x: int, da):
        """x * da."""
        return None if da is None else self.f(Op.MUL, x, da)

    def over(self, da, x: int):
        """da / x."""
        return None if da is None else self.f(Op.DIV, da, x)

    def select(self, c: int, a, b):
        if a is None and b is None:
            return None
        return self.g.add(Op.SELECT, Ty.F, (c, self.zero if a is None else a, self.zero if b is None else b))

    def lt(self, a: int, b: int) -> int:
        return self.g.add(Op.LT, Ty.B, (a, b))

    # --- the rules ------------------------------------------------------------------------------
    def node(self, nid: int) -> list[int | None]:
        g = self.g
        node = g.nodes[nid]
        none = [None] * self.n
        if node.ty is not Ty.F:
            return none
        op, a = node.op, node.args
        if op is Op.PARAM:
            out = list(none)
            k = self.index.get(tuple(node.attr))
            if k is not None:
                out[k] = self.one
            return out
        if op in (Op.CONST, Op.POINT, Op.CAST, Op.SIGN, Op.FLOOR, Op.CEIL):
            return none
        if op is Op.REDUCE:
            return self.reduce(nid)
        if op is Op.REACH:  # piecewise linear in the centre: its formula in IR ops, differentiated
            return self.derived(self.reach(a, node.attr))
        da = [self.d[x] for x in a]
        x = a[0] if a else None
        if op is Op.SELECT:
            return [self.select(a[0], p, q) for p, q in zip(da[1], da[2])]
        if op is Op.NEG:
            return [None if p is None else self.f(Op.NEG, p) for p in da[0]]
        if op is Op.ADD:
            return [self.add(p, q) for p, q in zip(da[0], da[1])]
        if op is Op.SUB:
            return [self.sub(p, q) for p, q in zip(da[0], da[1])]
        if op is Op.MUL:
            return [self.add(self.scale(a[1], p), self.scale(a[0], q)) for p, q in zip(da[0], da[1])]
        if op is Op.DIV:  # (p - (x / y) q) / y
            return [self.over(self.sub(p, self.scale(nid, q)), a[1]) for p, q in zip(da[0], da[1])]
        if op in (Op.MIN, Op.MAX):  # the operand the value is (fmin: a NaN operand is ignored)
            c = self.g.add(Op.EQ, Ty.B, (nid, a[0]))
            return [self.select(c, p, q) for p, q in zip(da[0], da[1])]
        if op is Op.ABS:
            c = self.lt(x, self.zero)
            return [self.select(c, None if p is None else self.f(Op.NEG, p), p) for p in da[0]]
        if op is Op.SMIN:
            return self.smin(nid, a, da)
        if op is Op.LENGTH:  # sum x_i dx_i / length; 0 at the zero vector (|d length| <= |dx|: a subgradient)
            out = []
            nonzero = self.lt(self.zero, nid)
            for k in range(self.n):
                s = None
                for xi, dxi in zip(a, (d[k] for d in da)):
                    s = self.add(s, self.scale(xi, dxi))
                out.append(self.select(nonzero, self.over(s, nid), None))
            return out
        if op is Op.MOD:  # x - y floor(x / y)
            q = self.g.add(Op.FLOOR, Ty.F, (self.f(Op.DIV, a[0], a[1]),))
            return [self.sub(p, self.scale(q, r)) for p, r in zip(da[0], da[1])]
        if op is Op.FMOD:  # x - y trunc(x / y)
            ratio = self.f(Op.DIV, a[0], a[1])
            q = self.g.add(Op.SELECT, Ty.F, (self.lt(ratio, self.zero), self.g.add(Op.CEIL, Ty.F, (ratio,)),
                                             self.g.add(Op.FLOOR, Ty.F, (ratio,))))
            return [self.sub(p, self.scale(q, r)) for p, r in zip(da[0], da[1])]
        if op is Op.ATAN2:  # (x dy - y dx) / (x^2 + y^2), y = a[0], x = a[1]
            r2 = self.f(Op.ADD, self.f(Op.MUL, a[0], a[0]), self.f(Op.MUL, a[1], a[1]))
            return [self.over(self.sub(self.scale(a[1], p), self.scale(a[0], q)), r2) for p, q in zip(da[0], da[1])]
        if op is Op.POW:
            return self.pow(nid, a, da)
        factor = self.unary(op, x, nid)
        return [self.scale(factor, p) for p in da[0]]

    def reach(self, centre, size: int) -> int:
        """sdflang.evaluate.reach's formula: min over the axes of 1 - |c - floor(c + 1/2)| (cells2)
        or min(c - floor(c) + 1, floor(c) + 2 - c) (cells3)."""
        f, g = self.f, self.g
        out = None
        for c in centre:
            if size == 2:
                fl = g.add(Op.FLOOR, Ty.F, (f(Op.ADD, c, g.const(Ty.F, 0.5)),))
                d = f(Op.SUB, self.one, f(Op.ABS, f(Op.SUB, c, fl)))
            else:
                fl = g.add(Op.FLOOR, Ty.F, (c,))
                d = f(Op.MIN, f(Op.ADD, f(Op.SUB, c, fl), self.one), f(Op.SUB, f(Op.ADD, fl, g.const(Ty.F, 2.0)), c))
            out = d if out is None else f(Op.MIN, out, d)
        return out

    def derived(self, nid: int) -> list[int | None]:
        """The derivatives of a node built here (and of the new nodes under it)."""
        for m in self.g.reachable([nid]):
            if m not in self.d:
                self.d[m] = self.node(m)
        return self.d[nid]

    def unary(self, op: Op, x: int, y: int) -> int:
        """f'(x) of a one-argument float function, y = f(x)."""
        f = self.f
        if op is Op.SIN:
            return f(Op.COS, x)
        if op is Op.COS:
            return f(Op.NEG, f(Op.SIN, x))
        if op is Op.TAN:  # 1 + tan^2
            return f(Op.ADD, self.one, f(Op.MUL, y, y))
        if op is Op.EXP:
            return y
        if op is Op.LOG:
            return f(Op.DIV, self.one, x)
        if op is Op.SQRT:
            return f(Op.DIV, self.g.const(Ty.F, 0.5), y)
        if op in (Op.ASIN, Op.ACOS):
            r = f(Op.DIV, self.one, f(Op.SQRT, f(Op.SUB, self.one, f(Op.MUL, x, x))))
            return r if op is Op.ASIN else f(Op.NEG, r)
        if op is Op.ATAN:
            return f(Op.DIV, self.one, f(Op.ADD, self.one, f(Op.MUL, x, x)))
        raise AssertionError(f"no derivative rule for {op}")

    def pow(self, nid: int, a, da):
        """d x^y = y x^(y-1) dx + x^y log(x) dy (the dy term only where y depends on a param)."""
        x, y = a
        out = []
        for p, q in zip(da[0], da[1]):
            t = None
            if p is not None:
                t = self.scale(self.f(Op.MUL, y, self.f(Op.POW, x, self.f(Op.SUB, y, self.one))), p)
            if q is not None:
                t = self.add(t, self.scale(self.f(Op.MUL, nid, self.f(Op.LOG, x)), q))
            out.append(t)
        return out

    def smin(self, nid: int, a, da):
        """min(a, b) - h^2 / (4k), h = max(k - |a - b|, 0), for k > 0 (else min(a, b))."""
        x, y, k = a
        g = self.g
        c_lt = g.add(Op.LE, Ty.B, (x, y))
        diff = self.f(Op.SUB, x, y)
        h = self.f(Op.MAX, self.f(Op.SUB, k, self.f(Op.ABS, diff)), self.zero)
        on = self.lt(self.zero, h)
        sgn = g.add(Op.SELECT, Ty.F, (self.lt(diff, self.zero), g.const(Ty.F, -1.0), self.one))
        pos = self.lt(self.zero, k)
        out = []
        quarter = g.const(Ty.F, 0.25)
        for p, q, r in zip(da[0], da[1], da[2]):
            dmin = self.select(c_lt, p, q)
            # dh = dk - sign(a - b) (da - db) where h > 0
            dh = self.select(on, self.sub(r, self.scale(sgn, self.sub(p, q))), None)
            # d(h^2 / (4k)) = (2 h dh k - h^2 dk) / (4 k^2)
            num = self.sub(self.scale(self.f(Op.MUL, g.const(Ty.F, 2.0), self.f(Op.MUL, h, k)), dh),
                           self.scale(self.f(Op.MUL, h, h), r))
            dt = None if num is None else self.f(Op.MUL, quarter, self.f(Op.DIV, num, self.f(Op.MUL, k, k)))
            out.append(self.select(pos, self.sub(dmin, dt), dmin))
        return out

    # --- cell reductions ------------------------------------------------------------------------
    def clone(self, nid: int, rmap: dict[int, int], memo: dict[int, int]) -> int:
        """Node nid with the cells of the reductions in rmap replaced by those of their copies."""
        g = self.g
        if nid in memo:
            return memo[nid]
        if not g.reductions_of(nid) & rmap.keys():  # outside the bodies (the reductions themselves too)
            return nid
        node = g.nodes[nid]
        attr = node.attr
        if node.op is Op.CELL:
            attr = (rmap[attr[0]],) + tuple(attr[1:])
        elif node.op is Op.REDUCE:
            inner = attr[1]
            if inner not in rmap:
                rmap = {**rmap, inner: g.new_rid()}
            attr = (attr[0], rmap[inner], attr[2])
        args = tuple(self.clone(x, rmap, memo) for x in node.args)
        out = g.add(node.op, node.ty, args, attr)
        memo[nid] = out
        return out

    def reduce(self, nid: int) -> list[int | None]:
        g = self.g
        kind, rid, size = g.nodes[nid].attr
        value, cond, fallback = g.nodes[nid].args
        dv, dfb = self.d[value], self.d[fallback]
        out: list[int | None] = []
        if kind == "sum":
            sel = cond
        else:  # the cells whose value is the reduction's (ties: all of them, averaged)
            sel = g.add(Op.AND, Ty.B, (cond, g.add(Op.EQ, Ty.B, (value, nid))))
        count = None
        for k in range(self.n):
            if dv[k] is None and dfb[k] is None:
                out.append(None)
                continue
            rmap = {rid: g.new_rid()}
            memo: dict[int, int] = {}
            total = g.add(Op.REDUCE, Ty.F, (self.clone(dv[k] if dv[k] is not None else self.zero, rmap, memo),
                                            self.clone(sel, rmap, memo), dfb[k] if dfb[k] is not None else self.zero),
                          ("sum", rmap[rid], size))
            if kind == "sum":
                out.append(total)
                continue
            if count is None:
                cmap = {rid: g.new_rid()}
                cmemo: dict[int, int] = {}
                count = g.add(Op.REDUCE, Ty.F, (self.one, self.clone(sel, cmap, cmemo), self.one),
                              ("sum", cmap[rid], size))
            out.append(self.f(Op.DIV, total, count))
        return out


def param_graph(program, entry: str | None = None, comps: list[tuple[str, int]] | None = None) -> ParamGraph:
    """The entry and its derivatives with respect to `comps` (default: every component of every
    param, in the params' order), in a copy of the program's graph."""
    g = copy.deepcopy(program.graph)
    root = program.entry(entry).root
    if comps is None:
        comps = [(p.name, i) for p in program.params for i in range(p.type.size)]
    b = _Builder(g, list(comps))
    for nid in g.reachable([root]):
        b.d[nid] = b.node(nid)
    grads = [x if x is not None else b.zero for x in b.d[root]]
    return ParamGraph(g, root, list(comps), grads)


def jumps(program, entry: str | None = None) -> dict[str, list[tuple[str, object]]]:
    """For each param, the ops through which the entry may jump as it changes: [(what, span)],
    empty where the entry is continuous in it (as far as the IR shows)."""
    g = program.graph
    root = program.entry(entry).root
    ids = g.reachable([root])
    out: dict[str, list] = {}
    for p in program.params:
        dep: set[int] = set()
        seen: list = []
        for nid in ids:
            node = g.nodes[nid]
            if node.op is Op.PARAM:
                if node.attr[0] == p.name:
                    dep.add(nid)
                continue
            if not any(x in dep for x in node.args):
                continue
            dep.add(nid)
            why = _JUMPY.get(node.op) or ("a comparison" if node.op in COMPARISONS else None)
            if why is not None and not (node.op is Op.CAST and node.ty is Ty.F and g.nodes[node.args[0]].ty is Ty.F):
                seen.append((why, g.spans[nid]))
        out[p.name] = seen
    return out


def evaluate_param_grad(program, points, entry: str | None = None, params: dict | None = None,
                        comps: list[tuple[str, int]] | None = None, double: bool = True,
                        math: str = "precise") -> tuple[np.ndarray, np.ndarray]:
    """The entry and its derivatives at (N, 3) points by the reference evaluator (float64, or
    float32 with double=False; `math` as for Program.evaluate): values (N,) and gradients
    (N, len(comps)), the components in the params' order."""
    from .diagnostics import error
    from .evaluate import evaluate_nodes

    pts = np.asarray(points)
    if pts.ndim != 2 or pts.shape[1] != 3:
        raise error(f"points must be an (N, 3) array, got shape {pts.shape}")
    dtype = np.float64 if double else np.float32
    pg = param_graph(program, entry, comps)
    outs = evaluate_nodes(pg.graph, [pg.root, *pg.grads], pts.astype(dtype, copy=False), program.param_values(params),
                          dtype, math=math)
    n = len(pts)
    cols = [np.broadcast_to(np.asarray(o, dtype=dtype), (n,)) for o in outs]
    return cols[0].copy(), np.stack(cols[1:], axis=1) if cols[1:] else np.zeros((n, 0), dtype=dtype)
