"""stdlib/multiphase.sdf (seed Sec. 1.3, eq. 4-5), examples/figures/multiphase.sdf (Fig. 2) and
examples/figures/mesoscale_texture.sdf (Sec. 1.4, eq. 6-8, Fig. 3): every function and entry against
an independent numpy implementation of the equations, the row-vector convention p' = p T, the
analytic Jacobian of p T(p) against the compiled field's gradient, the static bound against the
sampled gradient norm (soundness; the ratio documents the tightness), what `sdfc check --json`
reports over all space, the phases the figure shows, and both figures compiled to every target."""

from __future__ import annotations

import json
import math
from pathlib import Path

import numpy as np
import pytest
from conformance import brute_force_spheres, np_hash3, np_reach, np_rnd, reduce_ref
from lipschitz_helpers import _check_pairs, _pairs
from test_warps import _grad_norms, _largest_slope

import sdflang
from sdflang.cli import main
from sdflang.lipschitz import analyze

ROOT = Path(__file__).resolve().parent.parent
WRAPPER = ROOT / "spec/conformance/programs/stdlib_multiphase.sdf"
FIG2 = ROOT / "examples/figures/multiphase.sdf"
FIG3 = ROOT / "examples/figures/mesoscale_texture.sdf"
I3 = np.eye(3)
AM = np.array([[0.9, 0.2, 0.1], [0.3, 0.7, 0.4], [0.1, 0.5, 0.8]])
U = np.array([1.0, -0.5, 0.25])
V = np.array([0.5, 0.75, -1.0])
B = np.ones(3)
WINDOW = np.array([0.0, 0.5, 3.0])
TAU = 2.0 * math.pi


# --- eq. 4-5 in numpy, from the seed's formulas ---------------------------------------------------
def D(p, w):
    """Eq. 5, row-major: rows (sin y, sin z, sin x), (sin z, sin x, sin y), (sin x, sin y, sin z) of w p."""
    sx, sy, sz = (np.sin(w * p[:, i]) for i in range(3))
    return np.stack([np.stack([sy, sz, sx], -1), np.stack([sz, sx, sy], -1), np.stack([sx, sy, sz], -1)], -2)


def T(p, A, w):
    return A[None] @ D(p, w)


def warp(p, A, w):
    """Eq. 4: p' = p T(p), p a row vector: p'_j = sum_i p_i T_ij."""
    return np.einsum("ni,nij->nj", p, T(p, A, w))


def jacobian(p, A, w):
    """The analytic Jacobian J[n, j, m] = d p'_j / d p_m of p' = p A D(p):
    T_mj + sum_ik p_i A_ik dD_kj / dp_m, where entry (k, j) of D is sin(w p_idx[k, j])."""
    idx = np.array([[1, 2, 0], [2, 0, 1], [0, 1, 2]])
    pa = p @ A  # (p A)_k
    J = np.transpose(T(p, A, w), (0, 2, 1)).copy()
    for k in range(3):
        for j in range(3):
            m = idx[k, j]
            J[:, j, m] += pa[:, k] * w * np.cos(w * p[:, m])
    return J


def clamp_box(p, b):
    return np.clip(p, -b, b)


def box_bound(p, b):
    return np.max(np.abs(p) - b, axis=1)


def sd_box(q, b):
    d = np.abs(q) - b
    return np.linalg.norm(np.maximum(d, 0.0), axis=-1) + np.minimum(np.max(d, axis=-1), 0.0)


def rot(axis, a):
    """Right-handed rotation matrices about x, y, z, one per angle: (N, 3, 3)."""
    c, s, o, z = np.cos(a), np.sin(a), np.ones_like(a), np.zeros_like(a)
    rows = {"x": [[o, z, z], [z, c, -s], [z, s, c]], "y": [[c, z, s], [z, o, z], [-s, z, c]],
            "z": [[c, -s, z], [s, c, z], [z, z, o]]}[axis]
    return np.stack([np.stack(r, -1) for r in rows], -2)


