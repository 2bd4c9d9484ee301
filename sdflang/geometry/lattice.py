"""The sampling lattice of the geometry commands: a box, a voxel edge, and blocks.

Samples sit at voxel centres: the box ``[lo, hi]`` holds ``n`` voxels of edge ``h`` along each
axis, the first centred at ``lo + h / 2``. The lattice is *snapped* so that every sample
coordinate ``origin + h * i`` is exactly representable in float32 (spec/geometry.md): ``h`` and
the origin are integer multiples of one power of two ``u``, with ``|origin| / u + (h / u) * n``
below 2^24. Then the generated grid kernels, which compute ``ox + sx * i`` in float, give every
block the same coordinates, bit for bit, as one dense grid would: blocks can be cut anywhere and
run anywhere. Snapping moves ``h`` by at most one part in ``h / u`` (at least 2^11 for 4096
samples along a box centred near the origin); the voxel edge reported is the snapped one.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from ..diagnostics import error

MAX_SAMPLES = 1 << 16  # samples along one axis (the snapping needs n well below 2^24)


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
    return box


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
        return float(voxel)
    n = 128 if resolution is None else int(resolution)
    if n < 1:
        raise error(f"--resolution {resolution}: must be at least 1")
    if n > MAX_SAMPLES:
        raise error(f"--resolution {n}: at most {MAX_SAMPLES} voxels along a side")
    return longest / n


def make_lattice(box, h: float, pad: int = 0) -> Lattice:
    """The snapped lattice of voxel centres covering ``box`` with edge about ``h``, plus ``pad``
    nodes outside it on every side (the mesher's closing layer)."""
    box = check_box(box)
    sizes = [box[a + 3] - box[a] for a in range(3)]
    voxels = tuple(max(1, math.ceil(s / h - 1e-9)) for s in sizes)
    if max(voxels) > MAX_SAMPLES:
        raise error(f"a voxel of {h:g} gives {max(voxels)} voxels along a side; at most {MAX_SAMPLES}")
    shape = tuple(n + 2 * pad for n in voxels)
    raw = [box[a] + h * (0.5 - pad) for a in range(3)]
    extent = max(abs(raw[a]) + h * shape[a] for a in range(3))
    u = 2.0 ** math.ceil(math.log2(extent / 2 ** 23))  # |origin| / u + (h / u) * n <= 2^23: exact float32
    m = max(1, round(h / u))
    hs = m * u
    origin = tuple(round(raw[a] / u) * u for a in range(3))
    for a in range(3):
        last = origin[a] + hs * (shape[a] - 1)
        if not (np.float32(origin[a]) == origin[a] and np.float32(last) == last):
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
    ranges = [split(n - 1, size) for n in lat.shape]
    return [(rx, ry, rz) for rz in ranges[2] for ry in ranges[1] for rx in ranges[0]]


def node_blocks(shape, chunks) -> list[tuple[tuple[int, int], ...]]:
    """Chunks of nodes, z-major: ((x0, x1), (y0, y1), (z0, z1)), stop exclusive."""
    ranges = [split(n, c) for n, c in zip(shape, chunks)]
    return [(rx, ry, rz) for rz in ranges[2] for ry in ranges[1] for rx in ranges[0]]
