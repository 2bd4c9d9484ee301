"""The runtime Lipschitz bound off the defaults (issue #22, item 4): the numpy model and the
generated code agree, tables keep what the analysis knows at the params (a radius below its
limit, a cloud whose extent rounds past its cell, the rescaling of g(eta x) / eta), and every
example's bound stays near the static analysis at the same params over its declared ranges.

Values are checked against what does not come from the code under test: the generated C,
OpenCL and GLSL (for the model), sampled difference quotients and known slopes (distance
fields: 1)."""

from __future__ import annotations

import ctypes
import math
from pathlib import Path

import numpy as np
import pytest
from conformance import CASES
from lipschitz_helpers import _check_pairs, _pairs
from test_backends import require
from test_bounds import ONE, _largest_slope, _random_values

import sdflang
from sdflang import bounds, chain
from sdflang.backends import Options, emit, runners
from sdflang.lipschitz import analyze

ROOT = Path(__file__).resolve().parent.parent
EXAMPLES = sorted(ROOT.glob("examples/**/*.sdf"))

# --- the model and the generated code ---------------------------------------------------------------

ROTATIONS = """import shapes;
param axis: vec3 = vec3(0.3, 0.5, 1.0) in [-1.0, 1.0];
param ang: float = 0.3 in [-3.2, 3.2];
sdf box_axis(p) = sd_box(rotate_axis(axis, ang) * p, vec3(0.5, 0.3, 0.2));
sdf box_x(p) = sd_box(rotate_x(ang) * p, vec3(0.5, 0.3, 0.2));
sdf ball_z(p) = length(rotate_z(ang) * p - vec3(0.2, 0.0, 0.0)) - 0.3;
"""


@pytest.mark.parametrize("backend", ["c", "opencl", "glsl"])
def test_a_rotation_by_a_param_angle_gets_the_same_bound_from_the_model_and_the_code(backend):
    """rotate_axis(axis, ang) * p: the rotation's entries have gradient 0 (params), times the
    point's infinite range; the code's products take 0 * inf as 0, and the model must too (it
    gave +inf at every angle where C, OpenCL and GLSL gave 3.19)."""
    require(backend)
    prog = sdflang.loads(ROTATIONS, path="<rotations>")
    for entry in ("box_axis", "box_x", "ball_z"):
        fn = bounds.build(prog, entry)
        for ang in (0.71, -1.3, 2.0, 3.0, 0.1):
            ref = fn(prog.param_values({"ang": ang}))
            got = float(runners.evaluate(backend, prog, ONE, entry, {"ang": ang}, function="lipschitz")[0])
            assert math.isfinite(ref), (entry, ang)
            assert ref * (1 - 1e-6) <= got <= ref * (1 + 1e-3), (entry, backend, ang, got, ref)
            # and it is a bound: the box and the ball are distance fields (slope 1)
            assert ref >= 1.0


def _conformance_programs():
    out = [(str(p.relative_to(ROOT)), sdflang.load(p)) for p in sorted((ROOT / "spec/conformance/programs").glob("*.sdf"))]
    seen = set()
    for case in CASES:
        if case.source not in seen:
            seen.add(case.source)
            out.append((f"case:{case.name}", sdflang.loads(case.source, path=f"<{case.name}>")))
    return out


def _perturbed_values(prog, rng):
    """In-range values for ranged params; unranged ones near their defaults (the interval code
    runs at any values)."""
    out = {}
    for q in prog.params:
        if q.lo is None:
            out[q.name] = [float(np.float32(d * rng.uniform(0.5, 1.5))) for d in q.default]
        else:
            out[q.name] = [float(np.float32(rng.uniform(lo, hi))) for lo, hi in zip(q.lo, q.hi)]
    return {k: v[0] if len(v) == 1 else v for k, v in out.items()}


