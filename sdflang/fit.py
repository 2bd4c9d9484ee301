"""`sdfc sample` and `sdfc fit`: sampled SDF volumes, and fitting a program's params to a target.

A target is a sampled volume (an ``.npy`` grid with a JSON sidecar, as ``sdfc sample`` writes)
or an image (``.png``) for analysis-by-synthesis. The fit minimizes a loss between the
program's field (or its render) and the target over the params' declared ranges with SciPy's
``shgo``, ``basinhopping``, ``minimize(method="Powell")`` or the ``cma`` package's CMA-ES.
Candidates are evaluated in batches on the fastest backend present (OpenCL, then C, then the
numpy reference). Everything here is documented in spec/fit.md.
"""

from __future__ import annotations

import ctypes
import json
import math
import sys
import time
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from .diagnostics import SdfError, error
from .ir import COMPARISONS, Op
from .program import Program
from .tables import FIT_METHODS as METHODS

VOLUME_FORMAT = "sdflang-volume"

GRADIENT_METHODS = ("basinhopping", "shgo")   # local steps by L-BFGS-B with finite-difference gradients
VALIDATION_POINTS = 32768                      # held-out points drawn for the validation error
VALIDATION_SEED = 20250101                     # fixed, so every fit of one target uses the same points
LOG_EPS = 1e-30                                # the floor inside the logarithms of the losses
BATCH_VALUES = 1 << 23                         # at most this many values per backend launch
PENALTY = 1e3                                  # the loss of a candidate that cannot be rendered
COARSE_GENERATIONS = (50, 25)                  # CMA-ES generations per coarse stage: at most 50 + 25 d
SHGO_MAX_DIM = 10                              # SHGO triangulates its samples: not beyond this


# --- volumes ---------------------------------------------------------------------------------------
def sidecar_path(npy_path: str | Path) -> Path:
    """The sidecar of a volume: the same path with the suffix .json (grid.npy -> grid.json)."""
    return Path(npy_path).with_suffix(".json")


def cell_centers(bounds, shape) -> tuple[np.ndarray, np.ndarray]:
    """Origin and spacing of the cell centres of a grid of shape (nx, ny, nz) over bounds."""
    lo, hi = np.array(bounds[:3], dtype=np.float64), np.array(bounds[3:], dtype=np.float64)
    spacing = (hi - lo) / np.array(shape, dtype=np.float64)
    return lo + 0.5 * spacing, spacing


def grid_points(origin, spacing, shape, step: int = 1) -> np.ndarray:
    """Points origin + spacing * (i, j, k) for every step-th index, as (N, 3), z slowest then y, x."""
    nx, ny, nz = shape
    k, j, i = np.meshgrid(np.arange(0, nz, step), np.arange(0, ny, step), np.arange(0, nx, step), indexing="ij")
    idx = np.stack([i, j, k], axis=-1).reshape(-1, 3).astype(np.float64)
    return np.asarray(origin) + idx * np.asarray(spacing)


def check_bounds(bounds, what: str) -> tuple[float, ...]:
    b = tuple(float(x) for x in bounds)
    if len(b) != 6 or not all(math.isfinite(x) for x in b):
        raise error(f"{what}: expected 6 finite numbers x0,y0,z0,x1,y1,z1")
    if not all(b[i + 3] > b[i] for i in range(3)):
        raise error(f"{what}: each max must exceed its min")
    return b


def sample(program: Program, entry: str | None, params: dict | None, bounds, shape) -> np.ndarray:
    """The entry at the cell centres of the grid (nx, ny, nz) over bounds, float64, shape (nz, ny, nx),
    computed by the numpy reference evaluator (the language's semantics)."""
    origin, spacing = cell_centers(bounds, shape)
    pts = grid_points(origin, spacing, shape)
    values = program.evaluate(pts, entry=entry, params=params, double=True)
    return values.reshape(shape[2], shape[1], shape[0])


def volume_sidecar(program: Program, entry: str, params: dict, bounds, shape, dtype) -> dict:
    values = program.param_values(params)
    source = None
    if program.path not in ("<stdin>", "<input>", "-"):
        source = {"file": str(Path(program.path).resolve()), "entry": entry,
                  "params": {p.name: p.shaped(values[p.name]) for p in program.params}}
    return {"format": VOLUME_FORMAT, "version": 1, "shape": [int(n) for n in shape], "bounds": list(bounds),
            "layout": "zyx", "points": "cell-centers", "dtype": str(np.dtype(dtype)), "source": source}


