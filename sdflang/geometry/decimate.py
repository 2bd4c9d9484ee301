"""Mesh decimation with a stated error bound: ``sdfc mesh --decimate E`` (spec/geometry.md, "Decimation").

Greedy edge collapses in the order of their quadric error (Garland and Heckbert), each accepted
only when the mesh stays a closed, oriented 2-manifold (the link condition, no normal flips, no
degenerate or much worse triangles) and within ``E`` of the surface both ways: the field's
first-order distance ``|F| / |grad F|`` is at most ``E`` at the samples of every triangle the
collapse creates, and every input vertex the region stands for lies within ``E`` of one of them.
The collapse loop is C (decimate_c.py), compiled into one library with the entry's field in
double (the function Sampler.points evaluates), so that it evaluates the field without leaving
C. The result's error is then measured again here, independently of the C loop: the field at the
samples of every output triangle (central differences, through Sampler.points) and the exact
distance of every input vertex to the output triangle it was assigned to.
"""

from __future__ import annotations

import ctypes
import hashlib
import math

import numpy as np

from ..diagnostics import error

PASSES = 2  # sweeps over every edge left (a later sweep retries edges whose neighbourhood changed)
PLANE = 1e-4  # of h: a vertex this close to a box plane is on it (the mesher puts them within 1e-5 h)
GRID = 3  # the C loop's samples: the barycentric grid of step 1 / GRID of each new triangle, and its centroid
# ... are held to SAMPLE_BOUND * E: where the surface's curvature is about constant over a triangle, the
# distance between the samples exceeds the samples' by at most 1 / (GRID^2 - 1) of it (spec/geometry.md)
SAMPLE_BOUND = 1 - 1 / GRID ** 2
MEASURE_GRID = 8  # the report's samples: the grid of step 1 / 8 and the centroid of every output triangle
CHUNK = 1 << 13  # triangles per batch when measuring (46 samples, 7 points each)
_KERNELS: dict = {}
ARGS = (ctypes.c_void_p,) * 2 + (ctypes.c_long, ctypes.c_void_p, ctypes.c_long) + (ctypes.c_void_p,) * 10


def check_bound(value, option: str = "--decimate") -> float:
    """The error bound E: a positive finite length."""
    try:
        e = float(value)
    except (TypeError, ValueError):
        raise error(f"{option} {value!r}: the error bound must be a number (a length in the box's units)") from None
    if not (math.isfinite(e) and e > 0):
        raise error(f"{option} {e:g}: the error bound must be a positive length (in the box's units)")
    return e


def _field_source(sampler) -> tuple[str, bytes]:
    """The entry's field in double (as Sampler.points evaluates it) as ``dq_field``, and its params."""
    from ..backends import runners
    from ..backends.emitter import Options, default_prefix, emit

    program = sampler.program
    if program is None:
        raise AssertionError("decimation needs the program (on the client)")
    runners.c_compiler()  # a clear error when there is none
    prefix = default_prefix(sampler.entry)
    header = emit(program, sampler.entry, Options("c", double=True, math="precise", prefix=prefix))
    src = runners._c_wrapper(header, prefix, True, "sdf_points")
    src += ("\nstatic void dq_field(const double *pts, double *out, long n, const void *params) "
            "{ sdf_points(pts, out, n, params); }\n")
    struct = runners.flat_params(program, program.param_values(sampler.params), np.float64).tobytes()
    return src, struct


def _kernel(source: str):
    """sdf_decimate compiled with the samplers' flags (sampler.C_GRID_FLAGS), once per process."""
    from . import sampler as sampler_module

    flags = sampler_module.C_GRID_FLAGS
    key = (hashlib.sha256(source.encode()).hexdigest(), flags)
    fn = _KERNELS.get(key)
    if fn is None:
        from ..backends.runners import compile_c_source

        fn = compile_c_source(source, flags).sdf_decimate
        fn.argtypes = list(ARGS)
        fn.restype = None
        _KERNELS[key] = fn
    return fn


def plane_mask(lat, verts: np.ndarray) -> np.ndarray:
    """The box planes each vertex lies on (to PLANE h): bit 2a the low plane of axis a, 2a + 1 the high."""
    lo, hi = np.array(lat.box[:3]), np.array(lat.box[3:])
    tol = PLANE * lat.h
    bits = np.zeros(len(verts), np.uint8)
    for a in range(3):
        bits |= (np.abs(verts[:, a] - lo[a]) <= tol).astype(np.uint8) << (2 * a)
        bits |= (np.abs(verts[:, a] - hi[a]) <= tol).astype(np.uint8) << (2 * a + 1)
    return bits


