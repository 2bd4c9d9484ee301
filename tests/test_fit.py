"""`sdfc sample` and `sdfc fit` (issue #8): the volume format, the losses on hand-computed arrays,
small fits that must converge to the known ground truth, bad targets and inputs, and Ctrl-C.

Ground truths come from the example files (the params' defaults) and closed-form formulas of
the seed's equations, never from the code under test.
"""

from __future__ import annotations

import json
import math
import os
import re
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest

import sdflang
from sdflang import fit as F
from sdflang.cli import main

pytest.importorskip("scipy")
pytest.importorskip("cma")

ROOT = Path(__file__).resolve().parent.parent
DATASET = ROOT / "examples" / "dataset"
GYROID_1D = DATASET / "gyroid_1d.sdf"
GYROID_3D = DATASET / "gyroid_3d.sdf"
SPHERES_2D = DATASET / "spheres_2d.sdf"
POROUS_28D = DATASET / "porous_28d.sdf"
BOX = "-0.15,-0.15,-0.15,0.15,0.15,0.15"


def sdfc(capsys, *argv) -> tuple[int, str, str]:
    capsys.readouterr()
    try:
        rc = main([str(a) for a in argv])
    except SystemExit as exc:
        rc = exc.code
    out, err = capsys.readouterr()
    return rc, out, err


def sample(capsys, tmp_path, sdf, size=32, name="target.npy", *extra):
    path = tmp_path / name
    rc, _, err = sdfc(capsys, "sample", sdf, "-o", path, "--size", size, f"--box={BOX}", *extra)
    assert rc == 0, err
    return path


def gyroid_1d(points, eta):
    return np.sin(points * eta).sum(axis=1) / eta


# --- the volume format -------------------------------------------------------------------------------
def test_sample_writes_cell_centres_and_sidecar(capsys, tmp_path):
    path = sample(capsys, tmp_path, GYROID_1D, "6,5,4", "g.npy", "--set", "eta=40")
    values = np.load(path)
    assert values.shape == (4, 5, 6) and values.dtype == np.float64
    meta = json.loads((tmp_path / "g.json").read_text())
    assert meta["shape"] == [6, 5, 4] and meta["bounds"] == [-0.15, -0.15, -0.15, 0.15, 0.15, 0.15]
    assert meta["source"]["params"] == {"eta": 40.0} and meta["source"]["entry"] == "gyroid_1d"
    # voxel [k, j, i] is the centre of cell (i, j, k): -0.15 + (i + 0.5) * 0.3 / n
    for k, j, i in [(0, 0, 0), (3, 4, 5), (2, 1, 3)]:
        p = np.array([[-0.15 + (i + 0.5) * 0.3 / 6, -0.15 + (j + 0.5) * 0.3 / 5, -0.15 + (k + 0.5) * 0.3 / 4]])
        assert values[k, j, i] == pytest.approx(gyroid_1d(p, 40.0)[0], abs=1e-12)


def test_sample_float32_and_bad_options(capsys, tmp_path):
    path = sample(capsys, tmp_path, GYROID_1D, 4, "f.npy", "--float32")
    assert np.load(path).dtype == np.float32
    for argv, message in [(["--size", "1"], "--size"), (["--size", "a,b"], "--size"),
                          (["--box=1,1,1,0,0,0"], "each max must exceed its min"), (["--set", "eta=1000"], "outside")]:
        rc, _, err = sdfc(capsys, "sample", GYROID_1D, "-o", tmp_path / "x.npy", *argv)
        assert rc == 1 and message in err and "Traceback" not in err
    rc, _, err = sdfc(capsys, "sample", GYROID_1D, "-o", tmp_path / "x.dat")
    assert rc == 1 and ".npy" in err
    assert not (tmp_path / "x.npy").exists() and not (tmp_path / "x.json").exists()


def test_split_counts(capsys, tmp_path):
    vol = F.load_volume(str(sample(capsys, tmp_path, GYROID_1D, 8)))
    split = F.split_volume(vol)
    assert split.train_values.shape == (4, 4, 4)
    assert len(split.val_points) == 8 ** 3 - 4 ** 3        # every voxel with an odd index
    # training voxels lie on the even cells, validation voxels never do
    h = 0.3 / 8
    idx_train = np.round((split.train_points + 0.15) / h - 0.5).astype(int)
    idx_val = np.round((split.val_points + 0.15) / h - 0.5).astype(int)
    assert np.all(idx_train % 2 == 0)
    assert np.all((idx_val % 2).any(axis=1))
    assert split.val_values == pytest.approx(gyroid_1d(split.val_points, 100.0), abs=1e-12)


