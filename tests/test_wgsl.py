"""The WGSL target on Mesa's lavapipe through wgpu (backends/runner_wgsl.py): the bound and the
normalized entry agree with the C header's, params of every type reach the kernel at the table's
offsets, the options WGSL cannot honour are refused, and Chromium's WebGPU (Tint) compiles every
example's module. The conformance vectors, the table cases
and the differential test run WGSL as their fifth evaluator (tests/test_conformance.py,
tests/test_differential.py)."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
from test_backends import require
from test_glsl_hosts import ALL_TYPES, OTHER, POINTS

import sdflang
from sdflang.backends import runners
from sdflang.cli import main

ROOT = Path(__file__).resolve().parent.parent
DATASET = sorted((ROOT / "examples/dataset").glob("*.sdf"))


def _ranged(prog, seed: int) -> dict:
    rng = np.random.default_rng(seed)
    out = {}
    for q in prog.params:
        if q.lo is not None:
            v = [float(np.float32(rng.uniform(lo, hi))) for lo, hi in zip(q.lo, q.hi)]
            out[q.name] = v[0] if len(v) == 1 else v
    return out


@pytest.mark.parametrize("path", DATASET, ids=lambda p: p.stem)
def test_the_bound_is_the_c_headers(path):
    require("wgsl")
    require("c")
    prog = sdflang.load(path)
    for params in (None, _ranged(prog, 4)):
        want = runners.evaluate("c", prog, POINTS[:1], params=params, function="lipschitz")[0]
        got = runners.evaluate("wgsl", prog, POINTS[:1], params=params, function="lipschitz")[0]
        assert abs(got - want) <= 1e-3 * want, (params, got, want)  # GPU sin (spec/abi.md, "The bound in GLSL")


def test_the_normalized_entry_is_the_c_headers():
    """(Each point runs the bound: a large shader; one example.)"""
    require("wgsl")
    require("c")
    prog = sdflang.load(ROOT / "examples/dataset/gyroid_3d.sdf")
    for params in (None, _ranged(prog, 5)):
        got = runners.evaluate("wgsl", prog, POINTS, params=params, function="normalized")
        want = runners.evaluate("c", prog, POINTS, params=params, function="normalized")
        np.testing.assert_allclose(got, want, rtol=2e-3, atol=1e-5)


def test_params_of_every_type_reach_the_kernel():
    require("wgsl")
    prog = sdflang.loads(ALL_TYPES)
    for values in (None, OTHER):
        got = runners.evaluate("wgsl", prog, POINTS, params=values)
        np.testing.assert_allclose(got, runners.evaluate("numpy", prog, POINTS, params=values), rtol=1e-5, atol=1e-5)


def test_double_is_refused(tmp_path, capsys):
    out = tmp_path / "o.wgsl"
    rc = main(["compile", str(ROOT / "examples/hello.sdf"), "--target", "wgsl", "--double", "-o", str(out)])
    assert rc == 1 and "--double is not available for WGSL" in capsys.readouterr().err and not out.exists()


def test_the_kernel_indexes_rows_of_workgroups(monkeypatch):
    """Beyond 65535 workgroups the dispatch has rows along y (dispatch_size); forced here on a
    small input: 2 x 3 workgroups for 300 points give the one-row dispatch's values."""
    require("wgsl")
    from sdflang.backends import runner_wgsl

    assert runner_wgsl.dispatch_size(64 * 65535) == (65535, 1)
    assert runner_wgsl.dispatch_size(64 * 65535 + 1) == (65535, 2)
    prog = sdflang.load(ROOT / "examples/dataset/spheres_2d.sdf")
    want = runners.evaluate("wgsl", prog, POINTS)
    monkeypatch.setattr(runner_wgsl, "dispatch_size", lambda n: (2, 3))
    np.testing.assert_array_equal(runners.evaluate("wgsl", prog, POINTS), want)


WEBGPU_PAGE = r"""<!DOCTYPE html><html><body><script type="application/json" id="job">JOB</script><script>
(async () => {
  let res;
  try {
    const job = JSON.parse(document.getElementById("job").textContent);
    if (!navigator.gpu) throw new Error("no navigator.gpu");
    // the GPU process (SwiftShader) may not be up yet on a loaded machine: ask again a few times
    let adapter = null;
    for (let tries = 0; tries < 10 && !adapter; tries++) {
      adapter = await navigator.gpu.requestAdapter();
      if (!adapter) await new Promise(r => setTimeout(r, 500));
    }
    if (!adapter) throw new Error("no WebGPU adapter");
    const device = await adapter.requestDevice();
    res = {ok: true, modules: {}};
    for (const m of job.modules) {
      const module = device.createShaderModule({code: m.code});
      const info = await module.getCompilationInfo();
      const errors = info.messages.filter(x => x.type === "error").map(x => x.lineNum + ": " + x.message);
      if (!errors.length) {
        await device.createComputePipelineAsync({layout: "auto", compute: {module, entryPoint: m.entry}})
          .catch(e => errors.push("pipeline: " + e.message));
      }
      res.modules[m.name] = errors;
    }
  } catch (e) { res = {ok: false, error: String(e)}; }
  await fetch("/result", {method: "POST", body: JSON.stringify(res)});
})();
</script></body></html>
"""


def test_a_browsers_wgsl_compiler_takes_every_example():
    """Chromium's WebGPU (Dawn on SwiftShader, WGSL by Tint, stricter than naga: it rejects a
    const-expression infinity, say) compiles every example's module and builds its kernel."""
    import json

    import webgl_harness

    if webgl_harness.chromium() is None:
        pytest.skip("no Chromium for WebGPU: install Debian's chromium (scripts/system-deps.sh)")
    from sdflang.backends import Options, emit

    modules = []
    for path in DATASET + [ROOT / "examples/figures/rock_pile.sdf", ROOT / "examples/hello.sdf"]:
        prog = sdflang.load(path)
        for math in ("fast", "precise"):
            modules.append({"name": f"{path.stem}-{math}", "code": emit(prog, None, Options("wgsl", math=math)),
                            "entry": f"{prog.entries[0].name}_kernel"})
    page = WEBGPU_PAGE.replace("JOB", json.dumps({"modules": modules}).replace("</", "<\\/"))
    res = webgl_harness.run_posting_page(page, timeout=180, extra=webgl_harness.WEBGPU_FLAGS)
    assert res.get("ok"), res.get("error")
    assert len(res["modules"]) == len(modules)
    assert {k: v for k, v in res["modules"].items() if v} == {}
