"""The interval gradient and value of a node over boxes of its angles, every box at once (box_grad,
box_value, box_norms), the plain rules of the generated interval code (natural_nodes), and an
angle node's box as a boxed angle or an integer multiple of one (angle_box)."""

from __future__ import annotations

import math

import numpy as np

from ..intervals import INF, Interval
from ..ir import Graph, Op, Ty
from .domain import TWO_PI_, _fadd, _fmul, _ivadd, _ivmul, _nan_to, grid_indices, v_sincos, v_sincos_quarter
from .values import NodeBound


def multiple_of(graph: Graph, nid: int) -> tuple[int, int] | None:
    """(n, a) when node nid is n * a (either order) for a nonzero integer constant n."""
    node = graph.nodes[nid]
    if node.op is not Op.MUL:
        return None
    for k, other in ((node.args[0], node.args[1]), (node.args[1], node.args[0])):
        c = graph.nodes[k]
        if c.op is Op.CONST and c.ty is Ty.F and float(c.attr).is_integer() and c.attr != 0 and abs(c.attr) <= 64:
            return int(c.attr), other
    return None


def angle_box(graph: Graph, nid: int, box: dict):
    """The box (lo, hi) of an angle node mod 2 pi, directly or as an integer multiple of a boxed
    angle; None when it is neither."""
    if nid in box:
        return box[nid]
    m = multiple_of(graph, nid)
    if m is None or m[1] not in box:
        return None
    n, (lo, hi) = m[0], box[m[1]]
    if lo is hi:  # points stay one array (see v_sincos)
        x = n * lo
        return x, x
    return (n * lo, n * hi) if n > 0 else (n * hi, n * lo)


def box_norms(graph: Graph, root: int, nodes: dict[int, NodeBound], angles: list[int],
              lows: list, highs: list, fixed=None, quarters: bool = False, exact: bool = False) -> np.ndarray:
    """Upper bounds of |grad f| of node ``root`` over boxes of the angles: ``lows[k][b]`` and
    ``highs[k][b]`` are box b's ends for ``angles[k]`` (within [0, 2 pi]; equal ends are a point
    of the angles). The other nodes keep their ranges from ``nodes``; ``fixed``: box_fixed's;
    ``quarters``: each box lies within a quarter of the circle in every angle."""
    return _norms(box_grad(graph, root, nodes, angles, lows, highs, fixed, quarters, exact))


def _norms(g: list) -> np.ndarray:
    """|v| at its largest for vectors of intervals (lo, hi) of arrays; NaN counts as infinite."""
    mags = [np.maximum(abs(x[0]), abs(x[1])) for x in g]
    with np.errstate(over="ignore", invalid="ignore"):
        norms = np.hypot(np.hypot(mags[0], mags[1]), mags[2])
    return np.where(np.isnan(norms), np.inf, norms)


def box_grad(graph: Graph, root: int, nodes: dict[int, NodeBound], angles: list[int],
             lows: list, highs: list, fixed=None, quarters: bool = False, exact: bool = False) -> list:
    """The interval gradient of node ``root`` over boxes of the angles (as :func:`box_norms`):
    three (lo, hi) pairs of arrays (or floats where constant)."""
    with np.errstate(invalid="ignore", over="ignore", divide="ignore"):
        return _box_grad(graph, root, nodes, angles, lows, highs, fixed=fixed, quarters=quarters, exact=exact)


def box_value(graph: Graph, root: int, nodes: dict[int, NodeBound], angles: list[int], lows: list, highs: list,
              fixed=None, quarters: bool = False, exact: bool = False):
    """The interval value of node ``root`` over boxes of the angles (as :func:`box_norms`): (lo, hi)
    arrays, NaN widened to the whole line."""
    with np.errstate(invalid="ignore", over="ignore", divide="ignore"):
        rng, _ = _box_grad(graph, root, nodes, angles, lows, highs, every=True, fixed=fixed, ranges_only=True,
                           quarters=quarters, exact=exact)
    count = len(lows[0]) if lows else 1
    lo, hi = (np.broadcast_to(np.asarray(x, dtype=np.float64), (count,)) for x in rng[root])
    return np.where(np.isnan(lo), -np.inf, lo), np.where(np.isnan(hi), np.inf, hi)