# --- losses --------------------------------------------------------------------------------------------
def test_l2_loss_by_hand():
    target = np.array([[1.0, 2.0]])
    fields = np.array([[[2.0, 2.0]], [[1.0, 2.0]]])
    assert F.l2_loss(fields, target) == pytest.approx([1.0 / 5.0, 0.0])


def test_fourier_loss_by_hand():
    # A constant 1 on 2x2x2 has only a DC coefficient, 8. A constant 3: amplitude MSE (24 - 8)^2 / 8
    # over the power 64 / 8 = 4, phase 0; a constant -2: amplitude error 1, phase error pi -> 1
    # weighted by 64 / 8 / 8 = 1 in the mean: log10(1 + 1).
    target = np.ones((2, 2, 2))
    fields = np.stack([3 * target, -2 * target, target])
    loss = F.fourier_loss(fields, target, axes=(0, 1, 2))
    assert loss[0] == pytest.approx(math.log10(4.0))
    assert loss[1] == pytest.approx(math.log10(2.0))
    assert loss[2] == pytest.approx(-30.0)


def test_blurred_amplitudes_ignore_shifts():
    # the amplitude spectrum of a circularly shifted grid is the same: the coarse stages see no phase
    rng = np.random.default_rng(1)
    target = rng.normal(size=(8, 8, 8))
    shifted = np.roll(target, (3, 1, 5), axis=(0, 1, 2))
    other = rng.normal(size=(8, 8, 8))
    loss = F.fourier_loss(np.stack([shifted, other]), target, axes=(0, 1, 2), blur=1.0)
    assert loss[0] < -25 and loss[1] > -2
    assert F.fourier_loss(shifted[None], target, axes=(0, 1, 2))[0] > -2   # the phases do see it


def test_discrete_reason():
    assert F.discrete_reason(sdflang.load(SPHERES_2D), None, ["eta", "r"]) is not None
    assert F.discrete_reason(sdflang.load(GYROID_3D), None, ["eta", "a", "t"]) is None


def test_batch_evaluator_backends():
    prog = sdflang.load(GYROID_1D)
    pts = np.random.default_rng(0).uniform(-0.2, 0.2, (500, 3))
    backends = ["numpy"]
    for name in ("c", "opencl"):
        try:
            F.BatchEvaluator(prog, "gyroid_1d", pts, name)
            backends.append(name)
        except sdflang.SdfError:
            if os.environ.get("CI"):
                raise
    for name in backends:
        out = F.BatchEvaluator(prog, "gyroid_1d", pts, name)(np.array([[100.0], [37.5], [250.0]]))
        for row, eta in zip(out, (100.0, 37.5, 250.0)):
            assert row == pytest.approx(gyroid_1d(pts, eta), abs=1e-12), name


# --- fits that must converge -------------------------------------------------------------------------
def test_gyroid_1d_converges(capsys, tmp_path):
    target = sample(capsys, tmp_path, GYROID_1D, 32)
    out = tmp_path / "fit.json"
    rc, stdout, err = sdfc(capsys, "fit", GYROID_1D, "--target", target, "--init", "eta=300", "--time-limit", "40",
                           "--json", out, "--render-size", "32x32")
    assert rc == 0, err
    rep = json.loads(out.read_text())
    assert abs(rep["params"]["eta"] - 100.0) < 1e-3
    assert rep["stopped"] == "converged"
    assert rep["init"]["eta"] == 300.0
    assert rep["metrics"]["validation_error"] < 1e-6
    assert rep["metrics"]["init_validation_error"] > 0.5
    assert rep["metrics"]["validation_points"] == 32 ** 3 - 16 ** 3
    assert rep["metrics"]["flip"] == pytest.approx(0.0, abs=1e-3)
    assert rep["metrics"]["ssim"] == pytest.approx(1.0, abs=1e-3)
    curve = rep["loss_curve"]
    assert all(b[0] > a[0] for a, b in zip(curve, curve[1:]))
    assert "eta = 100" in stdout


