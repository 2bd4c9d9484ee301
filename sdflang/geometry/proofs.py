"""Parts of a block whose sign is proven, so that they need not be sampled (spec/geometry.md,
"Proven parts").

A block of lattice nodes is cut into sub-blocks (each a range of node indices per axis). The
**centre test** with the static bound ``L`` gives a sub-block a sign: ``|F(c)| > max(L, 1) (r +
h / 2)`` at its centre ``c``, ``r`` its half-diagonal, leaves ``max(L, 1) h / 2`` to spare at the
nodes for the rounding of the float32 samples, so every sample in it has the sign of ``F(c)``.
It needs a finite static bound: the field is then continuous, and has no NaN. ``F`` is
``f - level``, or for a mesh ``max(f - level, box)`` with the box's own field (1-Lipschitz).
"""

from __future__ import annotations

import time

import numpy as np

from .lattice import Lattice


def signs(sampler, lat: Lattice, start, lo: list, hi: list, clamp: bool) -> np.ndarray:
    """The proven sign of each sub-block: (len(lo[0]), len(lo[1]), len(lo[2])) int8, +1 where F > 0
    at every node, -1 where F < 0, 0 unproven. Sub-block (i, j, k) holds the nodes start + (lo[0][i]
    .. hi[0][i], lo[1][j] .. hi[1][j], lo[2][k] .. hi[2][k]) (inclusive); ``clamp``: F takes the box
    term (a mesh)."""
    shape = tuple(len(v) for v in lo)
    out = np.zeros(shape, np.int8)
    if sampler.lipschitz is None:
        return out
    from .mesh import field_at

    h = lat.h
    origin = np.array(lat.origin) + h * np.array(start, dtype=np.float64)
    every = np.argwhere(np.ones(shape, bool))  # (i, j, k) of every sub-block, in out's order
    a = np.stack([np.asarray(lo[d])[every[:, d]] for d in range(3)], axis=1).astype(np.float64)
    b = np.stack([np.asarray(hi[d])[every[:, d]] for d in range(3)], axis=1).astype(np.float64)
    pts = origin + h * (a + b) / 2
    value = field_at(sampler, lat, pts) if clamp else sampler.points(pts)
    reach = max(sampler.lipschitz, 1.0) * h * (np.linalg.norm((b - a) / 2, axis=1) + 0.5)
    sure = np.abs(value) > reach
    out[tuple(every[sure].T)] = np.where(value[sure] > 0, 1, -1)
    return out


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
_NODE_SECONDS: dict = {}  # id(sampler.source) -> seconds per node of its grid calls, in this process
CALL_SECONDS = 4e-5  # the fixed cost of one grid call (Python, ctypes, the float64 copy)
PART_SECONDS = 1e-4  # the fixed cost of one part of an occupancy: a grid call and its copy into the block


def occupancy(sampler, lat: Lattice, start, shape) -> tuple[np.ndarray, int]:
    """``f <= level`` at the nodes start + (i, j, k), i < shape[0], ... as (nz, ny, nx) bool (a NaN
    is False), and how many nodes were sampled: the sub-blocks of OCC_SUB^3 nodes whose sign is
    proven are filled, the others sampled in runs along x, each node with the value the whole
    grid gives it (lattice.py), so the array is the dense one's, bit for bit. Sampled whole where
    nothing is proven or that is estimated cheaper."""
    nx, ny, nz = (int(n) for n in shape)
    total = nx * ny * nz
    if sampler.lipschitz is None:
        return timed_grid(sampler, lat, start, shape) <= 0, total
    lo = [np.arange(0, n, OCC_SUB) for n in (nx, ny, nz)]
    hi = [np.minimum(v + OCC_SUB, n) - 1 for v, n in zip(lo, (nx, ny, nz))]
    per_node = _NODE_SECONDS.get(id(sampler.source))
    s = signs(sampler, lat, start, lo, hi, False)
    keep = s == 0
    parts = runs(keep)
    sizes = [(hi[0][i1] - lo[0][i0] + 1) * (hi[1][j] - lo[1][j] + 1) * (hi[2][k] - lo[2][k] + 1) for j, k, i0, i1 in parts]
    if keep.all() or (per_node is not None and sum(sizes) * per_node + len(parts) * PART_SECONDS >= total * per_node):
        return timed_grid(sampler, lat, start, shape) <= 0, total
    out = np.zeros((nz, ny, nx), bool)
    for j, k, i0, i1 in runs(s < 0):  # proven inside (outside stays False)
        out[lo[2][k]:hi[2][k] + 1, lo[1][j]:hi[1][j] + 1, lo[0][i0]:hi[0][i1] + 1] = True
    for j, k, i0, i1 in parts:
        a = (lo[0][i0], lo[1][j], lo[2][k])
        n = (hi[0][i1] - a[0] + 1, hi[1][j] - a[1] + 1, hi[2][k] - a[2] + 1)
        v = timed_grid(sampler, lat, tuple(int(start[d] + a[d]) for d in range(3)), n)
        out[a[2]:a[2] + n[2], a[1]:a[1] + n[1], a[0]:a[0] + n[0]] = v <= 0
    return out, int(sum(sizes))


def timed_grid(sampler, lat: Lattice, start, shape) -> np.ndarray:
    """sampler.grid, its time per node recorded in _NODE_SECONDS (for the meshes' estimates too)."""
    t0 = time.perf_counter()
    v = sampler.grid(lat, start, shape)
    nodes = int(np.prod(shape))
    if nodes >= 4096:
        _NODE_SECONDS[id(sampler.source)] = max(time.perf_counter() - t0 - CALL_SECONDS, 0.0) / nodes
    return v