@dataclass
class Volume:
    """A sampled SDF: values (nz, ny, nx) at the cell centres of a grid over bounds."""

    path: str
    values: np.ndarray
    bounds: tuple[float, ...]
    source: dict | None = None

    @property
    def shape(self) -> tuple[int, int, int]:
        nz, ny, nx = self.values.shape
        return nx, ny, nz


def load_npy(path: str, what: str) -> np.ndarray:
    try:
        arr = np.load(path, allow_pickle=False)
    except FileNotFoundError:
        raise error(f"{what} '{path}': no such file") from None
    except IsADirectoryError:
        raise error(f"{what} '{path}': is a directory") from None
    except (OSError, ValueError, EOFError) as exc:
        detail = "not a .npy file" if "pickle" in str(exc) or "magic" in str(exc).lower() else str(exc)
        raise error(f"{what} '{path}': not a readable .npy array ({detail})") from None
    if not isinstance(arr, np.ndarray):
        raise error(f"{what} '{path}': expected a .npy array, not an .npz archive")
    return arr


def load_volume(path: str, what: str = "--target") -> Volume:
    """Read a volume and its sidecar, with a clear error for every way they can be wrong."""
    arr = load_npy(path, what)
    if arr.ndim != 3:
        raise error(f"{what} '{path}': expected a 3-D grid of shape (nz, ny, nx), got shape {arr.shape}")
    if arr.dtype.kind != "f" or arr.dtype.itemsize not in (4, 8):
        raise error(f"{what} '{path}': expected float32 or float64 values, got {arr.dtype}")
    if min(arr.shape) < 2:
        raise error(f"{what} '{path}': every grid size must be at least 2, got shape {arr.shape}")
    bad = ~np.isfinite(arr)
    if bad.any():
        k, j, i = (int(v) for v in np.argwhere(bad)[0])
        raise error(f"{what} '{path}': {int(bad.sum())} value(s) are NaN or infinite (the first at "
                    f"[{k}, {j}, {i}], index order z, y, x)")
    side = sidecar_path(path)
    try:
        meta = json.loads(side.read_text(encoding="utf-8"))
    except FileNotFoundError:
        raise error(f"{what} '{path}': its sidecar '{side}' is missing (a JSON file with the grid's "
                    "\"bounds\" and \"shape\", as sdfc sample writes)") from None
    except (OSError, UnicodeDecodeError) as exc:
        raise error(f"{what} '{path}': cannot read the sidecar '{side}': {exc}") from None
    except json.JSONDecodeError as exc:
        raise error(f"{what} '{path}': the sidecar '{side}' is not valid JSON ({exc.msg}, line {exc.lineno})") from None
    if not isinstance(meta, dict):
        raise error(f"sidecar '{side}': expected a JSON object")
    if meta.get("format", VOLUME_FORMAT) != VOLUME_FORMAT:
        raise error(f"sidecar '{side}': \"format\" is {meta.get('format')!r}, expected {VOLUME_FORMAT!r}")
    for key in ("bounds", "shape"):
        if key not in meta:
            raise error(f"sidecar '{side}': missing \"{key}\"")
    bounds, shape = meta["bounds"], meta["shape"]
    if not (isinstance(bounds, list) and len(bounds) == 6
            and all(isinstance(x, (int, float)) and not isinstance(x, bool) for x in bounds)):
        raise error(f"sidecar '{side}': \"bounds\" must be 6 numbers [x0, y0, z0, x1, y1, z1]")
    bounds = check_bounds(bounds, f"sidecar '{side}': \"bounds\"")
    if not (isinstance(shape, list) and len(shape) == 3 and all(isinstance(n, int) and not isinstance(n, bool)
                                                                for n in shape)):
        raise error(f"sidecar '{side}': \"shape\" must be 3 integers [nx, ny, nz]")
    if tuple(shape[::-1]) != arr.shape:
        raise error(f"{what} '{path}': the array has shape {arr.shape} (nz, ny, nx) but its sidecar says "
                    f"[nx, ny, nz] = {shape}")
    if meta.get("layout", "zyx") != "zyx" or meta.get("points", "cell-centers") != "cell-centers":
        raise error(f"sidecar '{side}': only \"layout\": \"zyx\" and \"points\": \"cell-centers\" are supported")
    source = meta.get("source")
    if source is not None and not isinstance(source, dict):
        raise error(f"sidecar '{side}': \"source\" must be an object or null")
    return Volume(path, arr.astype(np.float64), bounds, source)


