"""Backend speed: generated code against hand-written code for examples/dataset/gyroid_3d.sdf.

Evaluates gyroid_3d with its default params (eta = 100, a = 7, t = 1.2) on an N^3 grid of
float32 points in [-1, 1]^3 (N = 256 by default: 16.8 M points) and reports Mevals/s, the
median of several runs, for:

1. OpenCL, on every OpenCL platform present (pyopencl's list; here the PoCL of the pip
   package pocl-binary-distribution and, if installed, Debian's pocl-opencl-icd): the
   generated `gyroid_3d_kernel` against the hand-written kernels of bench/hand/gyroid_3d.cl
   (the same points-buffer interface; one in scalars, one with float3 sin/cos). Timed is the
   kernel alone (enqueue to completion, buffers already on the device, the default local
   size). Also reported: the cold build of the generated program (clBuildProgram into an
   empty PoCL kernel cache: POCL_CACHE_DIR points at a new temp dir, and pyopencl's own
   binary cache is off; median of 3 cache misses), the warm build (the same source again: a
   PoCL cache hit), the first launch's extra time over a second one on 65536 points (PoCL
   compiles the work-group function at the first enqueue), and PoCL's one-time start-up (the
   first build of a trivial kernel, left out of the others). All platforms' kernels run in
   turns as well, so that the platforms can be compared.
2. C: a batch loop over the generated `gyroid_3d_eval` (the wrapper that
   sdflang.backends.runners.compile_c uses) against bench/hand/gyroid_3d.c (the same loop
   over a hand-written function), both compiled with the same flags (C_FLAGS below) into
   shared libraries called through ctypes; one thread.
3. The numpy reference evaluator (Program.evaluate, float32), for context.

Every result is checked against the numpy reference, and each generated result against the
hand-written ones (np.allclose), before anything is timed. The kernels being compared run in
turns, round after round, and a generated/hand ratio is the median over rounds of the ratio
within a round, so that load from other processes hits both sides alike. Exits 1 if a ratio
against hand-written scalar code is below 0.8 (the generated code more than 1.25x slower).

Run: .venv/bin/python bench/backends.py [--n 256] [--repeats 5]
"""

from __future__ import annotations

import argparse
import ctypes
import importlib.util
import os
import shutil
import statistics
import subprocess
import sys
import tempfile
import time
from collections.abc import Callable
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT))

from sdflang import load  # noqa: E402
from sdflang.backends import Options, emit  # noqa: E402
from sdflang.backends.runners import c_compiler, flat_params  # noqa: E402

EXAMPLE = ROOT / "examples" / "dataset" / "gyroid_3d.sdf"
HAND = ROOT / "bench" / "hand"
C_FLAGS = ("-O3", "-march=native", "-std=c99", "-fno-math-errno", "-fno-trapping-math", "-fPIC", "-shared")  # spec/abi.md
CL_OPTIONS = ["-cl-std=CL1.2"]
TARGET = 0.8  # generated / hand-written scalar code, in evals per second
RTOL, ATOL = 1e-5, 1e-6  # |values| <= (3 + |t|) / eta = 0.042
C_WRAPPER = """#include "gen.h"
void sdf_batch(const float *pts, float *out, long n, const gyroid_3d_params *params) {
    for (long i = 0; i < n; ++i) {
        out[i] = gyroid_3d_eval(pts[3 * i], pts[3 * i + 1], pts[3 * i + 2], params);
    }
}
"""
TRIVIAL_CL = "__kernel void warm_up(__global float *x) { x[get_global_id(0)] = 1.0f; }\n"


def progress(text: str) -> None:
    print(f"... {text}", file=sys.stderr, flush=True)


def grid(n: int) -> np.ndarray:
    """The n^3 points of a regular grid in [-1, 1]^3 as an (n^3, 3) float32 array, x slowest."""
    g = np.linspace(-1.0, 1.0, n, dtype=np.float32)
    return np.stack(np.meshgrid(g, g, g, indexing="ij"), axis=-1).reshape(-1, 3).copy()


def check(what: str, got: np.ndarray, want: np.ndarray) -> None:
    """Stop the benchmark if two results disagree: timing wrong code says nothing."""
    if not np.allclose(got, want, rtol=RTOL, atol=ATOL):
        worst = float(np.max(np.abs(got.astype(np.float64) - want)))
        raise SystemExit(f"error: {what} disagree (max |difference| {worst:.3g}); not timing them")


Times = dict[object, list[float]]  # kernel -> its wall time in each round, in seconds


def race(runs: dict, repeats: int) -> Times:
    """Wall time of each callable in each of `repeats` rounds; within a round they run in turns."""
    times: Times = {name: [] for name in runs}
    for _ in range(repeats):
        for name, run in runs.items():
            t0 = time.perf_counter()
            run()
            times[name].append(time.perf_counter() - t0)
    return times


