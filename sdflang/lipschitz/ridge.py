"""Sums of functions of linear forms: the gradient of such a sum lies in the zonotope of its terms'
directions (ridge_bound)."""

from __future__ import annotations

import math

import numpy as np

from ..intervals import INF, Interval
from ..ir import Graph, Op, Ty
from .constants import RIDGE_GENERATORS, RIDGE_PARALLEL, RIDGE_TERMS
from .values import ONE, NodeBound, _gradient_free

# --- sums of functions of linear forms -------------------------------------------------------------
# A term h(u . p) of a sum has its gradient h'(u . p) u along the fixed direction u; the intervals of
# the gradient's components lose that: sin(u . p) + sin(v . p) gets the box with corners
# +-(|u_j| + |v_j|), whose corners no point reaches unless u and v are parallel or orthogonal. Treating
# the terms' slopes along their directions as independent (a superset of what the points give, so
# sound), the gradient lies in a zonotope: c + sum_m r_m [-1, 1] d_m. Its largest norm is at one of its
# vertices, the sign choices of the generators.
RIDGE_HOW = "by the directions of its terms: a sum of functions of linear forms, maximized over the vertices of the zonotope of their gradients"


def _cross_norm(a: tuple, b: tuple) -> float:
    return math.hypot(a[1] * b[2] - a[2] * b[1], a[2] * b[0] - a[0] * b[2], a[0] * b[1] - a[1] * b[0])


def _directions(graph: Graph, root: int, nodes: dict[int, NodeBound]) -> dict[int, tuple | None]:
    """For each float node under root whose gradient is not zero: a unit vector d when the gradient is
    parallel to d at every point (an affine node, whose gradient intervals are points, or a function of
    such nodes with parallel gradients), else None."""
    out: dict[int, tuple | None] = {}
    for nid in graph.reachable([root]):
        n = graph.nodes[nid]
        nb = nodes.get(nid)
        if nb is None or n.ty is not Ty.F or _gradient_free(nb):
            continue
        if nb.jumps or graph.reductions_of(nid) or n.op in (Op.REDUCE, Op.CELL, Op.REACH):
            out[nid] = None
            continue
        g0, g1, g2 = nb.grad
        if g0.lo == g0.hi and g1.lo == g1.hi and g2.lo == g2.hi:
            norm = math.hypot(g0.lo, g1.lo, g2.lo)
            out[nid] = (g0.lo / norm, g1.lo / norm, g2.lo / norm) if 0.0 < norm < INF else None
            continue
        d = None
        for a in n.args:
            if a not in out:
                if graph.nodes[a].ty is not Ty.F and not _gradient_free(nodes[a]):
                    d = None
                    break
                continue
            da = out[a]
            if da is None or d is not None and _cross_norm(d, da) > RIDGE_PARALLEL:
                d = None
                break
            if d is None:
                d = da
        out[nid] = d
    return out


def ridge_bound(graph: Graph, root: int, nodes: dict[int, NodeBound]) -> float | None:
    """A gradient bound for a sum whose terms have fixed directions (see above), or None when fewer
    than two directions appear, or the sum has too many terms."""
    dirs = _directions(graph, root, nodes)
    terms: list[tuple[int, Interval]] = []
    todo = [(root, ONE)]
    while todo:
        nid, w = todo.pop()
        n, nb = graph.nodes[nid], nodes[nid]
        if _gradient_free(nb):
            continue
        if dirs.get(nid) is not None:  # one direction already (the parts' sum was bounded as a whole)
            terms.append((nid, w))
        elif n.ty is Ty.F and n.op in (Op.ADD, Op.SUB):
            todo.append((n.args[0], w))
            todo.append((n.args[1], w if n.op is Op.ADD else -w))
        elif n.ty is Ty.F and n.op is Op.NEG:
            todo.append((n.args[0], -w))
        elif n.ty is Ty.F and n.op is Op.MUL and any(_gradient_free(nodes[a]) for a in n.args):
            k, other = n.args if _gradient_free(nodes[n.args[0]]) else n.args[::-1]
            todo.append((other, w * nodes[k].range))
        elif (n.ty is Ty.F and n.op is Op.DIV and _gradient_free(nodes[n.args[1]])
              and not nodes[n.args[1]].range.contains(0.0)):
            todo.append((n.args[0], w / nodes[n.args[1]].range))
        elif n.op is Op.SELECT and nodes[n.args[0]].range.lo == nodes[n.args[0]].range.hi:
            todo.append((n.args[1] if nodes[n.args[0]].range.lo != 0.0 else n.args[2], w))
        else:
            terms.append((nid, w))
        if len(terms) > RIDGE_TERMS:
            return None
    centre = np.zeros(3)
    gens: list[tuple[tuple, float]] = []  # (unit direction, radius)
    axes = np.zeros(3)  # radii of the axis-aligned generators (terms without a direction)
    for nid, w in terms:
        d = dirs.get(nid)
        g = nodes[nid].grad
        if d is None:
            for j in range(3):
                r = w * g[j]
                if not (math.isfinite(r.lo) and math.isfinite(r.hi)):
                    return None
                centre[j] += 0.5 * (r.lo + r.hi)
                axes[j] += 0.5 * (r.hi - r.lo)
            continue
        j = max(range(3), key=lambda i: abs(d[i]))
        s = w * (g[j] / Interval.point(d[j]))  # the slope along d: grad = s d
        if not (math.isfinite(s.lo) and math.isfinite(s.hi)):
            return None
        centre += 0.5 * (s.lo + s.hi) * np.array(d)
        r = 0.5 * (s.hi - s.lo)
        for i, (e, q) in enumerate(gens):
            if _cross_norm(d, e) <= RIDGE_PARALLEL:
                gens[i] = (e, q + r)
                break
        else:
            gens.append((d, r))
    gens = [(e, q) for e, q in gens if q > 0.0]
    if len(gens) < 2:
        return None
    gens.sort(key=lambda t: -t[1])
    keep = RIDGE_GENERATORS - 3
    for e, q in gens[keep:]:  # the smallest generators go into their bounding box
        axes += q * np.abs(np.array(e))
    gens = gens[:keep] + [(tuple(np.eye(3)[j]), float(axes[j])) for j in range(3) if axes[j] > 0.0]
    G = np.array([[q * x for x in e] for e, q in gens])
    k = len(gens)
    signs = 1.0 - 2.0 * ((np.arange(1 << k)[:, None] >> np.arange(k)[None, :]) & 1)
    best = float(np.max(np.linalg.norm(centre + signs @ G, axis=1)))
    return best if math.isfinite(best) else None
