"""`sdfc fit --method spectral` (issue #28, part 1): the Porous field's matrices recovered from a
sampled volume, for ground truths drawn at random in the declared ranges (make test: one truth,
make test-full: five; the bench, bench/porous.py, runs the five at the same full size), and the
method's parts on inputs whose answers are known in closed form.

The truths are drawn here (eta = 30, every matrix entry uniform in [-4, 7]); the recovered
matrices are compared with them modulo the field's symmetries as derived in spec/fit.md (cyclic
row shifts and the sign of all rows for T1 and T3; any row order and the sign for T2), built here.
"""

from __future__ import annotations

import itertools
import json
from pathlib import Path

import numpy as np
import pytest
from sizes import size

from sdflang.cli import main
from sdflang.fit_spectral import C211, gyroid_rows, peaks

pytest.importorskip("scipy")

ROOT = Path(__file__).resolve().parent.parent
POROUS = ROOT / "examples" / "dataset" / "porous_28d.sdf"
BOX = "-0.15,-0.15,-0.15,0.15,0.15,0.15"
MID = ",".join(["1.5"] * 9)


def _orders(perms):
    return [s * np.eye(3)[list(p)] for p in perms for s in (1.0, -1.0)]


CYCLIC = _orders([(0, 1, 2), (1, 2, 0), (2, 0, 1)])
EVERY = _orders(itertools.permutations(range(3)))


def _truth(seed: int) -> dict:
    rng = np.random.default_rng(seed)
    return {"eta": [30.0], **{k: list(rng.uniform(-4.0, 7.0, 9)) for k in ("T1", "T2", "T3")}}


def _error(found, truth, group) -> float:
    F, T = np.array(found).reshape(3, 3), np.array(truth).reshape(3, 3)
    return min(float(np.abs(G @ F - T).max()) for G in group)


# seed 3 first: the quickest of the five (its T2 peaks are the strongest three off T1's lattice)
@pytest.mark.parametrize("seed", [3, 0, 1, 2, 4][:size(5, 1)])
def test_random_truths_are_recovered_to_rounding(tmp_path, capsys, seed):
    truth = _truth(seed)
    vol, out = tmp_path / "t.npy", tmp_path / "fit.json"
    sets = [a for k, v in truth.items() for a in ("--set", f"{k}=" + ",".join(repr(float(x)) for x in v))]
    assert main(["sample", str(POROUS), "-o", str(vol), "--size", "64", f"--box={BOX}", *sets]) == 0
    rc = main(["fit", str(POROUS), "--target", str(vol), "--method", "spectral", "--init", "eta=50",
               "--init", f"T1={MID}", "--init", f"T2={MID}", "--init", f"T3={MID}", "--json", str(out),
               "--render-size", "8x8", "--progress", "off"])
    assert rc == 0, capsys.readouterr().err
    got = json.loads(out.read_text())
    assert got["stopped"] == "converged"
    assert got["params"]["eta"] == pytest.approx(30.0, abs=1e-9)
    for name, group in (("T1", CYCLIC), ("T2", EVERY), ("T3", CYCLIC)):
        assert _error(got["params"][name], truth[name], group) < 1e-3, name
    assert got["metrics"]["unclamped_validation_error"] < 1e-3
    assert got["metrics"]["clamp"]["share"] > 0.5          # the plateau the other methods stop at


def test_peaks_are_the_frequencies_of_a_sum_of_cosines():
    n, h = 48, 0.3 / 48
    c = (np.arange(n) + 0.5) * h - 0.15
    z, y, x = np.meshgrid(c, c, c, indexing="ij")
    k1, k2 = np.array([150.0, -60.0, 40.0]), np.array([-20.0, 90.0, 210.0])   # rad/unit
    vol = np.cos(k1[0] * x + k1[1] * y + k1[2] * z) + 0.6 * np.cos(k2[0] * x + k2[1] * y + k2[2] * z + 0.3)
    P = peaks(vol, h, 2)
    bin_ = 2 * np.pi / (2 * n * h)
    for p, k in zip(P, (k1, k2)):
        assert min(np.abs(p - k).max(), np.abs(p + k).max()) < bin_


def test_gyroid_rows_read_the_211_family_among_intruders():
    rng = np.random.default_rng(5)
    R = rng.uniform(-120.0, 200.0, (3, 3))
    family = C211 @ R
    half = [f for i, f in enumerate(family) if not any(np.allclose(f, -g) for g in family[:i])]
    P = np.concatenate([np.array(half[:10]), rng.uniform(-400.0, 400.0, (4, 3))]) + rng.normal(0.0, 1.0, (14, 3))
    found, matched = gyroid_rows(P, 14.0)
    assert matched >= 10
    signed = [np.diag(s) @ np.eye(3)[list(p)] for p in itertools.permutations(range(3))
              for s in itertools.product((-1.0, 1.0), repeat=3)]
    assert min(np.abs(G @ found - R).max() for G in signed) < 2.0    # least squares over the matched peaks


def test_what_is_not_the_porous_field_is_refused(tmp_path, capsys):
    vol = tmp_path / "g.npy"
    assert main(["sample", str(ROOT / "examples" / "dataset" / "gyroid_3d.sdf"), "-o", str(vol), "--size", "8",
                 f"--box={BOX}"]) == 0
    capsys.readouterr()
    assert main(["fit", str(ROOT / "examples" / "dataset" / "gyroid_3d.sdf"), "--target", str(vol), "--method",
                 "spectral"]) == 1
    err = capsys.readouterr().err
    assert "Porous" in err and "three mat3" in err and "Traceback" not in err
    other = tmp_path / "other.sdf"     # the same params, another field: w squared once more
    other.write_text(POROUS.read_text().replace("sdf porous_28d(p) = min(EPSILON,", "sdf porous_28d(p) = min(EPSILON, 0.5 *"))
    pvol = tmp_path / "p.npy"
    assert main(["sample", str(other), "-o", str(pvol), "--size", "8", f"--box={BOX}"]) == 0
    capsys.readouterr()
    assert main(["fit", str(other), "--target", str(pvol), "--method", "spectral"]) == 1
    err = capsys.readouterr().err
    assert "is not the Porous field" in err and "Traceback" not in err
    assert main(["sample", str(POROUS), "-o", str(pvol), "--size", "8", f"--box={BOX}"]) == 0
    capsys.readouterr()
    assert main(["fit", str(POROUS), "--target", str(pvol), "--method", "spectral", "--free", "T1"]) == 1
    assert "leave out --free" in capsys.readouterr().err
    png = tmp_path / "p.png"
    png.write_bytes(b"")
    assert main(["fit", str(POROUS), "--target", str(png), "--method", "spectral"]) == 1
    err = capsys.readouterr().err
    assert "spectrum of a sampled volume" in err and "Traceback" not in err
