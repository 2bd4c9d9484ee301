"""min(c, X) and max(c, X) with c constant in p: the slope of X only where the condition holds (see
below); the generated code repeats conditioned_eval at its params (sdflang.bounds, backends/bound.py)."""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from ..intervals import INF, Interval
from ..ir import Graph, Op, Ty
from .angles import select_angles
from .constants import COND_NODES, COND_PIECES, COND_RATIO, SUM_PIECES
from .dual import CASES, FLOATS
from .symmetry import refine_range
from .values import NodeBound, _gradient_free, _is_zero, _meet

# --- min(c, X): the slope of X only where X < c -------------------------------------------------------
# min(c, X) with c constant in p equals c wherever X >= c, so its slope is X's only on the points where
# X < c (max(c, X): where X > c). The ranges of X's parts are narrowed to that condition by one backward
# sweep (a sum's operand by the other's range, a square's root by the square's bound, a product's
# factor by a constant factor, or by the other factor's least value when both are non-negative), and
# the rules of sums and products are applied again with the narrowed ranges, down to the parts below
# which nothing narrows ("leaves"), whose own (refined) bounds hold everywhere. A product of two
# non-negative varying factors that only the condition bounds jointly (w nu < eps) is split into cases:
# geometric pieces of one factor, each of which bounds the other; a sum of two non-negative parts
# under a min (nu1 + w nu3 < eps), into pieces of one summand, each of which leaves the other the
# rest of c. The bound is the largest over the cases. The structure (which parts, which leaves, which
# factor and summand are split) is found at the values analysed and then fixed: the generated code
# (sdflang.bounds, backends/bound.py) repeats the same sweep and rules at the params it is given.
_COND_STRUCT = {Op.ADD, Op.SUB, Op.NEG, Op.MUL, Op.DIV}  # the ops the rules above go through


@dataclass(frozen=True)
class CondStructure:
    """What conditioned_eval needs beyond the ranges: the node whose condition is taken (``node``,
    a min or max), its varying operand ``x`` and constant operand ``const``, the parts above the
    leaves in id order (``struct``, x last), the ``leaves``, the factor split into cases, and the
    summand of x split into cases (x = a + b, both >= 0, under a min)."""

    node: int
    x: int
    const: int
    struct: tuple[int, ...]
    leaves: tuple[int, ...]
    split: int | None
    sum_split: int | None = None


# --- the rules, once for every domain (lipschitz.dual): numpy cases here, text in backends/bound.py ---
def part_ranges(D, graph: Graph, R: dict, order) -> dict:
    """The parts' ranges again from their operands' (a square is not a product of two), each met
    with its own where the meet is not empty: R (node -> (lo, hi)) updated in place."""
    for y in order:
        n = graph.nodes[y]
        ra = [R[z] for z in n.args]
        if n.op is Op.ADD:
            v = D.iadd(ra[0], ra[1])
        elif n.op is Op.SUB:
            v = D.isub(ra[0], ra[1])
        elif n.op is Op.NEG:
            v = D.ineg(ra[0])
        elif n.op is Op.MUL and n.args[0] == n.args[1]:
            lo, hi = D.bind(D.mig(ra[0])), D.bind(D.mag(ra[0]))
            v = (D.bind(D.mul(lo, lo)), D.bind(D.mul(hi, hi)))
        elif n.op is Op.MUL:
            v = D.imul(ra[0], ra[1])
        else:  # a quotient: the whole line where the divisor holds 0
            q = D.imul(ra[0], D.iinv(ra[1]))
            v = (D.bind(D.select(D.has0(*ra[1]), D.ninf, q[0])), D.bind(D.select(D.has0(*ra[1]), D.inf, q[1])))
        R[y] = D.meet_or(R[y], v)
    return R


