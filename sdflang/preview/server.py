"""The `sdfc preview` server (aiohttp): the page, its websocket and its small API, all behind the
token of the URL it prints.

- ``GET /`` the page; ``GET /static/NAME`` its script, style and tracer (a fixed list: no path
  from a request reaches the file system);
- ``GET /ws`` the websocket. The server pushes ``hello`` (the file, the camera and shading of
  `sdfc render`), ``compiling``, ``program`` (the entry's GLSL, its param table, every entry's
  name, the bound at the defaults) and ``error`` (the located diagnostics); the page sends
  ``params`` (answered by ``bound``: the static Lipschitz bound at those values, so that its steps
  stay sound) and ``entry`` (compile another entry);
- ``POST /api/explain``, ``/api/render``, ``/api/patch``: `check --explain`'s text, `sdfc render`
  of the view as a PNG, the params as `--set` flags and as a defaults patch; ``GET /api/state``.

Saving a watched file (the opened one or one of its imports) recompiles: changes are gathered for
50 ms, and a compile still running when a newer change comes is cancelled (its process killed).
A file that does not compile leaves the last good program on the page, with the diagnostics.
"""

from __future__ import annotations

import asyncio
import base64
import hmac
import json
import math
import os
import sys
from importlib import resources
from pathlib import Path

from aiohttp import WSMsgType, web
from watchfiles import awatch

from ..diagnostics import SdfError
from .jobs import JobError, Workers, bound_at, unpickle_program
from .patch import check_values, defaults_patch, set_flags

STATIC = {"preview.js": "text/javascript", "preview.css": "text/css", "tracer.glsl": "text/plain"}
STEP_MS = 50  # changes within this long of each other are one recompile
SECURITY_HEADERS = {"Cache-Control": "no-store", "X-Content-Type-Options": "nosniff", "Referrer-Policy": "no-referrer",
                    "X-Frame-Options": "DENY"}


def asset(name: str) -> bytes:
    return resources.files("sdflang.preview").joinpath("static", name).read_bytes()