def grid_range(graph: Graph, root: int, nodes: dict[int, NodeBound], angles: list[int], side: int,
               exact: bool = False) -> float:
    """The largest |value| of node root over a uniform grid of side^m boxes of its angles (the
    generated interval code's range of a leaf, as refine_over_angles is its gradient bound)."""
    m = len(angles)
    edges = np.linspace(0.0, TWO_PI_, side + 1)
    grid = grid_indices(side, m)
    lo, hi = box_value(graph, root, nodes, angles, [edges[g] for g in grid], [edges[g + 1] for g in grid], exact=exact)
    return float(np.max(np.maximum(abs(lo), abs(hi))))


def natural_nodes(graph: Graph, root: int, nodes: dict[int, NodeBound],
                  exact: bool = False) -> tuple[dict[int, Interval], dict[int, float]]:
    """The range and the gradient bound of every node under root by the plain interval rules of the
    generated interval code (no angle boxed, no subdivision): what backends/bound.py computes at run
    time, in float64."""
    with np.errstate(invalid="ignore", over="ignore", divide="ignore"):
        rng, grad = _box_grad(graph, root, nodes, [], [], [], every=True, exact=exact)
    ranges = {i: Interval(float(lo), float(hi)) for i, (lo, hi) in rng.items()}
    norms = {}
    for i, g in grad.items():
        mags = [0.0 if x is None else max(abs(float(x[0])), abs(float(x[1]))) for x in g]
        v = math.hypot(*mags)
        norms[i] = INF if math.isnan(v) else v
    return ranges, norms


def box_fixed(graph: Graph, root: int, nodes: dict[int, NodeBound], angles: list[int]) -> tuple[dict, dict, list, set]:
    """The ranges and gradients of the nodes under root that do not depend on the angles' boxes
    (the linear forms below the angles, params, constants, sines of unboxed arguments): the same
    in every call of a search, so :func:`_box_grad` takes them as computed (``fixed``), and
    evaluates only the others (the third item, in id order); of those, the ranges of the fourth
    item alone where it needs just the gradient of root."""
    dummy = {a: (0.0, 1.0) for a in angles}
    varies: set[int] = set()
    ids = graph.reachable([root])
    for i in ids:
        n = graph.nodes[i]
        if (n.op in (Op.SIN, Op.COS) and angle_box(graph, n.args[0], dummy) is not None) or any(a in varies for a in n.args):
            varies.add(i)
    with np.errstate(invalid="ignore", over="ignore", divide="ignore"):
        rng, grad = _box_grad(graph, root, nodes, [], [], [], every=True, only=[i for i in ids if i not in varies])
    order = [i for i in ids if i in varies]
    # the varying nodes whose range the gradient of root reads: the factors of products and
    # quotients, the operands of abs, unboxed sine arguments, and what their ranges read
    need: set[int] = set()
    for i in reversed(order):
        n = graph.nodes[i]
        if i in need or n.op in (Op.MUL, Op.DIV, Op.ABS):
            need.update(a for a in n.args if a in varies)
        elif n.op in (Op.SIN, Op.COS) and angle_box(graph, n.args[0], dummy) is None:
            need.add(n.args[0])
    return rng, grad, order, need


