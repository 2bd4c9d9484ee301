"""Measuring an entry: volume fraction, surface area and their error (spec/geometry.md).

Volume and area come from the mesh of ``f <= 0`` inside the box (mesh.py), block by block: the
volume enclosed by a closed mesh is a sum over its triangles (the divergence theorem,
``V = sum v0 . (v1 x v2) / 6``) and so is its area, so blocks add up without being stitched.
The triangles on the box's faces (the cut faces) enclose the volume but are not the structure's
surface: they are counted apart, as ``cut_area``. Each quantity is measured at the voxel edge h
and at 2h; the error estimate is the difference (marching cubes converges at least linearly in
h, where the difference bounds the remaining error at h; it is second order on smooth surfaces).
"""

from __future__ import annotations

import numpy as np

from .lattice import cell_blocks, make_lattice
from .mesh import BLOCK, surface

FIELDS = ("volume_fraction", "surface_area", "surface_area_per_volume")


def measure_block(sampler, block):
    """(volume, surface area, cut area) of one block's triangles."""
    lat, cells = block
    _, pos, faces, _ = surface(sampler, lat, cells)
    if len(faces) == 0:
        return 0.0, 0.0, 0.0
    lo, hi = np.array(lat.box[:3]), np.array(lat.box[3:])
    on_box = np.min(np.minimum(np.abs(pos - lo), np.abs(pos - hi)), axis=1) <= 1e-9 * max(1.0, np.abs(pos).max())
    v0, v1, v2 = pos[faces[:, 0]], pos[faces[:, 1]], pos[faces[:, 2]]
    cross = np.cross(v1 - v0, v2 - v0)
    area = 0.5 * np.linalg.norm(cross, axis=1)
    cut = on_box[faces].all(axis=1)
    volume = float(np.einsum("ij,ij->i", v0, np.cross(v1, v2)).sum() / 6.0)
    return volume, float(area[~cut].sum()), float(area[cut].sum())


def measure_at(sampler, box, h: float, block: int = BLOCK, client=None, progress=None) -> dict:
    """The measurements of one entry at voxel edge about h."""
    from .executor import run_blocks

    lat = make_lattice(box, h, pad=1)
    blocks = [(lat, b) for b in cell_blocks(lat, block)]
    weights = [(b[0][1] - b[0][0]) * (b[1][1] - b[1][0]) * (b[2][1] - b[2][0]) for _, b in blocks]
    parts = [None] * len(blocks)
    for i, part in run_blocks(measure_block, sampler, blocks, client, progress, weights):
        parts[i] = part
    volume = sum(p[0] for p in parts)  # in block order: the same sum for any worker schedule
    area = sum(p[1] for p in parts)
    cut = sum(p[2] for p in parts)
    box_volume = float(np.prod([box[a + 3] - box[a] for a in range(3)]))
    return {"volume": volume, "volume_fraction": volume / box_volume, "surface_area": area,
            "surface_area_per_volume": area / box_volume, "cut_area": cut, "voxel": lat.h}


def measure(samplers: dict, box, h: float, block: int = BLOCK, client=None, progress=None) -> dict:
    """Every entry's measurements at h, with the error estimate from 2h. ``samplers`` maps entry
    names to Samplers; the first entry's figures are also the report's top level."""
    phases = []
    for name, sampler in samplers.items():
        fine = measure_at(sampler, box, h, block, client, progress)
        coarse = measure_at(sampler, box, 2 * h, block, client, progress)
        row = {"entry": name, **fine,
               "error_estimate": {k: abs(fine[k] - coarse[k]) for k in FIELDS + ("volume", "cut_area")},
               "coarse": {k: coarse[k] for k in FIELDS}}
        phases.append(row)
    box_volume = float(np.prod([box[a + 3] - box[a] for a in range(3)]))
    report = {**{k: v for k, v in phases[0].items() if k != "entry"}, "entry": phases[0]["entry"],
              "box": list(box), "box_volume": box_volume}
    if len(phases) > 1:
        report["phases"] = phases
        report["total_volume_fraction"] = sum(p["volume_fraction"] for p in phases)
    return report
