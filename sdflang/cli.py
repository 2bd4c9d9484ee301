"""The `sdfc` command line: every command (check, eval, compile, render, sample, fit, and the geometry commands).

Usage errors (the argument parser's: an unknown command or option, a missing argument) exit 2
with `sdfc COMMAND: error:`; every other user error ends in located diagnostics on stderr and
exit status 1, never a traceback; output files are written whole or not at all, and never over an
input (sdflang/cli_paths.py). A reader that closes the pipe early (`sdfc check --json | head -1`)
ends sdfc quietly with status 141; a stdout that cannot be written (full, closed) is an error.
"""

from __future__ import annotations

import argparse
import importlib
import io
import json
import math
import os
import sys
import tempfile
import warnings
from pathlib import Path

import numpy as np

from . import __version__
from .cli_paths import check_paths, shorten
from .diagnostics import Diagnostic, SdfError, error
from .fit import load_npy
from .parser import MAX_SOURCE_BYTES, decode_source, read_source
from .program import Program, load_source, param_json
from .tables import (
    DEFAULT_MATH,
    EVAL_BACKENDS,
    FUNCTIONS,
    GLSL_MODES,
    GLSL_VERSIONS,
    MATH_MODES,
    TARGETS,
    strategy_choices,
)


def _read(path: str):
    if path == "-":
        data = sys.stdin.buffer.read(MAX_SOURCE_BYTES + 1)
        if len(data) > MAX_SOURCE_BYTES:
            raise error(f"cannot read standard input: larger than {MAX_SOURCE_BYTES >> 20} MiB; .sdf programs are text")
        return decode_source("<stdin>", data)
    if path == "":
        raise error("cannot read '': the path is empty")
    return read_source(path)


def _print_diagnostics(diags: list[Diagnostic]) -> None:
    for d in diags:
        print(d.render(), file=sys.stderr)


# The optional modules: the distribution that provides each, and the pip extra of pyproject.toml
# ([project.optional-dependencies]) that installs it.
OPTIONAL_MODULES = {
    "pyopencl": ("pyopencl", "opencl"),
    "moderngl": ("moderngl", "glsl"),
    "wgpu": ("wgpu", "wgsl"),
    "PIL": ("Pillow", "render"),
    "tqdm": ("tqdm", "render"),
    "scipy": ("SciPy", "fit"),
    "cma": ("cma", "fit"),
    "flip_evaluator": ("flip-evaluator", "fit"),
    "skimage": ("scikit-image", "fit"),
    **{m: (d, "geometry") for m, d in (("trimesh", "trimesh"), ("zarr", "zarr"), ("ome_zarr", "ome-zarr"),
                                      ("tifffile", "tifffile"), ("distributed", "dask.distributed"))},
    "aiohttp": ("aiohttp", "preview"),
    "watchfiles": ("watchfiles", "preview"),
}


def _install_hint(extra: str) -> str:
    return f"pip install 'sdflang[{extra}]'"


def _import_problem(module: str) -> str | None:
    """Why an optional module does not import ("which is not installed", ...), or None when it does."""
    try:
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")  # cma warns that matplotlib (for its plots) is missing
            importlib.import_module(module)
    except ImportError as exc:
        if isinstance(exc, ModuleNotFoundError) and (exc.name or "").partition(".")[0] == module:
            return f"{OPTIONAL_MODULES[module][0]}, which is not installed"
        return f"{OPTIONAL_MODULES[module][0]}, which does not import ({exc})"
    return None


def require(what: str, extra: str, *modules: str) -> None:
    """Stop with a diagnostic naming the pip extra when an optional module that `what` needs does not import."""
    problems = [p for p in map(_import_problem, modules) if p is not None]
    if problems:
        raise error(f"{what} needs {'; and '.join(problems)}: {_install_hint(extra)}")


def parse_set(items: list[str], option: str = "--set") -> dict[str, list[float]]:
    """`--set NAME=VALUE` options (or --init): VALUE is one number or comma-separated numbers.
    A name given twice is an error."""
    out: dict[str, list[float]] = {}
    given: dict[str, str] = {}
    for item in items:
        name, sep, value = item.partition("=")
        name = name.strip()
        if not sep or not name:
            raise error(f"{option} '{item}': expected NAME=VALUE, e.g. {option} eta=100 or {option} a=7,10,15")
        if name in given:
            raise error(f"{option} {name} is given twice: '{given[name]}' and '{item}'")
        given[name] = item
        try:
            numbers = [float(x) for x in value.split(",")]
        except ValueError:
            raise error(f"{option} '{item}': '{value}' is not a number or comma-separated numbers") from None
        if not all(np.isfinite(numbers)):
            raise error(f"{option} '{item}': values must be finite")
        out[name] = numbers
    return out


