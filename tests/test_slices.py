"""`sdfc slice`: PNG stacks of occupancy slices for printers, and their slices.json.

Each layer must equal the numpy reference evaluated here at that layer's pixel centres (rounded
to float32 once, as the grid kernels take them), flipped so that row 0 is the highest y; a ball's
solid pixels per layer must match the disc it cuts within a bound derived below; the stack
appears whole or not at all.
"""

from __future__ import annotations

import json
import math
from pathlib import Path

import numpy as np
import pytest
from PIL import Image

import sdflang
from sdflang.backends.runners import evaluate_grid
from sdflang.cli import main
from sdflang.geometry import slices

BALL_SRC = ("import shapes;\nparam radius: float = 0.6 in [0.1, 2.0];\n"
            "sdf ball(p) = sd_sphere(p, radius);\n"
            "sdf corner(p) = sd_sphere(p - vec3(0.5, 0.5, 0.0), 0.3);\n")


@pytest.fixture
def ball_file(tmp_path) -> Path:
    path = tmp_path / "ball.sdf"
    path.write_text(BALL_SRC)
    return path


def sdfc(capsys, *argv) -> tuple[int, str, str]:
    capsys.readouterr()
    try:
        rc = main([str(a) for a in argv])
    except SystemExit as exc:
        rc = exc.code if isinstance(exc.code, int) else 1
    out, err = capsys.readouterr()
    assert "Traceback" not in out + err
    return rc, out, err


def assert_error(rc, err, *fragments) -> None:
    assert rc == 1, err
    line = next((ln for ln in err.splitlines() if ln.startswith("sdfc: error: ")), None)
    assert line is not None, err
    for frag in fragments:
        assert frag in line, (frag, line)


def truth_layer(program, entry, box, layer, pixel, k, params=None) -> np.ndarray:
    nx = math.ceil((box[3] - box[0]) / pixel - 1e-9)
    ny = math.ceil((box[4] - box[1]) / pixel - 1e-9)
    z = box[2] + layer * (k + 0.5)
    v = evaluate_grid("numpy", program, (box[0] + pixel / 2, box[1] + pixel / 2, z), (pixel, pixel, layer),
                      (nx, ny, 1), entry, params, math="fast")[0]
    return np.where(v <= 0, 255, 0).astype(np.uint8)[::-1]


def test_stack_equals_the_reference_layer_by_layer(ball_file, tmp_path, capsys):
    program = sdflang.load(ball_file)
    box = (-1.0, -1.0, -0.8, 1.0, 1.0, 0.8)
    out = tmp_path / "stack"
    rc, text, err = sdfc(capsys, "slice", ball_file, "-o", out, "--layer", 0.1, "--pixel", 0.04,
                         "--box=" + ",".join(map(str, box)), "--block", 4, "--json", "--set", "radius=0.7")
    assert rc == 0, err
    info = json.loads((out / "slices.json").read_text())
    assert json.loads(text)["count"] == info["count"] == 16
    assert (info["layer_height"], info["pixel_size"], info["box"]) == (0.1, 0.04, list(box))
    assert (info["width"], info["height"], info["entry"], info["unit"]) == (50, 50, "ball", "millimeter")
    assert info["params"] == {"radius": [0.7]} and info["sdfc"] == sdflang.__version__
    names = sorted(p.name for p in out.iterdir())
    assert names == [f"layer_{k:05d}.png" for k in range(16)] + ["slices.json"]
    h = 0.04
    for k in range(16):
        with Image.open(out / f"layer_{k:05d}.png") as im:
            assert im.mode == "L" and im.size == (50, 50)
            assert im.info["dpi"] == pytest.approx((25.4 / 0.04, 25.4 / 0.04), rel=1e-4)
            image = np.asarray(im)
        assert np.array_equal(image, truth_layer(program, "ball", box, 0.1, 0.04, k, {"radius": [0.7]}))
        # the disc the ball cuts at the layer's centre: pixels whose centre is inside lie in the disc of
        # radius rho + h / sqrt(2), and cover the disc of radius rho - h / sqrt(2)
        z = box[2] + 0.1 * (k + 0.5)
        rho = math.sqrt(max(0.0, 0.7 ** 2 - z * z))
        solid = int((image == 255).sum())
        lo, hi = (math.pi * max(0.0, rho + s * h / math.sqrt(2)) ** 2 / h ** 2 for s in (-1, 1))
        assert lo <= solid <= hi, (k, solid, lo, hi)


