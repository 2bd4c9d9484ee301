"""Grid throughput: generated code against hand-tuned code for gyroid_3d and spheres_2d.

Evaluates examples/dataset/gyroid_3d.sdf and spheres_2d.sdf at their default params on the
N^3 grid -1 + (2 / (N - 1)) * (i, j, k) (N = 256 by default: 16.8 M points, float32) and
reports Mevals/s (the median over rounds) and the ratio to the best hand-tuned C, for:

- C, hand-tuned (bench/hand/tuned.c), with the flags of issue #7's best C:
  `-O3 -march=native -ffast-math -fdisable-tree-sincos -mprefer-vector-width=512 -fopenmp`
  (glibc's vector sinf/cosf, every core);
- C, generated `P_grid` under `--math fast` (the default), `--math native` and `--math precise`,
  compiled with the flags spec/abi.md recommends: `-O3 -march=native -std=c99 -fno-math-errno
  -fno-trapping-math -mprefer-vector-width=512 -fopenmp`, plus `-ffp-contract=fast` for native
  (fused multiply-adds, which the hand-tuned C's -ffast-math also allows);
- OpenCL on the first platform (PoCL here), the generated `P_gridv` kernel (16 lanes, 128 points
  per work-item) and `P_grid` kernel (one point per work-item, with the default work-group size
  of sdflang.backends.runners, GRID_LOCAL_SIZE) under each `--math` mode, and the hand-tuned
  kernels of bench/hand/tuned.cl; `--local-sizes` also times other work-group sizes of P_grid;
- the numpy reference evaluator (Program.evaluate, float32), precise and fast, on the grid's
  points (made once, not timed).

Every result is compared with the numpy reference before anything is timed. All variants of
one SDF run in turns, round after round, and a ratio is the median over rounds of the ratio
within a round, so load from other processes hits every side alike. A variant's turn in a round
runs it repeatedly for about 0.1 s (MIN_TURN; the count fixed once, from a first run) and takes
the mean: one run of a C grid is 9 ms. Each turn follows a
pause (the previous variant's threads go idle) and an untimed run of the same variant: after a
pause this machine runs slower for a while (numpy read 124 Mevals/s after 0.25 s of sleep, 56
after 3 s), which would otherwise charge every variant its own restart. The targets of issue #7
(generated OpenCL >= 0.5x and generated C >= 0.9x the best hand-tuned C for both SDFs; numpy
>= 100 Mevals/s on gyroid_3d) are printed as met or missed, the C one for fast and for native.

Run: .venv/bin/python bench/throughput.py [--n 256] [--repeats 7] [--local-sizes]
"""

from __future__ import annotations

import argparse
import ctypes
import os
import platform
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

# OpenMP's threads spin for a while after each parallel region by default, which takes the cores
# from the OpenCL variant timed next; passive waiting keeps the turns independent (set before
# any OpenMP library is loaded)
os.environ.setdefault("OMP_WAIT_POLICY", "passive")

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT))

from sdflang import load  # noqa: E402
from sdflang.backends import Options, emit, runners  # noqa: E402
from sdflang.backends.runners import c_compiler, flat_params  # noqa: E402

HAND = ROOT / "bench" / "hand"
HAND_C_FLAGS = ["-O3", "-march=native", "-ffast-math", "-fdisable-tree-sincos", "-mprefer-vector-width=512",
                "-fopenmp", "-fPIC", "-shared"]
GEN_C_FLAGS = ["-O3", "-march=native", "-std=c99", "-fno-math-errno", "-fno-trapping-math", "-mprefer-vector-width=512",
               "-fopenmp", "-fPIC", "-shared"]
# --math native lets the compiler fuse multiplies and adds: GCC needs the flag (spec/abi.md)
NATIVE_C_FLAGS = ["-ffp-contract=fast"]
SDFS = {"gyroid_3d": ["eta", "a", "t"], "spheres_2d": ["eta", "r"]}
TOL = {"fast": 2e-5, "precise": 2e-5, "native": 2e-4}  # |difference| / (1 / eta) against the reference
MIN_TURN = 0.1  # seconds of runs in each timed turn (the mean of its runs is the turn's time)


def progress(text: str) -> None:
    print(f"... {text}", file=sys.stderr, flush=True)


def grid_points(n: int) -> np.ndarray:
    """The grid's points in the P_grid order (x fastest), float32, computed as P_grid does."""
    s = np.float32(2.0 / (n - 1))
    c = np.float32(-1.0) + s * np.arange(n, dtype=np.float32)
    z, y, x = np.meshgrid(c, c, c, indexing="ij")
    return np.stack([x, y, z], axis=-1).reshape(-1, 3)