def test_the_model_agrees_with_the_generated_code_on_every_conformance_program():
    """Every entry of the conformance programs (spec/conformance/programs, tests/conformance.py)
    that gets interval code, with the rotations above: C (one library for all) against the float64
    model at three random settings each, to 1e-3 and never below it."""
    require("c")
    items = [(name, prog, e.name) for name, prog in _conformance_programs() + [("<rotations>", sdflang.loads(ROTATIONS))]
             if prog.params for e in prog.entries if bounds.runtime_plan(prog, e.name) is not None]
    assert len(items) >= 25
    source = "".join(runners._c_wrapper(emit(prog, entry, Options("c", prefix=f"t{i}")), f"t{i}", False, f"lip_t{i}",
                                        "lipschitz") for i, (_, prog, entry) in enumerate(items))
    lib = runners.compile_c_source(source, ("-std=c99", "-O0", "-fPIC", "-shared"))  # (the O1 build: 25 s)
    rng = np.random.default_rng(22)
    for i, (name, prog, entry) in enumerate(items):
        fn = bounds.build(prog, entry)
        for _ in range(3):
            values = prog.param_values(_perturbed_values(prog, rng))
            ref = fn(values)
            out = np.empty(1, np.float32)
            struct = runners.flat_params(prog, values, np.float32)
            call = getattr(lib, f"lip_t{i}")
            call.argtypes = [ctypes.c_void_p, ctypes.c_void_p, ctypes.c_long, ctypes.c_void_p]
            call(ONE.astype(np.float32).ctypes.data, out.ctypes.data, 1, struct.ctypes.data)
            got = float(out[0])
            if math.isinf(ref):
                assert math.isinf(got), (name, entry, values, got)
            else:
                assert ref * (1 - 1e-6) <= got <= ref * (1 + 1e-3), (name, entry, values, got, ref)


# --- what the table keeps --------------------------------------------------------------------------

def test_a_radius_below_its_limit_keeps_the_bound_over_its_whole_range():
    """A ball of radius rr at each cell's centre stays in its cell for rr <= 0.5: bound 1 there
    (a distance), none above. The table was one unbounded leaf for the range [0, 0.6] (a split
    whose other half is still unbounded did not count as progress): 1 at the default only."""
    src = ("param rr: float = 0.2 in [0.0, 0.6];\n"
           "sdf f(p) { let x = p * 4.0; (min c in cells2(x) { length(c.cell + 0.5 - x) - rr }) / 4.0 }\n")
    prog = sdflang.loads(src, path="<rr>")
    fn = bounds.build(prog)
    for rr in (0.0, 0.05, 0.3, 0.45, 0.49, 0.5):
        L = fn({"rr": (rr,)})
        assert 1.0 <= L <= 1.0 + 1e-6, (rr, L)
        assert _largest_slope(prog, None, {"rr": rr}, np.random.default_rng(1)) <= L
    for rr in (0.51, 0.55, 0.6):
        assert fn({"rr": (rr,)}) == math.inf
        assert analyze(prog, params={"rr": rr}).lipschitz is None  # the particles leave their cells


def test_a_cloud_whose_extent_rounds_past_its_cell_keeps_its_bound():
    """Centre c.cell + 0.5 + (0.5 - r) (2 u - 1), radius r: the extent's low end 0.5 - (0.5 - r) - r
    is 0 exactly, -2.8e-17 in floating point for some r; the containment check allows 1e-12 of a
    cell (spec/lipschitz.md). The field is a distance: slope 1."""
    src = ("param r: float = 0.3 in [0.05, 0.5];\n"
           "sdf f(p) { let x = p * 3.0; (min c in cells2(x) "
           "{ length(c.cell + 0.5 + (0.5 - r) * (2.0 * c.rand3(0) - 1.0) - x) - r }) / 3.0 }\n")
    prog = sdflang.loads(src, path="<cloud>")
    rng = np.random.default_rng(3)
    for r in (0.05, 0.1, 0.2, 0.5):
        b = analyze(prog, params={"r": r})
        assert b.lipschitz is not None and b.lipschitz <= 1.0 + 1e-6, (r, b.reason)
        _check_pairs(prog, None, b.lipschitz, *_pairs(rng, 300), params={"r": r})
    assert analyze(prog, over_ranges=True).lipschitz <= 1.0 + 1e-6
    assert bounds.build(prog)({"r": (0.1,)}) <= 1.0 + 1e-6