def resolve_params(program: Program, items: list[str]) -> dict[str, list[float]]:
    """Check --set values against the program's params (names, sizes, ranges)."""
    values = parse_set(items)
    flat = program.param_values(values)
    for name in values:
        info = program.param(name)
        if info.lo is None:
            continue
        for i, (lo, x, hi) in enumerate(zip(info.lo, flat[name], info.hi)):
            if not lo <= x <= hi:
                comp = "" if info.type.size == 1 else f" component {i}"
                raise error(f"--set {name}:{comp} value {_num(x)} is outside the declared range "
                            f"[{_num(lo)}, {_num(hi)}]")
    return values


def load_entry(args):
    """FILE's program (its warnings printed), --entry and the --set params: what most commands
    start from."""
    program = load_source(_read(args.file))
    _print_diagnostics(program.warnings)
    return program, program.entry(args.entry), resolve_params(program, args.set)


def _check_float32(program: Program, values: dict, what: str) -> None:
    """Float code holds params as float32: values beyond its range would become infinite."""
    limit = float(np.finfo(np.float32).max)
    given = program.param_values(values)
    for p in program.params:
        for x in given[p.name]:
            if abs(x) > limit:
                tail = f"is beyond float32 (|x| <= {limit:.4g}), in which {what} computes" + (
                    " (use --double)" if what == "eval" else "")
                if p.name in (values or {}):
                    raise error(f"--set {p.name}: {_num(x)} {tail}")
                raise error(f"param '{p.name}': its default {_num(x)} {tail}; give --set {p.name}=...", p.span)


def check_float32_declarations(program: Program, what: str) -> None:
    """Float code holds params as float32: a declared default or range beyond it is an error at
    the declaration (the values would be infinite there, and the bounds over the range too)."""
    limit = float(np.finfo(np.float32).max)
    for p in program.params:
        for label, vals in (("default", p.default), ("range", (p.lo or ()) + (p.hi or ()))):
            big = [x for x in vals if abs(x) > limit]
            if big:
                raise error(f"param '{p.name}': its {label} reaches {_num(big[0])}, beyond float32 (|x| <= "
                            f"{limit:.4g}), in which {what} holds params (use --double)", p.span)


def _json_safe(x):
    """JSON without NaN or Infinity (not valid JSON): non-finite numbers become null."""
    if isinstance(x, float) and not math.isfinite(x):
        return None
    if isinstance(x, dict):
        return {k: _json_safe(v) for k, v in x.items()}
    if isinstance(x, (list, tuple)):
        return [_json_safe(v) for v in x]
    return x


def _num(x: float) -> str:
    """A number as written: integers without '.0', others in full (round-trip) precision."""
    return str(int(x)) if float(x).is_integer() and abs(x) < 1e15 else repr(float(x))


def cmd_check(args) -> int:
    shown = "<stdin>" if args.file == "-" else args.file
    try:
        program = load_source(_read(args.file))
    except SdfError as exc:
        if args.json:
            print(json.dumps({"file": shown, "entries": [],
                              "diagnostics": [d.to_json() for d in exc.diagnostics]}, indent=2))
        else:
            _print_diagnostics(exc.diagnostics)
        return 1
    from .lipschitz import analyze

    bounds = {e.name: analyze(program, e.name) for e in program.entries}
    notes = [Diagnostic("note", f"entry '{name}' has no Lipschitz bound: {b.reason}", b.reason_span)
             for name, b in bounds.items() if b.lipschitz is None]
    if args.json:
        from .backends.emitter import field_names

        try:
            fields = field_names(program.params)
        except SdfError as exc:  # two params that would share a struct field: no target can take the program
            print(json.dumps({"file": shown, "entries": [],
                              "diagnostics": [d.to_json() for d in program.warnings + exc.diagnostics]}, indent=2))
            return 1
        entries = [{"name": e.name, "lipschitz": bounds[e.name].lipschitz,
                    "params": [param_json(p, fields[p.name]) for p in program.params]} for e in program.entries]
        print(json.dumps({"file": shown, "entries": entries,
                          "diagnostics": [d.to_json() for d in program.warnings + notes]}, indent=2))
        return 0
    _print_diagnostics(program.warnings + notes)
    if args.explain:
        for e in program.entries:
            print(f"entry '{e.name}':")
            print(bounds[e.name].explain())
    if args.ir:
        print(program.graph.describe([e.root for e in program.entries]))
    names = ", ".join(e.name for e in program.entries)
    n = len(program.params)
    print(f"{shown}: ok: {len(program.entries)} entr{'y' if len(program.entries) == 1 else 'ies'} ({names}), "
          f"{n} param{'s' * (n != 1)}, {len(program.graph)} IR nodes")
    for name, b in bounds.items():
        print(f"  {name}: Lipschitz bound {b.lipschitz:.6g} at the default params" if b.lipschitz is not None
              else f"  {name}: no Lipschitz bound ({b.reason})")
    return 0