def build(cmd: list[str]) -> None:
    proc = subprocess.run(cmd, capture_output=True, text=True)
    if proc.returncode != 0:
        raise SystemExit(f"error: {' '.join(cmd)}\n{proc.stderr}")


def c_runs(name: str, program, n: int, work: Path) -> dict:
    """Callables that fill a (n^3,) array: hand-tuned C, generated C (fast, precise)."""
    vals = program.param_values(None)
    params = [float(vals[p][0]) for p in SDFS[name]]
    s, o = 2.0 / (n - 1), -1.0
    runs = {}
    hand = work / "tuned.so"
    if not hand.exists():
        build([c_compiler(), *HAND_C_FLAGS, "-o", str(hand), str(HAND / "tuned.c"), "-lm"])
    lib = ctypes.CDLL(str(hand))
    fn = getattr(lib, f"tuned_{name.split('_')[0]}_grid")
    fn.restype = None
    fn.argtypes = [ctypes.c_void_p] + [ctypes.c_float] * (len(params) + 4) + [ctypes.c_long] * 3
    runs["C hand-tuned"] = lambda out, fn=fn: fn(out.ctypes.data, *params, o, o, o, s, n, n, n)
    for math in ("fast", "native", "precise"):
        header = work / f"{name}_{math}.h"
        header.write_text(emit(program, name, Options("c", math=math)), encoding="utf-8")
        src = work / f"{name}_{math}.c"
        src.write_text(f'#include "{header.name}"\n'
                       f"void batch(float *v, const {name}_params *p, float o, float s, long n) {{\n"
                       f"    {name}_grid(v, p, o, o, o, s, s, s, n, n, n);\n}}\n", encoding="utf-8")
        so = work / f"{name}_{math}.so"
        build([c_compiler(), *GEN_C_FLAGS, *(NATIVE_C_FLAGS if math == "native" else []), "-o", str(so), str(src), "-lm"])
        g = ctypes.CDLL(str(so)).batch
        g.restype = None
        g.argtypes = [ctypes.c_void_p, ctypes.c_void_p, ctypes.c_float, ctypes.c_float, ctypes.c_long]
        struct = flat_params(program, vals, np.float32)
        runs[f"C generated, --math {math}"] = (
            lambda out, g=g, struct=struct: g(out.ctypes.data, struct.ctypes.data, o, s, n))
    return runs


