"""`sdfc sample` and `sdfc fit` (spec/fit.md): their options and commands. The volumes, losses,
problems and optimizers are in sdflang/fit.py and sdflang/optimize.py."""

from __future__ import annotations

import json
import math
import sys
from pathlib import Path

import numpy as np

from .cli import (
    _check_float32,
    _floats,
    _json_safe,
    _print_diagnostics,
    _read,
    _size,
    _warn_without_progress_bar,
    check_output_path,
    load_entry,
    npy_bytes,
    parse_set,
    require,
    write_all_atomically,
    write_atomically,
)
from .diagnostics import SdfError, error
from .program import Program, load_source
from .tables import FIT_LOSSES, FIT_METHODS


def add_parsers(sub) -> None:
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
    ft.add_argument("--max-evals", type=int, metavar="N", help="the budget: stop after N evaluations (candidates "
                    "scored; default 10000 + 2000 per free component, 500 + 100 per component for images)")
    ft.add_argument("--time-limit", type=float, metavar="S", help="a cap in seconds (default: none)")
    ft.add_argument("--seed", type=int, default=0, metavar="N", help="random seed (default 0)")
    ft.add_argument("--popsize", type=int, metavar="N", help="CMA-ES population (default 4 + 3 ln d)")
    ft.add_argument("--json", metavar="OUT.json", help="write the params found, the loss curve, time and metrics")
    ft.add_argument("--validate", metavar="VOLUME.npy", help="image targets: a volume for the validation error")
    ft.add_argument("--camera", metavar="EX,EY,EZ,TX,TY,TZ[,FOV]",
                    help="the view of image targets and of the metric renders (default: the renderer's view "
                    "scaled to the box)")
    ft.add_argument("--box", metavar="X0,Y0,Z0,X1,Y1,Z1",
                    help="the box rendered (default: the volume's bounds, or -1,-1,-1,1,1,1)")
    ft.add_argument("--render-size", metavar="WxH",
                    help="size of the renders compared by FLIP and SSIM for volume targets (default 256x256; "
                    "at least 8x8); an image target's renders are the image's size")
    ft.add_argument("--progress", choices=["on", "off"], help="progress line (default: on when stderr is a terminal)")
    ft.set_defaults(func=cmd_fit)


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

    program, entry, params = load_entry(args)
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


def cmd_fit(args) -> int:
    from . import fit as F

    program = load_source(_read(args.file))
    _print_diagnostics(program.warnings)
    entry = program.entry(args.entry)
    init = _parse_init(program, args.init)
    for name in args.free or []:
        program.param(name)
    space = F.make_space(program, args.free, init)
    if args.time_limit is not None and not (args.time_limit > 0 and math.isfinite(args.time_limit)):
        raise error("--time-limit: must be a positive number of seconds")
    if args.seed < 0:
        raise error("--seed: must be a non-negative integer")
    if args.max_evals is not None and args.max_evals < 1:
        raise error("--max-evals: must be a positive number of evaluations")
    if args.popsize is not None and args.popsize < 2:
        raise error("--popsize: must be at least 2")
    if args.method in F.GRADIENT_METHODS:
        why = F.discrete_reason(program, entry.name, space.free)
        if why is not None:
            raise error(f"--method {args.method} follows gradients of the loss, but entry '{entry.name}' may jump as "
                        f"its params change: {why}; use --method cmaes or powell")
    if args.json is not None:
        check_output_path(args.json, "--json")
    problem, space, ropts, target_rgb, vol = _fit_problem(args, program, entry, space)
    if args.method == "spectral":
        from .fit_spectral import porous_form

        problem.spectral = porous_form(program, entry.name, vol.bounds)
        if sorted(space.free) != sorted(p.name for p in program.params):
            raise error("--method spectral fits every param of the Porous field (eta and the three matrices): "
                        "leave out --free")
    print(f"sdfc fit: {space.dim} free component(s) of {', '.join(space.free)}; method {args.method}, loss "
          f"{problem.loss}, evaluating on {problem.device}", file=sys.stderr)
    if args.max_evals is None:
        args.max_evals = F.default_max_evals(problem.kind, space.dim)
    settings = F.FitSettings(method=args.method, seed=args.seed, popsize=args.popsize, max_evals=args.max_evals,
                             time_limit=math.inf if args.time_limit is None else args.time_limit)
    show = sys.stderr.isatty() if args.progress is None else args.progress == "on"
    update, bar = F.progress_printer(args.method) if show else (None, None)
    try:
        result = F.run_fit(problem, settings, on_progress=update)
    finally:
        if bar is not None:
            bar.close()
    params = space.values(result.u)
    shaped = {p.name: p.shaped(params[p.name]) for p in program.params}
    metrics = _fit_metrics(program, entry, params, space, problem, ropts, target_rgb, vol)
    return _fit_report(args, program, entry, space, problem, result, shaped, metrics)


