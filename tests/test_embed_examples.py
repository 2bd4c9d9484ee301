"""examples/embed/: each host built by its Makefile from generated code, unchanged, and run.

The C++ OpenMP tracer and the plain C OpenCL host compute `sdfc eval`'s values bit for bit (the
C and OpenCL backends); the tracer's image and the WebGL2 page's frame (headless Chromium, the page
served over HTTP as a user would) have `sdfc render`'s hit / miss mask within 1% of pixels; the
Shadertoy paste is what `sdfc compile --glsl-mode shadertoy` writes today (tests/test_glsl_hosts.py
runs that text in a Shadertoy-like page); the WebGPU script runs the WGSL module (wgpu, lavapipe).
"""

from __future__ import annotations

import functools
import http.server
import os
import shutil
import subprocess
import sys
import threading
from pathlib import Path

import numpy as np
import pytest
import webgl_harness
from test_backends import require

import sdflang
from sdflang import render
from sdflang.backends import Options, emit, runners

ROOT = Path(__file__).resolve().parent.parent
EMBED = ROOT / "examples/embed"
SDF = ROOT / "examples/dataset/gyroid_3d.sdf"
SDFC = str(Path(sys.executable).parent / "sdfc")
W, H = 96, 64
POINTS = np.random.default_rng(9).uniform(-1.2, 1.2, (400, 3)).astype(np.float32)


def _make(build: Path, *targets: str) -> None:
    if shutil.which("make") is None:
        pytest.skip("no make")
    proc = subprocess.run(["make", "-C", str(EMBED), f"BUILD={build}", f"SDF={SDF}", f"SDFC={SDFC}", *targets],
                          capture_output=True, text=True)
    assert proc.returncode == 0, proc.stdout + proc.stderr
    assert "warning" not in proc.stderr, proc.stderr


def _reference_mask() -> np.ndarray:
    require("opencl")
    prog = sdflang.load(SDF)
    return render.render(prog, None, None, render.RenderOptions(width=W, height=H, math="precise")).hit > 0


def _hits(rgb: np.ndarray) -> np.ndarray:
    bg = render.srgb8(np.array(render.RenderOptions().background)).astype(int)
    return ~np.all(np.abs(rgb.astype(int) - bg) <= 2, axis=-1)


def test_the_cpp_tracer_computes_sdfc_evals_bits_and_renders_its_view(tmp_path):
    require("c")
    _make(tmp_path, str(tmp_path / "tracer"))
    POINTS.tofile(tmp_path / "pts.f32")
    subprocess.run([str(tmp_path / "tracer"), "eval", "pts.f32", "vals.f32"], cwd=tmp_path, check=True)
    got = np.fromfile(tmp_path / "vals.f32", dtype=np.float32)
    want = runners.evaluate("c", sdflang.load(SDF), POINTS.astype(np.float64))
    assert np.array_equal(got.view(np.uint32), want.view(np.uint32))
    subprocess.run([str(tmp_path / "tracer"), "image", "out.ppm", str(W), str(H)], cwd=tmp_path, check=True)
    from PIL import Image

    img = np.asarray(Image.open(tmp_path / "out.ppm").convert("RGB"))
    ref = _reference_mask()
    assert 0.1 < ref.mean() < 0.9 and (_hits(img) != ref).mean() <= 0.01


def _icd_dir(tmp_path: Path) -> dict:
    """The OpenCL host's ICD loader finds the system's drivers, else PoCL from the package index
    (pyopencl's copy): a vendors folder naming its library."""
    if any(Path("/etc/OpenCL/vendors").glob("*.icd")):
        return {}
    import pyopencl

    libs = sorted((Path(pyopencl.__file__).parent / ".libs").glob("libpocl*.so*"))
    if not libs:
        pytest.skip("no OpenCL driver for a C host: install Debian's pocl-opencl-icd")
    vendors = tmp_path / "vendors"
    vendors.mkdir()
    (vendors / "pocl.icd").write_text(f"{libs[0]}\n")
    return {"OCL_ICD_VENDORS": str(vendors)}


