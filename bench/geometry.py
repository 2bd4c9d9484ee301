"""Geometry out (issue #23): throughput, peak memory and a scale projection of sdfc voxelize and mesh.

Three parts, each printing markdown tables (bench/README.md, "Geometry", has the figures):

1. Throughput at N^3 (``--size``, default 512) on gyroid_3d (``--box=-0.35,...,0.35``: 10 cells a
   side at the default params), spheres_2d (``--box=-0.1,...,0.1``: 6 cells, spheres of radius
   about 7 voxels at 512) and rock_pile (the default box -1..1): voxels per second of
   ``sdfc voxelize`` to .npy and to .zarr (float32 sdf) and of ``sdfc mesh`` to binary .stl,
   each run in this process through ``sdflang.cli.main`` (the command line without the
   interpreter's start, about 0.4 s here), against the naive route a user would write, in the
   same run: the voxel-centre points of the same box and voxel made with numpy, the numpy
   reference ``program.evaluate(points)`` on the whole grid, then ``np.save`` (the naive
   voxelize to .npy), the same pyramid levels written by zarr from numpy means (the naive
   voxelize to .zarr: ``naive_zarr``, ours' codec and chunks), or ``skimage.measure.marching_cubes``
   and ``trimesh.Trimesh(verts, faces)`` exported to STL (the naive mesh). The naive evaluation
   runs once per round and counts in every naive route. The ratio is naive seconds over ours (the median over rounds of the ratio within a
   round); rounds (``--repeats``) by default 3 for gyroid_3d, 2 for spheres_2d and 1 for
   rock_pile (whose naive route alone takes minutes). Target >= 5x, printed met/MISSED.
   ``--naive-cap NAME=M`` (default rock_pile=256; ``--naive-full`` for none) measures an
   example's naive evaluation at M^3 only (and at (M/2)^3, to check that it scales linearly in
   voxels), extrapolates it to N^3, and times the rest of the naive route (np.save, marching
   cubes, trimesh) on the full-size grid read back from our .npy (the same field; not timed).
2. Memory (``--no-memory`` skips it): peak RSS of ``sdfc voxelize`` (.zarr, .npy) and ``sdfc mesh``
   (.stl) at ``--memory-size`` (default 1024) on the same examples and boxes, each a subprocess
   ``python -m sdflang ...`` whose peak RSS is ru_maxrss of ``os.wait4`` (KiB on Linux), taken
   by a small launcher process that starts it (its own 11 MB is the floor of every figure);
   target < 2 GiB (a dense float32 grid alone is 4 GiB at 1024^3). A mesh's own size (triangles,
   bytes) is printed beside it; outputs are deleted after each run.
3. Scale projection (``--no-projection`` skips it): the cost of single blocks on one core (the
   sampler's threads set to 1; the block functions the executor runs, called directly): a
   128^3 chunk of a 4096^3 .zarr voxelization (``volume._zarr_block``, with its pyramid shares)
   and a 64^3-cell block of a 2000^3 mesh (``mesh.mesh_block``), by stratified sampling: the
   grid of blocks cut into s^3 boxes (``--volume-strata`` 2, ``--mesh-strata`` 4), rounds of
   one block drawn at random (seed 0) from each box until ``--budget`` seconds (default 30) of
   block time are spent, at least ``--least`` (8) blocks; the mesh's triangle count is
   estimated from the same sample. The
   client's own throughput, measured here: the zarr writer (``volume._write_chunks`` of the
   first 32 chunks drawn into a store of the 4096^3 plan, MB/s of float32 samples) and the mesh
   client (``mesh.merge`` of the sampled blocks' parts (at most 4 M triangles),
   ``mesh_bytes`` to STL, a file write: seconds per triangle). Projected time on N machines of C
   cores = max(blocks x seconds per block / (N C), the client's time), assuming independent
   blocks, time linear in cores, and the client (one process) as the ceiling; transfers over the
   network and the disk's own speed are not modelled (their bytes are printed).

Run: .venv/bin/python bench/geometry.py [--size 512] [--examples gyroid_3d spheres_2d rock_pile]
     [--repeats R] [--naive-cap NAME=M | --naive-full] [--memory-size 1024] [--memory-examples ...]
     [--no-throughput] [--no-memory] [--no-projection] [--volume-size 4096] [--mesh-size 2000]
     [--budget 30] [--least 8] [--volume-strata 2] [--mesh-strata 4] [--cores 16] [--machines 1 4 16 64]
     [--grid-flags FLAGS] [--work /tmp/bench/geometry]
"""

