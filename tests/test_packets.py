"""The packet tracer (spec/render.md, "Packets") and P_evalv (spec/abi.md, "P_evalv"): P_evalv
gives P_eval's bits in every lane, and the packet tracer's images, depths, normals and counts are
the per-ray tracer's bit for bit, however its lanes are refilled."""

from __future__ import annotations

from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest
from sizes import FULL
from test_backends import require
from test_gridv import LANES
from test_render import _opencl  # noqa: F401  (skips the module without an OpenCL device)

import sdflang
from sdflang import render as R
from sdflang.backends import Options, emit, runners
from sdflang.cli import main

ROOT = Path(__file__).resolve().parent.parent
BALL = "sdf ball(p) = length(p) - 0.6;"
GYROID = "sdf g(p) = (sin(6.0 * p.x) * cos(6.0 * p.y) + sin(6.0 * p.y) * cos(6.0 * p.z) + sin(6.0 * p.z) * cos(6.0 * p.x)) / 6.0;"


def _evalv_source(prog, entry: str | None, math: str) -> tuple[str, str]:
    e = prog.entry(entry)
    prefix = e.name
    src = emit(prog, e.name, Options("opencl", prefix=prefix, math=math))
    src += f"""
__kernel void evalv_points(__global const float *x, __global const float *y, __global const float *z,
                           __global float *values, const {prefix}_params params) {{
    const int i = 16 * (int)get_global_id(0);
    vstore16({prefix}_evalv(vload16(0, x + i), vload16(0, y + i), vload16(0, z + i), &params), 0, values + i);
}}
"""
    return src, prefix


def _points(rng, n: int) -> np.ndarray:
    """Points at every scale in every lane (x, y and z all differ lane to lane), with exact zeros,
    negative zeros and cell boundaries among them."""
    pts = rng.uniform(-1.3, 1.3, (n, 3)) * 10.0 ** rng.integers(-3, 2, (n, 1))
    pts[::7] = np.round(pts[::7] * 4) / 4
    pts[::11, 1] = -0.0
    pts[::13, 2] = 0.0
    return pts.astype(np.float32)