def cloud(pp, scale, kind, size, rnd_round, vary, rotate, seed):
    """stdlib/clouds.sdf `cloud` for spheres (kind 0) and rounded boxes (kind 3), from its recipe:
    centre c + R + (1 - 2R) rand3(seed), k = 1 - vary rand(seed + 3), the rotation
    Rz Ry Rx of TAU rand3(seed + 4), body max(particle, |x - centre| - R k), the min over cells2
    clamped to the reach, in world units."""
    x = pp * scale
    size = np.asarray(size, float)
    R = size[0] if kind == 0 else size.max() * math.sqrt(3.0)

    def body(q):
        t = np_hash3(q[:, 0], q[:, 1], q[:, 2])
        centre = q + R + (1 - 2 * R) * np.stack([np_rnd(t, seed + j) for j in range(3)], 1)
        k = 1.0 - vary * np_rnd(t, seed + 3)
        v = x - centre
        if rotate:
            a = [TAU * np_rnd(t, seed + 4 + j) for j in range(3)]
            v = np.einsum("nij,nj->ni", rot("z", a[2]) @ rot("y", a[1]) @ rot("x", a[0]), v)
        if kind == 0:
            shape = np.linalg.norm(v, axis=1) - size[0] * k
        else:
            r = rnd_round * k
            shape = sd_box(v, size * k[:, None] - r[:, None]) - r
        return np.maximum(shape, np.linalg.norm(x - centre, axis=1) - R * k)

    return reduce_ref("min", x, 2, body) / scale


def multiphase_cloud(p, A, w, o, b, scale, kind, size, rnd_round, vary, rotate, seed):
    q = clamp_box(p, b) + o
    return np.maximum(cloud(warp(q, A, w), scale, kind, size, rnd_round, vary, rotate, seed), box_bound(p, b))


WRAPPER_REF = {
    "phase_matrix_form": lambda p: np.einsum("i,nij,j->n", U, D(p, 1.3), V),
    "turbulence_form": lambda p: np.einsum("i,nij,j->n", U, T(p, AM, 0.8), V),
    "phase_warp_free": lambda p: np.linalg.norm(warp(p, AM, 1.0), axis=1) - 0.5,
    "phase_warp_sphere": lambda p: np.maximum(np.linalg.norm(warp(clamp_box(p, B), AM, 1.0), axis=1) - 0.5,
                                              box_bound(p, B)),
    "phase_warp_box": lambda p: np.maximum(sd_box(warp(clamp_box(p, B) + WINDOW, I3, 1.0) - [0.0, 1.5, 1.0],
                                                  np.array([1.0, 0.6, 0.8])), box_bound(p, B)),
    "multiphase_spheres": lambda p: multiphase_cloud(p, I3, 1.0, WINDOW, B, 2.0, 0, [0.3] * 3, 0.0, 0.3, False, 0),
    "multiphase_boxes": lambda p: multiphase_cloud(p, AM, 2.0, np.zeros(3), B, 3.0, 3, [0.2, 0.15, 0.1], 0.04, 0.2,
                                                   True, 5),
}


@pytest.fixture(scope="module")
def prog():
    return sdflang.load(WRAPPER)


@pytest.fixture(scope="module")
def fig2():
    return sdflang.load(FIG2)


@pytest.fixture(scope="module")
def fig3():
    return sdflang.load(FIG3)


def test_wrapper_covers_every_function_and_matches_numpy(prog):
    assert {e.name for e in prog.entries} == set(WRAPPER_REF)
    rng = np.random.default_rng(1)
    pts = np.concatenate([rng.uniform(-1.2, 1.2, (3000, 3)), rng.uniform(-6, 6, (300, 3))])
    for e in prog.entries:
        np.testing.assert_allclose(prog.evaluate(pts, entry=e.name, double=True), WRAPPER_REF[e.name](pts),
                                   rtol=1e-11, atol=1e-11, err_msg=e.name)


