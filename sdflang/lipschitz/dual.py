"""The interval/dual domain, written once: intervals (lo, hi) and duals (an interval value with an
interval gradient of three components), with the forward rule of every op the generated bound code
runs (+ - * / neg, sin, cos, min, max, abs, length), over swappable elementwise operations on the
intervals' ends.

:class:`Domain` holds the rules; a subclass says what an end is and spells the elementwise
operations (``add``, ``prod``, ``select`` ...): :class:`ArrayDomain` over numpy arrays and floats
(the analysis's searches over boxes of angles, and the float64 model of the generated code), and
``backends.bound.TextDomain`` over C-like expressions (the generated ``P_lipschitz``), so the
analysis and the code it emits run the same rules. One convention everywhere: a product with a zero
factor is 0 (0 * inf = 0: an infinite end stands for unboundedly large finite values, as in
:class:`sdflang.intervals.Interval`), and a sum's NaN end (inf - inf) is the whole line's end.

A gradient component ``None`` is an exact zero. An interval whose two ends are one value (the same
object, or the same name in text) is a point: its products and sums take one operation, not four.
"""

from __future__ import annotations

import math
import operator
from typing import NamedTuple

import numpy as np

from ..ir import Op


class SinCos(NamedTuple):
    """The ranges of sin and cos over one argument's interval (each a (lo, hi) pair)."""

    sin: tuple
    cos: tuple


FORWARD_OPS = frozenset((Op.ADD, Op.SUB, Op.NEG, Op.MUL, Op.DIV, Op.SIN, Op.COS, Op.MIN, Op.MAX, Op.ABS, Op.LENGTH))


