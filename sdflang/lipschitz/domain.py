"""Interval arithmetic on numpy arrays, for the searches that evaluate every box at once: products,
sums and hulls of (lo, hi) pairs, the ranges of sin and cos, the spectral norm of a small matrix,
and the index grids of the boxes."""

from __future__ import annotations

import functools
import math

import numpy as np

from .caches import SPECTRAL
from .constants import SUBDIVIDED_MAX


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


def v_sincos(lo, hi):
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


def v_sincos_quarter(lo, hi):
    """:func:`v_sincos` for boxes that each lie within one quarter [j pi / 2, (j + 1) pi / 2] (the
    searches' boxes: halvings of a grid of 2 pi / s with s a multiple of 4): sin and cos are monotonic
    on each, so their ranges are those of the ends, widened alike. These are the full classification's
    values: a quarter point can only be an end, where the sine or cosine that peaks there evaluates to
    exactly +-1 in floats (tests/test_lipschitz.py checks both)."""
    sa, sb, ca, cb = np.sin(lo), np.sin(hi), np.cos(lo), np.cos(hi)
    return ((np.maximum(-1.0, np.minimum(sa, sb) - 1e-15), np.minimum(1.0, np.maximum(sa, sb) + 1e-15)),
            (np.maximum(-1.0, np.minimum(ca, cb) - 1e-15), np.minimum(1.0, np.maximum(ca, cb) + 1e-15)))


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


def spectral(M: np.ndarray) -> float:
    """The spectral norm (largest singular value) of a small finite matrix: numpy.linalg.norm(M, 2)'s
    value, from the same LAPACK routine without its wrapper (twice as fast for 3x3)."""
    key = (M.shape, M.dtype.str, M.tobytes())
    hit = SPECTRAL.get(key)
    if hit is None:
        if len(SPECTRAL) >= SUBDIVIDED_MAX:
            SPECTRAL.clear()
        hit = SPECTRAL[key] = float(np.linalg.svd(M, compute_uv=False)[0])
    return hit


@functools.lru_cache(maxsize=64)
def grid_indices(s: int, m: int) -> tuple[np.ndarray, ...]:
    """The grid of s^m cells as m flat index arrays, in C order (numpy.meshgrid's with ij
    indexing, raveled); read-only, as they are shared."""
    out = tuple(np.indices((s,) * m).reshape(m, -1)) if m else ()
    for g in out:
        g.flags.writeable = False
    return out
