"""Marching cubes in C, with a case table built here from one rule per cube face.

The table is not a copy of a published one: it is derived, for each of the 256 sign patterns
of a cube's corners and each way of resolving its ambiguous faces, from the segments the
surface draws on each face. A face with two crossing edges has one segment between them; a face
with four (diagonal corners inside) is resolved by the bilinear interpolant's value at its
saddle (the asymptotic decider), computed from the face's four values alone, in the same
order from both cubes that share the face. So two cubes always draw the same segments on their
shared face and the surface has no cracks. Each segment is oriented with the inside corners on
its left as seen from outside the cube; the segments chain into loops, each loop is a disk
triangulated inside the cube (the shortest triangulation that never joins two vertices of a
cube's lower face by a chord, so that no chord is shared with the neighbouring cube; in the 12
of 656 tilings where none exists, a vertex inside the cube is added, key axis 3). The result is a closed, oriented 2-manifold for any field. Values ``<= 0`` are
inside.

Written in C rather than taken from scikit-image because a dense sheet (gyroid_3d at 512^3)
spent most of its meshing time in scikit-image's marching cubes and in matching its vertices
back to lattice edges; this one names each vertex by its lattice edge directly
(bench/README.md has the figures).
"""

from __future__ import annotations

import ctypes
import functools
import threading

import numpy as np

CORNERS = [(c & 1, (c >> 1) & 1, (c >> 2) & 1) for c in range(8)]  # corner c's offset (x, y, z)
EDGES = [(a, b) for a in range(3) for b in range(8) if not (b >> a) & 1]  # (axis, lower corner)
FACES = [(a, s) for a in range(3) for s in range(2)]  # (normal axis, side): face 2a+s
CENTRE = 12  # the vertex id of a vertex inside the cube
MAX_TRIANGLES = 10  # per cube, in any tiling (checked when the table is built)
MAX_ROW = 4096  # nodes along x in one call (blocks are 65)


def _ends(e):
    return _ENDS[e]


_ENDS = [(b, b | (1 << a)) for a, b in EDGES]


def _face_corners(f):
    """Face f's corners in the order (0,0), (1,0), (0,1), (1,1) of its two axes u < v."""
    a, s = FACES[f]
    u, v = [x for x in range(3) if x != a]
    return [(s << a) | (bu << u) | (bv << v) for bv in range(2) for bu in range(2)]


def _face_edges(f):
    return _FACE_EDGES[f]


def _mid2(e):
    """Twice the midpoint of edge e: integers."""
    return _MID2[e]


_FACE_EDGES = [[e for e in range(12) if set(_ENDS[e]) <= set(_face_corners(f))] for f in range(6)]
_MID2 = [tuple(CORNERS[p][i] + CORNERS[q][i] for i in range(3)) for p, q in _ENDS]
_WEIGHT = [[sum((_MID2[a][i] - _MID2[b][i]) ** 2 for i in range(3)) for b in range(12)] for a in range(12)]


def _ambiguous(case, f):
    ins = [(case >> c) & 1 for c in _face_corners(f)]
    return ins[0] == ins[3] and ins[1] == ins[2] and ins[0] != ins[1]


def _segments(case, f, centre_inside):
    """The oriented segments (edge, edge) on face f: inside corners on the left seen from outside."""
    a, s = FACES[f]
    normal = [0, 0, 0]
    normal[a] = 1 if s else -1
    cs = _face_corners(f)
    ins = {c: (case >> c) & 1 for c in cs}
    cross = [e for e in _face_edges(f) if ins[_ends(e)[0]] != ins[_ends(e)[1]]]
    if not cross:
        return []
    if len(cross) == 2:
        pairs = [tuple(cross)]
    else:  # cut off the two corners that the centre does not connect
        pairs = [tuple(e for e in cross if c in _ends(e)) for c in cs if ins[c] != centre_inside]
    out = []
    for e1, e2 in pairs:
        m1, m2 = _mid2(e1), _mid2(e2)
        d = [m2[i] - m1[i] for i in range(3)]

        def left(c, m1=m1, d=d):  # normal . (d x (2 corner - m1)) > 0, in integers
            w = [2 * CORNERS[c][i] - m1[i] for i in range(3)]
            cross3 = (d[1] * w[2] - d[2] * w[1], d[2] * w[0] - d[0] * w[2], d[0] * w[1] - d[1] * w[0])
            return sum(normal[i] * cross3[i] for i in range(3)) > 0

        common = set(_ends(e1)) & set(_ends(e2))
        ok = left(next(iter(common))) == bool(ins[next(iter(common))]) if common else all(left(c) for c in cs if ins[c])
        out.append((e1, e2) if ok else (e2, e1))
    return out


