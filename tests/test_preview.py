"""`sdfc preview` in a real browser: headless Chromium (SwiftShader's WebGL2) driven by Playwright
(tests/preview_harness.py). The page's hit/miss mask against `sdfc render` of the same camera, a
slider changing the image without a reload, a located diagnostic that keeps the last image, the
fix restoring it, the entry picker, the overlays and buttons, rapid saves and a cancelled compile,
the token, Ctrl-C, and every example. Without Chromium or Playwright the tests skip, saying why
(and fail in CI)."""

from __future__ import annotations

import asyncio
import base64
import io
import json
import re
import socket
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest

sys.path.insert(0, str(Path(__file__).resolve().parent))
import preview_harness as H  # noqa: E402

from sdflang import loads  # noqa: E402
from sdflang.program import load  # noqa: E402

ROOT = Path(__file__).resolve().parent.parent
HELLO = (ROOT / "examples/hello.sdf").read_text()
SIZE = (96, 72)


def _browser_or_skip():
    try:
        import playwright.sync_api  # noqa: F401
    except ImportError:
        pytest.skip("Playwright is not installed (pip install playwright; the test extra has it)")
    if H.chromium() is None:
        pytest.skip("no Chromium: install Debian's chromium (scripts/system-deps.sh) or set SDFLANG_CHROMIUM")


@pytest.fixture(scope="module")
def model(tmp_path_factory) -> Path:
    path = tmp_path_factory.mktemp("preview") / "model.sdf"
    H.write(path, HELLO)
    return path


@pytest.fixture(scope="module")
def server(model):
    s = H.Server(model)
    yield s
    s.stop()


@pytest.fixture(scope="module")
def browser():
    _browser_or_skip()
    with H.browser() as b:
        yield b


@pytest.fixture(scope="module")
def page(browser, server):
    p = H.open_page(browser, server, size=f"{SIZE[0]}x{SIZE[1]}")
    yield p
    assert p.problems == [], p.problems


def _set_text(page, model: Path, text: str, timeout: float = 60.0) -> dict:
    """Write the file; wait until the page has drawn the program compiled from it (or failed to)."""
    before, errors = H.state(page), page.evaluate("sdfPreview.errors")
    H.write(model, text)
    v = before["version"] + 1
    page.wait_for_function(f"(sdfPreview.frames > {before['frames']} && sdfPreview.drawnVersion >= {v}) || "
                           f"sdfPreview.glErrorVersion >= {v} || sdfPreview.errors > {errors}", timeout=timeout * 1000)
    return H.state(page)


def _slider(page, name: str, value: float, k: int = 0) -> dict:
    """Move a param's slider as a user does (an input event); wait for the bound and the frame."""
    before = H.state(page)
    seq = page.evaluate("sdfPreview.lastBoundSeq")
    page.locator(f'input[type=range][data-param="{name}"][data-k="{k}"]').evaluate(
        "(el, v) => { el.value = v; el.dispatchEvent(new Event('input')); }", value)
    page.wait_for_function(f"sdfPreview.lastBoundSeq > {seq}")
    return H.wait_frame(page, before["frames"])


def _render_hits(text: str, entry: str, params: dict | None = None) -> np.ndarray:
    """`sdfc render`'s hit mask (the OpenCL tracer) at the page's default camera and size."""
    from sdflang import render as R

    result = R.render(loads(text), entry, params or {}, R.RenderOptions(width=SIZE[0], height=SIZE[1]), progress=False)
    return np.asarray(result.hit).reshape(SIZE[1], SIZE[0]) > 0


def _page_hits(page) -> np.ndarray:
    return np.array(H.hits(page)).reshape(SIZE[1], SIZE[0]) > 0


def test_page_traces_what_sdfc_render_traces(page):
    st = H.state(page)
    assert st["entry"] == "shell" and st["glError"] is None and st["error"] is None
    mine, theirs = _page_hits(page), _render_hits(HELLO, "shell")
    assert 0.1 < mine.mean() < 0.9  # not blank: the shell and background both show
    assert np.mean(mine != theirs) <= 0.02, f"{np.mean(mine != theirs):.3%} of the pixels differ from sdfc render"
    png = base64.b64decode(H.image(page).split(",", 1)[1])  # the canvas: shaded, not one colour
    from PIL import Image

    assert len(np.unique(np.asarray(Image.open(io.BytesIO(png)).convert("L")))) > 8