def _load_points(path: str) -> np.ndarray:
    pts = load_npy(path, "--points")
    if pts.ndim != 2 or pts.shape[1] != 3:
        raise error(f"--points '{path}': expected an (N, 3) array, got shape {pts.shape}")
    if pts.dtype.kind != "f" or pts.dtype.itemsize not in (4, 8):
        raise error(f"--points '{path}': expected float32 or float64, got {pts.dtype}")
    return pts.astype(pts.dtype.newbyteorder("="), copy=False)


def write_atomically(path: str, data: bytes) -> None:
    """Write a file so that it appears complete or not at all (a temp file, then a rename)."""
    write_all_atomically({path: data})


def check_output_path(path: str, what: str) -> Path:
    """An output path's directory, after refusing a directory as the path or a missing directory,
    and a path the OS cannot look up (a name too long, ...)."""
    if path == "":
        raise error(f"{what} '': the path is empty")
    target = Path(path)
    try:
        if target.is_dir():
            raise error(f"{what} '{path}': is a directory")
        parent = target.parent if str(target.parent) else Path(".")
        if not parent.is_dir():
            raise error(f"{what} '{path}': directory '{parent}' does not exist")
    except OSError as exc:  # is_dir raises for all but a missing path: ENAMETOOLONG, EACCES, ...
        raise error(f"{what} '{shorten(path)}': cannot write there: {exc.strerror or exc}") from None
    return parent


def write_all_atomically(files: dict[str, bytes], what: str = "-o") -> None:
    """Write several files all or none: every one goes to a temp file beside its target first,
    and only when all are written are they renamed into place. New files get the usual mode
    (0666 less the umask); a replaced file keeps its mode."""
    umask = os.umask(0)
    os.umask(umask)
    staged: list[tuple[str, Path]] = []
    try:
        for path, data in files.items():
            target, parent = Path(path), check_output_path(path, what)
            try:
                fd, tmp = tempfile.mkstemp(prefix=".sdfc-", dir=parent)
            except OSError as exc:
                raise error(f"{what} '{path}': cannot write there: {exc.strerror or exc}") from None
            staged.append((tmp, target))
            try:
                with os.fdopen(fd, "wb") as fh:
                    fh.write(data)
                mode = target.stat().st_mode & 0o7777 if target.exists() else 0o666 & ~umask
                os.chmod(tmp, mode)
            except OSError as exc:
                raise error(f"{what} '{path}': cannot write: {exc.strerror or exc}") from None
        for tmp, target in staged:
            try:
                os.replace(tmp, target)
            except OSError as exc:
                raise error(f"{what} '{target}': cannot write: {exc.strerror or exc}") from None
        staged = []
    finally:
        for tmp, _ in staged:
            try:
                os.unlink(tmp)
            except OSError:
                pass


def npy_bytes(array: np.ndarray) -> bytes:
    buf = io.BytesIO()
    np.save(buf, array)
    return buf.getvalue()


def cmd_eval(args) -> int:
    from .backends import runners

    program, entry, params = load_entry(args)
    pts = _load_points(args.points)
    if not args.double:
        _check_float32(program, params, "eval")
    if args.function == "normalized":
        from .bounds import build

        L = build(program, entry.name)(program.param_values(params))  # the runtime bound f / L divides by
        if not (math.isfinite(L) and (args.double or L <= float(np.finfo(np.float32).max))):
            raise error(f"entry '{entry.name}' has no Lipschitz bound at these params, which --function normalized "
                        "needs (sdfc check --explain says why)")
    with np.errstate(over="ignore"):  # float64 coordinates beyond float32 become infinite, as the backends take them
        cast = pts.astype(np.float64 if args.double else np.float32, copy=False)
    if args.backend == "opencl":
        require("sdfc eval --backend opencl", "opencl", "pyopencl")
    elif args.backend == "glsl":
        require("sdfc eval --backend glsl", "glsl", "moderngl")
    elif args.backend == "wgsl":
        require("sdfc eval --backend wgsl", "wgsl", "wgpu")
    out = runners.evaluate(args.backend, program, cast, entry=entry.name, params=params, double=args.double,
                           function=args.function, math=args.math)
    note = _nonfinite_points_note(pts, cast, out)
    if note:
        print(f"sdfc: warning: {note}", file=sys.stderr)
    write_atomically(args.output, npy_bytes(out.astype(np.float64 if args.double else np.float32)))
    return 0