class Domain:
    """The interval and dual rules, over the elementwise operations a subclass defines:

    ``point(a)`` (whether interval a is known to be one value; a domain made with points=False
    never says so, and takes every interval by its two ends), ``bind(x)`` (an end kept, in text a
    named value), ``num(x)`` (a constant), ``inf`` and ``ninf``, ``add``, ``sub``, ``neg``, ``mul``
    (a plain product), ``prod`` (a product that is 0 when either factor is), ``div``, ``sqrt``,
    ``abs``, ``min`` and ``max`` of one or more ends (a NaN operand is ignored), ``lo_end`` and
    ``hi_end`` (NaN as -inf, +inf), the conditions ``le0``, ``ge0``, ``gt0``, ``eq0``, ``isnan``,
    ``le(x, y)``, ``lt(x, y)``, ``has0(lo, hi)`` (lo <= 0 <= hi), ``both(*conds)``, ``either(a,
    b)``, ``flag_and(flag, cond)`` (a flag of cases kept, in text a 1-or-0 named value),
    ``select(c, a, b)`` and ``group(x)`` (text: parenthesized; no value changes)."""

    def __init__(self, points: bool = True):
        if not points:
            self.point = _never

    # --- intervals ---------------------------------------------------------------------------
    @staticmethod
    def down(x):
        """x rounded outward below (a domain that encloses its own rounding: P_box's); identity here."""
        return x

    @staticmethod
    def up(x):
        return x

    def _rounded(self, v):
        """A point's interval after rounding outward: the point itself where down and up keep it."""
        lo, hi = self.down(v), self.up(v)
        return (v, v) if lo is v and hi is v else (self.bind(lo), self.bind(hi))

    def ends(self, a) -> tuple:
        return (a[0],) if self.point(a) else a

    def imul(self, a, b):
        """The product of two intervals (None: an exact zero)."""
        if a is None or b is None:
            return None
        if self.point(a) and self.point(b):
            return self._rounded(self.bind(self.prod(a[0], b[0])))
        ps = [self.bind(self.prod(x, y)) for x in self.ends(a) for y in self.ends(b)]
        return self.bind(self.down(self.min(*ps))), self.bind(self.up(self.max(*ps)))

    def iadd(self, a, b):
        """The sum of two intervals (None: an exact zero); a NaN end (inf - inf) is unbounded."""
        if a is None:
            return b
        if b is None:
            return a
        if self.point(a) and self.point(b):
            return self._rounded(self.bind(self.add(a[0], b[0])))
        return (self.bind(self.down(self.lo_end(self.add(a[0], b[0])))),
                self.bind(self.up(self.hi_end(self.add(a[1], b[1])))))

    def ineg(self, a):
        if a is None:
            return None
        if self.point(a):
            v = self.bind(self.neg(a[0]))
            return v, v
        return self.bind(self.neg(a[1])), self.bind(self.neg(a[0]))

    def iinv(self, a):
        """1 / a; the whole line where a holds 0."""
        c = self.has0(a[0], a[1])
        one = self.num(1.0)
        return (self.bind(self.select(c, self.ninf, self.down(self.div(one, a[1])))),
                self.bind(self.select(c, self.inf, self.up(self.div(one, a[0])))))

    def isub(self, a, b):
        """a - b by the ends (lo - hi, hi - lo); a NaN end is unbounded."""
        return (self.bind(self.down(self.lo_end(self.sub(a[0], b[1])))),
                self.bind(self.up(self.hi_end(self.sub(a[1], b[0])))))

    def meet(self, a, b):
        """The intersection (possibly empty: lo > hi)."""
        return self.bind(self.max(a[0], b[0])), self.bind(self.min(a[1], b[1]))

    def meet_or(self, a, b):
        """a's meet with b where it is not empty, else a."""
        m = self.meet(a, b)
        c = self.le(m[0], m[1])
        return self.bind(self.select(c, m[0], a[0])), self.bind(self.select(c, m[1], a[1]))

    def mig(self, a):
        """The least |x| over a (an unbound end)."""
        if self.point(a):
            return self.abs(a[0])
        return self.group(self.select(self.has0(a[0], a[1]), self.num(0.0), self.min(self.abs(a[0]), self.abs(a[1]))))

    def mag(self, a):
        """The largest |x| over a (an unbound end)."""
        if self.point(a):
            return self.abs(a[0])
        return self.max(self.abs(a[0]), self.abs(a[1]))

    def sum_squares(self, xs, grouped: bool = False):
        out = None
        for x in xs:
            if grouped:
                x = self.group(x)
            sq = self.mul(x, x)
            out = sq if out is None else self.add(out, sq)
        return out

    # --- duals: the forward rule of each op ----------------------------------------------------
    def forward(self, op: Op, ar, ag, sc: SinCos | None = None, want_range: bool = True, want_grad: bool = True,
                square: bool = False):
        """(range, gradient) of an op from its operands' ranges ``ar`` and gradients ``ag`` (lists,
        one per operand); ``sc``: the sin and cos ranges of a SIN or COS argument (the caller's, as it
        may box the argument). ``want_range`` / ``want_grad`` False: that part is None (not made).
        ``square``: a MUL's two operands are one value, whose range is then [mig^2, mag^2] (the
        subdivision's; the generated code takes the product of the two ranges, as its text is
        fixed by the goldens)."""
        rng = grad = None
        if op is Op.MUL:
            if want_range and square:
                lo, hi = self.bind(self.mig(ar[0])), self.bind(self.mag(ar[0]))
                rng = (self.bind(self.down(self.mul(lo, lo))), self.bind(self.up(self.mul(hi, hi))))
            elif want_range:
                rng = self.imul(ar[0], ar[1])
            if want_grad:
                grad = [self.iadd(self.imul(ar[0], gb), self.imul(ar[1], ga)) for ga, gb in zip(ag[0], ag[1])]
        elif op in (Op.SIN, Op.COS):
            rng, d = (sc.sin, sc.cos) if op is Op.SIN else (sc.cos, None)
            if want_grad:
                d = self.ineg(sc.sin) if d is None else d
                grad = [self.imul(d, x) for x in ag[0]]
        elif op is Op.ADD:
            if want_range:
                rng = self.iadd(ar[0], ar[1])
            if want_grad:
                grad = [self.iadd(x, y) for x, y in zip(ag[0], ag[1])]
        elif op is Op.SUB:
            if want_range:
                rng = self.iadd(ar[0], self.ineg(ar[1]))
            if want_grad:
                grad = [self.iadd(x, self.ineg(y)) for x, y in zip(ag[0], ag[1])]
        elif op is Op.NEG:
            if want_range:
                rng = self.ineg(ar[0])
            if want_grad:
                grad = [self.ineg(x) for x in ag[0]]
        elif op is Op.DIV:
            inv = self.iinv(ar[1])
            if want_range:
                rng = self.imul(ar[0], inv)
            if want_grad:
                coef = self.imul(ar[0], self.imul(inv, inv))
                grad = [self.iadd(self.imul(inv, ga), self.ineg(self.imul(coef, gb))) for ga, gb in zip(ag[0], ag[1])]
        elif op in (Op.MIN, Op.MAX):
            if want_range:
                f = self.min if op is Op.MIN else self.max
                rng = (self.bind(f(ar[0][0], ar[1][0])), self.bind(f(ar[0][1], ar[1][1])))
            if want_grad:  # either operand's slope: the hull
                zero = self.num(0.0)
                grad = [None if x is None and y is None else
                        self._hull(x or (zero, zero), y or (zero, zero)) for x, y in zip(ag[0], ag[1])]
                if self.local:
                    grad = self._chosen(op, ar, ag, grad)
        elif op is Op.ABS:
            lo, hi = ar[0]
            if want_range:
                rng = (self.bind(self.mig(ar[0])), self.bind(self.mag(ar[0])))
            if want_grad:
                grad = [None if x is None else self._abs_slope(lo, hi, x) for x in ag[0]]
        elif op is Op.LENGTH:
            if want_range:
                migs = [self.bind(self.mig(r)) for r in ar]
                mags = [self.bind(self.mag(r)) for r in ar]
                rng = (self.bind(self.down(self.sqrt(self.sum_squares(migs)))),
                       self.bind(self.up(self.sqrt(self.sum_squares(mags)))))
            if want_grad:  # d_j |u| = sum_i w_i d_j u_i with |w| <= 1: Cauchy-Schwarz
                grad = []
                for j in range(3):
                    parts = [self.mag(g[j]) for g in ag if g[j] is not None]
                    if not parts:
                        grad.append(None)
                        continue
                    m = self.bind(self.up(self.sqrt(self.sum_squares(parts, grouped=True))))
                    grad.append((self.bind(self.neg(m)), m))
                if self.local:
                    grad = self._length_slope(ar, ag, rng, grad)
        else:
            raise AssertionError(f"no forward interval rule for {op}")
        return rng, grad

    local = False  # the rules of a box bound (P_box): slopes chosen by the operands' ranges

    def _chosen(self, op: Op, ar, ag, hull: list) -> list:
        """min / max over a box where one operand's range lies below (above) the other's: that
        operand's slope, not the hull of both (a box bound's rule; the whole line never separates)."""
        zero = self.num(0.0)
        a, b = ar
        first = self.le(a[1], b[0]) if op is Op.MIN else self.le(b[1], a[0])  # the first operand is chosen
        second = self.le(b[1], a[0]) if op is Op.MIN else self.le(a[1], b[0])
        out = []
        for x, y, h in zip(ag[0], ag[1], hull):
            if h is None:
                out.append(None)
                continue
            x, y = x or (zero, zero), y or (zero, zero)
            out.append(tuple(self.bind(self.select(first, x[k], self.group(self.select(second, y[k], h[k]))))
                             for k in (0, 1)))
        return out

    def _length_slope(self, ar, ag, rng, cs: list) -> list:
        """|u|'s slope over a box as sum_i (u_i / |u|) d_j u_i, with u / |u| from the ranges (a box
        bound's rule: it tends to the slope as the box shrinks), met with the Cauchy-Schwarz bound
        ``cs`` (which holds where |u|'s range reaches 0, the quotient's then unbounded)."""
        inv = self.iinv(rng)
        w = [self.imul(r, inv) for r in ar]
        out = []
        for j, c in enumerate(cs):
            if c is None:
                out.append(None)
                continue
            g = None
            for wi, gi in zip(w, ag):
                g = self.iadd(g, self.imul(wi, gi[j]))
            if g is None:
                out.append(None)
                continue
            m = self.meet(g, c)
            ok = self.le(m[0], m[1])  # (NaN ends: the Cauchy-Schwarz bound)
            out.append((self.bind(self.select(ok, m[0], c[0])), self.bind(self.select(ok, m[1], c[1]))))
        return out

    def _hull(self, x, y):
        return self.bind(self.min(x[0], y[0])), self.bind(self.max(x[1], y[1]))

    def _abs_slope(self, lo, hi, x):
        """|u|'s slope from u's (x) where u's range is [lo, hi]: x, -x, or [-|x|, |x|] across 0."""
        m = self.bind(self.mag(x))
        return (self.bind(self.select(self.ge0(lo), x[0], self.group(self.select(self.le0(hi), self.neg(x[1]), self.neg(m))))),
                self.bind(self.select(self.ge0(lo), x[1], self.group(self.select(self.le0(hi), self.neg(x[0]), m)))))


