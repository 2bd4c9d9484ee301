"""What the analysis knows of a node (NodeBound) and finds for an entry (Bound), and the arithmetic
of gradients and bounds that every rule shares."""

from __future__ import annotations

import math
from dataclasses import dataclass, field

from ..diagnostics import Span
from ..intervals import INF, ZERO, Interval
from ..ir import Graph

Grad = tuple[Interval, Interval, Interval]
NO_GRAD: Grad = (ZERO, ZERO, ZERO)
ONE = Interval.point(1.0)


def _meet(a: Interval, b: Interval) -> Interval:
    return Interval(max(a.lo, b.lo), min(a.hi, b.hi))


@dataclass
class NodeBound:
    """What the analysis knows about one node."""

    range: Interval
    grad: Grad = NO_GRAD
    struct: float = 0.0
    rule: str = ""
    jumps: frozenset[int] = frozenset()

    @property
    def grad_bound(self) -> float:
        return math.hypot(*(g.mag for g in self.grad))  # no overflow or underflow of the squares

    @property
    def bound(self) -> float:
        return min(self.grad_bound, self.struct)


@dataclass
class Bound:
    """The result for one entry: the bound (None when the field may jump) and how it was found."""

    lipschitz: float | None
    gradient_bound: float
    structural_bound: float
    reason: str | None = None
    reason_span: Span | None = None
    nodes: dict[int, NodeBound] = field(default_factory=dict)
    graph: Graph | None = None
    root: int = -1
    work: int = 0  # node evaluations the analysis took (a deterministic measure of its cost)
    refinements: list = field(default_factory=list)  # (node, bound, how) of each angle refinement used


    def explain(self) -> str:
        """The derivation: which rule bounded which subexpression, in source order."""
        from .report import explain  # (report imports the refinements, which import this module)

        return explain(self)


def _grad_add(a: Grad, b: Grad) -> Grad:
    return (a[0] + b[0], a[1] + b[1], a[2] + b[2])  # (spelled out: a generator is 2x slower here)


def _grad_scale(k: Interval, a: Grad) -> Grad:
    return (k * a[0], k * a[1], k * a[2])


def _grad_hull(a: Grad, b: Grad) -> Grad:
    return (a[0].hull(b[0]), a[1].hull(b[1]), a[2].hull(b[2]))


def _is_zero(g: Grad) -> bool:
    a, b, c = g
    return a.lo == 0.0 and a.hi == 0.0 and b.lo == 0.0 and b.hi == 0.0 and c.lo == 0.0 and c.hi == 0.0


def _sym(m: float) -> Interval:
    return Interval(-m, m)


def _sum_bound(a: float, b: float) -> float:
    s = a + b
    return INF if math.isnan(s) else s


def _prod(m: float, L: float) -> float:
    return 0.0 if m == 0.0 or L == 0.0 else m * L


def _gradient_free(nb: NodeBound) -> bool:
    return all(g.lo == 0.0 and g.hi == 0.0 for g in nb.grad) and not nb.jumps
