"""The rules of cell reductions (Analysis's CellsMixin): the cell-relative coordinate u = centre - cell
and the nodes affine in it (Lin), compact supports in u (support, above, below), the reduce rule,
and the particles of a min reduction shown to stay in their cells (particle_box)."""

from __future__ import annotations

import math
from dataclasses import dataclass

from ..intervals import FULL, INF, ZERO, Interval
from ..ir import Graph, Node, Op, Ty
from .constants import CELL_TOL, EDGE, MULTILINEAR_LEAVES
from .values import ONE, NodeBound, _grad_hull, _grad_scale, _meet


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

    if any(deg(t) is None for _, t in terms) or len(leaves) > MULTILINEAR_LEAVES:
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


class CellsMixin:
    """Analysis's rules for the cells of reductions (see the module's docstring)."""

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

    def _reduce(self, nid: int, n: Node, args: list[NodeBound], jumps: frozenset[int]) -> NodeBound:
        kind, rid, size = n.attr
        value, _cond, fallback = args
        if kind == "min":
            box = self.particle_box(n.args[0], rid)
            inside = box is not None and all(b.lo >= -CELL_TOL and b.hi <= 1.0 + CELL_TOL for b in box)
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
                    b.lo > b.hi or (b.lo >= window.lo - EDGE and b.hi <= window.hi + EDGE) for b in box):
                self.supported[nid] = box
                jumps = frozenset(j for j in jumps if not self._cell_of(j, rid))
            count = float(size ** 3)
            if nid in self.supported and not _empty(box):
                # at a point, only the cells whose support (an open box of width W on an axis) holds it
                # contribute: at most ceil(W) cells on that axis
                count = float(math.prod(min(size, max(1, math.ceil(b.hi - b.lo - EDGE))) for b in box))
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
