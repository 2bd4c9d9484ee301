"""Exact gradients of `sdfc fit`'s volume losses with respect to the free params, for `--method
lbfgs` (spec/fit.md): the field's derivatives from the IR's forward mode (sdflang.paramgrad) on
the training grid, chained through the losses: the relative L2 error, and the Fourier loss through
the real DFT (Wirtinger derivatives of each coefficient's amplitude and phase terms, brought back
to the grid by one inverse DFT).
"""

from __future__ import annotations

import math

import numpy as np

from .diagnostics import SdfError
from .fit import LOG_EPS, params_from_buffer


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
    amplitudes in a coarse stage) and its gradient by u, the field and its derivatives in float64
    by the problem's GradientEvaluator (made on first use)."""
    space, split = problem.space, problem.split
    if problem.gradient is None:
        problem.gradient = GradientEvaluator(problem.program, problem.entry, split.train_points, space.comps)
    f, dfx = problem.gradient(space.values(u))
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


class GradientEvaluator:
    """The entry and its derivatives by the free param components at fixed points, for one param
    set: ``ev(struct)`` -> values (N,), derivatives (N, len(comps)), float64.

    OpenCL (with double precision) runs the generated `P_param_grad` (spec/abi.md) in one launch,
    one work-item per point; otherwise the reference evaluator's forward mode (sdflang.paramgrad)."""

    def __init__(self, program, entry: str, points: np.ndarray, comps: list[tuple[str, int]]):
        from .backends.emitter import param_layout

        self.program, self.entry = program, entry
        self.points = np.ascontiguousarray(points, dtype=np.float64)
        self.comps = list(comps)
        self.layout = [(p.name, p.type.size) for _, p in param_layout(program)]
        every = [(p.name, i) for p in program.params for i in range(p.type.size)]
        self.columns = np.array([every.index(c) for c in self.comps], dtype=np.int64)
        self.width = 1 + len(every)
        try:
            self._setup_opencl()
            self.backend = "opencl"
        except SdfError:
            self.backend = "numpy"

    def _setup_opencl(self) -> None:
        from .backends import Options, emit
        from .backends.emitter import symbol
        from .backends.runners import BackendUnavailable, build_opencl, opencl_context

        ctx, queue = opencl_context()
        if "cl_khr_fp64" not in ctx.devices[0].extensions:
            raise BackendUnavailable("no double precision")
        import pyopencl as cl

        src = emit(self.program, self.entry, Options("opencl", prefix="fitg", double=True, math="precise",
                                                     param_grad=True))
        src += ("\n__kernel void fit_grad(__global const double *params, const uint nparams,\n"
                "    __global const double *points, const uint n, __global double *out) {\n"
                "    const uint i = (uint)get_global_id(0);\n"
                "    if (i >= n) {\n        return;\n    }\n"
                + params_from_buffer("fitg", "") +
                f"    double r[{self.width}];\n"
                f"    {symbol('fitg', 'param_grad')}(points[3 * i], points[3 * i + 1], points[3 * i + 2], &prm, r);\n"
                f"    for (uint k = 0; k < {self.width}u; ++k) {{\n"
                f"        out[(size_t)i * {self.width}u + k] = r[k];\n    }}\n}}\n")
        try:
            prog = build_opencl(src)
        except cl.Error as exc:
            raise BackendUnavailable(f"the OpenCL gradient kernel does not build: {exc}") from None
        self._cl, self._ctx, self._queue = cl, ctx, queue
        self._kernel = cl.Kernel(prog, "fit_grad")
        n = len(self.points)
        mf = cl.mem_flags
        self._pbuf = cl.Buffer(ctx, mf.READ_ONLY | mf.COPY_HOST_PTR, hostbuf=self.points) if n else None
        self._obuf = cl.Buffer(ctx, mf.WRITE_ONLY, max(8, n * self.width * 8))

    def __call__(self, values: dict) -> tuple[np.ndarray, np.ndarray]:
        if self.backend == "numpy":
            from .paramgrad import evaluate_param_grad

            return evaluate_param_grad(self.program, self.points, self.entry, values, comps=self.comps)
        cl, n = self._cl, len(self.points)
        struct = np.array([float(v) for name, _ in self.layout for v in values[name]], dtype=np.float64)
        out = np.empty((n, self.width), dtype=np.float64)
        if n == 0:
            return out[:, 0], out[:, 1 + self.columns]
        sbuf = cl.Buffer(self._ctx, cl.mem_flags.READ_ONLY | cl.mem_flags.COPY_HOST_PTR,
                         hostbuf=struct if len(struct) else np.zeros(1))
        self._kernel.set_args(sbuf, np.uint32(len(struct)), self._pbuf, np.uint32(n), self._obuf)
        cl.enqueue_nd_range_kernel(self._queue, self._kernel, (n,), None)
        cl.enqueue_copy(self._queue, out, self._obuf)
        self._queue.finish()
        return out[:, 0], out[:, 1 + self.columns]
