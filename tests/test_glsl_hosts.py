"""`--glsl-mode shadertoy` and `--glsl-mode vulkan` in their hosts (spec/abi.md, "GLSL hosts").

Shadertoy: the paste passes glslangValidator as GLSL ES 3.00 behind what Shadertoy declares, and
a Shadertoy-like page in headless Chromium (tests/shadertoy_harness.py) draws a frame whose hit /
miss mask is `sdfc render`'s of the same view (within 1% of pixels). Vulkan: the std140 offsets
of the params table are glslang's reflection of the block, and the file compiled by
glslangValidator -V runs on Mesa's lavapipe through wgpu (tests/vulkan_harness.py), with the
params written at the table's offsets, giving the reference's values.
"""

from __future__ import annotations

import json
import re
import subprocess
from pathlib import Path

import numpy as np
import pytest
import shadertoy_harness
import vulkan_harness
import webgl_harness
from test_backends import require

import sdflang
from sdflang import bounds, render
from sdflang.backends import Options, emit, runners
from sdflang.cli import main

ROOT = Path(__file__).resolve().parent.parent
DATASET = ROOT / "examples/dataset"

# Every param type, away from identity values, so a wrong offset or a transposed mat3 shows.
ALL_TYPES = """param s: float = 1.5 in [0.5, 3.0];
param off: vec3 = vec3(0.1, -0.2, 0.3);
param R: mat3 = mat3(0.8, -0.6, 0.0, 0.6, 0.8, 0.0, 0.0, 0.0, 1.0);
param w: vec2 = vec2(0.25, 0.5);
param k: float = 0.7;
sdf mixed(p) {
    let q = R * (p - off);
    length(q) * k - s * w.x + q.x * w.y + 0.1 * sin(5.0 * q.y)
}
"""
OTHER = {"s": 2.0, "off": [-0.3, 0.2, 0.05], "R": [[0.0, 0.0, 1.0], [0.6, 0.8, 0.0], [-0.8, 0.6, 0.0]],
         "w": [0.4, -0.3], "k": 1.25}
POINTS = np.random.default_rng(3).uniform(-1.2, 1.2, (300, 3))


def _glslang() -> str:
    require("glslang")
    return runners.glslang_validator()


@pytest.fixture(scope="module")
def lavapipe():
    require("wgsl")  # wgpu and a Vulkan adapter: the WGSL backend's
    return vulkan_harness.adapter()


# --- Shadertoy -------------------------------------------------------------------------------------
@pytest.mark.parametrize("name", ["gyroid_3d", "spheres_2d"])
def test_shadertoy_paste_draws_what_sdfc_render_draws(name):
    exe = webgl_harness.chromium()
    if exe is None:
        pytest.skip("no Chromium for the Shadertoy page: install Debian's chromium (scripts/system-deps.sh)")
    prog = sdflang.load(DATASET / f"{name}.sdf")
    text = emit(prog, None, Options("glsl", glsl_mode="shadertoy"))
    assert "#version" not in text and not re.search(r"^\s*uniform\b", text, re.M)
    W, H = 96, 64
    img = shadertoy_harness.run(text, W, H)
    bg = render.srgb8(np.array(render.RenderOptions().background))
    miss = np.all(np.abs(img.astype(int) - bg.astype(int)) <= 2, axis=-1)
    ref = render.render(prog, None, None, render.RenderOptions(width=W, height=H, math="precise"))
    assert 0.1 < (ref.hit > 0).mean() < 0.9  # a view with both
    assert (miss != (ref.hit == 0)).mean() <= 0.01
    # the shading is the renderer's: lit pixels within a few levels of sdfc render's image
    both = ~miss & (ref.hit > 0)
    diff = np.abs(img.astype(int) - render.srgb8(ref.rgb).astype(int))[both]
    assert np.median(diff) <= 2


def test_shadertoy_paste_compiles_as_es300_behind_shadertoys_declarations(tmp_path):
    glslang = _glslang()
    prog = sdflang.loads(ALL_TYPES)
    text = emit(prog, None, Options("glsl", glsl_mode="shadertoy"))
    for extra in ("", "#define mixed_BOUND_AT_RUNTIME\n"):
        src = tmp_path / "image.frag"
        src.write_text(shadertoy_harness.PREAMBLE + extra + text + shadertoy_harness.MAIN)
        proc = subprocess.run([glslang, str(src)], capture_output=True, text=True)
        assert proc.returncode == 0, proc.stdout


