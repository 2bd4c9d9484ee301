"""Proven parts (sdflang/geometry/proofs.py): `sdfc voxelize --kind occupancy` and `sdfc mesh` with
the sub-blocks the centre test proves left unsampled, against no proofs at all (every node
sampled), in one run.

    .venv/bin/python bench/proofs.py [--size 384] [--repeats 2] [--examples NAME ...]

Each command runs in this process through ``sdflang.cli.main`` (blocks on this machine's cores);
the two routes are rounds over the same outputs, whose bytes are checked equal. Printed: seconds
(the best of --repeats), the ratios to no proofs, and the share of the nodes each route samples
(counted by wrapping the sampler's grid calls).
"""

from __future__ import annotations

import argparse
import contextlib
import io
import shutil
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT))

from sdflang.cli import main as sdfc  # noqa: E402
from sdflang.geometry import mesh, proofs, sampler  # noqa: E402

# (name, file, entry, box)
EXAMPLES = {
    "rock_pile": ("examples/figures/rock_pile.sdf", "rock_pile", "-1,-1,-1,1,1,1"),
    "lattice_only": ("examples/figures/noise_pile.sdf", "lattice_only", "-1,-1,-1,1,1,1"),
    "noise_pile": ("examples/figures/noise_pile.sdf", "noise_pile", "-1,-1,-1,1,1,1"),
    "shell": ("examples/hello.sdf", "shell", "-1,-1,-1,1,1,1"),
    "gyroid_3d": ("examples/dataset/gyroid_3d.sdf", None, "-0.35,-0.35,-0.35,0.35,0.35,0.35"),
}
ROUTES = ("none", "centre")


class Counting:
    """Counts the nodes the samplers' grid calls sample."""

    def __init__(self):
        self.nodes = 0
        self.grid = sampler.Sampler.grid

    def __enter__(self):
        def grid(s, lat, start, shape, _orig=self.grid):
            self.nodes += int(np.prod(shape))
            return _orig(s, lat, start, shape)

        sampler.Sampler.grid = grid
        return self

    def __exit__(self, *exc):
        sampler.Sampler.grid = self.grid


def run(route: str, argv: list[str]) -> tuple[float, int]:
    signs = proofs.signs
    if route == "none":  # (mesh.py imports signs by name)
        proofs.signs = mesh.signs = lambda s, lat, start, lo, hi, clamp: np.zeros(tuple(len(v) for v in lo), np.int8)
    try:
        out = Path(argv[argv.index("-o") + 1])
        if out.exists():
            out.unlink()
        with Counting() as c, contextlib.redirect_stdout(io.StringIO()), contextlib.redirect_stderr(io.StringIO()):
            t0 = time.perf_counter()
            assert sdfc(argv) == 0, argv
            return time.perf_counter() - t0, c.nodes
    finally:
        proofs.signs = mesh.signs = signs


def main() -> int:
    ap = argparse.ArgumentParser()
    ap.add_argument("--size", type=int, default=384)
    ap.add_argument("--repeats", type=int, default=2)
    ap.add_argument("--examples", nargs="*", default=list(EXAMPLES))
    args = ap.parse_args()
    work = Path(tempfile.mkdtemp(prefix="sdf-proofs-"))
    print(f"{args.size}^3, best of {args.repeats}; seconds (share of the nodes sampled)")
    print("| example | command | no proofs s | centre test s | vs no proofs | nodes sampled |")
    print("|---|---|---:|---:|---:|---:|")
    try:
        for name in args.examples:
            path, entry, box = EXAMPLES[name]
            base = [str(ROOT / path), f"--box={box}", "--resolution", str(args.size), "--progress", "off"]
            base += ["--entry", entry] if entry else []
            for command in ("occupancy", "mesh"):
                best, nodes, outs = {}, {}, {}
                for _ in range(args.repeats):
                    for route in ROUTES:
                        out = work / (f"{route}.npy" if command == "occupancy" else f"{route}.stl")
                        argv = (["voxelize", *base, "-o", str(out), "--kind", "occupancy"]
                                if command == "occupancy" else ["mesh", *base, "-o", str(out)])
                        sec, n = run(route, argv)
                        best[route] = min(best.get(route, sec), sec)
                        nodes[route] = n
                        outs[route] = out.read_bytes()
                assert outs["none"] == outs["centre"], (name, command)
                share = nodes["centre"] / max(nodes["none"], 1)
                print(f"| {name} | {command} | {best['none']:.2f} | {best['centre']:.2f} | "
                      f"{best['none'] / best['centre']:.2f}x | {share:.2f} |", flush=True)
    finally:
        shutil.rmtree(work, ignore_errors=True)
    return 0


if __name__ == "__main__":
    sys.exit(main())
