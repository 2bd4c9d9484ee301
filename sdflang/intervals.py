"""Interval arithmetic: the range of every op over ranges of its arguments, op by op.

This is the interval counterpart of the point semantics in :mod:`sdflang.evaluate` (as fidget
keeps ``interval.rs`` beside its point evaluator). Bounds are computed in double precision
without directed rounding; the Lipschitz analysis inflates its final result slightly to cover
that. Infinite endpoints are allowed: a point coordinate ranges over the whole real line.
"""

from __future__ import annotations

import math
from collections.abc import Callable

from .ir import Node, Op, Ty

INF = math.inf
TWO_PI = 2.0 * math.pi


class Interval:
    """The closed interval [lo, hi] (lo <= hi; either may be infinite). A value: compared and
    hashed by its ends, never changed after it is made (a plain slotted class, not a frozen
    dataclass, because the analysis makes millions of them and a frozen init is 3x slower)."""

    __slots__ = ("lo", "hi")

    def __init__(self, lo: float, hi: float) -> None:
        self.lo = lo
        self.hi = hi

    def __eq__(self, o: object) -> bool:
        return isinstance(o, Interval) and self.lo == o.lo and self.hi == o.hi

    def __hash__(self) -> int:
        return hash((self.lo, self.hi))

    @staticmethod
    def point(x: float) -> Interval:
        return Interval(x, x)

    @property
    def mag(self) -> float:
        """The largest absolute value in the interval."""
        return max(abs(self.lo), abs(self.hi))

    @property
    def mig(self) -> float:
        """The smallest absolute value in the interval."""
        return 0.0 if self.lo <= 0.0 <= self.hi else min(abs(self.lo), abs(self.hi))

    def contains(self, x: float) -> bool:
        return self.lo <= x <= self.hi

    def hull(self, other: Interval) -> Interval:
        return Interval(min(self.lo, other.lo), max(self.hi, other.hi))

    def __add__(self, o: Interval) -> Interval:
        lo, hi = self.lo + o.lo, self.hi + o.hi
        return Interval(-INF if lo != lo else lo, INF if hi != hi else hi)  # inf - inf: unbounded

    def __sub__(self, o: Interval) -> Interval:
        return self + (-o)

    def __neg__(self) -> Interval:
        return Interval(-self.hi, -self.lo)

    def __mul__(self, o: Interval) -> Interval:
        # 0 * inf is 0 here (as in _mul): an infinite end stands for unboundedly large finite values
        a, b, c, d = self.lo, self.hi, o.lo, o.hi
        if c == d:  # by a point (most gradient entries): the same two products as below, ordered
            if not c:
                return Interval(0.0, 0.0)
            ac = a * c if a else 0.0
            bc = b * c if b else 0.0
            return Interval(ac, bc) if c > 0.0 else Interval(bc, ac)
        ac = a * c if a and c else 0.0
        ad = a * d if a and d else 0.0
        bc = b * c if b and c else 0.0
        bd = b * d if b and d else 0.0
        return Interval(min(ac, ad, bc, bd), max(ac, ad, bc, bd))

    def scale(self, k: float) -> Interval:
        return self * Interval.point(k)

    def __truediv__(self, o: Interval) -> Interval:
        if o.contains(0.0):
            return FULL
        return self * Interval(1.0 / o.hi, 1.0 / o.lo)

    def __repr__(self) -> str:
        return f"[{self.lo:.6g}, {self.hi:.6g}]"


FULL = Interval(-INF, INF)
ZERO = Interval(0.0, 0.0)
UNIT = Interval(-1.0, 1.0)
BOOL = Interval(0.0, 1.0)


def _add(a: float, b: float, undefined: float) -> float:
    s = a + b
    return undefined if math.isnan(s) else s


def _mul(a: float, b: float) -> float:
    if a == 0.0 or b == 0.0:
        return 0.0  # 0 * inf is 0 here: an infinite endpoint stands for unboundedly large finite values
    return a * b


def monotone(f: Callable[[float], float], x: Interval, lo_limit=-INF, hi_limit=INF) -> Interval:
    """The image of an increasing function."""
    return Interval(_safe(f, x.lo, lo_limit), _safe(f, x.hi, hi_limit))


def _safe(f, x: float, limit: float) -> float:
    if math.isinf(x):
        return limit
    try:
        return f(x)
    except (ValueError, OverflowError):
        return limit


def sin_range(x: Interval) -> Interval:
    """The exact range of sin over x (then widened by the rounding of the endpoints)."""
    if math.isinf(x.lo) or math.isinf(x.hi) or x.hi - x.lo >= TWO_PI:
        return UNIT
    lo, hi = min(math.sin(x.lo), math.sin(x.hi)), max(math.sin(x.lo), math.sin(x.hi))
    # a maximum at pi/2 + 2 pi k, a minimum at -pi/2 + 2 pi k inside the interval
    if math.floor((x.hi - math.pi / 2) / TWO_PI) >= math.ceil((x.lo - math.pi / 2) / TWO_PI):
        hi = 1.0
    if math.floor((x.hi + math.pi / 2) / TWO_PI) >= math.ceil((x.lo + math.pi / 2) / TWO_PI):
        lo = -1.0
    return Interval(max(-1.0, lo - 1e-15), min(1.0, hi + 1e-15))


