"""How much of Porous [28D]'s matrices the clamped field's spectrum carries (issue #28, part 1).

Porous [28D] is f(x) = min(eps, nu(eta T1 x) + w(eta T2 x) nu(eta T3 x)) / eta (seed eq. 28-30,
examples/dataset/porous_28d.sdf): about 92% of a sampled volume sits on the plateau eps / eta, and
every general method recovers eta only (bench/README.md). This script measures what a spectral
route recovers instead, for ground truths drawn at random (eta = 30 as the seed fixes it, every
matrix entry uniform in the declared [-4, 7], numpy default_rng(seed)), each sampled as `sdfc
sample` does (N^3 cell centres over [-0.15, 0.15]^3, the reference evaluator in float64):

1. eta: the plateau is eps / eta, so eta = eps / max(f), exactly.
2. T1: nu(a) = s(a)^2 with s the gyroid's sin a0 cos a1 + sin a1 cos a2 + sin a2 cos a0, and the
   unclamped voxels lie in the thin shell |s(eta T1 x)| < sqrt(eps): the strongest peaks of the
   field's DFT (Hann window, zero-padded 2x) are the gyroid's {211} reflections, the 12 vectors
   c R (c a signed permutation of (2, 1, 1), R the rows of eta T1). The rows R are those of the
   triple of peaks, read as (2,1,1), (1,2,1), (1,1,2), that puts the most peaks on the family
   (within TOL rad/unit), refined by least squares over every peak it matches.
3. The peaks fix R up to an order and signs of its rows; 6 of the 48 are the field's symmetries
   (spec/fit.md), and one row order and sign pattern of each of the other 7 classes is tried:
   Levenberg-Marquardt on the one-sided residual max(0, nu(R x) - eta f(x)) over the unclamped
   voxels (nu(eta T1 x) <= eta f(x) there, with equality where the product term vanishes), the
   candidate of least residual kept.
4. T2: w(a)^2's strongest reflections are {200}: the three strongest peaks off T1's lattice
   (aliases included) read as 2 R2's rows, when three are there.
5. T3: how many of the 40 strongest peaks off T1's lattice lie on T3's (integer combinations
   of its rows with coefficients up to 4, each coordinate within LATTICE_TOL), against how many
   lie on a random matrix's lattice (the mean over 50 drawn as T is): the route's limit.

    .venv/bin/python bench/porous.py [--size N] [--seeds 0 1 2 3 4] [--markdown]

Errors are in T's units (largest entry error modulo the symmetries).
"""

from __future__ import annotations

import argparse
import itertools
import sys
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT))

from sdflang import load  # noqa: E402
from sdflang.fit import sample  # noqa: E402

EPS, ETA, BOX = 0.1, 30.0, (-0.15, -0.15, -0.15, 0.15, 0.15, 0.15)
TOL = 14.0    # rad/unit: a peak matches a lattice point this close (the 2x-padded DFT's bin is 10.5 at 64^3)
C211 = np.array([c for c in itertools.product(range(-2, 3), repeat=3) if sorted(map(abs, c)) == [1, 1, 2]], float)
LATTICE_TOL = 0.08   # lattice coordinates this close to integers: a peak on a matrix's lattice
SMALL = np.array([c for c in itertools.product(range(-5, 6), repeat=3) if any(c)], float)
SIGNED_PERMS = [np.diag(s) @ np.eye(3)[list(p)] for p in itertools.permutations(range(3))
                for s in itertools.product((-1.0, 1.0), repeat=3)]
# one of each class of SIGNED_PERMS modulo the field's T1 symmetries (cyclic row shifts, the sign of all rows)
CLASSES = [np.diag((1.0, *s)) @ np.eye(3)[list(p)] for p in ((0, 1, 2), (1, 0, 2)) for s in itertools.product((-1.0, 1.0), repeat=2)]


def gyroid_s(a):
    return np.sin(a[:, 0]) * np.cos(a[:, 1]) + np.sin(a[:, 1]) * np.cos(a[:, 2]) + np.sin(a[:, 2]) * np.cos(a[:, 0])