def _never(a) -> bool:
    return False


def _finite(x) -> bool:
    if type(x) is np.ndarray:
        return bool(np.isfinite(x).all())
    return math.isfinite(x)


def _finite_nonzero(xs) -> bool:
    """Whether ends are numbers (not arrays), each finite and not 0: their products with anything
    are never 0 * inf."""
    return all(type(x) is not np.ndarray and x != 0 and math.isfinite(x) for x in xs)


def _fmin(*xs):
    out = xs[0]
    for x in xs[1:]:
        out = np.fmin(out, x)
    return out


def _fmax(*xs):
    out = xs[0]
    for x in xs[1:]:
        out = np.fmax(out, x)
    return out


class ArrayDomain(Domain):
    """Ends as numpy arrays (every box at once) or numpy scalars; the caller silences numpy's
    floating-point warnings (np.errstate)."""

    inf = np.inf
    ninf = -np.inf

    @staticmethod
    def point(a) -> bool:
        return a[0] is a[1]

    @staticmethod
    def bind(x):
        return x

    num = staticmethod(np.float64)
    add = staticmethod(np.add)
    sub = staticmethod(np.subtract)
    le = staticmethod(np.less_equal)
    lt = staticmethod(np.less)
    neg = staticmethod(np.negative)
    mul = staticmethod(np.multiply)
    div = staticmethod(np.divide)
    sqrt = staticmethod(np.sqrt)
    abs = staticmethod(np.abs)
    min = staticmethod(_fmin)
    max = staticmethod(_fmax)
    select = staticmethod(np.where)

    @staticmethod
    def group(x):
        return x

    @staticmethod
    def prod(x, y):
        p = np.where((np.equal(x, 0)) | (np.equal(y, 0)), 0.0, np.multiply(x, y))
        return p[()] if p.ndim == 0 else p

    @staticmethod
    def lo_end(x):
        return np.fmax(x, -np.inf)

    @staticmethod
    def hi_end(x):
        return np.fmin(x, np.inf)

    @staticmethod
    def le0(x):
        return np.less_equal(x, 0)

    @staticmethod
    def ge0(x):
        return np.greater_equal(x, 0)

    @staticmethod
    def gt0(x):
        return np.greater(x, 0)

    @staticmethod
    def eq0(x):
        return np.equal(x, 0)

    @staticmethod
    def isnan(x):
        return np.isnan(x)

    @staticmethod
    def has0(lo, hi):
        return np.less_equal(lo, 0) & np.greater_equal(hi, 0)

    @staticmethod
    def both(*cs):
        out = cs[0]
        for c in cs[1:]:
            out = out & c
        return out

    @staticmethod
    def either(a, b):
        return a | b

    @staticmethod
    def flag_and(flag, c):
        return flag & c

    def imul(self, a, b):
        # The same values as Domain.imul, faster: where no product of ends is 0 * inf (one side's
        # ends finite nonzero numbers, or no end infinite or NaN), a product is 0 only through a
        # zero factor, so the plain products serve (+ 0.0 makes a -0.0 end +0.0, as prod's).
        if a is None or b is None:
            return None
        xs, ys = self.ends(a), self.ends(b)
        if len(xs) + len(ys) == 2 or not (_finite_nonzero(xs) or _finite_nonzero(ys) or all(_finite(x) for x in xs + ys)):
            return Domain.imul(self, a, b)
        ps = [x * y for x in xs for y in ys]
        lo, hi = np.fmin(ps[0], ps[1]), np.fmax(ps[0], ps[1])
        for p in ps[2:]:
            lo, hi = np.fmin(lo, p), np.fmax(hi, p)
        return lo + 0.0, hi + 0.0


