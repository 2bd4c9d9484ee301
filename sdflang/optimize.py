"""The optimizers of `sdfc fit`: a tracker over a problem's batched loss (evaluations, the best
point of each stage and of the final loss, the time and evaluation limits, progress), and the
drivers of CMA-ES (the ``cma`` package), Powell, basin-hopping and SHGO (SciPy), each with the
coarse stages of spec/fit.md before the final loss. The problems, losses and volumes are in
:mod:`sdflang.fit`, which re-exports this module's API.
"""

from __future__ import annotations

import contextlib
import math
import time
from dataclasses import dataclass, field
from typing import TYPE_CHECKING

import numpy as np

from .diagnostics import error
from .tables import FIT_METHODS as METHODS

PENALTY = 1e3                                  # the loss of a candidate that cannot be evaluated or rendered

if TYPE_CHECKING:
    from .fit import Problem

LBFGS_STARTS = 64                              # lbfgs: random points scored on the coarsest loss per restart
LBFGS_SCAN = 32                                # lbfgs: points per line scanned along a component (at the final stage's start and at a local minimum)
STALL, STALL_EVALS = 1e-9, 5                    # lbfgs: a run ends when 5 evaluations in a row gain < 1e-9 in log10 loss
AS_LINE = 32                                   # image fits, powell: points per line search (one batch)
AS_XTOL = 1e-8                                 # image fits, powell: the final stage's Brent tolerance (unit-cube units)
SCAN_GAIN = 1e-3                               # lbfgs: a scanned point this much lower (log10 loss) is a new start
COARSE_GENERATIONS = (50, 25)                  # CMA-ES generations per coarse stage: at most 50 + 25 d
SHGO_MAX_DIM = 10                              # SHGO triangulates its samples: not beyond this


# --- the optimizers --------------------------------------------------------------------------------
class _TimeUp(Exception):
    pass


class _Stalled(Exception):
    """lbfgs: a local run stopped gaining (STALL)."""


class _StageEnd(Exception):
    pass


class _Converged(Exception):
    pass


@dataclass
class FitSettings:
    method: str = "cmaes"
    time_limit: float = math.inf    # seconds: a cap (the budget is max_evals)
    seed: int = 0
    popsize: int | None = None      # CMA-ES: default 4 + floor(3 ln d)
    sigma0: float = 0.25            # CMA-ES: initial step, in units of each param's range
    max_evals: int | None = None
    tol: float | None = None        # stop when the loss reaches this (default: per loss, spec/fit.md)
    blur: tuple[float, ...] = (4.0, 2.0, 1.0)   # coarse stages of Fourier losses, in frequency bins
    coarse_share: float = 0.5       # the coarse stages of one pass take at most this share of the time left


@dataclass
class FitResult:
    u: np.ndarray
    loss: float
    evaluations: int
    iterations: int
    seconds: float
    stopped: str                    # converged | finished | time-limit | max-evals | interrupted
    curve: list = field(default_factory=list)
    restarts: int = 0
    grad_evals: int = 0             # evaluations with the exact gradient (lbfgs)


