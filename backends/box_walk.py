"""The node walk of ``P_box`` (backends/box.py): each node's range and gradient over the box as
code, cell reductions included (spec/abi.md, "The box bound").

A node is *exact* when its operands are: constants, params, a cell's coordinate inside its loop
(not where the reduction takes its cells as one range), and every op over exact operands.
Exact integer and boolean nodes (the hashes, the ``where`` conditions) are spelled as the entry's
own code; an exact float is the entry's expression with its two ends rounded outward (the entry
may round it differently, fused or not). The other nodes take interval rules:

- the forward rules of ``sdflang.lipschitz.Domain`` (+ - * / neg sin cos min max abs length);
- ``floor`` (the ends' floors, slope 0 almost everywhere), a cast of a float to an int (the ends',
  clamped to +-2^28) and sums and differences of int ranges (a cell's base coordinate);
- ``reach`` as 1 - |c - floor(c + 1/2)| (cells2) or min(c - floor c + 1, floor c + 2 - c)
  (cells3) per axis, met with its known range, and the min of the three;
- comparisons as three-valued conditions (a pair: surely true, possibly true), ``&&``, ``||``, ``!``
  over them, ``select`` by a condition (the hull of both operands where it is undecided);
- int and uint ops over ranges: sums of ranges of known magnitude, a uint shifted right, masked or
  reduced by a constant; the type's whole range where no rule is sharper (a hash of a range);
- a cell reduction (backends/box_cells.py): a loop over every cell the box's base coordinates can
  reach (at most ``MAX_CELLS``, else the body once with the cells' coordinates as ranges). For a min: the least lower end of
  the cells that may be included, and an upper end from the cells every point of the box includes
  (its own neighbourhood holds them: the fallback cannot be chosen), else the largest upper end; a
  second pass takes the hull of the slopes of the cells whose range reaches below that upper end
  (the only ones that can be the minimum somewhere). A max mirrors it; a sum adds each sure cell's
  range and slope, and the hull with 0 of a possible one's.

The slope bound holds wherever the entry is differentiable in the box (every rule is the
derivative's, and floor, a cell's choice or a condition change it only on a set of measure 0):
it is the box's Lipschitz constant where the entry is continuous, as every entry with a finite
static bound is.
"""

from __future__ import annotations

import numpy as np

from sdflang.ir import Graph, Op, Ty
from sdflang.lipschitz import FORWARD_OPS

from .bound import _TextSinCos

MAX_CELLS = 64  # cells one reduction's loop visits at most (a larger box: the symbolic cell, box_cells._symbolic)
_CLAMP = 268435456.0  # 2^28: a float's floor cast to an int, with room to add the neighbourhood
_COMPARE = {Op.LT, Op.LE, Op.GT, Op.GE, Op.EQ, Op.NE}


class _Exact(tuple):
    """An exact float's range (its ends rounded outward) with its exact expression."""

    exact: str


def _ranged(lo: str, hi: str, exact: str) -> _Exact:
    r = _Exact((lo, hi))
    r.exact = exact
    return r


class Unsupported(Exception):
    """A node without a box rule."""


def _exact_nodes(g: Graph, ids: list[int]) -> set[int]:
    """The nodes exact whatever the box (no point, no cell under them)."""
    exact: set[int] = set()
    for i in ids:
        n = g.nodes[i]
        if n.op in (Op.CONST, Op.PARAM) or (n.op not in (Op.POINT, Op.REDUCE, Op.CELL) and all(a in exact for a in n.args)):
            exact.add(i)
    return exact


