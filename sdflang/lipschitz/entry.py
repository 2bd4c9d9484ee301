"""The entry points: param_intervals, analyze and analyze_box (the pass over an entry, the tree
refinement, and the reason where the field may jump or is unbounded)."""

from __future__ import annotations

import math

import numpy as np

from ..intervals import Interval
from ..ir import Graph, Op, Ty
from .analysis import _JUMP_WHY, Analysis
from .constants import INFLATE
from .tree import refine_tree
from .values import Bound


def param_intervals(program, values: dict | None, use_ranges: bool) -> dict[str, tuple[Interval, ...]]:
    """Each param as intervals: its value (default or given), or its declared range."""
    out = {}
    flat = program.param_values(values)
    for p in program.params:
        if use_ranges and p.lo is not None:
            out[p.name] = tuple(Interval(lo, hi) for lo, hi in zip(p.lo, p.hi))
        else:
            out[p.name] = tuple(Interval.point(v) for v in flat[p.name])
    return out


def analyze(program, entry: str | None = None, params: dict | None = None, over_ranges: bool = False) -> Bound:
    """The Lipschitz bound of an entry at given param values (default: the defaults), or valid
    for every param value in the declared ranges (over_ranges=True; unranged params use their
    value)."""
    return analyze_box(program, entry, param_intervals(program, params, over_ranges))


def analyze_box(program, entry: str | None, intervals: dict[str, tuple[Interval, ...]],
                sum_pieces: bool = True) -> Bound:
    """The Lipschitz bound of an entry valid for every param value in the given intervals (one
    per component of each param)."""
    e = program.entry(entry)
    a = Analysis(program.graph, intervals, sum_pieces)
    a.run(e.root)
    top = a.nodes[e.root]
    grad_bound, struct = top.grad_bound, top.struct
    if program.graph.nodes[e.root].ty is Ty.F and not top.jumps:
        joint, why = a._joint([e.root])  # a component of a rotated vector (a row of an orthogonal matrix)
        if joint < struct and why.startswith("length of a rotation"):
            struct = top.struct = joint
            top.rule = why.replace("length of a rotation", "a component of a rotation")
    bound = Bound(None, grad_bound, struct, nodes=a.nodes, graph=program.graph, root=e.root, work=a.work)
    if top.jumps:
        origin = min(top.jumps, key=lambda j: (j not in a.escapes, program.graph.nodes[j].op is Op.CELL,
                                               _pos(program.graph, j), j))
        bound.reason_span = program.graph.spans[origin]
        if origin in a.escapes:
            box = a.escapes[origin]
            if box is None:
                bound.reason = ("cannot show that each cell's particle stays inside its cell, which the clamp of a "
                                "min reduction needs to be continuous: write the body as length(c.cell + u - x) - r "
                                "with u and r constant in the cell (and divide or offset outside the reduction)")
            else:
                shown = ", ".join(f"[{b.lo:.4g}, {b.hi:.4g}]" for b in box)
                bound.reason = (f"the particles of this min reduction may reach outside their cells (their extent "
                                f"relative to the cell is {shown}; it must lie within [0, 1] on every axis), so the "
                                "field can jump where the neighbourhood changes")
        elif program.graph.nodes[origin].op is Op.CELL:
            kind = a.kinds.get(program.graph.nodes[origin].attr[0], "max")
            if kind == "sum":
                size = program.graph.nodes[origin].attr[1]
                window = "[-0.5, 1.5]" if size == 2 else "[-1, 2]"
                bound.reason = ("a sum reduction jumps where its neighbourhood changes unless its body is zero for "
                                f"every cell whose relative position centre - c.cell leaves {window} on some axis; "
                                "cannot show that here: multiply the body by a compact window such as "
                                "max(1 - abs(x - c.cell), 0) or max(1 - length(d) / R, 0) (spec/language.md, Sec. 7)")
            else:
                bound.reason = (f"a {kind} reduction jumps where its neighbourhood changes "
                                "(only min reductions are clamped to their reach)")
        elif program.graph.nodes[origin].op is Op.ATAN2:
            bound.reason = "atan2 jumps by 2 pi across its branch cut (y = 0 with x < 0), which this field crosses"
        else:
            what = _JUMP_WHY.get(program.graph.nodes[origin].op, program.graph.nodes[origin].op.value)
            bound.reason = f"{what} of a value that varies with the point makes the field jump"
        return bound
    notes: list = []
    with np.errstate(all="ignore"):  # (huge values overflow in the searches: they check finiteness themselves)
        refined = refine_tree(program.graph, e.root, a.nodes, notes=notes)
    if refined is not None and refined < grad_bound:
        grad_bound = bound.gradient_bound = refined
        bound.refinements = notes
    best = min(grad_bound, struct)
    if not math.isfinite(best):
        worst = [i for i, nb in a.nodes.items() if not math.isfinite(nb.bound)]
        origin = min(worst, key=lambda j: (j,))
        bound.reason_span = program.graph.spans[origin]
        bound.reason = f"unbounded: {a.nodes[origin].rule}"
        return bound
    bound.lipschitz = best * (1.0 + INFLATE)
    return bound


def _pos(g: Graph, nid: int) -> int:
    s = g.spans[nid]
    return s.start if s is not None else 1 << 60