def test_slider_changes_the_image_without_a_reload(page):
    page.evaluate("window.__not_reloaded = true")
    first = _page_hits(page)
    st = _slider(page, "radius", 0.5)
    moved = _page_hits(page)
    assert page.evaluate("window.__not_reloaded === true")
    assert st["version"] == 1  # the uniforms changed, not the program
    assert np.mean(moved != first) > 0.05
    assert np.mean(moved != _render_hits(HELLO, "shell", {"radius": [0.5]})) <= 0.02
    # the bound the page steps by holds at radius 0.5: finite differences of the reference evaluator
    # never exceed it
    prog = loads(HELLO)
    rng = np.random.default_rng(3)
    a = rng.uniform(-1, 1, (20000, 3))
    b = a + rng.normal(size=a.shape) * 1e-3
    fa, fb = (prog.evaluate(x, "shell", {"radius": 0.5}) for x in (a, b))
    slopes = np.abs(fa - fb) / np.linalg.norm(a - b, axis=1)
    assert st["L"] is not None and slopes.max() <= st["L"]
    _slider(page, "radius", 1.0)  # back to the default: the first image again
    assert np.array_equal(_page_hits(page), first)


def test_error_shows_a_located_diagnostic_and_keeps_the_image_until_fixed(page, model):
    first, st = _page_hits(page), H.state(page)
    H.write(model, HELLO.replace("sd_sphere(p, radius)", "sd_sphere(p, radiuss)"))
    page.wait_for_function("sdfPreview.error !== null", timeout=60_000)
    text = page.locator("#diagnostics").inner_text()
    assert page.locator("#diagnostics").is_visible()
    m = re.search(r"model\.sdf:(\d+):(\d+): error: (.*)\n(.*)\n( *)(\^+)", text)
    assert m, text
    line, col = int(m.group(1)), int(m.group(2))
    assert "radiuss" in m.group(3)
    assert HELLO.replace("radius)", "radiuss)").splitlines()[line - 1].strip() == m.group(4).strip()
    assert len(m.group(5)) - 4 == col - 1 and m.group(4)[len(m.group(5)):].startswith("radiuss")  # the caret
    assert H.state(page)["version"] == st["version"]
    assert np.array_equal(_page_hits(page), first)  # the last good image stays
    fixed = _set_text(page, model, HELLO)
    assert fixed["error"] is None and not page.locator("#diagnostics").is_visible()
    assert np.array_equal(_page_hits(page), first)


def test_entry_picker(page):
    st = H.state(page)
    assert st["entries"] == ["shell", "ball"]
    page.select_option("#entry", "ball")
    page.wait_for_function(f"sdfPreview.drawnVersion > {st['version']} && sdfPreview.entry === 'ball'", timeout=60_000)
    ball = _page_hits(page)
    assert np.mean(ball != _render_hits(HELLO, "ball")) <= 0.02
    page.select_option("#entry", "shell")
    page.wait_for_function("sdfPreview.entry === 'shell' && sdfPreview.drawnVersion === sdfPreview.version", timeout=60_000)


