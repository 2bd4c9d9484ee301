"""The symmetries of |grad f| (or of f^2) as a function of its angles, and the branch and bound over
the fundamental boxes they leave (refine_symmetric for the gradient, refine_range for the value)."""

from __future__ import annotations

import functools
import itertools
import math

import numpy as np

from ..ir import Graph, Op
from .boxes import box_fixed, box_grad, box_norms, box_value, multiple_of
from .caches import REPRESENTATIVES
from .constants import (
    MAX_BOXES,
    RANGE_BOXES,
    SEARCH_BATCH,
    SEARCH_CENTRES,
    SEARCH_START,
    SEARCH_TOL,
    SUBDIVIDED_MAX,
    SYMMETRY_MAX_POINTS,
    SYMMETRY_TOL,
)
from .domain import HALF_PI_, TWO_PI_, grid_indices
from .values import NodeBound


def trig_degrees(graph: Graph, root: int, nodes: dict[int, NodeBound], angles: list[int]) -> list[int] | None:
    """Per boxed angle, the degree of node ``root`` as a trigonometric polynomial in the angles
    (``sin(n a)`` and ``cos(n a)`` have degree |n| in ``a``; products add degrees, sums take the
    larger), or None when it is not one: an op other than arithmetic, sin and cos, a division
    by a non-constant, or sin/cos of an argument that varies but is not a boxed angle. Leaves
    count as constants; :func:`angle_symmetries` checks that they are."""
    index = {a: k for k, a in enumerate(angles)}
    m = len(angles)
    deg: dict[int, tuple[int, ...] | None] = {}
    none = (0,) * m
    for i in graph.reachable([root]):
        n = graph.nodes[i]
        if n.op in (Op.CONST, Op.PARAM, Op.POINT):
            deg[i] = none
            continue
        d = [deg[a] for a in n.args]
        if any(x is None for x in d):
            deg[i] = None
        elif n.op in (Op.ADD, Op.SUB):
            deg[i] = tuple(max(x, y) for x, y in zip(*d))
        elif n.op is Op.NEG:
            deg[i] = d[0]
        elif n.op is Op.MUL:
            deg[i] = tuple(x + y for x, y in zip(*d))
        elif n.op is Op.DIV:
            deg[i] = d[0] if d[1] == none else None
        elif n.op in (Op.SIN, Op.COS):
            u = n.args[0]
            k, mult = index.get(u), 1
            if k is None and (mo := multiple_of(graph, u)) is not None and mo[1] in index:
                mult, k = mo[0], index[mo[1]]
            if k is not None:
                # the angle's own gradient must not vary with the angles: G holds cos(u) grad u,
                # whose degree the angle's box does not show (p.x + cos(4 p.y) is boxed alone)
                base = u if u in index else mo[1]
                deg[i] = (tuple(abs(mult) if j == k else 0 for j in range(m))
                          if deg.get(u, none) == none and deg.get(base, none) == none else None)
            else:
                r = nodes[u].range
                deg[i] = none if r.lo == r.hi else None
        else:
            deg[i] = None
    out = deg[root]
    return None if out is None else list(out)