class Tracker:
    """Counts evaluations, keeps the best point of the current stage and of the final (sharp)
    loss, enforces the limits, reports progress."""

    def __init__(self, problem: Problem, settings: FitSettings, tol: float, on_progress=None):
        self.problem, self.settings, self.tol = problem, settings, tol
        self.on_progress = on_progress
        self.final_u = problem.space.u(problem.space.base)
        self.final = math.inf
        self.best_u, self.best = self.final_u.copy(), math.inf
        self.pending: list[np.ndarray] = []   # coarse-stage optima not yet scored by the final loss
        self.evals = 0
        self.iterations = 0
        self.curve: list = []
        self.stage_end = self.stage_end_evals = math.inf
        self.restarts = 0
        self.grad_evals = 0
        self.t0 = time.perf_counter()

    def elapsed(self) -> float:
        return time.perf_counter() - self.t0

    def stage(self, blur: float, seconds: float = math.inf, evals: float = math.inf) -> None:
        """Start a stage: the loss with this blur (0: the final loss) for at most `seconds` and
        `evals` evaluations."""
        if self.problem.blur > 0 and self.best < math.inf:
            self.pending.append(self.best_u.copy())
        self.problem.blur = blur
        self.stage_end = self.elapsed() + seconds if blur > 0 else math.inf
        self.stage_end_evals = self.evals + evals if blur > 0 else math.inf
        if blur > 0:
            self.best, self.best_u = math.inf, self.final_u.copy()
        else:
            self.best, self.best_u = self.final, self.final_u.copy()

    def batch(self, U) -> np.ndarray:
        self._check()
        U = np.clip(np.atleast_2d(np.asarray(U, dtype=np.float64)), 0.0, 1.0)
        losses = self.problem.batch(U)
        self._record(U, losses)
        return losses

    def _check(self) -> None:
        """Before an evaluation: the run's limits, then the stage's."""
        if self.elapsed() > self.settings.time_limit:
            raise _TimeUp
        if self.settings.max_evals is not None and self.evals >= self.settings.max_evals:
            raise _TimeUp("max-evals")
        if self.elapsed() > self.stage_end or self.evals >= self.stage_end_evals:
            raise _StageEnd

    def exact(self, u):
        """The loss at u (the current stage's) and its exact gradient (fit_grad: the IR's
        derivatives, volume targets), one evaluation."""
        from .fit_grad import loss_and_grad

        self._check()
        u = np.clip(np.asarray(u, dtype=np.float64), 0.0, 1.0)
        loss, grad = loss_and_grad(self.problem, u)
        loss = loss if math.isfinite(loss) else PENALTY
        self.grad_evals += 1
        self._record(u[None], np.array([loss]))
        return loss, grad

    def _record(self, U, losses) -> None:
        self.evals += len(U)
        self.iterations += 1
        i = int(np.argmin(losses))
        if losses[i] < self.best:
            self.best, self.best_u = float(losses[i]), U[i].copy()
            self.curve.append([self.evals, round(self.elapsed(), 4), self.best, self.problem.blur])
            if self.problem.blur == 0:
                self.final, self.final_u = self.best, self.best_u.copy()
        if self.on_progress is not None:
            self.on_progress(self)
        if self.problem.blur == 0 and self.final <= self.tol:
            raise _Converged

    def one(self, u) -> float:
        return float(self.batch([u])[0])

    def value_and_grad(self, u, h: float = 1e-7):
        """The loss and its central-difference gradient (one-sided at the bounds), as one batch."""
        u = np.clip(np.asarray(u, dtype=np.float64), 0.0, 1.0)
        d = len(u)
        plus = np.minimum(u + h, 1.0)
        minus = np.maximum(u - h, 0.0)
        U = np.repeat(u[None], 2 * d + 1, axis=0)
        U[1:d + 1][np.arange(d), np.arange(d)] = plus
        U[d + 1:][np.arange(d), np.arange(d)] = minus
        L = self.batch(U)
        grad = (L[1:d + 1] - L[d + 1:]) / np.where(plus - minus > 0, plus - minus, 1.0)
        return float(L[0]), grad

    def settle(self) -> None:
        """Score the coarse stages' optima that the final loss has not seen (after a stop)."""
        if self.problem.blur > 0 and self.best < math.inf:
            self.pending.append(self.best_u.copy())
        self.problem.blur = 0.0
        if self.pending:
            U = np.array(self.pending)
            self.pending = []
            losses = self.problem.batch(U)
            self.evals += len(U)
            i = int(np.argmin(losses))
            if losses[i] < self.final:
                self.final, self.final_u = float(losses[i]), U[i].copy()
                self.curve.append([self.evals, round(self.elapsed(), 4), self.final, 0.0])


