"""Derivatives of an entry with respect to its params (issue #28, part 2): the IR's forward mode
(sdflang/paramgrad.py) against central finite differences of the reference evaluator, on every
example entry, and the jumps it reports.

Where a param moves a cell's coordinates, a hash or a comparison, the field jumps: a finite
difference that straddles a jump is meaningless, so a point counts only where the differences
at two step sizes agree (the field is smooth there at that scale); at those points the
derivative must match, and points that disagree may only exist for params reported as jumping.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

import sdflang
from sdflang.cli import main
from sdflang.paramgrad import evaluate_param_grad, jumps, param_graph

ROOT = Path(__file__).resolve().parent.parent
FILES = sorted(p for p in (ROOT / "examples").rglob("*.sdf") if "embed" not in p.parts)


def _entries():
    out = []
    for f in FILES:
        prog = sdflang.load(f)
        if prog.params:
            out += [(f, e.name) for e in prog.entries]
    return out


ENTRIES = _entries()


def _params_inside(prog, rng) -> dict:
    """Every param near its default, moved by up to 2% of its range and kept 1% inside it (a
    default on a kink of the field in the param, as mesoscale_texture's size = 0.3 in
    min(size, 0.3), has no derivative)."""
    out = {}
    for p in prog.params:
        x = np.array(p.default, dtype=np.float64)
        if p.lo is not None:
            lo, hi = np.broadcast_to(p.lo, x.shape), np.broadcast_to(p.hi, x.shape)
            x = np.clip(x + 0.02 * (hi - lo) * rng.uniform(-1, 1, x.shape), lo + 0.01 * (hi - lo), hi - 0.01 * (hi - lo))
        out[p.name] = x
    return out


@pytest.mark.parametrize("path, entry", ENTRIES, ids=[f"{p.stem}:{e}" for p, e in ENTRIES])
def test_derivatives_match_finite_differences(path, entry):
    prog = sdflang.load(path)
    rng = np.random.default_rng(11)
    pts = rng.uniform(-0.6, 0.6, (256, 3))
    base = _params_inside(prog, rng)
    values, grads = evaluate_param_grad(prog, pts, entry, base)
    assert np.array_equal(values, prog.evaluate(pts, entry, base, double=True))
    comps = [(p.name, i) for p in prog.params for i in range(p.type.size)]
    jumping = {name for name, where in jumps(prog, entry).items() if where}
    smooth_total = 0
    for k, (name, i) in enumerate(comps):
        x = base[name]
        h = 2e-6 * max(1.0, abs(x[i]))

        def at(dx, x=x, i=i, name=name):
            y = x.copy()
            y[i] += dx
            return prog.evaluate(pts, entry, {**base, name: y}, double=True)

        f0, fp, fm, fp4, fm4 = values, at(h), at(-h), at(h / 4), at(-h / 4)
        central = (fp4 - fm4) / (h / 2)
        scale = 1.0 + np.abs(central)
        # smooth at this scale: the one-sided differences part by h f'' (a quarter at h / 4), where a
        # kink parts them by its jump in slope at every step and a jump by more; the central ones agree
        split, split4 = np.abs(fp - 2 * f0 + fm) / h, np.abs(fp4 - 2 * f0 + fm4) / (h / 4)
        smooth = (split4 <= 0.5 * split + 1e-6 * scale) & (np.abs((fp - fm) / (2 * h) - central) <= 1e-5 * scale)
        smooth_total += int(smooth.sum())
        err = np.abs(grads[:, k] - central) / scale
        assert np.all(err[smooth] <= 2e-5), (name, i, float(err[smooth].max()))
        if name not in jumping:
            assert smooth.mean() >= 0.95, (name, i, int((~smooth).sum()))
    assert smooth_total >= 0.8 * len(comps) * len(pts)


def test_jumps_are_reported_where_the_field_jumps():
    spheres = sdflang.load(ROOT / "examples" / "dataset" / "spheres_2d.sdf")
    j = jumps(spheres)
    assert j["eta"] and not j["r"]          # eta moves the cells (and their hashes); r only radii
    assert {what for what, _ in j["eta"]} >= {"floor"}
    assert not any(jumps(sdflang.load(ROOT / "examples" / "dataset" / "porous_28d.sdf")).values())


def test_reductions_are_differentiated_through_the_selected_cell():
    """min over cells3 of |c + 0.5 - p| - r (cells with an even x only), clamped to the reach and
    to the fallback 2r (spec/language.md): d/dr is -1 where a cell's value is the minimum, 0 where
    the reach is, 2 where the fallback is; computed here over the 27 cells by brute force. The sum
    of s p.x over the 27 cells has d/ds = 27 p.x."""
    prog = sdflang.loads("""
