"""Static Lipschitz bounds: sup |grad f| over all points, with the derivation.

Three analyses run together over the IR of an entry, node by node in id order:

- **ranges**: the interval of every node over all points (each coordinate ranges over the
  real line) and over the params' declared ranges, or at given param values;
- **gradients** (forward mode): an interval for each partial derivative of every float node;
  the bound is ``sqrt(sum_j max |d_j f|^2)``;
- **structural rules**: one number per node, by the rules of sums, products, composition,
  min/max/abs/smooth min, and linear maps by their spectral norm (a constant Jacobian is known
  exactly; the norm of a vector (``length``) is bounded by the spectral norm of its Jacobian).

The bound reported is the smaller of the two, inflated by 1e-9 relative to cover rounding.

Discontinuities: floor, ceil, sign, casts to integers, comparisons, mod and fmod of values that
depend on the point make the field jump, so no Lipschitz bound exists; the analysis then says
which expression (with its span) is responsible. The one exception is the cell machinery of a
``min`` reduction: it is clamped to its neighbourhood's reach (spec/language.md, Sec. 7), which
makes it continuous provided each cell's body is at least the distance from the centre to that
cell; its bound is then the larger of its body's bound (cell quantities are constant within a
cell) and that of the reach.
"""

from __future__ import annotations

import functools
import itertools
import math
from dataclasses import dataclass, field
from fractions import Fraction

import numpy as np

from ..diagnostics import Span
from ..intervals import FULL, INF, ZERO, Interval, apply_rule, cos_range, sin_range, square
from ..ir import Graph, Node, Op, Ty

Grad = tuple[Interval, Interval, Interval]
NO_GRAD: Grad = (ZERO, ZERO, ZERO)
# The rules of _float_rule for these ops, where every operand has the gradient NO_GRAD and structural
# bound 0: their text (the gradient is NO_GRAD and the bound 0, as the rules compute)
_SLOPE_FREE = {Op.ADD: "sum: the bounds add", Op.SUB: "sum: the bounds add", Op.NEG: "negation keeps the bound",
               Op.MUL: "scaling by a constant: sup|f| L(g) + sup|g| L(f)",
               Op.DIV: "quotient: (L(f) sup|g| + sup|f| L(g)) / inf|g|^2"}
INFLATE = 1e-9
# Ops whose value jumps wherever their argument varies with the point.
JUMPING = {Op.FLOOR, Op.CEIL, Op.SIGN, Op.MOD, Op.FMOD, Op.LT, Op.LE, Op.GT, Op.GE, Op.EQ, Op.NE}
_JUMP_WHY = {
    Op.FLOOR: "floor", Op.CEIL: "ceil", Op.SIGN: "sign", Op.MOD: "mod", Op.FMOD: "fmod",
    Op.CAST: "a conversion to an integer", Op.LT: "a comparison", Op.LE: "a comparison",
    Op.GT: "a comparison", Op.GE: "a comparison", Op.EQ: "a comparison", Op.NE: "a comparison",
}


ONE = Interval.point(1.0)
# How far (in cells) a compact support may be shown to reach past a sum reduction's window, for the
# rounding of the support's arithmetic: the field may then jump by at most this times its slope.
_EDGE = 1e-9
# How far (in cells) a min reduction's particle may be shown to reach past its cell, for the rounding
# of the extent's arithmetic (0.5 + (0.5 - r) (2 u - 1) - r is -2.8e-17 at u = 0 for some r): the
# clamped field is then within sqrt(3) times this of a continuous one (spec/lipschitz.md).
_CELL_TOL = 1e-12
# Univariate subdivision (_Analysis._univariate): how many pieces, the most nodes re-evaluated, how
# many dominators each node keeps, and the operations it re-evaluates.
_PIECES = 32
_UNI_NODES = 48
_DOM_DEPTH = 12
_PERIOD_PIECES = 128  # pieces of one period (_Analysis._period): sums of harmonics need finer pieces
_PERIOD_MULTIPLE = 64  # the highest harmonic a periodic sub-expression may hold (_Analysis._period)
_COND_NODES = 400  # the most nodes below X of min(c, X) that conditioned_norm takes
_COND_PIECES = 96  # pieces of a factor of a product that the condition bounds only jointly
_COND_RATIO = 2.0 ** 0.125  # their geometric ratio (the smallest starts at 0)
_SUM_PIECES = 24  # pieces of a summand of a sum of two non-negative parts under a min (sum_edges)
_SUBWIN = 2  # pieces per axis of the centre's position in its cell (_Analysis._sum_by_pieces)
_SUBWIN_NODES = 400  # the most body nodes re-evaluated per piece
_SUBWIN_WORK = 8000  # the most node evaluations for one reduction (else the plain rule alone)
_SUBWIN_SHARE = True  # reuse a body node's bound across the boxes that give it the same inputs (_sum_by_pieces)
_PEELED = {Op.ABS, Op.NEG, Op.ADD, Op.SUB, Op.MIN, Op.MAX, Op.MUL, Op.DIV}  # the scalar maps _Analysis._peel sees through
_ORTHOGONAL: dict = {}  # the structure of a matrix of sines and cosines -> _Analysis._orthogonality's answer
_SUBDIVIDED: dict = {}  # sub-expression key -> (range, derivative): the same fade in every cell is subdivided once
_SUBDIVIDED_MAX = 20000
_VECTOR_PIECES = True  # _subdivide evaluates all pieces at once in arrays where it can
_ARRAY_OPS = {Op.NEG, Op.ADD, Op.SUB, Op.MUL, Op.DIV, Op.MIN, Op.MAX, Op.ABS, Op.SIN, Op.COS}
_UNI_OPS = {Op.NEG, Op.ADD, Op.SUB, Op.MUL, Op.DIV, Op.MIN, Op.MAX, Op.ABS, Op.SIN, Op.COS, Op.EXP, Op.LOG,
            Op.SQRT, Op.POW, Op.SMIN, Op.ATAN}


@dataclass(frozen=True)
class Lin:
    """node = s (a centre[axis] + m cell[axis]) + b within one reduction: s and b are intervals of
    values constant in the cell, a and m exact. With a = -m != 0 it is a function of the cell-relative
    coordinate u = centre - cell alone: s a u + b."""

    axis: int
    a: float
    m: float
    s: Interval
    b: Interval

    def shift(self, k: Interval) -> Lin:
        return Lin(self.axis, self.a, self.m, self.s, self.b + k)

    def times(self, k: Interval) -> Lin:
        return Lin(self.axis, self.a, self.m, self.s * k, self.b * k).normal()

    def normal(self) -> Lin:
        if self.s.lo == self.s.hi and math.isfinite(self.s.lo) and self.s.lo != 1.0:
            k = self.s.lo
            return Lin(self.axis, self.a * k, self.m * k, ONE, self.b)
        return self

    @property
    def relative(self) -> bool:
        return self.a == -self.m and self.a != 0.0

    @property
    def slope(self) -> Interval:
        return self.s * Interval.point(self.a)

    def values(self, window: Interval) -> Interval:
        return self.slope * window + self.b

    def cells_where(self, d: Interval) -> Interval:
        """The u with s a u + b in d (an interval hull; empty when lo > hi)."""
        if d.lo > d.hi:
            return d
        k = self.slope
        if k.contains(0.0):
            return FULL
        return (d - self.b) / k


Box = tuple[Interval, Interval, Interval]
_NO_BOX: Box = (FULL, FULL, FULL)


def _meet(a: Interval, b: Interval) -> Interval:
    return Interval(max(a.lo, b.lo), min(a.hi, b.hi))


def _empty(b: Box) -> bool:
    return any(x.lo > x.hi for x in b)


def _box_meet(a: Box | None, b: Box | None) -> Box | None:
    if a is None or b is None:
        return a if b is None else b
    return tuple(_meet(x, y) for x, y in zip(a, b))  # type: ignore[return-value]


def _box_join(a: Box | None, b: Box | None) -> Box | None:
    if a is None or b is None:
        return None
    if _empty(a) or _empty(b):
        return a if _empty(b) else b
    return tuple(x.hull(y) for x, y in zip(a, b))  # type: ignore[return-value]


def _axis_box(axis: int, r: Interval) -> Box:
    box = [FULL, FULL, FULL]
    box[axis] = r
    return tuple(box)  # type: ignore[return-value]


_EMPTY_BOX: Box = (Interval(1.0, 0.0), FULL, FULL)


@dataclass
class NodeBound:
    """What the analysis knows about one node."""

    range: Interval
    grad: Grad = NO_GRAD
    struct: float = 0.0
    rule: str = ""
    jumps: frozenset[int] = frozenset()

    @property
    def grad_bound(self) -> float:
        return math.hypot(*(g.mag for g in self.grad))  # no overflow or underflow of the squares

    @property
    def bound(self) -> float:
        return min(self.grad_bound, self.struct)


@dataclass
class Bound:
    """The result for one entry: the bound (None when the field may jump) and how it was found."""

    lipschitz: float | None
    gradient_bound: float
    structural_bound: float
    reason: str | None = None
    reason_span: Span | None = None
    nodes: dict[int, NodeBound] = field(default_factory=dict)
    graph: Graph | None = None
    root: int = -1
    work: int = 0  # node evaluations the analysis took (a deterministic measure of its cost)
    refinements: list = field(default_factory=list)  # (node, bound, how) of each angle refinement used


    def explain(self) -> str:
        """The derivation: which rule bounded which subexpression, in source order."""
        return explain(self)


def _grad_add(a: Grad, b: Grad) -> Grad:
    return (a[0] + b[0], a[1] + b[1], a[2] + b[2])  # (spelled out: a generator is 2x slower here)


def _grad_scale(k: Interval, a: Grad) -> Grad:
    return (k * a[0], k * a[1], k * a[2])


def _grad_hull(a: Grad, b: Grad) -> Grad:
    return (a[0].hull(b[0]), a[1].hull(b[1]), a[2].hull(b[2]))


def _is_zero(g: Grad) -> bool:
    a, b, c = g
    return a.lo == 0.0 and a.hi == 0.0 and b.lo == 0.0 and b.hi == 0.0 and c.lo == 0.0 and c.hi == 0.0


def _sym(m: float) -> Interval:
    return Interval(-m, m)


def _deriv(op: Op, r: Interval) -> tuple[Interval, str]:
    """The range of f' over r for a unary float function, and the rule's name."""
    if op is Op.SIN:
        return cos_range(r), "sin: |cos| <= 1"
    if op is Op.COS:
        return -sin_range(r), "cos: |sin| <= 1"
    if op is Op.EXP:
        return apply_rule(Node(Op.EXP, Ty.F), [r], [Ty.F]), "exp: exp over the argument's range"
    if op is Op.LOG:
        return (Interval.point(1.0) / r if r.lo > 0 else FULL), "log: 1/x over the argument's range"
    if op is Op.SQRT:
        if r.lo > 0:
            return Interval(0.0, 0.5 / math.sqrt(r.lo)), "sqrt: 1/(2 sqrt x) over the argument's range"
        return Interval(0.0, INF), "sqrt: unbounded derivative at 0 (use length() for norms)"
    if op is Op.ATAN:
        return Interval(1.0 / (1.0 + square(r).hi) if math.isfinite(square(r).hi) else 0.0, 1.0 / (1.0 + square(r).lo)), \
            "atan: 1/(1+x^2)"
    if op in (Op.ASIN, Op.ACOS):
        if -1.0 < r.lo and r.hi < 1.0:
            m = 1.0 / math.sqrt(1.0 - r.mag * r.mag)
            return (Interval(0.0, m) if op is Op.ASIN else Interval(-m, 0.0)), f"{op.value}: 1/sqrt(1-x^2)"
        return FULL, f"{op.value}: unbounded derivative at +-1"
    if op is Op.TAN:
        return FULL, "tan: unbounded derivative at its poles"
    raise AssertionError(op)


