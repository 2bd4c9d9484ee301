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
from .optimize import (  # noqa: F401 (the optimizers' API, re-exported)
    COARSE_GENERATIONS,
    PENALTY,
    SHGO_MAX_DIM,
    FitResult,
    FitSettings,
    Tracker,
    default_max_evals,
    default_tol,
    run_fit,
)
from .program import Program

VOLUME_FORMAT = "sdflang-volume"

GRADIENT_METHODS = ("basinhopping", "shgo", "lbfgs")   # local steps by L-BFGS-B (lbfgs: with exact gradients)
VALIDATION_POINTS = 32768                      # held-out points drawn for the validation error
MAX_IMAGE_PIXELS = 64 * 1024 * 1024             # image targets: at most sdfc render's image size
VALIDATION_SEED = 20250101                     # fixed, so every fit of one target uses the same points
LOG_EPS = 1e-30                                # the floor inside the logarithms of the losses
BATCH_VALUES = 1 << 23                         # at most this many values per backend launch
CLAMP_SHARE = 0.01                             # a target's min or max taken by this share of voxels: a plateau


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
    try:
        b = tuple(float(x) for x in bounds)
    except OverflowError:  # a JSON integer beyond float64
        b = (math.inf,)
    if len(b) != 6 or not all(math.isfinite(x) for x in b):
        raise error(f"{what}: expected 6 finite numbers x0,y0,z0,x1,y1,z1")
    if max(abs(x) for x in b) > 1e30:  # (as the geometry commands: cell centres beyond overflow float64 sums)
        raise error(f"{what}: coordinates must be within 1e30")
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
    if source is not None:
        _check_source(source, f"sidecar '{side}': \"source\"")
    return Volume(path, arr.astype(np.float64), bounds, source)


def _check_source(source, what: str) -> None:
    """A sidecar's "source" (the program a volume was sampled from, for the parameter error and
    the target's render): {"file": str, "entry": str or null, "params": {name: number or nested
    lists of numbers}}, each optional; checked before a fit, not after it."""
    if not isinstance(source, dict):
        raise error(f"{what} must be an object or null")
    if source.get("file") is not None and not isinstance(source["file"], str):
        raise error(f"{what}: \"file\" must be a path (a string)")
    if source.get("entry") is not None and not isinstance(source["entry"], str):
        raise error(f"{what}: \"entry\" must be an entry's name (a string) or null")
    params = source.get("params")
    if params is None:
        return
    if not isinstance(params, dict):
        raise error(f"{what}: \"params\" must be an object of param names to values")

    def number_tree(v) -> bool:
        if isinstance(v, list):
            return len(v) > 0 and all(number_tree(x) for x in v)
        if isinstance(v, bool) or not isinstance(v, (int, float)):
            return False
        try:
            return math.isfinite(float(v))
        except OverflowError:
            return False

    for name, v in params.items():
        if not number_tree(v):
            raise error(f"{what}: \"params\": '{name}' must be a finite number or a list of them, got {json.dumps(v)}")


