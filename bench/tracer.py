"""The seed's Table 1, reproduced on this machine's OpenCL device, and rays per second.

    .venv/bin/python bench/tracer.py [--size 384] [--repeat 3] [--markdown] [--examples]

Renders examples/scenes/multiscale_particles.sdf with every step strategy in one run on one
device, plus the reference (tiny fixed steps), and prints the kernel time (best of --repeat),
field and gradient evaluations per pixel, PSNR and hit/miss mismatch against the reference, and
the ratio of each strategy's kernel time to `fixed`'s. The repeats are rounds over all the
strategies, so a change in the machine's speed affects them alike. --examples also reports rays per second
of a 512x512 `fixed` render of every example (a view fitted to each one's cell size).
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT))

import sdflang  # noqa: E402
from sdflang import render as R  # noqa: E402
from sdflang.tables import strategy_names  # noqa: E402

STRATEGIES = strategy_names()  # every strategy but the reference (sdflang/tables.py), every-N at 10, 100, 500
STRATEGIES += [s + " (central differences)" for s in ("every-100", "gated-fmod", "gated-level")]
STRATEGIES += [s + " (no overlap check)" for s in ("bisection", "every-100", "gated-fmod", "gated-level")]

# A view per example: (box half-size, camera eye at the box's corner direction).
VIEWS = {
    "dataset/gyroid_1d.sdf": 0.1, "dataset/gyroid_3d.sdf": 0.2, "dataset/gyroid_5d.sdf": 0.3,
    "dataset/fibers_2d.sdf": 0.15, "dataset/porous_28d.sdf": 0.5, "dataset/spheres_2d.sdf": 0.3,
}


def _opts(size: int, strategy: str, half: float = 1.0) -> R.RenderOptions:
    unchecked = strategy.endswith(" (no overlap check)")
    central = strategy.endswith(" (central differences)")
    name, n = R.parse_strategy(strategy.removesuffix(" (no overlap check)").removesuffix(" (central differences)"))
    eye = tuple(half * c for c in (2.2, 1.7, 2.6))
    return R.RenderOptions(width=size, height=size, strategy=name, every_n=n,
                           box=(-half, -half, -half, half, half, half), camera=R.Camera(eye=eye),
                           overlap_check=not unchecked, gradient="central" if central else "forward")


def table1(size: int, repeat: int, markdown: bool) -> None:
    prog = sdflang.load(ROOT / "examples/scenes/multiscale_particles.sdf")
    ref = R.render(prog, None, None, _opts(size, "reference"), progress=False)
    rows = []
    best_of: dict = {}
    for _ in range(repeat):  # rounds over all strategies, so drift in the machine's speed hits all alike
        for s in STRATEGIES:
            r = R.render(prog, None, None, _opts(size, s), progress=False)
            if s not in best_of or r.stats["kernel_ms"] < best_of[s].stats["kernel_ms"]:
                best_of[s] = r
    for s in STRATEGIES:
        best = best_of[s]
        cmp = R.compare(best, ref)
        rows.append((s, best.stats["kernel_ms"], best.stats["evals_per_pixel"], best.stats["gradient_evals_per_pixel"],
                     cmp["psnr"], cmp["hit_mismatch"]))
    fixed_ms, fixed_ev = rows[0][1], rows[0][2]
    device = ref.stats["device"]
    head = ["strategy", "kernel ms", "vs fixed", "evals/px", "evals vs fixed", "grad checks/px", "PSNR dB",
            "hit/miss differ"]
    print(f"multiscale_particles, {size}x{size}, device: {device}, best of {repeat}")
    if markdown:
        print("| " + " | ".join(head) + " |")
        print("|---|" + "---:|" * (len(head) - 1))
    else:
        print(f"{head[0]:>36}" + "".join(f"{h:>16}" for h in head[1:]))
    for s, ms, ev, gr, ps, mm in rows:
        cells = [s, f"{ms:.1f}", f"{ms / fixed_ms:.2f}x", f"{ev:.1f}", f"{ev / fixed_ev:.2f}x", f"{gr:.2f}",
                 "inf" if ps == float("inf") else f"{ps:.1f}", f"{100 * mm:.3f}%"]
        print(("| " + " | ".join(cells) + " |") if markdown else f"{cells[0]:>36}" + "".join(f"{c:>16}" for c in cells[1:]))


def rays_per_second(markdown: bool) -> None:
    paths = sorted(ROOT.glob("examples/**/*.sdf"))
    if markdown:
        print("| example | entry | rays/s (512x512, fixed) | evals/px |")
        print("|---|---|---:|---:|")
    for path in paths:
        rel = str(path.relative_to(ROOT / "examples"))
        prog = sdflang.load(path)
        for e in prog.entries:
            try:
                res = R.render(prog, e.name, None, _opts(512, "fixed", VIEWS.get(rel, 1.0)), progress=False)
            except sdflang.SdfError as exc:
                print(f"{rel}:{e.name}: {exc.diagnostics[0].message}")
                continue
            rps, ev = res.stats["rays_per_s"], res.stats["evals_per_pixel"]
            print(f"| `{rel}` | {e.name} | {rps:,.0f} | {ev:.1f} |" if markdown else f"{rel:36} {e.name:22} {rps:14,.0f} rays/s {ev:8.1f} evals/px")


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--size", type=int, default=384)
    ap.add_argument("--repeat", type=int, default=3)
    ap.add_argument("--markdown", action="store_true")
    ap.add_argument("--examples", action="store_true")
    args = ap.parse_args()
    table1(args.size, args.repeat, args.markdown)
    if args.examples:
        rays_per_second(args.markdown)


if __name__ == "__main__":
    main()
