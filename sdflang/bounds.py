"""The Lipschitz bound as a function of the params, for the generated code.

The static analysis (:mod:`sdflang.lipschitz`) bounds an entry for params that lie in given
intervals. The backends need the bound at whatever param values a renderer sets at run time,
without a recompile. This module builds a sound, piecewise-constant function of the params:

- at the default values exactly: the bound at the defaults (what ``sdfc check --json`` reports);
- elsewhere inside the declared ranges: the bound over the box of a k-d tree over the ranged
  param components that contains the values (each leaf analysed with its params as intervals,
  so the leaf's number is valid for every value in the box);
- anywhere else (outside a declared range, an unranged param away from its default, NaN):
  +infinity, meaning "no bound is known", which makes ``f / L`` zero and a sphere tracer stop
  rather than overshoot.

Leaves are split greedily: the loosest leaf (the ratio of its bound to the bound at its centre)
is halved (geometrically for positive ranges of a large ratio) along the component, of the four
widest, that leaves its looser half least loose, until the leaf budget is spent or no split helps. Every box
endpoint is a float32 number and boxes are closed (neighbours share their endpoint), with the
declared ranges widened to the float32 numbers around them, so the comparisons of float32 and
double generated code select a box that really contains the values.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, replace
from types import SimpleNamespace
from typing import TYPE_CHECKING

import numpy as np

from . import rescale
from .intervals import Interval
from .ir import Op, Ty
from .lipschitz import (
    COND_HOW,
    INFLATE,
    SPLIT_HOW,
    Analysis,
    CondStructure,
    analyze_box,
    box_side,
    conditioned_eval,
    conditioned_structure,
    grid_range,
    most_used,
    natural_nodes,
    param_intervals,
    refine_over_angles,
    refine_tree,
    select_angles,
)

if TYPE_CHECKING:
    from .chain import TableChain

DEFAULT_LEAVES = 16  # backends.emitter.Options.bound_leaves has the same default
RUNTIME_PART_BOXES = 4096  # the boxes of each operand of a split sum (16^3: the static parts are searched)
RUNTIME_BOXES = 1296  # angle boxes of each loop nest of the interval code (6^4, 10^3): the static analysis uses 18^3
F32_MAX = float(np.finfo(np.float32).max)
RUNTIME_MAX_NODES = 400  # larger entries get the table (the interval code grows with the entry)
TRY_DIMS = 4  # components tried per split (the widest relative to their declared range)
# The table stops splitting once its analyses have evaluated this many nodes (a count, so the
# table is the same on every machine): large entries (noise sums, fBm) get fewer leaves.
TABLE_WORK = 150_000
CUT_STEPS = 24  # bisections of the split point of an unbounded box (cut_unbounded): to about float32 resolution


@dataclass(frozen=True)
class Leaf:
    bound: float  # math.inf when no bound is known


@dataclass(frozen=True)
class Split:
    dim: int  # index into BoundTable.dims
    at: float  # values <= at go left
    left: Leaf | Split
    right: Leaf | Split


@dataclass
class BoundTable:
    """The bound of one entry as a function of its params."""

    dims: list[tuple[str, int]]  # the ranged param components the tree splits, (name, component)
    domain: list[tuple[float, float]]  # their declared ranges (float32 endpoints)
    fixed: list[tuple[str, int, float]]  # reached unranged components: (name, component, default)
    defaults: list[tuple[str, int, float]]  # every reached component with its default
    at_defaults: float  # the bound at the defaults (math.inf: none)
    tree: Leaf | Split

    def __call__(self, values: dict[str, tuple[float, ...]]) -> float:
        """The bound the generated code returns for these flat param values (float32 semantics)."""
        v = {(n, k): float(np.float32(values[n][k])) for n, k, _ in self.defaults}
        if all(v[(n, k)] == float(np.float32(d)) for n, k, d in self.defaults):
            return self.at_defaults
        return self.lookup(values)

    def lookup(self, values: dict[str, tuple[float, ...]]) -> float:
        """The tree's bound at these values, without the shortcut at the defaults (what the code
        of a part's table computes: the entry's defaults are checked once, before every table)."""
        v = {(n, k): float(np.float32(values[n][k])) for n, k, _ in self.defaults}
        if any(v[(n, k)] != float(np.float32(d)) for n, k, d in self.fixed):
            return math.inf
        for (n, k), (lo, hi) in zip(self.dims, self.domain):
            if not lo <= v[(n, k)] <= hi:  # NaN fails too
                return math.inf
        node = self.tree
        while isinstance(node, Split):
            node = node.left if v[self.dims[node.dim]] <= node.at else node.right
        return node.bound

    @property
    def leaves(self) -> list[float]:
        out, todo = [], [self.tree]
        while todo:
            n = todo.pop()
            if isinstance(n, Leaf):
                out.append(n.bound)
            else:
                todo += [n.right, n.left]
        return out


@dataclass
class TableMax:
    """The larger of the tables of an entry's min/max operands (table_parts), each over the param
    components its operand reads: the bound of a min or max is the larger of its operands'."""

    tables: list[BoundTable]

    def lookup(self, values: dict[str, tuple[float, ...]]) -> float:
        return max(t.lookup(values) for t in self.tables)

    @property
    def leaves(self) -> list[float]:
        return [b for t in self.tables for b in t.leaves]


