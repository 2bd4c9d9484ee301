"""Exact gradients of `sdfc fit`'s volume losses with respect to the free params, for `--method
lbfgs` (spec/fit.md): the field's derivatives from the IR's forward mode (sdflang.paramgrad) on
the training grid, chained through the losses: the relative L2 error, and the Fourier loss through
the real DFT (Wirtinger derivatives of each coefficient's amplitude and phase terms, brought back
to the grid by one inverse DFT).
"""

from __future__ import annotations

import math

import numpy as np

from .fit import LOG_EPS


def l2_loss_grad(field: np.ndarray, target: np.ndarray) -> tuple[float, np.ndarray]:
    """sum (f - t)^2 / sum t^2 and its gradient by f."""
    norm = float(np.sum(target ** 2)) or 1.0
    r = field - target
    return float(np.sum(r * r) / norm), 2.0 * r / norm


def fourier_loss_grad(field: np.ndarray, target: np.ndarray) -> tuple[float, np.ndarray]:
    """fit.fourier_loss (blur 0) of one field and its gradient by the field's values.

    With F = rfftn(f), a coefficient's real function g(F) changes f_n by Re(gamma e^{i w n}),
    gamma = dg/dRe F + i dg/dIm F: for (|F| - |T|)^2, gamma = 2 (|F| - |T|) F / |F|; for the phase
    term w theta^2 / pi^2 (theta = arg F - arg T), gamma = 2 w theta / pi^2 * i F / |F|^2. The sum
    over the half spectrum of gamma e^{i w n} is an unnormalized inverse DFT of gamma put on the
    full spectrum (zeros elsewhere)."""
    T = np.fft.rfftn(target)
    F = np.fft.rfftn(field)
    ta, fa = np.abs(T), np.abs(F)
    power = float(np.mean(ta ** 2))
    if not power > 0:
        power = 1.0
    m = F.size
    amp = float(np.mean((fa - ta) ** 2)) / power
    theta = np.angle(F * np.conj(T))
    w = ta ** 2 / power
    phase = float(np.mean(w * (theta / np.pi) ** 2))
    s = LOG_EPS + amp + phase
    safe = np.where(fa > 0, fa, 1.0)
    unit = np.where(fa > 0, F / safe, 0.0)
    gamma = 2.0 * (fa - ta) * unit / power + 2.0 * w * theta / np.pi ** 2 * 1j * np.where(fa > 0, F / safe ** 2, 0.0)
    gamma /= m * math.log(10.0) * s
    full = np.zeros(field.shape, dtype=np.complex128)
    full[..., :F.shape[-1]] = gamma
    grad = np.real(np.fft.ifftn(full)) * field.size
    return math.log10(s), grad


def _blur_adjoint(a: np.ndarray, blur: float) -> np.ndarray:
    """The adjoint of fit._blurred_amplitudes' filter (one field): the Gaussians along the full
    axes wrap, so are symmetric circulants (their own adjoints); along the half axis, mirrored,
    the transpose of its matrix."""
    from scipy.ndimage import gaussian_filter, gaussian_filter1d

    out = gaussian_filter(a, sigma=(blur,) * (a.ndim - 1) + (0.0,), mode="wrap", truncate=3.0)
    n = a.shape[-1]
    m = gaussian_filter1d(np.eye(n), blur, axis=0, mode="mirror", truncate=3.0)  # filter(x) = m @ x
    return np.einsum("...i,ij->...j", out, m)


def amplitude_loss_grad(field: np.ndarray, target: np.ndarray, blur: float) -> tuple[float, np.ndarray]:
    """fit.fourier_loss with blur > 0 (the coarse stages: the blurred amplitudes alone) of one
    field and its gradient by the field's values."""
    from .fit import _blurred_amplitudes

    T = np.fft.rfftn(target)
    F = np.fft.rfftn(field)
    ta = _blurred_amplitudes(T, blur, False)
    fa = _blurred_amplitudes(F, blur, False)
    power = float(np.mean(ta ** 2)) or 1.0
    s = LOG_EPS + float(np.mean((fa - ta) ** 2)) / power
    dfa = 2.0 * (fa - ta) / (F.size * power * math.log(10.0) * s)
    dabs = _blur_adjoint(dfa, blur)
    absf = np.abs(F)
    gamma = dabs * np.where(absf > 0, F / np.where(absf > 0, absf, 1.0), 0.0)
    full = np.zeros(field.shape, dtype=np.complex128)
    full[..., :F.shape[-1]] = gamma
    return math.log10(s), np.real(np.fft.ifftn(full)) * field.size


def loss_and_grad(problem, u: np.ndarray) -> tuple[float, np.ndarray]:
    """The problem's loss at u (the unit cube of the free components; the current stage's: blurred
    amplitudes in a coarse stage) and its gradient by u, the field and its derivatives by the
    reference evaluator in float64."""
    from .paramgrad import evaluate_param_grad

    space, split = problem.space, problem.split
    values = space.values(u)
    f, dfx = evaluate_param_grad(problem.program, split.train_points, problem.entry, values, comps=space.comps)
    shape = split.train_values.shape
    if not (np.isfinite(f).all() and np.isfinite(dfx).all()):
        return math.inf, np.zeros(space.dim)
    field = f.reshape(shape)
    if problem.loss == "l2":
        loss, g = l2_loss_grad(field, split.train_values)
    elif problem.blur > 0:
        loss, g = amplitude_loss_grad(field, split.train_values, problem.blur)
    else:
        loss, g = fourier_loss_grad(field, split.train_values)
    du = dfx * (space.hi - space.lo)[None, :]
    return loss, g.reshape(-1) @ du
