"""The runtime bound of a composition ``c h(Y(p) / m)`` through a warp ``Y`` (sdflang.rescale's
chain parts): ``|c| h |J_Y|``, with ``h``'s bound from a table and ``|J_Y|`` computed at the values.

Where the warp's ops are those of the interval code (+ - * / neg, sin, cos, min, max, abs, length:
the multiphase warp ``q A D(q)`` with ``q`` a clamped point), the code runs the forward interval
gradient of Y's components at the param values, over a grid of boxes of its angles, and bounds
the spectral norm of the matrix of their magnitudes (:func:`spectral_bound`) in each box. Otherwise,
where the warp is affine in ranged param components, ``Y = A + sum_t theta_t B_t``
(rescale.affine_split), tables of ``|J_A|`` and of each ``|J_B_t|`` are summed,
``|J_Y| <= |J_A| + sum_t |theta_t| |J_B_t|`` (noise_pile, whose warp reads a noise).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from . import rescale
from .bounds import (
    TABLE_WORK,
    BoundTable,
    Boxed,
    _f32_down,
    _f32_up,
    _PartProgram,
    _reads,
    _value,
    build_table,
    runtime_bound,
    runtime_plan,
)
from .lipschitz import ARRAYS, INFLATE, TWO_PI_, analyze_box, box_grad, grid_indices, param_intervals

CHAIN_LEAVES = 3  # the B_t tables share 3 tables' leaves
CHAIN_INFLATE = 1e-5  # of the product below, for its rounding (the code inflates by 2e-5)
CW_STEPS = 8  # power iterations before the Collatz-Wielandt bound (spectral_bound)
CW_FLOOR = 1e-30  # the least component of the iterate (and of its normalizer): it stays positive


@dataclass(frozen=True)
class Jacobian:
    """Interval code for a bound of |J_Y|: the interval gradients of Y's components ``ys`` (nodes of
    the chain's graph) over a grid of ``side`` boxes per angle of ``angles`` (none: one box, the
    params' values), in each box the spectral_bound of the matrix of their magnitudes; the largest."""

    ys: tuple[int, ...]
    angles: tuple[int, ...]
    side: int


def spectral_rules(D, M: list, iterate):
    """spectral_bound's arithmetic over a lipschitz.dual domain (numpy here, text in
    backends/bound.py): M[i][j] the ends of the matrix, ``iterate(step)`` the power iterations from
    (1, 1, 1) (``step(x)`` gives the next x; numpy unrolls them, the code loops)."""
    floor = D.num(CW_FLOOR)
    S = {}
    for j in range(3):
        for k in range(j, 3):
            t = None
            for row in M:
                p = D.mul(row[j], row[k])
                t = p if t is None else D.add(t, p)
            S[j, k] = S[k, j] = D.bind(t)
    tr = D.bind(D.add(D.add(S[0, 0], S[1, 1]), S[2, 2]))

    def times(x: list) -> list:
        return [D.bind(D.add(D.add(D.mul(S[j, 0], x[0]), D.mul(S[j, 1], x[1])), D.mul(S[j, 2], x[2]))) for j in range(3)]

    def step(x: list) -> list:
        y = times(x)
        m = D.bind(D.max(y[0], y[1], y[2], floor))
        return [D.max(D.div(w, m), floor) for w in y]

    x = iterate(step, tr)
    y = times(x)
    lam = D.bind(D.max(*(D.div(w, v) for v, w in zip(x, y))))
    return D.bind(D.select(D.lt(tr, D.inf), D.sqrt(D.min(lam, tr)), D.inf))


def spectral_bound(rows: list) -> np.ndarray:
    """An upper bound of the spectral norm of the nonnegative matrices M (``rows[i][j]``: arrays of
    M_ij, one element per matrix), as the generated code computes it: with S = M^T M and the positive
    vector x after CW_STEPS normalized power iterations from (1, 1, 1), sqrt(min(max_i (S x)_i / x_i,
    trace S)); +inf where trace S is not finite. Collatz-Wielandt: rho(S) <= max_i (S x)_i / x_i
    for every x > 0 (the largest row sum of diag(x)^-1 S diag(x), which has S's eigenvalues), and
    |M|_2^2 = rho(S) <= trace S. All terms are sums of products of nonnegative numbers: no
    cancellation, a relative rounding error of a few units of the last place."""
    M = [[np.asarray(x, dtype=np.float64) for x in r] for r in rows]

    def iterate(step, tr):
        x = [np.ones_like(tr)] * 3
        for _ in range(CW_STEPS):
            x = step(x)
        return x

    with np.errstate(all="ignore"):
        return spectral_rules(ARRAYS, M, iterate)


def jacobian_bound(graph, plan: Jacobian, nodes: dict) -> float:
    """The Jacobian plan's bound with the params' ranges of ``nodes`` (an analysis at the values),
    in the interval code's arithmetic (lipschitz.box_grad)."""
    m = len(plan.angles)
    edges = np.linspace(0.0, TWO_PI_, plan.side + 1)
    grid = grid_indices(plan.side, m)
    lows, highs = [edges[g] for g in grid], [edges[g + 1] for g in grid]
    rows = [[np.maximum(abs(lo), abs(hi)) for lo, hi in box_grad(graph, y, nodes, list(plan.angles), lows, highs)]
            for y in plan.ys]
    norms = spectral_bound(rows)
    best = float(np.max(np.where(np.isnan(norms), np.inf, norms)))
    return best if math.isfinite(best) else math.inf


