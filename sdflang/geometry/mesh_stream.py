"""Binary STL and PLY, written from arrays or streamed slab by slab with bounded memory.

A mesh at print resolution does not fit in memory, but its blocks come in z-slabs (the blocks
that share a z range). The merged mesh (mesh.py) orders vertices by key, z-major, and triangles
by their cube, z-major; every triangle of a slab comes from one of that slab's cubes, so
ordering each slab's triangles alone and writing the slabs in z order gives the merged mesh's
order: the streamed file is byte for byte the file written from the merged arrays
(tests/test_mesh.py). A vertex's index is its rank among
all keys; keys in a slab's top plane are also in the next slab, so a slab's vertices below its
top plane are numbered when it completes and its triangles are written after the next slab is
numbered. Memory holds two slabs of the mesh and the blocks in flight.

These two formats are written here rather than by trimesh because trimesh needs the whole mesh
in memory and its STL export builds float64 copies of every triangle (about 100 bytes per
triangle more than the file); OBJ, glTF and 3MF go through trimesh from the merged arrays.
"""

from __future__ import annotations

import shutil
import sys
from pathlib import Path

import numpy as np

from .lattice import cell_blocks, check_blocks, make_lattice

STL_RECORD = np.dtype([("normal", "<f4", (3,)), ("v", "<f4", (3, 3)), ("attr", "<u2")])
PLY_FACE = np.dtype([("n", "u1"), ("v", "<i4", (3,))])
PLY_HEADER = 256  # bytes: the header is padded to this length with a comment line
CHUNK = 1 << 20  # triangles per write


def stl_header(count: int) -> bytes:
    return b"binary STL written by sdfc mesh".ljust(80, b" ") + np.uint32(count).tobytes()


STL_SOURCE = r"""
#include <math.h>
#include <string.h>
/* m binary STL records of triangles tri (m, 3) over vertices pos (n, 3): float32 corners and the
   unit normal of the float32 corners in float (0 where the triangle has no area) */
void sdf_stl(const double *pos, const long *tri, long m, unsigned char *out);
void sdf_stl(const double *pos, const long *tri, long m, unsigned char *out) {
    long t;
    for (t = 0; t < m; t++) {
        float v[9], n[3], len;
        int s, c;
        unsigned char *r = out + 50 * t;
        for (s = 0; s < 3; s++)
            for (c = 0; c < 3; c++) v[3 * s + c] = (float)pos[3 * tri[3 * t + s] + c];
        {
            float ax = v[3] - v[0], ay = v[4] - v[1], az = v[5] - v[2];
            float bx = v[6] - v[0], by = v[7] - v[1], bz = v[8] - v[2];
            n[0] = ay * bz - az * by; n[1] = az * bx - ax * bz; n[2] = ax * by - ay * bx;
        }
        len = sqrtf(n[0] * n[0] + n[1] * n[1] + n[2] * n[2]);
        for (c = 0; c < 3; c++) n[c] = len > 0.0f ? n[c] / len : 0.0f;
        memcpy(r, n, 12);
        memcpy(r + 12, v, 36);
        r[48] = 0; r[49] = 0;
    }
}
"""


def stl_records(pos: np.ndarray, tri: np.ndarray) -> memoryview:
    """Binary STL records (little-endian, as x86 and ARM store floats) of triangles ``tri`` (m, 3)
    over vertices ``pos`` (n, 3), by STL_SOURCE in C: numpy's gather and cross product cost more
    than the rest of meshing a dense sheet."""
    import ctypes

    from .sampler import _compiled_c

    fn = _compiled_c(STL_SOURCE, "sdf_stl", (ctypes.c_void_p, ctypes.c_void_p, ctypes.c_long, ctypes.c_void_p))
    p = np.ascontiguousarray(pos, dtype=np.float64)
    t = np.ascontiguousarray(tri, dtype=np.int64)
    out = np.empty(50 * len(t), np.uint8)
    if len(t):
        fn(p.ctypes.data, t.ctypes.data, len(t), out.ctypes.data)
    if sys.byteorder != "little":  # the C wrote native floats
        return memoryview(np.frombuffer(out, STL_RECORD.newbyteorder("=")).astype(STL_RECORD).view(np.uint8))
    return memoryview(out)