from __future__ import annotations

import argparse
import contextlib
import io
import json
import math
import os
import platform
import shutil
import statistics
import subprocess
import sys
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT))

from sdflang import load  # noqa: E402
from sdflang.geometry.volume import pyramid_levels  # noqa: E402

EXAMPLES = {
    "gyroid_3d": ("examples/dataset/gyroid_3d.sdf", "-0.35,-0.35,-0.35,0.35,0.35,0.35", "10 cells a side"),
    "spheres_2d": ("examples/dataset/spheres_2d.sdf", "-0.1,-0.1,-0.1,0.1,0.1,0.1", "6 cells a side"),
    "rock_pile": ("examples/figures/rock_pile.sdf", "-1,-1,-1,1,1,1", "the default box"),
}
TARGET_SPEEDUP = 5.0
TARGET_RSS = 2 << 30
MACHINES = (1, 4, 16, 64)
REPEATS = {"gyroid_3d": 3, "spheres_2d": 2, "rock_pile": 1}  # throughput rounds at 512^3 (rock_pile: minutes each)
NAIVE_CAP = {"rock_pile": 256}
GiB, MiB = 1 << 30, 1 << 20


def progress(text: str) -> None:
    print(f"... {text}", file=sys.stderr, flush=True)


def emit(text: str = "") -> None:
    print(text, flush=True)


def box_of(name: str) -> tuple[float, ...]:
    return tuple(float(x) for x in EXAMPLES[name][1].split(","))


def load_avg() -> str:
    return f"{os.getloadavg()[0]:.2f}"


def size_text(n: float) -> str:
    for unit, scale in (("TiB", 1 << 40), ("GiB", GiB), ("MiB", MiB), ("KiB", 1 << 10)):
        if n >= scale:
            return f"{n / scale:.2f} {unit}"
    return f"{n:.0f} B"


def count(x: float) -> str:
    return f"{x / 1e6:.2f} M" if x >= 1e6 else f"{x / 1e3:.1f} k"


def secs(s: float) -> str:
    return f"{s:.2f}" if s < 10 else f"{s:.1f}"


def duration(s: float) -> str:
    if s < 120:
        return f"{s:.1f} s"
    if s < 7200:
        return f"{s / 60:.1f} min"
    if s < 172800:
        return f"{s / 3600:.1f} h"
    return f"{s / 86400:.1f} d"


def remove(path: Path) -> None:
    if path.is_dir():
        shutil.rmtree(path, ignore_errors=True)
    else:
        path.unlink(missing_ok=True)


# --- 1. throughput -------------------------------------------------------------------------------
def naive_grid(program, box, n: int) -> np.ndarray:
    """What a user writes: voxel centres lo + h (i + 1/2) of the box at h = longest side / n, all
    points at once, then the numpy reference on the whole grid; (nz, ny, nx) float32."""
    h = max(box[a + 3] - box[a] for a in range(3)) / n
    c = [(box[a] + h * (np.arange(round((box[a + 3] - box[a]) / h)) + 0.5)).astype(np.float32) for a in range(3)]
    z, y, x = np.meshgrid(c[2], c[1], c[0], indexing="ij")
    shape = z.shape
    pts = np.stack([x.ravel(), y.ravel(), z.ravel()], axis=-1)
    del x, y, z
    return program.evaluate(pts).reshape(shape)


