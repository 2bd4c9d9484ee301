"""Meshing an entry: marching cubes block by block, stitched by lattice edge, projected.

Each block samples its nodes (blocks share a face of nodes with their neighbours), clamps the
field by the box (``max(f, box)``, so a structure that fills the box is cut by it with closed
faces) and runs marching cubes (marching.py: it resolves an ambiguous face from that face's
values alone, so two blocks agree on every face they share). Each vertex is named by the
lattice edge it lies on (``edge_key``); its position is computed from the true values at the
edge's two nodes and projected onto the surface along its edge (a root of the field in
float64). A vertex on a block face has the same key, values and position in both blocks: the
blocks stitch exactly. The merged mesh orders vertices by key and triangles by cube, so its
bytes do not depend on the blocking or on which worker ran what. spec/geometry.md has the
details.
"""

from __future__ import annotations

import numpy as np

from .lattice import Lattice, cell_blocks, make_lattice
from .marching import crossings
from .proofs import _NODE_SECONDS, runs, signs, timed_grid

BLOCK = 64  # cells along a block's edge (spec/geometry.md, "Lattice and blocks")
ROOT_STEPS = 40  # root steps along an edge, at most (regula falsi, Illinois)
SUB = 8  # cells along a sub-block's edge, for skipping the sub-blocks that hold no surface (sample)
TOLERANCE = 1e-5  # |F| at a projected vertex, of its edge's rise |F(hi) - F(lo)|: about 1e-5 h of distance (float32 STL coordinates resolve about that at 256 voxels)


def box_field(lat: Lattice, start, shape) -> np.ndarray:
    """The box's own distance-like field at nodes: max over axes of (lo - x, x - hi), (nz, ny, nx)."""
    out = None
    for a in range(3):
        x = lat.coords(a, start[a], start[a] + shape[a])
        d = np.maximum(lat.box[a] - x, x - lat.box[a + 3])
        d = d.reshape([-1 if b == a else 1 for b in (2, 1, 0)])
        out = d if out is None else np.maximum(out, d)
    return np.broadcast_to(out, (shape[2], shape[1], shape[0]))


def box_below(lat: Lattice, start, shape) -> float:
    """The largest value of box_field over the block's nodes (where f is at least this, the box
    term changes nothing)."""
    out = -np.inf
    for a in range(3):
        x = lat.coords(a, start[a], start[a] + shape[a])
        out = max(out, float(np.max(np.maximum(lat.box[a] - x, x - lat.box[a + 3]))))
    return out


MC_NODE_SECONDS = 1.5e-8  # marching cubes per node (marching.py)
PART_SECONDS = 2e-4  # the fixed cost of one part of a block: a grid call, marching cubes, arrays


def _clamped(sampler, lat: Lattice, start, shape) -> np.ndarray:
    f = timed_grid(sampler, lat, start, shape).astype(np.float64)
    return f if box_below(lat, start, shape) <= f.min() else np.maximum(f, box_field(lat, start, shape))