class _Analysis:
    def __init__(self, graph: Graph, params: dict[str, tuple[Interval, ...]], sum_pieces: bool = True):
        self.sum_pieces = sum_pieces  # evaluate sum reductions cell by cell over pieces of the cell
        self.g = graph
        self.params = params
        self.nodes: dict[int, NodeBound] = {}
        self.cell_floors: dict[int, set[int]] = {}  # rid -> the FLOOR nodes that pick its cells
        self.kinds: dict[int, str] = {}  # rid -> min, max or sum
        self.centres: dict[int, tuple[int, ...]] = {}  # rid -> the centre's node ids (from its REACH)
        self.escapes: dict[int, tuple | None] = {}  # min REDUCE nodes whose particles may leave their cells
        # Cell-relative coordinates: rid -> the window of u = centre - cell over the neighbourhood's cells,
        # and node -> {rid: Lin} for the nodes that are affine in one centre component and its cell's.
        self.windows: dict[int, Interval] = {}
        self.sub_windows: dict[int, tuple[Interval, Interval, Interval]] = {}  # rid -> a piece of its window
        self.hood_centres: dict[int, dict[int, int]] = {}  # rid -> axis -> centre node (from the cells' bases)
        self.rev: dict[int, dict[int, Lin]] = {}
        self.lin: dict[int, dict[int, Lin]] = {}
        self.work = 0
        self.doms: dict[int, tuple[int, ...]] = {}  # node -> its nearest dominators in p (see _dominators)
        self.supported: dict[int, tuple] = {}  # sum REDUCE nodes shown compactly supported -> the support box
        self._coef_memo: dict = {}  # node -> its angles as a rotation coefficient (structure only)
        self._orth_memo: dict = {}  # (forms, core, varying angles) -> the orthogonality check's answer
        self._shape_memo: dict = {}  # _orthogonal: the angles, in order -> {coefficient node: its shape}
        self._piece_keys: dict[tuple, int] = {}  # _piece_class: a body node's key -> its class
        self._joint_memo: dict | None = None  # _joint's answers during run's pass (see run)
        self._piece_values: dict[tuple, int] = {}  # _sum_by_pieces: a bound's _value_key -> its number
        self._piece_memo: dict[tuple, object] = {}  # _sum_by_pieces: (class, its box's axes) -> bound; and
        #                                                 (body's class, size, support) -> (grad, struct)

    def run(self, root: int) -> None:
        ids = self.g.reachable([root])
        self._find_reduction_floors(ids)
        # In this pass a node's bound, once computed, stays: _joint's answers for its operands
        # hold for every later node (the subdivisions, which change bounds for a while, turn the
        # memo off while they run)
        self._joint_memo = {}
        try:
            for nid in ids:
                n = self.g.nodes[nid]
                nb = self._refine(nid, self.node(nid))
                self.doms[nid] = self._dominators(nid, n) if (not _is_zero(nb.grad) or nb.struct > 0) else ()
                self.nodes[nid] = self._univariate(nid, nb)
        finally:
            self._joint_memo = None

    def _find_reduction_floors(self, ids: list[int]) -> None:
        self.kinds = {self.g.nodes[i].attr[1]: self.g.nodes[i].attr[0] for i in ids if self.g.nodes[i].op is Op.REDUCE}
        for i in ids:  # the checker clamps every min reduction: MIN(REDUCE, REACH(centre))
            n = self.g.nodes[i]
            if n.op is Op.MIN and self.g.nodes[n.args[0]].op is Op.REDUCE and self.g.nodes[n.args[1]].op is Op.REACH:
                self.centres[self.g.nodes[n.args[0]].attr[1]] = self.g.nodes[n.args[1]].args
        for i in ids:
            n = self.g.nodes[i]
            if n.op is not Op.CELL:
                continue
            base = self.g.nodes[n.args[0]]  # base = int(floor(centre [+ 0.5])) - 1, built by the checker
            if base.op is Op.SUB:
                cast = self.g.nodes[base.args[0]]
                if cast.op is Op.CAST and self.g.nodes[cast.args[0]].op is Op.FLOOR:
                    self.cell_floors.setdefault(n.attr[0], set()).add(cast.args[0])
                    self._find_centre(n, self.g.nodes[cast.args[0]].args[0])
        for rid, axes in self.hood_centres.items():
            for axis, c in axes.items():
                self._reverse(c, rid, Lin(axis, 1.0, 0.0, ONE, ZERO))

    def _find_centre(self, cell: Node, arg: int) -> None:
        """The centre component that picks a cell: floor(centre + 0.5) for cells2, floor(centre) for
        cells3 (as the checker builds them). The cells of the neighbourhood are those whose
        u = centre - cell lies in [-0.5, 1.5) (cells2) or [-1, 2) (cells3) on every axis."""
        rid, size, axis = cell.attr
        centre = arg
        if size == 2:
            n = self.g.nodes[arg]
            half = [k for k in range(2) if n.op is Op.ADD and self._const_is(n.args[k], 0.5)]
            if not half:
                return
            centre = n.args[1 - half[0]]
        self.windows[rid] = Interval(-0.5, 1.5) if size == 2 else Interval(-1.0, 2.0)
        self.hood_centres.setdefault(rid, {})[axis] = centre

    def _const_is(self, nid: int, value: float) -> bool:
        n = self.g.nodes[nid]
        return n.op is Op.CONST and n.ty is Ty.F and n.attr == value

    def _reverse(self, nid: int, rid: int, form: Lin) -> None:
        """Record that node nid equals form (an affine function of a centre component), and follow
        centre = X + k, X - k, X * k, X / k down to X with k a constant: the body often uses X."""
        if rid in self.rev.get(nid, {}):
            return
        self.rev.setdefault(nid, {})[rid] = form
        n = self.g.nodes[nid]
        if n.ty is not Ty.F or n.op not in (Op.ADD, Op.SUB, Op.MUL, Op.DIV):
            return
        for i in range(2):
            if n.op in (Op.SUB, Op.DIV) and i == 1:
                break
            x, k = n.args[i], n.args[1 - i]
            kn = self.g.nodes[k]
            if kn.op is not Op.CONST:
                continue
            c = float(kn.attr)
            if n.op is Op.ADD:  # n = x + c: x = n - c
                self._reverse(x, rid, form.shift(Interval.point(-c)))
            elif n.op is Op.SUB:  # n = x - c
                self._reverse(x, rid, form.shift(Interval.point(c)))
            elif n.op is Op.MUL and c != 0.0:  # n = x c
                self._reverse(x, rid, form.times(Interval.point(1.0 / c)))
            elif n.op is Op.DIV and c != 0.0:  # n = x / c
                self._reverse(x, rid, form.times(Interval.point(c)))

    # --- univariate subdivision ------------------------------------------------------------------
    def _dominators(self, nid: int, n: Node) -> tuple[int, ...]:
        """The nodes through which all of this node's variation with p flows, nearest first
        (itself first; at most _DOM_DEPTH), for nodes that vary; () for constants."""
        varying = [a for a in dict.fromkeys(n.args) if a in self.doms and self.doms[a]]
        if not varying:
            return (nid,) if n.op is Op.POINT else ()
        common = self.doms[varying[0]]
        for a in varying[1:]:
            other = set(self.doms[a])
            common = tuple(x for x in common if x in other)
        return ((nid,) + common)[:_DOM_DEPTH]

    def _univariate(self, nid: int, nb: NodeBound) -> NodeBound:
        """Intervals lose the correlation between the uses of one quantity t (t^3 (6t^2 - 15t + 10) over
        t in [0, 1] gives [-5, 10]). When a node has two varying operands that depend on p only
        through one node t with a finite range, evaluate the sub-expression between t and the node
        over _PIECES pieces of t's range: the hull of the pieces' ranges, and the chain rule with
        the pieces' derivative intervals, enclose the node's range and gradient too."""
        n = self.g.nodes[nid]
        if n.ty is not Ty.F or n.op not in _UNI_OPS or len(n.args) < 2:
            return nb
        varying = [a for a in dict.fromkeys(n.args) if self.doms.get(a)]
        if len(varying) < 2 and not (len(varying) == 1 and n.args.count(varying[0]) > 1):
            return nb
        dom = self.doms.get(nid, ())
        if len(dom) < 2:
            return nb
        t = dom[1]
        tb = self.nodes[t]
        r = tb.range
        if r.lo == r.hi:
            return nb
        sub = self._between(nid, t)
        if sub is None or len(sub) == 1 and n.op is Op.MUL and n.args[0] == n.args[1]:
            return nb  # (a square of t alone is already exact)
        pieces = _PIECES
        key = self._sub_key(sub, t, r)
        hit = _SUBDIVIDED.get(key) if key is not None else None
        if hit is not None:
            if hit == ():  # not periodic
                return nb
            rng, deriv = hit
        else:
            if not (math.isfinite(r.lo) and math.isfinite(r.hi)):
                period = self._period(sub, t)
                if period is None:
                    if key is not None:
                        _SUBDIVIDED[key] = ()
                    return nb
                r = Interval(0.0, period)  # one period holds every value and slope
                pieces = _PERIOD_PIECES
            rng, deriv = self._subdivide(sub, t, r, tb, pieces)
            if key is not None:
                if len(_SUBDIVIDED) >= _SUBDIVIDED_MAX:
                    _SUBDIVIDED.clear()
                _SUBDIVIDED[key] = (rng, deriv)
        new_range = _meet(nb.range, rng)
        if new_range.lo > new_range.hi:
            new_range = nb.range
        grad = tuple(_meet(g, deriv * tg) for g, tg in zip(nb.grad, tb.grad))
        if any(g.lo > g.hi for g in grad):
            grad = nb.grad
        struct = min(nb.struct, _prod(deriv.mag, tb.struct))
        if new_range == nb.range and grad == nb.grad and struct == nb.struct:
            return nb
        what = "one operand" if math.isfinite(tb.range.lo) and math.isfinite(tb.range.hi) else "one period of an operand"
        return NodeBound(new_range, grad, struct, nb.rule + f" (subdivided over {pieces} pieces of {what})",
                         nb.jumps)

    def _period(self, sub: list[int], t: int) -> float | None:
        """The period in t of the sub-expression when it is periodic: its t reaches it only through
        sines and cosines of c t + b (b constant in p), with the c integer multiples of the smallest,
        w, so that 2 pi / w is a period (a little more, for the rounding of the division: a longer
        window only adds values). The c are tracked as exact rationals of the float constants, so an
        integer ratio is one in the real arithmetic the analysis models. None otherwise."""
        coef: dict[int, Fraction] = {t: Fraction(1)}
        periodic: set[int] = set()
        freqs: list[Fraction] = []
        for x in sub:
            xn = self.g.nodes[x]
            dep = [a for a in xn.args if a in coef or a in periodic]
            if dep and all(a in periodic for a in dep):
                periodic.add(x)
                continue
            if any(a in periodic for a in dep) or not dep:
                return None
            if xn.op in (Op.SIN, Op.COS):
                freqs.append(coef[dep[0]])
                periodic.add(x)
                continue
            args = xn.args
            if xn.op in (Op.ADD, Op.SUB):
                c0 = coef.get(args[0], Fraction(0))
                c1 = coef.get(args[1], Fraction(0))
                c = c0 + c1 if xn.op is Op.ADD else c0 - c1
            elif xn.op is Op.NEG:
                c = -coef[args[0]]
            elif xn.op in (Op.MUL, Op.DIV):
                k = args[1] if args[0] in coef else args[0]
                kr = self.nodes[k].range
                if k in coef or kr.lo != kr.hi or not math.isfinite(kr.lo) or (
                        xn.op is Op.DIV and (k == args[0] or kr.lo == 0.0)):
                    return None
                c = coef[args[0] if k == args[1] else args[1]]
                c = c * Fraction(kr.lo) if xn.op is Op.MUL else c / Fraction(kr.lo)
            else:
                return None
            coef[x] = c
        if sub[-1] not in periodic:
            return None
        steps = [abs(f) for f in freqs if f != 0]
        if not steps:
            return None
        w = min(steps)
        if any((f / w).denominator != 1 or f / w > _PERIOD_MULTIPLE for f in steps):
            return None
        period = TWO_PI_ / float(w) * (1.0 + 1e-12)
        return period if math.isfinite(period) else None

    def _sub_key(self, sub: list[int], t: int, r: Interval):
        """The sub-expression up to renaming (ops, attributes, and the ranges of the inputs other
        than t, which are constant in p) with t's range: equal keys give equal subdivisions."""
        local = {t: 0}
        items = []
        for x in sub:
            xn = self.g.nodes[x]
            refs = tuple(("l", local[a]) if a in local else ("x", self.nodes[a].range) for a in xn.args)
            try:
                hash(xn.attr)
            except TypeError:
                return None
            items.append((xn.op, xn.ty, xn.attr, refs))
            local[x] = len(local)
        return tuple(items), r

    def _subdivide(self, sub: list[int], t: int, r: Interval, tb: NodeBound,
                   pieces: int = _PIECES) -> tuple[Interval, Interval]:
        """The hull of the node's ranges and of its derivatives in t over the pieces of t's range."""
        if _VECTOR_PIECES:
            out = self._subdivide_arrays(sub, t, r, pieces)
            if out is not None:
                return out
        saved = {k: self.nodes[k] for k in [t, *sub] if k in self.nodes}
        rng, deriv = None, None
        memo, self._joint_memo = self._joint_memo, None
        try:
            for k in range(pieces):
                lo = r.lo + (r.hi - r.lo) * k / pieces
                hi = r.hi if k == pieces - 1 else r.lo + (r.hi - r.lo) * (k + 1) / pieces
                out = self._evaluate_between(sub, t, Interval(lo, hi), tb)
                mid = 0.5 * (lo + hi)
                centre = self._evaluate_between(sub, t, Interval.point(mid), tb).range
                # the mean value form: f(piece) within f(mid) + f'(piece) (piece - mid)
                piece = _meet(out.range, centre + out.grad[0] * Interval(lo - mid, hi - mid))
                if piece.lo > piece.hi:
                    piece = out.range
                rng = piece if rng is None else rng.hull(piece)
                deriv = out.grad[0] if deriv is None else deriv.hull(out.grad[0])
        finally:
            for k in sub:
                self.nodes.pop(k, None)
            self.nodes.update(saved)
            self._joint_memo = memo
        return rng, deriv

    def _subdivide_arrays(self, sub: list[int], t: int, r: Interval, pieces: int = _PIECES) -> tuple[Interval, Interval] | None:
        """_subdivide's computation for all the pieces (and their centres) at once, in arrays: the
        same rules as :meth:`node` for the ops that sub-expressions of one variable mostly hold
        (arithmetic, min, max, abs, sin, cos); None when the sub-expression has another op or a sum
        :meth:`_gated_sum` treats specially (then the scalar path runs)."""
        for x in sub:
            xn = self.g.nodes[x]
            if xn.op not in _ARRAY_OPS or xn.op is Op.ADD and self._gated_sum(xn):
                return None
        k = np.arange(pieces, dtype=np.float64)
        lo = r.lo + (r.hi - r.lo) * k / pieces
        hi = np.append(lo[1:], r.hi)
        mid = 0.5 * (lo + hi)
        # the pieces, then their centres (points)
        val: dict[int, tuple] = {t: (np.concatenate([lo, mid]), np.concatenate([hi, mid]))}
        der: dict[int, tuple | None] = {t: (1.0, 1.0)}
        with np.errstate(invalid="ignore", over="ignore", divide="ignore"):
            for x in sub:
                xn = self.g.nodes[x]
                for a in xn.args:
                    if a not in val:  # constant in p: its range, slope 0
                        ra = self.nodes[a].range
                        val[a], der[a] = (np.float64(ra.lo), np.float64(ra.hi)), None
                va = [val[a] for a in xn.args]
                da = [der[a] for a in xn.args]
                op = xn.op
                if op in (Op.ADD, Op.SUB):
                    sign = 1.0 if op is Op.ADD else -1.0
                    v = _fadd(va[0], va[1], sign)
                    d = _fadd(da[0], da[1], sign)
                elif op is Op.NEG:
                    v = (-va[0][1], -va[0][0])
                    d = None if da[0] is None else (-da[0][1], -da[0][0])
                elif op is Op.MUL:
                    if xn.args[0] == xn.args[1]:  # a square: [mig^2, mag^2]
                        mag = np.maximum(abs(va[0][0]), abs(va[0][1]))
                        mig = np.where((va[0][0] <= 0) & (va[0][1] >= 0), 0.0, np.minimum(abs(va[0][0]), abs(va[0][1])))
                        v = (mig * mig, mag * mag)
                    else:
                        v = _amul(va[0], va[1])
                    d = _fadd(_amul_opt(va[0], da[1]), _amul_opt(va[1], da[0]))
                elif op is Op.DIV:
                    zero = (va[1][0] <= 0) & (va[1][1] >= 0)
                    inv = (np.where(zero, -np.inf, 1.0 / va[1][1]), np.where(zero, np.inf, 1.0 / va[1][0]))
                    v = _amul(va[0], inv)
                    v = (np.where(zero, -np.inf, v[0]), np.where(zero, np.inf, v[1]))
                    d = _fadd(_amul_opt(inv, da[0]), _amul_opt(_amul(va[0], _amul(inv, inv)), da[1]), -1.0)
                    if d is not None:
                        d = (np.where(zero, -np.inf, d[0]), np.where(zero, np.inf, d[1]))
                elif op in (Op.MIN, Op.MAX):
                    f = np.minimum if op is Op.MIN else np.maximum
                    v = (f(va[0][0], va[1][0]), f(va[0][1], va[1][1]))
                    d = _ahull(da[0], da[1])
                elif op is Op.ABS:
                    alo, ahi = va[0]
                    mag = np.maximum(abs(alo), abs(ahi))
                    v = (np.where((alo <= 0) & (ahi >= 0), 0.0, np.minimum(abs(alo), abs(ahi))), mag)
                    if da[0] is None:
                        d = None
                    else:
                        gm = np.maximum(abs(da[0][0]), abs(da[0][1]))
                        d = (np.where(alo >= 0, da[0][0], np.where(ahi <= 0, -da[0][1], -gm)),
                             np.where(alo >= 0, da[0][1], np.where(ahi <= 0, -da[0][0], gm)))
                else:  # SIN, COS: the ranges of both from one classification
                    sn, cs = _v_sincos(*va[0])
                    v, dv = (sn, cs) if op is Op.SIN else (cs, (-sn[1], -sn[0]))
                    d = _amul_opt(dv, da[0])
                v = (np.fmax(v[0], -np.inf), np.fmin(v[1], np.inf))  # NaN: the infinite end
                if d is not None:
                    d = (np.fmax(d[0], -np.inf), np.fmin(d[1], np.inf))
                val[x], der[x] = v, d
        top = sub[-1]
        vlo, vhi = (np.broadcast_to(np.asarray(e, dtype=np.float64), (2 * pieces,)) for e in val[top])
        dlo, dhi = ((np.zeros(2 * pieces),) * 2 if der[top] is None else
                    (np.broadcast_to(np.asarray(e, dtype=np.float64), (2 * pieces,)) for e in der[top]))
        P = pieces
        # the mean value form: f(piece) within f(mid) + f'(piece) (piece - mid)
        off = _amul((dlo[:P], dhi[:P]), (lo - mid, hi - mid))
        with np.errstate(invalid="ignore"):
            mlo, mhi = vlo[P:] + off[0], vhi[P:] + off[1]
        plo, phi = np.maximum(vlo[:P], mlo), np.minimum(vhi[:P], mhi)
        bad = ~(plo <= phi)  # an empty meet (or NaN): the plain range
        plo, phi = np.where(bad, vlo[:P], plo), np.where(bad, vhi[:P], phi)
        rng = Interval(float(np.min(plo)), float(np.max(phi)))
        deriv = Interval(float(np.min(dlo[:P])), float(np.max(dhi[:P])))
        if math.isnan(rng.lo) or math.isnan(rng.hi) or math.isnan(deriv.lo) or math.isnan(deriv.hi):
            return None
        return rng, deriv

    def _evaluate_between(self, sub: list[int], t: int, r: Interval, tb: NodeBound) -> NodeBound:
        """The sub-expression's nodes with t replaced by an input of range r and slope 1 (in
        self.nodes, which the caller restores)."""
        self.nodes[t] = NodeBound(r, (ONE, ZERO, ZERO), 1.0, "", tb.jumps)
        for s in sub:
            self.nodes[s] = self.node(s)
        return self.nodes[sub[-1]]

    def _between(self, nid: int, t: int) -> list[int] | None:
        """The nodes on the paths from t up to nid (nid included, t excluded) in id order, or None
        when there are too many or one is not a plain float operation."""
        seen: set[int] = set()
        todo = [nid]
        while todo:
            x = todo.pop()
            if x in seen or x == t or not self.doms.get(x):
                continue
            xn = self.g.nodes[x]
            if xn.ty is not Ty.F or xn.op not in _UNI_OPS or len(seen) >= _UNI_NODES:
                return None
            seen.add(x)
            todo.extend(xn.args)
        return sorted(seen)

    # --- cell-relative coordinates and compact support ----------------------------------------------
    def _refine(self, nid: int, nb: NodeBound) -> NodeBound:
        """Record the node's affine forms in the cell-relative coordinates and narrow its range:
        a reduction's body runs only for the cells of its neighbourhood, where u lies in the window."""
        forms = self._forms(nid)
        if forms:
            self.lin[nid] = forms
            rng = nb.range
            for rid, f in forms.items():
                if f.relative and rid in self.windows:
                    w = self.sub_windows[rid][f.axis] if rid in self.sub_windows else self.windows[rid]
                    r = _meet(rng, f.values(w))
                    if r.lo <= r.hi:
                        rng = r
            if rng != nb.range:
                nb = NodeBound(rng, nb.grad, nb.struct, nb.rule, nb.jumps)
        return nb

    def _forms(self, nid: int) -> dict[int, Lin]:
        n = self.g.nodes[nid]
        rev = self.rev.get(nid)
        forms = dict(rev) if rev else {}
        if n.ty is not Ty.F:
            return forms
        if n.op is Op.CAST:
            cell = self.g.nodes[n.args[0]]
            if cell.op is Op.CELL:
                forms.setdefault(cell.attr[0], Lin(cell.attr[2], 0.0, 1.0, ONE, ZERO))
            return forms
        if n.op not in (Op.NEG, Op.ADD, Op.SUB, Op.MUL, Op.DIV):
            return forms
        lins = [self.lin.get(a, _NO_FORMS) for a in n.args]
        if not lins[0] and (len(lins) == 1 or not lins[1]):
            return forms  # (no operand has a form: most nodes outside cells)
        if n.op is Op.NEG:
            for rid, f in lins[0].items():
                forms.setdefault(rid, f.times(Interval.point(-1.0)))
            return forms
        x, y = n.args
        for rid in set(lins[0]) | set(lins[1]):
            fx, fy = lins[0].get(rid), lins[1].get(rid)
            f = None
            if n.op in (Op.ADD, Op.SUB):
                sign = 1.0 if n.op is Op.ADD else -1.0
                if fx is not None and fy is not None:
                    if fx.axis == fy.axis and fx.s == ONE and fy.s == ONE:
                        f = Lin(fx.axis, fx.a + sign * fy.a, fx.m + sign * fy.m, ONE, fx.b + fy.b.scale(sign))
                elif fx is not None and self._cell_constant(y):
                    f = fx.shift(self.nodes[y].range.scale(sign))
                elif fy is not None and self._cell_constant(x):
                    f = fy.times(Interval.point(sign)).shift(self.nodes[x].range)
            elif n.op is Op.MUL:
                if fx is not None and fy is None and self._cell_constant(y):
                    f = fx.times(self.nodes[y].range)
                elif fy is not None and fx is None and self._cell_constant(x):
                    f = fy.times(self.nodes[x].range)
            elif fx is not None and fy is None and self._cell_constant(y) and not self.nodes[y].range.contains(0.0):
                f = fx.times(ONE / self.nodes[y].range)
            if f is not None:
                forms.setdefault(rid, f)
        return forms

    def _rel(self, nid: int, rid: int) -> Lin | None:
        f = self.lin.get(nid, {}).get(rid)
        return f if f is not None and f.relative else None

    def _const_range(self, nid: int) -> Interval | None:
        return self.nodes[nid].range if self._cell_constant(nid) else None

    def support(self, nid: int, rid: int, depth: int = 0) -> Box | None:
        """A box of u = centre - cell outside which the node is zero for every cell of reduction
        rid, or None when none can be shown."""
        if depth > 64:
            return None
        n, d = self.g.nodes[nid], depth + 1
        if n.ty is not Ty.F:
            return None
        if n.op is Op.CONST:
            return _EMPTY_BOX if n.attr == 0.0 else None
        if n.op is Op.MUL:
            return _box_meet(self.support(n.args[0], rid, d), self.support(n.args[1], rid, d))
        if n.op in (Op.DIV, Op.NEG):
            return self.support(n.args[0], rid, d)
        if n.op in (Op.ADD, Op.SUB):
            return _box_join(self.support(n.args[0], rid, d), self.support(n.args[1], rid, d))
        if n.op is Op.SELECT:
            return _box_join(self.support(n.args[1], rid, d), self.support(n.args[2], rid, d))
        if n.op is Op.POW:
            e = self._const_range(n.args[1])
            return self.support(n.args[0], rid, d) if e is not None and e.lo > 0 else None
        if n.op in (Op.MAX, Op.MIN):
            x, y = n.args
            for a, b in ((x, y), (y, x)):
                if n.op is Op.MAX and self._const_is(b, 0.0):
                    return self.above(a, rid, 0.0, d)  # max(g, 0) is zero where g <= 0
                if n.op is Op.MIN and self._const_is(b, 0.0):
                    return self.below(a, rid, 0.0, d)  # min(g, 0) is zero where g >= 0
            boxes = []
            for a, b in ((x, y), (y, x)):
                r = self.nodes[b].range  # max(0, b) = 0 when b <= 0; min(0, b) = 0 when b >= 0
                if (r.hi <= 0.0 if n.op is Op.MAX else r.lo >= 0.0):
                    boxes.append(self.support(a, rid, d))
            boxes = [b for b in boxes if b is not None]
            if boxes:
                return boxes[0]
            return _box_join(self.support(x, rid, d), self.support(y, rid, d))
        return None

    def above(self, nid: int, rid: int, t: float, depth: int = 0) -> Box | None:
        """A box of u outside which node <= t, or None."""
        if depth > 64 or math.isnan(t):
            return None
        n, d = self.g.nodes[nid], depth + 1
        r = self.nodes[nid].range
        if r.hi <= t:
            return _EMPTY_BOX
        f = self._rel(nid, rid)
        if f is not None:
            return _axis_box(f.axis, f.cells_where(Interval(t, INF)))
        if n.ty is not Ty.F:
            return None
        x = n.args[0] if n.args else None
        if n.op is Op.NEG:
            return self.below(x, rid, -t, d)
        if n.op in (Op.ADD, Op.SUB):
            y = n.args[1]
            if n.op is Op.SUB:
                k = self._const_range(x)
                if k is not None:  # k - h > t: h < k - t
                    return self.below(y, rid, k.hi - t, d)
                k = self._const_range(y)
                return self.above(x, rid, t + k.lo, d) if k is not None else None
            for a, b in ((x, y), (y, x)):
                k = self._const_range(b)
                if k is not None:
                    return self.above(a, rid, t - k.hi, d)
            return None
        if n.op in (Op.MUL, Op.DIV) and t >= 0.0:
            y = n.args[1]
            pairs = ((x, y), (y, x)) if n.op is Op.MUL else ((x, y),)
            for a, b in pairs:
                k = self._const_range(b)
                if k is not None and k.lo > 0.0:  # h k > t >= 0 needs h > t / max k (h / k: h > t min k)
                    return self.above(a, rid, t / k.hi if n.op is Op.MUL else t * k.lo, d)
            return None
        if n.op is Op.MIN:
            return _box_meet(self.above(n.args[0], rid, t, d), self.above(n.args[1], rid, t, d))
        if n.op is Op.MAX:
            return _box_join(self.above(n.args[0], rid, t, d), self.above(n.args[1], rid, t, d))
        return None

    def below(self, nid: int, rid: int, t: float, depth: int = 0) -> Box | None:
        """A box of u outside which node >= t, or None."""
        if depth > 64 or math.isnan(t):
            return None
        n, d = self.g.nodes[nid], depth + 1
        r = self.nodes[nid].range
        if r.lo >= t:
            return _EMPTY_BOX
        f = self._rel(nid, rid)
        if f is not None:
            return _axis_box(f.axis, f.cells_where(Interval(-INF, t)))
        if n.ty is not Ty.F:
            return None
        x = n.args[0] if n.args else None
        if n.op is Op.NEG:
            return self.above(x, rid, -t, d)
        if n.op is Op.ABS:  # |x| < t: -t < x < t
            return _box_meet(self.below(x, rid, t, d), self.above(x, rid, -t, d))
        if n.op is Op.SQRT:
            return self.below(x, rid, t * t, d) if t > 0 else _EMPTY_BOX
        if n.op is Op.LENGTH:  # |v| < t: |v_i| < t
            if t <= 0:
                return _EMPTY_BOX
            box = None
            for a in n.args:
                box = _box_meet(box, _box_meet(self.below(a, rid, t, d), self.above(a, rid, -t, d)))
            return box
        if n.op is Op.MUL and n.args[0] == n.args[1] or n.op is Op.POW and self._const_is(n.args[1], 2.0):
            if t <= 0:
                return _EMPTY_BOX
            s = math.sqrt(t)
            return _box_meet(self.below(x, rid, s, d), self.above(x, rid, -s, d))
        if n.op is Op.ADD:  # h1 + h2 < t: h1 < t - min h2 and h2 < t - min h1
            y = n.args[1]
            lx, ly = self.nodes[x].range.lo, self.nodes[y].range.lo
            box = self.below(x, rid, t - ly, d) if math.isfinite(ly) else None
            return _box_meet(box, self.below(y, rid, t - lx, d) if math.isfinite(lx) else None)
        if n.op is Op.SUB:
            y = n.args[1]
            k = self._const_range(x)
            if k is not None:  # k - h < t: h > k - t
                return self.above(y, rid, k.lo - t, d)
            k = self._const_range(y)
            return self.below(x, rid, t + k.hi, d) if k is not None else None
        if n.op in (Op.MUL, Op.DIV):
            y = n.args[1]
            pairs = ((x, y), (y, x)) if n.op is Op.MUL else ((x, y),)
            for a, b in pairs:
                k = self._const_range(b)
                if k is not None and k.lo > 0.0 and self.nodes[a].range.lo >= 0.0:
                    if t <= 0:
                        return _EMPTY_BOX
                    return self.below(a, rid, t / k.lo if n.op is Op.MUL else t * k.hi, d)
            return None
        if n.op is Op.MAX:
            return _box_meet(self.below(n.args[0], rid, t, d), self.below(n.args[1], rid, t, d))
        if n.op is Op.MIN:
            return _box_join(self.below(n.args[0], rid, t, d), self.below(n.args[1], rid, t, d))
        return None

    def node(self, nid: int) -> NodeBound:
        self.work += 1
        n = self.g.nodes[nid]
        if n.op is Op.CONST:
            return NodeBound(Interval.point(float(n.attr)), rule="constant")
        if n.op is Op.PARAM:
            return NodeBound(self.params[n.attr[0]][n.attr[1]], rule="param (constant in p)")
        if n.op is Op.POINT:
            g = [ZERO, ZERO, ZERO]
            g[n.attr] = Interval.point(1.0)
            return NodeBound(FULL, tuple(g), 1.0, f"p.{'xyz'[n.attr]}")  # type: ignore[arg-type]
        args = [self.nodes[a] for a in n.args]
        if len(args) == 2:  # (most nodes: no new set when one side has no jumps)
            j0, j1 = args[0].jumps, args[1].jumps
            jumps = j0 if not j1 else j1 if not j0 else j0 | j1
        else:
            jumps = args[0].jumps if len(args) == 1 else frozenset().union(*(a.jumps for a in args))
        if n.op is Op.CELL:
            # The cell's choice is its own jump origin (cleared by a clamped min reduction); the
            # floor that picks the base is not, since the user's code may share that node.
            r = args[0].range + Interval(0.0, float(n.attr[1] - 1))
            own = self.cell_floors.get(n.attr[0], set())
            return NodeBound(r, rule="cell coordinate (constant within a cell)", jumps=(jumps - own) | {nid})
        if n.op is Op.REDUCE:
            return self._reduce(nid, n, args, jumps)
        if n.op is Op.SELECT and args[0].range.lo == args[0].range.hi:
            # a condition with one value everywhere (of params, say): the select is its branch
            pick = args[1] if args[0].range.lo != 0.0 else args[2]
            return NodeBound(pick.range, pick.grad, pick.struct,
                             "select with a condition constant in p: its branch's bound", pick.jumps)
        # (the argument types: the integer rules and casts read them; float rules do not)
        arg_types = [self.g.nodes[a].ty for a in n.args] if n.ty is not Ty.F or n.op is Op.CAST else None
        if n.ty is not Ty.F and args and all(a.range.lo == a.range.hi and math.isfinite(a.range.lo) for a in args):
            folded = _fold_point(n, [a.range.lo for a in args], arg_types)
            if folded is not None:  # integer and bool ops of single values: the value itself
                return NodeBound(Interval.point(folded), rule="integer or bool of constants (its value)", jumps=jumps)
        rng = apply_rule(n, [a.range for a in args], arg_types)
        if n.ty is not Ty.F or n.op in JUMPING or n.op is Op.CAST and n.ty is not Ty.F:
            if n.op in JUMPING or (n.op is Op.CAST and self.g.nodes[n.args[0]].ty is Ty.F):  # noqa: SIM102
                if any(not _is_zero(a.grad) or a.struct > 0 for a in args):  # it varies: it jumps
                    jumps = jumps | {nid}
            if n.ty is not Ty.F:
                return NodeBound(rng, rule="integer or bool (piecewise constant)", jumps=jumps)
            if n.op in (Op.MOD, Op.FMOD):  # x - y * q with q piecewise constant: slope of x a.e.
                return NodeBound(rng, args[0].grad, args[0].struct, f"{n.op.value}: slope 1 between its jumps", jumps)
            return NodeBound(rng, NO_GRAD, 0.0, f"{n.op.value}: piecewise constant", jumps)
        grad, struct, rule = self._float_rule(n, args)
        if n.op is Op.ATAN2 and args[1].range.lo < 0 and args[0].range.contains(0.0) and (
                not _is_zero(args[0].grad) or not _is_zero(args[1].grad)):
            jumps = jumps | {nid}  # the branch cut at y = 0, x < 0: the angle jumps by 2 pi
        return NodeBound(rng, grad, struct, rule, jumps)

    def _reduce(self, nid: int, n: Node, args: list[NodeBound], jumps: frozenset[int]) -> NodeBound:
        kind, rid, size = n.attr
        value, _cond, fallback = args
        if kind == "min":
            box = self.particle_box(n.args[0], rid)
            inside = box is not None and all(b.lo >= -_CELL_TOL and b.hi <= 1.0 + _CELL_TOL for b in box)
            if inside:
                jumps = frozenset(j for j in jumps if not self._cell_of(j, rid))
            else:
                self.escapes[nid] = box
                jumps = jumps | {nid}
        rng = value.range.hull(fallback.range)
        grad = _grad_hull(value.grad, fallback.grad)
        struct = max(value.struct, fallback.struct)
        rule = f"{kind} over cells{size}: the larger of the body's and the fallback's bounds"
        if kind == "sum":
            box = self.support(n.args[0], rid)
            window = self.windows.get(rid)
            if box is not None and window is not None and all(
                    b.lo > b.hi or (b.lo >= window.lo - _EDGE and b.hi <= window.hi + _EDGE) for b in box):
                self.supported[nid] = box
                jumps = frozenset(j for j in jumps if not self._cell_of(j, rid))
            count = float(size ** 3)
            if nid in self.supported and not _empty(box):
                # at a point, only the cells whose support (an open box of width W on an axis) holds it
                # contribute: at most ceil(W) cells on that axis
                count = float(math.prod(min(size, max(1, math.ceil(b.hi - b.lo - _EDGE))) for b in box))
            rng = Interval(min(0.0, value.range.lo) * count, max(0.0, value.range.hi) * count).hull(fallback.range)
            grad = _grad_hull(_grad_scale(Interval(0.0, count), value.grad), fallback.grad)
            struct = max(count * value.struct, fallback.struct)
            if nid in self.supported and not _empty(box) and self.sum_pieces:
                finer = self._sum_by_pieces(n.args[0], rid, size, box)
                if finer is not None:
                    met = [_meet(x, y) for x, y in zip(grad, _grad_hull(finer[0], fallback.grad))]
                    if all(m.lo <= m.hi for m in met):
                        grad = tuple(met)  # type: ignore[assignment]
                    struct = min(struct, max(finer[1], fallback.struct))
            rule = f"sum over cells{size}: {count:g} times the body's bound"
            if nid in self.supported:
                rule += (" (the body vanishes outside the neighbourhood's window, so the sum is continuous; at most "
                         f"{count:g} cells' supports overlap)")
        elif kind == "min":
            rule += " (clamped to the reach: continuous)"
        return NodeBound(rng, grad, struct, rule, jumps)

    def _sum_by_pieces(self, body: int, rid: int, size: int, support: Box):
        """The gradient of a sum reduction from its cells evaluated together: the centre's position in
        its cell, v, is cut into _SUBWIN^3 pieces V; in V, the cell at offset o of the neighbourhood
        has u = centre - cell in V + 1 - o on each axis, so every node that is a function of u is
        narrowed to that box (all of them see the same u), the cells' gradients are added, and the
        hull over the pieces bounds the sum. This keeps both the correlation between a kernel's value
        and its slope and the positions of the cells relative to each other, which one interval over
        the whole window loses. Cells whose box misses the support add nothing. (grad, struct), or
        None when the body is too large or holds another reduction."""
        order, dep = [], set()
        for i in self.g.reachable([body]):
            n = self.g.nodes[i]
            rel = i in self.lin and rid in self.lin[i] and self.lin[i][rid].relative
            if rel or any(a in dep for a in n.args):
                if n.op in (Op.REDUCE, Op.REACH) or len(order) >= _SUBWIN_NODES:
                    return None
                dep.add(i)
                order.append(i)
        if body not in dep:
            return None
        v = Interval(-0.5, 0.5) if size == 2 else Interval(0.0, 1.0)  # centre - round(centre), - floor(centre)
        pieces = [Interval(v.lo + (v.hi - v.lo) * k / _SUBWIN, v.lo + (v.hi - v.lo) * (k + 1) / _SUBWIN)
                  for k in range(_SUBWIN)]
        # per axis and piece, the cells' extents on that axis that meet the support's (a cell whose box
        # misses the support on some axis adds nothing there); a piece's boxes are their products, in
        # the order of the offsets
        extents = [[[e for e in (Interval(p.lo + 1 - o, p.hi + 1 - o) for o in range(size))
                     if not (e.hi <= sup.lo or e.lo >= sup.hi)] for p in pieces] for sup in support]
        by_piece = [list(itertools.product(extents[0][k0], extents[1][k1], extents[2][k2]))
                    for k0, k1, k2 in itertools.product(range(_SUBWIN), repeat=3)]
        if len(order) * sum(len(b) for b in by_piece) > _SUBWIN_WORK:
            return None
        saved = {i: self.nodes[i] for i in order}
        grad, struct = None, 0.0
        # A node's bound depends on the box only through the axes of u it is a function of (its
        # relative forms' axes and its operands'), so it is computed once per projection of the
        # boxes onto those axes: the one-axis nodes of a kernel (fades, per-axis offsets) 4 times
        # instead of 64. The axes come from the structure, before any box.
        dep_axes: dict[int, tuple[int, ...]] = {}
        for i in order:
            ax = {f.axis for r, f in self._forms(i).items() if r == rid and f.relative}
            for a in self.g.nodes[i].args:
                ax.update(dep_axes.get(a, ()))
            dep_axes[i] = tuple(sorted(ax))
        # Nodes that are the same function of the same inputs have the same bound in a box: the two
        # kernels of a cell whose random numbers differ only in their seeds, or the bodies of two
        # reductions that differ so (noise_pile's three noises). They share one class (_piece_class).
        cls = {i: self._piece_class(i, rid, cls) for cls in [{}] for i in order}
        whole = (cls[body], size, support)  # the body's class holds its whole sub-expression's
        if _SUBWIN_SHARE and whole in self._piece_memo:
            return self._piece_memo[whole]
        memo = self._piece_memo
        # A node whose rules read only its operands' bounds (and, to subdivide, its dominator's) is
        # computed once per distinct set of those values: the nodes above a kernel's length see a
        # few lengths' ranges over the 64 boxes, since mirrored boxes give the same one.
        # A length's range is its operands' (the box moves them), but its slope rules (_length,
        # _joint through _peel) read only the slopes below it and which of those nodes are
        # constant in p: its gradient and rule are computed once per distinct _shape_key of them.
        plan = []
        for i in order:
            n = self.g.nodes[i]
            own = tuple(sorted({f.axis for r, f in self.lin.get(i, {}).items() if r == rid and f.relative}))
            dom = self.doms.get(i, ())
            by_value = len(dep_axes[i]) == 3 and self._local_rules(i)  # (fewer axes: few projections)
            deep = None
            if len(dep_axes[i]) == 3 and n.op is Op.LENGTH and not self._has_trig(i):
                deep = sorted({x for x in self.g.reachable(list(n.args)) if x in dep}
                              | {a for x in self.g.reachable(list(n.args)) if x in dep for a in self.g.nodes[x].args}
                              | set(n.args))
            plan.append([i, cls[i], dep_axes[i], n.args if by_value else None, own,
                         dom[1] if len(dom) > 1 else None, deep, False])
        read = {a for entry in plan if entry[3] is not None for a in (*entry[3], entry[5]) if a is not None}
        for entry in plan:
            entry[7] = entry[0] in read  # its value's number is read by a node computed by value
        nodes, canon, seen = self.nodes, self._piece_values, {}
        joint_memo, self._joint_memo = self._joint_memo, None

        def vid(nb: NodeBound) -> int:  # a bound's value as a small int (every bound here stays alive)
            v = seen.get(id(nb))
            if v is None:
                v = seen[id(nb)] = canon.setdefault(_value_key(nb), len(canon))
            return v

        shapes: dict[int, int] = {}
        alive: list[NodeBound] = []

        def sid(nb: NodeBound) -> int:  # _shape_key as a small int
            v = shapes.get(id(nb))
            if v is None:
                v = shapes[id(nb)] = canon.setdefault(("shape",) + _shape_key(nb), len(canon))
            return v

        combos = {entry[2] for entry in plan} | {entry[4] for entry in plan}
        inside = set(order)
        vals = {a: vid(nodes[a]) for a in read if a not in inside}  # node -> its bound's number, now
        try:
            for piece_boxes in by_piece:
                total, total_struct = NO_GRAD, 0.0
                for box in piece_boxes:
                    self.sub_windows[rid] = box  # type: ignore[assignment]
                    ends = [(b.lo, b.hi) for b in box]
                    proj = {axes: tuple(ends[k] for k in axes) for axes in combos}  # once per box
                    for i, c, axes, args, own, t, deep, is_read in plan:
                        if deep is not None:
                            key = (c, "slope", tuple([sid(nodes[a]) for a in deep]))
                            slope = memo.get(key) if _SUBWIN_SHARE else None
                            if slope is None:
                                hit = self._refine(i, self.node(i))
                                memo[key] = hit
                            else:  # the same slopes below: its gradient and rule, and its own range
                                self.work += 1
                                rng = apply_rule(self.g.nodes[i], [nodes[a].range for a in self.g.nodes[i].args],
                                                 [Ty.F] * len(self.g.nodes[i].args))
                                hit = self._refine(i, NodeBound(rng, slope.grad, slope.struct, slope.rule, slope.jumps))
                                alive.append(hit)  # (vid and sid key bounds by id: each must outlive the loop)
                            self.nodes[i] = hit
                            if is_read:
                                vals[i] = vid(hit)
                            continue
                        if args is None:
                            key = (c, proj[axes])
                        else:
                            key = (c, tuple([vals[a] for a in args]), -1 if t is None else vals[t], proj[own])
                        got = memo.get(key) if _SUBWIN_SHARE else None  # (its bound, and that bound's number)
                        if got is None:
                            hit = self._univariate(i, self._refine(i, self.node(i)))
                            got = memo[key] = (hit, vid(hit) if is_read else None)
                        elif is_read and got[1] is None:
                            got = memo[key] = (got[0], vid(got[0]))
                        self.nodes[i] = got[0]
                        if is_read:
                            vals[i] = got[1]
                    out = self.nodes[body]
                    total = _grad_add(total, out.grad)
                    total_struct += out.struct
                grad = total if grad is None else _grad_hull(grad, total)
                struct = max(struct, total_struct)
        finally:
            self.sub_windows.pop(rid, None)
            self.nodes.update(saved)
            self._joint_memo = joint_memo
        memo[whole] = grad, struct  # type: ignore[assignment]
        return grad, struct

    def _piece_class(self, nid: int, rid: int, cls: dict[int, int]) -> int:
        """The class of a body node of reduction rid for _sum_by_pieces (cls: the classes of the
        body nodes before it, which it extends). Two nodes share a class when their bounds in a
        box of u must agree: the same op, type and attribute; operands of one class each, with the
        same pattern of repeated operands (x * x is not x * y); the same affine forms (the
        reduction's own as "0"). An operand outside the body enters by its bound and forms when it
        is constant in p (a cell's random number, a param, the cell's coordinate: the rules see
        only those), and as itself otherwise (the point, whose gradient the rules see)."""
        n = self.g.nodes[nid]
        open_ = self.g.reductions_of(nid) | {rid}
        first: dict[int, int] = {}
        refs = []
        for a in n.args:
            pos = first.setdefault(a, len(first))
            if a in cls:
                refs.append(("d", cls[a], pos))
                continue
            nb = self.nodes[a]
            if _is_zero(nb.grad) and nb.struct == 0.0:
                an = self.g.nodes[a]
                refs.append(("v", an.op, an.ty, self._attr_key(a, rid) if an.op in (Op.CONST, Op.CELL) else None,
                             nb.range, bool(nb.jumps), self._forms_key(a, rid, open_), pos))
            else:
                refs.append(("n", a, self._forms_key(a, rid, open_), pos))
        key = (n.op, n.ty, self._attr_key(nid, rid), tuple(refs), self._forms_key(nid, rid, open_))
        table = self._piece_keys
        c = table.get(key)
        if c is None:
            c = table[key] = len(table)
        cls[nid] = c
        return c

    def _local_rules(self, nid: int) -> bool:
        """Whether the node's bound is a function of its operands' bounds, its dominator's (for
        _univariate) and its own forms alone: the rules of _float_rule that look no deeper. Not
        length or pow (their vector and norm rules look below the operands), a sum with a min
        operand (_gated_sum), or a min or max over a trig operand (_best)."""
        n = self.g.nodes[nid]
        if n.op in (Op.LENGTH, Op.POW, Op.REDUCE, Op.REACH):
            return False
        if n.op is Op.ADD:
            return all(self.g.nodes[a].op is not Op.MIN for a in n.args)
        if n.op in (Op.MIN, Op.MAX):
            return not any(self._has_trig(a) for a in n.args)
        return True

    def _attr_key(self, nid: int, rid: int):
        """A node's attribute with reduction rid's id as 0 (a cell of rid: its size and axis)."""
        n = self.g.nodes[nid]
        if n.op is Op.CELL:
            return (0 if n.attr[0] == rid else n.attr[0],) + tuple(n.attr[1:])
        try:
            hash(n.attr)
        except TypeError:
            return ("node", nid)
        return n.attr

    def _forms_key(self, nid: int, rid: int, open_: frozenset[int]) -> tuple:
        """A node's affine forms in the reductions open at a body node (rid as 0). Forms in other
        reductions cannot reach it: their cells are not in scope."""
        return tuple(sorted(((0 if r == rid else r), f) for r, f in self.lin.get(nid, {}).items() if r in open_))

    def _cell_of(self, nid: int, rid: int) -> bool:
        n = self.g.nodes[nid]
        return n.op is Op.CELL and n.attr[0] == rid

    # --- particles stay in their cells -----------------------------------------------------------
    def particle_box(self, nid: int, rid: int) -> tuple[Interval, Interval, Interval] | None:
        """A box B (relative to the cell's corner) such that the body is at least the distance from
        the centre to a set inside the cell + B, when it can be shown; None otherwise. The clamp to
        the reach makes a min reduction continuous when B lies within [0, 1]^3."""
        n = self.g.nodes[nid]
        if n.op is Op.LENGTH and len(n.args) == 3:
            return self._centre_box(n.args, rid)
        if n.op in (Op.ADD, Op.SUB):
            joint = self._joint_sphere_box(n, rid)
            if joint is not None:
                return joint
            for i, j in ((0, 1), (1, 0)) if n.op is Op.ADD else ((0, 1),):
                if self._cell_constant(n.args[j]):
                    box = self.particle_box(n.args[i], rid)
                    if box is None:
                        return None
                    k = self.nodes[n.args[j]].range
                    shrink = -k.lo if n.op is Op.ADD else k.hi  # b + k >= b - max(0, -k)
                    grow = max(0.0, shrink)
                    return tuple(Interval(b.lo - grow, b.hi + grow) for b in box)  # type: ignore[return-value]
            return None
        if n.op is Op.MUL:
            for i, j in ((0, 1), (1, 0)):
                k = self.nodes[n.args[j]].range
                if self._cell_constant(n.args[j]) and k.lo >= 1.0:
                    return self.particle_box(n.args[i], rid)
            return None
        if n.op is Op.MIN:
            boxes = [self.particle_box(a, rid) for a in n.args]
            if any(b is None for b in boxes):
                return None
            return tuple(x.hull(y) for x, y in zip(*boxes))  # type: ignore[return-value]
        if n.op is Op.MAX:
            boxes = [b for b in (self.particle_box(a, rid) for a in n.args) if b is not None]
            return boxes[0] if boxes else None
        return None

    def _joint_sphere_box(self, n: Node, rid: int):
        """For length(centre - (cell + o)) - r (o and r constant in the cell, r >= 0): the box of the
        ball, o - r to o + r per axis, with o and r taken together. Where o and r are multilinear
        in the values they are made of (params, the cell's random numbers: each of degree at most
        one, as in r + (1 - 2 r) u), their extremes lie at the corners of those values' box, so
        the range is exact where separate intervals would forget that the two r are one value
        (and a ranged radius would seem to leave its cell). None where this does not apply."""
        if n.op is not Op.SUB or not self._cell_constant(n.args[1]) or self.nodes[n.args[1]].range.lo < 0.0:
            return None
        body = self.g.nodes[n.args[0]]
        centre = self.centres.get(rid)
        if body.op is not Op.LENGTH or len(body.args) != 3 or centre is None:
            return None
        radius = n.args[1]
        box = []
        for axis, c in enumerate(body.args):
            comp = self.g.nodes[c]
            if comp.op is not Op.SUB or centre[axis] not in comp.args:
                return None
            other = comp.args[0] if comp.args[1] == centre[axis] else comp.args[1]
            terms = self._cell_offset_terms(other, rid, axis)
            if terms is None:
                return None
            lo = _multilinear_range(self.g, self.nodes, terms + [(-1.0, radius)])
            hi = _multilinear_range(self.g, self.nodes, terms + [(1.0, radius)])
            if lo is None or hi is None:
                return None
            box.append(Interval(lo.lo, hi.hi))
        return tuple(box)

    def _cell_offset_terms(self, nid: int, rid: int, axis: int) -> list[tuple[float, int]] | None:
        """_cell_offset as signed terms: node = the cell's coordinate + sum of sign * term."""
        n = self.g.nodes[nid]
        if n.op is Op.CAST and n.ty is Ty.F:
            cell = self.g.nodes[n.args[0]]
            return [] if cell.op is Op.CELL and cell.attr[0] == rid and cell.attr[2] == axis else None
        if n.op in (Op.ADD, Op.SUB):
            for i, j in ((0, 1), (1, 0)) if n.op is Op.ADD else ((0, 1),):
                if self._cell_constant(n.args[j]):
                    inner = self._cell_offset_terms(n.args[i], rid, axis)
                    if inner is not None:
                        return inner + [(1.0 if n.op is Op.ADD else -1.0, n.args[j])]
        return None

    def _centre_box(self, comps, rid: int):
        centre = self.centres.get(rid)
        if centre is None:
            return None
        box = []
        for axis, c in enumerate(comps):
            n = self.g.nodes[c]
            if n.op is not Op.SUB:
                return None
            if n.args[1] == centre[axis]:
                offset = self._cell_offset(n.args[0], rid, axis)
            elif n.args[0] == centre[axis]:
                offset = self._cell_offset(n.args[1], rid, axis)
            else:
                return None
            if offset is None:
                return None
            box.append(offset)
        return tuple(box)

    def _cell_offset(self, nid: int, rid: int, axis: int) -> Interval | None:
        """The range of (node - the cell's coordinate on axis) when the node is that coordinate
        plus terms that are constant within the cell."""
        n = self.g.nodes[nid]
        if n.op is Op.CAST and n.ty is Ty.F:
            cell = self.g.nodes[n.args[0]]
            if cell.op is Op.CELL and cell.attr[0] == rid and cell.attr[2] == axis:
                return Interval(0.0, 0.0)
            return None
        if n.op in (Op.ADD, Op.SUB):
            for i, j in ((0, 1), (1, 0)) if n.op is Op.ADD else ((0, 1),):
                if self._cell_constant(n.args[j]):
                    inner = self._cell_offset(n.args[i], rid, axis)
                    if inner is not None:
                        k = self.nodes[n.args[j]].range
                        return inner + k if n.op is Op.ADD else inner - k
        return None

    def _cell_constant(self, nid: int) -> bool:
        nb = self.nodes[nid]
        return nb.struct == 0.0 and _is_zero(nb.grad) and math.isfinite(nb.range.lo) and math.isfinite(nb.range.hi)

    def _float_rule(self, n: Node, a: list[NodeBound]) -> tuple[Grad, float, str]:
        op = n.op
        if op is Op.ADD:
            gated = self._gated_sum(n)
            if gated:
                return _grad_hull(a[0].grad, a[1].grad), max(a[0].bound, a[1].bound), \
                    "sum of terms that never vary together (the outside and inside parts of a box): the larger bound"
        if op in _SLOPE_FREE and a[0].grad is NO_GRAD and a[0].struct == 0.0 and (
                len(a) == 1 or a[1].grad is NO_GRAD and a[1].struct == 0.0):
            # operands constant in p (within a cell: the random numbers): the rules below give 0 and
            # 0 (NO_GRAD is the zero gradient the constants and their results share)
            return NO_GRAD, 0.0, _SLOPE_FREE[op]
        if op in (Op.ADD, Op.SUB):
            sign = Interval.point(1.0 if op is Op.ADD else -1.0)
            return _grad_add(a[0].grad, _grad_scale(sign, a[1].grad)), a[0].struct + a[1].struct, \
                "sum: the bounds add"
        if op is Op.NEG:
            return _grad_scale(Interval.point(-1.0), a[0].grad), a[0].struct, "negation keeps the bound"
        if op is Op.MUL:
            grad = _grad_add(_grad_scale(a[0].range, a[1].grad), _grad_scale(a[1].range, a[0].grad))
            struct = _prod(a[0].range.mag, a[1].struct) + _prod(a[1].range.mag, a[0].struct)
            kind = "scaling by a constant" if a[0].struct == 0 or a[1].struct == 0 else "product"
            return grad, struct, f"{kind}: sup|f| L(g) + sup|g| L(f)"
        if op is Op.DIV:
            den = a[1].range
            if den.contains(0.0) and a[1].struct + a[0].struct > 0:
                return (FULL, FULL, FULL), INF, "quotient: the denominator's range contains 0"
            inv = Interval.point(1.0) / den
            grad = _grad_add(_grad_scale(inv, a[0].grad), _grad_scale(-(a[0].range * inv * inv), a[1].grad))
            m = inv.mag
            struct = _prod(m, a[0].struct) + _prod(a[0].range.mag * m * m, a[1].struct)
            return grad, struct, "quotient: (L(f) sup|g| + sup|f| L(g)) / inf|g|^2"
        if op in (Op.MIN, Op.MAX):  # each operand's best bound (its gradient's, or as a rotated vector's row)
            return (_grad_hull(a[0].grad, a[1].grad), max(self._best(n.args[0]), self._best(n.args[1])),
                    f"{op.value}: the larger bound")
        if op is Op.SMIN:
            grad = _grad_add(_grad_hull(a[0].grad, a[1].grad), _grad_scale(Interval(-0.25, 0.0), a[2].grad))
            return grad, max(a[0].struct, a[1].struct) + 0.25 * a[2].struct, "smooth min: the larger bound"
        if op is Op.ABS:
            r = a[0].range
            grad = a[0].grad if r.lo >= 0 else (_grad_scale(Interval.point(-1.0), a[0].grad) if r.hi <= 0 else
                                                tuple(_sym(g.mag) for g in a[0].grad))
            return grad, a[0].struct, "abs keeps the bound"  # type: ignore[return-value]
        if op is Op.SELECT:
            return _grad_hull(a[1].grad, a[2].grad), max(a[1].struct, a[2].struct), "select: the larger bound"
        if op is Op.LENGTH:
            return self._length(a, n.args)
        if op is Op.REACH:
            grad = tuple(_sym(max(x.grad[j].mag for x in a)) for j in range(3))
            return grad, max(x.struct for x in a), "reach: 1-Lipschitz in the centre"  # type: ignore[return-value]
        if op is Op.CAST:  # to float, from an integer or bool: piecewise constant
            return NO_GRAD, 0.0, "conversion of an integer: piecewise constant"
        if op is Op.POW:
            parts = self._pnorm_parts(n)
            if parts is not None:  # (sum |u_i|^e)^(1/e) with e >= 2: a norm, bounded like length
                grad, struct, _ = self._length([self.nodes[u] for u in parts], parts)
                return grad, struct, "an e-norm with e >= 2 (at most the Euclidean norm's bound)"
            return self._pow(a)
        if op is Op.ATAN2:
            y, x = a[0], a[1]
            r2 = square(x.range) + square(y.range)
            if r2.lo <= 0:
                if _is_zero(x.grad) and _is_zero(y.grad):
                    return NO_GRAD, 0.0, "atan2 of constants"
                return (FULL, FULL, FULL), INF, "atan2: unbounded derivative at the origin"
            inv = Interval.point(1.0) / r2
            grad = _grad_add(_grad_scale(x.range * inv, y.grad), _grad_scale(-(y.range * inv), x.grad))
            m = 1.0 / math.sqrt(r2.lo)
            return grad, m * math.hypot(x.struct, y.struct), "atan2: 1/|(x, y)|"
        d, rule = _deriv(op, a[0].range)
        if _is_zero(a[0].grad) and a[0].struct == 0:
            return NO_GRAD, 0.0, "function of a constant"
        return _grad_scale(d, a[0].grad), _prod(d.mag, a[0].struct), f"composition with {rule}"

    def _gated_sum(self, n: Node) -> bool:
        """a + b where b = min(g, 0) and a is constant wherever g <= 0: a depends on p only through
        terms max(x, 0) with x one of the operands of the max tree g (so x <= g <= 0 makes them 0).
        Then at almost every point one of the two is locally constant, and the slope of the sum is
        that of one term (sd_box: length(max(q, 0)) + min(max(q.x, max(q.y, q.z)), 0))."""
        for i in range(2):
            a, b = n.args[i], n.args[1 - i]
            bn = self.g.nodes[b]
            if bn.op is not Op.MIN or bn.ty is not Ty.F:
                continue
            for j in range(2):
                g, zero = bn.args[j], bn.args[1 - j]
                if not self._const_is(zero, 0.0):
                    continue
                operands, todo = set(), [g]
                while todo:
                    x = todo.pop()
                    operands.add(x)
                    if self.g.nodes[x].op is Op.MAX:
                        todo.extend(self.g.nodes[x].args)
                if self._gated_by(a, operands, 0):
                    return True
        return False

    def _gated_by(self, nid: int, operands: set[int], depth: int) -> bool:
        nb = self.nodes[nid]
        if _is_zero(nb.grad) and nb.struct == 0.0:
            return True
        n = self.g.nodes[nid]
        if depth > 8 or n.ty is not Ty.F:
            return False
        if n.op is Op.MAX and any(self._const_is(k, 0.0) for k in n.args):
            x = n.args[0] if self._const_is(n.args[1], 0.0) else n.args[1]
            if x in operands:
                return True
        if n.op in (Op.LENGTH, Op.ADD, Op.MUL, Op.SQRT, Op.NEG) or n.op is Op.POW and self._cell_constant(n.args[1]):
            # all zero-valued inputs keep these constant (a function of constants)
            return all(self._gated_by(x, operands, depth + 1) for x in n.args)
        return False

    def _pnorm_parts(self, n: Node) -> list[int] | None:
        """The u_i of pow(|u_1|^e + ... + |u_k|^e, 1 / e) with one exponent node e >= 2 constant
        in p, else None. Its gradient is sum_i w_i grad u_i with |w|_e' = 1 for the dual
        exponent e' <= 2, so |w|_2 <= 1: the rule of length applies."""
        g = self.g
        base, inv = n.args
        inv_n = g.nodes[inv]
        if inv_n.op is Op.DIV and g.nodes[inv_n.args[0]].op is Op.CONST and g.nodes[inv_n.args[0]].attr == 1.0:
            e = inv_n.args[1]
            if not (_is_zero(self.nodes[e].grad) and self.nodes[e].struct == 0 and self.nodes[e].range.lo >= 2.0):
                return None
            same = lambda k: k == e  # noqa: E731
        elif inv_n.op is Op.CONST and 0.0 < inv_n.attr <= 0.5:  # a constant exponent, folded
            c = inv_n.attr
            same = lambda k: g.nodes[k].op is Op.CONST and abs(g.nodes[k].attr * c - 1.0) < 1e-12  # noqa: E731
        else:
            return None
        terms, todo = [], [base]
        while todo:
            t = todo.pop()
            tn = g.nodes[t]
            if tn.op is Op.ADD:
                todo += list(tn.args)
            else:
                terms.append(t)
        parts = []
        for t in terms:
            tn = g.nodes[t]
            if tn.op is not Op.POW or not same(tn.args[1]) or g.nodes[tn.args[0]].op is not Op.ABS:
                return None
            parts.append(g.nodes[tn.args[0]].args[0])
        return parts if 2 <= len(parts) <= 3 else None

    def _pow(self, a: list[NodeBound]) -> tuple[Grad, float, str]:
        x, y = a
        if _is_zero(x.grad) and _is_zero(y.grad) and x.struct == 0 and y.struct == 0:
            return NO_GRAD, 0.0, "pow of constants"
        if _is_zero(y.grad) and y.struct == 0:
            dx = apply_rule(Node(Op.POW, Ty.F), [x.range, y.range - Interval.point(1.0)], [Ty.F, Ty.F]) * y.range
            return _grad_scale(dx, x.grad), _prod(dx.mag, x.struct), "pow with a constant exponent: y x^(y-1)"
        if x.range.lo > 0:
            xy = apply_rule(Node(Op.POW, Ty.F), [x.range, y.range], [Ty.F, Ty.F])
            dx = apply_rule(Node(Op.POW, Ty.F), [x.range, y.range - Interval.point(1.0)], [Ty.F, Ty.F]) * y.range
            dy = xy * apply_rule(Node(Op.LOG, Ty.F), [x.range], [Ty.F])
            grad = _grad_add(_grad_scale(dx, x.grad), _grad_scale(dy, y.grad))
            return grad, _prod(dx.mag, x.struct) + _prod(dy.mag, y.struct), "pow: y x^(y-1) dx + ln(x) x^y dy"
        return (FULL, FULL, FULL), INF, "pow of a base that may be <= 0 with a varying exponent"

    def _peel(self, nid: int) -> tuple[float, int]:
        """(d, v): node nid is g(v) for a scalar map g with slope at most d, made of abs, negation,
        adding, subtracting, multiplying or dividing by values constant in p, and max or min with
        them (the components of sd_box's max(abs(p) - b, 0)). The vector of such g_i(v_i) has at
        most max d_i times the slope of the vector of the v_i."""
        d = 1.0
        for _ in range(16):
            n = self.g.nodes[nid]
            if n.ty is not Ty.F or n.op not in _PEELED:
                break
            const = [k for k in n.args if self._cell_constant(k)]
            vary = [k for k in n.args if not self._cell_constant(k)]
            if n.op in (Op.ABS, Op.NEG):
                nid = n.args[0]
            elif n.op in (Op.ADD, Op.SUB, Op.MIN, Op.MAX) and len(vary) == 1 and len(const) == 1:
                nid = vary[0]
            elif n.op is Op.MUL and len(vary) == 1 and len(const) == 1:
                d *= self.nodes[const[0]].range.mag
                nid = vary[0]
            elif (n.op is Op.DIV and len(vary) == 1 and n.args[0] == vary[0] and self._cell_constant(n.args[1])
                  and self.nodes[n.args[1]].range.mig > 0):
                d /= self.nodes[n.args[1]].range.mig
                nid = vary[0]
            else:
                break
        return d, nid

    def _joint(self, ids, depth: int = 0) -> tuple[float, str]:
        """A bound on the slope of the vector of the nodes ids (the spectral norm of their joint
        Jacobian), through _peel: the smaller of the interval Jacobian's norm by its midpoint plus
        its radius (exact for point intervals: a rotation by a known angle keeps its norm 1) and,
        where the vector is an orthogonal matrix constant in p times another vector (a rotation by
        a param or a cell's random angle), that vector's bound."""
        memo = self._joint_memo
        if memo is not None:
            key = (tuple(ids), depth)
            hit = memo.get(key)
            if hit is None:
                hit = memo[key] = self._joint_of(ids, depth)
            return hit
        return self._joint_of(ids, depth)

    def _joint_of(self, ids, depth: int) -> tuple[float, str]:
        peeled = [self._peel(i) for i in ids]
        d = max(x[0] for x in peeled)
        if d == 0.0:
            return 0.0, "the components are constant"
        core = [v for _, v in peeled]
        norm, why = INF, ""
        if len(core) == 1:  # one component: its own bound (a midpoint and radius cannot beat its gradient's)
            norm, why = self.nodes[core[0]].bound, "its bound"
        else:
            rows = [self.nodes[v].grad for v in core]
            mid = np.array([[0.5 * (g.lo + g.hi) for g in r] for r in rows])
            rad = np.array([[0.5 * (g.hi - g.lo) for g in r] for r in rows])
            if np.all(np.isfinite(mid)) and np.all(np.isfinite(rad)):
                norm = _spectral(mid) + _spectral(rad)
                why = "length of coordinatewise 1-Lipschitz maps of a vector: its Jacobian's midpoint and radius"
        rot = self._rotated(core) if depth < 4 and any(self._has_trig(v) for v in core) else None
        if rot is not None:
            inner, extra = rot
            below = self._joint(inner, depth + 1)[0] + extra
            if below < norm:
                norm = below
                why = ("length of a rotation (an orthogonal matrix constant in p) of a vector: that vector's bound"
                       if extra == 0.0 else "length of a rotation R(a) w by a varying angle: L(w) + sup|R'(a) w| L(a)")
        return _prod(d, norm), why

    def _has_trig(self, nid: int) -> bool:
        """Whether a sine or cosine lies below the node (a rotation's coefficient can): kept on
        the graph, which only grows, and filled in id order (arguments come first)."""
        has: list[bool] = self.g.__dict__.setdefault("_has_trig", [])
        for i in range(len(has), len(self.g.nodes)):
            n = self.g.nodes[i]
            has.append(n.op in (Op.SIN, Op.COS) or any(has[a] for a in n.args))
        return has[nid]

    def _best(self, nid: int) -> float:
        """The node's best slope bound: its gradient's or its rules', or (for a component of a
        vector rotated by an angle constant in p, a row of an orthogonal matrix) the vector's."""
        nb = self.nodes[nid]
        best = nb.bound
        if best > 0.0 and self.g.nodes[nid].ty is Ty.F and self._has_trig(nid):
            best = min(best, self._joint([nid])[0])
        return best

    def _linear_terms(self, nid: int) -> dict[int, tuple[float, int]] | None:
        """nid as sum_j s_j c_j w_j + (a constant in p): {w_j: (s_j, c_j)}, c_j a coefficient node
        (-1 for the coefficient 1): constant in p, or a sine or cosine of a varying angle. None
        when nid is not of that form."""
        terms: dict[int, tuple[float, int]] = {}
        todo = [(nid, 1.0)]
        while todo:
            i, sign = todo.pop()
            n = self.g.nodes[i]
            if len(terms) > 6 or n.ty is not Ty.F:
                return None
            if self._cell_constant(i):
                continue
            if n.op in (Op.ADD, Op.SUB):
                todo += [(n.args[0], sign), (n.args[1], sign if n.op is Op.ADD else -sign)]
                continue
            if n.op is Op.NEG:
                todo.append((n.args[0], -sign))
                continue
            coef = -1
            if n.op is Op.MUL and sum(self._cell_constant(k) for k in n.args) == 1:
                coef, i = (n.args if self._cell_constant(n.args[0]) else n.args[::-1])
                c = self.g.nodes[coef]
                if c.op is Op.CONST and float(c.attr) in (0.0, 1.0, -1.0):
                    if float(c.attr) == 0.0:
                        continue
                    sign, coef = sign * float(c.attr), -1
            elif n.op is Op.MUL:  # cos(a) w with an angle a that varies: one factor must be the trig
                trig = [k for k in n.args if self._trig_of(k) is not None]
                if len(trig) == 1:
                    coef = trig[0]
                    i = n.args[1] if coef == n.args[0] else n.args[0]
            if i in terms:
                return None
            terms[i] = (sign, coef)
        return terms

    def _trig_of(self, k: int) -> int | None:
        """The angle of a node that is +-sin or +-cos of it, else None."""
        while self.g.nodes[k].op is Op.NEG:
            k = self.g.nodes[k].args[0]
        n = self.g.nodes[k]
        return n.args[0] if n.op in (Op.COS, Op.SIN) else None

    def _coef_angles(self, k: int, memo: dict) -> dict[int, int] | None:
        """The angles of a coefficient and its degree in each (in cos and sin of it together): a
        polynomial in sines and cosines of angle nodes made of constants, +, -, * and negation;
        None otherwise (a param or any other value: not a matrix of rotations)."""
        if k in memo:
            return memo[k]
        n = self.g.nodes[k]
        out: dict[int, int] | None
        if n.op is Op.CONST and n.ty is Ty.F:
            out = {}
        elif n.op in (Op.COS, Op.SIN):
            out = {n.args[0]: 1}
        elif n.op in (Op.NEG, Op.ADD, Op.SUB, Op.MUL) and n.ty is Ty.F:
            parts = [self._coef_angles(a, memo) for a in n.args]
            if any(x is None for x in parts):
                out = None
            else:
                out = {}
                for x in parts:
                    for t, d in x.items():  # type: ignore[union-attr]
                        out[t] = out.get(t, 0) + d if n.op is Op.MUL else max(out.get(t, 0), d)
        else:
            out = None
        memo[k] = out
        return out

    def _coef_value(self, k: int, at: dict, memo: dict) -> tuple:
        """A coefficient's values at the angles `at` (arrays of the grid's points), and its
        derivative in the one varying angle (at[-1] names it; 0 without)."""
        if k in memo:
            return memo[k]
        n = self.g.nodes[k]
        if n.op is Op.CONST:
            out = (float(n.attr), 0.0)
        elif n.op in (Op.COS, Op.SIN):
            t = at[n.args[0]]
            dt = 1.0 if n.args[0] == at.get(-1) else 0.0
            out = (np.cos(t), -np.sin(t) * dt) if n.op is Op.COS else (np.sin(t), np.cos(t) * dt)
        else:
            v = [self._coef_value(a, at, memo) for a in n.args]
            if n.op is Op.NEG:
                out = (-v[0][0], -v[0][1])
            elif n.op is Op.ADD:
                out = (v[0][0] + v[1][0], v[0][1] + v[1][1])
            elif n.op is Op.SUB:
                out = (v[0][0] - v[1][0], v[0][1] - v[1][1])
            else:
                out = (v[0][0] * v[1][0], v[0][0] * v[1][1] + v[0][1] * v[1][0])
        memo[k] = out
        return out

    def _rotated(self, core: list[int]) -> tuple[list[int], float] | None:
        """(w, e) with core = C w for a matrix C whose rows or columns are orthonormal for every
        value of its angles (at most 3; a product of rotations is one too), so that the slope of
        core is at most w's plus e: e = 0 where the angles are constant in p, else (one angle a)
        sup |C'(a) w| L(a) (below). None where core is not of that form."""
        # (not memoized per node: the subdivisions re-evaluate nodes over pieces of their ranges,
        # and the univariate one makes a constant node the variable, which changes the answer)
        full = [self._linear_terms(v) for v in core]
        if not any(c >= 0 for f in full if f for _, c in f.values()):
            return None  # no angle: a matrix of signs, which the Jacobian's midpoint already gives exactly
        # a component may also stand for itself (a rotation about x passes x through, whose own
        # form may be another rotation's): every choice, the fullest first
        for mask in range(2 ** len(core) - 1):
            forms = [{v: (1.0, -1)} if mask >> k & 1 else full[k] for k, v in enumerate(core)]
            if all(forms):
                found = self._orthogonal(forms, core)
                if found is not None:
                    return found
        return None

    # Distinct angles at which an identity of degree <= 2 in each angle is checked: a trigonometric
    # polynomial of degree 2 that is not 0 has at most 4 zeros in [0, 2 pi), so one that vanishes on
    # the grid of these values in every angle (one angle after the other) is identically 0.
    _ANGLES = (0.3, 1.4, 2.6, 3.9, 5.3)

    def _orthogonal(self, forms, core) -> tuple[list[int], float] | None:
        cols = sorted({w for f in forms for w in f})
        if len(cols) > 3 or cols == sorted(core):
            return None
        memo = self._coef_memo  # the coefficients' structure: the same in every call
        angles: set[int] = set()
        for f in forms:
            for _, c in f.values():
                if c >= 0:
                    deg = self._coef_angles(c, memo)
                    if deg is None or any(d > 1 for d in deg.values()):
                        return None
                    angles |= set(deg)
        order = sorted(angles)
        varying = [t for t in order if not self._cell_constant(t)]
        if not order or len(order) > 3 or len(varying) > 1 or (varying and len(order) > 1):
            return None

        # The check depends only on the matrix's expressions, the same in every cell and every
        # analysis of a program: keyed by their structure, with the angles numbered
        index = {t: k for k, t in enumerate(order)}
        shapes = self._shape_memo.setdefault(tuple(order), {})  # (a node's shape: its graph's and the numbering's)

        def shape(k: int):
            got = shapes.get(k)
            if got is None:
                n = self.g.nodes[k]
                got = shapes[k] = (("const", float(n.attr)) if n.op is Op.CONST else
                                   (n.op.value, index[n.args[0]]) if n.op in (Op.COS, Op.SIN) else
                                   (n.op.value,) + tuple(shape(a) for a in n.args))
            return got

        local = (tuple(tuple(sorted(f.items())) for f in forms), tuple(core), tuple(varying))
        if local in self._orth_memo:  # the same matrix and vector in another node of this analysis
            found = self._orth_memo[local]
        else:
            key = (len(core), bool(varying), tuple(tuple((f[w][0], shape(f[w][1]) if f[w][1] >= 0 else 1) if w in f
                                                         else 0 for w in cols) for f in forms))
            if key not in _ORTHOGONAL:
                if len(_ORTHOGONAL) > 4096:
                    _ORTHOGONAL.clear()
                _ORTHOGONAL[key] = self._orthogonality(forms, core, cols, order, varying)
            found = self._orth_memo[local] = _ORTHOGONAL[key]
        if found is None:
            return None
        if not varying:
            return cols, 0.0
        K = found
        w = [self.nodes[c].range for c in cols]
        kw = [sum((w[j] * Interval.point(float(K[i, j])) for j in range(len(cols)) if K[i, j] != 0.0), ZERO)
              for i in range(len(cols))]
        size = math.hypot(*(x.mag for x in kw))
        slope = self.nodes[varying[0]].bound
        if not (math.isfinite(size) and math.isfinite(slope)):
            return None
        return cols, _prod(size, slope)

    def _orthogonality(self, forms, core, cols, order, varying):
        """None unless the rows or the columns of C are orthonormal at every angle; then K = C^T C'
        for one varying angle (None unless it is the same at every angle: see _orthogonal), or
        True for constant angles."""
        # every point of the grid at once: C[g, i, j] at the grid's point g
        points = np.array(list(itertools.product(self._ANGLES, repeat=len(order))))
        at: dict = {t: points[:, k] for k, t in enumerate(order)}
        at[-1] = varying[0] if varying else -2
        values: dict = {}
        size = len(points)

        def entry(f, w: int, part: int) -> np.ndarray:
            if w not in f:
                return np.zeros(size)
            sign, c = f[w]
            v = self._coef_value(c, at, values)[part] if c >= 0 else (1.0 - part)
            return np.broadcast_to(sign * np.asarray(v, dtype=float), (size,))

        C = np.stack([np.stack([entry(f, w, 0) for w in cols], axis=-1) for f in forms], axis=1)
        rows_ok = _near(C @ C.transpose(0, 2, 1), np.eye(len(core)))
        cols_ok = _near(C.transpose(0, 2, 1) @ C, np.eye(len(cols)))
        if not (rows_ok or cols_ok):
            return None
        if not varying:
            return True
        # A varying angle a: d(C w) = C dw + C'(a) w da. Where C is square and orthogonal, C' = C K
        # with K = C^T C' skew; where K is the same at every angle (an identity of degree 2 again),
        # |C' w| = |K w|, bounded by interval arithmetic over w's ranges.
        if len(cols) != len(core) or not cols_ok:
            return None
        D = np.stack([np.stack([entry(f, w, 1) for w in cols], axis=-1) for f in forms], axis=1)
        KK = C.transpose(0, 2, 1) @ D
        K = KK[0]
        return K if _near(KK, K) else None

    def _length(self, a: list[NodeBound], ids=None) -> tuple[Grad, float, str]:
        # d_j |u| = sum_i w_i d_j u_i with |w| <= 1, so |d_j |u|| <= |(d_j u_i)_i| (Cauchy-Schwarz)
        grad = tuple(_sym(math.hypot(*(x.grad[j].mag for x in a))) for j in range(3))
        frob = math.hypot(*(x.struct for x in a))
        exact = all(g.lo == g.hi for x in a for g in x.grad)
        if exact:
            J = np.array([[g.lo for g in x.grad] for x in a])
            spectral = _spectral(J)
            rule = "length of a linear map of p: its spectral norm"
        else:
            M = np.array([[g.mag for g in x.grad] for x in a])
            spectral = _spectral(M) if np.all(np.isfinite(M)) else INF
            rule = "length: the spectral norm of the Jacobian's bounds"
        if frob < spectral:
            rule = "length: sqrt of the sum of the components' squared bounds"
        best = min(frob, spectral)
        supports = [frozenset(j for j in range(3) if x.grad[j].mag > 0) for x in a]
        if all(not (supports[i] & supports[k]) for i in range(len(a)) for k in range(i)):
            # components that vary along disjoint sets of axes have orthogonal gradients: the
            # Jacobian's norm is the largest of theirs (the torus: length(p.xz) - R and p.y)
            disjoint = max(x.bound for x in a)
            if disjoint < best:
                best, rule = disjoint, "length of components varying along disjoint axes: the largest bound"
        if ids is not None:
            joint, why = self._joint(ids)
            if joint < best:
                best, rule = joint, why
        return grad, best, rule  # type: ignore[return-value]