def ply_header(vertices: int, faces: int) -> bytes:
    lines = ["ply", "format binary_little_endian 1.0", "comment written by sdfc mesh",
             f"element vertex {vertices}", "property float x", "property float y", "property float z",
             f"element face {faces}", "property list uchar int vertex_indices"]
    body = "\n".join(lines) + "\n"
    pad = PLY_HEADER - len(body) - len("comment \nend_header\n")
    return (body + "comment " + " " * pad + "\nend_header\n").encode("ascii")


def ply_faces(faces: np.ndarray) -> bytes:
    rec = np.empty(len(faces), PLY_FACE)
    rec["n"], rec["v"] = 3, faces
    return rec.tobytes()


def stl_bytes(verts: np.ndarray, faces: np.ndarray) -> bytes:
    return stl_header(len(faces)) + b"".join(stl_records(verts, faces[s:s + CHUNK])
                                             for s in range(0, len(faces), CHUNK))


def ply_bytes(verts: np.ndarray, faces: np.ndarray) -> bytes:
    return ply_header(len(verts), len(faces)) + verts.astype("<f4").tobytes() + ply_faces(faces)


class _Slab:
    """One z-slab's merged vertices (keys sorted, positions) and triangles in cube order (as
    indices into keys)."""

    def __init__(self, parts):
        from .mesh import merge_parts

        self.keys, self.pos, self.tri = merge_parts(parts)


def stream_mesh(sampler, box, h: float, target: Path, fmt: str, block: int, client=None, progress=None,
                empty_error=None) -> dict:
    """Mesh ``box`` and write it to ``target`` (binary STL or PLY) slab by slab; the counts. A mesh
    without triangles raises ``empty_error(lattice)`` and writes nothing."""
    from .executor import run_blocks
    from .mesh import mesh_block
    from .volume import staged

    lat = make_lattice(box, h, pad=1)
    cells = cell_blocks(lat, block)
    blocks = [(lat, b) for b in cells]
    weights = [(b[0][1] - b[0][0]) * (b[1][1] - b[1][0]) * (b[2][1] - b[2][0]) for b in cells]
    slab_of = [b[2] for b in cells]
    order = sorted(set(slab_of))
    members = {z: [i for i, b in enumerate(slab_of) if b == z] for z in order}
    plane = 4 * lat.shape[0] * lat.shape[1]  # keys per node plane
    done: dict[int, object] = {}
    counts = {"vertices": 0, "triangles": 0}
    with staged(target) as tmp, open(tmp, "wb") as out:
        faces_tmp = Path(str(tmp) + ".faces") if fmt == "ply" else None
        face_file = open(faces_tmp, "wb") if faces_tmp else None
        try:
            out.write(stl_header(0) if fmt == "stl" else b"\0" * PLY_HEADER)
            state = {"next": 0, "held": None, "prev_keys": np.zeros(0, np.int64), "prev_ranks": np.zeros(0, np.int64)}

            def finish(z) -> None:
                slab = _Slab([done.pop(i) for i in members[z]])
                top = z[1] * plane  # keys of the slab's top node plane and above: numbered with the next slab
                below = slab.keys < top
                if fmt == "stl":
                    counts["vertices"] += int(below.sum())
                    for s in range(0, len(slab.tri), CHUNK):
                        out.write(stl_records(slab.pos, slab.tri[s:s + CHUNK]))
                    counts["triangles"] += len(slab.tri)
                    return
                ranks = state["next"] + np.arange(int(below.sum()))
                out.write(slab.pos[below].astype("<f4").tobytes())
                state["next"] += len(ranks)
                counts["vertices"] += len(ranks)
                keys = np.concatenate([state["prev_keys"], slab.keys[below]])
                allranks = np.concatenate([state["prev_ranks"], ranks])
                if state["held"] is not None:
                    _write_faces(face_file, state["held"], keys, allranks)
                    counts["triangles"] += len(state["held"])
                state["held"] = slab.keys[slab.tri]
                state["prev_keys"], state["prev_ranks"] = slab.keys[below], ranks

            pending = list(order)
            for i, part in run_blocks(mesh_block, sampler, blocks, client, progress, weights):
                done[i] = part
                while pending and all(j in done for j in members[pending[0]]):
                    finish(pending.pop(0))
            if counts["triangles"] == 0 and (state["held"] is None or len(state["held"]) == 0):
                raise (empty_error or (lambda _: ValueError("the mesh has no triangles")))(lat)
            if fmt == "ply":
                if state["held"] is not None:
                    _write_faces(face_file, state["held"], state["prev_keys"], state["prev_ranks"])
                    counts["triangles"] += len(state["held"])
                face_file.close()
                with open(faces_tmp, "rb") as src:
                    shutil.copyfileobj(src, out, 16 << 20)
                out.seek(0)
                out.write(ply_header(counts["vertices"], counts["triangles"]))
            else:
                out.seek(0)
                out.write(stl_header(counts["triangles"]))
        finally:
            if face_file is not None:
                face_file.close()
                faces_tmp.unlink(missing_ok=True)
    return {**counts, "lattice": lat}


