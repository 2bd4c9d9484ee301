"""The reconstruction benchmark (issue #8): the seed's Tables 2 and 3 on examples/dataset/.

For each of the six dataset problems, a target volume is sampled from the ground truth (the
params' defaults) with `sdfc sample` (64^3 cell centres over [-0.15, 0.15]^3, float64), and a
target image is rendered with `sdfc render` (128x128, the renderer's view scaled to the box).
Every method that applies then fits the params from the seed's initial values (Table 3, "Init.")
through `sdfc fit`:

- parameter fitting (PF) against the volume: shgo, basinhopping, cmaes, powell, lbfgs; shgo and
  basinhopping follow gradients and are not applicable where the field jumps with the params
  (Spheres [2D]: cell hashes), and shgo not above 10 dimensions (Porous [28D]); lbfgs, the exact
  gradients of sdflang.paramgrad, likewise not on Spheres [2D]; spectral (the Porous field's
  matrices from the volume's spectrum) on Porous [28D] only;
- analysis-by-synthesis (AS) against the image: cmaes, powell (the seed's CMA-ES-AS, Powell-AS),
  validated on the same volume.

    .venv/bin/python bench/fit.py [--max-evals N] [--as-max-evals N] [--time-cap S] [--only NAME...]
        [--methods pf:cmaes as:powell ...] [--out results.json] [--markdown]

Each run's budget is sdfc fit's default number of evaluations (spec/fit.md), or --max-evals
(volume targets) and --as-max-evals (renders of image targets), so the table is the same on any
machine; --time-cap (default none) only caps each run.

The results (JSON) go to --out; --markdown prints the table. Porous [28D] has no initial T in
the seed; its fits start from every matrix entry at 1.5, the middle of the declared [-4, 7].
"""

from __future__ import annotations

import argparse
import contextlib
import io
import json
import math
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT))

from sdflang.cli import main  # noqa: E402

DATASET = ROOT / "examples" / "dataset"
BOX = "-0.15,-0.15,-0.15,0.15,0.15,0.15"
CAMERA = "0.33,0.255,0.39,0,0,0"   # the renderer's default eye (2.2, 1.7, 2.6) times the half-size 0.15
MID = ",".join(["1.5"] * 9)

# name, seed label, initial values (Table 3), seed's best validation error (Table 2), target
PROBLEMS = [
    ("gyroid_1d", "Gyroid [1D]", ["eta=300"], "0.00 (SHGO, BH, CMA-ES)", 1e-7),
    ("fibers_2d", "Fibers [2D]", ["eta=200", f"phi={math.pi!r}"], "1e-3 (BH)", 1e-3),
    ("gyroid_3d", "Gyroid [3D]", ["eta=300", "a=6", "t=0"], "1e-3 (SHGO)", 1e-3),
    ("spheres_2d", "Spheres [2D]", ["eta=150", "r=0.2"], "1e-5 (CMA-ES)", 1e-5),
    ("gyroid_5d", "Gyroid [5D]", ["eta=200", "a=6,6,6", "t=6"], "3e-4 (CMA-ES)", 3e-4),
    ("porous_28d", "Porous [28D]", ["eta=50", f"T1={MID}", f"T2={MID}", f"T3={MID}"], "1.00 (all)", 0.5),
]
METHODS = ["pf:shgo", "pf:basinhopping", "pf:cmaes", "pf:powell", "pf:lbfgs", "pf:spectral", "as:cmaes", "as:powell"]

