"""The slope of a vector of nodes (Analysis's RotationsMixin): through coordinatewise 1-Lipschitz
maps (_peel), by its Jacobian's midpoint and radius, and as an orthogonal matrix of sines and
cosines times another vector (_rotated: a rotation by a param or a varying angle)."""

from __future__ import annotations

import itertools
import math

import numpy as np

from ..intervals import INF, ZERO, Interval
from ..ir import Op, Ty
from .caches import ORTHOGONAL
from .domain import spectral
from .values import _prod

_PEELED = {Op.ABS, Op.NEG, Op.ADD, Op.SUB, Op.MIN, Op.MAX, Op.MUL, Op.DIV}  # the scalar maps Analysis._peel sees through


def _near(a: np.ndarray, b: np.ndarray, tol: float = 1e-12) -> bool:
    """Every |a - b| <= tol, for finite arrays (numpy.allclose with rtol 0, without its overhead);
    False where a NaN arises."""
    return bool(np.max(np.abs(a - b)) <= tol)


class RotationsMixin:
    """Analysis's slope of vectors and rotations (see the module's docstring)."""

    def _peel(self, nid: int) -> tuple[float, int]:
        """(d, v): node nid is g(v) for a scalar map g with slope at most d, made of abs, negation,
        adding, subtracting, multiplying or dividing by values constant in p, and max or min with
        them (the components of sd_box's max(abs(p) - b, 0)). The vector of such g_i(v_i) has at
        most max d_i times the slope of the vector of the v_i."""
        d = 1.0
        for _ in range(16):
            n = self.g.nodes[nid]
            if n.ty is not Ty.F or n.op not in _PEELED:
                break
            const = [k for k in n.args if self._cell_constant(k)]
            vary = [k for k in n.args if not self._cell_constant(k)]
            if n.op in (Op.ABS, Op.NEG):
                nid = n.args[0]
            elif n.op in (Op.ADD, Op.SUB, Op.MIN, Op.MAX) and len(vary) == 1 and len(const) == 1:
                nid = vary[0]
            elif n.op is Op.MUL and len(vary) == 1 and len(const) == 1:
                d *= self.nodes[const[0]].range.mag
                nid = vary[0]
            elif (n.op is Op.DIV and len(vary) == 1 and n.args[0] == vary[0] and self._cell_constant(n.args[1])
                  and self.nodes[n.args[1]].range.mig > 0):
                d /= self.nodes[n.args[1]].range.mig
                nid = vary[0]
            else:
                break
        return d, nid

    def _joint(self, ids, depth: int = 0) -> tuple[float, str]:
        """A bound on the slope of the vector of the nodes ids (the spectral norm of their joint
        Jacobian), through _peel: the smaller of the interval Jacobian's norm by its midpoint plus
        its radius (exact for point intervals: a rotation by a known angle keeps its norm 1) and,
        where the vector is an orthogonal matrix constant in p times another vector (a rotation by
        a param or a cell's random angle), that vector's bound."""
        memo = self._joint_memo
        if memo is not None:
            key = (tuple(ids), depth)
            hit = memo.get(key)
            if hit is None:
                hit = memo[key] = self._joint_of(ids, depth)
            return hit
        return self._joint_of(ids, depth)

    def _joint_of(self, ids, depth: int) -> tuple[float, str]:
        peeled = [self._peel(i) for i in ids]
        d = max(x[0] for x in peeled)
        if d == 0.0:
            return 0.0, "the components are constant"
        core = [v for _, v in peeled]
        norm, why = INF, ""
        if len(core) == 1:  # one component: its own bound (a midpoint and radius cannot beat its gradient's)
            norm, why = self.nodes[core[0]].bound, "its bound"
        else:
            rows = [self.nodes[v].grad for v in core]
            mid = np.array([[0.5 * (g.lo + g.hi) for g in r] for r in rows])
            rad = np.array([[0.5 * (g.hi - g.lo) for g in r] for r in rows])
            if np.all(np.isfinite(mid)) and np.all(np.isfinite(rad)):
                norm = spectral(mid) + spectral(rad)
                why = "length of coordinatewise 1-Lipschitz maps of a vector: its Jacobian's midpoint and radius"
        rot = self._rotated(core) if depth < 4 and any(self._has_trig(v) for v in core) else None
        if rot is not None:
            inner, extra = rot
            below = self._joint(inner, depth + 1)[0] + extra
            if below < norm:
                norm = below
                why = ("length of a rotation (an orthogonal matrix constant in p) of a vector: that vector's bound"
                       if extra == 0.0 else "length of a rotation R(a) w by a varying angle: L(w) + sup|R'(a) w| L(a)")
        return _prod(d, norm), why

    def _linear_terms(self, nid: int) -> dict[int, tuple[float, int]] | None:
        """nid as sum_j s_j c_j w_j + (a constant in p): {w_j: (s_j, c_j)}, c_j a coefficient node
        (-1 for the coefficient 1): constant in p, or a sine or cosine of a varying angle. None
        when nid is not of that form."""
        terms: dict[int, tuple[float, int]] = {}
        todo = [(nid, 1.0)]
        while todo:
            i, sign = todo.pop()
            n = self.g.nodes[i]
            if len(terms) > 6 or n.ty is not Ty.F:
                return None
            if self._cell_constant(i):
                continue
            if n.op in (Op.ADD, Op.SUB):
                todo += [(n.args[0], sign), (n.args[1], sign if n.op is Op.ADD else -sign)]
                continue
            if n.op is Op.NEG:
                todo.append((n.args[0], -sign))
                continue
            coef = -1
            if n.op is Op.MUL and sum(self._cell_constant(k) for k in n.args) == 1:
                coef, i = (n.args if self._cell_constant(n.args[0]) else n.args[::-1])
                c = self.g.nodes[coef]
                if c.op is Op.CONST and float(c.attr) in (0.0, 1.0, -1.0):
                    if float(c.attr) == 0.0:
                        continue
                    sign, coef = sign * float(c.attr), -1
            elif n.op is Op.MUL:  # cos(a) w with an angle a that varies: one factor must be the trig
                trig = [k for k in n.args if self._trig_of(k) is not None]
                if len(trig) == 1:
                    coef = trig[0]
                    i = n.args[1] if coef == n.args[0] else n.args[0]
            if i in terms:
                return None
            terms[i] = (sign, coef)
        return terms

    def _trig_of(self, k: int) -> int | None:
        """The angle of a node that is +-sin or +-cos of it, else None."""
        while self.g.nodes[k].op is Op.NEG:
            k = self.g.nodes[k].args[0]
        n = self.g.nodes[k]
        return n.args[0] if n.op in (Op.COS, Op.SIN) else None

    def _coef_angles(self, k: int, memo: dict) -> dict[int, int] | None:
        """The angles of a coefficient and its degree in each (in cos and sin of it together): a
        polynomial in sines and cosines of angle nodes made of constants, +, -, * and negation;
        None otherwise (a param or any other value: not a matrix of rotations)."""
        if k in memo:
            return memo[k]
        n = self.g.nodes[k]
        out: dict[int, int] | None
        if n.op is Op.CONST and n.ty is Ty.F:
            out = {}
        elif n.op in (Op.COS, Op.SIN):
            out = {n.args[0]: 1}
        elif n.op in (Op.NEG, Op.ADD, Op.SUB, Op.MUL) and n.ty is Ty.F:
            parts = [self._coef_angles(a, memo) for a in n.args]
            if any(x is None for x in parts):
                out = None
            else:
                out = {}
                for x in parts:
                    for t, d in x.items():  # type: ignore[union-attr]
                        out[t] = out.get(t, 0) + d if n.op is Op.MUL else max(out.get(t, 0), d)
        else:
            out = None
        memo[k] = out
        return out

    def _coef_value(self, k: int, at: dict, memo: dict) -> tuple:
        """A coefficient's values at the angles `at` (arrays of the grid's points), and its
        derivative in the one varying angle (at[-1] names it; 0 without)."""
        if k in memo:
            return memo[k]
        n = self.g.nodes[k]
        if n.op is Op.CONST:
            out = (float(n.attr), 0.0)
        elif n.op in (Op.COS, Op.SIN):
            t = at[n.args[0]]
            dt = 1.0 if n.args[0] == at.get(-1) else 0.0
            out = (np.cos(t), -np.sin(t) * dt) if n.op is Op.COS else (np.sin(t), np.cos(t) * dt)
        else:
            v = [self._coef_value(a, at, memo) for a in n.args]
            if n.op is Op.NEG:
                out = (-v[0][0], -v[0][1])
            elif n.op is Op.ADD:
                out = (v[0][0] + v[1][0], v[0][1] + v[1][1])
            elif n.op is Op.SUB:
                out = (v[0][0] - v[1][0], v[0][1] - v[1][1])
            else:
                out = (v[0][0] * v[1][0], v[0][0] * v[1][1] + v[0][1] * v[1][0])
        memo[k] = out
        return out

    def _rotated(self, core: list[int]) -> tuple[list[int], float] | None:
        """(w, e) with core = C w for a matrix C whose rows or columns are orthonormal for every
        value of its angles (at most 3; a product of rotations is one too), so that the slope of
        core is at most w's plus e: e = 0 where the angles are constant in p, else (one angle a)
        sup |C'(a) w| L(a) (below). None where core is not of that form."""
        # (not memoized per node: the subdivisions re-evaluate nodes over pieces of their ranges,
        # and the univariate one makes a constant node the variable, which changes the answer)
        full = [self._linear_terms(v) for v in core]
        if not any(c >= 0 for f in full if f for _, c in f.values()):
            return None  # no angle: a matrix of signs, which the Jacobian's midpoint already gives exactly
        # a component may also stand for itself (a rotation about x passes x through, whose own
        # form may be another rotation's): every choice, the fullest first
        for mask in range(2 ** len(core) - 1):
            forms = [{v: (1.0, -1)} if mask >> k & 1 else full[k] for k, v in enumerate(core)]
            if all(forms):
                found = self._orthogonal(forms, core)
                if found is not None:
                    return found
        return None

    # Distinct angles at which an identity of degree <= 2 in each angle is checked: a trigonometric
    # polynomial of degree 2 that is not 0 has at most 4 zeros in [0, 2 pi), so one that vanishes on
    # the grid of these values in every angle (one angle after the other) is identically 0.
    _ANGLES = (0.3, 1.4, 2.6, 3.9, 5.3)

    def _orthogonal(self, forms, core) -> tuple[list[int], float] | None:
        cols = sorted({w for f in forms for w in f})
        if len(cols) > 3 or cols == sorted(core):
            return None
        memo = self._coef_memo  # the coefficients' structure: the same in every call
        angles: set[int] = set()
        for f in forms:
            for _, c in f.values():
                if c >= 0:
                    deg = self._coef_angles(c, memo)
                    if deg is None or any(d > 1 for d in deg.values()):
                        return None
                    angles |= set(deg)
        order = sorted(angles)
        varying = [t for t in order if not self._cell_constant(t)]
        if not order or len(order) > 3 or len(varying) > 1 or (varying and len(order) > 1):
            return None

        # The check depends only on the matrix's expressions, the same in every cell and every
        # analysis of a program: keyed by their structure, with the angles numbered
        index = {t: k for k, t in enumerate(order)}
        shapes = self._shape_memo.setdefault(tuple(order), {})  # (a node's shape: its graph's and the numbering's)

        def shape(k: int):
            got = shapes.get(k)
            if got is None:
                n = self.g.nodes[k]
                got = shapes[k] = (("const", float(n.attr)) if n.op is Op.CONST else
                                   (n.op.value, index[n.args[0]]) if n.op in (Op.COS, Op.SIN) else
                                   (n.op.value,) + tuple(shape(a) for a in n.args))
            return got

        local = (tuple(tuple(sorted(f.items())) for f in forms), tuple(core), tuple(varying))
        if local in self._orth_memo:  # the same matrix and vector in another node of this analysis
            found = self._orth_memo[local]
        else:
            key = (len(core), bool(varying), tuple(tuple((f[w][0], shape(f[w][1]) if f[w][1] >= 0 else 1) if w in f
                                                         else 0 for w in cols) for f in forms))
            if key not in ORTHOGONAL:
                if len(ORTHOGONAL) > 4096:
                    ORTHOGONAL.clear()
                ORTHOGONAL[key] = self._orthogonality(forms, core, cols, order, varying)
            found = self._orth_memo[local] = ORTHOGONAL[key]
        if found is None:
            return None
        if not varying:
            return cols, 0.0
        K = found
        w = [self.nodes[c].range for c in cols]
        kw = [sum((w[j] * Interval.point(float(K[i, j])) for j in range(len(cols)) if K[i, j] != 0.0), ZERO)
              for i in range(len(cols))]
        size = math.hypot(*(x.mag for x in kw))
        slope = self.nodes[varying[0]].bound
        if not (math.isfinite(size) and math.isfinite(slope)):
            return None
        return cols, _prod(size, slope)

    def _orthogonality(self, forms, core, cols, order, varying):
        """None unless the rows or the columns of C are orthonormal at every angle; then K = C^T C'
        for one varying angle (None unless it is the same at every angle: see _orthogonal), or
        True for constant angles."""
        # every point of the grid at once: C[g, i, j] at the grid's point g
        points = np.array(list(itertools.product(self._ANGLES, repeat=len(order))))
        at: dict = {t: points[:, k] for k, t in enumerate(order)}
        at[-1] = varying[0] if varying else -2
        values: dict = {}
        size = len(points)

        def entry(f, w: int, part: int) -> np.ndarray:
            if w not in f:
                return np.zeros(size)
            sign, c = f[w]
            v = self._coef_value(c, at, values)[part] if c >= 0 else (1.0 - part)
            return np.broadcast_to(sign * np.asarray(v, dtype=float), (size,))

        C = np.stack([np.stack([entry(f, w, 0) for w in cols], axis=-1) for f in forms], axis=1)
        rows_ok = _near(C @ C.transpose(0, 2, 1), np.eye(len(core)))
        cols_ok = _near(C.transpose(0, 2, 1) @ C, np.eye(len(cols)))
        if not (rows_ok or cols_ok):
            return None
        if not varying:
            return True
        # A varying angle a: d(C w) = C dw + C'(a) w da. Where C is square and orthogonal, C' = C K
        # with K = C^T C' skew; where K is the same at every angle (an identity of degree 2 again),
        # |C' w| = |K w|, bounded by interval arithmetic over w's ranges.
        if len(cols) != len(core) or not cols_ok:
            return None
        D = np.stack([np.stack([entry(f, w, 1) for w in cols], axis=-1) for f in forms], axis=1)
        KK = C.transpose(0, 2, 1) @ D
        K = KK[0]
        return K if _near(KK, K) else None