def opencl_runs(name: str, program, n: int, local_sizes: bool) -> tuple[dict, str]:
    import pyopencl as cl

    ctx, queue = runners.opencl_context()
    vals = program.param_values(None)
    struct = flat_params(program, vals, np.float32)
    s, o = np.float32(2.0 / (n - 1)), np.float32(-1.0)
    buf = cl.Buffer(ctx, cl.mem_flags.WRITE_ONLY, 4 * n**3)  # the kernels' argument until run replaces it
    runs = {}
    cpu = bool(ctx.devices[0].type & cl.device_type.CPU)

    def launch(kernel, local, lanes=1):
        def run(out):
            # on a CPU device the kernel writes into `out` itself, as the C functions do (one
            # device buffer serves every run elsewhere)
            dest = runners.output_buffer(ctx, out) if cpu else buf
            kernel.set_arg(0, dest)
            cl.enqueue_nd_range_kernel(queue, kernel, (-(-n // lanes), n, n), local)
            runners.read_back(queue, dest, out)
        return run

    default = runners.grid_local_size(ctx.devices[0], (n, n, n))
    for math in ("fast", "native", "precise"):
        prog = runners.build_opencl(emit(program, name, Options("opencl", math=math)))
        kv = cl.Kernel(prog, f"{name}_gridv")
        kv.set_args(buf, struct.tobytes(), o, o, o, s, s, s, np.uint32(n), np.uint32(n), np.uint32(n))
        runs[f"OpenCL generated P_gridv (16 lanes, 128 points per work-item), --math {math}"] = launch(kv, runners.gridv_local_size(n), runners.GRIDV_RUN)
        k = cl.Kernel(prog, f"{name}_grid")
        k.set_args(buf, struct.tobytes(), o, o, o, s, s, s, np.uint32(n), np.uint32(n), np.uint32(n))
        runs[f"OpenCL generated P_grid, --math {math}"] = launch(k, default)
        if local_sizes and math == "fast":
            most = k.get_work_group_info(cl.kernel_work_group_info.WORK_GROUP_SIZE, ctx.devices[0])
            for local in (None, (16, 1, 1), (64, 1, 1), (128, 1, 1), (256, 1, 1), (16, 16, 1), (8, 8, 4)):
                if local != default and (local is None or (int(np.prod(local)) <= most and n % max(local) == 0)):
                    runs[f"OpenCL generated, fast, local {local}"] = launch(k, local)
    hand = cl.Program(ctx, (HAND / "tuned.cl").read_text()).build(options=["-cl-std=CL1.2"])
    k = cl.Kernel(hand, f"tuned_{name.split('_')[0]}_grid")
    params = [np.float32(vals[p][0]) for p in SDFS[name]]
    k.set_args(buf, *params, o, o, o, s)
    runs["OpenCL hand-tuned"] = launch(k, default)
    return runs, runners.opencl_device_name()


def numpy_runs(program, pts: np.ndarray) -> dict:
    return {f"numpy reference, {math}": (lambda out, math=math: out.__setitem__(
        slice(None), program.evaluate(pts, math=math))) for math in ("precise", "fast")}


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--n", type=int, default=256)
    ap.add_argument("--repeats", type=int, default=7)
    ap.add_argument("--local-sizes", action="store_true", help="also time other OpenCL work-group sizes")
    args = ap.parse_args()
    n = args.n
    pts = grid_points(n)
    met = True
    print(f"# Grid throughput, {n}^3 = {n**3 / 1e6:.1f} M points, float32, median of {args.repeats} rounds")
    print(f"# CPU: {platform.processor() or platform.machine()}, {os.cpu_count()} logical cores; "
          f"C compiler: {c_compiler()}")
    with tempfile.TemporaryDirectory() as tmp:
        work = Path(tmp)
        for name in SDFS:
            program = load(ROOT / "examples" / "dataset" / f"{name}.sdf")
            progress(f"{name}: the numpy reference")
            ref = program.evaluate(pts).astype(np.float64)
            scale = 1.0 / float(program.param_values(None)["eta"][0])
            runs = c_runs(name, program, n, work)
            try:
                cl_runs, device = opencl_runs(name, program, n, args.local_sizes)
                runs.update(cl_runs)
            except runners.BackendUnavailable as exc:
                device = f"none ({exc.diagnostics[0].message})"
            runs.update(numpy_runs(program, pts))
            out = {k: np.empty(n**3, dtype=np.float32) for k in runs}
            for k, run in runs.items():
                progress(f"{name}: checking {k}")  # noqa
                run(out[k])
                math = next((m for m in TOL if m in k), "precise")
                tol = 1e-3 if "hand" in k else TOL[math]
                worst = float(np.max(np.abs(out[k] - ref))) / scale
                if not worst <= tol:
                    raise SystemExit(f"error: {name}, {k}: differs from the reference by {worst:.3g} / eta")
            times: dict[str, list[float]] = {k: [] for k in runs}
            reps = {}  # runs per timed turn: enough for about MIN_TURN seconds (one C run of gyroid_3d is 9 ms)
            for k, run in runs.items():
                t0 = time.perf_counter()
                run(out[k])
                reps[k] = max(1, min(50, round(MIN_TURN / max(time.perf_counter() - t0, 1e-6))))
            for r in range(args.repeats):
                progress(f"{name}: round {r + 1} of {args.repeats}")
                for k, run in runs.items():
                    time.sleep(0.25)  # the previous variant's threads (OpenMP, PoCL) go idle first
                    run(out[k])  # then an untimed run: the pause leaves this machine slow to restart
                    t0 = time.perf_counter()
                    for _ in range(reps[k]):
                        run(out[k])
                    times[k].append((time.perf_counter() - t0) / reps[k])
            base = "C hand-tuned"
            print(f"\n## {name} (OpenCL device: {device})\n")
            print("| implementation | Mevals/s | / hand-tuned C |")
            print("|---|---:|---:|")
            for k in runs:
                rate = n**3 / statistics.median(times[k]) / 1e6
                ratio = statistics.median(tb / ta for ta, tb in zip(times[k], times[base]))
                print(f"| {k} | {rate:.0f} | {ratio:.2f}x |")
            ratio = {k: statistics.median(tb / ta for ta, tb in zip(times[k], times[base])) for k in runs}
            goals = [("OpenCL generated P_gridv (16 lanes, 128 points per work-item), --math fast", 0.5),
                     ("C generated, --math fast", 0.9), ("C generated, --math native", 0.9)]
            for k, goal in goals:
                if k in ratio:
                    ok = ratio[k] >= goal
                    met &= ok
                    print(f"\ntarget {k} >= {goal}x hand-tuned C: {'met' if ok else 'MISSED'} ({ratio[k]:.2f}x)")
            if name == "gyroid_3d":
                rate = n**3 / statistics.median(times["numpy reference, precise"]) / 1e6
                ok = rate >= 100
                met &= ok
                print(f"target numpy reference >= 100 Mevals/s: {'met' if ok else 'MISSED'} ({rate:.0f})")
    return 0 if met else 1


if __name__ == "__main__":
    sys.exit(main())
