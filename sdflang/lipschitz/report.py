"""The text of ``sdfc check --explain``: which rule bounded which source expression, the refinements
used, and the bound (Bound.explain)."""

from __future__ import annotations

import math

from ..ir import Op, Ty
from .constants import INFLATE
from .ridge import RIDGE_HOW
from .tree import COND_HOW
from .values import Bound


def explain(b: Bound) -> str:
    """One line per source expression (the outermost node of each span), in source order."""
    g = b.graph
    best: dict[tuple, int] = {}
    for nid in b.nodes:
        span = g.spans[nid]
        if span is None or g.nodes[nid].ty is not Ty.F or g.nodes[nid].op in (Op.CONST, Op.PARAM):
            continue
        key = (span.source.path, span.start, span.end)
        best[key] = max(best.get(key, -1), nid)
    lines: list[str] = []
    for key in sorted(best, key=lambda k: (k[0], k[1], -k[2])):
        nid = best[key]
        nb = b.nodes[nid]
        span = g.spans[nid]
        text = " ".join(span.source.text[span.start:span.end].split())
        if len(text) > 60:
            text = text[:57] + "..."
        bound = f"{nb.bound:.6g}" if math.isfinite(nb.bound) else "unbounded"
        if nb.jumps:
            cells_only = all(g.nodes[j].op is Op.CELL for j in nb.jumps)
            bound = f"{bound} within each cell" if cells_only else "jumps"
        line = (f"{span.source.path}:{span.line}:{span.column}: L <= {bound}  [{nb.rule}; gradient "
                f"{nb.grad_bound:.6g}, rules {nb.struct:.6g}]  `{text}`")
        if not lines or lines[-1] != line:  # a block and its result expression can print alike
            lines.append(line)
    for nid, value, how in b.refinements:
        span = g.spans[nid]
        where = f"{span.source.path}:{span.line}:{span.column}: " if span is not None else ""
        label = "refinement" if how == RIDGE_HOW or how.startswith(COND_HOW.split("{")[0]) else "angle refinement"
        lines.append(f"{where}{label}: |grad| <= {value:.6g} {how} (the rules above gave "
                     f"{b.nodes[nid].grad_bound:.6g})")
    if b.lipschitz is not None:
        lines.append(f"bound: {b.lipschitz:.9g} (gradient intervals {b.gradient_bound:.9g}, structural rules "
                     f"{b.structural_bound:.9g}: the smaller, inflated by {INFLATE:g} for rounding)")
    else:
        lines.append(f"no bound: {b.reason}")
    return "\n".join(lines)