def test_shadertoy_bound_is_the_bound_at_the_defaults_rounded_up():
    prog = sdflang.load(DATASET / "gyroid_3d.sdf")
    text = emit(prog, None, Options("glsl", glsl_mode="shadertoy"))
    got = np.float32(re.search(r"const float gyroid_3d_L = ([0-9.e+-]+);", text).group(1))
    want = bounds.at_point(prog, "gyroid_3d", prog.param_values(None))
    assert float(got) >= want and float(np.nextafter(got, np.float32(0))) < want
    consts = re.search(r"const gyroid_3d_params gyroid_3d_u = gyroid_3d_params\((.*)\);", text).group(1)
    assert [np.float32(x) for x in consts.split(", ")] == [np.float32(p.default[0]) for p in prog.params]


# --- Vulkan ----------------------------------------------------------------------------------------
def _reflection(dump: str, block: str) -> tuple[dict[str, int], int, int]:
    """glslang's reflection of the params block: offset per field, the block's size and binding."""
    offsets = {m.group(1): int(m.group(2)) for m in re.finditer(rf"^{block}\.params\.(\w+): offset (\d+)", dump, re.M)}
    m = re.search(rf"^{block}: offset -1, type \w+, size (\d+), index \d+, binding (-?\d+)", dump, re.M)
    return offsets, int(m.group(1)), int(m.group(2))


@pytest.mark.parametrize("source", ["all_types", *sorted(p.stem for p in DATASET.glob("*.sdf"))])
def test_vulkan_table_offsets_are_glslangs_std140_layout(source):
    glslang = _glslang()
    prog = sdflang.loads(ALL_TYPES) if source == "all_types" else sdflang.load(DATASET / f"{source}.sdf")
    prefix = prog.entries[0].name
    text = emit(prog, None, Options("glsl", glsl_mode="vulkan", glsl_binding=3, glsl_set=1))
    assert text.startswith("#version 450\n") and "layout(std140, set = 1, binding = 3) uniform" in text
    _, dump = vulkan_harness.spirv(vulkan_harness.compute_shader(text, prefix), glslang, reflect=True)
    offsets, size, binding = _reflection(dump, f"{prefix}_block")
    rows = json.loads(vulkan_harness.TABLE_RE.search(text).group(1))
    assert {r["field"]: r["offset"] for r in rows} == offsets
    assert binding == 3 and f"the block's one member, {size} bytes" in text


@pytest.mark.parametrize("push", [False, True], ids=["uniform_block", "push_constants"])
def test_vulkan_output_runs_on_lavapipe_with_the_tables_layout(lavapipe, push):
    glslang = _glslang()
    prog = sdflang.loads(ALL_TYPES)
    text = emit(prog, None, Options("glsl", glsl_mode="vulkan", glsl_push_constants=push))
    assert ("layout(push_constant, std140) uniform" in text) == push
    code, _ = vulkan_harness.spirv(vulkan_harness.compute_shader(text, "mixed"), glslang)
    for values in (None, OTHER):
        got = vulkan_harness.run(code, POINTS, vulkan_harness.params_bytes(text, values), push)
        want = runners.evaluate("numpy", prog, POINTS, params=values)
        np.testing.assert_allclose(got, want, rtol=1e-5, atol=1e-5)


def test_a_dataset_example_runs_on_lavapipe(lavapipe):
    glslang = _glslang()
    prog = sdflang.load(DATASET / "gyroid_3d.sdf")
    text = emit(prog, None, Options("glsl", glsl_mode="vulkan", math="precise"))
    code, _ = vulkan_harness.spirv(vulkan_harness.compute_shader(text, "gyroid_3d"), glslang)
    got = vulkan_harness.run(code, POINTS, vulkan_harness.params_bytes(text), push=False)
    np.testing.assert_allclose(got, runners.evaluate("numpy", prog, POINTS), rtol=1e-4, atol=1e-4)


