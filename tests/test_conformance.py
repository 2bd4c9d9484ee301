"""Every conformance vector (spec/conformance/vectors) and every conformance table case
(tests/conformance.py) on every evaluator: the numpy reference, C, OpenCL, GLSL and WGSL."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest
from conformance import CASES, POINTS
from test_backends import require
from test_semantics import _expected

import sdflang
from sdflang.backends import runners

ROOT = Path(__file__).resolve().parent.parent
VECTORS = sorted((ROOT / "spec/conformance/vectors").glob("*.json"))
EVALUATORS = ["numpy", "c", "opencl", "glsl", "wgsl"]
_PROGRAMS: dict[str, sdflang.Program] = {}
_TABLE: dict[str, sdflang.Program] = {}
_PREPARED: set[str] = set()


def table_program(source: str) -> sdflang.Program:
    if source not in _TABLE:
        _TABLE[source] = sdflang.loads(source)
    return _TABLE[source]


def prepare(evaluator: str, math: str = "fast", cases: bool = True) -> None:
    """Compile every vector (and, with cases, every table program) for a backend in one go (one
    compiler run)."""
    if (evaluator, math, cases) in _PREPARED or evaluator not in ("c", "opencl"):
        return
    _PREPARED.add((evaluator, math, cases))
    items = []
    for v in VECTORS:
        doc = json.loads(v.read_text())
        items += [(program(doc["program"]), doc["entry"], d) for d in (False, True)]
    for case in CASES if cases else ():
        prog = table_program(case.source)
        for entry in case.entries or (prog.entries[0].name,):
            items += [(prog, entry, d) for d in ((False, True) if evaluator == "c" else (False,))]
    # the vectors evaluate the entry only: its code without P_lipschitz (tests/test_runtime_bounds.py
    # checks that)
    {"c": runners.prepare_c, "opencl": runners.prepare_opencl}[evaluator](items, math=math)


def program(rel: str) -> sdflang.Program:
    if rel not in _PROGRAMS:
        _PROGRAMS[rel] = sdflang.load(ROOT / rel)
    return _PROGRAMS[rel]


def test_every_example_and_stdlib_function_has_vectors():
    names = {json.loads(v.read_text())["program"] for v in VECTORS}
    examples = {p.relative_to(ROOT).as_posix() for p in ROOT.glob("examples/**/*.sdf")}
    assert examples <= names
    wrappers = "".join((ROOT / n).read_text() for n in names if n.startswith("spec/conformance/programs/"))
    for lib in (ROOT / "stdlib").glob("*.sdf"):
        for line in lib.read_text().splitlines():
            if line.startswith("fn "):
                assert line.split()[1].split("(")[0] + "(" in wrappers, f"{lib.name}: {line} has no vector"


def _close(got, want, rtol, atol, what):
    np.testing.assert_allclose(got, want, rtol=rtol, atol=atol, err_msg=what)


@pytest.mark.parametrize("evaluator", EVALUATORS)
@pytest.mark.parametrize("vector", VECTORS, ids=lambda v: v.stem)
def test_vector(vector, evaluator):
    if evaluator != "numpy":
        require(evaluator)
        prepare(evaluator)
    doc = json.loads(vector.read_text())
    prog = program(doc["program"])
    pts = np.array(doc["points"])
    kinds = np.array(doc["kinds"])
    tol = doc["tolerance"]
    for case in doc["cases"]:
        want = np.array(case["expected"])
        want32 = np.array(case["expected_float32"])
        scale = max(1.0, float(np.max(np.abs(want))))
        what = f"{doc['entry']} params={case['params']}"
        if evaluator not in ("glsl", "wgsl"):  # float only
            got = runners.evaluate(evaluator, prog, pts, entry=doc["entry"], params=case["params"], double=True)
            _close(got, want, tol["float64"]["rtol"], tol["float64"]["atol"], what + " float64")
        got = runners.evaluate(evaluator, prog, pts, entry=doc["entry"], params=case["params"]).astype(np.float64)
        near = kinds != "far"
        t = tol["float32_vs_float32_reference"]
        _close(got[near], want32[near], t["rtol"], t["atol_scale"] * scale, what + " float32 vs float32 reference")
        t = tol["float32_vs_float64"]
        sel = np.isin(kinds, t["kinds"])
        _close(got[sel], want[sel], t["rtol"], t["atol_scale"] * scale, what + " float32 vs float64")


@pytest.mark.parametrize("evaluator", ["c", "opencl", "glsl", "wgsl"])
@pytest.mark.parametrize("case", CASES, ids=lambda c: c.name)
def test_conformance_table_on_backends(case, evaluator):
    require(evaluator)
    prepare(evaluator)
    prog = table_program(case.source)
    pts = POINTS[case.points]
    entries = case.entries or (prog.entries[0].name,)
    want = _expected(case, (len(pts), len(entries)) if case.entries else (len(pts),)).reshape(len(pts), -1)
    for col, entry in enumerate(entries):
        got = runners.evaluate(evaluator, prog, pts, entry=entry, params=case.params).astype(np.float64)
        np.testing.assert_allclose(got, want[:, col], rtol=case.rtol32, atol=case.atol32, err_msg=f"{case.name}/{entry}")
        if evaluator == "c":  # float64 of the generated code: C here, OpenCL in the vectors above
            got = runners.evaluate(evaluator, prog, pts, entry=entry, params=case.params, double=True)
            np.testing.assert_allclose(got, want[:, col], rtol=max(case.rtol64, 1e-10), atol=max(case.atol64, 1e-12),
                                       err_msg=f"{case.name}/{entry} float64")