def load_image(path: str, what: str = "--target") -> np.ndarray:
    """A PNG as (H, W, 3) float64 sRGB values in [0, 1]."""
    try:
        from PIL import Image, UnidentifiedImageError
    except ImportError:
        from .backends.runners import BackendUnavailable

        raise BackendUnavailable("image targets need Pillow (pip install pillow)") from None
    try:
        with Image.open(path) as im:
            rgb = np.asarray(im.convert("RGB"), dtype=np.float64) / 255.0
    except FileNotFoundError:
        raise error(f"{what} '{path}': no such file") from None
    except IsADirectoryError:
        raise error(f"{what} '{path}': is a directory") from None
    except (UnidentifiedImageError, OSError, ValueError) as exc:
        raise error(f"{what} '{path}': not a readable image ({exc})") from None
    if rgb.shape[0] < 8 or rgb.shape[1] < 8:
        raise error(f"{what} '{path}': the image is {rgb.shape[1]}x{rgb.shape[0]}; at least 8x8 is needed")
    return rgb


# --- the parameter space ---------------------------------------------------------------------------
@dataclass
class Space:
    """The free param components, each mapped from [0, 1] onto its declared range."""

    program: Program
    free: list[str]
    comps: list[tuple[str, int]]
    lo: np.ndarray
    hi: np.ndarray
    base: dict[str, tuple[float, ...]]          # every param's value: init, or default
    layout_index: np.ndarray = field(default=None)  # struct position of each free component
    base_struct: np.ndarray = field(default=None)

    def __post_init__(self) -> None:
        from .backends.emitter import param_layout

        offsets, pos = {}, 0
        for _, p in param_layout(self.program):
            offsets[p.name] = pos
            pos += p.type.size
        self.layout_index = np.array([offsets[n] + i for n, i in self.comps], dtype=np.int64)
        self.base_struct = np.array([x for _, p in param_layout(self.program) for x in self.base[p.name]] or [0.0])

    @property
    def dim(self) -> int:
        return len(self.comps)

    def x(self, u) -> np.ndarray:
        return self.lo + np.clip(np.asarray(u, dtype=np.float64), 0.0, 1.0) * (self.hi - self.lo)

    def u(self, values: dict) -> np.ndarray:
        x = np.array([values[n][i] for n, i in self.comps], dtype=np.float64)
        width = self.hi - self.lo
        return np.where(width > 0, (x - self.lo) / np.where(width > 0, width, 1.0), 0.0)

    def values(self, u) -> dict[str, tuple[float, ...]]:
        out = {k: list(v) for k, v in self.base.items()}
        for (n, i), x in zip(self.comps, self.x(u)):
            out[n][i] = float(x)
        return {k: tuple(v) for k, v in out.items()}

    def structs(self, U) -> np.ndarray:
        U = np.atleast_2d(np.asarray(U, dtype=np.float64))
        S = np.repeat(self.base_struct[None, :], len(U), axis=0)
        if self.dim:
            S[:, self.layout_index] = self.lo + np.clip(U, 0.0, 1.0) * (self.hi - self.lo)
        return S

    def shaped(self, u) -> dict:
        vals = self.values(u)
        return {p.name: p.shaped(vals[p.name]) for p in self.program.params}


def make_space(program: Program, free: list[str] | None, init: dict | None) -> Space:
    """Free params (default: all) with their declared ranges; init values checked against them."""
    init = init or {}
    base = program.param_values(init)  # unknown names and wrong sizes raise here
    for name in init:
        info = program.param(name)
        if info.lo is None:
            continue
        for i, (lo, x, hi) in enumerate(zip(info.lo, base[name], info.hi)):
            if not lo <= x <= hi:
                comp = "" if info.type.size == 1 else f" component {i}"
                raise error(f"--init {name}:{comp} value {x:g} is outside the declared range [{lo:g}, {hi:g}]")
    names = list(free) if free else [p.name for p in program.params]
    if not names:
        raise error(f"{program.path} declares no params: there is nothing to fit")
    seen = set()
    comps, lo, hi = [], [], []
    for name in names:
        info = program.param(name)
        if name in seen:
            raise error(f"--free {name}: named twice")
        seen.add(name)
        if info.lo is None:
            raise error(f"--free {name}: the param has no declared range (declare one with 'in [LO, HI]'); "
                        "the fit searches within the ranges")
        for i in range(info.type.size):
            comps.append((name, i))
            lo.append(info.lo[i])
            hi.append(info.hi[i])
    return Space(program, names, comps, np.array(lo), np.array(hi), base)


