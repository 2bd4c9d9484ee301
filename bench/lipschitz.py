"""Tightness and cost of the static Lipschitz bounds, for every example and stdlib entry.

For each entry, at its default params: the static bound L (sdflang.lipschitz.analyze), the
largest slope found numerically, their ratio (>= 1 when the bound is sound; close to 1 when
it is tight), and the analysis time (median of 20 runs, after loading). The slope search takes
central-difference gradients on 400k random points (200k of [-1, 1]^3, 100k each of [-10, 10]^3
and [-100, 100]^3: the bounds hold over all space), climbs from the 100 best (each from three
initial step sizes, adapted as it climbs), repeats that in rounds while they find steeper points
(empirical_max: six at most, none begun after 20 s), and reports the largest true difference quotient |f(x + h d) - f(x - h d)| / 2h along the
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


STARTS = 100  # the best samples climbed from
SCALES = (1e-2, 1e-3, 1e-4)  # each climbed from at each initial step (features of high-frequency fields are ~1e-3)
CLIMB = 80  # steps of each climb


ROUNDS = 6  # at most this many rounds of sampling and climbing
CALM = 2  # ... ending after this many in a row that raise the largest slope by under 0.5%
ROUND_SECONDS = 20.0  # ... or once they have taken this long (the noise entries: slow to evaluate)


def empirical_max(prog, entry, rng, bound: float | None = None) -> float:
    """Rounds of one_round until CALM rounds in a row gain under 0.5% (or one comes within 0.05%
    of the static bound, above which nothing can be found), ROUNDS at most, and none begun after
    ROUND_SECONDS (so the slow noise entries get one or two): the steepest points of
    a quasi-periodic field (porous_28d: 28 frequencies) are rare, and more samples find steeper
    ones (porous_28d: 13.4-13.9 in one round, 15.5 in ten)."""
    best, calm, t0 = 0.0, 0, time.perf_counter()
    for _ in range(ROUNDS):
        v = one_round(prog, entry, rng)
        calm = calm + 1 if v <= best * 1.005 else 0
        best = max(best, v)
        if (calm >= CALM or (bound is not None and best >= bound / 1.0005)
                or time.perf_counter() - t0 > ROUND_SECONDS):
            break
    return best


def one_round(prog, entry, rng) -> float:
    """Dense sampling, then hill climbing on |grad f| from the best samples: random steps whose
    size grows by 1.5 after a step that climbs and shrinks by 0.8 after one that does not, each
    start climbed three times, from three initial step sizes."""
    pts = np.concatenate([rng.uniform(-w, w, (n, 3)) for w, n in REGIONS])
    norms = grad_norm(prog, entry, pts)
    best = np.repeat(pts[np.argsort(norms)[-STARTS:]], len(SCALES), axis=0)
    step = np.tile(np.array(SCALES), STARTS)[:, None]
    best_n = grad_norm(prog, entry, best)
    for _ in range(CLIMB):
        trial = best + rng.normal(0.0, 1.0, best.shape) * step
        tn = grad_norm(prog, entry, trial)
        better = tn > best_n
        best[better], best_n[better] = trial[better], tn[better]
        step = np.where(better[:, None], step * 1.5, step * 0.8)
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
                lipschitz.clear_caches()  # time the analysis cold: nothing remembered from other analyses
                t0 = time.perf_counter()
                b = analyze(prog, e.name)
                times.append((time.perf_counter() - t0) * 1000)
            L = b.lipschitz
            emp = empirical_max(prog, e.name, rng, L)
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