def default_max_evals(kind: str, dim: int) -> int:
    """The default budget: 10000 + 2000 d evaluations of a volume loss, 500 + 100 d renders of an
    image target (spec/fit.md)."""
    return 10000 + 2000 * dim if kind == "volume" else 500 + 100 * dim


def default_tol(problem: Problem) -> float:
    """The loss at which a fit counts as exact: relative squared error 1e-20 (l2), log10 -20 (fourier;
    rounding in the float64 DFTs leaves about -22), -12 for images."""
    if problem.kind == "image":
        return -12.0
    return 1e-20 if problem.loss == "l2" else -20.0


def run_fit(problem: Problem, settings: FitSettings, on_progress=None) -> FitResult:
    """Minimize the problem's loss from its space's init values. A KeyboardInterrupt (Ctrl-C)
    stops the search: the result holds the best point so far, with stopped="interrupted"."""
    if settings.method not in METHODS:
        raise error(f"--method '{settings.method}': choose one of {', '.join(METHODS)}")
    tol = settings.tol if settings.tol is not None else default_tol(problem)
    stages = tuple(b for b in settings.blur if b > 0) if problem.loss == "fourier" else ()
    tr = Tracker(problem, settings, tol, on_progress)
    stopped = "finished"
    x0 = tr.final_u.copy()
    try:
        tr.stage(0.0)
        tr.batch([x0])
        driver = {"cmaes": _cmaes, "powell": _powell, "basinhopping": _basinhopping, "shgo": _shgo,
                  "lbfgs": _lbfgs, "spectral": _spectral}[settings.method]
        driver(tr, x0, settings, stages)
    except _TimeUp as exc:
        stopped = "max-evals" if exc.args else "time-limit"
    except _Converged:
        stopped = "converged"
    except KeyboardInterrupt:
        stopped = "interrupted"
    try:
        tr.settle()
    except KeyboardInterrupt:
        stopped = "interrupted"
    return FitResult(tr.final_u, tr.final, tr.evals, tr.iterations, tr.elapsed(), stopped, tr.curve, tr.restarts,
                     tr.grad_evals)


def _coarse(tr: Tracker, s: FitSettings, stages, x, run_stage) -> np.ndarray:
    """The coarse stages: each blur in turn from the last one's best, sharing coarse_share of the
    evaluations left under max_evals (then time does not end a stage: the run is reproducible),
    else of the time left; returns the best point of the last stage (the start of the final stage)."""
    if not stages:
        return x
    share = share_evals = math.inf
    if s.max_evals is not None:
        share_evals = s.coarse_share * max(0, s.max_evals - tr.evals) / len(stages)
    elif math.isfinite(s.time_limit):
        share = s.coarse_share * max(0.0, s.time_limit - tr.elapsed()) / len(stages)
    for i, blur in enumerate(stages):
        tr.stage(blur, share, share_evals)
        tr.batch([x])
        try:
            run_stage(x, i)
        except _StageEnd:
            pass
        x = tr.best_u.copy()
    tr.stage(0.0)
    return x


def _cma_run(tr: Tracker, x0, sigma: float, popsize: int, seed: int, coarse: bool = False) -> None:
    import warnings

    with warnings.catch_warnings():
        warnings.simplefilter("ignore")  # cma warns that matplotlib (for its plots) is missing
        import cma

        d = len(x0)
        tol = (1e-4, 1e-4) if coarse else (1e-14, 1e-13)  # a coarse stage only needs the basin
        opts = {"bounds": [0.0, 1.0], "popsize": popsize, "seed": seed, "verbose": -9, "tolfun": tol[0],
                "tolx": tol[1], "tolfunhist": tol[0], "maxiter": COARSE_GENERATIONS[0] + COARSE_GENERATIONS[1] * d if coarse else 10 ** 9}
        # cma needs two dimensions: a 1-D problem gets a dummy second one that the loss ignores
        start = list(x0) + ([0.5] if d == 1 else [])
        es = cma.CMAEvolutionStrategy(start, sigma, opts)
        while not es.stop():
            X = np.array(es.ask())
            L = tr.batch(X[:, :d])
            es.tell(list(X), list(L))