def discrete_reason(program: Program, entry: str | None, free: list[str]) -> str | None:
    """Why the field may jump as a free param changes (floor, casts, hashes, cells, comparisons on
    values that depend on it), or None: gradient methods need a loss continuous in the params."""
    g = program.graph
    root = program.entry(entry).root
    names = set(free)
    dep = [False] * len(g.nodes)
    live = [False] * len(g.nodes)
    live[root] = True
    for nid in range(root, -1, -1):
        if live[nid]:
            for a in g.nodes[nid].args:
                live[a] = True
    jumpy = {Op.FLOOR: "floor", Op.CEIL: "ceil", Op.MOD: "mod", Op.FMOD: "fmod", Op.CAST: "a conversion",
             Op.CELL: "a cell reduction (cells of a param-dependent point, and their hashes)", Op.SIGN: "sign"}
    for nid, node in enumerate(g.nodes):
        if not live[nid]:
            continue
        if node.op is Op.PARAM:
            dep[nid] = node.attr[0] in names
            continue
        dep[nid] = any(dep[a] for a in node.args)
        if not dep[nid]:
            continue
        why = jumpy.get(node.op)
        if why is None and node.op in COMPARISONS:
            why = "a comparison"
        if why is not None:
            return f"it depends on the free params through {why}"
    return None


