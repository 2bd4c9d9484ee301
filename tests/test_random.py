"""stdlib/random.sdf and the TPMS family of stdlib/tpms.sdf: the hash bits equal an independent
Python implementation on all four evaluators, the uniforms are uniform and uncorrelated between
neighbouring cells, a sphere cloud has the expected volume fraction, and the TPMS functions
equal their textbook formulas."""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import pytest

import sdflang
from sdflang.backends import runners
from sdflang.lipschitz import analyze

ROOT = Path(__file__).resolve().parent.parent
RANDOM = ROOT / "spec/conformance/programs/stdlib_random.sdf"
M32 = 0xFFFFFFFF


def pcg3d(x: int, y: int, z: int) -> tuple[int, int, int]:
    """PCG3D of Jarzynski and Olano (2020), written from the paper's listing."""
    x, y, z = ((v & M32) * 1664525 + 1013904223 & M32 for v in (x, y, z))
    x = x + y * z & M32
    y = y + z * x & M32
    z = z + x * y & M32
    x, y, z = x ^ x >> 16, y ^ y >> 16, z ^ z >> 16
    x = x + y * z & M32
    y = y + z * x & M32
    z = z + x * y & M32
    return x, y, z


def multilinear(x: int, y: int, z: int, a, m: int) -> int:
    x, y, z = x & M32, y & M32, z & M32
    s = a[0] + a[1] * x + a[2] * y + a[3] * z + a[4] * x * y + a[5] * x * z + a[6] * y * z + a[7] * x * y * z
    return m * s & M32


def _cells(n: int, seed: int = 0) -> np.ndarray:
    rng = np.random.default_rng(seed)
    return rng.integers(-2000, 2000, (n, 3))


def _points_of(cells: np.ndarray) -> np.ndarray:
    return (cells + 0.5) / 8.0  # cell centres of floor(8 p)


@pytest.mark.parametrize("backend", ["numpy", "c", "opencl", "glsl"])
def test_hash_bits_are_identical_on_every_backend(backend):
    prog = sdflang.load(RANDOM)
    cells = np.concatenate([_cells(300), [[0, 0, 0], [-1, -1, -1], [1999, -1999, 7]]])
    pts = _points_of(cells)
    want = {k: [] for k in ("x", "y", "z", "m")}
    for cx, cy, cz in cells.tolist():
        hx, hy, hz = pcg3d(cx, cy, cz)
        want["x"].append(hx)
        want["y"].append(hy)
        want["z"].append(hz)
        want["m"].append(multilinear(cx, cy, cz, (2, 3, 5, 7, 11, 13, 17, 19), 0x9E3779B1))
    try:
        for word, name in [("x", "pcg3d_x"), ("y", "pcg3d_y"), ("z", "pcg3d_z"), ("m", "multilinear")]:
            hi = runners.evaluate(backend, prog, pts, f"{name}_hi").astype(np.int64)
            lo = runners.evaluate(backend, prog, pts, f"{name}_lo").astype(np.int64)
            w = np.array(want[word], dtype=np.int64)
            assert np.array_equal(hi, w >> 8), (backend, name)
            assert np.array_equal(lo, w & 0xFFFFFF), (backend, name)
        r3 = runners.evaluate(backend, prog, pts, "rand3_weighted").astype(np.float64)
        hx, hy, hz = (np.array(want[k], dtype=np.int64) >> 8 for k in "xyz")
        # each uniform is exact in float32; their weighted sum is rounded once or twice
        np.testing.assert_allclose(r3, (hx + 2.0 * hy + 4.0 * hz) * 2.0**-24, rtol=3e-7, atol=0)
    except runners.BackendUnavailable as exc:
        pytest.skip(f"{backend} unavailable: {exc.diagnostics[0].message}")


def _uniforms(entry_src: str, n: int = 60000) -> tuple[np.ndarray, np.ndarray]:
    """Values of a per-cell uniform at n random cells and at their +x, +y, +z neighbours."""
    prog = sdflang.loads("import random;\n" + entry_src, path="<rand>")
    cells = _cells(n, 1)
    base = prog.evaluate(_points_of(cells), double=True)
    nbrs = np.stack([prog.evaluate(_points_of(cells + np.eye(3, dtype=int)[k]), double=True) for k in range(3)])
    return base, nbrs


GENERATORS = {
    "pcg3d_rand3": "sdf u(p) = pcg3d_rand3(int(floor(p.x * 8.0)), int(floor(p.y * 8.0)), int(floor(p.z * 8.0))).y;",
    "cell_rand": "sdf u(p) = cell_rand(int(floor(p.x * 8.0)), int(floor(p.y * 8.0)), int(floor(p.z * 8.0)), 5);",
    "builtin_rnd_hash3": "sdf u(p) = rnd(hash3(int(floor(p.x * 8.0)), int(floor(p.y * 8.0)), int(floor(p.z * 8.0))), 0u);",
}