def load_image(path: str, what: str = "--target") -> np.ndarray:
    """A PNG as (H, W, 3) float64 sRGB values in [0, 1]."""
    try:
        from PIL import Image, UnidentifiedImageError
    except ImportError:
        from .backends.runners import BackendUnavailable

        raise BackendUnavailable("image targets need Pillow (pip install pillow)") from None
    try:
        with Image.open(path) as im:
            w, h = im.size  # (from the header: nothing decoded yet)
            if w * h > MAX_IMAGE_PIXELS:
                raise error(f"{what} '{path}': the image is {w}x{h}; a fit renders every candidate at the "
                            f"target's size, at most {MAX_IMAGE_PIXELS // (1024 * 1024)}M pixels (as sdfc render)")
            rgb = np.asarray(im.convert("RGB"), dtype=np.float64) / 255.0
    except FileNotFoundError:
        raise error(f"{what} '{path}': no such file") from None
    except IsADirectoryError:
        raise error(f"{what} '{path}': is a directory") from None
    except Image.DecompressionBombError as exc:  # a header claiming billions of pixels
        raise error(f"{what} '{path}': {exc}") from None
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
            if free:
                raise error(f"--free {name}: the param has no declared range (declare one with 'in [LO, HI]'); "
                            "the fit searches within the ranges")
            ranged = [p.name for p in program.params if p.lo is not None]
            hint = f", or fit the ranged ones only: --free {' '.join(ranged)}" if ranged else ""
            raise error(f"param '{name}' has no declared range, and every param is fitted without --free: declare "
                        f"one with 'in [LO, HI]' (the fit searches within the ranges){hint}", info.span)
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
def params_from_buffer(prefix: str, offset: str) -> str:
    """OpenCL kernel lines declaring `prm`, the entry's params struct (double fields, no padding),
    filled from `params[offset q]` for q < nparams (the kernel's arguments)."""
    from .backends.emitter import symbol

    return (f"    {symbol(prefix, 'params')} prm;\n"
            f"    double *dst = (double *)&prm;\n"
            f"    for (uint q = 0; q < nparams; ++q) {{\n        dst[q] = params[{offset}q];\n    }}\n")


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
        src += ("\n__kernel void fit_batch(__global const double *params, const uint nparams,\n"
                "    __global const double *points, const uint n, __global double *values) {\n"
                "    const uint i = (uint)get_global_id(0), b = (uint)get_global_id(1);\n"
                "    if (i >= n) {\n        return;\n    }\n"
                + params_from_buffer("fitk", "(size_t)b * nparams + ") +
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
    val_index: np.ndarray | None = None    # the validation voxels' flat indices into the volume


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
    return Split(train_points, train_values, val_points, vol.values.reshape(-1)[chosen], chosen)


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
    gradient: object = None    # fit_grad.GradientEvaluator, made by the first gradient (lbfgs)
    volume: Volume | None = None   # the target (volume targets): the spectral method reads every voxel
    spectral: object = None    # fit_spectral.PorousForm (--method spectral)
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
        grey = self.render_greys(U)
        ok = np.isfinite(grey).all(axis=(1, 2))
        out = amplitude_loss(np.where(ok[:, None, None], grey, 0.0), self.image.mean(axis=-1), blur=self.blur)
        out[~ok] = PENALTY
        return out

    def render_greys(self, U) -> np.ndarray:
        """The grey images of a batch of candidates (render_batch: one pipeline), NaN where one
        cannot be rendered."""
        from . import render as R
        from .render_batch import render_many

        try:
            rgbs = render_many(self.program, self.entry, [self.space.values(u) for u in U], self.render_opts)
        except SdfError:
            rgbs = [None] * len(U)
        nan = np.full(self.image.shape[:2], np.nan)
        return np.stack([nan if rgb is None else R.srgb8(rgb).astype(np.float64).mean(axis=-1) / 255.0
                         for rgb in rgbs])


def volume_problem(program: Program, entry: str, space: Space, vol: Volume, loss: str = "fourier",
                   backend: str = "auto") -> Problem:
    split = split_volume(vol)
    ev = BatchEvaluator(program, entry, split.train_points, backend)
    return Problem(program, entry, space, "volume", loss, split=split, evaluator=ev, device=ev.device, volume=vol)


def image_problem(program: Program, entry: str, space: Space, image: np.ndarray, render_opts,
                  validation: Volume | None = None) -> Problem:
    from .backends.runners import opencl_device_name

    split = split_volume(validation, train_all=True) if validation is not None else None
    return Problem(program, entry, space, "image", "fourier", split=split, image=image, render_opts=render_opts,
                   device=f"OpenCL tracer: {opencl_device_name()}")


# --- metrics ---------------------------------------------------------------------------------------
def validation_error(program: Program, entry: str, params: dict, split: Split, mask=None) -> float:
    """||f - t|| / ||t|| over the held-out points (those where mask is true, when given), f by
    the float64 reference evaluator."""
    pts, t = (split.val_points, split.val_values) if mask is None else (split.val_points[mask], split.val_values[mask])
    f = program.evaluate(pts, entry=entry, params=params, double=True)
    norm = float(np.linalg.norm(t))
    return float(np.linalg.norm(f - t) / (norm if norm > 0 else 1.0))


def scale_free_validation_error(program: Program, entry: str, params: dict, split: Split) -> tuple[float, float]:
    """min over c >= 0 of ||c f - t|| / ||t|| over the held-out points, and that c: the
    validation error of a fit to an image, which cannot tell f from c f (spec/fit.md, "What an
    image cannot show")."""
    f = program.evaluate(split.val_points, entry=entry, params=params, double=True)
    t = split.val_values
    ff = float(np.dot(f, f))
    c = max(float(np.dot(f, t)) / ff, 0.0) if ff > 0 else 0.0
    norm = float(np.linalg.norm(t))
    return float(np.linalg.norm(c * f - t) / (norm if norm > 0 else 1.0)), c


def clamp_levels(values: np.ndarray) -> tuple[float | None, float | None]:
    """The plateaus of a target: its minimum and its maximum where each is taken, exactly, by at
    least CLAMP_SHARE of the voxels (a field clamped there, as min(eps, ...) clamps Porous [28D]),
    else None."""
    v = np.asarray(values).reshape(-1)
    share = CLAMP_SHARE * len(v)
    lo, hi = float(v.min()), float(v.max())
    return (lo if np.count_nonzero(v == lo) >= share else None,
            hi if np.count_nonzero(v == hi) >= share else None)


def unclamped_mask(values: np.ndarray, levels) -> np.ndarray:
    """The values strictly between the target's plateaus (those that are not None)."""
    lo, hi = levels
    keep = np.ones(np.shape(values), dtype=bool)
    if lo is not None:
        keep &= values > lo
    if hi is not None:
        keep &= values < hi
    return keep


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