def test_spheres_2d_cmaes_converges(capsys, tmp_path):
    target = sample(capsys, tmp_path, SPHERES_2D, 32)
    out = tmp_path / "fit.json"
    rc, _, err = sdfc(capsys, "fit", SPHERES_2D, "--target", target, "--method", "cmaes", "--init", "eta=150",
                      "--init", "r=0.2", "--time-limit", "40", "--json", out, "--render-size", "32x32")
    assert rc == 0, err
    rep = json.loads(out.read_text())
    assert abs(rep["params"]["eta"] - 30.0) < 1e-3 and abs(rep["params"]["r"] - 0.08) < 1e-4
    assert rep["metrics"]["validation_error"] < 1e-5


def _fit_twice(capsys, tmp_path, sdf, *argv) -> list[dict]:
    """The JSON reports of two identical `sdfc fit` runs."""
    reps = []
    for run in range(2):
        out = tmp_path / f"fit{run}.json"
        rc, _, err = sdfc(capsys, "fit", sdf, *argv, "--json", out, "--render-size", "16x16")
        assert rc == 0, err
        reps.append(json.loads(out.read_text()))
    return reps


def test_fixed_params_and_determinism(capsys, tmp_path):
    # only t is free (a and eta fixed at their defaults): Powell from t = 0 finds 1.2, the same twice
    target = sample(capsys, tmp_path, GYROID_3D, 16)
    reps = _fit_twice(capsys, tmp_path, GYROID_3D, "--target", target, "--method", "powell", "--free", "t",
                      "--init", "t=0", "--time-limit", "30")
    assert reps[0]["params"]["t"] == pytest.approx(1.2, abs=1e-6)
    assert reps[0]["params"]["eta"] == 100.0 and reps[0]["params"]["a"] == 7.0
    assert reps[0]["params"] == reps[1]["params"] and reps[0]["evaluations"] == reps[1]["evaluations"]
    assert reps[0]["free"] == ["t"]


def test_the_budget_is_evaluations_and_reproducible(capsys, tmp_path):
    """--max-evals ends a run the same way on every machine: coarse stages (the Fourier loss's)
    share evaluations, not time; two runs give the same params, loss and evaluations. Without it
    the budget is 10000 + 2000 per free component."""
    target = sample(capsys, tmp_path, GYROID_3D, 16)
    a, b = _fit_twice(capsys, tmp_path, GYROID_3D, "--target", target, "--init", "eta=300", "--init", "a=6",
                      "--init", "t=0", "--max-evals", "400")
    assert a["stopped"] == "max-evals" and 400 <= a["evaluations"] < 400 + 16 and a["max_evals"] == 400
    assert a["time_limit"] is None
    assert a["params"] == b["params"] and a["best_loss"] == b["best_loss"] and a["evaluations"] == b["evaluations"]
    blurs = [p[3] for p in a["loss_curve"]]
    assert 4.0 in blurs and 0.0 in blurs       # the coarse stages ran, and the final loss after them
    out = tmp_path / "default.json"
    rc, _, err = sdfc(capsys, "fit", GYROID_1D, "--target", sample(capsys, tmp_path, GYROID_1D, 8, "g1.npy"),
                      "--json", out, "--render-size", "8x8")
    assert rc == 0, err
    assert json.loads(out.read_text())["max_evals"] == 10000 + 2000 * 1


# --- bad inputs ----------------------------------------------------------------------------------------
def _fit_error(capsys, *argv) -> str:
    rc, _, err = sdfc(capsys, "fit", *argv)
    assert rc == 1, err
    assert "Traceback" not in err and "error" in err
    return err


