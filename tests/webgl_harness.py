"""Run generated GLSL ES 3.00 in headless Chromium's WebGL 2 (SwiftShader by default) and read the
values back: the harness of tests/test_webgl.py, also a command-line tool for timing
(``python tests/webgl_harness.py examples/dataset/*.sdf``).

The page compiles the entry's ``--glsl-version 300es`` output with a fragment shader that writes,
for pixel i of a 1-row RGBA32F render target, ``P_normalized(points[i], params)`` and
``P_eval(points[i], params)`` (their ratio is the shader's ``P_lipschitz(params)``: SwiftShader inlines
every call, so calling ``P_lipschitz`` as well would compile the bound twice); it runs it at several param sets
(uniforms only, one program), reads the pixels back with ``gl.readPixels`` and writes them, with
the renderer's name and the times of each step, as JSON into the DOM, which ``chromium
--dump-dom`` prints. The inline script runs before the load event, so nothing waits on timers.
"""

from __future__ import annotations

import json
import os
import re
import shutil
import signal
import subprocess
import sys
import tempfile
import time
from pathlib import Path

CHROMIUM_NAMES = ("chromium", "chromium-browser", "google-chrome", "google-chrome-stable")
FLAGS = ("--headless=new", "--use-angle=swiftshader", "--enable-unsafe-swiftshader", "--no-sandbox",
         "--disable-extensions", "--no-first-run", "--no-default-browser-check", "--mute-audio",
         "--disable-background-networking", "--disable-component-update", "--disable-sync")


def chromium() -> str | None:
    """The Chromium binary ($SDFLANG_CHROMIUM, else the first of CHROMIUM_NAMES on PATH)."""
    exe = os.environ.get("SDFLANG_CHROMIUM")
    if exe:
        return exe
    for name in CHROMIUM_NAMES:
        path = shutil.which(name)
        if path:
            return path
    return None


VERTEX = """#version 300 es
void main() {
    // one triangle over the whole viewport
    vec2 q = vec2(float((gl_VertexID << 1) & 2), float(gl_VertexID & 2));
    gl_Position = vec4(q * 2.0 - 1.0, 0.0, 1.0);
}
"""

FRAGMENT_MAIN = """
uniform vec3 sdf_test_points[{n}];
layout(location = 0) out vec4 sdf_test_color;
void main() {{
    vec3 p = sdf_test_points[int(gl_FragCoord.x)];
    // P_lipschitz is read back as eval / normalized: a second call of it would be compiled again
    sdf_test_color = vec4({normalized}(p, {u}), {eval}(p, {u}), 0.0, 1.0);
}}
"""

SCRIPT = r"""
(function () {
  const out = document.getElementById("result");
  const res = {ok: false, times: {}};
  const now = () => performance.now();
  try {
    const job = JSON.parse(document.getElementById("job").textContent);
    const n = job.points.length;
    const canvas = document.createElement("canvas");
    canvas.width = n; canvas.height = 1;
    const gl = canvas.getContext("webgl2", {antialias: false, preserveDrawingBuffer: true});
    if (!gl) throw new Error("no WebGL 2 context");
    const info = gl.getExtension("WEBGL_debug_renderer_info");
    res.renderer = gl.getParameter(info ? info.UNMASKED_RENDERER_WEBGL : gl.RENDERER);
    if (!gl.getExtension("EXT_color_buffer_float")) throw new Error("no EXT_color_buffer_float");
    let t = now();
    const shader = (type, src) => {
      const s = gl.createShader(type);
      gl.shaderSource(s, src);
      gl.compileShader(s);
      if (!gl.getShaderParameter(s, gl.COMPILE_STATUS)) throw new Error("compile: " + gl.getShaderInfoLog(s));
      return s;
    };
    const vs = shader(gl.VERTEX_SHADER, job.vertex);
    const fs = shader(gl.FRAGMENT_SHADER, job.fragment);
    res.times.compile = now() - t; t = now();
    const prog = gl.createProgram();
    gl.attachShader(prog, vs); gl.attachShader(prog, fs);
    gl.linkProgram(prog);
    if (!gl.getProgramParameter(prog, gl.LINK_STATUS)) throw new Error("link: " + gl.getProgramInfoLog(prog));
    res.times.link = now() - t; t = now();
    const tex = gl.createTexture();
    gl.bindTexture(gl.TEXTURE_2D, tex);
    gl.texStorage2D(gl.TEXTURE_2D, 1, gl.RGBA32F, n, 1);
    const fb = gl.createFramebuffer();
    gl.bindFramebuffer(gl.FRAMEBUFFER, fb);
    gl.framebufferTexture2D(gl.FRAMEBUFFER, gl.COLOR_ATTACHMENT0, gl.TEXTURE_2D, tex, 0);
    if (gl.checkFramebufferStatus(gl.FRAMEBUFFER) !== gl.FRAMEBUFFER_COMPLETE) throw new Error("framebuffer incomplete");
    gl.viewport(0, 0, n, 1);
    gl.useProgram(prog);
    gl.uniform3fv(gl.getUniformLocation(prog, "sdf_test_points"), new Float32Array(job.points.flat()));
    gl.bindVertexArray(gl.createVertexArray());
    res.values = [];
    res.times.runs = [];
    for (const set of job.param_sets) {
      t = now();
      for (const [name, kind, v] of set) {
        const loc = gl.getUniformLocation(prog, name);  // null (a no-op) where optimized away
        if (kind === 1) gl.uniform1f(loc, v[0]);
        else if (kind === 2) gl.uniform2fv(loc, v);
        else if (kind === 3) gl.uniform3fv(loc, v);
        else gl.uniformMatrix3fv(loc, false, v);  // column-major
      }
      gl.drawArrays(gl.TRIANGLES, 0, 3);
      const px = new Float32Array(4 * n);
      gl.readPixels(0, 0, n, 1, gl.RGBA, gl.FLOAT, px);
      if (gl.isContextLost()) throw new Error("the WebGL context was lost (Chromium's GPU process died?)");
      const err = gl.getError();
      if (err !== gl.NO_ERROR) throw new Error("GL error " + err);
      // JSON has no infinities or NaN: strings for those
      res.values.push(Array.from(px, x => Number.isFinite(x) ? x : String(x)));
      res.times.runs.push(now() - t);
    }
    res.ok = true;
  } catch (e) {
    res.error = String(e && e.message || e);
  }
  out.textContent = JSON.stringify(res);
})();
"""


