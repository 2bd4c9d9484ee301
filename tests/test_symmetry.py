"""The params' exact symmetries and the honest metrics of `sdfc fit` (issue #28, part 1):
Porous [28D]'s symmetries found and checked on 10^5 points, the parameter error modulo them, the
plateau of a clamped target and the validation error off it.

The expected symmetries come from the formulas (spec/fit.md's proof), the fields from the seed's
equations in tests/test_dataset.py, never from the code under test.
"""

from __future__ import annotations

import itertools
import json
from pathlib import Path

import numpy as np
import pytest
from test_dataset import GROUND_TRUTH, porous_28d

import sdflang
from sdflang import fit as F
from sdflang.cli import main
from sdflang.symmetry import Change, candidates, find_symmetries, param_error

ROOT = Path(__file__).resolve().parent.parent
POROUS = ROOT / "examples" / "dataset" / "porous_28d.sdf"
BOX = (-0.15, -0.15, -0.15, 0.15, 0.15, 0.15)
CYCLIC = [(0, 1, 2), (1, 2, 0), (2, 0, 1)]


def _expected(name: str) -> set[tuple]:
    """nu(x) = s(x)^2 with s the gyroid sum: unchanged by x -> -x and the cyclic shifts of x
    (T1, T3); w is symmetric in its arguments and even (T2): every permutation, with x -> -x."""
    perms = itertools.permutations(range(3)) if name == "T2" else CYCLIC
    out = {(p, s) for p in perms for s in ((1, 1, 1), (-1, -1, -1))}
    out.discard(((0, 1, 2), (1, 1, 1)))
    return out


@pytest.fixture(scope="module")
def porous():
    return sdflang.load(POROUS)


def _truth(program):
    return program.param_values(GROUND_TRUTH["porous_28d"])


def test_candidates_are_the_signed_permutations():
    assert len(candidates(9)) == 47 and len(candidates(3)) == 47 and len(candidates(1)) == 1
    assert candidates(4) == [] and candidates(16) == []
    rows = np.arange(9.0).reshape(3, 3) + 1
    ch = Change((2, 0, 1), (1, -1, 1))
    assert np.array_equal(np.array(ch.apply(rows.reshape(-1), 9)).reshape(3, 3), [rows[2], -rows[0], rows[1]])
    assert ch.apply((1.0, 2.0, 3.0), 3) == (3.0, -1.0, 2.0)


def test_porous_symmetries_are_found(porous):
    found = find_symmetries(porous, None, ["eta", "T1", "T2", "T3"], _truth(porous), BOX)
    assert found["eta"] == []
    for name in ("T1", "T2", "T3"):
        assert {(c.perm, c.sign) for c in found[name]} == _expected(name), name


def _field(params: dict, pts: np.ndarray) -> np.ndarray:
    return porous_28d(pts, params["eta"], params["T1"], params["T2"], params["T3"])


def _apply(params: dict, name: str, perm, sign) -> dict:
    m = np.asarray(params[name], dtype=np.float64).reshape(3, 3)
    return {**params, name: np.array(sign)[:, None] * m[list(perm)]}


@pytest.mark.parametrize("name", ["T1", "T2", "T3"])
def test_each_symmetry_leaves_the_field_unchanged(porous, name):
    """At 10^5 points: the sign change x -> -x bit for bit (sin is odd and cos even, exactly, and
    negation is exact); a reordering of the rows equal up to the rounding of the reordered sum."""
    pts = np.random.default_rng(7).uniform(-0.15, 0.15, (100000, 3))
    gt = {k: np.asarray(v, dtype=np.float64) for k, v in GROUND_TRUTH["porous_28d"].items()}
    base = _field(gt, pts)
    prog_base = porous.evaluate(pts, params=GROUND_TRUTH["porous_28d"], double=True)
    for perm, sign in sorted(_expected(name)):
        moved = _field(_apply(gt, name, perm, sign), pts)
        prog = porous.evaluate(pts, params={name: _apply(gt, name, perm, sign)[name]}, double=True)
        if perm == (0, 1, 2):
            assert np.array_equal(moved, base) and np.array_equal(prog, prog_base), (perm, sign)
        else:
            assert np.max(np.abs(moved - base)) <= 1e-15 and np.max(np.abs(prog - prog_base)) <= 1e-15, (perm, sign)


def test_the_other_signed_permutations_change_the_field():
    pts = np.random.default_rng(8).uniform(-0.15, 0.15, (4096, 3))
    gt = {k: np.asarray(v, dtype=np.float64) for k, v in GROUND_TRUTH["porous_28d"].items()}
    base = _field(gt, pts)
    for name in ("T1", "T2", "T3"):
        for perm in itertools.permutations(range(3)):
            for sign in itertools.product((1, -1), repeat=3):
                if (perm, sign) in _expected(name) or (perm, sign) == ((0, 1, 2), (1, 1, 1)):
                    continue
                assert np.max(np.abs(_field(_apply(gt, name, perm, sign), pts) - base)) > 1e-4, (name, perm, sign)