def _nonfinite_points_note(pts: np.ndarray, cast: np.ndarray, values: np.ndarray) -> str | None:
    """What became of the points that are not finite in the precision evaluated (`cast`: NaN or
    infinite coordinates, or float64 coordinates beyond float32), or None when every point is finite."""
    bad = ~np.isfinite(cast).all(axis=1)
    n = int(bad.sum())
    if n == 0:
        return None
    first = int(np.argmax(bad))
    overflow = int((bad & np.isfinite(pts).all(axis=1)).sum())
    where = f"the first at index {first}"
    if overflow:
        where += f"; {overflow} of them only beyond float32: use --double"
    v = values[bad]
    kinds = [(int(np.isnan(v).sum()), "NaN"), (int((v == np.inf).sum()), "+inf"), (int((v == -np.inf).sum()), "-inf"),
             (int(np.isfinite(v).sum()), "finite")]
    kinds = [(k, word) for k, word in kinds if k]
    said = (f"their values are {kinds[0][1]}" if len(kinds) == 1
            else "their values are " + ", ".join(f"{k} {word}" for k, word in kinds))
    in_float32 = " in float32" if overflow else ""
    return f"{n} of {len(pts)} points are not finite{in_float32} ({where}); {said}"


def _math_option(parser, text: str) -> None:
    parser.add_argument("--math", choices=MATH_MODES, default=DEFAULT_MATH, help=text)


def cmd_compile(args) -> int:
    from .backends import Options, emit

    program = load_source(_read(args.file))
    _print_diagnostics(program.warnings)
    if not 1 <= args.bound_leaves <= 4096:
        raise error(f"--bound-leaves {args.bound_leaves}: choose from 1 to 4096")
    if not args.double:
        check_float32_declarations(program, "the generated code")
    if args.glsl_mode != GLSL_MODES[0] and args.target != "glsl":
        raise error(f"--glsl-mode {args.glsl_mode}: only for --target glsl")
    if args.glsl_version != GLSL_VERSIONS[0] and args.target != "glsl":
        raise error(f"--glsl-version {args.glsl_version}: only for --target glsl")
    if (args.glsl_set, args.glsl_binding, args.glsl_push_constants) != (0, 0, False) and args.target != "glsl":
        raise error("--glsl-set, --glsl-binding, --glsl-push-constants: only for --target glsl --glsl-mode vulkan")
    opts = Options(args.target, prefix=args.prefix, double=args.double, glsl_version=args.glsl_version,
                   glsl_mode=args.glsl_mode, glsl_set=args.glsl_set, glsl_binding=args.glsl_binding,
                   glsl_push_constants=args.glsl_push_constants,
                   bound_leaves=args.bound_leaves, math=args.math, param_grad=args.function == "param-grad")
    text = emit(program, args.entry, opts)
    if args.output in (None, "-"):
        sys.stdout.write(text)
    else:
        write_atomically(args.output, text.encode("utf-8"))
    return 0


def _floats(text: str, n: tuple[int, ...], what: str) -> tuple[float, ...]:
    try:
        vals = tuple(float(x) for x in text.split(","))
    except ValueError:
        raise error(f"{what} '{text}': expected {' or '.join(map(str, n))} comma-separated numbers") from None
    if len(vals) not in n or not all(np.isfinite(vals)):
        raise error(f"{what} '{text}': expected {' or '.join(map(str, n))} finite comma-separated numbers")
    return vals


def _size(text: str, option: str = "--size") -> tuple[int, int]:
    w, sep, h = text.lower().partition("x")
    if not sep or not w.isascii() or not h.isascii() or not w.isdigit() or not h.isdigit():
        raise error(f"{option} '{text}': expected WIDTHxHEIGHT, e.g. 512x512")
    if int(w) < 1 or int(h) < 1:
        raise error(f"{option} '{text}': sizes must be at least 1")
    return int(w), int(h)