def test_spheres_2d_keeps_its_bound_for_every_eta():
    """(min_c |c - eta x| - r) / eta is a distance for every eta > 0 and r: slope 1, which the
    rescaled analysis (p' = eta p) keeps over any box of eta, where intervals gave eta_hi / eta_lo
    (1.587 at every value but the defaults, 1.07-1.15 with 64 leaves)."""
    prog = sdflang.load(ROOT / "examples/dataset/spheres_2d.sdf")
    fn = bounds.build(prog)
    rng = np.random.default_rng(4)
    for _ in range(8):
        params = _random_values(prog, rng)
        L = fn(prog.param_values(params))
        assert 1.0 <= L <= 1.0 + 1e-6, (params, L)
    assert fn({"eta": (1.0,), "r": (0.5,)}) <= 1.0 + 1e-6 and fn({"eta": (500.0,), "r": (0.0,)}) <= 1.0 + 1e-6


RESCALED = """import shapes;
import tpms;
import warps;
param s: float = 3.0 in [0.5, 40.0];
param t: float = -1.5 in [-4.0, -0.25];
param k: float = 0.4 in [0.0, 0.9];
sdf twisted(p) = (min c in cells2(rotate_field_z_linear(clamp_box(p, vec3(1.0)), 0.3, k) * s) {
    length(c.cell + 0.5 - rotate_field_z_linear(clamp_box(p, vec3(1.0)), 0.3, k) * s) - 0.3 }) / s;
sdf negative(p) = sd_sphere(p * t, 0.5) / t;
sdf split(p) = max(sd_box(p, vec3(0.5)), abs(gyroid(p * s)) / s - 0.1 * k);
sdf rotated(p) = (min c in cells2(rotate_y(0.4) * p * s) where c.cell.y < 2.0 {
    length(c.cell + 0.5 - rotate_y(0.4) * p * s) - 0.25 } else 1.0) * (2.0 / s);
sdf warped(p) = sd_sphere((p + vec3(sin(p.y * 3.0), 0.0, 0.0) * k) * s, 1.0) / s;
"""


@pytest.mark.parametrize("entry", ["twisted", "negative", "split", "rotated", "warped"])
def test_rescaled_bounds_hold_at_random_params(entry):
    """The change of variables p' = s p (linear forms, a composition h(s Y(p)) through a warp Y,
    a negative scale, a min/max split, a clamped reduction with a filter): the runtime bound is at
    least every sampled difference quotient, at random params over the ranges."""
    prog = sdflang.loads(RESCALED, path="<rescaled>")
    fn = bounds.build(prog, entry)
    assert fn.table is not None and bounds.rescale.rescaled(prog, entry) is not None
    rng = np.random.default_rng(5)
    for _ in range(4):
        params = _random_values(prog, rng)
        L = fn(prog.param_values(params))
        assert math.isfinite(L)
        assert _largest_slope(prog, entry, params, rng) <= L * (1 + 1e-6), (params, L)
        _check_pairs(prog, entry, L, *_pairs(rng, 300), params=params)


def test_a_warp_affine_in_a_param_gets_tables_of_its_factors():
    """noise_pile looks its lattice up at (R p + level control(p) N(p)) cells: the bound is
    |h| (|J_A| + level |J_B|), |J_A| = |R| and |J_B| growing with freq alone, each a table over
    what it reads, multiplied in the code (one table over the four components gave 4.1x the
    static bound near level = 0, where the slope is 1)."""
    prog = sdflang.load(ROOT / "examples/figures/noise_pile.sdf")
    fn = bounds.build(prog, "noise_pile")
    assert isinstance(fn.table, chain.TableChain) and fn.table.thetas == (("level", 0),) and fn.table.jac is None
    assert [d for d, _ in fn.table.b[0].dims] == ["freq"]
    rng = np.random.default_rng(8)
    for params in ({"cells": 7.0, "r": 0.3, "level": 0.0, "freq": 12.0}, {"cells": 2.0, "r": 0.2, "level": 0.3, "freq": 2.0}):
        L = fn(prog.param_values(params))
        assert _largest_slope(prog, "noise_pile", params, rng) <= L <= 1.5 * bounds.at_point(prog, "noise_pile", prog.param_values(params))
    assert fn(prog.param_values({"level": 0.0, "cells": 7.0})) <= 1.0 + 1e-4  # a distance when undeformed
    assert fn(prog.param_values({"cells": 13.0})) == math.inf and fn(prog.param_values({"level": 0.4})) == math.inf


