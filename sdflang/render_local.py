"""The host side of `--strategy local` (spec/render.md, "local"): the brick map of box bounds that
tracer.cl's `sdf_march_local` walks, and the probes that decide whether a render gets one.

Without `--bricks`, a render first traces one ray per PROBE x PROBE pixels with `fixed`. Where those
rays take fewer than LOCAL_MIN_EVALS evaluations, `local` traces as `fixed`. Otherwise the map is
priced: the kernel `sdf_bricks` times a sparse sample of 4^3 bricks for each candidate count in
CANDIDATES, and the first whose whole map costs at most BUDGET of fixed's estimated time (the
probe's, scaled to the image) is built. The probe's rays are then traced through it; where that is
not faster than `fixed` on the same rays (KEEP), the map is left unused and `local` traces as
`fixed`. Every kernel second spent deciding counts in the render's kernel time.
"""

from __future__ import annotations

import time
from dataclasses import dataclass, field, replace

import numpy as np

from .diagnostics import error

LOCAL_BRICKS = 32  # bricks along the box's longest side, the default of brick_map
CANDIDATES = (32, 24, 16)  # the maps a probe prices, finest first
LOCAL_MIN_EVALS = 48.0  # fixed's evaluations per probe ray below which no map is priced (a ray crosses 32-55 bricks of 32)
PROBE = 8  # the probes trace one ray per PROBE x PROBE pixels
BUDGET = 0.25  # a map may cost this share of fixed's estimated kernel time
KEEP = 0.95  # the map is used where the probe's rays take at most this share of fixed's time through it
SAMPLE = 8  # the pricing sample: SAMPLE^3 bricks spread over the box (fewer: the launch's own cost, about 1 ms on PoCL, counts)
_NO_MAP: dict = {}


def box_bound_or_error(program, e) -> None:
    """A located error where the entry has no box bound (an op without a box rule)."""
    from .backends.box_walk import Unsupported, check

    try:
        check(program.graph, e.root)
    except Unsupported as exc:
        raise error(f"--strategy local: entry '{e.name}' has no box bound ({exc.args[1]} has no box rule: "
                    "spec/abi.md, \"The box bound\"); use another strategy") from None


def brick_grid(box, n: int) -> tuple[np.ndarray, np.ndarray]:
    """Counts per axis (int4) and brick edges with the widening (float4): ``n`` bricks along the
    box's longest side, as many along the others as keep them about cubic."""
    lo, hi = np.array(box[:3]), np.array(box[3:])
    side = float(np.max(hi - lo)) / n
    dims = np.maximum(np.ceil((hi - lo) / side - 1e-9), 1).astype(np.int32)
    size = ((hi - lo) / dims).astype(np.float32)
    return np.array([*dims, 0], dtype=np.int32), np.array([*size, 1e-3 * float(size.min())], dtype=np.float32)


def no_map(ctx) -> tuple:
    """The kernel arguments of an unused map (one brick), for the other strategies."""
    import pyopencl as cl

    if id(ctx) not in _NO_MAP:
        one = np.zeros(4, dtype=np.float32)
        buf = cl.Buffer(ctx, cl.mem_flags.READ_ONLY | cl.mem_flags.COPY_HOST_PTR, hostbuf=one)
        _NO_MAP[id(ctx)] = (buf, np.array([1, 1, 1, 0], np.int32), np.ones(4, np.float32))
    return _NO_MAP[id(ctx)]


def _launch(queue, kernel, shape, warm_key, warm: set) -> float:
    """One timed launch (after a first, untimed one per launch shape: PoCL compiles for it)."""
    import pyopencl as cl

    if (warm_key, shape) not in warm:
        cl.enqueue_nd_range_kernel(queue, kernel, shape, None)
        queue.finish()
        warm.add((warm_key, shape))
    t0 = time.perf_counter()
    cl.enqueue_nd_range_kernel(queue, kernel, shape, None)
    queue.finish()
    return time.perf_counter() - t0


def build_map(ctx, queue, clprog, key, args, box, n: int, warm: set):
    """The map of ``n`` bricks a side: (buffer, dims, size), the host copy (rows fmin, fmax, Lmax, 0,
    x fastest) and the kernel's seconds."""
    import pyopencl as cl

    dims, size = brick_grid(box, n)
    count = int(np.prod(dims[:3]))
    buf = cl.Buffer(ctx, cl.mem_flags.READ_WRITE, 16 * count)
    kernel = cl.Kernel(clprog, "sdf_bricks")
    kernel.set_args(args[0], args[2], np.array([1, 1, 1, 0], np.int32), size, buf)
    seconds = _launch(queue, kernel, tuple(int(d) for d in dims[:3]), key, warm)
    host = np.empty((count, 4), dtype=np.float32)
    cl.enqueue_copy(queue, host, buf)
    queue.finish()
    return (buf, dims, size), host, seconds


