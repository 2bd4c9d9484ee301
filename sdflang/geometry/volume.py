"""Volumes out: the sampled field, or its occupancy, on the lattice of voxel centres, written block
by block as .npy, OME-Zarr (.zarr), VTK ImageData (.vti) or TIFF (.tif) (spec/geometry.md,
"Volumes").

Blocks run through ``executor.run_blocks`` (in this process or on a Dask cluster); the writer
stays here and writes each block as it arrives, so memory holds a few blocks at any size.
.npy, .vti and .tif are written to a temp file beside the target and renamed over it when
complete: an error or Ctrl-C leaves no half file. A .zarr store is written in place, chunk by
chunk, with a log of the chunks that are complete (``sdfc-done.txt``), so a re-run with the same
arguments goes on where the last one stopped.
"""

from __future__ import annotations

import hashlib
import io
import json
import math
import os
import shutil
import struct
import tempfile
import time
from collections.abc import Callable, Iterable
from contextlib import contextmanager
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from ..diagnostics import error
from ..tables import VOLUME_DTYPES as DTYPES
from ..tables import VOLUME_FORMATS as FORMATS
from ..tables import VOLUME_KINDS as KINDS
from . import executor
from .lattice import Lattice, block_count, check_blocks, check_box, make_lattice, node_blocks, voxel_edge
from .options import Job
from .proofs import occupancy

# VTK has no half floats, and neither OME-TIFF nor ImageJ reads them
FORMAT_DTYPES = {"npy": DTYPES, "zarr": DTYPES, "vti": ("float32", "uint8"), "tif": ("float32", "uint8")}
VTK_TYPES = {"float32": "Float32", "uint8": "UInt8"}
# length units: the OME-NGFF name, its OME-TIFF symbol, and metres per unit
UNITS = {"nanometer": ("nm", 1e-9), "micrometer": ("µm", 1e-6), "millimeter": ("mm", 1e-3),
         "centimeter": ("cm", 1e-2), "meter": ("m", 1.0), "inch": ("in", 0.0254)}
PYRAMID = {"sdf": "mean", "occupancy": "max"}
SLAB_BYTES = 64 << 20  # the float32 samples of one slab block of a file format
TIF_BUFFER = 512 << 20  # slabs that may wait for the one before them (tif pages go in order)
BIGTIFF_AT = 2 << 30
TOP_LEVEL = 64  # the automatic pyramid stops at a level whose longest side is at most this
DONE_LOG = "sdfc-done.txt"


