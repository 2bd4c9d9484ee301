"""`sdfc fit --method spectral`: the seed's Porous field recovered from the spectrum of a sampled
volume (spec/fit.md, "The spectral method").

The method applies to an entry that computes f(x) = min(eps, nu(eta T1 x) + w(eta T2 x)
nu(eta T3 x)) / eta (seed eq. 28-30; examples/dataset/porous_28d.sdf) with one float param eta
and three mat3 params T1, T2, T3, in that order; `porous_form` checks that numerically. The
stages, each documented in spec/fit.md:

1. eta from the plateau: max(f) = eps / eta.
2. T1 from the gyroid's {211} reflections, the strongest peaks of the volume's DFT, then
   Levenberg-Marquardt on the one-sided residual max(0, nu(eta T1 x) - eta f(x)) over the
   unclamped voxels, from each row order and sign pattern the peaks cannot tell apart.
3. T2 from w's {200} reflections, three of the strongest peaks off T1's lattice; T3 from the
   {211} family among the peaks off both.
4. Levenberg-Marquardt on the whole field (T1 fixed, then every matrix free) from each of the
   row orders and signs of T2 and T3; the candidates' params are scored by the fit's own loss,
   and the next triple of peaks is tried for T2 until one converges.
"""

from __future__ import annotations

import itertools
import math
from dataclasses import dataclass

import numpy as np

from .diagnostics import error

TOL_BINS = 1.34         # a DFT peak matches a predicted frequency this many bins of the padded DFT away
T1_PEAKS = 16           # the strongest peaks searched for T1's {211} family
OFF_PEAKS = 80          # the strongest peaks from which those off T1's lattice are taken
T2_PEAKS = 5            # T2's three {200} peaks are sought among this many strongest off T1's lattice
T3_PEAKS = 30           # the strongest peaks off T1's and T2's lattices searched for T3's {211} family
LM_POINTS = 6000        # unclamped and as many clamped voxels in each Levenberg-Marquardt fit
SHORT_NFEV, LONG_NFEV = 40, 400   # a candidate's first Levenberg-Marquardt run, and the best ones' continuation
LONG_RUNS = 4           # candidates continued after the short runs
FORM_POINTS = 4096      # points at which porous_form compares the entry with the formula

C211 = np.array([c for c in itertools.product(range(-2, 3), repeat=3) if sorted(map(abs, c)) == [1, 1, 2]], float)
SMALL = np.array([c for c in itertools.product(range(-5, 6), repeat=3) if any(c)], float)
SMALL2 = np.array([c for c in itertools.product(range(-2, 3), repeat=3) if any(c)], float)
GYROID_211 = np.linalg.inv(np.array([[2.0, 1, 1], [1, 2, 1], [1, 1, 2]]))
# one of each class of the row orders and signs modulo the field's symmetries (spec/fit.md,
# "Symmetries of the params"): T1, T3 (cyclic shifts, the sign of all rows) 8 classes; T2 (every
# permutation, the sign of all rows) 4
CLASSES_NU = [np.diag((1.0, *s)) @ np.eye(3)[list(p)] for p in ((0, 1, 2), (1, 0, 2))
              for s in itertools.product((-1.0, 1.0), repeat=2)]
CLASSES_W = [np.diag((1.0, *s)) for s in itertools.product((-1.0, 1.0), repeat=2)]


@dataclass
class PorousForm:
    eta: str
    mats: tuple[str, str, str]
    eps: float


def _gyroid(a):
    sn, cs = np.sin(a), np.cos(a)
    s = sn[:, 0] * cs[:, 1] + sn[:, 1] * cs[:, 2] + sn[:, 2] * cs[:, 0]
    ds = np.stack([cs[:, 0] * cs[:, 1] - sn[:, 2] * sn[:, 0], cs[:, 1] * cs[:, 2] - sn[:, 0] * sn[:, 1],
                   cs[:, 2] * cs[:, 0] - sn[:, 1] * sn[:, 2]], axis=1)
    return s, ds


def _w(a):
    sn, cs = np.sin(a), np.cos(a)
    t = sn[:, 0] * sn[:, 1] + sn[:, 1] * sn[:, 2] + sn[:, 2] * sn[:, 0]
    dt = np.stack([cs[:, 0] * (sn[:, 1] + sn[:, 2]), cs[:, 1] * (sn[:, 0] + sn[:, 2]), cs[:, 2] * (sn[:, 0] + sn[:, 1])],
                  axis=1)
    return t, dt


def porous_g(X, A1, A2, A3):
    """nu(A1 x) + w(A2 x) nu(A3 x) at the points X (N, 3)."""
    s1, _ = _gyroid(X @ A1.T)
    t2, _ = _w(X @ A2.T)
    s3, _ = _gyroid(X @ A3.T)
    return s1 * s1 + t2 * t2 * s3 * s3


