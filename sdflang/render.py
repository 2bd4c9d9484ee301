"""`sdfc render`: sphere tracing an entry with OpenCL (backends/opencl/tracer.cl).

The host side: the camera, the options of Algorithm 1, the tiles, the statistics and the image
files. Every constant has a default documented in spec/render.md.
"""

from __future__ import annotations

import math
import sys
import time
from dataclasses import asdict, dataclass, field, replace

import numpy as np

from .diagnostics import error
from .tables import MATH_MODES, strategy_choices
from .tables import STRATEGIES as _TABLE

STRATEGIES = {name: code for name, (code, _) in _TABLE.items()}  # the kernel's code of each strategy
STRATEGY_NAMES = list(_TABLE)


def unit(v: np.ndarray, message: str) -> np.ndarray:
    """v / |v| without overflow (scaled by its largest component first); an error when v is 0."""
    v = np.asarray(v, dtype=np.float64)
    big = float(np.max(np.abs(v)))
    if not (big > 0 and math.isfinite(big)):
        raise error(message)
    v = v / big
    return v / np.linalg.norm(v)


@dataclass
class Camera:
    eye: tuple[float, float, float] = (2.2, 1.7, 2.6)
    target: tuple[float, float, float] = (0.0, 0.0, 0.0)
    up: tuple[float, float, float] = (0.0, 1.0, 0.0)
    fov: float = 40.0  # vertical, degrees

    def basis(self, aspect: float) -> np.ndarray:
        eye, target, up = (np.array(v, dtype=np.float64) for v in (self.eye, self.target, self.up))
        if not all(np.all(np.abs(v) <= 1e9) for v in (eye, target, up)):
            raise error("--camera, --up: coordinates must lie within +-1e9")
        fwd = unit(target - eye, "--camera: the eye and the target must differ")
        right = np.cross(fwd, unit(up, "--up: must not be zero"))
        if not np.linalg.norm(right) > 1e-9:
            raise error("--up: must not be parallel to the view direction")
        right /= np.linalg.norm(right)
        true_up = np.cross(right, fwd)
        cam = np.zeros(16, dtype=np.float32)
        cam[0:3], cam[3:6], cam[6:9], cam[9:12] = eye, fwd, right, true_up
        cam[12] = math.tan(math.radians(self.fov) / 2)
        cam[13] = aspect
        return cam


@dataclass
class RenderOptions:
    """Everything a render depends on besides the program and its params."""

    width: int = 256
    height: int = 256
    strategy: str = "fixed"
    every_n: int = 10
    camera: Camera = field(default_factory=Camera)
    box: tuple[float, float, float, float, float, float] = (-1.0, -1.0, -1.0, 1.0, 1.0, 1.0)
    precision: float = 1e-4   # hit when |u| < precision * t (Algorithm 1, line 19)
    t_min: float = 0.0        # the march starts at max(t_min, where the ray enters the box)
    t_max: float = 1e30       # ... and ends at min(t_max, where it leaves the box)
    max_steps: int = 1500     # n of Algorithm 1 (Table 1 traces 1500 steps)
    eps: float = 0.01         # the gradient check's central-difference step (Algorithm 1)
    delta_min: float = 0.5    # the step factor is 1 / lerp(delta_min, 1, scale): at most 2
    gain: float = 1.25        # scale = clamp(gain * |grad u|, 0, 1): a 25% margin on the local slope
    band: float | None = None  # the width of the gates' equalities (default per gate)
    gate_scale: float = 20.0  # the gates test q = p * gate_scale
    relax: float = 1.6        # bisection's over-relaxed step factor (Keinert et al.'s omega)
    reference_factor: float = 0.25  # the reference's step fraction (with 8x the steps)
    bricks: int | None = None  # local: bricks along the box's longest side (None: by a probe; 0: no map)
    packets: bool | None = None  # 16 rays per work-item in vector lanes (None: on CPU devices, fixed, reference, local, --math fast)
    cut: bool = True          # a ray entering the box inside the solid shows the cut face
    overlap_check: bool = True  # stretched steps must keep the unbounding spheres overlapping
    gradient: str = "forward"  # the gradient check: forward differences (3 evaluations) or central (the seed's, 6)
    shadows: bool = False
    ao: bool = False
    light: tuple[float, float, float] = (0.55, 0.75, 0.36)
    ambient: float = 0.18
    albedo: tuple[float, float, float] = (0.86, 0.80, 0.70)
    background: tuple[float, float, float] = (0.93, 0.95, 0.98)
    normal_eps: float | None = None  # default: 1e-3 of the box's diagonal
    tile_rows: int = 32
    math: str = "fast"        # the generated SDF's float functions (spec/abi.md, "Math modes")

    def strategy_code(self) -> int:
        s = self.strategy
        if s.startswith("every-"):
            return STRATEGIES["every-N"]
        return STRATEGIES[s]


