"""Helpers of the Lipschitz tests, shared by test_lipschitz*.py and the other tests of bounds: random
pairs of points (near and far), the check that |f(a) - f(b)| <= L |a - b| on them, and the largest
slope by central finite differences."""

from __future__ import annotations

import numpy as np


def _finite_difference_max(prog, entry, pts, h=1e-6):
    f0 = prog.evaluate(pts, entry=entry, double=True)
    grads = []
    for axis in range(3):
        d = np.zeros(3)
        d[axis] = h
        grads.append((prog.evaluate(pts + d, entry=entry, double=True) - prog.evaluate(pts - d, entry=entry, double=True))
                     / (2 * h))
    norms = np.linalg.norm(np.stack(grads, axis=1), axis=1)
    return float(np.nanmax(norms[np.isfinite(f0)]))


def _pairs(rng, n):
    a = rng.uniform(-3, 3, (n, 3))
    near = a + rng.normal(0, 1e-3, (n, 3))
    far = rng.uniform(-3, 3, (n, 3))
    return np.concatenate([a, a]), np.concatenate([near, far])


def _check_pairs(prog, entry, L, a, b, params=None):
    fa = prog.evaluate(a, entry=entry, params=params, double=True)
    fb = prog.evaluate(b, entry=entry, params=params, double=True)
    ok = np.isfinite(fa) & np.isfinite(fb)
    dist = np.linalg.norm(a - b, axis=1)
    slack = 1e-12 * max(1.0, float(np.max(np.abs(np.concatenate([fa[ok], fb[ok]])), initial=0.0)))
    bad = np.abs(fa[ok] - fb[ok]) > L * dist[ok] * (1 + 1e-6) + slack
    assert not bad.any(), f"|f(a) - f(b)| > L |a - b| at {np.flatnonzero(bad)[:5]}"
