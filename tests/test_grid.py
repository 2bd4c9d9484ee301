"""The grid functions of the generated code (P_grid in C and OpenCL): coordinates computed
in-kernel, the same values as the reference at the same points, in x-fastest order."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

import sdflang
from sdflang.backends import runners

ROOT = Path(__file__).resolve().parent.parent


@pytest.mark.parametrize("backend", ["c", "opencl"])
@pytest.mark.parametrize("double", [False, True])
def test_grid_matches_the_reference_at_the_grid_points(backend, double):
    prog = sdflang.load(ROOT / "examples/dataset/gyroid_5d.sdf")
    origin, spacing, shape = (-0.3, -0.2, 0.1), (0.011, 0.013, 0.017), (23, 17, 9)
    try:
        got = runners.evaluate_grid(backend, prog, origin, spacing, shape, params={"eta": 40.0}, double=double)
    except runners.BackendUnavailable as exc:
        pytest.skip(f"{backend} unavailable: {exc.diagnostics[0].message}")
    assert got.shape == (9, 17, 23)
    # independent of evaluate_grid's numpy path: the points written out by hand
    k, j, i = 4, 11, 19
    dtype = np.float64 if double else np.float32
    p = np.array([[dtype(-0.3) + dtype(0.011) * dtype(i), dtype(-0.2) + dtype(0.013) * dtype(j),
                   dtype(0.1) + dtype(0.017) * dtype(k)]])
    want = prog.evaluate(p, params={"eta": 40.0}, double=double)[0]
    tol = 1e-12 if double else 2e-6
    assert got[k, j, i] == pytest.approx(float(want), abs=tol)
    ref = runners.evaluate_grid("numpy", prog, origin, spacing, shape, params={"eta": 40.0}, double=double)
    np.testing.assert_allclose(got, ref, rtol=1e-9 if double else 2e-4, atol=1e-12 if double else 2e-6)


def test_grid_on_a_cell_reduction_and_errors():
    prog = sdflang.load(ROOT / "examples/dataset/spheres_2d.sdf")
    a = runners.evaluate_grid("c", prog, (0, 0, 0), (0.02, 0.02, 0.02), (8, 8, 8))
    b = runners.evaluate_grid("opencl", prog, (0, 0, 0), (0.02, 0.02, 0.02), (8, 8, 8))
    ref = runners.evaluate_grid("numpy", prog, (0, 0, 0), (0.02, 0.02, 0.02), (8, 8, 8))
    np.testing.assert_allclose(a, ref, atol=2e-6)
    np.testing.assert_allclose(b, ref, atol=2e-6)
    with pytest.raises(sdflang.SdfError, match="at least 1"):
        runners.evaluate_grid("c", prog, (0, 0, 0), (1, 1, 1), (0, 4, 4))
    with pytest.raises(sdflang.SdfError, match="no grid function"):
        runners.evaluate_grid("glsl", prog, (0, 0, 0), (1, 1, 1), (2, 2, 2))