def _reads(sub) -> set:
    g = sub.graph
    return {g.nodes[i].attr for i in g.reachable([sub.entry().root]) if g.nodes[i].op is Op.PARAM}


class _PartProgram:
    """A program-like view of one operand of an entry (what build_table and analyze_box read), or of a
    root in a graph of its own (``graph``: a warp's Jacobian, sdflang.chain) with the entry's params."""

    def __init__(self, program, root: int, name: str, graph=None):
        self.graph, self.params, self._program = program.graph if graph is None else graph, program.params, program
        self._entry = SimpleNamespace(root=root, name=name)

    def entry(self, name=None):
        return self._entry

    def param_values(self, values):
        return self._program.param_values(values)


MAX_TABLE_PARTS = 4


def table_parts(program, entry: str | None) -> list[int] | None:
    """The operands of the entry's top min/max tree (through negation) whose tables are built
    apart: a min or max is split where both operands read the point and ranged params, different
    ones (multiscale_particles' three layers, by fine, medium, coarse); a min reduction's clamp,
    min(min(REDUCE, REACH), FALLBACK), is never split. None: fewer than 2, or more than 4, parts."""
    g = program.graph
    e = program.entry(entry)
    ranged = {p.name for p in program.params if p.lo is not None}

    def reads(i: int) -> tuple[frozenset, bool]:
        nodes = [g.nodes[j] for j in g.reachable([i])]
        return (frozenset(n.attr for n in nodes if n.op is Op.PARAM and n.attr[0] in ranged),
                any(n.op is Op.POINT for n in nodes))

    def clamp(i: int, depth: int = 0) -> bool:
        n = g.nodes[i]
        return n.op in (Op.REDUCE, Op.REACH) or (n.op is Op.MIN and depth < 2 and any(clamp(a, depth + 1) for a in n.args))

    out, stack = [], [e.root]
    while stack and len(out) <= MAX_TABLE_PARTS:
        i = stack.pop()
        n = g.nodes[i]
        if n.op is Op.NEG and n.ty is Ty.F:
            stack.append(n.args[0])
            continue
        if n.op in (Op.MIN, Op.MAX) and n.ty is Ty.F and not any(clamp(a) for a in n.args):
            (ra, pa), (rb, pb) = reads(n.args[0]), reads(n.args[1])
            if pa and pb and ra and rb and ra != rb:
                stack += [n.args[1], n.args[0]]
                continue
        out.append(i)
    return out if 2 <= len(out) <= MAX_TABLE_PARTS else None


def _f32_down(x: float) -> float:
    if not math.isfinite(x):
        return x
    with np.errstate(over="ignore"):  # beyond float32: inf, and the bound below is its largest
        y = float(np.float32(x))
    return y if y <= x else float(np.nextafter(np.float32(y), np.float32(-np.inf)))


def _f32_up(x: float) -> float:
    if not math.isfinite(x):
        return x
    with np.errstate(over="ignore"):  # beyond float32: inf, the bound above
        y = float(np.float32(x))
    return y if y >= x else float(np.nextafter(np.float32(y), np.float32(np.inf)))


def _geometric(lo: float, hi: float) -> bool:
    """Positive ranges spanning a large ratio are split (and measured) on a log scale: bounds
    like eta * (1 / eta) over a box grow with the ratio of its ends."""
    return 0.0 < lo and hi > 4.0 * lo and math.isfinite(hi)