def narrow(D, graph: Graph, R: dict, order, inside: set[int], tgt: dict, feas):
    """One backward sweep over ``order`` (id order, swept from its end): the ranges the targets
    (node -> (lo, hi)) imply for the nodes of ``inside`` below them, each within its range in R, and
    the flag ``feas`` and-ed with whether every target met is non-empty (cases where it is not have
    no point satisfying the condition)."""
    tgt = dict(tgt)

    def cur(a: int):
        return tgt[a] if a in tgt else R[a]

    def put(a: int, r) -> None:
        nonlocal feas
        if a not in inside:
            return
        m = D.meet(cur(a), r)
        tgt[a] = m
        feas = D.flag_and(feas, D.le(m[0], m[1]))

    zero = D.num(0.0)
    for y in reversed(order):
        t = D.meet(R[y], cur(y))
        feas = D.flag_and(feas, D.le(t[0], t[1]))
        n = graph.nodes[y]
        a = n.args
        if n.op is Op.ADD:
            put(a[0], D.isub(t, cur(a[1])))
            put(a[1], D.isub(t, cur(a[0])))
        elif n.op is Op.SUB:
            put(a[0], D.iadd(t, cur(a[1])))
            put(a[1], D.isub(cur(a[0]), t))
        elif n.op is Op.NEG:
            put(a[0], D.ineg(t))
        elif n.op is Op.MUL and a[0] == a[1]:  # a square's root within +-sqrt of its bound
            feas = D.flag_and(feas, D.ge0(t[1]))
            s = D.bind(D.sqrt(D.max(t[1], zero)))
            put(a[0], (D.bind(D.neg(s)), s))
        elif n.op is Op.MUL:
            for i in (0, 1):
                k, o = cur(a[1 - i]), a[i]
                if a[1 - i] not in inside:  # by a constant factor: t / k, unless k holds 0
                    c = D.has0(*k)
                    inv = (D.bind(D.select(c, zero, D.div(D.num(1.0), k[1]))), D.bind(D.select(c, zero, D.div(D.num(1.0), k[0]))))
                    q = D.imul(t, inv)
                    put(o, (D.bind(D.select(D.has0(*k), D.ninf, q[0])), D.bind(D.select(D.has0(*k), D.inf, q[1]))))
                else:  # both factors >= 0, the other's least value k0 > 0: at most t1 / k0
                    ok = D.both(D.gt0(k[0]), D.ge0(cur(o)[0]), D.lt(t[1], D.inf))
                    put(o, (D.bind(D.select(ok, zero, D.ninf)), D.bind(D.select(ok, D.div(t[1], k[0]), D.inf))))
        elif n.op is Op.DIV and a[1] not in inside:  # by a constant divisor k: t k
            k = cur(a[1])
            q = D.imul(t, k)
            put(a[0], (D.bind(D.select(D.has0(*k), D.ninf, q[0])), D.bind(D.select(D.has0(*k), D.inf, q[1]))))
    return tgt, feas


def cond_bound(D, graph: Graph, R: dict, order, inside: set[int], tgt: dict, leaf: dict, plain: dict):
    """The rules of sums and products over the parts with the narrowed ranges (R met with the
    targets), from the leaves' bounds ``leaf``; each part's bound at most its ``plain`` one (over
    all points): x's (the last of order)."""
    L = dict(leaf)
    zero = D.num(0.0)

    def r(z: int):
        return D.meet(R[z], tgt[z]) if z in tgt else R[z]

    def lz(z: int):
        return L[z] if z in inside else zero

    def mag(z: int):
        return D.bind(D.mag(r(z)))

    def prod(m, b):  # values._prod: 0 times anything is 0
        return D.bind(D.select(D.either(D.eq0(m), D.eq0(b)), zero, D.mul(m, b)))

    def total(a, b):  # values._sum_bound: NaN (inf - inf) is inf
        s = D.bind(D.add(a, b))
        return D.bind(D.select(D.isnan(s), D.inf, s))

    for y in order:
        n = graph.nodes[y]
        a = n.args
        if n.op in (Op.ADD, Op.SUB):
            v = total(lz(a[0]), lz(a[1]))
        elif n.op is Op.NEG:
            v = lz(a[0])
        elif n.op is Op.MUL and a[0] == a[1]:
            v = prod(D.bind(D.mul(D.num(2.0), mag(a[0]))), lz(a[0]))
        elif n.op is Op.MUL:
            v = total(prod(mag(a[1]), lz(a[0])), prod(mag(a[0]), lz(a[1])))
        else:  # a quotient by a constant
            m = D.bind(D.mig(r(a[1])))
            v = D.bind(D.select(D.eq0(m), D.inf, D.div(lz(a[0]), m)))
        L[y] = D.bind(D.min(v, plain[y]))
    return L[order[-1]]


def _pairs(rng: dict[int, Interval]) -> dict:
    return {a: (r.lo, r.hi) for a, r in rng.items()}


def _narrow_v(graph: Graph, rng: dict[int, Interval], order, inside: set[int], tgt: dict, n: int, R=None):
    """:func:`narrow` for ``n`` cases at once: ``tgt`` maps nodes to (lo, hi) arrays of n (or to
    Intervals, the same in every case). Returns the targets as (lo, hi) pairs of arrays of n (or of
    floats, where the same in every case) and a mask of the cases whose targets can all be met (the
    other cases' values are left as they fell). n = 0: one case, in floats, and a bool."""
    tgt = {a: (r.lo, r.hi) if isinstance(r, Interval) else r for a, r in tgt.items()}
    R = _pairs(rng) if R is None else R
    if not n:
        return narrow(FLOATS, graph, R, order, inside, tgt, True)
    with np.errstate(all="ignore"):
        t, ok = narrow(CASES, graph, R, order, inside, tgt, np.ones(n, dtype=bool))
    return t, np.broadcast_to(ok, (n,))