def _ieee_div(x: float, y: float) -> float:
    try:
        return x / y
    except ZeroDivisionError:  # IEEE 754's x / 0
        return math.nan if x == 0.0 or x != x else math.copysign(math.inf, x) * math.copysign(1.0, y)


def _min(*xs: float) -> float:
    out = xs[0]
    for x in xs[1:]:
        out = x if out != out or x < out else out  # (a NaN operand is ignored)
    return out


def _max(*xs: float) -> float:
    out = xs[0]
    for x in xs[1:]:
        out = x if out != out or x > out else out
    return out


class FloatDomain(Domain):
    """Ends as Python floats (one case: 10x faster than numpy's scalars); never points."""

    inf = math.inf
    ninf = -math.inf

    def __init__(self):
        super().__init__(points=False)

    @staticmethod
    def bind(x):
        return x

    num = staticmethod(float)
    add = staticmethod(operator.add)
    sub = staticmethod(operator.sub)
    neg = staticmethod(operator.neg)
    mul = staticmethod(operator.mul)
    div = staticmethod(_ieee_div)
    sqrt = staticmethod(math.sqrt)
    abs = staticmethod(abs)
    min = staticmethod(_min)
    max = staticmethod(_max)
    le = staticmethod(operator.le)
    lt = staticmethod(operator.lt)

    @staticmethod
    def group(x):
        return x

    @staticmethod
    def prod(x, y):
        return 0.0 if x == 0.0 or y == 0.0 else x * y

    @staticmethod
    def lo_end(x):
        return -math.inf if x != x else x

    @staticmethod
    def hi_end(x):
        return math.inf if x != x else x

    @staticmethod
    def le0(x):
        return x <= 0.0

    @staticmethod
    def ge0(x):
        return x >= 0.0

    @staticmethod
    def gt0(x):
        return x > 0.0

    @staticmethod
    def eq0(x):
        return x == 0.0

    @staticmethod
    def isnan(x):
        return x != x

    @staticmethod
    def has0(lo, hi):
        return lo <= 0.0 <= hi

    @staticmethod
    def both(*cs):
        return all(cs)

    @staticmethod
    def either(a, b):
        return a or b

    @staticmethod
    def flag_and(flag, c):
        return flag and c

    @staticmethod
    def select(c, a, b):
        return a if c else b


ARRAYS = ArrayDomain()  # the searches' boxes, and the model of the generated code
BOXES = ArrayDomain()  # the model of P_box: the local rules (backends/box.py's, without outward rounding)
BOXES.local = True
CASES = ArrayDomain(points=False)  # conditioned_eval's cases (as the generated code's loops take them)
FLOATS = FloatDomain()
