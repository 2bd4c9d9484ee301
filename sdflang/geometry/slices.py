"""Slice stacks for printers: 8-bit PNGs of the occupancy (255 where f <= 0) at the centres of
layers of height H, pixels of edge P at their centres, and a slices.json that says so
(spec/geometry.md, "Slice stacks").

Layer k samples z = z0 + H (k + 1/2), each in one grid call whose z is that value rounded once to
float32, so a layer's pixels do not depend on how layers are grouped into blocks. Blocks of
layers run through ``executor.run_blocks`` and come back as PNG bytes (encoded where they were
sampled); the stack is written into a temp directory beside DIR and renamed into place when
complete, so an error or Ctrl-C leaves no partial stack.
"""

from __future__ import annotations

import io
import json
import math
import os
import shutil
import tempfile
import time
from collections.abc import Callable
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from ..diagnostics import error
from . import executor
from .lattice import MAX_SAMPLES, step_count
from .options import Job
from .volume import SLAB_BYTES, UNITS, check_space, check_unit

MANIFEST = "slices.json"
INCH = 0.0254


@dataclass(frozen=True)
class Stack:
    """Layers of height ``layer`` and square pixels of edge ``pixel`` over ``box``."""

    box: tuple
    layer: float
    pixel: float
    width: int
    height: int
    count: int

    @property
    def first(self) -> tuple[float, float]:
        """The x, y of the centre of pixel column 0 and of the lowest row."""
        return self.box[0] + self.pixel / 2, self.box[1] + self.pixel / 2

    def z(self, k: int) -> float:
        return self.box[2] + self.layer * (k + 0.5)

    @property
    def digits(self) -> int:
        return max(5, len(str(self.count - 1)))

    def name(self, k: int) -> str:
        return f"layer_{k:0{self.digits}d}.png"


def make_stack(box, layer: float, pixel: float) -> Stack:
    sizes = [box[a + 3] - box[a] for a in range(3)]
    for value, option in ((layer, "--layer"), (pixel, "--pixel")):
        if not (math.isfinite(value) and value > 0):
            raise error(f"{option} {value:g}: must be a positive number")
    if layer > sizes[2]:
        raise error(f"--layer {layer:g} is larger than the box's height ({sizes[2]:g})")
    if pixel > max(sizes[0], sizes[1]):
        raise error(f"--pixel {pixel:g} is larger than the box (longest side in x and y {max(sizes[:2]):g})")
    width, height = (step_count(s, pixel, MAX_SAMPLES, f"--pixel {pixel:g} gives {{}} pixels along a side")
                     for s in sizes[:2])
    count = step_count(sizes[2], layer, MAX_SAMPLES, f"--layer {layer:g} gives {{}} layers")
    # the pixels and layers are float32 coordinates (Sampler.grid_at): a step below their spacing repeats them
    reach = max(abs(x) for x in box)
    spacing = float(np.spacing(np.float32(reach)))
    for value, option in ((layer, "--layer"), (pixel, "--pixel")):
        if value < spacing:
            raise error(f"{option} {value:g} is below the float32 spacing at the box's coordinates ({spacing:g} for "
                        f"coordinates up to {reach:g}): the samples would repeat; give a larger {option[2:]} or a box "
                        "nearer the origin")
    return Stack(tuple(box), float(layer), float(pixel), width, height, count)


def layer_image(sampler, stack: Stack, k: int) -> np.ndarray:
    """Layer k as an (height, width) uint8 image: 255 where f <= 0; row 0 is the highest y (the
    layer seen from above, x to the right)."""
    x, y = stack.first
    v = sampler.grid_at((x, y, stack.z(k)), (stack.pixel, stack.pixel, stack.layer), (stack.width, stack.height, 1))
    return np.where(v[0] <= 0, 255, 0).astype(np.uint8)[::-1]


def png(image: np.ndarray, dpi: float | None) -> bytes:
    from PIL import Image

    buf = io.BytesIO()
    Image.fromarray(image).save(buf, "PNG", **({"dpi": (dpi, dpi)} if dpi else {}))
    return buf.getvalue()


def _slice_block(sampler, block) -> list[bytes]:
    """The PNG bytes of layers k0..k1-1, the layers sampled side by side on the sampler's threads."""
    stack, k0, k1, dpi = block
    with ThreadPoolExecutor(max(1, min(k1 - k0, sampler.threads))) as pool:
        return list(pool.map(lambda k: png(layer_image(sampler, stack, k), dpi), range(k0, k1)))