@pytest.mark.parametrize("math", ["fast", "precise"])
def test_evalv_is_p_eval_bit_for_bit(math):
    """Every kind of operation (test_gridv's LANES entries) and the dataset's SDFs, at the defaults,
    where cell coordinates saturate and with a NaN param: P_evalv's lanes against the scalar
    P_eval of the same program (the points kernel). Under precise the library's 16-lane sin and
    cos may round differently from its scalar ones at large arguments (as P_gridv's): the trig
    entry, a sum of terms up to ~10, agrees there within an ulp of its terms."""
    import pyopencl as cl

    require("opencl")
    ctx, queue = runners.opencl_context()
    lanes = sdflang.loads(LANES, "lanes.sdf")
    items = [(lanes, e.name) for e in lanes.entries]
    items += [(sdflang.load(p), None) for p in sorted((ROOT / "examples/dataset").glob("*.sdf"))]
    rng = np.random.default_rng(7)
    pts = _points(rng, 16 * 40)
    mf = cl.mem_flags
    bufs = [cl.Buffer(ctx, mf.READ_ONLY | mf.COPY_HOST_PTR, hostbuf=np.ascontiguousarray(pts[:, a])) for a in range(3)]
    out = cl.Buffer(ctx, mf.WRITE_ONLY, 4 * len(pts))
    for prog, entry in items:
        src, prefix = _evalv_source(prog, entry, math)
        program = runners.build_opencl(src)
        for params in (None, {"eta": 3.0e9}, {"eta": float("nan")}):
            if params and "eta" not in prog.params:
                continue
            struct = runners.flat_params(prog, prog.param_values(params), np.float32).tobytes()
            got, want = np.empty(len(pts), np.float32), np.empty(len(pts), np.float32)
            k = cl.Kernel(program, "evalv_points")
            k.set_args(*bufs, out, struct)
            cl.enqueue_nd_range_kernel(queue, k, (len(pts) // 16,), None)
            cl.enqueue_copy(queue, got, out)
            k = cl.Kernel(program, f"{prefix}_kernel_soa")
            k.set_args(*bufs, out, struct, np.uint32(len(pts)))
            cl.enqueue_nd_range_kernel(queue, k, (len(pts),), None)
            cl.enqueue_copy(queue, want, out)
            queue.finish()
            label = f"{prog.path} {entry} {params}"
            if math == "precise" and entry == "trig":  # a sum of terms up to ~10: an ulp of those
                np.testing.assert_allclose(got, want, rtol=1e-6, atol=2e-6, err_msg=label)
            else:
                assert np.array_equal(got.view(np.uint32), want.view(np.uint32)), label
            if params is None and entry != "nans":
                assert np.isfinite(got).all(), label


def _same(a: R.RenderResult, b: R.RenderResult) -> None:
    for k in ("rgb", "hit", "depth", "normal", "evals", "grads", "steps"):
        x, y = np.ascontiguousarray(getattr(a, k)), np.ascontiguousarray(getattr(b, k))
        assert x.shape == y.shape and np.array_equal(x.view(np.uint8), y.view(np.uint8)), k


def _opts(half=1.0, px=(40, 36), **kw):
    kw.setdefault("camera", R.Camera(eye=tuple(half * c for c in (2.2, 1.7, 2.6))))
    return R.RenderOptions(width=px[0], height=px[1], box=(-half,) * 3 + (half,) * 3, **kw)


CASES = [
    ("dataset/spheres_2d.sdf", None, _opts(0.3)),
    ("dataset/gyroid_5d.sdf", None, _opts(0.3, strategy="reference", max_steps=200)),
]
if FULL:  # each case builds two tracers of a large entry (10-25 s)
    CASES += [("scenes/multiscale_particles.sdf", None, _opts()),
              ("figures/noise_pile.sdf", "noise_pile", _opts(px=(24, 20), max_steps=300)),  # rays that run out of steps
              ("dataset/porous_28d.sdf", None, _opts(0.5, px=(24, 20))),
              ("figures/rock_pile.sdf", "rock_pile", _opts(px=(24, 20))),
              ("scenes/multiscale_particles.sdf", None, _opts(strategy="local", bricks=16)),
              ("figures/noise_pile.sdf", "noise_pile", _opts(px=(32, 24), strategy="local", bricks=24))]


@pytest.mark.parametrize("rel,entry,opts", CASES, ids=[f"{c[0]}:{c[1]}" for c in CASES])
def test_packets_are_the_per_ray_tracer_bit_for_bit(rel, entry, opts, monkeypatch):
    """Chunks of 24 pixels: rows of two chunks, the second partial, and lanes refilled mid-march."""
    monkeypatch.setattr(R, "PACKET_CHUNK", 24)
    prog = sdflang.load(ROOT / "examples" / rel)
    per_ray = R.render(prog, entry, None, replace(opts, packets=False), progress=False)
    packets = R.render(prog, entry, None, replace(opts, packets=True), progress=False)
    assert packets.stats["packets"] and not per_ray.stats["packets"]
    _same(packets, per_ray)
    assert per_ray.stats["hits"] > 0 and per_ray.stats["misses"] > 0  # the view sees both


@pytest.mark.parametrize("kw", [dict(cut=False), dict(shadows=True, ao=True), dict(t_min=3.2), dict(max_steps=3),
                                dict(camera=R.Camera(eye=(0.05, 0.1, 0.2), target=(1.0, 0.3, 0.2))),
                                dict(strategy="reference"), dict(tile_rows=5), dict(math="precise")],
                         ids=["no-cut", "shadows-ao", "t-min", "max-steps-3", "inside", "reference", "tiles", "precise"])
def test_packet_options(kw, monkeypatch):
    """Every option the packet tracer takes, on a scene with cut faces (the camera inside the box,
    rays that start in the solid), at the default chunk and at 16 pixels."""
    prog = sdflang.loads(GYROID, "g.sdf")
    monkeypatch.setattr(R, "PACKET_LAUNCH", 1)  # tiles of tile_rows rows on the packet tracer too
    for chunk in (R.PACKET_CHUNK, 16):
        monkeypatch.setattr(R, "PACKET_CHUNK", chunk)
        opts = _opts(px=(37, 9), **kw)
        _same(R.render(prog, None, None, replace(opts, packets=True), progress=False),
              R.render(prog, None, None, replace(opts, packets=False), progress=False))


@pytest.mark.parametrize("kw", [dict(bricks=8), dict(bricks=1, max_steps=4), dict(bricks=5, cut=False),
                                dict(bricks=6, camera=R.Camera(eye=(0.05, 0.1, 0.2), target=(1.0, 0.3, 0.2)))],
                         ids=["8", "1-max-steps-4", "5-no-cut", "6-inside"])
def test_local_packets(kw, monkeypatch):
    """local on the packet tracer: the per-ray walk of the brick map (bricks skipped, values
    re-taken after crossing bricks, steps stretched to a brick's exit and past it), lane by lane;
    the skipped bricks are counted alike. A ball seen from inside crosses bricks with fmax < 0."""
    monkeypatch.setattr(R, "PACKET_CHUNK", 24)
    for src in (GYROID, "sdf ball(p) = length(p) - 0.7;"):
        prog = sdflang.loads(src, "p.sdf")
        opts = _opts(px=(37, 9), strategy="local", **kw)
        a = R.render(prog, None, None, replace(opts, packets=True), progress=False)
        b = R.render(prog, None, None, replace(opts, packets=False), progress=False)
        _same(a, b)
        assert a.stats["bricks_skipped_per_pixel"] == b.stats["bricks_skipped_per_pixel"]
        assert a.stats["packets"] and a.stats["bricks_per_side"] == kw["bricks"]
    assert (b.stats["bricks_skipped_per_pixel"] > 0) == (kw["bricks"] > 1)  # the ball's bricks in air are skipped


def test_packets_native_math_is_close():
    """--math native with --packets on: the 16-lane hardware approximations need not round as the
    scalar ones, so the images agree within the precision rather than bit for bit."""
    prog = sdflang.load(ROOT / "examples/dataset/gyroid_3d.sdf")
    opts = _opts(0.2, math="native")
    a = R.render(prog, None, None, replace(opts, packets=True), progress=False)
    b = R.render(prog, None, None, opts, progress=False)
    assert a.stats["packets"] and not b.stats["packets"]  # auto: per ray under native
    both = (a.hit > 0) & (b.hit > 0)
    assert np.mean((a.hit > 0) != (b.hit > 0)) < 0.01 and both.sum() > 100
    assert np.median(np.abs(a.depth[both] - b.depth[both]) / b.depth[both]) < 1e-3


def test_the_packet_choice():
    """auto: the packet tracer on a CPU device for fixed, reference and local under --math fast,
    per ray for the other strategies; asked for with a strategy it does not run, an error."""
    import pyopencl as cl

    ctx, _ = runners.opencl_context()
    cpu = bool(ctx.devices[0].type & cl.device_type.CPU)
    prog = sdflang.loads(BALL, "b.sdf")
    opts = _opts(px=(16, 16))
    assert R.render(prog, None, None, opts, progress=False).stats["packets"] == cpu
    assert not R.render(prog, None, None, replace(opts, strategy="bisection"), progress=False).stats["packets"]
    with pytest.raises(sdflang.SdfError, match="packet tracer runs fixed, reference, local, not 'bisection'"):
        R.render(prog, None, None, replace(opts, strategy="bisection", packets=True), progress=False)


def test_cli_packets(tmp_path, capsys):
    import json

    src = tmp_path / "b.sdf"
    src.write_text(BALL + "\n")
    out, stats = tmp_path / "b.png", tmp_path / "b.json"
    assert main(["render", str(src), "-o", str(out), "--size", "16x16", "--packets", "on", "--stats", str(stats)]) == 0
    assert json.loads(stats.read_text())["packets"] is True
    assert main(["render", str(src), "-o", str(out), "--size", "16x16", "--packets", "off", "--stats", str(stats)]) == 0
    assert json.loads(stats.read_text())["packets"] is False
    bad = tmp_path / "c.png"
    assert main(["render", str(src), "-o", str(bad), "--size", "16x16", "--packets", "on", "--strategy", "bisection"]) != 0
    assert "error: --packets on: the packet tracer runs fixed, reference, local" in capsys.readouterr().err
    assert not bad.exists()
