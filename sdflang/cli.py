"""The `sdfc` command line: check and evaluate .sdf programs.

Every user error ends in located diagnostics on stderr and exit status 1, never a
traceback; output files are written whole or not at all.
"""

from __future__ import annotations

import argparse
import io
import json
import os
import sys
import tempfile
from pathlib import Path

import numpy as np

from . import __version__
from .diagnostics import Diagnostic, SdfError, error
from .parser import decode_source, read_source
from .program import Program, load_source, param_json


def _read(path: str):
    if path == "-":
        return decode_source("<stdin>", sys.stdin.buffer.read())
    return read_source(path)


def _print_diagnostics(diags: list[Diagnostic]) -> None:
    for d in diags:
        print(d.render(), file=sys.stderr)


def parse_set(items: list[str]) -> dict[str, list[float]]:
    """`--set NAME=VALUE` options: VALUE is one number or comma-separated numbers."""
    out: dict[str, list[float]] = {}
    for item in items:
        name, sep, value = item.partition("=")
        name = name.strip()
        if not sep or not name:
            raise error(f"--set '{item}': expected NAME=VALUE, e.g. --set eta=100 or --set a=7,10,15")
        try:
            numbers = [float(x) for x in value.split(",")]
        except ValueError:
            raise error(f"--set '{item}': '{value}' is not a number or comma-separated numbers") from None
        if not all(np.isfinite(numbers)):
            raise error(f"--set '{item}': values must be finite")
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
    try:
        pts = np.load(path, allow_pickle=False)
    except FileNotFoundError:
        raise error(f"--points '{path}': no such file") from None
    except (OSError, ValueError, EOFError) as exc:
        detail = "not a .npy file" if "pickle" in str(exc) or "magic" in str(exc).lower() else str(exc)
        raise error(f"--points '{path}': not a readable .npy array ({detail})") from None
    if not isinstance(pts, np.ndarray):
        raise error(f"--points '{path}': expected a .npy array, not an .npz archive")
    if pts.ndim != 2 or pts.shape[1] != 3:
        raise error(f"--points '{path}': expected an (N, 3) array, got shape {pts.shape}")
    if pts.dtype.kind != "f" or pts.dtype.itemsize not in (4, 8):
        raise error(f"--points '{path}': expected float32 or float64, got {pts.dtype}")
    return pts.astype(pts.dtype.newbyteorder("="), copy=False)


def write_atomically(path: str, data: bytes) -> None:
    """Write a file so that it appears complete or not at all (a temp file, then a rename)."""
    target = Path(path)
    if target.is_dir():
        raise error(f"-o '{path}': is a directory")
    parent = target.parent if str(target.parent) else Path(".")
    if not parent.is_dir():
        raise error(f"-o '{path}': directory '{parent}' does not exist")
    fd, tmp = tempfile.mkstemp(prefix=".sdfc-", dir=parent)
    try:
        with os.fdopen(fd, "wb") as fh:
            fh.write(data)
        os.replace(tmp, target)
    except OSError as exc:
        os.unlink(tmp)
        raise error(f"-o '{path}': cannot write: {exc.strerror or exc}") from None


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
    out = runners.evaluate(args.backend, program, pts, entry=entry.name, params=params, double=args.double,
                           function=args.function)
    write_atomically(args.output, npy_bytes(out.astype(np.float64 if args.double else np.float32)))
    return 0


def cmd_compile(args) -> int:
    from .backends import Options, emit

    program = load_source(_read(args.file))
    _print_diagnostics(program.warnings)
    if not 1 <= args.bound_leaves <= 4096:
        raise error(f"--bound-leaves {args.bound_leaves}: choose from 1 to 4096")
    opts = Options(args.target, prefix=args.prefix, double=args.double, glsl_version=args.glsl_version,
                   bound_leaves=args.bound_leaves)
    text = emit(program, args.entry, opts)
    if args.output in (None, "-"):
        sys.stdout.write(text)
    else:
        write_atomically(args.output, text.encode("utf-8"))
    return 0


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
    ev.add_argument("--backend", choices=["numpy", "c", "opencl", "glsl"], default="numpy",
                    help="the evaluator: the numpy reference (default) or generated code run through the system C "
                    "compiler, OpenCL (SDFLANG_CL_DEVICE picks the device) or a GLSL compute shader")
    ev.add_argument("--set", action="append", default=[], metavar="NAME=VALUE",
                    help="set a param: one number, or comma-separated numbers for vec3 (3) and mat3 (9, row-major)")
    ev.add_argument("--double", action="store_true", help="evaluate in float64")
    ev.add_argument("--function", choices=["eval", "normalized", "lipschitz"], default="eval",
                    help="the generated function: the entry (default), the normalized entry f / L, or the runtime "
                    "Lipschitz bound L(params) (repeated for every point)")
    ev.set_defaults(func=cmd_eval)

    comp = sub.add_parser("compile", help="generate OpenCL C, GLSL or C for an entry")
    comp.add_argument("file", metavar="FILE")
    comp.add_argument("--target", required=True, choices=["opencl", "glsl", "c"], help="the target language")
    comp.add_argument("-o", "--output", metavar="OUT", help="the output file (default: standard output)")
    comp.add_argument("--entry", metavar="NAME", help="the sdf entry (default: the first)")
    comp.add_argument("--prefix", metavar="PREFIX", help="the prefix of every generated symbol (default: the entry name)")
    comp.add_argument("--double", action="store_true", help="double precision (C and OpenCL)")
    comp.add_argument("--glsl-version", choices=["450", "300es"], default="450",
                      help="GLSL: '#version 450 core' (default) or '#version 300 es' (WebGL2)")
    comp.add_argument("--bound-leaves", type=int, default=16, metavar="N",
                      help="boxes of the param-range table of the runtime Lipschitz bound, for entries that "
                      "cannot use the interval code (default 16; spec/lipschitz.md)")
    comp.set_defaults(func=cmd_compile)
    return parser


def main(argv: list[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    try:
        return args.func(args)
    except SdfError as exc:
        _print_diagnostics(exc.diagnostics)
        return 1
    except KeyboardInterrupt:
        print("sdfc: interrupted", file=sys.stderr)
        return 130


if __name__ == "__main__":
    sys.exit(main())