def page(fragment: str, points, param_sets) -> str:
    """The page: the job (shaders, points, uniform values) as JSON, and the script."""
    job = {"vertex": VERTEX, "fragment": fragment, "points": [[float(c) for c in p] for p in points],
           "param_sets": param_sets}
    data = json.dumps(job).replace("</", "<\\/")
    return ('<!DOCTYPE html>\n<html><head><meta charset="utf-8"><title>sdflang webgl</title></head><body>\n'
            '<pre id="result">not run</pre>\n'
            f'<script type="application/json" id="job">{data}</script>\n'
            f"<script>{SCRIPT}</script>\n</body></html>\n")


def run_page(html: str, timeout: float = 60.0, exe: str | None = None) -> tuple[dict, float]:
    """Load the page in headless Chromium; the script's JSON result and the wall time (s).
    Raises TimeoutError (after killing the browser's process group) past ``timeout``."""
    with tempfile.TemporaryDirectory(prefix="sdflang-webgl-") as tmp:
        path = Path(tmp) / "page.html"
        path.write_text(html, encoding="utf-8")
        return run_url(path.as_uri(), timeout, exe)


def run_url(url: str, timeout: float = 60.0, exe: str | None = None, wait_ms: int | None = None) -> tuple[dict, float]:
    """run_page for a page at a URL; wait_ms: Chromium's virtual time budget, which lets a page's
    fetches and promises finish before the DOM is printed."""
    exe = exe or chromium()
    with tempfile.TemporaryDirectory(prefix="sdflang-webgl-") as tmp:
        budget = [f"--virtual-time-budget={wait_ms}"] if wait_ms else []
        cmd = [exe, *FLAGS, *budget, f"--user-data-dir={tmp}/profile", "--dump-dom", url]
        t0 = time.monotonic()
        proc = subprocess.Popen(cmd, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
                                start_new_session=True)
        try:
            stdout, stderr = proc.communicate(timeout=timeout)
        except subprocess.TimeoutExpired:
            os.killpg(proc.pid, signal.SIGKILL)
            proc.communicate()
            raise TimeoutError(f"chromium did not finish the page in {timeout:.0f} s") from None
        wall = time.monotonic() - t0
    m = re.search(r'<pre id="result">(.*?)</pre>', stdout, re.S)
    if m is None:
        raise RuntimeError(f"chromium printed no result (exit {proc.returncode}):\n{stdout[-2000:]}\n{stderr[-4000:]}")
    text = m.group(1).replace("&quot;", '"').replace("&lt;", "<").replace("&gt;", ">").replace("&amp;", "&")
    try:
        return json.loads(text), wall
    except json.JSONDecodeError:
        raise RuntimeError(f"the page did not finish: {text[:500]!r}\n{stderr[-4000:]}") from None


