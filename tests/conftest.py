"""Shared fixtures. In CI (CI=true) a skipped test is a failure: every evaluator must run there."""

from __future__ import annotations

import os
from pathlib import Path

import pytest

from sdflang.geometry import sampler as _sampler

# The geometry commands compile the generated C with spec/abi.md's flags for speed (-O3
# -march=native ...); in the tests they take -O1, which gives the same bits in half the compile
# time (tests/test_mesh.py::test_speed_flags_give_the_same_bits checks it).
_sampler.C_GRID_FLAGS = ("-std=c99", "-O1", "-fPIC", "-shared")

ROOT = Path(__file__).resolve().parent.parent
EXAMPLES = ROOT / "examples"


@pytest.hookimpl(hookwrapper=True)
def pytest_runtest_makereport(item, call):
    """Turn skips into failures when CI is set."""
    outcome = yield
    report = outcome.get_result()
    if os.environ.get("CI", "").lower() in ("1", "true", "yes") and report.skipped:
        report.outcome = "failed"
        reason = report.longrepr[2] if isinstance(report.longrepr, tuple) else report.longrepr
        report.longrepr = f"skipped in CI (CI=true turns skips into failures): {reason}"


@pytest.fixture
def examples_dir() -> Path:
    return EXAMPLES
