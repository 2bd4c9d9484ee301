"""stdlib/clouds.sdf: the particle shapes against their formulas, the clouds against brute force
over every particle (never above the true distance), their bounds against difference quotients,
and the expected volume fraction."""

from __future__ import annotations

import json
import math
from pathlib import Path

import numpy as np
import pytest
from conformance import brute_force_spheres, np_hash3, np_reach, np_rnd

import sdflang
from sdflang.cli import main
from sdflang.lipschitz import analyze

ROOT = Path(__file__).resolve().parent.parent
WRAPPER = ROOT / "spec/conformance/programs/stdlib_clouds.sdf"
S = np.array([0.22, 0.15, 0.12])


def _box(q, b):
    d = np.abs(q) - b
    return np.linalg.norm(np.maximum(d, 0), axis=-1) + np.minimum(np.max(d, axis=-1), 0)


def test_particle_shapes_match_their_formulas():
    prog = sdflang.load(WRAPPER)
    q = np.random.default_rng(1).uniform(-0.4, 0.4, (3000, 3))
    ev = lambda e: prog.evaluate(q, e, double=True)  # noqa: E731
    np.testing.assert_allclose(ev("particle_sphere"), np.linalg.norm(q, axis=1) - 0.22, atol=1e-12)
    np.testing.assert_allclose(ev("particle_box"), _box(q, S), atol=1e-12)
    np.testing.assert_allclose(ev("particle_round_box"), _box(q, S - 0.04) - 0.04, atol=1e-12)
    seg = np.stack([q[:, 0], np.maximum(np.abs(q[:, 1]) - 0.18, 0), q[:, 2]], axis=1)
    np.testing.assert_allclose(ev("particle_capsule"), np.linalg.norm(seg, axis=1) - 0.1, atol=1e-12)
    # the ellipsoid and superellipsoid are 1-Lipschitz functions with the right zero set and sign
    for entry, e in (("particle_ellipsoid", 2.0), ("particle_superellipsoid", 4.0)):
        inside = np.sum(np.abs(q / S) ** e, axis=1) < 1
        v = ev(entry)
        assert np.array_equal(v < 0, inside)
        b = q + np.random.default_rng(2).normal(0, 1e-3, q.shape)
        assert np.all(np.abs(prog.evaluate(b, entry, double=True) - v) <= np.linalg.norm(b - q, axis=1) * (1 + 1e-9))


def _truth_spheres(pts, scale, r, vary, seed):
    """The distance to every sphere of the cloud in a 7x7x7 block of cells, from the documented
    recipe: centre c + R + (1 - 2R) rand3(seed), radius r (1 - vary rand(seed + 3))."""
    best = brute_force_spheres(
        pts * scale, lambda q, t: q + r + (1 - 2 * r) * np.stack([np_rnd(t, seed + j) for j in range(3)], axis=1),
        lambda t: r * (1 - vary * np_rnd(t, seed + 3)))
    return best / scale


def test_sphere_cloud_never_exceeds_the_true_distance():
    prog = sdflang.load(WRAPPER)
    pts = np.random.default_rng(3).uniform(-2, 2, (4000, 3))
    got = prog.evaluate(pts, "cloud_spheres", double=True)
    truth = _truth_spheres(pts, 6.0, 0.2, 0.4, 0)
    assert np.all(got <= truth + 1e-12)
    assert np.mean(np.abs(got - truth) < 1e-12) > 0.5  # exact where the nearest particle is in reach


def test_cloud_volume_fraction():
    """Spheres of radius r k, k uniform in [1 - v, 1]: the solid fraction is 4/3 pi r^3 E[k^3]."""
    prog = sdflang.load(WRAPPER)
    pts = np.random.default_rng(4).uniform(-30, 30, (300000, 3))
    frac = float(np.mean(prog.evaluate(pts, "cloud_spheres", double=True) < 0))
    r, v = 0.2, 0.4
    ek3 = (1 - (1 - v) ** 4) / (4 * v)
    want = 4 / 3 * math.pi * r**3 * ek3
    assert abs(frac - want) < 4 * math.sqrt(want * (1 - want) / len(pts)), (frac, want)