# The seed's Table 2 (validation error / FLIP / time; a limit of about 20 minutes, hardware not stated); no Powell-PF
SEED = {
    "gyroid_1d": {"pf:shgo": "0.00 / 3e-7 / 2.85 s", "pf:basinhopping": "0.00 / 1e-7 / 16.67 s",
                  "pf:cmaes": "0.00 / 1e-3 / 2.23 s", "as:cmaes": "1e-4 / 2e-3 / 20 m", "as:powell": "1e-6 / 2e-3 / 7 m"},
    "fibers_2d": {"pf:shgo": "0.34 / 0.3 / 13 m", "pf:basinhopping": "1e-3 / 0.14 / 20 m",
                  "pf:cmaes": "0.65 / 0.42 / 6 m", "as:cmaes": "1.00 / 0.40 / 20 m", "as:powell": "1.00 / 0.43 / 5 m"},
    "gyroid_3d": {"pf:shgo": "1e-3 / 0.01 / 22.7 s", "pf:basinhopping": "6e-3 / 0.05 / 20 m",
                  "pf:cmaes": "1.02 / 0.61 / 7 m", "as:cmaes": "0.15 / 0.42 / 14 m", "as:powell": "2e-3 / 0.03 / 20 m"},
    "spheres_2d": {"pf:shgo": "N/A", "pf:basinhopping": "N/A", "pf:cmaes": "1e-5 / 3e-7 / 4 m",
                   "as:cmaes": "1.01 / 0.55 / 20 m", "as:powell": "1.01 / 0.55 / 5 m"},
    "gyroid_5d": {"pf:shgo": "0.66 / 0.42 / 2 m", "pf:basinhopping": "0.65 / 0.62 / 15 m",
                  "pf:cmaes": "3e-4 / 6e-3 / 11 m", "as:cmaes": "0.03 / 0.28 / 20 m", "as:powell": "0.44 / 0.60 / 15 m"},
    "porous_28d": {"pf:shgo": "N/A", "pf:basinhopping": "1.00 / 0.51 / 4 m", "pf:cmaes": "1.00 / 0.52 / 8 m",
                   "as:cmaes": "1.00 / 0.52 / 20 m", "as:powell": "1.00 / 0.59 / 20 m"},
}


def not_applicable(name: str, method: str) -> str | None:
    kind, m = method.split(":")
    if kind == "pf" and m in ("shgo", "basinhopping") and name == "spheres_2d":
        return "the field jumps with eta (cell hashes): no gradients"
    if kind == "pf" and m == "lbfgs" and name == "spheres_2d":
        return "the field jumps with eta (cell hashes): no gradients"
    if kind == "pf" and m == "shgo" and name == "porous_28d":
        return "28 dimensions: SHGO triangulates its samples"
    if kind == "pf" and m == "spectral" and name != "porous_28d":
        return "the spectral method is Porous [28D]'s"
    return None


def sdfc(*argv) -> tuple[int, str, str]:
    out, err = io.StringIO(), io.StringIO()
    with contextlib.redirect_stdout(out), contextlib.redirect_stderr(err):
        try:
            rc = main([str(a) for a in argv])
        except SystemExit as exc:
            rc = exc.code
    return rc, out.getvalue(), err.getvalue()