GATE_BANDS = {"gated-fmod": 0.25, "gated-level": 0.02}
PACKET_STRATEGIES = ("fixed", "reference", "local")  # the strategies the packet tracer runs
PACKET_CHUNK = 256  # pixels of a row per work-item of the packet tracer (its 16 lanes refilled from them)
PACKET_LAUNCH = 32768  # the packet tracer's tiles: at least this many pixels per launch (PoCL's launch costs)
MAX_BRICKS = 128  # local: --bricks at most


def parse_strategy(text: str) -> tuple[str, int]:
    if text in STRATEGIES and text != "every-N":
        return text, 10
    if text.startswith("every-"):
        n = text[len("every-"):]
        if n.isdigit() and 1 <= int(n) <= 1_000_000_000:
            return text, int(n)
    raise error(f"--strategy '{text}': choose one of {strategy_choices()}")


@dataclass
class RenderResult:
    rgb: np.ndarray          # (H, W, 3) linear radiance, background where nothing was hit
    hit: np.ndarray          # (H, W) 0 miss, 1 surface, 2 cut face
    depth: np.ndarray        # (H, W) ray distance t, inf for a miss
    normal: np.ndarray       # (H, W, 3)
    evals: np.ndarray        # (H, W) field evaluations while marching (6 per gradient check added)
    grads: np.ndarray        # (H, W) gradient checks
    steps: np.ndarray        # (H, W) march steps
    stats: dict


_BUILT: dict = {}
_WARM: set = set()


def tracer_source() -> str:
    from .backends.dialects import HERE

    return "\n".join((HERE / "opencl" / name).read_text(encoding="utf-8") for name in ("tracer.cl", "packets.cl"))


def _program_source(program, entry: str, math: str = "fast") -> str:
    from .backends import Options, emit

    return emit(program, entry, Options("opencl", prefix="scene", math=math)) + "\n" + tracer_source()


def _check(opts: RenderOptions) -> None:
    """The options' ranges (located errors). The tracer computes in float32: every number must be
    one that float32 holds (positive ones at least its smallest normal number; --t-max may be inf),
    coordinates of the box and colours within +-1e9, as the camera's (`Camera.basis`)."""
    tiny, huge = float(np.finfo(np.float32).tiny), float(np.finfo(np.float32).max)
    for name in ("precision", "eps", "gain", "band", "gate_scale", "relax"):
        x = getattr(opts, name)
        if x is not None and not tiny <= x <= huge:  # NaN and inf too
            raise error(f"--{name.replace('_', '-')} {x:g}: must be a positive number that float32 holds "
                        f"({tiny:.4g} to {huge:.4g})")
    if not tiny <= opts.delta_min <= 1:
        raise error(f"--delta-min {opts.delta_min:g}: must lie in (0, 1], at least {tiny:.4g} (float32)")
    if opts.t_min > huge:
        raise error(f"--t-min {opts.t_min:g}: must be at most {huge:.4g} (float32)")
    if opts.t_max > huge and opts.t_max != math.inf:
        raise error(f"--t-max {opts.t_max:g}: must be at most {huge:.4g} (float32), or inf (no limit but the box)")
    for name, values in (("--box", opts.box), ("--color", opts.albedo), ("--background", opts.background)):
        if not all(abs(x) <= 1e9 for x in values):  # NaN too
            raise error(f"{name}: {'coordinates' if name == '--box' else 'components'} must lie within +-1e9")
    if opts.width < 1 or opts.height < 1 or opts.width * opts.height > 64 * 1024 * 1024:
        raise error(f"--size {opts.width}x{opts.height}: width and height must be at least 1, at most 64M pixels")
    if not 1 <= opts.max_steps <= 10_000_000:
        raise error("--max-steps: must be from 1 to 10000000")
    if not (math.isfinite(opts.t_min) and opts.t_min >= 0 and opts.t_max > opts.t_min):
        raise error("--t-min, --t-max: need 0 <= t_min < t_max")
    if opts.gradient not in ("central", "forward"):
        raise error(f"--gradient '{opts.gradient}': choose central or forward")
    if opts.math not in MATH_MODES:
        raise error(f"--math '{opts.math}': choose precise, fast or native")
    if not np.all(np.array(opts.box[3:], dtype=np.float32) > np.array(opts.box[:3], dtype=np.float32)):
        raise error("--box: each max must exceed its min (in float32)")
    if opts.bricks is not None and not 0 <= opts.bricks <= MAX_BRICKS:
        raise error(f"--bricks: must be from 0 to {MAX_BRICKS}")
    if opts.packets and opts.strategy not in PACKET_STRATEGIES:
        raise error(f"--packets on: the packet tracer runs {', '.join(PACKET_STRATEGIES)}, not '{opts.strategy}'")


