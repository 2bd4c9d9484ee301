"""Meshing an entry: marching cubes block by block, stitched by lattice edge, projected.

Each block samples its nodes (blocks share a face of nodes with their neighbours), clamps the
field by the box (``max(f, box)``, so a structure that fills the box is cut by it with closed
faces) and runs scikit-image's marching cubes (Lewiner's, which resolves the ambiguous cases from
the values of the shared face alone, so two blocks agree on every face they share). Marching
cubes is given a monotone rescaling of the values that keeps every crossing in the middle third
of its edge; that names each vertex by the lattice edge it lies on (``edge_key``), and the
vertex's position is then computed here from the true values at the edge's two nodes, and
projected onto the surface along its edge (a root of the field in float64). A
vertex on a block face has the same key, values and position in both blocks: the blocks stitch
exactly. The merged mesh is ordered by key and by face, so its bytes do not depend on the
blocking or on which worker ran what. spec/geometry.md has the details.
"""

from __future__ import annotations

import numpy as np

from .lattice import Lattice, cell_blocks, make_lattice

BLOCK = 64  # cells along a block's edge (spec/geometry.md, "Lattice and blocks")
ROOT_STEPS = 40  # root steps along an edge, at most (regula falsi, Illinois)
TOLERANCE = 1e-5  # of the voxel edge: |F| at a projected vertex (float32 coordinates of STL resolve about 1e-5 h at 256 voxels)


def box_field(lat: Lattice, start, shape) -> np.ndarray:
    """The box's own distance-like field at nodes: max over axes of (lo - x, x - hi), (nz, ny, nx)."""
    out = None
    for a in range(3):
        x = lat.coords(a, start[a], start[a] + shape[a])
        d = np.maximum(lat.box[a] - x, x - lat.box[a + 3])
        d = d.reshape([-1 if b == a else 1 for b in (2, 1, 0)])
        out = d if out is None else np.maximum(out, d)
    return np.broadcast_to(out, (shape[2], shape[1], shape[0]))


def crossings(field: np.ndarray, scale: float):
    """Marching cubes on a (nz, ny, nx) float64 field at level 0 (inside: f <= 0; values of 0
    count as outside). Returns (node, axis, t, faces): each vertex's place as a lower node (n, 3)
    in (x, y, z) index order and an axis: 0, 1, 2 for a vertex on the lattice edge along x, y, z
    from that node, 3 for a vertex inside the cube of that node (Lewiner's tiling adds one in some
    ambiguous cases); t the crossing's parameter along the edge from the true values (NaN inside
    a cube); the triangles (m, 3) as vertex indices, wound so that normals point out; and the
    field at each edge's two nodes."""
    from skimage.measure import marching_cubes

    inside = field <= 0.0
    if inside.all() or not inside.any():
        return (np.zeros((0, 3), np.int64), np.zeros(0, np.int64), np.zeros(0), np.zeros((0, 3), np.int64),
                np.zeros(0), np.zeros(0))
    mag = np.abs(field)
    # the rescaling: sign kept, magnitude into [1, 2): every crossing at t in [1/3, 2/3]
    w = (1.0 + mag / (mag + scale)) * np.where(inside, -1.0, 1.0)
    verts, faces, _, _ = marching_cubes(w, 0.0, method="lewiner")
    zyx = verts.astype(np.float64)
    frac = np.abs(zyx - np.round(zyx))
    cube = (frac > 0.2).sum(axis=1) > 1
    along = np.argmax(frac, axis=1)  # in (z, y, x) order
    rows = np.arange(len(zyx))
    base = np.round(zyx).astype(np.int64)
    base[rows, along] = np.floor(zyx[rows, along]).astype(np.int64)
    base[cube] = np.floor(zyx[cube]).astype(np.int64)
    axis = np.where(cube, 3, 2 - along)
    edge = ~cube
    step = np.zeros_like(base)
    step[rows[edge], along[edge]] = 1
    lo = field[base[:, 0], base[:, 1], base[:, 2]]
    top = base + step
    hi = field[top[:, 0], top[:, 1], top[:, 2]]
    t = np.full(len(zyx), np.nan)
    t[edge] = lo[edge] / (lo[edge] - hi[edge])
    # skimage's 'descent' winding with (z, y, x) axes gives inward normals: reverse each triangle
    return base[:, ::-1].copy(), axis.astype(np.int64), t, faces[:, ::-1].astype(np.int64), lo, hi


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
    would leave the bracket by regula falsi with the Illinois rule, to |F| <= TOLERANCE * h. Moving along the edge rather than down the gradient keeps marching
    cubes' triangulation valid at sharp edges (free gradient steps there fold triangles over)."""
    base = np.array(lat.origin) + lat.h * node.astype(np.float64)
    n = len(base)
    if n == 0:
        return base
    lo_box, hi_box = np.array(lat.box[:3]), np.array(lat.box[3:])
    near = np.any((base < lo_box + 2 * lat.h) | (base > hi_box - 2 * lat.h), axis=1)
    f_lo, f_hi = f_lo.astype(np.float64), f_hi.astype(np.float64)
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
        done = np.abs(fx) <= TOLERANCE * lat.h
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
    """One block's surface: (keys, positions, faces as vertex indices)."""
    (x0, x1), (y0, y1), (z0, z1) = block
    start, shape = (x0, y0, z0), (x1 - x0 + 1, y1 - y0 + 1, z1 - z0 + 1)
    f = sampler.grid(lat, start, shape).astype(np.float64)
    field = np.maximum(f, box_field(lat, start, shape))
    node, axis, t, faces, f_lo, f_hi = crossings(field, lat.h)
    node = node + np.array(start, dtype=np.int64)
    keys = edge_key(lat, node, axis)
    pos = np.zeros((len(node), 3))
    edge = axis != 3
    pos[edge] = project(sampler, lat, node[edge], axis[edge], t[edge], f_lo[edge], f_hi[edge])
    cube_vertices(sampler, lat, pos, node, axis, faces)
    return keys, pos, faces


def mesh_block(sampler, block):
    """One block: (keys, positions, faces as indices into the block's keys)."""
    lat, cells = block
    return surface(sampler, lat, cells)


def merge(parts) -> tuple[np.ndarray, np.ndarray]:
    """Vertices ordered by key, triangles by (smallest vertex first, rotated) lexicographically."""
    parts = [p for p in parts if len(p[0])]
    if not parts:
        return np.zeros((0, 3)), np.zeros((0, 3), np.int64)
    keys = np.concatenate([p[0] for p in parts])
    offsets = np.cumsum([0] + [len(p[0]) for p in parts[:-1]])
    uniq, first, inverse = np.unique(keys, return_index=True, return_inverse=True)
    verts = np.concatenate([p[1] for p in parts])[first]
    from .mesh_stream import canonical

    return verts, canonical(inverse[np.concatenate([p[2] + o for p, o in zip(parts, offsets)])], len(uniq))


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
