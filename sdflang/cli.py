"""The `sdfc` command line: every command (check, eval, compile, render, sample, fit, and the geometry commands).

Usage errors (the argument parser's: an unknown command or option, a missing argument) exit 2
with `sdfc COMMAND: error:`; every other user error ends in located diagnostics on stderr and
exit status 1, never a traceback; output files are written whole or not at all. A reader that
closes the pipe early (`sdfc check --json | head -1`) ends sdfc quietly with status 141.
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
from .diagnostics import Diagnostic, SdfError, error
from .fit import load_npy
from .parser import decode_source, read_source
from .program import Program, load_source, param_json
from .tables import (
    DEFAULT_MATH,
    EVAL_BACKENDS,
    FIT_LOSSES,
    FIT_METHODS,
    FUNCTIONS,
    GLSL_VERSIONS,
    MATH_MODES,
    TARGETS,
    strategy_choices,
)


def _read(path: str):
    if path == "-":
        return decode_source("<stdin>", sys.stdin.buffer.read())
    return read_source(path)


def _print_diagnostics(diags: list[Diagnostic]) -> None:
    for d in diags:
        print(d.render(), file=sys.stderr)


# The optional modules: the distribution that provides each, and the pip extra of pyproject.toml
# ([project.optional-dependencies]) that installs it.
OPTIONAL_MODULES = {
    "pyopencl": ("pyopencl", "opencl"),
    "moderngl": ("moderngl", "glsl"),
    "PIL": ("Pillow", "render"),
    "tqdm": ("tqdm", "render"),
    "scipy": ("SciPy", "fit"),
    "cma": ("cma", "fit"),
    "flip_evaluator": ("flip-evaluator", "fit"),
    "skimage": ("scikit-image", "fit"),
    **{m: (d, "geometry") for m, d in (("trimesh", "trimesh"), ("zarr", "zarr"), ("ome_zarr", "ome-zarr"),
                                      ("tifffile", "tifffile"), ("distributed", "dask.distributed"))},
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


def _check_float32(program: Program, values: dict, what: str) -> None:
    """Float code holds params as float32: values beyond its range would become infinite."""
    limit = float(np.finfo(np.float32).max)
    for name, vals in program.param_values(values).items():
        for x in vals:
            if abs(x) > limit:
                raise error(f"--set {name}: {_num(x)} is beyond float32 (|x| <= {limit:.4g}), in which {what} "
                            "computes" + (" (use --double)" if what == "eval" else ""))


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
        entries = [{"name": e.name, "lipschitz": bounds[e.name].lipschitz,
                    "params": [param_json(p) for p in program.params]} for e in program.entries]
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


def write_all_atomically(files: dict[str, bytes], what: str = "-o") -> None:
    """Write several files all or none: every one goes to a temp file beside its target first,
    and only when all are written are they renamed into place. New files get the usual mode
    (0666 less the umask); a replaced file keeps its mode."""
    umask = os.umask(0)
    os.umask(umask)
    staged: list[tuple[str, Path]] = []
    try:
        for path, data in files.items():
            target = Path(path)
            if target.is_dir():
                raise error(f"{what} '{path}': is a directory")
            parent = target.parent if str(target.parent) else Path(".")
            if not parent.is_dir():
                raise error(f"{what} '{path}': directory '{parent}' does not exist")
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

    program = load_source(_read(args.file))
    _print_diagnostics(program.warnings)
    entry = program.entry(args.entry)
    params = resolve_params(program, args.set)
    pts = _load_points(args.points)
    if not args.double:
        _check_float32(program, params, "eval")
    with np.errstate(over="ignore"):  # float64 coordinates beyond float32 become infinite, as the backends take them
        cast = pts.astype(np.float64 if args.double else np.float32, copy=False)
    if args.backend == "opencl":
        require("sdfc eval --backend opencl", "opencl", "pyopencl")
    elif args.backend == "glsl":
        require("sdfc eval --backend glsl", "glsl", "moderngl")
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
    opts = Options(args.target, prefix=args.prefix, double=args.double, glsl_version=args.glsl_version,
                   bound_leaves=args.bound_leaves, math=args.math)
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

    program = load_source(_read(args.file))
    _print_diagnostics(program.warnings)
    entry = program.entry(args.entry)
    params = resolve_params(program, args.set)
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
    _check_float32(program, params, "render")
    opts = R.RenderOptions(
        width=w, height=h, strategy=strategy, every_n=every_n, camera=cam, box=box, precision=args.precision,
        t_min=args.t_min, t_max=args.t_max, max_steps=args.max_steps, eps=args.eps, delta_min=args.delta_min,
        gain=args.gain, band=args.band, gate_scale=args.gate_scale, relax=args.relax, cut=not args.no_cut,
        overlap_check=not args.no_overlap_check, gradient=args.gradient,
        shadows=args.shadows, ao=args.ao, math=args.math,
        light=_floats(args.light, (3,), "--light") if args.light else R.RenderOptions().light,
        albedo=_floats(args.color, (3,), "--color") if args.color else R.RenderOptions().albedo,
        background=_floats(args.background, (3,), "--background") if args.background else R.RenderOptions().background,
    )
    outputs = [p for p in (args.output, args.stats, args.heatmap, args.depth, args.normals) if p is not None]
    resolved = [os.path.realpath(p) for p in outputs]
    for i, p in enumerate(resolved):
        if p in resolved[:i]:
            raise error(f"'{outputs[i]}' is named as two outputs")
    for path in outputs:
        if Path(path).is_dir():
            raise error(f"'{path}': is a directory")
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


def _grid_size(text: str) -> tuple[int, int, int]:
    parts = text.split(",")
    if len(parts) not in (1, 3) or not all(x.strip().isascii() and x.strip().isdigit() for x in parts):
        raise error(f"--size '{text}': expected N or NX,NY,NZ (positive integers)")
    n = tuple(int(x) for x in parts) * (3 if len(parts) == 1 else 1)
    if min(n) < 2:  # a volume of one voxel along an axis has no held-out voxels to validate a fit on
        raise error(f"--size '{text}': sizes must be at least 2")
    if max(n) > 1024 or n[0] * n[1] * n[2] > 64 * 1024 * 1024:
        raise error(f"--size '{text}': each size must be from 2 to 1024, at most 64M voxels in all")
    return n


def cmd_sample(args) -> int:
    from . import fit as F

    program = load_source(_read(args.file))
    _print_diagnostics(program.warnings)
    entry = program.entry(args.entry)
    params = resolve_params(program, args.set)
    shape = _grid_size(args.size)
    box = F.check_bounds(_floats(args.box, (6,), "--box"), "--box") if args.box else (-1.0, -1.0, -1.0, 1.0, 1.0, 1.0)
    out = Path(args.output)
    if out.suffix != ".npy":
        raise error(f"-o '{args.output}': the volume must be a .npy file (its sidecar is the same name with .json)")
    values = F.sample(program, entry.name, params, box, shape)
    dtype = np.float32 if args.float32 else np.float64
    meta = F.volume_sidecar(program, entry.name, params, box, shape, dtype)
    write_all_atomically({args.output: npy_bytes(values.astype(dtype)),
                          str(F.sidecar_path(args.output)): (json.dumps(meta, indent=2) + "\n").encode()}, "-o")
    return 0


def _parse_init(program: Program, items: list[str]) -> dict[str, list[float]]:
    """`--init NAME=VALUE` items, as --set: one number or comma-separated numbers."""
    out = parse_set(items, "--init")
    for name in out:
        program.param(name)
    return out


def _check_output_path(path: str | None, what: str) -> None:
    if path is None:
        return
    target = Path(path)
    if target.is_dir():
        raise error(f"{what} '{path}': is a directory")
    parent = target.parent if str(target.parent) else Path(".")
    if not parent.is_dir():
        raise error(f"{what} '{path}': directory '{parent}' does not exist")


def cmd_fit(args) -> int:
    from . import fit as F
    from . import render as R

    program = load_source(_read(args.file))
    _print_diagnostics(program.warnings)
    entry = program.entry(args.entry)
    init = _parse_init(program, args.init)
    for name in args.free or []:
        program.param(name)
    space = F.make_space(program, args.free, init)
    if not (args.time_limit > 0 and math.isfinite(args.time_limit)):
        raise error("--time-limit: must be a positive number of seconds")
    if args.seed < 0:
        raise error("--seed: must be a non-negative integer")
    if args.popsize is not None and args.popsize < 2:
        raise error("--popsize: must be at least 2")
    if args.method in F.GRADIENT_METHODS:
        why = F.discrete_reason(program, entry.name, space.free)
        if why is not None:
            raise error(f"--method {args.method} follows gradients of the loss, but entry '{entry.name}' may jump as "
                        f"its params change: {why}; use --method cmaes or powell")
    _check_output_path(args.json, "--json")
    suffix = Path(args.target).suffix.lower()
    if suffix not in (".npy", ".png"):
        raise error(f"--target '{args.target}': expected a sampled volume (.npy with its .json sidecar, as sdfc "
                    "sample writes) or an image (.png)")
    box = F.check_bounds(_floats(args.box, (6,), "--box"), "--box") if args.box else None
    camera = None
    if args.camera:
        v = _floats(args.camera, (6, 7), "--camera")
        camera = R.Camera(v[0:3], v[3:6], (0.0, 1.0, 0.0), v[6] if len(v) == 7 else 40.0)
        if not 0 < camera.fov < 180:
            raise error(f"--camera: the field of view must lie in (0, 180) degrees, got {camera.fov:g}")
    _check_float32(program, {n: list(v) for n, v in space.base.items()}, "render")
    if suffix == ".png":
        require("sdfc fit with an image target", "render", "pyopencl", "PIL")
    needs = (["cma"] if args.method == "cmaes" else []) + (["scipy"] if args.method != "cmaes" or args.loss == "fourier"
                                                          else [])
    require(f"sdfc fit --method {args.method}" + (" --loss fourier" if args.loss == "fourier" else ""), "fit", *needs)
    _warn_without_progress_bar(args.progress)
    target_rgb = None
    validation = None
    if suffix == ".npy":
        if args.validate:
            raise error("--validate: only for image targets (a volume target validates on its own held-out voxels)")
        vol = F.load_volume(args.target)
        box = box or vol.bounds
        problem = F.volume_problem(program, entry.name, space, vol, args.loss)
        w, h = _size(args.render_size, "--render-size")
    else:
        if args.loss != "fourier":
            raise error("--loss l2: image targets are compared by their 2-D DFT amplitudes (--loss fourier)")
        target_rgb = F.load_image(args.target)
        h, w = target_rgb.shape[:2]
        if args.validate:
            validation = F.load_volume(args.validate, "--validate")
        box = box or (validation.bounds if validation is not None else R.RenderOptions().box)
    camera = camera or F.default_camera(box)
    ropts = R.RenderOptions(width=w, height=h, camera=camera, box=box)
    if suffix == ".png":
        problem = F.image_problem(program, entry.name, space, target_rgb, ropts, validation)
    print(f"sdfc fit: {space.dim} free component(s) of {', '.join(space.free)}; method {args.method}, loss "
          f"{problem.loss}, evaluating on {problem.device}", file=sys.stderr)
    settings = F.FitSettings(method=args.method, time_limit=args.time_limit, seed=args.seed, popsize=args.popsize)
    show = sys.stderr.isatty() if args.progress is None else args.progress == "on"
    update, bar = F.progress_printer(args.method) if show else (None, None)
    try:
        result = F.run_fit(problem, settings, on_progress=update)
    finally:
        if bar is not None:
            bar.close()
    params = space.values(result.u)
    shaped = {p.name: p.shaped(params[p.name]) for p in program.params}
    metrics: dict = {"validation_error": None, "validation_points": 0, "init_validation_error": None, "flip": None,
                     "ssim": None, "notes": []}
    try:
        if problem.split is not None:
            metrics["validation_error"] = F.validation_error(program, entry.name, params, problem.split)
            metrics["validation_points"] = int(len(problem.split.val_points))
            metrics["init_validation_error"] = F.validation_error(program, entry.name, dict(space.base), problem.split)
        else:
            metrics["notes"].append("no validation error: an image target needs --validate VOLUME.npy")
        reference = target_rgb
        if reference is None:
            src = vol.source
            if src and src.get("file"):
                try:
                    from .program import load

                    tprog = load(src["file"])
                    reference = F.render_srgb(tprog, src.get("entry"), src.get("params") or {}, ropts)
                except SdfError as exc:
                    metrics["notes"].append(f"no target render for FLIP and SSIM: {exc.diagnostics[0].message}")
            else:
                metrics["notes"].append("no FLIP or SSIM: the target's sidecar names no source program to render")
        if reference is not None:
            try:
                fitted = F.render_srgb(program, entry.name, params, ropts)
                metrics.update(F.image_metrics(fitted, reference))
            except SdfError as exc:
                metrics["notes"].append(f"no FLIP or SSIM: {exc.diagnostics[0].message}")
    except KeyboardInterrupt:
        metrics["notes"].append("metrics interrupted")
    report = {
        "file": "<stdin>" if args.file == "-" else args.file, "entry": entry.name,
        "target": {"path": args.target, "kind": problem.kind}, "method": args.method, "loss": problem.loss,
        "seed": args.seed, "time_limit": args.time_limit, "free": space.free,
        "init": {p.name: p.shaped(space.base[p.name]) for p in program.params},
        "params": shaped, "best_loss": result.loss, "evaluations": result.evaluations,
        "iterations": result.iterations, "restarts": result.restarts, "time_s": result.seconds,
        "stopped": result.stopped, "backend": problem.device,
        "loss_curve": result.curve, "metrics": metrics,
    }
    for name in space.free:
        print(f"{name} = {_shape_text(shaped[name])}")
    ve, fl, ss = (metrics[k] for k in ("validation_error", "flip", "ssim"))
    print(f"best loss {result.loss:.6g} after {result.evaluations} evaluations in {result.seconds:.1f} s "
          f"({result.stopped}); validation error {'n/a' if ve is None else f'{ve:.3g}'}; FLIP "
          f"{'n/a' if fl is None else f'{fl:.3g}'}; SSIM {'n/a' if ss is None else f'{ss:.4f}'}")
    for note in metrics["notes"]:
        print(f"note: {note}", file=sys.stderr)
    if args.json:
        write_atomically(args.json, (json.dumps(_json_safe(report), indent=2, allow_nan=False) + "\n").encode())
    if result.stopped == "interrupted":
        print("sdfc: interrupted: the best parameters so far are reported", file=sys.stderr)
        return 130
    return 0


def _warn_without_progress_bar(progress: str | None) -> None:
    if progress == "on" and (problem := _import_problem("tqdm")):
        print(f"sdfc: warning: --progress on needs {problem} ({_install_hint('render')}); going on without "
              "a progress bar", file=sys.stderr)


def _shape_text(v) -> str:
    if isinstance(v, list):
        return "[" + ", ".join(_shape_text(x) for x in v) + "]"
    return f"{v:.9g}"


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
                    help="the generated function: the entry (default), the normalized entry f / L, or the runtime "
                    "Lipschitz bound L(params) (repeated for every point)")
    _math_option(ev, "the float functions of the generated code (numpy models 'fast' exactly and evaluates "
                 "'native' as 'precise')")
    ev.set_defaults(func=cmd_eval)

    comp = sub.add_parser("compile", help="generate OpenCL C, GLSL or C for an entry")
    comp.add_argument("file", metavar="FILE")
    comp.add_argument("--target", required=True, choices=TARGETS, help="the target language")
    comp.add_argument("-o", "--output", metavar="OUT", help="the output file (default: standard output)")
    comp.add_argument("--entry", metavar="NAME", help="the sdf entry (default: the first)")
    comp.add_argument("--prefix", metavar="PREFIX", help="the prefix of every generated symbol (default: the entry name)")
    comp.add_argument("--double", action="store_true", help="double precision (C and OpenCL)")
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

    sm = sub.add_parser("sample", help="sample an entry on a grid: a .npy volume with a .json sidecar (spec/fit.md)")
    sm.add_argument("file", metavar="FILE")
    sm.add_argument("-o", "--output", required=True, metavar="OUT.npy",
                    help="the (nz, ny, nx) values; the sidecar OUT.json holds the bounds, shape and source")
    sm.add_argument("--entry", metavar="NAME", help="the sdf entry (default: the first)")
    sm.add_argument("--set", action="append", default=[], metavar="NAME=VALUE", help="set a param (as for eval)")
    sm.add_argument("--size", default="64", metavar="N|NX,NY,NZ", help="grid size (default 64)")
    sm.add_argument("--box", metavar="X0,Y0,Z0,X1,Y1,Z1", help="the region sampled (default -1,-1,-1,1,1,1); "
                    "values at the cell centres")
    sm.add_argument("--float32", action="store_true", help="write float32 values (default float64)")
    sm.set_defaults(func=cmd_sample)

    ft = sub.add_parser("fit", help="fit an entry's params to a sampled volume or an image (spec/fit.md)")
    ft.add_argument("file", metavar="FILE")
    ft.add_argument("--target", required=True, metavar="TARGET",
                    help="a volume (.npy with its .json sidecar, as sdfc sample writes) or an image (.png)")
    ft.add_argument("--entry", metavar="NAME", help="the sdf entry (default: the first)")
    ft.add_argument("--method", choices=FIT_METHODS, default=FIT_METHODS[0],
                    help="the optimizer (default cmaes)")
    ft.add_argument("--loss", choices=FIT_LOSSES, default=FIT_LOSSES[0],
                    help="volume targets: log-MSE of DFT amplitudes and phases (default) or relative L2")
    ft.add_argument("--free", nargs="+", metavar="NAME", help="the params to fit (default: all)")
    ft.add_argument("--init", action="append", default=[], metavar="NAME=VALUE",
                    help="a start value (default: the param's default); also sets params that are not free")
    ft.add_argument("--time-limit", type=float, default=120.0, metavar="S", help="seconds (default 120)")
    ft.add_argument("--seed", type=int, default=0, metavar="N", help="random seed (default 0)")
    ft.add_argument("--popsize", type=int, metavar="N", help="CMA-ES population (default 4 + 3 ln d)")
    ft.add_argument("--json", metavar="OUT.json", help="write the params found, the loss curve, time and metrics")
    ft.add_argument("--validate", metavar="VOLUME.npy", help="image targets: a volume for the validation error")
    ft.add_argument("--camera", metavar="EX,EY,EZ,TX,TY,TZ[,FOV]",
                    help="the view of image targets and of the metric renders (default: the renderer's view "
                    "scaled to the box)")
    ft.add_argument("--box", metavar="X0,Y0,Z0,X1,Y1,Z1",
                    help="the box rendered (default: the volume's bounds, or -1,-1,-1,1,1,1)")
    ft.add_argument("--render-size", default="256x256", metavar="WxH",
                    help="size of the renders compared by FLIP and SSIM for volume targets (default 256x256)")
    ft.add_argument("--progress", choices=["on", "off"], help="progress line (default: on when stderr is a terminal)")
    ft.set_defaults(func=cmd_fit)
    from .geometry.cli import add_parsers

    add_parsers(sub)
    for command in sub.choices.values():
        command.add_argument("--verbose", action="store_true", help="also show what compilers print (OpenCL build logs)")
    return parser


def _run(argv: list[str] | None) -> int:
    args = build_parser().parse_args(argv)
    if args.verbose:
        from .backends import runners

        runners.VERBOSE = True
    try:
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


def main(argv: list[str] | None = None) -> int:
    """`sdfc ARGV...`: the exit status; usage errors raise argparse's SystemExit(2)."""
    try:
        try:
            return _run(argv)
        finally:
            if sys.stdout is not None:
                sys.stdout.flush()
    except BrokenPipeError:  # `sdfc check --json | head -1`: the reader has what it wanted
        _quiet_broken_pipe()
        return 141


if __name__ == "__main__":
    sys.exit(main())