@pytest.mark.parametrize("name", sorted(GENERATORS))
def test_uniforms_are_uniform_and_uncorrelated_between_neighbours(name):
    u, nbrs = _uniforms(GENERATORS[name])
    assert u.min() >= 0.0 and u.max() < 1.0
    counts, _ = np.histogram(u, bins=20, range=(0.0, 1.0))
    expected = len(u) / 20
    chi2 = float(((counts - expected) ** 2 / expected).sum())
    assert chi2 < 43.8, chi2  # the 0.1% critical value for 19 degrees of freedom
    for k in range(3):
        r = np.corrcoef(u, nbrs[k])[0, 1]
        assert abs(r) < 0.02, (k, r)  # about 4.5 standard errors at n = 60000
    # and no correlation along the diagonal lattice direction either
    assert abs(np.corrcoef(nbrs[0], nbrs[1])[0, 1]) < 0.02


def test_sphere_cloud_has_the_expected_volume_fraction():
    """Spheres of radius r with centres jittered in [r, 1 - r]^3 of each cell never leave it, so
    the solid fraction is 4/3 pi r^3."""
    r = 0.2
    prog = sdflang.loads(
        "import random;\n"
        "sdf cloud(p) = min c in cells2(p) {\n"
        f"  length(c.cell + {r} + {1 - 2 * r} * pcg3d_rand3(c.ix, c.iy, c.iz) - p) - {r}\n"
        "};\n", path="<cloud>")
    assert analyze(prog).lipschitz == pytest.approx(1.0)
    pts = np.random.default_rng(7).uniform(-20, 20, (400000, 3))
    frac = float(np.mean(prog.evaluate(pts, double=True) < 0))
    want = 4 / 3 * math.pi * r**3
    sigma = math.sqrt(want * (1 - want) / len(pts))
    assert abs(frac - want) < 4 * sigma, (frac, want)


# --- the TPMS family ----------------------------------------------------------------------------------
TPMS = {
    "gyroid": lambda x, y, z: np.sin(x) * np.cos(y) + np.sin(y) * np.cos(z) + np.sin(z) * np.cos(x),
    "schwarz_p": lambda x, y, z: np.cos(x) + np.cos(y) + np.cos(z),
    "schwarz_d": lambda x, y, z: (np.sin(x) * np.sin(y) * np.sin(z) + np.sin(x) * np.cos(y) * np.cos(z)
                                  + np.cos(x) * np.sin(y) * np.cos(z) + np.cos(x) * np.cos(y) * np.sin(z)),
    "neovius": lambda x, y, z: 3 * (np.cos(x) + np.cos(y) + np.cos(z)) + 4 * np.cos(x) * np.cos(y) * np.cos(z),
    "iwp": lambda x, y, z: (2 * (np.cos(x) * np.cos(y) + np.cos(y) * np.cos(z) + np.cos(z) * np.cos(x))
                            - (np.cos(2 * x) + np.cos(2 * y) + np.cos(2 * z))),
    "fischer_koch_s": lambda x, y, z: (np.cos(2 * x) * np.sin(y) * np.cos(z) + np.cos(x) * np.cos(2 * y) * np.sin(z)
                                       + np.sin(x) * np.cos(y) * np.cos(2 * z)),
    "lidinoid": lambda x, y, z: (0.5 * (np.sin(2 * x) * np.cos(y) * np.sin(z) + np.sin(2 * y) * np.cos(z) * np.sin(x)
                                        + np.sin(2 * z) * np.cos(x) * np.sin(y))
                                 - 0.5 * (np.cos(2 * x) * np.cos(2 * y) + np.cos(2 * y) * np.cos(2 * z)
                                          + np.cos(2 * z) * np.cos(2 * x)) + 0.15),
}


@pytest.mark.parametrize("name", sorted(TPMS))
def test_tpms_functions_match_their_formulas(name):
    prog = sdflang.loads(f"import tpms;\nsdf s(p) = {name}(p);\nsdf sheet(p) = tpms_sheet({name}(p), 0.3);\n"
                         f"sdf solid(p) = tpms_solid({name}(p), 0.3);\n", path="<tpms>")
    pts = np.random.default_rng(3).uniform(-7, 7, (500, 3))
    want = TPMS[name](pts[:, 0], pts[:, 1], pts[:, 2])
    np.testing.assert_allclose(prog.evaluate(pts, "s", double=True), want, rtol=1e-12, atol=1e-12)
    np.testing.assert_allclose(prog.evaluate(pts, "sheet", double=True), np.abs(want) - 0.3, atol=1e-12)
    np.testing.assert_allclose(prog.evaluate(pts, "solid", double=True), want - 0.3, atol=1e-12)
    # the bound is sound: no difference quotient exceeds it
    L = analyze(prog, "s").lipschitz
    a = pts
    b = a + np.random.default_rng(4).normal(0, 1e-4, a.shape)
    fa, fb = TPMS[name](*a.T), TPMS[name](*b.T)
    assert np.all(np.abs(fa - fb) <= L * np.linalg.norm(a - b, axis=1) * (1 + 1e-9))