# WebGPU in headless Chromium: Dawn on SwiftShader's Vulkan, WGSL compiled by Tint
WEBGPU_FLAGS = ("--enable-unsafe-webgpu", "--enable-features=Vulkan", "--use-vulkan=swiftshader",
                "--disable-vulkan-surface")


def run_posting_page(html: str, timeout: float = 120.0, extra: tuple[str, ...] = (), exe: str | None = None) -> dict:
    """Serve the page from a local HTTP server and wait until it POSTs its JSON result to /result
    (for pages whose work outlives --dump-dom's virtual time, like WebGPU's asynchronous shader
    compiles); the browser is killed then, or after ``timeout`` (TimeoutError)."""
    import http.server
    import threading

    got: dict = {}
    done = threading.Event()

    class Handler(http.server.BaseHTTPRequestHandler):
        def do_GET(self):  # noqa: N802 - the http.server API
            body = html.encode("utf-8")
            self.send_response(200)
            self.send_header("Content-Type", "text/html; charset=utf-8")
            self.send_header("Content-Length", str(len(body)))
            self.end_headers()
            self.wfile.write(body)

        def do_POST(self):  # noqa: N802
            got["result"] = json.loads(self.rfile.read(int(self.headers["Content-Length"])))
            self.send_response(204)
            self.end_headers()
            done.set()

        def log_message(self, *args):
            pass

    server = http.server.ThreadingHTTPServer(("127.0.0.1", 0), Handler)
    threading.Thread(target=server.serve_forever, daemon=True).start()
    exe = exe or chromium()
    with tempfile.TemporaryDirectory(prefix="sdflang-webgpu-") as tmp:
        url = f"http://127.0.0.1:{server.server_address[1]}/page.html"
        proc = subprocess.Popen([exe, *FLAGS, *extra, f"--user-data-dir={tmp}/profile", url],
                                stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL, start_new_session=True)
        try:
            finished = done.wait(timeout)
        finally:
            os.killpg(proc.pid, signal.SIGKILL)
            proc.wait()
            server.shutdown()
    if not finished:
        raise TimeoutError(f"the page posted no result in {timeout:.0f} s")
    return got["result"]


def webgl_job(program, entry: str | None, param_values: list[dict], points, source: str | None = None):
    """The fragment shader and the uniform values of an entry's GLSL ES 3.00 output."""
    from sdflang.backends import Options, emit
    from sdflang.backends.emitter import default_prefix, param_layout, symbol
    from sdflang.types import Type

    e = program.entry(entry)
    prefix = default_prefix(e.name)
    if source is None:
        source = emit(program, e.name, Options("glsl", glsl_version="300es"))
    u = symbol(prefix, "u")
    fragment = source + FRAGMENT_MAIN.format(n=len(points), u=u, normalized=symbol(prefix, "normalized"),
                                             eval=symbol(prefix, "eval"))
    sets = []
    for values in param_values:
        flat = program.param_values(values)
        s = []
        for field, info in param_layout(program):
            v = [float(x) for x in flat[info.name]]
            if info.type is Type.MAT3:
                s.append([f"{u}.{field}", 9, [v[r * 3 + c] for c in range(3) for r in range(3)]])
            else:
                s.append([f"{u}.{field}", len(v), v])
        sets.append(s)
    return fragment, sets


def decode(row) -> list[float]:
    """One render's pixels as floats (the page writes infinities and NaN as strings, which JSON lacks)."""
    return [float(x) for x in row]


def main(argv: list[str]) -> int:
    """Time each file's GLSL ES output in Chromium (at the defaults): prints compile, link and draw times."""
    import numpy as np

    import sdflang

    exe = chromium()
    if exe is None:
        print("chromium not found", file=sys.stderr)
        return 1
    timeout = float(os.environ.get("SDFLANG_WEBGL_TIMEOUT", "600"))
    pts = np.random.default_rng(0).uniform(-1.5, 1.5, (4, 3))
    for path in argv:
        prog = sdflang.load(path)
        frag, sets = webgl_job(prog, None, [None], pts)
        try:
            res, wall = run_page(page(frag, pts, sets), timeout=timeout, exe=exe)
        except TimeoutError as exc:
            print(f"{path}: {exc}", flush=True)
            continue
        times = res.get("times", {})
        print(f"{path}: wall {wall:.1f} s, compile {times.get('compile', 0) / 1e3:.2f} s, link "
              f"{times.get('link', 0) / 1e3:.2f} s, draws {[round(x / 1e3, 2) for x in times.get('runs', [])]} s, "
              f"{res.get('renderer')}, {'ok' if res.get('ok') else res.get('error')}", flush=True)
    return 0


if __name__ == "__main__":
    sys.path.insert(0, str(Path(__file__).resolve().parent.parent))
    raise SystemExit(main(sys.argv[1:]))
