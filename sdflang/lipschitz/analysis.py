"""Static Lipschitz bounds: sup |grad f| over all points, with the derivation.

Three analyses run together over the IR of an entry, node by node in id order:

- **ranges**: the interval of every node over all points (each coordinate ranges over the
  real line) and over the params' declared ranges, or at given param values;
- **gradients** (forward mode): an interval for each partial derivative of every float node;
  the bound is ``sqrt(sum_j max |d_j f|^2)``;
- **structural rules**: one number per node, by the rules of sums, products, composition,
  min/max/abs/smooth min, and linear maps by their spectral norm (a constant Jacobian is known
  exactly; the norm of a vector (``length``) is bounded by the spectral norm of its Jacobian).

The bound reported is the smaller of the two, inflated by 1e-9 relative to cover rounding.

Discontinuities: floor, ceil, sign, casts to integers, comparisons, mod and fmod of values that
depend on the point make the field jump, so no Lipschitz bound exists; the analysis then says
which expression (with its span) is responsible. The one exception is the cell machinery of a
``min`` reduction: it is clamped to its neighbourhood's reach (spec/language.md, Sec. 7), which
makes it continuous provided each cell's body is at least the distance from the centre to that
cell; its bound is then the larger of its body's bound (cell quantities are constant within a
cell) and that of the reach.
"""

from __future__ import annotations

import math

import numpy as np

from ..intervals import FULL, INF, ZERO, Interval, apply_rule, cos_range, sin_range, square
from ..ir import Graph, Node, Op, Ty
from .cells import CellsMixin, Lin
from .domain import spectral
from .pieces import PiecesMixin
from .rotations import RotationsMixin
from .subdivide import SubdivideMixin
from .values import NO_GRAD, Grad, NodeBound, _grad_add, _grad_hull, _grad_scale, _is_zero, _prod, _sym

# The rules of _float_rule for these ops, where every operand has the gradient NO_GRAD and structural
# bound 0: their text (the gradient is NO_GRAD and the bound 0, as the rules compute)
_SLOPE_FREE = {Op.ADD: "sum: the bounds add", Op.SUB: "sum: the bounds add", Op.NEG: "negation keeps the bound",
               Op.MUL: "scaling by a constant: sup|f| L(g) + sup|g| L(f)",
               Op.DIV: "quotient: (L(f) sup|g| + sup|f| L(g)) / inf|g|^2"}
# Ops whose value jumps wherever their argument varies with the point.
JUMPING = {Op.FLOOR, Op.CEIL, Op.SIGN, Op.MOD, Op.FMOD, Op.LT, Op.LE, Op.GT, Op.GE, Op.EQ, Op.NE}
_JUMP_WHY = {
    Op.FLOOR: "floor", Op.CEIL: "ceil", Op.SIGN: "sign", Op.MOD: "mod", Op.FMOD: "fmod",
    Op.CAST: "a conversion to an integer", Op.LT: "a comparison", Op.LE: "a comparison",
    Op.GT: "a comparison", Op.GE: "a comparison", Op.EQ: "a comparison", Op.NE: "a comparison",
}


def _deriv(op: Op, r: Interval) -> tuple[Interval, str]:
    """The range of f' over r for a unary float function, and the rule's name."""
    if op is Op.SIN:
        return cos_range(r), "sin: |cos| <= 1"
    if op is Op.COS:
        return -sin_range(r), "cos: |sin| <= 1"
    if op is Op.EXP:
        return apply_rule(Node(Op.EXP, Ty.F), [r], [Ty.F]), "exp: exp over the argument's range"
    if op is Op.LOG:
        return (Interval.point(1.0) / r if r.lo > 0 else FULL), "log: 1/x over the argument's range"
    if op is Op.SQRT:
        if r.lo > 0:
            return Interval(0.0, 0.5 / math.sqrt(r.lo)), "sqrt: 1/(2 sqrt x) over the argument's range"
        return Interval(0.0, INF), "sqrt: unbounded derivative at 0 (use length() for norms)"
    if op is Op.ATAN:
        return Interval(1.0 / (1.0 + square(r).hi) if math.isfinite(square(r).hi) else 0.0, 1.0 / (1.0 + square(r).lo)), \
            "atan: 1/(1+x^2)"
    if op in (Op.ASIN, Op.ACOS):
        if -1.0 < r.lo and r.hi < 1.0:
            m = 1.0 / math.sqrt(1.0 - r.mag * r.mag)
            return (Interval(0.0, m) if op is Op.ASIN else Interval(-m, 0.0)), f"{op.value}: 1/sqrt(1-x^2)"
        return FULL, f"{op.value}: unbounded derivative at +-1"
    if op is Op.TAN:
        return FULL, "tan: unbounded derivative at its poles"
    raise AssertionError(op)