def test_overlays_and_buttons(page, model, tmp_path):
    shaded = H.image(page)
    before = H.state(page)["frames"]
    page.click("#heat")
    H.wait_frame(page, before)
    assert H.image(page) != shaded
    page.wait_for_function("sdfPreview.stats !== null")
    overlay = page.locator("#overlay").inner_text()
    checked = json.loads(subprocess.run([*H.SDFC, "check", "--json", str(model)], capture_output=True, text=True).stdout)
    L = checked["entries"][0]["lipschitz"]  # sdfc check's bound at the defaults
    assert re.search(r"frame [\d.]+ ms", overlay) and "evaluations/pixel" in overlay and f"L {L:.6g}" in overlay
    page.click("#heat")
    # explain: check --explain's text
    page.click("#explain")
    page.wait_for_function("typeof sdfPreview.explanation === 'string'", timeout=120_000)
    explained = subprocess.run([*H.SDFC, "check", "--explain", str(model)], capture_output=True, text=True).stdout
    assert page.evaluate("sdfPreview.explanation").split("\n", 1)[1].strip() in explained
    # render: sdfc render of this view, shown in the page
    page.click("#render")
    page.wait_for_function("sdfPreview.rendered !== undefined", timeout=120_000)
    assert page.evaluate("document.getElementById('render-image').naturalWidth") == SIZE[0]
    page.click("#render-close")
    # save PNG: a download of the canvas
    with page.expect_download() as dl:
        page.click("#save")
    from PIL import Image

    saved = tmp_path / "saved.png"
    dl.value.save_as(saved)
    assert Image.open(saved).size == SIZE
    # the params as --set flags and as a patch of the defaults, after moving a slider
    _slider(page, "wall", 0.125)
    page.click("#flags")
    page.wait_for_function("sdfPreview.copied !== undefined")
    assert page.evaluate("sdfPreview.copied") == "--set wall=0.125"
    assert "sdfc render" in page.locator("#copied").input_value()
    page.click("#patch")
    page.wait_for_function("sdfPreview.copied.startsWith('---')")
    patch = page.evaluate("sdfPreview.copied")
    patched = _apply(HELLO, patch)
    assert loads(patched).param("wall").default == (0.125,)
    _slider(page, "wall", 0.05)


def _apply(text: str, diff: str) -> str:
    """Apply a one-file unified diff (what `patch` does) to text."""
    lines, out, i = text.splitlines(keepends=True), [], 0
    for hunk in re.finditer(r"^@@ -(\d+)(?:,\d+)? \+\d+(?:,\d+)? @@\n((?:[ +\-].*\n?)*)", diff, re.M):
        start = int(hunk.group(1)) - 1
        out += lines[i:start]
        i = start
        for ln in hunk.group(2).splitlines(keepends=True):
            if ln.startswith((" ", "-")):
                assert lines[i][:-1] == ln[1:].rstrip("\n"), (lines[i], ln)
                i += 1
            if ln.startswith((" ", "+")):
                out.append(ln[1:])
    return "".join(out + lines[i:])


def test_every_request_needs_the_token(server):
    assert server.api("/api/state")[0] == 200
    deadline = time.time() + 60
    while server.state()["version"] == 0 and time.time() < deadline:  # (the first compile)
        time.sleep(0.05)
    for path in ("/", "/api/state", "/ws", "/static/preview.js"):
        assert server.api(path, token="")[0] == 403, path
        assert server.api(path, token="x" + server.token)[0] == 403, path
    status, body = server.api("/api/patch", {"params": {}}, token="")
    assert status == 403 and b"token" in body
    # only the page's own assets are served: no path reaches the file system
    for path in ("/static/..%2F..%2Fpyproject.toml", "/static/%2Fetc%2Fpasswd", "/static/index.html",
                 "/../pyproject.toml", "/etc/passwd"):
        status, body = server.api(path)
        assert status == 404 and b"[project]" not in body and b"root:" not in body, path
    assert server.api("/static/tracer.glsl")[1].startswith(b"// The page's sphere tracer")
    # bad requests are refused, not crashes
    assert server.api("/api/render", {"view": {"eye": [1, 2]}})[0] == 400
    assert server.api("/api/patch", {"params": {"nope": 1}})[0] == 400
    assert server.api("/api/patch", {"params": {"radius": [1, 2]}})[0] == 400
    assert server.state()["version"] >= 1


SLOW = ("sdf slow(p) = {\n    let v0 = p.x;\n"
        + "".join(f"    let v{i + 1} = sin(v{i} * 1.0001 + {i % 7}.0) * 0.5 + v{i} * 0.25;\n" for i in range(4000))
        + "    length(p) - 0.5 + v4000 * 0.01\n};\n")


