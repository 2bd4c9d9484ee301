"""`sdfc preview FILE`: a local server and a WebGL2 page that traces the entry live as the file is
edited (sdflang/preview/server.py), with a slider per param."""

from __future__ import annotations

import asyncio
import secrets
import signal
import sys
import tempfile
from pathlib import Path


def add_parsers(sub) -> None:
    pv = sub.add_parser("preview", help="edit a .sdf file and see it live in the browser (WebGL2), with sliders for its params")
    pv.add_argument("file", metavar="FILE", help="the .sdf file to watch (and its imports)")
    pv.add_argument("--entry", help="the entry shown first (default: the first; the page picks others)")
    pv.add_argument("--port", type=int, default=8765, help="the port (default 8765; 0 picks a free one)")
    pv.add_argument("--host", default="127.0.0.1",
                    help="the address to listen on (default 127.0.0.1: this machine only; the URL's token guards every request)")
    pv.add_argument("--no-open", action="store_true", help="do not open a browser (the URL is the first line on stdout)")
    pv.add_argument("--box", metavar="X0,Y0,Z0,X1,Y1,Z1", help="the box traced, as sdfc render's (default -1,-1,-1,1,1,1)")
    pv.set_defaults(func=cmd_preview)


def cmd_preview(args) -> int:
    from ..cli import _floats, _print_diagnostics, _read, require
    from ..diagnostics import SdfError, error
    from ..program import load_source
    from ..render import RenderOptions

    require("sdfc preview", "preview", "aiohttp", "watchfiles")
    if args.file == "-":
        raise error("sdfc preview: FILE must be a file to watch, not standard input")
    if not 0 <= args.port <= 65535:
        raise error(f"--port {args.port}: choose from 0 to 65535")
    box = _floats(args.box, (6,), "--box") if args.box else RenderOptions().box
    if not all(lo < hi for lo, hi in zip(box[:3], box[3:])):
        raise error(f"--box {args.box}: each low corner coordinate must be below the high one")
    src = _read(args.file)  # a missing or unreadable file stops here
    try:
        program = load_source(src)
    except SdfError:
        program = None  # shown in the page, which waits for the fix
    if program is not None and args.entry is not None:
        program.entry(args.entry)  # an unknown --entry stops here (with its did-you-mean)
    from .server import Preview

    preview = Preview(args.file, args.entry, secrets.token_urlsafe(18), box)
    try:
        return asyncio.run(_serve(preview, args.host, args.port, not args.no_open))
    except SdfError as exc:
        _print_diagnostics(exc.diagnostics)
        return 1


async def _serve(preview, host: str, port: int, open_browser: bool) -> int:
    from aiohttp import web

    from ..diagnostics import error

    runner = web.AppRunner(preview.app(), access_log=None, handle_signals=False)
    await runner.setup()
    site = web.TCPSite(runner, host, port)
    try:
        await site.start()
    except OSError as exc:
        await runner.cleanup()
        why = exc.strerror or str(exc)
        raise error(f"sdfc preview: cannot listen on {host}:{port}: {why}"
                    + (" (choose another with --port; --port 0 picks a free one)" if port else "")) from None
    bound = runner.addresses[0]
    shown = f"[{bound[0]}]" if ":" in bound[0] else bound[0]
    url = f"http://{shown}:{bound[1]}/?token={preview.token}"
    print(url, flush=True)
    print(f"sdfc preview: watching {preview.path}; Ctrl-C stops", file=sys.stderr, flush=True)
    loop = asyncio.get_running_loop()
    stop = asyncio.Event()
    for sig in (signal.SIGINT, signal.SIGTERM):
        loop.add_signal_handler(sig, stop.set)
    watcher = asyncio.create_task(preview.watch())
    preview.recompile()
    with tempfile.TemporaryDirectory(prefix="sdfc-preview-") as tmp:
        if open_browser:
            loop.run_in_executor(None, _open_browser, url, Path(tmp))
        await stop.wait()
        await site.stop()  # no new connections while the open ones close
        tasks = [t for t in (watcher, preview.compiling, preview.rendering) if t is not None]
        for task in tasks:
            task.cancel()
        await asyncio.gather(*tasks, return_exceptions=True)
        await asyncio.gather(*(asyncio.wait_for(ws.close(), 2.0) for ws in list(preview.clients)), return_exceptions=True)
        await runner.cleanup()
    print("sdfc preview: stopped", file=sys.stderr)
    return 0


def _open_browser(url: str, folder: Path) -> None:
    """Open the URL through a file that redirects to it (readable by this user only), so that the
    token is not on the browser's command line for other users to read."""
    import html
    import os
    import webbrowser

    page = folder / "open.html"
    fd = os.open(page, os.O_WRONLY | os.O_CREAT | os.O_TRUNC, 0o600)
    with os.fdopen(fd, "w", encoding="utf-8") as f:
        f.write(f'<!DOCTYPE html><meta charset="utf-8"><meta http-equiv="refresh" content="0; url={html.escape(url)}">'
                f'<a href="{html.escape(url)}">sdfc preview</a>\n')
    webbrowser.open(page.as_uri())