def test_the_matrices_and_the_row_vector_convention():
    """D is eq. 5 entry by entry (symmetric, each row the previous one shifted left), T = A D,
    and phase_warp is the row vector p times T, not T p."""
    src = "import multiphase;\nconst A = mat3(0.9, 0.2, 0.1,  0.3, 0.7, 0.4,  0.1, 0.5, 0.8);\n"
    for i in range(3):
        for j in range(3):
            src += f"sdf d{i}{j}(p) = dot(vec3({int(i == 0)}, {int(i == 1)}, {int(i == 2)}) * phase_matrix(p, 1.7), " \
                   f"vec3({int(j == 0)}, {int(j == 1)}, {int(j == 2)}));\n"
            src += f"sdf t{i}{j}(p) = dot(vec3({int(i == 0)}, {int(i == 1)}, {int(i == 2)}) * turbulence_matrix(p, A, 1.7), " \
                   f"vec3({int(j == 0)}, {int(j == 1)}, {int(j == 2)}));\n"
        src += f"sdf w{i}(p) = phase_warp(p, A, 1.7).{'xyz'[i]};\n"
    mp = sdflang.loads(src)
    p = np.random.default_rng(2).uniform(-3, 3, (1000, 3))
    s = np.sin(1.7 * p)
    want = {"d00": s[:, 1], "d01": s[:, 2], "d02": s[:, 0], "d10": s[:, 2], "d11": s[:, 0], "d12": s[:, 1],
            "d20": s[:, 0], "d21": s[:, 1], "d22": s[:, 2]}
    for name, v in want.items():
        np.testing.assert_allclose(mp.evaluate(p, entry=name, double=True), v, rtol=1e-13, atol=1e-13, err_msg=name)
        np.testing.assert_allclose(mp.evaluate(p, entry=name, double=True),
                                   mp.evaluate(p, entry=f"d{name[2]}{name[1]}", double=True), err_msg="symmetric")
    Tn = AM[None] @ D(p, 1.7)
    for i in range(3):
        for j in range(3):
            np.testing.assert_allclose(mp.evaluate(p, entry=f"t{i}{j}", double=True), Tn[:, i, j], rtol=1e-12, atol=1e-12)
    got = np.stack([mp.evaluate(p, entry=f"w{i}", double=True) for i in range(3)], 1)
    np.testing.assert_allclose(got, np.einsum("ni,nij->nj", p, Tn), rtol=1e-12, atol=1e-12)
    column = np.einsum("nij,nj->ni", Tn, p)  # T p: a different map for this A
    assert np.max(np.abs(got - column)) > 0.5


def test_analytic_jacobian_gives_the_fields_gradient(prog):
    """grad of |p T(p)| - 0.5 inside the box is J^T p' / |p'|, with J from the formulas above: checks
    the Jacobian that the bound is compared with, and the derivative of D's sines."""
    p = np.random.default_rng(3).uniform(-0.95, 0.95, (3000, 3))
    pp = warp(p, AM, 1.0)
    inside = np.linalg.norm(pp, axis=1) - 0.5 > box_bound(p, B) + 1e-3  # the sphere term is the max
    J = jacobian(p, AM, 1.0)
    want = np.einsum("njm,nj->nm", J, pp / np.linalg.norm(pp, axis=1, keepdims=True))
    _, g = _grad_norms(prog, "phase_warp_sphere", p)
    np.testing.assert_allclose(g[inside], want[inside], rtol=1e-5, atol=1e-6)
    assert inside.mean() > 0.5


def _sup_jacobian(A, w, o, rng, n=40000):
    """The largest singular value of the warp's Jacobian on the window o + [-1, 1]^3, sampled."""
    q = rng.uniform(-1, 1, (n, 3)) + o
    return float(np.linalg.svd(jacobian(q, A, w), compute_uv=False)[:, 0].max())


# entry: (the analysis' bound at the defaults when measured, the largest slope found by _largest_slope
# with 20000 samples): the bound must hold at the slope and not get looser; L / found is the
# documented tightness (the analysis may get tighter: the bound is asserted from above only)
BOUNDS = {
    "phase_matrix_form": (2.29145, 2.2648), "turbulence_form": (0.974968, 0.8042),
    "phase_warp_sphere": (7.36973, 5.5305), "phase_warp_box": (8.41855, 4.3519),
    "multiphase_spheres": (8.41855, 5.0649), "multiphase_boxes": (12.0033, 5.5177),
}


