"""`sdfc fit` and `sdfc sample` refuse, before any fitting, what would fail or mislead after it: a
render size SSIM cannot measure, --render-size with an image target, a camera or box the
renderer refuses, an image over the renderer's size (or a header claiming billions of pixels),
a sidecar whose `source` is mistyped, and coordinates beyond 1e30 (spec/fit.md, "Errors")."""

from __future__ import annotations

import json
import struct
import zlib
from pathlib import Path

import pytest
from test_cli import sdfc  # in-process sdfc, argparse exits as statuses
from test_first_contact_cli import error_lines, write_png

ROOT = Path(__file__).resolve().parent.parent
GYROID_3D = ROOT / "examples" / "dataset" / "gyroid_3d.sdf"

pytest.importorskip("scipy")
pytest.importorskip("cma")


@pytest.fixture()
def volume(capsys, tmp_path) -> Path:
    out = tmp_path / "vol.npy"
    rc, _, err = sdfc(capsys, "sample", GYROID_3D, "-o", out, "--size", "8")
    assert rc == 0, err
    return out


def _refused(capsys, *argv) -> str:
    """The one error line of a refused `sdfc fit`, which must not have fitted anything."""
    rc, out, err = sdfc(capsys, "fit", GYROID_3D, *argv, "--max-evals", "4")
    assert rc == 1, err
    assert "Traceback" not in err and "best loss" not in out and "sdfc fit:" not in err, (out, err)
    lines = error_lines(err)
    assert len(lines) == 1, err
    return lines[0]


def test_render_sizes(capsys, tmp_path, volume):
    assert "--render-size '6x6': at least 8x8" in _refused(capsys, "--target", volume, "--render-size", "6x6")
    png = tmp_path / "t.png"
    write_png(png, 16, 16)
    assert "--render-size: an image target" in _refused(capsys, "--target", png, "--render-size", "32x32")


@pytest.mark.parametrize("camera,message", [
    ("0,0,0,0,0,0", "the eye and the target must differ"),
    ("0,1,0,0,0,0", "--up: must not be parallel to the view direction"),
    ("1e300,0,0,0,0,0", "coordinates must lie within +-1e9"),
])
def test_a_camera_the_renderer_refuses(capsys, tmp_path, volume, camera, message):
    assert message in _refused(capsys, "--target", volume, "--camera", camera)
    png = tmp_path / "t.png"
    write_png(png, 16, 16)
    assert message in _refused(capsys, "--target", png, "--camera", camera)


def _png_header(path: Path, width: int, height: int) -> None:
    """A 1-bit grey PNG whose header claims width x height pixels and whose data is empty (what a
    decompression bomb looks like before decoding)."""
    def chunk(kind: bytes, data: bytes) -> bytes:
        return struct.pack(">I", len(data)) + kind + data + struct.pack(">I", zlib.crc32(kind + data))

    path.write_bytes(b"\x89PNG\r\n\x1a\n" + chunk(b"IHDR", struct.pack(">IIBBBBB", width, height, 1, 0, 0, 0, 0))
                     + chunk(b"IDAT", zlib.compress(b"")) + chunk(b"IEND", b""))


@pytest.mark.parametrize("width,height", [(9000, 8000), (100000, 100000)])
def test_images_beyond_the_renderers_size(capsys, tmp_path, width, height):
    png = tmp_path / "big.png"
    _png_header(png, width, height)
    line = _refused(capsys, "--target", png)
    assert f"'{png}'" in line and (f"{width}x{height}" in line or str(width * height) in line), line


@pytest.mark.parametrize("source,message", [
    ({"file": 5}, '"file" must be a path'),
    ({"file": "x.sdf", "entry": 5}, '"entry" must be an entry\'s name'),
    ({"file": "x.sdf", "params": [1, 2]}, '"params" must be an object'),
    ({"file": "x.sdf", "params": {"eta": "x"}}, "'eta' must be a finite number"),
    ({"file": "x.sdf", "params": {"eta": None}}, "'eta' must be a finite number"),
    ({"file": "x.sdf", "params": {"a": [1.0, []]}}, "'a' must be a finite number"),
    ("nope", '"source" must be an object or null'),
])
def test_a_mistyped_sidecar_source(capsys, volume, source, message):
    side = volume.with_suffix(".json")
    meta = json.loads(side.read_text())
    meta["source"] = source
    side.write_text(json.dumps(meta))
    assert message in _refused(capsys, "--target", volume)


def test_non_finite_sidecar_params_and_huge_bounds(capsys, volume):
    side = volume.with_suffix(".json")
    meta = json.loads(side.read_text())
    text = json.dumps({**meta, "source": {**meta["source"], "params": {"eta": float("nan")}}})  # NaN, as JSON allows
    side.write_text(text)
    assert "'eta' must be a finite number" in _refused(capsys, "--target", volume)
    side.write_text(json.dumps(meta).replace(json.dumps(meta["bounds"]), "[-1" + "0" * 400 + ", 0, 0, 1, 1, 1]"))
    assert "expected 6 finite numbers" in _refused(capsys, "--target", volume)
    side.write_text(json.dumps({**meta, "bounds": [-1e31, -1, -1, 1, 1, 1]}))
    assert "coordinates must be within 1e30" in _refused(capsys, "--target", volume)


def test_sample_box_beyond_1e30(capsys, tmp_path):
    out = tmp_path / "v.npy"
    rc, _, err = sdfc(capsys, "sample", GYROID_3D, "-o", out, "--size", "4", "--box=-1e308,-1e308,-1e308,1e308,1e308,1e308")
    assert rc == 1 and error_lines(err) == ["sdfc: error: --box: coordinates must be within 1e30"], err
    assert not out.exists() and not out.with_suffix(".json").exists()


def test_a_param_without_a_range_is_named_at_its_declaration(capsys, tmp_path):
    """Without --free every param is fitted: one without a range is a located error naming the
    ranged ones to fit instead; with --free naming it, the option's error."""
    sdf = tmp_path / "typed.sdf"
    sdf.write_text("param v: vec3 = vec3(1.0, 0.0, 0.0);\nparam r: float = 0.5 in [0.1, 1.0];\n"
                   "sdf a(p) = length(p - v) - r;\n")
    vol = tmp_path / "t.npy"
    assert sdfc(capsys, "sample", sdf, "-o", vol, "--size", "8")[0] == 0
    rc, _, err = sdfc(capsys, "fit", sdf, "--target", vol, "--max-evals", "4")
    assert rc == 1 and err.splitlines()[0] == (
        f"{sdf}:1:1: error: param 'v' has no declared range, and every param is fitted without --free: declare one "
        "with 'in [LO, HI]' (the fit searches within the ranges), or fit the ranged ones only: --free r")
    rc, _, err = sdfc(capsys, "fit", sdf, "--target", vol, "--max-evals", "4", "--free", "v")
    assert rc == 1 and error_lines(err) == ["sdfc: error: --free v: the param has no declared range (declare one "
                                            "with 'in [LO, HI]'); the fit searches within the ranges"]