def _narrow(graph: Graph, rng: dict[int, Interval], order, inside: set[int],
            tgt: dict[int, Interval]) -> dict[int, Interval] | None:
    """One backward sweep over ``order`` (id order, swept from its end): the ranges the targets imply
    for the nodes of ``inside`` (the varying ones) below them, each within its range; None when a
    target cannot be met (no point satisfies the condition). (:func:`_narrow_v` for one case.)"""
    t, ok = _narrow_v(graph, rng, order, inside, tgt, 0)
    return {a: Interval(*v) for a, v in t.items()} if ok else None


def cond_target(graph: Graph, st: CondStructure, rng: dict[int, Interval]) -> Interval:
    """The condition on x: at most sup c under a min, at least inf c under a max (within x's range)."""
    c = rng[st.const]
    lim = Interval(-INF, c.hi) if graph.nodes[st.node].op is Op.MIN else Interval(c.lo, INF)
    return _meet(rng[st.x], lim)


def cond_pieces(hi: float) -> list[tuple[float, float]]:
    """The cases of a split factor with values in [0, hi]: [0, hi r^-(K-1)], then geometric pieces of
    ratio r = COND_RATIO up to hi (the last ends at hi itself)."""
    edges = [0.0] + [hi * COND_RATIO ** -k for k in range(COND_PIECES - 1, 0, -1)] + [hi]
    return list(zip(edges, edges[1:]))


def sum_edges(hi: float) -> np.ndarray:
    """The edges of a split summand's cases over [0, hi]: hi sin^2(theta) at theta = 2 atan(j / K),
    j = 0 .. K (K = SUM_PIECES), in rationals, 4 t^2 / (1 + t^2)^2 with t = j / K, so every backend
    computes the same edges with + * / alone; the last is hi itself. (Two summands whose slopes grow
    as the square roots of their values, a and c - a, add up to at most the hypotenuse of their
    largest slopes: the pieces of the quarter circle find it.)"""
    t = np.arange(SUM_PIECES + 1, dtype=np.float64) / float(SUM_PIECES)
    q = 1.0 + t * t
    e = hi * (4.0 * (t * t) / (q * q))
    e[-1] = hi
    return e


def cond_fractions() -> np.ndarray:
    """cond_pieces' edges over [0, 1] (times hi: the edges over [0, hi])."""
    K = COND_PIECES
    return np.array([0.0] + [COND_RATIO ** -k for k in range(K - 1, 0, -1)] + [1.0])


def _rows(t: dict, n: int, take) -> dict:
    """The cases ``take`` (an index array) of targets of n cases."""
    return {a: (np.broadcast_to(v[0], (n,))[take], np.broadcast_to(v[1], (n,))[take]) for a, v in t.items()}


