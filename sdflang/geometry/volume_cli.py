"""`sdfc voxelize` and `sdfc slice` (spec/geometry.md, "Volumes" and "Slice stacks")."""

from __future__ import annotations

import json
import sys

from . import options
from .volume import DTYPES, FORMATS, KINDS, UNITS


def add_parsers(sub) -> None:
    vox = sub.add_parser("voxelize", help="write the sampled field or its occupancy as a volume (.npy, .zarr, .vti, .tif)")
    options.add_common(vox)
    vox.add_argument("-o", "--output", required=True, metavar="OUT",
                     help=f"the volume; its suffix picks the format: {', '.join(FORMATS)} (OME-Zarr, resumable)")
    vox.add_argument("--kind", choices=KINDS, default="sdf", help="the field's values (default) or 1 where f <= 0")
    vox.add_argument("--dtype", choices=DTYPES,
                     help="the stored type (default float32 for sdf, uint8 for occupancy; uint8 only for occupancy)")
    vox.add_argument("--pyramid", type=int, metavar="N",
                     help=".zarr: levels of 2x downsamples below full resolution (default: until the longest side is "
                     "at most 64; 2^N must divide --block)")
    _unit_option(vox)
    vox.add_argument("--overwrite", action="store_true",
                     help=".zarr: replace a store written with other arguments (the same arguments resume it)")
    vox.add_argument("--json", action="store_true", help="print a JSON summary on stdout")
    vox.set_defaults(func=cmd_voxelize)

    sl = sub.add_parser("slice", help="write a PNG stack of occupancy slices with a slices.json (for printers)")
    options.add_common(sl, voxel=False)
    sl.add_argument("-o", "--output", required=True, metavar="DIR", help="a new or empty directory for the stack")
    sl.add_argument("--layer", type=float, required=True, metavar="H", help="the layer height")
    sl.add_argument("--pixel", type=float, required=True, metavar="P", help="the pixel edge in x and y")
    _unit_option(sl)
    sl.add_argument("--overwrite", action="store_true", help="replace a stack written before in DIR")
    sl.add_argument("--json", action="store_true", help="print slices.json's object on stdout")
    sl.set_defaults(func=cmd_slice)


def _unit_option(p) -> None:
    p.add_argument("--unit", choices=list(UNITS), default="millimeter",
                   help="the length unit of the program's coordinates, written into the metadata (default millimeter)")


def cmd_voxelize(args) -> int:
    from .volume import volume_format, write_volume

    fmt = volume_format(args.output)  # before loading: a wrong suffix is the quickest error
    job = options.resolve(args)
    try:
        s = write_volume(job, args.output, kind=args.kind, dtype=args.dtype, chunk=args.block or 128,
                         pyramid=args.pyramid, unit=args.unit, overwrite=args.overwrite, workers=args.workers,
                         scheduler=args.scheduler, progress=options.progress_enabled(args))
    except KeyboardInterrupt:
        print("sdfc: interrupted: " + ("the store keeps the chunks written so far: the same command resumes it"
                                       if fmt == "zarr" else "nothing was written"), file=sys.stderr)
        return 130
    if args.json:
        print(json.dumps(s))
    else:
        nz, ny, nx = s["shape"]
        what = f"{s['kind']} {s['dtype']}" + (f", {s['pyramid']} pyramid levels ({s['downsample']})" if s["pyramid"] else "")
        done = f", {s['skipped']} of {s['blocks']} chunks already complete" if s["skipped"] else ""
        print(f"{s['output']}: {nx}x{ny}x{nz} voxels of {s['voxel']:.6g} {s['unit']}, {what}{done}; "
              f"{s['bytes']} bytes in {s['seconds']:.2f} s")
    return 0


def cmd_slice(args) -> int:
    from .slices import slice_stack

    job = options.resolve(args, voxel=False)
    try:
        s = slice_stack(job, args.output, args.layer, args.pixel, unit=args.unit, overwrite=args.overwrite,
                        workers=args.workers, scheduler=args.scheduler, block=args.block,
                        progress=options.progress_enabled(args))
    except KeyboardInterrupt:
        print("sdfc: interrupted: nothing was written", file=sys.stderr)
        return 130
    if args.json:
        print(json.dumps(s))
    else:
        print(f"{s['output']}: {s['count']} layers of {s['width']}x{s['height']} pixels "
              f"(layer {s['layer_height']:.6g}, pixel {s['pixel_size']:.6g} {s['unit']}) in {s['seconds']:.2f} s")
    return 0