def test_param_error_modulo_symmetries(porous):
    truth = _truth(porous)
    sym = find_symmetries(porous, None, ["T1", "T2", "T3"], truth, BOX)
    gt = {k: np.asarray(v, dtype=np.float64).reshape(-1) for k, v in GROUND_TRUTH["porous_28d"].items()}
    # a fit that found -T1, T2 with rows (2, 0, 1) and T3 rotated once, each entry off by at most 3e-4
    rng = np.random.default_rng(3)
    fitted = {"eta": (30.0,),
              "T1": tuple(-gt["T1"] + rng.uniform(-1e-4, 1e-4, 9)),
              "T2": tuple(gt["T2"].reshape(3, 3)[[2, 0, 1]].reshape(-1) + rng.uniform(-2e-4, 2e-4, 9)),
              "T3": tuple(gt["T3"].reshape(3, 3)[[1, 2, 0]].reshape(-1) + rng.uniform(-3e-4, 3e-4, 9))}
    worst = max(np.max(np.abs(np.array(fitted["T1"]) + gt["T1"])),
                np.max(np.abs(np.array(fitted["T2"]) - gt["T2"].reshape(3, 3)[[2, 0, 1]].reshape(-1))),
                np.max(np.abs(np.array(fitted["T3"]) - gt["T3"].reshape(3, 3)[[1, 2, 0]].reshape(-1))))
    assert param_error(porous, fitted, truth, sym) == pytest.approx(worst, rel=1e-12)
    assert worst < 3e-4
    assert param_error(porous, fitted, truth, {k: [] for k in sym}) > 1.0   # without the symmetries


def test_clamp_levels_and_unclamped_mask():
    v = np.concatenate([np.full(950, 0.25), np.linspace(-1.0, 0.2, 50)])
    assert F.clamp_levels(v) == (None, 0.25)
    assert F.clamp_levels(np.linspace(0.0, 1.0, 1000)) == (None, None)
    both = np.concatenate([np.full(100, -2.0), np.full(100, 3.0), np.linspace(-1.0, 1.0, 800)])
    assert F.clamp_levels(both) == (-2.0, 3.0)
    assert np.count_nonzero(F.unclamped_mask(both, F.clamp_levels(both))) == 800


def test_fit_reports_the_honest_metrics(capsys, tmp_path):
    """A porous volume clamps at eps / eta = 0.1 / 30 on most voxels: the fit's JSON has the
    validation error off that plateau, recomputed here from the seed's formula, and the
    parameter error modulo the symmetries."""
    target = tmp_path / "porous.npy"
    assert main(["sample", str(POROUS), "-o", str(target), "--size", "24", "--box=" + ",".join(map(str, BOX))]) == 0
    out = tmp_path / "fit.json"
    capsys.readouterr()
    mid = ",".join(["1.5"] * 9)
    rc = main(["fit", str(POROUS), "--target", str(target), "--init", "eta=50", "--init", f"T1={mid}", "--init",
               f"T2={mid}", "--init", f"T3={mid}", "--max-evals", "30", "--json",
               str(out), "--progress", "off", "--render-size", "16x16"])
    assert rc == 0, capsys.readouterr().err
    rep = json.loads(out.read_text())
    m = rep["metrics"]
    assert rep["max_evals"] == 30 and rep["stopped"] == "max-evals" and 30 <= rep["evaluations"] < 30 + 16
    assert m["clamp"]["min"] is None and m["clamp"]["max"] == pytest.approx(0.1 / 30, rel=1e-12)
    vals = np.load(target)
    assert m["clamp"]["share"] == pytest.approx(np.mean(vals == vals.max()), abs=0.03)
    split = F.split_volume(F.load_volume(str(target)))
    keep = split.val_values < 0.1 / 30
    assert m["unclamped_validation_points"] == int(keep.sum()) > 100
    p = {k: np.asarray(v, dtype=np.float64) for k, v in rep["params"].items()}
    f = porous_28d(split.val_points[keep], p["eta"], p["T1"], p["T2"], p["T3"])
    t = split.val_values[keep]
    assert m["unclamped_validation_error"] == pytest.approx(np.linalg.norm(f - t) / np.linalg.norm(t), rel=1e-9)
    assert m["param_symmetries"]["T2"] and len(m["param_symmetries"]["T1"]) == 5
    gt = {k: np.asarray(v, dtype=np.float64).reshape(-1) for k, v in GROUND_TRUTH["porous_28d"].items()}
    init = np.full(9, 1.5)
    assert m["init_param_error"] == pytest.approx(max(abs(50.0 - 30.0), *(
        min(np.max(np.abs(init - np.asarray(c.apply(gt[n], 9)))) for c in [Change((0, 1, 2), (1, 1, 1))]
            + [Change(pp, ss) for pp, ss in _expected(n)]) for n in ("T1", "T2", "T3"))), rel=1e-12)