def uses_packets(opts: RenderOptions, device) -> bool:
    """Whether this render runs the packet tracer: as asked, else on CPU devices for the
    strategies it has under --math fast, where its images are the per-ray tracer's bit for bit
    (spec/render.md, "Packets")."""
    import pyopencl as cl

    if opts.packets is not None:
        return opts.packets
    return opts.strategy in PACKET_STRATEGIES and opts.math == "fast" and bool(device.type & cl.device_type.CPU)


def _kernel(ctx, program, entry: str, opts: RenderOptions):
    """The tracer built for this entry and these options (cached per context, source and
    defines), and its cache key."""
    import pyopencl as cl

    from .backends import runners

    source = _program_source(program, entry, opts.math)
    packets = uses_packets(opts, ctx.devices[0])
    defines = [f"-DSDF_STRATEGY={opts.strategy_code()}", f"-DSDF_SHADOWS={int(opts.shadows)}",
               f"-DSDF_AO={int(opts.ao)}", f"-DSDF_CUT={int(opts.cut)}",
               f"-DSDF_OVERLAP={int(opts.overlap_check)}", f"-DSDF_FORWARD={int(opts.gradient == 'forward')}",
               f"-DSDF_PACKET={int(packets)}", f"-DSDF_CHUNK={PACKET_CHUNK}"]
    key = (id(ctx), source, tuple(defines))
    if key not in _BUILT:
        try:
            _BUILT[key] = runners.build_cl_program(ctx, source, ["-cl-std=CL1.2", *defines])
        except cl.RuntimeError as exc:  # a generated-code bug, not a user error
            raise AssertionError(f"the tracer does not build: {exc}") from None
    return cl.Kernel(_BUILT[key], "sdf_trace_packet" if packets else "sdf_trace"), key


def _constants(opts: RenderOptions, inv_l: float) -> tuple[np.ndarray, np.ndarray, float, float]:
    """The kernel's option and shading vectors, the gate band and the normals' step."""
    lo, hi = np.array(opts.box[:3]), np.array(opts.box[3:])
    diag = float(np.linalg.norm(hi - lo))
    normal_eps = opts.normal_eps if opts.normal_eps is not None else 1e-3 * diag
    band = opts.band if opts.band is not None else GATE_BANDS.get(opts.strategy, 0.0)
    factor = opts.relax if opts.strategy == "bisection" else opts.reference_factor
    opt = np.zeros(16, dtype=np.float32)
    opt[0:3], opt[3:6] = lo, hi
    opt[6:16] = [inv_l, opts.precision, opts.t_min, opts.t_max, opts.eps, opts.delta_min, opts.gain, band,
                 opts.gate_scale, factor]
    light = unit(opts.light, "--light: must be a nonzero direction")
    shade = np.zeros(16, dtype=np.float32)
    shade[0:3], shade[3], shade[4:7], shade[7] = light, opts.ambient, opts.albedo, normal_eps
    shade[8], shade[9] = 8.0, 0.02 * diag
    return opt, shade, band, normal_eps


def _progress_bar(opts: RenderOptions, progress: bool | None):
    show = sys.stderr.isatty() if progress is None else progress
    if not show:
        return None
    try:
        from tqdm import tqdm
    except ImportError:  # no progress bar without tqdm
        return None
    return tqdm(total=opts.height, unit="row", desc=f"render {opts.strategy}", leave=False, file=sys.stderr)


