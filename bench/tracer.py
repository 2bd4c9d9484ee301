"""The seed's Table 1, reproduced on this machine's OpenCL device, and rays per second.

    .venv/bin/python bench/tracer.py [--size 384] [--repeat 3] [--markdown] [--examples] [--local]

Renders examples/scenes/multiscale_particles.sdf with every step strategy in one run on one
device, plus the reference (tiny fixed steps), and prints the kernel time (best of --repeat),
field and gradient evaluations per pixel, PSNR and hit/miss mismatch against the reference, and
the ratio of each strategy's kernel time to `fixed`'s. The repeats are rounds over all the
strategies, so a change in the machine's speed affects them alike. --examples reports rays per second
instead, of a 512x512 `fixed` render of every example (the packet tracer on a CPU device) (a view fitted to each one's cell size). --local
compares `local` with `fixed` on the scenes its targets name (spec/render.md, "local").

Table 1 runs every strategy on the per-ray kernel (`--packets off`, the seed's kernel shape, so
the strategies compare as algorithms) and adds `fixed (packets)`, the packet tracer that CPU
devices run by default (spec/render.md, "Packets"). --local runs both as a user gets them
(fixed on packets where the device is a CPU; local's probe prices that).

`local`'s kernel time includes its probes, the pricing of its map and the map; its "overhead"
column counts them at their measured cost, in field evaluations per pixel: their kernel seconds
over the time of one field evaluation in the same run's `fixed` render.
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


def _opts(size: int, strategy: str, half: float = 1.0, packets: bool | None = None) -> R.RenderOptions:
    unchecked = strategy.endswith(" (no overlap check)")
    central = strategy.endswith(" (central differences)")
    if strategy.endswith(" (packets)"):
        strategy, packets = strategy.removesuffix(" (packets)"), True
    name, n = R.parse_strategy(strategy.removesuffix(" (no overlap check)").removesuffix(" (central differences)"))
    eye = tuple(half * c for c in (2.2, 1.7, 2.6))
    return R.RenderOptions(width=size, height=size, strategy=name, every_n=n,
                           box=(-half, -half, -half, half, half, half), camera=R.Camera(eye=eye),
                           overlap_check=not unchecked, gradient="central" if central else "forward", packets=packets)


def overhead_evals(res, fixed) -> float:
    """The kernel time outside the image's own march (local: probes, pricing, map) in field
    evaluations per pixel, at fixed's time per evaluation."""
    per_eval = fixed.stats["kernel_ms"] / (fixed.stats["evals_per_pixel"] * fixed.hit.size)
    return (res.stats["kernel_ms"] - res.stats["march_ms"]) / per_eval / res.hit.size


def table1(size: int, repeat: int, markdown: bool) -> None:
    prog = sdflang.load(ROOT / "examples/scenes/multiscale_particles.sdf")
    ref = R.render(prog, None, None, _opts(size, "reference"), progress=False)
    rows = []
    best_of: dict = {}
    for _ in range(repeat):  # rounds over all strategies, so drift in the machine's speed hits all alike
        for s in STRATEGIES + ["fixed (packets)"]:
            # the strategies per ray (the seed's kernel shape; local's probe then prices per-ray fixed), and fixed
            # on the packet tracer, which CPU devices run by default
            r = R.render(prog, None, None, _opts(size, s, packets=False), progress=False)
            if s not in best_of or r.stats["kernel_ms"] < best_of[s].stats["kernel_ms"]:
                best_of[s] = r
    for s in STRATEGIES + ["fixed (packets)"]:
        best = best_of[s]
        cmp = R.compare(best, ref)
        rows.append((s, best.stats["kernel_ms"], best.stats["evals_per_pixel"], overhead_evals(best, best_of["fixed"]),
                     best.stats["gradient_evals_per_pixel"], cmp["psnr"], cmp["hit_mismatch"]))
    fixed_ms, fixed_ev = rows[0][1], rows[0][2]
    device = ref.stats["device"]
    head = ["strategy", "kernel ms", "vs fixed", "evals/px", "overhead evals/px", "evals vs fixed", "grad checks/px",
            "PSNR dB", "hit/miss differ"]
    print(f"multiscale_particles, {size}x{size}, device: {device}, best of {repeat}")
    if markdown:
        print("| " + " | ".join(head) + " |")
        print("|---|" + "---:|" * (len(head) - 1))
    else:
        print(f"{head[0]:>36}" + "".join(f"{h:>16}" for h in head[1:]))
    for s, ms, ev, mp, gr, ps, mm in rows:
        cells = [s, f"{ms:.1f}", f"{ms / fixed_ms:.2f}x", f"{ev:.1f}", f"{mp:.1f}", f"{(ev + mp) / fixed_ev:.2f}x",
                 f"{gr:.2f}", "inf" if ps == float("inf") else f"{ps:.1f}", f"{100 * mm:.3f}%"]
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