NEW_CLOUDS = ["cell_particle_box", "cell_particles_3", "cloud_multi_spheres", "cloud_multi_boxes",
              "cloud_multi_superellipsoids", "cloud3_spheres", "cloud3_round_boxes", "cloud3_capsules"]


@pytest.mark.parametrize("entry", ["cloud_spheres", "cloud_ellipsoids", "cloud_boxes", "cloud_round_boxes",
                                   "cloud_capsules", "cloud_superellipsoids"] + NEW_CLOUDS)
def test_every_cloud_has_a_sound_bound(entry):
    prog = sdflang.load(WRAPPER)
    L = analyze(prog, entry).lipschitz
    assert L is not None and math.isfinite(L)
    rng = np.random.default_rng(5)
    a = rng.uniform(-1, 1, (20000, 3))
    b = a + rng.normal(0, 2e-3, a.shape)
    fa, fb = prog.evaluate(a, entry, double=True), prog.evaluate(b, entry, double=True)
    slope = np.abs(fa - fb) / np.linalg.norm(a - b, axis=1)
    assert slope.max() <= L * (1 + 1e-6), (slope.max(), L)
    assert slope.max() > 0.5  # the sampling reaches particles



# --- several particles per cell, cells2 and cells3, grown particles ------------------------------------
def _u(t, k):
    return np_rnd(t, k)


def _rot(t, s):
    """rotate_z(az) rotate_y(ay) rotate_x(ax) of the angles TAU rand(s + 4 .. s + 6), per cell: (N, 3, 3)."""
    ax, ay, az = (2 * math.pi * _u(t, s + j) for j in (4, 5, 6))
    o, z = np.ones_like(ax), np.zeros_like(ax)
    rx = np.stack([o, z, z, z, np.cos(ax), -np.sin(ax), z, np.sin(ax), np.cos(ax)], 1).reshape(-1, 3, 3)
    ry = np.stack([np.cos(ay), z, np.sin(ay), z, o, z, -np.sin(ay), z, np.cos(ay)], 1).reshape(-1, 3, 3)
    rz = np.stack([np.cos(az), -np.sin(az), z, np.sin(az), np.cos(az), z, z, z, o], 1).reshape(-1, 3, 3)
    return rz @ ry @ rx


def _truth(x, count, seed, R, dist):
    """The distance from x (cell units) to the union of every particle j < count of every cell of a
    7x7x7 block, from the documented recipe (stdlib/clouds.sdf, cell_particle): stream s = seed + 10 j,
    centre q + R + (1 - 2R) rand(s .. s + 2); dist(q_local, t, s) the particle's distance around it."""
    base = np.floor(x).astype(np.int64)
    best = np.full(len(x), np.inf)
    for dz in range(-3, 4):
        for dy in range(-3, 4):
            for dx in range(-3, 4):
                q = base + np.array([dx, dy, dz])
                t = np_hash3(q[:, 0], q[:, 1], q[:, 2])
                for j in range(count):
                    s = seed + 10 * j
                    centre = q + R + (1 - 2 * R) * np.stack([_u(t, s + i) for i in range(3)], axis=1)
                    best = np.minimum(best, dist(x - centre, t, s))
    return best


def _sphere(r, vary, stretch):
    """Spheres: radius r k a.x with k = 1 - vary rand(s + 3), a.x = 1 - stretch rand(s + 7)."""
    return lambda v, t, s: np.linalg.norm(v, axis=1) - r * (1 - vary * _u(t, s + 3)) * (1 - stretch * _u(t, s + 7))


