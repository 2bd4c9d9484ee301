"""`sdfc fit --method lbfgs` (issue #28, part 2): the exact gradients of the volume losses against
finite differences of the losses themselves (sdflang.fit's, which the other methods minimize),
and fits that converge with them."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

from sdflang import fit as F
from sdflang.cli import main
from sdflang.fit_grad import GradientEvaluator, amplitude_loss_grad, fourier_loss_grad, l2_loss_grad, loss_and_grad
from sdflang.paramgrad import evaluate_param_grad

pytest.importorskip("scipy")

ROOT = Path(__file__).resolve().parent.parent
DATASET = ROOT / "examples" / "dataset"
BOX = "--box=-0.15,-0.15,-0.15,0.15,0.15,0.15"


def _fd(loss, f: np.ndarray, idx, h=1e-6) -> float:
    fp, fm = f.copy(), f.copy()
    fp[idx] += h
    fm[idx] -= h
    return (loss(fp) - loss(fm)) / (2 * h)


@pytest.mark.parametrize("shape", [(6, 5, 7), (8, 8, 8), (4, 6, 10)])
def test_loss_gradients_match_finite_differences(shape):
    rng = np.random.default_rng(sum(shape))
    t = rng.normal(size=shape)
    f = t + 0.3 * rng.normal(size=shape)
    cases = [("fourier", lambda x: F.fourier_loss(x[None], t, axes=(0, 1, 2))[0], fourier_loss_grad(f, t)),
             ("l2", lambda x: F.l2_loss(x[None], t)[0], l2_loss_grad(f, t))]
    for blur in (1.0, 2.0, 4.0):
        cases.append((f"blur {blur}", lambda x, b=blur: F.fourier_loss(x[None], t, axes=(0, 1, 2), blur=b)[0],
                      amplitude_loss_grad(f, t, blur)))
    for what, loss, (value, grad) in cases:
        assert value == pytest.approx(loss(f), rel=1e-12, abs=1e-12), what
        for _ in range(6):
            idx = tuple(int(rng.integers(n)) for n in shape)
            assert grad[idx] == pytest.approx(_fd(loss, f, idx), rel=1e-5, abs=1e-9), (what, idx)


def test_loss_and_grad_by_the_params(tmp_path, capsys):
    """The chain from the params through the field (its IR derivatives) to the loss, against
    finite differences of Problem.batch in the unit cube."""
    target = tmp_path / "g.npy"
    assert main(["sample", str(DATASET / "gyroid_5d.sdf"), "-o", str(target), "--size", "22", BOX]) == 0
    from sdflang import load

    program = load(DATASET / "gyroid_5d.sdf")
    # generic params: where a DFT coefficient of the field vanishes, |F| has a kink (and the
    # blurred losses, which are linear in |F| there, one too)
    space = F.make_space(program, None, {"eta": 73.3, "a": (6.5, 9.1, 14.2), "t": 1.03})
    problem = F.volume_problem(program, "gyroid_5d", space, F.load_volume(str(target)), "fourier", backend="numpy")
    u = space.u(space.base)
    for blur in (0.0, 2.0):
        problem.blur = blur
        value, grad = loss_and_grad(problem, u)
        assert value == pytest.approx(problem.batch([u])[0], rel=1e-9)
        for j in range(space.dim):
            e = np.zeros(space.dim)
            e[j] = 1e-6
            fd = (problem.batch([u + e])[0] - problem.batch([u - e])[0]) / 2e-6
            assert grad[j] == pytest.approx(fd, rel=1e-4, abs=1e-6), (blur, j)


@pytest.mark.parametrize("name, comps", [("porous_28d", [("T2", 4), ("eta", 0), ("T1", 0)]),
                                         ("gyroid_5d", [("a", 2), ("t", 0), ("a", 0)])])
def test_the_gradient_kernel_is_the_reference(name, comps):
    """The OpenCL P_param_grad kernel that lbfgs uses: the reference evaluator's values and
    derivatives (float64), for a subset of the components in an order of their own."""
    from sdflang import load

    program = load(DATASET / f"{name}.sdf")
    rng = np.random.default_rng(3)
    pts = rng.uniform(-0.15, 0.15, (4000, 3))
    values = {p.name: tuple(float(v) * 1.1 + 0.05 for v in program.param_values(None)[p.name]) for p in program.params}
    ev = GradientEvaluator(program, name, pts, comps)
    if ev.backend != "opencl":
        pytest.skip("no OpenCL device with double precision")
    f, d = ev(values)
    rf, rd = evaluate_param_grad(program, pts, name, values, comps=comps)
    assert d.shape == (len(pts), len(comps))
    assert np.allclose(f, rf, rtol=1e-9, atol=1e-12)
    assert np.allclose(d, rd, rtol=1e-9, atol=1e-9 * np.abs(rd).max())


def test_lbfgs_converges_and_is_reproducible(tmp_path, capsys):
    target = tmp_path / "g.npy"
    assert main(["sample", str(DATASET / "gyroid_3d.sdf"), "-o", str(target), "--size", "32", BOX]) == 0
    reps = []
    for run in range(2):
        out = tmp_path / f"fit{run}.json"
        rc = main(["fit", str(DATASET / "gyroid_3d.sdf"), "--target", str(target), "--method", "lbfgs", "--init",
                   "eta=300", "--init", "a=6", "--init", "t=0", "--max-evals", "3000", "--json", str(out),
                   "--render-size", "8x8", "--progress", "off"])
        assert rc == 0, capsys.readouterr().err
        reps.append(json.loads(out.read_text()))
    a, b = reps
    assert a["stopped"] == "converged" and a["gradient_evaluations"] > 0
    assert a["params"]["eta"] == pytest.approx(100.0, abs=1e-6) and a["params"]["t"] == pytest.approx(1.2, abs=1e-6)
    assert a["metrics"]["validation_error"] < 1e-8
    assert a["params"] == b["params"] and a["evaluations"] == b["evaluations"]


def test_lbfgs_final_stage_converges_superlinearly(tmp_path, capsys):
    """The final L-BFGS-B runs on the loss itself, not its logarithm: Gyroid [1D] at 64^3 (the bench's
    case) converges within 150 evaluations (on log10 of the Fourier loss it took 379: linear
    convergence, about 2 decades per iteration)."""
    target = tmp_path / "g.npy"
    assert main(["sample", str(DATASET / "gyroid_1d.sdf"), "-o", str(target), "--size", "64", BOX]) == 0
    out = tmp_path / "fit.json"
    rc = main(["fit", str(DATASET / "gyroid_1d.sdf"), "--target", str(target), "--method", "lbfgs", "--init",
               "eta=300", "--max-evals", "150", "--json", str(out), "--render-size", "8x8", "--progress", "off"])
    assert rc == 0, capsys.readouterr().err
    rep = json.loads(out.read_text())
    assert rep["stopped"] == "converged" and rep["best_loss"] <= -20, rep["stopped"]
    assert rep["params"]["eta"] == pytest.approx(100.0, abs=1e-7)


def test_lbfgs_refuses_what_has_no_gradient(tmp_path, capsys):
    vol = tmp_path / "s.npy"
    assert main(["sample", str(DATASET / "spheres_2d.sdf"), "-o", str(vol), "--size", "8", BOX]) == 0
    capsys.readouterr()
    assert main(["fit", str(DATASET / "spheres_2d.sdf"), "--target", str(vol), "--method", "lbfgs"]) == 1
    err = capsys.readouterr().err
    assert "may jump" in err and "Traceback" not in err
    png = tmp_path / "g.png"
    png.write_bytes(b"")
    assert main(["fit", str(DATASET / "gyroid_1d.sdf"), "--target", str(png), "--method", "lbfgs"]) == 1
    err = capsys.readouterr().err
    assert "lbfgs" in err and "image" in err and "Traceback" not in err
