"""The OpenCL sphere tracer: agreement with a reference render, analytic scenes (depths of a
sphere and a plane, rays starting inside, t_max), every strategy NaN-free and not missing what
the reference hits, the CLI's files and errors."""

from __future__ import annotations

import json
import math
from pathlib import Path

import numpy as np
import pytest

import sdflang
from sdflang import render as R
from sdflang.backends import runners
from sdflang.cli import main
from sdflang.tables import strategy_names

ROOT = Path(__file__).resolve().parent.parent
ALL = strategy_names()  # every strategy but the reference, every-N at N = 10, 100, 500
# The TPMS examples, each with a view that shows a few cells: (file, entry, box half-size).
TPMS = [("examples/dataset/gyroid_1d.sdf", None, 0.1), ("examples/dataset/gyroid_3d.sdf", None, 0.2),
        ("examples/dataset/gyroid_5d.sdf", None, 0.3), ("examples/hello.sdf", "shell", 1.0),
        ("spec/conformance/programs/stdlib_tpms.sdf", "gyroid_level", 3.0),
        ("spec/conformance/programs/stdlib_tpms.sdf", "schwarz_p_level", 3.0),
        ("spec/conformance/programs/stdlib_tpms.sdf", "schwarz_d_level", 3.0)]
MISS_TOLERANCE = 0.005  # at most 0.5% of the pixels may miss a surface the reference hits


@pytest.fixture(scope="module", autouse=True)
def _opencl():
    try:
        runners.opencl_context()
    except runners.BackendUnavailable as exc:
        pytest.skip(f"OpenCL unavailable: {exc.diagnostics[0].message}")


def _opts(strategy="fixed", half=1.0, size=48, **kw):
    name, n = R.parse_strategy(strategy)
    eye = tuple(half * c for c in (2.2, 1.7, 2.6))
    return R.RenderOptions(width=size, height=size, strategy=name, every_n=n, box=(-half,) * 3 + (half,) * 3,
                           camera=R.Camera(eye=eye), **kw)


@pytest.mark.parametrize("path,entry,half", TPMS, ids=lambda x: str(x))
def test_fixed_agrees_with_the_reference_on_every_tpms_example(path, entry, half):
    prog = sdflang.load(ROOT / path)
    fixed = R.render(prog, entry, None, _opts("fixed", half), progress=False)
    ref = R.render(prog, entry, None, _opts("reference", half), progress=False)
    assert 0 < fixed.stats["hits"] < 48 * 48  # the view shows surface and background
    cmp = R.compare(fixed, ref)
    assert cmp["hit_mismatch"] <= 0.005, cmp
    assert cmp["psnr"] >= 35.0, cmp


@pytest.mark.parametrize("strategy", ALL)
def test_no_strategy_gives_nan_or_misses_what_the_reference_hits(strategy):
    for path, half in [("examples/dataset/gyroid_3d.sdf", 0.2), ("examples/scenes/multiscale_particles.sdf", 1.0)]:
        prog = sdflang.load(ROOT / path)
        res = R.render(prog, None, None, _opts(strategy, half, size=40), progress=False)
        ref = R.render(prog, None, None, _opts("reference", half, size=40), progress=False)
        assert res.stats["nan_pixels"] == 0 and np.all(np.isfinite(res.rgb))
        cmp = R.compare(res, ref)
        assert cmp["missed"] <= MISS_TOLERANCE, (path, cmp)
        assert cmp["psnr"] >= 30.0, (path, cmp)


def _sphere_truth(opts: R.RenderOptions, radius: float):
    """Ray-sphere intersection distances computed directly (inf where the ray misses)."""
    cam = opts.camera.basis(opts.width / opts.height).astype(np.float64)
    eye, fwd, right, up, tan = cam[0:3], cam[3:6], cam[6:9], cam[9:12], cam[12]
    xs = (2 * (np.arange(opts.width) + 0.5) / opts.width - 1) * tan * cam[13]
    ys = (1 - 2 * (np.arange(opts.height) + 0.5) / opts.height) * tan
    d = fwd + xs[None, :, None] * right + ys[:, None, None] * up
    d /= np.linalg.norm(d, axis=-1, keepdims=True)
    b = d @ eye
    c = eye @ eye - radius**2
    disc = b * b - c
    t = -b - np.sqrt(np.maximum(disc, 0))
    return np.where(disc > 0, t, np.inf), d


