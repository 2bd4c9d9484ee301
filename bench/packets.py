"""The CPU tracer's evaluation rate against the grid kernel's, on every example.

    .venv/bin/python bench/packets.py [--size 256] [--grid 96] [--repeat 3] [--markdown] [--only NAME]

For each example entry (bench/tracer.py's view of it), in one run on one device: the generated
`P_gridv` kernel on a grid of --grid^3 points over the view's box (kernel time only, warm; what
depends on y and z only is computed once per row of 128 points), the same grid through
`P_evalv` (16 points per call, every coordinate in lanes, nothing computed once per row: the
rate any tracer's points can get, since a ray's points differ in every coordinate), the
per-ray tracer (`sdf_trace`) and the packet tracer (`sdf_trace_packet`, spec/render.md
"Packets") on a --size^2 `fixed` render. The rates are field evaluations per second: the grid's
points, the renders' march evaluations (the normals' six per hit are not counted) over the
image's kernel time. Each figure is the best of --repeat rounds over all of them. The last
columns give the packet tracer's rate as a fraction of `P_gridv`'s and `P_evalv`'s, the same
with the normals' six evaluations per surface hit counted, and whether the packet render is the
per-ray render bit for bit (colours, depths, normals and counts).
"""

from __future__ import annotations

import argparse
import sys
import time
from dataclasses import replace
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT))

import sdflang  # noqa: E402
from sdflang import render as R  # noqa: E402
from sdflang.backends import Options, emit, runners  # noqa: E402
from sdflang.backends.emitter import GRIDV_RUN, default_prefix, symbol  # noqa: E402

sys.path.insert(0, str(ROOT / "bench"))
from tracer import VIEWS, _opts  # noqa: E402


def _source(program, entry: str) -> str:
    """The entry's OpenCL file and a grid kernel through P_evalv: P_gridv's points, but every
    coordinate in lanes and nothing computed once per row (the rate a tracer's points can get)."""
    p = default_prefix(entry)
    return emit(program, entry, Options("opencl")) + f"""
__kernel void grid_evalv(__global float *values, const {p}_params params, const float ox, const float oy,
                         const float oz, const float sx, const float sy, const float sz, const uint nx,
                         const uint ny, const uint nz) {{
    const uint start = (uint)get_global_id(0) * {GRIDV_RUN}u, j = (uint)get_global_id(1), k = (uint)get_global_id(2);
    const float16 py = (float16)(oy + sy * (float)j), pz = (float16)(oz + sz * (float)k);
    __global float *row = values + ((size_t)k * ny + j) * nx;
    for (uint i0 = start; i0 + 16u <= nx && i0 < start + {GRIDV_RUN}u; i0 += 16u) {{
        const float16 px = ox + sx * convert_float16((uint16)(i0) + (uint16)(0u, 1u, 2u, 3u, 4u, 5u, 6u, 7u, 8u, 9u,
                                                                             10u, 11u, 12u, 13u, 14u, 15u));
        vstore16({symbol(p, "eval")}v(px, py, pz, &params), 0, row + i0);
    }}
}}
"""


def grid_seconds(program, entry: str, half: float, n: int, kernel_name: str | None) -> float:
    """One run of P_gridv (kernel_name None) or grid_evalv over n^3 points of the box
    [-half, half]^3 (n a multiple of 16): kernel seconds."""
    import pyopencl as cl

    ctx, queue = runners.opencl_context()
    prog = runners.build_opencl(_source(program, entry))
    kernel = cl.Kernel(prog, kernel_name or symbol(default_prefix(entry), "gridv"))
    struct = runners.flat_params(program, program.param_values(None), np.float32)
    buf = cl.Buffer(ctx, cl.mem_flags.WRITE_ONLY, 4 * n**3)
    o, s = np.float32(-half), np.float32(2.0 * half / (n - 1))
    kernel.set_args(buf, struct.tobytes() if program.params else np.zeros(1, np.int32).tobytes(), o, o, o, s, s, s,
                    np.uint32(n), np.uint32(n), np.uint32(n))
    t0 = time.perf_counter()
    cl.enqueue_nd_range_kernel(queue, kernel, (-(-n // GRIDV_RUN), n, n), runners.gridv_local_size(n))
    queue.finish()
    return time.perf_counter() - t0


def identical(a, b) -> bool:
    return all(np.array_equal(np.ascontiguousarray(getattr(a, k)).view(np.uint8), np.ascontiguousarray(getattr(b, k)).view(np.uint8))
               for k in ("rgb", "hit", "depth", "normal", "evals", "steps"))


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--size", type=int, default=256)
    ap.add_argument("--grid", type=int, default=96, help="points along each side (a multiple of 16)")
    ap.add_argument("--repeat", type=int, default=3)
    ap.add_argument("--markdown", action="store_true")
    ap.add_argument("--only", help="only the entries whose file or entry name contains this")
    args = ap.parse_args()
    head = ["example", "entry", "evals/px", "P_gridv Mevals/s", "P_evalv Mevals/s", "per-ray Mevals/s", "packets Mevals/s",
            "packets vs per-ray", "packets / P_gridv", "packets / P_evalv", "with normals / P_evalv", "bit for bit"]
    print(("| " + " | ".join(head) + " |\n|---|---|" + "---:|" * (len(head) - 2)) if args.markdown else "  ".join(head))
    for path in sorted(ROOT.glob("examples/**/*.sdf")):
        rel = str(path.relative_to(ROOT / "examples"))
        prog = sdflang.load(path)
        for e in prog.entries:
            if args.only and args.only not in rel and args.only not in e.name:
                continue
            half = VIEWS.get(rel, 1.0)
            opts = _opts(args.size, "fixed", half)
            try:
                R.render(prog, e.name, None, replace(opts, width=16, height=16), progress=False)
            except sdflang.SdfError as exc:
                print(f"{rel}:{e.name}: {exc.diagnostics[0].message}")
                continue
            grids = {k: grid_seconds(prog, e.name, half, args.grid, k) for k in (None, "grid_evalv")}  # warm: PoCL compiles
            best = {}
            for _ in range(args.repeat):
                for k in grids:
                    grids[k] = min(grids[k], grid_seconds(prog, e.name, half, args.grid, k))
                for packets in (False, True):
                    r = R.render(prog, e.name, None, replace(opts, packets=packets), progress=False)
                    if packets not in best or r.stats["march_ms"] < best[packets].stats["march_ms"]:
                        best[packets] = r
            rate = {k: r.stats["sdf_evals"] / r.stats["march_ms"] / 1e3 for k, r in best.items()}
            gridv, evalv = (args.grid**3 / grids[k] / 1e6 for k in (None, "grid_evalv"))
            r = best[True]  # the normals' six evaluations per surface hit too
            everything = (r.stats["sdf_evals"] + 6 * int((r.hit == 1).sum())) / r.stats["march_ms"] / 1e3
            cells = [rel, e.name, f"{best[False].stats['evals_per_pixel']:.1f}", f"{gridv:.1f}", f"{evalv:.1f}",
                     f"{rate[False]:.1f}", f"{rate[True]:.1f}",
                     f"{best[False].stats['march_ms'] / best[True].stats['march_ms']:.2f}x", f"{rate[True] / gridv:.2f}",
                     f"{rate[True] / evalv:.2f}", f"{everything / evalv:.2f}", "yes" if identical(best[False], best[True]) else "NO"]
            print(("| " + " | ".join(cells) + " |") if args.markdown else "  ".join(cells), flush=True)


if __name__ == "__main__":
    main()