def check(g: Graph, root: int) -> None:
    """Raises Unsupported where a node under root has no box rule (a cell's coordinate taken as a
    range, as a reduction over too many cells takes it)."""
    ids = g.reachable([root])
    exact = _exact_nodes(g, ids)
    for i in ids:
        n = g.nodes[i]
        if i in exact or n.op in (Op.POINT, Op.CELL):
            continue
        ty, arg = n.ty, (g.nodes[n.args[0]].ty if n.args else None)
        ok = ((ty is Ty.F and (n.op in FORWARD_OPS or n.op in (Op.FLOOR, Op.REACH)))
              or (ty is Ty.F and n.op is Op.REDUCE and n.attr[0] in ("min", "max", "sum"))
              or (ty is Ty.F and n.op is Op.SELECT)
              or (ty is Ty.F and n.op is Op.CAST and arg in (Ty.I, Ty.U))
              or ty in (Ty.I, Ty.U)  # every int op has a rule (the type's whole range, at worst)
              or (ty is Ty.B and n.op in _COMPARE and arg in (Ty.F, Ty.I, Ty.U))
              or (ty is Ty.B and n.op in (Op.AND, Op.OR, Op.NOT)))
        if n.op is Op.REDUCE and g.nodes[n.args[1]].ty is not Ty.B:
            ok = False
        if not ok:
            raise Unsupported(f"%{i}: {n.op.value} ({ty.value})", f"'{n.op.value}'")


def _is_exact(r) -> bool:
    return r is not None and (hasattr(r, "exact") or r[0] == r[1])


class _Ints(tuple):
    """An int range (lo, hi) whose ends are at most ``mag`` in magnitude (so sums stay in range)."""

    mag: int


def _ints(lo: str, hi: str, mag: int):
    if mag >= 2**31 - 1:
        return None  # (None: the type's whole range)
    r = _Ints((lo, hi))
    r.mag = mag
    return r