def vertex_gradients(sampler, lat, verts: np.ndarray):
    """Each vertex's unit gradient of f (central differences) and f / |grad f|; 0 where f has no gradient."""
    d = 1e-5 * lat.h
    n = len(verts)
    normal, sigma = np.zeros((n, 3)), np.zeros(n)
    for s in range(0, n, 1 << 18):
        q = verts[s:s + (1 << 18)]
        v = sampler.points(np.concatenate([q] + [q + d * e for e in np.eye(3)] + [q - d * e for e in np.eye(3)]))
        m = len(q)
        g = ((v[m:4 * m] - v[4 * m:]).reshape(3, m) / (2 * d)).T
        length = np.linalg.norm(g, axis=1)
        ok = np.isfinite(length) & (length > 0)
        normal[s:s + m][ok] = g[ok] / length[ok, None]
        sigma[s:s + m][ok] = v[:m][ok] / length[ok]
    return normal, sigma


def decimate(sampler, lat, verts: np.ndarray, faces: np.ndarray, bound: float, passes: int = PASSES):
    """The mesh (verts, faces) of ``sampler``'s entry on ``lat`` (mesh.mesh's), decimated within
    ``bound``: (vertices (n, 3) float64, faces (m, 3) int64 in canonical order, report)."""
    bound = check_bound(bound)
    nv, nf = len(verts), len(faces)
    report = {"error_bound": bound, "triangles_before": int(nf), "vertices_before": int(nv)}
    if nf == 0:
        return verts, faces, {**report, "triangles": 0, "vertices": int(nv), "collapses": 0, "error": 0.0,
                              "surface_error": 0.0, "vertex_error": 0.0, "kept_triangles": 0, "kept_error": 0.0}
    if nv >= 2 ** 31 - 1 or nf >= 2 ** 31 - 1:
        raise error(f"--decimate: at most {2 ** 31 - 2} vertices and triangles (the mesh has {nf} triangles)")
    source, struct = _field_source(sampler)
    from .decimate_c import SOURCE

    fn = _kernel(source + SOURCE)
    p0 = np.ascontiguousarray(verts, dtype=np.float64)
    pos = p0.copy()
    tri = np.ascontiguousarray(faces, dtype=np.int32).copy()
    mask = plane_mask(lat, p0)
    normal, sigma = vertex_gradients(sampler, lat, p0)
    valive, falive = np.zeros(nv, np.uint8), np.zeros(nf, np.uint8)
    assign = np.zeros(nv, np.int32)
    cfg = np.array([bound, bound * SAMPLE_BOUND, lat.h, float(sampler.level), *lat.box, float(passes), float(GRID)], np.float64)
    params = np.frombuffer(struct, dtype=np.float64).copy()
    counts, stats = np.zeros(12, np.int64), np.zeros(2, np.float64)
    fn(pos.ctypes.data, p0.ctypes.data, nv, tri.ctypes.data, nf, mask.ctypes.data, normal.ctypes.data,
       sigma.ctypes.data, valive.ctypes.data,
       falive.ctypes.data, assign.ctypes.data, cfg.ctypes.data, params.ctypes.data, counts.ctypes.data,
       stats.ctypes.data)
    if counts[0]:
        raise error("--decimate: out of memory")
    if np.any(assign == -2):
        raise AssertionError("an input vertex is assigned to no face")
    keep = np.flatnonzero(valive)
    index = np.full(nv, -1, np.int64)
    index[keep] = np.arange(len(keep))
    live = np.flatnonzero(falive)
    out_v = pos[keep]
    order = np.full(nf, -1, np.int64)
    order[live] = np.arange(len(live))
    new_tri = index[tri[live].astype(np.int64)]
    if np.any(new_tri < 0):
        raise AssertionError("a face refers to a removed vertex")
    # canonical order (as mesh_stream.canonical): each face rotated to start at its smallest vertex, sorted
    rot = new_tri[np.arange(len(new_tri))[:, None], (np.argmin(new_tri, axis=1)[:, None] + np.arange(3)) % 3]
    perm = np.argsort(rot[:, 0] * len(keep) + rot[:, 1], kind="stable")
    out_f = rot[perm]
    row = np.empty(len(perm), np.int64)
    row[perm] = np.arange(len(perm))
    owner = np.full(nv, -1, np.int64)  # each input vertex's output face; -1: an output vertex in place
    on_face = assign >= 0
    owner[on_face] = row[order[assign[on_face]]]
    if np.any(order[assign[on_face]] < 0) or np.any(index[~on_face] < 0):
        raise AssertionError("an input vertex is assigned to a removed face")
    in_place = assign[keep] == -1  # output vertices still at their input positions
    kept = in_place[out_f].all(axis=1)  # input triangles no collapse touched (the mesher's own error)
    surface = measure_surface(sampler, lat, out_v, out_f[~kept], MEASURE_GRID)
    vertex = measure_vertices(p0, out_v, out_f, owner)
    report.update(triangles=int(len(out_f)), vertices=int(len(keep)), collapses=int(counts[1]),
                  error=max(surface, vertex), surface_error=surface, vertex_error=vertex,
                  kept_triangles=int(kept.sum()),
                  kept_error=measure_surface(sampler, lat, out_v, out_f[kept], MEASURE_GRID))
    report["rejected"] = {"topology": int(counts[4]), "projection": int(counts[5]), "shape": int(counts[6]),
                          "vertices": int(counts[7]), "field": int(counts[8] + counts[9]),
                          "orientation": int(counts[10]), "crease": int(counts[11])}
    return out_v, out_f, report


