"""A sum reduction's cells evaluated together over pieces of the centre's position in its cell
(Analysis's PiecesMixin: _sum_by_pieces), and the classes of body nodes whose bounds must agree."""

from __future__ import annotations

import itertools

from ..intervals import Interval, apply_rule
from ..ir import Op, Ty
from .cells import Box
from .constants import SUBWIN, SUBWIN_NODES, SUBWIN_SHARE, SUBWIN_WORK
from .values import NO_GRAD, NodeBound, _grad_add, _grad_hull, _is_zero


def _value_key(nb: NodeBound) -> tuple:
    """What the rules read of a node's bound (not its rule's text, nor which jumps it has)."""
    return (nb.range, nb.grad, nb.struct, bool(nb.jumps))


def _shape_key(nb: NodeBound) -> tuple:
    """What the slope rules of a length read of a node below it (_length, _joint, _peel): its
    gradient and structural bound, and its range only where it is constant in p (a scaling's
    factor; whether a range is finite decides _cell_constant)."""
    if nb.struct == 0.0 and _is_zero(nb.grad):
        return (nb.grad, 0.0, nb.range, bool(nb.jumps))
    return (nb.grad, nb.struct, bool(nb.jumps))


class PiecesMixin:
    """Analysis's evaluation of sum reductions by pieces (see the module's docstring)."""

    def _sum_by_pieces(self, body: int, rid: int, size: int, support: Box):
        """The gradient of a sum reduction from its cells evaluated together: the centre's position in
        its cell, v, is cut into SUBWIN^3 pieces V; in V, the cell at offset o of the neighbourhood
        has u = centre - cell in V + 1 - o on each axis, so every node that is a function of u is
        narrowed to that box (all of them see the same u), the cells' gradients are added, and the
        hull over the pieces bounds the sum. This keeps both the correlation between a kernel's value
        and its slope and the positions of the cells relative to each other, which one interval over
        the whole window loses. Cells whose box misses the support add nothing. (grad, struct), or
        None when the body is too large or holds another reduction."""
        # Over 120 lines on purpose: one pass that saves the analysis's nodes, narrows and evaluates
        # each piece's cells with shared memos, and restores the nodes in its finally; split, the
        # parts would pass that state back and forth.
        order, dep = [], set()
        for i in self.g.reachable([body]):
            n = self.g.nodes[i]
            rel = i in self.lin and rid in self.lin[i] and self.lin[i][rid].relative
            if rel or any(a in dep for a in n.args):
                if n.op in (Op.REDUCE, Op.REACH) or len(order) >= SUBWIN_NODES:
                    return None
                dep.add(i)
                order.append(i)
        if body not in dep:
            return None
        v = Interval(-0.5, 0.5) if size == 2 else Interval(0.0, 1.0)  # centre - round(centre), - floor(centre)
        pieces = [Interval(v.lo + (v.hi - v.lo) * k / SUBWIN, v.lo + (v.hi - v.lo) * (k + 1) / SUBWIN)
                  for k in range(SUBWIN)]
        # per axis and piece, the cells' extents on that axis that meet the support's (a cell whose box
        # misses the support on some axis adds nothing there); a piece's boxes are their products, in
        # the order of the offsets
        extents = [[[e for e in (Interval(p.lo + 1 - o, p.hi + 1 - o) for o in range(size))
                     if not (e.hi <= sup.lo or e.lo >= sup.hi)] for p in pieces] for sup in support]
        by_piece = [list(itertools.product(extents[0][k0], extents[1][k1], extents[2][k2]))
                    for k0, k1, k2 in itertools.product(range(SUBWIN), repeat=3)]
        if len(order) * sum(len(b) for b in by_piece) > SUBWIN_WORK:
            return None
        saved = {i: self.nodes[i] for i in order}
        grad, struct = None, 0.0
        # A node's bound depends on the box only through the axes of u it is a function of (its
        # relative forms' axes and its operands'), so it is computed once per projection of the
        # boxes onto those axes: the one-axis nodes of a kernel (fades, per-axis offsets) 4 times
        # instead of 64. The axes come from the structure, before any box.
        dep_axes: dict[int, tuple[int, ...]] = {}
        for i in order:
            ax = {f.axis for r, f in self._forms(i).items() if r == rid and f.relative}
            for a in self.g.nodes[i].args:
                ax.update(dep_axes.get(a, ()))
            dep_axes[i] = tuple(sorted(ax))
        # Nodes that are the same function of the same inputs have the same bound in a box: the two
        # kernels of a cell whose random numbers differ only in their seeds, or the bodies of two
        # reductions that differ so (noise_pile's three noises). They share one class (_piece_class).
        cls = {i: self._piece_class(i, rid, cls) for cls in [{}] for i in order}
        whole = (cls[body], size, support)  # the body's class holds its whole sub-expression's
        if SUBWIN_SHARE and whole in self._piece_memo:
            return self._piece_memo[whole]
        memo = self._piece_memo
        # A node whose rules read only its operands' bounds (and, to subdivide, its dominator's) is
        # computed once per distinct set of those values: the nodes above a kernel's length see a
        # few lengths' ranges over the 64 boxes, since mirrored boxes give the same one.
        # A length's range is its operands' (the box moves them), but its slope rules (_length,
        # _joint through _peel) read only the slopes below it and which of those nodes are
        # constant in p: its gradient and rule are computed once per distinct _shape_key of them.
        plan = []
        for i in order:
            n = self.g.nodes[i]
            own = tuple(sorted({f.axis for r, f in self.lin.get(i, {}).items() if r == rid and f.relative}))
            dom = self.doms.get(i, ())
            by_value = len(dep_axes[i]) == 3 and self._local_rules(i)  # (fewer axes: few projections)
            deep = None
            if len(dep_axes[i]) == 3 and n.op is Op.LENGTH and not self._has_trig(i):
                deep = sorted({x for x in self.g.reachable(list(n.args)) if x in dep}
                              | {a for x in self.g.reachable(list(n.args)) if x in dep for a in self.g.nodes[x].args}
                              | set(n.args))
            plan.append([i, cls[i], dep_axes[i], n.args if by_value else None, own,
                         dom[1] if len(dom) > 1 else None, deep, False])
        read = {a for entry in plan if entry[3] is not None for a in (*entry[3], entry[5]) if a is not None}
        for entry in plan:
            entry[7] = entry[0] in read  # its value's number is read by a node computed by value
        nodes, canon, seen = self.nodes, self._piece_values, {}
        joint_memo, self._joint_memo = self._joint_memo, None

        def vid(nb: NodeBound) -> int:  # a bound's value as a small int (every bound here stays alive)
            v = seen.get(id(nb))
            if v is None:
                v = seen[id(nb)] = canon.setdefault(_value_key(nb), len(canon))
            return v

        shapes: dict[int, int] = {}
        alive: list[NodeBound] = []

        def sid(nb: NodeBound) -> int:  # _shape_key as a small int
            v = shapes.get(id(nb))
            if v is None:
                v = shapes[id(nb)] = canon.setdefault(("shape",) + _shape_key(nb), len(canon))
            return v

        combos = {entry[2] for entry in plan} | {entry[4] for entry in plan}
        inside = set(order)
        vals = {a: vid(nodes[a]) for a in read if a not in inside}  # node -> its bound's number, now
        try:
            for piece_boxes in by_piece:
                total, total_struct = NO_GRAD, 0.0
                for box in piece_boxes:
                    self.sub_windows[rid] = box  # type: ignore[assignment]
                    ends = [(b.lo, b.hi) for b in box]
                    proj = {axes: tuple(ends[k] for k in axes) for axes in combos}  # once per box
                    for i, c, axes, args, own, t, deep, is_read in plan:
                        if deep is not None:
                            key = (c, "slope", tuple([sid(nodes[a]) for a in deep]))
                            slope = memo.get(key) if SUBWIN_SHARE else None
                            if slope is None:
                                hit = self._refine(i, self.node(i))
                                memo[key] = hit
                            else:  # the same slopes below: its gradient and rule, and its own range
                                self.work += 1
                                rng = apply_rule(self.g.nodes[i], [nodes[a].range for a in self.g.nodes[i].args],
                                                 [Ty.F] * len(self.g.nodes[i].args))
                                hit = self._refine(i, NodeBound(rng, slope.grad, slope.struct, slope.rule, slope.jumps))
                                alive.append(hit)  # (vid and sid key bounds by id: each must outlive the loop)
                            self.nodes[i] = hit
                            if is_read:
                                vals[i] = vid(hit)
                            continue
                        if args is None:
                            key = (c, proj[axes])
                        else:
                            key = (c, tuple([vals[a] for a in args]), -1 if t is None else vals[t], proj[own])
                        got = memo.get(key) if SUBWIN_SHARE else None  # (its bound, and that bound's number)
                        if got is None:
                            hit = self._univariate(i, self._refine(i, self.node(i)))
                            got = memo[key] = (hit, vid(hit) if is_read else None)
                        elif is_read and got[1] is None:
                            got = memo[key] = (got[0], vid(got[0]))
                        self.nodes[i] = got[0]
                        if is_read:
                            vals[i] = got[1]
                    out = self.nodes[body]
                    total = _grad_add(total, out.grad)
                    total_struct += out.struct
                grad = total if grad is None else _grad_hull(grad, total)
                struct = max(struct, total_struct)
        finally:
            self.sub_windows.pop(rid, None)
            self.nodes.update(saved)
            self._joint_memo = joint_memo
        memo[whole] = grad, struct  # type: ignore[assignment]
        return grad, struct

    def _piece_class(self, nid: int, rid: int, cls: dict[int, int]) -> int:
        """The class of a body node of reduction rid for _sum_by_pieces (cls: the classes of the
        body nodes before it, which it extends). Two nodes share a class when their bounds in a
        box of u must agree: the same op, type and attribute; operands of one class each, with the
        same pattern of repeated operands (x * x is not x * y); the same affine forms (the
        reduction's own as "0"). An operand outside the body enters by its bound and forms when it
        is constant in p (a cell's random number, a param, the cell's coordinate: the rules see
        only those), and as itself otherwise (the point, whose gradient the rules see)."""
        n = self.g.nodes[nid]
        open_ = self.g.reductions_of(nid) | {rid}
        first: dict[int, int] = {}
        refs = []
        for a in n.args:
            pos = first.setdefault(a, len(first))
            if a in cls:
                refs.append(("d", cls[a], pos))
                continue
            nb = self.nodes[a]
            if _is_zero(nb.grad) and nb.struct == 0.0:
                an = self.g.nodes[a]
                refs.append(("v", an.op, an.ty, self._attr_key(a, rid) if an.op in (Op.CONST, Op.CELL) else None,
                             nb.range, bool(nb.jumps), self._forms_key(a, rid, open_), pos))
            else:
                refs.append(("n", a, self._forms_key(a, rid, open_), pos))
        key = (n.op, n.ty, self._attr_key(nid, rid), tuple(refs), self._forms_key(nid, rid, open_))
        table = self._piece_keys
        c = table.get(key)
        if c is None:
            c = table[key] = len(table)
        cls[nid] = c
        return c

    def _local_rules(self, nid: int) -> bool:
        """Whether the node's bound is a function of its operands' bounds, its dominator's (for
        _univariate) and its own forms alone: the rules of _float_rule that look no deeper. Not
        length or pow (their vector and norm rules look below the operands), a sum with a min
        operand (_gated_sum), or a min or max over a trig operand (_best)."""
        n = self.g.nodes[nid]
        if n.op in (Op.LENGTH, Op.POW, Op.REDUCE, Op.REACH):
            return False
        if n.op is Op.ADD:
            return all(self.g.nodes[a].op is not Op.MIN for a in n.args)
        if n.op in (Op.MIN, Op.MAX):
            return not any(self._has_trig(a) for a in n.args)
        return True

    def _attr_key(self, nid: int, rid: int):
        """A node's attribute with reduction rid's id as 0 (a cell of rid: its size and axis)."""
        n = self.g.nodes[nid]
        if n.op is Op.CELL:
            return (0 if n.attr[0] == rid else n.attr[0],) + tuple(n.attr[1:])
        try:
            hash(n.attr)
        except TypeError:
            return ("node", nid)
        return n.attr

    def _forms_key(self, nid: int, rid: int, open_: frozenset[int]) -> tuple:
        """A node's affine forms in the reductions open at a body node (rid as 0). Forms in other
        reductions cannot reach it: their cells are not in scope."""
        return tuple(sorted(((0 if r == rid else r), f) for r, f in self.lin.get(nid, {}).items() if r in open_))
