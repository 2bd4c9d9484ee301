"""Univariate subdivision (Analysis's SubdivideMixin): a node whose varying operands depend on p
through one node t is evaluated over pieces of t's range (or of one period), all at once in
arrays where it can."""

from __future__ import annotations

import math
from fractions import Fraction

import numpy as np

from ..intervals import ZERO, Interval
from ..ir import Node, Op, Ty
from .caches import SUBDIVIDED
from .constants import DOM_DEPTH, PERIOD_MULTIPLE, PERIOD_PIECES, PIECES, SUBDIVIDED_MAX, UNI_NODES, VECTOR_PIECES
from .domain import TWO_PI_, v_sincos
from .dual import ARRAYS, SinCos
from .values import ONE, NodeBound, _meet, _prod

_ARRAY_OPS = {Op.NEG, Op.ADD, Op.SUB, Op.MUL, Op.DIV, Op.MIN, Op.MAX, Op.ABS, Op.SIN, Op.COS}
_UNI_OPS = {Op.NEG, Op.ADD, Op.SUB, Op.MUL, Op.DIV, Op.MIN, Op.MAX, Op.ABS, Op.SIN, Op.COS, Op.EXP, Op.LOG,
            Op.SQRT, Op.POW, Op.SMIN, Op.ATAN}


class SubdivideMixin:
    """Analysis's univariate subdivision (see the module's docstring)."""

    def _dominators(self, nid: int, n: Node) -> tuple[int, ...]:
        """The nodes through which all of this node's variation with p flows, nearest first
        (itself first; at most DOM_DEPTH), for nodes that vary; () for constants."""
        varying = [a for a in dict.fromkeys(n.args) if a in self.doms and self.doms[a]]
        if not varying:
            return (nid,) if n.op is Op.POINT else ()
        common = self.doms[varying[0]]
        for a in varying[1:]:
            other = set(self.doms[a])
            common = tuple(x for x in common if x in other)
        return ((nid,) + common)[:DOM_DEPTH]

    def _univariate(self, nid: int, nb: NodeBound) -> NodeBound:
        """Intervals lose the correlation between the uses of one quantity t (t^3 (6t^2 - 15t + 10) over
        t in [0, 1] gives [-5, 10]). When a node has two varying operands that depend on p only
        through one node t with a finite range, evaluate the sub-expression between t and the node
        over PIECES pieces of t's range: the hull of the pieces' ranges, and the chain rule with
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
        pieces = PIECES
        key = self._sub_key(sub, t, r)
        hit = SUBDIVIDED.get(key) if key is not None else None
        if hit is not None:
            if hit == ():  # not periodic
                return nb
            rng, deriv = hit
        else:
            if not (math.isfinite(r.lo) and math.isfinite(r.hi)):
                period = self._period(sub, t)
                if period is None:
                    if key is not None:
                        SUBDIVIDED[key] = ()
                    return nb
                r = Interval(0.0, period)  # one period holds every value and slope
                pieces = PERIOD_PIECES
            rng, deriv = self._subdivide(sub, t, r, tb, pieces)
            if key is not None:
                if len(SUBDIVIDED) >= SUBDIVIDED_MAX:
                    SUBDIVIDED.clear()
                SUBDIVIDED[key] = (rng, deriv)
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
        if any((f / w).denominator != 1 or f / w > PERIOD_MULTIPLE for f in steps):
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
                   pieces: int = PIECES) -> tuple[Interval, Interval]:
        """The hull of the node's ranges and of its derivatives in t over the pieces of t's range."""
        if VECTOR_PIECES:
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

    def _subdivide_arrays(self, sub: list[int], t: int, r: Interval, pieces: int = PIECES) -> tuple[Interval, Interval] | None:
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
        der: dict[int, tuple | None] = {}
        one = np.float64(1.0)
        der[t] = (one, one)
        with np.errstate(invalid="ignore", over="ignore", divide="ignore"):
            for x in sub:  # the forward rules of lipschitz.dual, with d/dt as the one gradient component
                xn = self.g.nodes[x]
                for a in xn.args:
                    if a not in val:  # constant in p: its range, slope 0
                        ra = self.nodes[a].range
                        lo_, hi_ = np.float64(ra.lo), np.float64(ra.hi)
                        val[a], der[a] = ((lo_, lo_) if lo_ == hi_ else (lo_, hi_)), None
                va = [val[a] for a in xn.args]
                sc = SinCos(*v_sincos(*va[0])) if xn.op in (Op.SIN, Op.COS) else None
                v, d = ARRAYS.forward(xn.op, va, [[der[a]] for a in xn.args], sc,
                                      square=xn.op is Op.MUL and xn.args[0] == xn.args[1])
                d = d[0]
                if xn.op is Op.DIV:  # the whole line where the divisor holds 0
                    zero = ARRAYS.has0(*va[1])
                    v = (np.where(zero, -np.inf, v[0]), np.where(zero, np.inf, v[1]))
                    if d is not None:
                        d = (np.where(zero, -np.inf, d[0]), np.where(zero, np.inf, d[1]))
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
        off = ARRAYS.imul((dlo[:P], dhi[:P]), (lo - mid, hi - mid))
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
            if xn.ty is not Ty.F or xn.op not in _UNI_OPS or len(seen) >= UNI_NODES:
                return None
            seen.add(x)
            todo.extend(xn.args)
        return sorted(seen)