def _fit_problem(args, program: Program, entry, space):
    """The fit's problem from --target (a volume or an image), its render options, the target
    image (None for a volume) and volume (None for an image)."""
    from . import fit as F
    from . import render as R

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
    if args.method == "lbfgs" and suffix == ".png":
        raise error("--method lbfgs follows the exact gradient of a volume loss; an image target has none "
                    "(use --method cmaes or powell)")
    if args.method == "spectral" and suffix == ".png":
        raise error("--method spectral reads the spectrum of a sampled volume; an image target has none "
                    "(use --method cmaes or powell)")
    needs = (["cma"] if args.method in ("cmaes", "lbfgs") else []) + (["scipy"] if args.method != "cmaes" or args.loss == "fourier"
                                                          else [])
    require(f"sdfc fit --method {args.method}" + (" --loss fourier" if args.loss == "fourier" else ""), "fit", *needs)
    _warn_without_progress_bar(args.progress)
    target_rgb = vol = None
    validation = None
    if suffix == ".npy":
        if args.validate:
            raise error("--validate: only for image targets (a volume target validates on its own held-out voxels)")
        vol = F.load_volume(args.target)
        box = box or vol.bounds
        problem = F.volume_problem(program, entry.name, space, vol, args.loss)
        w, h = _size(args.render_size or "256x256", "--render-size")
        if min(w, h) < 8:  # (as an image target: SSIM's window is 7 pixels)
            raise error(f"--render-size '{args.render_size}': at least 8x8")
    else:
        if args.loss != "fourier":
            raise error("--loss l2: image targets are compared by their 2-D DFT amplitudes (--loss fourier)")
        if args.render_size is not None:
            raise error(f"--render-size: an image target's candidates are rendered at the image's own size; "
                        f"leave it out with --target {args.target}")
        target_rgb = F.load_image(args.target)
        h, w = target_rgb.shape[:2]
        if args.validate:
            validation = vol = F.load_volume(args.validate, "--validate")
        box = box or (validation.bounds if validation is not None else R.RenderOptions().box)
    camera = camera or F.default_camera(box)
    ropts = R.RenderOptions(width=w, height=h, camera=camera, box=box)
    R._check(ropts)  # the renders' options, as sdfc render checks them: before the fit, not after it
    camera.basis(w / h)  # (the eye and the target apart, the up direction not along the view)
    if suffix == ".png":
        problem = F.image_problem(program, entry.name, space, target_rgb, ropts, validation)
    return problem, space, ropts, target_rgb, vol


