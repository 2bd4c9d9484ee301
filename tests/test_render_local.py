"""--strategy local (spec/render.md, "local"): the brick map encloses the field, the tracer that
walks it hits what fixed hits where fixed converges (and what it runs out of steps for), takes
fewer evaluations where the map helps, and marches as fixed where the probe says it cannot."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
from sizes import FULL, size

import sdflang
from sdflang import render as R
from sdflang import render_local
from sdflang.backends import runners
from sdflang.cli import main

ROOT = Path(__file__).resolve().parent.parent
BALL = "sdf ball(p) = length(p) - 0.6;"


@pytest.fixture(scope="module", autouse=True)
def _opencl():
    try:
        runners.opencl_context()
    except runners.BackendUnavailable as exc:
        pytest.skip(f"OpenCL unavailable: {exc.diagnostics[0].message}")


def _opts(strategy="local", half=1.0, px=48, **kw):
    eye = tuple(half * c for c in (2.2, 1.7, 2.6))
    return R.RenderOptions(width=px, height=px, strategy=strategy, box=(-half,) * 3 + (half,) * 3,
                           camera=R.Camera(eye=eye), **kw)


def _rays(opts: R.RenderOptions):
    """The eye and the unit ray directions, computed here from the camera's definition."""
    cam = opts.camera.basis(opts.width / opts.height).astype(np.float64)
    eye, fwd, right, up, tan = cam[0:3], cam[3:6], cam[6:9], cam[9:12], cam[12]
    xs = (2 * (np.arange(opts.width) + 0.5) / opts.width - 1) * tan * cam[13]
    ys = (1 - 2 * (np.arange(opts.height) + 0.5) / opts.height) * tan
    d = fwd + xs[None, :, None] * right + ys[:, None, None] * up
    return eye, d / np.linalg.norm(d, axis=-1, keepdims=True)


def _agree_where_fixed_converged(local, fixed, opts, depth_tol=8.0):
    """Where fixed stopped before its last step, local gives the same hit/miss (grazing rays aside:
    at most 0.5% of those pixels) and, where both hit, the same depth within the hit test's band
    (for 99.5% of them): both stop where |f| / L < precision * t, a band whose depth is up to
    L / |grad f| times precision * t head-on (6 in multiscale's top layer), more at an angle."""
    settled = fixed.steps < opts.max_steps
    differ = (local.hit > 0) != (fixed.hit > 0)
    assert differ[settled].mean() <= 0.005, differ[settled].mean()
    both = settled & (local.hit > 0) & (fixed.hit > 0)
    rel = np.abs(local.depth[both] - fixed.depth[both]) / fixed.depth[both]
    assert both.sum() > 0 and np.mean(rel <= depth_tol * opts.precision) >= 0.995, np.sort(rel)[-5:]


@pytest.mark.parametrize("path,entry,n", [("examples/scenes/multiscale_particles.sdf", None, 8)]
                         + ([("examples/figures/rock_pile.sdf", "rock_pile", 4)] if FULL else []))
