"""The file names of every `sdfc` command, checked before it starts: no empty path, no output name
the OS refuses to look up (too long, a loop of links, ...), and no output that is also an input.

`PATHS` names each command's input and output options; `check_paths` runs on every parsed command
line (`sdflang.cli._run`), so the commands of fit_cli.py and geometry/ are covered as well.
"""

from __future__ import annotations

import errno
import os

from .diagnostics import error

# command -> (inputs, outputs), each {argparse dest: the option as messages name it}. A command
# missing here is an error of this table (tests/test_cli_robustness.py compares it with the parser).
_FILE = {"file": "FILE"}
PATHS: dict[str, tuple[dict[str, str], dict[str, str]]] = {
    "check": (_FILE, {}),
    "eval": ({**_FILE, "points": "--points"}, {"output": "-o"}),
    "compile": (_FILE, {"output": "-o"}),
    "render": (_FILE, {"output": "-o", "stats": "--stats", "heatmap": "--heatmap", "normals": "--normals",
                       "depth": "--depth"}),
    "sample": (_FILE, {"output": "-o"}),
    "fit": ({**_FILE, "target": "--target", "validate": "--validate"}, {"json": "--json"}),
    "mesh": (_FILE, {"output": "-o"}),
    "measure": (_FILE, {}),
    "voxelize": (_FILE, {"output": "-o"}),
    "slice": (_FILE, {"output": "-o"}),
    "preview": (_FILE, {}),
}
# the options whose path is a directory the command replaces (a stack; a .zarr store): no input inside
DIRECTORY_OUTPUTS = {("slice", "output"), ("voxelize", "output")}
# volumes (.npy) come with a JSON sidecar beside them: sample writes one, fit reads them
SIDECAR_OUTPUTS = {("sample", "output")}
SIDECAR_INPUTS = {("fit", "target"), ("fit", "validate")}


def shorten(path: str, keep: int = 100) -> str:
    """A path as messages show it: a very long one cut in the middle."""
    return path if len(path) <= keep else f"{path[:keep // 2]}...{path[-keep // 4:]}"


def probe_problem(path: str) -> str | None:
    """Why the OS cannot even look `path` up (a name too long, a loop of symbolic links, a
    directory without search permission, ...), or None. A path that does not exist is no problem."""
    try:
        os.stat(path)
    except OSError as exc:
        if exc.errno in (errno.ENOENT, errno.ENOTDIR):
            return None
        return exc.strerror or str(exc)
    except ValueError as exc:  # an embedded NUL byte
        return str(exc)
    return None


def _sidecar(path: str) -> str | None:
    root, ext = os.path.splitext(path)
    return root + ".json" if ext.lower() == ".npy" else None


def _same_file(a: str, b: str) -> bool:
    """Whether two paths name one file: the same resolved path, or (when both exist) one inode,
    so that hard links and symbolic links count."""
    try:
        if os.path.realpath(a) == os.path.realpath(b):
            return True
        return os.path.exists(a) and os.path.exists(b) and os.path.samefile(a, b)
    except (OSError, ValueError):
        return False


def _inside(path: str, directory: str) -> bool:
    try:
        d = os.path.realpath(directory)
        return os.path.commonpath([os.path.realpath(path), d]) == d
    except (OSError, ValueError):
        return False


def check_paths(args) -> None:
    """Refuse, before any work, an empty path, an output path the OS cannot look up, and an output
    that is an input of the same command (or, for a directory output, holds one)."""
    command = getattr(args, "command", None)
    if command not in PATHS:
        return
    ins, outs = PATHS[command]
    inputs: list[tuple[str, str]] = []  # (path, what it is, as messages name it)
    for dest, name in ins.items():
        path = getattr(args, dest, None)
        if not isinstance(path, str) or path == "-":  # "-": standard input
            continue
        if path == "":
            raise error(f"{name} '': the path is empty")
        inputs.append((path, name))
        if (command, dest) in SIDECAR_INPUTS and (side := _sidecar(path)):
            inputs.append((side, f"the sidecar of {name} '{shorten(path)}'"))
    for dest, name in outs.items():
        path = getattr(args, dest, None)
        if not isinstance(path, str) or path == "-":  # compile -o -: standard output
            continue
        if path == "":
            raise error(f"{name} '': the path is empty")
        written = [(path, f"{name} '{shorten(path)}':")]
        if (command, dest) in SIDECAR_OUTPUTS and (side := _sidecar(path)):
            written.append((side, f"{name} '{shorten(path)}': its sidecar '{shorten(side)}'"))
        for out, shown in written:
            if (problem := probe_problem(out)) is not None:
                raise error(f"{shown.rstrip(':')}: cannot write there: {problem}")
            for inp, what in inputs:
                if _same_file(out, inp):
                    raise error(f"{shown} is also an input ({what}); write the output elsewhere")
                if (command, dest) in DIRECTORY_OUTPUTS and _inside(inp, out):
                    raise error(f"{shown} holds an input ({what} '{shorten(inp)}'), which writing there "
                                "would replace; write the output elsewhere")
