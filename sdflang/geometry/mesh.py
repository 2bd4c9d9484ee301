"""Meshing an entry: marching cubes block by block, stitched by lattice edge, projected.

Each block samples its nodes (blocks share a face of nodes with their neighbours), clamps the
field by the box (``max(f, box)``, so a structure that fills the box is cut by it with closed
faces) and runs scikit-image's marching cubes (Lewiner's, which resolves the ambiguous cases from
the values of the shared face alone, so two blocks agree on every face they share). Marching
cubes is given a monotone rescaling of the values that keeps every crossing in the middle third
of its edge; that names each vertex by the lattice edge it lies on (``edge_key``), and the
vertex's position is then computed here from the true values at the edge's two nodes, and
projected onto the surface by Newton steps on the field (the numpy reference in float64). A
vertex on a block face has the same key, values and position in both blocks: the blocks stitch
exactly. The merged mesh is ordered by key and by face, so its bytes do not depend on the
blocking or on which worker ran what. spec/geometry.md has the details.
"""

from __future__ import annotations

import numpy as np

from .lattice import Lattice, cell_blocks, make_lattice

BLOCK = 128  # cells along a block's edge (spec/geometry.md, "Lattice and blocks")
NEWTON_STEPS = 6
TOLERANCE = 1e-6  # of the voxel edge: projected vertices are this close to the surface (|F| / slope)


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
    """Marching cubes on a (nz, ny, nx) float64 field at level 0 (inside: f <= 0 ... values of 0
    count as outside). Returns (node, axis, t, faces): each vertex's lattice edge as its lower
    node (n, 3) in (x, y, z) index order and its axis (0 x, 1 y, 2 z), the crossing's parameter
    t along the edge from the true values, and the triangles (m, 3) as vertex indices, wound so
    that normals point out of the solid."""
    from skimage.measure import marching_cubes

    inside = field <= 0.0
    if inside.all() or not inside.any():
        return np.zeros((0, 3), np.int64), np.zeros(0, np.int64), np.zeros(0), np.zeros((0, 3), np.int64)
    mag = np.abs(field)
    # the rescaling: sign kept, magnitude into [1, 2): every crossing at t in (1/3, 2/3)
    w = (1.0 + mag / (mag + scale)) * np.where(inside, -1.0, 1.0)
    verts, faces, _, _ = marching_cubes(w.astype(np.float64), 0.0, method="lewiner")
    zyx = verts.astype(np.float64)
    frac = np.abs(zyx - np.round(zyx))
    along = np.argmax(frac, axis=1)  # in (z, y, x) order
    base = np.round(zyx).astype(np.int64)
    base[np.arange(len(base)), along] = np.floor(zyx[np.arange(len(base)), along]).astype(np.int64)
    node = base[:, ::-1].copy()  # (x, y, z)
    axis = 2 - along
    lo = field[base[:, 0], base[:, 1], base[:, 2]]
    step = np.zeros_like(base)
    step[np.arange(len(base)), along] = 1
    hi_idx = base + step
    hi = field[hi_idx[:, 0], hi_idx[:, 1], hi_idx[:, 2]]
    t = lo / (lo - hi)
    # skimage's 'descent' winding with (z, y, x) axes gives inward normals: reverse each triangle
    return node, axis.astype(np.int64), t, faces[:, ::-1].astype(np.int64)


def edge_key(lat: Lattice, node: np.ndarray, axis: np.ndarray) -> np.ndarray:
    """A lattice edge's number: ((k * ny + j) * nx + i) * 3 + axis."""
    nx, ny, _ = lat.shape
    return ((node[:, 2] * ny + node[:, 1]) * nx + node[:, 0]) * 3 + axis


def field_at(sampler, lat: Lattice, pts: np.ndarray) -> np.ndarray:
    """max(f, box) at (N, 3) float64 points, f by the numpy reference in float64."""
    f = sampler.points(pts)
    lo, hi = np.array(lat.box[:3]), np.array(lat.box[3:])
    return np.maximum(f, np.max(np.maximum(lo - pts, pts - hi), axis=1))


def project(sampler, lat: Lattice, pts: np.ndarray) -> np.ndarray:
    """Newton steps onto max(f, box) = 0, each at most half a voxel, kept only where |F| shrinks."""
    if len(pts) == 0:
        return pts
    h = lat.h
    d = 1e-5 * h
    x = pts.copy()
    fx = field_at(sampler, lat, x)
    # a vertex is done when |F| is below TOLERANCE * h (in F's units: slope about 1 near the surface)
    active = np.flatnonzero(np.abs(fx) > TOLERANCE * h)
    for _ in range(NEWTON_STEPS):
        if len(active) == 0:
            break
        xa, fa = x[active], fx[active]
        probe = np.concatenate([xa + d * e for e in np.eye(3)] + [xa - d * e for e in np.eye(3)])
        fp = field_at(sampler, lat, probe).reshape(6, len(xa))
        g = ((fp[:3] - fp[3:]) / (2 * d)).T
        gg = np.einsum("ij,ij->i", g, g)
        ok = gg > 0
        step = np.zeros_like(xa)
        step[ok] = -(fa[ok] / gg[ok])[:, None] * g[ok]
        length = np.linalg.norm(step, axis=1)
        too_far = length > 0.5 * h
        step[too_far] *= (0.5 * h / length[too_far])[:, None]
        y = xa + step
        fy = field_at(sampler, lat, y)
        better = np.abs(fy) < np.abs(fa)
        x[active[better]] = y[better]
        fx[active[better]] = fy[better]
        active = active[better & (np.abs(fy) > TOLERANCE * h)]
    return x


def mesh_block(sampler, block):
    """One block: (keys, positions, face keys) of its vertices and triangles."""
    lat, ((x0, x1), (y0, y1), (z0, z1)) = block
    start, shape = (x0, y0, z0), (x1 - x0 + 1, y1 - y0 + 1, z1 - z0 + 1)
    f = sampler.grid(lat, start, shape).astype(np.float64)
    field = np.maximum(f, box_field(lat, start, shape))
    node, axis, t, faces = crossings(field, lat.h)
    if len(faces) == 0:
        return np.zeros(0, np.int64), np.zeros((0, 3)), np.zeros((0, 3), np.int64)
    node = node + np.array(start)
    keys = edge_key(lat, node, axis)
    pos = np.array(lat.origin) + lat.h * node.astype(np.float64)
    pos[np.arange(len(pos)), axis] += lat.h * t
    pos = project(sampler, lat, pos)
    return keys, pos, keys[faces]


def merge(parts) -> tuple[np.ndarray, np.ndarray]:
    """Vertices ordered by key, triangles by (smallest vertex first, rotated) lexicographically."""
    parts = [p for p in parts if len(p[0])]
    if not parts:
        return np.zeros((0, 3)), np.zeros((0, 3), np.int64)
    keys = np.concatenate([p[0] for p in parts])
    pos = np.concatenate([p[1] for p in parts])
    face_keys = np.concatenate([p[2] for p in parts])
    uniq, first = np.unique(keys, return_index=True)
    verts = pos[first]
    faces = np.searchsorted(uniq, face_keys)
    shift = np.argmin(faces, axis=1)
    rows = np.arange(len(faces))[:, None]
    faces = faces[rows, (shift[:, None] + np.arange(3)) % 3]
    order = np.lexsort((faces[:, 2], faces[:, 1], faces[:, 0]))
    return verts, faces[order]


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