def truth(seed: int) -> dict:
    rng = np.random.default_rng(seed)
    return {"eta": (ETA,), **{k: tuple(rng.uniform(-4.0, 7.0, 9)) for k in ("T1", "T2", "T3")}}


def peaks(vol: np.ndarray, h: float, count: int) -> np.ndarray:
    """The `count` strongest local maxima of |DFT| (one of each +-pair, DC left out), as
    frequencies (x, y, z) in rad/unit, strongest first."""
    from scipy.ndimage import maximum_filter

    n = vol.shape[0]
    w = np.hanning(n)
    F = (vol - vol.mean()) * w[:, None, None] * w[None, :, None] * w[None, None, :]
    m = 2 * n
    S = np.abs(np.fft.fftn(F, s=(m, m, m)))
    idx = np.argwhere((S == maximum_filter(S, size=3, mode="wrap")) & (S > 0))
    order = np.argsort(-S[tuple(idx.T)], kind="stable")[:4 * count]
    k = idx[order]
    k = np.where(k > m // 2, k - m, k)
    out: list[np.ndarray] = []
    for o in k[:, ::-1] * 2 * np.pi / (m * h):
        if o.any() and not any(np.allclose(o, -q) for q in out):
            out.append(o)
        if len(out) == count:
            break
    return np.array(out)


def lattice_distance(L: np.ndarray, p: np.ndarray, wrap: float) -> float:
    d = (L - p + wrap / 2) % wrap - wrap / 2
    return float(np.linalg.norm(d, axis=1).min())


def t1_from_peaks(P: np.ndarray) -> tuple[np.ndarray, int]:
    both = np.concatenate([P, -P])
    inv = np.linalg.inv(np.array([[2.0, 1, 1], [1, 2, 1], [1, 1, 2]]))
    best, best_R = -1, None
    for a, b, c in itertools.permutations(range(len(both)), 3):
        R = inv @ both[[a, b, c]]
        d = np.linalg.norm((C211 @ R)[:, None, :] - P[None, :, :], axis=2)
        m = int((d.min(axis=0) < TOL).sum())
        if m > best:
            best, best_R = m, R
    d = np.linalg.norm((C211 @ best_R)[:, None, :] - both[None, :, :], axis=2)
    near = d.min(axis=0) < TOL
    R = np.linalg.lstsq(C211[d.argmin(axis=0)[near]], both[near], rcond=None)[0]
    return R, best


def refine_t1(R0: np.ndarray, X: np.ndarray, G: np.ndarray) -> tuple[np.ndarray, float]:
    """Levenberg-Marquardt on max(0, nu(R x) - G) from R0 (analytic Jacobian)."""
    from scipy.optimize import least_squares

    def parts(v):
        a = X @ v.reshape(3, 3).T
        sn, cs = np.sin(a), np.cos(a)
        s = sn[:, 0] * cs[:, 1] + sn[:, 1] * cs[:, 2] + sn[:, 2] * cs[:, 0]
        ds = np.stack([cs[:, 0] * cs[:, 1] - sn[:, 2] * sn[:, 0], cs[:, 1] * cs[:, 2] - sn[:, 0] * sn[:, 1],
                       cs[:, 2] * cs[:, 0] - sn[:, 1] * sn[:, 2]], axis=1)
        return s * s - G, s, ds

    def res(v):
        return np.maximum(parts(v)[0], 0.0)

    def jac(v):
        r, s, ds = parts(v)
        J = (2.0 * s)[:, None, None] * ds[:, :, None] * X[:, None, :]
        return np.where((r > 0)[:, None], J.reshape(len(X), 9), 0.0)

    fit = least_squares(res, R0.ravel(), jac=jac, method="lm", xtol=1e-15, ftol=1e-15, gtol=1e-15, max_nfev=400)
    return fit.x.reshape(3, 3), float(np.sum(fit.fun ** 2))


def on_lattice(A: np.ndarray, Q: np.ndarray) -> int:
    """How many of the frequencies Q are c A with c integer (|c| <= 4, within LATTICE_TOL each)."""
    C = np.linalg.solve(A.T, Q.T).T
    return int(((np.abs(C - np.round(C)) < LATTICE_TOL).all(axis=1) & (np.abs(np.round(C)).max(axis=1) <= 4)).sum())


def error_mod_symmetry(R: np.ndarray, A: np.ndarray) -> float:
    return min(float(np.abs(Pm @ R - A).max()) for Pm in SIGNED_PERMS) / ETA


def run(seed: int, n: int) -> dict:
    program = load(ROOT / "examples" / "dataset" / "porous_28d.sdf")
    params = truth(seed)
    A = [ETA * np.array(params[k]).reshape(3, 3) for k in ("T1", "T2", "T3")]
    vol = sample(program, "porous_28d", params, BOX, (n, n, n))   # (z, y, x)
    t0 = time.perf_counter()
    h = (BOX[3] - BOX[0]) / n
    top = float(vol.max())
    eta = EPS / top
    P = peaks(vol, h, 16)
    R, matched = t1_from_peaks(P)
    spectral_t1 = error_mod_symmetry(R, A[0])
    unclamped = vol < top * (1 - 1e-12)
    c = (np.arange(n) + 0.5) * h + BOX[0]
    zz, yy, xx = np.meshgrid(c, c, c, indexing="ij")
    X = np.stack([xx[unclamped], yy[unclamped], zz[unclamped]], axis=1)
    G = eta * vol[unclamped]
    pick = np.random.default_rng(0).permutation(len(X))[:8000]
    fits = [refine_t1(Pm @ R, X[pick], G[pick]) for Pm in CLASSES]
    R1 = min(fits, key=lambda f: f[1])[0]
    refined_t1 = error_mod_symmetry(R1, A[0])
    wrap = 2 * np.pi / h
    Q = peaks(vol, h, 60)
    L1 = SMALL @ R1
    off = np.array([lattice_distance(L1, q, wrap) > TOL for q in Q])
    Q = Q[off]
    t2 = error_mod_symmetry(Q[:3] / 2, A[1]) if len(Q) >= 3 else float("nan")
    seen3 = on_lattice(A[2], Q[:40])
    rng = np.random.default_rng(1000 + seed)
    chance = float(np.mean([on_lattice(ETA * rng.uniform(-4.0, 7.0, (3, 3)), Q[:40]) for _ in range(50)]))
    return {"seed": seed, "size": n, "eta_error": abs(eta - ETA), "unclamped_share": float(unclamped.mean()),
            "t1_peaks_matched": matched, "t1_spectral_error": spectral_t1, "t1_refined_error": refined_t1,
            "t2_spectral_error": t2, "t3_peaks": seen3, "t3_chance": chance, "seconds": time.perf_counter() - t0}


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--size", type=int, default=64)
    ap.add_argument("--seeds", type=int, nargs="+", default=[0, 1, 2, 3, 4])
    ap.add_argument("--markdown", action="store_true")
    args = ap.parse_args()
    rows = [run(s, args.size) for s in args.seeds]
    if args.markdown:
        print("| truth (seed) | eta error | T1 peaks on {211} | T1 error, spectral | T1 error, refined | "
              "T2 error, spectral | T3 peaks among 40 (chance) | seconds |")
        print("|---|---:|---:|---:|---:|---:|---:|---:|")
        for r in rows:
            print(f"| {r['seed']} | {r['eta_error']:.1e} | {r['t1_peaks_matched']}/16 | {r['t1_spectral_error']:.3f} | "
                  f"{r['t1_refined_error']:.1e} | {r['t2_spectral_error']:.2f} | {r['t3_peaks']} ({r['t3_chance']:.1f}) | {r['seconds']:.1f} |")
    else:
        for r in rows:
            print(r)


if __name__ == "__main__":
    main()
