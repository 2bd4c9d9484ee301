"""sdflang's own float32 math (``--math fast``), modelled exactly in numpy.

The preludes of every target (backends/c/prelude.h, backends/opencl/prelude.cl,
backends/glsl/prelude.glsl) carry the same branch-free algorithms, operation for operation:
every step below is one IEEE float32 operation (no fused multiply-add, no reassociation), so a
target that evaluates float32 expressions as written gets bit-identical values (spec/abi.md,
"Math modes"). The reference evaluator uses these functions under ``math="fast"``.

Errors against float64, measured by tests/test_fastmath.py and stated in spec/abi.md:
sin, cos over |x| <= 65536 (the four-part Cody-Waite reduction is exact there), exp, log, atan,
atan2, asin, acos, tan and pow over their whole domains.
"""

from __future__ import annotations

import numpy as np

F = np.float32
# pi / 2 in four float32 parts: the first three have 8 significant bits, so j * part is exact
# for integers |j| < 2^16 (|x| <= 65536 needs |j| <= 41722).
PIO2_1, PIO2_2, PIO2_3, PIO2_4 = F(1.5703125), F(0.0004825592041015625), F(1.2665987014770508e-06), F(9.920935184482005e-10)
TWO_OVER_PI = F(0.6366197466850281)
BIG_ANGLE = F(2.0**30)
# Minimax polynomials on [-pi/4, pi/4] (Cephes sinf / cosf).
SIN_C = (F(-1.9515295891e-4), F(8.3321608736e-3), F(-1.6666654611e-1))
COS_C = (F(2.443315711809948e-5), F(-1.388731625493765e-3), F(4.166664568298827e-2))
# exp: n ln 2 in two parts (the first has 9 bits; |n| <= 150), polynomial on [-ln2/2, ln2/2].
LN2_1, LN2_2 = F(0.693359375), F(-2.12194440e-4)
LOG2E = F(1.44269504088896341)
EXP_C = (F(1.9875691500e-4), F(1.3981999507e-3), F(8.3334519073e-3), F(4.1665795894e-2),
         F(1.6666665459e-1), F(5.0000001201e-1))
# log: polynomial of log(1 + f) for 1 + f in [sqrt(1/2), sqrt(2)) (Cephes logf).
LOG_C = (F(7.0376836292e-2), F(-1.1514610310e-1), F(1.1676998740e-1), F(-1.2420140846e-1),
         F(1.4249322787e-1), F(-1.6668057665e-1), F(2.0000714765e-1), F(-2.4999993993e-1),
         F(3.3333331174e-1))
SQRT_HALF = F(0.70710678118654752)
# atan on [0, tan(pi/8)] after the reductions x -> -1/x and x -> (x - 1) / (x + 1) (Cephes atanf).
ATAN_C = (F(8.05374449538e-2), F(-1.38776856032e-1), F(1.99777106478e-1), F(-3.33329491539e-1))
TAN_3PI_8, TAN_PI_8 = F(2.414213562373095), F(0.4142135623730950)
PI, PI_2, PI_4 = F(np.pi), F(np.pi / 2), F(np.pi / 4)
NAN, INF = F(np.nan), F(np.inf)
ONE, ZERO, HALF = F(1), F(0), F(0.5)


def _f32(x) -> np.ndarray:
    return np.asarray(x, dtype=F)


R_MAX = F(0.8)  # above every reduced argument while |x| <= 65536 (at most 0.7893 there)


def _clamp_r(r: np.ndarray) -> np.ndarray:
    """r > 0.8 ? 0.8 : (r < -0.8 ? -0.8 : r): the reduced argument, which only the inexact
    reduction beyond |x| = 65536 takes past 0.8; the polynomials then stay within [-1, 1] (the sine's
    is at most 0.72 in magnitude over [-0.8, 0.8], the cosine's between 0.69 and 1). The reduction
    never gives NaN, so a min/max spelling gives the same bits."""
    return np.where(r > R_MAX, R_MAX, np.where(r < -R_MAX, -R_MAX, r))


def _reduce(x: np.ndarray):
    """j = rint(x * 2 / pi), r = x - j pi / 2 and q = j mod 4 (in float, exact for any j)."""
    xr = np.where(np.abs(x) < BIG_ANGLE, x, ZERO)  # |x| >= 2^30 (or NaN): no digits of the angle left
    j = np.rint(xr * TWO_OVER_PI)
    r = xr - j * PIO2_1
    r = r - j * PIO2_2
    r = r - j * PIO2_3
    r = r - j * PIO2_4
    q = j - F(4) * np.floor(j * F(0.25))
    return r, q


def _sin_poly(r: np.ndarray) -> np.ndarray:
    z = r * r
    p = SIN_C[0] * z + SIN_C[1]
    p = p * z + SIN_C[2]
    return p * z * r + r


def _cos_poly(r: np.ndarray) -> np.ndarray:
    z = r * r
    p = COS_C[0] * z + COS_C[1]
    p = p * z + COS_C[2]
    return p * z * z - HALF * z + ONE


def sincos(x):
    """(sin x, cos x) from one shared reduction."""
    with np.errstate(all="ignore"):
        x = _f32(x)
        r, q = _reduce(x)
        r = _clamp_r(r)
        s, c = _sin_poly(r), _cos_poly(r)
        odd = (q == ONE) | (q == F(3))  # two-way selects only: compilers if-convert them
        ss, cc = np.where(odd, c, s), np.where(odd, s, c)
        sin = np.where(q >= F(2), -ss, ss)
        cos = np.where((q == ONE) | (q == F(2)), -cc, cc)
        nan = x - x  # 0, or NaN for infinite and NaN x (the reduction used 0 for them)
        return sin + nan, cos + nan