def cmd_render(args) -> int:
    from . import render as R

    program, entry, params = load_entry(args)
    strategy, every_n = R.parse_strategy(args.strategy)
    w, h = _size(args.size)
    cam = R.Camera()
    if args.camera:
        v = _floats(args.camera, (6, 7), "--camera")
        cam = R.Camera(v[0:3], v[3:6], cam.up, v[6] if len(v) == 7 else cam.fov)
    if args.up:
        cam.up = _floats(args.up, (3,), "--up")
    if not 0 < cam.fov < 180:
        raise error(f"--camera: the field of view must lie in (0, 180) degrees, got {cam.fov:g}")
    box = _floats(args.box, (6,), "--box") if args.box else R.RenderOptions().box
    for name in ("precision", "eps", "gain", "gate_scale", "relax"):
        if not getattr(args, name) > 0:
            raise error(f"--{name.replace('_', '-')}: must be positive")
    if not 0 < args.delta_min <= 1:
        raise error("--delta-min: must lie in (0, 1]")
    if args.band is not None and not args.band > 0:
        raise error("--band: must be positive")
    if not 1 <= args.max_steps <= 10_000_000:
        raise error("--max-steps: must be from 1 to 10000000")
    if not (math.isfinite(args.t_min) and args.t_min >= 0):
        raise error("--t-min: must be a finite number >= 0")
    if not (args.t_max > args.t_min):  # also rejects NaN
        raise error("--t-max: must exceed --t-min")
    if args.bricks is not None and not 0 <= args.bricks <= R.MAX_BRICKS:
        raise error(f"--bricks: must be from 0 to {R.MAX_BRICKS}")
    packets = {"auto": None, "on": True, "off": False}[args.packets]
    _check_float32(program, params, "render")
    opts = R.RenderOptions(
        width=w, height=h, strategy=strategy, every_n=every_n, camera=cam, box=box, precision=args.precision,
        t_min=args.t_min, t_max=args.t_max, max_steps=args.max_steps, eps=args.eps, delta_min=args.delta_min,
        gain=args.gain, band=args.band, gate_scale=args.gate_scale, relax=args.relax, bricks=args.bricks, packets=packets,
        cut=not args.no_cut,
        overlap_check=not args.no_overlap_check, gradient=args.gradient,
        shadows=args.shadows, ao=args.ao, math=args.math,
        light=_floats(args.light, (3,), "--light") if args.light else R.RenderOptions().light,
        albedo=_floats(args.color, (3,), "--color") if args.color else R.RenderOptions().albedo,
        background=_floats(args.background, (3,), "--background") if args.background else R.RenderOptions().background,
    )
    R._check(opts)  # before the OpenCL device: the float32 ranges, the box
    named = {"-o": args.output, "--stats": args.stats, "--heatmap": args.heatmap, "--depth": args.depth,
             "--normals": args.normals}
    outputs = {option: p for option, p in named.items() if p is not None}
    resolved = [os.path.realpath(p) for p in outputs.values()]
    for i, p in enumerate(resolved):
        if p in resolved[:i]:
            raise error(f"'{list(outputs.values())[i]}' is named as two outputs")
    for option, path in outputs.items():
        check_output_path(path, option)
    require("sdfc render", "render", "pyopencl", "PIL")
    progress = None if args.progress is None else args.progress == "on"
    _warn_without_progress_bar(args.progress)
    result = R.render(program, entry.name, params, opts, progress=progress)
    stats = dict(result.stats)
    if args.compare:
        ref_opts = R.RenderOptions(**{**opts.__dict__, "strategy": "reference"})
        stats["reference"] = R.compare(result, R.render(program, entry.name, params, ref_opts, progress=progress))
    files = {args.output: R.png_bytes(R.srgb8(result.rgb))}
    if args.heatmap:
        files[args.heatmap] = R.png_bytes(R.heat_rgb(result.evals))
    if args.normals:
        files[args.normals] = R.png_bytes(R.normal_rgb(result, opts.background))
    if args.depth:
        files[args.depth] = npy_bytes(result.depth.astype(np.float32))
    if args.stats:
        files[args.stats] = (json.dumps(_json_safe(stats), indent=2, allow_nan=False) + "\n").encode()
    write_all_atomically(files, "output")
    return 0


