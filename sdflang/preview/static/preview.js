// sdfc preview's page: traces the entry's generated GLSL ES 3.00 with WebGL2 (static/tracer.glsl),
// a slider per ranged param, the bound from the server for the params shown. The server's
// messages: hello, compiling, program, error, bound (sdflang/preview/server.py). window.sdfPreview
// holds the page's state, which the tests read.
"use strict";
(() => {
const Q = new URLSearchParams(location.search);
const TOKEN = Q.get("token") || "";
const withToken = path => `${path}?token=${encodeURIComponent(TOKEN)}`;
const $ = id => document.getElementById(id);
const VERTEX = `#version 300 es
void main() {
    vec2 q = vec2(float((gl_VertexID << 1) & 2), float(gl_VertexID & 2));
    gl_Position = vec4(q * 2.0 - 1.0, 0.0, 1.0);
}`;

const S = window.sdfPreview = {
  status: "connecting", version: 0, drawnVersion: 0, frames: 0, frameMs: null, L: null, entry: null,
  entries: [], error: null, errors: 0, glError: null, stats: null, values: {}, applied: null, program: null,
  hits: () => readStats().hits, view: () => view(), lastBoundSeq: 0,
};

// --- WebGL ---------------------------------------------------------------------------------------
const canvas = $("view");
const gl = canvas.getContext("webgl2", {antialias: false, preserveDrawingBuffer: true, alpha: false});
// active: the program drawn ({prog, uniforms, rows, version}), with S.applied ({values, L}) for it;
// pending: a newer program waiting for the bound at the page's values (drawn once it arrives)
let tracerSource = null, active = null, pending = null, fbo = null, statsFbo = null, colorTex = null, statsTex = null;
let fboSize = [0, 0];
const floatTargets = gl && !!gl.getExtension("EXT_color_buffer_float");

function compile(fragment) {
  const shader = (type, src) => {
    const s = gl.createShader(type);
    gl.shaderSource(s, src);
    gl.compileShader(s);
    if (!gl.getShaderParameter(s, gl.COMPILE_STATUS)) throw new Error("GLSL compile: " + gl.getShaderInfoLog(s));
    return s;
  };
  const p = gl.createProgram();
  gl.attachShader(p, shader(gl.VERTEX_SHADER, VERTEX));
  gl.attachShader(p, shader(gl.FRAGMENT_SHADER, fragment));
  gl.linkProgram(p);
  if (!gl.getProgramParameter(p, gl.LINK_STATUS)) throw new Error("GLSL link: " + gl.getProgramInfoLog(p));
  return p;
}

// While the view or a param moves, frames are drawn with fewer pixels when a full frame takes longer
// than FRAME_MS (SwiftShader on a CPU: 60 ms to 2 s at 512x384); the full resolution follows 250 ms
// after the last change (?frame_ms=N sets the budget).
const FRAME_MS = +(Q.get("frame_ms") || 40);
let fullMs = null, moving = false, idle = null, reduced = 1;
function touch(now = true) {
  moving = true;
  clearTimeout(idle);
  idle = setTimeout(() => { moving = false; redraw(); }, 250);
  if (now) redraw();
}

function size() {  // the drawing buffer: ?size=WxH, else the canvas' size on screen times the resolution
  const fixed = /^(\d+)x(\d+)$/.exec(Q.get("size") || "");
  reduced = 1;
  if (fixed) return [+fixed[1], +fixed[2]];
  const s = +$("scale").value, r = window.devicePixelRatio || 1;
  if (moving && fullMs !== null && fullMs > FRAME_MS) reduced = Math.max(Math.sqrt(FRAME_MS / fullMs), 1 / 8);
  const f = s * r * reduced;
  return [Math.max(1, Math.round(canvas.clientWidth * f)), Math.max(1, Math.round(canvas.clientHeight * f))];
}

function targets(w, h) {  // the colour and the statistics (evaluations, hit, t) of each pixel
  if (fbo && fboSize[0] === w && fboSize[1] === h) return;
  if (fbo) { gl.deleteFramebuffer(fbo); gl.deleteFramebuffer(statsFbo); gl.deleteTexture(colorTex); gl.deleteTexture(statsTex); }
  const tex = format => {
    const t = gl.createTexture();
    gl.bindTexture(gl.TEXTURE_2D, t);
    gl.texStorage2D(gl.TEXTURE_2D, 1, format, w, h);
    return t;
  };
  colorTex = tex(gl.RGBA8);
  statsTex = tex(floatTargets ? gl.RGBA32F : gl.RGBA8);
  fbo = gl.createFramebuffer();
  gl.bindFramebuffer(gl.FRAMEBUFFER, fbo);
  gl.framebufferTexture2D(gl.FRAMEBUFFER, gl.COLOR_ATTACHMENT0, gl.TEXTURE_2D, colorTex, 0);
  gl.framebufferTexture2D(gl.FRAMEBUFFER, gl.COLOR_ATTACHMENT1, gl.TEXTURE_2D, statsTex, 0);
  gl.drawBuffers([gl.COLOR_ATTACHMENT0, gl.COLOR_ATTACHMENT1]);
  // the statistics are read through a framebuffer of their own (Chromium refuses readPixels from
  // COLOR_ATTACHMENT1 of the drawing framebuffer: "Missing read attachment")
  statsFbo = gl.createFramebuffer();
  gl.bindFramebuffer(gl.FRAMEBUFFER, statsFbo);
  gl.framebufferTexture2D(gl.FRAMEBUFFER, gl.COLOR_ATTACHMENT0, gl.TEXTURE_2D, statsTex, 0);
  fboSize = [w, h];
}

function setParam(uniforms, row, flat) {
  const loc = uniforms["scene_u." + row.field];
  if (loc === undefined || loc === null) return;  // optimized away
  if (row.type === "float") gl.uniform1f(loc, flat[0]);
  else if (row.type === "vec2") gl.uniform2fv(loc, flat);
  else if (row.type === "vec3") gl.uniform3fv(loc, flat);
  else gl.uniformMatrix3fv(loc, true, flat);  // the table's rows: transposed into GL's columns
}

let drawQueued = false;
function redraw() {
  if (!drawQueued) { drawQueued = true; requestAnimationFrame(draw); }
}

function draw() {
  drawQueued = false;
  if (!active || !S.applied) return;
  const [w, h] = size();
  if (canvas.width !== w || canvas.height !== h) { canvas.width = w; canvas.height = h; }
  targets(w, h);
  const t0 = performance.now();
  const u = name => active.uniforms[name];
  gl.useProgram(active.prog);
  for (const row of active.rows) setParam(active.uniforms, row, S.applied.values[row.name]);
  const L = S.applied.L === null ? 1.0 : S.applied.L;
  const c = camera.basis(), R = S.render;
  gl.uniform1f(u("sdf_L"), L);
  gl.uniform2f(u("sdf_size"), w, h);
  for (const k of ["eye", "fwd", "right", "up"]) gl.uniform3fv(u("sdf_" + k), c[k]);
  gl.uniform1f(u("sdf_tan"), Math.tan(camera.fov * Math.PI / 360));
  gl.uniform3fv(u("sdf_box_lo"), R.box.slice(0, 3));
  gl.uniform3fv(u("sdf_box_hi"), R.box.slice(3, 6));
  gl.uniform1f(u("sdf_precision"), R.precision);
  gl.uniform1i(u("sdf_max_steps"), R.max_steps);
  gl.uniform1i(u("sdf_cut"), $("cut").checked ? 1 : 0);
  gl.uniform1i(u("sdf_mode"), $("heat").checked ? 1 : 0);
  gl.uniform1f(u("sdf_heat_top"), S.stats ? S.stats.top : 32.0);
  gl.uniform3fv(u("sdf_light"), R.light);
  gl.uniform3fv(u("sdf_albedo"), R.albedo);
  gl.uniform3fv(u("sdf_background"), R.background);
  gl.uniform1f(u("sdf_ambient"), R.ambient);
  gl.bindFramebuffer(gl.FRAMEBUFFER, fbo);
  gl.viewport(0, 0, w, h);
  gl.drawArrays(gl.TRIANGLES, 0, 3);
  gl.bindFramebuffer(gl.READ_FRAMEBUFFER, fbo);
  gl.readBuffer(gl.COLOR_ATTACHMENT0);
  gl.bindFramebuffer(gl.DRAW_FRAMEBUFFER, null);
  gl.blitFramebuffer(0, 0, w, h, 0, 0, w, h, gl.COLOR_BUFFER_BIT, gl.NEAREST);
  const px = new Uint8Array(4);
  gl.readPixels(0, 0, 1, 1, gl.RGBA, gl.UNSIGNED_BYTE, px);  // waits for the frame: its time is the frame's
  S.frameMs = performance.now() - t0;
  fullMs = S.frameMs / (reduced * reduced);  // (time goes with the pixels)
  S.frames += 1;
  S.drawnVersion = active.version;
  S.drawnL = S.applied.L;
  clearTimeout(draw.statsTimer);
  draw.statsTimer = setTimeout(updateStats, 150);
  overlay();
}

function readStats() {  // per pixel, the top row first: evaluations and hit (0 miss, 1 surface, 2 cut face)
  const [w, h] = fboSize;
  gl.bindFramebuffer(gl.READ_FRAMEBUFFER, statsFbo);
  const raw = floatTargets ? new Float32Array(4 * w * h) : new Uint8Array(4 * w * h);
  gl.readPixels(0, 0, w, h, gl.RGBA, floatTargets ? gl.FLOAT : gl.UNSIGNED_BYTE, raw);
  const evals = new Float32Array(w * h), hits = new Uint8Array(w * h);
  for (let y = 0; y < h; y++) {
    for (let x = 0; x < w; x++) {
      const i = 4 * ((h - 1 - y) * w + x), j = y * w + x;
      evals[j] = raw[i]; hits[j] = raw[i + 1];
    }
  }
  return {width: w, height: h, evals, hits: Array.from(hits)};
}

function updateStats() {
  if (!fbo || !floatTargets) return;
  const {evals, hits} = readStats();
  const sorted = Float32Array.from(evals).sort();
  const top = Math.max(sorted[Math.min(sorted.length - 1, Math.floor(0.995 * sorted.length))], 1);
  const before = S.stats && S.stats.top;
  S.stats = {evalsMean: evals.reduce((a, b) => a + b, 0) / evals.length, hitFraction: hits.filter(x => x > 0).length / hits.length, top};
  overlay();
  if ($("heat").checked && before !== top) redraw();  // the heat map's scale: sdfc render --heatmap's (99.5th percentile)
}

function overlay() {
  const parts = [];
  if (S.frameMs !== null) parts.push(`frame ${S.frameMs.toFixed(1)} ms`, `${canvas.width}x${canvas.height}`);
  if (S.stats) parts.push(`evaluations/pixel ${S.stats.evalsMean.toFixed(1)}`);
  if (S.applied) parts.push(S.applied.L === null ? "L unknown" : `L ${+S.applied.L.toPrecision(6)}`);
  $("overlay").textContent = parts.join(" · ");
  const warn = $("warning");
  warn.hidden = !(S.applied && S.applied.L === null);
  warn.textContent = "No Lipschitz bound is known at these params: traced with steps of f, which may overshoot (explain bound says why).";
}

// --- the camera: orbit, pan, zoom (sdfc render's Camera) -----------------------------------------
const vsub = (a, b) => a.map((x, i) => x - b[i]), vadd = (a, b) => a.map((x, i) => x + b[i]);
const vmul = (a, s) => a.map(x => x * s), vdot = (a, b) => a.reduce((s, x, i) => s + x * b[i], 0);
const vnorm = a => vmul(a, 1 / Math.hypot(...a));
const vcross = (a, b) => [a[1] * b[2] - a[2] * b[1], a[2] * b[0] - a[0] * b[2], a[0] * b[1] - a[1] * b[0]];
const rotate = (v, k, a) =>  // v about the unit axis k by angle a (Rodrigues)
  vadd(vadd(vmul(v, Math.cos(a)), vmul(vcross(k, v), Math.sin(a))), vmul(k, vdot(k, v) * (1 - Math.cos(a))));

const camera = {
  eye: [2.2, 1.7, 2.6], target: [0, 0, 0], up: [0, 1, 0], fov: 40, home: null,
  basis() {
    const fwd = vnorm(vsub(this.target, this.eye)), right = vnorm(vcross(fwd, this.up));
    return {eye: this.eye, fwd, right, up: vcross(right, fwd)};
  },
  orbit(dx, dy) {
    const k = vnorm(this.up);
    let v = rotate(vsub(this.eye, this.target), k, -dx * 0.008);
    const right = vnorm(vcross(vmul(v, -1), k)), elevation = Math.acos(vdot(vnorm(v), k));
    const turn = Math.min(Math.max(dy * 0.008, 0.02 - elevation), Math.PI - 0.02 - elevation);
    v = rotate(v, right, turn);
    this.eye = vadd(this.target, v);
  },
  pan(dx, dy) {
    const c = this.basis(), dist = Math.hypot(...vsub(this.eye, this.target));
    const s = 2 * dist * Math.tan(this.fov * Math.PI / 360) / Math.max(canvas.clientHeight, 1);
    const d = vadd(vmul(c.right, -dx * s), vmul(c.up, dy * s));
    this.eye = vadd(this.eye, d);
    this.target = vadd(this.target, d);
  },
  zoom(delta) {
    const v = vsub(this.eye, this.target);
    this.eye = vadd(this.target, vmul(v, Math.exp(delta * 0.0015)));
  },
  reset() { Object.assign(this, JSON.parse(JSON.stringify(this.home))); },
};

let drag = null;
canvas.addEventListener("pointerdown", e => {
  drag = {x: e.clientX, y: e.clientY, pan: e.button === 2 || e.shiftKey};
  canvas.setPointerCapture(e.pointerId);
  canvas.classList.add("dragging");
});
canvas.addEventListener("pointermove", e => {
  if (!drag) return;
  const dx = e.clientX - drag.x, dy = e.clientY - drag.y;
  drag.x = e.clientX; drag.y = e.clientY;
  if (drag.pan) camera.pan(dx, dy); else camera.orbit(dx, dy);
  touch();
});
const endDrag = () => { drag = null; canvas.classList.remove("dragging"); };
canvas.addEventListener("pointerup", endDrag);
canvas.addEventListener("pointercancel", endDrag);
canvas.addEventListener("wheel", e => { e.preventDefault(); camera.zoom(e.deltaY); touch(); }, {passive: false});
canvas.addEventListener("dblclick", () => { camera.reset(); redraw(); });
canvas.addEventListener("contextmenu", e => e.preventDefault());
window.addEventListener("resize", redraw);
for (const id of ["heat", "cut", "scale"]) $(id).addEventListener("change", redraw);
$("reset").addEventListener("click", () => { camera.reset(); redraw(); });

// --- params: a slider per ranged component, a number box for each -------------------------------
const flat = v => (Array.isArray(v) ? v.flat() : [v]);
const same = (a, b) => JSON.stringify(a) === JSON.stringify(b);

// A param keeps the page's value across a recompile where the user moved it and the new
// declaration admits it (same size, inside the range); otherwise it takes the new default.
function buildParams(rows, previous, previousRows) {
  const box = $("params");
  box.replaceChildren();
  const values = {}, oldDefaults = Object.fromEntries((previousRows || []).map(r => [r.name, flat(r.default)]));
  for (const row of rows) {
    const def = flat(row.default), lo = row.min === null ? null : flat(row.min), hi = row.max === null ? null : flat(row.max);
    const old = previous[row.name], moved = old && !same(old, oldDefaults[row.name]);
    const ok = moved && old.length === def.length &&
      old.every((x, k) => lo === null || (x >= lo[lo.length === 1 ? 0 : k] && x <= hi[hi.length === 1 ? 0 : k]));
    values[row.name] = ok ? old.slice() : def.slice();
    const set = document.createElement("fieldset");
    const legend = document.createElement("legend");
    legend.textContent = `${row.name}: ${row.type}`;
    set.append(legend);
    def.forEach((_, k) => {
      const line = document.createElement("div");
      line.className = "comp";
      const num = Object.assign(document.createElement("input"), {type: "number", value: values[row.name][k], step: "any"});
      num.dataset.param = row.name; num.dataset.k = k;
      const update = v => {
        if (!Number.isFinite(v)) return;
        values[row.name][k] = v;
        touch(false);  // drawn when its bound arrives
        requestBound();
      };
      if (lo !== null) {
        const a = lo[lo.length === 1 ? 0 : k], b = hi[hi.length === 1 ? 0 : k];
        const slider = Object.assign(document.createElement("input"),
          {type: "range", min: a, max: b, step: "any", value: values[row.name][k]});  // "any": the default stays reachable
        slider.dataset.param = row.name; slider.dataset.k = k;
        slider.addEventListener("input", () => { num.value = slider.value; update(+slider.value); });
        num.min = a; num.max = b;
        num.addEventListener("change", () => {
          const v = Math.min(Math.max(+num.value, a), b);
          num.value = v; slider.value = v; update(v);
        });
        line.append(slider, num);
      } else {
        num.addEventListener("change", () => { if (num.value.trim() !== "") update(+num.value); });
        line.append(num);
      }
      set.append(line);
    });
    if (lo === null) {
      const note = document.createElement("div");
      note.className = "note";
      note.textContent = "no declared range: any value (the bound is computed for it)";
      set.append(note);
    }
    box.append(set);
  }
  return values;
}

// the bound for the values shown: asked of the server, one request at a time, the latest values
// winning; a program and its params are drawn only with a bound computed for them
let seq = 0, inflight = null, wanted = false;
function requestBound() {
  wanted = true;
  pump();
}
function pump() {
  if (inflight !== null || !wanted || !ws || ws.readyState !== WebSocket.OPEN || !S.program) return;
  wanted = false;
  seq += 1;
  inflight = {seq, version: S.version, values: JSON.parse(JSON.stringify(S.values))};
  ws.send(JSON.stringify({type: "params", seq, version: S.version, values: inflight.values}));
}
function activate(candidate, values, L) {
  if (active && active !== candidate) gl.deleteProgram(active.prog);
  if (pending === candidate) pending = null;
  active = candidate;
  S.entry = candidate.entry;
  S.applied = {values, L, version: candidate.version};
  S.L = L;
  redraw();
}
function onBound(msg) {
  if (!inflight || msg.seq !== inflight.seq) return;  // (not the request in flight)
  const asked = inflight;
  inflight = null;
  if (msg.stale || msg.version !== asked.version || asked.version !== S.version) {
    if (asked.version !== S.version) wanted = true;  // asked of an older program: ask again
    pump();
    return;
  }
  S.lastBoundSeq = msg.seq;
  if (msg.error) {
    setStatus("params: " + msg.error, true);
  } else {
    const target = pending && pending.version === asked.version ? pending : active && active.version === asked.version ? active : null;
    if (target) activate(target, asked.values, msg.L === undefined ? null : msg.L);
  }
  pump();
}

// --- messages -------------------------------------------------------------------------------------
function setStatus(text, bad = false) {
  S.status = text;
  $("status").textContent = text;
  $("status").classList.toggle("error", bad);
}

function showDiagnostics() {
  const text = [S.error, S.glError, S.warnings].filter(Boolean).join("\n\n");
  $("diagnostics").hidden = !text;
  $("diagnostics").textContent = text;
}

function build(msg) {  // the page's GL program of a program message
  const prog = compile(msg.glsl + "\n" + tracerSource), uniforms = {};
  const n = gl.getProgramParameter(prog, gl.ACTIVE_UNIFORMS);
  for (let i = 0; i < n; i++) {
    const name = gl.getActiveUniform(prog, i).name;
    uniforms[name] = gl.getUniformLocation(prog, name);
  }
  return {prog, uniforms, rows: msg.params, version: msg.version, entry: msg.entry};
}

function onProgram(msg) {
  if (active && msg.version === active.version && !pending) return;  // (sent again on a reconnect)
  let candidate;
  try {
    candidate = build(msg);
  } catch (e) {
    S.glError = String(e.message || e);
    S.glErrorVersion = msg.version;
    showDiagnostics();
    setStatus("the generated GLSL did not compile in this browser", true);
    return;
  }
  if (pending) gl.deleteProgram(pending.prog);
  pending = candidate;
  const oldRows = S.program ? S.program.params : null;
  S.program = msg;
  S.version = msg.version;
  S.entries = msg.entries;
  S.error = null;
  S.glError = null;
  S.warnings = msg.warnings || null;
  showDiagnostics();
  const select = $("entry");
  if (!same([...select.options].map(o => o.value), msg.entries)) {
    select.replaceChildren(...msg.entries.map(name => new Option(name, name)));
  }
  select.value = msg.entry;
  if (!same(oldRows, msg.params)) S.values = buildParams(msg.params, S.values, oldRows);
  setStatus(`compiled ${msg.entry} (${msg.ms.toFixed(0)} ms)` + (msg.warnings ? "; warnings below" : ""));
  if (msg.params.every(row => same(S.values[row.name], flat(row.default)))) {
    activate(candidate, JSON.parse(JSON.stringify(S.values)), msg.bound);  // the program carries the bound at the defaults
  } else {
    requestBound();  // the old program stays until the bound at the page's values arrives
  }
}

let ws = null;
function connect() {
  const scheme = location.protocol === "https:" ? "wss:" : "ws:";
  ws = new WebSocket(`${scheme}//${location.host}${withToken("/ws")}`);
  ws.onmessage = ev => {
    const msg = JSON.parse(ev.data);
    if (msg.type === "hello") {
      $("file").textContent = msg.file;
      S.render = msg.render;
      if (!camera.home) {
        Object.assign(camera, msg.camera);
        camera.home = JSON.parse(JSON.stringify(msg.camera));
      }
    } else if (msg.type === "compiling") {
      setStatus("compiling…");
    } else if (msg.type === "program") {
      onProgram(msg);
    } else if (msg.type === "error") {
      S.error = msg.text;  // the last good image stays
      S.errors += 1;
      showDiagnostics();
      setStatus("the file does not compile: the last good program is shown", true);
    } else if (msg.type === "bound") {
      onBound(msg);
    }
  };
  ws.onclose = async () => {
    inflight = null;
    wanted = true;
    let status = 0;
    try {
      status = (await fetch(withToken("/api/state"))).status;
    } catch (e) { /* not listening */ }
    if (status === 403) {  // another server on this port: a restarted sdfc preview has a new token
      setStatus("this page's sdfc preview has stopped: open the URL that the running one printed", true);
      return;
    }
    setStatus("disconnected from sdfc preview (stopped?); retrying", true);
    setTimeout(connect, 1000);
  };
}

// --- buttons --------------------------------------------------------------------------------------
async function post(path, body) {
  const r = await fetch(withToken(path), {method: "POST", headers: {"Content-Type": "application/json"}, body: JSON.stringify(body)});
  if (!r.ok) throw new Error(`${path}: ${r.status} ${await r.text()}`);
  const out = await r.json();
  if (out.error) throw new Error(out.error);
  return out;
}
const button = (id, action) => $(id).addEventListener("click", () =>
  action().catch(e => setStatus(String(e.message || e), true)));

function view() {
  return {eye: camera.eye, target: camera.target, up: camera.up, fov: camera.fov, width: canvas.width,
          height: canvas.height, box: S.render.box, heatmap: $("heat").checked};
}

function showCopied(text) {
  const area = $("copied");
  area.hidden = false;
  area.value = text;
  area.select();
  if (navigator.clipboard) navigator.clipboard.writeText(text).catch(() => {});
}

const shellWord = s => (/^[\w.,=\/+-]+$/.test(s) ? s : `'${s.replace(/'/g, "'\\''")}'`);
const num = x => String(+x.toPrecision(9));

$("save").addEventListener("click", () => {
  canvas.toBlob(blob => {
    const a = Object.assign(document.createElement("a"), {href: URL.createObjectURL(blob), download: `${S.entry || "preview"}.png`});
    a.click();
    setTimeout(() => URL.revokeObjectURL(a.href), 1000);
  }, "image/png");
});

button("render", async () => {
  if (!S.applied || !active) return;
  setStatus("sdfc render of this view…");
  const out = await post("/api/render", {entry: S.entry, params: S.applied.values, view: view()});
  $("render-image").src = "data:image/png;base64," + out.png;
  $("render-stats").textContent = Object.entries(out.stats).map(([k, v]) => `${k} ${typeof v === "number" ? +v.toPrecision(5) : v}`).join(" · ");
  $("rendered").hidden = false;
  S.rendered = out.stats;
  setStatus("rendered with sdfc render (OpenCL)");
});
$("render-close").addEventListener("click", () => { $("rendered").hidden = true; });

button("flags", async () => {
  const out = await post("/api/patch", {params: S.values});
  const c = camera;
  const cam = [...c.eye, ...c.target, c.fov].map(num).join(",");
  const render = ["sdfc", "render", S.file || $("file").textContent, "--entry", S.entry, ...out.set.split(" ").filter(Boolean),
                  "--camera", cam, "--up", c.up.map(num).join(","), "--size", `${canvas.width}x${canvas.height}`,
                  ...(same(S.render.box, [-1, -1, -1, 1, 1, 1]) ? [] : [`--box=${S.render.box.map(num).join(",")}`]),
                  "-o", `${S.entry}.png`];
  S.copied = out.set;
  showCopied((out.set || "(every param is at its default)") + "\n\n" + render.map(shellWord).join(" "));
});

button("patch", async () => {
  const out = await post("/api/patch", {params: S.values});
  S.copied = out.patch;
  showCopied(out.patch || "(every param is at its default: nothing to patch)");
});

button("explain", async () => {
  const box = $("explanation");
  box.hidden = false;
  box.textContent = "explaining…";
  const out = await post("/api/explain", {entry: S.entry}).catch(e => { box.hidden = true; throw e; });
  box.textContent = out.text;
  S.explanation = out.text;
});

$("entry").addEventListener("change", () => {
  if (ws && ws.readyState === WebSocket.OPEN) ws.send(JSON.stringify({type: "entry", name: $("entry").value}));
});

// --- start ----------------------------------------------------------------------------------------
async function start() {
  if (!gl) { setStatus("this browser has no WebGL 2", true); return; }
  const r = await fetch(withToken("static/tracer.glsl"));
  tracerSource = await r.text();
  connect();
}
start().catch(e => setStatus(String(e.message || e), true));
})();
