"""The limits of the geometry commands' lattices and blocks (spec/geometry.md, "Lattice and blocks").

Sizes that float64 or float32 cannot step by (subnormal voxels, layers and pixels; boxes of sides
below 1e-30; voxels near or below the float32 spacing at the box's position) and jobs whose lists
of blocks alone would fill memory are refused before any work: one `sdfc: error:` line, exit 1,
no traceback and nothing written. The expected counts and spacings are computed here from the
numbers typed (2 / 1e-310 is 2e+310, numpy's float32 spacing), not by the code under test. The
lattices that are accepted are checked against what they promise: every node an exact float32,
the voxels covering the box, the mesher's closing nodes outside it, so that a mesh at 4096 voxels
of a box with a non-dyadic side is closed and reaches the box's planes.
"""

from __future__ import annotations

import json
import math
import random
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
from PIL import Image
from test_cli import sdfc  # in-process sdfc, argparse exits as statuses

import sdflang
from sdflang.geometry import lattice, mesh_program

BALL_SRC = "sdf ball(p) = length(p) - 0.6;\n"
FILLED_SRC = "sdf filled(p) = length(p) - 2.0;\n"  # fills every box used here: the mesh is the box's cut


@pytest.fixture
def ball_file(tmp_path) -> Path:
    path = tmp_path / "ball.sdf"
    path.write_text(BALL_SRC)
    return path


def refused(capsys, tmp_path, *argv) -> str:
    """Run a command that must be refused: exit 1, one error line, nothing left in tmp_path."""
    before = sorted(p.name for p in tmp_path.iterdir())
    rc, out, err = sdfc(capsys, *argv)
    assert rc == 1, (out, err)
    line = next((ln for ln in err.splitlines() if ln.startswith("sdfc: error: ")), None)
    assert line is not None, err
    assert sorted(p.name for p in tmp_path.iterdir()) == before
    return line


def outputs(tmp_path) -> dict[str, list[str]]:
    return {"mesh": ["-o", str(tmp_path / "m.stl")], "voxelize": ["-o", str(tmp_path / "v.npy")],
            "measure": [], "zarr": ["-o", str(tmp_path / "v.zarr")]}


@pytest.mark.parametrize("command", ["mesh", "voxelize", "measure"])
@pytest.mark.parametrize("voxel, count", [("1e-310", "2e+310"), ("5e-324", "4e+323"), ("1e-300", "2e+300")])
def test_subnormal_and_tiny_voxels_are_refused_with_a_compact_count(ball_file, tmp_path, capsys, command, voxel,
                                                                   count):
    """The default box's side 2 over the voxel: 2 / 1e-310 overflows float64, 2 / 1e-300 has 301
    digits; both are written as a mantissa and an exponent."""
    line = refused(capsys, tmp_path, command, ball_file, *outputs(tmp_path)[command], "--voxel", voxel)
    assert f"gives {count} voxels along a side; at most 65536" in line
    assert len(line) < 200


@pytest.mark.parametrize("command", ["mesh", "voxelize", "measure", "slice"])
@pytest.mark.parametrize("side", ["1e-320", "1e-300", "9e-31"])
def test_boxes_with_sides_below_1e30_are_refused(ball_file, tmp_path, capsys, command, side):
    size = ["--layer", side, "--pixel", side] if command == "slice" else ["--resolution", "8"]
    out = ["-o", str(tmp_path / "stack")] if command == "slice" else outputs(tmp_path)[command]
    line = refused(capsys, tmp_path, command, ball_file, *out, *size, f"--box=0,0,0,{side},{side},{side}")
    assert "every size must be at least 1e-30" in line and f"{float(side):g} along x" in line


def test_a_box_of_side_1e30_is_sampled(ball_file, tmp_path, capsys):
    """The smallest side allowed gives a lattice whose voxels are normal float32 numbers."""
    rc, out, err = sdfc(capsys, "voxelize", ball_file, "-o", tmp_path / "v.npy", "--resolution", "4",
                        "--box=0,0,0,1e-30,1e-30,1e-30", "--json")
    assert rc == 0, err
    summary = json.loads(out)
    assert summary["shape"] == [4, 4, 4]
    assert abs(summary["voxel"] - 0.25e-30) <= 0.25e-30 / 16
    assert np.float32(summary["voxel"]) >= np.finfo(np.float32).tiny
    assert (np.load(tmp_path / "v.npy") == np.float32(-0.6)).all()  # length(p) - 0.6 with |p| < 2e-30


def test_slice_sizes_that_overflow_are_refused(ball_file, tmp_path, capsys):
    line = refused(capsys, tmp_path, "slice", ball_file, "-o", tmp_path / "s", "--layer", "1e-310", "--pixel", "0.1")
    assert "--layer 1e-310 gives 2e+310 layers; at most 65536" in line
    line = refused(capsys, tmp_path, "slice", ball_file, "-o", tmp_path / "s", "--layer", "0.1", "--pixel", "1e-310")
    assert "--pixel 1e-310 gives 2e+310 pixels along a side; at most 65536" in line