def sin(x):
    return sincos(x)[0]


def cos(x):
    return sincos(x)[1]


def tan(x):
    """s / c on even quadrants, -c / s on odd ones (both from the reduced argument)."""
    with np.errstate(all="ignore"):
        x = _f32(x)
        r, q = _reduce(x)
        s, c = _sin_poly(r), _cos_poly(r)
        odd = (q == ONE) | (q == F(3))
        return np.where(odd, -c / s, s / c) + (x - x)


def _pow2(n: np.ndarray) -> np.ndarray:
    """2^n for integer-valued float n in [-126, 127], from the bits."""
    bits = (n.astype(np.int32) + np.int32(127)) << np.int32(23)
    return bits.view(F)


def exp(x):
    with np.errstate(all="ignore"):
        x = _f32(x)
        xc = np.where(x > F(89), F(89), np.where(x < F(-104), F(-104), x))  # NaN is restored below
        xc = np.where(np.isnan(x), ZERO, xc)
        n = np.rint(xc * LOG2E)
        r = xc - n * LN2_1
        r = r - n * LN2_2
        z = r * r
        p = EXP_C[0] * r + EXP_C[1]
        for c in EXP_C[2:]:
            p = p * r + c
        p = p * z + r + ONE
        n1 = np.floor(n * HALF)  # 2^n in two normal factors: n spans [-150, 129]
        n2 = n - n1
        out = p * _pow2(n1) * _pow2(n2)
        return np.where(np.isnan(x), x, out)


def log(x):
    with np.errstate(all="ignore"):
        x = _f32(x)
        sub = x < F(1.17549435e-38)
        xs = np.where(sub, x * F(8388608.0), x)
        bits = xs.view(np.uint32)
        e = ((bits >> np.uint32(23)) & np.uint32(0xFF)).astype(np.int32) - np.int32(127)
        m = ((bits & np.uint32(0x007FFFFF)) | np.uint32(0x3F800000)).view(F)
        big = m > F(1.41421356237309505)
        m = np.where(big, m * HALF, m)
        ef = e.astype(F) + np.where(big, ONE, ZERO) - np.where(sub, F(23), ZERO)
        f = m - ONE
        z = f * f
        p = LOG_C[0] * f + LOG_C[1]
        for c in LOG_C[2:]:
            p = p * f + c
        y = p * f * z
        y = y + ef * LN2_2
        y = y - HALF * z
        out = f + y
        out = out + ef * LN2_1
        out = np.where(x == ZERO, -INF, out)
        out = np.where(x == INF, INF, out)
        return np.where((x < ZERO) | np.isnan(x), NAN, out)


def _atan01(a: np.ndarray) -> np.ndarray:
    """atan(a) for a in [0, 1] (or NaN): one reduction to |t| <= tan(pi/8)."""
    mid = a > TAN_PI_8
    t = np.where(mid, (a - ONE) / (a + ONE), a)
    y0 = np.where(mid, PI_4, ZERO)
    return y0 + _atan_poly(t)


def _atan_poly(t: np.ndarray) -> np.ndarray:
    z = t * t
    p = ATAN_C[0] * z + ATAN_C[1]
    p = p * z + ATAN_C[2]
    p = p * z + ATAN_C[3]
    return p * z * t + t


def atan(x):
    with np.errstate(all="ignore"):
        x = _f32(x)
        a = np.abs(x)
        big, mid = a > TAN_3PI_8, a > TAN_PI_8
        t = np.where(big, -ONE / a, np.where(mid, (a - ONE) / (a + ONE), a))
        y0 = np.where(big, PI_2, np.where(mid, PI_4, ZERO))
        r = y0 + _atan_poly(t)
        return np.where(np.signbit(x), -r, r)


def atan2(y, x):
    with np.errstate(all="ignore"):
        y, x = _f32(y), _f32(x)
        ax, ay = np.abs(x), np.abs(y)
        mx = np.where(ax > ay, ax, ay)
        mn = np.where(ax > ay, ay, ax)
        a = np.where(mx == ZERO, ZERO, np.where(mn == mx, ONE, mn / mx))
        r = _atan01(a)
        r = np.where(ay > ax, PI_2 - r, r)
        r = np.where(np.signbit(x), PI - r, r)
        r = np.where(np.signbit(y), -r, r)
        return np.where(np.isnan(x) | np.isnan(y), x + y, r)


def asin(x):
    with np.errstate(all="ignore"):
        x = _f32(x)
        return atan2(x, np.sqrt((ONE - x) * (ONE + x)))


def acos(x):
    with np.errstate(all="ignore"):
        x = _f32(x)
        return atan2(np.sqrt((ONE - x) * (ONE + x)), x)


def pow(x, y):  # noqa: A001 - the language's name
    """C's pow: exp(y log|x|) with the sign of odd integral powers of negative bases, and the
    special cases of C99 Annex F (pow(x, 0) = pow(1, y) = 1, even for NaN)."""
    with np.errstate(all="ignore"):
        x, y = _f32(x), _f32(y)
        ax = np.abs(x)
        r = exp(y * log(ax))
        integral = np.floor(y) == y
        odd = (y - F(2) * np.floor(y * HALF)) == ONE
        r = np.where(np.signbit(x) & odd, -r, r)
        r = np.where((x < ZERO) & ~integral & (x != -INF), NAN, r)  # (-inf)^y is +-inf or 0
        r = np.where((ax == ONE) & np.isinf(y), ONE, r)  # (-1)^(+-inf) = 1; 0 * inf gave NaN
        r = np.where(x == ONE, ONE, r)
        return np.where(y == ZERO, ONE, r)