@dataclass
class TableChain:
    """max(floor, |c| h J) for an entry c h(Y(p) / m) through a warp Y: a table of h's bound over
    the components it reads, and J >= |J_Y| either the smaller of the interval code's at the values
    (``jac``, on ``jprog``, the graph of Y's components) and a table ``a`` of |J_Y| (the analysis's,
    whose rules for a length can beat the matrix norm: a rotation), or, for a warp affine in the
    thetas, Y = A + sum_t theta_t B_t, J = a + sum_t |theta_t| b_t from tables of |J_A| and of each
    |J_B_t|. ``floor``:
    the bound of the entry's other min/max operands, which read no param (multiphase's box).
    ``guards``: the components of m (nonzero over their declared ranges) and the thetas, +inf
    outside their declared ranges (as every table)."""

    coef: float
    thetas: tuple
    h: BoundTable
    a: BoundTable
    b: list
    guards: list[tuple[str, int, float, float]]
    floor: float = 0.0
    jac: Jacobian | None = None
    jprog: object = None

    def lookup(self, values: dict[str, tuple[float, ...]]) -> float:
        if not all(lo <= float(np.float32(values[n][k])) <= hi for n, k, lo, hi in self.guards):
            return math.inf
        h = self.h.lookup(values)
        if self.jac is not None:
            s = min(self.jacobian(values), self.a.lookup(values))
            parts = [h, s]
        else:
            a, bs = self.a.lookup(values), [t.lookup(values) for t in self.b]
            parts = [h, a, *bs]
            s = a + sum(abs(float(np.float32(values[n][k]))) * b for (n, k), b in zip(self.thetas, bs))
        if not all(math.isfinite(x) for x in parts):
            return math.inf
        return max(self.floor, self.coef * h * s * (1.0 + CHAIN_INFLATE))

    def jacobian(self, values: dict[str, tuple[float, ...]]) -> float:
        """The interval code's |J_Y| at the values and at their float32 roundings, the larger,
        inflated by lipschitz.INFLATE (as bounds.BoundFunction's interval code; the generated code
        inflates its own float32 result by 1e-4)."""
        flat = {n: tuple(float(x) for x in v) for n, v in values.items()}
        rounded = {n: tuple(float(np.float32(x)) for x in v) for n, v in flat.items()}
        b = runtime_bound(self.jprog, None, self.jac, flat)
        if rounded != flat:
            b = max(b, runtime_bound(self.jprog, None, self.jac, rounded))
        return b * (1.0 + INFLATE)

    @property
    def leaves(self) -> list[float]:
        return self.h.leaves + self.a.leaves + [x for t in self.b for x in t.leaves]


def build_chain(program, entry: str | None, leaves: int) -> TableChain | None:
    """The TableChain of an entry whose rescaled form is one composition with a warp (beside
    operands that read no param) whose Jacobian the interval code bounds, or that is affine in
    ranged param components; or None."""
    scaled = rescale.rescaled(program, entry)
    chains = [] if scaled is None else [x for x in scaled.parts if x.chain is not None]
    if len(chains) != 1:
        return None
    part = chains[0]
    info = {p.name: p for p in program.params}
    ranged = {p.name for p in program.params if p.lo is not None}
    if not all(n in ranged and (info[n].lo[k] > 0 or info[n].hi[k] < 0) for n, k in part.nonzero):
        return None
    ivs = param_intervals(program, None, use_ranges=False)
    floor = 0.0
    for other in scaled.parts:
        if other is not part:
            b = analyze_box(other.program, None, ivs)
            if other.exps or other.nonzero or b.lipschitz is None or _reads(other.program):
                return None
            floor = max(floor, abs(other.coef) * b.lipschitz * (1.0 + INFLATE))
    order = [p.name for p in program.params]

    def guard(comps) -> list:
        return [(n, k, _f32_down(info[n].lo[k]), _f32_up(info[n].hi[k])) for n, k in comps]

    def bound_of(ivs):
        b, w = scaled._analyse(part.program, ivs)
        return _value(b), w

    def table(fn, sub, n, budget):
        comps = sorted(_reads(sub), key=lambda nk: (order.index(nk[0]), nk[1]))
        return build_table(program, entry, n, budget, analysis=fn, comps=comps)

    name = program.entry(entry).name
    jprog = _PartProgram(program, part.chain.entry().root, name, graph=part.chain.graph)
    plan = runtime_plan(jprog, None)
    if isinstance(plan, Boxed):  # the warp's Jacobian by interval code at the values, and a table of it
        h = table(bound_of, part.program, leaves, TABLE_WORK // 2)
        j = table(lambda ivs: rescale.jacobian(scaled, part.chain, part.ys, ivs), part.chain, leaves, TABLE_WORK // 2)
        return TableChain(abs(part.coef), (), h, j, [], guard(part.nonzero), floor, Jacobian(part.ys, plan.angles, plan.side), jprog)
    split = rescale.affine_split(part.chain, part.ys, ranged)
    if split is None:
        return None
    thetas, suba, ysa, subs = split
    budget = TABLE_WORK // (2 + len(subs))

    def jac(sub, ys, n=leaves):
        return table(lambda ivs: rescale.jacobian(scaled, sub, ys, ivs), sub, n, budget)

    per = max(2, min(leaves, CHAIN_LEAVES * leaves // len(subs)))
    return TableChain(abs(part.coef), thetas, table(bound_of, part.program, leaves, budget), jac(suba, ysa),
                      [jac(s, y, per) for s, y in subs], guard((*part.nonzero, *thetas)), floor)