def _write_faces(fh, tri_keys: np.ndarray, keys: np.ndarray, ranks: np.ndarray) -> None:
    for s in range(0, len(tri_keys), CHUNK):
        part = tri_keys[s:s + CHUNK]
        idx = np.searchsorted(keys, part)
        if idx.size and (idx.max() >= len(keys) or not np.array_equal(keys[idx], part)):
            raise AssertionError("a triangle refers to a vertex of no slab")
        fh.write(ply_faces(ranks[idx].astype(np.int32)))


# --- room on the disk, before writing ----------------------------------------------------------
COARSE = 128  # cells along the box's longest side of the mesh that estimates a large mesh's size
WORST = 10  # triangles per cube, at most (marching.MAX_TRIANGLES)


def file_bytes(fmt: str, triangles: float) -> float:
    """About how many bytes a mesh of this many triangles takes on disk while it is written (a
    closed mesh of marching cubes has about half as many vertices as triangles)."""
    v = triangles / 2
    return {"stl": 84 + 50 * triangles,
            "ply": PLY_HEADER + 12 * v + 2 * 13 * triangles,  # the faces' temp file, then the file
            "obj": 40 * v + 26 * triangles,
            "glb": 12 * v + 12 * triangles,
            "3mf": 30 * v + 25 * triangles}[fmt]


def check_room(make_sampler, box, h: float, target: Path, fmt: str, block: int) -> None:
    """Refuse a mesh that its filesystem cannot hold, before writing. The check costs nothing
    while the worst case (WORST triangles in every cube) fits; otherwise the mesh at a voxel of
    about 1/COARSE of the box gives the estimate, its triangle count scaled by the square of the
    ratio of the voxels (triangles grow as the area over h^2)."""
    from .mesh import mesh
    from .volume import check_space

    lat = make_lattice(box, h, pad=1)
    check_blocks([n - 1 for n in lat.shape], block)  # before the coarse mesh: the job's blocks must be listable
    directory = target.parent if str(target.parent) else Path(".")
    free = shutil.disk_usage(directory).free
    if file_bytes(fmt, WORST * lat.count) <= free:
        return
    coarse_h = max(h, max(box[a + 3] - box[a] for a in range(3)) / COARSE)
    coarse, _, faces = mesh(make_sampler(), box, coarse_h, block)
    estimate = len(faces) * (coarse.h / lat.h) ** 2
    check_space(directory, int(file_bytes(fmt, estimate)), target,
                f" (about {estimate:.3g} triangles, from {len(faces)} at voxel {coarse.h:.3g})")