def _cmaes(tr: Tracker, x0, s: FitSettings, stages) -> None:
    """CMA-ES in the unit cube, every population one batch. A pass runs the coarse stages and then
    the final loss, each from the last one's best with half the step size; restarts double the
    population (IPOP) and start from a uniformly random point (default_rng(seed))."""
    d = len(x0)
    rng = np.random.default_rng(s.seed)
    base_pop = s.popsize or 4 + int(3 * math.log(max(d, 1)))
    x = np.asarray(x0, dtype=np.float64)
    for restart in range(13):
        tr.restarts = restart
        pop = base_pop * 2 ** restart
        seed = s.seed * 1000 + restart * 10 + 1
        x = _coarse(tr, s, stages, x, lambda xs, i, p=pop, sd=seed: _cma_run(tr, xs, s.sigma0 * 0.5 ** i, p, sd + i, True))
        _cma_run(tr, x, s.sigma0 * 0.5 ** len(stages), pop, seed + 9)
        x = rng.uniform(0.0, 1.0, d)


def _lbfgs(tr: Tracker, x0, s: FitSettings, stages) -> None:
    """L-BFGS-B with exact gradients (volume targets), multistart: each pass runs L-BFGS-B on the
    coarse stages' losses in turn (their gradients too: fit_grad.amplitude_loss_grad), then on
    the final loss, each from the last one's best (with line scans at a local minimum:
    _lbfgs_scanned); later passes start from the best of LBFGS_STARTS uniformly random points
    (default_rng(seed)) on the coarsest loss, until a limit or convergence."""
    from scipy.optimize import minimize

    d = len(x0)
    rng = np.random.default_rng(s.seed)
    x = np.asarray(x0, dtype=np.float64)
    bounds = [(0.0, 1.0)] * d
    coarse = {"ftol": 1e-6, "gtol": 1e-8, "maxiter": 200}   # a coarse stage only needs the basin
    final = {"ftol": 0.0, "gtol": 0.0, "maxiter": 2000, "maxfun": 10 ** 6}

    def run_stage(xs, i):
        minimize(tr.exact, xs, method="L-BFGS-B", jac=True, bounds=bounds, options=coarse)

    for restart in range(10 ** 6):
        tr.restarts = restart
        if restart and stages:  # the best of a batch of random points on the coarsest loss
            U = rng.uniform(0.0, 1.0, (LBFGS_STARTS, d))
            tr.stage(stages[0])
            x = U[int(np.argmin(tr.batch(U)))]
            tr.stage(0.0)
        x = _coarse(tr, s, stages, x, run_stage)
        _lbfgs_scanned(tr, x, bounds, final)
        if not stages:
            x = rng.uniform(0.0, 1.0, d)


def _axis_points(x, j: int) -> np.ndarray:
    """LBFGS_SCAN copies of x whose component j runs over evenly spaced points of [0, 1]."""
    U = np.repeat(np.asarray(x, dtype=np.float64)[None], LBFGS_SCAN, axis=0)
    U[:, j] = (np.arange(LBFGS_SCAN) + 0.5) / LBFGS_SCAN
    return U


def _scan(tr: Tracker, x) -> np.ndarray:
    """x moved, component by component, to the best of LBFGS_SCAN evenly spaced points of its
    line (one batch each) where that is lower."""
    x = np.array(x, dtype=np.float64)
    fx = tr.one(x)
    for j in range(len(x)):
        U = _axis_points(x, j)
        L = tr.batch(U)
        k = int(np.argmin(L))
        if L[k] < fx:
            x, fx = U[k], float(L[k])
    return x


