"""Sampling an entry on blocks of a lattice through the generated grid kernels.

A :class:`Sampler` is made once per run on the client and is small to pickle: it carries the
generated source (C or OpenCL) and the params struct, not the compiler's state. Each process
that samples (the client, or a Dask worker) compiles the source once and keeps the result in
``_COMPILED``, keyed by a hash of the source. The numpy backend carries the checked Program
(the reference evaluator). Points (for projecting mesh vertices) are evaluated in float64 by the
generated C in double (or the numpy reference without a C compiler): the same bits in every
process and for every block.
"""

from __future__ import annotations

import ctypes
import hashlib
import os
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass, field

import numpy as np

from ..diagnostics import error
from ..program import Program, _keep_freed_memory, set_allocator
from ..tables import GEOMETRY_BACKENDS as BACKENDS
from .lattice import Lattice

AUTO_NODES = 1 << 24  # auto considers OpenCL for jobs of at least this many nodes (256^3)
PROBE = 48  # auto times each backend on a PROBE^3 grid spanning the job's box
CHEAP_NODE_SECONDS = 1e-7  # auto takes C without trying OpenCL where C samples a node faster than this
# spec/abi.md's flags for speed, which keep the generated code's bits (ISO C: no contraction, no
# fast-math): P_grid's rows vectorize, gyroid_3d 5.7x and spheres_2d 6.9x faster than with -O2 alone
# (bench/README.md); no OpenMP: rows are split over threads here, so that a Dask worker's threads
# are not oversubscribed. Each process compiles for its own CPU (-march=native).
SPEED_FLAGS = ("-std=c99", "-O3", "-march=native", "-fno-math-errno", "-fno-trapping-math",
               "-mprefer-vector-width=512", "-fPIC", "-shared")
C_GRID_FLAGS = SPEED_FLAGS  # what the samplers of this process compile with (the tests take -O1)
_COMPILED: dict = {}
POINT_CHUNK = 32768  # points per thread, at least