def regions(sampler, lat: Lattice, start, shape) -> list:
    """The parts of a block that can hold surface, sampled: [(start, shape, F)] with F = max(f,
    box) at the part's nodes, (nz, ny, nx) float64. The block is cut into sub-blocks of SUB^3
    cells (neighbours share a face of nodes); a sub-block whose sign proofs.py proves (the centre
    test with the static bound) holds no crossing edge and no cube with triangles, and is left
    out; the others are sampled in runs along x. Every crossing edge and every cube with
    triangles lies in a part, with the values it has in the whole block (the
    sampled values are the same in any grid: lattice.py), so the mesh is the whole block's, bit
    for bit. The block is sampled whole when that is estimated cheaper (the cost per node
    measured on this process's earlier blocks)."""
    whole = [(start, shape, None)]
    if sampler.lipschitz is not None:
        cuts = [list(range(0, shape[a] - 1, SUB)) + [shape[a] - 1] for a in range(3)]
        lo = [np.array(c[:-1]) for c in cuts]
        hi = [np.array(c[1:]) for c in cuts]
        per_node = _NODE_SECONDS.get(id(sampler.source))
        keep = signs(sampler, lat, start, lo, hi, True) == 0
        if not keep.any():
            return []
        parts = [((start[0] + lo[0][i0], start[1] + lo[1][j], start[2] + lo[2][k]),
                  (hi[0][i1] - lo[0][i0] + 1, hi[1][j] - lo[1][j] + 1, hi[2][k] - lo[2][k] + 1), None)
                 for j, k, i0, i1 in runs(keep)]
        if per_node is not None:
            cost = per_node + MC_NODE_SECONDS
            sampled = sum(n[0] * n[1] * n[2] for _, n, _ in parts)
            if sampled * cost + len(parts) * PART_SECONDS < shape[0] * shape[1] * shape[2] * cost:
                whole = parts
    return [(a, n, _clamped(sampler, lat, a, n)) for a, n, _ in whole]


def edge_key(lat: Lattice, node: np.ndarray, axis: np.ndarray) -> np.ndarray:
    """A vertex's number: ((k * ny + j) * nx + i) * 4 + axis (3: inside the cube)."""
    nx, ny, _ = lat.shape
    return ((node[:, 2] * ny + node[:, 1]) * nx + node[:, 0]) * 4 + axis


def field_at(sampler, lat: Lattice, pts: np.ndarray, near: np.ndarray | None = None) -> np.ndarray:
    """max(f, box) at (N, 3) float64 points, f in float64 (Sampler.points). ``near`` marks the
    points within two voxels of the box's faces: elsewhere the box term, below -2h, cannot win
    over f near the surface, and is not computed."""
    f = sampler.points(pts)
    sel = slice(None) if near is None else near
    q = pts[sel]
    if len(q):
        lo, hi = np.array(lat.box[:3]), np.array(lat.box[3:])
        f[sel] = np.maximum(f[sel], np.max(np.maximum(lo - q, q - hi), axis=1))
    return f


def project(sampler, lat: Lattice, node: np.ndarray, axis: np.ndarray, t: np.ndarray, f_lo: np.ndarray,
            f_hi: np.ndarray) -> np.ndarray:
    """Each vertex moved along its lattice edge onto max(f, box) = 0 (f in float64 by
    Sampler.points): a root of the field on the edge, bracketed by the edge's nodes (their
    sampled values f_lo, f_hi), found by secant steps on the last two points, or where one
    would leave the bracket by regula falsi with the Illinois rule, to |F| <= TOLERANCE |F(hi) - F(lo)| (about TOLERANCE h of distance). Moving along the edge rather than down the gradient keeps marching
    cubes' triangulation valid at sharp edges (free gradient steps there fold triangles over)."""
    base = np.array(lat.origin) + lat.h * node.astype(np.float64)
    n = len(base)
    if n == 0:
        return base
    lo_box, hi_box = np.array(lat.box[:3]), np.array(lat.box[3:])
    near = np.any((base < lo_box + 2 * lat.h) | (base > hi_box - 2 * lat.h), axis=1)
    base = np.ascontiguousarray(base)
    if sampler.roots(base, axis, t, f_lo, f_hi, near, lat.box, lat.h, TOLERANCE, ROOT_STEPS):
        return base  # roots.py: this loop in C, per vertex
    f_lo, f_hi = f_lo.astype(np.float64), f_hi.astype(np.float64)
    tol = TOLERANCE * np.abs(f_hi - f_lo)  # of the edge's rise: a distance of about TOLERANCE h
    t = t.astype(np.float64).copy()
    lo, hi = np.zeros(n), np.ones(n)
    side = np.full(n, -1)
    t_prev, f_prev = np.full(n, np.nan), np.full(n, np.nan)
    active = np.arange(n)
    for _ in range(ROOT_STEPS):
        if len(active) == 0:
            break
        x = base[active]
        x[np.arange(len(active)), axis[active]] += lat.h * t[active]
        fx = field_at(sampler, lat, x, near[active])
        done = np.abs(fx) <= tol[active]
        up = (fx < 0) == (f_lo[active] < 0)  # the root is above t: t becomes the lower end
        a, b = active[up], active[~up]
        f_hi[a[side[a] == 0]] *= 0.5  # Illinois: an end kept twice has its value halved
        f_lo[b[side[b] == 1]] *= 0.5
        lo[a], f_lo[a], side[a] = t[a], fx[up], 0
        hi[b], f_hi[b], side[b] = t[b], fx[~up], 1
        t_last, f_last = t[active], fx
        keep = ~done & (hi[active] - lo[active] > 1e-12)
        active, t_last, f_last = active[keep], t_last[keep], f_last[keep]
        fl, fh, tl, th = f_lo[active], f_hi[active], lo[active], hi[active]
        den = fh - fl
        falsi = (tl * fh - th * fl) / np.where(den == 0, 1.0, den)
        falsi = np.where((falsi > tl) & (falsi < th) & (den != 0), falsi, 0.5 * (tl + th))
        # the secant of the last two points where it stays in the bracket (order 1.6), else falsi
        tp, fp = t_prev[active], f_prev[active]
        dsec = f_last - fp
        secant = t_last - f_last * (t_last - tp) / np.where(dsec == 0, 1.0, dsec)
        good = np.isfinite(secant) & (dsec != 0) & (secant > tl) & (secant < th)
        t_prev[active], f_prev[active] = t_last, f_last
        t[active] = np.where(good, secant, falsi)
    base[np.arange(n), axis] += lat.h * t
    return base


