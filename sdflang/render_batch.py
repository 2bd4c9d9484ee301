"""Many renders of one entry at different params: the candidates of a fit to an image.

One kernel (built once, where `render` emits and looks up the program at every call), one set of
device buffers, and a pipeline: each candidate's bound (the static analysis at its params,
`bounds.at_point`, on the host) is computed while the device traces the candidate before it, the
queue being flushed after each launch; a candidate's image is read back by a non-blocking copy
and shaded once the next one is queued. The images are `render`'s bit for bit (the same kernel,
arguments and shading), which tests/test_render_batch.py checks.
"""

from __future__ import annotations

import math

import numpy as np

from .diagnostics import SdfError


def render_many(program, entry: str | None, params_list, opts, overlap: bool = True) -> list[np.ndarray | None]:
    """The linear RGB image, (H, W, 3) float32, of the entry at each params dict (as
    ``render(...).rgb``), None where ``render`` would fail at those params (no finite bound there).
    Bad options raise SdfError, as ``render`` does; without OpenCL, BackendUnavailable.
    ``overlap=False`` finishes the queue after each candidate (bench/renders.py measures both)."""
    from . import render as R

    R._check(opts)
    if opts.strategy == "local":  # its brick map is per params: one render each
        return [_one(program, entry, p, opts) for p in params_list]
    import pyopencl as cl

    from .backends import runners
    from .bounds import at_point
    from .render_local import no_map

    e = program.entry(entry)
    runners.one_blas_thread()
    ctx, queue = runners.opencl_context()
    kernel, _ = R._kernel(ctx, program, e.name, opts)
    W, H = opts.width, opts.height
    packets = kernel.function_name == "sdf_trace_packet"
    rows = max(1, min(max(opts.tile_rows, -(-R.PACKET_LAUNCH // W) if packets else 1), H))
    across = -(-W // R.PACKET_CHUNK) if packets else W
    group = (1, 1) if packets else None
    cam = opts.camera.basis(W / H)
    bricks = no_map(ctx)
    bufs = [cl.Buffer(ctx, cl.mem_flags.WRITE_ONLY, 16 * W * rows) for _ in range(3)]
    background = np.array(opts.background, dtype=np.float32)
    max_steps = opts.max_steps * (8 if opts.strategy == "reference" else 1)
    out: list[np.ndarray | None] = []
    queued = None  # (index, colour array, copy events) of the candidate in flight

    def shade(item) -> None:
        i, color, events = item
        cl.wait_for_events(events)
        hit = color[..., 3].astype(np.uint8)
        out[i] = np.where(hit[..., None] > 0, color[..., :3], background)

    for params in params_list:
        out.append(None)
        try:
            values = program.param_values(params)
            L = at_point(program, e.name, values)
        except SdfError:
            continue
        if not math.isfinite(L):
            continue
        opt, shading, _, _ = R._constants(opts, 1.0 / L if L > 0 else 1.0)
        struct = runners.flat_params(program, values, np.float32) if program.params else np.zeros(1, np.int32)
        color = np.empty((H, W, 4), dtype=np.float32)
        events = []
        for row0 in range(0, H, rows):
            n = min(rows, H - row0)
            kernel.set_args(struct.tobytes(), cam, opt, shading, *bricks, np.int32(W), np.int32(H), np.int32(row0),
                            np.int32(max_steps), np.int32(opts.every_n), *bufs)
            cl.enqueue_nd_range_kernel(queue, kernel, (across, n), group)
            events.append(cl.enqueue_copy(queue, color[row0:row0 + n], bufs[0], is_blocking=False))
        queue.flush() if overlap else queue.finish()
        if queued is not None:
            shade(queued)
        queued = (len(out) - 1, color, events)
    if queued is not None:
        shade(queued)
    return out


def _one(program, entry, params, opts):
    from . import render as R

    try:
        return R.render(program, entry, params, opts, progress=False).rgb
    except SdfError:
        return None
