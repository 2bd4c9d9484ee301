"""`sdfc mesh` and `sdfc measure`, and the Python API behind them (spec/geometry.md)."""

from __future__ import annotations

import contextlib
import hashlib
import json
import sys
import uuid
from pathlib import Path

import numpy as np

from ..diagnostics import error
from ..tables import MESH_FORMATS
from . import options


def mesh_bytes(verts: np.ndarray, faces: np.ndarray, file_type: str) -> bytes:
    """The mesh in a format: binary STL and PLY by mesh_stream.py, the others by trimesh; the same
    bytes for the same mesh (3MF's object UUIDs, random in trimesh, are derived from its content)."""
    from . import mesh_stream

    if file_type == "stl":
        return mesh_stream.stl_bytes(verts, faces)
    if file_type == "ply":
        return mesh_stream.ply_bytes(verts, faces)
    import trimesh

    m = trimesh.Trimesh(verts, faces, process=False, validate=False)
    if file_type != "3mf":
        data = m.export(file_type=file_type)
    else:
        from trimesh.exchange import threemf

        digest = hashlib.sha256(verts.tobytes() + faces.tobytes()).hexdigest()
        count = iter(range(1 << 30))

        def content_uuid():
            return uuid.uuid5(uuid.NAMESPACE_URL, f"sdflang-3mf-{digest}-{next(count)}")

        saved = threemf.uuid.uuid4
        threemf.uuid.uuid4 = content_uuid  # trimesh has no option for it
        try:
            data = m.export(file_type=file_type)
        finally:
            threemf.uuid.uuid4 = saved
    return data.encode("utf-8") if isinstance(data, str) else bytes(data)


def _nodes(box, h: float) -> int:
    """About how many nodes a job samples (what --backend auto weighs)."""
    return int(np.prod([(box[a + 3] - box[a]) / h + 2 for a in range(3)]))


def mesh_program(program, entry=None, params=None, box=(-1.0, -1.0, -1.0, 1.0, 1.0, 1.0), voxel=None,
                 resolution=None, backend="auto", math="fast", block=None, workers=None, scheduler=None,
                 progress=False, level=0.0, decimate=None):
    """The mesh of an entry's f <= level inside box: (lattice, vertices (n, 3) float64, faces (m, 3)).
    With decimate=E (a length): the mesh decimated within E of the surface (decimate.py), and the
    decimation's report: (lattice, vertices, faces, report)."""
    from .executor import cluster
    from .lattice import check_box, voxel_edge
    from .mesh import BLOCK, mesh
    from .sampler import Sampler

    if decimate is not None:
        from .decimate import check_bound

        decimate = check_bound(decimate, "decimate")
    box = check_box(box)
    h = voxel_edge(box, voxel, resolution)
    sampler = Sampler(program, entry or program.entries[0].name, params or {}, backend, math, level,
                      box=box, nodes=_nodes(box, h))
    with cluster(workers, scheduler) as client, _bar(box, h, progress, "mesh") as bar:
        lat, verts, faces = mesh(sampler, box, h, block or BLOCK, client, bar)
    if decimate is None:
        return lat, verts, faces
    from .decimate import decimate as simplify

    return (lat, *simplify(sampler, lat, verts, faces, decimate))


def measure_program(program, entries=None, params=None, box=(-1.0, -1.0, -1.0, 1.0, 1.0, 1.0), voxel=None,
                    resolution=None, backend="auto", math="fast", block=None, workers=None, scheduler=None,
                    progress=False, level=0.0) -> dict:
    """Volume fraction, surface area and their error estimates of each entry (default: every one)."""
    from .executor import cluster
    from .lattice import check_blocks, check_box, make_lattice, voxel_edge
    from .measure import measure
    from .mesh import BLOCK
    from .sampler import Sampler

    box = check_box(box)
    h = voxel_edge(box, voxel, resolution)
    check_blocks([n - 1 for n in make_lattice(box, h, pad=1).shape], block or BLOCK)  # before any sampler
    names = [program.entry(n).name for n in (entries or [e.name for e in program.entries])]
    samplers = {n: Sampler(program, n, params or {}, backend, math, level, box=box, nodes=_nodes(box, h))
                for n in names}
    with cluster(workers, scheduler) as client, _bar(box, h, progress, "measure", 1.125 * len(names)) as bar:
        return measure(samplers, box, h, block or BLOCK, client, bar)


def _bar(box, h, enabled, desc, passes=1.0):
    from .executor import progress_bar

    if enabled is False:
        return contextlib.nullcontext(None)
    cells = int(np.prod([np.ceil((box[a + 3] - box[a]) / h) + 1 for a in range(3)]) * passes)
    return progress_bar(cells, desc, enabled)