@dataclass(frozen=True)
class Plan:
    """What one voxelization writes: the lattice, the values and their type, the chunking."""

    lat: Lattice
    kind: str
    dtype: str
    chunk: int
    levels: int
    unit: str
    fmt: str

    @property
    def itemsize(self) -> int:
        return np.dtype(self.dtype).itemsize

    @property
    def zyx(self) -> tuple[int, int, int]:
        nx, ny, nz = self.lat.shape
        return nz, ny, nx

    def level_shape(self, level: int) -> tuple[int, int, int]:
        f = 1 << level
        return tuple(-(-n // f) for n in self.zyx)

    def level_chunks(self, level: int) -> tuple[int, int, int]:
        """Level l's chunk edge is chunk / 2^l, so that each level-0 chunk fills whole chunks of the
        levels below it, down to an edge of 32 (smaller chunks would cost viewers more than the
        partial writes they save)."""
        edge = max(self.chunk >> level, min(self.chunk, 32))
        return tuple(min(edge, n) for n in self.level_shape(level))

    @property
    def nbytes(self) -> int:
        """The uncompressed bytes of every level."""
        return sum(math.prod(self.level_shape(level)) for level in range(self.levels + 1)) * self.itemsize


# --- checking the request ------------------------------------------------------------------------
def volume_format(out) -> str:
    suffix = Path(str(out).rstrip("/")).suffix.lower()
    if suffix not in FORMATS:
        raise error(f"-o '{out}': unknown volume format '{suffix or '(none)'}'; the name must end in "
                    + ", ".join(FORMATS))
    return FORMATS[suffix]


def check_kind(kind: str, dtype: str | None, fmt: str) -> str:
    """The dtype (default: float32 for sdf, uint8 for occupancy), checked against the kind and format."""
    if kind not in KINDS:
        raise error(f"--kind '{kind}': choose one of {', '.join(KINDS)}")
    dtype = dtype or ("uint8" if kind == "occupancy" else "float32")
    if dtype not in DTYPES:
        raise error(f"--dtype '{dtype}': choose one of {', '.join(DTYPES)}")
    if dtype == "uint8" and kind == "sdf":
        raise error("--dtype uint8 holds an occupancy (0 or 1), not distances: give --kind occupancy, "
                    "or --dtype float32 or float16 for the field")
    if dtype not in FORMAT_DTYPES[fmt]:
        raise error(f"--dtype {dtype}: .{fmt} files cannot hold it (they take {', '.join(FORMAT_DTYPES[fmt])}); "
                    "write .npy or .zarr for float16")
    return dtype


def check_unit(unit: str) -> str:
    if unit not in UNITS:
        raise error(f"--unit '{unit}': choose one of {', '.join(UNITS)}")
    return unit


def check_chunk(chunk: int) -> int:
    if not 4 <= int(chunk) <= 1024:
        raise error(f"--block {chunk}: must be from 4 to 1024")
    return int(chunk)


def pyramid_levels(shape, chunk: int, levels: int | None) -> int:
    """The number of 2x downsamples below level 0: given, or automatic (halve while the longest
    side exceeds TOP_LEVEL). Each is computed from whole chunks, so 2^levels must divide the chunk."""
    most = (chunk & -chunk).bit_length() - 1  # the power of two in the chunk edge
    if levels is None:
        levels, longest = 0, max(shape)
        while levels < most and -(-longest // (1 << levels)) > TOP_LEVEL:
            levels += 1
        return levels
    if levels < 0:
        raise error(f"--pyramid {levels}: must be 0 or more")
    if levels > most:
        raise error(f"--pyramid {levels}: each level is a downsample of whole chunks, so 2^{levels} must divide "
                    f"--block {chunk} (at most {most} levels with it)")
    return int(levels)


def make_plan(job: Job, fmt: str, kind: str = "sdf", dtype: str | None = None, chunk: int = 128,
              levels: int | None = None, unit: str = "millimeter") -> Plan:
    dtype = check_kind(kind, dtype, fmt)
    chunk = check_chunk(chunk)
    lat = make_lattice(job.box, job.h)
    nlevels = pyramid_levels(lat.shape, chunk, levels) if fmt == "zarr" else 0
    if fmt != "zarr" and levels:
        raise error(f"--pyramid: only .zarr stores hold a pyramid, not .{fmt} files")
    return Plan(lat, kind, dtype, chunk, nlevels, check_unit(unit), fmt)


def _size(n: float) -> str:
    for unit in ("bytes", "KiB", "MiB", "GiB", "TiB"):
        if n < 1024 or unit == "TiB":
            return f"{n:.0f} {unit}" if unit == "bytes" else f"{n:.1f} {unit}"
        n /= 1024
    raise AssertionError


def check_space(directory: Path, need: int, out, note: str = "") -> None:
    """Refuse, before writing, what the filesystem of ``directory`` cannot hold."""
    free = shutil.disk_usage(directory).free
    if need > free:
        raise error(f"-o '{out}': needs about {_size(need)}{note} but its filesystem has {_size(free)} free")


# --- the blocks (module-level: they run on Dask workers too) -------------------------------------
def convert(v: np.ndarray, kind: str, dtype: str) -> np.ndarray:
    """Samples as stored: the field in dtype, or 1 where f <= 0 (NaN is not solid)."""
    if kind == "occupancy":
        return (v <= 0).astype(dtype)
    with np.errstate(over="ignore"):  # float16 holds |f| < 65520; beyond is inf
        return v.astype(dtype, copy=False)


def pyramid(base: np.ndarray, kind: str, levels: int) -> list[np.ndarray]:
    """Level 0 (the float32 samples, or the occupancy as bool) and ``levels`` 2x downsamples
    (downsample.py: the mean of each 2x2x2 group for a field, the max for an occupancy)."""
    from .downsample import downsample

    out = [base]
    for _ in range(levels):
        out.append(downsample(out[-1], kind))
    return out


def _slab_block(sampler, block) -> np.ndarray:
    """Rows z0..z1-1 of the whole lattice, as stored."""
    lat, z0, z1, kind, dtype = block
    nx, ny, _ = lat.shape
    if kind == "occupancy":  # the parts proven inside or outside are not sampled (proofs.py)
        return occupancy(sampler, lat, (0, 0, z0), (nx, ny, z1 - z0))[0].astype(dtype)
    return convert(sampler.grid(lat, (0, 0, z0), (nx, ny, z1 - z0)), kind, dtype)


def _zarr_block(sampler, block) -> list[np.ndarray]:
    """One level-0 chunk and its share of every pyramid level, as stored."""
    lat, start, shape, kind, dtype, levels = block
    if kind == "occupancy":
        return [a.astype(dtype) for a in pyramid(occupancy(sampler, lat, start, shape)[0], kind, levels)]
    return [convert(a, kind, dtype) for a in pyramid(sampler.grid(lat, start, shape), kind, levels)]


def slabs(plan: Plan) -> list[tuple[int, int]]:
    """Blocks of whole z rows for the file formats: contiguous in the file, at most SLAB_BYTES of
    float32 samples (and at most --block rows)."""
    nx, ny, nz = plan.lat.shape
    rows = max(1, min(plan.chunk, SLAB_BYTES // (4 * nx * ny)))
    return [(z, min(nz, z + rows)) for z in range(0, nz, rows)]


# --- files: .npy, .vti, .tif ---------------------------------------------------------------------
@contextmanager
def staged(target: Path, what: str = "-o"):
    """A temp file beside ``target``, renamed over it when the body finishes; removed on any
    error or interrupt. New files get 0666 less the umask; a replaced file keeps its mode."""
    if target.is_dir():
        raise error(f"{what} '{target}': is a directory")
    parent = target.parent
    if not parent.is_dir():
        raise error(f"{what} '{target}': directory '{parent}' does not exist")
    try:
        fd, name = tempfile.mkstemp(prefix=".sdfc-", suffix=target.suffix, dir=parent)
    except OSError as exc:
        raise error(f"{what} '{target}': cannot write there: {exc.strerror or exc}") from None
    os.close(fd)
    tmp = Path(name)
    try:
        yield tmp
        umask = os.umask(0)
        os.umask(umask)
        os.chmod(tmp, target.stat().st_mode & 0o7777 if target.exists() else 0o666 & ~umask)
        os.replace(tmp, target)
    except OSError as exc:
        tmp.unlink(missing_ok=True)
        raise error(f"{what} '{target}': cannot write: {exc.strerror or exc}") from None
    except BaseException:
        tmp.unlink(missing_ok=True)
        raise


def _pwrite(fd: int, a: np.ndarray, offset: int) -> None:
    view = memoryview(np.ascontiguousarray(a)).cast("B")
    while len(view):
        n = os.pwrite(fd, view, offset)
        view, offset = view[n:], offset + n


def npy_header(shape, dtype: str) -> bytes:
    buf = io.BytesIO()
    np.lib.format.write_array_header_1_0(buf, {"descr": np.lib.format.dtype_to_descr(np.dtype(dtype)),
                                               "fortran_order": False, "shape": tuple(shape)})
    return buf.getvalue()


def vti_header(plan: Plan, nbytes: int) -> tuple[bytes, bytes]:
    """The XML before and after the raw appended data: point data at the voxel centres."""
    lat = plan.lat
    nx, ny, nz = lat.shape
    name = plan.kind
    head = (
        '<?xml version="1.0"?>\n'
        '<VTKFile type="ImageData" version="1.0" byte_order="LittleEndian" header_type="UInt64">\n'
        f'  <ImageData WholeExtent="0 {nx - 1} 0 {ny - 1} 0 {nz - 1}" '
        f'Origin="{lat.origin[0]!r} {lat.origin[1]!r} {lat.origin[2]!r}" Spacing="{lat.h!r} {lat.h!r} {lat.h!r}">\n'
        f'    <Piece Extent="0 {nx - 1} 0 {ny - 1} 0 {nz - 1}">\n'
        f'      <PointData Scalars="{name}">\n'
        f'        <DataArray type="{VTK_TYPES[plan.dtype]}" Name="{name}" NumberOfComponents="1" '
        'format="appended" offset="0"/>\n'
        '      </PointData>\n'
        '    </Piece>\n'
        '  </ImageData>\n'
        '  <AppendedData encoding="raw">\n   _'
    ).encode() + struct.pack("<Q", nbytes)
    return head, b"\n  </AppendedData>\n</VTKFile>\n"


def _write_raw(tmp: Path, plan: Plan, head: bytes, tail: bytes, blocks, results, on_block) -> None:
    """head, the (nz, ny, nx) C-order values, tail: each slab written at its place as it arrives."""
    nx, ny, _ = plan.lat.shape
    row = nx * ny * plan.itemsize
    nbytes = math.prod(plan.zyx) * plan.itemsize
    with open(tmp, "r+b") as fh:
        fh.write(head)
        fh.seek(len(head) + nbytes)
        fh.write(tail)
        fh.flush()
        for done, (i, a) in enumerate(results, 1):
            _pwrite(fh.fileno(), a.astype(np.dtype(plan.dtype).newbyteorder("<"), copy=False),
                    len(head) + blocks[i][0] * row)
            if on_block is not None:
                on_block(i, done)


def _tif_metadata(plan: Plan) -> dict:
    symbol, metres = UNITS[plan.unit]
    h = plan.lat.h
    meta = {"axes": "ZYX"}
    for axis in "XYZ":
        meta[f"PhysicalSize{axis}"] = h
        meta[f"PhysicalSize{axis}Unit"] = symbol
    return {"metadata": meta, "resolution": (0.01 / (h * metres), 0.01 / (h * metres)), "resolutionunit": "CENTIMETER"}


def _write_tif(tmp: Path, plan: Plan, blocks, results, on_block) -> None:
    """One page per z, in order: slabs that arrive early wait for the one before them."""
    import tifffile

    def pages():
        waiting, nxt, done = {}, 0, 0
        for i, a in results:
            waiting[i] = a
            while nxt in waiting:
                yield from waiting.pop(nxt)
                done += 1
                if on_block is not None:
                    on_block(nxt, done)
                nxt += 1

    nz, ny, nx = plan.zyx
    tifffile.imwrite(tmp, data=pages(), shape=(nz, ny, nx), dtype=plan.dtype, photometric="minisblack",
                     bigtiff=plan.nbytes > BIGTIFF_AT, ome=True, software="sdfc", **_tif_metadata(plan))


def _write_file(plan: Plan, job: Job, target: Path, workers, scheduler, progress, on_block) -> dict:
    blocks = slabs(plan)
    nx, ny, _ = plan.lat.shape
    payload = [(plan.lat, z0, z1, plan.kind, plan.dtype) for z0, z1 in blocks]
    weights = [(z1 - z0) * nx * ny for z0, z1 in blocks]
    overhead = 4096 + 512 * len(weights) if plan.fmt == "tif" else 4096
    with staged(target) as tmp:
        check_space(tmp.parent, plan.nbytes + overhead, target)
        sampler = job.sampler()
        with executor.cluster(workers, scheduler) as client, \
                executor.progress_bar(plan.lat.count, f"voxelize {target.name}", progress) as bar:
            window = None
            if client is not None and plan.fmt == "tif":
                nworkers = max(1, len(client.scheduler_info().get("workers", {})))
                window = max(2, min(2 * nworkers + 2, TIF_BUFFER // max(1, weights[0] * plan.itemsize)))
            results = executor.run_blocks(_slab_block, sampler, payload, client, bar, weights, window=window)
            if plan.fmt == "tif":
                _write_tif(tmp, plan, blocks, results, on_block)
            else:
                nbytes = math.prod(plan.zyx) * plan.itemsize
                head, tail = (npy_header(plan.zyx, plan.dtype), b"") if plan.fmt == "npy" else vti_header(plan, nbytes)
                _write_raw(tmp, plan, head, tail, blocks, results, on_block)
    return {"blocks": len(blocks), "computed": len(blocks), "skipped": 0, "bytes": target.stat().st_size}


# --- OME-Zarr ------------------------------------------------------------------------------------
def job_record(plan: Plan, job: Job) -> dict:
    """What makes a store's contents: a re-run resumes a store only when this is the same."""
    from ..backends.emitter import Options, emit

    source = emit(job.program, job.entry, Options("c", math=job.math))
    lat = plan.lat
    record = {
        "field": hashlib.sha256(source.encode()).hexdigest(),
        "entry": job.entry,
        "params": {k: list(v) for k, v in job.program.param_values(job.params).items()},
        "box": list(lat.box), "voxel": lat.h, "origin": list(lat.origin), "shape": list(plan.zyx),
        "kind": plan.kind, "dtype": plan.dtype, "chunk": plan.chunk, "levels": plan.levels,
        "pyramid": PYRAMID[plan.kind], "unit": plan.unit, "backend": job.backend, "math": job.math,
        "level": job.level,
    }
    return json.loads(json.dumps(record))


def _differences(old: dict, new: dict) -> str:
    keys = [k for k in new if old.get(k) != new[k]] + [k for k in old if k not in new]
    shown = []
    for k in keys[:4]:
        a, b = old.get(k), new.get(k)
        if k == "field":
            shown.append("the field (program or entry)")
        elif isinstance(a, (int, float, str)) and isinstance(b, (int, float, str)):
            shown.append(f"{k} ({a} there, {b} now)")
        else:
            shown.append(k)
    return ", ".join(shown) + (", ..." if len(keys) > 4 else "")


def read_done(store: Path, count: int) -> set[int]:
    """The chunks the log records as complete (a last line cut short by a kill is not)."""
    try:
        text = (store / DONE_LOG).read_text()
    except FileNotFoundError:
        return set()
    done = set()
    for line in text.split("\n")[:-1]:
        if not line.isdigit() or int(line) >= count:
            raise error(f"-o '{store}': its log of complete chunks ({DONE_LOG}) is damaged: "
                        "give --overwrite to write the store again")
        done.add(int(line))
    return done


def store_state(store: Path, record: dict, overwrite: bool) -> str:
    """'new' (nothing there), 'replace' (a store of sdfc voxelize, and --overwrite) or 'resume'
    (the same job)."""
    if not store.exists():
        if not store.parent.is_dir():
            raise error(f"-o '{store}': directory '{store.parent}' does not exist")
        return "new"
    if not store.is_dir():
        raise error(f"-o '{store}': exists and is not a directory (a .zarr store is a directory)")
    meta = store / "zarr.json"
    if not meta.exists() and not any(store.iterdir()):
        return "new"
    try:
        old = json.loads(meta.read_text())["attributes"]["sdfc"]["job"]
    except (OSError, ValueError, KeyError, TypeError):
        raise error(f"-o '{store}': exists and is not a store written by sdfc voxelize; "
                    "remove it or choose another name") from None
    if overwrite:
        return "replace"
    if old != record:
        raise error(f"-o '{store}': the store was written with other arguments (it differs in "
                    f"{_differences(old, record)}); give the same arguments to resume it, or --overwrite "
                    "to replace it")
    return "resume"


def multiscales(plan: Plan) -> dict:
    """The OME-NGFF 0.5 image metadata: axes z, y, x in the unit, a scale and translation per level.
    (Written directly: ome_zarr.writer would add a second of imports to every run for this dict.)"""
    lat = plan.lat
    datasets = []
    for level in range(plan.levels + 1):
        f = 1 << level
        # element i of level l is the group of level-0 voxels f i .. f i + f - 1: centred f i + (f - 1) / 2
        datasets.append({"path": str(level), "coordinateTransformations": [
            {"type": "scale", "scale": [lat.h * f] * 3},
            {"type": "translation", "translation": [lat.origin[a] + lat.h * (f - 1) / 2 for a in (2, 1, 0)]}]})
    axes = [{"name": a, "type": "space", "unit": plan.unit} for a in "zyx"]
    return {"version": "0.5", "multiscales": [{"name": plan.kind, "axes": axes, "datasets": datasets,
                                               **({"type": PYRAMID[plan.kind]} if plan.levels else {})}]}


def _compressor(plan: Plan):
    """Blosc LZ4 with byte shuffle for a field's floats (0.79 of their size on gyroid_3d, 3x
    faster than zstd, which keeps 0.89); zstd for 0/1 occupancy, which it keeps under a quarter."""
    from zarr.codecs import BloscCodec, ZstdCodec

    if plan.dtype == "uint8":
        return ZstdCodec(level=0)
    return BloscCodec(cname="lz4", clevel=5, shuffle="shuffle", typesize=np.dtype(plan.dtype).itemsize)


def _arrays(group, plan: Plan, new: bool) -> list:
    fill = 0 if plan.dtype == "uint8" else float("nan")
    arrays = []
    for level in range(plan.levels + 1):
        shape = plan.level_shape(level)
        chunks = plan.level_chunks(level)
        key = str(level)
        if not new and key in group:
            a = group[key]
            if tuple(a.shape) != shape or tuple(a.chunks) != chunks or str(a.dtype) != plan.dtype:
                raise error(f"-o '{group.store_path}': array '{key}' is not the one this job writes; "
                            "give --overwrite to write the store again")
        else:
            a = group.create_array(key, shape=shape, chunks=chunks, dtype=plan.dtype, fill_value=fill,
                                   dimension_names=("z", "y", "x"), overwrite=True, compressors=_compressor(plan),
                                   # a field's chunk is never all NaN: no need to compare every value first
                                   config={"write_empty_chunks": plan.dtype != "uint8"})
        arrays.append(a)
    return arrays


def _write_zarr(plan: Plan, job: Job, store: Path, overwrite: bool, workers, scheduler, progress,
                on_block) -> dict:
    import zarr

    from .. import __version__

    c = plan.chunk
    count = block_count(plan.lat.shape, c)  # by arithmetic: the lists of blocks come after the checks
    record = job_record(plan, job)
    state = store_state(store, record, overwrite)
    done = read_done(store, count) if state == "resume" else set()
    left = count - len(done)
    # a field's floats may not compress (Blosc), 0/1 values stay under a quarter (zstd; random voxels: 0.19)
    share = plan.nbytes * left // max(1, count)
    need = share // (4 if plan.kind == "occupancy" else 1) + 1024 * left
    created = False
    if state == "new" and not store.exists():
        try:
            store.mkdir()
        except OSError as exc:
            raise error(f"-o '{store}': cannot write there: {exc.strerror or exc}") from None
        created = True
    try:
        check_space(store.parent, need, store)
        check_blocks(plan.lat.shape, c)
    except BaseException:
        if created:
            store.rmdir()
        raise
    blocks = node_blocks(plan.lat.shape, (c, c, c))
    todo = [i for i in range(len(blocks)) if i not in done]
    if state == "replace":  # only now that the new store fits
        shutil.rmtree(store)
        store.mkdir()
        state = "new"
    info = {"version": __version__, "job": record, "complete": False}
    try:
        if state == "new":
            group = zarr.open_group(str(store), mode="w", attributes={"sdfc": info, "ome": multiscales(plan)})
            (store / DONE_LOG).unlink(missing_ok=True)
        else:
            group = zarr.open_group(str(store), mode="r+")
            group.attrs.update({"sdfc": info, "ome": multiscales(plan)})
        arrays = _arrays(group, plan, state == "new")
    except PermissionError as exc:
        raise error(f"-o '{store}': cannot write there: {exc.strerror or exc}") from None
    weights = [math.prod(b - a for a, b in blocks[i]) for i in todo]
    payload = [(plan.lat, tuple(r[0] for r in blocks[i]), tuple(r[1] - r[0] for r in blocks[i]),
                plan.kind, plan.dtype, plan.levels) for i in todo]
    if todo:
        sampler = job.sampler()
        with executor.cluster(workers, scheduler) as client, \
                executor.progress_bar(sum(weights), f"voxelize {store.name}", progress) as bar, \
                open(store / DONE_LOG, "a") as log:
            results = executor.run_blocks(_zarr_block, sampler, payload, client, bar, weights)
            _write_chunks(arrays, blocks, todo, results, log, on_block, c)
    group.attrs.update({"sdfc": {**info, "complete": True}})
    size = sum(p.stat().st_size for p in store.rglob("*") if p.is_file())
    return {"blocks": len(blocks), "computed": len(todo), "skipped": len(done), "bytes": size}


WRITERS = 4  # chunks encoded and written at once (zarr compresses a chunk on one thread)


def _write_chunks(arrays, blocks, todo, results: Iterable, log, on_block: Callable | None, chunk: int) -> None:
    """Each chunk's levels into the store, then its line in the log: a chunk in the log is whole.
    Up to WRITERS blocks are written at once (each chunk's compression runs on its own thread),
    each the levels where it fills whole chunks (level 0, and the levels above the chunk edge's
    floor of 32: Plan.level_chunks); the levels whose chunks several blocks share (a write there
    reads, updates and writes the chunk) are written here, one block at a time, as each block's
    own chunks complete; then the log takes the block."""
    from concurrent.futures import FIRST_COMPLETED, ThreadPoolExecutor, wait

    own = [level for level in range(len(arrays)) if chunk >> level >= min(chunk, 32)]  # Plan.level_chunks

    def put_own(i, parts):
        for level in own:
            put(level, i, parts[level])

    def put(level, i, part):
        (x0, _), (y0, _), (z0, _) = blocks[i]
        f = 1 << level  # chunk starts are multiples of 2^levels: every level's share is whole groups
        nz, ny, nx = part.shape
        arrays[level][z0 // f:z0 // f + nz, y0 // f:y0 // f + ny, x0 // f:x0 // f + nx] = part

    done = 0
    pending: dict = {}

    def finish(futures) -> None:
        nonlocal done
        for fut in sorted(futures, key=lambda x: pending[x][0]):
            fut.result()
            i, parts = pending.pop(fut)
            for level in range(1, len(parts)):
                if level not in own:
                    put(level, i, parts[level])
            done += 1
            log.write(f"{i}\n")
            log.flush()
            if on_block is not None:
                on_block(i, done)

    with ThreadPoolExecutor(WRITERS) as pool:
        for j, parts in results:
            pending[pool.submit(put_own, todo[j], parts)] = (todo[j], parts)
            if len(pending) >= WRITERS:
                finish(wait(pending, return_when=FIRST_COMPLETED)[0])
        finish(list(pending))


# --- the entry points ----------------------------------------------------------------------------
def write_volume(job: Job, out, kind: str = "sdf", dtype: str | None = None, chunk: int = 128,
                 pyramid: int | None = None, unit: str = "millimeter", overwrite: bool = False,
                 workers: int | None = None, scheduler: str | None = None, progress: bool | None = False,
                 on_block: Callable[[int, int], None] | None = None) -> dict:
    """Voxelize a resolved job into ``out`` (format by suffix); returns the summary that
    ``sdfc voxelize --json`` prints. ``on_block(index, done)`` is called after each block is
    written (index into the format's blocks, done the count written in this run)."""
    fmt = volume_format(out)
    plan = make_plan(job, fmt, kind, dtype, chunk, pyramid, unit)
    target = Path(str(out).rstrip("/")) if fmt == "zarr" else Path(out)
    t0 = time.perf_counter()
    try:
        if fmt == "zarr":
            info = _write_zarr(plan, job, target, overwrite, workers, scheduler, progress, on_block)
        else:
            info = _write_file(plan, job, target, workers, scheduler, progress, on_block)
    except OSError as exc:  # a full disk or a vanished directory in the middle of a run
        note = " (the store is resumable: run the same command again)" if fmt == "zarr" else ""
        raise error(f"-o '{out}': cannot write: {exc.strerror or exc}{note}") from None
    lat = plan.lat
    return {"output": str(out), "format": fmt, "kind": plan.kind, "dtype": plan.dtype,
            "shape": list(plan.zyx), "axes": "zyx", "voxel": lat.h, "unit": plan.unit,
            "origin": list(lat.origin), "box": list(lat.box), "voxels": lat.count, "pyramid": plan.levels,
            "downsample": PYRAMID[plan.kind] if plan.levels else None, "level": job.level, "entry": job.entry,
            **info, "seconds": round(time.perf_counter() - t0, 3)}


def voxelize(program, out, entry: str | None = None, params: dict | None = None, box=(-1, -1, -1, 1, 1, 1),
             voxel: float | None = None, resolution: int | None = None, kind: str = "sdf",
             dtype: str | None = None, backend: str = "auto", math: str = "fast", workers: int | None = None,
             scheduler: str | None = None, chunk: int = 128, pyramid: int | None = None,
             unit: str = "millimeter", overwrite: bool = False, progress: bool | None = False,
             level: float = 0.0, on_block: Callable[[int, int], None] | None = None) -> dict:
    """Write ``program``'s entry sampled at the voxel centres of ``box`` (X0, Y0, Z0, X1, Y1, Z1)
    to ``out`` (.npy, .zarr, .vti, .tif): the field less ``level`` (``kind="sdf"``) or 1 where
    f <= level (``"occupancy"``). ``voxel`` is the voxel edge, or ``resolution`` the voxels along
    the longest side (default 128). Returns a summary (shape, voxel, box, bytes, ...)."""
    box = check_box(box)
    h = voxel_edge(box, voxel, resolution)
    name = program.entry(entry).name
    program.param_values(params)  # names and sizes checked here, before any work
    job = Job(program=program, entry=name, entries=[name], params=dict(params or {}), box=box, h=h,
              backend=backend, math=math, level=float(level))
    return write_volume(job, out, kind, dtype, chunk, pyramid, unit, overwrite, workers, scheduler,
                        progress, on_block)