class Preview:
    """One opened file: its last good program, the connected pages, the watcher and the jobs."""

    def __init__(self, path: str, entry: str | None, token: str, box: tuple, workers: Workers | None = None):
        self.path, self.entry, self.token, self.box = path, entry, token, box
        self.workers = workers or Workers()
        self.assets = {name: asset(name) for name in STATIC}
        self.page = asset("index.html").replace(b"$TOKEN", token.encode())  # (URL-safe characters only)
        self.version = 0  # counts successful compiles
        self.program = None  # the last good Program (unpickled), for bounds and patches
        self.program_entry: str | None = None  # ... the entry it was compiled for
        self.source: bytes | None = None  # ... its source, for the explain and render jobs
        self.message: dict | None = None  # ... the page's "program" message
        self.error: dict | None = None  # the "error" message while the file does not compile
        self.clients: set[web.WebSocketResponse] = set()
        self.compiling: asyncio.Task | None = None
        self.rendering: asyncio.Task | None = None
        self.watched = {str(Path(path).resolve())}
        self.watch_stop: asyncio.Event | None = None
        self.counts = {"compiles": 0, "cancelled": 0, "failed": 0}
        self.bound_lock = asyncio.Lock()  # one bound at a time (the analysis' caches are shared)

    # --- compiling -----------------------------------------------------------------------------
    def recompile(self) -> asyncio.Task:
        """Compile the file again; a compile still running is cancelled (its process killed)."""
        if self.compiling is not None and not self.compiling.done():
            self.compiling.cancel()
        self.compiling = asyncio.create_task(self._compile())
        return self.compiling

    async def _compile(self) -> None:
        self.counts["compiles"] += 1
        data = _snapshot(self.path)  # the file as the change left it, not as the job's process finds it later
        try:
            await self.broadcast({"type": "compiling"})
            out = await self.workers.run("compile", self.path, self.entry, data)
        except asyncio.CancelledError:
            self.counts["cancelled"] += 1  # (the job's process, if started, was killed)
            raise
        except JobError as exc:
            self.counts["failed"] += 1
            self.error = {"type": "error", "text": exc.text}
            self._watch(self.watched | set(exc.files))
            await self.broadcast(self.error)
            return
        self.program = unpickle_program(out.pop("program"))
        self.source = out.pop("source")
        if self.entry is not None and out["entry"] != self.entry:
            out["warnings"] = (f"sdfc: warning: entry '{self.entry}' is gone from {self.path}; showing "
                               f"'{out['entry']}'\n" + out["warnings"]).rstrip()
        self.entry = self.program_entry = out["entry"]
        self.version += 1
        self.message = {"type": "program", "version": self.version, **out}
        self.error = None
        self._watch(set(out["files"]) | {str(Path(self.path).resolve())})
        await self.broadcast(self.message)

    # --- watching ------------------------------------------------------------------------------
    def _watch(self, files: set[str]) -> None:
        """Watch these files from now on (the watcher restarts where their folders change)."""
        old = {str(Path(f).parent) for f in self.watched}
        self.watched = files
        if {str(Path(f).parent) for f in files} != old and self.watch_stop is not None:
            self.watch_stop.set()

    def _relevant(self, change, path: str) -> bool:
        """A watched file; while the file does not compile, any .sdf file in a watched folder too
        (an import that was missing may just have been created)."""
        real = os.path.realpath(path)
        return real in self.watched or (self.error is not None and real.endswith(".sdf"))

    async def watch(self) -> None:
        """Recompile on every change of a watched file; folders, not files, are watched, so that
        an editor that saves by renaming a new file over the old one is seen too. A folder that
        disappears (a branch switch) is looked for again every second."""
        while True:
            self.watch_stop = asyncio.Event()
            folders = sorted({str(Path(f).parent) for f in self.watched if Path(f).parent.is_dir()})
            if not folders:
                await asyncio.sleep(1.0)
                continue
            try:
                async for _ in awatch(*folders, watch_filter=self._relevant, step=STEP_MS, debounce=400,
                                      stop_event=self.watch_stop, recursive=False):
                    self.recompile()
            except (OSError, RuntimeError) as exc:
                print(f"sdfc preview: warning: watching {', '.join(folders)}: {exc}; trying again", file=sys.stderr)
                await asyncio.sleep(1.0)

    # --- the websocket -------------------------------------------------------------------------
    async def broadcast(self, message: dict) -> None:
        text = json.dumps(message)
        for ws in list(self.clients):
            try:
                await ws.send_str(text)
            except (ConnectionError, RuntimeError):
                self.clients.discard(ws)

    def hello(self) -> dict:
        from ..render import Camera, RenderOptions

        ro, cam = RenderOptions(), Camera()
        return {"type": "hello", "file": self.path,
                "camera": {"eye": cam.eye, "target": cam.target, "up": cam.up, "fov": cam.fov},
                "render": {"box": list(self.box), "precision": ro.precision, "max_steps": ro.max_steps,
                           "light": ro.light, "ambient": ro.ambient, "albedo": ro.albedo,
                           "background": ro.background}}

    async def websocket(self, request: web.Request) -> web.WebSocketResponse:
        ws = web.WebSocketResponse(heartbeat=30, max_msg_size=1 << 20)
        ws.headers.update(SECURITY_HEADERS)
        await ws.prepare(request)
        self.clients.add(ws)
        bounds = BoundQueue(self, ws)
        try:
            await ws.send_str(json.dumps(self.hello()))
            for message in (self.message, self.error):
                if message is not None:
                    await ws.send_str(json.dumps(message))
            if self.compiling is not None and not self.compiling.done():
                await ws.send_str(json.dumps({"type": "compiling"}))
            async for msg in ws:
                if msg.type != WSMsgType.TEXT:
                    continue
                try:
                    data = strict_json(msg.data)
                except ValueError:
                    continue
                if not isinstance(data, dict):
                    continue
                if data.get("type") == "params":
                    bounds.put(data)
                elif data.get("type") == "entry" and isinstance(data.get("name"), str):
                    self.entry = data["name"]
                    self.recompile()
        except (ConnectionError, RuntimeError):
            pass  # the page went away
        finally:
            self.clients.discard(ws)
            bounds.close()
        return ws

    # --- the API -------------------------------------------------------------------------------
    async def _json(self, request: web.Request) -> dict:
        try:
            data = strict_json(await request.text())
        except ValueError:
            raise web.HTTPBadRequest(text="expected a JSON body") from None
        if not isinstance(data, dict):
            raise web.HTTPBadRequest(text="expected a JSON object")
        if self.program is None:
            raise web.HTTPConflict(text="the file has not compiled yet")
        return data

    def _entry(self, data: dict) -> str:
        name = data.get("entry", self.program_entry)
        if name not in [e.name for e in self.program.entries]:
            raise web.HTTPBadRequest(text=f"no entry {name!r}")
        return name

    def _values(self, data: dict) -> dict:
        try:
            return check_values(self.program, data.get("params", {}))
        except SdfError as exc:
            raise web.HTTPBadRequest(text=exc.diagnostics[0].message) from None

    async def explain(self, request: web.Request) -> web.Response:
        data = await self._json(request)
        try:
            text = await self.workers.run("explain", self.path, self.source, self._entry(data))
        except JobError as exc:
            text = exc.text
        return web.json_response({"text": text})

    async def render(self, request: web.Request) -> web.Response:
        data = await self._json(request)
        entry, values = self._entry(data), self._values(data)
        view = data.get("view")
        if not isinstance(view, dict):
            raise web.HTTPBadRequest(text="expected a view")
        try:
            view = _check_view(view)
        except (KeyError, TypeError, ValueError, OverflowError) as exc:
            raise web.HTTPBadRequest(text=f"bad view: {exc}") from None
        if self.rendering is not None and not self.rendering.done():
            self.rendering.cancel()  # the newer view wins
        job = self.rendering = asyncio.create_task(self.workers.run("render", self.path, self.source, entry, values, view))
        try:
            out = await asyncio.shield(job)  # (a request that goes away leaves the render to finish)
        except JobError as exc:
            return web.json_response({"error": exc.text})
        except asyncio.CancelledError:
            if not job.cancelled():
                raise  # this request was cancelled, not its render
            return web.json_response({"error": "cancelled by a newer render"})
        return web.json_response({"png": base64.b64encode(out["png"]).decode(), "stats": out["stats"]})

    async def patch(self, request: web.Request) -> web.Response:
        data = await self._json(request)
        values = self._values(data)
        out = {"set": set_flags(self.program, values)}
        try:
            out["patch"] = defaults_patch(self.program, values)
        except SdfError as exc:
            out["error"] = "\n".join(d.render() for d in exc.diagnostics)
        return web.json_response(out)

    async def state(self, request: web.Request) -> web.Response:
        return web.json_response({"version": self.version, "entry": self.entry, "file": self.path,
                                  "error": self.error["text"] if self.error else None,
                                  "watched": sorted(self.watched), **self.counts})

    async def index(self, request: web.Request) -> web.Response:
        return web.Response(body=self.page, content_type="text/html")

    async def static(self, request: web.Request) -> web.Response:
        name = request.match_info["name"]
        if name not in STATIC:
            raise web.HTTPNotFound()
        return web.Response(body=self.assets[name], content_type=STATIC[name])

    def app(self) -> web.Application:
        @web.middleware
        async def guard(request: web.Request, handler):
            given = request.query.get("token", "")
            if not hmac.compare_digest(given.encode(), self.token.encode()):
                return web.Response(status=403, text="403: this server needs the token of the URL that sdfc preview printed\n",
                                    headers=SECURITY_HEADERS)
            try:
                response = await handler(request)
            except web.HTTPException as exc:
                exc.headers.update(SECURITY_HEADERS)
                raise
            except (asyncio.CancelledError, ConnectionError):
                raise
            except Exception as exc:  # a bug: said in one line, and the server goes on
                print(f"sdfc preview: error: {request.method} {request.path}: {type(exc).__name__}: {exc}", file=sys.stderr)
                return web.Response(status=500, text=f"500: {type(exc).__name__}: {exc}\n", headers=SECURITY_HEADERS)
            if not response.prepared:  # (a websocket has sent its headers)
                response.headers.update(SECURITY_HEADERS)
            return response

        app = web.Application(middlewares=[guard], client_max_size=1 << 20)
        app.add_routes([web.get("/", self.index), web.get("/static/{name}", self.static),
                        web.get("/ws", self.websocket), web.get("/api/state", self.state),
                        web.post("/api/explain", self.explain), web.post("/api/render", self.render),
                        web.post("/api/patch", self.patch)])
        return app