def porous_form(program, entry: str, bounds) -> PorousForm:
    """The entry's eta, T1, T2, T3 and eps, when it computes the Porous field; else an error that
    says why. Checked at FORM_POINTS points of the box at the params' defaults and at one set drawn
    in their ranges: the entry within 1e-9 (relative) of min(eps, g) / eta, eps read off its plateau."""
    floats = [p for p in program.params if p.type.size == 1]
    mats = [p for p in program.params if p.type.size == 9]
    if len(floats) != 1 or len(mats) != 3 or len(program.params) != 4:
        raise error("--method spectral fits the seed's Porous field min(eps, nu(eta T1 p) + w(eta T2 p) nu(eta T3 p)) "
                    "/ eta: its program has one float param (eta) and three mat3 params (T1, T2, T3); "
                    f"{program.path} has {', '.join(f'{p.name}: {p.type}' for p in program.params) or 'none'}")
    rng = np.random.default_rng(0)
    lo, hi = np.array(bounds[:3]), np.array(bounds[3:])
    pts = lo + (hi - lo) * rng.uniform(0.0, 1.0, (FORM_POINTS, 3))
    sets = [program.param_values(None)]
    if all(p.lo is not None for p in program.params):
        sets.append({p.name: tuple(float(v) for v in rng.uniform(p.lo, p.hi)) for p in program.params})
    eps = None
    for values in sets:
        eta = values[floats[0].name][0]
        A = [eta * np.array(values[m.name]).reshape(3, 3) for m in mats]
        f = program.evaluate(pts, entry=entry, params=values, double=True)
        g = porous_g(pts, *A)
        plateau = float(np.max(f)) * eta
        model = np.minimum(plateau, g) / eta
        if not (eta != 0 and np.all(np.isfinite(f)) and np.max(np.abs(model - f)) <= 1e-9 * max(float(np.max(np.abs(f))), 1e-300)
                and np.mean(g >= plateau) > 0.01):
            raise error(f"--method spectral: entry '{entry}' is not the Porous field min(eps, nu(eta T1 p) + "
                        f"w(eta T2 p) nu(eta T3 p)) / eta of its params {floats[0].name}, "
                        f"{', '.join(m.name for m in mats)} (seed eq. 28-30): compared at {FORM_POINTS} points")
        eps = plateau if eps is None else eps
    return PorousForm(floats[0].name, tuple(m.name for m in mats), eps)