def test_the_brick_map_encloses_the_field_and_its_slopes(path, entry, n):
    prog = sdflang.load(ROOT / path)
    bricks, boxes = render_local.brick_map(prog, entry, None, _opts(), n)
    assert bricks.shape == (n**3, 4) and boxes.shape == (n**3, 6)
    rng = np.random.default_rng(3)
    k = size(400, 60)
    pts = rng.uniform(boxes[:, None, :3], boxes[:, None, 3:], (len(boxes), k, 3)).reshape(-1, 3)
    f = prog.evaluate(pts, entry=entry, double=True).reshape(len(boxes), k)
    ok = np.isfinite(f)
    assert np.all((f >= bricks[:, :1] - 1e-6) | ~ok) and np.all((f <= bricks[:, 1:2] + 1e-6) | ~ok)
    # a difference quotient over a small step inside the brick never exceeds its Lmax
    h = 1e-4 * float(np.min(boxes[:, 3:] - boxes[:, :3]))
    q = pts.reshape(len(boxes), k, 3)[:, : k // 2]
    e = rng.normal(size=q.shape)
    e /= np.linalg.norm(e, axis=-1, keepdims=True)
    inside = np.all((q + h * e >= boxes[:, None, :3]) & (q + h * e <= boxes[:, None, 3:]), axis=-1)
    f2 = prog.evaluate((q + h * e).reshape(-1, 3), entry=entry, double=True).reshape(q.shape[:2])
    slope = np.abs(f2 - f[:, : k // 2]) / h
    assert np.all((slope <= bricks[:, 2:3] * (1 + 1e-3) + 1e-3) | ~inside)


def test_multiscale_local_hits_what_fixed_hits_with_fewer_evaluations():
    prog = sdflang.load(ROOT / "examples/scenes/multiscale_particles.sdf")
    opts = _opts(px=size(96, 48), bricks=16)
    local = R.render(prog, None, None, opts, progress=False)
    fixed = R.render(prog, None, None, _opts("fixed", px=opts.width), progress=False)
    _agree_where_fixed_converged(local, fixed, opts)
    assert local.stats["bricks"] == 16**3 and local.stats["bricks_skipped_per_pixel"] > 0.5
    # the brick map's slopes (4 in the top layer, where the static bound is 24) and skips pay
    assert local.stats["evals_per_pixel"] <= 0.85 * fixed.stats["evals_per_pixel"]
    assert local.stats["nan_pixels"] == 0


def test_noise_pile_local_reaches_the_surface_fixed_runs_out_of_steps_before():
    """The noise's static bound is 110 (its true slope 1-20): fixed runs 1500 steps on rays that
    pass near the grains; local's bricks bound the slope locally. Both agree where fixed
    converged, and local has fewer unconverged rays."""
    prog = sdflang.load(ROOT / "examples/figures/noise_pile.sdf")
    px = size(48, 24)
    opts = _opts(px=px, bricks=24)
    local = R.render(prog, None, None, opts, progress=False)
    fixed = R.render(prog, None, None, _opts("fixed", px=px), progress=False)
    _agree_where_fixed_converged(local, fixed, opts)
    assert (local.steps >= opts.max_steps).sum() <= (fixed.steps >= opts.max_steps).sum()
    assert local.stats["evals_per_pixel"] <= 0.6 * fixed.stats["evals_per_pixel"]


@pytest.mark.parametrize("n", [1, 8])
def test_ball_depths_through_the_brick_map_match_the_analytic_intersection(n):
    prog = sdflang.loads(BALL)
    opts = _opts(px=64, bricks=n)
    res = R.render(prog, None, None, opts, progress=False)
    eye, d = _rays(opts)
    b, c = d @ eye, eye @ eye - 0.36
    disc = b * b - c
    truth = np.where(disc > 0, -b - np.sqrt(np.maximum(disc, 0)), np.inf)
    # away from the silhouette hit/miss is exact (the radius +-3%)
    sure_hit = (b * b - (eye @ eye - (0.6 * 0.97) ** 2)) > 0
    sure_miss = (b * b - (eye @ eye - (0.6 * 1.03) ** 2)) <= 0
    assert np.all(res.hit[sure_hit] == 1) and np.all(res.hit[sure_miss] == 0)
    err = np.abs(res.depth[sure_hit] - truth[sure_hit])
    assert err.max() < 2e-3 * float(truth[np.isfinite(truth)].min()) + 1e-4, err.max()
    if n == 8:
        assert res.stats["bricks_skipped_per_pixel"] > 1.0  # the bricks around the ball are crossed unevaluated


def test_rays_from_inside_cross_the_bricks_inside_the_solid():
    prog = sdflang.loads(BALL)
    opts = _opts(px=32, bricks=12, cut=False)
    opts.camera = R.Camera(eye=(0.0, 0.0, 0.0), target=(0.0, 0.0, -1.0), fov=90.0)
    res = R.render(prog, None, None, opts, progress=False)
    assert np.all(res.hit == 1)
    np.testing.assert_allclose(res.depth, 0.6, atol=1e-3)
    assert res.stats["bricks_skipped_per_pixel"] > 0  # bricks with fmax < 0 on the way out


def test_the_probe_leaves_a_cheap_field_to_fixed_bit_for_bit():
    """gyroid_3d takes about 10 evaluations per ray: no map, and fixed's image exactly."""
    prog = sdflang.load(ROOT / "examples/dataset/gyroid_3d.sdf")
    local = R.render(prog, None, None, _opts(half=0.2), progress=False)
    fixed = R.render(prog, None, None, _opts("fixed", half=0.2), progress=False)
    assert local.stats["bricks_per_side"] == 0 and local.stats["probe_evals_per_pixel"] < render_local.LOCAL_MIN_EVALS
    assert np.array_equal(local.rgb, fixed.rgb) and np.array_equal(local.depth, fixed.depth)
    assert np.array_equal(local.evals, fixed.evals)


@pytest.mark.parametrize("budget,keep,side", [(1e9, 1e9, 32), (0.0, 1e9, 0), (1e9, 0.0, 0)])
def test_the_probes_choice_of_a_map(monkeypatch, budget, keep, side):
    """Multiscale's probe rays take 60 evaluations: the map is priced; a budget any map fits takes
    the first candidate, a zero budget none, and a map the probe's rays do not gain from (KEEP 0)
    is left unused. The render is then the one --bricks gives (0: fixed's), bit for bit."""
    prog = sdflang.load(ROOT / "examples/scenes/multiscale_particles.sdf")
    monkeypatch.setattr(render_local, "BUDGET", budget)
    monkeypatch.setattr(render_local, "KEEP", keep)
    auto = R.render(prog, None, None, _opts(px=32), progress=False)
    assert auto.stats["probe_evals_per_pixel"] >= render_local.LOCAL_MIN_EVALS
    assert auto.stats["bricks_per_side"] == side
    assert set(auto.stats["priced_us"]) == ({"32"} if budget else {"32", "24", "16"})
    assert (auto.stats["probe_local_ms"] is None) == (budget == 0.0)
    given = R.render(prog, None, None, _opts(px=32, bricks=side), progress=False)
    again = R.render(prog, None, None, _opts(px=32, bricks=side), progress=False)
    for r in (given, again):
        assert np.array_equal(auto.rgb, r.rgb) and np.array_equal(auto.depth, r.depth)
        assert np.array_equal(auto.evals, r.evals)
    if side == 0:
        fixed = R.render(prog, None, None, _opts("fixed", px=32), progress=False)
        assert np.array_equal(auto.depth, fixed.depth) and np.array_equal(auto.evals, fixed.evals)


def test_cli_local_errors(tmp_path, capsys):
    src = tmp_path / "s.sdf"
    src.write_text("sdf s(p) = smin(length(p) - 0.5, p.y, 0.1);\n")
    out = tmp_path / "s.png"
    assert main(["render", str(src), "-o", str(out), "--size", "8x8", "--strategy", "local"]) == 1
    assert "entry 's' has no box bound ('smin' has no box rule" in capsys.readouterr().err
    assert main(["render", str(ROOT / "examples/hello.sdf"), "-o", str(out), "--size", "8x8", "--strategy", "local",
                 "--bricks", "999"]) == 1
    assert "--bricks: must be from 0 to 128" in capsys.readouterr().err
    assert not out.exists()


def test_cli_local_stats(tmp_path):
    import json

    out, stats = tmp_path / "b.png", tmp_path / "b.json"
    src = tmp_path / "b.sdf"
    src.write_text(BALL + "\n")
    assert main(["render", str(src), "-o", str(out), "--size", "16x16", "--strategy", "local", "--bricks", "4",
                 "--stats", str(stats)]) == 0
    s = json.loads(stats.read_text())
    assert s["strategy"] == "local" and s["bricks"] == 64 and s["bricks_per_side"] == 4
    assert s["kernel_ms"] >= s["bricks_ms"] > 0 and s["probe_evals_per_pixel"] is None
