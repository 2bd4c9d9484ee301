"""Loading a program: imports, checking, lowering; and the public Program object.

``load(path)`` reads a file and everything it imports, checks it and lowers it to one IR
graph. Module imports (``import shapes;``) are searched in the directories of the
``SDFLANG_PATH`` environment variable, then in the standard library; file imports
(``import "lib/x.sdf";``) are relative to the importing file.
"""

from __future__ import annotations

import os
import sys
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from . import ast
from .checker import EntryInfo, ParamInfo, check_modules
from .diagnostics import Diagnostic, SdfError, Source, did_you_mean, error
from .evaluate import evaluate_nodes
from .ir import Graph
from .parser import decode_source, deep_recursion, parse_source, read_source, too_deep
from .types import Type


def builtin_stdlib_dir() -> Path | None:
    """The standard library's folder (installed beside the package, or in a checkout)."""
    here = Path(__file__).resolve().parent
    for candidate in (here / "stdlib", here.parent / "stdlib"):
        if candidate.is_dir():
            return candidate
    return None


def stdlib_dirs() -> list[Path]:
    """Where `import NAME;` looks: SDFLANG_PATH entries, then the standard library."""
    dirs = [Path(p) for p in os.environ.get("SDFLANG_PATH", "").split(os.pathsep) if p]
    lib = builtin_stdlib_dir()
    return dirs + ([lib] if lib is not None else [])


EVAL_CHUNK = 262144  # points per pass of the reference evaluator (gyroid_3d at 256^3: 94 -> 113 Mevals/s from 131072)
_ALLOCATOR_TUNED = False


def _keep_freed_memory() -> None:
    """glibc hands the reference evaluator's 512 KiB temporaries back to the kernel at once
    (mmap above 128 KiB, heap trimming), so every chunk pays page faults again: 2.5x slower on
    a 256^3 grid. Heap allocation up to 4 MiB and trimming only beyond 32 MiB of free heap keep
    them (measured in bench/throughput.py; values are unchanged). Once per process, glibc only."""
    global _ALLOCATOR_TUNED
    if _ALLOCATOR_TUNED:
        return
    _ALLOCATOR_TUNED = True
    set_allocator(4 << 20, 32 << 20)


def set_allocator(mmap_threshold: int, trim_threshold: int) -> None:
    """glibc's thresholds: heap allocation up to mmap_threshold bytes, heap trimming only beyond
    trim_threshold bytes free. Nothing on other platforms or with SDFLANG_NO_MALLOPT set."""
    if os.environ.get("SDFLANG_NO_MALLOPT") or not sys.platform.startswith("linux"):
        return
    import ctypes

    try:
        mallopt = ctypes.CDLL("libc.so.6").mallopt
    except (OSError, AttributeError):
        return  # not glibc
    m_trim_threshold, m_mmap_threshold = -1, -3
    mallopt(m_mmap_threshold, mmap_threshold)
    mallopt(m_trim_threshold, trim_threshold)