def test_rapid_saves_coalesce_and_a_slow_compile_is_cancelled(model, server):
    """20 saves within 0.1 s are a few compiles; a slow compile (a chain of 4000 lets, seconds) is
    cancelled by the save that follows it."""
    base = server.state()
    for i in range(20):
        H.write(model, HELLO + f"\n// save {i}\n")
        time.sleep(0.005)
    deadline = time.time() + 60
    while time.time() < deadline and server.state()["version"] == base["version"]:
        time.sleep(0.05)
    time.sleep(1.0)
    st = server.state()
    assert st["version"] > base["version"] and st["compiles"] - base["compiles"] <= 5, st
    H.replace(model, SLOW)  # (in place, a compile could start on the truncated file and fail)
    deadline = time.time() + 30
    while time.time() < deadline and server.state()["compiles"] == st["compiles"]:
        time.sleep(0.02)  # until the slow compile has started (saves are gathered for 50 ms)
    H.replace(model, HELLO)  # (the slow compile has its bytes: the server reads the file when a change comes)
    deadline = time.time() + 60
    while time.time() < deadline and not (server.state()["entry"] == "shell" and server.state()["version"] > st["version"]):
        time.sleep(0.05)
    end = server.state()
    assert end["entry"] == "shell" and end["version"] == st["version"] + 1, end  # the slow one never arrived
    counts = [{k: x[k] for k in ("version", "compiles", "cancelled", "failed")} for x in (st, end)]
    assert end["cancelled"] > st["cancelled"] and end["failed"] == st["failed"], counts


def test_ctrl_c_stops_cleanly_and_a_broken_file_is_served_until_fixed(tmp_path):
    path = tmp_path / "broken.sdf"
    H.write(path, "sdf broken(p) = length(p) -;\n")
    s = H.Server(path)
    try:
        deadline = time.time() + 60
        while time.time() < deadline and server_error(s) is None:
            time.sleep(0.05)
        assert re.match(r".*broken\.sdf:1:\d+: error: ", server_error(s))
        H.write(path, "sdf fixed(p) = length(p) - 0.5;\n")
        while time.time() < deadline and s.state()["version"] == 0:
            time.sleep(0.05)
        assert s.state()["entry"] == "fixed" and s.state()["error"] is None
    finally:
        rc, err = s.stop()
    assert rc == 0 and "stopped" in err and "Traceback" not in err, err


def server_error(s: H.Server) -> str | None:
    return s.state()["error"]


def _sdfc(*args: str) -> subprocess.CompletedProcess:
    return subprocess.run([*H.SDFC, *args], capture_output=True, text=True, timeout=60)


def test_bad_command_lines_are_located_errors(tmp_path):
    r = _sdfc("preview", str(tmp_path / "missing.sdf"), "--no-open")
    assert r.returncode == 1 and "error: cannot read" in r.stderr and "Traceback" not in r.stderr
    r = _sdfc("preview", str(ROOT / "examples/hello.sdf"), "--entry", "shel", "--no-open")
    assert r.returncode == 1 and "no sdf entry 'shel'" in r.stderr and "did you mean 'shell'" in r.stderr
    r = _sdfc("preview", str(ROOT / "examples/hello.sdf"), "--port", "70000", "--no-open")
    assert r.returncode == 1 and "--port 70000" in r.stderr
    r = _sdfc("preview", "-", "--no-open")
    assert r.returncode == 1 and "not standard input" in r.stderr
    with socket.socket() as busy:
        busy.bind(("127.0.0.1", 0))
        busy.listen()
        port = busy.getsockname()[1]
        r = _sdfc("preview", str(ROOT / "examples/hello.sdf"), "--port", str(port), "--no-open")
    assert r.returncode == 1 and f"cannot listen on 127.0.0.1:{port}" in r.stderr and r.stdout == ""
    r = _sdfc("preview", str(ROOT / "examples/hello.sdf"), "--box", "1,0,0,0,1,1", "--no-open")
    assert r.returncode == 1 and "--box" in r.stderr


def test_every_example_previews(page, model):
    """Each example, written into the watched file in turn, compiles, runs in WebGL2 and shows its
    structure; for the dataset's, what sdfc render shows (the hit masks within 2% of the pixels)."""
    examples = sorted(p for p in (ROOT / "examples").rglob("*.sdf") if "embed" not in p.parts)
    assert len(examples) >= 16
    for path in examples:
        st = _set_text(page, model, path.read_text(), timeout=120)
        assert st["error"] is None and st["glError"] is None, (path.name, st)
        mine = _page_hits(page)
        assert mine.any(), path.name
        if path.parent.name == "dataset":  # (an OpenCL build each: the dataset's six)
            theirs = _render_hits(path.read_text(), st["entry"])
            assert np.mean(mine != theirs) <= 0.02, (path.name, np.mean(mine != theirs))
    _set_text(page, model, HELLO)


