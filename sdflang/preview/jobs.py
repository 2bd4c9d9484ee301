"""What `sdfc preview` computes, each job in a process of its own (so that a newer job can cancel it
by killing it, and a program that exhausts the stack or memory never takes the server down).

The jobs: ``compile`` (check the file, emit the entry's GLSL ES 3.00 field for the page, its param
table and the static Lipschitz bound at the defaults), ``explain`` (``sdfc check --explain``'s
text) and ``render`` (``sdfc render`` of the page's view, as PNG bytes). Their processes come from
a fork server that has imported sdflang once, so a job starts in milliseconds.
"""

from __future__ import annotations

import asyncio
import math
import multiprocessing
import pickle
import time
from pathlib import Path

from ..bounds import at_point
from ..diagnostics import SdfError
from ..parser import decode_source, read_source
from ..program import Program, builtin_stdlib_dir, load_source

PREFIX = "scene"  # the page's tracer (static/tracer.glsl) calls scene_sdf and sets scene_u


def in_stdlib(path: str) -> bool:
    """Whether a file is one of the standard library's (SDFLANG_PATH folders are the user's)."""
    lib = builtin_stdlib_dir()
    return lib is not None and Path(path).resolve().is_relative_to(lib.resolve())


def user_files(program_files: list[str]) -> list[str]:
    """The files worth watching: those read, less the standard library's."""
    return [f for f in program_files if f != "<input>" and not in_stdlib(f)]


def bound_at(program: Program, entry: str, values: dict) -> float | None:
    """The static bound at these param values (flat tuples), None where none is known."""
    L = at_point(program, entry, program.param_values(values))
    return L if math.isfinite(L) else None


def compile_job(path: str, entry: str | None, data: bytes | None = None) -> dict:
    """The page's program: the GLSL of one entry (the named one, else the first), every entry's
    name, the param table, the bound at the defaults and the warnings; the pickled Program, for
    the bounds at other params; the source bytes, for the explain and render jobs. ``data``: the
    file's bytes as the server read them when the change came (else read here)."""
    t0 = time.perf_counter()
    if data is None:
        data = Path(path).read_bytes() if Path(path).is_file() else None
    src = decode_source(path, data) if data is not None else read_source(path)  # (the latter says why not)
    program = load_source(src)
    names = [e.name for e in program.entries]
    name = entry if entry in names else names[0]
    from ..backends.emitter import Options, entry_only_renderer

    # --math precise (the GLSL built-ins): SwiftShader, Chromium's CPU WebGL, takes minutes to compile
    # sdflang's fast-math sin and cos inside the tracer's loop (fibers_2d), and milliseconds these
    opts = Options("glsl", prefix=PREFIX, glsl_version="300es", math="precise")
    # without P_lipschitz: the page takes its bound from the server, computed for the params it
    # shows (a bound function of the params would cost the emitter its k-d tree: seconds for the
    # large examples)
    renderer = entry_only_renderer("glsl")(program, name, opts)
    glsl = renderer.render()
    rows = renderer.param_rows(offsets=False)
    L = bound_at(program, name, {})
    return {"entry": name, "entries": names, "glsl": glsl, "params": rows, "bound": L,
            "warnings": "\n".join(d.render() for d in program.warnings), "files": user_files(program.files),
            "program": pickle.dumps(program), "source": data, "ms": 1e3 * (time.perf_counter() - t0)}


def _program(path: str, data: bytes) -> Program:
    return load_source(decode_source(path, data))


def explain_job(path: str, data: bytes, entry: str) -> str:
    """`sdfc check --explain`'s derivation of the entry's bound."""
    from ..lipschitz import analyze

    program = _program(path, data)
    b = analyze(program, entry)
    head = (f"entry '{entry}': Lipschitz bound {b.lipschitz:.6g} at the default params" if b.lipschitz is not None
            else f"entry '{entry}': no Lipschitz bound ({b.reason})")
    return head + "\n" + b.explain()