_FOLD_DTYPE = {Ty.F: np.float64, Ty.I: np.int32, Ty.U: np.uint32, Ty.B: np.bool_}


def _near(a: np.ndarray, b: np.ndarray, tol: float = 1e-12) -> bool:
    """Every |a - b| <= tol, for finite arrays (numpy.allclose with rtol 0, without its overhead);
    False where a NaN arises."""
    return bool(np.max(np.abs(a - b)) <= tol)


def _fold_point(n: Node, values: list[float], arg_types: list[Ty]) -> float | None:
    """The value of an integer or bool node whose operands each hold one value, by the reference
    evaluator's own op (so wrapping, shifts and casts are the language's); None where it does not
    give one number."""
    from ..evaluate import apply_op

    try:
        a = [np.array([v], dtype=_FOLD_DTYPE[t]) for v, t in zip(values, arg_types)]
        with np.errstate(all="ignore"):
            out = float(np.asarray(apply_op(n, a, arg_types, np.float64))[0])
    except (KeyError, ValueError, TypeError, OverflowError, ZeroDivisionError):
        return None
    return out if math.isfinite(out) else None


# --- min(c, X): the slope of X only where X < c -------------------------------------------------------
# min(c, X) with c constant in p equals c wherever X >= c, so its slope is X's only on the points where
# X < c (max(c, X): where X > c). The ranges of X's parts are narrowed to that condition by one backward
# sweep (a sum's operand by the other's range, a square's root by the square's bound, a product's
# factor by a constant factor, or by the other factor's least value when both are non-negative), and
# the rules of sums and products are applied again with the narrowed ranges, down to the parts below
# which nothing narrows ("leaves"), whose own (refined) bounds hold everywhere. A product of two
# non-negative varying factors that only the condition bounds jointly (w nu < eps) is split into cases:
# geometric pieces of one factor, each of which bounds the other; a sum of two non-negative parts
# under a min (nu1 + w nu3 < eps), into pieces of one summand, each of which leaves the other the
# rest of c. The bound is the largest over the cases. The structure (which parts, which leaves, which
# factor and summand are split) is found at the values analysed and then fixed: the generated code
# (sdflang.bounds, backends/bound.py) repeats the same sweep and rules at the params it is given.
_COND_STRUCT = {Op.ADD, Op.SUB, Op.NEG, Op.MUL, Op.DIV}  # the ops the rules above go through


