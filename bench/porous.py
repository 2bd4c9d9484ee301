"""Porous [28D] recovered for ground truths drawn at random (issue #28, part 1): `sdfc fit --method
spectral` (spec/fit.md, "The spectral method") against five truths, eta = 30 as the seed fixes
it and every matrix entry uniform in the declared [-4, 7] (numpy default_rng(seed), seeds 0-4),
each sampled by `sdfc sample` on 64^3 cells over [-0.15, 0.15]^3 and fitted from the seed's start
(eta = 50; Porous has no initial T in the seed: every entry at 1.5, the middle of its range), on
sdfc fit's default budget. The target: the matrices within 1e-3 modulo the field's symmetries and
the unclamped validation error below 1e-3, in under 5 minutes each on the project's 2-core machine.

    .venv/bin/python bench/porous.py [--seeds 0 1 2 3 4] [--size 64] [--markdown]

The matrices' errors are computed here against the drawn truth (largest entry error over the
symmetric copies: cyclic row shifts and the sign of all rows for T1 and T3, any row order and the
sign for T2); the validation errors are sdfc fit's metrics.
"""

from __future__ import annotations

import argparse
import contextlib
import io
import itertools
import json
import sys
import tempfile
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT))

from sdflang.cli import main  # noqa: E402

POROUS = ROOT / "examples" / "dataset" / "porous_28d.sdf"
BOX = "-0.15,-0.15,-0.15,0.15,0.15,0.15"
MID = ",".join(["1.5"] * 9)
CYCLIC = [s * np.eye(3)[list(p)] for p in ((0, 1, 2), (1, 2, 0), (2, 0, 1)) for s in (1.0, -1.0)]
EVERY = [s * np.eye(3)[list(p)] for p in itertools.permutations(range(3)) for s in (1.0, -1.0)]


def truth(seed: int) -> dict:
    rng = np.random.default_rng(seed)
    return {"eta": [30.0], **{k: list(rng.uniform(-4.0, 7.0, 9)) for k in ("T1", "T2", "T3")}}


def matrix_error(found, true, group) -> float:
    F, T = np.array(found, dtype=float).reshape(3, 3), np.array(true).reshape(3, 3)
    return min(float(np.abs(G @ F - T).max()) for G in group)


def run(seed: int, size: int, work: Path) -> dict:
    t = truth(seed)
    vol, out = work / f"porous_{seed}.npy", work / f"fit_{seed}.json"
    sets = [a for k, v in t.items() for a in ("--set", f"{k}=" + ",".join(repr(float(x)) for x in v))]
    with contextlib.redirect_stdout(io.StringIO()), contextlib.redirect_stderr(io.StringIO()) as err:
        if main(["sample", str(POROUS), "-o", str(vol), "--size", str(size), f"--box={BOX}", *sets]) != 0:
            raise SystemExit(err.getvalue())
        if main(["fit", str(POROUS), "--target", str(vol), "--method", "spectral", "--init", "eta=50", "--init",
                 f"T1={MID}", "--init", f"T2={MID}", "--init", f"T3={MID}", "--json", str(out), "--progress",
                 "off"]) != 0:
            raise SystemExit(err.getvalue())
    got = json.loads(out.read_text())
    m = got["metrics"]
    return {"seed": seed, "size": size, "stopped": got["stopped"], "seconds": got["time_s"],
            "evaluations": got["evaluations"], "validation_error": m["validation_error"],
            "unclamped_validation_error": m["unclamped_validation_error"], "eta_error": abs(got["params"]["eta"] - 30.0),
            **{f"{k}_error": matrix_error(got["params"][k], t[k], g) for k, g in (("T1", CYCLIC), ("T2", EVERY), ("T3", CYCLIC))},
            "flip": m.get("flip")}


def main_() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--size", type=int, default=64)
    ap.add_argument("--seeds", type=int, nargs="+", default=[0, 1, 2, 3, 4])
    ap.add_argument("--markdown", action="store_true")
    args = ap.parse_args()
    with tempfile.TemporaryDirectory() as work:
        rows = [run(s, args.size, Path(work)) for s in args.seeds]
    if not args.markdown:
        for r in rows:
            print(r)
        return
    print("| truth (seed) | val. error | unclamped val. error | eta error | T1 error | T2 error | T3 error | FLIP | "
          "evaluations | time s | stopped |")
    print("|---|---:|---:|---:|---:|---:|---:|---:|---:|---:|---|")
    for r in rows:
        print(f"| {r['seed']} | {r['validation_error']:.1e} | {r['unclamped_validation_error']:.1e} | {r['eta_error']:.1e} | "
              f"{r['T1_error']:.1e} | {r['T2_error']:.1e} | {r['T3_error']:.1e} | {r['flip']:.2g} | {r['evaluations']} | "
              f"{r['seconds']:.1f} | {r['stopped']} |")


if __name__ == "__main__":
    main_()
