"""The refinement over the angles of periodic terms: which angles an entry boxes, the uniform grid
of their boxes (refine_over_angles), and what the tree refinement reads of a node's angles (its
structure as a function of them, the Gram ratio of two such nodes)."""

from __future__ import annotations

import math

import numpy as np

from ..ir import Graph, Op, Ty
from .boxes import box_norms, multiple_of
from .constants import MAX_BOXES
from .domain import TWO_PI_, grid_indices
from .dual import FORWARD_OPS
from .values import NodeBound, _gradient_free

# --- refinement over the angles of periodic terms -------------------------------------------------
# Intervals lose the correlation between the factors of sums of trigonometric products such as
# the gyroid's sin(a) cos(b) + sin(b) cos(c) + sin(c) cos(a). When every sin/cos takes an angle
# that is linear in p (so its range is the whole line), f's gradient depends on p only through
# those few angles (mod 2 pi) and through linear terms. Treating the angles as independent and
# covering [0, 2 pi)^m with a grid of small boxes, evaluated all at once with numpy, bounds the
# gradient over each box far more tightly; the maximum over the boxes is still a sound bound
# (independence only enlarges the set of angle combinations considered).
_REFINABLE = FORWARD_OPS | {Op.CONST, Op.PARAM, Op.POINT}  # the ops lipschitz.dual has rules for, and leaves


def select_angles(graph: Graph, root: int, nodes: dict[int, NodeBound]) -> list[int] | None:
    """The arguments of sin/cos whose range is the whole line (the angles the refinement boxes),
    or None when the entry uses an op the refinement does not model."""
    angles: list[int] = []
    seen: set[int] = set()
    stack = [root]
    while stack:  # depth first, stopping at the first op the refinement does not model
        i = stack.pop()
        if i in seen:
            continue
        seen.add(i)
        n = graph.nodes[i]
        if n.op not in _REFINABLE or (n.ty is not Ty.F):
            return None
        stack.extend(n.args)
    for i in sorted(seen):
        n = graph.nodes[i]
        if n.op in (Op.SIN, Op.COS) and math.isinf(nodes[n.args[0]].range.lo) and n.args[0] not in angles:
            angles.append(n.args[0])  # each point has one angle, in one box: sound for any gradient
    # n * a for an integer n and another angle a is not independent: sin(n a) and cos(n a)
    # depend on a mod 2 pi only, so they take their range from a's box (n times it)
    return [a for a in angles if multiple_of(graph, a) is None or multiple_of(graph, a)[1] not in angles]


_STRUCTURE_OPS = {Op.ADD, Op.SUB, Op.MUL, Op.NEG, Op.DIV, Op.SIN, Op.COS, Op.MIN, Op.MAX, Op.ABS}


def angle_structure(graph: Graph, root: int, nodes: dict[int, NodeBound], angles: list[int]):
    """(key, J) for a node that depends on the point only through the angles, with the angles'
    gradients J (one exact row each): the key spells the node as a function of the angles (each
    node in the order first reached, with its op and operands, a node constant in p by its range,
    an angle by its place in ``angles``), so two nodes with one key differ only in J. None otherwise.

    Its gradient is then J^T times the angles' partials, which depend on the key alone: where
    J2 J2^T <= lam J1 J1^T, sup |grad| of the second is at most sqrt(lam) times the first's."""
    place = {a: k for k, a in enumerate(angles)}
    J = [[(x.lo, x.hi) for x in nodes[a].grad] for a in angles]
    if not all(math.isfinite(e) for row in J for x in row for e in x):
        return None
    ids: dict[int, int] = {}
    key: list = []
    stack = [(root, False)]
    while stack:  # post order, iteratively (deep sums)
        i, ready = stack.pop()
        if i in ids:
            continue
        if i in place:
            ids[i] = len(key)
            key.append(("angle", place[i]))
            continue
        nb = nodes[i]
        if _gradient_free(nb):
            ids[i] = len(key)
            key.append(("constant", nb.range.lo, nb.range.hi))
            continue
        n = graph.nodes[i]
        if n.op not in _STRUCTURE_OPS or n.ty is not Ty.F:
            return None
        if not ready:
            stack.append((i, True))
            stack.extend((a, False) for a in reversed(n.args))
            continue
        ids[i] = len(key)
        key.append((n.op.name, tuple(ids[a] for a in n.args)))
    return tuple(key), np.array(J, dtype=np.float64)  # (angles, 3 components, lo / hi)