def _snapshot(path: str) -> bytes | None:
    """A file's bytes now (None where it cannot be read: the compile job then says why)."""
    try:
        return Path(path).read_bytes()
    except OSError:
        return None


def strict_json(text: str):
    """JSON as the standard defines it (no NaN or Infinity)."""
    def refuse(name: str):
        raise ValueError(f"{name} is not JSON")

    return json.loads(text, parse_constant=refuse)


def _number(x) -> float:
    if isinstance(x, bool) or not isinstance(x, (int, float)):
        raise ValueError(f"{x!r} is not a number")
    x = float(x)  # (OverflowError for a huge integer)
    if not math.isfinite(x):
        raise ValueError("numbers must be finite")
    return x


def _check_view(view: dict) -> dict:
    """The render's view from the page: a camera, a size and a box of finite numbers."""
    def vec(key: str, n: int) -> list[float]:
        if not isinstance(view[key], list) or len(view[key]) != n:
            raise ValueError(f"{key}: expected {n} numbers")
        return [_number(x) for x in view[key]]

    out = {"eye": vec("eye", 3), "target": vec("target", 3), "up": vec("up", 3), "box": vec("box", 6),
           "fov": _number(view["fov"]), "width": _number(view["width"]), "height": _number(view["height"]),
           "heatmap": view.get("heatmap", False) is True}
    if not 0 < out["fov"] < 180:
        raise ValueError("fov: must lie in (0, 180) degrees")
    if not all(float(out[k]).is_integer() and 1 <= out[k] <= 4096 for k in ("width", "height")):
        raise ValueError("width, height: whole numbers from 1 to 4096")
    if not all(lo < hi for lo, hi in zip(out["box"][:3], out["box"][3:])):
        raise ValueError("box: each low corner coordinate must be below the high one")
    out["width"], out["height"] = int(out["width"]), int(out["height"])
    return out