def angle_symmetries(graph: Graph, root: int, nodes: dict[int, NodeBound], angles: list[int],
                     value: bool = False, fixed=None) -> list[tuple[tuple[int, ...], tuple[int, ...], tuple[int, ...]]] | None:
    """The maps T(t)_k = s_k t_{P(k)} + q_k pi / 2 of the angles (P a permutation, s_k = +-1,
    q_k in 0..3) under which |G|^2 is invariant, G being the gradient in p as a function of the
    angles; as (P, s, q) triples, the identity first. None when G is not such a function.

    The check is exact. G must be a trigonometric polynomial of the angles alone: its degrees
    come from the structure (:func:`trig_degrees`), and its interval value at every check point
    must be a single number (no other input moves it). Then |G|^2(T t) - |G|^2(t) is a
    trigonometric polynomial of degree at most D = 2 max deg in each angle, and one that
    vanishes on an equispaced grid of M >= 2 D + 1 points per angle is zero: its coefficients are
    the grid's discrete Fourier transform. M is a multiple of 4, so every T maps the grid to
    itself, and all shifts q of one (P, s) are tested at once by a cross-correlation. With
    ``value``, the maps under which the node's own square is invariant (for its range)."""
    m = len(angles)
    if not 1 <= m <= 3:
        return None
    degrees = trig_degrees(graph, root, nodes, angles)
    if degrees is None or max(degrees) == 0:
        return None
    big_d = 2 * max(degrees)
    M = 4 * -(-(2 * big_d + 1) // 4)
    if M**m > SYMMETRY_MAX_POINTS:
        return None
    ticks = np.arange(M) * (TWO_PI_ / M)
    grid = grid_indices(M, m)
    at = [ticks[g] for g in grid]
    g = [box_value(graph, root, nodes, angles, at, at, fixed)] if value else box_grad(graph, root, nodes, angles, at, at,
                                                                                       fixed)
    lo = np.stack([x[0] for x in g])
    hi = np.stack([x[1] for x in g])
    scale = float(np.max(np.maximum(abs(lo), abs(hi)))) if lo.size else 0.0
    if not (math.isfinite(scale) and scale > 0) or float(np.max(hi - lo)) > 1e-12 * scale:
        return None
    mid = 0.5 * (lo + hi)
    A = np.sum(mid * mid, axis=0).reshape((M,) * m)
    tol = SYMMETRY_TOL * float(np.max(A))
    flat = A.ravel()
    maps, shifts, inv, shifted_at = symmetry_tables(M, m)
    # B_c[i] = A[T0^-1 i] with T0(j)_k = s_k j_P(k); A(T t) = A(t) on the grid iff A[i + q] = B_c[i]
    # for every i (q the shift in grid steps). The squared distances of every (map, shift) pair
    # come from one product of matrices, which screens the candidates; each is then checked
    # point by point.
    B = flat[inv]  # (maps, N)
    shifted = flat[shifted_at]  # (shifts, N)
    sq = float(np.sum(flat * flat))
    dist = sq + np.sum(B * B, axis=1)[None, :] - 2.0 * (shifted @ B.T)  # (shifts, maps)
    cand = np.argwhere(dist <= 1e-6 * sq)
    if len(cand) == 0:
        return []
    ok = np.max(abs(shifted[cand[:, 0]] - B[cand[:, 1]]), axis=1) <= tol
    found = [(maps[c][0], maps[c][1], shifts[k]) for (k, c), good in zip(cand.tolist(), ok) if good]
    found.sort(key=lambda x: (x[0] != tuple(range(m)) or x[1] != (1,) * m or x[2] != (0,) * m, x))
    return found


@functools.lru_cache(maxsize=16)
def symmetry_tables(M: int, m: int):
    """For a grid of M^m points: the signed permutations, the quarter shifts, and as flat indices
    the points T0^-1 i of each signed permutation and i + q of each shift (constants of M and m)."""
    weights = M ** np.arange(m - 1, -1, -1)
    maps = [(perm, signs) for perm in itertools.permutations(range(m)) for signs in itertools.product((1, -1), repeat=m)]
    shifts = list(itertools.product(range(4), repeat=m))
    ticks = np.arange(M)
    # A flat index is sum_k w_k i_k, so both tables are sums of one small table per axis, broadcast
    # over the grid (a point's coordinates in C order): T0^-1 i has coordinate perm[k] equal to
    # s_k i_k mod M, and i + q has coordinate k equal to i_k + q_k mod M
    inv = np.zeros((len(maps),) + (M,) * m, dtype=np.int64)
    for k in range(m):
        per_map = np.array([weights[perm[k]] * ((signs[k] * ticks) % M) for perm, signs in maps])  # (maps, M)
        inv += per_map.reshape((len(maps),) + tuple(M if j == k else 1 for j in range(m)))
    shifted = np.zeros((4,) * m + (M,) * m, dtype=np.int64)
    for k in range(m):
        per_shift = weights[k] * ((ticks[None, :] + (M // 4) * np.arange(4)[:, None]) % M)  # (4, M)
        shifted += per_shift.reshape(tuple(4 if j == k else 1 for j in range(m)) + tuple(M if j == k else 1 for j in range(m)))
    return maps, shifts, inv.reshape(len(maps), -1), shifted.reshape(4**m, -1)


def orbit_representatives(symmetries, s: int, m: int) -> np.ndarray:
    """The boxes (flat indices of a grid of s^m boxes of [0, 2 pi)^m, s a multiple of 4) that are
    the smallest of their orbit under the maps: every box is the image of one of them (read-only,
    remembered by the maps)."""
    key = (tuple(symmetries), s, m)
    hit = REPRESENTATIVES.get(key)
    if hit is None:
        if len(REPRESENTATIVES) >= SUBDIVIDED_MAX:
            REPRESENTATIVES.clear()
        hit = REPRESENTATIVES[key] = _orbit_representatives(symmetries, s, m)
        hit.flags.writeable = False
    return hit


def _orbit_representatives(symmetries, s: int, m: int) -> np.ndarray:
    idx = np.indices((s,) * m).reshape(m, -1)
    perms = np.array([x[0] for x in symmetries])  # (G, m)
    signs = np.array([x[1] for x in symmetries])[:, :, None]
    shifts = np.array([x[2] for x in symmetries])[:, :, None] * (s // 4)
    b = idx[perms]  # (G, m, N): b[g, k] = box index along P(k)
    b = (np.where(signs > 0, b, s - 1 - b) + shifts) % s
    flat = np.tensordot(s ** np.arange(m - 1, -1, -1), b, axes=([0], [1]))  # (G, N)
    best = flat.min(axis=0)
    return np.flatnonzero(best == np.arange(s**m))


def refine_symmetric(graph: Graph, root: int, nodes: dict[int, NodeBound], angles: list[int],
                     max_boxes: int = MAX_BOXES, tol: float = SEARCH_TOL, floor: float = 0.0,
                     info: dict | None = None) -> float | None:
    """The angle refinement for a gradient norm with symmetries (:func:`angle_symmetries`; None
    when it has none), by branch and bound over a fundamental set of boxes.

    It starts from the boxes of a coarse grid that represent their orbits: by the symmetry the
    sup of |G| over a box's images is the sup over the box, so the representatives' bounds bound
    the whole torus. Then, round by round, the worse half of the boxes whose bound exceeds the
    largest value of |G| found at a box centre by more than ``tol`` (and exceeds ``floor``, a
    bound known elsewhere that refining below gains nothing) are halved in every angle, while the
    total stays within ``max_boxes`` evaluations. A box that is not split keeps its bound; the
    result is the largest bound over the final boxes, whose orbits cover [0, 2 pi)^m. ``info``
    receives the number of symmetries and of boxes evaluated."""
    m = len(angles)
    fixed = box_fixed(graph, root, nodes, angles)
    symmetries = angle_symmetries(graph, root, nodes, angles, fixed=fixed)
    if symmetries is None or len(symmetries) < 2:
        return None

    def evaluate(new_lo, new_hi):
        # |G| at box centres (a lower bound of its sup): of the new boxes with the largest bounds,
        # where the sup will be, or of all of them, evaluated with the boxes, while a batch is small
        # enough that one evaluation's overhead outweighs the extra points
        n = len(new_lo)
        if n <= SEARCH_CENTRES:
            mid = 0.5 * (new_lo + new_hi)
            both = box_norms(graph, root, nodes, angles, list(np.concatenate([new_lo, mid]).T),
                             list(np.concatenate([new_hi, mid]).T), fixed, quarters=True)
            return both[:n], both[n:]
        upper = box_norms(graph, root, nodes, angles, list(new_lo.T), list(new_hi.T), fixed, quarters=True)
        top = np.argsort(-upper, kind="stable")[:SEARCH_CENTRES]
        mid = list((0.5 * (new_lo[top] + new_hi[top])).T)
        return upper, box_norms(graph, root, nodes, angles, mid, mid, fixed, quarters=True)

    got = _orbit_search(symmetries, m, evaluate, max_boxes, tol, floor)
    if got is None:
        return None
    if info is not None:
        info.update(symmetries=len(symmetries), boxes=got[1])
    return got[0]


def _orbit_search(symmetries, m: int, evaluate, max_boxes: int, tol: float, floor: float = 0.0) -> tuple[float, int] | None:
    """The branch and bound of refine_symmetric and refine_range over the boxes of [0, 2 pi)^m that
    represent the orbits of the symmetries: ``evaluate(lo, hi)`` gives upper bounds over the boxes
    and lower bounds (values at centres); round by round the worse half of the boxes whose bound
    exceeds the best lower bound by more than ``tol`` (and exceeds ``floor``) are halved in every
    angle, within ``max_boxes`` evaluations. (The largest bound over the final boxes, the boxes
    evaluated), or None when a bound is not finite."""
    s = SEARCH_START
    edges = np.linspace(0.0, TWO_PI_, s + 1)
    reps = orbit_representatives(symmetries, s, m)
    grid = [g[reps] for g in grid_indices(s, m)]
    new_lo = np.stack([edges[g] for g in grid], axis=1)
    new_hi = np.stack([edges[g + 1] for g in grid], axis=1)
    lo, hi, upper = new_lo[:0], new_hi[:0], np.empty(0)
    used, found = 0, 0.0
    corners = np.array(list(itertools.product((0, 1), repeat=m)), dtype=bool)
    while True:
        new_upper, at_centres = evaluate(new_lo, new_hi)
        if not np.all(np.isfinite(new_upper)):
            return None
        used += len(new_lo)
        found = max(found, float(np.max(at_centres)))
        lo, hi, upper = np.concatenate([lo, new_lo]), np.concatenate([hi, new_hi]), np.concatenate([upper, new_upper])
        cand = np.flatnonzero(upper > max(found * (1.0 + tol), floor))
        room = max(0, max_boxes - used) // 2**m
        if len(cand) == 0 or room == 0:
            return float(np.max(upper)), used
        # the worst half of the candidates (at least SEARCH_BATCH of them) are halved in every angle
        take = min(room, max(SEARCH_BATCH, (len(cand) + 1) // 2), len(cand))
        split = cand[np.argsort(-upper[cand], kind="stable")[:take]]
        smid = 0.5 * (lo[split] + hi[split])
        new_lo = np.where(corners[None, :, :], smid[:, None, :], lo[split][:, None, :]).reshape(-1, m)
        new_hi = np.where(corners[None, :, :], hi[split][:, None, :], smid[:, None, :]).reshape(-1, m)
        keep = np.ones(len(upper), dtype=bool)
        keep[split] = False
        lo, hi, upper = lo[keep], hi[keep], upper[keep]


def refine_range(graph: Graph, root: int, nodes: dict[int, NodeBound], angles: list[int],
                 max_boxes: int = RANGE_BOXES, tol: float = SEARCH_TOL) -> float | None:
    """sup |node| over the torus of its (at most 3) angles, taken as independent, for a node that
    is a trigonometric polynomial of them: branch and bound over the fundamental boxes of the
    symmetries of its square (:func:`angle_symmetries` with ``value``), as :func:`refine_symmetric`
    does for the gradient: the largest |value| over the final boxes, whose orbits cover the torus.
    None when it has no symmetry but the identity or a box is unbounded. First the quarter points
    of the angles (multiples of pi / 2, where trigonometric sums peak): where one reaches the
    node's plain range (the gyroid-like sin a sin b + ... at pi / 2: 3), no search can go below it."""
    m = len(angles)
    whole = nodes[root].range.mag
    fixed = box_fixed(graph, root, nodes, angles)
    quarter = [q * HALF_PI_ for q in grid_indices(4, m)]
    with np.errstate(all="ignore"):
        vlo, vhi = box_value(graph, root, nodes, angles, quarter, quarter, fixed)
    reached = np.where((vlo <= 0) & (vhi >= 0), 0.0, np.minimum(abs(vlo), abs(vhi)))  # |value| at least
    if math.isfinite(whole) and float(np.max(reached)) >= whole * (1.0 - 1e-9):
        return whole
    symmetries = angle_symmetries(graph, root, nodes, angles, value=True, fixed=fixed)
    if symmetries is None or len(symmetries) < 2:
        return None

    def evaluate(new_lo, new_hi):
        n = len(new_lo)
        mid = 0.5 * (new_lo + new_hi)
        vlo, vhi = box_value(graph, root, nodes, angles, list(np.concatenate([new_lo, mid]).T),
                             list(np.concatenate([new_hi, mid]).T), fixed, quarters=True)
        mags = np.maximum(abs(vlo), abs(vhi))
        return mags[:n], mags[n:]

    got = _orbit_search(symmetries, m, evaluate, max_boxes, tol)
    return None if got is None else got[0]