def cube_vertices(sampler, lat: Lattice, pos: np.ndarray, node, axis, faces) -> None:
    """Place the vertices inside cubes (axis 3): at the mean of the edge vertices they share
    triangles with, then gradient (Newton) steps onto the surface that stay inside the cube."""
    idx = np.flatnonzero(axis == 3)
    if len(idx) == 0:
        return
    slot = np.full(len(pos), -1)
    slot[idx] = np.arange(len(idx))
    total = np.zeros((len(idx), 3))
    count = np.zeros(len(idx))
    for c in range(3):
        owner = slot[faces[:, c]]
        hit = owner >= 0
        for other in ((c + 1) % 3, (c + 2) % 3):
            nb = faces[hit, other]
            ok = axis[nb] != 3
            np.add.at(total, owner[hit][ok], pos[nb[ok]])
            np.add.at(count, owner[hit][ok], 1.0)
    x = total / np.maximum(count, 1.0)[:, None]
    lo = np.array(lat.origin) + lat.h * node[idx].astype(np.float64)
    d = 1e-5 * lat.h
    for _ in range(8):
        fx = field_at(sampler, lat, x)
        probe = np.concatenate([x + d * e for e in np.eye(3)] + [x - d * e for e in np.eye(3)])
        fp = field_at(sampler, lat, probe).reshape(6, len(x))
        g = ((fp[:3] - fp[3:]) / (2 * d)).T
        gg = np.maximum(np.einsum("ij,ij->i", g, g), 1e-300)
        x = np.clip(x - (fx / gg)[:, None] * g, lo, lo + lat.h)
    pos[idx] = x