def layer_blocks(stack: Stack, size: int) -> list[tuple[int, int]]:
    """Groups of at most ``size`` layers and SLAB_BYTES of float32 samples."""
    n = max(1, min(size, SLAB_BYTES // (4 * stack.width * stack.height)))
    return [(k, min(stack.count, k + n)) for k in range(0, stack.count, n)]


def _check_dir(out: Path, overwrite: bool) -> None:
    """DIR must be new, or empty, or (with --overwrite) a stack this command wrote."""
    if not out.parent.is_dir():
        raise error(f"-o '{out}': directory '{out.parent}' does not exist")
    if out.resolve() == out.resolve().parent:
        raise error(f"-o '{out}': not a directory a stack can replace")
    if not out.exists():
        return
    if not out.is_dir():
        raise error(f"-o '{out}': exists and is not a directory")
    if not any(out.iterdir()):
        return
    if not overwrite:
        raise error(f"-o '{out}': the directory is not empty; give --overwrite to replace a stack written before")
    if not (out / MANIFEST).is_file():
        raise error(f"-o '{out}': --overwrite replaces only a slice stack (a directory with {MANIFEST}); "
                    "this one has none: remove it yourself or choose another name")


def _move_into_place(tmp: Path, out: Path) -> None:
    """Rename the finished stack to DIR; an old stack is moved aside first, then removed."""
    umask = os.umask(0)
    os.umask(umask)
    os.chmod(tmp, 0o777 & ~umask)
    if out.exists() and any(out.iterdir()):
        old = Path(tempfile.mkdtemp(prefix=".sdfc-old-", dir=out.parent))
        os.replace(out, old)
        os.replace(tmp, out)
        shutil.rmtree(old, ignore_errors=True)
    else:
        os.replace(tmp, out)  # over an empty directory too


def manifest(stack: Stack, job: Job, unit: str) -> dict:
    from .. import __version__

    return {
        "format": "sdfc slices", "sdfc": __version__, "file": job.program.path, "entry": job.entry,
        "params": {k: list(v) for k, v in job.program.param_values(job.params).items()},
        "unit": unit, "layer_height": stack.layer, "pixel_size": stack.pixel, "box": list(stack.box),
        "count": stack.count, "width": stack.width, "height": stack.height,
        "first_layer_z": stack.z(0), "pixel_centres": list(stack.first),
        "files": f"layer_%0{stack.digits}d.png", "values": "255 where f <= level (solid), else 0",
        "orientation": "seen from above: x to the right, row 0 is the highest y",
        "level": job.level, "backend": job.backend, "math": job.math,
    }


def slice_stack(job: Job, out, layer: float, pixel: float, unit: str = "millimeter", overwrite: bool = False,
                workers: int | None = None, scheduler: str | None = None, block: int | None = None,
                progress: bool | None = False, on_block: Callable[[int, int], None] | None = None) -> dict:
    """Write the PNG stack and slices.json into directory ``out``; returns slices.json's object
    (plus the output and timing). ``on_block(index, done)`` is called after each block is written."""
    out = Path(str(out).rstrip("/") or "/")
    stack = make_stack(job.box, layer, pixel)
    unit = check_unit(unit)
    if block is not None and not 1 <= block <= 1024:
        raise error(f"--block {block}: must be from 1 to 1024")
    _check_dir(out, overwrite)
    dpi = INCH / (stack.pixel * UNITS[unit][1])
    per_metre = dpi / INCH  # what pHYs holds, rounded, in 32 bits: no pHYs where that does not fit
    if not (math.isfinite(per_metre) and 1 <= int(per_metre + 0.5) < 1 << 32):
        dpi = None
    t0 = time.perf_counter()
    try:
        tmp = Path(tempfile.mkdtemp(prefix=".sdfc-slice-", dir=out.parent))
    except OSError as exc:
        raise error(f"-o '{out}': cannot write there: {exc.strerror or exc}") from None
    try:
        # a 0/255 image deflates to about 1.7 bits a pixel at worst (random pixels); a quarter is the bound
        need = stack.count * (stack.width * stack.height // 4 + stack.height + 1024)
        check_space(out.parent, need, out)
        blocks = layer_blocks(stack, block or 128)
        payload = [(stack, k0, k1, dpi) for k0, k1 in blocks]
        weights = [(k1 - k0) * stack.width * stack.height for k0, k1 in blocks]
        sampler = job.sampler()
        with executor.cluster(workers, scheduler) as client, \
                executor.progress_bar(sum(weights), f"slice {out.name}", progress) as bar:
            for done, (i, images) in enumerate(executor.run_blocks(_slice_block, sampler, payload, client, bar,
                                                                   weights), 1):
                for k, data in zip(range(blocks[i][0], blocks[i][1]), images):
                    (tmp / stack.name(k)).write_bytes(data)
                if on_block is not None:
                    on_block(i, done)
        info = manifest(stack, job, unit)
        (tmp / MANIFEST).write_text(json.dumps(info, indent=2) + "\n")
        _move_into_place(tmp, out)
    except OSError as exc:
        shutil.rmtree(tmp, ignore_errors=True)
        raise error(f"-o '{out}': cannot write: {exc.strerror or exc}") from None
    except BaseException:
        shutil.rmtree(tmp, ignore_errors=True)
        raise
    return {"output": str(out), **info, "seconds": round(time.perf_counter() - t0, 3)}


def write_slices(program, out, layer: float, pixel: float, entry: str | None = None, params: dict | None = None,
                 box=(-1, -1, -1, 1, 1, 1), backend: str = "auto", math: str = "fast", unit: str = "millimeter",
                 overwrite: bool = False, workers: int | None = None, scheduler: str | None = None,
                 block: int | None = None, progress: bool | None = False, level: float = 0.0) -> dict:
    """The PNG stack of ``program``'s entry over ``box`` in directory ``out`` (as ``sdfc slice``):
    255 where f <= ``level``."""
    from .lattice import check_box

    name = program.entry(entry).name
    program.param_values(params)
    job = Job(program=program, entry=name, entries=[name], params=dict(params or {}), box=check_box(box), h=None,
              backend=backend, math=math, level=float(level))
    return slice_stack(job, out, layer, pixel, unit, overwrite, workers, scheduler, block, progress)