def _warn_without_progress_bar(progress: str | None) -> None:
    if progress == "on" and (problem := _import_problem("tqdm")):
        print(f"sdfc: warning: --progress on needs {problem} ({_install_hint('render')}); going on without "
              "a progress bar", file=sys.stderr)


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(prog="sdfc", description="The sdflang compiler: check, evaluate and compile .sdf programs.")
    parser.add_argument("--version", action="version", version=f"sdfc {__version__}")
    sub = parser.add_subparsers(dest="command", metavar="COMMAND")
    sub.required = True

    check = sub.add_parser("check", help="check a program and report its entries and params")
    check.add_argument("file", metavar="FILE", help="a .sdf file, or - for standard input")
    check.add_argument("--json", action="store_true", help="print a JSON report on stdout")
    check.add_argument("--ir", action="store_true", help="also print the lowered IR")
    check.add_argument("--explain", action="store_true",
                       help="print the derivation of each entry's Lipschitz bound: which rule bounded which expression")
    check.set_defaults(func=cmd_check)

    ev = sub.add_parser("eval", help="evaluate an entry at the points of an .npy file")
    ev.add_argument("file", metavar="FILE")
    ev.add_argument("--points", required=True, metavar="IN.npy", help="(N, 3) float32 or float64 points")
    ev.add_argument("-o", "--output", required=True, metavar="OUT.npy", help="(N,) values, float32 (float64 with --double)")
    ev.add_argument("--entry", metavar="NAME", help="the sdf entry (default: the first)")
    ev.add_argument("--backend", choices=EVAL_BACKENDS, default=EVAL_BACKENDS[0],
                    help="the evaluator: the numpy reference (default) or generated code run through the system C "
                    "compiler, OpenCL (SDFLANG_CL_DEVICE picks the device) or a GLSL compute shader")
    ev.add_argument("--set", action="append", default=[], metavar="NAME=VALUE",
                    help="set a param: one number, or comma-separated numbers for vec3 (3) and mat3 (9, row-major)")
    ev.add_argument("--double", action="store_true", help="evaluate in float64")
    ev.add_argument("--function", choices=FUNCTIONS, default=FUNCTIONS[0],
                    help="the entry (default), f / L, the runtime bound L(params) (at every point), or param-grad: "
                    "the entry and its derivatives by every param component, (N, 1 + n) (numpy only)")
    _math_option(ev, "the float functions of the generated code (numpy models 'fast' exactly and evaluates "
                 "'native' as 'precise')")
    ev.set_defaults(func=cmd_eval)

    comp = sub.add_parser("compile", help="generate C, OpenCL C, GLSL, CUDA or WGSL for an entry")
    comp.add_argument("file", metavar="FILE")
    comp.add_argument("--target", required=True, choices=TARGETS, help="the target language")
    comp.add_argument("-o", "--output", metavar="OUT", help="the output file (default: standard output)")
    comp.add_argument("--entry", metavar="NAME", help="the sdf entry (default: the first)")
    comp.add_argument("--prefix", metavar="PREFIX", help="the prefix of every generated symbol (default: the entry name)")
    comp.add_argument("--double", action="store_true", help="double precision (C, OpenCL and CUDA)")
    comp.add_argument("--glsl-mode", choices=GLSL_MODES, default=GLSL_MODES[0],
                      help="GLSL: 'standalone' (default) starts with #version and declares a uniform of the params; "
                      "'include' has neither, to #include or paste after a host's own #version; 'shadertoy' has the "
                      "params as constants and a mainImage sphere tracer, to paste into Shadertoy; 'vulkan' a std140 "
                      "uniform block (spec/abi.md, \"GLSL hosts\")")
    comp.add_argument("--glsl-set", type=int, default=0, metavar="N", help="--glsl-mode vulkan: the params' set")
    comp.add_argument("--glsl-binding", type=int, default=0, metavar="N", help="--glsl-mode vulkan: their binding")
    comp.add_argument("--function", choices=("eval", "param-grad"), default="eval", help="param-grad: also "
                      "P_param_grad, the entry and its derivatives by every param component (spec/abi.md)")
    comp.add_argument("--glsl-push-constants", action="store_true",
                      help="--glsl-mode vulkan: the params as push constants instead of a uniform block")
    comp.add_argument("--glsl-version", choices=GLSL_VERSIONS, default=GLSL_VERSIONS[0],
                      help="GLSL: '#version 450 core' (default) or '#version 300 es' (WebGL2)")
    comp.add_argument("--bound-leaves", type=int, default=16, metavar="N",
                      help="boxes of the param-range table of the runtime Lipschitz bound, for entries that "
                      "cannot use the interval code (default 16; spec/lipschitz.md)")
    _math_option(comp, "the float functions: 'fast' (default) sdflang's own float32 math, the same bits on every "
                 "target; 'precise' the target's library; 'native' hardware approximations (OpenCL native_*); "
                 "spec/abi.md")
    comp.set_defaults(func=cmd_compile)

    rd = sub.add_parser("render", help="sphere-trace an entry to a PNG with OpenCL (spec/render.md)")
    rd.add_argument("file", metavar="FILE")
    rd.add_argument("-o", "--output", required=True, metavar="OUT.png", help="the 8-bit sRGB image")
    rd.add_argument("--entry", metavar="NAME", help="the sdf entry (default: the first)")
    rd.add_argument("--size", default="512x512", metavar="WxH", help="image size (default 512x512)")
    rd.add_argument("--strategy", default="fixed", metavar="S",
                    help=strategy_choices().replace("fixed", "fixed (default)", 1))
    rd.add_argument("--set", action="append", default=[], metavar="NAME=VALUE", help="set a param (as for eval)")
    rd.add_argument("--camera", metavar="EX,EY,EZ,TX,TY,TZ[,FOV]",
                    help="eye, target and vertical field of view in degrees (default 2.2,1.7,2.6,0,0,0,40)")
    rd.add_argument("--up", metavar="X,Y,Z", help="the camera's up direction (default 0,1,0)")
    rd.add_argument("--box", metavar="X0,Y0,Z0,X1,Y1,Z1",
                    help="the region traced (default -1,-1,-1,1,1,1); rays entering it inside the solid show the cut face")
    rd.add_argument("--stats", metavar="STATS.json", help="write statistics: evaluations, steps, hits, kernel time")
    rd.add_argument("--heatmap", metavar="HEAT.png", help="write field evaluations per pixel as a heat map")
    rd.add_argument("--normals", metavar="NORMALS.png", help="write the normals as colours")
    rd.add_argument("--depth", metavar="DEPTH.npy", help="write the hit distance t per pixel (inf: miss)")
    rd.add_argument("--compare", action="store_true",
                    help="also render the reference and add its PSNR and hit/miss mismatch to the stats")
    rd.add_argument("--precision", type=float, default=1e-4, help="hit when |f / L| < precision * t (default 1e-4)")
    rd.add_argument("--t-min", type=float, default=0.0, help="start distance along the ray (default 0)")
    rd.add_argument("--t-max", type=float, default=1e30, help="end distance along the ray (default: the box)")
    rd.add_argument("--max-steps", type=int, default=1500, help="n of Algorithm 1 (default 1500)")
    rd.add_argument("--eps", type=float, default=0.01, help="gradient check step (default 0.01, the seed's)")
    rd.add_argument("--delta-min", type=float, default=0.5, help="step factor 1 / lerp(delta_min, 1, scale) (default 0.5)")
    rd.add_argument("--gain", type=float, default=1.25, help="scale = clamp(gain |grad(f / L)|, 0, 1) (default 1.25)")
    rd.add_argument("--band", type=float, help="width of the gates' equalities (default 0.25 fmod, 0.02 level)")
    rd.add_argument("--gate-scale", type=float, default=20.0, help="the gates test p * gate_scale (default 20)")
    rd.add_argument("--relax", type=float, default=1.6, help="bisection's over-relaxed step factor (default 1.6)")
    rd.add_argument("--bricks", type=int, metavar="N",
                    help="local: the brick map's bricks along the box's longest side (0: none; default: 32 where a "
                    "probe of fixed takes 24 or more evaluations per ray, else none)")
    rd.add_argument("--packets", choices=["auto", "on", "off"], default="auto", help="16 rays per work-item in "
                    "vector lanes, the same image (fixed, reference; auto: on CPU devices under --math fast)")
    rd.add_argument("--gradient", choices=["central", "forward"], default="forward",
                    help="the gradient check: forward differences from the value the march has (3 evaluations; "
                    "default) or central differences (the seed's, 6)")
    rd.add_argument("--no-overlap-check", action="store_true",
                    help="let stretched steps skip the check that keeps them from jumping thin features (faster, "
                    "misses small particles)")
    rd.add_argument("--no-cut", action="store_true", help="trace into the solid where a ray enters the box inside it")
    rd.add_argument("--shadows", action="store_true", help="soft shadows from the light")
    rd.add_argument("--ao", action="store_true", help="ambient occlusion")
    rd.add_argument("--light", metavar="X,Y,Z", help="direction towards the light (default 0.55,0.75,0.36)")
    rd.add_argument("--color", metavar="R,G,B", help="surface albedo, linear (default 0.86,0.80,0.70)")
    rd.add_argument("--background", metavar="R,G,B", help="background, linear (default 0.93,0.95,0.98)")
    rd.add_argument("--progress", choices=["on", "off"], help="progress bar (default: on when stderr is a terminal)")
    _math_option(rd, "the float functions of the traced SDF (default fast; spec/abi.md)")
    rd.set_defaults(func=cmd_render)

    from .fit_cli import add_parsers as add_fit_parsers
    from .geometry.cli import add_parsers
    from .preview.cli import add_parsers as add_preview_parsers

    add_fit_parsers(sub)
    add_parsers(sub)
    add_preview_parsers(sub)
    for command in sub.choices.values():
        command.add_argument("--verbose", action="store_true", help="also show what compilers print (OpenCL build logs)")
    return parser