def test_the_plain_c_opencl_host_computes_sdfc_evals_bits(tmp_path):
    require("opencl")
    if not Path("/usr/include/CL/cl.h").exists():
        pytest.skip("no OpenCL headers and loader: install Debian's ocl-icd-opencl-dev (scripts/system-deps.sh)")
    _make(tmp_path, str(tmp_path / "opencl_host"))
    POINTS.tofile(tmp_path / "pts.f32")
    proc = subprocess.run([str(tmp_path / "opencl_host"), "scene.cl", "pts.f32", "vals.f32"], cwd=tmp_path,
                          capture_output=True, text=True, env={**os.environ, **_icd_dir(tmp_path)})
    assert proc.returncode == 0, proc.stderr
    assert proc.stdout.startswith(f"{len(POINTS)} values, bound ")
    got = np.fromfile(tmp_path / "vals.f32", dtype=np.float32)
    want = runners.evaluate("opencl", sdflang.load(SDF), POINTS.astype(np.float64))
    assert np.array_equal(got.view(np.uint32), want.view(np.uint32))


def test_the_webgl2_page_draws_sdfc_renders_view_with_sliders_and_the_bound(tmp_path):
    if webgl_harness.chromium() is None:
        pytest.skip("no Chromium for the WebGL2 page: install Debian's chromium (scripts/system-deps.sh)")
    _make(tmp_path, "web")
    handler = functools.partial(http.server.SimpleHTTPRequestHandler, directory=str(tmp_path / "webgl2"))
    handler.log_message = lambda *a: None
    server = http.server.ThreadingHTTPServer(("127.0.0.1", 0), handler)
    threading.Thread(target=server.serve_forever, daemon=True).start()
    try:
        url = f"http://127.0.0.1:{server.server_address[1]}/index.html?w={W}&h={H}&test=1"
        res, _ = webgl_harness.run_url(url, timeout=120, wait_ms=60000)
    finally:
        server.shutdown()
    assert res.get("ok"), res.get("error")
    prog = sdflang.load(SDF)
    assert res["sliders"] == sum(1 for p in prog.params if p.type.size == 1 and p.lo is not None)
    L = runners.evaluate("c", prog, POINTS[:1].astype(np.float64), function="lipschitz")[0]
    assert abs(res["L"] - L) <= 1e-3 * L  # GLSL's bound (spec/abi.md, "The bound in GLSL")
    img = np.array(res["pixels"], dtype=np.uint8).reshape(H, W, 4)[::-1, :, :3]
    assert (_hits(img) != _reference_mask()).mean() <= 0.01


def test_the_shadertoy_paste_is_what_sdfc_writes():
    paste = (EMBED / "shadertoy/gyroid_3d.glsl").read_text(encoding="utf-8")
    assert paste == emit(sdflang.load(SDF), None, Options("glsl", glsl_mode="shadertoy")), (
        "regenerate: sdfc compile examples/dataset/gyroid_3d.sdf --target glsl --glsl-mode shadertoy "
        "-o examples/embed/shadertoy/gyroid_3d.glsl")


def test_the_webgpu_script_runs_the_wgsl_module(tmp_path):
    require("wgsl")
    _make(tmp_path, str(tmp_path / "scene.wgsl"))
    pts = POINTS.astype(np.float64)
    np.save(tmp_path / "pts.npy", pts)
    prog = sdflang.load(SDF)
    for sets, params in (([], None), (["a=9.5", "t=0.8"], {"a": 9.5, "t": 0.8})):
        proc = subprocess.run([sys.executable, str(EMBED / "webgpu/run.py"), "scene.wgsl", "pts.npy", "vals.npy", *sets],
                              cwd=tmp_path, capture_output=True, text=True)
        assert proc.returncode == 0, proc.stderr
        assert proc.stdout.startswith(f"{len(pts)} values on ")
        got = np.load(tmp_path / "vals.npy")
        np.testing.assert_allclose(got, runners.evaluate("wgsl", prog, pts, params=params), rtol=1e-6, atol=1e-9)
        np.testing.assert_allclose(got, runners.evaluate("numpy", prog, pts, params=params), rtol=1e-5, atol=1e-6)
