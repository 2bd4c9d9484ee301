"""Fits to an image (analysis-by-synthesis, spec/fit.md): what an image cannot show (a field and a
positive multiple of it render alike), the scale-free validation error that follows, and a small
fit end to end.

Expected values come from the dataset's closed forms (Gyroid [3D]'s field at `(c eta, c a)` is
its field at `(eta, a)` over `c`), never from the code under test.
"""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

from sdflang import fit as F
from sdflang.cli import main
from sdflang.program import load

pytest.importorskip("scipy")
pytest.importorskip("cma")
Image = pytest.importorskip("PIL.Image")

ROOT = Path(__file__).resolve().parent.parent
DATASET = ROOT / "examples" / "dataset"
BOX = "--box=-0.15,-0.15,-0.15,0.15,0.15,0.15"
CAMERA = ("--camera", "0.33,0.255,0.39,0,0,0")


def _run(capsys, *argv) -> None:
    rc = main([str(a) for a in argv])
    assert rc == 0, capsys.readouterr().err


def _render(capsys, tmp_path: Path, sdf: Path, name: str, *sets: str) -> np.ndarray:
    out = tmp_path / f"{name}.png"
    _run(capsys, "render", sdf, "-o", out, "--size", "96x96", BOX, *CAMERA, "--progress", "off",
         *[x for s in sets for x in ("--set", s)])
    return np.asarray(Image.open(out)).astype(np.int32)


def test_a_field_and_its_multiple_render_alike(capsys, tmp_path):
    """Gyroid [3D] at (eta, a) = (100, 7) and (200, 14): the second field is half the first (the
    closed form), yet the images are the same (the tracer reads f / L only); (150, 7) differs."""
    sdf = DATASET / "gyroid_3d.sdf"
    a = _render(capsys, tmp_path, sdf, "a", "eta=100", "a=7")
    b = _render(capsys, tmp_path, sdf, "b", "eta=200", "a=14")
    c = _render(capsys, tmp_path, sdf, "c", "eta=150", "a=7")
    assert np.abs(a - b).max() <= 1 and np.count_nonzero(np.abs(a - b).max(axis=-1)) <= 5
    assert np.count_nonzero(np.abs(a - c).max(axis=-1) > 8) > 500
    prog = load(str(sdf))
    pts = np.random.default_rng(3).uniform(-0.15, 0.15, (256, 3))
    f = prog.evaluate(pts, params={"eta": 100.0, "a": 7.0}, double=True)
    g = prog.evaluate(pts, params={"eta": 200.0, "a": 14.0}, double=True)
    assert np.allclose(g, f / 2, rtol=0, atol=1e-15)


def test_scale_free_validation_error(capsys, tmp_path):
    """Against the truth's volume, (200, 14) has validation error 1/2 (||f/2 - f|| / ||f||) and
    scale-free error 0 at c = 2; (150, 7), another shape, keeps a large scale-free error."""
    sdf = DATASET / "gyroid_3d.sdf"
    vol = tmp_path / "t.npy"
    _run(capsys, "sample", sdf, "-o", vol, "--size", "24", BOX)
    split = F.split_volume(F.load_volume(str(vol)))
    prog = load(str(sdf))
    half = {"eta": 200.0, "a": 14.0, "t": 1.2}
    assert F.validation_error(prog, None, half, split) == pytest.approx(0.5, abs=1e-12)
    err, c = F.scale_free_validation_error(prog, None, half, split)
    assert err < 1e-12 and c == pytest.approx(2.0, abs=1e-12)
    other = {"eta": 150.0, "a": 7.0, "t": 1.2}
    err, _ = F.scale_free_validation_error(prog, None, other, split)
    assert 0.3 < err <= F.validation_error(prog, None, other, split)
    flipped = {"eta": 100.0, "a": 7.0, "t": -1.2}   # mostly of the other sign: the best c >= 0 is small
    err, c = F.scale_free_validation_error(prog, None, flipped, split)
    assert c >= 0 and err <= 1.0


def _gyroid_1d_powell(capsys, tmp_path: Path, size: str, eta: float, renders: int) -> dict:
    """Powell's fit to Gyroid [1D]'s image at this size, validated on a 16^3 volume: its report."""
    sdf = DATASET / "gyroid_1d.sdf"
    img, vol, out = tmp_path / "t.png", tmp_path / "t.npy", tmp_path / "fit.json"
    _run(capsys, "render", sdf, "-o", img, "--size", size, BOX, *CAMERA, "--progress", "off")
    _run(capsys, "sample", sdf, "-o", vol, "--size", "16", BOX)
    _run(capsys, "fit", sdf, "--target", img, "--validate", vol, BOX, *CAMERA, "--method", "powell",
         "--init", f"eta={eta}", "--max-evals", renders, "--json", out, "--progress", "off")
    return json.loads(out.read_text())


