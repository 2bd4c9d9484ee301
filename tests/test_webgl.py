"""The GLSL ES 3.00 output in a browser: every dataset example's ``--glsl-version 300es`` code, with a
fragment shader that calls ``P_normalized`` (and so the runtime bound ``P_lipschitz``), compiles
and runs in headless Chromium's WebGL 2 on SwiftShader (Chromium's renderer without a GPU), and
computes the reference's numbers there (spec/abi.md, "The bound in GLSL").

SwiftShader used to take minutes on the bound's loops (its branches: ``?:``, ``&&``, ``||``, early
returns), and then Chromium's GPU process died; llvmpipe compiled the same code in milliseconds.
Each page must finish within TIMEOUT seconds (Chromium's start included); the time of compiling
and running the shader is printed (``-s``) and recorded as a property (JUnit XML), and was 0.15-5.8 s
per example on a loaded 2-core machine (the target is 10 s). The test is skipped, saying why,
only where there is no Chromium (Debian's ``chromium`` package; ``SDFLANG_CHROMIUM`` names another
binary).
"""

from __future__ import annotations

import math
import re
from pathlib import Path

import numpy as np
import pytest
import webgl_harness as harness

import sdflang
from sdflang import bounds
from sdflang.backends import Options, emit, runners
from sdflang.backends.bound import glsl_selects
from sdflang.backends.emitter import default_prefix, symbol

ROOT = Path(__file__).resolve().parent.parent
DATASET = sorted((ROOT / "examples/dataset").glob("*.sdf"))
TIMEOUT = 60.0  # seconds per page: Chromium's start (2-5 s) and the shader's compile and run
POINTS = np.random.default_rng(11).uniform(-1.5, 1.5, (6, 3))
ONE = np.zeros((1, 3))


@pytest.fixture(scope="module")
def chromium() -> str:
    exe = harness.chromium()
    if exe is None:
        pytest.skip("no Chromium to run WebGL in: install Debian's chromium (apt-get install chromium; "
                    "scripts/system-deps.sh) or set SDFLANG_CHROMIUM to a Chromium binary")
    return exe


def _param_sets(prog) -> list:
    """The defaults (the bound's early return) and two sets inside the declared ranges (its interval
    code or table), as float32 numbers, which the shader holds."""
    rng = np.random.default_rng(21)
    sets = [None]
    for _ in range(2):
        values = {}
        for q in prog.params:
            v = list(q.default) if q.lo is None else [float(np.float32(rng.uniform(lo, hi))) for lo, hi in zip(q.lo, q.hi)]
            values[q.name] = v[0] if len(v) == 1 else v
        sets.append(values)
    return sets