def _run(argv: list[str] | None) -> int:
    args = build_parser().parse_args(argv)
    if args.verbose:
        from .backends import runners

        runners.VERBOSE = True
    try:
        check_paths(args)  # empty paths, names the OS refuses, an output that is an input: before any work
        return args.func(args)
    except SdfError as exc:
        _print_diagnostics(exc.diagnostics)
        return 1
    except ImportError as exc:  # an optional module that no `require` checked for
        module = (exc.name or "").partition(".")[0]
        if module not in OPTIONAL_MODULES:
            raise
        dist, extra = OPTIONAL_MODULES[module]
        print(f"sdfc: error: sdfc {args.command} needs {dist}, which "
              f"{'is not installed' if isinstance(exc, ModuleNotFoundError) else f'does not import ({exc})'}: "
              f"{_install_hint(extra)}", file=sys.stderr)
        return 1
    except KeyboardInterrupt:
        print("sdfc: interrupted", file=sys.stderr)
        return 130


def _quiet_broken_pipe() -> None:
    """After a reader closed stdout's (or stderr's) pipe: point the broken stream at /dev/null, so
    that flushing it at exit raises no second BrokenPipeError."""
    devnull = os.open(os.devnull, os.O_WRONLY)
    try:
        for stream in (sys.stdout, sys.stderr):
            if stream is None:
                continue
            try:
                stream.flush()
            except (OSError, ValueError):
                try:
                    os.dup2(devnull, stream.fileno())
                except (OSError, ValueError):
                    pass
    finally:
        os.close(devnull)


