"""--backend auto: C, or OpenCL where it samples faster, only where both give the same bits."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from sdflang.backends.runners import BackendUnavailable, opencl_context
from sdflang.geometry import sampler as sampler_module
from sdflang.geometry.lattice import make_lattice
from sdflang.geometry.sampler import AUTO_NODES, Sampler
from sdflang.program import load

ROOT = Path(__file__).resolve().parent.parent
GYROID = load(ROOT / "examples/dataset/gyroid_3d.sdf")
BOX = (-0.35, -0.35, -0.35, 0.35, 0.35, 0.35)


def _opencl() -> bool:
    try:
        opencl_context()
    except BackendUnavailable:
        return False
    return True


def test_small_jobs_and_other_math_modes_take_c():
    assert Sampler(GYROID, None, {}, "auto", box=BOX, nodes=AUTO_NODES - 1).backend == "c"
    assert Sampler(GYROID, None, {}, "auto", math="precise", box=BOX, nodes=AUTO_NODES).backend == "c"
    assert Sampler(GYROID, None, {}, "auto").backend == "c"  # no box: nothing to probe


@pytest.mark.skipif(not _opencl(), reason="no OpenCL platform (pocl-binary-distribution provides one)")
def test_auto_times_both_and_either_gives_the_same_bits(monkeypatch):
    s = Sampler(GYROID, None, {}, "auto", box=BOX, nodes=AUTO_NODES)
    assert set(s.probe_seconds) == {"c"} and s.backend == "c"  # gyroid_3d is cheap in C: OpenCL not tried
    monkeypatch.setattr(sampler_module, "CHEAP_NODE_SECONDS", 0.0)
    s = Sampler(GYROID, None, {}, "auto", box=BOX, nodes=AUTO_NODES)
    assert set(s.probe_seconds) == {"c", "opencl"}
    assert s.backend == min(s.probe_seconds, key=s.probe_seconds.get)
    lat = make_lattice(BOX, 0.7 / 40, pad=1)
    grids = [Sampler(GYROID, None, {}, b).grid(lat, (3, 5, 7), (30, 20, 25)) for b in ("c", "opencl")]
    assert np.array_equal(grids[0], grids[1])  # what makes the choice invisible but for the speed