class _LinearRun:
    """One L-BFGS-B run on the loss itself (`10^loss` for the log10 Fourier loss), scaled by its
    first value; it keeps its best point and raises _Stalled after STALL_EVALS evaluations in a
    row that gain less than STALL in log10 loss."""

    def __init__(self, tr: Tracker):
        self.tr, self.logged = tr, tr.problem.loss != "l2"  # l2 is the squared error itself
        self.first = None
        self.best, self.best_u, self.since = math.inf, None, 0

    def __call__(self, u):
        loss, grad = self.tr.exact(u)
        lg = loss if self.logged else math.log10(max(loss, 1e-300))
        if self.first is None:
            self.first = lg
        if lg < self.best - STALL:
            self.best, self.best_u, self.since = lg, np.array(u, dtype=np.float64), 0
        else:
            self.since += 1
            if self.since >= STALL_EVALS:
                raise _Stalled
        scale = 10.0 ** -self.first
        if self.logged:
            v = 10.0 ** lg * scale
            return v, v * math.log(10.0) * grad
        return loss * scale, grad * scale


def _lbfgs_scanned(tr: Tracker, x, bounds, options) -> None:
    """L-BFGS-B on the final loss from x after one scan of its lines (_scan); where it stops short
    of convergence (a local minimum), the line through its end along each component in turn is
    scanned (LBFGS_SCAN points, one batch), and L-BFGS-B runs again from a point that is lower by
    SCAN_GAIN, until no scan finds one: Powell-like line searches that leave a basin a gradient
    step cannot."""
    from scipy.optimize import minimize

    def local(u):
        run = _LinearRun(tr)
        with contextlib.suppress(_Stalled):
            minimize(run, u, method="L-BFGS-B", jac=True, bounds=bounds, options=options)
        return np.clip(run.best_u, 0.0, 1.0), run.best if run.logged else 10.0 ** run.best

    x, fx = local(_scan(tr, x))
    improved = True
    while improved:
        improved = False
        for j in range(len(x)):
            U = _axis_points(x, j)
            L = tr.batch(U)
            k = int(np.argmin(L))
            if L[k] < fx - SCAN_GAIN:
                x, fx = local(U[k])
                improved = True


def _spectral(tr: Tracker, x0, s: FitSettings, stages) -> None:
    """The Porous field from the volume's spectrum (fit_spectral): no coarse stages."""
    from .fit_spectral import run_spectral

    tr.stage(0.0)
    run_spectral(tr, tr.problem.spectral)


def _powell(tr: Tracker, x0, s: FitSettings, stages) -> None:
    """Powell's method through the coarse stages, then on the final loss, restarted from its best
    point while that still improves; SciPy's on a volume, _powell_scanned on an image."""
    from scipy.optimize import minimize

    d = len(x0)
    opts = {"xtol": 1e-12, "ftol": 1e-15, "maxiter": 10 ** 6, "maxfev": 10 ** 9}

    def run(x, i=None):
        if tr.problem.kind == "image":
            _powell_scanned(tr, x, None if i is not None else AS_XTOL)
        else:
            minimize(tr.one, x, method="Powell", bounds=[(0.0, 1.0)] * d, options=opts)

    x = _coarse(tr, s, stages, np.asarray(x0, dtype=np.float64), run)
    best = math.inf
    while True:
        run(x)
        if not tr.final < best - 1e-12 * max(1.0, abs(best)):
            return
        best, x = tr.final, tr.final_u.copy()
        tr.restarts += 1