@dataclass
class Sampler:
    """The entry ``entry`` of ``program`` at ``params`` through ``backend``, less ``level`` (the
    geometry commands take the solid ``f <= level``)."""

    program: Program
    entry: str
    params: dict
    backend: str = "c"
    math: str = "fast"
    level: float = 0.0
    threads: int = field(default_factory=lambda: os.cpu_count() or 1)
    source: str = ""
    prefix: str = ""
    struct: bytes = b""
    point_source: str = ""
    struct64: bytes = b""
    lipschitz: float | None = None  # the entry's sound bound at params (None: it may jump)
    box: tuple | None = None  # auto: the job's box (its probe grid) ...
    nodes: int = 0  # ... and its size
    probe_seconds: dict = field(default_factory=dict)  # auto: each candidate's time on the probe grid

    def __post_init__(self) -> None:
        if self.backend not in BACKENDS:
            raise error(f"--backend '{self.backend}': choose one of {', '.join(BACKENDS)}")
        if self.backend == "auto":
            self.backend = self._fastest()
        from ..backends import runners
        from ..backends.emitter import Options, default_prefix, emit, symbol

        _keep_block_memory()  # blocks' temporaries of a few MiB, freed and taken again on every thread
        e = self.program.entry(self.entry)
        self.entry = e.name
        values = self.program.param_values(self.params)
        self.prefix = default_prefix(e.name)
        if self.backend == "c":
            runners.c_compiler()  # a clear error when there is none
            src = emit(self.program, e.name, Options("c", math=self.math))
            p = symbol(self.prefix, "params")
            src += (f"\nvoid sdf_block(float *v, const {p} *p, const float *g, long nx, long ny, long nz);\n"
                    f"void sdf_block(float *v, const {p} *p, const float *g, long nx, long ny, long nz) {{\n"
                    f"    {symbol(self.prefix, 'grid')}(v, p, g[0], g[1], g[2], g[3], g[4], g[5], nx, ny, nz);\n}}\n")
            self.source = src
        elif self.backend == "opencl":
            runners.opencl_context()  # BackendUnavailable when there is no OpenCL platform
            self.source = emit(self.program, e.name, Options("opencl", math=self.math))
        self.struct = runners.flat_params(self.program, values, np.float32).tobytes()
        from ..lipschitz import analyze

        bound = analyze(self.program, e.name, self.params).lipschitz
        self.lipschitz = bound if bound is not None and np.isfinite(bound) else None
        if self.backend != "numpy" and _has_c_compiler():
            header = emit(self.program, e.name, Options("c", double=True, math="precise"))
            from .roots import source as roots_source

            self.point_source = (runners._c_wrapper(header, self.prefix, True, "sdf_points")
                                 + roots_source(symbol(self.prefix, "eval"), symbol(self.prefix, "params")))
            self.struct64 = runners.flat_params(self.program, values, np.float64).tobytes()

    def __getstate__(self):
        state = dict(self.__dict__)
        if self.backend != "numpy":  # the workers need the source, not the checked program
            state["program"] = None
        return state

    def __setstate__(self, state):
        self.__dict__.update(state)
        _keep_block_memory()  # in each worker process too

    def _fastest(self) -> str:
        """auto: C, or OpenCL where it samples this entry faster on a probe grid of the job's box.
        Only under --math fast, where both compute the same bits (spec/abi.md), so the choice
        changes the speed and nothing else; and only for jobs of AUTO_NODES nodes or more, where
        building the OpenCL program once pays."""
        if self.math != "fast" or self.box is None or self.nodes < AUTO_NODES:
            return "c"
        from ..backends.runners import BackendUnavailable, opencl_context

        try:
            opencl_context()
        except BackendUnavailable:
            return "c"
        import time

        lo, hi = np.array(self.box[:3]), np.array(self.box[3:])
        spacing = (hi - lo) / (PROBE - 1)
        for name in ("c", "opencl"):
            s = Sampler(self.program, self.entry, self.params, name, self.math, self.level, self.threads)
            s.grid_at(lo, spacing, (4, 4, 4))  # compiles
            t0 = time.perf_counter()
            s.grid_at(lo, spacing, (PROBE,) * 3)
            self.probe_seconds[name] = time.perf_counter() - t0
            if name == "c" and self.probe_seconds["c"] < CHEAP_NODE_SECONDS * PROBE ** 3:
                return "c"  # cheap in C already: the OpenCL build would cost more than it could save
        return min(("c", "opencl"), key=lambda n: self.probe_seconds[n])

    # --- grids -----------------------------------------------------------------------------------
    def grid(self, lat: Lattice, start, shape) -> np.ndarray:
        """The (nz, ny, nx) float32 values of nodes start + (i, j, k), i < shape[0], ..."""
        origin = [lat.origin[a] + lat.h * start[a] for a in range(3)]  # exact (lattice.py)
        return self.grid_at(origin, (lat.h,) * 3, shape)

    def grid_at(self, origin, spacing, shape) -> np.ndarray:
        """The (nz, ny, nx) float32 values at origin + spacing * (i, j, k), the coordinates
        computed in float32 as the grid kernels do (spec/abi.md, "Grids")."""
        nx, ny, nz = (int(n) for n in shape)
        if self.backend == "numpy":
            from ..backends.runners import evaluate_grid

            out = evaluate_grid("numpy", self.program, origin, spacing, (nx, ny, nz), self.entry,
                                self.params, math=self.math)
        elif self.backend == "c":
            out = self._grid_c(origin, spacing, nx, ny, nz)
        else:
            out = self._grid_opencl(origin, spacing, nx, ny, nz)
        if self.level:
            out -= np.float32(self.level)
        return out

    def _grid_c(self, origin, spacing, nx, ny, nz) -> np.ndarray:
        fn = _compiled_c(self.source)
        out = np.empty((nz, ny, nx), dtype=np.float32)
        struct = np.frombuffer(self.struct, dtype=np.float32)
        step = max(1, -(-nz // self.threads))
        pieces = [(k0, min(nz, k0 + step)) for k0 in range(0, nz, step)]
        if not _exact_rows(origin[2], spacing[2], nz):
            pieces = [(0, nz)]  # z not exact in float32: one call, coordinates as the kernel computes them

        def run(piece):
            k0, k1 = piece
            # a piece starting at row k0 computes its z as (oz + sz * k0) + sz * k: exact on a snapped
            # lattice (lattice.py), and pieces are only cut where that holds (see below)
            g = np.array([origin[0], origin[1], origin[2] + spacing[2] * k0, *spacing], dtype=np.float32)
            view = out[k0:k1]
            fn(view.ctypes.data, struct.ctypes.data, g.ctypes.data, nx, ny, k1 - k0)

        if len(pieces) == 1:
            run(pieces[0])
        else:
            with ThreadPoolExecutor(len(pieces)) as pool:
                list(pool.map(run, pieces))
        return out

    def _grid_opencl(self, origin, spacing, nx, ny, nz) -> np.ndarray:
        import pyopencl as cl

        from ..backends import runners
        from ..backends.emitter import GRIDV_RUN, symbol

        ctx, queue = runners.opencl_context()
        prog = runners.build_opencl(self.source)
        lanes = runners.use_gridv(ctx.devices[0], False)
        kernel = cl.Kernel(prog, symbol(self.prefix, "gridv" if lanes else "grid"))
        out = np.empty((nz, ny, nx), dtype=np.float32)
        struct = self.struct if self.program_has_params() else np.zeros(1, dtype=np.int32).tobytes()
        buf = runners.output_buffer(ctx, out)
        o = [np.float32(v) for v in origin]
        s = [np.float32(v) for v in spacing]
        kernel.set_args(buf, struct, *o, *s, np.uint32(nx), np.uint32(ny), np.uint32(nz))
        if lanes:
            cl.enqueue_nd_range_kernel(queue, kernel, (-(-nx // GRIDV_RUN), ny, nz), runners.gridv_local_size(ny))
        else:
            cl.enqueue_nd_range_kernel(queue, kernel, (nx, ny, nz), runners.grid_local_size(ctx.devices[0], (nx, ny, nz)))
        runners.read_back(queue, buf, out)
        return out

    def program_has_params(self) -> bool:
        return len(self.struct) > 4 or (self.program is not None and bool(self.program.params))

    # --- points ----------------------------------------------------------------------------------
    def points(self, pts: np.ndarray) -> np.ndarray:
        """float64 values at (N, 3) float64 points: the generated C in double with the C library's
        functions where there is a C compiler (one call per batch, however small), else the numpy
        reference in float64 (the same function; tests/test_backends.py checks they agree)."""
        if self.point_source:
            fn = _compiled_c(self.point_source, "sdf_points", (ctypes.c_void_p, ctypes.c_void_p, ctypes.c_long,
                                                               ctypes.c_void_p))
            p = np.ascontiguousarray(pts, dtype=np.float64)
            out = np.empty(len(p))
            struct = np.frombuffer(self.struct64, dtype=np.float64)
            step = max(POINT_CHUNK, -(-len(p) // self.threads))

            def run(s0):
                fn(p[s0:].ctypes.data, out[s0:].ctypes.data, min(step, len(p) - s0), struct.ctypes.data)

            starts = range(0, len(p), step)
            if len(starts) <= 1:
                for s0 in starts:
                    run(s0)
            else:
                with ThreadPoolExecutor(len(starts)) as pool:
                    list(pool.map(run, starts))
            return out - self.level if self.level else out
        if self.program is None:
            raise AssertionError("point evaluation needs the program (Sampler.with_program)")
        out = self.program.evaluate(pts, entry=self.entry, params=self.params, double=True, math="precise")
        return out - self.level if self.level else out


    def roots(self, base: np.ndarray, axis: np.ndarray, t: np.ndarray, f_lo: np.ndarray, f_hi: np.ndarray,
              near: np.ndarray, box, h: float, tol: float, steps: int) -> bool:
        """Move each vertex's lower node ``base`` (n, 3) to the root of max(f, box) - level along its
        edge, in place, by roots.py's C; False (nothing done) without compiled point code."""
        if not self.point_source or len(base) == 0:
            return bool(self.point_source)
        fn = _compiled_c(self.point_source, "sdf_roots", (ctypes.c_void_p,) * 6 + (ctypes.c_long,) + (
            ctypes.c_void_p,) * 2 + (ctypes.c_double,) * 3 + (ctypes.c_long,))
        arrays = [np.ascontiguousarray(a, dtype=d) for a, d in (
            (axis, np.int64), (t, np.float64), (f_lo, np.float64), (f_hi, np.float64), (near, np.uint8))]
        struct = np.frombuffer(self.struct64, dtype=np.float64)
        b = np.asarray(box, dtype=np.float64)
        fn(base.ctypes.data, *(a.ctypes.data for a in arrays), len(base), struct.ctypes.data, b.ctypes.data,
           float(h), float(tol), float(self.level), int(steps))
        return True


_ALLOCATOR = False


def _keep_block_memory() -> None:
    """Program's allocator tuning (heap allocation up to 4 MiB), and for the geometry commands,
    whose blocks free and take again arrays of 4-32 MiB on every thread (a block's float64 field,
    a slab's triangles, a chunk's pyramid): heap allocation up to glibc's largest threshold, and
    trimming only past 128 MiB of free heap, so that they stop paying page faults each time
    (gyroid_3d at 512^3: the system time of a .zarr 1.5 -> 0.7 s, of a mesh 2.4 -> 1.8 s). Once
    per process, glibc only, as Program's."""
    global _ALLOCATOR
    _keep_freed_memory()
    if not _ALLOCATOR:
        _ALLOCATOR = True
        set_allocator(32 << 20, 128 << 20)


def _exact_rows(o: float, s: float, n: int) -> bool:
    """Whether float32(o + s * k) is exact for every row k < n (then rows can be split)."""
    o32, s32 = np.float32(o), np.float32(s)
    if float(o32) != o or float(s32) != s:
        return False
    k = np.arange(n, dtype=np.float64)
    return bool(np.all((o + s * k).astype(np.float32).astype(np.float64) == o + s * k))


def _has_c_compiler() -> bool:
    from ..backends.runners import BackendUnavailable, c_compiler

    try:
        c_compiler()
    except BackendUnavailable:
        return False
    return True


GRID_ARGS = (ctypes.c_void_p,) * 3 + (ctypes.c_long,) * 3


def _compiled_c(source: str, name: str = "sdf_block", argtypes=GRID_ARGS):
    fn = _COMPILED.get((name, id(source), C_GRID_FLAGS))  # the same string object: no need to hash it
    if fn is not None and _COMPILED.get(("source", id(source))) is source:
        return fn
    key = (name, hashlib.sha256(source.encode()).hexdigest(), C_GRID_FLAGS)
    fn = _COMPILED.get(key)
    if fn is None:
        from ..backends.runners import compile_c_source

        lib = compile_c_source(source, C_GRID_FLAGS)
        fn = getattr(lib, name)
        fn.argtypes = list(argtypes)
        fn.restype = None
        _COMPILED[key] = fn
    _COMPILED[(name, id(source), C_GRID_FLAGS)] = fn
    _COMPILED[("source", id(source))] = source  # keeps the string alive, so its id is not reused
    return fn
