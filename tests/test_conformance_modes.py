"""The conformance vectors under `--math precise` and `native` (tests/test_conformance.py runs
them under the default `fast`): a file of its own, so that pytest-xdist's --dist loadfile runs it
beside test_conformance.py, each compiling its own libraries."""

from __future__ import annotations

import json

import numpy as np
import pytest
from test_backends import require
from test_conformance import VECTORS, _close, prepare, program

from sdflang.backends import runners

# The stated tolerance of each --math mode, as a factor on the float32 tolerances of the vectors
# (spec/abi.md, "Math modes"): fast is the default that test_vector runs.
MATH_TOLERANCE = {"precise": 1.0, "native": 10.0}


# native differs from precise in OpenCL (native_* and fused multiply-adds) and C (sdflang's own
# math, fused multiply-adds: runners.C_NATIVE_FLAGS); GLSL and numpy evaluate it as precise
# (tests/test_math_modes.py checks GLSL's text), so they do not run it here.
MODE_RUNS = [("numpy", "precise"), ("c", "precise"), ("c", "native"), ("opencl", "precise"), ("opencl", "native"),
             ("glsl", "precise")]


@pytest.mark.parametrize("evaluator, math", MODE_RUNS, ids=[f"{e}-{m}" for e, m in MODE_RUNS])
@pytest.mark.parametrize("vector", VECTORS, ids=lambda v: v.stem)
def test_vector_under_math_mode(vector, evaluator, math):
    if evaluator != "numpy":
        require(evaluator)
        prepare(evaluator, math, cases=False)  # the vectors only: the table cases run under fast
    doc = json.loads(vector.read_text())
    prog = program(doc["program"])
    pts = np.array(doc["points"])
    kinds = np.array(doc["kinds"])
    tol = doc["tolerance"]
    k = MATH_TOLERANCE[math]
    for case in doc["cases"]:
        want, want32 = np.array(case["expected"]), np.array(case["expected_float32"])
        scale = max(1.0, float(np.max(np.abs(want))))
        what = f"{doc['entry']} params={case['params']} --math {math}"
        got = runners.evaluate(evaluator, prog, pts, entry=doc["entry"], params=case["params"],
                               math=math).astype(np.float64)
        near = kinds != "far"
        t = tol["float32_vs_float32_reference"]
        _close(got[near], want32[near], k * t["rtol"], k * t["atol_scale"] * scale, what + " vs float32 reference")
        t = tol["float32_vs_float64"]
        sel = np.isin(kinds, t["kinds"])
        _close(got[sel], want[sel], k * t["rtol"], k * t["atol_scale"] * scale, what + " vs float64")
