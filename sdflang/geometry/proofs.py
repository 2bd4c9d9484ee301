"""Parts of a block whose sign is proven, so that they need not be sampled (spec/geometry.md,
"Proven parts").

A block of lattice nodes is cut into sub-blocks (each a range of node indices per axis). Two
proofs give a sub-block a sign: the **box bound** ``P_box`` (in double, over the box its nodes
span) where the entry has one, tried on the whole block first and then on halves of undecided
parts down to ``BOX_MIN`` sub-blocks a side; and the **centre test** with the static bound ``L``:
``|F(c)| > max(L, 1) (r + h / 2)`` at the centre ``c`` of a sub-block of half-diagonal ``r``.
Each leaves a margin at the nodes for the rounding of the float32 samples (``max(L, 1) h / 2`` for
the centre test, ``ROUNDING max(Lmax, 1) (1 + |p|)`` for the box bound), so every sample in a
proven sub-block has its sign. Both need a finite static bound: the field is then continuous, and has no NaN.

``F`` is ``f - level``, or for a mesh ``max(f - level, box)`` with the box's own field (1-Lipschitz).
"""

from __future__ import annotations

import time

import numpy as np

from .lattice import Lattice

BOX_MIN = 2  # the box bound's smallest part: 2^3 sub-blocks (16 cells for a mesh's sub-blocks of 8)
BOX_NODES = 1 << 21  # jobs of at least this many nodes use the box bound (128^3: its compile, 1-2 s for the largest entries, pays)
ROUNDING = 1e-4  # the box bound's margin for the float32 samples, of max(Lmax, 1) (1 + |p|)
BOX_SHARE = 0.25  # a part is split for the box bound only while a box costs less than this share of sampling a half
_BOX_SECONDS: dict = {}  # id(sampler.box_source) -> seconds per box, in this process