def cos_range(x: Interval) -> Interval:
    return sin_range(x + Interval.point(math.pi / 2))


def square(x: Interval) -> Interval:
    m = x.mag
    return Interval(x.mig * x.mig, m * m)


def sqrt_range(x: Interval) -> Interval:
    return monotone(math.sqrt, Interval(max(0.0, x.lo), max(0.0, x.hi)))


def _floor(x: Interval) -> Interval:
    return monotone(math.floor, x)


def _int_range(ty: Ty) -> Interval:
    return Interval(-(2.0**31), 2.0**31 - 1) if ty is Ty.I else Interval(0.0, 2.0**32 - 1)


def _wrapped(ty: Ty, x: Interval) -> Interval:
    """Integer arithmetic wraps: a range that leaves 32 bits becomes the whole type."""
    full = _int_range(ty)
    return x if full.lo <= x.lo and x.hi <= full.hi else full


def _shr(node: Node, a: list[Interval]) -> Interval:
    amount = a[1]
    if node.ty is Ty.U and amount.lo == amount.hi and 0 <= amount.lo < 32:
        k = int(amount.lo)
        return Interval(float(int(a[0].lo) >> k), float(int(a[0].hi) >> k))
    return _int_range(node.ty)


def _band(node: Node, a: list[Interval]) -> Interval:
    if node.ty is Ty.U:
        return Interval(0.0, min(a[0].hi, a[1].hi))
    return _int_range(node.ty)


def _cast(node: Node, a: list[Interval], arg_ty: Ty) -> Interval:
    x = a[0]
    if node.ty is Ty.B:
        return BOOL
    if node.ty is Ty.F:
        return x
    if arg_ty is Ty.F:
        t = Interval(math.trunc(x.lo) if math.isfinite(x.lo) else x.lo, math.trunc(x.hi) if math.isfinite(x.hi) else x.hi)
        full = _int_range(node.ty)
        return Interval(min(max(t.lo, full.lo), full.hi), min(max(t.hi, full.lo), full.hi))
    return _wrapped(node.ty, x)


def _mod(a: list[Interval]) -> Interval:
    y = a[1]
    if y.lo > 0:
        return Interval(0.0, y.hi)
    if y.hi < 0:
        return Interval(y.lo, 0.0)
    return FULL


def _fmod(a: list[Interval]) -> Interval:
    m = a[1].mag
    lo = -m if a[0].lo < 0 else 0.0
    hi = m if a[0].hi > 0 else 0.0
    return Interval(lo, hi)


def _exp(t: float) -> float:
    if t == -INF:
        return 0.0
    try:
        return math.exp(t)
    except OverflowError:
        return INF


def _log(b: float) -> float:
    return INF if b == INF else (-INF if b <= 0.0 else math.log(b))


def _powi(m: float, n: int) -> float:
    try:
        return m**n
    except OverflowError:
        return INF


def _pow(a: list[Interval]) -> Interval:
    """x^y = exp(y ln x) is monotone in each argument for x > 0: its extremes are at corners."""
    x, y = a
    if x.lo > 0:
        corners = [_exp(_mul(e, _log(b))) for b in (x.lo, x.hi) for e in (y.lo, y.hi)]
        return Interval(min(corners), max(corners)) if all(not math.isnan(c) for c in corners) else FULL
    if y.lo == y.hi and float(y.lo).is_integer() and y.lo >= 0:
        n = int(y.lo)
        if n == 0:
            return Interval.point(1.0)
        if n % 2 == 0:
            m = x.mag
            return Interval(_powi(x.mig, n), _powi(m, n))
        return Interval(-_powi(-x.lo, n) if x.lo < 0 else _powi(x.lo, n), _powi(x.hi, n) if x.hi > 0 else -_powi(-x.hi, n))
    return FULL


def _smin(a: list[Interval]) -> Interval:
    x, y, k = a
    lo = min(x.lo, y.lo) - max(0.0, k.hi) / 4.0
    return Interval(lo, min(x.hi, y.hi))


def _length(a: list[Interval]) -> Interval:
    total = Interval(0.0, 0.0)
    for x in a:
        total = total + square(x)
    return sqrt_range(total)


def _reach(node: Node, a: list[Interval]) -> Interval:
    return Interval(0.5, 1.0) if node.attr == 2 else Interval(1.0, 1.5)


def _select(a: list[Interval]) -> Interval:
    return a[1].hull(a[2])


