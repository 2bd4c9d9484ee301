"""The options every geometry command shares, and what they resolve to (spec/geometry.md)."""

from __future__ import annotations

import argparse
from dataclasses import dataclass

import numpy as np

from ..diagnostics import error
from ..tables import DEFAULT_MATH, MATH_MODES
from .lattice import parse_box, voxel_edge
from .sampler import BACKENDS, Sampler


def add_common(p: argparse.ArgumentParser, voxel: bool = True, entries: bool = False) -> None:
    """--entry, --set, --box, --voxel/--resolution, --backend, --math, --workers/--scheduler, --progress.
    entries=True: --entry may be repeated (the default is then every entry)."""
    p.add_argument("file", metavar="FILE", help="a .sdf file, or - for standard input")
    if entries:
        p.add_argument("--entry", action="append", default=[], metavar="NAME",
                       help="an sdf entry (a phase); repeat for several (default: every entry)")
    else:
        p.add_argument("--entry", metavar="NAME", help="the sdf entry (default: the first)")
    p.add_argument("--set", action="append", default=[], metavar="NAME=VALUE", help="set a param (as for eval)")
    p.add_argument("--box", metavar="X0,Y0,Z0,X1,Y1,Z1",
                   help="the region (default -1,-1,-1,1,1,1; negative numbers as --box=-2,...)")
    p.add_argument("--level", type=float, default=0.0, metavar="ISO",
                   help="take the solid f <= ISO (default 0): for fields that are never negative, such as sums "
                   "of squares, whose zero set is a curve")
    if voxel:
        size = p.add_mutually_exclusive_group()
        size.add_argument("--voxel", type=float, metavar="H", help="the voxel edge")
        size.add_argument("--resolution", type=int, metavar="N",
                          help="voxels along the box's longest side (default 128)")
    p.add_argument("--backend", choices=list(BACKENDS), default="auto",
                   help="what samples the field: auto (default: the C grid function, or the OpenCL grid kernel where "
                   "it is faster on this entry, for jobs of 256^3 nodes or more under --math fast, where both give the "
                   "same bits), c, opencl (SDFLANG_CL_DEVICE picks the device) or the numpy reference")
    p.add_argument("--math", choices=MATH_MODES, default=DEFAULT_MATH,
                   help="the float functions of the generated code (default fast; spec/abi.md)")
    where = p.add_mutually_exclusive_group()
    where.add_argument("--workers", type=int, metavar="N", help="run the blocks on a local Dask cluster of N processes")
    where.add_argument("--scheduler", metavar="ADDR", help="run the blocks on a running Dask cluster (tcp://host:port)")
    p.add_argument("--block", type=int, default=None, metavar="N", help="block edge: cells for mesh and measure (default 64), voxels for voxelize "
                   "(default 128), layers for slice (default 128)")
    p.add_argument("--progress", choices=["on", "off"], help="progress bar (default: on when stderr is a terminal)")


@dataclass
class Job:
    """A loaded program, its entry and params, the box and voxel edge of a geometry command."""

    program: object
    entry: str
    entries: list
    params: dict
    box: tuple
    h: float | None
    backend: str
    math: str
    level: float = 0.0

    def sampler(self, entry: str | None = None) -> Sampler:
        nodes = 0
        if self.h is not None:
            nodes = int(np.prod([(self.box[a + 3] - self.box[a]) / self.h + 2 for a in range(3)]))
        return Sampler(self.program, entry or self.entry, self.params, self.backend, self.math, self.level,
                       box=self.box, nodes=nodes)


def resolve(args, voxel: bool = True) -> Job:
    """Load FILE, check --set, --box and the voxel size; every problem a located diagnostic."""
    from ..cli import _check_float32, _print_diagnostics, _read, resolve_params
    from ..program import load_source

    program = load_source(_read(args.file))
    _print_diagnostics(program.warnings)
    if isinstance(args.entry, list):
        entries = [program.entry(name).name for name in args.entry] or [e.name for e in program.entries]
    else:
        entries = [program.entry(args.entry).name]
    entry = entries[0]
    params = resolve_params(program, args.set)
    _check_float32(program, params, f"sdfc {getattr(args, 'command', 'mesh')}'s block sampling")
    box = parse_box(args.box)
    h = voxel_edge(box, args.voxel, args.resolution) if voxel else None
    if args.block is not None and not 4 <= args.block <= 1024:
        raise error(f"--block {args.block}: must be from 4 to 1024")
    if not np.isfinite(args.level):
        raise error(f"--level {args.level}: must be a finite number")
    return Job(program, entry, entries, params, box, h, args.backend, args.math, args.level)


def progress_enabled(args) -> bool | None:
    return None if args.progress is None else args.progress == "on"