def test_a_warp_of_interval_code_ops_gets_its_jacobian_bound_at_the_params():
    """The multiphase clouds look their cells up at q A D(q), q the clamped point: the bound is
    |h| |J_Y|, h's a table (a distance: 1), |J_Y| the warp's interval gradient at the param values
    with the spectral-norm bound of its magnitudes (chain.spectral_bound), near the static analysis
    at the same params, which does the same with the params as points (the sum of norms of the 9
    terms of A's entries, each from a table, gave up to 7.1x of it)."""
    prog = sdflang.load(ROOT / "examples/figures/multiphase.sdf")
    rng = np.random.default_rng(9)
    for entry in ("multiphase", "multiphase_ice"):
        fn = bounds.build(prog, entry)
        assert isinstance(fn.table, chain.TableChain) and fn.table.jac is not None and fn.plan is None
        assert fn.table.floor >= 1.0  # the box's bound, a distance
        for _ in range(3):
            params = _random_values(prog, rng)
            L = fn(prog.param_values(params))
            assert _largest_slope(prog, entry, params, rng) <= L <= 1.1 * bounds.at_point(prog, entry, prog.param_values(params))



@pytest.mark.parametrize("backend", ["c", "opencl"])
def test_the_jacobian_code_of_a_clamped_warp_builds_and_agrees_in_double(backend):
    """The clamp of the multiphase warp's point takes min and max with the point's infinite range:
    OpenCL's INFINITY is a float, and fmax(INFINITY, -1.0) did not build in double."""
    require(backend)
    prog = sdflang.load(ROOT / "examples/figures/multiphase.sdf")
    fn = bounds.build(prog, "multiphase")
    params = _random_values(prog, np.random.default_rng(12))
    ref = fn(prog.param_values(params))
    got = float(runners.evaluate(backend, prog, ONE, "multiphase", params, double=True, function="lipschitz")[0])
    assert math.isfinite(ref) and ref * (1 - 1e-9) <= got <= ref * (1 + 1e-4), (got, ref)  # (the chain: 2e-5 against 1e-5)


WAVY = """param k: vec3 = vec3(0.4, 0.2, 0.1) in [-0.9, 0.9];
param s: float = 3.0 in [0.5, 8.0];
fn wave(p: vec3, k: vec3) -> vec3 = p + k * vec3(sin(3.0 * p.y), cos(2.0 * p.z) * sin(p.x), sin(2.0 * p.x + p.y));
sdf wavy(p) = (min c in cells2(wave(p, k) * s) { length(c.cell + 0.5 - wave(p, k) * s) - 0.3 }) / s;
"""


@pytest.mark.parametrize("backend", ["c", "opencl", "glsl"])
def test_the_code_of_a_warps_jacobian_agrees_with_the_model_over_its_angle_boxes(backend):
    """A cell reduction (no interval code for the entry) looked up through a warp of sines of the
    unclamped point: the Jacobian's code loops over 6^4 boxes of its 4 angles, with the spectral
    bound in each. C, OpenCL and GLSL agree with the model to 1e-3 and never fall below it, and the
    model is at least the sampled slopes."""
    require(backend)
    prog = sdflang.loads(WAVY, path="<wavy>")
    fn = bounds.build(prog, "wavy")
    assert isinstance(fn.table, chain.TableChain) and len(fn.table.jac.angles) == 4 and fn.plan is None
    rng = np.random.default_rng(10)
    for _ in range(3):
        params = _random_values(prog, rng)
        ref = fn(prog.param_values(params))
        got = float(runners.evaluate(backend, prog, ONE, "wavy", params, function="lipschitz")[0])
        assert math.isfinite(ref) and ref * (1 - 1e-6) <= got <= ref * (1 + 1e-3), (params, got, ref)
        if backend == "c":
            assert _largest_slope(prog, "wavy", params, rng) <= ref