def _rotated_box(b, vary, stretch):
    """Randomly rotated boxes with half-extents b k a (a three uniforms in [1 - stretch, 1])."""
    def dist(v, t, s):
        k = 1 - vary * _u(t, s + 3)
        a = 1 - stretch * np.stack([_u(t, s + i) for i in (7, 8, 9)], axis=1)
        local = np.einsum("nij,nj->ni", _rot(t, s), v)
        return _box(local, b * k[:, None] * a)
    return dist


def _src(call: str) -> sdflang.Program:
    return sdflang.loads(f"import clouds;\nsdf s(p) = {call};\n")


# (entry, neighbourhood, count, seed, bounding radius R, grow, particle distance)
SPHERE_LIKE = [
    ("cloud_multi_spheres", 2, 3, 10, 0.12, 0.0, _sphere(0.12, 0.4, 0.3)),
    ("cloud3_spheres", 3, 2, 13, 0.05, 0.55, _sphere(0.05, 0.4, 0.3)),  # grown beyond cells2's limit
    ("cloud_multi_boxes", 2, 2, 11, math.sqrt(3) * 0.22, 0.2, _rotated_box(S, 0.3, 0.3)),
]


@pytest.mark.parametrize("entry,hood,count,seed,R,grow,dist", SPHERE_LIKE, ids=[c[0] for c in SPHERE_LIKE])
def test_multi_clouds_never_exceed_the_true_distance(entry, hood, count, seed, R, grow, dist):
    """Against the union of every particle (and grown by `grow` cells), brute force in numpy: never
    above it, and equal to it wherever the nearest particle is within the neighbourhood's reach."""
    prog = sdflang.load(WRAPPER)
    pts = np.random.default_rng(6).uniform(-2, 2, (3000, 3))
    got = prog.evaluate(pts, entry, double=True) * 6.0
    d = _truth(pts * 6.0, count, seed, R, dist)
    assert np.all(got <= d - grow + 1e-9)
    within = d < np_reach(pts * 6.0, hood) - 1e-9
    assert within.mean() > 0.5
    np.testing.assert_allclose(got[within], d[within] - grow, atol=1e-9)
    assert np.array_equal(got < 0, d < grow)  # the solid is exactly the grown union


def test_cells3_is_exact_farther_from_the_particles():
    """The same small particles in cells2 and cells3: equal where the nearest is within cells2's reach;
    between the two reaches cells2 is clamped (below the truth) and cells3 is exact."""
    call = "{fn}(p, 6.0, 1, 0, vec3(0.05), 0.0, 0.4, 0.0, false, 0.0, 4)"
    pts = np.random.default_rng(12).uniform(-1, 1, (4000, 3))
    two = _src(call.format(fn="cloud_multi")).evaluate(pts, double=True) * 6.0
    three = _src(call.format(fn="cloud3")).evaluate(pts, double=True) * 6.0
    d = _truth(pts * 6.0, 1, 4, 0.05, _sphere(0.05, 0.4, 0.0))
    r2, r3 = np_reach(pts * 6.0, 2), np_reach(pts * 6.0, 3)
    near, between = d < r2 - 1e-9, (d > r2 + 1e-9) & (d < r3 - 1e-9)
    assert near.mean() > 0.3 and between.mean() > 0.1
    np.testing.assert_allclose(two[near], d[near], atol=1e-9)
    np.testing.assert_allclose(three[near | between], d[near | between], atol=1e-9)
    assert np.all(two[between] < d[between] - 1e-9)
    assert np.all(two <= three + 1e-12) and np.all(three <= d + 1e-9)


def test_one_particle_per_cell_is_the_cloud():
    """count 1, stretch 0: particle 0 uses the streams of `cloud` and is bit-identical to it."""
    a = _src("cloud_multi(p, 6.0, 1, 3, vec3(0.22, 0.15, 0.12), 0.04, 0.3, 0.0, true, 0.0, 3)")
    b = _src("cloud(p, 6.0, 3, vec3(0.22, 0.15, 0.12), 0.04, 0.3, true, 3)")
    pts = np.random.default_rng(7).uniform(-1, 1, (5000, 3))
    for double in (True, False):
        assert np.array_equal(a.evaluate(pts, double=double), b.evaluate(pts, double=double))


