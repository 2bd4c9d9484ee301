"""The interval gradient and value of a node over boxes of its angles, every box at once (box_grad,
box_value, box_norms), the plain rules of the generated interval code (natural_nodes), and an
angle node's box as a boxed angle or an integer multiple of one (angle_box)."""

from __future__ import annotations

import math

import numpy as np

from ..intervals import INF, Interval
from ..ir import Graph, Op, Ty
from .domain import TWO_PI_, grid_indices, v_sincos, v_sincos_quarter
from .dual import ARRAYS, BOXES, SinCos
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
              lows: list, highs: list, fixed=None, quarters: bool = False) -> np.ndarray:
    """Upper bounds of |grad f| of node ``root`` over boxes of the angles: ``lows[k][b]`` and
    ``highs[k][b]`` are box b's ends for ``angles[k]`` (within [0, 2 pi]; equal ends are a point
    of the angles). The other nodes keep their ranges from ``nodes``; ``fixed``: box_fixed's;
    ``quarters``: each box lies within a quarter of the circle in every angle."""
    return _norms(box_grad(graph, root, nodes, angles, lows, highs, fixed, quarters))


def _norms(g: list) -> np.ndarray:
    """|v| at its largest for vectors of intervals (lo, hi) of arrays; NaN counts as infinite."""
    mags = [np.maximum(abs(x[0]), abs(x[1])) for x in g]
    with np.errstate(over="ignore", invalid="ignore"):
        norms = np.hypot(np.hypot(mags[0], mags[1]), mags[2])
    return np.where(np.isnan(norms), np.inf, norms)


def box_grad(graph: Graph, root: int, nodes: dict[int, NodeBound], angles: list[int],
             lows: list, highs: list, fixed=None, quarters: bool = False) -> list:
    """The interval gradient of node ``root`` over boxes of the angles (as :func:`box_norms`):
    three (lo, hi) pairs of arrays (or floats where constant)."""
    with np.errstate(invalid="ignore", over="ignore", divide="ignore"):
        return _box_grad(graph, root, nodes, angles, lows, highs, fixed=fixed, quarters=quarters)


def box_value(graph: Graph, root: int, nodes: dict[int, NodeBound], angles: list[int], lows: list, highs: list,
              fixed=None, quarters: bool = False):
    """The interval value of node ``root`` over boxes of the angles (as :func:`box_norms`): (lo, hi)
    arrays, NaN widened to the whole line."""
    with np.errstate(invalid="ignore", over="ignore", divide="ignore"):
        rng, _ = _box_grad(graph, root, nodes, angles, lows, highs, every=True, fixed=fixed, ranges_only=True,
                           quarters=quarters)
    count = len(lows[0]) if lows else 1
    lo, hi = (np.broadcast_to(np.asarray(x, dtype=np.float64), (count,)) for x in rng[root])
    return np.where(np.isnan(lo), -np.inf, lo), np.where(np.isnan(hi), np.inf, hi)


def grid_range(graph: Graph, root: int, nodes: dict[int, NodeBound], angles: list[int], side: int) -> float:
    """The largest |value| of node root over a uniform grid of side^m boxes of its angles (the
    generated interval code's range of a leaf, as refine_over_angles is its gradient bound)."""
    m = len(angles)
    edges = np.linspace(0.0, TWO_PI_, side + 1)
    grid = grid_indices(side, m)
    lo, hi = box_value(graph, root, nodes, angles, [edges[g] for g in grid], [edges[g + 1] for g in grid])
    return float(np.max(np.maximum(abs(lo), abs(hi))))


def natural_nodes(graph: Graph, root: int, nodes: dict[int, NodeBound]) -> tuple[dict[int, Interval], dict[int, float]]:
    """The range and the gradient bound of every node under root by the plain interval rules of the
    generated interval code (no angle boxed, no subdivision): what backends/bound.py computes at run
    time, in float64."""
    with np.errstate(invalid="ignore", over="ignore", divide="ignore"):
        rng, grad = _box_grad(graph, root, nodes, [], [], [], every=True)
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


def _leaf(nb: NodeBound) -> tuple[tuple, list]:
    """A constant's, param's or point's range and gradient as the domain's pairs (equal ends: one
    object, a point); numpy scalars, not Python floats: a division by a zero end gives inf."""
    lo, hi = np.float64(nb.range.lo), np.float64(nb.range.hi)
    grad = [None if g.lo == 0.0 and g.hi == 0.0 else (g.lo, g.lo) if g.lo == g.hi else (g.lo, g.hi) for g in nb.grad]
    return ((lo, lo) if lo == hi else (lo, hi)), grad