# --- options ---------------------------------------------------------------------------------------
@pytest.mark.parametrize("args, message", [
    (["--glsl-set", "1"], "--glsl-set, --glsl-binding, --glsl-push-constants: only with --glsl-mode vulkan"),
    (["--glsl-mode", "vulkan", "--glsl-version", "300es"], "Vulkan GLSL is #version 450"),
    (["--glsl-mode", "vulkan", "--glsl-push-constants", "--glsl-binding", "2"], "push constants have no set"),
    (["--glsl-mode", "vulkan", "--glsl-set", "70000"], "--glsl-set 70000: choose from 0 to 65535"),
    (["--target", "cuda", "--glsl-binding", "1"], "only for --target glsl --glsl-mode vulkan"),
])
def test_vulkan_options_are_checked(tmp_path, capsys, args, message):
    out = tmp_path / "out.glsl"
    target = "glsl"
    if args[0] == "--target":
        target, args = args[1], args[2:]
    rc = main(["compile", str(ROOT / "examples/hello.sdf"), "--target", target, *args, "-o", str(out)])
    err = capsys.readouterr().err
    assert rc == 1 and message in err and "error:" in err and not out.exists()


# --- standalone ------------------------------------------------------------------------------------
def test_a_desktop_uniform_starts_at_the_defaults():
    """GLSL 4.50's uniform has the defaults as its initializer: a shader whose host sets nothing
    computes the entry at the defaults (moderngl on llvmpipe)."""
    try:
        ctx = runners.gl_context()
    except runners.BackendUnavailable as exc:
        pytest.skip(f"no OpenGL 4.5 context: {exc}")
    prog = sdflang.loads(ALL_TYPES)
    text = emit(prog, None, Options("glsl"))
    assert "uniform mixed_params mixed_u = mixed_params(" in text
    shader = ctx.compute_shader(text + runners.COMPUTE_MAIN.format(call="mixed_sdf(p)"))
    pts = np.ascontiguousarray(POINTS, dtype=np.float32)
    shader["sdf_count"].value = len(pts)
    pbuf, obuf = ctx.buffer(pts.tobytes()), ctx.buffer(reserve=4 * len(pts))
    pbuf.bind_to_storage_buffer(0)
    obuf.bind_to_storage_buffer(1)
    shader.run(group_x=-(-len(pts) // 64))
    ctx.finish()
    got = np.frombuffer(obuf.read(), dtype=np.float32)
    np.testing.assert_allclose(got, runners.evaluate("numpy", prog, POINTS), rtol=1e-5, atol=1e-5)


def test_opengl_spirv_hosts_take_the_vulkan_block_as_it_is(tmp_path):
    """glslangValidator -G (OpenGL SPIR-V): the vulkan mode's block compiles as it is; the
    standalone uniform needs --auto-map-locations (a plain uniform has no location)."""
    glslang = _glslang()
    prog = sdflang.load(DATASET / "gyroid_3d.sdf")
    for mode, flags in (("vulkan", []), ("standalone", ["--auto-map-locations"])):
        src = tmp_path / f"{mode}.comp"
        src.write_text(vulkan_harness.compute_shader(emit(prog, None, Options("glsl", glsl_mode=mode)), "gyroid_3d"))
        proc = subprocess.run([glslang, "-G", *flags, str(src), "-o", str(tmp_path / f"{mode}.spv")],
                              capture_output=True, text=True)
        assert proc.returncode == 0, proc.stdout


def test_shadertoy_refuses_an_entry_without_a_bound(tmp_path, capsys):
    src = tmp_path / "jump.sdf"
    src.write_text("sdf jump(p) = floor(p.x * 3.0) + length(p) - 1.0;\n")
    out = tmp_path / "jump.glsl"
    rc = main(["compile", str(src), "--target", "glsl", "--glsl-mode", "shadertoy", "-o", str(out)])
    err = capsys.readouterr().err
    assert rc == 1 and "has no Lipschitz bound at its defaults" in err and not out.exists()


def test_push_constants_beyond_128_bytes_say_so():
    big = emit(sdflang.load(DATASET / "porous_28d.sdf"), None, Options("glsl", glsl_mode="vulkan", glsl_push_constants=True))
    small = emit(sdflang.load(DATASET / "gyroid_3d.sdf"), None, Options("glsl", glsl_mode="vulkan", glsl_push_constants=True))
    assert "160 bytes of push constants: above the 128" in big and "bytes of push constants" not in small