def test_count_from_a_param_picks_the_same_cloud_and_keeps_a_bound():
    pts = np.random.default_rng(8).uniform(-1, 1, (2000, 3))
    call = "cloud3(p, 6.0, {n}, 0, vec3(0.15), 0.0, 0.4, 0.3, false, 0.3, 1)"
    prog = sdflang.loads("import clouds;\nparam n: float = 2.0 in [1.0, 4.0];\n"
                         f"sdf s(p) = {call.format(n='int(n)')};\n")
    for n in (1, 2, 3, 4):
        want = _src(call.format(n=n)).evaluate(pts, double=True)
        assert np.array_equal(prog.evaluate(pts, params={"n": float(n)}, double=True), want)
    assert analyze(prog).lipschitz == pytest.approx(1.0)
    # counts outside 1..4 are clamped
    assert np.array_equal(_src(call.format(n=9)).evaluate(pts, double=True), _src(call.format(n=4)).evaluate(pts, double=True))


def test_sizes_and_growth_are_clamped_to_what_the_neighbourhood_allows():
    pts = np.random.default_rng(9).uniform(-1, 1, (2000, 3))
    ev = lambda call: _src(call).evaluate(pts, double=True)  # noqa: E731
    # a bounding radius above 0.5 cell is scaled down to 0.5: the particles stay in their cells
    big = "cloud_multi(p, 6.0, 2, 0, vec3({r}), 0.0, 0.3, 0.0, false, 0.0, 0)"
    assert np.array_equal(ev(big.format(r=0.8)), ev(big.format(r=0.5)))
    assert analyze(_src(big.format(r=0.8))).lipschitz == pytest.approx(1.0)
    # growth: at most 0.5 cell with cells2, 1 cell with cells3
    for fn, limit in (("cloud_multi", 0.5), ("cloud3", 1.0)):
        grown = fn + "(p, 6.0, 2, 0, vec3(0.15), 0.0, 0.3, 0.0, false, {g}, 0)"
        assert np.array_equal(ev(grown.format(g=limit + 0.4)), ev(grown.format(g=limit)))
        assert not np.array_equal(ev(grown.format(g=limit - 0.1)), ev(grown.format(g=limit)))


def test_the_extent_conditions_are_exact():
    """A particle sticking 0.4 out of its cell breaks the reach clamp of cells3 as it does cells2's; the
    same particle as a core inside the cell grown by 0.4 outside the reduction is exact; growing by more
    than the smallest reach (0.5 for cells2) reports solid in an empty gap. Spheres of radius `r` at the
    centres of the cells with ix % 4 == 0, no particle elsewhere; the point (2.5, 0.5, 0.5) is 1.1 from
    the spheres of radius 0.9 at x = 0.5 and 4.5, in cells outside its neighbourhoods."""
    body = "length(x - (c.cell + 0.5)) - (c.ix % 4 == 0 ? {r} : -2.0)"
    x = np.array([[2.5, 0.5, 0.5]])

    def field(hood, r, grow):
        return sdflang.loads(f"sdf s(p) {{ let x = p; (min c in {hood}(x) {{ {body.format(r=r)} }}) - {grow} }}")

    escaping = field("cells3", 0.9, 0.0)
    assert escaping.evaluate(x, double=True)[0] == pytest.approx(1.5)  # the reach: above the truth, 1.1
    b = analyze(escaping)
    assert b.lipschitz is None and "may reach outside their cells" in b.reason
    core = field("cells3", 0.5, 0.4)
    assert core.evaluate(x, double=True)[0] == pytest.approx(1.1)
    assert analyze(core).lipschitz == pytest.approx(1.0)
    # grown by 0.8: cells3 (reach 1.5 here) still gives the truth, 2 - 1.3 = 0.7; cells2 (reach 0.5) says solid
    assert field("cells3", 0.5, 0.8).evaluate(x, double=True)[0] == pytest.approx(0.7)
    assert field("cells2", 0.5, 0.8).evaluate(x, double=True)[0] == pytest.approx(-0.3)


