"""The interval/dual domain (sdflang.lipschitz.dual): one set of rules over numpy arrays, Python
floats and emitted text. These tests check the backends against each other and against values
computed by hand: the fast numpy product against the domain's generic one, the float backend
against the numpy one, the scalar Interval arithmetic against the float backend, every forward
rule's soundness on sampled points, and that every op the rules claim has a rule in every
backend."""

from __future__ import annotations

import itertools
import math

import numpy as np
import pytest

from sdflang.intervals import Interval, square
from sdflang.ir import Op
from sdflang.lipschitz import ARRAYS, CASES, FLOATS, FORWARD_OPS, Domain, SinCos, v_sincos

pytestmark = pytest.mark.filterwarnings("ignore:.*encountered:RuntimeWarning")  # (inf * 0, inf - inf: on purpose)

SPECIAL = [0.0, -0.0, 1.0, -2.5, 3.0, 1e300, -1e300, math.inf, -math.inf]
INTERVALS = [(a, b) for a, b in itertools.product(SPECIAL, SPECIAL) if a <= b]


def _same(x, y) -> bool:
    """Bit-identical floats (NaN equal to NaN; -0.0 differs from 0.0)."""
    x, y = float(x), float(y)
    return (math.isnan(x) and math.isnan(y)) or (x == y and math.copysign(1.0, x) == math.copysign(1.0, y))


def _pair(a, point: bool):
    lo, hi = np.float64(a[0]), np.float64(a[1])
    return (lo, lo) if point and a[0] == a[1] else (lo, hi)


def test_product_convention_is_zero_times_anything_is_zero():
    # [0, 0] * [-inf, inf] = [0, 0]; [0, 1] * [1, inf] = [0, inf]; [-1, 0] * [0, inf] = [-inf, 0]
    for D in (ARRAYS, CASES, FLOATS):
        assert tuple(map(float, D.imul((0.0, 0.0), (-math.inf, math.inf)))) == (0.0, 0.0)
        assert tuple(map(float, D.imul((0.0, 1.0), (1.0, math.inf)))) == (0.0, math.inf)
        assert tuple(map(float, D.imul((-1.0, 0.0), (0.0, math.inf)))) == (-math.inf, 0.0)
        # inf - inf in a sum: the whole line's end, not NaN
        assert tuple(map(float, D.iadd((-math.inf, 1.0), (2.0, math.inf)))) == (-math.inf, math.inf)
        assert tuple(map(float, D.iadd((math.inf, math.inf), (-math.inf, -math.inf)))) == (-math.inf, math.inf)


@pytest.mark.parametrize("points", [True, False])
def test_fast_numpy_product_is_the_generic_rule_bit_for_bit(points):
    for a, b in itertools.product(INTERVALS, INTERVALS):
        x, y = _pair(a, points), _pair(b, points)
        fast = ARRAYS.imul(x, y)
        slow = Domain.imul(ARRAYS, x, y)
        assert all(_same(f, s) for f, s in zip(fast, slow)), (a, b, fast, slow)
    rng = np.random.default_rng(1)
    for _ in range(50):  # arrays, with zeros and infinities among the ends
        ends = rng.choice(np.array(SPECIAL + [0.5, -0.75]), size=(4, 64))
        a = (np.minimum(ends[0], ends[1]), np.maximum(ends[0], ends[1]))
        b = (np.minimum(ends[2], ends[3]), np.maximum(ends[2], ends[3]))
        with np.errstate(all="ignore"):
            fast, slow = ARRAYS.imul(a, b), Domain.imul(ARRAYS, a, b)
        for f, s in zip(fast, slow):
            assert all(_same(u, v) for u, v in zip(f, s))