def mevals(times: Times, name, n: int) -> float:
    return n / statistics.median(times[name]) / 1e6


def speedup(times: Times, a, b) -> float:
    """How many times faster a is than b: the median over rounds of time(b) / time(a)."""
    return statistics.median(tb / ta for ta, tb in zip(times[a], times[b]))


def median_ms(run: Callable[[int], None], count: int = 3) -> float:
    """Median wall time of run(i), i = 0 .. count - 1, in milliseconds."""
    times = []
    for i in range(count):
        t0 = time.perf_counter()
        run(i)
        times.append((time.perf_counter() - t0) * 1000.0)
    return statistics.median(times)


# --- C ---------------------------------------------------------------------------------------------
def build_c(source: Path, out: Path) -> ctypes.CDLL:
    proc = subprocess.run([c_compiler(), *C_FLAGS, "-o", str(out), str(source), "-lm"], capture_output=True, text=True)
    if proc.returncode != 0:
        raise SystemExit(f"error: {source.name} does not compile:\n{proc.stderr}")
    return ctypes.CDLL(str(out))


def bench_c(program, pts: np.ndarray, params: np.ndarray, ref: np.ndarray, repeats: int, work: Path) -> dict:
    (work / "gen.h").write_text(emit(program, "gyroid_3d", Options("c")), encoding="utf-8")
    (work / "batch.c").write_text(C_WRAPPER, encoding="utf-8")
    funcs = {"generated": build_c(work / "batch.c", work / "gen.so").sdf_batch,
             "hand": build_c(HAND / "gyroid_3d.c", work / "hand.so").hand_batch}
    outs, runs = {}, {}
    for name, fn in funcs.items():
        fn.argtypes = [ctypes.c_void_p, ctypes.c_void_p, ctypes.c_long, ctypes.c_void_p]
        fn.restype = None
        outs[name] = out = np.empty(len(pts), dtype=np.float32)
        runs[name] = (lambda fn=fn, out=out: fn(pts.ctypes.data, out.ctypes.data, len(pts), params.ctypes.data))
        runs[name]()
    check("generated C and the numpy reference", outs["generated"], ref)
    check("generated and hand-written C", outs["generated"], outs["hand"])
    times = race(runs, repeats)
    return {"generated": mevals(times, "generated", len(pts)), "hand": mevals(times, "hand", len(pts)),
            "ratio": speedup(times, "generated", "hand")}


# --- OpenCL ----------------------------------------------------------------------------------------
def platform_label(platform) -> str:
    """'Debian PoCL 3.1+debian', 'pip PoCL 3.0-rc2' (pocl-binary-distribution) and the like."""
    words = platform.version.split()
    version = next((f"PoCL {words[i + 1]}" for i, w in enumerate(words[:-1]) if w == "PoCL"), platform.name)
    if "debian" in platform.version.lower():
        return f"Debian {version}"
    if "PoCL" in version and importlib.util.find_spec("pocl_binary_distribution") is not None:
        return f"pip {version}"
    return version


def device_label(device) -> str:
    """'LLVM 15.0.6, skylake-avx512' for a PoCL CPU device (its compiler and CPU target), else the name."""
    words = device.platform.version.split()
    llvm = next((f"LLVM {words[i + 1].rstrip(',')}" for i, w in enumerate(words[:-1]) if w == "LLVM"), None)
    hstr = device.version.split("HSTR:")[-1].split()  # pthread-x86_64-pc-linux-gnu-skylake-avx512
    parts = hstr[0].split("-") if hstr else []
    if llvm and len(parts) > 5:
        return f"{llvm}, {'-'.join(parts[5:])}"
    return device.name


KERNELS = {"generated": ("generated", "gyroid_3d_kernel"), "hand": ("hand", "gyroid_3d_hand"),
           "hand float3": ("hand", "gyroid_3d_hand_vec")}  # name: (program, kernel)
JIT_POINTS = 1 << 16  # a multiple of 4096, like 256^3: PoCL picks the same local size for both


