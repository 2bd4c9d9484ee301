"""P_box (backends/box.py, spec/abi.md "The box bound"): over random boxes of every example whose
entry has it, at the defaults and at random in-range params, the values of the reference evaluator
(float64) at points sampled in the box stay within [fmin, fmax] and its slopes (central differences,
and difference quotients of pairs of points) never exceed Lmax, in C, OpenCL, GLSL and WGSL; as the box
shrinks, Lmax tends to the slope at its centre."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
from sizes import FULL, size

import sdflang
from sdflang.backends.box import box_supported, forward_only
from sdflang.backends.emitter import Options, emit
from sdflang.backends.runner_box import BOX_BACKENDS, run_box

ROOT = Path(__file__).resolve().parent.parent
_ALL = [(p, e.name) for p in sorted(ROOT.glob("examples/**/*.sdf")) for e in sdflang.load(p).entries]
_PROGRAMS: dict = {}


def _program(path):
    if path not in _PROGRAMS:
        _PROGRAMS[path] = sdflang.load(path)
    return _PROGRAMS[path]


BOXED = [(p, e) for p, e in _ALL if box_supported(_program(p).graph, _program(p).entry(e).root)]
IDS = [f"{p.stem}:{e}" for p, e in BOXED]


def _cells(path, entry) -> bool:
    """Whether the entry has cell reductions (not forward rules alone)."""
    prog = _program(path)
    return not forward_only(prog.graph, prog.entry(entry).root)


# make test runs the cell-reduction entries' OpenCL, GLSL and WGSL on three of them (each takes
# seconds to compile), C on all; make test-full everything
_SHADER_CELLS = {"spheres_2d", "multiscale_particles", "noise_pile"}
CASES = [pytest.param(p, e, bk, id=f"{p.stem}:{e}-{bk}") for p, e in BOXED for bk in BOX_BACKENDS
         if FULL or bk == "c" or not _cells(p, e) or e in _SHADER_CELLS]


def test_every_example_has_a_box_bound():
    """Every example's entries (cell reductions, where conditions and all) get P_box; an op without
    a box rule (smin here) leaves it out of the file."""
    assert len(BOXED) == len(_ALL)
    assert {"spheres_2d", "rock_pile", "multiscale_particles", "noise_pile", "gyroid_1d"} <= {e for _, e in BOXED}
    assert "spheres_2d_box(" in emit(_program(ROOT / "examples/dataset/spheres_2d.sdf"), None, Options("c"))
    prog = sdflang.loads("sdf s(p) = smin(length(p) - 1.0, p.y, 0.2);")
    assert not box_supported(prog.graph, prog.entry().root)
    assert "s_box(" not in emit(prog, None, Options("c"))


def _values(prog, rng, default: bool) -> dict:
    out = {}
    for q in prog.params:
        if default or q.lo is None:
            out[q.name] = tuple(float(np.float32(d)) for d in q.default)
        else:
            out[q.name] = tuple(float(np.float32(rng.uniform(lo, hi))) for lo, hi in zip(q.lo, q.hi))
    return out


def _boxes(rng, n: int, scale: float = 1.0) -> np.ndarray:
    centre = rng.uniform(-3.0, 3.0, (n, 3)) * min(1.0, 3 * scale)
    half = np.exp(rng.uniform(np.log(1e-3), np.log(1.5), (n, 3))) * scale
    return np.concatenate([centre - half, centre + half], axis=1).astype(np.float32).astype(np.float64)


def _grad(prog, entry, pts, params, h=1e-6):
    g = []
    for axis in range(3):
        d = np.zeros(3)
        d[axis] = h
        g.append((prog.evaluate(pts + d, entry=entry, params=params, double=True)
                  - prog.evaluate(pts - d, entry=entry, params=params, double=True)) / (2 * h))
    return np.sqrt(sum(x * x for x in g))


@pytest.mark.parametrize("path,entry,backend", CASES)
def test_box_bound_encloses_values_and_slopes(path, entry, backend):
    """Cell-reduction entries take boxes a tenth the size (a box over more than MAX_CELLS cells of a
    reduction gets the whole line), and most of them must get a finite bound."""
    prog = _program(path)
    rng = np.random.default_rng(11)
    nboxes, npts = size(40, 8), size(100_000, 2000)
    cells = _cells(path, entry)
    for default in (True, False):
        values = _values(prog, rng, default)
        boxes = _boxes(rng, nboxes, 0.1 if cells else 1.0)
        out = run_box(backend, prog, entry, boxes, values).astype(np.float64)
        assert np.all(out[:, 0] <= out[:, 1]) and np.all(out[:, 2] >= 0.0)
        assert np.mean(np.isfinite(out[:, 2])) >= 0.5
        # every box's points in one evaluation (the reference evaluator's cost is per call)
        pts = np.concatenate([rng.uniform(b[:3], b[3:], (npts, 3)) for b in boxes])
        inner = np.concatenate([p[:200].clip(b[:3] + 2e-6, b[3:] - 2e-6) for p, b in zip(np.split(pts, nboxes), boxes)])
        fs = np.split(prog.evaluate(pts, entry=entry, params=values, double=True), nboxes)
        slopes = np.split(_grad(prog, entry, inner, values), nboxes)
        for b, (fmin, fmax, L), p, f, slope in zip(boxes, out, np.split(pts, nboxes), fs, slopes):
            assert f.min() >= fmin and f.max() <= fmax, (b, fmin, fmax, f.min(), f.max())
            assert np.all(slope <= L * (1 + 1e-6) + 1e-6), (b, L)
            a, c = p[: npts // 2], p[npts // 2: 2 * (npts // 2)]
            dist = np.linalg.norm(a - c, axis=1)
            quot = np.abs(f[: npts // 2] - f[npts // 2: 2 * (npts // 2)]) / dist
            assert np.all(quot <= L * (1 + 1e-9) + 1e-12 / dist.min()), (b, L, quot.max())


@pytest.mark.parametrize("path,entry", BOXED, ids=IDS)
def test_box_bound_tends_to_the_local_slope(path, entry):
    """Over cubes of half-width r around random centres (P_box in double), Lmax - |grad f(centre)|
    (relative to max(|grad f|, 1)) shrinks with r, linearly: at r = 1e-5 under 0.25 for every
    example (spec/lipschitz.md gives the measured figures)."""
    prog = _program(path)
    rng = np.random.default_rng(5)
    values = _values(prog, rng, True)
    centres = rng.uniform(-3.0, 3.0, (size(200, 50), 3))
    slope = _grad(prog, entry, centres, values)
    excess = []
    for r in (1e-4, 1e-5):
        boxes = np.concatenate([centres - r, centres + r], axis=1)
        L = run_box("c", prog, entry, boxes, values, double=True)[:, 2]
        assert np.all(L >= slope * (1 - 1e-6) - 1e-6)
        excess.append(np.max((L - slope) / np.maximum(slope, 1.0)))
    assert excess[1] <= 0.25 and excess[1] <= excess[0] / 3 + 1e-6, excess


@pytest.mark.parametrize("path,entry", [(p, e) for p, e in BOXED if not _cells(p, e)],
                         ids=[i for (p, e), i in zip(BOXED, IDS) if not _cells(p, e)])
def test_the_numpy_model_runs_the_codes_rules(path, entry):
    """lipschitz.point_box_bound (the same domain's rules over numpy, in float64, not rounded
    outward) against the generated P_box in double: the code encloses the model's interval and
    bound, and they differ by rounding alone."""
    from sdflang.lipschitz import point_box_bound

    prog = _program(path)
    rng = np.random.default_rng(2)
    for default in (True, False):
        values = _values(prog, rng, default)
        centre, half = rng.uniform(-3, 3, (300, 3)), np.exp(rng.uniform(-7, 0.4, (300, 3)))
        lo, hi = centre - half, centre + half
        model = np.stack(point_box_bound(prog.graph, prog.entry(entry).root, lo, hi, values), axis=1)
        code = run_box("c", prog, entry, np.concatenate([lo, hi], axis=1), values, double=True)
        assert np.all(code[:, 0] <= model[:, 0]) and np.all(code[:, 1] >= model[:, 1])
        assert np.all(code[:, 2] >= model[:, 2] * (1 - 1e-12))
        fin = np.isfinite(model)
        assert np.array_equal(fin, np.isfinite(code))
        assert np.all(np.abs(code - model)[fin] <= 1e-6 * (np.abs(model[fin]) + 1.0))


def test_box_bound_of_random_programs():
    """Random programs (tests/program_gen.py: every type, cell reductions, where conditions, stdlib
    imports): in C, over boxes of every entry that has P_box, the finite values of the reference
    evaluator stay within [fmin, fmax] and an infinite one has an infinite end; where the static
    analysis proves the entry Lipschitz (so continuous), difference quotients stay within Lmax."""
    from program_gen import seeded_programs

    from sdflang.lipschitz import analyze

    rng = np.random.default_rng(3)
    checked = finite = 0
    for gp in seeded_programs(size(60, 16), 23):
        prog = sdflang.loads(gp.text)
        values = _values(prog, rng, True)
        for e in prog.entries:
            if not box_supported(prog.graph, e.root):
                continue
            boxes = _boxes(rng, 4, 0.2)
            out = run_box("c", prog, e.name, boxes, values).astype(np.float64)
            L_static = analyze(prog, e.name).lipschitz
            for b, (fmin, fmax, L) in zip(boxes, out):
                pts = rng.uniform(b[:3], b[3:], (1000, 3))
                f = prog.evaluate(pts, entry=e.name, params=values, double=True)
                ok = np.isfinite(f)
                assert np.all(f[ok] >= fmin) and np.all(f[ok] <= fmax), (gp.text, e.name, b, fmin, fmax)
                assert not np.any(f == np.inf) or fmax == np.inf
                assert not np.any(f == -np.inf) or fmin == -np.inf
                checked += 1
                if not (L_static is not None and np.isfinite(L_static) and np.isfinite(L) and ok.all()):
                    continue
                finite += 1
                a, c = pts[:500], pts[500:]
                dist = np.linalg.norm(a - c, axis=1)
                quot = np.abs(f[:500] - f[500:]) / dist
                assert np.all(quot <= L * (1 + 1e-6) + 1e-6 / dist.min()), (gp.text, e.name, b, L, quot.max())
    assert checked >= size(200, 50) and finite >= checked // 4, (checked, finite)


def test_a_box_over_many_cells_takes_one_symbolic_cell():
    """spheres_2d (30 cells per unit): a box 0.01 wide loops over its few cells, one 1.0 wide (30^3
    cells, over MAX_CELLS) takes the body once over every cell's range; both enclose the values (the
    distance to the nearest grain centre, less r, over eta: within [-r, sqrt(3)] / eta here) and the
    slope (1), the wide box's range the looser."""
    from sdflang.backends.box_walk import MAX_CELLS

    prog = _program(ROOT / "examples/dataset/spheres_2d.sdf")
    values = _values(prog, None, True)
    eta, r = values["eta"][0], values["r"][0]
    assert (30 * 1.0) ** 3 > MAX_CELLS >= 8
    boxes = np.array([[0.1, 0.2, 0.3, 0.11, 0.21, 0.31], [-0.5, -0.5, -0.5, 0.5, 0.5, 0.5]])
    out = run_box("c", prog, None, boxes, values, double=True)
    rng = np.random.default_rng(4)
    for b, (fmin, fmax, L) in zip(boxes, out):
        f = prog.evaluate(rng.uniform(b[:3], b[3:], (20_000, 3)), params=values, double=True)
        assert fmin <= f.min() and f.max() <= fmax and 1.0 <= L < 2.0
        assert -r / eta * 1.001 <= fmin and fmax <= 2.0 / eta
    assert out[1, 1] - out[1, 0] > 2 * (out[0, 1] - out[0, 0])