def test_float_backend_is_the_numpy_backend():
    ops = [lambda D, a, b: D.imul(a, b), lambda D, a, b: D.iadd(a, b), lambda D, a, b: D.isub(a, b),
           lambda D, a, b: D.ineg(a), lambda D, a, b: D.iinv(a), lambda D, a, b: (D.mig(a), D.mag(a)),
           lambda D, a, b: D.meet(a, b), lambda D, a, b: D.meet_or(a, b)]
    with np.errstate(all="ignore"):
        for op, a, b in itertools.product(ops, INTERVALS, INTERVALS[::3]):
            f = op(FLOATS, a, b)
            n = op(CASES, _pair(a, False), _pair(b, False))
            assert all(_same(u, v) for u, v in zip(f, n)), (a, b, f, n)


def test_scalar_intervals_run_the_domains_rules():
    # sdflang.intervals.Interval (the analysis's scalar arithmetic) against the float backend:
    # products, sums, differences, negation, squares, mig and mag, quotients by intervals without 0
    for a, b in itertools.product(INTERVALS, INTERVALS):
        A, B = Interval(*a), Interval(*b)
        for got, want in [(A * B, FLOATS.imul(a, b)), (A + B, FLOATS.iadd(a, b)), (A - B, FLOATS.isub(a, b)),
                          (-A, FLOATS.ineg(a))]:
            assert got.lo == want[0] and got.hi == want[1], (a, b, got, want)
        lo, hi = FLOATS.mig(a), FLOATS.mag(a)
        assert (A.mig, A.mag) == (lo, hi)
        sq = square(A)
        assert (sq.lo, sq.hi) == (lo * lo, hi * hi)
        if not B.contains(0.0):
            q = A / B
            want = FLOATS.imul(a, FLOATS.iinv(b))
            assert (q.lo, q.hi) == want, (a, b)


def _sample(lo: float, hi: float, rng, n: int) -> np.ndarray:
    x = rng.uniform(lo, hi, n)
    return np.concatenate([x, [lo, hi]])


def test_forward_rules_are_sound_on_sampled_points():
    """Each op's range and gradient over random intervals enclose the values and the derivatives
    of f(u(t), v(t)) at sampled t, with u, v linear in t with interval slopes: the exact values
    are computed here with numpy, not by the rules."""
    rng = np.random.default_rng(7)
    fns = {Op.ADD: (lambda u, v: u + v, lambda u, v, du, dv: du + dv),
           Op.SUB: (lambda u, v: u - v, lambda u, v, du, dv: du - dv),
           Op.MUL: (lambda u, v: u * v, lambda u, v, du, dv: u * dv + v * du),
           Op.DIV: (lambda u, v: u / v, lambda u, v, du, dv: du / v - u * dv / (v * v)),
           Op.MIN: (np.minimum, lambda u, v, du, dv: np.where(u < v, du, dv)),
           Op.MAX: (np.maximum, lambda u, v, du, dv: np.where(u > v, du, dv)),
           Op.NEG: (lambda u, v: -u, lambda u, v, du, dv: -du),
           Op.ABS: (lambda u, v: np.abs(u), lambda u, v, du, dv: np.sign(u) * du),
           Op.SIN: (lambda u, v: np.sin(u), lambda u, v, du, dv: np.cos(u) * du),
           Op.COS: (lambda u, v: np.cos(u), lambda u, v, du, dv: -np.sin(u) * du)}
    for op, (f, df) in fns.items():
        for _ in range(60):
            u0, v0 = np.sort(rng.uniform(-4, 4, 2)), np.sort(rng.uniform(-4, 4, 2))
            if op is Op.DIV and v0[0] <= 0 <= v0[1]:
                v0 = np.abs(v0) + 0.5
                v0.sort()
            du, dv = rng.uniform(-2, 2), rng.uniform(-2, 2)
            u, v = _sample(u0[0], u0[1], rng, 200), _sample(v0[0], v0[1], rng, 200)
            ar = [(np.float64(u0[0]), np.float64(u0[1])), (np.float64(v0[0]), np.float64(v0[1]))]
            ag = [[(np.float64(du), np.float64(du)), None, None], [(np.float64(dv), np.float64(dv)), None, None]]
            sc = SinCos(*v_sincos(*ar[0])) if op in (Op.SIN, Op.COS) else None
            nargs = 1 if op in (Op.NEG, Op.ABS, Op.SIN, Op.COS) else 2
            r, g = ARRAYS.forward(op, ar[:nargs], ag[:nargs], sc)
            vals, ders = f(u, v), df(u, v, du, dv)
            assert np.all(vals >= r[0] - 1e-12) and np.all(vals <= r[1] + 1e-12), (op, u0, v0)
            assert np.all(ders >= g[0][0] - 1e-12) and np.all(ders <= g[0][1] + 1e-12), (op, u0, v0)
            assert g[1] is None and g[2] is None  # an exact zero stays None
    # length of (u, v, 0): |grad| <= sqrt(du^2 + dv^2), range [|(mig)|, |(mag)|]
    u0, v0 = (np.float64(-1.0), np.float64(2.0)), (np.float64(3.0), np.float64(4.0))
    r, g = ARRAYS.forward(Op.LENGTH, [u0, v0, (np.float64(0.0), np.float64(0.0))],
                          [[(1.0, 1.0), None, None], [None, (2.0, 2.0), None], [None, None, None]])
    assert (float(r[0]), float(r[1])) == (3.0, math.hypot(2.0, 4.0))
    assert float(g[0][1]) == 1.0 and float(g[1][1]) == 2.0 and g[2] is None