# local's targets (issue 26): (file, entry, image size, box half-size)
LOCAL_SCENES = [("scenes/multiscale_particles.sdf", None, 384, 1.0), ("figures/noise_pile.sdf", "noise_pile", 128, 1.0),
                ("figures/noise_pile.sdf", "noise_pile", 256, 1.0),
                ("figures/rock_pile.sdf", "rock_pile", 256, 1.0), ("figures/rock_pile.sdf", "rock_pile_twisted", 256, 1.0),
                ("figures/ice_bubbles.sdf", None, 256, 1.0), ("figures/multiphase.sdf", "multiphase", 256, 1.0),
                ("figures/multiphase.sdf", "multiphase_ice", 256, 1.0), ("dataset/gyroid_3d.sdf", None, 256, 0.2)]
LOCAL_SCENES += [("figures/tpms_gallery.sdf", e, 256, 1.0) for e in
                 ("gyroid_sheet", "schwarz_p_sheet", "schwarz_d_sheet", "neovius_sheet", "iwp_sheet",
                  "fischer_koch_s_sheet", "lidinoid_sheet")]


def local_table(repeat: int, markdown: bool) -> None:
    head = ["scene", "size", "fixed ms", "local ms", "time vs fixed", "fixed evals/px", "local evals/px",
            "overhead evals/px", "evals vs fixed", "bricks", "fixed unconverged", "local unconverged", "hit/miss differ",
            "PSNR vs fixed"]
    if markdown:
        print("| " + " | ".join(head) + " |")
        print("|---|" + "---:|" * (len(head) - 1))
    for rel, entry, size, half in LOCAL_SCENES:
        prog = sdflang.load(ROOT / "examples" / rel)
        best: dict = {}
        for _ in range(repeat):
            for s in ("fixed", "local"):
                r = R.render(prog, entry, None, _opts(size, s, half), progress=False)
                if s not in best or r.stats["kernel_ms"] < best[s].stats["kernel_ms"]:
                    best[s] = r
        f, lo = best["fixed"], best["local"]
        fe, le, me = f.stats["evals_per_pixel"], lo.stats["evals_per_pixel"], overhead_evals(lo, f)
        max_steps = _opts(size, "fixed", half).max_steps
        cmp = R.compare(lo, f)
        cells = [f"{Path(rel).stem}" + (f":{entry}" if entry and entry != Path(rel).stem else ""), f"{size}^2",
                 f"{f.stats['kernel_ms']:.1f}", f"{lo.stats['kernel_ms']:.1f}",
                 f"{lo.stats['kernel_ms'] / f.stats['kernel_ms']:.2f}x", f"{fe:.1f}", f"{le:.1f}", f"{me:.1f}",
                 f"{(le + me) / fe:.2f}x", str(lo.stats["bricks_per_side"]),
                 str(int((f.steps >= max_steps).sum())), str(int((lo.steps >= max_steps).sum())),
                 f"{100 * cmp['hit_mismatch']:.3f}%", "inf" if cmp["psnr"] == float("inf") else f"{cmp['psnr']:.1f}"]
        print(("| " + " | ".join(cells) + " |") if markdown else "  ".join(cells), flush=True)


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--size", type=int, default=384)
    ap.add_argument("--repeat", type=int, default=3)
    ap.add_argument("--markdown", action="store_true")
    ap.add_argument("--examples", action="store_true", help="only the rays per second of every example")
    ap.add_argument("--local", action="store_true", help="only the local strategy against fixed (its targets' scenes)")
    args = ap.parse_args()
    if args.local:
        local_table(args.repeat, args.markdown)
        return
    if args.examples:
        rays_per_second(args.markdown)
        return
    table1(args.size, args.repeat, args.markdown)


if __name__ == "__main__":
    main()