def conditioned_eval(graph: Graph, st: CondStructure, rng: dict[int, Interval], leaf_bounds: dict[int, float],
                     plain: dict[int, float]) -> tuple[float, int]:
    """The bound of the structure at these ranges (of every node under st.node), with the leaves'
    bounds, and ``plain``, a bound of each part over all points (each part's bound is the smaller);
    and the number of cases whose condition can hold. The cases: the pieces of the split summand
    (sum_edges), each cut into the pieces of the split factor (cond_pieces), all narrowed at once."""
    order = list(st.struct)
    inside = set(st.struct) | set(st.leaves)
    R = part_ranges(FLOATS, graph, _pairs(rng), order)
    rng = {a: Interval(*r) for a, r in R.items()}

    def span(t: dict, a: int, n: int):
        lo, hi = t[a] if a in t else (rng[a].lo, rng[a].hi)
        return np.broadcast_to(lo, (n,)), np.broadcast_to(hi, (n,))

    cases, ok = _narrow_v(graph, rng, order, inside, {st.x: cond_target(graph, st, rng)}, 1, R)
    n = 1
    if ok[0] and st.sum_split is not None:
        lo, hi = (float(v[0]) for v in span(cases, st.sum_split, 1))
        if 0.0 <= lo and hi < INF:
            e = sum_edges(hi)
            n = len(e) - 1
            start = _rows(cases, 1, np.zeros(n, dtype=np.intp))
            start[st.sum_split] = (np.maximum(lo, e[:-1]), np.minimum(hi, e[1:]))
            cases, ok = _narrow_v(graph, rng, order, inside, start, n, R)
    keep = np.flatnonzero(ok)
    cases, n = _rows(cases, n, keep), len(keep)
    if n and st.split is not None:
        blo, bhi = span(cases, st.split, n)
        whole = np.flatnonzero(~((0.0 <= bhi) & (bhi < INF) & (blo >= 0.0)))  # (no cases: not a factor >= 0 here)
        cut = np.flatnonzero((0.0 <= bhi) & (bhi < INF) & (blo >= 0.0))
        f = cond_fractions()
        k = len(f) - 1
        start = _rows(cases, n, np.repeat(cut, k))
        h = np.repeat(bhi[cut], k)
        start[st.split] = (np.maximum(np.repeat(blo[cut], k), h * np.tile(f[:-1], len(cut))),
                           np.minimum(h, h * np.tile(f[1:], len(cut))))
        if len(cut):
            last = np.arange(k - 1, k * len(cut), k)
            start[st.split][1][last] = h[last]  # (the last piece ends at hi itself)
        pieces, ok = _narrow_v(graph, rng, order, inside, start, len(cut) * k, R)
        keep = np.flatnonzero(ok)
        rest = _rows(cases, n, whole)
        pieces = _rows(pieces, len(cut) * k, keep)
        cases = {a: (np.concatenate([span(rest, a, len(whole))[0], span(pieces, a, len(keep))[0]]),
                     np.concatenate([span(rest, a, len(whole))[1], span(pieces, a, len(keep))[1]]))
                 for a in set(rest) | set(pieces)}
        n = len(whole) + len(keep)
    if n == 0:
        return 0.0, 0
    with np.errstate(all="ignore"):
        x = cond_bound(CASES, graph, R, order, inside, cases, {a: np.full(n, leaf_bounds[a]) for a in st.leaves},
                       plain)
    return max(0.0, float(np.max(x))), n


def conditioned_operand(graph: Graph, nodes: dict[int, NodeBound], nid: int) -> tuple[int, int] | None:
    """For min(c, X) or max(c, X) with c constant in p and X varying: (X, c); None otherwise."""
    n = graph.nodes[nid]
    if n.op not in (Op.MIN, Op.MAX) or n.ty is not Ty.F or n.args[0] == n.args[1]:
        return None
    free = [a for a in n.args if _gradient_free(nodes[a])]
    if len(free) != 1 or _is_zero(nodes[n.args[1] if free[0] == n.args[0] else n.args[0]].grad):
        return None
    return (n.args[1] if free[0] == n.args[0] else n.args[0]), free[0]


def _varying_nodes(graph: Graph, nodes: dict[int, NodeBound], x: int) -> list[int] | None:
    """The nodes that vary with p from x down, in id order (x last), or None when there are too many
    or one is not a plain float operation."""
    seen: set[int] = set()
    todo = [x]
    while todo:
        y = todo.pop()
        if y in seen or _gradient_free(nodes[y]):
            continue
        yn = graph.nodes[y]
        if yn.ty is not Ty.F or graph.reductions_of(y) or yn.op in (Op.REDUCE, Op.CELL) or len(seen) >= COND_NODES:
            return None
        seen.add(y)
        todo.extend(yn.args)
    return sorted(seen)