@pytest.mark.parametrize("entry", sorted(BOUNDS))
def test_bound_is_sound_at_the_steepest_points_found(prog, entry):
    L = analyze(prog, entry).lipschitz
    want, found = BOUNDS[entry]
    assert L <= want * (1 + 1e-5)
    rng = np.random.default_rng(15)
    slope = _largest_slope(prog, entry, rng, n=20000)  # dense sampling of [-1, 1]^3 (the box), hill climbing
    assert slope <= L * (1 + 1e-6), (slope, L)
    assert slope >= 0.98 * found  # the search reaches the steep parts; L / found is the documented ratio
    a, b = _pairs(np.random.default_rng(16), 4000)
    _check_pairs(prog, entry, L, a, b)


def test_warp_bounds_cover_the_true_jacobian_and_the_seeds_3_does_not():
    """sup |J| on each wrapper window, from the analytic Jacobian: the static bounds of the 1-Lipschitz
    sphere and sphere-cloud entries are above it; the seed's Sec. 2.1 bound 3 (T held fixed) is not."""
    rng = np.random.default_rng(17)
    sphere = _sup_jacobian(AM, 1.0, np.zeros(3), rng)
    window = _sup_jacobian(I3, 1.0, WINDOW, rng)
    boxes = _sup_jacobian(AM, 2.0, np.zeros(3), rng)
    assert 5.3 < sphere <= BOUNDS["phase_warp_sphere"][0]
    assert 5.0 < window <= BOUNDS["multiphase_spheres"][0]
    assert 5.3 < boxes <= BOUNDS["multiphase_boxes"][0]
    # the linear part alone, |A D(q)| with T frozen, does stay within the seed's 3 |A| here
    q = rng.uniform(-1, 1, (20000, 3)) + WINDOW
    assert np.linalg.svd(T(q, I3, 1.0), compute_uv=False)[:, 0].max() <= 3.0
    # the hand bound of spec/stdlib.md: |J(q)| <= |A| (3 + sqrt(3) |w| |q|) (each row and column of
    # the derivative part holds each component of q A once, times w cos)
    for _ in range(20):
        A, w = rng.uniform(-1, 1, (3, 3)), rng.uniform(0.1, 4.0)
        q = rng.normal(size=(2000, 3)) * rng.uniform(0.1, 5.0)
        s = np.linalg.svd(jacobian(q, A, w), compute_uv=False)[:, 0]
        assert np.all(s <= np.linalg.norm(A, 2) * (3.0 + math.sqrt(3.0) * w * np.linalg.norm(q, axis=1)) * (1 + 1e-12))


def test_the_warp_over_all_space_has_no_bound_and_check_says_why(prog, capsys):
    b = analyze(prog, "phase_warp_free")
    assert b.lipschitz is None and b.reason == "unbounded: product: sup|f| L(g) + sup|g| L(f)"
    span = b.reason_span
    assert span.source.path.endswith("multiphase.sdf")
    assert span.source.text[span.start:span.end] == "p * turbulence_matrix(p, A, w)"
    # the slope really grows with |p|: at radius r it is about r |A| w
    far = np.random.default_rng(18).uniform(-1, 1, (2000, 3))
    far = 20.0 * far / np.linalg.norm(far, axis=1, keepdims=True)
    assert _grad_norms(prog, "phase_warp_free", far)[0].max() > 10.0
    assert main(["check", str(WRAPPER), "--json"]) == 0
    doc = json.loads(capsys.readouterr().out)
    got = {e["name"]: e["lipschitz"] for e in doc["entries"]}
    assert got.pop("phase_warp_free") is None
    for name, L in got.items():
        assert L == analyze(prog, name).lipschitz and 0 < L <= BOUNDS[name][0] * (1 + 1e-5), name
    notes = [d for d in doc["diagnostics"] if "phase_warp_free" in d["message"]]
    assert notes and notes[0]["file"].endswith("stdlib/multiphase.sdf")