def test_orientation_is_seen_from_above(ball_file, tmp_path):
    """A ball in the +x, +y corner is at the right of the top rows."""
    program = sdflang.load(ball_file)
    info = slices.write_slices(program, tmp_path / "s", 0.5, 0.05, entry="corner", box=(-1, -1, -0.25, 1, 1, 0.25))
    assert info["count"] == 1
    image = np.asarray(Image.open(tmp_path / "s" / "layer_00000.png"))
    rows, cols = np.nonzero(image)
    assert rows.max() < 20 and cols.min() > 20  # 40x40 pixels: solid only in the upper right quarter
    assert abs(rows.mean() - 9.5) < 1 and abs(cols.mean() - 29.5) < 1  # the centre (0.5, 0.5) -> row 9.5, col 29.5


def test_directory_rules_and_bad_input(ball_file, tmp_path, capsys):
    out = tmp_path / "s"
    common = ("--pixel", 0.1, "--box=-1,-1,-0.5,1,1,0.5")
    assert sdfc(capsys, "slice", ball_file, "-o", out, "--layer", 0.25, *common)[0] == 0
    assert len(list(out.glob("*.png"))) == 4
    rc, _, err = sdfc(capsys, "slice", ball_file, "-o", out, "--layer", 0.5, *common)
    assert_error(rc, err, "not empty", "--overwrite")
    rc, _, err = sdfc(capsys, "slice", ball_file, "-o", out, "--layer", 0.5, "--overwrite", *common)
    assert rc == 0, err
    assert sorted(p.name for p in out.iterdir()) == ["layer_00000.png", "layer_00001.png", "slices.json"]

    mine = tmp_path / "mine"
    mine.mkdir()
    (mine / "notes.txt").write_text("keep")
    rc, _, err = sdfc(capsys, "slice", ball_file, "-o", mine, "--layer", 0.5, "--overwrite", *common)
    assert_error(rc, err, "only a slice stack")
    assert (mine / "notes.txt").read_text() == "keep"
    empty = tmp_path / "empty"
    empty.mkdir()
    assert sdfc(capsys, "slice", ball_file, "-o", empty, "--layer", 0.5, *common)[0] == 0
    assert (empty / "slices.json").is_file()

    before = sorted(p.name for p in tmp_path.iterdir())
    for argv, fragments in [
        (("--layer", 0, *common), ("--layer 0", "positive")),
        (("--layer", 2, *common), ("--layer 2 is larger than the box's height",)),
        (("--layer", 0.1, "--pixel", 5), ("--pixel 5 is larger than the box",)),
        (("--layer", 0.1, "--pixel", 0.1, "--box", "0,0,0,1,1,0"), ("size 0 along z",)),
    ]:
        rc, _, err = sdfc(capsys, "slice", ball_file, "-o", tmp_path / "new", *argv)
        assert_error(rc, err, *fragments)
    rc, _, err = sdfc(capsys, "slice", ball_file, "-o", tmp_path / "no" / "s", "--layer", 0.5, *common)
    assert_error(rc, err, "does not exist")
    assert sorted(p.name for p in tmp_path.iterdir()) == before


def test_interrupt_leaves_no_stack(ball_file, tmp_path, monkeypatch):
    program = sdflang.load(ball_file)
    real = slices._slice_block
    calls = []

    def interrupted(sampler, block):
        calls.append(block[1])
        if len(calls) == 2:
            raise KeyboardInterrupt
        return real(sampler, block)

    monkeypatch.setattr(slices, "_slice_block", interrupted)
    with pytest.raises(KeyboardInterrupt):
        slices.write_slices(program, tmp_path / "s", 0.1, 0.1, block=4)
    assert list(tmp_path.iterdir()) == [tmp_path / "ball.sdf"]  # no stack, no temp directory


def test_two_workers_give_the_same_stack(ball_file, tmp_path, capsys):
    pytest.importorskip("distributed")
    args = ("--layer", 0.2, "--pixel", 0.05, "--block", 4)
    assert sdfc(capsys, "slice", ball_file, "-o", tmp_path / "one", *args)[0] == 0
    rc, _, err = sdfc(capsys, "slice", ball_file, "-o", tmp_path / "two", *args, "--workers", 2)
    assert rc == 0, err
    one = {p.name: p.read_bytes() for p in (tmp_path / "one").iterdir() if p.suffix == ".png"}
    two = {p.name: p.read_bytes() for p in (tmp_path / "two").iterdir() if p.suffix == ".png"}
    assert len(one) == 10 and one == two
