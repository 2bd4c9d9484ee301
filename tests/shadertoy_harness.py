"""A Shadertoy-like page for headless Chromium: what Shadertoy does with an Image tab's code.

It prepends what Shadertoy declares (``#version 300 es``, precision, the uniforms ``iResolution``,
``iTime``, ``iTimeDelta``, ``iFrame``, ``iMouse``, ``iDate``, ``iSampleRate``, ``iChannelTime``,
``iChannelResolution`` and the samplers ``iChannel0``-``3``), appends a ``main`` that calls
``mainImage(fragColor, gl_FragCoord.xy)``, draws one frame into a WIDTH x HEIGHT canvas with WebGL 2
and reads the canvas back (``gl.readPixels``, RGBA8, what a screenshot holds) as JSON in the DOM.
Rows come back top first, as an image file's.
"""

from __future__ import annotations

import json

import numpy as np
from webgl_harness import VERTEX, run_page

PREAMBLE = """#version 300 es
precision highp float;
precision highp int;
precision mediump sampler3D;
uniform vec3 iResolution;
uniform float iTime;
uniform float iTimeDelta;
uniform float iFrameRate;
uniform int iFrame;
uniform float iChannelTime[4];
uniform vec3 iChannelResolution[4];
uniform vec4 iMouse;
uniform vec4 iDate;
uniform float iSampleRate;
uniform sampler2D iChannel0;
uniform sampler2D iChannel1;
uniform sampler2D iChannel2;
uniform sampler2D iChannel3;
"""

MAIN = """
out vec4 shadertoy_fragColor;
void main() {
    vec4 color = vec4(0.0, 0.0, 0.0, 1.0);
    mainImage(color, gl_FragCoord.xy);
    shadertoy_fragColor = vec4(color.rgb, 1.0);
}
"""

SCRIPT = r"""
(function () {
  const out = document.getElementById("result");
  const res = {ok: false};
  try {
    const job = JSON.parse(document.getElementById("job").textContent);
    const canvas = document.createElement("canvas");
    canvas.width = job.width; canvas.height = job.height;
    const gl = canvas.getContext("webgl2", {antialias: false, preserveDrawingBuffer: true});
    if (!gl) throw new Error("no WebGL 2 context");
    const shader = (type, src) => {
      const s = gl.createShader(type);
      gl.shaderSource(s, src);
      gl.compileShader(s);
      if (!gl.getShaderParameter(s, gl.COMPILE_STATUS)) throw new Error("compile: " + gl.getShaderInfoLog(s));
      return s;
    };
    const prog = gl.createProgram();
    gl.attachShader(prog, shader(gl.VERTEX_SHADER, job.vertex));
    gl.attachShader(prog, shader(gl.FRAGMENT_SHADER, job.fragment));
    gl.linkProgram(prog);
    if (!gl.getProgramParameter(prog, gl.LINK_STATUS)) throw new Error("link: " + gl.getProgramInfoLog(prog));
    gl.useProgram(prog);
    gl.uniform3f(gl.getUniformLocation(prog, "iResolution"), job.width, job.height, 1.0);
    gl.uniform1f(gl.getUniformLocation(prog, "iTime"), job.time);
    gl.uniform1i(gl.getUniformLocation(prog, "iFrame"), 0);
    gl.viewport(0, 0, job.width, job.height);
    gl.bindVertexArray(gl.createVertexArray());
    gl.drawArrays(gl.TRIANGLES, 0, 3);
    const px = new Uint8Array(4 * job.width * job.height);
    gl.readPixels(0, 0, job.width, job.height, gl.RGBA, gl.UNSIGNED_BYTE, px);
    if (gl.isContextLost()) throw new Error("the WebGL context was lost");
    const err = gl.getError();
    if (err !== gl.NO_ERROR) throw new Error("GL error " + err);
    res.pixels = Array.from(px);
    res.ok = true;
  } catch (e) {
    res.error = String(e && e.message || e);
  }
  out.textContent = JSON.stringify(res);
})();
"""


def page(image_tab: str, width: int, height: int, time: float = 0.0) -> str:
    job = {"vertex": VERTEX, "fragment": PREAMBLE + image_tab + MAIN, "width": width, "height": height,
           "time": time}
    data = json.dumps(job).replace("</", "<\\/")
    return ('<!DOCTYPE html>\n<html><head><meta charset="utf-8"><title>shadertoy</title></head><body>\n'
            '<pre id="result">not run</pre>\n'
            f'<script type="application/json" id="job">{data}</script>\n'
            f"<script>{SCRIPT}</script>\n</body></html>\n")


def run(image_tab: str, width: int, height: int, time: float = 0.0, timeout: float = 120.0) -> np.ndarray:
    """The frame as an (height, width, 3) uint8 image, top row first."""
    res, _ = run_page(page(image_tab, width, height, time), timeout=timeout)
    if not res.get("ok"):
        raise AssertionError(f"the Shadertoy page failed: {res.get('error')}")
    px = np.array(res["pixels"], dtype=np.uint8).reshape(height, width, 4)
    return px[::-1, :, :3]