_LOW_FACE_EDGES = [frozenset(_face_edges(f)) for f in range(6) if FACES[f][1] == 0]


def _chord_ok(e1, e2):
    """A chord may not lie in a lower face: the neighbour across it could draw the same chord."""
    return not any(e1 in fe and e2 in fe for fe in _LOW_FACE_EDGES)


def _weight(e1, e2):
    return _WEIGHT[e1][e2]  # 4 |mid1 - mid2|^2: an integer


def _triangulate(loop):
    """A minimum-length triangulation of the loop under the two rules (module docstring), or None."""
    n = len(loop)
    inf = 1 << 30

    def chord(i, j):
        return (j - i) % n in (1, n - 1) or _chord_ok(loop[i], loop[j])

    cost, choice = {}, {}
    for span in range(1, n):
        for i in range(n - span):
            j = i + span
            if span == 1:
                cost[i, j] = 0
                continue
            best, pick = inf, None
            for k in range(i + 1, j):
                if cost[i, k] >= inf or cost[k, j] >= inf or not (chord(i, k) and chord(k, j)):
                    continue
                c = cost[i, k] + cost[k, j] + (_weight(loop[i], loop[k]) if k - i > 1 else 0) + \
                    (_weight(loop[k], loop[j]) if j - k > 1 else 0)
                if c < best:
                    best, pick = c, k
            cost[i, j], choice[i, j] = best, pick
    if cost[0, n - 1] >= inf:
        return None
    out = []

    def emit(i, j):
        if j - i >= 2:
            k = choice[i, j]
            out.append((loop[i], loop[k], loop[j]))
            emit(i, k)
            emit(k, j)

    emit(0, n - 1)
    return out


def _tiling(case, decisions):
    nxt = {}
    for f in range(6):
        for e1, e2 in _segments(case, f, decisions.get(f, 0)):
            assert e1 not in nxt
            nxt[e1] = e2
    assert set(nxt) == set(nxt.values())
    seen, tris = set(), []
    for e in sorted(nxt):
        if e in seen:
            continue
        loop = [e]
        seen.add(e)
        while nxt[loop[-1]] != e:
            loop.append(nxt[loop[-1]])
            seen.add(loop[-1])
        t = _triangulate(loop)
        if t is None:
            t = [(CENTRE, loop[i], loop[(i + 1) % len(loop)]) for i in range(len(loop))]
        tris += t
    # the loops run with the inside on their left: that winding faces the inside; reverse it
    return [(a, c, b) for a, b, c in tris]


_TABLE_LOCK = threading.Lock()


def table():
    """(ambiguous-face masks (256,), entry offsets (256,), entries (n, 1 + 3 * MAX_TRIANGLES)),
    built once per process (block threads may ask at once)."""
    with _TABLE_LOCK:
        return _table()


@functools.lru_cache(maxsize=1)
def _table():
    """(ambiguous-face masks (256,), entry offsets (256,), entries (n, 1 + 3 * MAX_TRIANGLES))."""
    amb = np.zeros(256, np.uint8)
    offset = np.zeros(256, np.int32)
    rows = []
    for case in range(256):
        faces = [f for f in range(6) if _ambiguous(case, f)]
        amb[case] = sum(1 << f for f in faces)
        offset[case] = len(rows)
        for bits in range(1 << len(faces)):
            tris = _tiling(case, {f: (bits >> i) & 1 for i, f in enumerate(faces)})
            assert len(tris) <= MAX_TRIANGLES
            row = np.full(1 + 3 * MAX_TRIANGLES, -1, np.int8)
            row[0] = len(tris)
            row[1:1 + 3 * len(tris)] = np.array(tris, np.int8).ravel() if tris else []
            rows.append(row)
    return amb, offset, np.stack(rows)


@functools.lru_cache(maxsize=1)
def _centres():
    """Whether each tiling has a vertex inside its cube."""
    ent = table()[2]
    return np.array([CENTRE in r[1:1 + 3 * r[0]] for r in ent], np.uint8)


