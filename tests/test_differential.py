"""Differential test: random programs (the generator in program_gen.py) on all five evaluators.

In float64, the numpy reference, C and OpenCL must agree at every point (up to the last bits
that their math libraries may differ in). In float32, C, OpenCL, GLSL and WGSL must agree with the
float32 reference at nearly every point: a random program may amplify a one-ulp difference of
a math function (floor of a large value, a cast, a comparison, a cell choice), so a small
fraction of points may legitimately differ; the test bounds that fraction.
"""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, note
from hypothesis import strategies as st
from program_gen import fuzz_settings, param_overrides, programs
from test_backends import require

import sdflang
from sdflang.backends import runners
from sdflang.evaluate import evaluate_nodes
from sdflang.ir import Ty

FLOAT32_AGREEMENT = 0.9  # the fraction of points at which a float32 backend must match


@pytest.fixture(scope="module")
def backends_ready():
    for backend in ("c", "opencl", "glsl", "wgsl"):
        require(backend)


def _scale(values: np.ndarray) -> float:
    finite = np.abs(values[np.isfinite(values)])
    return max(1.0, float(finite.max())) if finite.size else 1.0


def _nan_on_the_way(prog, entry: str, pts: np.ndarray, params) -> np.ndarray:
    """The points where some float value outside the reductions' loops is NaN in the float32
    reference: GLSL leaves NaN through min and max (and so through clamps, the cells picked, the
    ints cast from them) to the implementation, so its value there may be anything."""
    g = prog.graph
    root = prog.entry(entry).root
    top = [i for i in g.reachable([root]) if g.nodes[i].ty is Ty.F and not g.reductions_of(i)]
    values = evaluate_nodes(g, top, pts, prog.param_values(params), np.float32)
    return np.any(np.isnan(np.stack(values)), axis=0)


def _agree(got: np.ndarray, want: np.ndarray, rtol: float, atol: float) -> np.ndarray:
    both_nan = np.isnan(got) & np.isnan(want)
    same_inf = np.isinf(got) & np.isinf(want) & (np.sign(got) == np.sign(want))
    with np.errstate(all="ignore"):
        close = np.abs(got - want) <= atol + rtol * np.abs(want)
    return both_nan | same_inf | close


@fuzz_settings(25, shrink=False)
@given(gp=programs(), data=st.data())
def test_all_evaluators_agree_on_random_programs(backends_ready, gp, data):
    note(gp.text)
    prog = sdflang.loads(gp.text, path="<generated>")
    seed = data.draw(st.integers(0, 2**32 - 1), label="seed")
    pts = np.random.default_rng(seed).uniform(-2, 2, (48, 3)).astype(np.float32).astype(np.float64)
    params = param_overrides(data.draw, gp.params)
    note(f"params={params}")
    for entry in gp.entries:
        ref64 = prog.evaluate(pts, entry=entry, params=params, double=True)
        for backend in ("c", "opencl"):
            got = runners.evaluate(backend, prog, pts, entry=entry, params=params, double=True)
            ok = _agree(got, ref64, 1e-6, 1e-9 * _scale(ref64))
            assert ok.all(), f"{backend} float64, entry {entry}: {np.flatnonzero(~ok)}: {got[~ok]} vs {ref64[~ok]}"
        ref32 = prog.evaluate(pts, entry=entry, params=params).astype(np.float64)
        for backend in ("c", "opencl", "glsl", "wgsl"):
            got = runners.evaluate(backend, prog, pts, entry=entry, params=params).astype(np.float64)
            ok = _agree(got, ref32, 1e-3, 1e-4 * _scale(ref32))
            if backend in ("glsl", "wgsl"):  # shading languages leave NaN through min/max to the implementation
                ok |= np.isnan(got) | np.isnan(ref32) | _nan_on_the_way(prog, entry, pts, params)
            assert ok.mean() >= FLOAT32_AGREEMENT, (
                f"{backend} float32, entry {entry}: {np.flatnonzero(~ok)}: {got[~ok]} vs {ref32[~ok]}")
