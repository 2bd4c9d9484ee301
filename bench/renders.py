"""A fit's renders: candidates one `render` each against one `render_many` pipeline.

    .venv/bin/python bench/renders.py [--size 128] [--candidates 32] [--repeat 3] [--markdown]

For each dataset problem (bench/fit.py's box and camera), --candidates params drawn uniformly in
the middle half of each declared range (`default_rng(0)`), rendered at --size^2 three ways in one
run: `render` per candidate (what a fit to an image did before, and what `sdfc render` does),
`render_many` with the queue finished after each candidate (no overlap: one kernel build, one set
of buffers), and `render_many` itself (each candidate's bound computed while the device traces the
one before). Milliseconds per render, best of --repeat rounds; the analysis column is the static
analysis at each candidate's params (`bounds.at_point`) alone, which every route runs once per
render; the last column says whether every image is `render`'s bit for bit.
"""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT))

import sdflang  # noqa: E402
from sdflang import render as R  # noqa: E402
from sdflang import render_batch  # noqa: E402
from sdflang.bounds import at_point  # noqa: E402
from sdflang.fit import default_camera, make_space  # noqa: E402

PROBLEMS = ["gyroid_1d", "fibers_2d", "gyroid_3d", "spheres_2d", "gyroid_5d", "porous_28d"]
BOX = (-0.15,) * 3 + (0.15,) * 3


def measure(name: str, size: int, n: int, repeat: int) -> dict:
    prog = sdflang.load(ROOT / "examples" / "dataset" / f"{name}.sdf")
    space = make_space(prog, None, None)
    U = np.random.default_rng(0).uniform(0.25, 0.75, size=(n, space.dim))
    cands = [space.values(u) for u in U]
    opts = R.RenderOptions(width=size, height=size, box=BOX, camera=default_camera(BOX))
    R.render(prog, None, cands[0], opts, progress=False)  # build and warm the kernel
    best = {"render": np.inf, "many, no overlap": np.inf, "render_many": np.inf, "analysis": np.inf}
    same = True
    for _ in range(repeat):
        t = time.perf_counter()
        singles = [R.render(prog, None, c, opts, progress=False).rgb for c in cands]
        best["render"] = min(best["render"], time.perf_counter() - t)
        t = time.perf_counter()
        render_batch.render_many(prog, None, cands, opts, overlap=False)
        best["many, no overlap"] = min(best["many, no overlap"], time.perf_counter() - t)
        t = time.perf_counter()
        many = render_batch.render_many(prog, None, cands, opts)
        best["render_many"] = min(best["render_many"], time.perf_counter() - t)
        t = time.perf_counter()
        for c in cands:
            at_point(prog, None, prog.param_values(c))
        best["analysis"] = min(best["analysis"], time.perf_counter() - t)
        same &= all(np.array_equal(a, b) for a, b in zip(singles, many))
    row = {k: v / n * 1000.0 for k, v in best.items()}
    row.update(problem=name, same=same)
    return row


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--size", type=int, default=128)
    ap.add_argument("--candidates", type=int, default=32)
    ap.add_argument("--repeat", type=int, default=3)
    ap.add_argument("--markdown", action="store_true")
    args = ap.parse_args(argv)
    rows = []
    for name in PROBLEMS:
        row = measure(name, args.size, args.candidates, args.repeat)
        rows.append(row)
        print(f"{name:12s} render {row['render']:7.1f} ms  no overlap {row['many, no overlap']:7.1f}  "
              f"render_many {row['render_many']:7.1f}  analysis {row['analysis']:7.1f}  same {row['same']}",
              file=sys.stderr, flush=True)
    if args.markdown:
        print("| problem | render ms | render_many, no overlap ms | render_many ms | vs render | analysis ms | same images |")
        print("|---|---:|---:|---:|---:|---:|---|")
        for r in rows:
            print(f"| {r['problem']} | {r['render']:.1f} | {r['many, no overlap']:.1f} | {r['render_many']:.1f} | "
                  f"{r['render'] / r['render_many']:.2f}x | {r['analysis']:.1f} | {'yes' if r['same'] else 'NO'} |")
    return 0 if all(r["same"] for r in rows) else 1


if __name__ == "__main__":
    sys.exit(main())