def _width(box: tuple[float, float], dom: tuple[float, float]) -> float:
    (lo, hi), (dlo, dhi) = box, dom
    if _geometric(dlo, dhi):
        return math.log(hi / lo) / math.log(dhi / dlo)
    if not math.isfinite(hi - lo):
        return math.inf
    return (hi - lo) / max(dhi - dlo, 1e-300)


def _split_point(lo: float, hi: float) -> float:
    if _geometric(lo, hi):
        return float(np.float32(math.sqrt(lo) * math.sqrt(hi)))
    if math.isfinite(lo) and math.isfinite(hi):
        return float(np.float32(0.5 * lo + 0.5 * hi))
    if math.isfinite(lo):
        return float(np.float32(max(2.0 * lo, lo + 1.0)))
    if math.isfinite(hi):
        return float(np.float32(min(2.0 * hi, hi - 1.0)))
    return 0.0


def _value(b) -> float:
    return math.inf if b.lipschitz is None else b.lipschitz


INNER_PIECES = 8  # the pieces of the inner component's side in every analysis of a box


def _pieces(lo: float, hi: float, n: int) -> list[float]:
    """n + 1 float32 cuts from lo to hi (geometric for a positive side), shared by neighbours."""
    if 0.0 < lo and math.isfinite(hi):
        cuts = [lo * (hi / lo) ** (i / n) for i in range(n + 1)]
    elif math.isfinite(lo) and math.isfinite(hi):
        cuts = [lo + (hi - lo) * i / n for i in range(n + 1)]
    else:
        return [lo, hi]
    inner = sorted({float(np.float32(x)) for x in cuts[1:-1]} - {lo, hi})
    return [lo] + [x for x in inner if lo < x < hi] + [hi]


def _inner_component(domain: list, analyse) -> int | None:
    """A component the bound does not depend on, though intervals over its range lose a ratio:
    ice_bubbles' ellipsoid, (|q / size| - 1) min(size) with size = r v, has the bound of v alone,
    and r_hi / r_lo of it over a box of r. The bound at the domain's centre with the component at
    its lowest, middle and highest value is one number, and with it over its whole range at least
    1.2 times more: the largest such ratio wins. Every analysis then takes the larger of the bounds
    over pieces of its side (sound: they cover it), so the tree spends its leaves on the others."""
    if len(domain) < 2:
        return None
    mid = [(c, c) for c in (_split_point(lo, hi) if lo < hi else lo for lo, hi in domain)]
    best, out = 1.2, None
    for d, (lo, hi) in enumerate(domain):
        if not (math.isfinite(lo) and math.isfinite(hi) and lo < hi):
            continue
        at = [analyse([(x, x) if j == d else b for j, b in enumerate(mid)]) for x in (lo, mid[d][0], hi)]
        if not all(math.isfinite(x) and x > 0 for x in at) or max(at) - min(at) > 1e-9 * max(at):
            continue
        whole = analyse([(lo, hi) if j == d else b for j, b in enumerate(mid)])
        if math.isfinite(whole) and whole > best * max(at):
            best, out = whole / max(at), d
    return out


def reached_components(program, entry: str | None) -> list[tuple[str, int]]:
    e = program.entry(entry)
    g = program.graph
    return sorted({g.nodes[i].attr for i in g.reachable([e.root]) if g.nodes[i].op is Op.PARAM},
                  key=lambda nk: ([p.name for p in program.params].index(nk[0]), nk[1]))