def run(args) -> list[dict]:
    results = []
    work = Path(tempfile.mkdtemp(prefix="sdflang-fit-bench-"))
    for name, label, init, seed_best, target in PROBLEMS:
        if args.only and name not in args.only:
            continue
        sdf = DATASET / f"{name}.sdf"
        vol, img = work / f"{name}.npy", work / f"{name}.png"
        rc, _, err = sdfc("sample", sdf, "-o", vol, "--size", "64", f"--box={BOX}")
        assert rc == 0, err
        rc, _, err = sdfc("render", sdf, "-o", img, "--size", "128x128", f"--box={BOX}", "--camera", CAMERA,
                          "--progress", "off")
        assert rc == 0, err
        for method in args.methods:
            kind, m = method.split(":")
            row = {"problem": name, "label": label, "method": method, "seed_best": seed_best, "target": target}
            why = not_applicable(name, method)
            if why:
                row["na"] = why
                results.append(row)
                print(f"{label:14s} {method:16s} N/A: {why}", file=sys.stderr, flush=True)
                continue
            out = work / f"{name}-{kind}-{m}.json"
            argv = ["fit", sdf, "--method", m, "--seed", args.seed, "--json", out, "--progress", "off",
                    *[x for v in init for x in ("--init", v)]]
            budget = args.max_evals if kind == "pf" else args.as_max_evals
            argv += (["--max-evals", budget] if budget else []) + (["--time-limit", args.time_cap] if args.time_cap else [])
            if kind == "pf":
                argv += ["--target", vol, "--render-size", "256x256", "--camera", CAMERA]
            else:
                argv += ["--target", img, "--validate", vol, f"--box={BOX}", "--camera", CAMERA]
            t0 = time.perf_counter()
            rc, stdout, err = sdfc(*argv)
            wall = time.perf_counter() - t0
            if rc != 0:
                row["error"] = err.strip().splitlines()[-1] if err.strip() else f"exit {rc}"
            else:
                rep = json.loads(out.read_text())
                met = rep["metrics"]
                row.update(validation_error=met["validation_error"], flip=met["flip"], ssim=met["ssim"],
                           unclamped_validation_error=met.get("unclamped_validation_error"),
                           scale_free_validation_error=met.get("scale_free_validation_error"),
                           field_scale=met.get("field_scale"),
                           clamped_share=(met.get("clamp") or {}).get("share"), param_error=met.get("param_error"),
                           init_param_error=met.get("init_param_error"),
                           time_s=rep["time_s"], wall_s=wall, params=rep["params"], free=rep["free"],
                           evaluations=rep["evaluations"], gradient_evaluations=rep.get("gradient_evaluations", 0),
                           stopped=rep["stopped"], best_loss=rep["best_loss"],
                           backend=rep["backend"], best_at_s=best_at(rep),
                           init_validation_error=met.get("init_validation_error"))
            results.append(row)
            print(f"{label:14s} {method:16s} " + (row.get("error") or
                  f"val {row['validation_error']:.3g}  unclamped {fmt(row['unclamped_validation_error'])}  "
                  f"param err {fmt(row['param_error'])}  flip {row['flip']}  {row['time_s']:.1f} s  "
                  f"{row['stopped']}  {short_params(row)}"), file=sys.stderr, flush=True)
            if args.out:
                Path(args.out).write_text(json.dumps(results, indent=1) + "\n")
    return results


def best_at(rep: dict) -> float:
    """When the final loss last improved (the loss curve's last entry at blur 0)."""
    final = [p for p in rep["loss_curve"] if p[3] == 0]
    return final[-1][1] if final else 0.0


def fmt(x, digits=2) -> str:
    if x is None:
        return "-"
    if x == 0:
        return "0"
    if abs(x) < 1e-2:
        return f"{x:.1e}"
    return f"{x:.{digits}f}"


def short_params(row) -> str:
    parts = []
    for name in row.get("free", []):
        v = row["params"][name]
        if isinstance(v, list) and v and isinstance(v[0], list):
            parts.append(f"{name}=...")
        elif isinstance(v, list):
            parts.append(f"{name}=(" + ", ".join(f"{x:.3f}" for x in v) + ")")
        else:
            parts.append(f"{name}={v:.3f}")
    return ", ".join(parts)


def _evals(r: dict) -> str:
    """Evaluations, and how many of them with the exact gradient (lbfgs)."""
    n, g = r.get("evaluations"), r.get("gradient_evaluations") or 0
    return "-" if n is None else f"{n} ({g} with grad.)" if g else str(n)


DERIVATIVE_FREE = ("pf:cmaes", "pf:powell")


def speedup(r: dict, results: list[dict]) -> str:
    """For a converged lbfgs or spectral row: the time of the fastest converged derivative-free
    parameter fit of the same problem in the same results over this row's time."""
    if r["method"] not in ("pf:lbfgs", "pf:spectral") or r.get("stopped") != "converged":
        return "-"
    times = [q["time_s"] for q in results if q["problem"] == r["problem"] and q["method"] in DERIVATIVE_FREE
             and q.get("stopped") == "converged"]
    return f"{min(times) / r['time_s']:.1f}x" if times else "(none converged)"