# --- Fig. 2: examples/figures/multiphase.sdf ----------------------------------------------------
def test_fig2_is_the_multiphase_cloud_of_eq_4_5(fig2, prog):
    rng = np.random.default_rng(4)
    p = np.concatenate([rng.uniform(-1.3, 1.3, (3000, 3)), rng.uniform(-5, 5, (200, 3))])
    for params in ({}, {"A": [0.8, 0.3, 0.0, 0.1, 0.9, 0.2, 0.0, 0.4, 0.6], "w": 1.6, "o": [-2.0, 0.5, 1.0],
                        "cells": 3.0, "vary": 0.1, "R": 0.42}):
        m = {"A": np.eye(3).ravel(), "w": 1.0, "o": WINDOW, "cells": 2.0, "vary": 0.3, "R": 0.3} | params
        A = np.asarray(m["A"], float).reshape(3, 3)
        d = cloud(warp(clamp_box(p, B) + np.asarray(m["o"]), A, m["w"]), m["cells"], 0, [m["R"]] * 3, 0.0, m["vary"],
                  False, 0)
        np.testing.assert_allclose(fig2.evaluate(p, "multiphase", params=params, double=True),
                                   np.maximum(d, box_bound(p, B)), rtol=1e-10, atol=1e-11)
        np.testing.assert_allclose(fig2.evaluate(p, "multiphase_ice", params=params, double=True),
                                   np.maximum(-d, box_bound(p, B)), rtol=1e-10, atol=1e-11)
    # at the defaults the figure is the wrapper's multiphase_spheres
    assert np.array_equal(fig2.evaluate(p, "multiphase", double=True), prog.evaluate(p, "multiphase_spheres", double=True))


def test_fig2_clouds_never_exceed_the_distance_to_the_warped_particles(fig2):
    """Inside the box the cloud at p' is below the true distance (in p') to every sphere of a 7x7x7
    block, and negative exactly inside one; with the cut at the box faces (the max with the box's
    bound) that makes f / L a lower bound of the distance to the warped particles in the cube."""
    p = np.random.default_rng(5).uniform(-1, 1, (4000, 3))
    x = warp(p + WINDOW, I3, 1.0) * 2.0
    truth = brute_force_spheres(
        x, lambda q, t: q + 0.3 + 0.4 * np.stack([np_rnd(t, j) for j in range(3)], 1),
        lambda t: 0.3 * (1 - 0.3 * np_rnd(t, 3))) / 2.0
    truth = np.maximum(truth, box_bound(p, B))
    got = fig2.evaluate(p, "multiphase", double=True)
    assert np.all(got <= truth + 1e-12)
    assert np.array_equal(got < 0, truth < 0) and (truth < 0).mean() > 0.02


def test_fig2_bounds(fig2, capsys):
    assert main(["check", str(FIG2), "--json"]) == 0
    doc = json.loads(capsys.readouterr().out)
    bounds = [e["lipschitz"] for e in doc["entries"]]
    assert bounds[0] == bounds[1] <= BOUNDS["multiphase_spheres"][0] * (1 + 1e-5)
    rng = np.random.default_rng(6)
    for entry in ("multiphase", "multiphase_ice"):
        L = analyze(fig2, entry).lipschitz
        c = rng.uniform(-1, 1, (20000, 3))
        _check_pairs(fig2, entry, L, c, c + rng.normal(0, 1e-4, c.shape))
        assert _grad_norms(fig2, entry, c)[0].max() <= L
    # over the whole declared param box a bound exists too, the radius R in [0.05, 0.5] included
    # (its particles are shown to stay in their cells at the corners of R and the jitter), the
    # runtime bound is finite off the defaults, and the bound grows with the window
    assert math.isfinite(analyze(fig2, "multiphase", over_ranges=True).lipschitz)
    from sdflang import bounds

    off = fig2.param_values({"R": 0.45, "vary": 0.6})
    assert math.isfinite(bounds.build(fig2, "multiphase")(off))
    assert analyze(fig2, "multiphase", params={"o": [4.0, 4.0, 4.0]}).lipschitz > 9.3