def prepare_opencl(cl, device, generated: str, hand: str, pts, params, ref) -> tuple[dict, dict]:
    """Build and check the kernels on one device. Returns, per kernel, a callable running it over
    all the points, and the device's build figures."""
    ctx = cl.Context([device])
    queue = cl.CommandQueue(ctx)
    n = len(pts)

    def build(source: str, *extra: str):
        return cl.Program(ctx, source).build(options=[*CL_OPTIONS, *extra])

    info = {"device": device_label(device)}
    info["init_ms"] = median_ms(lambda i: build(TRIVIAL_CL), 1)  # PoCL loads its kernel library
    # PoCL's cache key covers the preprocessed source and the options: an unused -D makes builds
    # 1 and 2 cache misses like build 0; then the same source again is a cache hit.
    info["cold_ms"] = median_ms(lambda i: build(generated, *([f"-DSDF_BENCH_COLD_BUILD={i}"] if i else [])))
    info["warm_ms"] = median_ms(lambda i: build(generated))
    programs = {"generated": build(generated), "hand": build(hand)}
    mf = cl.mem_flags
    pbuf = cl.Buffer(ctx, mf.READ_ONLY | mf.COPY_HOST_PTR, hostbuf=pts)
    runs, outs = {}, {}
    for name, (program, kernel_name) in KERNELS.items():
        kernel = cl.Kernel(programs[program], kernel_name)
        obuf = cl.Buffer(ctx, mf.WRITE_ONLY, 4 * n)

        def launch(size: int, kernel=kernel, obuf=obuf) -> None:  # keeps obuf alive: kernel args do not
            kernel.set_args(pbuf, obuf, params.tobytes(), np.uint32(size))
            cl.enqueue_nd_range_kernel(queue, kernel, (size,), None).wait()

        if name == "generated":  # its first launch compiles the work-group function
            size = min(JIT_POINTS, n)
            first_ms = median_ms(lambda i, launch=launch, size=size: launch(size), 1)
            info["jit_ms"] = first_ms - median_ms(lambda i, launch=launch, size=size: launch(size))
        runs[name] = (lambda launch=launch: launch(n))
        runs[name]()
        outs[name] = np.empty(n, dtype=np.float32)
        cl.enqueue_copy(queue, outs[name], obuf)
        queue.finish()
    for name, out in outs.items():
        check(f"OpenCL '{name}' and the numpy reference", out, ref)
        if name != "generated":
            check(f"generated and '{name}' OpenCL", outs["generated"], out)
    return runs, info


def bench_opencl(program, pts, params, ref, repeats: int) -> tuple[dict[str, dict], list[str]]:
    """Figures per OpenCL platform (the first device of each), and notes on what is missing. The
    kernels of all platforms run in turns, so the platforms can be compared with each other."""
    try:
        import pyopencl as cl
    except ImportError:
        return {}, ["pyopencl is not installed (pip install pyopencl pocl-binary-distribution): no OpenCL figures"]
    try:
        platforms = cl.get_platforms()
    except cl.Error:
        platforms = []
    generated = emit(program, "gyroid_3d", Options("opencl"))
    hand = (HAND / "gyroid_3d.cl").read_text(encoding="utf-8")
    results, runs, notes = {}, {}, []
    for platform in platforms:
        devices = platform.get_devices()
        label = platform_label(platform)
        if label in results:  # the same ICD registered twice (pyopencl's wheel has its own list)
            notes.append(f"{label} is listed twice by the ICD loader; measured once")
        elif devices:
            progress(f"OpenCL: building and checking on {label}")
            device_runs, results[label] = prepare_opencl(cl, devices[0], generated, hand, pts, params, ref)
            runs.update({(label, name): run for name, run in device_runs.items()})
    if runs:
        progress(f"OpenCL: timing {len(runs)} kernels")
        times = race(runs, repeats)
        first = next(iter(results))
        for label, info in results.items():
            info["mevals"] = {name: mevals(times, (label, name), len(pts)) for name in KERNELS}
            info["ratio"] = {name: speedup(times, (label, "generated"), (label, name)) for name in KERNELS}
            info["vs_first"] = speedup(times, (label, "generated"), (first, "generated"))
    if not results:
        notes.append("no OpenCL platform found: no OpenCL figures")
    if not any(label.startswith("Debian") for label in results):
        notes.append("Debian's PoCL is not installed, so it is not measured "
                     "(apt-get install -y pocl-opencl-icd ocl-icd-libopencl1)")
    return results, notes


# --- report ----------------------------------------------------------------------------------------
def ratio(r: float, target: float | None = None) -> str:
    return f"{r:.2f}x" + (" (below 0.8)" if target is not None and r < target else "")


def print_table(title: str, columns: list[str], rows: list[tuple[str, list[str]]]) -> None:
    width = max(len(name) for name, _ in rows)
    cols = [max(len(c), *(len(cells[i]) for _, cells in rows)) for i, c in enumerate(columns)]
    print(title)
    print(f"  {'':{width}}  " + "  ".join(f"{c:>{w}}" for c, w in zip(columns, cols)))
    for name, cells in rows:
        print(f"  {name:{width}}  " + "  ".join(f"{c:>{w}}" for c, w in zip(cells, cols)))
    print()