def render_job(path: str, data: bytes, entry: str, params: dict, view: dict) -> dict:
    """`sdfc render` of the page's view: its camera, size and box, the fixed strategy, at full
    precision; the PNG of the image (or of the steps' heat map) and the render's statistics."""
    from .. import render as R

    program = _program(path, data)
    cam = R.Camera(tuple(view["eye"]), tuple(view["target"]), tuple(view["up"]), float(view["fov"]))
    opts = R.RenderOptions(width=int(view["width"]), height=int(view["height"]), camera=cam, box=tuple(view["box"]))
    result = R.render(program, entry, params, opts, progress=False)
    rgb = R.heat_rgb(result.evals) if view.get("heatmap") else R.srgb8(result.rgb)
    keep = ("strategy", "hits", "misses", "steps_mean", "kernel_ms", "device", "lipschitz")
    return {"png": R.png_bytes(rgb), "stats": {k: result.stats[k] for k in keep if k in result.stats}}


JOBS = {"compile": compile_job, "explain": explain_job, "render": render_job}


def _child(conn, name: str, args: tuple) -> None:
    try:
        out = ("ok", JOBS[name](*args))
    except SdfError as exc:
        out = ("error", "\n".join(d.render() for d in exc.diagnostics), _files(exc))
    except BaseException as exc:  # RecursionError, MemoryError, a missing module: reported, not raised
        out = ("crash", f"sdfc: error: {type(exc).__name__}: {exc}", [])
    try:
        conn.send(out)
    finally:
        conn.close()


def _files(exc: SdfError) -> list[str]:
    """The files that an error's diagnostics point into (to watch while it stands)."""
    out = []
    for d in exc.diagnostics:
        if d.span is not None and d.span.source.path not in ("<input>", "<stdin>"):
            p = str(Path(d.span.source.path).resolve())
            if p not in out:
                out.append(p)
    return user_files(out)


class JobError(Exception):
    """A job that ended in diagnostics (kind "error") or in an unexpected exception ("crash")."""

    def __init__(self, kind: str, text: str, files: list[str]):
        super().__init__(text)
        self.kind, self.text, self.files = kind, text, files


class Workers:
    """Runs jobs in processes from a fork server that has imported this module (and with it the
    compiler). ``await run(name, *args)`` returns the job's result or raises JobError; cancelling
    the awaiting task kills the job's process."""

    def __init__(self) -> None:
        self.ctx = multiprocessing.get_context("forkserver")
        self.ctx.set_forkserver_preload([__name__])
        self.started = 0

    async def run(self, name: str, *args):
        loop = asyncio.get_running_loop()
        recv, send = self.ctx.Pipe(duplex=False)
        proc = self.ctx.Process(target=_child, args=(send, name, args), daemon=True)
        # the fork server's first start imports sdflang (about a second): not on the event loop;
        # a cancel meanwhile waits for the start, then kills the process
        starting = loop.run_in_executor(None, proc.start)
        try:
            await asyncio.shield(starting)
        except asyncio.CancelledError:
            await starting
            proc.kill()
            await loop.run_in_executor(None, proc.join)
            send.close()
            recv.close()
            raise
        self.started += 1
        send.close()
        done = loop.create_future()

        def readable() -> None:
            loop.remove_reader(recv.fileno())
            try:
                value = recv.recv()
            except (EOFError, OSError):
                proc.join(5)  # (it is exiting: the pipe closed)
                value = ("crash", f"sdfc: error: the {name} job's process ended without a result "
                                  f"(exit status {proc.exitcode}; out of memory?)", [])
            if not done.done():
                done.set_result(value)

        loop.add_reader(recv.fileno(), readable)
        try:
            out = await done
        finally:
            loop.remove_reader(recv.fileno())
            if proc.is_alive():
                proc.kill()
            await loop.run_in_executor(None, proc.join)
            recv.close()
        if out[0] != "ok":
            raise JobError(*out)
        return out[1]


def unpickle_program(data: bytes) -> Program:
    return pickle.loads(data)
