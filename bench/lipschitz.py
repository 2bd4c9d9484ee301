"""Tightness and cost of the static Lipschitz bounds, for every example and stdlib entry.

For each entry, at its default params: the static bound L (sdflang.lipschitz.analyze), the
largest slope found numerically, their ratio (>= 1 when the bound is sound; close to 1 when
it is tight), and the analysis time (median of 20 runs, after loading). The slope search takes
central-difference gradients on 400k random points (200k of [-1, 1]^3, 100k each of [-10, 10]^3
and [-100, 100]^3: the bounds hold over all space), climbs from the 40 best, and
reports the largest true difference quotient |f(x + h d) - f(x - h d)| / 2h along the
normalized gradient direction d there (a lower bound of the Lipschitz constant: at a kink, a
vector of one-sided differences is not a gradient and may overstate it).
Run: .venv/bin/python bench/lipschitz.py [--markdown]
"""

from __future__ import annotations

import argparse
import statistics
import sys
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT))

import sdflang  # noqa: E402
from sdflang import lipschitz  # noqa: E402
from sdflang.lipschitz import analyze  # noqa: E402

FILES = sorted(ROOT.glob("examples/**/*.sdf")) + sorted((ROOT / "spec/conformance/programs").glob("*.sdf"))
H = 1e-6


def grad_norm(prog, entry, pts):
    g = []
    for axis in range(3):
        d = np.zeros(3)
        d[axis] = H
        g.append((prog.evaluate(pts + d, entry=entry, double=True) - prog.evaluate(pts - d, entry=entry, double=True))
                 / (2 * H))
    n = np.linalg.norm(np.stack(g, axis=1), axis=1)
    return np.where(np.isfinite(n), n, 0.0)


# (half-width, points): the unit box, and wider ones, since the bound holds over all space and
# fields of incommensurate angles (the octave forms) reach their steepest points only far out
REGIONS = ((1.0, 200_000), (10.0, 100_000), (100.0, 100_000))


def empirical_max(prog, entry, rng) -> float:
    """Dense sampling, then hill climbing on |grad f| from the best samples."""
    pts = np.concatenate([rng.uniform(-w, w, (n, 3)) for w, n in REGIONS])
    norms = grad_norm(prog, entry, pts)
    best = pts[np.argsort(norms)[-40:]]
    best_n = grad_norm(prog, entry, best)
    step = 1e-2
    for _ in range(60):
        trial = best + rng.normal(0, step, best.shape)
        tn = grad_norm(prog, entry, trial)
        better = tn > best_n
        best[better], best_n[better] = trial[better], tn[better]
        step *= 0.93
    return float(max(slope(prog, entry, best), 0.0))


def slope(prog, entry, pts) -> float:
    """The largest difference quotient along the numerical gradient direction at the points."""
    g = []
    for axis in range(3):
        d = np.zeros(3)
        d[axis] = H
        g.append(prog.evaluate(pts + d, entry=entry, double=True) - prog.evaluate(pts - d, entry=entry, double=True))
    g = np.stack(g, axis=1)
    n = np.linalg.norm(g, axis=1, keepdims=True)
    d = np.where(n > 0, g / np.where(n > 0, n, 1), 0.0)
    q = np.abs(prog.evaluate(pts + H * d, entry=entry, double=True) - prog.evaluate(pts - H * d, entry=entry, double=True))
    q = q / (2 * H)
    return float(np.nanmax(np.where(np.isfinite(q), q, 0.0)))


def main() -> int:
    ap = argparse.ArgumentParser()
    ap.add_argument("--markdown", action="store_true")
    args = ap.parse_args()
    rng = np.random.default_rng(1)
    rows = []
    for path in FILES:
        prog = sdflang.load(path)
        for e in prog.entries:
            times = []
            for _ in range(20):
                lipschitz._SUBDIVIDED.clear()  # time the analysis cold: no subdivisions remembered
                t0 = time.perf_counter()
                b = analyze(prog, e.name)
                times.append((time.perf_counter() - t0) * 1000)
            emp = empirical_max(prog, e.name, rng)
            L = b.lipschitz
            ratio = f"{L / emp:.3f}" if L is not None and emp > 0 else "-"
            rows.append((f"{path.relative_to(ROOT).as_posix()}:{e.name}", "none" if L is None else f"{L:.6g}",
                         f"{emp:.6g}", ratio, f"{statistics.median(times):.2f}"))
    head = ("entry", "static L", "largest slope found", "L / found", "analysis ms")
    if args.markdown:
        print("| " + " | ".join(head) + " |")
        print("|---|---:|---:|---:|---:|")
        for r in rows:
            print("| `" + r[0] + "` | " + " | ".join(r[1:]) + " |")
    else:
        print(f"{head[0]:58} {head[1]:>10} {head[2]:>17} {head[3]:>10} {head[4]:>12}")
        for r in rows:
            print(f"{r[0]:58} {r[1]:>10} {r[2]:>17} {r[3]:>10} {r[4]:>12}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