def test_bad_targets(capsys, tmp_path):
    good = sample(capsys, tmp_path, GYROID_1D, 8, "good.npy")
    flat = tmp_path / "flat.npy"
    np.save(flat, np.zeros((8, 8)))
    assert "expected a 3-D grid" in _fit_error(capsys, GYROID_1D, "--target", flat)
    nan = tmp_path / "nan.npy"
    arr = np.load(good)
    arr[1, 2, 3] = np.nan
    np.save(nan, arr)
    (tmp_path / "nan.json").write_text((tmp_path / "good.json").read_text())
    err = _fit_error(capsys, GYROID_1D, "--target", nan)
    assert "NaN" in err and "[1, 2, 3]" in err
    nosidecar = tmp_path / "lonely.npy"
    np.save(nosidecar, np.load(good))
    assert "sidecar" in _fit_error(capsys, GYROID_1D, "--target", nosidecar)
    (tmp_path / "lonely.json").write_text("{not json")
    assert "not valid JSON" in _fit_error(capsys, GYROID_1D, "--target", nosidecar)
    (tmp_path / "lonely.json").write_text(json.dumps({"bounds": [0, 0, 0, 1, 1, 1], "shape": [8, 8, 9]}))
    assert "sidecar says" in _fit_error(capsys, GYROID_1D, "--target", nosidecar)
    (tmp_path / "lonely.json").write_text(json.dumps({"shape": [8, 8, 8]}))
    assert 'missing "bounds"' in _fit_error(capsys, GYROID_1D, "--target", nosidecar)
    (tmp_path / "lonely.json").write_text(json.dumps({"bounds": [0, 0, 0, 1, "x", 1], "shape": [8, 8, 8]}))
    assert "bounds" in _fit_error(capsys, GYROID_1D, "--target", nosidecar)
    assert "no such file" in _fit_error(capsys, GYROID_1D, "--target", tmp_path / "missing.npy")
    assert "expected a sampled volume" in _fit_error(capsys, GYROID_1D, "--target", tmp_path / "x.txt")
    text = tmp_path / "text.npy"
    text.write_text("hello")
    assert "not a readable .npy" in _fit_error(capsys, GYROID_1D, "--target", text)
    png = tmp_path / "bad.png"
    png.write_bytes(b"\x89PNG not really")
    assert "not a readable image" in _fit_error(capsys, GYROID_1D, "--target", png)


def test_bad_params_and_options(capsys, tmp_path):
    good = sample(capsys, tmp_path, GYROID_1D, 8, "good.npy")
    err = _fit_error(capsys, GYROID_3D, "--target", good, "--free", "etta")
    assert "no param 'etta'" in err and "eta" in err
    assert "no param 'b'" in _fit_error(capsys, GYROID_3D, "--target", good, "--init", "b=1")
    assert "outside the declared range" in _fit_error(capsys, GYROID_3D, "--target", good, "--init", "a=50")
    assert "expected NAME=VALUE" in _fit_error(capsys, GYROID_3D, "--target", good, "--init", "a")
    assert "--time-limit" in _fit_error(capsys, GYROID_3D, "--target", good, "--time-limit", "0")
    assert "--max-evals" in _fit_error(capsys, GYROID_3D, "--target", good, "--max-evals", "0")
    err = _fit_error(capsys, SPHERES_2D, "--target", good, "--method", "shgo")
    assert "may jump" in err and "floor" in err and "cmaes" in err
    assert "impractical" in _fit_error(capsys, POROUS_28D, "--target", good, "--method", "shgo",
                                       "--time-limit", "5")
    assert "directory" in _fit_error(capsys, GYROID_1D, "--target", good, "--json", tmp_path / "no" / "x.json")


# --- Ctrl-C --------------------------------------------------------------------------------------------
def test_interrupted_fit_writes_its_best(tmp_path, capsys):
    target = sample(capsys, tmp_path, POROUS_28D, 16)
    out = tmp_path / "fit.json"
    proc = subprocess.Popen([sys.executable, "-m", "sdflang.cli", "fit", str(POROUS_28D), "--target", str(target),
                             "--init", "eta=50", "--time-limit", "300", "--json", str(out), "--progress", "on",
                             "--render-size", "16x16"],
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, cwd=ROOT)
    seen = b""
    deadline = time.monotonic() + 120

    def iterations() -> int:
        found = re.findall(rb"iter (\d+)", seen)
        return int(found[-1]) if found else 0

    while iterations() < 20 and time.monotonic() < deadline:   # midway: after 20 batches
        chunk = os.read(proc.stderr.fileno(), 4096)
        if not chunk:
            break
        seen += chunk
    assert iterations() >= 20, seen.decode(errors="replace")
    proc.send_signal(signal.SIGINT)
    stdout, stderr = proc.communicate(timeout=120)
    assert proc.returncode == 130, stderr.decode(errors="replace")
    rep = json.loads(out.read_text())
    assert rep["stopped"] == "interrupted"
    assert rep["evaluations"] >= 20 and math.isfinite(rep["best_loss"])
    assert rep["best_loss"] == min(point[2] for point in rep["loss_curve"] if point[3] == 0)
    prog = sdflang.load(POROUS_28D)
    for p in prog.params:
        flat = np.ravel(rep["params"][p.name])
        assert np.all(flat >= np.array(p.lo)) and np.all(flat <= np.array(p.hi))
    assert b"interrupted" in stderr and b"Traceback" not in stderr
