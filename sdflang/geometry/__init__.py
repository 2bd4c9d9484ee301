"""Geometry out: meshes, voxel volumes, slice stacks and measurements of an entry (spec/geometry.md).

The commands ``sdfc mesh``, ``voxelize``, ``slice`` and ``measure`` and the Program methods of the
same names run through this package: a snapped lattice (lattice.py) cut into blocks, sampled by
the generated grid kernels (sampler.py), run here or on a Dask cluster (executor.py).
"""

from .mesh_cli import measure_program, mesh_bytes, mesh_program
from .slices import write_slices
from .volume import voxelize

__all__ = ["measure_program", "mesh_bytes", "mesh_program", "voxelize", "write_slices"]