class BoundQueue:
    """The bounds one page asks for: computed one at a time (in a thread), the latest request
    replacing any still waiting, so that a dragged slider is answered at its latest value."""

    def __init__(self, preview: Preview, ws: web.WebSocketResponse):
        self.preview, self.ws = preview, ws
        self.pending: dict | None = None
        self.wake = asyncio.Event()
        self.task = asyncio.create_task(self._serve())

    def put(self, request: dict) -> None:
        self.pending = request
        self.wake.set()

    def close(self) -> None:
        self.task.cancel()

    async def _serve(self) -> None:
        loop = asyncio.get_running_loop()
        while True:
            await self.wake.wait()
            self.wake.clear()
            request, self.pending = self.pending, None
            p = self.preview
            reply = {"type": "bound", "seq": request.get("seq"), "version": p.version}
            if p.program is None or request.get("version") != p.version:
                reply["stale"] = True  # asked of an older program: the page asks again when the new one arrives
            else:
                program, entry = p.program, p.program_entry  # (a compile may replace them meanwhile)
                try:
                    values = check_values(program, request.get("values", {}))
                    async with p.bound_lock:
                        reply["L"] = await loop.run_in_executor(None, bound_at, program, entry, values)
                except SdfError as exc:
                    reply["error"] = exc.diagnostics[0].message
                except Exception as exc:  # (the analysis runs in this process: a bug must not end the queue)
                    reply["error"] = f"{type(exc).__name__}: {exc}"
            try:
                await self.ws.send_str(json.dumps(reply))
            except (ConnectionError, RuntimeError):
                return
