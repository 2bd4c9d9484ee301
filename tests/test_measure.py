"""sdfc measure: volume fractions and areas against formulas, within the error it states."""

from __future__ import annotations

import json
import math

import pytest

import sdflang
from sdflang.cli import main
from sdflang.geometry import measure_program

CELLS = sdflang.loads(
    "param r: float = 0.3 in [0.0, 0.5];\n"
    "sdf spheres(p) = length(p - floor(p) - 0.5) - r;\n"
    "sdf gyroid(p) { let k = 2.0 * PI; sin(k * p.x) * cos(k * p.y) + sin(k * p.y) * cos(k * p.z) + sin(k * p.z) * cos(k * p.x) }\n"
    "sdf ball(p) = length(p) - 0.7;\n"
    "sdf matrix(p) = -(length(p) - 0.7);\n", path="<cells>")
UNIT = (-1.0, -1.0, -1.0, 1.0, 1.0, 1.0)


@pytest.mark.parametrize("r", [0.2, 0.3, 0.45])
def test_spheres_on_a_unit_grid(r):
    m = measure_program(CELLS, ["spheres"], {"r": r}, UNIT, resolution=48)
    truth = 4 / 3 * math.pi * r ** 3
    assert abs(m["volume_fraction"] - truth) <= m["error_estimate"]["volume_fraction"]
    area = 8 * 4 * math.pi * r ** 2 / 8  # eight cells, one sphere each, per unit of box volume
    assert abs(m["surface_area_per_volume"] - area) <= m["error_estimate"]["surface_area_per_volume"]
    assert m["cut_area"] == 0.0


def test_gyroid_solid_at_level_zero_is_half():
    m = measure_program(CELLS, ["gyroid"], None, UNIT, resolution=48)
    assert abs(m["volume_fraction"] - 0.5) <= m["error_estimate"]["volume_fraction"]
    assert m["error_estimate"]["volume_fraction"] < 0.02


def test_sphere_area_within_half_a_percent():
    m = measure_program(CELLS, ["ball"], None, UNIT, resolution=64)
    assert abs(m["surface_area"] / (4 * math.pi * 0.49) - 1) < 0.005
    assert abs(m["volume"] / (4 / 3 * math.pi * 0.343) - 1) < 0.005


def test_phases_and_json(tmp_path, capsys):
    src = tmp_path / "two.sdf"
    src.write_text("sdf ball(p) = length(p) - 0.7;\nsdf matrix(p) = 0.7 - length(p);\n")
    assert main(["measure", str(src), "--resolution", "32", "--json"]) == 0
    report = json.loads(capsys.readouterr().out)
    for key in ("volume_fraction", "surface_area", "surface_area_per_volume", "error_estimate"):
        assert key in report
    ball, matrix = report["phases"]
    assert (ball["entry"], matrix["entry"]) == ("ball", "matrix")
    assert abs(ball["volume_fraction"] - 4 / 3 * math.pi * 0.343 / 8) <= ball["error_estimate"]["volume_fraction"]
    # complementary phases fill the box, less what marching cubes cuts off both at the box's edges
    assert abs(report["total_volume_fraction"] - 1.0) <= ball["error_estimate"]["volume_fraction"] + \
        matrix["error_estimate"]["volume_fraction"]
    assert abs(ball["surface_area"] - matrix["surface_area"]) < 1e-9  # one interface, seen from both sides
    assert main(["measure", str(src), "--resolution", "16", "--entry", "matrix"]) == 0
    text = capsys.readouterr().out
    assert "matrix: volume fraction" in text and "ball" not in text.replace(str(src), "")


def test_bad_input(tmp_path, capsys):
    src = tmp_path / "b.sdf"
    src.write_text("sdf ball(p) = length(p) - 0.5;\n")
    for argv, message in [(["--entry", "nope"], "no sdf entry 'nope'"), (["--voxel", "-1"], "positive"),
                          (["--box", "1,1,1,0,2,2"], "every size must be positive"),
                          (["--workers", "1", "--scheduler", "tcp://x:1"], "not allowed with")]:
        with pytest.raises(SystemExit) if "not allowed" in message else _none():
            assert main(["measure", str(src), *argv]) == 1
        err = capsys.readouterr().err
        assert message in err and "Traceback" not in err


class _none:
    def __enter__(self):
        return None

    def __exit__(self, *exc):
        return False