def test_multi_cloud_volume_fraction():
    """Three spheres per cell, radius r k a (k in [1 - 0.4, 1], a in [1 - 0.3, 1]), overlapping within
    their cell: the solid fraction against an independent Monte Carlo of the same distribution (numpy's
    generator, not the cells' hash), and below the fraction 3 4/3 pi r^3 E[k^3] E[a^3] of disjoint spheres."""
    prog = sdflang.load(WRAPPER)
    pts = np.random.default_rng(10).uniform(-30, 30, (300000, 3))
    frac = float(np.mean(prog.evaluate(pts, "cloud_multi_spheres", double=True) < 0))
    r, v, st, n = 0.12, 0.4, 0.3, 3
    rng = np.random.default_rng(11)
    m = 2_000_000
    y = rng.uniform(0, 1, (m, 3))
    inside = np.zeros(m, bool)
    for _ in range(n):
        c = r + (1 - 2 * r) * rng.uniform(0, 1, (m, 3))
        rad = r * (1 - v * rng.uniform(0, 1, m)) * (1 - st * rng.uniform(0, 1, m))
        inside |= np.sum((y - c) ** 2, axis=1) < rad**2
    want = float(inside.mean())
    disjoint = n * 4 / 3 * math.pi * r**3 * (1 - (1 - v) ** 4) / (4 * v) * (1 - (1 - st) ** 4) / (4 * st)
    assert 0.95 * disjoint < want < disjoint  # overlaps remove a little
    sigma = math.sqrt(want * (1 - want) / len(pts) + want * (1 - want) / m)
    assert abs(frac - want) < 4 * sigma, (frac, want, disjoint)


def test_check_json_gives_every_cloud_a_finite_bound(capsys):
    assert main(["check", str(WRAPPER), "--json"]) == 0
    doc = json.loads(capsys.readouterr().out)
    bounds = {e["name"]: e["lipschitz"] for e in doc["entries"]}
    for name in NEW_CLOUDS:
        assert bounds[name] is not None and math.isfinite(bounds[name]), name
    # several particles per cell and cells3 keep the bound of one particle of the same kind
    assert bounds["cloud_multi_spheres"] == pytest.approx(1.0) and bounds["cloud3_spheres"] == pytest.approx(1.0)
    assert bounds["cloud_multi_boxes"] == pytest.approx(bounds["cloud_round_boxes"])
    assert bounds["cloud3_capsules"] == pytest.approx(bounds["cloud_capsules"])


@pytest.mark.parametrize("entry", ["cloud_round_boxes", "cloud_capsules", "cell_particle_box", "cloud_multi_boxes",
                                   "cloud3_round_boxes", "cloud3_capsules"])
def test_randomly_rotated_particles_keep_the_bound_one(entry):
    """The random rotation rotate_z rotate_y rotate_x of three angles per cell is orthogonal for
    every angle (spec/lipschitz.md, "Rotations"), so rotated rounded boxes and capsules, whose
    distances are 1-Lipschitz, get the bound 1 (4.56 when each entry of the matrix was bounded on
    its own); the field steepens to nearly 1 at the particles' faces."""
    prog = sdflang.load(WRAPPER)
    L = analyze(prog, entry).lipschitz
    assert L == pytest.approx(1.0, rel=1e-8)
    rng = np.random.default_rng(6)
    a = rng.uniform(-1, 1, (40000, 3))
    b = a + rng.normal(0, 1e-4, a.shape)
    slope = np.abs(prog.evaluate(a, entry, double=True) - prog.evaluate(b, entry, double=True)) / np.linalg.norm(a - b, axis=1)
    assert 0.9 < slope.max() <= L * (1 + 1e-6)