def _c_tables():
    cx = ", ".join(str(c[0]) for c in CORNERS)
    cy = ", ".join(str(c[1]) for c in CORNERS)
    cz = ", ".join(str(c[2]) for c in CORNERS)
    ea = ", ".join(str(a) for a, _ in EDGES)
    eb = ", ".join(str(b) for _, b in EDGES)
    fc = ", ".join(str(c) for f in range(6) for c in _face_corners(f))
    return (f"static const int CX[8] = {{{cx}}}, CY[8] = {{{cy}}}, CZ[8] = {{{cz}}};\n"
            f"static const int EA[12] = {{{ea}}}, EB[12] = {{{eb}}};\n"
            f"static const int FC[24] = {{{fc}}};\n")


SOURCE = r"""
#include <stddef.h>
%(tables)s
#define ROW %(row)d
#define MAX_ROW %(max_row)d

/* the tiling of the cube at node n with corner signs mask: its case, and which way each
   ambiguous face goes, decided from that face's four values */
static int tiling(const double *f, long nx, long ny, long n, unsigned mask, const int *off,
                  const unsigned char *amb) {
    int q, bit = 0, idx = off[mask];
    if (!amb[mask]) return idx;
    for (q = 0; q < 6; q++) {
        if (amb[mask] >> q & 1u) {
            double v[4];
            int c;
            for (c = 0; c < 4; c++) {
                int corner = FC[4 * q + c];
                v[c] = f[n + CX[corner] + CY[corner] * nx + CZ[corner] * nx * ny];
            }
            {
                double num = v[0] * v[3] - v[1] * v[2], den = v[0] + v[3] - v[1] - v[2];
                int centre_inside = den < 0.0 ? num >= 0.0 : num <= 0.0;
                idx += centre_inside << bit;
            }
            bit++;
        }
    }
    return idx;
}

/* Pass 1 (node == NULL): note at each node which vertices it has (slots: bits 0-2 its edges
   along x, y, z that cross, bit 3 one inside its cube where the tiling has one), the number of its
   first (first: vertices are numbered in key order, node by node, z-major), its cube's tiling (tile,
   -1 for no triangles), and count: counts = {vertices, triangles}. Pass 2: write each vertex's
   node (x, y, z), axis and its edge's end values, and the triangles as vertex numbers with the
   node of their cube, cube by cube. */
void sdf_mc(const double *f, long nx, long ny, long nz, const signed char *ent, const int *off,
            const unsigned char *amb, const unsigned char *centre, int *first, unsigned char *slots, short *tile, long *counts,
            long *node, long *axis, double *lo, double *hi, long *tri, long *cube) {
    long i, j, k, nv = 0, nt = 0;
    const long step[3] = {1, nx, nx * ny};
    if (!node) {
        unsigned char *sg = slots;  /* first the signs, then (row by row, behind) the slots */
        unsigned char mask[MAX_ROW];
        for (i = 0; i < nx * ny * nz; i++) sg[i] = f[i] <= 0.0;
        for (k = 0; k < nz; k++)
            for (j = 0; j < ny; j++) {
                long n0 = (k * ny + j) * nx;
                const unsigned char *r00 = sg + n0, *r10 = r00 + nx, *r01 = r00 + step[2], *r11 = r01 + nx;
                int cubes = j + 1 < ny && k + 1 < nz;
                unsigned char ex[MAX_ROW], ey[MAX_ROW], ez[MAX_ROW];
                for (i = 0; i < nx; i++) {
                    ex[i] = i + 1 < nx ? r00[i] ^ r00[i + 1] : 0;
                    ey[i] = j + 1 < ny ? r00[i] ^ r10[i] : 0;
                    ez[i] = k + 1 < nz ? r00[i] ^ r01[i] : 0;
                }
                if (cubes)
                    for (i = 0; i + 1 < nx; i++)
                        mask[i] = (unsigned char)(r00[i] | r00[i + 1] << 1 | r10[i] << 2 | r10[i + 1] << 3 |
                                                  r01[i] << 4 | r01[i + 1] << 5 | r11[i] << 6 | r11[i + 1] << 7);
                for (i = 0; i < nx; i++) {
                    long n = n0 + i;
                    unsigned bits = ex[i] | ey[i] << 1 | ez[i] << 2;
                    tile[n] = -1;
                    if (cubes && i + 1 < nx && mask[i] != 0 && mask[i] != 255) {
                        int id = tiling(f, nx, ny, n, mask[i], off, amb);
                        const signed char *e = ent + (long)id * ROW;
                        tile[n] = (short)id;
                        nt += e[0];
                        if (centre[id]) bits |= 8u;
                    }
                    slots[n] = (unsigned char)bits;  /* row n0 of the signs is no longer read */
                    first[n] = (int)nv;
                    nv += (bits & 1u) + (bits >> 1 & 1u) + (bits >> 2 & 1u) + (bits >> 3 & 1u);
                }
            }
        counts[0] = nv; counts[1] = nt;
        return;
    }
    for (k = 0; k < nz; k++)
        for (j = 0; j < ny; j++)
            for (i = 0; i < nx; i++) {
                long n = (k * ny + j) * nx + i, w = first[n];
                unsigned bits = slots[n];
                int a;
                for (a = 0; a < 4; a++) {
                    if (!(bits >> a & 1u)) continue;
                    node[3 * w] = i; node[3 * w + 1] = j; node[3 * w + 2] = k;
                    axis[w] = a;
                    lo[w] = f[n];
                    hi[w] = a < 3 ? f[n + step[a]] : f[n];
                    w++;
                }
                if (tile[n] >= 0) {
                    const signed char *e = ent + (long)tile[n] * ROW;
                    int t, s;
                    for (t = 0; t < e[0]; t++, nt++) {
                        for (s = 0; s < 3; s++) {
                            int q = e[1 + 3 * t + s], c;
                            long m;
                            unsigned below;
                            if (q == 12) {
                                m = n; a = 3;
                            } else {
                                c = EB[q];
                                m = n + CX[c] + CY[c] * step[1] + CZ[c] * step[2];
                                a = EA[q];
                            }
                            below = slots[m] & ((1u << a) - 1u);
                            tri[3 * nt + s] = first[m] + (below & 1u) + (below >> 1 & 1u) + (below >> 2 & 1u);
                        }
                        cube[nt] = n;
                    }
                }
            }
}
"""