# --- batched evaluation ----------------------------------------------------------------------------
class BatchEvaluator:
    """One entry at fixed points for many param sets: ``ev(structs)`` -> (B, N) float64.

    OpenCL (with double precision) evaluates a whole batch in one launch, one work-item per point
    and param set; the C backend runs a compiled loop; numpy evaluates one set at a time."""

    def __init__(self, program: Program, entry: str, points: np.ndarray, backend: str = "auto"):
        self.program, self.entry = program, entry
        self.points = np.ascontiguousarray(points, dtype=np.float64)
        self.n = len(self.points)
        self.nparams = sum(p.type.size for p in program.params)
        order = ("opencl", "c", "numpy") if backend == "auto" else (backend,)
        problems = []
        for name in order:
            try:
                getattr(self, f"_setup_{name}")()
                self.backend = name
                return
            except SdfError as exc:
                problems.append(f"{name}: {exc.diagnostics[0].message}")
        raise error("no backend can evaluate the fit: " + "; ".join(problems))

    # numpy: the reference, one param set at a time
    def _setup_numpy(self) -> None:
        from .backends.emitter import param_layout

        self.layout = [(p.name, p.type.size) for _, p in param_layout(self.program)]
        self.device = "numpy reference"

    def _values_of(self, struct) -> dict:
        out, pos = {}, 0
        for name, size in self.layout:
            out[name] = tuple(float(v) for v in struct[pos:pos + size])
            pos += size
        return out

    def _run_numpy(self, S: np.ndarray) -> np.ndarray:
        return np.stack([self.program.evaluate(self.points, entry=self.entry, params=self._values_of(s), double=True)
                         for s in S])

    # C: one compiled loop over param sets and points
    def _setup_c(self) -> None:
        from .backends import Options, emit
        from .backends.emitter import symbol
        from .backends.runners import BackendUnavailable, c_compiler, compile_c_source

        c_compiler()
        header = emit(self.program, self.entry, Options("c", prefix="fitc", double=True, math="precise"))
        src = (f"{header}\nvoid fit_batch(const double *params, long nparams, long nsets, const double *pts, long n,"
               f" double *out);\nvoid fit_batch(const double *params, long nparams, long nsets, const double *pts,"
               f" long n, double *out) {{\n"
               f"    for (long b = 0; b < nsets; ++b) {{\n"
               f"        {symbol('fitc', 'params')} prm;\n"
               f"        memset(&prm, 0, sizeof prm);\n"
               f"        if (nparams > 0) memcpy(&prm, params + b * nparams, sizeof prm);\n"
               f"        for (long i = 0; i < n; ++i) {{\n"
               f"            out[b * n + i] = {symbol('fitc', 'eval')}(pts[3 * i], pts[3 * i + 1], pts[3 * i + 2], &prm);\n"
               f"        }}\n    }}\n}}\n")
        try:
            fn = compile_c_source(src).fit_batch
        except AssertionError as exc:
            raise BackendUnavailable(f"the C backend failed: {exc}") from None
        ptr = ctypes.c_void_p
        fn.argtypes = [ptr, ctypes.c_long, ctypes.c_long, ptr, ctypes.c_long, ptr]
        fn.restype = None
        self._c_fn = fn
        self.device = "C (system compiler)"

    def _run_c(self, S: np.ndarray) -> np.ndarray:
        S = np.ascontiguousarray(S, dtype=np.float64)
        out = np.empty((len(S), self.n), dtype=np.float64)
        self._c_fn(S.ctypes.data, self.nparams, len(S), self.points.ctypes.data, self.n, out.ctypes.data)
        return out

    # OpenCL: one launch per batch, global size (points, param sets)
    def _setup_opencl(self) -> None:
        from .backends import Options, emit
        from .backends.emitter import symbol
        from .backends.runners import BackendUnavailable, build_opencl, opencl_context, opencl_device_name

        ctx, queue = opencl_context()
        if "cl_khr_fp64" not in ctx.devices[0].extensions:
            raise BackendUnavailable(f"the OpenCL device {opencl_device_name()} has no double precision")
        import pyopencl as cl

        src = emit(self.program, self.entry, Options("opencl", prefix="fitk", double=True, math="precise"))
        src += (f"\n__kernel void fit_batch(__global const double *params, const uint nparams,\n"
                f"    __global const double *points, const uint n, __global double *values) {{\n"
                f"    const uint i = (uint)get_global_id(0), b = (uint)get_global_id(1);\n"
                f"    if (i >= n) {{\n        return;\n    }}\n"
                f"    {symbol('fitk', 'params')} prm;\n"
                f"    double *dst = (double *)&prm;\n"
                f"    for (uint q = 0; q < nparams; ++q) {{\n"
                f"        dst[q] = params[(size_t)b * nparams + q];\n    }}\n"
                f"    values[(size_t)b * n + i] = {symbol('fitk', 'eval')}(points[3 * i], points[3 * i + 1],"
                f" points[3 * i + 2], &prm);\n}}\n")
        try:
            prog = build_opencl(src)
        except cl.Error as exc:
            raise BackendUnavailable(f"the OpenCL fit kernel does not build: {exc}") from None
        self._cl = cl
        self._ctx, self._queue = ctx, queue
        self._kernel = cl.Kernel(prog, "fit_batch")
        mf = cl.mem_flags
        self._pbuf = cl.Buffer(ctx, mf.READ_ONLY | mf.COPY_HOST_PTR, hostbuf=self.points) if self.n else None
        self._obuf, self._ocap = None, 0
        self.device = f"OpenCL: {opencl_device_name()}"

    def _run_opencl(self, S: np.ndarray) -> np.ndarray:
        cl = self._cl
        S = np.ascontiguousarray(S, dtype=np.float64)
        B = len(S)
        out = np.empty((B, self.n), dtype=np.float64)
        if self.n == 0 or B == 0:
            return out
        if self._ocap < out.nbytes:
            self._obuf = cl.Buffer(self._ctx, cl.mem_flags.WRITE_ONLY, out.nbytes)
            self._ocap = out.nbytes
        sbuf = cl.Buffer(self._ctx, cl.mem_flags.READ_ONLY | cl.mem_flags.COPY_HOST_PTR,
                         hostbuf=S if self.nparams else np.zeros(1))
        self._kernel.set_args(sbuf, np.uint32(self.nparams), self._pbuf, np.uint32(self.n), self._obuf)
        cl.enqueue_nd_range_kernel(self._queue, self._kernel, (self.n, B), None)
        cl.enqueue_copy(self._queue, out, self._obuf)
        self._queue.finish()
        return out

    def __call__(self, S: np.ndarray) -> np.ndarray:
        S = np.atleast_2d(np.asarray(S, dtype=np.float64))
        run = getattr(self, f"_run_{self.backend}")
        per = max(1, BATCH_VALUES // max(self.n, 1))
        if len(S) <= per:
            return run(S)
        return np.concatenate([run(S[i:i + per]) for i in range(0, len(S), per)])


# --- losses ----------------------------------------------------------------------------------------
def _blurred_amplitudes(F: np.ndarray, blur: float, batch: bool) -> np.ndarray:
    """|F| smoothed by a Gaussian of `blur` frequency bins (wrapping along the full axes, mirrored
    along the half axis of the real DFT)."""
    from scipy.ndimage import gaussian_filter

    a = np.abs(F)
    nd = a.ndim - int(batch)
    sigma = ((0.0,) if batch else ()) + (blur,) * nd
    mode = (("wrap",) if batch else ()) + ("wrap",) * (nd - 1) + ("mirror",)
    return gaussian_filter(a, sigma=sigma, mode=mode, truncate=3.0)


def fourier_loss(fields: np.ndarray, target: np.ndarray, axes, blur: float = 0.0) -> np.ndarray:
    """log10(eps + A + P) per field: A the relative MSE of the DFT amplitudes, P the phase
    differences (wrapped to [-pi, pi], divided by pi) squared, weighted by the target's power.
    With blur > 0 (the coarse stages of the continuation) only the amplitudes, each spectrum
    smoothed by a Gaussian of that many frequency bins: log10(eps + A_blur)."""
    T = np.fft.rfftn(target, axes=axes)
    F = np.fft.rfftn(fields, axes=tuple(a + 1 for a in axes))
    red = tuple(range(1, F.ndim))
    if blur > 0:
        ta = _blurred_amplitudes(T, blur, False)
        fa = _blurred_amplitudes(F, blur, True)
        power = np.mean(ta ** 2) or 1.0
        return np.log10(LOG_EPS + np.mean((fa - ta) ** 2, axis=red) / power)
    ta = np.abs(T)
    power = np.mean(ta ** 2)
    if not power > 0:
        power = 1.0
    amp = np.mean((np.abs(F) - ta) ** 2, axis=red) / power
    dphi = np.angle(F * np.conj(T)) / np.pi
    phase = np.mean((ta ** 2 / power) * dphi ** 2, axis=red)
    return np.log10(LOG_EPS + amp + phase)


def amplitude_loss(images: np.ndarray, target: np.ndarray, blur: float = 0.0) -> np.ndarray:
    """log10(eps + relative MSE of the 2-D DFT amplitudes) of grey images (B, H, W) against (H, W),
    the spectra smoothed by a Gaussian of `blur` bins in the coarse stages."""
    T, F = np.fft.rfft2(target), np.fft.rfft2(images, axes=(1, 2))
    ta = _blurred_amplitudes(T, blur, False) if blur > 0 else np.abs(T)
    fa = _blurred_amplitudes(F, blur, True) if blur > 0 else np.abs(F)
    power = np.mean(ta ** 2)
    if not power > 0:
        power = 1.0
    amp = np.mean((fa - ta) ** 2, axis=(1, 2)) / power
    return np.log10(LOG_EPS + amp)


def l2_loss(fields: np.ndarray, target: np.ndarray) -> np.ndarray:
    """sum (f - t)^2 / sum t^2 per field: the squared relative L2 error on the training points."""
    norm = float(np.sum(target ** 2)) or 1.0
    return np.sum((fields - target[None]) ** 2, axis=tuple(range(1, fields.ndim))) / norm


# --- problems --------------------------------------------------------------------------------------
@dataclass
class Split:
    """The training grid (every other voxel along each axis) and the held-out validation points."""

    train_points: np.ndarray
    train_values: np.ndarray       # (nz', ny', nx')
    val_points: np.ndarray
    val_values: np.ndarray


def split_volume(vol: Volume, validation_points: int = VALIDATION_POINTS, train_all: bool = False) -> Split:
    """Training: the voxels whose indices are all even (a grid of twice the spacing). Validation:
    up to `validation_points` voxels drawn uniformly without replacement from the others (at least
    one odd index), with numpy's default_rng(VALIDATION_SEED). With train_all (image targets, where
    the volume only validates) every voxel is a candidate for validation."""
    origin, spacing = cell_centers(vol.bounds, vol.shape)
    train_values = vol.values[::2, ::2, ::2]
    train_points = grid_points(origin, spacing, vol.shape, step=2)
    nz, ny, nx = vol.values.shape
    k, j, i = np.meshgrid(np.arange(nz), np.arange(ny), np.arange(nx), indexing="ij")
    held = np.ones(vol.values.shape, dtype=bool) if train_all else ((i % 2) | (j % 2) | (k % 2)).astype(bool)
    flat = np.flatnonzero(held.reshape(-1))
    rng = np.random.default_rng(VALIDATION_SEED)
    chosen = np.sort(rng.choice(flat, size=min(validation_points, len(flat)), replace=False))
    idx = np.stack([i.reshape(-1)[chosen], j.reshape(-1)[chosen], k.reshape(-1)[chosen]], axis=-1)
    val_points = origin + idx.astype(np.float64) * spacing
    return Split(train_points, train_values, val_points, vol.values.reshape(-1)[chosen])


def default_camera(bounds):
    """The renderer's default view scaled to a box: eye = centre + half-size * (2.2, 1.7, 2.6)."""
    from .render import Camera

    lo, hi = np.array(bounds[:3]), np.array(bounds[3:])
    c, half = (lo + hi) / 2, float(np.max(hi - lo)) / 2
    return Camera(tuple(c + half * np.array([2.2, 1.7, 2.6])), tuple(c), (0.0, 1.0, 0.0), 40.0)


@dataclass
class Problem:
    """What a fit minimizes: a batch loss over points u of the unit cube of the free params."""

    program: Program
    entry: str
    space: Space
    kind: str                  # "volume" or "image"
    loss: str                  # "fourier" | "l2" (volume), "fourier" (image: DFT amplitudes)
    split: Split | None = None
    image: np.ndarray | None = None
    render_opts: object = None
    evaluator: BatchEvaluator | None = None
    device: str = ""
    blur: float = 0.0          # the current stage of the continuation (Fourier losses only)

    def batch(self, U) -> np.ndarray:
        U = np.atleast_2d(np.asarray(U, dtype=np.float64))
        if self.kind == "volume":
            shape = self.split.train_values.shape
            fields = self.evaluator(self.space.structs(U)).reshape(len(U), *shape)
            bad = ~np.isfinite(fields).all(axis=(1, 2, 3))
            fields[bad] = 0.0
            if self.loss == "l2":
                out = l2_loss(fields, self.split.train_values)
            else:
                out = fourier_loss(fields, self.split.train_values, axes=(0, 1, 2), blur=self.blur)
            out[bad] = PENALTY
            return out
        grey = np.stack([self.render_grey(u) for u in U])
        ok = np.isfinite(grey).all(axis=(1, 2))
        out = amplitude_loss(np.where(ok[:, None, None], grey, 0.0), self.image.mean(axis=-1), blur=self.blur)
        out[~ok] = PENALTY
        return out

    def render_grey(self, u) -> np.ndarray:
        from . import render as R

        try:
            img = R.render(self.program, self.entry, self.space.values(u), self.render_opts, progress=False)
        except SdfError:
            return np.full(self.image.shape[:2], np.nan)
        return R.srgb8(img.rgb).astype(np.float64).mean(axis=-1) / 255.0


def volume_problem(program: Program, entry: str, space: Space, vol: Volume, loss: str = "fourier",
                   backend: str = "auto") -> Problem:
    split = split_volume(vol)
    ev = BatchEvaluator(program, entry, split.train_points, backend)
    return Problem(program, entry, space, "volume", loss, split=split, evaluator=ev, device=ev.device)


def image_problem(program: Program, entry: str, space: Space, image: np.ndarray, render_opts,
                  validation: Volume | None = None) -> Problem:
    from .backends.runners import opencl_device_name

    split = split_volume(validation, train_all=True) if validation is not None else None
    return Problem(program, entry, space, "image", "fourier", split=split, image=image, render_opts=render_opts,
                   device=f"OpenCL tracer: {opencl_device_name()}")


# --- the optimizers --------------------------------------------------------------------------------
class _TimeUp(Exception):
    pass


class _StageEnd(Exception):
    pass


class _Converged(Exception):
    pass


@dataclass
class FitSettings:
    method: str = "cmaes"
    time_limit: float = 120.0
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
        self.stage_end = math.inf
        self.restarts = 0
        self.t0 = time.perf_counter()

    def elapsed(self) -> float:
        return time.perf_counter() - self.t0

    def stage(self, blur: float, seconds: float = math.inf) -> None:
        """Start a stage: the loss with this blur (0: the final loss) for at most `seconds`."""
        if self.problem.blur > 0 and self.best < math.inf:
            self.pending.append(self.best_u.copy())
        self.problem.blur = blur
        self.stage_end = self.elapsed() + seconds if blur > 0 else math.inf
        if blur > 0:
            self.best, self.best_u = math.inf, self.final_u.copy()
        else:
            self.best, self.best_u = self.final, self.final_u.copy()

    def batch(self, U) -> np.ndarray:
        if self.elapsed() > self.settings.time_limit:
            raise _TimeUp
        if self.settings.max_evals is not None and self.evals >= self.settings.max_evals:
            raise _TimeUp("max-evals")
        if self.elapsed() > self.stage_end:
            raise _StageEnd
        U = np.clip(np.atleast_2d(np.asarray(U, dtype=np.float64)), 0.0, 1.0)
        losses = self.problem.batch(U)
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
        return losses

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
        driver = {"cmaes": _cmaes, "powell": _powell, "basinhopping": _basinhopping, "shgo": _shgo}[settings.method]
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
    return FitResult(tr.final_u, tr.final, tr.evals, tr.iterations, tr.elapsed(), stopped, tr.curve, tr.restarts)


def _coarse(tr: Tracker, s: FitSettings, stages, x, run_stage) -> np.ndarray:
    """The coarse stages: each blur in turn from the last one's best, sharing coarse_share of the
    time left; returns the best point of the last stage (the start of the final stage)."""
    if not stages:
        return x
    share = s.coarse_share * max(0.0, s.time_limit - tr.elapsed()) / len(stages)
    for i, blur in enumerate(stages):
        tr.stage(blur, share)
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


def _powell(tr: Tracker, x0, s: FitSettings, stages) -> None:
    """Powell's method through the coarse stages, then on the final loss, restarted from its best
    point while that still improves."""
    from scipy.optimize import minimize

    d = len(x0)
    opts = {"xtol": 1e-12, "ftol": 1e-15, "maxiter": 10 ** 6, "maxfev": 10 ** 9}

    def run(x, i=0):
        minimize(tr.one, x, method="Powell", bounds=[(0.0, 1.0)] * d, options=opts)

    x = _coarse(tr, s, stages, np.asarray(x0, dtype=np.float64), run)
    best = math.inf
    while True:
        run(x)
        if not tr.final < best - 1e-12 * max(1.0, abs(best)):
            return
        best, x = tr.final, tr.final_u.copy()
        tr.restarts += 1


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
         options={"maxtime": s.time_limit})