def _trace(ctx, queue, kernel, key, args, opts: RenderOptions, progress: bool | None):
    """Every tile of rows through the kernel: (colour, normal and depth, counts, kernel seconds,
    wall seconds). ``args`` are the kernel's arguments before the image size."""
    import pyopencl as cl

    W, H = opts.width, opts.height
    max_steps = opts.max_steps * (8 if opts.strategy == "reference" else 1)
    color = np.empty((H, W, 4), dtype=np.float32)
    nd = np.empty((H, W, 4), dtype=np.float32)
    counts = np.empty((H, W, 4), dtype=np.uint32)
    packets = kernel.function_name == "sdf_trace_packet"
    rows = max(1, min(max(opts.tile_rows, -(-PACKET_LAUNCH // W) if packets else 1), H))
    mf = cl.mem_flags
    cbuf = cl.Buffer(ctx, mf.WRITE_ONLY, 16 * W * rows)
    nbuf = cl.Buffer(ctx, mf.WRITE_ONLY, 16 * W * rows)
    kbuf = cl.Buffer(ctx, mf.WRITE_ONLY, 16 * W * rows)
    bar = _progress_bar(opts, progress)
    across = -(-W // PACKET_CHUNK) if packets else W  # work-items along a row
    # PoCL crashes in the packet kernel with work-groups of its own choosing (as in P_gridv's); one
    # work-item per group balances the chunks' unequal work over the cores best
    group = (1, 1) if packets else None

    if (key, W, rows) not in _WARM:  # PoCL compiles the kernel for its launch shape at the first launch
        kernel.set_args(*args, np.int32(W), np.int32(H), np.int32(0),
                        np.int32(1), np.int32(opts.every_n), cbuf, nbuf, kbuf)
        cl.enqueue_nd_range_kernel(queue, kernel, (across, rows), group)
        queue.finish()
        _WARM.add((key, W, rows))
    kernel_s = 0.0
    wall0 = time.perf_counter()
    for row0 in range(0, H, rows):
        n = min(rows, H - row0)
        kernel.set_args(*args, np.int32(W), np.int32(H), np.int32(row0),
                        np.int32(max_steps), np.int32(opts.every_n), cbuf, nbuf, kbuf)
        t0 = time.perf_counter()
        cl.enqueue_nd_range_kernel(queue, kernel, (across, n), group)
        queue.finish()
        kernel_s += time.perf_counter() - t0
        cl.enqueue_copy(queue, color[row0:row0 + n], cbuf)
        cl.enqueue_copy(queue, nd[row0:row0 + n], nbuf)
        cl.enqueue_copy(queue, counts[row0:row0 + n], kbuf)
        queue.finish()
        if bar is not None:
            bar.update(n)
    if bar is not None:
        bar.close()
    return color, nd, counts, kernel_s, time.perf_counter() - wall0


def render(program, entry: str | None = None, params: dict | None = None, opts: RenderOptions | None = None,
           progress: bool | None = None) -> RenderResult:
    """Trace one image; raises SdfError for bad options, BackendUnavailable without OpenCL."""
    from .backends import runners
    from .bounds import at_point

    opts = opts or RenderOptions()
    e = program.entry(entry)
    _check(opts)
    values = program.param_values(params)
    runners.one_blas_thread()  # before the analysis's SVDs: idle BLAS threads would spin on PoCL's cores
    L = at_point(program, e.name, values)  # the static analysis at exactly these values
    if not math.isfinite(L):
        raise error(f"entry '{e.name}' has no Lipschitz bound at these params, which sphere tracing needs "
                    "(sdfc check --explain says why)")
    inv_l = 1.0 / L if L > 0 else 1.0
    ctx, queue = runners.opencl_context()  # BackendUnavailable without pyopencl or a device
    opt, shade, band, normal_eps = _constants(opts, inv_l)
    cam = opts.camera.basis(opts.width / opts.height)
    struct = runners.flat_params(program, values, np.float32)
    if not program.params:
        struct = np.zeros(1, dtype=np.int32)
    args = (struct.tobytes(), cam, opt, shade)
    local = None
    if opts.strategy == "local":
        from . import render_local

        local = render_local.prepare(program, e, params, opts, ctx, queue, args)
        kernel, key = _kernel(ctx, program, e.name, opts if local.n else replace(opts, strategy="fixed"))
        bricks = local.buffers
    else:
        kernel, key = _kernel(ctx, program, e.name, opts)
        from .render_local import no_map

        bricks = no_map(ctx)
    color, nd, counts, kernel_s, wall = _trace(ctx, queue, kernel, key, (*args, *bricks), opts, progress)
    extra_s = local.seconds if local is not None else 0.0  # local: its probes and its map
    W, H = opts.width, opts.height
    hit = color[..., 3].astype(np.uint8)
    rgb = np.where(hit[..., None] > 0, color[..., :3], np.array(opts.background, dtype=np.float32))
    per_check = 3 if opts.gradient == "forward" else 6
    evals = counts[..., 0].astype(np.int64) + per_check * counts[..., 1].astype(np.int64)
    stats = {
        "sdf_evals": int(counts[..., 0].sum(dtype=np.int64)),
        "gradient_evals": int(counts[..., 1].sum(dtype=np.int64)),
        "evals_per_pixel": float(evals.mean()),
        "gradient_evals_per_pixel": float(counts[..., 1].mean()),
        "steps_mean": float(counts[..., 2].mean()),
        **(local.stats(counts) if local is not None else {}),
        "steps_max": int(counts[..., 2].max()),
        "hits": int((hit > 0).sum()),
        "misses": int((hit == 0).sum()),
        "nan_pixels": int(np.isnan(color[..., :3]).any(axis=-1).sum()),
        "kernel_ms": (kernel_s + extra_s) * 1000.0,  # local: its probes, pricing and map included
        "march_ms": kernel_s * 1000.0,  # the image's own kernel
        "wall_ms": wall * 1000.0,
        "rays_per_s": W * H / (kernel_s + extra_s) if kernel_s > 0 else None,
        "device": runners.opencl_device_name(),
        "strategy": opts.strategy,
        "packets": kernel.function_name == "sdf_trace_packet",
        "width": W,
        "height": H,
        "lipschitz": L,
        "options": _options_json(opts, band, normal_eps),
    }
    return RenderResult(rgb, hit, nd[..., 3], nd[..., :3], evals, counts[..., 1].astype(np.int64),
                        counts[..., 2].astype(np.int64), stats)


def _options_json(opts: RenderOptions, band: float, normal_eps: float) -> dict:
    d = asdict(opts)
    d["band"], d["normal_eps"] = band, normal_eps
    return d


# --- images ------------------------------------------------------------------------------------------
def srgb8(linear: np.ndarray) -> np.ndarray:
    """Linear [0, 1] radiance to 8-bit sRGB (the IEC 61966-2-1 curve)."""
    x = np.clip(np.nan_to_num(linear, nan=0.0), 0.0, 1.0)
    s = np.where(x <= 0.0031308, 12.92 * x, 1.055 * np.power(x, 1 / 2.4) - 0.055)
    return np.round(s * 255.0).astype(np.uint8)


# Inferno-like anchors for the heat map (dark: few evaluations, bright: many).
_HEAT = np.array([[0, 0, 4], [40, 11, 84], [101, 21, 110], [159, 42, 99], [212, 72, 66], [245, 125, 21],
                  [250, 193, 39], [252, 255, 164]], dtype=np.float64)


def heat_rgb(values: np.ndarray, vmax: float | None = None) -> np.ndarray:
    v = values.astype(np.float64)
    top = vmax if vmax is not None else max(float(np.percentile(v, 99.5)), 1.0)
    x = np.clip(v / top, 0.0, 1.0) * (len(_HEAT) - 1)
    i = np.minimum(np.floor(x).astype(int), len(_HEAT) - 2)
    f = (x - i)[..., None]
    return np.round(_HEAT[i] * (1 - f) + _HEAT[i + 1] * f).astype(np.uint8)


def png_bytes(rgb8: np.ndarray) -> bytes:
    import io

    try:
        from PIL import Image
    except ImportError:
        from .backends.runners import BackendUnavailable

        raise BackendUnavailable("writing PNG files needs Pillow (pip install pillow)") from None

    buf = io.BytesIO()
    Image.fromarray(rgb8, mode="RGB").save(buf, format="PNG", optimize=False)
    return buf.getvalue()


def normal_rgb(result: RenderResult, background) -> np.ndarray:
    n = np.where(result.hit[..., None] > 0, result.normal * 0.5 + 0.5, np.array(background))
    return np.round(np.clip(n, 0, 1) * 255).astype(np.uint8)


def psnr(a8: np.ndarray, b8: np.ndarray) -> float:
    mse = float(np.mean((a8.astype(np.float64) - b8.astype(np.float64)) ** 2))
    return math.inf if mse == 0 else 10.0 * math.log10(255.0**2 / mse)


def compare(result: RenderResult, reference: RenderResult) -> dict:
    """PSNR of the 8-bit images and the fractions of pixels whose hit/miss differ."""
    a, b = srgb8(result.rgb), srgb8(reference.rgb)
    ra, rb = result.hit > 0, reference.hit > 0
    return {"psnr": psnr(a, b), "hit_mismatch": float(np.mean(ra != rb)),
            "missed": float(np.mean(rb & ~ra)), "extra": float(np.mean(ra & ~rb))}