# --- peaks -----------------------------------------------------------------------------------------
def peaks(values: np.ndarray, spacing, count: int) -> np.ndarray:
    """The `count` strongest local maxima of the DFT's magnitude of values (nz, ny, nx) on a grid
    of `spacing` (x, y, z, or one number; Hann window, zero-padded 2x; one of each +- pair, DC
    left out) as frequencies (x, y, z) in rad/unit, strongest first."""
    from scipy.ndimage import maximum_filter

    nz, ny, nx = values.shape
    win = np.hanning(nz)[:, None, None] * np.hanning(ny)[None, :, None] * np.hanning(nx)[None, None, :]
    shape = (2 * nz, 2 * ny, 2 * nx)
    S = np.abs(np.fft.fftn((values - values.mean()) * win, s=shape, axes=(0, 1, 2)))
    idx = np.argwhere((S == maximum_filter(S, size=3, mode="wrap")) & (S > 0))
    order = np.argsort(-S[tuple(idx.T)], kind="stable")[:4 * count]
    k = idx[order]
    m = np.array(shape)
    k = np.where(k > m // 2, k - m, k)
    omega = k[:, ::-1] * (2 * np.pi / (m[::-1] * np.broadcast_to(np.asarray(spacing, dtype=np.float64), (3,))))
    out: list[np.ndarray] = []
    for o in omega:
        if o.any() and not any(np.allclose(o, -q) for q in out):
            out.append(o)
        if len(out) == count:
            break
    return np.array(out).reshape(-1, 3)


def _off_lattice(Q: np.ndarray, L: np.ndarray, wrap: np.ndarray, tol: float) -> np.ndarray:
    """The frequencies of Q farther than tol from every point of L, aliases (multiples of the
    sampling frequency `wrap` per axis) included."""
    keep = []
    for q in Q:
        d = (L - q + wrap / 2) % wrap - wrap / 2
        keep.append(np.linalg.norm(d, axis=1).min() > tol)
    return Q[np.array(keep, dtype=bool)] if len(Q) else Q


def gyroid_rows(P: np.ndarray, tol: float) -> tuple[np.ndarray | None, int]:
    """The rows R whose {211} family (c R, c a signed permutation of (2, 1, 1)) puts the most of
    the frequencies P within tol (R from a triple of them read as (2,1,1), (1,2,1), (1,1,2)),
    refined by least squares over every one it matches; and that count."""
    if len(P) < 3:
        return None, 0
    both = np.concatenate([P, -P])
    trip = np.array(list(itertools.permutations(range(len(both)), 3)))
    best, best_R = -1, None
    for chunk in np.array_split(trip, max(1, len(trip) // 20000)):
        R = np.einsum("ij,tjk->tik", GYROID_211, both[chunk])
        pred = np.einsum("cj,tjk->tck", C211, R)
        d = np.linalg.norm(pred[:, :, None, :] - P[None, None, :, :], axis=3)
        m = (d.min(axis=1) < tol).sum(axis=1)
        i = int(np.argmax(m))
        if m[i] > best:
            best, best_R = int(m[i]), R[i]
    d = np.linalg.norm((C211 @ best_R)[:, None, :] - both[None, :, :], axis=2)
    near = d.min(axis=0) < tol
    R = np.linalg.lstsq(C211[d.argmin(axis=0)[near]], both[near], rcond=None)[0]
    return R, best


# --- Levenberg-Marquardt -------------------------------------------------------------------------
def _lm(residual, jacobian, v0: np.ndarray, nfev: int):
    from scipy.optimize import least_squares

    fit = least_squares(residual, v0, jac=jacobian, method="lm", xtol=1e-15, ftol=1e-15, gtol=1e-15, max_nfev=nfev)
    return fit.x, float(np.sum(fit.fun ** 2))


def refine_t1(R0: np.ndarray, XU: np.ndarray, GU: np.ndarray) -> tuple[np.ndarray, float]:
    """eta T1 from R0: Levenberg-Marquardt on max(0, nu(R x) - G) over unclamped points (the
    product term is >= 0, so nu(eta T1 x) <= G there, with equality where it vanishes)."""
    def parts(v):
        s, ds = _gyroid(XU @ v.reshape(3, 3).T)
        return s * s - GU, s, ds

    def res(v):
        return np.maximum(parts(v)[0], 0.0)

    def jac(v):
        r, s, ds = parts(v)
        J = ((2.0 * s)[:, None, None] * ds[:, :, None] * XU[:, None, :]).reshape(len(XU), 9)
        return np.where((r > 0)[:, None], J, 0.0)

    v, cost = _lm(res, jac, R0.ravel(), LONG_NFEV)
    return v.reshape(3, 3), cost


def refine_all(A1, A2, A3, XU, GU, XC, eps: float, nfev: int, fix_a1: bool):
    """Levenberg-Marquardt on the whole field: g - G at unclamped points, max(0, eps - g) at
    clamped ones (the target's plateau: g >= eps there); T1 fixed or free."""
    X = np.concatenate([XU, XC])
    nu_ = len(XU)

    def split(v):
        if fix_a1:
            return A1, v[:9].reshape(3, 3), v[9:].reshape(3, 3)
        return v[:9].reshape(3, 3), v[9:18].reshape(3, 3), v[18:].reshape(3, 3)

    def parts(v):
        B1, B2, B3 = split(v)
        s1, ds1 = _gyroid(X @ B1.T)
        t2, dt2 = _w(X @ B2.T)
        s3, ds3 = _gyroid(X @ B3.T)
        return s1 * s1 + t2 * t2 * s3 * s3, (s1, ds1, t2, dt2, s3, ds3)

    def res(v):
        g, _ = parts(v)
        return np.concatenate([g[:nu_] - GU, np.maximum(eps - g[nu_:], 0.0)])

    def jac(v):
        g, (s1, ds1, t2, dt2, s3, ds3) = parts(v)
        blocks = [] if fix_a1 else [(2 * s1)[:, None, None] * ds1[:, :, None]]
        blocks += [(2 * t2 * s3 * s3)[:, None, None] * dt2[:, :, None], (2 * s3 * t2 * t2)[:, None, None] * ds3[:, :, None]]
        J = np.concatenate([(b * X[:, None, :]).reshape(len(X), 9) for b in blocks], axis=1)
        J[nu_:] *= -((eps - g[nu_:]) > 0).astype(np.float64)[:, None]
        return J

    v0 = np.concatenate([a.ravel() for a in ((A2, A3) if fix_a1 else (A1, A2, A3))])
    v, cost = _lm(res, jac, v0, nfev)
    return split(v), cost


# --- the method ----------------------------------------------------------------------------------
def _inpaint(values: np.ndarray, hidden: np.ndarray, fill: float) -> np.ndarray:
    """values with the hidden voxels replaced by the mean of their visible face neighbours (fill
    where none is visible): the validation voxels stay out of the DFT."""
    known = ~hidden
    v = np.where(known, values, 0.0)
    num, den = np.zeros_like(v), np.zeros_like(v)
    for axis in range(3):
        for shift in (-1, 1):
            num += np.roll(v, shift, axis)
            den += np.roll(known, shift, axis)
    out = values.copy()
    out[hidden] = np.where(den[hidden] > 0, num[hidden] / np.maximum(den[hidden], 1), fill)
    return out


def _in_range(T: np.ndarray, variants, lo: np.ndarray, hi: np.ndarray) -> np.ndarray:
    """The symmetric copy of T (row orders and signs in `variants`) nearest the declared range."""
    def excess(M):
        return float(np.sum(np.maximum(lo - M.ravel(), 0) + np.maximum(M.ravel() - hi, 0)))
    return min((V @ T for V in variants), key=excess)


CYCLIC = [s * np.eye(3)[list(p)] for p in ((0, 1, 2), (1, 2, 0), (2, 0, 1)) for s in (1.0, -1.0)]
EVERY_ORDER = [s * np.eye(3)[list(p)] for p in itertools.permutations(range(3)) for s in (1.0, -1.0)]


def run_spectral(tr, form: PorousForm) -> None:
    """The method on tr.problem's volume: each stage's candidates scored by tr.batch (the fit's
    loss), so the tracker keeps the best; every voxel but the validation points is data."""
    from .fit import cell_centers, grid_points

    problem = tr.problem
    vol, split, space = problem.volume, problem.split, problem.space
    values = vol.values
    origin, spacing = cell_centers(vol.bounds, vol.shape)
    spacing = np.asarray(spacing, dtype=np.float64)
    hidden = np.zeros(values.size, dtype=bool)
    hidden[split.val_index] = True
    hidden = hidden.reshape(values.shape)
    top = float(np.max(values[~hidden]))
    eta = form.eps / top
    unclamped = ~hidden & (values < top * (1 - 1e-12))
    pts = grid_points(origin, spacing, vol.shape)
    rng = np.random.default_rng(tr.settings.seed)
    iu = np.flatnonzero(unclamped.reshape(-1))
    ic = np.flatnonzero((~hidden & ~unclamped).reshape(-1))
    iu, ic = rng.permutation(iu)[:LM_POINTS], rng.permutation(ic)[:LM_POINTS]
    XU, GU, XC = pts[iu], eta * values.reshape(-1)[iu], pts[ic]
    dft = _inpaint(values, hidden, top)
    wrap = 2 * np.pi / spacing
    tol = TOL_BINS * float(np.max(wrap / (2 * np.array(vol.shape))))   # the padded DFT's bin

    base = {k: np.array(v, dtype=np.float64) for k, v in space.base.items()}

    info = {p.name: p for p in problem.program.params}

    def record(A1, A2, A3) -> None:
        vals = dict(space.base)
        vals[form.eta] = (eta,)
        for name, A, variants in zip(form.mats, (A1, A2, A3), (CYCLIC, EVERY_ORDER, CYCLIC)):
            p = info[name]
            T = _in_range(A / eta, variants, np.array(p.lo), np.array(p.hi))
            vals[name] = tuple(float(x) for x in np.clip(T.ravel(), p.lo, p.hi))
        tr.batch([space.u(vals)])

    A_init = [eta * base[m].reshape(3, 3) for m in form.mats]
    R, _ = gyroid_rows(peaks(dft, spacing, T1_PEAKS), tol)
    if R is None or len(XU) < 9:
        return
    tr._check()
    A1 = min((refine_t1(C @ R, XU, GU) for C in CLASSES_NU), key=lambda f: f[1])[0]
    record(A1, *A_init[1:])
    Q = _off_lattice(peaks(dft, spacing, OFF_PEAKS), SMALL @ A1, wrap, tol)
    triples = sorted(itertools.combinations(range(min(len(Q), T2_PEAKS)), 3), key=lambda t: (sum(t), t))
    for triple in triples:   # w's {200} peaks: the strongest three off T1's lattice, else the next triple
        A2 = Q[list(triple)] / 2
        rest = np.delete(Q, list(triple), axis=0)
        A3, _ = gyroid_rows(_off_lattice(rest, SMALL2 @ A2, wrap, tol)[:T3_PEAKS], tol)
        if A3 is None:
            continue
        record(A1, A2, A3)
        runs = []
        hu, hc = len(XU) // 2, len(XC) // 2    # the short runs on half the voxels
        for C2 in CLASSES_W:
            for C3 in CLASSES_NU:
                tr._check()
                runs.append(refine_all(A1, C2 @ A2, C3 @ A3, XU[:hu], GU[:hu], XC[:hc], form.eps, SHORT_NFEV,
                                       fix_a1=True))
        runs.sort(key=lambda r: r[1])
        for (B1, B2, B3), _ in runs[:LONG_RUNS]:
            tr._check()
            (B1, B2, B3), cost = refine_all(B1, B2, B3, XU, GU, XC, form.eps, LONG_NFEV, fix_a1=False)
            if math.isfinite(cost):
                record(B1, B2, B3)
