"""The sampling lattice of the geometry commands: a box, a voxel edge, and blocks.

Samples sit at voxel centres: the box ``[lo, hi]`` holds ``n`` voxels of edge ``h`` along each
axis, the first centred at ``lo + h / 2``. The lattice is *snapped* so that every sample
coordinate ``origin + h * i`` is exactly representable in float32 (spec/geometry.md): ``h`` and
the origin are integer multiples of one power of two ``u``, with ``|origin| / u + (h / u) * n``
below 2^24. Then the generated grid kernels, which compute ``ox + sx * i`` in float, give every
block the same coordinates, bit for bit, as one dense grid would: blocks can be cut anywhere and
run anywhere. Snapping rounds ``h`` up to a multiple of ``u``, by less than one part in ``h / u``
(at least 2^11 for 4096 samples along a box centred near the origin), and ``n`` counts voxels of
the snapped edge, so they cover the box; the voxel edge reported is the snapped one. A voxel not
larger than ``u`` (the float32 spacing at the box's coordinates, or twice it), or one that
snapping would grow by more than 1/16, is refused, as are boxes with a side below 1e-30 and jobs
of more than MAX_BLOCKS blocks.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from ..diagnostics import error

MAX_SAMPLES = 1 << 16  # samples along one axis (the snapping needs n well below 2^24)
MIN_SIDE = 1e-30  # the smallest side of a box (the largest coordinate is 1e30)
SNAP_GROWTH = 1 / 16  # snapping may grow the voxel edge by at most this part of it
MAX_BLOCKS = 1 << 22  # blocks of one job: each costs a few hundred bytes of bookkeeping before any runs


@dataclass(frozen=True)
class Lattice:
    """Nodes ``origin + h * (i, j, k)`` for ``0 <= i < shape[0]`` (x), ``j`` (y), ``k`` (z).
    ``box`` is the region the user asked for (``lo`` then ``hi``); ``voxels`` the voxels inside it."""

    origin: tuple[float, float, float]
    h: float
    shape: tuple[int, int, int]
    box: tuple[float, float, float, float, float, float]
    voxels: tuple[int, int, int]

    def coords(self, axis: int, start: int, stop: int) -> np.ndarray:
        """The exact float64 coordinates of nodes start..stop-1 along an axis."""
        return self.origin[axis] + self.h * np.arange(start, stop, dtype=np.float64)

    @property
    def count(self) -> int:
        return self.shape[0] * self.shape[1] * self.shape[2]


def parse_box(text: str | None, option: str = "--box") -> tuple[float, ...]:
    """X0,Y0,Z0,X1,Y1,Z1 (default -1,-1,-1,1,1,1), each size positive and finite."""
    if text is None:
        return (-1.0, -1.0, -1.0, 1.0, 1.0, 1.0)
    parts = text.split(",")
    try:
        box = tuple(float(x) for x in parts)
    except ValueError:
        raise error(f"{option} '{text}': expected six comma-separated numbers X0,Y0,Z0,X1,Y1,Z1") from None
    if len(box) != 6:
        raise error(f"{option} '{text}': expected six numbers X0,Y0,Z0,X1,Y1,Z1, got {len(box)}")
    return check_box(box, option)


def check_box(box, option: str = "--box") -> tuple[float, ...]:
    box = tuple(float(x) for x in box)
    if len(box) != 6 or not all(math.isfinite(x) for x in box):
        raise error(f"{option}: expected six finite numbers X0,Y0,Z0,X1,Y1,Z1")
    for a, name in enumerate("xyz"):
        if not box[a + 3] > box[a]:
            raise error(f"{option}: the box has size {box[a + 3] - box[a]:g} along {name} "
                        f"({box[a]:g} to {box[a + 3]:g}); every size must be positive")
    if max(abs(x) for x in box) > 1e30:
        raise error(f"{option}: coordinates must be within 1e30")
    for a, name in enumerate("xyz"):
        if box[a + 3] - box[a] < MIN_SIDE:
            raise error(f"{option}: the box has size {box[a + 3] - box[a]:g} along {name}; every size must be at "
                        f"least {MIN_SIDE:g}")
    return box


def count_text(size: float, step: float) -> str:
    """ceil(size / step) in digits, or compactly (2e+310) where that has more than 15 or overflows."""
    ratio = size / step
    if ratio < 1e15:
        return str(max(1, math.ceil(ratio - 1e-9)))
    e = math.log10(size) - math.log10(step)
    k = math.floor(e)
    m = round(10 ** (e - k), 1)
    if m >= 10:
        m, k = m / 10, k + 1
    return f"{m:g}e+{k}"


def step_count(size: float, step: float, most: int, what: str) -> int:
    """How many steps of ``step`` cover ``size`` (at least 1); refused beyond ``most`` (``what`` names
    the step and its unit: "a voxel of 0.1 gives {} voxels along a side"), before any overflow."""
    if not size / step <= most + 1:  # inf where step is tiny
        raise error(what.format(count_text(size, step)) + f"; at most {most}")
    n = max(1, math.ceil(size / step - 1e-9))
    if n > most:
        raise error(what.format(n) + f"; at most {most}")
    return n


def block_count(counts, sizes) -> int:
    """Blocks of ``sizes`` (one per axis, or one for all) over ``counts`` cells or nodes per axis."""
    sizes = tuple(sizes) if isinstance(sizes, (tuple, list)) else (sizes,) * len(counts)
    return math.prod(-(-int(n) // int(c)) for n, c in zip(counts, sizes))


def check_blocks(counts, size: int) -> None:
    """Refuse a job of more than MAX_BLOCKS blocks of edge ``size`` (--block): their lists alone would
    take gigabytes before the first block runs; the message names the smallest --block that fits."""
    count = block_count(counts, size)
    if count <= MAX_BLOCKS:
        return
    least = next((b for b in range(int(size) + 1, 1025) if block_count(counts, b) <= MAX_BLOCKS), None)
    hint = f"give --block {least} or more" if least else "give a larger --voxel"
    raise error(f"--block {size} cuts the lattice into {count} blocks; at most {MAX_BLOCKS} (each block's bookkeeping "
                f"takes memory before any runs): {hint}")


def voxel_edge(box, voxel: float | None = None, resolution: int | None = None) -> float:
    """The voxel edge before snapping: --voxel H, or the longest side over --resolution N
    (default 128)."""
    longest = max(box[a + 3] - box[a] for a in range(3))
    if voxel is not None and resolution is not None:
        raise error("give --voxel or --resolution, not both")
    if voxel is not None:
        if not (math.isfinite(voxel) and voxel > 0):
            raise error(f"--voxel {voxel:g}: the voxel edge must be a positive number")
        if voxel > longest:
            raise error(f"--voxel {voxel:g} is larger than the box (longest side {longest:g})")
        step_count(longest, voxel, MAX_SAMPLES, f"--voxel {voxel:g} gives {{}} voxels along a side")
        h = float(voxel)
    else:
        n = 128 if resolution is None else int(resolution)
        if n < 1:
            raise error(f"--resolution {resolution}: must be at least 1")
        if n > MAX_SAMPLES:
            raise error(f"--resolution {n}: at most {MAX_SAMPLES} voxels along a side")
        h = longest / n
    snap(box, h)  # a voxel the snapping cannot hold is refused here, before any work
    return h


def snap(box, h: float, pad: int = 0):
    """(u, snapped edge, voxels, shape, unsnapped origin) of the lattice of edge about ``h`` over
    ``box``: ``u`` is the power of two that the edge and the origin become multiples of (1 or 2
    float32 ulps of the lattice's largest coordinate), the edge ``h`` rounded up to one, and the
    voxels ``ceil(size / edge)`` of the snapped edge (so they cover the box, and reach past it by
    less than one). Refused: more than MAX_SAMPLES voxels along a side, and a voxel that snapping
    would grow by more than SNAP_GROWTH (near or below the float32 spacing at the box's
    coordinates; spec/geometry.md, "Lattice and blocks")."""
    box = check_box(box)
    sizes = [box[a + 3] - box[a] for a in range(3)]
    voxels = [step_count(s, h, MAX_SAMPLES, f"a voxel of {h:g} gives {{}} voxels along a side") for s in sizes]
    raw = [box[a] + h * (0.5 - pad) for a in range(3)]
    extent = max(abs(raw[a]) + h * (voxels[a] + 2 * pad) for a in range(3))
    u = 2.0 ** math.ceil(math.log2(extent / 2 ** 23))  # |origin| / u + (h / u) * n <= 2^23: exact float32
    hs = math.ceil(h / u) * u  # rounded up, by less than u: the voxels of hs cover the box
    if h <= u or hs > h * (1 + SNAP_GROWTH):  # h > u: at least 2 u, so the closing nodes lie outside the box
        least = u / SNAP_GROWTH  # a voxel of 16 u grows by less than u: a sixteenth
        hint = (f"give a voxel of at least {least:g}, or a box nearer the origin" if least <= max(sizes)
                else "give a larger box, or one nearer the origin")
        raise error(f"a voxel of {h:g} is too fine for the box's position: float32 coordinates step by {u:g} there "
                    f"(coordinates up to {max(abs(x) for x in box):g}), so the snapped voxel would be {hs:g}, more than "
                    f"1/16 larger; {hint}")
    voxels = tuple(max(1, math.ceil(s / hs - 1e-9)) for s in sizes)  # at most those of h
    return u, hs, voxels, tuple(n + 2 * pad for n in voxels), raw


def make_lattice(box, h: float, pad: int = 0) -> Lattice:
    """The snapped lattice of voxel centres covering ``box`` with edge about ``h``, plus ``pad``
    nodes outside it on every side (the mesher's closing layer)."""
    box = check_box(box)
    u, hs, voxels, shape, raw = snap(box, h, pad)
    origin = tuple(round(raw[a] / u) * u for a in range(3))
    for a in range(3):
        last = origin[a] + hs * (shape[a] - 1)
        if not (float(np.float32(origin[a])) == origin[a] and float(np.float32(last)) == last):
            raise AssertionError("snapped lattice is not exact in float32")
    return Lattice(origin, hs, shape, box, voxels)


def node_lattice(box, voxel: float | None = None, resolution: int | None = None, pad: int = 0) -> Lattice:
    return make_lattice(box, voxel_edge(box, voxel, resolution), pad)


def split(n: int, size: int) -> list[tuple[int, int]]:
    """[start, stop) ranges of at most ``size`` covering 0..n-1."""
    return [(s, min(n, s + size)) for s in range(0, n, size)]


def cell_blocks(lat: Lattice, size: int) -> list[tuple[tuple[int, int], ...]]:
    """Blocks of cells (the cubes between nodes), z-major: each ((x0, x1), (y0, y1), (z0, z1)) of
    cell indices; a block samples nodes x0..x1 inclusive (so neighbours share a face of nodes)."""
    check_blocks([n - 1 for n in lat.shape], size)
    ranges = [split(n - 1, size) for n in lat.shape]
    return [(rx, ry, rz) for rz in ranges[2] for ry in ranges[1] for rx in ranges[0]]


def node_blocks(shape, chunks) -> list[tuple[tuple[int, int], ...]]:
    """Chunks of nodes, z-major: ((x0, x1), (y0, y1), (z0, z1)), stop exclusive."""
    if block_count(shape, chunks) > MAX_BLOCKS:
        check_blocks(shape, max(chunks))
    ranges = [split(n, c) for n, c in zip(shape, chunks)]
    return [(rx, ry, rz) for rz in ranges[2] for ry in ranges[1] for rx in ranges[0]]