@pytest.mark.parametrize("strategy", ["fixed", "bisection", "adaptive", "gated-level"])
def test_sphere_depths_match_the_analytic_intersection(strategy):
    prog = sdflang.loads("sdf ball(p) = length(p) - 0.6;")
    opts = _opts(strategy, 1.0, size=64)
    res = R.render(prog, None, None, opts, progress=False)
    truth, _ = _sphere_truth(opts, 0.6)
    inside = np.isfinite(truth)
    # away from the silhouette (grazing pixels may go either way) hit/miss is exact
    t_edge, _ = _sphere_truth(opts, 0.6 * 0.97)
    t_out, _ = _sphere_truth(opts, 0.6 * 1.03)
    sure_hit, sure_miss = np.isfinite(t_edge), ~np.isfinite(t_out)
    assert np.all(res.hit[sure_hit] == 1) and np.all(res.hit[sure_miss] == 0)
    err = np.abs(res.depth[sure_hit] - truth[sure_hit])
    assert err.max() < 2e-3 * float(truth[inside].min()) + 1e-4, err.max()


def test_rays_starting_inside_the_solid_find_the_surface_from_inside():
    """s = sign(d): from the centre of a ball every ray hits its surface at the radius."""
    prog = sdflang.loads("sdf ball(p) = length(p) - 0.6;")
    opts = _opts("fixed", 1.0, size=32, cut=False)
    opts.camera = R.Camera(eye=(0.0, 0.0, 0.0), target=(0.0, 0.0, -1.0), fov=90.0)
    for strategy in ("fixed", "adaptive", "bisection"):
        opts.strategy = strategy
        res = R.render(prog, None, None, opts, progress=False)
        assert np.all(res.hit == 1)
        np.testing.assert_allclose(res.depth, 0.6, atol=1e-3)


def test_cut_faces_and_t_max():
    prog = sdflang.loads("sdf slab(p) = p.y - 0.2;")  # solid below y = 0.2
    opts = _opts("fixed", 1.0, size=32)
    res = R.render(prog, None, None, opts, progress=False)
    assert (res.hit == 2).any() and (res.hit == 1).any()  # side faces of the cut block and its top
    top = res.hit == 1
    # the top face of the block is at y = 0.2: check the hit points' height
    cam = opts.camera.basis(1.0).astype(np.float64)
    _, dirs = _sphere_truth(opts, 1.0)
    pts = cam[0:3] + res.depth[..., None] * dirs
    np.testing.assert_allclose(pts[top][:, 1], 0.2, atol=2e-3)
    opts.t_max = 1.0  # the box is farther than that from the eye
    assert R.render(prog, None, None, opts, progress=False).stats["hits"] == 0


def test_grazing_rays_stay_finite():
    prog = sdflang.loads("sdf ground(p) = p.y;")  # seen from just above: the rays meet it at grazing angles
    opts = _opts("fixed", 1.0, size=48, cut=False)
    opts.camera = R.Camera(eye=(0.0, 0.03, 0.9), target=(0.0, 0.0, -1.0), fov=20.0)
    for strategy in ("fixed", "gated-fmod", "every-10"):
        opts.strategy = strategy
        res = R.render(prog, None, None, opts, progress=False)
        assert res.stats["nan_pixels"] == 0 and res.stats["steps_max"] <= opts.max_steps
        assert res.stats["hits"] > 0
        _, dirs = _sphere_truth(opts, 1.0)
        ys = opts.camera.eye[1] + res.depth * dirs[..., 1]
        np.testing.assert_allclose(ys[res.hit == 1], 0.0, atol=2e-3)  # the hits lie on the plane


