"""Drive `sdfc preview` in headless Chromium through Playwright: the harness of tests/test_preview.py,
of bench/preview.py (frame times) and of scripts/preview_screenshot.py.

Playwright drives the Chromium that scripts/system-deps.sh installs (webgl_harness.chromium()
finds it): it may not download a browser of its own here. The page exposes its state as
``window.sdfPreview`` (sdflang/preview/static/preview.js), which these helpers wait on.
"""

from __future__ import annotations

import contextlib
import json
import os
import select
import signal
import subprocess
import sys
import tempfile
import time
import urllib.error
import urllib.request
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent))
from webgl_harness import chromium  # noqa: E402

ROOT = Path(__file__).resolve().parent.parent
SDFC = [sys.executable, "-m", "sdflang"]
BROWSER_ARGS = ["--use-angle=swiftshader", "--enable-unsafe-swiftshader", "--no-sandbox", "--disable-extensions",
                "--no-first-run", "--disable-background-networking", "--disable-component-update"]


class Server:
    """`sdfc preview FILE --no-open --port 0 ...` in a process of its own; ``url`` is its first line.
    Its stderr goes to a file (``stderr()``), so that it never blocks on a full pipe."""

    def __init__(self, path, *args: str, cwd=None, timeout: float = 60.0):
        self.err = tempfile.TemporaryFile(mode="w+", encoding="utf-8")
        self.proc = subprocess.Popen([*SDFC, "preview", str(path), "--no-open", "--port", "0", *args], cwd=cwd,
                                     stdout=subprocess.PIPE, stderr=self.err, text=True, start_new_session=True)
        ready, _, _ = select.select([self.proc.stdout], [], [], timeout)
        self.url = self.proc.stdout.readline().strip() if ready else ""
        if not self.url.startswith("http://"):
            self.stop()
            raise RuntimeError(f"sdfc preview did not start (status {self.proc.returncode}): {self.url}\n{self.stderr()}")
        self.base, _, query = self.url.partition("/?")
        self.token = query.removeprefix("token=")

    def stderr(self) -> str:
        self.err.seek(0)
        return self.err.read()

    def api(self, path: str, body: dict | None = None, token: str | None = None) -> tuple[int, bytes]:
        """GET (or POST a JSON body to) path; the status and the body."""
        tok = self.token if token is None else token
        sep = "&" if "?" in path else "?"
        req = urllib.request.Request(f"{self.base}{path}{sep}token={tok}" if tok != "" else f"{self.base}{path}",
                                     data=None if body is None else json.dumps(body).encode(),
                                     headers={"Content-Type": "application/json"})
        try:
            with urllib.request.urlopen(req, timeout=120) as r:
                return r.status, r.read()
        except urllib.error.HTTPError as exc:
            return exc.code, exc.read()

    def state(self) -> dict:
        return json.loads(self.api("/api/state")[1])

    def stop(self, sig=signal.SIGINT, timeout: float = 20.0) -> tuple[int, str]:
        """Send sig (Ctrl-C by default); the exit status and what it wrote on stderr."""
        if self.proc.poll() is None:
            self.proc.send_signal(sig)
        try:
            self.proc.wait(timeout=timeout)
        except subprocess.TimeoutExpired:
            os.killpg(self.proc.pid, signal.SIGKILL)
            self.proc.wait()
        self.proc.stdout.close()
        return self.proc.returncode, self.stderr()


@contextlib.contextmanager
def browser():
    """A headless Chromium (Playwright), closed at the end."""
    from playwright.sync_api import sync_playwright

    exe = chromium()
    if exe is None:
        raise RuntimeError("no Chromium found: install it with scripts/system-deps.sh (Debian: chromium)")
    with sync_playwright() as p:
        b = p.chromium.launch(executable_path=exe, args=BROWSER_ARGS)
        try:
            yield b
        finally:
            b.close()


def open_page(b, server: Server, size: str | None = "96x72", viewport=(900, 600), timeout: float = 120.0):
    """A page of the server (at a fixed drawing-buffer size), once its first frame is drawn."""
    page = b.new_page(viewport={"width": viewport[0], "height": viewport[1]})
    page.problems = []
    page.on("pageerror", lambda e: page.problems.append(str(e)))
    page.goto(server.url + (f"&size={size}" if size else ""))
    wait_frame(page, 0, timeout=timeout)
    return page


def wait_frame(page, after: int, version: int | None = None, timeout: float = 120.0) -> dict:
    """Wait for a frame after frame number ``after`` (of program version ``version``); the state."""
    cond = f"window.sdfPreview && sdfPreview.frames > {after}"
    if version is not None:
        cond += f" && sdfPreview.drawnVersion >= {version}"
    page.wait_for_function(cond, timeout=timeout * 1000)
    return state(page)


def state(page) -> dict:
    return page.evaluate("""({status: sdfPreview.status, version: sdfPreview.version, frames: sdfPreview.frames,
        drawnVersion: sdfPreview.drawnVersion, frameMs: sdfPreview.frameMs, L: sdfPreview.L, entry: sdfPreview.entry,
        entries: sdfPreview.entries, error: sdfPreview.error, glError: sdfPreview.glError})""")


def hits(page) -> list[int]:
    """Per pixel of the last frame, top row first: 0 miss, 1 surface, 2 the box's cut face."""
    return page.evaluate("sdfPreview.hits()")


def image(page) -> str:
    """The canvas' pixels (a PNG data URL): the last frame, without the overlays drawn over it."""
    return page.evaluate("document.getElementById('view').toDataURL()")


def frame_times(page, n: int = 5) -> list[float]:
    """Redraw n times (the view unchanged); each frame's time in ms."""
    out = []
    for _ in range(n):
        before = page.evaluate("sdfPreview.frames")
        page.evaluate("document.getElementById('cut').dispatchEvent(new Event('change'))")
        wait_frame(page, before)
        out.append(page.evaluate("sdfPreview.frameMs"))
    return out


def write(path: Path, text: str) -> None:
    """Write a file as an editor that saves in place does."""
    with open(path, "w", encoding="utf-8") as f:
        f.write(text)
        f.flush()
        os.fsync(f.fileno())


def replace(path: Path, text: str) -> None:
    """Write a file as an editor that saves by renaming a new file over the old one does (the
    watcher never sees it half written)."""
    tmp = path.with_name(path.name + ".tmp")
    write(tmp, text)
    os.replace(tmp, path)


def main(argv: list[str]) -> int:
    """`python tests/preview_harness.py FILE...`: each file's frame time (median of 5) at 512x384."""
    for f in argv:
        s = Server(f)
        try:
            with browser() as b:
                t0 = time.perf_counter()
                page = open_page(b, s, size="512x384")
                first = time.perf_counter() - t0
                times = sorted(frame_times(page))
                print(f"{f}: first frame after {first:.1f} s, frame {times[len(times) // 2]:.1f} ms")
        finally:
            s.stop()
    return 0


if __name__ == "__main__":
    raise SystemExit(main(sys.argv[1:]))