def test_params_as_flags_and_as_a_defaults_patch_for_vectors_and_matrices():
    """porous_28d's mat3 and multiphase's vec3 params written back: the patched file declares the
    values as its defaults."""
    from sdflang.preview.patch import check_values, defaults_patch, set_flags

    for name, param, value in (("porous_28d", "T2", [0.5, -1, 2.25, 0, 1, 0, 3, 0, 1]), ("../figures/multiphase", "o", [0.25, 0.5, -3])):
        path = ROOT / f"examples/dataset/{name}.sdf"
        prog = load(path)
        values = check_values(prog, {param: value})
        assert set_flags(prog, values) == f"--set {param}={','.join(format(x, 'g') for x in value)}"
        patched = loads(_apply(path.read_text(), defaults_patch(prog, values)), str(path))
        assert patched.param(param).default == tuple(float(x) for x in value)
        others = [p.name for p in prog.params if p.name != param]
        assert all(patched.param(n).default == prog.param(n).default for n in others)
    assert defaults_patch(prog, check_values(prog, {})) == "" and set_flags(prog, {}) == ""


def test_camera_orbit_pan_zoom_and_reset(page):
    first, shot = _page_hits(page), H.image(page)
    box = page.locator("#view").bounding_box()
    cx, cy = box["x"] + box["width"] / 2, box["y"] + box["height"] / 2
    views = []
    for action in ("orbit", "pan", "zoom"):
        before = H.state(page)["frames"]
        if action == "zoom":
            page.mouse.move(cx, cy)
            page.mouse.wheel(0, 400)
        else:
            page.mouse.move(cx, cy)
            if action == "pan":
                page.keyboard.down("Shift")
            page.mouse.down()
            page.mouse.move(cx + 60, cy + 25, steps=4)
            page.mouse.up()
            if action == "pan":
                page.keyboard.up("Shift")
        H.wait_frame(page, before)
        time.sleep(0.3)  # the last move's frame
        views.append(page.evaluate("JSON.stringify(sdfPreview.view())"))
        assert H.image(page) != shot, action
    assert len(set(views)) == 3
    orbit = json.loads(views[0])
    assert abs(np.linalg.norm(np.subtract(orbit["eye"], orbit["target"])) - np.linalg.norm([2.2, 1.7, 2.6])) < 1e-9
    before = H.state(page)["frames"]
    page.mouse.dblclick(cx, cy)
    H.wait_frame(page, before)
    time.sleep(0.3)
    assert np.array_equal(_page_hits(page), first) and H.image(page) == shot
    assert json.loads(page.evaluate("JSON.stringify(sdfPreview.view())"))["eye"] == [2.2, 1.7, 2.6]


def test_frames_drop_pixels_while_moving_and_return_to_full_size(browser, server):
    """Without ?size: while a drag lasts, frames slower than the budget (?frame_ms=1 here) are
    drawn with fewer pixels; 250 ms after the drag, at the full size again."""
    p = browser.new_page(viewport={"width": 700, "height": 420})
    p.goto(server.url + "&frame_ms=1")
    H.wait_frame(p, 0)
    time.sleep(0.3)
    full = p.evaluate("[document.getElementById('view').width, document.getElementById('view').height]")
    box = p.locator("#view").bounding_box()
    p.mouse.move(box["x"] + 100, box["y"] + 100)
    p.mouse.down()
    sizes = []
    for i in range(4):
        before = H.state(p)["frames"]
        p.mouse.move(box["x"] + 110 + 10 * i, box["y"] + 100)
        H.wait_frame(p, before)
        sizes.append(p.evaluate("document.getElementById('view').width"))
    p.mouse.up()
    assert max(sizes) < full[0]
    p.wait_for_function(f"document.getElementById('view').width === {full[0]}", timeout=30_000)
    p.close()


