"""Regenerate the conformance vectors in spec/conformance/vectors/ from the reference evaluator.

    .venv/bin/python tests/make_vectors.py

One JSON file per (program, entry): the points (each with a kind), the param values, the
float64 reference values (`expected`) and the float32 reference values (`expected_float32`),
and the tolerances a backend must meet (documented in spec/conformance/README.md).
"""

from __future__ import annotations

import json
import sys
import zlib
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT))

import sdflang  # noqa: E402

OUT = ROOT / "spec" / "conformance" / "vectors"
PROGRAMS = sorted(ROOT.glob("examples/**/*.sdf")) + sorted((ROOT / "spec/conformance/programs").glob("*.sdf"))
TOLERANCE = {
    "float64": {"rtol": 1e-9, "atol": 1e-12},
    "float32_vs_float32_reference": {"rtol": 1e-4, "atol_scale": 2e-6},
    "float32_vs_float64": {"rtol": 1e-3, "atol_scale": 1e-5, "kinds": ["random", "origin", "diagonal"]},
}


def points_for(prog: sdflang.Program, seed: int) -> tuple[np.ndarray, list[str]]:
    """Random points and edge points, each labelled with its kind."""
    rng = np.random.default_rng(seed)
    eta = next((p.default[0] for p in prog.params if p.name == "eta"), 1.0)
    groups = {
        "random": rng.uniform(-1, 1, (40, 3)),
        "origin": np.zeros((1, 3)),
        "axis": np.array([[0.25, 0, 0], [0, -0.5, 0], [0, 0, 0.75]]),
        "boundary": rng.integers(-40, 40, (12, 3)) / (2.0 * eta),  # integer and half-integer cells: ties
        "diagonal": np.repeat(rng.uniform(-1, 1, (6, 1)), 3, axis=1),  # symmetric points: ties in min
        "far": rng.uniform(-30, 30, (8, 3)),
    }
    pts, kinds = [], []
    for kind, group in groups.items():
        pts.append(group)
        kinds += [kind] * len(group)
    return np.concatenate(pts).astype(np.float32).astype(np.float64), kinds


def param_sets(prog: sdflang.Program) -> list[dict]:
    """The defaults, and every param at the midpoint of its default and its range's upper end."""
    other = {}
    for p in prog.params:
        if p.hi is not None:
            other[p.name] = [float(np.float32(0.5 * (d + h))) for d, h in zip(p.default, p.hi)]
    return [{}, other] if other else [{}]


def main() -> None:
    OUT.mkdir(parents=True, exist_ok=True)
    for old in OUT.glob("*.json"):
        old.unlink()
    for path in PROGRAMS:
        prog = sdflang.load(path)
        rel = path.relative_to(ROOT).as_posix()
        for e in prog.entries:
            # seeded by the file's name, so adding a program changes no other file's vectors
            pts, kinds = points_for(prog, zlib.crc32(rel.encode()))
            cases = []
            for params in param_sets(prog):
                cases.append({
                    "params": params,
                    "expected": prog.evaluate(pts, entry=e.name, params=params, double=True).tolist(),
                    "expected_float32": prog.evaluate(pts, entry=e.name, params=params).astype(float).tolist(),
                })
            doc = {"program": rel, "entry": e.name, "points": pts.tolist(), "kinds": kinds,
                   "cases": cases, "tolerance": TOLERANCE}
            name = f"{path.stem}-{e.name}.json"
            (OUT / name).write_text(json.dumps(doc, indent=1) + "\n")
            print("wrote", name)


if __name__ == "__main__":
    main()