def conditioned_structure(graph: Graph, nodes: dict[int, NodeBound], nid: int) -> CondStructure | None:
    """The structure of a min / max node's condition (see above), found at these nodes' ranges: a
    sweep over all of X's varying parts; the product nearest X whose factors it leaves unbounded
    (both from 0) gives the split factor; the products with a factor that some case narrows, and the
    sums and constant factors above them, are the parts; their other operands are the leaves. None
    when the node is not such a min / max, or nothing narrows."""
    ops = conditioned_operand(graph, nodes, nid)
    if ops is None:
        return None
    x, const = ops
    sub = _varying_nodes(graph, nodes, x)
    if sub is None or graph.nodes[x].op not in _COND_STRUCT:
        return None
    rng = {i: nodes[i].range for i in graph.reachable([nid])}
    inside = set(sub)
    trial = CondStructure(nid, x, const, tuple(sub), (), None)
    target = cond_target(graph, trial, rng)
    if target == rng[x]:
        return None
    first = _narrow(graph, rng, sub, inside, {x: target})
    if first is None:
        return CondStructure(nid, x, const, (x,), (), None)  # never holds: the min is its constant
    split = None
    for y in reversed(sub):
        yn = graph.nodes[y]
        if yn.op is Op.MUL and yn.args[0] != yn.args[1] and all(a in inside for a in yn.args):
            r = [first.get(a, rng[a]) for a in yn.args]
            if first.get(y, rng[y]).hi < INF and all(q.lo == 0.0 and 0.0 < q.hi < INF for q in r):
                split = yn.args[0]
                break
    # a sum of two non-negative parts under a min: one summand is split into cases (sum_edges), the
    # one without the split factor (the other's bound is then c less that piece's least value)
    sum_split = None
    xn = graph.nodes[x]
    if xn.op is Op.ADD and graph.nodes[nid].op is Op.MIN and xn.args[0] != xn.args[1] and all(a in inside for a in xn.args):
        r = [first.get(a, rng[a]) for a in xn.args]
        if all(q.lo >= 0.0 and q.hi < INF for q in r):
            sum_split = next((a for a in xn.args if split is None or split not in graph.reachable([a])), None)
    narrowed = {y for y, t in first.items() if t != rng[y]}
    if sum_split is not None:  # (what a middle piece narrows)
        t = _narrow(graph, rng, sub, inside, {**first, sum_split: Interval(0.0, 0.5 * first.get(sum_split, rng[sum_split]).hi)})
        if t is not None:
            narrowed |= {y for y, v in t.items() if v != rng[y]}
    if split is not None:  # (what the first, the middle and the last case narrow: the others are alike)
        pieces = cond_pieces(first.get(split, rng[split]).hi)
        for lo, hi in (pieces[0], pieces[len(pieces) // 2], pieces[-1]):
            t = _narrow(graph, rng, sub, inside, {**first, split: Interval(lo, hi)})
            if t is not None:
                narrowed |= {y for y, v in t.items() if v != rng[y]}
    # only the product rule uses ranges: the products with a narrowed factor, and what is above them
    below: set[int] = set()
    for y in sub:
        yn = graph.nodes[y]
        if yn.op is Op.MUL and any(a in narrowed for a in yn.args) or (
                yn.op in _COND_STRUCT and not (yn.op is Op.DIV and yn.args[1] in inside)
                and any(a in below for a in yn.args)):
            below.add(y)
    struct, todo = set(), [x]
    while todo:
        y = todo.pop()
        if y in struct or y not in below:
            continue
        struct.add(y)
        todo.extend(a for a in graph.nodes[y].args if a in inside)
    if x not in struct:
        return None
    leaves = sorted({a for y in struct for a in graph.nodes[y].args if a in inside and a not in struct})
    return CondStructure(nid, x, const, tuple(sorted(struct)), tuple(leaves),
                         split if split in struct or split in leaves else None,
                         sum_split if sum_split in struct or sum_split in leaves else None)


def conditioned_norm(graph: Graph, nodes: dict[int, NodeBound], nid: int, leaf) -> tuple[float, int, str] | None:
    """The static rule for a min / max node: its structure, each leaf bounded by ``leaf(node, k)``
    (the refined bound over all points, with 1 / k of the budget for each of the k leaves), and
    conditioned_eval at the nodes' ranges; (bound, cases, what the cases are), or None where it
    does not apply."""
    st = conditioned_structure(graph, nodes, nid)
    if st is None or not all(math.isfinite(nodes[a].bound) for a in st.leaves):
        return None  # (an unbounded part: its refinement over the angles cannot bound it either)
    bounds = {a: min(leaf(a, len(st.leaves)), nodes[a].bound) for a in st.leaves}
    rng = {i: nodes[i].range for i in graph.reachable([nid])}
    first = _narrow(graph, rng, list(st.struct), set(st.struct) | set(st.leaves),
                    {st.x: cond_target(graph, st, rng)}) or {}
    for a in st.leaves:  # a trigonometric sum's range over its angles (the gyroid's: 1.5, not 3)
        if first.get(a, rng[a]) != rng[a]:
            continue  # the condition itself bounds it (every case narrows it at least this far)
        angles = select_angles(graph, a, nodes)
        if angles and len(angles) <= 3:
            m = refine_range(graph, a, nodes, angles)
            r = _meet(rng[a], Interval(-m, m)) if m is not None else rng[a]
            rng[a] = r if r.lo <= r.hi else rng[a]
    bound, cases = conditioned_eval(graph, st, rng, bounds, {y: nodes[y].bound for y in st.struct})
    kinds = [k for k, on in (("pieces of one summand", st.sum_split is not None),
                             ("pieces of one factor", st.split is not None)) if on]
    return bound, cases, (" (" + ", each cut into ".join(kinds) + ")") if kinds else ""