@functools.lru_cache(maxsize=4)
def _library(flags):
    from ..backends.runners import compile_c_source

    lib = compile_c_source(SOURCE % {"tables": _c_tables(), "row": 1 + 3 * MAX_TRIANGLES, "max_row": MAX_ROW}, flags)
    fn = lib.sdf_mc
    fn.argtypes = [ctypes.c_void_p, ctypes.c_long, ctypes.c_long, ctypes.c_long] + [ctypes.c_void_p] * 14
    fn.restype = None
    return fn


def crossings(field: np.ndarray):
    """Marching cubes on a (nz, ny, nx) float64 field at level 0 (inside: f <= 0). Returns
    (node, axis, t, faces, lo, hi, cube): each vertex's lower node (x, y, z) and axis (0, 1, 2
    along x, y, z; 3 inside the cube of that node), in key order (mesh.edge_key); t along the edge
    from the two values (NaN inside a cube); the outward-wound triangles, cube by cube (z-major),
    and each one's cube as the linear index of its lower node; the values at the edge's ends."""
    from . import sampler

    f = np.ascontiguousarray(field, dtype=np.float64)
    nz, ny, nx = f.shape
    amb, offset, ent = table()
    centre = _centres()
    if nx > MAX_ROW:
        raise ValueError(f"marching cubes: {nx} nodes in a row, at most {MAX_ROW}")
    fn = _library(sampler.C_GRID_FLAGS)
    first = np.empty(f.size, np.int32)
    slots = np.empty(f.size, np.uint8)
    tile = np.empty(f.size, np.int16)
    counts = np.zeros(2, np.int64)
    args = (f.ctypes.data, nx, ny, nz, ent.ctypes.data, offset.ctypes.data, amb.ctypes.data, centre.ctypes.data,
            first.ctypes.data,
            slots.ctypes.data, tile.ctypes.data, counts.ctypes.data)
    fn(*args, None, None, None, None, None, None)
    nv, nt = (int(c) for c in counts)
    node = np.empty((nv, 3), np.int64)
    axis = np.empty(nv, np.int64)
    lo = np.empty(nv)
    hi = np.empty(nv)
    tri = np.empty((nt, 3), np.int64)
    cube = np.empty(nt, np.int64)
    fn(*args, node.ctypes.data, axis.ctypes.data, lo.ctypes.data, hi.ctypes.data, tri.ctypes.data, cube.ctypes.data)
    t = np.full(nv, np.nan)
    edge = axis != 3
    t[edge] = lo[edge] / (lo[edge] - hi[edge])
    return node, axis, t, tri, lo, hi, cube