def _fit_metrics(program: Program, entry, params: dict, space, problem, ropts, target_rgb, vol) -> dict:
    """The validation error (at the fit and at the start), FLIP and SSIM of the fit's render
    against the target's, and notes on what could not be measured."""
    from . import fit as F

    metrics: dict = {"validation_error": None, "validation_points": 0, "init_validation_error": None, "flip": None,
                     "ssim": None, "notes": []}
    try:
        if problem.split is not None:
            metrics["validation_error"] = F.validation_error(program, entry.name, params, problem.split)
            metrics["validation_points"] = int(len(problem.split.val_points))
            metrics["init_validation_error"] = F.validation_error(program, entry.name, dict(space.base), problem.split)
            metrics.update(_unclamped_metrics(program, entry, params, space, problem.split))
            if problem.kind == "image":
                err, c = F.scale_free_validation_error(program, entry.name, params, problem.split)
                metrics.update(scale_free_validation_error=err, field_scale=c)
            metrics.update(_param_metrics(program, entry, params, space, vol, metrics["notes"]))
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
    return metrics


def _unclamped_metrics(program: Program, entry, params: dict, space, split) -> dict:
    """The validation error on the points off the target's plateaus (spec/fit.md), when it has one."""
    from . import fit as F

    levels = F.clamp_levels(split.val_values)
    out = {"clamp": None, "unclamped_validation_error": None, "unclamped_validation_points": 0,
           "init_unclamped_validation_error": None}
    if levels == (None, None):
        return out
    keep = F.unclamped_mask(split.val_values, levels)
    out["clamp"] = {"min": levels[0], "max": levels[1], "share": 1.0 - float(np.mean(keep))}
    out["unclamped_validation_points"] = int(np.count_nonzero(keep))
    if keep.any():
        out["unclamped_validation_error"] = F.validation_error(program, entry.name, params, split, keep)
        out["init_unclamped_validation_error"] = F.validation_error(program, entry.name, dict(space.base), split,
                                                                    keep)
    return out


def _param_metrics(program: Program, entry, params: dict, space, vol, notes: list) -> dict:
    """The parameter error modulo the params' symmetries, against the ground truth that the
    volume's sidecar names (the same file and entry), at the fit and at the start."""
    from .symmetry import find_symmetries, param_error

    out = {"param_error": None, "init_param_error": None, "param_symmetries": None}
    src = (vol.source or {}) if vol is not None else {}
    try:
        same = (program.path not in ("<stdin>", "-") and src.get("file")
                and Path(src["file"]).resolve() == Path(program.path).resolve() and src.get("entry") == entry.name)
        truth = program.param_values(src.get("params") or {}) if same else None
    except SdfError:
        truth = None
    if truth is None or not set(space.free) <= set(src.get("params") or {}):
        notes.append("no parameter error: the target's sidecar does not name this file and entry with its params")
        return out
    sym = find_symmetries(program, entry.name, space.free, truth, vol.bounds)
    out["param_error"] = param_error(program, params, truth, sym)
    out["init_param_error"] = param_error(program, dict(space.base), truth, sym)
    out["param_symmetries"] = {n: [c.describe(program.param(n).type.size) for c in ch] for n, ch in sym.items()}
    return out


def _fit_report(args, program: Program, entry, space, problem, result, shaped: dict, metrics: dict) -> int:
    """The params found and the metrics on stdout, the JSON report; exit 130 when interrupted."""
    report = {
        "file": "<stdin>" if args.file == "-" else args.file, "entry": entry.name,
        "target": {"path": args.target, "kind": problem.kind}, "method": args.method, "loss": problem.loss,
        "seed": args.seed, "time_limit": args.time_limit, "max_evals": args.max_evals, "free": space.free,
        "init": {p.name: p.shaped(space.base[p.name]) for p in program.params},
        "params": shaped, "best_loss": result.loss, "evaluations": result.evaluations,
        "iterations": result.iterations, "restarts": result.restarts,
        "gradient_evaluations": result.grad_evals, "time_s": result.seconds,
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


def _shape_text(v) -> str:
    if isinstance(v, list):
        return "[" + ", ".join(_shape_text(x) for x in v) + "]"
    return f"{v:.9g}"