def _chords(prog, axis, lo, hi, n, lines, rng):
    """Mean length of the solid runs along lines parallel to `axis` at heights y in [lo, hi]."""
    runs = []
    for _ in range(lines):
        c = rng.uniform(-0.9, 0.9, 3)
        c[1] = rng.uniform(lo, hi)
        pts = np.tile(c, (n, 1))
        pts[:, axis] = np.linspace(lo, hi, n) if axis == 1 else np.linspace(-0.95, 0.95, n)
        inside = prog.evaluate(pts, "multiphase", double=True) < 0
        edges = np.flatnonzero(np.diff(inside.astype(int)))
        starts, ends = edges[inside[edges + 1]] + 1, edges[~inside[edges + 1]] + 1
        step = pts[1, axis] - pts[0, axis]
        runs += [(ends[ends > s][0] - s) * step for s in starts if (ends > s).any()]
    return float(np.mean(runs)), len(runs)


def test_fig2_particles_turn_from_round_to_tall(fig2):
    """The header's claim: near-round particles at the bottom of the cube, tall ones at the top (vertical
    chords about twice the horizontal ones), as the warp's Jacobian says (its anisotropy grows)."""
    rng = np.random.default_rng(7)
    bottom_x, nbx = _chords(fig2, 0, -0.95, -0.55, 1000, 24, rng)
    bottom_y, nby = _chords(fig2, 1, -0.95, -0.55, 400, 90, rng)
    top_x, ntx = _chords(fig2, 0, 0.55, 0.95, 1000, 24, rng)
    top_y, nty = _chords(fig2, 1, 0.55, 0.95, 400, 90, rng)
    assert min(nbx, nby, ntx, nty) > 12
    assert 0.7 < bottom_y / bottom_x < 1.3
    assert top_y / top_x > 1.5
    q = rng.uniform(-1, 1, (20000, 3))
    s = np.linalg.svd(jacobian(q + WINDOW, I3, 1.0), compute_uv=False)
    aniso = s[:, 0] / s[:, 2]
    assert np.median(aniso[q[:, 1] < -0.55]) < 0.5 * np.median(aniso[q[:, 1] > 0.55])


# --- Fig. 3: examples/figures/mesoscale_texture.sdf ---------------------------------------------
def eq8(u):
    x, y, z = u[:, 0], u[:, 1], u[:, 2]
    return 2 * x + y * y + z * z - x * y - y * z - z * x


OFF = np.array([-6.0, 5.0, 5.0])


def fig3_ref(p, lo=-0.125, hi=0.125, size=0.3, grow=0.25, clamp=True, block=None):
    """Eq. 6-7 over the cells q of the mirrored, shifted grid x = (-16 p_x, 16 p_y, 16 p_z) + OFF:
    cells with lo < P(q / 16) < hi and centre within 0.95 of the origin hold the sphere d_q;
    min over the 27 cells (clamped to the reach and to 1/2), minus grow, / 16, max the ball."""
    x = p * np.array([-16.0, 16.0, 16.0]) + OFF

    def keep(q):
        c = q - OFF + 0.5
        v = eq8(q / 16.0)
        return (v > lo) & (v < hi) & (np.sum(c * c, axis=1) < 0.95 ** 2 * 256)

    def body(q):
        t = np_hash3(q[:, 0], q[:, 1], q[:, 2])
        centre = q + 0.5 + (np.stack([np_rnd(t, j) for j in range(3)], 1) - 0.5) * 0.4
        return np.linalg.norm(x - centre, axis=1) - min(size, 0.3) * (0.5 + 0.5 * np_rnd(t, 3))

    if block is None:
        d = reduce_ref("min", x, 3, body, where=keep, fallback=0.5) if clamp else None
    else:  # every kept particle of a (2 block + 1)^3 block, no clamps: the true distance
        base = np.floor(x).astype(np.int64)
        d = np.full(len(x), np.inf)
        r = range(-block, block + 1)
        for dz in r:
            for dy in r:
                for dx in r:
                    q = base + np.array([dx, dy, dz])
                    d = np.where(keep(q), np.minimum(d, body(q)), d)
    g = min(max(grow, 0.0), 0.45)
    return np.maximum((d - g) / 16.0, np.linalg.norm(p, axis=1) - (0.95 + (0.8660254037844386 + g) / 16.0))


