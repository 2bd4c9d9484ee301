"""Binary STL and PLY, written from arrays or streamed slab by slab with bounded memory.

A mesh at print resolution does not fit in memory, but its blocks come in z-slabs (the blocks
that share a z range). The merged mesh (mesh.py) orders vertices by key, z-major, and triangles
by their vertex indices, each rotated so that its smallest comes first. Every triangle of a slab
has its smallest key in that slab's own node planes (a triangle touches the cube's lower plane
or a vertical edge: none lies in a cube's top face), so sorting each slab's triangles alone and
writing the slabs in z order gives the merged mesh's order: the streamed file is byte for byte
the file written from the merged arrays (tests/test_mesh.py). A vertex's index is its rank among
all keys; keys in a slab's top plane are also in the next slab, so a slab's vertices below its
top plane are numbered when it completes and its triangles are written after the next slab is
numbered. Memory holds two slabs of the mesh and the blocks in flight.

These two formats are written here rather than by trimesh because trimesh needs the whole mesh
in memory and its STL export builds float64 copies of every triangle (about 100 bytes per
triangle more than the file); OBJ, glTF and 3MF go through trimesh from the merged arrays.
"""

from __future__ import annotations

import shutil
from pathlib import Path

import numpy as np

from .lattice import cell_blocks, make_lattice

STL_RECORD = np.dtype([("normal", "<f4", (3,)), ("v", "<f4", (3, 3)), ("attr", "<u2")])
PLY_FACE = np.dtype([("n", "u1"), ("v", "<i4", (3,))])
PLY_HEADER = 256  # bytes: the header is padded to this length with a comment line
CHUNK = 1 << 20  # triangles per write


def stl_header(count: int) -> bytes:
    return b"binary STL written by sdfc mesh".ljust(80, b" ") + np.uint32(count).tobytes()


def stl_records(tri: np.ndarray) -> bytes:
    """(m, 3, 3) triangle corners as binary STL records: float32 corners, the unit normal of the
    float32 corners (0 where the triangle has no area)."""
    v = tri.astype(np.float32)
    n = np.cross(v[:, 1] - v[:, 0], v[:, 2] - v[:, 0])
    length = np.linalg.norm(n, axis=1)
    n = np.where(length[:, None] > 0, n / np.where(length > 0, length, 1)[:, None], 0).astype(np.float32)
    rec = np.zeros(len(v), STL_RECORD)
    rec["normal"], rec["v"] = n, v
    return rec.tobytes()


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
    return stl_header(len(faces)) + b"".join(stl_records(verts[faces[s:s + CHUNK]])
                                             for s in range(0, len(faces), CHUNK))


def ply_bytes(verts: np.ndarray, faces: np.ndarray) -> bytes:
    return ply_header(len(verts), len(faces)) + verts.astype("<f4").tobytes() + ply_faces(faces)


def canonical(tri: np.ndarray, count: int) -> np.ndarray:
    """Triangles (m, 3) of vertex indices below ``count``, each rotated to start at its smallest,
    sorted. In a closed, consistently wound mesh each directed edge is in one triangle, so the
    first two indices alone order them: one sort of one int64 key."""
    shift = np.argmin(tri, axis=1)
    tri = tri[np.arange(len(tri))[:, None], (shift[:, None] + np.arange(3)) % 3]
    return tri[np.argsort(tri[:, 0].astype(np.int64) * count + tri[:, 1], kind="stable")]


class _Slab:
    """One z-slab's merged vertices (keys sorted, positions) and canonical triangles (as indices
    into keys)."""

    def __init__(self, parts):
        parts = [p for p in parts if len(p[0])]
        if not parts:
            self.keys, self.pos, self.tri = np.zeros(0, np.int64), np.zeros((0, 3)), np.zeros((0, 3), np.int64)
            return
        keys = np.concatenate([p[0] for p in parts])
        offsets = np.cumsum([0] + [len(p[0]) for p in parts[:-1]])
        self.keys, first, inverse = np.unique(keys, return_index=True, return_inverse=True)
        self.pos = np.concatenate([p[1] for p in parts])[first]
        tri = inverse[np.concatenate([p[2] + o for p, o in zip(parts, offsets)])]
        self.tri = canonical(tri, len(self.keys))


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
                        out.write(stl_records(slab.pos[slab.tri[s:s + CHUNK]]))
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