@dataclass(frozen=True)
class CondStructure:
    """What conditioned_eval needs beyond the ranges: the node whose condition is taken (``node``,
    a min or max), its varying operand ``x`` and constant operand ``const``, the parts above the
    leaves in id order (``struct``, x last), the ``leaves``, the factor split into cases, and the
    summand of x split into cases (x = a + b, both >= 0, under a min)."""

    node: int
    x: int
    const: int
    struct: tuple[int, ...]
    leaves: tuple[int, ...]
    split: int | None
    sum_split: int | None = None


def _float_mul(alo, ahi, blo, bhi):
    r = Interval(alo, ahi) * Interval(blo, bhi)
    return r.lo, r.hi


class _FloatEnds:
    """The elementwise ops of _narrow_v on floats (one case: Python's floats are 10x faster than
    numpy's scalars)."""

    maximum, minimum, sqrt, mul = max, min, math.sqrt, staticmethod(_float_mul)

    @staticmethod
    def where(c, a, b):
        return a if c else b


class _ArrayEnds:
    """The elementwise ops of _narrow_v on arrays of cases."""

    maximum, minimum, sqrt, where = np.maximum, np.minimum, np.sqrt, np.where

    @staticmethod
    def mul(alo, ahi, blo, bhi):
        return _v_mul(alo, ahi, blo, bhi)