def _sign(a: list[Interval]) -> Interval:
    x = a[0]
    return Interval(-1.0 if x.lo < 0 else 0.0, 1.0 if x.hi > 0 else 0.0)


def _int_arith(op: Op) -> Callable:
    def rule(node: Node, a: list[Interval]) -> Interval:
        if op is Op.ADD:
            x = a[0] + a[1]
        elif op is Op.SUB:
            x = a[0] - a[1]
        elif op is Op.MUL:
            x = a[0] * a[1]
        else:
            x = -a[0]
        return _wrapped(node.ty, x)
    return rule


_INT_ARITH = {op: _int_arith(op) for op in (Op.ADD, Op.SUB, Op.MUL, Op.NEG)}


def _float_or_int(op: Op, float_rule: Callable) -> Callable:
    int_rule = _INT_ARITH[op]

    def rule(node: Node, a: list[Interval], arg_types=None) -> Interval:
        if node.ty in (Ty.I, Ty.U):
            return int_rule(node, a)
        return float_rule(a)
    return rule


# Each rule takes (node, argument intervals, argument types) and returns the node's interval.
RULES: dict[Op, Callable] = {
    Op.ADD: _float_or_int(Op.ADD, lambda a: a[0] + a[1]),
    Op.SUB: _float_or_int(Op.SUB, lambda a: a[0] - a[1]),
    Op.MUL: lambda n, a, t: (square(a[0]) if len(n.args) == 2 and n.args[0] == n.args[1] else a[0] * a[1])
    if n.ty is Ty.F else _INT_ARITH[Op.MUL](n, a),
    Op.NEG: _float_or_int(Op.NEG, lambda a: -a[0]),
    Op.DIV: lambda n, a, t: (a[0] / a[1]) if n.ty is Ty.F else _int_range(n.ty),
    Op.REM: lambda n, a, t: _int_range(n.ty),
    Op.MIN: lambda n, a, t: Interval(min(a[0].lo, a[1].lo), min(a[0].hi, a[1].hi)),
    Op.MAX: lambda n, a, t: Interval(max(a[0].lo, a[1].lo), max(a[0].hi, a[1].hi)),
    Op.ABS: lambda n, a, t: Interval(a[0].mig, a[0].mag) if n.ty is Ty.F else _int_range(n.ty),
    Op.SIGN: lambda n, a, t: _sign(a),
    Op.SIN: lambda n, a, t: sin_range(a[0]),
    Op.COS: lambda n, a, t: cos_range(a[0]),
    Op.TAN: lambda n, a, t: FULL,
    Op.ASIN: lambda n, a, t: Interval(-math.pi / 2, math.pi / 2),
    Op.ACOS: lambda n, a, t: Interval(0.0, math.pi),
    Op.ATAN: lambda n, a, t: monotone(math.atan, a[0], -math.pi / 2, math.pi / 2),
    Op.ATAN2: lambda n, a, t: Interval(-math.pi, math.pi),
    Op.EXP: lambda n, a, t: monotone(math.exp, a[0], 0.0, INF),
    Op.LOG: lambda n, a, t: monotone(math.log, Interval(max(a[0].lo, 0.0), max(a[0].hi, 0.0)), -INF, INF)
    if a[0].hi > 0 else FULL,
    Op.POW: lambda n, a, t: _pow(a),
    Op.SQRT: lambda n, a, t: sqrt_range(a[0]),
    Op.FLOOR: lambda n, a, t: _floor(a[0]),
    Op.CEIL: lambda n, a, t: monotone(math.ceil, a[0]),
    Op.MOD: lambda n, a, t: _mod(a),
    Op.FMOD: lambda n, a, t: _fmod(a),
    Op.SMIN: lambda n, a, t: _smin(a),
    Op.LENGTH: lambda n, a, t: _length(a),
    Op.SELECT: lambda n, a, t: _select(a),
    Op.BAND: lambda n, a, t: _band(n, a),
    Op.BOR: lambda n, a, t: _int_range(n.ty),
    Op.BXOR: lambda n, a, t: _int_range(n.ty),
    Op.BNOT: lambda n, a, t: _int_range(n.ty),
    Op.SHL: lambda n, a, t: _int_range(n.ty),
    Op.SHR: lambda n, a, t: _shr(n, a),
    Op.CAST: lambda n, a, t: _cast(n, a, t[0]),
    Op.REACH: lambda n, a, t: _reach(n, a),
}
for _op in (Op.LT, Op.LE, Op.GT, Op.GE, Op.EQ, Op.NE, Op.AND, Op.OR, Op.NOT):
    RULES[_op] = lambda n, a, t: BOOL


def apply_rule(node: Node, args: list[Interval], arg_types: list[Ty]) -> Interval:
    """The interval of a non-leaf node (not REDUCE) from its arguments' intervals."""
    return RULES[node.op](node, args, arg_types)