def _box_grad(graph, root, nodes, angles, lows, highs, every: bool = False, fixed=None, only=None,
              ranges_only: bool = False, quarters: bool = False):
    # The forward rules of lipschitz.dual over numpy arrays (every box at once): the generated
    # interval code's (backends/bound.py runs the same rules in text). ranges_only: the ranges alone
    # (box_value's); no gradient is made. quarters: every box of an angle lies within one quarter
    # [j pi / 2, (j + 1) pi / 2] (the searches' boxes), so a sine's range is that of its ends (see
    # v_sincos_quarter).
    need = fixed[3] if fixed is not None and not every and not ranges_only else None
    ids = (graph.reachable([root]) if fixed is None else fixed[2]) if only is None else only
    box = {a: (lo, hi) for a, lo, hi in zip(angles, lows, highs)}
    rng: dict[int, tuple] = {} if fixed is None else dict(fixed[0])
    grad: dict[int, list] = {} if fixed is None else dict(fixed[1])
    trig: dict[int, SinCos] = {}  # sin and cos of one argument share its classification
    for i in ids:
        n = graph.nodes[i]
        op = n.op
        if op in (Op.CONST, Op.PARAM, Op.POINT):
            rng[i], grad[i] = _leaf(nodes[i])
            continue
        want = need is None or i in need
        ar = [rng[a] for a in n.args] if want or op in _READS_RANGES else None
        sc = None
        if op in (Op.SIN, Op.COS):
            u = n.args[0]
            sc = trig.get(u)
            if sc is None:
                if quarters and u in box:
                    sc = SinCos(*v_sincos_quarter(*box[u]))
                else:
                    boxed = angle_box(graph, u, box)
                    sc = SinCos(*v_sincos(*(boxed if boxed is not None else ar[0])))
                trig[u] = sc
        r, g = ARRAYS.forward(op, ar, None if ranges_only else [grad[a] for a in n.args], sc,
                              want_range=want, want_grad=not ranges_only)
        if r is not None:
            rng[i] = r
        if g is not None:
            grad[i] = g
    if every:
        return rng, grad
    count = len(lows[0]) if lows else 1
    return [(np.broadcast_to(np.float64(0.0), (count,)),) * 2 if g is None else
            tuple(x if type(x) is np.ndarray and x.shape == (count,) and x.dtype == np.float64 else
                  np.broadcast_to(np.asarray(x, dtype=np.float64), (count,)) for x in g)
            for g in grad[root]]


_READS_RANGES = frozenset((Op.MUL, Op.DIV, Op.ABS, Op.SIN, Op.COS))  # rules whose gradient reads their operands' ranges


def point_box_bound(graph: Graph, root: int, lo, hi, values: dict) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """fmin, fmax and Lmax of node root over boxes of points (``lo``, ``hi``: (n, 3) arrays) at
    the param values ``values`` (flat tuples per param), by P_box's rules (lipschitz.dual with the
    local rules) in float64, without P_box's outward rounding: its model, for every box at once.
    Every node under root must have a forward rule (backends.box.box_supported)."""
    lo, hi = np.asarray(lo, dtype=np.float64), np.asarray(hi, dtype=np.float64)
    rng: dict[int, tuple] = {}
    grad: dict[int, list] = {}
    one = np.float64(1.0)
    with np.errstate(invalid="ignore", over="ignore", divide="ignore"):
        for i in graph.reachable([root]):
            n = graph.nodes[i]
            if n.op in (Op.CONST, Op.PARAM):
                v = np.float64(n.attr if n.op is Op.CONST else values[n.attr[0]][n.attr[1]])
                rng[i], grad[i] = (v, v), [None] * 3
                continue
            if n.op is Op.POINT:
                rng[i] = (lo[:, n.attr], hi[:, n.attr])
                grad[i] = [(one, one) if k == n.attr else None for k in range(3)]
                continue
            sc = SinCos(*v_sincos(*rng[n.args[0]])) if n.op in (Op.SIN, Op.COS) else None
            rng[i], grad[i] = BOXES.forward(n.op, [rng[a] for a in n.args], [grad[a] for a in n.args], sc)
        count = len(lo)
        fmin, fmax = (np.broadcast_to(np.asarray(x, dtype=np.float64), (count,)) for x in rng[root])
        L = _norms([(np.zeros(count),) * 2 if g is None else g for g in grad[root]])
    return np.where(np.isnan(fmin), -np.inf, fmin), np.where(np.isnan(fmax), np.inf, fmax), np.broadcast_to(L, (count,))
