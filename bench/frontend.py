"""Front-end speed: parse -> check -> IR for every example, after import and parser warm-up.

Prints a table (median of repeated runs, in milliseconds) and the ratio of each example to
the 30 ms budget. Run with `make bench` or `.venv/bin/python bench/frontend.py`.
"""

from __future__ import annotations

import statistics
import sys
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT))

from sdflang.parser import get_parser, read_source  # noqa: E402
from sdflang.program import load_source  # noqa: E402

BUDGET_MS = 30.0


def measure(path: Path, repeats: int = 15) -> tuple[float, int]:
    """Median wall time of reading, parsing, checking and lowering one file, and its node count."""
    times = []
    nodes = 0
    for _ in range(repeats):
        t0 = time.perf_counter()
        program = load_source(read_source(path))
        times.append((time.perf_counter() - t0) * 1000.0)
        nodes = len(program.graph)
    return statistics.median(times), nodes


def main() -> int:
    get_parser()  # building the LALR tables is a one-time cost at first use, not per file
    files = sorted(ROOT.glob("examples/**/*.sdf"))
    print(f"{'example':36} {'median ms':>10} {'IR nodes':>9} {'of budget':>10}")
    worst = 0.0
    for path in files:
        ms, nodes = measure(path)
        worst = max(worst, ms)
        print(f"{str(path.relative_to(ROOT)):36} {ms:10.2f} {nodes:9d} {ms / BUDGET_MS:9.0%}")
    print(f"slowest: {worst:.2f} ms (budget {BUDGET_MS:.0f} ms per file)")
    return 0 if worst < BUDGET_MS else 1


if __name__ == "__main__":
    sys.exit(main())
