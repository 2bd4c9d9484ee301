"""The page's params written back: as `--set` flags for the other commands, and as a patch of the
.sdf files that makes them the declared defaults (a unified diff, for `patch -p0` or `git apply`)."""

from __future__ import annotations

import difflib
from pathlib import Path

from ..cli import _num as number  # integers without '.0', others in full precision: an .sdf literal and a --set value
from ..diagnostics import error
from ..parser import parse_source, read_source
from ..program import Program


def check_values(program: Program, values: dict) -> dict[str, tuple[float, ...]]:
    """The page's values (name -> list of numbers) as flat tuples, checked: known names, sizes, finite."""
    if not isinstance(values, dict):
        raise error("params: expected an object of name -> numbers")
    out = {}
    for name, v in values.items():
        info = program.param(str(name))
        flat = v if isinstance(v, list) else [v]
        if len(flat) != info.type.size or not all(isinstance(x, (int, float)) and not isinstance(x, bool) for x in flat):
            raise error(f"param '{name}': expected {info.type.size} number{'s' * (info.type.size > 1)}")
        try:
            flat = tuple(float(x) for x in flat)
        except OverflowError:
            flat = (float("inf"),)
        if not all(abs(x) < float("inf") for x in flat):
            raise error(f"param '{name}': values must be finite")
        out[info.name] = flat
    return out


def changed(program: Program, values: dict[str, tuple[float, ...]]) -> dict[str, tuple[float, ...]]:
    """The params whose values differ from their defaults, in declaration order."""
    return {p.name: values[p.name] for p in program.params if p.name in values and values[p.name] != p.default}


def set_flags(program: Program, values: dict[str, tuple[float, ...]]) -> str:
    """`--set NAME=V[,V...]` for every param away from its default ('' when none is)."""
    return " ".join(f"--set {n}={','.join(number(x) for x in v)}" for n, v in changed(program, values).items())


def literal(type_name: str, flat: tuple[float, ...]) -> str:
    """The .sdf expression of a param value: a number, or vec2/vec3/mat3 (row-major) of numbers."""
    nums = ", ".join(number(x) for x in flat)
    return nums if type_name == "float" else f"{type_name}({nums})"


def defaults_patch(program: Program, values: dict[str, tuple[float, ...]]) -> str:
    """A unified diff of the files that declare the changed params, each default replaced by its
    value ('' when every param is at its default). Standard-library files are not patched."""
    todo = changed(program, values)
    infos = {p.name: p for p in program.params}
    by_file: dict[str, list] = {}
    for name in todo:
        path = infos[name].span.source.path
        by_file.setdefault(path, []).append(name)
    out = []
    for path, names in by_file.items():
        from .jobs import in_stdlib

        lib = in_stdlib(path)
        if lib or not Path(path).is_file():
            raise error(f"param {', '.join(names)}: declared in '{path}', "
                        + ("part of the standard library" if lib else "which is not a file that can be patched"))
        src = read_source(path)
        decls = {d.name: d for d in parse_source(src).params}
        gone = [n for n in names if n not in decls]
        if gone:
            raise error(f"param {', '.join(gone)}: no longer declared in '{path}' (save a version that compiles first)")
        text = src.text
        for name in sorted(names, key=lambda n: -decls[n].default.span.start):  # from the end: offsets stay valid
            d = decls[name]
            text = text[:d.default.span.start] + literal(str(infos[name].type), todo[name]) + text[d.default.span.end:]
        out += difflib.unified_diff(src.text.splitlines(keepends=True), text.splitlines(keepends=True),
                                    fromfile=path, tofile=path)
    return "".join(out)