def test_srgb_and_psnr():
    # IEC 61966-2-1: 0.5 linear is 0.7354 encoded, 188 of 255; 0.002 is in the linear segment
    assert R.srgb8(np.array([0.0, 0.002, 0.5, 1.0, 2.0])).tolist() == [0, 7, 188, 255, 255]
    a = np.zeros((4, 4, 3), np.uint8)
    b = a.copy()
    b[0, 0, 0] = 255
    assert R.psnr(a, a) == math.inf
    assert R.psnr(a, b) == pytest.approx(10 * math.log10(255**2 / (255**2 / 48)))


def test_cli_writes_image_stats_and_maps(tmp_path, capsys):
    from PIL import Image

    out, stats, heat, nrm, depth = (tmp_path / n for n in ("a.png", "s.json", "h.png", "n.png", "d.npy"))
    rc = main(["render", str(ROOT / "examples/dataset/gyroid_3d.sdf"), "-o", str(out), "--size", "40x30",
               "--box=-0.2,-0.2,-0.2,0.2,0.2,0.2", "--camera", "0.44,0.34,0.52,0,0,0,40", "--strategy", "every-10",
               "--stats", str(stats), "--heatmap", str(heat), "--normals", str(nrm), "--depth", str(depth),
               "--set", "a=6.5", "--compare", "--shadows", "--ao"])
    assert rc == 0
    assert capsys.readouterr().err == ""  # not a terminal: no progress bar
    for png in (out, heat, nrm):
        with Image.open(png) as im:
            assert im.size == (40, 30) and im.mode == "RGB"
    s = json.loads(stats.read_text())
    for key in ("sdf_evals", "gradient_evals", "steps_mean", "steps_max", "hits", "misses", "kernel_ms", "device",
                "strategy", "width", "height"):
        assert key in s
    assert s["strategy"] == "every-10" and s["hits"] + s["misses"] == 1200 and s["gradient_evals"] > 0
    assert s["reference"]["psnr"] > 30
    d = np.load(depth)
    assert d.shape == (30, 40) and np.isfinite(d).sum() == s["hits"]


@pytest.mark.parametrize("args,message", [
    (["--size", "40"], "expected WIDTHxHEIGHT"),
    (["--strategy", "every-0"], "--strategy 'every-0'"),
    (["--strategy", "fast"], "choose one of fixed"),
    (["--camera", "1,2,3"], "--camera '1,2,3'"),
    (["--camera", "0,0,0,0,0,0"], "the eye and the target must differ"),
    (["--box=1,1,1,0,0,0"], "each max must exceed its min"),
    (["--set", "a=99"], "outside the declared range"),
    (["--delta-min", "0"], "--delta-min"),
])
def test_cli_errors(tmp_path, capsys, args, message):
    out = tmp_path / "x.png"
    assert main(["render", str(ROOT / "examples/dataset/gyroid_3d.sdf"), "-o", str(out), *args]) == 1
    assert message in capsys.readouterr().err
    assert not out.exists()


def test_an_entry_without_a_bound_is_refused(tmp_path, capsys):
    src = tmp_path / "j.sdf"
    src.write_text("sdf j(p) = floor(p.x) + p.y;\n")
    assert main(["render", str(src), "-o", str(tmp_path / "j.png"), "--size", "8x8"]) == 1
    assert "has no Lipschitz bound" in capsys.readouterr().err


def test_progress_bar_on_request(capsys):
    prog = sdflang.loads("sdf ball(p) = length(p) - 0.6;")
    R.render(prog, None, None, _opts("fixed", 1.0, size=16), progress=True)
    assert "render fixed" in capsys.readouterr().err