def test_a_save_while_a_bound_is_asked_draws_the_new_program_with_its_own_bound(page, model):
    """A slider moved and the file saved at once: the page ends on the new program, drawn at the
    slider's value with the bound for that program and value (never the old program's bound)."""
    st = H.state(page)
    page.locator('input[type=range][data-param="radius"][data-k="0"]').evaluate(
        "el => { el.value = 0.6; el.dispatchEvent(new Event('input')); }")
    steeper = HELLO.replace("sdf ball(p) = sd_sphere(p, radius);", "sdf ball(p) = 3.0 * sd_sphere(p, radius);")
    H.write(model, steeper.replace("max(sd_sphere(p, radius), lattice)", "2.0 * max(sd_sphere(p, radius), lattice)"))
    v = st["version"] + 1
    page.wait_for_function(f"sdfPreview.drawnVersion >= {v} && sdfPreview.applied.version === {v}", timeout=60_000)
    applied = page.evaluate("sdfPreview.applied")
    assert applied["values"]["radius"] == [0.6]
    prog = loads(steeper.replace("max(sd_sphere(p, radius), lattice)", "2.0 * max(sd_sphere(p, radius), lattice)"))
    rng = np.random.default_rng(5)
    a = rng.uniform(-1, 1, (20000, 3))
    b = a + rng.normal(size=a.shape) * 1e-3
    fa, fb = (prog.evaluate(x, "shell", {"radius": 0.6}) for x in (a, b))
    assert np.max(np.abs(fa - fb) / np.linalg.norm(a - b, axis=1)) <= applied["L"]
    assert applied["L"] > 2.0 * 1.5  # twice the old bound or so: the new program's
    _set_text(page, model, HELLO)
    _slider(page, "radius", 1.0)


def test_the_websocket_survives_hostile_messages(server):
    """Malformed JSON, NaN, huge integers, unknown params, wrong sizes: each answered or ignored,
    and the next good request still gets its bound; no token, no websocket."""
    import aiohttp

    async def go():
        async with aiohttp.ClientSession() as s:
            try:
                await s.ws_connect(f"{server.base}/ws")
                raise AssertionError("a websocket without the token")
            except aiohttp.WSServerHandshakeError as exc:
                assert exc.status == 403
            async with s.ws_connect(f"{server.base}/ws?token={server.token}") as ws:
                version = None
                while version is None:
                    msg = await ws.receive_json(timeout=60)
                    version = msg.get("version") if msg["type"] == "program" else None
                params = '{"type": "params", "seq": %s, "version": ' + str(version) + ', "values": %s}'
                for bad in ("{", "[1, 2]", '"x"', params % (1, '{"radius": NaN}'), params % (2, '{"radius": ' + "9" * 400 + "}"),
                            params % (3, '{"nope": 1}'), params % (4, '{"radius": [1, 2]}'), params % (5, "[1]"),
                            '{"type": "entry", "name": 7}'):
                    await ws.send_str(bad)
                    await asyncio.sleep(0.05)
                await ws.send_str(json.dumps({"type": "params", "seq": 9, "version": version, "values": {"radius": [0.5]}}))
                replies = {}
                while 9 not in replies:
                    msg = await ws.receive_json(timeout=60)
                    if msg["type"] == "bound":
                        replies[msg["seq"]] = msg
                assert replies[9]["L"] > 0
                assert all("error" in r for k, r in replies.items() if k != 9), replies

    from concurrent.futures import ThreadPoolExecutor

    with ThreadPoolExecutor(1) as pool:  # (Playwright's sync API holds this thread's event loop)
        pool.submit(asyncio.run, go()).result()
    assert server.proc.poll() is None and "Traceback" not in server.stderr()


def test_the_browser_is_opened_without_the_token_on_its_command_line(tmp_path, monkeypatch):
    """The browser gets a file of this user's only, which redirects to the URL with the token."""
    import webbrowser

    from sdflang.preview.cli import _open_browser

    opened = []
    monkeypatch.setattr(webbrowser, "open", opened.append)
    url = "http://127.0.0.1:8765/?token=abc-DEF_123"
    _open_browser(url, tmp_path)
    (arg,) = opened
    assert arg.startswith("file://") and "abc-DEF_123" not in arg
    page = Path(arg.removeprefix("file://"))
    assert page.stat().st_mode & 0o777 == 0o600
    assert f'url={url}"' in page.read_text()