@pytest.mark.parametrize("option", ["--layer", "--pixel"])
def test_slices_finer_than_float32_at_the_box_are_refused(ball_file, tmp_path, capsys, option):
    """At 1000, float32 steps by 2^-14 = 6.1e-5: a step of 1e-6 would give repeated samples."""
    spacing = float(np.spacing(np.float32(1000.01)))
    assert spacing == 2.0 ** -14
    sizes = {"--layer": "0.001", "--pixel": "0.001", option: "1e-6"}
    line = refused(capsys, tmp_path, "slice", ball_file, "-o", tmp_path / "s", *sum(map(list, sizes.items()), []),
                   "--box=1000,1000,1000,1000.01,1000.01,1000.01")
    assert f"{option} 1e-06 is below the float32 spacing" in line and f"{spacing:g}" in line


def test_png_density_that_pHYs_cannot_hold_is_left_out(ball_file, tmp_path, capsys):
    """0.1 nm pixels are 1e10 per metre, beyond pHYs's 32 bits: the PNGs carry no density; slices.json
    still gives the pixel size. 0.04 mm pixels are 25000 per metre and keep it."""
    for unit, pixel, dpi in (("nanometer", 0.1, None), ("millimeter", 0.04, 25.4 / 0.04)):
        out = tmp_path / unit
        rc, text, err = sdfc(capsys, "slice", ball_file, "-o", out, "--layer", "0.5", "--pixel", pixel,
                             "--unit", unit, "--json")
        assert rc == 0, err
        assert json.loads(text)["pixel_size"] == pixel and json.loads(text)["unit"] == unit
        with Image.open(out / "layer_00000.png") as im:
            if dpi is None:
                assert "dpi" not in im.info
            else:
                assert im.info["dpi"] == pytest.approx((dpi, dpi), rel=1e-4)


FAR = "--box=1e29,1e29,1e29,1.0000001e29,1.0000001e29,1.0000001e29"


@pytest.mark.parametrize("command", ["mesh", "voxelize", "measure"])
def test_a_box_smaller_than_float32_resolves_at_its_position_is_refused(ball_file, tmp_path, capsys, command):
    """A side of 1e22 at 1e29, where float32 steps by 2^73 = 9.4e21: 8 voxels of 1.25e21 cannot be
    told apart (before, voxelize wrote 8^3 voxels of 1.9e22, larger than the box)."""
    assert float(np.spacing(np.float32(1e29))) == 2.0 ** 73
    line = refused(capsys, tmp_path, command, ball_file, *outputs(tmp_path)[command], "--resolution", "8", FAR)
    assert "a voxel of 1.25e+21 is too fine for the box's position" in line and "give a larger box" in line


def test_a_voxel_that_snapping_would_grow_by_more_than_a_sixteenth_is_refused(ball_file, tmp_path, capsys):
    """At 16.3 float32 steps by 2^-19; the lattice's unit u is 2^-18 there. 0.3 / 65536 = 1.2 u would
    snap to 2 u, 67% larger: refused, with the smallest voxel that snaps within a sixteenth (16 u)."""
    u = 2.0 ** -18
    assert float(np.spacing(np.float32(16.3))) == u / 2
    line = refused(capsys, tmp_path, "voxelize", ball_file, "-o", tmp_path / "v.npy", "--resolution", "65536",
                   "--box=16,16,16,16.3,16.3,16.3")
    assert "too fine for the box's position" in line and f"at least {16 * u:g}" in line
    # 2^-16 is a multiple of u: snapping keeps it, 65536 voxels along x
    lat = lattice.make_lattice((16.0, 0.0, 0.0, 17.0, 1e-3, 1e-3), 2.0 ** -16)
    assert lat.h == 2.0 ** -16 and lat.voxels == (65536, 66, 66)


def test_snapped_lattices_are_exact_and_cover_the_box():
    """Random boxes near and far from the origin, at resolutions up to 65536: every accepted
    lattice has its first and last nodes exact in float32, never a voxel more than 1/16 larger than
    asked, voxels whose faces cover the box to within half a voxel (u) and reach past it by less
    than one and a quarter, and closing nodes (pad 1) strictly outside the box on every side."""
    rng = random.Random(7)
    accepted = 0
    for _ in range(3000):
        scale = rng.choice([1.0, 10.0, 100.0, 1e4])
        lo = [rng.uniform(-3, 3) * scale for _ in range(3)]
        sides = [rng.uniform(0.01, 5) for _ in range(3)]
        box = tuple(lo + [lo[a] + sides[a] for a in range(3)])
        n = rng.choice([1, 7, 64, 1000, 4096, 16384, 65536])
        try:
            h = lattice.voxel_edge(box, resolution=n)
            lats = [lattice.make_lattice(box, h, pad) for pad in (0, 1)]
        except sdflang.SdfError as exc:
            assert "too fine for the box's position" in str(exc), exc
            continue
        accepted += 1
        for lat in lats:
            assert h <= lat.h <= h * (1 + 1 / 16)
            for a in range(3):
                for x in (lat.origin[a], lat.origin[a] + lat.h * (lat.shape[a] - 1)):
                    assert float(np.float32(x)) == x
        lat0, lat1 = lats
        for a in range(3):
            low_face = lat0.origin[a] - lat0.h / 2
            high_face = lat0.origin[a] + lat0.h * (lat0.shape[a] - 0.5)
            assert low_face <= box[a] + lat0.h / 2 and high_face >= box[a + 3] - lat0.h / 2
            assert high_face - box[a + 3] < 1.25 * lat0.h
            assert lat1.origin[a] < box[a] and lat1.origin[a] + lat1.h * (lat1.shape[a] - 1) > box[a + 3]
    assert accepted > 1500