def sample_points(tri: np.ndarray, grid: int = GRID) -> np.ndarray:
    """(m, s, 3): every triangle's barycentric grid of step 1 / grid (corners included) and centroid."""
    w = [(i, j, grid - i - j) for i in range(grid + 1) for j in range(grid + 1 - i)]
    b = np.array(w + [(grid / 3,) * 3], np.float64) / grid
    return np.einsum("sk,mkd->msd", b, tri)


def first_order_distance(sampler, lat, pts: np.ndarray) -> np.ndarray:
    """The first-order distance to the surface of F = max(f, box) (mesh.field_at) at (n, 3)
    points: inside the solid and the box, the smaller of the structure's |f| / |grad f| (central
    differences, f by Sampler.points in float64) and the box's -box (the box's term is a
    distance); outside, the larger of their positive parts."""
    lo, hi = np.array(lat.box[:3]), np.array(lat.box[3:])
    box = np.max(np.maximum(lo - pts, pts - hi), axis=1)
    d = 1e-5 * lat.h
    v = sampler.points(np.concatenate([pts] + [pts + d * e for e in np.eye(3)] + [pts - d * e for e in np.eye(3)]))
    f = v[:len(pts)]
    g = (v[len(pts):4 * len(pts)] - v[4 * len(pts):]).reshape(3, len(pts)) / (2 * d)
    with np.errstate(divide="ignore", invalid="ignore"):
        df = np.where(f == 0, 0.0, np.abs(f) / np.sqrt((g * g).sum(axis=0)))
    inside = (f <= 0) & (box <= 0)
    return np.where(inside, np.minimum(df, -box), np.maximum(np.where(f > 0, df, 0.0), np.maximum(box, 0.0)))


def measure_surface(sampler, lat, verts: np.ndarray, faces: np.ndarray, grid: int = GRID) -> float:
    """The largest first-order distance at the samples of every triangle (sample_points)."""
    worst = 0.0
    for s in range(0, len(faces), CHUNK):
        pts = sample_points(verts[faces[s:s + CHUNK]], grid).reshape(-1, 3)
        worst = max(worst, float(np.max(first_order_distance(sampler, lat, pts))))
    return worst


def measure_vertices(p0: np.ndarray, verts: np.ndarray, faces: np.ndarray, owner: np.ndarray) -> float:
    """The largest distance from an input vertex to its output face (0 for those kept in place)."""
    on = np.flatnonzero(owner >= 0)
    worst = 0.0
    for s in range(0, len(on), 1 << 18):
        sel = on[s:s + (1 << 18)]
        t = verts[faces[owner[sel]]]
        worst = max(worst, float(np.sqrt(np.max(point_triangle_dist2(p0[sel], t[:, 0], t[:, 1], t[:, 2])))))
    return worst


def point_triangle_dist2(p, a, b, c) -> np.ndarray:
    """Squared distances from points p (n, 3) to triangles (a, b, c) (n, 3 each): the closest point
    by its Voronoi region (Ericson, Real-Time Collision Detection 5.1.5), vectorized."""
    ab, ac, ap, bp, cp = b - a, c - a, p - a, p - b, p - c

    def dot(x, y):
        return np.einsum("ij,ij->i", x, y)

    d1, d2, d3, d4, d5, d6 = dot(ab, ap), dot(ac, ap), dot(ab, bp), dot(ac, bp), dot(ab, cp), dot(ac, cp)
    va, vb, vc = d3 * d6 - d5 * d4, d5 * d2 - d1 * d6, d1 * d4 - d3 * d2
    with np.errstate(divide="ignore", invalid="ignore"):
        den = va + vb + vc
        v_in, w_in = vb / den, vc / den
        t_ab = d1 / (d1 - d3)
        t_ac = d2 / (d2 - d6)
        t_bc = (d4 - d3) / ((d4 - d3) + (d5 - d6))
    q = a + ab * v_in[:, None] + ac * w_in[:, None]  # inside the face
    cases = [
        (d1 <= 0) & (d2 <= 0), (d3 >= 0) & (d4 <= d3), (vc <= 0) & (d1 >= 0) & (d3 <= 0),
        (d6 >= 0) & (d5 <= d6), (vb <= 0) & (d2 >= 0) & (d6 <= 0), (va <= 0) & (d4 - d3 >= 0) & (d5 - d6 >= 0)]
    points = [a, b, a + ab * t_ab[:, None], c, a + ac * t_ac[:, None], b + (c - b) * t_bc[:, None]]
    for case, point in zip(reversed(cases), reversed(points)):  # the first case that holds wins
        q = np.where(case[:, None], point, q)
    r = p - q
    return np.einsum("ij,ij->i", r, r)
