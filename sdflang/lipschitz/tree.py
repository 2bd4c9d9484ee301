"""The refinement of an entry branch by branch (refine_tree): through min/max trees and the maps
that keep or scale a slope, each branch by its best rule: the condition of a min(c, X), the
symmetric search over its angles, a search already done for the same function, the split of a sum,
the uniform grid, or the directions of its terms; and the --explain texts of those rules."""

from __future__ import annotations

import math

from ..ir import Graph, Op, Ty
from .angles import angle_structure, box_side, gram_ratio, most_used, refine_over_angles, select_angles
from .conditioned import conditioned_norm
from .constants import MAX_BOXES, SPLIT_ANGLES, SPLIT_DEPTH, TREE_DEPTH, WORK_NODES
from .ridge import RIDGE_HOW, ridge_bound
from .symmetry import refine_symmetric
from .values import NodeBound, _gradient_free, _prod, _sum_bound

SPLIT_HOW = "as the sum of its two operands' refined bounds, by the triangle inequality"  # (--explain)
COND_HOW = ("where its varying operand is {what} {c:.6g} (elsewhere the constant is taken): by the rules of "
            "sums and products with its parts' ranges narrowed to that, and their own refined bounds and ranges, "
            "over {cases} cases")
SAME_HOW = ("as the same function of its angles as the one searched at {at}, whose angles' gradients it "
            "maps by an isometry (their Gram matrices agree): the same bound")