def build_tables(program, entry: str | None = None, leaves: int = DEFAULT_LEAVES) -> BoundTable | TableMax | TableChain:
    """The entry's table, or the tables of its operands (table_parts), each of at most ``leaves``
    boxes over the components its operand reads, sharing the work of one table."""
    from .chain import build_chain

    parts = table_parts(program, entry)
    if parts is None:
        chain = build_chain(program, entry, leaves)
        return build_table(program, entry, leaves) if chain is None else chain
    name = program.entry(entry).name
    return TableMax([build_table(_PartProgram(program, r, name), None, leaves, TABLE_WORK // len(parts)) for r in parts])


def build_table(program, entry: str | None = None, leaves: int = DEFAULT_LEAVES, budget: int = TABLE_WORK,
                analysis=None, comps=None) -> BoundTable:
    """Analyse the entry at its defaults and over a k-d tree of at most ``leaves`` boxes (the
    splitting stops once the analyses have evaluated ``budget`` nodes); or, given ``analysis``
    (intervals -> (bound, nodes evaluated)) and the components it reads, that function's table."""
    comps = reached_components(program, entry) if comps is None else comps
    info = {p.name: p for p in program.params}
    defaults = [(n, k, float(info[n].default[k])) for n, k in comps]
    dims = [(n, k) for n, k in comps if info[n].lo is not None]
    fixed = [(n, k, d) for n, k, d in defaults if info[n].lo is None]
    domain = [(_f32_down(info[n].lo[k]), _f32_up(info[n].hi[k])) for n, k in dims]
    flat = program.param_values(None)
    at_defaults = at_point(program, entry, flat) if analysis is None else math.nan  # (lookup only)
    t = _TableBuilder(program, entry, dims, domain, flat, budget, analysis)
    t.grow(leaves, at_defaults)
    return BoundTable(dims, domain, fixed, defaults, at_defaults, t.tree(()))


class _TableBuilder:
    """The k-d tree of build_table: the bound over boxes of the ranged components (memoized),
    how loose a box is, and the splits that make the loosest leaf least loose."""

    def __init__(self, program, entry, dims, domain, flat, budget, analysis):
        self.program, self.entry, self.dims, self.domain = program, entry, dims, domain
        self.budget, self.analysis = budget, analysis
        # the unranged params sit at their defaults: float64 and, where it differs, float32
        self.variants = [{n: [float(x) for x in v] for n, v in flat.items()}]
        with np.errstate(over="ignore"):  # (a default beyond float32 is inf there, as in float code)
            rounded = {n: [float(np.float32(x)) for x in v] for n, v in flat.items()}
        if rounded != self.variants[0]:
            self.variants.append(rounded)
        self.spent = 0
        self.memo: dict[tuple, float] = {}
        self.scaled = rescale.rescaled(program, entry) if dims and analysis is None else None
        # The rescaled parts (sdflang.rescale) where they beat the entry as a whole over the domain.
        self.use_parts, self.inner = False, None
        if self.scaled is not None:
            whole, by_parts = self.analyse(domain, False), self.analyse(domain, True)
            self.use_parts = by_parts <= whole
        self.inner = _inner_component(domain, self.analyse_whole)
        self.boxes: dict[tuple, tuple[float, float, list]] = {}
        self.splits: dict[tuple, tuple[int, float]] = {}

    def analyse(self, box: list[tuple[float, float]], parts: bool | None = None) -> float:
        """The bound over the box: the larger of the bounds over INNER_PIECES pieces of the inner
        component's side (see _inner_component), or the bound over the box as it is."""
        if self.inner is None or not box[self.inner][0] < box[self.inner][1]:
            return self.analyse_whole(box, parts)
        d = self.inner
        cuts = _pieces(*box[d], INNER_PIECES)
        return max(self.analyse_whole(_with_side(box, d, a, b), parts) for a, b in zip(cuts, cuts[1:]))

    def analyse_whole(self, box: list[tuple[float, float]], parts: bool | None = None) -> float:
        """The bound over the box: of the entry, or (parts) the larger of its rescaled parts' (each
        times its factor over the box); parts=None: the choice made over the whole domain."""
        use = self.use_parts if parts is None else parts
        key = (use, tuple(box))
        if key in self.memo:  # (a box's lowest corner is its low half's)
            return self.memo[key]
        out = 0.0
        for values in self.variants:
            ivs = {n: [Interval.point(x) for x in v] for n, v in values.items()}
            for (n, k), (lo, hi) in zip(self.dims, box):
                ivs[n][k] = Interval(lo, hi)
            ivs = {n: tuple(v) for n, v in ivs.items()}
            # (the leaves skip the cell-by-cell pieces of sum reductions: sound, looser, and cheap
            # enough for the many boxes; the bound at the defaults keeps them)
            if self.analysis is not None:
                b, work = self.analysis(ivs)
                self.spent += work
                out = max(out, b)
            elif use:
                b, work = self.scaled.bound(ivs)
                self.spent += work
                out = max(out, b)
            else:
                b = analyze_box(self.program, self.entry, ivs, sum_pieces=False)
                self.spent += b.work
                out = max(out, _value(b))
        self.memo[key] = out
        return out

    def leaf(self, box) -> tuple[float, float, list]:
        """(bound over the box, its looseness, box). The looseness is the bound over the box over the
        smaller of the bounds at its centre and at its lowest corner (bounds that grow with a param,
        noise_pile's 1.22 (1 + level F): near level = 0 the centre hides how loose a box is). An
        unbounded box is infinitely loose where its centre or a corner is bounded (a part of it may be)."""
        b = self.analyse(box)
        c = self.analyse(_centre(box))
        if b == c and math.isfinite(b):
            loose = 1.0
        elif not math.isfinite(b):
            loose = math.inf if math.isfinite(c) or any(math.isfinite(self.analyse(x)) for x in _corners(box)) else 1.0
        else:
            c = min(c, self.analyse(_corners(box)[0]))
            loose = math.inf if c == 0 else b / c
        return b, loose, box

    def cut_unbounded(self, box, order):
        """For an unbounded box: the split that leaves the largest bounded part on one side, found by
        bisecting the split point (boxes shrink, so a bounded box's sub-boxes are bounded): rr in
        [0, 0.6] of a ball of radius rr at the cell's centre splits near 0.5. None where no side of
        the 4 widest components holds a bounded part of at least 1/16 of the box."""
        best = None
        for d in order[:TRY_DIMS]:
            lo, hi = box[d]
            for side in (0, 1):
                face = (lo, lo) if side == 0 else (hi, hi)
                if self.spent >= self.budget or not math.isfinite(self.analyse(_with_side(box, d, *face))):
                    continue
                good, bad = (lo, hi) if side == 0 else (hi, lo)  # the split point: bounded up to good
                for _ in range(CUT_STEPS):
                    at = _split_point(min(good, bad), max(good, bad))
                    if not min(good, bad) < at < max(good, bad):
                        break
                    part = _with_side(box, d, lo, at) if side == 0 else _with_side(box, d, at, hi)
                    if math.isfinite(self.analyse(part)):
                        good = at
                    else:
                        bad = at
                share = (_width((lo, good) if side == 0 else (good, hi), self.domain[d])
                         / max(_width((lo, hi), self.domain[d]), 1e-300))
                if lo < good < hi and share >= 1.0 / 16 and (best is None or share > best[0]):
                    best = (share, d, good)
        if best is None:
            return None
        _, d, at = best
        lo, hi = box[d]
        return None, d, at, self.leaf(_with_side(box, d, lo, at)), self.leaf(_with_side(box, d, at, hi))

    def best_split(self, box, order, bound, loose):
        """The split of a bounded box along one of the first TRY_DIMS components of order that
        makes its looser half least loose (then its larger bound smallest), where it helps."""
        best = None
        for d in order[:TRY_DIMS]:
            if self.spent >= self.budget and best is not None:
                break
            lo, hi = box[d]
            at = _split_point(lo, hi)
            if not lo < at < hi:
                continue
            lft = self.leaf(_with_side(box, d, lo, at))
            rgt = self.leaf(_with_side(box, d, at, hi))  # closed: double code too
            score = (max(lft[1], rgt[1]), max(lft[0], rgt[0]))
            if best is None or score < best[0]:
                best = (score, d, at, lft, rgt)
        # a split helps when its looser half is less loose, its larger bound is smaller, or one
        # half's bound is a tenth smaller (many components: no one split lowers the largest)
        if best is None or not (best[0][0] < loose * (1 - 1e-3) or best[0][1] < bound * (1 - 1e-3)
                                or min(best[3][0], best[4][0]) < 0.9 * bound):
            return None
        return best

    def grow(self, leaves: int, at_defaults: float) -> None:
        """Leaves by path (0 = left, 1 = right); the loosest leaf is split next, along the component
        that makes its loosest half least loose."""
        dims, boxes = self.dims, self.boxes
        boxes[()] = self.leaf(self.domain) if dims or self.analysis is not None else (at_defaults, 1.0, [])
        final: set[tuple] = set()
        while dims and len(boxes) < leaves and self.spent < self.budget:
            open_ = [p for p in boxes if p not in final and boxes[p][1] > 1.0 + 1e-6]
            if not open_:
                break
            path = max(open_, key=lambda p: (boxes[p][1], -len(p), p))
            bound, loose, box = boxes[path]
            widths = [_width(b, dom) for b, dom in zip(box, self.domain)]
            order = sorted((d for d in range(len(dims)) if widths[d] > 0 and d != self.inner),
                           key=lambda d: (-widths[d], d))
            if len(order) > TRY_DIMS and math.isfinite(bound):
                # more components than are tried: those whose width costs the most first (the bound
                # with the component at its box's centre, one analysis each; the widest of equals first)
                shrunk = {d: self.analyse(_with_side(box, d, *_centre([box[d]])[0])) for d in order}
                order.sort(key=lambda d: shrunk[d])
            best = self.cut_unbounded(box, order) if not math.isfinite(bound) else self.best_split(box, order, bound, loose)
            if best is None:
                final.add(path)
                continue
            _, d, at, lft, rgt = best
            del boxes[path]
            self.splits[path] = (d, at)
            boxes[path + (0,)] = lft
            boxes[path + (1,)] = rgt

    def tree(self, path: tuple) -> Leaf | Split:
        if path in self.boxes:
            return Leaf(self.boxes[path][0])
        d, at = self.splits[path]
        return Split(d, at, self.tree(path + (0,)), self.tree(path + (1,)))


def _centre(box):
    return [(c, c) for c in (_split_point(lo, hi) if lo < hi else lo for lo, hi in box)]


def _corners(box):
    return [[(lo, lo) for lo, _ in box], [(hi, hi) for _, hi in box]]


def _with_side(box, d, lo, hi):
    return [(lo, hi) if j == d else b for j, b in enumerate(box)]


@dataclass(frozen=True)
class Boxed:
    """Interval code for the subgraph at ``root``: its gradient bound with these angle nodes
    boxed, ``side`` boxes per angle (no angles: the plain forward gradient bound), and with
    ``ranged`` the largest absolute value of root over the same boxes."""

    root: int
    angles: tuple[int, ...]
    side: int
    ranged: bool = False  # also the largest |value| of root over the boxes (a leaf's range, for Conditioned)


@dataclass(frozen=True)
class Combine:
    """``max``: the larger of the parts' bounds (min and max of fields); ``sum``: the sum of the
    two parts' bounds (a sum the static refinement splits, by the triangle inequality);
    ``scale``: the part's bound times |k| (a factor ``k`` constant in p); ``div``: the part's
    bound over the smallest |k| (+inf where k may be 0)."""

    kind: str
    parts: tuple  # of Boxed | Combine
    k: int | None = None  # the node of the constant factor


@dataclass(frozen=True)
class Conditioned:
    """min(c, X) (or max) bounded where X's condition holds (lipschitz.conditioned_eval): the
    structure found at the defaults, and the plans of its leaves, in the order of ``st.leaves``."""

    st: CondStructure
    parts: tuple  # of Boxed | Combine | Conditioned


RuntimePlan = Boxed | Combine | Conditioned
@dataclass
class BoundFunction:
    """What the generated ``P_lipschitz(params)`` computes, modelled in Python (float64): the
    interval code's result is taken at the values and at their float32 roundings, the larger,
    inflated by lipschitz.INFLATE (the generated code inflates its own float32 result by 1e-4)."""

    program: object
    entry: str
    defaults: list[tuple[str, int, float]]  # every param component the entry reads, with its default
    at_defaults: float
    plan: RuntimePlan | None  # the interval code, when the entry's ops allow it
    table: BoundTable | TableMax | TableChain | None  # the k-d tree(s), otherwise or where structural rules win

    def __call__(self, values: dict[str, tuple[float, ...]]) -> float:
        flat = {n: tuple(float(x) for x in v) for n, v in values.items()}
        if not all(math.isfinite(x) and abs(x) <= F32_MAX for v in flat.values() for x in v):
            return math.inf  # the generated code returns +inf for NaN (and float32 overflows)
        if all(float(np.float32(flat[n][k])) == float(np.float32(d)) for n, k, d in self.defaults):
            return self.at_defaults
        out = math.inf
        if self.table is not None:
            out = self.table.lookup(flat)
        if self.plan is not None:
            # at the float64 values and at their float32 roundings, which float code holds (as the
            # bound at the defaults), inflated for the rounding of the float64 intervals
            rounded = {n: tuple(float(np.float32(x)) for x in v) for n, v in flat.items()}
            b = runtime_bound(self.program, self.entry, self.plan, flat)
            if rounded != flat:
                b = max(b, runtime_bound(self.program, self.entry, self.plan, rounded))
            out = min(out, b * (1.0 + INFLATE))
        return out


def runtime_plan(program, entry: str | None = None) -> RuntimePlan | None:
    """The interval code's structure for an entry, or None when it uses an op the code does not
    model (the table is used then). The same split as the static refinement
    (:func:`sdflang.lipschitz.refine_tree`), decided on the structure, not on param values: the
    sums it splits into separately refined operands at the defaults are split here too."""
    e = program.entry(entry)
    g = program.graph
    if len(g.reachable([e.root])) > RUNTIME_MAX_NODES:
        return None
    a = Analysis(g, param_intervals(program, None, use_ranges=False))
    a.run(e.root)
    if select_angles(g, e.root, a.nodes) is None:
        return None
    notes: list = []
    with np.errstate(all="ignore"):  # (as analyze_box: the searches check finiteness themselves)
        refine_tree(g, e.root, a.nodes, notes=notes)
    split = {core for core, _, how in notes if how.startswith(SPLIT_HOW)}
    cond_prefix = COND_HOW.split("{")[0]
    conditioned = {core for core, _, how in notes if how.startswith(cond_prefix)}

    def constant(nid: int) -> bool:
        return all(g.nodes[i].op is not Op.POINT for i in g.reachable([nid]))

    def plan(nid: int, boxes: int = RUNTIME_BOXES) -> RuntimePlan:
        n = g.nodes[nid]
        st = conditioned_structure(g, a.nodes, nid) if nid in conditioned else None
        if st is not None:
            parts = [plan(x, RUNTIME_PART_BOXES) for x in st.leaves]
            # a leaf boxed over at most 3 angles also takes its range from its boxes (the static
            # analysis searches it: the range of C in w nu3 < eps matters)
            parts = [replace(x, ranged=True) if isinstance(x, Boxed) and 0 < len(x.angles) <= 3 else x for x in parts]
            return Conditioned(st, tuple(parts))
        if n.op in (Op.MIN, Op.MAX):
            return Combine("max", (plan(n.args[0], boxes), plan(n.args[1], boxes)))
        if n.op is Op.NEG:
            return plan(n.args[0], boxes)
        if n.op is Op.MUL and any(constant(x) for x in n.args):
            k, other = n.args if constant(n.args[0]) else n.args[::-1]
            return Combine("scale", (plan(other, boxes),), k)
        if n.op is Op.DIV and constant(n.args[1]):
            return Combine("div", (plan(n.args[0], boxes),), n.args[1])
        if nid in split:
            return Combine("sum", (plan(n.args[0], RUNTIME_PART_BOXES), plan(n.args[1], RUNTIME_PART_BOXES)))
        angles = most_used(g, nid, select_angles(g, nid, a.nodes))  # boxing any subset is sound
        return Boxed(nid, tuple(angles), box_side(len(angles), boxes))

    return plan(e.root)


def runtime_bound(program, entry: str | None, plan: RuntimePlan, values: dict) -> float:
    """The interval code's result at these param values (flat tuples per param), in float64."""
    from .chain import Jacobian, jacobian_bound

    e = program.entry(entry)
    ivs = {n: tuple(Interval.point(x) for x in v) for n, v in values.items()}
    a = Analysis(program.graph, ivs)
    a.run(e.root)

    def go(p: RuntimePlan) -> float:
        if isinstance(p, Jacobian):  # (a warp's, for a TableChain: sdflang.chain)
            return jacobian_bound(program.graph, p, a.nodes)
        if isinstance(p, Conditioned):
            leaves = [go(x) for x in p.parts]
            rng, norms = natural_nodes(program.graph, p.st.node, a.nodes)
            bounds = {x: min(b, norms[x]) for x, b in zip(p.st.leaves, leaves)}
            for x, part in zip(p.st.leaves, p.parts):
                if isinstance(part, Boxed) and part.ranged:
                    m = grid_range(program.graph, part.root, a.nodes, list(part.angles), part.side)
                    r = Interval(max(rng[x].lo, -m), min(rng[x].hi, m))
                    rng[x] = r if r.lo <= r.hi else rng[x]
            return conditioned_eval(program.graph, p.st, rng, bounds, norms)[0]
        if isinstance(p, Boxed):
            b = refine_over_angles(program.graph, p.root, a.nodes, angles=list(p.angles),
                                   max_boxes=p.side ** len(p.angles))
            return math.inf if b is None else b
        parts = [go(x) for x in p.parts]
        if p.kind == "max":
            return max(parts)
        if p.kind == "sum":
            return parts[0] + parts[1]
        r = a.nodes[p.k].range
        if p.kind == "scale":
            return 0.0 if parts[0] == 0.0 else parts[0] * r.mag
        return math.inf if r.mig == 0.0 else parts[0] / r.mig

    with np.errstate(all="ignore"):
        b = go(plan)
    return b if math.isfinite(b) else math.inf


_BUILT: dict[tuple, BoundFunction] = {}
_BUILT_MAX = 2048


def _content_key(program, name: str, leaves: int) -> tuple:
    """What a bound depends on: the entry's IR (the graph's nodes, which a program built from the
    same text reproduces exactly), the params' declarations, the entry and the leaves."""
    params = tuple((p.name, p.type.size, p.default, p.lo, p.hi) for p in program.params)
    return (name, leaves, program.entry(name).root, params, tuple(program.graph.nodes))


def build(program, entry: str | None = None, leaves: int = DEFAULT_LEAVES) -> BoundFunction:
    """The bound of an entry as a function of its params: interval code or a k-d tree. Cached
    by content (the same program text loaded twice is analysed once, and so is one entry emitted
    for several targets, precisions or math modes; a program is not changed after loading).
    Least recently used entries leave the cache first."""
    name = program.entry(entry).name
    key = _content_key(program, name, leaves)
    hit = _BUILT.pop(key, None)
    if hit is None:
        hit = _build(program, name, leaves)
        if len(_BUILT) >= _BUILT_MAX:
            _BUILT.pop(next(iter(_BUILT)))  # the least recently used
    _BUILT[key] = hit
    return hit


def _build(program, name: str, leaves: int) -> BoundFunction:
    comps = reached_components(program, name)
    info = {p.name: p for p in program.params}
    defaults = [(n, k, float(info[n].default[k])) for n, k in comps]
    plan = runtime_plan(program, name)
    b = analyze_box(program, name, param_intervals(program, None, use_ranges=False))
    # The interval code has no structural rules: where they win at the defaults (length of a
    # linear map, say), the table is built too and the smaller of the two is returned; so it is
    # where a factor of the field cancels against the point's (rescale: the TPMS of a period,
    # whose table has the static search's bound where the code has its grid's).
    need = plan is None or b.structural_bound < b.gradient_bound or _rescaled_wins(program, name, plan)
    table = build_tables(program, name, leaves) if need else None
    return BoundFunction(program, name, defaults, at_point(program, name, program.param_values(None)), plan, table)


def _rescaled_wins(program, name: str, plan: RuntimePlan) -> bool:
    """Whether the rescaled parts (sdflang.rescale) bound the entry over the whole declared ranges
    as tightly as the interval code at the defaults: the table is then worth its build (else the
    interval code's grid is kept alone; a table of a period's TPMS would be 16 leaves of searches)."""
    scaled = rescale.rescaled(program, name)
    if scaled is None:
        return False
    ivs = param_intervals(program, None, use_ranges=True)
    if any(not math.isfinite(x.lo) or not math.isfinite(x.hi) for v in ivs.values() for x in v):
        return False
    return scaled.bound(ivs)[0] <= runtime_bound(program, name, plan, program.param_values(None)) * (1.0 + INFLATE)


def at_point(program, entry: str | None, values: dict) -> float:
    """The static bound at these param values (flat tuples), valid for the float64 values and for
    their float32 roundings, which generated float code holds: the larger of the two point
    analyses (point params keep correlations such as r - r exact; a hull would not)."""
    out = 0.0
    for rounding in (float, lambda x: float(np.float32(x))):
        with np.errstate(over="ignore"):  # (a value beyond float32 is inf there, as in float code)
            ivs = {n: tuple(Interval.point(rounding(x)) for x in v) for n, v in values.items()}
        out = max(out, _value(analyze_box(program, entry, ivs)))
    return out