class Analysis(CellsMixin, PiecesMixin, SubdivideMixin, RotationsMixin):
    """The three analyses of one entry's graph (see the module's docstring): the core pass and the
    rules of each op here, the refinements in the mixins (cells.py, pieces.py, subdivide.py,
    rotations.py)."""

    def __init__(self, graph: Graph, params: dict[str, tuple[Interval, ...]], sum_pieces: bool = True):
        self.sum_pieces = sum_pieces  # evaluate sum reductions cell by cell over pieces of the cell
        self.g = graph
        self.params = params
        self.nodes: dict[int, NodeBound] = {}
        self.cell_floors: dict[int, set[int]] = {}  # rid -> the FLOOR nodes that pick its cells
        self.kinds: dict[int, str] = {}  # rid -> min, max or sum
        self.centres: dict[int, tuple[int, ...]] = {}  # rid -> the centre's node ids (from its REACH)
        self.escapes: dict[int, tuple | None] = {}  # min REDUCE nodes whose particles may leave their cells
        # Cell-relative coordinates: rid -> the window of u = centre - cell over the neighbourhood's cells,
        # and node -> {rid: Lin} for the nodes that are affine in one centre component and its cell's.
        self.windows: dict[int, Interval] = {}
        self.sub_windows: dict[int, tuple[Interval, Interval, Interval]] = {}  # rid -> a piece of its window
        self.hood_centres: dict[int, dict[int, int]] = {}  # rid -> axis -> centre node (from the cells' bases)
        self.rev: dict[int, dict[int, Lin]] = {}
        self.lin: dict[int, dict[int, Lin]] = {}
        self.work = 0
        self.doms: dict[int, tuple[int, ...]] = {}  # node -> its nearest dominators in p (see _dominators)
        self.supported: dict[int, tuple] = {}  # sum REDUCE nodes shown compactly supported -> the support box
        self._coef_memo: dict = {}  # node -> its angles as a rotation coefficient (structure only)
        self._orth_memo: dict = {}  # (forms, core, varying angles) -> the orthogonality check's answer
        self._shape_memo: dict = {}  # _orthogonal: the angles, in order -> {coefficient node: its shape}
        self._piece_keys: dict[tuple, int] = {}  # _piece_class: a body node's key -> its class
        self._joint_memo: dict | None = None  # _joint's answers during run's pass (see run)
        self._piece_values: dict[tuple, int] = {}  # _sum_by_pieces: a bound's _value_key -> its number
        self._piece_memo: dict[tuple, object] = {}  # _sum_by_pieces: (class, its box's axes) -> bound; and
        #                                                 (body's class, size, support) -> (grad, struct)

    def run(self, root: int) -> None:
        ids = self.g.reachable([root])
        self._find_reduction_floors(ids)
        # In this pass a node's bound, once computed, stays: _joint's answers for its operands
        # hold for every later node (the subdivisions, which change bounds for a while, turn the
        # memo off while they run)
        self._joint_memo = {}
        try:
            for nid in ids:
                n = self.g.nodes[nid]
                nb = self._refine(nid, self.node(nid))
                self.doms[nid] = self._dominators(nid, n) if (not _is_zero(nb.grad) or nb.struct > 0) else ()
                self.nodes[nid] = self._univariate(nid, nb)
        finally:
            self._joint_memo = None

    def _const_is(self, nid: int, value: float) -> bool:
        n = self.g.nodes[nid]
        return n.op is Op.CONST and n.ty is Ty.F and n.attr == value

    def node(self, nid: int) -> NodeBound:
        self.work += 1
        n = self.g.nodes[nid]
        if n.op is Op.CONST:
            return NodeBound(Interval.point(float(n.attr)), rule="constant")
        if n.op is Op.PARAM:
            return NodeBound(self.params[n.attr[0]][n.attr[1]], rule="param (constant in p)")
        if n.op is Op.POINT:
            g = [ZERO, ZERO, ZERO]
            g[n.attr] = Interval.point(1.0)
            return NodeBound(FULL, tuple(g), 1.0, f"p.{'xyz'[n.attr]}")  # type: ignore[arg-type]
        args = [self.nodes[a] for a in n.args]
        if len(args) == 2:  # (most nodes: no new set when one side has no jumps)
            j0, j1 = args[0].jumps, args[1].jumps
            jumps = j0 if not j1 else j1 if not j0 else j0 | j1
        else:
            jumps = args[0].jumps if len(args) == 1 else frozenset().union(*(a.jumps for a in args))
        if n.op is Op.CELL:
            # The cell's choice is its own jump origin (cleared by a clamped min reduction); the
            # floor that picks the base is not, since the user's code may share that node.
            r = args[0].range + Interval(0.0, float(n.attr[1] - 1))
            own = self.cell_floors.get(n.attr[0], set())
            return NodeBound(r, rule="cell coordinate (constant within a cell)", jumps=(jumps - own) | {nid})
        if n.op is Op.REDUCE:
            return self._reduce(nid, n, args, jumps)
        if n.op is Op.SELECT and args[0].range.lo == args[0].range.hi:
            # a condition with one value everywhere (of params, say): the select is its branch
            pick = args[1] if args[0].range.lo != 0.0 else args[2]
            return NodeBound(pick.range, pick.grad, pick.struct,
                             "select with a condition constant in p: its branch's bound", pick.jumps)
        # (the argument types: the integer rules and casts read them; float rules do not)
        arg_types = [self.g.nodes[a].ty for a in n.args] if n.ty is not Ty.F or n.op is Op.CAST else None
        if n.ty is not Ty.F and args and all(a.range.lo == a.range.hi and math.isfinite(a.range.lo) for a in args):
            folded = _fold_point(n, [a.range.lo for a in args], arg_types)
            if folded is not None:  # integer and bool ops of single values: the value itself
                return NodeBound(Interval.point(folded), rule="integer or bool of constants (its value)", jumps=jumps)
        rng = apply_rule(n, [a.range for a in args], arg_types)
        if n.ty is not Ty.F or n.op in JUMPING or n.op is Op.CAST and n.ty is not Ty.F:
            if n.op in JUMPING or (n.op is Op.CAST and self.g.nodes[n.args[0]].ty is Ty.F):  # noqa: SIM102
                if any(not _is_zero(a.grad) or a.struct > 0 for a in args):  # it varies: it jumps
                    jumps = jumps | {nid}
            if n.ty is not Ty.F:
                return NodeBound(rng, rule="integer or bool (piecewise constant)", jumps=jumps)
            if n.op in (Op.MOD, Op.FMOD):  # x - y * q with q piecewise constant: slope of x a.e.
                return NodeBound(rng, args[0].grad, args[0].struct, f"{n.op.value}: slope 1 between its jumps", jumps)
            return NodeBound(rng, NO_GRAD, 0.0, f"{n.op.value}: piecewise constant", jumps)
        grad, struct, rule = self._float_rule(n, args)
        if n.op is Op.ATAN2 and args[1].range.lo < 0 and args[0].range.contains(0.0) and (
                not _is_zero(args[0].grad) or not _is_zero(args[1].grad)):
            jumps = jumps | {nid}  # the branch cut at y = 0, x < 0: the angle jumps by 2 pi
        return NodeBound(rng, grad, struct, rule, jumps)

    def _cell_constant(self, nid: int) -> bool:
        nb = self.nodes[nid]
        return nb.struct == 0.0 and _is_zero(nb.grad) and math.isfinite(nb.range.lo) and math.isfinite(nb.range.hi)

    def _float_rule(self, n: Node, a: list[NodeBound]) -> tuple[Grad, float, str]:
        op = n.op
        if op is Op.ADD:
            gated = self._gated_sum(n)
            if gated:
                return _grad_hull(a[0].grad, a[1].grad), max(a[0].bound, a[1].bound), \
                    "sum of terms that never vary together (the outside and inside parts of a box): the larger bound"
        if op in _SLOPE_FREE and a[0].grad is NO_GRAD and a[0].struct == 0.0 and (
                len(a) == 1 or a[1].grad is NO_GRAD and a[1].struct == 0.0):
            # operands constant in p (within a cell: the random numbers): the rules below give 0 and
            # 0 (NO_GRAD is the zero gradient the constants and their results share)
            return NO_GRAD, 0.0, _SLOPE_FREE[op]
        if op in (Op.ADD, Op.SUB):
            sign = Interval.point(1.0 if op is Op.ADD else -1.0)
            return _grad_add(a[0].grad, _grad_scale(sign, a[1].grad)), a[0].struct + a[1].struct, \
                "sum: the bounds add"
        if op is Op.NEG:
            return _grad_scale(Interval.point(-1.0), a[0].grad), a[0].struct, "negation keeps the bound"
        if op is Op.MUL:
            grad = _grad_add(_grad_scale(a[0].range, a[1].grad), _grad_scale(a[1].range, a[0].grad))
            struct = _prod(a[0].range.mag, a[1].struct) + _prod(a[1].range.mag, a[0].struct)
            kind = "scaling by a constant" if a[0].struct == 0 or a[1].struct == 0 else "product"
            return grad, struct, f"{kind}: sup|f| L(g) + sup|g| L(f)"
        if op is Op.DIV:
            den = a[1].range
            if den.contains(0.0) and a[1].struct + a[0].struct > 0:
                return (FULL, FULL, FULL), INF, "quotient: the denominator's range contains 0"
            inv = Interval.point(1.0) / den
            grad = _grad_add(_grad_scale(inv, a[0].grad), _grad_scale(-(a[0].range * inv * inv), a[1].grad))
            m = inv.mag
            struct = _prod(m, a[0].struct) + _prod(a[0].range.mag * m * m, a[1].struct)
            return grad, struct, "quotient: (L(f) sup|g| + sup|f| L(g)) / inf|g|^2"
        if op in (Op.MIN, Op.MAX):  # each operand's best bound (its gradient's, or as a rotated vector's row)
            return (_grad_hull(a[0].grad, a[1].grad), max(self._best(n.args[0]), self._best(n.args[1])),
                    f"{op.value}: the larger bound")
        if op is Op.SMIN:
            grad = _grad_add(_grad_hull(a[0].grad, a[1].grad), _grad_scale(Interval(-0.25, 0.0), a[2].grad))
            return grad, max(a[0].struct, a[1].struct) + 0.25 * a[2].struct, "smooth min: the larger bound"
        if op is Op.ABS:
            r = a[0].range
            grad = a[0].grad if r.lo >= 0 else (_grad_scale(Interval.point(-1.0), a[0].grad) if r.hi <= 0 else
                                                tuple(_sym(g.mag) for g in a[0].grad))
            return grad, a[0].struct, "abs keeps the bound"  # type: ignore[return-value]
        if op is Op.SELECT:
            return _grad_hull(a[1].grad, a[2].grad), max(a[1].struct, a[2].struct), "select: the larger bound"
        if op is Op.LENGTH:
            return self._length(a, n.args)
        if op is Op.REACH:
            grad = tuple(_sym(max(x.grad[j].mag for x in a)) for j in range(3))
            return grad, max(x.struct for x in a), "reach: 1-Lipschitz in the centre"  # type: ignore[return-value]
        if op is Op.CAST:  # to float, from an integer or bool: piecewise constant
            return NO_GRAD, 0.0, "conversion of an integer: piecewise constant"
        if op is Op.POW:
            parts = self._pnorm_parts(n)
            if parts is not None:  # (sum |u_i|^e)^(1/e) with e >= 2: a norm, bounded like length
                grad, struct, _ = self._length([self.nodes[u] for u in parts], parts)
                return grad, struct, "an e-norm with e >= 2 (at most the Euclidean norm's bound)"
            return self._pow(a)
        if op is Op.ATAN2:
            y, x = a[0], a[1]
            r2 = square(x.range) + square(y.range)
            if r2.lo <= 0:
                if _is_zero(x.grad) and _is_zero(y.grad):
                    return NO_GRAD, 0.0, "atan2 of constants"
                return (FULL, FULL, FULL), INF, "atan2: unbounded derivative at the origin"
            inv = Interval.point(1.0) / r2
            grad = _grad_add(_grad_scale(x.range * inv, y.grad), _grad_scale(-(y.range * inv), x.grad))
            m = 1.0 / math.sqrt(r2.lo)
            return grad, m * math.hypot(x.struct, y.struct), "atan2: 1/|(x, y)|"
        d, rule = _deriv(op, a[0].range)
        if _is_zero(a[0].grad) and a[0].struct == 0:
            return NO_GRAD, 0.0, "function of a constant"
        return _grad_scale(d, a[0].grad), _prod(d.mag, a[0].struct), f"composition with {rule}"

    def _gated_sum(self, n: Node) -> bool:
        """a + b where b = min(g, 0) and a is constant wherever g <= 0: a depends on p only through
        terms max(x, 0) with x one of the operands of the max tree g (so x <= g <= 0 makes them 0).
        Then at almost every point one of the two is locally constant, and the slope of the sum is
        that of one term (sd_box: length(max(q, 0)) + min(max(q.x, max(q.y, q.z)), 0))."""
        for i in range(2):
            a, b = n.args[i], n.args[1 - i]
            bn = self.g.nodes[b]
            if bn.op is not Op.MIN or bn.ty is not Ty.F:
                continue
            for j in range(2):
                g, zero = bn.args[j], bn.args[1 - j]
                if not self._const_is(zero, 0.0):
                    continue
                operands, todo = set(), [g]
                while todo:
                    x = todo.pop()
                    operands.add(x)
                    if self.g.nodes[x].op is Op.MAX:
                        todo.extend(self.g.nodes[x].args)
                if self._gated_by(a, operands, 0):
                    return True
        return False

    def _gated_by(self, nid: int, operands: set[int], depth: int) -> bool:
        nb = self.nodes[nid]
        if _is_zero(nb.grad) and nb.struct == 0.0:
            return True
        n = self.g.nodes[nid]
        if depth > 8 or n.ty is not Ty.F:
            return False
        if n.op is Op.MAX and any(self._const_is(k, 0.0) for k in n.args):
            x = n.args[0] if self._const_is(n.args[1], 0.0) else n.args[1]
            if x in operands:
                return True
        if n.op in (Op.LENGTH, Op.ADD, Op.MUL, Op.SQRT, Op.NEG) or n.op is Op.POW and self._cell_constant(n.args[1]):
            # all zero-valued inputs keep these constant (a function of constants)
            return all(self._gated_by(x, operands, depth + 1) for x in n.args)
        return False

    def _pnorm_parts(self, n: Node) -> list[int] | None:
        """The u_i of pow(|u_1|^e + ... + |u_k|^e, 1 / e) with one exponent node e >= 2 constant
        in p, else None. Its gradient is sum_i w_i grad u_i with |w|_e' = 1 for the dual
        exponent e' <= 2, so |w|_2 <= 1: the rule of length applies."""
        g = self.g
        base, inv = n.args
        inv_n = g.nodes[inv]
        if inv_n.op is Op.DIV and g.nodes[inv_n.args[0]].op is Op.CONST and g.nodes[inv_n.args[0]].attr == 1.0:
            e = inv_n.args[1]
            if not (_is_zero(self.nodes[e].grad) and self.nodes[e].struct == 0 and self.nodes[e].range.lo >= 2.0):
                return None
            same = lambda k: k == e  # noqa: E731
        elif inv_n.op is Op.CONST and 0.0 < inv_n.attr <= 0.5:  # a constant exponent, folded
            c = inv_n.attr
            same = lambda k: g.nodes[k].op is Op.CONST and abs(g.nodes[k].attr * c - 1.0) < 1e-12  # noqa: E731
        else:
            return None
        terms, todo = [], [base]
        while todo:
            t = todo.pop()
            tn = g.nodes[t]
            if tn.op is Op.ADD:
                todo += list(tn.args)
            else:
                terms.append(t)
        parts = []
        for t in terms:
            tn = g.nodes[t]
            if tn.op is not Op.POW or not same(tn.args[1]) or g.nodes[tn.args[0]].op is not Op.ABS:
                return None
            parts.append(g.nodes[tn.args[0]].args[0])
        return parts if 2 <= len(parts) <= 3 else None

    def _pow(self, a: list[NodeBound]) -> tuple[Grad, float, str]:
        x, y = a
        if _is_zero(x.grad) and _is_zero(y.grad) and x.struct == 0 and y.struct == 0:
            return NO_GRAD, 0.0, "pow of constants"
        if _is_zero(y.grad) and y.struct == 0:
            dx = apply_rule(Node(Op.POW, Ty.F), [x.range, y.range - Interval.point(1.0)], [Ty.F, Ty.F]) * y.range
            return _grad_scale(dx, x.grad), _prod(dx.mag, x.struct), "pow with a constant exponent: y x^(y-1)"
        if x.range.lo > 0:
            xy = apply_rule(Node(Op.POW, Ty.F), [x.range, y.range], [Ty.F, Ty.F])
            dx = apply_rule(Node(Op.POW, Ty.F), [x.range, y.range - Interval.point(1.0)], [Ty.F, Ty.F]) * y.range
            dy = xy * apply_rule(Node(Op.LOG, Ty.F), [x.range], [Ty.F])
            grad = _grad_add(_grad_scale(dx, x.grad), _grad_scale(dy, y.grad))
            return grad, _prod(dx.mag, x.struct) + _prod(dy.mag, y.struct), "pow: y x^(y-1) dx + ln(x) x^y dy"
        return (FULL, FULL, FULL), INF, "pow of a base that may be <= 0 with a varying exponent"

    def _has_trig(self, nid: int) -> bool:
        """Whether a sine or cosine lies below the node (a rotation's coefficient can): kept on
        the graph, which only grows, and filled in id order (arguments come first)."""
        has: list[bool] = self.g.__dict__.setdefault("_has_trig", [])
        for i in range(len(has), len(self.g.nodes)):
            n = self.g.nodes[i]
            has.append(n.op in (Op.SIN, Op.COS) or any(has[a] for a in n.args))
        return has[nid]

    def _best(self, nid: int) -> float:
        """The node's best slope bound: its gradient's or its rules', or (for a component of a
        vector rotated by an angle constant in p, a row of an orthogonal matrix) the vector's."""
        nb = self.nodes[nid]
        best = nb.bound
        if best > 0.0 and self.g.nodes[nid].ty is Ty.F and self._has_trig(nid):
            best = min(best, self._joint([nid])[0])
        return best

    def _length(self, a: list[NodeBound], ids=None) -> tuple[Grad, float, str]:
        # d_j |u| = sum_i w_i d_j u_i with |w| <= 1, so |d_j |u|| <= |(d_j u_i)_i| (Cauchy-Schwarz)
        grad = tuple(_sym(math.hypot(*(x.grad[j].mag for x in a))) for j in range(3))
        frob = math.hypot(*(x.struct for x in a))
        exact = all(g.lo == g.hi for x in a for g in x.grad)
        if exact:
            J = np.array([[g.lo for g in x.grad] for x in a])
            spec = spectral(J)
            rule = "length of a linear map of p: its spectral norm"
        else:
            M = np.array([[g.mag for g in x.grad] for x in a])
            spec = spectral(M) if np.all(np.isfinite(M)) else INF
            rule = "length: the spectral norm of the Jacobian's bounds"
        if frob < spec:
            rule = "length: sqrt of the sum of the components' squared bounds"
        best = min(frob, spec)
        supports = [frozenset(j for j in range(3) if x.grad[j].mag > 0) for x in a]
        if all(not (supports[i] & supports[k]) for i in range(len(a)) for k in range(i)):
            # components that vary along disjoint sets of axes have orthogonal gradients: the
            # Jacobian's norm is the largest of theirs (the torus: length(p.xz) - R and p.y)
            disjoint = max(x.bound for x in a)
            if disjoint < best:
                best, rule = disjoint, "length of components varying along disjoint axes: the largest bound"
        if ids is not None:
            joint, why = self._joint(ids)
            if joint < best:
                best, rule = joint, why
        return grad, best, rule  # type: ignore[return-value]


_FOLD_DTYPE = {Ty.F: np.float64, Ty.I: np.int32, Ty.U: np.uint32, Ty.B: np.bool_}


def _fold_point(n: Node, values: list[float], arg_types: list[Ty]) -> float | None:
    """The value of an integer or bool node whose operands each hold one value, by the reference
    evaluator's own op (so wrapping, shifts and casts are the language's); None where it does not
    give one number."""
    from ..evaluate import apply_op

    try:
        a = [np.array([v], dtype=_FOLD_DTYPE[t]) for v, t in zip(values, arg_types)]
        with np.errstate(all="ignore"):
            out = float(np.asarray(apply_op(n, a, arg_types, np.float64))[0])
    except (KeyError, ValueError, TypeError, OverflowError, ZeroDivisionError):
        return None
    return out if math.isfinite(out) else None
