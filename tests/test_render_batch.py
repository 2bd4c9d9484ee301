"""Many renders in one pipeline (sdflang.render_batch, the candidates of a fit to an image): every
image is `render`'s bit for bit, with packets and per ray, in one tile and in several, and a
candidate without a finite bound is reported as such without disturbing the others."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
from test_render import _opencl  # noqa: F401  (the module's OpenCL device, or a skip naming why)

import sdflang
from sdflang import render as R
from sdflang.diagnostics import SdfError
from sdflang.render_batch import render_many

ROOT = Path(__file__).resolve().parent.parent
GYROID_3D = ROOT / "examples" / "dataset" / "gyroid_3d.sdf"
CANDIDATES = [{"eta": 100.0, "a": 7.0, "t": 1.2}, {"eta": 60.0, "a": 9.5, "t": 0.3},
              {"eta": 240.0, "a": 3.0, "t": -0.8}, {"eta": 100.0, "a": 7.0, "t": 5.0}]  # the last shows nothing


def _opts(**kw):
    box = (-0.15,) * 3 + (0.15,) * 3
    return R.RenderOptions(width=40, height=36, box=box, camera=R.Camera(eye=(0.33, 0.255, 0.39)), **kw)


@pytest.mark.parametrize("kw", [{}, {"packets": False, "tile_rows": 8}, {"strategy": "bisection", "packets": False},
                                {"strategy": "local"}], ids=["packets", "per-ray-tiles", "bisection", "local"])
def test_images_are_renders_bit_for_bit(kw):
    prog = sdflang.load(GYROID_3D)
    opts = _opts(**kw)
    many = render_many(prog, None, CANDIDATES, opts)
    assert len(many) == len(CANDIDATES)
    for params, rgb in zip(CANDIDATES, many):
        one = R.render(prog, None, params, opts, progress=False).rgb
        assert rgb.dtype == one.dtype and rgb.shape == one.shape == (36, 40, 3)
        assert np.array_equal(rgb, one), params
    background = np.array(opts.background, dtype=np.float32)
    assert (many[-1] == background).all()          # t = 5 > 3 >= |r|: no surface at all
    assert not (many[0] == background).all()


def test_a_candidate_without_a_bound_is_none(tmp_path):
    """`length(p) / k` has no bound at k = 0 (render refuses it); the candidates around it render."""
    src = tmp_path / "k.sdf"
    src.write_text("param k: float = 1.0 in [0.0, 2.0];\nsdf s(p) { length(p) / k - 0.5 }\n", encoding="utf-8")
    prog = sdflang.load(src)
    opts = R.RenderOptions(width=24, height=24)
    with pytest.raises(SdfError):
        R.render(prog, None, {"k": 0.0}, opts, progress=False)
    out = render_many(prog, None, [{"k": 1.0}, {"k": 0.0}, {"k": 0.5}], opts)
    assert out[1] is None
    for k, rgb in ((1.0, out[0]), (0.5, out[2])):
        assert np.array_equal(rgb, R.render(prog, None, {"k": k}, opts, progress=False).rgb)


def test_bad_options_raise_as_render_does():
    prog = sdflang.load(GYROID_3D)
    with pytest.raises(SdfError, match="--max-steps"):
        render_many(prog, None, CANDIDATES[:1], _opts(max_steps=0))