def test_the_spectral_bound_is_at_least_the_largest_singular_value_and_near_it():
    """chain.spectral_bound against numpy's SVD on nonnegative matrices of 1 to 3 rows (uniform,
    spread over orders of magnitude, of rank 1, with zero entries): never below the norm, at most
    0.5% above it; 0 for the zero matrix, +inf with an infinite or NaN entry."""
    rng = np.random.default_rng(11)
    mats = []
    for _ in range(400):
        rows = int(rng.integers(1, 4))
        mats += [rng.uniform(0, 1, (rows, 3)), np.exp(rng.normal(0, 3, (rows, 3))),
                 np.outer(rng.uniform(0, 1, rows), rng.uniform(0, 1, 3)),
                 rng.uniform(0, 1, (rows, 3)) * (rng.uniform(size=(rows, 3)) < 0.4)]
    for M in mats:
        got = float(chain.spectral_bound([[np.array([x]) for x in r] for r in M])[0])
        norm = float(np.linalg.svd(M, compute_uv=False)[0])
        assert norm * (1 - 1e-12) <= got <= norm * 1.005 + 1e-300, (M, got, norm)
    assert chain.spectral_bound([[np.zeros(1)] * 3] * 3)[0] == 0.0
    for bad in (np.inf, np.nan):
        assert chain.spectral_bound([[np.array([1.0]), np.array([bad]), np.zeros(1)]])[0] == np.inf


# --- every example over its ranges ----------------------------------------------------------------

# runtime bound / static bound at the same params, at most 1.5 (spec/lipschitz.md, "The bound in
# the generated code"; the largest of 40 random settings: multiscale_particles 1.22, ice_bubbles
# 1.27, noise_pile 1.14; of 100, the multiphase entries 1.05)
SETTINGS = 3


@pytest.mark.parametrize("path", EXAMPLES, ids=lambda p: str(p.relative_to(ROOT / "examples")))
def test_every_example_is_near_its_static_bound_over_its_ranges(path):
    prog = sdflang.load(path)
    rng = np.random.default_rng(6)
    for e in prog.entries:
        fn = bounds.build(prog, e.name)
        for _ in range(SETTINGS):
            values = prog.param_values(_random_values(prog, rng))
            static = bounds.at_point(prog, e.name, values)
            L = fn(values)
            if not math.isfinite(static):
                continue
            assert math.isfinite(L), (e.name, values)
            assert L <= 1.5 * static, (e.name, values, L, static)


def test_deep_programs_do_not_hit_the_recursion_limit():
    """The rescaling walks the graph in id order and peels in a loop: a 1500-term sum of constants
    and 1500 nested unions (deeper than Python's stack) are ordinary programs."""
    src = "param s: float = 2.0 in [1.0, 3.0];\nsdf a(p) = length(p * s) / s" + " + 0.001" * 1500 + " - 1.0;\n"
    prog = sdflang.loads(src, path="<long>")
    assert bounds.build(prog)({"s": (1.5,)}) <= 1.0 + 1e-6  # a distance: slope 1 for every s
    lines = ["let d0 = length(p * s) / s - 1.0;"]
    lines += [f"let d{i + 1} = min(d{i}, length(p * s - vec3({i}.0, 0.0, 0.0)) / s - 0.5);" for i in range(1500)]
    prog = sdflang.loads("param s: float = 2.0 in [1.0, 3.0];\nsdf f(p) {\n" + "\n".join(lines) + "\nd1500\n}")
    assert bounds.rescale.rescaled(prog) is not None