def _narrow_v(graph: Graph, rng: dict[int, Interval], order, inside: set[int], tgt: dict, n: int):
    """:func:`_narrow` for ``n`` cases at once: ``tgt`` maps nodes to (lo, hi) arrays of n (or to
    Intervals, the same in every case). Returns the targets as (lo, hi) pairs of arrays of n (or of
    floats, where the same in every case) and a mask of the cases whose targets can all be met (the
    other cases' values are left as they fell). n = 0: one case, in floats, and a bool."""
    tgt = {a: (r.lo, r.hi) if isinstance(r, Interval) else r for a, r in tgt.items()}
    ok = np.ones(n, dtype=bool) if n else True
    E = _ArrayEnds if n else _FloatEnds

    def cur(a: int):  # (ends the same in every case stay floats: numpy broadcasts them)
        if a in tgt:
            return tgt[a]
        r = rng[a]
        return r.lo, r.hi

    def put(a: int, lo, hi, where=None) -> None:
        nonlocal ok
        if a not in inside:
            return
        c = cur(a)
        mlo, mhi = E.maximum(c[0], lo), E.minimum(c[1], hi)
        if where is not None:
            mlo, mhi = E.where(where, mlo, c[0]), E.where(where, mhi, c[1])
        tgt[a] = (mlo, mhi)
        ok &= mlo <= mhi

    def add(alo, ahi, blo, bhi):
        lo, hi = alo + blo, ahi + bhi
        return E.where(lo != lo, -INF, lo), E.where(hi != hi, INF, hi)  # inf - inf: unbounded

    with np.errstate(all="ignore"):
        for y in reversed(order):
            c, r = cur(y), rng[y]
            tlo, thi = E.maximum(c[0], r.lo), E.minimum(c[1], r.hi)
            ok &= tlo <= thi
            a = graph.nodes[y].args
            op = graph.nodes[y].op
            if op is Op.ADD:
                b = cur(a[1])
                put(a[0], *add(tlo, thi, -b[1], -b[0]))
                b = cur(a[0])
                put(a[1], *add(tlo, thi, -b[1], -b[0]))
            elif op is Op.SUB:
                b = cur(a[1])
                put(a[0], *add(tlo, thi, b[0], b[1]))
                b = cur(a[0])
                put(a[1], *add(b[0], b[1], -thi, -tlo))
            elif op is Op.NEG:
                put(a[0], -thi, -tlo)
            elif op is Op.MUL and a[0] == a[1]:
                ok &= thi >= 0.0
                s = E.sqrt(E.maximum(thi, 0.0))
                put(a[0], -s, s)
            elif op is Op.MUL:
                for i in (0, 1):
                    o = a[i]
                    if a[1 - i] not in inside:
                        k = rng[a[1 - i]]
                        if not k.contains(0.0):
                            put(o, *E.mul(tlo, thi, 1.0 / k.hi, 1.0 / k.lo))
                    else:
                        k = cur(a[1 - i])
                        m = (k[0] > 0.0) & (cur(o)[0] >= 0.0) & (thi < INF)
                        put(o, 0.0, thi / E.where(m, k[0], 1.0), where=m)
            elif op is Op.DIV and a[1] not in inside and not rng[a[1]].contains(0.0):
                k = rng[a[1]]
                put(a[0], *E.mul(tlo, thi, k.lo, k.hi))
    return tgt, ok


def _narrow(graph: Graph, rng: dict[int, Interval], order, inside: set[int],
            tgt: dict[int, Interval]) -> dict[int, Interval] | None:
    """One backward sweep over ``order`` (id order, swept from its end): the ranges the targets imply
    for the nodes of ``inside`` (the varying ones) below them, each within its range; None when a
    target cannot be met (no point satisfies the condition). (:func:`_narrow_v` for one case.)"""
    t, ok = _narrow_v(graph, rng, order, inside, tgt, 0)
    return {a: Interval(*v) for a, v in t.items()} if ok else None


def cond_target(graph: Graph, st: CondStructure, rng: dict[int, Interval]) -> Interval:
    """The condition on x: at most sup c under a min, at least inf c under a max (within x's range)."""
    c = rng[st.const]
    lim = Interval(-INF, c.hi) if graph.nodes[st.node].op is Op.MIN else Interval(c.lo, INF)
    return _meet(rng[st.x], lim)


def cond_pieces(hi: float) -> list[tuple[float, float]]:
    """The cases of a split factor with values in [0, hi]: [0, hi r^-(K-1)], then geometric pieces of
    ratio r = _COND_RATIO up to hi (the last ends at hi itself)."""
    edges = [0.0] + [hi * _COND_RATIO ** -k for k in range(_COND_PIECES - 1, 0, -1)] + [hi]
    return list(zip(edges, edges[1:]))


def sum_edges(hi: float) -> np.ndarray:
    """The edges of a split summand's cases over [0, hi]: hi sin^2(theta) at theta = 2 atan(j / K),
    j = 0 .. K (K = _SUM_PIECES), in rationals, 4 t^2 / (1 + t^2)^2 with t = j / K, so every backend
    computes the same edges with + * / alone; the last is hi itself. (Two summands whose slopes grow
    as the square roots of their values, a and c - a, add up to at most the hypotenuse of their
    largest slopes: the pieces of the quarter circle find it.)"""
    t = np.arange(_SUM_PIECES + 1, dtype=np.float64) / float(_SUM_PIECES)
    q = 1.0 + t * t
    e = hi * (4.0 * (t * t) / (q * q))
    e[-1] = hi
    return e


def cond_fractions() -> np.ndarray:
    """cond_pieces' edges over [0, 1] (times hi: the edges over [0, hi])."""
    K = _COND_PIECES
    return np.array([0.0] + [_COND_RATIO ** -k for k in range(K - 1, 0, -1)] + [1.0])


def _rows(t: dict, n: int, take) -> dict:
    """The cases ``take`` (an index array) of targets of n cases."""
    return {a: (np.broadcast_to(v[0], (n,))[take], np.broadcast_to(v[1], (n,))[take]) for a, v in t.items()}


def conditioned_eval(graph: Graph, st: CondStructure, rng: dict[int, Interval], leaf_bounds: dict[int, float],
                     plain: dict[int, float]) -> tuple[float, int]:
    """The bound of the structure at these ranges (of every node under st.node), with the leaves'
    bounds, and ``plain``, a bound of each part over all points (each part's bound is the smaller);
    and the number of cases whose condition can hold. The cases: the pieces of the split summand
    (sum_edges), each cut into the pieces of the split factor (cond_pieces), all narrowed at once."""
    order = list(st.struct)
    inside = set(st.struct) | set(st.leaves)
    rng = dict(rng)
    for y in order:  # the parts' ranges again from their operands' (a square is not a product of two)
        yn = graph.nodes[y]
        ra = [rng[z] for z in yn.args]
        if yn.op is Op.ADD:
            v = ra[0] + ra[1]
        elif yn.op is Op.SUB:
            v = ra[0] - ra[1]
        elif yn.op is Op.NEG:
            v = -ra[0]
        elif yn.op is Op.MUL:
            v = square(ra[0]) if yn.args[0] == yn.args[1] else ra[0] * ra[1]
        else:
            v = ra[0] / ra[1]
        m = _meet(rng[y], v)
        rng[y] = m if m.lo <= m.hi else rng[y]

    def span(t: dict, a: int, n: int):
        lo, hi = t[a] if a in t else (rng[a].lo, rng[a].hi)
        return np.broadcast_to(lo, (n,)), np.broadcast_to(hi, (n,))

    cases, ok = _narrow_v(graph, rng, order, inside, {st.x: cond_target(graph, st, rng)}, 1)
    n = 1
    if ok[0] and st.sum_split is not None:
        lo, hi = (float(v[0]) for v in span(cases, st.sum_split, 1))
        if 0.0 <= lo and hi < INF:
            e = sum_edges(hi)
            n = len(e) - 1
            start = _rows(cases, 1, np.zeros(n, dtype=np.intp))
            start[st.sum_split] = (np.maximum(lo, e[:-1]), np.minimum(hi, e[1:]))
            cases, ok = _narrow_v(graph, rng, order, inside, start, n)
    keep = np.flatnonzero(ok)
    cases, n = _rows(cases, n, keep), len(keep)
    if n and st.split is not None:
        blo, bhi = span(cases, st.split, n)
        whole = np.flatnonzero(~((0.0 <= bhi) & (bhi < INF) & (blo >= 0.0)))  # (no cases: not a factor >= 0 here)
        cut = np.flatnonzero((0.0 <= bhi) & (bhi < INF) & (blo >= 0.0))
        f = cond_fractions()
        k = len(f) - 1
        start = _rows(cases, n, np.repeat(cut, k))
        h = np.repeat(bhi[cut], k)
        start[st.split] = (np.maximum(np.repeat(blo[cut], k), h * np.tile(f[:-1], len(cut))),
                           np.minimum(h, h * np.tile(f[1:], len(cut))))
        if len(cut):
            last = np.arange(k - 1, k * len(cut), k)
            start[st.split][1][last] = h[last]  # (the last piece ends at hi itself)
        pieces, ok = _narrow_v(graph, rng, order, inside, start, len(cut) * k)
        keep = np.flatnonzero(ok)
        rest = _rows(cases, n, whole)
        pieces = _rows(pieces, len(cut) * k, keep)
        cases = {a: (np.concatenate([span(rest, a, len(whole))[0], span(pieces, a, len(keep))[0]]),
                     np.concatenate([span(rest, a, len(whole))[1], span(pieces, a, len(keep))[1]]))
                 for a in set(rest) | set(pieces)}
        n = len(whole) + len(keep)
    if n == 0:
        return 0.0, 0
    L: dict = {a: np.full(n, leaf_bounds[a]) for a in st.leaves}
    zero = np.zeros(n)

    def r(z: int):
        lo, hi = span(cases, z, n)
        return np.maximum(lo, rng[z].lo), np.minimum(hi, rng[z].hi)

    def lz(z: int):
        return L[z] if z in inside else zero

    def mag(z: int):
        lo, hi = r(z)
        return np.maximum(np.abs(lo), np.abs(hi))

    def prod(m, b):  # _prod: 0 times anything is 0
        with np.errstate(invalid="ignore", over="ignore"):
            return np.where((m == 0.0) | (b == 0.0), 0.0, m * b)

    def total(a, b):  # _sum_bound: inf - inf is inf
        s = a + b
        return np.where(s != s, INF, s)

    for y in order:
        yn = graph.nodes[y]
        a = yn.args
        if yn.op in (Op.ADD, Op.SUB):
            v = total(lz(a[0]), lz(a[1]))
        elif yn.op is Op.NEG:
            v = lz(a[0])
        elif yn.op is Op.MUL and a[0] == a[1]:
            v = prod(2.0 * mag(a[0]), lz(a[0]))
        elif yn.op is Op.MUL:
            v = total(prod(mag(a[1]), lz(a[0])), prod(mag(a[0]), lz(a[1])))
        else:  # a quotient by a constant
            lo, hi = r(a[1])
            mig = np.where((lo <= 0.0) & (hi >= 0.0), 0.0, np.minimum(np.abs(lo), np.abs(hi)))
            with np.errstate(divide="ignore", invalid="ignore"):
                v = np.where(mig == 0.0, INF, lz(a[0]) / np.where(mig == 0.0, 1.0, mig))
        L[y] = np.minimum(v, plain[y])
    return max(0.0, float(L[st.x].max())), n


def conditioned_operand(graph: Graph, nodes: dict[int, NodeBound], nid: int) -> tuple[int, int] | None:
    """For min(c, X) or max(c, X) with c constant in p and X varying: (X, c); None otherwise."""
    n = graph.nodes[nid]
    if n.op not in (Op.MIN, Op.MAX) or n.ty is not Ty.F or n.args[0] == n.args[1]:
        return None
    free = [a for a in n.args if _gradient_free(nodes[a])]
    if len(free) != 1 or _is_zero(nodes[n.args[1] if free[0] == n.args[0] else n.args[0]].grad):
        return None
    return (n.args[1] if free[0] == n.args[0] else n.args[0]), free[0]


def _varying_nodes(graph: Graph, nodes: dict[int, NodeBound], x: int) -> list[int] | None:
    """The nodes that vary with p from x down, in id order (x last), or None when there are too many
    or one is not a plain float operation."""
    seen: set[int] = set()
    todo = [x]
    while todo:
        y = todo.pop()
        if y in seen or _gradient_free(nodes[y]):
            continue
        yn = graph.nodes[y]
        if yn.ty is not Ty.F or graph.reductions_of(y) or yn.op in (Op.REDUCE, Op.CELL) or len(seen) >= _COND_NODES:
            return None
        seen.add(y)
        todo.extend(yn.args)
    return sorted(seen)


