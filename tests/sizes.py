"""How big the slow, exhaustive tests run: `make test` (the default, and CI) at a quick size,
`make test-full` (SDFLANG_TEST_FULL=1) at full size. Only sample counts change, never what a
test asserts."""

from __future__ import annotations

import os

FULL = os.environ.get("SDFLANG_TEST_FULL", "") not in ("", "0")


def size(full: int, quick: int) -> int:
    """full under make test-full, quick otherwise."""
    return full if FULL else quick


def examples(full: int) -> int:
    """A hypothesis test's example count: full, or a quarter of it (at least 10) in make test."""
    return size(full, max(10, full // 4))