def refine_tree(graph: Graph, root: int, nodes: dict[int, NodeBound], max_boxes: int = MAX_BOXES,
                notes: list | None = None) -> float | None:
    """The angle refinement applied branch by branch: |grad min(a, b)| and |grad max(a, b)| are at
    most the larger of |grad a| and |grad b| (almost everywhere, and the field is continuous),
    |grad |a||, |grad -a| and |grad (a + c)| are |grad a| for c constant in p, a select on a
    condition with one value is its branch, and a factor constant in p scales the bound; each branch then boxes its own (at most 4) angles, where the
    whole entry may have more. The smaller of this and the plain gradient bound of each node is
    kept. ``notes`` receives (node, bound, how) for each branch refined."""
    # Over 120 lines on purpose: its nested functions share one refinement's budget, its memos
    # (done, searched) and its notes; a class would hold the same lines behind self.
    def strip(nid: int) -> tuple[int, float]:
        """The node under the maps that keep or scale the slope, and the scale (a loop: sums of
        thousands of constants must not recurse)."""
        scale = 1.0
        while True:
            n = graph.nodes[nid]
            if n.ty is not Ty.F:
                return nid, scale
            if n.op in (Op.NEG, Op.ABS):
                nid = n.args[0]
            elif n.op in (Op.ADD, Op.SUB, Op.MUL) and any(_gradient_free(nodes[x]) for x in n.args):
                k, other = n.args if _gradient_free(nodes[n.args[0]]) else n.args[::-1]
                if n.op is Op.MUL:
                    scale *= nodes[k].range.mag
                nid = other
            elif n.op is Op.DIV and _gradient_free(nodes[n.args[1]]) and nodes[n.args[1]].range.mig > 0:
                scale /= nodes[n.args[1]].range.mig
                nid = n.args[0]
            elif n.op is Op.SELECT and nodes[n.args[0]].range.lo == nodes[n.args[0]].range.hi:
                nid = n.args[1] if nodes[n.args[0]].range.lo != 0.0 else n.args[2]  # its branch
            else:
                return nid, scale

    def cores(start: int) -> list[int]:
        """The branches under the min/max tree (a loop with a visited set: the branches of a
        shared value are visited once, and long chains of min do not recurse)."""
        out, seen, todo = [], set(), [start]
        while todo:
            core, _ = strip(todo.pop())
            if core in seen:
                continue
            seen.add(core)
            n = graph.nodes[core]
            if n.op in (Op.MIN, Op.MAX) and n.ty is Ty.F:
                todo.extend(n.args)
            else:
                angles = select_angles(graph, core, nodes)
                if angles and len(angles) <= 6:
                    out.append(core)
        return out

    # The branches share a budget of box-nodes (boxes times the nodes evaluated per box), so the
    # cost stays that of one refinement of a gyroid-sized entry.
    work = max_boxes * WORK_NODES
    refined = sorted(cores(root))
    total = sum(len(graph.reachable([i])) for i in refined)
    share = max(1, min(max_boxes, work // max(1, total)))
    done: dict[int, tuple[float, float]] = {}  # core -> (its bound, the floor it was refined to)
    searched: dict = {}  # angle_structure key -> (the search's bound, its J, its node)

    def go(nid: int, floor: float, depth: int = 0, splits: int = 0, budget: int = share) -> float:
        # floor: a bound already known for a sibling under a max: refining below it gains nothing
        plain = nodes[nid].grad_bound
        core, scale = strip(nid)
        if scale == 0.0:  # times a constant zero
            return 0.0
        inner = floor / scale
        hit = done.get(core)
        if hit is not None and (hit[1] <= inner or hit[0] <= inner):  # refined at least this far
            out = hit[0]
        else:
            out = refine_core(core, inner, depth, splits, budget)
            done[core] = (out, inner)
        if core != nid:
            out = _prod(scale, out)
        return out if out < plain else plain

    def refine_core(core: int, inner: float, depth: int, splits: int, budget: int) -> float:
        n = graph.nodes[core]
        out = None
        if n.op in (Op.MIN, Op.MAX) and n.ty is Ty.F:
            # min(c, X): the slope of X only where X < c (the constant's is 0); where this applies,
            # X's refinement over all points is skipped (it only loses to it: porous_28d 806 vs 30)
            got = None if depth >= TREE_DEPTH else conditioned_norm(
                graph, nodes, core, lambda y, k: go(y, 0.0, depth + 1, splits, max(1, budget // k)))
            if got is not None:
                out = got[0]
                if notes is not None and out < nodes[core].grad_bound:
                    what = "<=" if n.op is Op.MIN else ">="
                    c = nodes[graph.nodes[core].args[0]]
                    c = c if _gradient_free(c) else nodes[graph.nodes[core].args[1]]
                    notes.append((core, out, COND_HOW.format(what=what, c=c.range.hi if n.op is Op.MIN else c.range.lo,
                                                             cases=got[1]) + got[2]))
            if out is None and depth < TREE_DEPTH:  # deeper min/max trees keep their plain bounds below here
                first, second = sorted(n.args, key=lambda x: -nodes[x].grad_bound)  # the looser first
                a = go(first, inner, depth + 1, splits, budget)
                out = max(a, go(second, max(inner, a), depth + 1, splits, budget))
        else:
            angles = select_angles(graph, core, nodes)
            how = ""
            mark = len(notes) if notes is not None else 0
            if angles and len(angles) <= 6:  # with many more angles than boxed ones it rarely pays
                boxed = most_used(graph, core, angles)
                info: dict = {}
                shape = angle_structure(graph, core, nodes, boxed) if len(boxed) == len(angles) else None
                seen = searched.get(shape[0]) if shape is not None else None
                lam = gram_ratio(seen[1], shape[1]) if seen is not None else None
                if lam is not None:  # the same function of its angles, searched already
                    out = seen[0] * lam
                    sp = graph.spans[seen[2]]
                    how = SAME_HOW.format(at=f"{sp.source.path}:{sp.source.line_col(sp.start)[0]}" if sp else "above")
                else:
                    out = refine_symmetric(graph, core, nodes, boxed, max_boxes=budget, floor=inner, info=info)
                if out is not None and lam is None:
                    how = (f"by the gradient intervals over {info['boxes']} boxes of {len(boxed)} "
                           f"angle{'s' * (len(boxed) > 1)}, searched "
                           f"from the fundamental boxes of {info['symmetries']} symmetries of |grad|")
                    if shape is not None:
                        searched.setdefault(shape[0], (out, shape[1], core))
            if (out is None and angles and len(angles) <= SPLIT_ANGLES and n.op in (Op.ADD, Op.SUB)
                    and n.ty is Ty.F and splits < SPLIT_DEPTH):
                # |grad (a +- b)| <= |grad a| + |grad b|: each operand refined alone has fewer angles (a
                # symmetric search where the whole had too many, or too high a degree, for one). Where
                # this applies it beat the uniform grid of the whole in every example, so that is skipped.
                out = _sum_bound(go(n.args[0], 0.0, depth + 1, splits + 1, budget),
                                 go(n.args[1], 0.0, depth + 1, splits + 1, budget))
                how = SPLIT_HOW
            elif out is None and angles and len(angles) <= 6:
                out = refine_over_angles(graph, core, nodes, angles=boxed, max_boxes=budget)
                how = (f"by the gradient intervals over a grid of {box_side(len(boxed), budget) ** len(boxed)} "
                       f"boxes of {len(boxed)} angle{'s' * (len(boxed) > 1)}")
            if n.op in (Op.ADD, Op.SUB) and n.ty is Ty.F:
                ridge = ridge_bound(graph, core, nodes)
                if ridge is not None and (out is None or ridge < out):
                    if notes is not None:
                        del notes[mark:]  # the operands' refinements are not used
                    out, how = ridge, RIDGE_HOW
            if notes is not None and out is not None and out < nodes[core].grad_bound:
                notes.append((core, out, how))
        plain = nodes[core].grad_bound
        return plain if out is None or not out < plain else out

    best = go(root, 0.0)
    return best if math.isfinite(best) else None