def price(ctx, queue, clprog, key, args, box, n: int, warm: set) -> float:
    """Seconds per brick of the map of ``n`` bricks a side, from SAMPLE^3 of its bricks spread
    evenly over the box."""
    import pyopencl as cl

    dims, size = brick_grid(box, n)
    step = np.array([*np.maximum(dims[:3] // SAMPLE, 1), 0], np.int32)
    buf = cl.Buffer(ctx, cl.mem_flags.WRITE_ONLY, 16 * SAMPLE**3)
    kernel = cl.Kernel(clprog, "sdf_bricks")
    kernel.set_args(args[0], args[2], step, size, buf)
    return _launch(queue, kernel, (SAMPLE,) * 3, key, warm) / SAMPLE**3


@dataclass
class LocalPlan:
    """What `local` traces with: ``n`` bricks a side (0: as fixed), the kernel's map arguments, and
    the kernel seconds spent on probes, pricing and the map."""

    n: int
    buffers: tuple
    count: int = 0
    map_seconds: float = 0.0
    seconds: float = 0.0
    probe: dict = field(default_factory=dict)

    def stats(self, counts: np.ndarray) -> dict:
        return {"bricks": self.count, "bricks_per_side": self.n, "bricks_ms": self.map_seconds * 1000.0,
                "bricks_skipped_per_pixel": float(counts[..., 3].mean()), **self.probe}


def prepare(program, e, params, opts, ctx, queue, args) -> LocalPlan:
    """The plan of one `local` render: ``opts.bricks`` if given, else the probes' choice (above)."""
    from . import render as R

    box_bound_or_error(program, e)
    _, key = R._kernel(ctx, program, e.name, opts)
    clprog = R._BUILT[key]
    n, seconds, probe = opts.bricks, 0.0, {}
    small = replace(opts, strategy="fixed", width=max(1, opts.width // PROBE), height=max(1, opts.height // PROBE))
    fixed_probe = None
    if n is None:
        fixed_probe = R.render(program, e.name, params, small, progress=False)
        fixed_s = fixed_probe.stats["kernel_ms"] / 1000.0
        seconds += fixed_s
        estimate = fixed_s * (opts.width * opts.height) / (small.width * small.height)
        probe = {"probe_ms": fixed_probe.stats["kernel_ms"], "probe_evals_per_pixel": fixed_probe.stats["evals_per_pixel"],
                 "probe_local_ms": None, "priced_us": {}}
        n = 0
        if fixed_probe.stats["evals_per_pixel"] >= LOCAL_MIN_EVALS:
            for cand in CANDIDATES:
                per_brick = price(ctx, queue, clprog, key, args, opts.box, cand, R._WARM)
                seconds += per_brick * SAMPLE**3
                probe["priced_us"][str(cand)] = per_brick * 1e6
                if int(np.prod(brick_grid(opts.box, cand)[0][:3])) * per_brick <= BUDGET * estimate:
                    n = cand
                    break
    else:
        probe = {"probe_ms": None, "probe_evals_per_pixel": None, "probe_local_ms": None, "priced_us": {}}
    if not n:
        return LocalPlan(0, no_map(ctx), seconds=seconds, probe=probe)
    buffers, host, map_s = build_map(ctx, queue, clprog, key, args, opts.box, n, R._WARM)
    seconds += map_s
    if fixed_probe is not None:  # the probe's rays through the map: is it faster than fixed there?
        kernel, lkey = R._kernel(ctx, program, e.name, opts)
        local_s = R._trace(ctx, queue, kernel, lkey, (*args, *buffers), replace(small, strategy="local"), False)[3]
        seconds += local_s
        probe["probe_local_ms"] = local_s * 1000.0
        if local_s > KEEP * fixed_probe.stats["kernel_ms"] / 1000.0:
            return LocalPlan(0, no_map(ctx), len(host), map_s, seconds, probe)
    return LocalPlan(n, buffers, len(host), map_s, seconds, probe)


def brick_map(program, entry: str | None = None, params: dict | None = None, opts=None,
              n: int = LOCAL_BRICKS) -> tuple[np.ndarray, np.ndarray]:
    """The brick map of ``n`` bricks along ``opts.box``'s longest side as the tracer gets it: rows
    (fmin, fmax, Lmax, 0), x fastest, and each brick's box (lo, hi) widened as the kernel widens it;
    for tests and tools."""
    from . import render as R
    from .backends import runners

    opts = replace(opts or R.RenderOptions(), strategy="local")
    e = program.entry(entry)
    R._check(opts)
    box_bound_or_error(program, e)
    ctx, queue = runners.opencl_context()
    _, key = R._kernel(ctx, program, e.name, opts)
    opt, shade, _, _ = R._constants(opts, 1.0)
    struct = runners.flat_params(program, program.param_values(params), np.float32)
    if not program.params:
        struct = np.zeros(1, dtype=np.int32)
    (_, dims, size), host, _ = build_map(ctx, queue, R._BUILT[key], key, (struct.tobytes(), None, opt, shade),
                                         opts.box, n, R._WARM)
    c = np.stack(np.meshgrid(*[np.arange(d) for d in dims[:3]], indexing="ij"), -1).transpose(2, 1, 0, 3).reshape(-1, 3)
    lo = np.float32(opts.box[:3]) + size[:3] * c.astype(np.float32) - size[3]
    hi = np.float32(opts.box[:3]) + size[:3] * (c + 1).astype(np.float32) + size[3]
    return host, np.concatenate([lo, hi], axis=1)
