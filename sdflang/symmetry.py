"""The exact symmetries of a program's params, and a fit's parameter error modulo them (spec/fit.md).

A fit can only recover params up to the changes that leave the field unchanged: Porous [28D]'s
field is the same for ``T1`` and ``-T1``, or for ``T2`` with its rows in any order. So the
parameter error of a fit against a known ground truth is the smallest error over the ground
truth's images under those changes. The candidates tried are, per param, the signed
permutations of a ``mat3``'s rows and of a ``vec3``'s components (47 besides the identity) and
the sign of a scalar; a candidate counts as a symmetry when the field it gives equals the
original's (within 1e-12 of the field's scale: reordered sums round differently) at random
points of the box, at two param sets (the ground truth and a draw within the declared ranges).
Symmetries of different params compose freely, so the error is minimized param by param.
"""

from __future__ import annotations

import itertools
from dataclasses import dataclass

import numpy as np

from .program import Program

SYMMETRY_POINTS = 2048          # points of the box at which a candidate is checked
SYMMETRY_SEED = 20261225        # the points and the second param set, drawn once
SYMMETRY_TOL = 1e-12            # |f' - f| <= this times max |f|: equal up to the rounding of reordered sums


@dataclass(frozen=True)
class Change:
    """A signed permutation: component i of the result is sign[i] * component perm[i]."""

    perm: tuple[int, ...]
    sign: tuple[int, ...]

    def apply(self, values, size: int) -> tuple[float, ...]:
        v = np.asarray(values, dtype=np.float64)
        if size == 9:
            rows = v.reshape(3, 3)
            return tuple((np.array(self.sign)[:, None] * rows[list(self.perm)]).reshape(-1).tolist())
        return tuple((np.array(self.sign) * v[list(self.perm)]).tolist())

    def describe(self, size: int) -> str:
        if size == 1:
            return "sign"
        what, letter = ("rows", "r") if size == 9 else ("components", "c")
        return f"{what} ({', '.join(('-' if s < 0 else '') + letter + str(p) for p, s in zip(self.perm, self.sign))})"


def candidates(size: int) -> list[Change]:
    """The signed permutations other than the identity: of 3 rows (mat3) or components (vec3), or
    the sign of a scalar; none for other sizes."""
    n = {1: 1, 3: 3, 9: 3}.get(size)
    if n is None:
        return []
    out = []
    for perm in itertools.permutations(range(n)):
        for sign in itertools.product((1, -1), repeat=n):
            if perm != tuple(range(n)) or any(s < 0 for s in sign):
                out.append(Change(perm, sign))
    return out


def _draw(program: Program, rng) -> dict:
    out = {}
    for p in program.params:
        if p.lo is None:
            continue
        out[p.name] = tuple(float(x) for x in rng.uniform(np.array(p.lo), np.array(p.hi)))
    return out


def find_symmetries(program: Program, entry: str, names: list[str], params: dict, bounds) -> dict[str, list[Change]]:
    """For each named param, the candidate changes under which the entry's field is unchanged in
    the box at `params` (every param's value) and at a second draw within the declared ranges."""
    rng = np.random.default_rng(SYMMETRY_SEED)
    lo, hi = np.array(bounds[:3], dtype=np.float64), np.array(bounds[3:], dtype=np.float64)
    pts = lo + rng.uniform(0.0, 1.0, (SYMMETRY_POINTS, 3)) * (hi - lo)
    sets = [dict(params), {**params, **_draw(program, rng)}]
    base = [program.evaluate(pts, entry=entry, params=s, double=True) for s in sets]
    found: dict[str, list[Change]] = {}
    for name in names:
        size = program.param(name).type.size
        keep = []
        for ch in candidates(size):
            ok = True
            for s, f in zip(sets, base):
                g = program.evaluate(pts, entry=entry, params={**s, name: ch.apply(s[name], size)}, double=True)
                scale = float(np.max(np.abs(f))) or 1.0
                if not (np.all(np.isfinite(g) == np.isfinite(f))
                        and np.max(np.abs(np.where(np.isfinite(f), g - f, 0.0))) <= SYMMETRY_TOL * scale):
                    ok = False
                    break
            if ok:
                keep.append(ch)
        found[name] = keep
    return found


def param_error(program: Program, fitted: dict, truth: dict, symmetries: dict[str, list[Change]]) -> float:
    """max |fitted - truth'| over the components of the params in `symmetries`, truth' the ground
    truth's image under the symmetry (or the identity) closest to the fit, param by param."""
    worst = 0.0
    for name, changes in symmetries.items():
        size = program.param(name).type.size
        f = np.asarray(fitted[name], dtype=np.float64)
        best = float(np.max(np.abs(f - np.asarray(truth[name], dtype=np.float64))))
        for ch in changes:
            best = min(best, float(np.max(np.abs(f - np.asarray(ch.apply(truth[name], size))))))
        worst = max(worst, best)
    return worst