def _powell_scanned(tr: Tracker, x, xtol: float) -> None:
    """Powell's conjugate directions whose line searches cover the whole segment of the line
    inside the box: AS_LINE evenly spaced points (one batch), then a bounded Brent search between
    the best one's neighbours (to xtol); until a round of d searches gains less than 1e-9 of the
    loss (relative). For image losses, which keep many local minima at every blur: SciPy's
    bounded Powell takes the first minimum its golden section finds on each segment."""
    from scipy.optimize import minimize_scalar

    d = len(x)
    dirs = list(np.eye(d))
    x = np.clip(np.asarray(x, dtype=np.float64), 0.0, 1.0)
    fx = tr.one(x)

    def line(x, fx, v):
        with np.errstate(divide="ignore", invalid="ignore"):
            a, b = (0.0 - x) / v, (1.0 - x) / v
        lo = float(np.max(np.where(v != 0, np.minimum(a, b), -np.inf)))
        hi = float(np.min(np.where(v != 0, np.maximum(a, b), np.inf)))
        if not hi > lo:
            return x, fx
        t = lo + (np.arange(AS_LINE) + 0.5) * (hi - lo) / AS_LINE
        L = tr.batch(x[None] + t[:, None] * v[None])
        k = int(np.argmin(L))
        if not L[k] < fx:
            if (L == fx).all():
                return x, fx         # flat (an empty image, say): nothing for Brent to refine
            t, L, k = np.append(t, 0.0), np.append(L, fx), AS_LINE
        if xtol is None:
            return np.clip(x + t[k] * v, 0.0, 1.0), float(L[k])
        r = minimize_scalar(lambda s: tr.one(x + s * v), bounds=(max(lo, t[k] - (hi - lo) / AS_LINE),
                            min(hi, t[k] + (hi - lo) / AS_LINE)), method="bounded", options={"xatol": xtol})
        if r.fun < L[k]:
            return np.clip(x + r.x * v, 0.0, 1.0), float(r.fun)
        return np.clip(x + t[k] * v, 0.0, 1.0), float(L[k])

    while True:
        x0, f0 = x.copy(), fx
        gains = []
        for v in dirs:
            x, f = line(x, fx, v)
            gains.append(fx - f)
            fx = f
        if not f0 - fx > 1e-9 * max(1.0, abs(f0)):
            return
        v = x - x0
        if np.linalg.norm(v) > 0:
            dirs.pop(int(np.argmax(gains)))
            dirs.append(v / np.linalg.norm(v))
            x, fx = line(x, fx, dirs[-1])


def _lbfgsb(d: int) -> dict:
    return {"method": "L-BFGS-B", "jac": True, "bounds": [(0.0, 1.0)] * d,
            "options": {"ftol": 1e-15, "gtol": 1e-14, "maxiter": 500}}


def _basinhopping(tr: Tracker, x0, s: FitSettings, stages) -> None:
    """Basin-hopping: L-BFGS-B local minima (gradients by central differences, one batch each),
    random steps of up to 0.1 of each range (clipped to the ranges), temperature 1; 10 hops per
    coarse stage, then hops on the final loss until the limits."""
    from scipy.optimize import basinhopping

    d = len(x0)
    rng = np.random.default_rng(s.seed)

    def step(x):
        return np.clip(x + rng.uniform(-0.1, 0.1, size=len(x)), 0.0, 1.0)

    def run(x, i=None):
        basinhopping(tr.value_and_grad, x, niter=10 if i is not None else 10 ** 6, T=1.0, take_step=step,
                     minimizer_kwargs=_lbfgsb(d), seed=s.seed)

    x = _coarse(tr, s, stages, np.asarray(x0, dtype=np.float64), run)
    run(x)


def _shgo(tr: Tracker, x0, s: FitSettings, stages) -> None:
    """SHGO over the whole box on the final loss (it takes no start point, and samples globally
    itself): Sobol sampling, 128 points per iteration, L-BFGS-B local searches, until the limits."""
    from scipy.optimize import shgo

    d = len(x0)
    if d > SHGO_MAX_DIM:
        raise error(f"--method shgo: {d} free components; SHGO triangulates its samples, which is impractical "
                    f"beyond {SHGO_MAX_DIM} dimensions: use --method cmaes, or fewer --free params")

    def jac(x):
        return tr.value_and_grad(x)[1]

    shgo(tr.one, [(0.0, 1.0)] * d, n=128, iters=10 ** 6, sampling_method="sobol",
         minimizer_kwargs={"method": "L-BFGS-B", "jac": jac, "options": _lbfgsb(d)["options"]},
         options={"maxtime": s.time_limit} if math.isfinite(s.time_limit) else {})