def gram_ratio(J1: np.ndarray, J2: np.ndarray) -> float | None:
    """A factor k with |J^T v| <= k |M1^T v| for every v and every J within the interval matrix J2
    (M1 the midpoint of J1, whose search bounded sup |M1^T v| too), when M2 = mid J2 maps like M1
    within 1e-6 both ways (an isometric image of it, as rotate_y(phi) x of x); else None. With lam
    the largest ratio of v^T M2 M2^T v to v^T M1 M1^T v and R2 J2's radii: sqrt(lam) plus |R2|_F
    over M1's least singular value; rounded up by 1e-9 relative."""
    if J1.shape != J2.shape:
        return None
    M1, M2 = 0.5 * (J1[..., 0] + J1[..., 1]), 0.5 * (J2[..., 0] + J2[..., 1])
    R2 = 0.5 * (J2[..., 1] - J2[..., 0])
    G1, G2 = M1 @ M1.T, M2 @ M2.T
    try:
        C = np.linalg.cholesky(G1)
    except np.linalg.LinAlgError:
        return None
    Ci = np.linalg.inv(C)
    lam = np.linalg.eigvalsh(Ci @ G2 @ Ci.T)
    least = float(np.linalg.eigvalsh(G1)[0])
    if not (np.all(np.isfinite(lam)) and lam[0] >= 1.0 - 1e-6 and lam[-1] <= 1.0 + 1e-6 and least > 0.0):
        return None
    return (math.sqrt(float(lam[-1])) + float(np.linalg.norm(R2)) / math.sqrt(least)) * (1.0 + 1e-9)


def most_used(graph: Graph, root: int, angles: list[int], keep: int = 4) -> list[int]:
    """The (at most) ``keep`` angles taken by the most sin/cos nodes; boxing any subset is sound."""
    if len(angles) <= keep:
        return angles
    uses = {a: 0 for a in angles}
    for i in graph.reachable([root]):
        n = graph.nodes[i]
        if n.op in (Op.SIN, Op.COS) and n.args[0] in uses:
            uses[n.args[0]] += 1
    return sorted(sorted(angles, key=lambda a: -uses[a])[:keep])


def box_side(m: int, max_boxes: int) -> int:
    """Boxes per angle when m angles share a grid of at most max_boxes boxes."""
    if m == 0:
        return 1
    s = round(max_boxes ** (1.0 / m))
    while s**m > max_boxes:
        s -= 1
    return max(s, 1)


def refine_over_angles(graph: Graph, root: int, nodes: dict[int, NodeBound], angles: list[int] | None = None,
                       max_boxes: int = MAX_BOXES) -> float | None:
    """A tighter gradient bound for a sum of trigonometric products, or None when not applicable:
    the largest bound over a uniform grid of boxes of the angles.

    With ``angles`` given (at most 4), those nodes are boxed whatever their count: the runtime
    bound of the generated code (:mod:`backends.bound`) is this computation at the params' values
    (the same rules: :mod:`sdflang.lipschitz.dual`).
    """
    if angles is None:
        angles = select_angles(graph, root, nodes)
        if angles is None or not 2 <= len(angles) <= 4:
            return None
    m = len(angles)
    s = box_side(m, max_boxes)
    edges = np.linspace(0.0, TWO_PI_, s + 1)
    grid = grid_indices(s, m)
    norms = box_norms(graph, root, nodes, angles, [edges[g] for g in grid], [edges[g + 1] for g in grid])
    best = float(np.max(norms))
    return best if math.isfinite(best) else None