def test_image_fit_reports_both_validation_errors(capsys, tmp_path):
    """A small fit to Gyroid [1D]'s image (48x48, 40 renders) writes the validation error and the
    scale-free one, which never exceeds it, with the field scale."""
    met = _gyroid_1d_powell(capsys, tmp_path, "48x48", 110, 40)["metrics"]
    assert met["scale_free_validation_error"] <= met["validation_error"] + 1e-15
    assert met["field_scale"] >= 0


def test_powell_finds_gyroid_1d_from_its_image(capsys, tmp_path):
    """From eta = 300, Powell on Gyroid [1D]'s 64x64 image reaches the truth (eta = 100, the
    default): its line searches scan whole segments (32 points), so they find the truth's basin,
    about 10 wide in [1, 500] among ~30 local minima at every blur (SciPy's bounded Powell,
    searching each segment by golden sections, ended at validation error 1.36 here)."""
    rep = _gyroid_1d_powell(capsys, tmp_path, "64x64", 300, 400)
    assert rep["stopped"] == "converged" and rep["params"]["eta"] == pytest.approx(100.0, abs=1e-3), rep["params"]
    assert rep["metrics"]["validation_error"] < 1e-5


class _Counting:
    """A tracker stand-in for optimize._powell_scanned: a loss of the unit cube, every evaluation
    counted (batches of points as one line scan each)."""

    def __init__(self, loss):
        self.loss, self.points, self.batches = loss, 0, 0

    def batch(self, U):
        U = np.atleast_2d(U)
        self.points += len(U)
        self.batches += 1
        return np.array([self.loss(u) for u in U])

    def one(self, u):
        return float(self.batch([u])[0])


def test_powell_image_line_search_leaves_a_flat_line_at_one_scan():
    """An image that shows nothing (Gyroid [5D]'s start t = 6) scores the same loss along a line:
    the search scans it once (AS_LINE points) and leaves the point, with no Brent search after it.
    On a constant loss over 3 components a run costs the start and 3 scans, and ends where it began."""
    from sdflang import optimize as O

    tr = _Counting(lambda u: 0.5)
    O._powell_scanned(tr, np.array([0.2, 0.7, 0.4]), 1e-8)
    assert tr.points == 1 + 3 * O.AS_LINE and tr.batches == 4


def test_powell_image_line_search_moves_past_flat_components():
    """A loss flat in u0 and u2 whose minimum in u1 is at 0.3 (a quadratic): the flat lines cost a
    scan each; the u1 line ends, after its Brent search, at 0.3 within the tolerance."""
    from sdflang import optimize as O

    seen = []

    def loss(u):
        seen.append(u.copy())
        return (u[1] - 0.3) ** 2

    tr = _Counting(loss)
    O._powell_scanned(tr, np.array([0.2, 0.9, 0.4]), 1e-8)
    last = min(seen, key=lambda u: abs(u[1] - 0.3))
    assert last[1] == pytest.approx(0.3, abs=1e-6)
    assert last[0] == 0.2 and last[2] == 0.4   # the flat components never moved


def test_an_image_fit_is_reproducible(capsys, tmp_path):
    """Two CMA-ES fits to Gyroid [3D]'s 32x32 image with the same seed and budget (120 renders, in
    population batches through render_batch's pipeline) give the same params, loss and renders."""
    sdf = DATASET / "gyroid_3d.sdf"
    img = tmp_path / "t.png"
    _run(capsys, "render", sdf, "-o", img, "--size", "32x32", BOX, *CAMERA, "--progress", "off")
    reps = []
    for run in range(2):
        out = tmp_path / f"fit{run}.json"
        _run(capsys, "fit", sdf, "--target", img, BOX, *CAMERA, "--method", "cmaes", "--seed", "3",
             "--init", "eta=200", "--init", "a=6", "--init", "t=0", "--max-evals", "120", "--json", out,
             "--progress", "off")
        reps.append(json.loads(out.read_text()))
    a, b = reps
    assert a["stopped"] == "max-evals" and a["evaluations"] >= 120
    assert a["params"] == b["params"] and a["best_loss"] == b["best_loss"] and a["evaluations"] == b["evaluations"]
    assert [[e, x, s] for e, _, x, s in a["loss_curve"]] == [[e, x, s] for e, _, x, s in b["loss_curve"]]
