"""GLSL 4.50 computes as written: on Mesa's llvmpipe every conformance entry (the table and the
vectors) gives the `--math fast` model's bits (sdflang/fastmath.py through Program.evaluate),
which holds only because the generated variables are `precise` (llvmpipe fuses multiplies and
adds otherwise: 8-256 ulp in 17 entries). Excepted, as spec/abi.md states: the sign of a zero and
which NaN, and results that are infinite or subnormal (GLSL promises nothing there)."""

from __future__ import annotations

import json

import numpy as np
import pytest
from conformance import CASES, POINTS
from test_backends import require
from test_conformance import VECTORS, program, table_program

from sdflang.backends import runners

TINY = np.finfo(np.float32).tiny


def _mismatches(prog, pts, entry, params) -> str | None:
    want = prog.evaluate(pts, entry=entry, params=params, math="fast").astype(np.float32)
    got = runners.evaluate("glsl", prog, pts, entry=entry, params=params).astype(np.float32)
    same = (got.view(np.uint32) == want.view(np.uint32)) | (np.isnan(got) & np.isnan(want)) | ((got == 0) & (want == 0))
    checked = (np.isfinite(want) & (np.abs(want) >= TINY)) | (want == 0)
    bad = np.flatnonzero(checked & ~same)
    if bad.size == 0:
        return None
    ulp = np.abs(got.view(np.int32)[bad].astype(np.int64) - want.view(np.int32)[bad].astype(np.int64))
    return f"{entry}: {bad.size} of {int(checked.sum())} points differ, by up to {int(ulp.max())} ulp"


def test_glsl_450_is_the_model_bit_for_bit_on_the_conformance_table():
    require("glsl")
    bad = []
    for case in CASES:
        prog = table_program(case.source)
        for entry in case.entries or (prog.entries[0].name,):
            found = _mismatches(prog, POINTS[case.points], entry, case.params)
            if found:
                bad.append(f"{case.name} {found}")
    assert not bad, bad


@pytest.mark.parametrize("vector", VECTORS, ids=lambda v: v.stem)
def test_glsl_450_is_the_model_bit_for_bit_on_the_vectors(vector):
    require("glsl")
    doc = json.loads(vector.read_text())
    prog = program(doc["program"])
    pts = np.array(doc["points"])
    bad = [found for case in doc["cases"] if (found := _mismatches(prog, pts, doc["entry"], case["params"]))]
    assert not bad, bad
