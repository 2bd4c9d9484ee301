"""What the searches over boxes of angles need beside the rules of lipschitz.dual: the ranges of
sin and cos over arrays of intervals, the spectral norm of a small matrix, and the index grids of
the boxes."""

from __future__ import annotations

import functools
import math

import numpy as np

from .caches import SPECTRAL
from .constants import SUBDIVIDED_MAX

TWO_PI_ = 2.0 * math.pi
HALF_PI_ = 0.5 * math.pi

def v_sincos(lo, hi):
    """The ranges of sin and of cos over [lo, hi], elementwise, from one classification of the
    quarter points j pi / 2 inside (sin peaks at j = 1 mod 4 and dips at 3, cos at 0 and 2),
    widened by 1e-15 (the rounding of the ends' sines); widths of 2 pi or more (or NaN) give [-1, 1]."""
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
    exactly +-1 in floats (tests/test_lipschitz_angles.py checks both)."""
    sa, sb, ca, cb = np.sin(lo), np.sin(hi), np.cos(lo), np.cos(hi)
    return ((np.maximum(-1.0, np.minimum(sa, sb) - 1e-15), np.minimum(1.0, np.maximum(sa, sb) + 1e-15)),
            (np.maximum(-1.0, np.minimum(ca, cb) - 1e-15), np.minimum(1.0, np.maximum(ca, cb) + 1e-15)))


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