param r: float = 0.2 in [0.0, 0.5];
param s: float = 1.5 in [0.0, 3.0];
sdf nearest(p) = min c in cells3(p) where c.ix % 2 == 0 { length(c.cell + 0.5 - p) - r } else 2.0 * r;
sdf total(p) = sum c in cells3(p) { s * p.x };
""")
    pts = np.random.default_rng(2).uniform(-3, 3, (2000, 3))
    v, g = evaluate_param_grad(prog, pts, "nearest")
    base = np.floor(pts)
    offs = np.array([(i, j, k) for k in (-1, 0, 1) for j in (-1, 0, 1) for i in (-1, 0, 1)], dtype=np.float64)
    cells = base[:, None, :] + offs[None]
    d = np.linalg.norm(cells + 0.5 - pts[:, None, :], axis=2) - 0.2
    d[(cells[:, :, 0] % 2) != 0] = np.inf
    best = d.min(axis=1)
    frac = pts - base
    reach = np.minimum(frac + 1, 2 - frac).min(axis=1)
    expected = np.select([(best < reach) & (best < 0.4), reach < 0.4], [-1.0, 0.0], 2.0)
    assert np.allclose(v, np.minimum(np.minimum(best, reach), 0.4), atol=1e-12)
    assert np.array_equal(g[:, 0], expected) and np.all(g[:, 1] == 0.0)
    assert {-1.0, 2.0} <= set(np.unique(g[:, 0]))
    v, g = evaluate_param_grad(prog, pts, "total")
    assert np.allclose(g[:, 1], 27 * pts[:, 0], rtol=1e-12) and np.all(g[:, 0] == 0.0)


def test_the_graph_is_a_copy():
    prog = sdflang.load(ROOT / "examples" / "dataset" / "gyroid_3d.sdf")
    n = len(prog.graph)
    pg = param_graph(prog)
    assert len(prog.graph) == n and len(pg.graph) > n
    assert pg.comps == [("eta", 0), ("a", 0), ("t", 0)]


def test_sdfc_eval_param_grad(tmp_path, capsys):
    prog = ROOT / "examples" / "dataset" / "gyroid_5d.sdf"
    pts = np.random.default_rng(4).uniform(-0.1, 0.1, (50, 3))
    np.save(tmp_path / "p.npy", pts)
    out = tmp_path / "g.npy"
    assert main(["eval", str(prog), "--points", str(tmp_path / "p.npy"), "-o", str(out), "--function",
                 "param-grad", "--double", "--set", "t=0.7"]) == 0
    got = np.load(out)
    assert got.shape == (50, 6) and got.dtype == np.float64
    p = sdflang.load(prog)
    h = 1e-6
    for k, (name, i) in enumerate([("eta", 0), ("a", 0), ("a", 1), ("a", 2), ("t", 0)]):
        x = np.array(p.param_values({"t": 0.7})[name])
        xp, xm = x.copy(), x.copy()
        xp[i] += h
        xm[i] -= h
        fd = (p.evaluate(pts, params={"t": 0.7, name: xp}, double=True)
              - p.evaluate(pts, params={"t": 0.7, name: xm}, double=True)) / (2 * h)
        assert np.allclose(got[:, 1 + k], fd, rtol=1e-6, atol=1e-6)
    assert np.array_equal(got[:, 0], p.evaluate(pts, params={"t": 0.7}, double=True))
    capsys.readouterr()
    assert main(["eval", str(prog), "--points", str(tmp_path / "p.npy"), "-o", str(out), "--function",
                 "param-grad", "--backend", "c"]) == 1
    assert "param-grad" in capsys.readouterr().err