def test_every_forward_op_has_a_rule_in_every_backend():
    from backends.bound import TextDomain, _TextSinCos

    class Stub:  # the BoundEmitter surface TextDomain spells with
        n = 0
        lines: list = []

        def lit(self, x):
            return repr(x)

        def helper(self, name):
            return f"sdf_{name}"

        def var(self, text):
            self.n += 1
            self.lines.append(text)
            return f"b{self.n}"

        def f(self, op, *args):
            return f"{op.name.lower()}({', '.join(args)})"

        def mn(self, *xs):
            return f"fmin({', '.join(xs)})"

        def mx(self, *xs):
            return f"fmax({', '.join(xs)})"

    stub = Stub()
    text = TextDomain(stub, "INF")
    a = np.float64
    for op in sorted(FORWARD_OPS, key=lambda o: o.name):
        nargs = 3 if op is Op.LENGTH else 1 if op in (Op.NEG, Op.ABS, Op.SIN, Op.COS) else 2
        ar = [(a(1.0), a(2.0))] * nargs
        ag = [[(a(1.0), a(1.0)), None, None]] * nargs
        sc = SinCos(*v_sincos(*ar[0]))
        r, g = ARRAYS.forward(op, ar, ag, sc)
        assert r is not None and len(g) == 3, op
        tr, tg = text.forward(op, [("x", "y")] * nargs, [[("p", "q"), None, None]] * nargs, _TextSinCos(stub, "x", "y"))
        assert all(isinstance(e, str) for e in tr) and len(tg) == 3, op
    with pytest.raises(AssertionError, match="no forward interval rule"):
        ARRAYS.forward(Op.EXP, [(a(0.0), a(1.0))], [[None, None, None]])


def test_scalar_sine_ranges_are_the_numpy_domains():
    """intervals.sin_range (the scalar analysis's) and v_sincos (the numpy domain's) classify the
    extrema alike: bit-identical sine ranges on random intervals, quarter points among the ends.
    (Cosines differ by the rounding of a quarter-turn shift: intervals.cos_range, like the generated
    code, is the sine of x + pi / 2; v_sincos classifies the cosine itself.)"""
    from sdflang.intervals import sin_range

    rng = np.random.default_rng(3)
    for _ in range(4000):
        lo = rng.integers(-8, 8) * math.pi / 2 if rng.random() < 0.2 else rng.uniform(-50, 50)
        hi = lo + rng.choice([0.0, rng.uniform(0, 0.1), rng.uniform(0, 3), rng.uniform(0, 7)])
        s = sin_range(Interval(lo, hi))
        (slo, shi), _ = v_sincos(np.float64(lo), np.float64(hi))
        assert (s.lo, s.hi) == (float(slo), float(shi)), (lo, hi)