def test_reduce_ref_clamps_as_the_language_does():
    """(The helper's semantics, which fig3_ref relies on: min with the reach and the fallback.)"""
    x = np.array([[0.5, 0.5, 0.5], [10.2, 0.0, 0.0]])
    v = reduce_ref("min", x, 3, lambda q: np.full(len(q), 5.0), where=lambda q: np.ones(len(q), bool), fallback=0.5)
    np.testing.assert_allclose(v, np.minimum(np_reach(x, 3), 0.5))


def test_fig3_is_eq_6_to_8_on_the_patch(fig3):
    rng = np.random.default_rng(8)
    p = np.concatenate([rng.uniform(-1, 1, (5000, 3)), rng.uniform(-4, 4, (300, 3))])
    for params in ({}, {"lo": -0.3, "hi": 0.05, "size": 0.2, "grow": 0.1}):
        got = fig3.evaluate(p, params=params, double=True)
        np.testing.assert_allclose(got, fig3_ref(p, **params), rtol=1e-10, atol=1e-12)
    # float32 gives the same cells: P at the cells is exact, so the band test agrees everywhere
    got32 = fig3.evaluate(p[:5000]).astype(np.float64)
    np.testing.assert_allclose(got32, fig3_ref(p[:5000]), rtol=1e-4, atol=2e-6)


def test_fig3_texture_lies_on_the_macrosurface(fig3):
    """The solid is a shell of grown particles along P = 0 inside the ball, never above the distance
    to them (a 5x5x5 block of cells without the clamps) and negative exactly inside them."""
    p = np.random.default_rng(9).uniform(-1, 1, (25000, 3))
    got = fig3.evaluate(p, double=True)
    solid = got < 0
    assert 0.01 < solid.mean() < 0.2
    u = (p * np.array([-16.0, 16.0, 16.0]) + OFF) / 16.0
    # within a cell and a grown radius of a kept cell, |P| <= 0.125 + |grad P| (sqrt 3 + 0.45) / 16
    grad = np.linalg.norm(np.stack([2 - u[:, 1] - u[:, 2], 2 * u[:, 1] - u[:, 0] - u[:, 2],
                                    2 * u[:, 2] - u[:, 0] - u[:, 1]], 1), axis=1)
    assert np.all(np.abs(eq8(u[solid])) <= 0.125 + (grad[solid] + 1.0) * 2.2 / 16.0)
    assert np.abs(eq8(u)).mean() > 10 * np.abs(eq8(u[solid])).mean()
    assert np.all(np.linalg.norm(p[solid], axis=1) < 0.95 + 1.4 / 16.0)
    truth = fig3_ref(p, block=2)
    assert np.all(got <= truth + 1e-12)
    assert np.array_equal(solid, truth < 0)


def test_fig3_bound_is_one_and_sound(fig3):
    assert analyze(fig3).lipschitz == pytest.approx(1.0, rel=1e-8)
    assert analyze(fig3, over_ranges=True).lipschitz == pytest.approx(1.0, rel=1e-8)
    rng = np.random.default_rng(10)
    a, b = _pairs(rng, 10000)
    _check_pairs(fig3, "mesoscale_texture", 1.0 + 1e-8, a, b)
    c = rng.uniform(-1, 1, (20000, 3))
    _check_pairs(fig3, "mesoscale_texture", 1.0 + 1e-8, c, c + rng.normal(0, 1e-4, c.shape))


@pytest.mark.parametrize("target", ["c", "opencl", "glsl"])
def test_figures_compile_to_every_target(tmp_path, capsys, target):
    for path, entry, bound in ((FIG2, "multiphase", "8.418549"), (FIG3, "mesoscale_texture", "1.0")):
        out = tmp_path / f"{entry}.{target}"
        assert main(["compile", str(path), "--target", target, "-o", str(out)]) == 0
        text = out.read_text()
        assert f"{entry}_eval" in text and f"{entry}_lipschitz" in text and f"{entry}_normalized" in text
        assert bound in text  # the static bound at the defaults