def _box_grad(graph, root, nodes, angles, lows, highs, every: bool = False, fixed=None, only=None,
              ranges_only: bool = False, quarters: bool = False, exact: bool = False):
    # ranges_only: the ranges alone (box_value's); no gradient is made. quarters: every box of an
    # angle lies within one quarter [j pi / 2, (j + 1) pi / 2] (the searches' boxes), so a sine's
    # range is that of its ends (see v_sincos_quarter). exact: the generated interval code's
    # arithmetic (backends/bound.py), which the runtime model must reproduce: a product with a 0
    # end is 0 (sdf_ivp: 0 * inf = 0, where _fmul gives NaN, no bound) and sums widen NaN (inf - inf)
    # to the whole line
    fmul, fadd = (_ivmul, _ivadd) if exact else (_fmul, _fadd)
    need = fixed[3] if fixed is not None and not every and not ranges_only else None
    ids = (graph.reachable([root]) if fixed is None else fixed[2]) if only is None else only
    box = {a: (lo, hi) for a, lo, hi in zip(angles, lows, highs)}
    rng: dict[int, tuple] = {} if fixed is None else dict(fixed[0])
    grad: dict[int, list] = {} if fixed is None else dict(fixed[1])
    trig: dict[int, tuple] = {}
    scaled: dict[int, tuple] = {}  # node -> (d, c): its gradient is d c, c constant (see MUL)
    for i in ids:
        n = graph.nodes[i]
        op = n.op
        if op in (Op.CONST, Op.PARAM, Op.POINT):
            nb = nodes[i]
            # numpy scalars, not Python floats: a division by a zero end must give inf, not raise
            rng[i] = (np.float64(nb.range.lo), np.float64(nb.range.hi))
            grad[i] = [None if g.lo == 0.0 and g.hi == 0.0 else (g.lo, g.hi) for g in nb.grad]
            continue
        ar = [rng[a] for a in n.args] if need is None or i in need or op in _READS_RANGES else None
        if op is Op.MUL:
            if need is None or i in need:
                rng[i] = fmul(ar[0], ar[1])
            if ranges_only:
                continue
            # f g' + g f': a factor's slope d c (a sine of an angle with a constant gradient c) as
            # (f d) c, one interval product and three scalings (the same up to rounding)
            terms = []
            for r, a in ((ar[0], n.args[1]), (ar[1], n.args[0])):
                f = scaled.get(a)
                if f is None:
                    terms.append([fmul(r, g) for g in (grad[a] if a in grad else _unscale(grad, scaled, a, fmul))])
                else:
                    rd = fmul(r, f[0])
                    terms.append([None if c is None else fmul(rd, c) for c in f[1]])
            grad[i] = [fadd(x, y) for x, y in zip(*terms)]
            continue
        if op in (Op.SIN, Op.COS):
            u = n.args[0]
            if u not in trig:  # sin and cos of one argument share its classification
                if quarters and u in box:
                    trig[u] = v_sincos_quarter(*box[u])
                else:
                    boxed = angle_box(graph, u, box)
                    trig[u] = v_sincos(*(boxed if boxed is not None else ar[0]))
            sn, cs = trig[u]
            rng[i], d = (sn, cs) if op is Op.SIN else (cs, (-sn[1], -sn[0]))
            if ranges_only:
                continue
            gu = grad[u] if u in grad else _unscale(grad, scaled, u, fmul)
            if all(g is None or (isinstance(g[0], float) and g[0] == g[1]) for g in gu):
                scaled[i] = (d, gu)  # (its gradient d c is made where a rule other than * reads it)
            else:
                grad[i] = [fmul(d, g) for g in gu]
            continue
        if ar is None:  # (a range no rule reads)
            sign = -1.0 if op is Op.SUB else 1.0
        elif op in (Op.ADD, Op.SUB):
            sign = 1.0 if op is Op.ADD else -1.0
            lo, hi = fadd(ar[0], ar[1], sign)  # (ranges are never None: new arrays, or scalars)
            rng[i] = (_nan_to(lo, -np.inf), _nan_to(hi, np.inf))
        elif op is Op.NEG:
            rng[i] = (-ar[0][1], -ar[0][0])
        elif op is Op.DIV:
            zero = (ar[1][0] <= 0) & (ar[1][1] >= 0)
            inv = (np.where(zero, -np.inf, 1.0 / ar[1][1]), np.where(zero, np.inf, 1.0 / ar[1][0]))
            rng[i] = fmul(ar[0], inv)
        elif op in (Op.MIN, Op.MAX):
            f = np.minimum if op is Op.MIN else np.maximum
            rng[i] = (f(ar[0][0], ar[1][0]), f(ar[0][1], ar[1][1]))
        elif op is Op.ABS:
            lo, hi = ar[0]
            rng[i] = (np.where((lo <= 0) & (hi >= 0), 0.0, np.minimum(abs(lo), abs(hi))), np.maximum(abs(lo), abs(hi)))
        else:  # LENGTH
            mig = [np.where((r[0] <= 0) & (r[1] >= 0), 0.0, np.minimum(abs(r[0]), abs(r[1]))) for r in ar]
            mag = [np.maximum(abs(r[0]), abs(r[1])) for r in ar]
            rng[i] = (np.sqrt(sum(x * x for x in mig)), np.sqrt(sum(x * x for x in mag)))
        if ranges_only:
            continue
        ag = [grad[a] if a in grad else _unscale(grad, scaled, a, fmul) for a in n.args]
        if op in (Op.ADD, Op.SUB):
            grad[i] = [fadd(x, y, sign) for x, y in zip(ag[0], ag[1])]
        elif op is Op.NEG:
            grad[i] = [None if g is None else (-g[1], -g[0]) for g in ag[0]]
        elif op is Op.DIV:
            coef = fmul(ar[0], fmul(inv, inv))
            grad[i] = [fadd(fmul(inv, ga), fmul(coef, gb), -1.0) for ga, gb in zip(ag[0], ag[1])]
        else:
            ag = [[(0.0, 0.0) if x is None else x for x in g] for g in ag]
            if op in (Op.MIN, Op.MAX):
                grad[i] = [(np.minimum(x[0], y[0]), np.maximum(x[1], y[1])) for x, y in zip(ag[0], ag[1])]
            elif op is Op.ABS:
                grad[i] = []
                for g in ag[0]:
                    mag = np.maximum(abs(g[0]), abs(g[1]))
                    grad[i].append((np.where(lo >= 0, g[0], np.where(hi <= 0, -g[1], -mag)),
                                    np.where(lo >= 0, g[1], np.where(hi <= 0, -g[0], mag))))
            else:  # LENGTH
                grad[i] = []
                for j in range(3):  # d_j |u| = sum_i w_i d_j u_i with |w| <= 1: Cauchy-Schwarz
                    m = np.sqrt(sum(np.maximum(abs(g[j][0]), abs(g[j][1])) ** 2 for g in ag))
                    grad[i].append((-m, m))
    if every:
        for a in list(scaled):
            _unscale(grad, scaled, a, fmul)
        return rng, grad
    count = len(lows[0]) if lows else 1
    return [(np.broadcast_to(np.float64(0.0), (count,)),) * 2 if g is None else
            tuple(x if type(x) is np.ndarray and x.shape == (count,) and x.dtype == np.float64 else
                  np.broadcast_to(np.asarray(x, dtype=np.float64), (count,)) for x in g)
            for g in (grad[root] if root in grad else _unscale(grad, scaled, root, fmul))]


_READS_RANGES = frozenset((Op.MUL, Op.DIV, Op.ABS, Op.SIN, Op.COS))  # rules whose gradient reads their operands' ranges


def _unscale(grad: dict, scaled: dict, a: int, mul=None) -> list:
    """The gradient d c of a node _box_grad keeps as (d, c), made and recorded."""
    d, c = scaled.pop(a)
    out = grad[a] = [(mul or _fmul)(d, g) for g in c]
    return out