def report(args, n: int, load_avg: float, numpy_mevals: float, numpy_runs: int, c: dict, opencl: dict,
           notes: list[str]) -> list[str]:
    """Print the tables; returns the backends where the generated code misses the target."""
    print(f"gyroid_3d ({EXAMPLE.relative_to(ROOT)}), default params, on a {args.n}^3 grid in [-1, 1]^3: "
          f"{n:,} float32 points")
    print(f"Mevals/s = million points per second, median of {args.repeats} runs (numpy: {numpy_runs}); "
          f"generated/hand = median of per-round ratios; {os.cpu_count()} CPUs, load average {load_avg:.1f} at start")
    print(f"All results agree with the numpy reference and with each other (np.allclose, rtol {RTOL:g}, "
          f"atol {ATOL:g}).\n")
    missed = []
    if opencl:
        labels = list(opencl)
        figs = [opencl[k] for k in labels]
        rows = [("device", [f["device"] for f in figs])]
        for name, text in (("generated", "generated gyroid_3d_kernel"), ("hand", "hand-written, scalar"),
                           ("hand float3", "hand-written, float3 sin/cos")):
            rows.append((f"{text}, Mevals/s", [f"{f['mevals'][name]:.1f}" for f in figs]))
        rows.append(("generated / hand scalar", [ratio(f["ratio"]["hand"], TARGET) for f in figs]))
        rows.append(("generated / hand float3", [ratio(f["ratio"]["hand float3"]) for f in figs]))
        if len(labels) > 1:
            rows.append((f"generated, speed vs {labels[0]}", [ratio(f["vs_first"]) for f in figs]))
        rows.append(("build generated, cold cache, ms", [f"{f['cold_ms']:.0f}" for f in figs]))
        rows.append(("build generated, warm cache, ms", [f"{f['warm_ms']:.0f}" for f in figs]))
        rows.append(("first launch (work-group JIT), ms", [f"{f['jit_ms']:.0f}" for f in figs]))
        rows.append(("PoCL start-up (first build), ms", [f"{f['init_ms']:.0f}" for f in figs]))
        print_table("OpenCL: kernel time, default local size", labels, rows)
        missed += [k for k in labels if opencl[k]["ratio"]["hand"] < TARGET]
    print_table(f"C: one thread, {Path(c_compiler()).name} {' '.join(C_FLAGS)}, called through ctypes", ["Mevals/s"], [
        ("generated gyroid_3d_eval, batch loop", [f"{c['generated']:.1f}"]),
        ("hand-written, same loop", [f"{c['hand']:.1f}"]),
        ("generated / hand", [ratio(c["ratio"], TARGET)]),
    ])
    if c["ratio"] < TARGET:
        missed.append("C")
    print_table("numpy reference evaluator (Program.evaluate, float32)", ["Mevals/s"],
                [("reference", [f"{numpy_mevals:.1f}"])])
    for note in notes:
        print(f"note: {note}")
    print(f"target: generated >= {TARGET}x hand-written scalar code: "
          + ("met everywhere" if not missed else f"MISSED on {', '.join(missed)}"))
    return missed


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--n", type=int, default=256, help="grid points per axis (default 256)")
    parser.add_argument("--repeats", type=int, default=5, help="timed runs of each kernel (default 5)")
    args = parser.parse_args()
    if args.n < 1 or args.repeats < 1:
        parser.error("--n and --repeats must be at least 1")

    if "pyopencl" in sys.modules:
        raise SystemExit("error: pyopencl was imported before the PoCL cache could be redirected")
    work = Path(tempfile.mkdtemp(prefix="sdflang-bench-"))
    os.environ["POCL_CACHE_DIR"] = str(work / "pocl-cache")  # empty: the first build is cold
    os.environ["PYOPENCL_NO_CACHE"] = "1"  # pyopencl's binary cache would hide the build
    os.environ.setdefault("PYOPENCL_COMPILER_OUTPUT", "0")
    t_start = time.perf_counter()
    load_avg = os.getloadavg()[0]
    try:
        program = load(EXAMPLE)
        params = flat_params(program, program.param_values(), np.float32)
        pts = grid(args.n)
        progress("numpy reference")
        numpy_times = []
        for _ in range(min(args.repeats, 3)):  # only for context: fewer runs
            t0 = time.perf_counter()
            ref = program.evaluate(pts)
            numpy_times.append(time.perf_counter() - t0)
        progress("C")
        c = bench_c(program, pts, params, ref, args.repeats, work)
        opencl, notes = bench_opencl(program, pts, params, ref, args.repeats)
    finally:
        shutil.rmtree(work, ignore_errors=True)
    numpy_mevals = len(pts) / statistics.median(numpy_times) / 1e6
    missed = report(args, len(pts), load_avg, numpy_mevals, len(numpy_times), c, opencl, notes)
    print(f"total time {time.perf_counter() - t_start:.0f} s")
    return 1 if missed else 0


if __name__ == "__main__":
    sys.exit(main())