# --- metrics ---------------------------------------------------------------------------------------
def validation_error(program: Program, entry: str, params: dict, split: Split) -> float:
    """||f - t|| / ||t|| over the held-out points, f by the float64 reference evaluator."""
    f = program.evaluate(split.val_points, entry=entry, params=params, double=True)
    norm = float(np.linalg.norm(split.val_values))
    return float(np.linalg.norm(f - split.val_values) / (norm if norm > 0 else 1.0))


def image_metrics(test_rgb: np.ndarray, reference_rgb: np.ndarray) -> dict:
    """FLIP (LDR, the package's defaults: 67 pixels per degree) and SSIM (on the sRGB channels)
    of two (H, W, 3) sRGB images in [0, 1]."""
    out = {}
    try:
        import flip_evaluator

        _, mean_flip, _ = flip_evaluator.evaluate(reference_rgb.astype(np.float32), test_rgb.astype(np.float32),
                                                  "LDR", applyMagma=False)
        out["flip"] = float(mean_flip)
    except ImportError:
        out["flip"] = None
        out["flip_note"] = "flip-evaluator is not installed (pip install flip-evaluator)"
    try:
        from skimage.metrics import structural_similarity

        out["ssim"] = float(structural_similarity(reference_rgb, test_rgb, channel_axis=2, data_range=1.0))
    except ImportError:
        out["ssim"] = None
        out["ssim_note"] = "scikit-image is not installed (pip install scikit-image)"
    return out


def render_srgb(program: Program, entry: str, params: dict, opts) -> np.ndarray:
    from . import render as R

    return R.srgb8(R.render(program, entry, params, opts, progress=False).rgb).astype(np.float64) / 255.0


def progress_printer(method: str, stream=None):
    """A progress line (iteration, evaluations, best loss, elapsed) through tqdm on a terminal."""
    stream = stream or sys.stderr
    try:
        from tqdm import tqdm
    except ImportError:
        return None, None
    bar = tqdm(total=None, desc=f"fit {method}", file=stream, leave=False, unit="eval",
               bar_format="{desc}: {postfix} [{elapsed}]", mininterval=0.2)

    last = [0.0]

    def update(tr: Tracker) -> None:
        now = time.perf_counter()
        if now - last[0] < 0.2:
            return
        last[0] = now
        bar.set_postfix_str(f"iter {tr.iterations}, evals {tr.evals}, best loss {tr.best:.6g}, "
                            f"{tr.elapsed():.1f} s", refresh=True)

    return update, bar