def naive_zarr(v: np.ndarray, out: Path, levels: int, chunk: int = 128) -> None:
    """What a user writes for a pyramid: the whole grid into a zarr group, level by level, each
    level the 2x2x2 means of the one below by numpy (reshape and mean), with ours' codec (Blosc
    LZ4 with byte shuffle; zarr's default zstd is slower) and chunks (edge ``chunk``, halved per
    level down to 32)."""
    import zarr
    from zarr.codecs import BloscCodec

    group = zarr.open_group(str(out), mode="w")
    level = v
    for k in range(levels + 1):
        if k:
            nz, ny, nx = (s // 2 for s in level.shape)
            level = level[:2 * nz, :2 * ny, :2 * nx].reshape(nz, 2, ny, 2, nx, 2).mean(axis=(1, 3, 5),
                                                                                        dtype=np.float32)
        c = max(min(chunk, 32), chunk >> k)
        a = group.create_array(str(k), shape=level.shape, chunks=(c, c, c), dtype="float32",
                               compressors=BloscCodec(cname="lz4", clevel=5, shuffle="shuffle", typesize=4))
        a[:] = level


def naive_mesh(v: np.ndarray, box, n: int, out: Path) -> int:
    """skimage's marching cubes on the whole grid, trimesh, STL; the triangle count."""
    import trimesh
    from skimage.measure import marching_cubes

    h = max(box[a + 3] - box[a] for a in range(3)) / n
    verts, faces, _, _ = marching_cubes(v, 0.0, spacing=(h, h, h))
    verts = verts[:, ::-1] + np.array(box[:3]) + h / 2  # (z, y, x) index order to x, y, z
    trimesh.Trimesh(verts, faces).export(str(out))
    return len(faces)


def sdfc(argv: list[str]) -> dict:
    """``sdfc ARGV --json --progress off`` in this process: its JSON summary."""
    from sdflang.cli import main

    out, err = io.StringIO(), io.StringIO()
    with contextlib.redirect_stdout(out), contextlib.redirect_stderr(err):
        rc = main([*argv, "--progress", "off", "--json"])
    if rc != 0:
        raise SystemExit(f"error: sdfc {' '.join(argv)} exited {rc}:\n{err.getvalue()}")
    return json.loads(out.getvalue())


def command(kind: str, name: str, n: int, out: Path) -> list[str]:
    path, box, _ = EXAMPLES[name]
    return [kind, path, f"--box={box}", "--resolution", str(n), "-o", str(out)]


def timed(fn, *args):
    t0 = time.perf_counter()
    result = fn(*args)
    return time.perf_counter() - t0, result


def naive_caps(args) -> dict[str, int]:
    """--naive-cap NAME=M (or the defaults; none with --naive-full)."""
    caps = {} if args.naive_full else dict(NAIVE_CAP)
    if args.naive_cap and not args.naive_full:
        caps = {}
        for item in args.naive_cap:
            key, _, m = item.partition("=")
            if key not in EXAMPLES or not m.isdigit():
                raise SystemExit(f"error: --naive-cap {item}: expected NAME=M with NAME one of {', '.join(EXAMPLES)}")
            caps[key] = int(m)
    return caps


def throughput(args, work: Path) -> bool:
    n = args.size
    caps = naive_caps(args)
    vox = n**3
    met = True
    rows = []
    checks = []
    emit(f"## Throughput at {n}^3 = {count(vox)} voxels\n")
    for name in args.examples:
        path, box_text, note = EXAMPLES[name]
        box = box_of(name)
        program = load(ROOT / path)
        cap = caps.get(name)
        cap = cap if cap and cap < n else None
        repeats = args.repeats or REPEATS[name]
        times: dict[str, list[float]] = {k: [] for k in ("eval", "save", "nzarr", "mc", "npy", "zarr", "mesh")}
        info = {}
        progress(f"{name}: warming up (compiling the grid kernels once, at 32^3)")
        for kind, suffix in (("voxelize", ".npy"), ("mesh", ".stl")):
            sdfc(command(kind, name, 32, work / f"warm{suffix}"))
            remove(work / f"warm{suffix}")
        load0 = load_avg()
        for r in range(repeats):
            progress(f"{name}: round {r + 1}: sdfc voxelize .npy at {n}^3 (load {load_avg()})")
            t, s = timed(sdfc, command("voxelize", name, n, work / "ours.npy"))
            times["npy"].append(t)
            info["npy_bytes"] = s["bytes"]
            if cap:
                rates = []
                for m in ((cap // 2, cap) if r == 0 else (cap,)):  # the linearity check in the first round
                    progress(f"{name}: naive evaluation at {m}^3 (load {load_avg()})")
                    t, v = timed(naive_grid, program, box, m)
                    rates.append((m, t))
                    del v
                t_eval = rates[-1][1] * (n / cap) ** 3
                if r == 0:
                    checks.append((name, rates))
                v = np.load(work / "ours.npy")  # the same field at N^3, for the rest of the naive route
            else:
                progress(f"{name}: naive evaluation at {n}^3 (load {load_avg()})")
                t_eval, v = timed(naive_grid, program, box, n)
            times["eval"].append(t_eval)
            remove(work / "ours.npy")
            progress(f"{name}: naive np.save")
            t, _ = timed(np.save, work / "naive.npy", v)
            times["save"].append(t)
            remove(work / "naive.npy")
            progress(f"{name}: naive zarr pyramid")
            t, _ = timed(naive_zarr, v, work / "naive.zarr", pyramid_levels(v.shape, 128, None))
            times["nzarr"].append(t)
            remove(work / "naive.zarr")
            progress(f"{name}: naive marching cubes + trimesh STL (load {load_avg()})")
            t, tri = timed(naive_mesh, v, box, n, work / "naive.stl")
            times["mc"].append(t)
            info["naive_tri"] = tri
            info["naive_stl"] = (work / "naive.stl").stat().st_size
            remove(work / "naive.stl")
            del v
            progress(f"{name}: sdfc voxelize .zarr at {n}^3 (load {load_avg()})")
            t, s = timed(sdfc, command("voxelize", name, n, work / "ours.zarr"))
            times["zarr"].append(t)
            info["zarr_bytes"] = s["bytes"]
            assert s["pyramid"] == pyramid_levels((n, n, n), 128, None), "the naive pyramid has other levels"
            remove(work / "ours.zarr")
            progress(f"{name}: sdfc mesh .stl at {n}^3 (load {load_avg()})")
            t, s = timed(sdfc, command("mesh", name, n, work / "ours.stl"))
            times["mesh"].append(t)
            info["tri"], info["stl_bytes"] = s["triangles"], s["bytes"]
            remove(work / "ours.stl")
        naive_vox = [e + s for e, s in zip(times["eval"], times["save"])]
        naive_zarr_t = [e + s for e, s in zip(times["eval"], times["nzarr"])]
        naive_mesh_t = [e + m for e, m in zip(times["eval"], times["mc"])]
        for label, ours, naive, what in (
                ("voxelize .npy", times["npy"], naive_vox, f"{size_text(info['npy_bytes'])}"),
                ("voxelize .zarr", times["zarr"], naive_zarr_t, f"{size_text(info['zarr_bytes'])} (with pyramid)"),
                ("mesh .stl", times["mesh"], naive_mesh_t,
                 f"{count(info['tri'])} triangles, {size_text(info['stl_bytes'])} "
                 f"(naive: {count(info['naive_tri'])}, {size_text(info['naive_stl'])})")):
            ratio = statistics.median(b / a for a, b in zip(ours, naive))
            ok = ratio >= TARGET_SPEEDUP
            met &= ok
            rows.append((name, label, statistics.median(ours), statistics.median(naive), ratio, ok, what))
        detail = (f"{repeats} round{'s' * (repeats > 1)}; naive parts (median s): points + numpy evaluation "
                  f"{secs(statistics.median(times['eval']))}"
                  f"{' (extrapolated from ' + str(cap) + '^3)' if cap else ''}, np.save "
                  f"{secs(statistics.median(times['save']))}, zarr pyramid {secs(statistics.median(times['nzarr']))}, marching cubes + trimesh + STL "
                  f"{secs(statistics.median(times['mc']))}")
        rows.append((name, None, detail, f"load average (1 min) {load0} at the start, {load_avg()} at the end"))
        progress(f"{name}: done")
    emit("| example (box) | command | ours s | ours Mvox/s | naive s | naive Mvox/s | naive / ours | >= 5x | output |")
    emit("|---|---|---:|---:|---:|---:|---:|---|---|")
    notes = []
    for row in rows:
        if row[1] is None:
            notes.append(f"- {row[0]}: {row[2]}; {row[3]}")
            continue
        name, label, ours, naive, ratio, ok, what = row
        emit(f"| {name} (`--box={EXAMPLES[name][1]}`) | {label} | {secs(ours)} | {vox / ours / 1e6:.2f} | "
             f"{secs(naive)} | {vox / naive / 1e6:.2f} | {ratio:.2f}x | {'met' if ok else 'MISSED'} | {what} |")
    emit()
    for line in notes:
        emit(line)
    for name, rates in checks:
        (m0, t0), (m1, t1) = rates
        r0, r1 = m0**3 / t0 / 1e6, m1**3 / t1 / 1e6
        verdict = "linear within 15%" if abs(r1 / r0 - 1) <= 0.15 else "NOT linear: the extrapolation is off by this"
        emit(f"- {name}: naive evaluation extrapolated linearly in voxels from {m1}^3; the check: "
             f"{r0:.3f} Mvox/s at {m0}^3 ({t0:.1f} s), {r1:.3f} Mvox/s at {m1}^3 ({t1:.1f} s), {verdict}")
    emit()
    for name, label, _, _, ratio, ok, _ in (r for r in rows if r[1] is not None):
        emit(f"target {name} {label} >= {TARGET_SPEEDUP:g}x the naive route: {'met' if ok else 'MISSED'} "
             f"({ratio:.2f}x)")
    emit()
    return met


# --- 2. memory -----------------------------------------------------------------------------------
# The child is started by a small launcher process: a child forked (or vforked) from this large
# process would count this process's RSS at the fork in its ru_maxrss (Linux keeps the high-water
# mark across exec). The launcher's own 11 MB is the floor of every figure.
LAUNCHER = ("import json, os, sys; pid = os.posix_spawn(sys.argv[2], sys.argv[2:], os.environ); "
            "_, status, usage = os.wait4(pid, 0); "
            "open(sys.argv[1], 'w').write(json.dumps([os.waitstatus_to_exitcode(status), usage.ru_maxrss]))")


def peak_rss(argv: list[str], log: Path) -> tuple[int, float, int, dict | None]:
    """Run ``python -m sdflang ARGV`` and wait for it with os.wait4 (in the launcher): (exit code,
    seconds, peak RSS in bytes, its JSON summary)."""
    result = log.with_suffix(".rusage")
    with open(log.with_suffix(".out"), "wb") as out, open(log.with_suffix(".err"), "wb") as err:
        t0 = time.perf_counter()
        subprocess.run([sys.executable, "-c", LAUNCHER, str(result), sys.executable, "-m", "sdflang", *argv,
                        "--progress", "off", "--json"], cwd=ROOT, stdout=out, stderr=err, check=True)
        seconds = time.perf_counter() - t0
    rc, maxrss = json.loads(result.read_text())
    text = log.with_suffix(".out").read_text()
    try:
        summary = json.loads(text)
    except ValueError:
        summary = None
    if rc != 0:
        progress(f"exit {rc}: {log.with_suffix('.err').read_text()[-2000:]}")
    return rc, seconds, maxrss * 1024, summary


def memory(args, work: Path) -> bool:
    n = args.memory_size
    met = True
    emit(f"## Peak RSS at {n}^3 = {n**3 / 1e9:.2f} G voxels (a dense float32 grid: {size_text(4 * n**3)})\n")
    emit("| example | command | peak RSS | < 2 GiB | wall s | Mvox/s | output |")
    emit("|---|---|---:|---|---:|---:|---|")
    lines = []
    for name in args.memory_examples or args.examples:
        for kind, suffix in (("voxelize", ".zarr"), ("voxelize", ".npy"), ("mesh", ".stl")):
            out = work / f"mem-{name}{suffix}"
            remove(out)
            free = shutil.disk_usage(work).free
            need = 4 * n**3 * (1.15 if suffix == ".zarr" else 1.0) if kind == "voxelize" else 0
            if need > free:
                emit(f"| {name} | {kind} {suffix} | skipped: needs {size_text(need)}, {size_text(free)} free | | | | |")
                continue
            argv = command(kind, name, n, out)
            progress(f"{name}: {' '.join(['python -m sdflang', *argv])} (load {load_avg()})")
            rc, seconds, rss, summary = peak_rss(argv, work / f"mem-{name}-{kind}")
            on_disk = (sum(p.stat().st_size for p in out.rglob("*") if p.is_file()) if out.is_dir()
                       else out.stat().st_size if out.exists() else 0)
            remove(out)
            if rc != 0:
                emit(f"| {name} | {kind} {suffix} | {size_text(rss)} | FAILED (exit {rc}) | {seconds:.0f} | | |")
                met = False
                continue
            ok = rss < TARGET_RSS
            met &= ok
            what = size_text(on_disk)
            if kind == "mesh" and summary:
                tri = summary["triangles"]
                what = f"{count(tri)} triangles, {count(summary['vertices'])} vertices, {size_text(on_disk)}"
                if on_disk > TARGET_RSS:
                    lines.append(f"- {name}: the mesh itself is {size_text(on_disk)} ({tri} triangles, 50 bytes each "
                                 "in binary STL): more than 2 GiB on disk; `sdfc mesh` streams it slab by slab")
            emit(f"| {name} | {kind} {suffix} | {size_text(rss)} | {'met' if ok else 'MISSED'} | {seconds:.0f} | "
                 f"{n**3 / seconds / 1e6:.2f} | {what} |")
    emit()
    for line in lines:
        emit(line)
    emit(f"\ntarget peak RSS < 2 GiB at {n}^3 for every run: {'met' if met else 'MISSED'}\n")
    return met


# --- 3. scale projection -------------------------------------------------------------------------
def strata(blocks, s: int) -> list[list[int]]:
    """The grid of blocks (z-major, x fastest, as lattice.py lists them) cut into s^3 boxes of
    blocks: each box's block indices."""
    dims = [len({b[a] for b in blocks}) for a in range(3)]
    groups = [np.array_split(np.arange(n), min(s, n)) for n in dims]
    return [[(int(z) * dims[1] + int(y)) * dims[0] + int(x) for z in gz for y in gy for x in gx]
            for gz in groups[2] for gy in groups[1] for gx in groups[0]]


def sample_blocks(fn, sampler, payloads: list, boxes: list[list[int]], rng, budget: float, least: int, keep: int):
    """Stratified sampling on one core: rounds of one block drawn at random (seed 0) from each box
    of blocks, until ``budget`` seconds of block time are spent and ``least`` blocks ran (whole
    rounds only). Returns [(box, block index, seconds, result (None past the first ``keep``))]."""
    order = [list(rng.permutation(b)) for b in boxes]
    out, spent = [], 0.0
    for r in range(max(len(b) for b in order)):
        for h in rng.permutation(len(order)):
            if r < len(order[h]):
                i = int(order[h][r])
                t, result = timed(fn, sampler, payloads[i])
                out.append((int(h), i, t, result if len(out) < keep else None))
                spent += t
        if spent >= budget and len(out) >= least:
            break
    return out


def estimate(values, box_of_value, boxes) -> tuple[float, float]:
    """The stratified estimate of the mean over all blocks, and its standard error (from the
    variance within the boxes; with one block per box, the simple random sample's, larger)."""
    total = sum(len(b) for b in boxes)
    per: dict[int, list[float]] = {}
    for v, h in zip(values, box_of_value):
        per.setdefault(h, []).append(v)
    mean = sum(len(boxes[h]) * statistics.fmean(v) for h, v in per.items()) / sum(len(boxes[h]) for h in per)
    if all(len(v) >= 2 for v in per.values()):
        var = sum((len(boxes[h]) / total) ** 2 * statistics.variance(v) / len(v) * (1 - len(v) / len(boxes[h]))
                  for h, v in per.items())
        return mean, math.sqrt(max(var, 0.0))
    n = len(values)
    if n < 2:
        return mean, float("nan")
    return mean, statistics.stdev(values) / math.sqrt(n) * math.sqrt(max(0.0, 1 - n / total))


def projection(args, work: Path) -> None:
    import zarr

    from sdflang.geometry import mesh as meshmod
    from sdflang.geometry import volume
    from sdflang.geometry.lattice import cell_blocks, make_lattice, node_blocks, voxel_edge
    from sdflang.geometry.mesh_cli import mesh_bytes
    from sdflang.geometry.options import Job

    vn, mn, cores = args.volume_size, args.mesh_size, args.cores
    emit(f"## Scale projection: a {vn}^3 .zarr voxelization and a {mn}^3 mesh on N machines of {cores} cores\n")
    emit(f"Per-block costs measured on one core of this machine: chunks of 128^3 of the {vn}^3 lattice and blocks "
         f"of 64^3 cells of the {mn}^3 mesh lattice, in rounds of one block drawn at random (seed 0) from each of "
         f"{args.volume_strata}^3 (chunks) or {args.mesh_strata}^3 (mesh blocks) boxes of the grid of blocks, until "
         f"{args.budget:g} s of block time (at least {args.least} blocks); stratified mean +- its standard error. "
         "The client's throughput measured in this process.\n")
    rows = []
    rng = np.random.default_rng(0)
    for name in args.examples:
        path, _, _ = EXAMPLES[name]
        box = box_of(name)
        program = load(ROOT / path)
        entry = program.entries[0].name
        job = Job(program=program, entry=entry, entries=[entry], params={}, box=box,
                  h=voxel_edge(box, resolution=vn), backend="c", math="fast")
        plan = volume.make_plan(job, "zarr")
        sampler = job.sampler()
        sampler.threads = 1
        blocks = node_blocks(plan.lat.shape, (plan.chunk,) * 3)
        payload = [(plan.lat, tuple(r[0] for r in b), tuple(r[1] - r[0] for r in b), plan.kind, plan.dtype,
                    plan.levels) for b in blocks]
        volume._zarr_block(sampler, (plan.lat, (0, 0, 0), (8, 8, 8), plan.kind, plan.dtype, 0))  # compile
        progress(f"{name}: chunks of the {vn}^3 voxelization on one core (load {load_avg()})")
        boxes = strata(blocks, args.volume_strata)
        drawn = sample_blocks(volume._zarr_block, sampler, payload, boxes, rng, args.budget, args.least, 32)
        cost = estimate([t for _, _, t, _ in drawn], [h for h, _, _, _ in drawn], boxes)
        # the writer: the first chunks drawn into a store of the same plan, as _write_zarr writes them
        kept = [(i, part) for _, i, _, part in drawn if part is not None]
        timed_count = len(drawn)
        del drawn
        store = work / f"proj-{name}.zarr"
        remove(store)
        group = zarr.open_group(str(store), mode="w", attributes={"ome": volume.multiscales(plan)})
        arrays = volume._arrays(group, plan, True)
        with open(store / volume.DONE_LOG, "a") as log:
            t_write, _ = timed(volume._write_chunks, arrays, blocks, [i for i, _ in kept],
                               [(j, part) for j, (_, part) in enumerate(kept)], log, None, plan.chunk)
        written = sum(math.prod(b - a for a, b in blocks[i]) for i, _ in kept) * plan.itemsize
        remove(store)
        writer = written / t_write  # bytes of float32 samples per second
        rows.append((name, f"voxelize {vn}^3 .zarr", len(blocks), timed_count, cost,
                     plan.nbytes / writer, f"{size_text(plan.nbytes)} with the pyramid "
                     f"({size_text(4 * plan.lat.count)} level 0); zarr writer {writer / 1e6:.0f} MB/s"))
        del kept

        lat = make_lattice(box, voxel_edge(box, resolution=mn), pad=1)
        cells = cell_blocks(lat, meshmod.BLOCK)
        payload = [(lat, c) for c in cells]
        meshmod.mesh_block(sampler, (lat, ((0, 4), (0, 4), (0, 4))))
        progress(f"{name}: blocks of the {mn}^3 mesh on one core (load {load_avg()})")
        some: list = []  # the parts of the first blocks with triangles, up to 4 M triangles

        def run(sampler, block, some=some):
            part = meshmod.mesh_block(sampler, block)
            if len(part[2]) and sum(len(q[2]) for q in some) < 4_000_000:
                some.append(part)
            return len(part[2])

        boxes = strata(cells, args.mesh_strata)
        drawn = sample_blocks(run, sampler, payload, boxes, rng, args.budget, args.least, len(cells))
        where = [h for h, _, _, _ in drawn]
        cost = estimate([t for _, _, t, _ in drawn], where, boxes)
        tri_mean, tri_err = estimate([n for _, _, _, n in drawn], where, boxes)
        tri_total = tri_mean * len(cells)
        held = sum(len(q[2]) for q in some)

        def client(some=some, name=name):  # the client's work per triangle: merge, STL bytes, a file
            verts, faces = meshmod.merge(some)
            (work / f"proj-{name}.stl").write_bytes(mesh_bytes(verts, faces, "stl"))

        per_tri = timed(client)[0] / held if held else float("nan")
        remove(work / f"proj-{name}.stl")
        stl = 84 + 50 * tri_total
        rows.append((name, f"mesh {mn}^3 .stl", len(cells), len(drawn), cost, tri_total * per_tri if held else 0.0,
                     f"about {count(tri_total)} +- {count(tri_err * len(cells))} triangles, {size_text(stl)} of STL; "
                     f"client {per_tri * 1e9:.0f} ns per triangle (timed on {count(held)})"))
        del some, drawn
    head = " | ".join(f"N = {m}" for m in args.machines)
    emit(f"| example | job | blocks | s per block, 1 core (blocks timed) | core-hours | client ceiling | {head} | "
         "output |")
    emit("|---|---|---:|---:|---:|---:|" + "---:|" * len(args.machines) + "---|")
    for name, job_name, nblocks, timed_count, (mean, err), ceiling, what in rows:
        total = mean * nblocks
        cols = []
        for m in args.machines:
            compute = total / (m * cores)
            cols.append(duration(max(compute, ceiling)) + (" (client)" if ceiling >= compute else ""))
        emit(f"| {name} | {job_name} | {nblocks} | {mean:.3g} +- {err:.2g} ({timed_count}) | "
             f"{total / 3600:.2f} | {duration(ceiling)} | " + " | ".join(cols) + f" | {what} |")
    emit("\nProjected time = max(blocks x s per block / (N x C), client ceiling); '(client)' where the client "
         "bounds it. Not modelled: the network (every voxel's bytes, or about 40 bytes a triangle, travel to "
         "the client), the disk's own speed, Dask's per-task overhead (ms), and stragglers.\n")


def machine() -> str:
    try:
        text = subprocess.run(["lscpu"], capture_output=True, text=True).stdout
        model = next((line.split(":", 1)[1].strip() for line in text.splitlines() if line.startswith("Model name")),
                     platform.processor())
    except OSError:
        model = platform.processor() or platform.machine()
    mem = os.sysconf("SC_PAGE_SIZE") * os.sysconf("SC_PHYS_PAGES")
    return f"{model}, {os.cpu_count()} cores, {size_text(mem)} RAM, Python {platform.python_version()}"


def code_version() -> str:
    """The commit measured, and the files of sdflang/ and backends/ changed since (others edit them)."""
    try:
        head = subprocess.run(["git", "rev-parse", "--short", "HEAD"], cwd=ROOT, capture_output=True,
                              text=True).stdout.strip()
        dirty = subprocess.run(["git", "status", "--porcelain", "--", "sdflang", "backends"], cwd=ROOT,
                               capture_output=True, text=True).stdout.split("\n")
    except OSError:
        return "unknown"
    changed = [line[3:] for line in dirty if line.strip()]
    return f"commit {head}" + (f", with uncommitted changes in {', '.join(changed)}" if changed else "")


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--size", type=int, default=512, help="throughput: voxels along each side (default 512)")
    ap.add_argument("--examples", nargs="+", choices=list(EXAMPLES), default=list(EXAMPLES))
    ap.add_argument("--repeats", type=int, help="throughput: rounds for every example (default: 3, 2, 1)")
    ap.add_argument("--naive-cap", action="append", metavar="NAME=M",
                    help="throughput: measure NAME's naive numpy evaluation at M^3 (and (M/2)^3) and extrapolate it "
                    "(default rock_pile=256)")
    ap.add_argument("--naive-full", action="store_true", help="throughput: every naive evaluation at full size")
    ap.add_argument("--memory-size", type=int, default=1024, help="memory: voxels along each side (default 1024)")
    ap.add_argument("--memory-examples", nargs="+", choices=list(EXAMPLES), help="memory: (default --examples)")
    ap.add_argument("--volume-size", type=int, default=4096, help="projection: the voxelization (default 4096)")
    ap.add_argument("--mesh-size", type=int, default=2000, help="projection: the mesh (default 2000)")
    ap.add_argument("--budget", type=float, default=30.0, help="projection: seconds of blocks timed per job (30)")
    ap.add_argument("--least", type=int, default=8, help="projection: blocks timed per job, at least (8)")
    ap.add_argument("--volume-strata", type=int, default=2, help="projection: s^3 boxes of chunks (default 2)")
    ap.add_argument("--mesh-strata", type=int, default=4, help="projection: s^3 boxes of mesh blocks (default 4)")
    ap.add_argument("--cores", type=int, default=16, help="projection: cores per machine (default 16)")
    ap.add_argument("--machines", type=int, nargs="+", default=list(MACHINES))
    ap.add_argument("--no-throughput", action="store_true")
    ap.add_argument("--no-memory", action="store_true")
    ap.add_argument("--no-projection", action="store_true")
    ap.add_argument("--grid-flags", metavar="FLAGS",
                    help="what-if: compile the sampler's C (grid kernels, points) in this process with these flags "
                    "instead of sdflang.geometry.sampler.C_GRID_FLAGS (plus -fPIC -shared; not the memory runs)")
    ap.add_argument("--work", type=Path, default=Path("/tmp/bench/geometry"), help="scratch (outputs deleted)")
    args = ap.parse_args()
    args.work.mkdir(parents=True, exist_ok=True)
    from sdflang.geometry import sampler

    if args.grid_flags:
        sampler.C_GRID_FLAGS = (*args.grid_flags.split(), "-fPIC", "-shared")
        sampler._COMPILED.clear()
    t0 = time.perf_counter()
    emit(f"# Geometry bench: {' '.join(sys.argv[1:]) or '(defaults)'}\n")
    emit(f"Machine: {machine()}; scratch {args.work} ({size_text(shutil.disk_usage(args.work).free)} free)\n")
    emit(f"Code: {code_version()}; grid kernels compiled with `{' '.join(sampler.C_GRID_FLAGS)}`"
         f"{' (--grid-flags, in this process only)' if args.grid_flags else ''}\n")
    for name in args.examples:
        emit(f"- {name}: {EXAMPLES[name][0]} `--box={EXAMPLES[name][1]}` ({EXAMPLES[name][2]})")
    emit()
    met = True
    if not args.no_throughput:
        met &= throughput(args, args.work)
    if not args.no_memory:
        met &= memory(args, args.work)
    if not args.no_projection:
        projection(args, args.work)
    emit(f"total {duration(time.perf_counter() - t0)}")
    return 0 if met else 1


if __name__ == "__main__":
    sys.exit(main())