@pytest.mark.parametrize("hi", [0.3, 0.31])
def test_a_mesh_at_4096_voxels_is_closed_and_reaches_the_box(tmp_path, hi):
    """A solid that fills a thin box along x, 0.8 + (hi - 0.3) long at 4096 voxels: the mesh is the box
    itself less its chamfered edges, closed (every edge in two triangles), with its cut faces on the
    planes x = -0.5 and x = hi. (Snapping rounded the voxel to nearest before, and the lattice stopped up to a voxel
    short of x = hi: the mesh was open there.)"""
    program = sdflang.loads(FILLED_SRC)
    box = (-0.5, 0.0, 0.0, hi, 0.001, 0.001)
    lat, verts, faces = mesh_program(program, box=box, resolution=4096)
    edges = np.sort(np.concatenate([faces[:, [0, 1]], faces[:, [1, 2]], faces[:, [2, 0]]]), axis=1)
    _, counts = np.unique(edges, axis=0, return_counts=True)
    assert len(faces) > 0 and (counts == 2).all()
    assert verts[:, 0].min() == pytest.approx(-0.5, abs=1e-8) and verts[:, 0].max() == pytest.approx(hi, abs=1e-8)
    v0, v1, v2 = verts[faces[:, 0]], verts[faces[:, 1]], verts[faces[:, 2]]
    volume = np.einsum("ij,ij->i", v0, np.cross(v1, v2)).sum() / 6
    # the box less its chamfered edges: legs of at most h each cut at most h^2 / 2 per unit length
    sides = [box[a + 3] - box[a] for a in range(3)]
    chamfers = 4 * sum(sides) * lat.h ** 2 / 2
    assert math.prod(sides) - chamfers <= volume <= math.prod(sides)


@pytest.mark.parametrize("command", ["mesh", "measure", "zarr"])
def test_too_many_blocks_are_refused_with_the_block_that_fits(ball_file, tmp_path, capsys, monkeypatch, command):
    """With at most 1000 blocks: 64 voxels a side in blocks of 4 are 16^3 = 4096 zarr chunks; a mesh's
    66 nodes (65 cells) are 17^3 = 4913 blocks. The smallest block that fits: ceil(64 / b)^3 <= 1000
    at b = 7 (10^3), ceil(65 / b)^3 <= 1000 at b = 7 too (ceil(65 / 7) = 10)."""
    monkeypatch.setattr(lattice, "MAX_BLOCKS", 1000)
    count = 4096 if command == "zarr" else 17 ** 3
    least = next(b for b in range(5, 1025) if math.ceil((64 if command == "zarr" else 65) / b) ** 3 <= 1000)
    assert least == 7
    command_name = "voxelize" if command == "zarr" else command
    line = refused(capsys, tmp_path, command_name, ball_file, *outputs(tmp_path)[command], "--resolution", "64",
                   "--block", "4")
    assert f"--block 4 cuts the lattice into {count} blocks; at most 1000" in line
    assert f"give --block {least} or more" in line
    rc, _, err = sdfc(capsys, command_name, ball_file, *outputs(tmp_path)[command], "--resolution", "64",
                      "--block", str(least))
    assert rc == 0, err


LIMITED_RUN = """
import resource, sys
resource.setrlimit(resource.RLIMIT_AS, (3 << 30, 3 << 30))
from sdflang.cli import main
sys.exit(main(sys.argv[1:]))
"""


@pytest.mark.parametrize("argv", [["--resolution", "4096", "--block", "4"], ["--resolution", "65536"]])
def test_huge_stores_are_refused_from_arithmetic(ball_file, tmp_path, argv):
    """4096^3 in chunks of 4 (2^30 chunks) took 20 GB building the list of chunks before the space
    check; 65536^3 at the default block took 54 s. Now both are refused (by the disk's room, or
    by the count of blocks where the disk had room) within 3 GB of address space and a minute."""
    store = tmp_path / "v.zarr"
    result = subprocess.run([sys.executable, "-c", LIMITED_RUN, "voxelize", str(ball_file), "-o", str(store), *argv],
                            capture_output=True, text=True, timeout=60)
    assert result.returncode == 1, result.stderr
    assert "Traceback" not in result.stderr and "MemoryError" not in result.stderr
    line = next(ln for ln in result.stderr.splitlines() if ln.startswith("sdfc: error: "))
    assert "needs about" in line or "blocks; at most" in line
    assert not store.exists()