def surface(sampler, lat: Lattice, block):
    """One block's surface: (vertex keys, ascending in each of the block's parts (regions), a key
    on two parts' shared face in both; positions; faces as vertex indices, cube by cube; each
    face's cube as the lattice index of its lower node)."""
    (x0, x1), (y0, y1), (z0, z1) = block
    start, shape = (x0, y0, z0), (x1 - x0 + 1, y1 - y0 + 1, z1 - z0 + 1)
    parts = [_part_surface(sampler, lat, *r) for r in regions(sampler, lat, start, shape)]
    if len(parts) == 1:
        return parts[0]
    if not parts:
        return np.zeros(0, np.int64), np.zeros((0, 3)), np.zeros((0, 3), np.int64), np.zeros(0, np.int64)
    offsets = np.cumsum([0] + [len(p[0]) for p in parts[:-1]])
    return (np.concatenate([p[0] for p in parts]), np.concatenate([p[1] for p in parts]),
            np.concatenate([p[2] + o for p, o in zip(parts, offsets)]), np.concatenate([p[3] for p in parts]))


def _part_surface(sampler, lat: Lattice, start, shape, field):
    node, axis, t, faces, f_lo, f_hi, cube = crossings(field)
    node = node + np.array(start, dtype=np.int64)
    keys = edge_key(lat, node, axis)
    nx, ny, _ = lat.shape
    i, j, k = cube % shape[0], (cube // shape[0]) % shape[1], cube // (shape[0] * shape[1])
    cubes = ((k + start[2]) * ny + (j + start[1])) * nx + (i + start[0])
    pos = np.zeros((len(node), 3))
    edge = axis != 3
    pos[edge] = project(sampler, lat, node[edge], axis[edge], t[edge], f_lo[edge], f_hi[edge])
    cube_vertices(sampler, lat, pos, node, axis, faces)
    return keys, pos, faces, cubes


def mesh_block(sampler, block):
    """One block: (keys, positions, faces as indices into the block's keys, each face's cube)."""
    lat, cells = block
    return surface(sampler, lat, cells)


def merge_parts(parts) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(keys, positions, triangles) of parts in block order: vertices ordered by key, triangles by
    cube (then in the tiling's order), the order of one dense marching cubes whatever the blocks."""
    parts = [p for p in parts if len(p[0])]
    if not parts:
        return np.zeros(0, np.int64), np.zeros((0, 3)), np.zeros((0, 3), np.int64)
    keys = np.concatenate([p[0] for p in parts])
    offsets = np.cumsum([0] + [len(p[0]) for p in parts[:-1]])
    # each part's keys and cubes ascend: stable sorts (timsort) merge the runs, and the stable
    # sort of the cubes keeps each cube's triangles in their order (np.unique does not use the runs)
    # (np.take: several times faster than indexing with an array here)
    order = np.argsort(keys, kind="stable")
    ordered = np.take(keys, order)
    new = np.ones(len(keys), bool)
    new[1:] = ordered[1:] != ordered[:-1]
    uniq = ordered[new]
    inverse = np.empty(len(keys), np.int64)
    inverse[order] = np.cumsum(new) - 1
    pos = np.take(np.concatenate([p[1] for p in parts]), order[new], axis=0)
    tri = np.take(inverse, np.concatenate([p[2] + o for p, o in zip(parts, offsets)]))
    return uniq, pos, np.take(tri, np.argsort(np.concatenate([p[3] for p in parts]), kind="stable"), axis=0)


def merge(parts) -> tuple[np.ndarray, np.ndarray]:
    """The merged mesh of parts in block order: (vertices, triangles)."""
    _, pos, tri = merge_parts(parts)
    return pos, tri


def mesh(sampler, box, h: float, block: int = BLOCK, client=None, progress=None):
    """The mesh of f <= 0 inside box at voxel edge about h: (vertices (n, 3) float64, faces (m, 3))."""
    from .executor import run_blocks

    lat = make_lattice(box, h, pad=1)
    blocks = [(lat, b) for b in cell_blocks(lat, block)]
    weights = [(b[0][1] - b[0][0]) * (b[1][1] - b[1][0]) * (b[2][1] - b[2][0]) for _, b in blocks]
    parts = [None] * len(blocks)
    for i, part in run_blocks(mesh_block, sampler, blocks, client, progress, weights):
        parts[i] = part
    verts, faces = merge(parts)
    return lat, verts, faces