def conditioned_structure(graph: Graph, nodes: dict[int, NodeBound], nid: int) -> CondStructure | None:
    """The structure of a min / max node's condition (see above), found at these nodes' ranges: a
    sweep over all of X's varying parts; the product nearest X whose factors it leaves unbounded
    (both from 0) gives the split factor; the products with a factor that some case narrows, and the
    sums and constant factors above them, are the parts; their other operands are the leaves. None
    when the node is not such a min / max, or nothing narrows."""
    ops = conditioned_operand(graph, nodes, nid)
    if ops is None:
        return None
    x, const = ops
    sub = _varying_nodes(graph, nodes, x)
    if sub is None or graph.nodes[x].op not in _COND_STRUCT:
        return None
    rng = {i: nodes[i].range for i in graph.reachable([nid])}
    inside = set(sub)
    trial = CondStructure(nid, x, const, tuple(sub), (), None)
    target = cond_target(graph, trial, rng)
    if target == rng[x]:
        return None
    first = _narrow(graph, rng, sub, inside, {x: target})
    if first is None:
        return CondStructure(nid, x, const, (x,), (), None)  # never holds: the min is its constant
    split = None
    for y in reversed(sub):
        yn = graph.nodes[y]
        if yn.op is Op.MUL and yn.args[0] != yn.args[1] and all(a in inside for a in yn.args):
            r = [first.get(a, rng[a]) for a in yn.args]
            if first.get(y, rng[y]).hi < INF and all(q.lo == 0.0 and 0.0 < q.hi < INF for q in r):
                split = yn.args[0]
                break
    # a sum of two non-negative parts under a min: one summand is split into cases (sum_edges), the
    # one without the split factor (the other's bound is then c less that piece's least value)
    sum_split = None
    xn = graph.nodes[x]
    if xn.op is Op.ADD and graph.nodes[nid].op is Op.MIN and xn.args[0] != xn.args[1] and all(a in inside for a in xn.args):
        r = [first.get(a, rng[a]) for a in xn.args]
        if all(q.lo >= 0.0 and q.hi < INF for q in r):
            sum_split = next((a for a in xn.args if split is None or split not in graph.reachable([a])), None)
    narrowed = {y for y, t in first.items() if t != rng[y]}
    if sum_split is not None:  # (what a middle piece narrows)
        t = _narrow(graph, rng, sub, inside, {**first, sum_split: Interval(0.0, 0.5 * first.get(sum_split, rng[sum_split]).hi)})
        if t is not None:
            narrowed |= {y for y, v in t.items() if v != rng[y]}
    if split is not None:  # (what the first, the middle and the last case narrow: the others are alike)
        pieces = cond_pieces(first.get(split, rng[split]).hi)
        for lo, hi in (pieces[0], pieces[len(pieces) // 2], pieces[-1]):
            t = _narrow(graph, rng, sub, inside, {**first, split: Interval(lo, hi)})
            if t is not None:
                narrowed |= {y for y, v in t.items() if v != rng[y]}
    # only the product rule uses ranges: the products with a narrowed factor, and what is above them
    below: set[int] = set()
    for y in sub:
        yn = graph.nodes[y]
        if yn.op is Op.MUL and any(a in narrowed for a in yn.args) or (
                yn.op in _COND_STRUCT and not (yn.op is Op.DIV and yn.args[1] in inside)
                and any(a in below for a in yn.args)):
            below.add(y)
    struct, todo = set(), [x]
    while todo:
        y = todo.pop()
        if y in struct or y not in below:
            continue
        struct.add(y)
        todo.extend(a for a in graph.nodes[y].args if a in inside)
    if x not in struct:
        return None
    leaves = sorted({a for y in struct for a in graph.nodes[y].args if a in inside and a not in struct})
    return CondStructure(nid, x, const, tuple(sorted(struct)), tuple(leaves),
                         split if split in struct or split in leaves else None,
                         sum_split if sum_split in struct or sum_split in leaves else None)


def conditioned_norm(graph: Graph, nodes: dict[int, NodeBound], nid: int, leaf) -> tuple[float, int, str] | None:
    """The static rule for a min / max node: its structure, each leaf bounded by ``leaf(node, k)``
    (the refined bound over all points, with 1 / k of the budget for each of the k leaves), and
    conditioned_eval at the nodes' ranges; (bound, cases, what the cases are), or None where it
    does not apply."""
    st = conditioned_structure(graph, nodes, nid)
    if st is None or not all(math.isfinite(nodes[a].bound) for a in st.leaves):
        return None  # (an unbounded part: its refinement over the angles cannot bound it either)
    bounds = {a: min(leaf(a, len(st.leaves)), nodes[a].bound) for a in st.leaves}
    rng = {i: nodes[i].range for i in graph.reachable([nid])}
    first = _narrow(graph, rng, list(st.struct), set(st.struct) | set(st.leaves),
                    {st.x: cond_target(graph, st, rng)}) or {}
    for a in st.leaves:  # a trigonometric sum's range over its angles (the gyroid's: 1.5, not 3)
        if first.get(a, rng[a]) != rng[a]:
            continue  # the condition itself bounds it (every case narrows it at least this far)
        angles = select_angles(graph, a, nodes)
        if angles and len(angles) <= 3:
            m = refine_range(graph, a, nodes, angles)
            r = _meet(rng[a], Interval(-m, m)) if m is not None else rng[a]
            rng[a] = r if r.lo <= r.hi else rng[a]
    bound, cases = conditioned_eval(graph, st, rng, bounds, {y: nodes[y].bound for y in st.struct})
    kinds = [k for k, on in (("pieces of one summand", st.sum_split is not None),
                             ("pieces of one factor", st.split is not None)) if on]
    return bound, cases, (" (" + ", each cut into ".join(kinds) + ")") if kinds else ""


def _sum_bound(a: float, b: float) -> float:
    s = a + b
    return INF if math.isnan(s) else s


_SPECTRAL: dict[tuple, float] = {}  # _spectral's answers by matrix (the same Jacobians recur across boxes)


def clear_caches() -> None:
    """Forget what analyses remember across programs (subdivisions, spectral norms, orbit
    representatives, orthogonality checks), to time one cold."""
    _SUBDIVIDED.clear()
    _SPECTRAL.clear()
    _REPRESENTATIVES.clear()
    _ORTHOGONAL.clear()


def _spectral(M: np.ndarray) -> float:
    """The spectral norm (largest singular value) of a small finite matrix: numpy.linalg.norm(M, 2)'s
    value, from the same LAPACK routine without its wrapper (twice as fast for 3x3)."""
    key = (M.shape, M.dtype.str, M.tobytes())
    hit = _SPECTRAL.get(key)
    if hit is None:
        if len(_SPECTRAL) >= _SUBDIVIDED_MAX:
            _SPECTRAL.clear()
        hit = _SPECTRAL[key] = float(np.linalg.svd(M, compute_uv=False)[0])
    return hit


def _prod(m: float, L: float) -> float:
    return 0.0 if m == 0.0 or L == 0.0 else m * L


def param_intervals(program, values: dict | None, use_ranges: bool) -> dict[str, tuple[Interval, ...]]:
    """Each param as intervals: its value (default or given), or its declared range."""
    out = {}
    flat = program.param_values(values)
    for p in program.params:
        if use_ranges and p.lo is not None:
            out[p.name] = tuple(Interval(lo, hi) for lo, hi in zip(p.lo, p.hi))
        else:
            out[p.name] = tuple(Interval.point(v) for v in flat[p.name])
    return out


def analyze(program, entry: str | None = None, params: dict | None = None, over_ranges: bool = False) -> Bound:
    """The Lipschitz bound of an entry at given param values (default: the defaults), or valid
    for every param value in the declared ranges (over_ranges=True; unranged params use their
    value)."""
    return analyze_box(program, entry, param_intervals(program, params, over_ranges))


def analyze_box(program, entry: str | None, intervals: dict[str, tuple[Interval, ...]],
                sum_pieces: bool = True) -> Bound:
    """The Lipschitz bound of an entry valid for every param value in the given intervals (one
    per component of each param)."""
    e = program.entry(entry)
    a = _Analysis(program.graph, intervals, sum_pieces)
    a.run(e.root)
    top = a.nodes[e.root]
    grad_bound, struct = top.grad_bound, top.struct
    if program.graph.nodes[e.root].ty is Ty.F and not top.jumps:
        joint, why = a._joint([e.root])  # a component of a rotated vector (a row of an orthogonal matrix)
        if joint < struct and why.startswith("length of a rotation"):
            struct = top.struct = joint
            top.rule = why.replace("length of a rotation", "a component of a rotation")
    bound = Bound(None, grad_bound, struct, nodes=a.nodes, graph=program.graph, root=e.root, work=a.work)
    if top.jumps:
        origin = min(top.jumps, key=lambda j: (j not in a.escapes, program.graph.nodes[j].op is Op.CELL,
                                               _pos(program.graph, j), j))
        bound.reason_span = program.graph.spans[origin]
        if origin in a.escapes:
            box = a.escapes[origin]
            if box is None:
                bound.reason = ("cannot show that each cell's particle stays inside its cell, which the clamp of a "
                                "min reduction needs to be continuous: write the body as length(c.cell + u - x) - r "
                                "with u and r constant in the cell (and divide or offset outside the reduction)")
            else:
                shown = ", ".join(f"[{b.lo:.4g}, {b.hi:.4g}]" for b in box)
                bound.reason = (f"the particles of this min reduction may reach outside their cells (their extent "
                                f"relative to the cell is {shown}; it must lie within [0, 1] on every axis), so the "
                                "field can jump where the neighbourhood changes")
        elif program.graph.nodes[origin].op is Op.CELL:
            kind = a.kinds.get(program.graph.nodes[origin].attr[0], "max")
            if kind == "sum":
                size = program.graph.nodes[origin].attr[1]
                window = "[-0.5, 1.5]" if size == 2 else "[-1, 2]"
                bound.reason = ("a sum reduction jumps where its neighbourhood changes unless its body is zero for "
                                f"every cell whose relative position centre - c.cell leaves {window} on some axis; "
                                "cannot show that here: multiply the body by a compact window such as "
                                "max(1 - abs(x - c.cell), 0) or max(1 - length(d) / R, 0) (spec/language.md, Sec. 7)")
            else:
                bound.reason = (f"a {kind} reduction jumps where its neighbourhood changes "
                                "(only min reductions are clamped to their reach)")
        elif program.graph.nodes[origin].op is Op.ATAN2:
            bound.reason = "atan2 jumps by 2 pi across its branch cut (y = 0 with x < 0), which this field crosses"
        else:
            what = _JUMP_WHY.get(program.graph.nodes[origin].op, program.graph.nodes[origin].op.value)
            bound.reason = f"{what} of a value that varies with the point makes the field jump"
        return bound
    notes: list = []
    with np.errstate(all="ignore"):  # (huge values overflow in the searches: they check finiteness themselves)
        refined = refine_tree(program.graph, e.root, a.nodes, notes=notes)
    if refined is not None and refined < grad_bound:
        grad_bound = bound.gradient_bound = refined
        bound.refinements = notes
    best = min(grad_bound, struct)
    if not math.isfinite(best):
        worst = [i for i, nb in a.nodes.items() if not math.isfinite(nb.bound)]
        origin = min(worst, key=lambda j: (j,))
        bound.reason_span = program.graph.spans[origin]
        bound.reason = f"unbounded: {a.nodes[origin].rule}"
        return bound
    bound.lipschitz = best * (1.0 + INFLATE)
    return bound


def _pos(g: Graph, nid: int) -> int:
    s = g.spans[nid]
    return s.start if s is not None else 1 << 60


def explain(b: Bound) -> str:
    """One line per source expression (the outermost node of each span), in source order."""
    g = b.graph
    best: dict[tuple, int] = {}
    for nid in b.nodes:
        span = g.spans[nid]
        if span is None or g.nodes[nid].ty is not Ty.F or g.nodes[nid].op in (Op.CONST, Op.PARAM):
            continue
        key = (span.source.path, span.start, span.end)
        best[key] = max(best.get(key, -1), nid)
    lines: list[str] = []
    for key in sorted(best, key=lambda k: (k[0], k[1], -k[2])):
        nid = best[key]
        nb = b.nodes[nid]
        span = g.spans[nid]
        text = " ".join(span.source.text[span.start:span.end].split())
        if len(text) > 60:
            text = text[:57] + "..."
        bound = f"{nb.bound:.6g}" if math.isfinite(nb.bound) else "unbounded"
        if nb.jumps:
            cells_only = all(g.nodes[j].op is Op.CELL for j in nb.jumps)
            bound = f"{bound} within each cell" if cells_only else "jumps"
        line = (f"{span.source.path}:{span.line}:{span.column}: L <= {bound}  [{nb.rule}; gradient "
                f"{nb.grad_bound:.6g}, rules {nb.struct:.6g}]  `{text}`")
        if not lines or lines[-1] != line:  # a block and its result expression can print alike
            lines.append(line)
    for nid, value, how in b.refinements:
        span = g.spans[nid]
        where = f"{span.source.path}:{span.line}:{span.column}: " if span is not None else ""
        label = "refinement" if how == RIDGE_HOW or how.startswith(COND_HOW.split("{")[0]) else "angle refinement"
        lines.append(f"{where}{label}: |grad| <= {value:.6g} {how} (the rules above gave "
                     f"{b.nodes[nid].grad_bound:.6g})")
    if b.lipschitz is not None:
        lines.append(f"bound: {b.lipschitz:.9g} (gradient intervals {b.gradient_bound:.9g}, structural rules "
                     f"{b.structural_bound:.9g}: the smaller, inflated by {INFLATE:g} for rounding)")
    else:
        lines.append(f"no bound: {b.reason}")
    return "\n".join(lines)


# --- refinement over the angles of periodic terms -------------------------------------------------
# Intervals lose the correlation between the factors of sums of trigonometric products such as
# the gyroid's sin(a) cos(b) + sin(b) cos(c) + sin(c) cos(a). When every sin/cos takes an angle
# that is linear in p (so its range is the whole line), f's gradient depends on p only through
# those few angles (mod 2 pi) and through linear terms. Treating the angles as independent and
# covering [0, 2 pi)^m with a grid of small boxes, evaluated all at once with numpy, bounds the
# gradient over each box far more tightly; the maximum over the boxes is still a sound bound
# (independence only enlarges the set of angle combinations considered).
_REFINABLE = {Op.CONST, Op.PARAM, Op.POINT, Op.ADD, Op.SUB, Op.MUL, Op.NEG, Op.DIV, Op.SIN, Op.COS,
              Op.MIN, Op.MAX, Op.ABS, Op.LENGTH}
MAX_BOXES = 5832  # 18^3: tight enough for the TPMS (<= 1.5x), within the 20 ms budget
WORK_NODES = 27  # entries (or branches together) larger than this get proportionally fewer boxes
TREE_DEPTH = 200  # min/max nesting refined branch by branch (deeper chains keep their plain bounds)
SPLIT_DEPTH = 3  # sums split into separately refined operands, at most this many levels deep
SPLIT_HOW = "as the sum of its two operands' refined bounds, by the triangle inequality"  # (--explain)
COND_HOW = ("where its varying operand is {what} {c:.6g} (elsewhere the constant is taken): by the rules of "
            "sums and products with its parts' ranges narrowed to that, and their own refined bounds and ranges, "
            "over {cases} cases")
SPLIT_ANGLES = 12  # the most angles of a sum that is split (larger sums rarely gain and cost time)
SAME_HOW = ("as the same function of its angles as the one searched at {at}, whose angles' gradients it "
            "maps by an isometry (their Gram matrices agree): the same bound")


def _v_mul(alo, ahi, blo, bhi):
    """Interval products, elementwise; 0 * inf is 0 (the only NaN a product of ends can give)."""
    with np.errstate(invalid="ignore", over="ignore"):
        p = np.stack(np.broadcast_arrays(alo * blo, alo * bhi, ahi * blo, ahi * bhi))
    p[np.isnan(p)] = 0.0
    return p.min(axis=0), p.max(axis=0)


def _v_sin(lo, hi):
    """The range of sin over [lo, hi] (widths below 2 pi), elementwise."""
    with np.errstate(invalid="ignore"):
        a, b = np.sin(lo), np.sin(hi)
    out_lo, out_hi = np.minimum(a, b), np.maximum(a, b)
    with np.errstate(invalid="ignore", over="ignore"):
        has_max = np.floor((hi - math.pi / 2) / TWO_PI_) >= np.ceil((lo - math.pi / 2) / TWO_PI_)
        has_min = np.floor((hi + math.pi / 2) / TWO_PI_) >= np.ceil((lo + math.pi / 2) / TWO_PI_)
        wide = ~(hi - lo < TWO_PI_)  # also infinite or NaN ends
    has_max, has_min = has_max | wide, has_min | wide
    out_hi = np.where(has_max, 1.0, np.minimum(1.0, out_hi + 1e-15))
    out_lo = np.where(has_min, -1.0, np.maximum(-1.0, out_lo - 1e-15))
    return out_lo, out_hi


TWO_PI_ = 2.0 * math.pi
HALF_PI_ = 0.5 * math.pi


def _v_sincos(lo, hi):
    """The ranges of sin and of cos over [lo, hi], elementwise, from one classification of the
    quarter points j pi / 2 inside (sin peaks at j = 1 mod 4 and dips at 3, cos at 0 and 2),
    widened by 1e-15 like :func:`_v_sin`; widths of 2 pi or more (or NaN) give [-1, 1]."""
    if lo is hi:  # points: no classification (an extremum at a point is its value)
        x = np.asarray(lo, dtype=np.float64)
        sn, cs = np.sin(x), np.cos(x)
        return ((np.maximum(-1.0, sn - 1e-15), np.minimum(1.0, sn + 1e-15)),
                (np.maximum(-1.0, cs - 1e-15), np.minimum(1.0, cs + 1e-15)))
    lo, hi = np.asarray(lo, dtype=np.float64), np.asarray(hi, dtype=np.float64)
    sa, sb, ca, cb = np.sin(lo), np.sin(hi), np.cos(lo), np.cos(hi)
    q0 = np.ceil(lo * (1.0 / HALF_PI_))
    span = np.floor(hi * (1.0 / HALF_PI_)) - q0  # quarter points inside, minus one
    wide = ~(span < 3.0)  # all four residues inside (also infinite or NaN ends)
    first = q0.astype(np.int64) & 3  # garbage where wide (never read there)
    # has[r]: a point j = r mod 4 inside (the four residues in one array)
    has = ((_RESIDUES[lo.ndim] - first) & 3) <= span
    has |= wide
    s_lo = np.where(has[3], -1.0, np.maximum(-1.0, np.minimum(sa, sb) - 1e-15))
    s_hi = np.where(has[1], 1.0, np.minimum(1.0, np.maximum(sa, sb) + 1e-15))
    c_lo = np.where(has[2], -1.0, np.maximum(-1.0, np.minimum(ca, cb) - 1e-15))
    c_hi = np.where(has[0], 1.0, np.minimum(1.0, np.maximum(ca, cb) + 1e-15))
    return (s_lo, s_hi), (c_lo, c_hi)


_RESIDUES = [np.arange(4).reshape((4,) + (1,) * k) for k in range(4)]  # 0..3 against arrays of k dimensions


def _v_sincos_quarter(lo, hi):
    """:func:`_v_sincos` for boxes that each lie within one quarter [j pi / 2, (j + 1) pi / 2] (the
    searches' boxes: halvings of a grid of 2 pi / s with s a multiple of 4): sin and cos are monotonic
    on each, so their ranges are those of the ends, widened alike. These are the full classification's
    values: a quarter point can only be an end, where the sine or cosine that peaks there evaluates to
    exactly +-1 in floats (tests/test_lipschitz.py checks both)."""
    sa, sb, ca, cb = np.sin(lo), np.sin(hi), np.cos(lo), np.cos(hi)
    return ((np.maximum(-1.0, np.minimum(sa, sb) - 1e-15), np.minimum(1.0, np.maximum(sa, sb) + 1e-15)),
            (np.maximum(-1.0, np.minimum(ca, cb) - 1e-15), np.minimum(1.0, np.maximum(ca, cb) + 1e-15)))


def select_angles(graph: Graph, root: int, nodes: dict[int, NodeBound]) -> list[int] | None:
    """The arguments of sin/cos whose range is the whole line (the angles the refinement boxes),
    or None when the entry uses an op the refinement does not model."""
    angles: list[int] = []
    seen: set[int] = set()
    stack = [root]
    while stack:  # depth first, stopping at the first op the refinement does not model
        i = stack.pop()
        if i in seen:
            continue
        seen.add(i)
        n = graph.nodes[i]
        if n.op not in _REFINABLE or (n.ty is not Ty.F):
            return None
        stack.extend(n.args)
    for i in sorted(seen):
        n = graph.nodes[i]
        if n.op in (Op.SIN, Op.COS) and math.isinf(nodes[n.args[0]].range.lo) and n.args[0] not in angles:
            angles.append(n.args[0])  # each point has one angle, in one box: sound for any gradient
    # n * a for an integer n and another angle a is not independent: sin(n a) and cos(n a)
    # depend on a mod 2 pi only, so they take their range from a's box (n times it)
    return [a for a in angles if multiple_of(graph, a) is None or multiple_of(graph, a)[1] not in angles]


def multiple_of(graph: Graph, nid: int) -> tuple[int, int] | None:
    """(n, a) when node nid is n * a (either order) for a nonzero integer constant n."""
    node = graph.nodes[nid]
    if node.op is not Op.MUL:
        return None
    for k, other in ((node.args[0], node.args[1]), (node.args[1], node.args[0])):
        c = graph.nodes[k]
        if c.op is Op.CONST and c.ty is Ty.F and float(c.attr).is_integer() and c.attr != 0 and abs(c.attr) <= 64:
            return int(c.attr), other
    return None


def angle_box(graph: Graph, nid: int, box: dict):
    """The box (lo, hi) of an angle node mod 2 pi, directly or as an integer multiple of a boxed
    angle; None when it is neither."""
    if nid in box:
        return box[nid]
    m = multiple_of(graph, nid)
    if m is None or m[1] not in box:
        return None
    n, (lo, hi) = m[0], box[m[1]]
    if lo is hi:  # points stay one array (see _v_sincos)
        x = n * lo
        return x, x
    return (n * lo, n * hi) if n > 0 else (n * hi, n * lo)


_MULTILINEAR_LEAVES = 10  # at most 2^10 corners


def _multilinear_range(graph: Graph, nodes: dict[int, NodeBound], terms: list[tuple[float, int]]) -> Interval | None:
    """The exact range of sum(sign * node) when it is multilinear in its leaves (the nodes below
    it that are not +, -, negation or products and do not hold a single value: params, the cell's
    random numbers, taken as independent over their ranges, which only widens): each leaf of
    degree at most one, so the extremes are at the corners of the leaves' box. None otherwise."""
    degree: dict[int, dict[int, int] | None] = {}
    leaves: dict[int, Interval] = {}

    def deg(i: int) -> dict[int, int] | None:
        if i in degree:
            return degree[i]
        n, r = graph.nodes[i], nodes[i].range
        out: dict[int, int] | None
        if not (math.isfinite(r.lo) and math.isfinite(r.hi)):
            out = None
        elif r.lo == r.hi:
            out = {}
        elif n.op in (Op.ADD, Op.SUB, Op.NEG, Op.MUL) and n.ty is Ty.F:
            parts = [deg(a) for a in n.args]
            if any(p is None for p in parts):
                out = None
            else:
                out = {}
                for p in parts:
                    for v, d in p.items():
                        out[v] = (out.get(v, 0) + d) if n.op is Op.MUL else max(out.get(v, 0), d)
                if any(d > 1 for d in out.values()):
                    out = None
        else:
            leaves[i] = r
            out = {i: 1}
        degree[i] = out
        return out

    if any(deg(t) is None for _, t in terms) or len(leaves) > _MULTILINEAR_LEAVES:
        return None
    order = sorted(leaves)
    lo, hi = math.inf, -math.inf

    def ev(i: int, value: dict[int, float]) -> float:
        if i in value:
            return value[i]
        n, r = graph.nodes[i], nodes[i].range
        if r.lo == r.hi:
            out = r.lo
        elif n.op is Op.NEG:
            out = -ev(n.args[0], value)
        elif n.op is Op.ADD:
            out = ev(n.args[0], value) + ev(n.args[1], value)
        elif n.op is Op.SUB:
            out = ev(n.args[0], value) - ev(n.args[1], value)
        else:
            out = ev(n.args[0], value) * ev(n.args[1], value)
        value[i] = out
        return out

    for corner in range(2 ** len(order)):
        value = {v: (leaves[v].hi if (corner >> k) & 1 else leaves[v].lo) for k, v in enumerate(order)}
        total = sum(sign * ev(t, value) for sign, t in terms)
        lo, hi = min(lo, total), max(hi, total)
    return Interval(lo, hi)


_NO_FORMS: dict = {}  # (never written)


def _value_key(nb: NodeBound) -> tuple:
    """What the rules read of a node's bound (not its rule's text, nor which jumps it has)."""
    return (nb.range, nb.grad, nb.struct, bool(nb.jumps))


def _shape_key(nb: NodeBound) -> tuple:
    """What the slope rules of a length read of a node below it (_length, _joint, _peel): its
    gradient and structural bound, and its range only where it is constant in p (a scaling's
    factor; whether a range is finite decides _cell_constant)."""
    if nb.struct == 0.0 and _is_zero(nb.grad):
        return (nb.grad, 0.0, nb.range, bool(nb.jumps))
    return (nb.grad, nb.struct, bool(nb.jumps))


def _gradient_free(nb: NodeBound) -> bool:
    return all(g.lo == 0.0 and g.hi == 0.0 for g in nb.grad) and not nb.jumps


def refine_tree(graph: Graph, root: int, nodes: dict[int, NodeBound], max_boxes: int = MAX_BOXES,
                notes: list | None = None) -> float | None:
    """The angle refinement applied branch by branch: |grad min(a, b)| and |grad max(a, b)| are at
    most the larger of |grad a| and |grad b| (almost everywhere, and the field is continuous),
    |grad |a||, |grad -a| and |grad (a + c)| are |grad a| for c constant in p, a select on a
    condition with one value is its branch, and a factor constant in p scales the bound; each branch then boxes its own (at most 4) angles, where the
    whole entry may have more. The smaller of this and the plain gradient bound of each node is
    kept. ``notes`` receives (node, bound, how) for each branch refined."""
    def strip(nid: int) -> tuple[int, float]:
        """The node under the maps that keep or scale the slope, and the scale (a loop: sums of
        thousands of constants must not recurse)."""
        scale = 1.0
        while True:
            n = graph.nodes[nid]
            if n.ty is not Ty.F:
                return nid, scale
            if n.op in (Op.NEG, Op.ABS):
                nid = n.args[0]
            elif n.op in (Op.ADD, Op.SUB, Op.MUL) and any(_gradient_free(nodes[x]) for x in n.args):
                k, other = n.args if _gradient_free(nodes[n.args[0]]) else n.args[::-1]
                if n.op is Op.MUL:
                    scale *= nodes[k].range.mag
                nid = other
            elif n.op is Op.DIV and _gradient_free(nodes[n.args[1]]) and nodes[n.args[1]].range.mig > 0:
                scale /= nodes[n.args[1]].range.mig
                nid = n.args[0]
            elif n.op is Op.SELECT and nodes[n.args[0]].range.lo == nodes[n.args[0]].range.hi:
                nid = n.args[1] if nodes[n.args[0]].range.lo != 0.0 else n.args[2]  # its branch
            else:
                return nid, scale

    def cores(start: int) -> list[int]:
        """The branches under the min/max tree (a loop with a visited set: the branches of a
        shared value are visited once, and long chains of min do not recurse)."""
        out, seen, todo = [], set(), [start]
        while todo:
            core, _ = strip(todo.pop())
            if core in seen:
                continue
            seen.add(core)
            n = graph.nodes[core]
            if n.op in (Op.MIN, Op.MAX) and n.ty is Ty.F:
                todo.extend(n.args)
            else:
                angles = select_angles(graph, core, nodes)
                if angles and len(angles) <= 6:
                    out.append(core)
        return out

    # The branches share a budget of box-nodes (boxes times the nodes evaluated per box), so the
    # cost stays that of one refinement of a gyroid-sized entry.
    work = max_boxes * WORK_NODES
    refined = sorted(cores(root))
    total = sum(len(graph.reachable([i])) for i in refined)
    share = max(1, min(max_boxes, work // max(1, total)))
    done: dict[int, tuple[float, float]] = {}  # core -> (its bound, the floor it was refined to)
    searched: dict = {}  # angle_structure key -> (the search's bound, its J, its node)

    def go(nid: int, floor: float, depth: int = 0, splits: int = 0, budget: int = share) -> float:
        # floor: a bound already known for a sibling under a max: refining below it gains nothing
        plain = nodes[nid].grad_bound
        core, scale = strip(nid)
        if scale == 0.0:  # times a constant zero
            return 0.0
        inner = floor / scale
        hit = done.get(core)
        if hit is not None and (hit[1] <= inner or hit[0] <= inner):  # refined at least this far
            out = hit[0]
        else:
            out = refine_core(core, inner, depth, splits, budget)
            done[core] = (out, inner)
        if core != nid:
            out = _prod(scale, out)
        return out if out < plain else plain

    def refine_core(core: int, inner: float, depth: int, splits: int, budget: int) -> float:
        n = graph.nodes[core]
        out = None
        if n.op in (Op.MIN, Op.MAX) and n.ty is Ty.F:
            # min(c, X): the slope of X only where X < c (the constant's is 0); where this applies,
            # X's refinement over all points is skipped (it only loses to it: porous_28d 806 vs 30)
            got = None if depth >= TREE_DEPTH else conditioned_norm(
                graph, nodes, core, lambda y, k: go(y, 0.0, depth + 1, splits, max(1, budget // k)))
            if got is not None:
                out = got[0]
                if notes is not None and out < nodes[core].grad_bound:
                    what = "<=" if n.op is Op.MIN else ">="
                    c = nodes[graph.nodes[core].args[0]]
                    c = c if _gradient_free(c) else nodes[graph.nodes[core].args[1]]
                    notes.append((core, out, COND_HOW.format(what=what, c=c.range.hi if n.op is Op.MIN else c.range.lo,
                                                             cases=got[1]) + got[2]))
            if out is None and depth < TREE_DEPTH:  # deeper min/max trees keep their plain bounds below here
                first, second = sorted(n.args, key=lambda x: -nodes[x].grad_bound)  # the looser first
                a = go(first, inner, depth + 1, splits, budget)
                out = max(a, go(second, max(inner, a), depth + 1, splits, budget))
        else:
            angles = select_angles(graph, core, nodes)
            how = ""
            mark = len(notes) if notes is not None else 0
            if angles and len(angles) <= 6:  # with many more angles than boxed ones it rarely pays
                boxed = _most_used(graph, core, angles)
                info: dict = {}
                shape = angle_structure(graph, core, nodes, boxed) if len(boxed) == len(angles) else None
                seen = searched.get(shape[0]) if shape is not None else None
                lam = gram_ratio(seen[1], shape[1]) if seen is not None else None
                if lam is not None:  # the same function of its angles, searched already
                    out = seen[0] * lam
                    sp = graph.spans[seen[2]]
                    how = SAME_HOW.format(at=f"{sp.source.path}:{sp.source.line_col(sp.start)[0]}" if sp else "above")
                else:
                    out = refine_symmetric(graph, core, nodes, boxed, max_boxes=budget, floor=inner, info=info)
                if out is not None and lam is None:
                    how = (f"by the gradient intervals over {info['boxes']} boxes of {len(boxed)} "
                           f"angle{'s' * (len(boxed) > 1)}, searched "
                           f"from the fundamental boxes of {info['symmetries']} symmetries of |grad|")
                    if shape is not None:
                        searched.setdefault(shape[0], (out, shape[1], core))
            if (out is None and angles and len(angles) <= SPLIT_ANGLES and n.op in (Op.ADD, Op.SUB)
                    and n.ty is Ty.F and splits < SPLIT_DEPTH):
                # |grad (a +- b)| <= |grad a| + |grad b|: each operand refined alone has fewer angles (a
                # symmetric search where the whole had too many, or too high a degree, for one). Where
                # this applies it beat the uniform grid of the whole in every example, so that is skipped.
                out = _sum_bound(go(n.args[0], 0.0, depth + 1, splits + 1, budget),
                                 go(n.args[1], 0.0, depth + 1, splits + 1, budget))
                how = SPLIT_HOW
            elif out is None and angles and len(angles) <= 6:
                out = refine_over_angles(graph, core, nodes, angles=boxed, max_boxes=budget)
                how = (f"by the gradient intervals over a grid of {box_side(len(boxed), budget) ** len(boxed)} "
                       f"boxes of {len(boxed)} angle{'s' * (len(boxed) > 1)}")
            if n.op in (Op.ADD, Op.SUB) and n.ty is Ty.F:
                ridge = ridge_bound(graph, core, nodes)
                if ridge is not None and (out is None or ridge < out):
                    if notes is not None:
                        del notes[mark:]  # the operands' refinements are not used
                    out, how = ridge, RIDGE_HOW
            if notes is not None and out is not None and out < nodes[core].grad_bound:
                notes.append((core, out, how))
        plain = nodes[core].grad_bound
        return plain if out is None or not out < plain else out

    best = go(root, 0.0)
    return best if math.isfinite(best) else None


# --- sums of functions of linear forms -------------------------------------------------------------
# A term h(u . p) of a sum has its gradient h'(u . p) u along the fixed direction u; the intervals of
# the gradient's components lose that: sin(u . p) + sin(v . p) gets the box with corners
# +-(|u_j| + |v_j|), whose corners no point reaches unless u and v are parallel or orthogonal. Treating
# the terms' slopes along their directions as independent (a superset of what the points give, so
# sound), the gradient lies in a zonotope: c + sum_m r_m [-1, 1] d_m. Its largest norm is at one of its
# vertices, the sign choices of the generators.
RIDGE_GENERATORS = 12  # the most generators enumerated exactly (2^12 vertices); smaller ones are boxed
RIDGE_TERMS = 256  # sums with more terms are left to the other rules
RIDGE_PARALLEL = 1e-12  # |d1 x d2| below which two unit directions count as one (relative rounding)
RIDGE_HOW = "by the directions of its terms: a sum of functions of linear forms, maximized over the vertices of the zonotope of their gradients"


def _cross_norm(a: tuple, b: tuple) -> float:
    return math.hypot(a[1] * b[2] - a[2] * b[1], a[2] * b[0] - a[0] * b[2], a[0] * b[1] - a[1] * b[0])


def _directions(graph: Graph, root: int, nodes: dict[int, NodeBound]) -> dict[int, tuple | None]:
    """For each float node under root whose gradient is not zero: a unit vector d when the gradient is
    parallel to d at every point (an affine node, whose gradient intervals are points, or a function of
    such nodes with parallel gradients), else None."""
    out: dict[int, tuple | None] = {}
    for nid in graph.reachable([root]):
        n = graph.nodes[nid]
        nb = nodes.get(nid)
        if nb is None or n.ty is not Ty.F or _gradient_free(nb):
            continue
        if nb.jumps or graph.reductions_of(nid) or n.op in (Op.REDUCE, Op.CELL, Op.REACH):
            out[nid] = None
            continue
        g0, g1, g2 = nb.grad
        if g0.lo == g0.hi and g1.lo == g1.hi and g2.lo == g2.hi:
            norm = math.hypot(g0.lo, g1.lo, g2.lo)
            out[nid] = (g0.lo / norm, g1.lo / norm, g2.lo / norm) if 0.0 < norm < INF else None
            continue
        d = None
        for a in n.args:
            if a not in out:
                if graph.nodes[a].ty is not Ty.F and not _gradient_free(nodes[a]):
                    d = None
                    break
                continue
            da = out[a]
            if da is None or d is not None and _cross_norm(d, da) > RIDGE_PARALLEL:
                d = None
                break
            if d is None:
                d = da
        out[nid] = d
    return out


def ridge_bound(graph: Graph, root: int, nodes: dict[int, NodeBound]) -> float | None:
    """A gradient bound for a sum whose terms have fixed directions (see above), or None when fewer
    than two directions appear, or the sum has too many terms."""
    dirs = _directions(graph, root, nodes)
    terms: list[tuple[int, Interval]] = []
    todo = [(root, ONE)]
    while todo:
        nid, w = todo.pop()
        n, nb = graph.nodes[nid], nodes[nid]
        if _gradient_free(nb):
            continue
        if dirs.get(nid) is not None:  # one direction already (the parts' sum was bounded as a whole)
            terms.append((nid, w))
        elif n.ty is Ty.F and n.op in (Op.ADD, Op.SUB):
            todo.append((n.args[0], w))
            todo.append((n.args[1], w if n.op is Op.ADD else -w))
        elif n.ty is Ty.F and n.op is Op.NEG:
            todo.append((n.args[0], -w))
        elif n.ty is Ty.F and n.op is Op.MUL and any(_gradient_free(nodes[a]) for a in n.args):
            k, other = n.args if _gradient_free(nodes[n.args[0]]) else n.args[::-1]
            todo.append((other, w * nodes[k].range))
        elif (n.ty is Ty.F and n.op is Op.DIV and _gradient_free(nodes[n.args[1]])
              and not nodes[n.args[1]].range.contains(0.0)):
            todo.append((n.args[0], w / nodes[n.args[1]].range))
        elif n.op is Op.SELECT and nodes[n.args[0]].range.lo == nodes[n.args[0]].range.hi:
            todo.append((n.args[1] if nodes[n.args[0]].range.lo != 0.0 else n.args[2], w))
        else:
            terms.append((nid, w))
        if len(terms) > RIDGE_TERMS:
            return None
    centre = np.zeros(3)
    gens: list[tuple[tuple, float]] = []  # (unit direction, radius)
    axes = np.zeros(3)  # radii of the axis-aligned generators (terms without a direction)
    for nid, w in terms:
        d = dirs.get(nid)
        g = nodes[nid].grad
        if d is None:
            for j in range(3):
                r = w * g[j]
                if not (math.isfinite(r.lo) and math.isfinite(r.hi)):
                    return None
                centre[j] += 0.5 * (r.lo + r.hi)
                axes[j] += 0.5 * (r.hi - r.lo)
            continue
        j = max(range(3), key=lambda i: abs(d[i]))
        s = w * (g[j] / Interval.point(d[j]))  # the slope along d: grad = s d
        if not (math.isfinite(s.lo) and math.isfinite(s.hi)):
            return None
        centre += 0.5 * (s.lo + s.hi) * np.array(d)
        r = 0.5 * (s.hi - s.lo)
        for i, (e, q) in enumerate(gens):
            if _cross_norm(d, e) <= RIDGE_PARALLEL:
                gens[i] = (e, q + r)
                break
        else:
            gens.append((d, r))
    gens = [(e, q) for e, q in gens if q > 0.0]
    if len(gens) < 2:
        return None
    gens.sort(key=lambda t: -t[1])
    keep = RIDGE_GENERATORS - 3
    for e, q in gens[keep:]:  # the smallest generators go into their bounding box
        axes += q * np.abs(np.array(e))
    gens = gens[:keep] + [(tuple(np.eye(3)[j]), float(axes[j])) for j in range(3) if axes[j] > 0.0]
    G = np.array([[q * x for x in e] for e, q in gens])
    k = len(gens)
    signs = 1.0 - 2.0 * ((np.arange(1 << k)[:, None] >> np.arange(k)[None, :]) & 1)
    best = float(np.max(np.linalg.norm(centre + signs @ G, axis=1)))
    return best if math.isfinite(best) else None


_STRUCTURE_OPS = {Op.ADD, Op.SUB, Op.MUL, Op.NEG, Op.DIV, Op.SIN, Op.COS, Op.MIN, Op.MAX, Op.ABS}


def angle_structure(graph: Graph, root: int, nodes: dict[int, NodeBound], angles: list[int]):
    """(key, J) for a node that depends on the point only through the angles, with the angles'
    gradients J (one exact row each): the key spells the node as a function of the angles (each
    node in the order first reached, with its op and operands, a node constant in p by its range,
    an angle by its place in ``angles``), so two nodes with one key differ only in J. None otherwise.

    Its gradient is then J^T times the angles' partials, which depend on the key alone: where
    J2 J2^T <= lam J1 J1^T, sup |grad| of the second is at most sqrt(lam) times the first's."""
    place = {a: k for k, a in enumerate(angles)}
    J = [[(x.lo, x.hi) for x in nodes[a].grad] for a in angles]
    if not all(math.isfinite(e) for row in J for x in row for e in x):
        return None
    ids: dict[int, int] = {}
    key: list = []
    stack = [(root, False)]
    while stack:  # post order, iteratively (deep sums)
        i, ready = stack.pop()
        if i in ids:
            continue
        if i in place:
            ids[i] = len(key)
            key.append(("angle", place[i]))
            continue
        nb = nodes[i]
        if _gradient_free(nb):
            ids[i] = len(key)
            key.append(("constant", nb.range.lo, nb.range.hi))
            continue
        n = graph.nodes[i]
        if n.op not in _STRUCTURE_OPS or n.ty is not Ty.F:
            return None
        if not ready:
            stack.append((i, True))
            stack.extend((a, False) for a in reversed(n.args))
            continue
        ids[i] = len(key)
        key.append((n.op.name, tuple(ids[a] for a in n.args)))
    return tuple(key), np.array(J, dtype=np.float64)  # (angles, 3 components, lo / hi)


def gram_ratio(J1: np.ndarray, J2: np.ndarray) -> float | None:
    """A factor k with |J^T v| <= k |M1^T v| for every v and every J within the interval matrix J2
    (M1 the midpoint of J1, whose search bounded sup |M1^T v| too), when M2 = mid J2 maps like M1
    within 1e-6 both ways (an isometric image of it, as rotate_y(phi) x of x); else None. With lam
    the largest ratio of v^T M2 M2^T v to v^T M1 M1^T v and R2 J2's radii: sqrt(lam) plus |R2|_F
    over M1's least singular value; rounded up by 1e-9 relative."""
    if J1.shape != J2.shape:
        return None
    M1, M2 = 0.5 * (J1[..., 0] + J1[..., 1]), 0.5 * (J2[..., 0] + J2[..., 1])
    R2 = 0.5 * (J2[..., 1] - J2[..., 0])
    G1, G2 = M1 @ M1.T, M2 @ M2.T
    try:
        C = np.linalg.cholesky(G1)
    except np.linalg.LinAlgError:
        return None
    Ci = np.linalg.inv(C)
    lam = np.linalg.eigvalsh(Ci @ G2 @ Ci.T)
    least = float(np.linalg.eigvalsh(G1)[0])
    if not (np.all(np.isfinite(lam)) and lam[0] >= 1.0 - 1e-6 and lam[-1] <= 1.0 + 1e-6 and least > 0.0):
        return None
    return (math.sqrt(float(lam[-1])) + float(np.linalg.norm(R2)) / math.sqrt(least)) * (1.0 + 1e-9)


def _most_used(graph: Graph, root: int, angles: list[int], keep: int = 4) -> list[int]:
    """The (at most) ``keep`` angles taken by the most sin/cos nodes; boxing any subset is sound."""
    if len(angles) <= keep:
        return angles
    uses = {a: 0 for a in angles}
    for i in graph.reachable([root]):
        n = graph.nodes[i]
        if n.op in (Op.SIN, Op.COS) and n.args[0] in uses:
            uses[n.args[0]] += 1
    return sorted(sorted(angles, key=lambda a: -uses[a])[:keep])


def box_side(m: int, max_boxes: int) -> int:
    """Boxes per angle when m angles share a grid of at most max_boxes boxes."""
    if m == 0:
        return 1
    s = round(max_boxes ** (1.0 / m))
    while s**m > max_boxes:
        s -= 1
    return max(s, 1)


def refine_over_angles(graph: Graph, root: int, nodes: dict[int, NodeBound], angles: list[int] | None = None,
                       max_boxes: int = MAX_BOXES, exact: bool = False) -> float | None:
    """A tighter gradient bound for a sum of trigonometric products, or None when not applicable:
    the largest bound over a uniform grid of boxes of the angles.

    With ``angles`` given (at most 4), those nodes are boxed whatever their count: the runtime
    bound of the generated code (:mod:`backends.bound`) is this computation at the params' values,
    with ``exact`` its products (see :func:`_box_grad`).
    """
    if angles is None:
        angles = select_angles(graph, root, nodes)
        if angles is None or not 2 <= len(angles) <= 4:
            return None
    m = len(angles)
    s = box_side(m, max_boxes)
    edges = np.linspace(0.0, TWO_PI_, s + 1)
    grid = _grid_indices(s, m)
    norms = box_norms(graph, root, nodes, angles, [edges[g] for g in grid], [edges[g + 1] for g in grid], exact=exact)
    best = float(np.max(norms))
    return best if math.isfinite(best) else None


SEARCH_TOL = 0.01  # the search splits boxes whose bound exceeds the best centre's value by 1%
SEARCH_START = 4  # boxes per angle of the search's first grid (a multiple of 4: every box then lies
#                   within a quarter of the circle in each angle, which _v_sincos_quarter relies on)
SEARCH_BATCH = 32  # the fewest boxes split at once
SEARCH_CENTRES = 512  # centres evaluated per round (of the new boxes with the largest bounds)


SYMMETRY_MAX_POINTS = 4096  # the largest check grid (M^m points) of the symmetry search: 16^3
SYMMETRY_TOL = 1e-13  # relative: |G|^2 must agree this well at every check point (see angle_symmetries)


def trig_degrees(graph: Graph, root: int, nodes: dict[int, NodeBound], angles: list[int]) -> list[int] | None:
    """Per boxed angle, the degree of node ``root`` as a trigonometric polynomial in the angles
    (``sin(n a)`` and ``cos(n a)`` have degree |n| in ``a``; products add degrees, sums take the
    larger), or None when it is not one: an op other than arithmetic, sin and cos, a division
    by a non-constant, or sin/cos of an argument that varies but is not a boxed angle. Leaves
    count as constants; :func:`angle_symmetries` checks that they are."""
    index = {a: k for k, a in enumerate(angles)}
    m = len(angles)
    deg: dict[int, tuple[int, ...] | None] = {}
    none = (0,) * m
    for i in graph.reachable([root]):
        n = graph.nodes[i]
        if n.op in (Op.CONST, Op.PARAM, Op.POINT):
            deg[i] = none
            continue
        d = [deg[a] for a in n.args]
        if any(x is None for x in d):
            deg[i] = None
        elif n.op in (Op.ADD, Op.SUB):
            deg[i] = tuple(max(x, y) for x, y in zip(*d))
        elif n.op is Op.NEG:
            deg[i] = d[0]
        elif n.op is Op.MUL:
            deg[i] = tuple(x + y for x, y in zip(*d))
        elif n.op is Op.DIV:
            deg[i] = d[0] if d[1] == none else None
        elif n.op in (Op.SIN, Op.COS):
            u = n.args[0]
            k, mult = index.get(u), 1
            if k is None and (mo := multiple_of(graph, u)) is not None and mo[1] in index:
                mult, k = mo[0], index[mo[1]]
            if k is not None:
                # the angle's own gradient must not vary with the angles: G holds cos(u) grad u,
                # whose degree the angle's box does not show (p.x + cos(4 p.y) is boxed alone)
                base = u if u in index else mo[1]
                deg[i] = (tuple(abs(mult) if j == k else 0 for j in range(m))
                          if deg.get(u, none) == none and deg.get(base, none) == none else None)
            else:
                r = nodes[u].range
                deg[i] = none if r.lo == r.hi else None
        else:
            deg[i] = None
    out = deg[root]
    return None if out is None else list(out)


def angle_symmetries(graph: Graph, root: int, nodes: dict[int, NodeBound], angles: list[int],
                     value: bool = False, fixed=None) -> list[tuple[tuple[int, ...], tuple[int, ...], tuple[int, ...]]] | None:
    """The maps T(t)_k = s_k t_{P(k)} + q_k pi / 2 of the angles (P a permutation, s_k = +-1,
    q_k in 0..3) under which |G|^2 is invariant, G being the gradient in p as a function of the
    angles; as (P, s, q) triples, the identity first. None when G is not such a function.

    The check is exact. G must be a trigonometric polynomial of the angles alone: its degrees
    come from the structure (:func:`trig_degrees`), and its interval value at every check point
    must be a single number (no other input moves it). Then |G|^2(T t) - |G|^2(t) is a
    trigonometric polynomial of degree at most D = 2 max deg in each angle, and one that
    vanishes on an equispaced grid of M >= 2 D + 1 points per angle is zero: its coefficients are
    the grid's discrete Fourier transform. M is a multiple of 4, so every T maps the grid to
    itself, and all shifts q of one (P, s) are tested at once by a cross-correlation. With
    ``value``, the maps under which the node's own square is invariant (for its range)."""
    m = len(angles)
    if not 1 <= m <= 3:
        return None
    degrees = trig_degrees(graph, root, nodes, angles)
    if degrees is None or max(degrees) == 0:
        return None
    big_d = 2 * max(degrees)
    M = 4 * -(-(2 * big_d + 1) // 4)
    if M**m > SYMMETRY_MAX_POINTS:
        return None
    ticks = np.arange(M) * (TWO_PI_ / M)
    grid = _grid_indices(M, m)
    at = [ticks[g] for g in grid]
    g = [box_value(graph, root, nodes, angles, at, at, fixed)] if value else box_grad(graph, root, nodes, angles, at, at,
                                                                                       fixed)
    lo = np.stack([x[0] for x in g])
    hi = np.stack([x[1] for x in g])
    scale = float(np.max(np.maximum(abs(lo), abs(hi)))) if lo.size else 0.0
    if not (math.isfinite(scale) and scale > 0) or float(np.max(hi - lo)) > 1e-12 * scale:
        return None
    mid = 0.5 * (lo + hi)
    A = np.sum(mid * mid, axis=0).reshape((M,) * m)
    tol = SYMMETRY_TOL * float(np.max(A))
    flat = A.ravel()
    maps, shifts, inv, shifted_at = _symmetry_tables(M, m)
    # B_c[i] = A[T0^-1 i] with T0(j)_k = s_k j_P(k); A(T t) = A(t) on the grid iff A[i + q] = B_c[i]
    # for every i (q the shift in grid steps). The squared distances of every (map, shift) pair
    # come from one product of matrices, which screens the candidates; each is then checked
    # point by point.
    B = flat[inv]  # (maps, N)
    shifted = flat[shifted_at]  # (shifts, N)
    sq = float(np.sum(flat * flat))
    dist = sq + np.sum(B * B, axis=1)[None, :] - 2.0 * (shifted @ B.T)  # (shifts, maps)
    cand = np.argwhere(dist <= 1e-6 * sq)
    if len(cand) == 0:
        return []
    ok = np.max(abs(shifted[cand[:, 0]] - B[cand[:, 1]]), axis=1) <= tol
    found = [(maps[c][0], maps[c][1], shifts[k]) for (k, c), good in zip(cand.tolist(), ok) if good]
    found.sort(key=lambda x: (x[0] != tuple(range(m)) or x[1] != (1,) * m or x[2] != (0,) * m, x))
    return found


@functools.lru_cache(maxsize=16)
def _symmetry_tables(M: int, m: int):
    """For a grid of M^m points: the signed permutations, the quarter shifts, and as flat indices
    the points T0^-1 i of each signed permutation and i + q of each shift (constants of M and m)."""
    weights = M ** np.arange(m - 1, -1, -1)
    maps = [(perm, signs) for perm in itertools.permutations(range(m)) for signs in itertools.product((1, -1), repeat=m)]
    shifts = list(itertools.product(range(4), repeat=m))
    ticks = np.arange(M)
    # A flat index is sum_k w_k i_k, so both tables are sums of one small table per axis, broadcast
    # over the grid (a point's coordinates in C order): T0^-1 i has coordinate perm[k] equal to
    # s_k i_k mod M, and i + q has coordinate k equal to i_k + q_k mod M
    inv = np.zeros((len(maps),) + (M,) * m, dtype=np.int64)
    for k in range(m):
        per_map = np.array([weights[perm[k]] * ((signs[k] * ticks) % M) for perm, signs in maps])  # (maps, M)
        inv += per_map.reshape((len(maps),) + tuple(M if j == k else 1 for j in range(m)))
    shifted = np.zeros((4,) * m + (M,) * m, dtype=np.int64)
    for k in range(m):
        per_shift = weights[k] * ((ticks[None, :] + (M // 4) * np.arange(4)[:, None]) % M)  # (4, M)
        shifted += per_shift.reshape(tuple(4 if j == k else 1 for j in range(m)) + tuple(M if j == k else 1 for j in range(m)))
    return maps, shifts, inv.reshape(len(maps), -1), shifted.reshape(4**m, -1)


@functools.lru_cache(maxsize=64)
def _grid_indices(s: int, m: int) -> tuple[np.ndarray, ...]:
    """The grid of s^m cells as m flat index arrays, in C order (numpy.meshgrid's with ij
    indexing, raveled); read-only, as they are shared."""
    out = tuple(np.indices((s,) * m).reshape(m, -1)) if m else ()
    for g in out:
        g.flags.writeable = False
    return out


def orbit_representatives(symmetries, s: int, m: int) -> np.ndarray:
    """The boxes (flat indices of a grid of s^m boxes of [0, 2 pi)^m, s a multiple of 4) that are
    the smallest of their orbit under the maps: every box is the image of one of them (read-only,
    remembered by the maps)."""
    key = (tuple(symmetries), s, m)
    hit = _REPRESENTATIVES.get(key)
    if hit is None:
        if len(_REPRESENTATIVES) >= _SUBDIVIDED_MAX:
            _REPRESENTATIVES.clear()
        hit = _REPRESENTATIVES[key] = _orbit_representatives(symmetries, s, m)
        hit.flags.writeable = False
    return hit


_REPRESENTATIVES: dict[tuple, np.ndarray] = {}  # orbit_representatives' answers (a search's leaves often share them)


def _orbit_representatives(symmetries, s: int, m: int) -> np.ndarray:
    idx = np.indices((s,) * m).reshape(m, -1)
    perms = np.array([x[0] for x in symmetries])  # (G, m)
    signs = np.array([x[1] for x in symmetries])[:, :, None]
    shifts = np.array([x[2] for x in symmetries])[:, :, None] * (s // 4)
    b = idx[perms]  # (G, m, N): b[g, k] = box index along P(k)
    b = (np.where(signs > 0, b, s - 1 - b) + shifts) % s
    flat = np.tensordot(s ** np.arange(m - 1, -1, -1), b, axes=([0], [1]))  # (G, N)
    best = flat.min(axis=0)
    return np.flatnonzero(best == np.arange(s**m))


def refine_symmetric(graph: Graph, root: int, nodes: dict[int, NodeBound], angles: list[int],
                     max_boxes: int = MAX_BOXES, tol: float = SEARCH_TOL, floor: float = 0.0,
                     info: dict | None = None) -> float | None:
    """The angle refinement for a gradient norm with symmetries (:func:`angle_symmetries`; None
    when it has none), by branch and bound over a fundamental set of boxes.

    It starts from the boxes of a coarse grid that represent their orbits: by the symmetry the
    sup of |G| over a box's images is the sup over the box, so the representatives' bounds bound
    the whole torus. Then, round by round, the worse half of the boxes whose bound exceeds the
    largest value of |G| found at a box centre by more than ``tol`` (and exceeds ``floor``, a
    bound known elsewhere that refining below gains nothing) are halved in every angle, while the
    total stays within ``max_boxes`` evaluations. A box that is not split keeps its bound; the
    result is the largest bound over the final boxes, whose orbits cover [0, 2 pi)^m. ``info``
    receives the number of symmetries and of boxes evaluated."""
    m = len(angles)
    fixed = box_fixed(graph, root, nodes, angles)
    symmetries = angle_symmetries(graph, root, nodes, angles, fixed=fixed)
    if symmetries is None or len(symmetries) < 2:
        return None

    def evaluate(new_lo, new_hi):
        # |G| at box centres (a lower bound of its sup): of the new boxes with the largest bounds,
        # where the sup will be, or of all of them, evaluated with the boxes, while a batch is small
        # enough that one evaluation's overhead outweighs the extra points
        n = len(new_lo)
        if n <= SEARCH_CENTRES:
            mid = 0.5 * (new_lo + new_hi)
            both = box_norms(graph, root, nodes, angles, list(np.concatenate([new_lo, mid]).T),
                             list(np.concatenate([new_hi, mid]).T), fixed, quarters=True)
            return both[:n], both[n:]
        upper = box_norms(graph, root, nodes, angles, list(new_lo.T), list(new_hi.T), fixed, quarters=True)
        top = np.argsort(-upper, kind="stable")[:SEARCH_CENTRES]
        mid = list((0.5 * (new_lo[top] + new_hi[top])).T)
        return upper, box_norms(graph, root, nodes, angles, mid, mid, fixed, quarters=True)

    got = _orbit_search(symmetries, m, evaluate, max_boxes, tol, floor)
    if got is None:
        return None
    if info is not None:
        info.update(symmetries=len(symmetries), boxes=got[1])
    return got[0]


def _orbit_search(symmetries, m: int, evaluate, max_boxes: int, tol: float, floor: float = 0.0) -> tuple[float, int] | None:
    """The branch and bound of refine_symmetric and refine_range over the boxes of [0, 2 pi)^m that
    represent the orbits of the symmetries: ``evaluate(lo, hi)`` gives upper bounds over the boxes
    and lower bounds (values at centres); round by round the worse half of the boxes whose bound
    exceeds the best lower bound by more than ``tol`` (and exceeds ``floor``) are halved in every
    angle, within ``max_boxes`` evaluations. (The largest bound over the final boxes, the boxes
    evaluated), or None when a bound is not finite."""
    s = SEARCH_START
    edges = np.linspace(0.0, TWO_PI_, s + 1)
    reps = orbit_representatives(symmetries, s, m)
    grid = [g[reps] for g in _grid_indices(s, m)]
    new_lo = np.stack([edges[g] for g in grid], axis=1)
    new_hi = np.stack([edges[g + 1] for g in grid], axis=1)
    lo, hi, upper = new_lo[:0], new_hi[:0], np.empty(0)
    used, found = 0, 0.0
    corners = np.array(list(itertools.product((0, 1), repeat=m)), dtype=bool)
    while True:
        new_upper, at_centres = evaluate(new_lo, new_hi)
        if not np.all(np.isfinite(new_upper)):
            return None
        used += len(new_lo)
        found = max(found, float(np.max(at_centres)))
        lo, hi, upper = np.concatenate([lo, new_lo]), np.concatenate([hi, new_hi]), np.concatenate([upper, new_upper])
        cand = np.flatnonzero(upper > max(found * (1.0 + tol), floor))
        room = max(0, max_boxes - used) // 2**m
        if len(cand) == 0 or room == 0:
            return float(np.max(upper)), used
        # the worst half of the candidates (at least SEARCH_BATCH of them) are halved in every angle
        take = min(room, max(SEARCH_BATCH, (len(cand) + 1) // 2), len(cand))
        split = cand[np.argsort(-upper[cand], kind="stable")[:take]]
        smid = 0.5 * (lo[split] + hi[split])
        new_lo = np.where(corners[None, :, :], smid[:, None, :], lo[split][:, None, :]).reshape(-1, m)
        new_hi = np.where(corners[None, :, :], hi[split][:, None, :], smid[:, None, :]).reshape(-1, m)
        keep = np.ones(len(upper), dtype=bool)
        keep[split] = False
        lo, hi, upper = lo[keep], hi[keep], upper[keep]


def box_norms(graph: Graph, root: int, nodes: dict[int, NodeBound], angles: list[int],
              lows: list, highs: list, fixed=None, quarters: bool = False, exact: bool = False) -> np.ndarray:
    """Upper bounds of |grad f| of node ``root`` over boxes of the angles: ``lows[k][b]`` and
    ``highs[k][b]`` are box b's ends for ``angles[k]`` (within [0, 2 pi]; equal ends are a point
    of the angles). The other nodes keep their ranges from ``nodes``; ``fixed``: box_fixed's;
    ``quarters``: each box lies within a quarter of the circle in every angle."""
    return _norms(box_grad(graph, root, nodes, angles, lows, highs, fixed, quarters, exact))


def _norms(g: list) -> np.ndarray:
    """|v| at its largest for vectors of intervals (lo, hi) of arrays; NaN counts as infinite."""
    mags = [np.maximum(abs(x[0]), abs(x[1])) for x in g]
    with np.errstate(over="ignore", invalid="ignore"):
        norms = np.hypot(np.hypot(mags[0], mags[1]), mags[2])
    return np.where(np.isnan(norms), np.inf, norms)


def _fmul(a, b):
    """Interval products of (lo, hi) pairs of arrays or floats; None is an exact zero. A NaN end
    (0 * inf on both candidate ends) propagates, and the caller reads it as no bound."""
    if a is None or b is None:
        return None
    alo, ahi = a
    blo, bhi = b
    if isinstance(alo, float) and alo == ahi:  # a constant factor (float or numpy scalar): a scaling
        return (alo * blo, alo * bhi) if alo >= 0 else (alo * bhi, alo * blo)
    if isinstance(blo, float) and blo == bhi:
        return (blo * alo, blo * ahi) if blo >= 0 else (blo * ahi, blo * alo)
    p1, p2, p3, p4 = alo * blo, alo * bhi, ahi * blo, ahi * bhi
    lo = np.fmin(p1, p2)  # (then in place: the same values, with fewer arrays made)
    hi = np.fmax(p1, p2)
    if isinstance(lo, np.ndarray):
        np.fmin(lo, p3, out=lo)
        np.fmin(lo, p4, out=lo)
        np.fmax(hi, p3, out=hi)
        np.fmax(hi, p4, out=hi)
        return lo, hi
    return np.fmin(np.fmin(lo, p3), p4), np.fmax(np.fmax(hi, p3), p4)


def _amul(a, b):
    """Interval products of (lo, hi) pairs of arrays or numbers, with 0 * inf = 0 (as
    :class:`Interval`: an infinite end stands for unboundedly large finite values)."""
    for x, k in ((a, b), (b, a)):
        if type(k[0]) in _SCALARS and k[0] == k[1]:  # by a single number: its products with the two ends
            z = k[0] == 0
            lo, hi = (np.asarray(e, dtype=np.float64) for e in x)
            lo, hi = np.where((lo == 0) | z, 0.0, lo * k[0]), np.where((hi == 0) | z, 0.0, hi * k[0])
            return np.minimum(lo, hi), np.maximum(lo, hi)
    prods = []
    xs = [np.asarray(x, dtype=np.float64) for x in a]
    zy = [np.asarray(y) == 0 for y in b]
    for x in xs:
        zx = x == 0
        for y, z in zip(b, zy):
            prods.append(np.where(zx | z, 0.0, x * y))
    return (np.minimum(np.minimum(prods[0], prods[1]), np.minimum(prods[2], prods[3])),
            np.maximum(np.maximum(prods[0], prods[1]), np.maximum(prods[2], prods[3])))


_SCALARS = (float, np.float64)


def _amul_opt(a, b):
    """_amul with None an exact zero."""
    return None if a is None or b is None else _amul(a, b)


def _ahull(a, b):
    """The hull of two (lo, hi) pairs; None (an exact zero) counts as [0, 0]."""
    if a is None and b is None:
        return None
    a = (0.0, 0.0) if a is None else a
    b = (0.0, 0.0) if b is None else b
    return np.minimum(a[0], b[0]), np.maximum(a[1], b[1])


def _fadd(a, b, sign: float = 1.0):
    """a + sign * b for (lo, hi) pairs; None is an exact zero."""
    if b is None:
        return a
    if sign < 0:
        b = (-b[1], -b[0])
    if a is None:
        return b
    return a[0] + b[0], a[1] + b[1]


def _ivmul(a, b):
    """Interval products as the generated code's (sdf_ivp: a product with a zero operand is 0, then
    fmin and fmax of the four); None is an exact zero."""
    if a is None or b is None:
        return None
    ps = [np.where((x == 0) | (y == 0), 0.0, np.multiply(x, y)) for x in a for y in b]
    lo, hi = np.fmin(np.fmin(ps[0], ps[1]), np.fmin(ps[2], ps[3])), np.fmax(np.fmax(ps[0], ps[1]), np.fmax(ps[2], ps[3]))
    return (lo[()], hi[()]) if lo.ndim == 0 else (lo, hi)


def _ivadd(a, b, sign: float = 1.0):
    """_fadd with NaN ends (inf - inf) widened to the whole line, as the generated sdf_ivlo/sdf_ivhi."""
    out = _fadd(a, b, sign)
    return out if out is None or out is a or (b is not None and out is b) else (_nan_to(out[0], -np.inf), _nan_to(out[1], np.inf))


def box_grad(graph: Graph, root: int, nodes: dict[int, NodeBound], angles: list[int],
             lows: list, highs: list, fixed=None, quarters: bool = False, exact: bool = False) -> list:
    """The interval gradient of node ``root`` over boxes of the angles (as :func:`box_norms`):
    three (lo, hi) pairs of arrays (or floats where constant)."""
    with np.errstate(invalid="ignore", over="ignore", divide="ignore"):
        return _box_grad(graph, root, nodes, angles, lows, highs, fixed=fixed, quarters=quarters, exact=exact)


def box_value(graph: Graph, root: int, nodes: dict[int, NodeBound], angles: list[int], lows: list, highs: list,
              fixed=None, quarters: bool = False, exact: bool = False):
    """The interval value of node ``root`` over boxes of the angles (as :func:`box_norms`): (lo, hi)
    arrays, NaN widened to the whole line."""
    with np.errstate(invalid="ignore", over="ignore", divide="ignore"):
        rng, _ = _box_grad(graph, root, nodes, angles, lows, highs, every=True, fixed=fixed, ranges_only=True,
                           quarters=quarters, exact=exact)
    count = len(lows[0]) if lows else 1
    lo, hi = (np.broadcast_to(np.asarray(x, dtype=np.float64), (count,)) for x in rng[root])
    return np.where(np.isnan(lo), -np.inf, lo), np.where(np.isnan(hi), np.inf, hi)


def grid_range(graph: Graph, root: int, nodes: dict[int, NodeBound], angles: list[int], side: int,
               exact: bool = False) -> float:
    """The largest |value| of node root over a uniform grid of side^m boxes of its angles (the
    generated interval code's range of a leaf, as refine_over_angles is its gradient bound)."""
    m = len(angles)
    edges = np.linspace(0.0, TWO_PI_, side + 1)
    grid = _grid_indices(side, m)
    lo, hi = box_value(graph, root, nodes, angles, [edges[g] for g in grid], [edges[g + 1] for g in grid], exact=exact)
    return float(np.max(np.maximum(abs(lo), abs(hi))))


RANGE_BOXES = 512  # the box budget of refine_range's search


def refine_range(graph: Graph, root: int, nodes: dict[int, NodeBound], angles: list[int],
                 max_boxes: int = RANGE_BOXES, tol: float = SEARCH_TOL) -> float | None:
    """sup |node| over the torus of its (at most 3) angles, taken as independent, for a node that
    is a trigonometric polynomial of them: branch and bound over the fundamental boxes of the
    symmetries of its square (:func:`angle_symmetries` with ``value``), as :func:`refine_symmetric`
    does for the gradient: the largest |value| over the final boxes, whose orbits cover the torus.
    None when it has no symmetry but the identity or a box is unbounded. First the quarter points
    of the angles (multiples of pi / 2, where trigonometric sums peak): where one reaches the
    node's plain range (the gyroid-like sin a sin b + ... at pi / 2: 3), no search can go below it."""
    m = len(angles)
    whole = nodes[root].range.mag
    fixed = box_fixed(graph, root, nodes, angles)
    quarter = [q * HALF_PI_ for q in _grid_indices(4, m)]
    with np.errstate(all="ignore"):
        vlo, vhi = box_value(graph, root, nodes, angles, quarter, quarter, fixed)
    reached = np.where((vlo <= 0) & (vhi >= 0), 0.0, np.minimum(abs(vlo), abs(vhi)))  # |value| at least
    if math.isfinite(whole) and float(np.max(reached)) >= whole * (1.0 - 1e-9):
        return whole
    symmetries = angle_symmetries(graph, root, nodes, angles, value=True, fixed=fixed)
    if symmetries is None or len(symmetries) < 2:
        return None

    def evaluate(new_lo, new_hi):
        n = len(new_lo)
        mid = 0.5 * (new_lo + new_hi)
        vlo, vhi = box_value(graph, root, nodes, angles, list(np.concatenate([new_lo, mid]).T),
                             list(np.concatenate([new_hi, mid]).T), fixed, quarters=True)
        mags = np.maximum(abs(vlo), abs(vhi))
        return mags[:n], mags[n:]

    got = _orbit_search(symmetries, m, evaluate, max_boxes, tol)
    return None if got is None else got[0]


def natural_nodes(graph: Graph, root: int, nodes: dict[int, NodeBound],
                  exact: bool = False) -> tuple[dict[int, Interval], dict[int, float]]:
    """The range and the gradient bound of every node under root by the plain interval rules of the
    generated interval code (no angle boxed, no subdivision): what backends/bound.py computes at run
    time, in float64."""
    with np.errstate(invalid="ignore", over="ignore", divide="ignore"):
        rng, grad = _box_grad(graph, root, nodes, [], [], [], every=True, exact=exact)
    ranges = {i: Interval(float(lo), float(hi)) for i, (lo, hi) in rng.items()}
    norms = {}
    for i, g in grad.items():
        mags = [0.0 if x is None else max(abs(float(x[0])), abs(float(x[1]))) for x in g]
        v = math.hypot(*mags)
        norms[i] = INF if math.isnan(v) else v
    return ranges, norms


def box_fixed(graph: Graph, root: int, nodes: dict[int, NodeBound], angles: list[int]) -> tuple[dict, dict, list, set]:
    """The ranges and gradients of the nodes under root that do not depend on the angles' boxes
    (the linear forms below the angles, params, constants, sines of unboxed arguments): the same
    in every call of a search, so :func:`_box_grad` takes them as computed (``fixed``), and
    evaluates only the others (the third item, in id order); of those, the ranges of the fourth
    item alone where it needs just the gradient of root."""
    dummy = {a: (0.0, 1.0) for a in angles}
    varies: set[int] = set()
    ids = graph.reachable([root])
    for i in ids:
        n = graph.nodes[i]
        if (n.op in (Op.SIN, Op.COS) and angle_box(graph, n.args[0], dummy) is not None) or any(a in varies for a in n.args):
            varies.add(i)
    with np.errstate(invalid="ignore", over="ignore", divide="ignore"):
        rng, grad = _box_grad(graph, root, nodes, [], [], [], every=True, only=[i for i in ids if i not in varies])
    order = [i for i in ids if i in varies]
    # the varying nodes whose range the gradient of root reads: the factors of products and
    # quotients, the operands of abs, unboxed sine arguments, and what their ranges read
    need: set[int] = set()
    for i in reversed(order):
        n = graph.nodes[i]
        if i in need or n.op in (Op.MUL, Op.DIV, Op.ABS):
            need.update(a for a in n.args if a in varies)
        elif n.op in (Op.SIN, Op.COS) and angle_box(graph, n.args[0], dummy) is None:
            need.add(n.args[0])
    return rng, grad, order, need


def _box_grad(graph, root, nodes, angles, lows, highs, every: bool = False, fixed=None, only=None,
              ranges_only: bool = False, quarters: bool = False, exact: bool = False):
    # ranges_only: the ranges alone (box_value's); no gradient is made. quarters: every box of an
    # angle lies within one quarter [j pi / 2, (j + 1) pi / 2] (the searches' boxes), so a sine's
    # range is that of its ends (see _v_sincos_quarter). exact: the generated interval code's
    # arithmetic (backends/bound.py), which the runtime model must reproduce: a product with a 0
    # end is 0 (sdf_ivp: 0 * inf = 0, where _fmul gives NaN, no bound) and sums widen NaN (inf - inf)
    # to the whole line
    fmul, fadd = (_ivmul, _ivadd) if exact else (_fmul, _fadd)
    need = fixed[3] if fixed is not None and not every and not ranges_only else None
    ids = (graph.reachable([root]) if fixed is None else fixed[2]) if only is None else only
    box = {a: (lo, hi) for a, lo, hi in zip(angles, lows, highs)}
    rng: dict[int, tuple] = {} if fixed is None else dict(fixed[0])
    grad: dict[int, list] = {} if fixed is None else dict(fixed[1])
    trig: dict[int, tuple] = {}
    scaled: dict[int, tuple] = {}  # node -> (d, c): its gradient is d c, c constant (see MUL)
    for i in ids:
        n = graph.nodes[i]
        op = n.op
        if op in (Op.CONST, Op.PARAM, Op.POINT):
            nb = nodes[i]
            # numpy scalars, not Python floats: a division by a zero end must give inf, not raise
            rng[i] = (np.float64(nb.range.lo), np.float64(nb.range.hi))
            grad[i] = [None if g.lo == 0.0 and g.hi == 0.0 else (g.lo, g.hi) for g in nb.grad]
            continue
        ar = [rng[a] for a in n.args] if need is None or i in need or op in _READS_RANGES else None
        if op is Op.MUL:
            if need is None or i in need:
                rng[i] = fmul(ar[0], ar[1])
            if ranges_only:
                continue
            # f g' + g f': a factor's slope d c (a sine of an angle with a constant gradient c) as
            # (f d) c, one interval product and three scalings (the same up to rounding)
            terms = []
            for r, a in ((ar[0], n.args[1]), (ar[1], n.args[0])):
                f = scaled.get(a)
                if f is None:
                    terms.append([fmul(r, g) for g in (grad[a] if a in grad else _unscale(grad, scaled, a, fmul))])
                else:
                    rd = fmul(r, f[0])
                    terms.append([None if c is None else fmul(rd, c) for c in f[1]])
            grad[i] = [fadd(x, y) for x, y in zip(*terms)]
            continue
        if op in (Op.SIN, Op.COS):
            u = n.args[0]
            if u not in trig:  # sin and cos of one argument share its classification
                if quarters and u in box:
                    trig[u] = _v_sincos_quarter(*box[u])
                else:
                    boxed = angle_box(graph, u, box)
                    trig[u] = _v_sincos(*(boxed if boxed is not None else ar[0]))
            sn, cs = trig[u]
            rng[i], d = (sn, cs) if op is Op.SIN else (cs, (-sn[1], -sn[0]))
            if ranges_only:
                continue
            gu = grad[u] if u in grad else _unscale(grad, scaled, u, fmul)
            if all(g is None or (isinstance(g[0], float) and g[0] == g[1]) for g in gu):
                scaled[i] = (d, gu)  # (its gradient d c is made where a rule other than * reads it)
            else:
                grad[i] = [fmul(d, g) for g in gu]
            continue
        if ar is None:  # (a range no rule reads)
            sign = -1.0 if op is Op.SUB else 1.0
        elif op in (Op.ADD, Op.SUB):
            sign = 1.0 if op is Op.ADD else -1.0
            lo, hi = fadd(ar[0], ar[1], sign)  # (ranges are never None: new arrays, or scalars)
            rng[i] = (_nan_to(lo, -np.inf), _nan_to(hi, np.inf))
        elif op is Op.NEG:
            rng[i] = (-ar[0][1], -ar[0][0])
        elif op is Op.DIV:
            zero = (ar[1][0] <= 0) & (ar[1][1] >= 0)
            inv = (np.where(zero, -np.inf, 1.0 / ar[1][1]), np.where(zero, np.inf, 1.0 / ar[1][0]))
            rng[i] = fmul(ar[0], inv)
        elif op in (Op.MIN, Op.MAX):
            f = np.minimum if op is Op.MIN else np.maximum
            rng[i] = (f(ar[0][0], ar[1][0]), f(ar[0][1], ar[1][1]))
        elif op is Op.ABS:
            lo, hi = ar[0]
            rng[i] = (np.where((lo <= 0) & (hi >= 0), 0.0, np.minimum(abs(lo), abs(hi))), np.maximum(abs(lo), abs(hi)))
        else:  # LENGTH
            mig = [np.where((r[0] <= 0) & (r[1] >= 0), 0.0, np.minimum(abs(r[0]), abs(r[1]))) for r in ar]
            mag = [np.maximum(abs(r[0]), abs(r[1])) for r in ar]
            rng[i] = (np.sqrt(sum(x * x for x in mig)), np.sqrt(sum(x * x for x in mag)))
        if ranges_only:
            continue
        ag = [grad[a] if a in grad else _unscale(grad, scaled, a, fmul) for a in n.args]
        if op in (Op.ADD, Op.SUB):
            grad[i] = [fadd(x, y, sign) for x, y in zip(ag[0], ag[1])]
        elif op is Op.NEG:
            grad[i] = [None if g is None else (-g[1], -g[0]) for g in ag[0]]
        elif op is Op.DIV:
            coef = fmul(ar[0], fmul(inv, inv))
            grad[i] = [fadd(fmul(inv, ga), fmul(coef, gb), -1.0) for ga, gb in zip(ag[0], ag[1])]
        else:
            ag = [[(0.0, 0.0) if x is None else x for x in g] for g in ag]
            if op in (Op.MIN, Op.MAX):
                grad[i] = [(np.minimum(x[0], y[0]), np.maximum(x[1], y[1])) for x, y in zip(ag[0], ag[1])]
            elif op is Op.ABS:
                grad[i] = []
                for g in ag[0]:
                    mag = np.maximum(abs(g[0]), abs(g[1]))
                    grad[i].append((np.where(lo >= 0, g[0], np.where(hi <= 0, -g[1], -mag)),
                                    np.where(lo >= 0, g[1], np.where(hi <= 0, -g[0], mag))))
            else:  # LENGTH
                grad[i] = []
                for j in range(3):  # d_j |u| = sum_i w_i d_j u_i with |w| <= 1: Cauchy-Schwarz
                    m = np.sqrt(sum(np.maximum(abs(g[j][0]), abs(g[j][1])) ** 2 for g in ag))
                    grad[i].append((-m, m))
    if every:
        for a in list(scaled):
            _unscale(grad, scaled, a, fmul)
        return rng, grad
    count = len(lows[0]) if lows else 1
    return [(np.broadcast_to(np.float64(0.0), (count,)),) * 2 if g is None else
            tuple(x if type(x) is np.ndarray and x.shape == (count,) and x.dtype == np.float64 else
                  np.broadcast_to(np.asarray(x, dtype=np.float64), (count,)) for x in g)
            for g in (grad[root] if root in grad else _unscale(grad, scaled, root, fmul))]


_READS_RANGES = frozenset((Op.MUL, Op.DIV, Op.ABS, Op.SIN, Op.COS))  # rules whose gradient reads their operands' ranges


def _unscale(grad: dict, scaled: dict, a: int, mul=None) -> list:
    """The gradient d c of a node _box_grad keeps as (d, c), made and recorded."""
    d, c = scaled.pop(a)
    out = grad[a] = [(mul or _fmul)(d, g) for g in c]
    return out


def _nan_to(x, end: float):
    """x with NaN replaced by the infinite end (fmax(NaN, -inf) is -inf, fmax(x, -inf) is x)."""
    if type(x) is np.ndarray:
        return (np.fmax if end < 0 else np.fmin)(x, end, out=x)
    return (np.fmax if end < 0 else np.fmin)(x, end)