def test_seed_variants_central_differences_and_no_overlap_check():
    """The seed's literal Algorithm 1 (central differences, no overlap check) stays NaN-free and
    counts 6 evaluations per gradient check."""
    prog = sdflang.load(ROOT / "examples/scenes/multiscale_particles.sdf")
    a = R.render(prog, None, None, _opts("every-10", size=24, gradient="central", overlap_check=False), progress=False)
    b = R.render(prog, None, None, _opts("every-10", size=24, gradient="forward"), progress=False)
    assert a.stats["nan_pixels"] == 0 and a.stats["gradient_evals"] > 0
    assert a.stats["evals_per_pixel"] * 576 == a.stats["sdf_evals"] + 6 * a.stats["gradient_evals"]
    assert b.stats["evals_per_pixel"] * 576 == b.stats["sdf_evals"] + 3 * b.stats["gradient_evals"]


@pytest.mark.parametrize("args,message", [
    (["--max-steps", "3000000000"], "--max-steps"),
    (["--strategy", "every-3000000000"], "--strategy"),
    (["--t-min", "5", "--t-max", "1"], "--t-max: must exceed --t-min"),
    (["--t-min", "nan"], "--t-min"),
    (["--set", "eta=1e39"], None),  # outside the declared range
    (["--camera", "1e300,1e300,1e300,0,0,0"], "within +-1e9"),
    (["--light", "0,0,0"], "--light"),
])
def test_review_regressions_cli_inputs(tmp_path, capsys, args, message):
    out = tmp_path / "x.png"
    assert main(["render", str(ROOT / "examples/dataset/gyroid_3d.sdf"), "-o", str(out), "--size", "8x8", *args]) == 1
    err = capsys.readouterr().err
    assert "Traceback" not in err and "error" in err and (message is None or message in err)
    assert not out.exists()


def test_review_regressions_outputs(tmp_path, capsys):
    import os
    import stat

    src = str(ROOT / "examples/hello.sdf")
    a = tmp_path / "a.png"
    assert main(["render", src, "-o", str(a), "--heatmap", str(a), "--size", "8x8"]) == 1
    assert "named as two outputs" in capsys.readouterr().err and not a.exists()
    assert main(["render", src, "-o", "/proc/no/a.png", "--size", "8x8"]) == 1
    assert "Traceback" not in capsys.readouterr().err
    old = os.umask(0o022)
    try:
        stats = tmp_path / "s.json"
        assert main(["render", src, "-o", str(a), "--size", "8x8", "--stats", str(stats), "--compare"]) == 0
    finally:
        os.umask(old)
    assert stat.S_IMODE(a.stat().st_mode) == 0o644
    def no_constants(name):
        raise AssertionError(f"{name} is not JSON")

    json.loads(stats.read_text(), parse_constant=no_constants)  # strict JSON: no NaN or Infinity
    # one output that cannot be written: none is written
    b, c = tmp_path / "b.png", tmp_path / "missing" / "c.png"
    assert main(["render", src, "-o", str(b), "--heatmap", str(c), "--size", "8x8"]) == 1
    assert not b.exists()


def test_math_modes_render_the_same_picture(tmp_path):
    """--math picks the traced SDF's float functions: the modes agree to within a few pixel levels."""
    from PIL import Image

    images = {}
    for mode in ("fast", "precise", "native"):
        out = tmp_path / f"{mode}.png"
        assert main(["render", str(ROOT / "examples/dataset/gyroid_3d.sdf"), "-o", str(out), "--size", "32x24",
                     "--box=-0.2,-0.2,-0.2,0.2,0.2,0.2", "--camera", "0.44,0.34,0.52,0,0,0,40", "--math", mode]) == 0
        with Image.open(out) as im:
            images[mode] = np.asarray(im, dtype=np.float64)
    assert R.psnr(images["fast"], images["precise"]) > 35 and R.psnr(images["fast"], images["native"]) > 35
    with pytest.raises(sdflang.SdfError, match="--math 'quick'"):
        R.render(sdflang.loads("sdf ball(p) = length(p) - 0.6;"), None, None, R.RenderOptions(math="quick"))