def cmd_mesh(args) -> int:
    from ..cli import write_atomically

    suffix = Path(args.output).suffix.lower()
    if suffix not in MESH_FORMATS:
        raise error(f"-o '{args.output}': choose a mesh format by its suffix: {', '.join(MESH_FORMATS)}")
    _check_target(args.output)
    job = options.resolve(args)
    from ..cli import require
    from .mesh import BLOCK
    from .mesh_stream import check_room

    bound = None
    if args.decimate is not None:
        from .decimate import check_bound

        bound = check_bound(args.decimate)
    else:  # a decimated mesh is far smaller than this estimate, and written whole or not at all
        check_room(job.sampler, job.box, job.h, Path(args.output), MESH_FORMATS[suffix], args.block or BLOCK)

    if suffix not in STREAMED:
        require("sdfc mesh", "geometry", "trimesh")
    report = None
    if suffix in STREAMED and bound is None:  # slab by slab, memory bounded (mesh_stream.py)
        stats = _stream(args, job, suffix)
    else:  # merged in memory (and decimated)
        lat, verts, faces, *rest = mesh_program(
            job.program, job.entry, job.params, job.box, voxel=job.h, backend=job.backend, math=job.math,
            block=args.block, workers=args.workers, scheduler=args.scheduler,
            progress=options.progress_enabled(args), level=job.level, decimate=bound)
        if len(faces) == 0:
            raise _no_surface(job, lat)
        report = rest[0] if rest else None
        data = mesh_bytes(verts, faces, MESH_FORMATS[suffix])
        write_atomically(args.output, data)
        stats = {"vertices": int(len(verts)), "triangles": int(len(faces)), "lattice": lat, "bytes": len(data)}
    lat = stats.pop("lattice")
    stats = {"output": args.output, "entry": job.entry, **stats, "voxel": lat.h, "lattice": list(lat.shape),
             "box": list(job.box)}
    if report is not None:
        stats["decimate"] = report
    if args.json:
        print(json.dumps(stats, indent=2))
    else:
        done = "" if report is None else (
            f", decimated from {report['triangles_before']} triangles within {report['error_bound']:.6g} "
            f"(measured error {report['error']:.3g}; {report['kept_triangles']} input triangles kept as they were, "
            f"error {report['kept_error']:.3g})")
        print(f"{args.output}: {stats['triangles']} triangles, {stats['vertices']} vertices{done} (voxel {lat.h:.6g}, "
              f"{lat.voxels[0]}x{lat.voxels[1]}x{lat.voxels[2]} voxels)", file=sys.stderr)
    return 0


STREAMED = (".stl", ".ply")


def _no_surface(job, lat):
    return error(f"entry '{job.entry}' has no surface in the box at voxel {lat.h:.6g}: f > {job.level:g} at every "
                 f"sample (a finer --voxel, another --box, or --level for a field that is never negative); "
                 "nothing written")


def _stream(args, job, suffix: str) -> dict:
    from .executor import cluster
    from .mesh import BLOCK
    from .mesh_stream import stream_mesh

    with cluster(args.workers, args.scheduler) as client, \
            _bar(job.box, job.h, options.progress_enabled(args), "mesh") as bar:
        stats = stream_mesh(job.sampler(), job.box, job.h, Path(args.output), MESH_FORMATS[suffix],
                            args.block or BLOCK, client, bar, lambda lat: _no_surface(job, lat))
    stats["bytes"] = Path(args.output).stat().st_size
    return stats


def _check_target(path: str) -> None:
    from ..cli import check_output_path

    check_output_path(path, "-o")


def cmd_measure(args) -> int:
    job = options.resolve(args)
    from ..cli import _json_safe

    report = measure_program(job.program, job.entries, job.params, job.box, voxel=job.h, backend=job.backend,
                             math=job.math, block=args.block, workers=args.workers, scheduler=args.scheduler,
                             progress=options.progress_enabled(args), level=job.level)
    report = {"file": args.file, "level": job.level, **report}
    if args.json:
        print(json.dumps(_json_safe(report), indent=2, allow_nan=False))
        return 0
    rows = report.get("phases", [report])
    print(f"{args.file}: box {', '.join(f'{x:g}' for x in job.box)}, voxel {report['voxel']:.6g} "
          f"(error estimates from voxel {2 * report['voxel']:.6g})")
    for r in rows:
        e = r["error_estimate"]
        print(f"  {r['entry']}: volume fraction {r['volume_fraction']:.6g} +- {e['volume_fraction']:.2g}, "
              f"surface area {r['surface_area']:.6g} +- {e['surface_area']:.2g} "
              f"({r['surface_area_per_volume']:.6g} per unit volume), cut faces {r['cut_area']:.6g}")
    if len(rows) > 1:
        print(f"  all phases: volume fraction {report['total_volume_fraction']:.6g}")
    return 0


def add_parsers(sub) -> None:
    ms = sub.add_parser("mesh", help="a closed triangle mesh of f <= 0 in a box: STL, OBJ, PLY, GLB or 3MF "
                        "(spec/geometry.md)")
    options.add_common(ms)
    ms.add_argument("-o", "--output", required=True, metavar="OUT", help="the mesh: .stl, .obj, .ply, .glb or .3mf")
    ms.add_argument("--json", action="store_true", help="print counts and sizes as JSON on stdout")
    ms.add_argument("--decimate", type=float, metavar="E",
                    help="decimate the mesh, keeping it closed and within E (a length in the box's units) of the "
                    "surface; merged in memory, not streamed (spec/geometry.md, \"Decimation\")")
    ms.set_defaults(func=cmd_mesh)

    me = sub.add_parser("measure", help="volume fraction and surface area of each entry (phase) in a box, with "
                        "error estimates (spec/geometry.md)")
    options.add_common(me, entries=True)
    me.add_argument("--json", action="store_true", help="print the measurements as JSON")
    me.set_defaults(func=cmd_measure)