class StdoutError(Exception):
    """Writing or flushing standard output failed (not an OSError: no handler of other OSErrors takes it)."""


class _GuardedStdout:
    """sys.stdout while a command runs. Writing to stdout can fail anywhere a command prints
    (/dev/full: ENOSPC; a closed stdout: sys.stdout is None), and an OSError does not say which
    file it came from: an ENOSPC from a command's output file is a different matter. So only
    the OSErrors raised inside this object's write and flush (those of stdout itself) become
    StdoutError, which main reports; BrokenPipeError stays itself (a reader that closed the pipe
    early: exit 141, quietly). Everything else is the stream's own."""

    def __init__(self, stream) -> None:
        self._stream = stream

    def _do(self, method: str, *args):
        if self._stream is None:
            if method == "flush":
                return None
            raise StdoutError("it is closed")
        try:
            return getattr(self._stream, method)(*args)
        except BrokenPipeError:
            raise
        except OSError as exc:
            raise StdoutError(exc.strerror or str(exc)) from None

    def write(self, text):
        return self._do("write", text)

    def writelines(self, lines):
        return self._do("writelines", lines)

    def flush(self):
        return self._do("flush")

    def isatty(self) -> bool:
        return self._stream is not None and self._stream.isatty()

    def __getattr__(self, name):
        return getattr(self._stream, name)


def main(argv: list[str] | None = None) -> int:
    """`sdfc ARGV...`: the exit status; usage errors raise argparse's SystemExit(2)."""
    real = sys.stdout
    sys.stdout = _GuardedStdout(real)
    try:
        try:
            return _run(argv)
        finally:
            sys.stdout.flush()
    except BrokenPipeError:  # `sdfc check --json | head -1`: the reader has what it wanted
        _quiet_broken_pipe()
        return 141
    except StdoutError as exc:
        sys.stdout = real
        _quiet_broken_pipe()  # what is still buffered would fail again at exit
        _print_diagnostics(error(f"cannot write to standard output: {exc}").diagnostics)
        return 1
    finally:
        sys.stdout = real


if __name__ == "__main__":
    sys.exit(main())