@pytest.mark.parametrize("path", DATASET, ids=lambda p: p.stem)
def test_glsl_es_normalized_entry_runs_in_chromium_swiftshader(path, chromium, record_property):
    prog = sdflang.load(path)
    entry = prog.entries[0].name
    sets = _param_sets(prog)
    fragment, uniforms = harness.webgl_job(prog, entry, sets, POINTS)
    try:
        res, wall = harness.run_page(harness.page(fragment, POINTS, uniforms), timeout=TIMEOUT, exe=chromium)
    except TimeoutError as exc:
        pytest.fail(f"{path.name}: the GLSL ES shader did not compile and run in Chromium: {exc}")
    assert res["ok"], f"{path.name}: {res.get('error')}"
    assert "SwiftShader" in res["renderer"], res["renderer"]  # the renderer this test is about
    t = res["times"]
    seconds = (t["compile"] + t["link"] + t["runs"][0]) / 1e3  # the first draw compiles the pipeline
    record_property("webgl_compile_and_run_s", round(seconds, 3))
    print(f"\n{path.name}: compile + link + first draw {seconds:.2f} s (compile {t['compile'] / 1e3:.2f}, "
          f"link {t['link'] / 1e3:.2f}, draws {[round(x / 1e3, 2) for x in t['runs']]}), Chromium {wall:.1f} s, "
          f"{res['renderer']}")

    bound = bounds.build(prog, entry)
    for params, row in zip(sets, res["values"]):
        px = np.array(harness.decode(row)).reshape(len(POINTS), 4)
        normalized, f = px[:, 0], px[:, 1]
        ref_f = prog.evaluate(POINTS, entry=entry, params=params, double=True)
        model_L = bound(prog.param_values(params))  # the float64 model of the interval code or table
        c_L = float(runners.evaluate("c", prog, ONE, entry, params, function="lipschitz")[0])
        c_normalized = runners.evaluate("c", prog, POINTS, entry, params, function="normalized").astype(np.float64)
        what = f"{path.name} at {params or 'the defaults'}"
        assert math.isfinite(model_L) and model_L > 0, what
        np.testing.assert_allclose(f, ref_f, rtol=2e-4, atol=2e-5, err_msg=f"{what}: P_eval")
        np.testing.assert_allclose(normalized, c_normalized, rtol=2e-4, atol=2e-5, err_msg=f"{what}: P_normalized")
        np.testing.assert_allclose(normalized, ref_f / c_L, rtol=2e-4, atol=2e-5, err_msg=f"{what}: P_normalized")
        # the shader's P_lipschitz is P_eval / P_normalized (an exact float division of its own values)
        ok = np.abs(f) > 1e-6
        assert ok.any(), what
        L = f[ok] / normalized[ok]
        np.testing.assert_allclose(L, c_L, rtol=1e-3, err_msg=f"{what}: P_lipschitz against C's")
        # float32 code inflated by 1e-4 for its own rounding: never below the model (test_bounds.py)
        assert np.all(L >= model_L * (1 - 1e-5)) and np.all(L <= model_L * (1 + 1e-3)), (what, L, model_L)


def _bound_body(path) -> list[str]:
    prog = sdflang.load(path)
    prefix = default_prefix(prog.entries[0].name)
    src = emit(prog, prog.entries[0].name, Options("glsl", glsl_version="300es"))
    m = re.search(rf"^float {symbol(prefix, 'lipschitz')}\(.*?^}}$", src, re.S | re.M)
    assert m, path
    return m.group(0).splitlines()


@pytest.mark.parametrize("path", DATASET, ids=lambda p: p.stem)
def test_glsl_bound_is_branch_free_within_its_loops(path):
    """No ?:, && or || in the bound's statements (SwiftShader compiles them as branches): only the
    checks of the defaults and the declared ranges, and the table's tree, are branches."""
    for line in _bound_body(path):
        s = line.strip()
        if s.startswith(("if (", "} else", "}", "for (")):
            continue
        assert not any(op in s for op in ("?", "&&", "||")), line


def test_glsl_selects_keeps_the_meaning():
    cases = {
        "    float b1 = (a <= 0.0 && b >= 0.0) ? (-inf) : 1.0 / x;":
            "    float b1 = mix(1.0 / x, (-inf), (all(bvec2(a <= 0.0, b >= 0.0))));",
        "    best = (n >= best) ? n : ((n != n) ? inf : best);":
            "    best = mix((mix(best, inf, (n != n))), n, (n >= best));",
        "    return bound >= 0.0 ? bound : inf;  // NaN params":
            "    return mix(inf, bound, bound >= 0.0);  // NaN params",
        "    x = c ? d ? e : f : g;": "    x = mix(g, mix(f, e, d), c);",
        "    float y = min(a ? b : c, d);": "    float y = min(mix(c, b, a), d);",
        "    float q = (a && b && c && d && e || f) ? sqrt(x) : 0.0;":
            "    float q = mix(0.0, sqrt(x), (any(bvec2(all(bvec4(a, b, c, all(bvec2(d, e)))), f))));",
        "    if (a && b) {": "    if (a && b) {",
        "    float b5 = min(min(a, b), c);": "    float b5 = min(min(a, b), c);",
    }
    for line, want in cases.items():
        assert glsl_selects(line) == want