def _sorted(results: list[dict]) -> list[dict]:
    order = {name: i for i, (name, *_) in enumerate(PROBLEMS)}
    return sorted(results, key=lambda r: (order.get(r["problem"], len(order)), METHODS.index(r["method"])
                                          if r["method"] in METHODS else len(METHODS)))


def _label(r: dict) -> str:
    return r["method"].replace("pf:", "").replace("as:", "") + ("-PF" if r["method"].startswith("pf") else "-AS")


def markdown(results: list[dict]) -> str:
    """Two tables: parameter fits (volume targets), then analysis-by-synthesis (image targets),
    whose validation error is also given up to the field's scale (spec/fit.md)."""
    return _pf_table([r for r in results if r["method"].startswith("pf:")]) + "\n\n" + \
        _as_table([r for r in results if r["method"].startswith("as:")])


def _pf_table(results: list[dict]) -> str:
    head = ("| problem | method | val. error | unclamped val. error | param. error (mod sym.) | FLIP | SSIM | "
            "evaluations | time s | vs fastest derivative-free | best found at s | stopped | params found | "
            "seed: val. error / FLIP / time |")
    return _table(head, results, lambda r: [
        fmt(r["validation_error"]), fmt(r.get("unclamped_validation_error")), fmt(r.get("param_error")),
        fmt(r["flip"]), fmt(r["ssim"], 4), _evals(r), f"{r['time_s']:.1f}", speedup(r, results),
        f"{r.get('best_at_s', 0):.1f}", r["stopped"]])


def _as_table(results: list[dict]) -> str:
    head = ("| problem | method | val. error | scale-free val. error | field scale | unclamped val. error | "
            "param. error (mod sym.) | FLIP | SSIM | renders | time s | stopped | params found | "
            "seed: val. error / FLIP / time |")
    return _table(head, results, lambda r: [
        fmt(r["validation_error"]), fmt(r.get("scale_free_validation_error")),
        "-" if r.get("field_scale") is None else f"{r['field_scale']:.3f}", fmt(r.get("unclamped_validation_error")),
        fmt(r.get("param_error")), fmt(r["flip"]), fmt(r["ssim"], 4), str(r["evaluations"]), f"{r['time_s']:.1f}",
        r["stopped"]])


def _table(head: str, results: list[dict], cells) -> str:
    """A markdown table: problem, method, the cells of a run (or N/A / error and the reason), the
    params found and the seed's figures."""
    n = head.count("|") - 1
    lines = [head, "|---|---|" + "---:|" * (n - 5) + "---|---|---|"]
    for r in _sorted(results):
        seed = SEED[r["problem"]].get(r["method"], "-")
        if "na" in r or "error" in r:
            mid = ["N/A" if "na" in r else "error"] + [""] * (n - 5) + [r.get("na") or r["error"]]
        else:
            mid = cells(r) + [short_params(r)]
        lines.append("| " + " | ".join([r["label"], _label(r), *mid, seed]) + " |")
    return "\n".join(lines)


def cli() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--max-evals", help="evaluations per parameter-fitting run (default: sdfc fit's)")
    ap.add_argument("--as-max-evals", help="renders per analysis-by-synthesis run (default: sdfc fit's)")
    ap.add_argument("--time-cap", help="seconds at most per run (default: none)")
    ap.add_argument("--seed", default="0")
    ap.add_argument("--only", nargs="+", metavar="NAME", help="problems, e.g. gyroid_1d spheres_2d")
    ap.add_argument("--methods", nargs="+", default=METHODS, choices=METHODS)
    ap.add_argument("--out", help="write the results as JSON (after every run)")
    ap.add_argument("--markdown", action="store_true", help="print the results as a markdown table")
    ap.add_argument("--from-json", metavar="RESULTS.json", help="only print the table of earlier results")
    args = ap.parse_args()
    results = json.loads(Path(args.from_json).read_text()) if args.from_json else run(args)
    if args.markdown or args.from_json:
        print(markdown(results))


if __name__ == "__main__":
    cli()