def box_field_range(lat: Lattice, lo: np.ndarray, hi: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """The range of the box's field max over axes of (X0 - x, x - X1) over boxes [lo, hi] (N, 3):
    per axis, the convex max(X0 - x, x - X1) is least at the box's middle clamped into [lo, hi],
    largest at an end."""
    b0, b1 = np.array(lat.box[:3]), np.array(lat.box[3:])
    c = np.clip((b0 + b1) / 2, lo, hi)
    least = np.maximum(b0 - c, c - b1).max(axis=1)
    most = np.maximum(np.maximum(b0 - lo, lo - b1), np.maximum(b0 - hi, hi - b1)).max(axis=1)
    return least, most


def signs(sampler, lat: Lattice, start, lo: list, hi: list, clamp: bool, node_seconds: float | None) -> np.ndarray:
    """The proven sign of each sub-block: (len(lo[0]), len(lo[1]), len(lo[2])) int8, +1 where F > 0
    at every node, -1 where F < 0, 0 unproven. Sub-block (i, j, k) holds the nodes start + (lo[0][i]
    .. hi[0][i], lo[1][j] .. hi[1][j], lo[2][k] .. hi[2][k]) (inclusive); ``clamp``: F takes the box
    term (a mesh). ``node_seconds``: the time to sample one node here (None: not measured yet)."""
    shape = tuple(len(v) for v in lo)
    out = np.zeros(shape, np.int8)
    if sampler.lipschitz is None:
        return out
    h = lat.h
    origin = np.array(lat.origin) + h * np.array(start, dtype=np.float64)
    if sampler.box_source and int(np.prod(lat.shape)) >= BOX_NODES:
        _box_proofs(sampler, lat, origin, lo, hi, clamp, node_seconds, out)
    rest = np.argwhere(out == 0)
    if len(rest):
        from .mesh import field_at

        a = np.stack([np.array(lo[d])[rest[:, d]] for d in range(3)], axis=1).astype(np.float64)
        b = np.stack([np.array(hi[d])[rest[:, d]] for d in range(3)], axis=1).astype(np.float64)
        mid, half = (a + b) / 2, (b - a) / 2
        pts = origin + h * mid
        value = field_at(sampler, lat, pts) if clamp else sampler.points(pts)
        reach = max(sampler.lipschitz, 1.0) * h * (np.linalg.norm(half, axis=1) + 0.5)
        sure = np.abs(value) > reach
        out[tuple(rest[sure].T)] = np.where(value[sure] > 0, 1, -1)
    return out


def _box_proofs(sampler, lat, origin, lo, hi, clamp, node_seconds, out) -> None:
    """The box bound over the whole set of sub-blocks, then over halves of the undecided parts."""
    h = lat.h
    lo = [np.asarray(v) for v in lo]
    hi = [np.asarray(v) for v in hi]
    parts = [((0, 0, 0), out.shape)]  # (first sub-block, sub-blocks) per axis
    while parts:
        a = np.array([[lo[d][p[0][d]] for d in range(3)] for p in parts], dtype=np.float64)
        b = np.array([[hi[d][p[0][d] + p[1][d] - 1] for d in range(3)] for p in parts], dtype=np.float64)
        boxes = np.concatenate([origin + h * a, origin + h * b], axis=1)
        t0 = time.perf_counter()
        r = sampler.boxes(boxes)
        _BOX_SECONDS[id(sampler.box_source)] = (time.perf_counter() - t0) / len(boxes)
        fmin, fmax, lmax = r[:, 0], r[:, 1], r[:, 2]
        if clamp:
            least, most = box_field_range(lat, boxes[:, :3], boxes[:, 3:])
            fmin, fmax = np.maximum(fmin, least), np.maximum(fmax, most)
        # the float32 samples' rounding: about Lmax |p| 2^-24 per op; ROUNDING leaves some 1700 units
        # of that for an entry's whole evaluation (NaN or inf where the bound is: proves nothing)
        reach = 1.0 + np.max(np.abs(boxes), axis=1)
        margin = ROUNDING * np.maximum(lmax, 1.0) * reach
        sign = np.where(fmin > margin, 1, np.where(fmax < -margin, -1, 0))
        nxt = []
        per_box = _BOX_SECONDS[id(sampler.box_source)]
        for (first, n), s in zip(parts, sign):
            if s:
                out[first[0]:first[0] + n[0], first[1]:first[1] + n[1], first[2]:first[2] + n[2]] = s
                continue
            if max(n) <= BOX_MIN:
                continue
            halves = [[(f, m)] if m == 1 else [(f, m // 2), (f + m // 2, m - m // 2)] for f, m in zip(first, n)]
            if node_seconds is not None:  # split only where a box is cheap beside sampling a half
                half_nodes = np.prod([(hi[d][first[d] + n[d] - 1] - lo[d][first[d]] + 1) / len(halves[d])
                                      for d in range(3)])
                if per_box > BOX_SHARE * half_nodes * node_seconds:
                    continue
            nxt += [((x[0], y[0], z[0]), (x[1], y[1], z[1])) for x in halves[0] for y in halves[1] for z in halves[2]]
        parts = nxt


def runs(mask: np.ndarray):
    """(j, k, i0, i1): the runs along x of True in mask[i, j, k]."""
    out = []
    for j in range(mask.shape[1]):
        for k in range(mask.shape[2]):
            i = 0
            while i < mask.shape[0]:
                if mask[i, j, k]:
                    i1 = i
                    while i1 + 1 < mask.shape[0] and mask[i1 + 1, j, k]:
                        i1 += 1
                    out.append((j, k, i, i1))
                    i = i1 + 1
                else:
                    i += 1
    return out


OCC_SUB = 16  # voxels along a sub-block's edge, for an occupancy
_NODE_SECONDS: dict = {}  # id(sampler.source) -> seconds per node of its grid calls, here (occupancy)
CALL_SECONDS = 4e-5  # the fixed cost of one grid call


def occupancy(sampler, lat: Lattice, start, shape) -> tuple[np.ndarray, int]:
    """``f <= level`` at the nodes start + (i, j, k), i < shape[0], ... as (nz, ny, nx) bool (a NaN
    is False), and how many nodes were sampled: the sub-blocks of OCC_SUB^3 nodes whose sign is
    proven are filled, the others sampled in runs along x, each node with the value the whole
    grid gives it (lattice.py), so the array is the dense one's, bit for bit. Sampled whole where
    nothing is proven or that is estimated cheaper."""
    nx, ny, nz = (int(n) for n in shape)
    total = nx * ny * nz
    if sampler.lipschitz is None:
        return _grid(sampler, lat, start, shape) <= 0, total
    lo = [np.arange(0, n, OCC_SUB) for n in (nx, ny, nz)]
    hi = [np.minimum(v + OCC_SUB, n) - 1 for v, n in zip(lo, (nx, ny, nz))]
    per_node = _NODE_SECONDS.get(id(sampler.source))
    s = signs(sampler, lat, start, lo, hi, False, per_node)
    keep = s == 0
    parts = runs(keep)
    sizes = [(hi[0][i1] - lo[0][i0] + 1) * (hi[1][j] - lo[1][j] + 1) * (hi[2][k] - lo[2][k] + 1) for j, k, i0, i1 in parts]
    if keep.all() or (per_node is not None and sum(sizes) * per_node + len(parts) * CALL_SECONDS >= total * per_node):
        return _grid(sampler, lat, start, shape) <= 0, total
    full = np.repeat(np.repeat(np.repeat(s, OCC_SUB, 0)[:nx], OCC_SUB, 1)[:, :ny], OCC_SUB, 2)[:, :, :nz]
    out = np.ascontiguousarray(full.transpose(2, 1, 0) < 0)
    for j, k, i0, i1 in parts:
        a = (lo[0][i0], lo[1][j], lo[2][k])
        n = (hi[0][i1] - a[0] + 1, hi[1][j] - a[1] + 1, hi[2][k] - a[2] + 1)
        v = _grid(sampler, lat, tuple(int(start[d] + a[d]) for d in range(3)), n)
        out[a[2]:a[2] + n[2], a[1]:a[1] + n[1], a[0]:a[0] + n[0]] = v <= 0
    return out, int(sum(sizes))


def _grid(sampler, lat: Lattice, start, shape) -> np.ndarray:
    t0 = time.perf_counter()
    v = sampler.grid(lat, start, shape)
    nodes = int(np.prod(shape))
    if nodes >= 4096:
        _NODE_SECONDS[id(sampler.source)] = max(time.perf_counter() - t0 - CALL_SECONDS, 0.0) / nodes
    return v