@dataclass
class Program:
    """A checked program: its IR graph, params, entries and any warnings."""

    path: str
    graph: Graph
    params: list[ParamInfo]
    entries: list[EntryInfo]
    warnings: list[Diagnostic] = field(default_factory=list)
    files: list[str] = field(default_factory=list)  # the files read: the main one, then its imports (resolved paths)

    def entry(self, name: str | None = None) -> EntryInfo:
        """The named entry, or the first (default) one."""
        if name is None:
            return self.entries[0]
        for e in self.entries:
            if e.name == name:
                return e
        names = [e.name for e in self.entries]
        raise error(f"no sdf entry '{name}' in {self.path}{did_you_mean(name, names)} "
                    f"(entries: {', '.join(names)})")

    def param(self, name: str) -> ParamInfo:
        for p in self.params:
            if p.name == name:
                return p
        names = [p.name for p in self.params]
        raise error(f"no param '{name}' in {self.path}{did_you_mean(name, names)}"
                    + (f" (params: {', '.join(names)})" if names else " (it declares no params)"))

    def param_values(self, overrides: dict | None = None) -> dict[str, tuple[float, ...]]:
        """Flat component tuples for every param: defaults, replaced by overrides."""
        values = {p.name: p.default for p in self.params}
        for name, value in (overrides or {}).items():
            info = self.param(name)
            flat = tuple(float(x) for x in np.asarray(value, dtype=np.float64).reshape(-1))
            if len(flat) != info.type.size:
                raise error(f"param '{name}' is a {info.type} ({info.type.size} number"
                            f"{'s' * (info.type.size > 1)}), got {len(flat)}")
            values[name] = flat
        return values

    def evaluate(self, points, entry: str | None = None, params: dict | None = None, double: bool = False,
                 math: str = "precise"):
        """The entry's values at an (N, 3) array of points (float32, or float64 with double).
        ``math="fast"`` models the generated code's own float32 math (sdflang.fastmath) exactly;
        ``precise`` (and ``native``, which numpy cannot model) use numpy's functions."""
        pts = np.asarray(points)
        if pts.ndim != 2 or pts.shape[1] != 3:
            raise error(f"points must be an (N, 3) array, got shape {pts.shape}")
        dtype = np.float64 if double else np.float32
        root = self.entry(entry).root
        values = self.param_values(params)
        if len(pts) <= EVAL_CHUNK:
            (out,) = evaluate_nodes(self.graph, [root], pts, values, dtype, math=math)
            return out
        # Chunks whose temporaries stay in cache (3-4x faster than whole arrays), on every core
        # (numpy releases the GIL in its loops); each value is computed exactly as alone.
        _keep_freed_memory()
        out = np.empty(len(pts), dtype=dtype)

        def run(start: int) -> None:
            part = pts[start:start + EVAL_CHUNK]
            (out[start:start + len(part)],) = evaluate_nodes(self.graph, [root], part, values, dtype, math=math)

        starts = range(0, len(pts), EVAL_CHUNK)
        workers = min(len(starts), os.cpu_count() or 1)
        if workers == 1:
            for start in starts:
                run(start)
        else:
            from concurrent.futures import ThreadPoolExecutor

            with ThreadPoolExecutor(workers) as pool:
                list(pool.map(run, starts))
        return out


    # --- geometry out (sdflang.geometry, spec/geometry.md) -----------------------------------------
    def mesh(self, out=None, entry: str | None = None, params: dict | None = None, **options):
        """The closed mesh of the entry's ``f <= level`` in ``box`` (as ``sdfc mesh``): (vertices
        (n, 3) float64, faces (m, 3) int64), also written to ``out`` (.stl, .obj, .ply, .glb, .3mf)
        when given. Options: box, voxel or resolution, level, backend, math, block, workers,
        scheduler, progress, decimate. With ``decimate=E`` the mesh is decimated within E of the
        surface and the decimation's report (spec/geometry.md) comes third: (vertices, faces, report)."""
        from .geometry import mesh_cli

        _, verts, faces, *report = mesh_cli.mesh_program(self, entry, params, **options)
        if out is not None:
            suffix = Path(out).suffix.lower()
            if suffix not in mesh_cli.MESH_FORMATS:
                raise error(f"'{out}': choose a mesh format by its suffix: {', '.join(mesh_cli.MESH_FORMATS)}")
            from .cli import write_atomically

            write_atomically(str(out), mesh_cli.mesh_bytes(verts, faces, mesh_cli.MESH_FORMATS[suffix]))
        return (verts, faces, *report)

    def voxelize(self, out, entry: str | None = None, params: dict | None = None, **options) -> dict:
        """The sampled field or its occupancy written to ``out`` (.npy, .zarr, .vti, .tif), as
        ``sdfc voxelize``; returns its summary. Options as sdflang.geometry.voxelize."""
        from .geometry import voxelize

        return voxelize(self, out, entry, params, **options)

    def measure(self, entries: list[str] | None = None, params: dict | None = None, **options) -> dict:
        """Volume fraction, surface area and error estimates of each entry (``sdfc measure --json``)."""
        from .geometry import measure_program

        return measure_program(self, entries, params, **options)


