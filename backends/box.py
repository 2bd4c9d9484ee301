"""``P_box``: an enclosure of the entry's values and a bound of ``|grad f|`` over an axis-aligned box
of points, as code (spec/abi.md, "The box bound").

The rules are sdflang.lipschitz.dual's forward rules, the ones ``P_lipschitz``'s interval code and
the static analysis run, here with the point's three coordinates ranging over the box instead of
the whole line, and every end rounded outward after each operation (``sdf_boxdn``, ``sdf_boxup``:
the code runs in the target's precision, so its own rounding must not let an end cross a value of
the function). The node walk is backends/box_walk.py (exact nodes, floor, casts, reach, conditions,
select) and backends/box_cells.py (cell reductions): every example's entries get it; an entry with
an op that has no box rule (smin, pow, atan2, ...) has no ``P_box`` (the function is absent from
its files).
"""

from __future__ import annotations

import math
import re

from sdflang.ir import Graph, Op, Ty
from sdflang.lipschitz import FORWARD_OPS

from .bound import BoundEmitter, TextDomain
from .box_walk import BoxWalk, Unsupported, check

_LEAVES = frozenset((Op.CONST, Op.PARAM, Op.POINT))
_NUMBER = re.compile(r"\(?(-?(?:\d+\.?\d*|\.\d+)(?:e[-+]?\d+)?)f?\)?")


def _literal(x: str) -> float | None:
    """The value of a number literal of the target (1.5f, (-2.0), 3e-05f), else None."""
    m = _NUMBER.fullmatch(x.strip())
    return float(m.group(1)) if m else None


def forward_only(graph: Graph, root: int) -> bool:
    """Whether every node under root is a float leaf or has a forward rule (FORWARD_OPS): the
    entries lipschitz.point_box_bound models."""
    for i in graph.reachable([root]):
        n = graph.nodes[i]
        if n.ty is not Ty.F or (n.op not in FORWARD_OPS and n.op not in _LEAVES):
            return False
    return True


def box_supported(graph: Graph, root: int) -> bool:
    """Whether every node under root has a box rule (backends/box_walk.py)."""
    try:
        check(graph, root)
    except Unsupported:
        return False
    return True


class BoxTextDomain(TextDomain):
    """TextDomain with outward rounding: each computed end widened below or above by the prelude's
    sdf_boxdn / sdf_boxup (16 units of the last place, relative, and the least normal number), and
    the local rules (Domain.local: min and max take the operand whose range lies below or above the
    other's, |u| its slope from u / |u|)."""

    local = True

    # Conditions on two literals are decided here (OpenCL's compiler warns of && with constant
    # operands): has0, le and select take and give Python bools for them.
    def has0(self, lo: str, hi: str):
        a, b = _literal(lo), _literal(hi)
        return (a <= 0.0 <= b) if a is not None and b is not None else super().has0(lo, hi)

    def le(self, x: str, y: str):
        a, b = _literal(x), _literal(y)
        return (a <= b) if a is not None and b is not None else super().le(x, y)

    def select(self, c, a: str, b: str) -> str:
        if isinstance(c, bool):
            return a if c else b
        return super().select(c, a, b)

    def down(self, x: str) -> str:
        return f"{self.b.helper('boxdn')}({x})"

    def up(self, x: str) -> str:
        return f"{self.b.helper('boxup')}({x})"


def box_code(em, lo: list[str], hi: list[str]) -> tuple[list[str], tuple[str, str, str]]:
    """The statements of P_box for the renderer ``em``'s entry, reading the box's ends ``lo`` and
    ``hi`` (three expressions each), and the names of fmin, fmax and Lmax they define."""
    b = BoundEmitter(em, None)
    b._q = "    "
    inf = b.lit(math.inf)
    if em.opts.target == "opencl" and em.opts.double:  # (OpenCL's INFINITY is a float: see BoundEmitter.body)
        inf = f"((double){inf})"
    D = BoxTextDomain(b, inf)
    root = em.entry.root
    rng: dict = {}
    grad: dict = {}
    BoxWalk(b, D, list(zip(lo, hi))).scope(rng, grad, frozenset(), None, want_grad=True)
    fmin = b.var(D.lo_end(rng[root][0]))
    fmax = b.var(D.hi_end(rng[root][1]))
    comps = [D.mag(x) for x in grad[root] if x is not None]
    if comps:
        s = b.var(D.up(D.sqrt(D.sum_squares(comps, grouped=True))))
        L = b.var(D.select(D.isnan(s), inf, s))
    else:
        L = b.lit(0.0)
    return b, (fmin, fmax, L)


def box_lines(b: BoundEmitter, tail: list[str]) -> list[str]:
    """The live statements of ``b`` followed by ``tail`` (the lines that read the results)."""
    b.lines += tail
    return b.live_lines()