class BoxWalk:
    """Emits the nodes of one entry into the BoundEmitter ``b`` over the BoxTextDomain ``D``.
    ``rng[i]``: a float's (lo, hi), an int's (lo, hi), a condition's (sure, possible); an exact
    node's two ends are one expression. ``grad[i]``: a float's three components (None: 0)."""

    def __init__(self, b, D, points: list):
        self.b, self.D, self.em, self.g = b, D, b.em, b.em.g
        self.points = points
        self.ids = self.g.reachable([self.em.entry.root])
        self.symbolic: set[int] = set()  # reductions whose cells are taken as one range (too many cells)
        self.cells = {}  # reduction id -> {axis: CELL node}
        reduce_of = {}
        for i in self.ids:
            n = self.g.nodes[i]
            if n.op is Op.CELL:
                self.cells.setdefault(n.attr[0], {})[n.attr[2]] = i
            elif n.op is Op.REDUCE:
                reduce_of[n.attr[1]] = i
        self.loops: dict[int, frozenset[int]] = {}
        for rid in sorted(reduce_of, key=reduce_of.get, reverse=True):  # an outer REDUCE has a larger id
            self.loops[rid] = frozenset({rid}).union(*(self.loops[r] for r in self.g.reductions_of(reduce_of[rid])))
        self.loop_var: dict[tuple[int, int], str] = {}
        self.k = 0

    # --- spelling ------------------------------------------------------------------------------
    def tvar(self, ty: Ty, text: str) -> str:
        """A named value of IR type ty (b.var's, typed)."""
        b = self.b
        if ty is Ty.F:
            return b.var(text)
        name = f"b{b.n}"
        b.n += 1
        const = "" if self.em.glsl else "const "
        b.lines.append((b._q, name, f"{const}{self.em.tname(ty)} {name} = {text};", text))
        return name

    def fresh(self, stem: str) -> str:
        self.k += 1
        return f"{stem}{self.k}"

    def line(self, text: str) -> None:
        self.b.lines.append(self.b._q + text)

    def mutable(self, ty: Ty, name: str, init: str) -> None:
        self.line(f"{self.em.tname(ty)} {name} = {init};")

    # --- the walk ------------------------------------------------------------------------------
    def nest(self, nid: int) -> frozenset[int]:
        return frozenset().union(*(self.loops[r] for r in self.g.reductions_of(nid)))

    def scope(self, rng: dict, grad: dict, active: frozenset[int], newest: int | None, want_grad: bool) -> None:
        """The nodes that belong in the loop nest ``active`` whose innermost loop is ``newest``."""
        for i in self.ids:
            rids = self.g.reductions_of(i)
            if i in rng or not (rids <= active and (newest in rids if newest is not None else not rids)):
                continue
            self.node(i, rng, grad, active, want_grad)

    def node(self, i: int, rng: dict, grad: dict, active, want_grad: bool) -> None:
        g, em, D = self.g, self.em, self.D
        n = g.nodes[i]
        none = [None] * 3
        with np.errstate(over="ignore"):  # a literal beyond float's range rounds to inf
            rounded = np.float32(n.attr) if n.op is Op.CONST and n.ty is Ty.F else None
        if rounded is not None and not em.opts.double and float(rounded) != n.attr:
            # a literal that float rounds: the float ends around it (the entry's value is the real one's)
            lo = rounded
            lo = lo if float(lo) < n.attr else np.nextafter(lo, np.float32(-np.inf))
            rng[i], grad[i] = _ranged(self.b.lit(float(lo)), self.b.lit_up(n.attr), em.leaf(n)), none
        elif n.op in (Op.CONST, Op.PARAM):
            v = em.leaf(n) if n.op is Op.CONST else em.param_access(*n.attr)
            rng[i], grad[i] = (v, v), none
        elif n.op is Op.POINT:
            one = self.b.lit(1.0)
            rng[i] = self.points[n.attr]
            grad[i] = [(one, one) if k == n.attr else None for k in range(3)]
        elif n.op is Op.CELL:
            rid, size, axis = n.attr
            if rid in self.symbolic:  # every cell the box can reach: the base's range + [0, size - 1]
                base = rng[n.args[0]]
                rng[i] = _ints(base[0], self.tvar(Ty.I, f"{base[1]} + {size - 1}"), getattr(base, "mag", 2**28) + size)
            else:
                v = self.loop_var[(rid, axis)]
                rng[i] = (v, v)
            grad[i] = none
        elif n.op not in (Op.POINT, Op.REDUCE) and all(_is_exact(rng[a]) for a in n.args):
            args = [getattr(rng[a], "exact", rng[a][0]) for a in n.args]
            arg_ty = g.nodes[n.args[0]].ty if n.args else None
            v = self.tvar(n.ty, em._apply(n.op, n.ty, args, arg_ty, n.attr))
            rng[i] = _ranged(D.bind(D.down(v)), D.bind(D.up(v)), v) if n.ty is Ty.F else (v, v)
            grad[i] = none
        elif n.op is Op.REDUCE:
            self.reduce(i, rng, grad, active, want_grad)
        elif n.ty is Ty.B:
            rng[i], grad[i] = self.condition(n, rng), none
        elif n.ty in (Ty.I, Ty.U):
            rng[i], grad[i] = self.int_range(n, rng), none
        elif n.op is Op.FLOOR:
            lo, hi = rng[n.args[0]]
            rng[i], grad[i] = (self.tvar(Ty.F, self.b.f(Op.FLOOR, lo)), self.tvar(Ty.F, self.b.f(Op.FLOOR, hi))), none
        elif n.op is Op.CAST:  # an int range as floats
            src = g.nodes[n.args[0]].ty
            if rng[n.args[0]] is None:  # the type's whole range
                lo, hi = (-2147483648.0, 2147483648.0) if src is Ty.I else (0.0, 4294967296.0)
                rng[i], grad[i] = (self.b.lit(lo), self.b.lit(hi)), none
            else:
                lo, hi = rng[n.args[0]]
                r = (self.tvar(Ty.F, em._apply(Op.CAST, Ty.F, [lo], src)), self.tvar(Ty.F, em._apply(Op.CAST, Ty.F, [hi], src)))
                rng[i], grad[i] = (D.bind(D.down(r[0])), D.bind(D.up(r[1]))), none
        elif n.op is Op.REACH:
            rng[i], grad[i] = self.reach(n, rng, grad, want_grad)
        elif n.op is Op.SELECT:
            rng[i], grad[i] = self.select(n, rng, grad, want_grad)
        else:
            sc = _TextSinCos(self.b, *rng[n.args[0]]) if n.op in (Op.SIN, Op.COS) else None
            rng[i], grad[i] = D.forward(n.op, [rng[a] for a in n.args], [grad[a] for a in n.args], sc,
                                        want_grad=want_grad)
            if not want_grad:
                grad[i] = none

    # --- integers and conditions ---------------------------------------------------------------
    def int_range(self, n, rng: dict):
        """An int or uint node's range over the box: the casts of a float's ends (clamped to
        +-2^28), sums and differences of ranges of known magnitude, a uint shifted right or masked
        by a constant, a remainder by one; else (None) the type's whole range."""
        em, b, g = self.em, self.b, self.g
        args = [rng[a] for a in n.args]
        consts = [g.nodes[a].attr if g.nodes[a].op is Op.CONST else None for a in n.args]
        if n.op is Op.CAST and g.nodes[n.args[0]].ty is Ty.F and n.ty is Ty.I:  # the ends' (saturating) casts
            c = b.lit(_CLAMP)
            lo, hi = (self.tvar(Ty.I, em._apply(Op.CAST, Ty.I, [b.mx(b.mn(x, c), f"-{c}")], Ty.F)) for x in args[0])
            return _ints(lo, hi, int(_CLAMP))
        if n.ty is Ty.I and n.op in (Op.ADD, Op.SUB) and all(isinstance(a, _Ints) or _is_exact(a) for a in args):
            mags = [a.mag if isinstance(a, _Ints) else (abs(c) if isinstance(c, int) else None) for a, c in zip(args, consts)]
            if None not in mags:
                (alo, ahi), (blo, bhi) = args
                if n.op is Op.ADD:
                    return _ints(self.tvar(Ty.I, f"{alo} + {blo}"), self.tvar(Ty.I, f"{ahi} + {bhi}"), sum(mags))
                return _ints(self.tvar(Ty.I, f"{alo} - {bhi}"), self.tvar(Ty.I, f"{ahi} - {blo}"), sum(mags))
        if n.ty is Ty.U and isinstance(consts[-1], int) and len(args) == 2:
            k = consts[1]
            if n.op is Op.SHR and 0 <= k < 32:  # (monotone) the whole range's, shifted
                top = (2**32 - 1) >> k
                if args[0] is None:
                    return _ints("0u", f"{top}u", top)
                return _ints(self.tvar(Ty.U, f"({args[0][0]} >> {k}u)"), self.tvar(Ty.U, f"({args[0][1]} >> {k}u)"), top)
            if n.op is Op.BAND:
                return _ints("0u", f"{k}u", k)
            if n.op is Op.REM and k > 0:
                return _ints("0u", f"{k - 1}u", k - 1)
        return None

    def condition(self, n, rng: dict) -> tuple[str, str]:
        """(surely true, possibly true) of a comparison or a logical op."""
        B = Ty.B
        if n.op is Op.NOT:
            sure, maybe = rng[n.args[0]]
            return self.tvar(B, f"!({maybe})"), self.tvar(B, f"!({sure})")
        if n.op in (Op.AND, Op.OR):
            (s1, m1), (s2, m2) = rng[n.args[0]], rng[n.args[1]]
            j = "&&" if n.op is Op.AND else "||"
            return self.tvar(B, f"({s1} {j} {s2})"), self.tvar(B, f"({m1} {j} {m2})")
        if rng[n.args[0]] is None or rng[n.args[1]] is None:
            return "false", "true"
        (alo, ahi), (blo, bhi) = rng[n.args[0]], rng[n.args[1]]
        if n.op in (Op.EQ, Op.NE):  # equal surely where both are one value; possibly where they meet
            sure = self.tvar(B, f"({alo} == {ahi} && {blo} == {bhi} && {alo} == {blo})")
            maybe = self.tvar(B, f"!({ahi} < {blo} || {bhi} < {alo})")
            return (sure, maybe) if n.op is Op.EQ else (self.tvar(B, f"!({maybe})"), self.tvar(B, f"!({sure})"))
        if n.op in (Op.GT, Op.GE):  # a > b is b < a
            (alo, ahi), (blo, bhi) = (blo, bhi), (alo, ahi)
        strict = n.op in (Op.LT, Op.GT)
        # a < b surely where a's top is below b's bottom; possibly unless a's bottom is at or above
        # b's top (the negation, so that a NaN end leaves it possible)
        sure = f"{ahi} < {blo}" if strict else f"{ahi} <= {blo}"
        maybe = f"!({alo} >= {bhi})" if strict else f"!({alo} > {bhi})"
        return self.tvar(B, sure), self.tvar(B, maybe)

    def select(self, n, rng: dict, grad: dict, want_grad: bool):
        D = self.D
        c, x, y = n.args
        sure, maybe = rng[c]
        zero = self.b.lit(0.0)

        def pick(a, b_, lo_end: bool):
            hull = D.min(a, b_) if lo_end else D.max(a, b_)
            return D.bind(D.select(sure, a, D.group(D.select(f"!({maybe})", b_, hull))))

        r = (pick(rng[x][0], rng[y][0], True), pick(rng[x][1], rng[y][1], False))
        out = [None] * 3
        if want_grad:
            for j in range(3):
                gx, gy = grad[x][j], grad[y][j]
                if gx is None and gy is None:
                    continue
                gx, gy = gx or (zero, zero), gy or (zero, zero)
                out[j] = (pick(gx[0], gy[0], True), pick(gx[1], gy[1], False))
        return r, out

    def reach(self, n, rng: dict, grad: dict, want_grad: bool):
        """sdf_reach2 / sdf_reach3 from floor, abs and min (slope 1 per axis almost everywhere)."""
        D, b = self.D, self.b
        size = n.attr
        one, half = b.lit(1.0), b.lit(0.5)
        pt = (one, one)
        out_r = out_g = None
        for a in n.args:
            r, gr = rng[a], grad[a]
            if size == 2:  # t = c - floor(c + 1/2) in [-1/2, 1/2]; 1 - |t|
                s = D.iadd(r, (half, half))
                f = (b.var(b.f(Op.FLOOR, s[0])), b.var(b.f(Op.FLOOR, s[1])))
                t = D.meet_or(D.isub(r, f), (f"-{half}", half))
                tr, tg = D.forward(Op.ABS, [t], [gr], want_grad=want_grad)
                dr, dg = D.forward(Op.SUB, [pt, tr], [[None] * 3, tg], want_grad=want_grad)
            else:  # u = c - floor(c) in [0, 1]; min(u + 1, 2 - u)
                f = (b.var(b.f(Op.FLOOR, r[0])), b.var(b.f(Op.FLOOR, r[1])))
                u = D.meet_or(D.isub(r, f), (b.lit(0.0), one))
                ar, ag = D.forward(Op.ADD, [u, pt], [gr, [None] * 3], want_grad=want_grad)
                two = b.lit(2.0)
                br, bg = D.forward(Op.SUB, [(two, two), u], [[None] * 3, gr], want_grad=want_grad)
                dr, dg = D.forward(Op.MIN, [ar, br], [ag, bg], want_grad=want_grad)
            if out_r is None:
                out_r, out_g = dr, dg
            else:
                out_r, out_g = D.forward(Op.MIN, [out_r, dr], [out_g, dg], want_grad=want_grad)
        return out_r, (out_g if want_grad else [None] * 3)

    # --- cell reductions -----------------------------------------------------------------------
    def reduce(self, i: int, rng: dict, grad: dict, active, want_grad: bool) -> None:
        from .box_cells import emit_reduction

        emit_reduction(self, i, rng, grad, active, want_grad)