class _Loader:
    """Parses a main file and its imports, depth first, detecting cycles."""

    def __init__(self) -> None:
        self.modules: list[ast.Module] = []
        self.by_key: dict[str, ast.Module] = {}
        self.active: list[str] = []

    def load(self, src: Source, key: str) -> ast.Module:
        mod = parse_source(src)
        self.by_key[key] = mod
        self.active.append(key)
        problems: list[Diagnostic] = []
        for imp in mod.imports:
            try:
                self._import(imp, src)
            except SdfError as exc:
                problems.extend(exc.diagnostics)
        self.active.pop()
        self.modules.append(mod)
        if problems:
            raise SdfError(problems)
        return mod

    def _import(self, imp: ast.Import, importer: Source) -> None:
        try:
            target = self._resolve(imp, importer)
            key = str(target.resolve())
        except OSError as exc:  # a name too long, no search permission, ...: exists() raises for all but ENOENT
            shown = imp.path if len(imp.path) <= 100 else f"{imp.path[:50]}...{imp.path[-25:]}"
            raise error(f"cannot import '{shown}': {exc.strerror or exc}", imp.span) from None
        if key in self.active:
            chain = self.active[self.active.index(key):] + [key]
            names = " -> ".join(Path(k).name for k in chain)
            raise error(f"import cycle: {names}", imp.span)
        if key in self.by_key:
            return
        try:
            src = read_source(target, shown=_shown_path(target))
        except SdfError as exc:
            raise error(f"cannot import '{imp.path}': {exc.diagnostics[0].message}", imp.span) from None
        self.load(src, key)

    def _resolve(self, imp: ast.Import, importer: Source) -> Path:
        """The file an import names."""
        if not imp.is_file:
            return self._find_module(imp)
        base = Path(importer.path).parent if importer.path not in ("<input>", "-") else Path.cwd()
        target = (base / imp.path)
        if not target.exists():
            raise error(f"cannot import '{imp.path}': no such file (looked for {target})", imp.span)
        if not target.is_file():
            raise error(f"cannot import '{imp.path}': not a regular file", imp.span)
        return target

    def _find_module(self, imp: ast.Import) -> Path:
        rel = Path(*imp.path.split(".")).with_suffix(".sdf")
        dirs = stdlib_dirs()
        for d in dirs:
            if (d / rel).is_file():
                return d / rel
        known = sorted({p.relative_to(d).with_suffix("").as_posix().replace("/", ".")
                        for d in dirs for p in d.rglob("*.sdf")})
        raise error(f"cannot find module '{imp.path}'{did_you_mean(imp.path, known)}"
                    + (f" (available: {', '.join(known)})" if known else ""), imp.span)


def _shown_path(path: Path) -> str:
    try:
        return os.path.relpath(path)
    except ValueError:
        return str(path)


def load_source(src: Source) -> Program:
    """Check and lower a program given as a Source (its imports are read from disk)."""
    loader = _Loader()
    key = str(Path(src.path).resolve()) if src.path not in ("<input>", "-") else "<input>"
    main = loader.load(src, key)
    try:
        with deep_recursion():
            elab = check_modules(main, loader.modules)
    except RecursionError:
        raise too_deep(src) from None
    params = [elab.params[name] for name in elab.param_decls]
    warnings = [d for d in elab.diags if d.severity == "warning"]
    files = [key] + [k for k in loader.by_key if k != key]
    return Program(src.path, elab.g, params, elab.entries, warnings, files)


def load(path: str | Path) -> Program:
    """Read, check and lower a .sdf file; raises SdfError with located diagnostics."""
    return load_source(read_source(path))


def loads(text: str, path: str = "<input>") -> Program:
    """Check and lower program text (file imports are relative to the current directory)."""
    return load_source(decode_source(path, text.encode("utf-8")))


def param_json(p: ParamInfo, field: str | None = None) -> dict:
    """The `sdfc check --json` description of a param (with ``field``, the name of its field in
    the generated params struct, the same in every target)."""
    lo = hi = None
    if p.lo is not None:
        if p.scalar_range:
            lo, hi = p.lo[0], p.hi[0]
        else:
            lo, hi = p.shaped(p.lo), p.shaped(p.hi)
    out = {"name": p.name, "type": str(p.type), "default": p.shaped(p.default), "min": lo, "max": hi}
    if field is not None:
        out["field"] = field
    return out


__all__ = ["Program", "load", "loads", "load_source", "param_json", "stdlib_dirs", "Type"]
