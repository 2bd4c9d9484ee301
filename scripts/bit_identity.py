"""Everything a user sees of the analysis and the emitters, recorded bit for bit, so that a
refactoring can be checked mechanically against the commit before it (issue #24).

For every entry of every example (examples/**/*.sdf) and of the stdlib conformance programs
(spec/conformance/programs/):

- the static bound at the defaults and over the declared ranges (``analyze``, as float hex),
  with the analysis's ``why`` text;
- the text of ``sdfc check FILE --explain`` and ``sdfc check FILE --json`` (per file);
- the runtime bound ``P_lipschitz(params)`` (``bounds.build``) at the defaults and at 4 param
  vectors drawn in the declared ranges (seed 0), as float hex;
- the generated code of every target, precision, GLSL version and math mode (sha256 of the text);
- the reference evaluator's values at every conformance vector's points and cases (float64 and
  float32, ``math="precise"`` and ``"fast"``; sha256 of the bytes).

Usage:
  .venv/bin/python scripts/bit_identity.py --write SNAP.json     # record this tree
  .venv/bin/python scripts/bit_identity.py --check SNAP.json     # compare this tree with a record
  .venv/bin/python scripts/bit_identity.py --against REV         # record REV (a git worktree) and this tree, compare

Exit status 0 when identical, 1 with the differing keys listed otherwise.
"""

from __future__ import annotations

import argparse
import contextlib
import hashlib
import io
import json
import os
import subprocess
import sys
import tempfile
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent


def _programs(root: Path) -> list[Path]:
    files = sorted((root / "examples").rglob("*.sdf")) + sorted((root / "spec/conformance/programs").glob("*.sdf"))
    return files


def _hex(x) -> str:
    return "none" if x is None else float(x).hex()


def _sha(data) -> str:
    if isinstance(data, str):
        data = data.encode()
    return hashlib.sha256(data).hexdigest()


def _cli(argv: list[str]) -> str:
    from sdflang.cli import main

    out, err = io.StringIO(), io.StringIO()
    with contextlib.redirect_stdout(out), contextlib.redirect_stderr(err):
        rc = main(argv)
    return f"rc={rc}\n{out.getvalue()}\n--- stderr\n{err.getvalue()}"


def _draws(program, n: int, rng):
    """n param dicts drawn uniformly in the declared ranges (params without one keep defaults)."""
    import numpy as np

    out = []
    for _ in range(n):
        values = {}
        for p in program.params:
            if p.lo is None or p.type.name not in ("FLOAT", "VEC2", "VEC3", "MAT3"):
                continue
            k = len(p.default)
            lo, hi = (np.broadcast_to(np.array(b, dtype=np.float64), (k,)) if len(b) in (1, k) else None
                      for b in (p.lo, p.hi))
            if lo is None or hi is None:
                continue
            values[p.name] = p.shaped(tuple(float(v) for v in rng.uniform(lo, hi)))
        out.append(values)
    return out


def _bootstrap(root: Path) -> None:
    """Import sdflang from ``root``, with ``sdflang.backends`` from root/backends (as the
    editable install maps it), so that a worktree of another commit runs its own code."""
    import importlib.util

    sys.path.insert(0, str(root))
    import sdflang

    assert Path(sdflang.__file__).resolve().parent == root / "sdflang", sdflang.__file__
    spec = importlib.util.spec_from_file_location("sdflang.backends", root / "backends" / "__init__.py",
                                                  submodule_search_locations=[str(root / "backends")])
    module = importlib.util.module_from_spec(spec)
    sys.modules["sdflang.backends"] = module
    spec.loader.exec_module(module)
    sdflang.backends = module


def record(root: Path) -> dict[str, str]:
    import numpy as np

    import sdflang
    from sdflang import bounds
    from sdflang.backends.emitter import Options, emit
    from sdflang.lipschitz import analyze

    snap: dict[str, str] = {}
    os.chdir(root)  # relative paths: the diagnostics and explanations name files as given
    for path in _programs(root):
        rel = str(path.relative_to(root))
        snap[f"{rel}:check --explain"] = _cli(["check", rel, "--explain"])
        snap[f"{rel}:check --json"] = _cli(["check", rel, "--json"])
        program = sdflang.load(rel)
        rng = np.random.default_rng(0)
        draws = _draws(program, 4, rng)
        for e in program.entries:
            key = f"{rel}:{e.name}"
            b = analyze(program, e.name)
            snap[f"{key}:bound"] = " ".join([_hex(b.lipschitz), _hex(b.gradient_bound), _hex(b.structural_bound),
                                             str(b.reason)])
            snap[f"{key}:bound over ranges"] = _hex(analyze(program, e.name, over_ranges=True).lipschitz)
            fn = bounds.build(program, e.name)
            for i, params in enumerate([{}] + draws):
                snap[f"{key}:P_lipschitz[{i}]"] = _hex(fn(program.param_values(params)))
            for target, variants in (("c", ({}, {"double": True})), ("opencl", ({}, {"double": True})),
                                     ("glsl", ({}, {"glsl_version": "300es"}))):
                for extra in variants:
                    for math in ("fast", "precise", "native"):
                        opts = Options(target, math=math, **extra)
                        text = emit(program, e.name, opts)
                        snap[f"{key}:emit {target} {math} {sorted(extra.items())}"] = _sha(text)
    for vec in sorted((root / "spec/conformance/vectors").glob("*.json")):
        d = json.loads(vec.read_text())
        program = sdflang.load(d["program"])
        pts = np.array(d["points"], dtype=np.float64)
        for i, case in enumerate(d["cases"]):
            params = case.get("params", {})
            for double in (True, False):
                for math in ("precise", "fast"):
                    v = program.evaluate(pts if double else pts.astype(np.float32), entry=d["entry"],
                                         params=params, double=double, math=math)
                    snap[f"{vec.name}:case {i} double={double} math={math}"] = _sha(np.ascontiguousarray(v).tobytes())
    return snap


def compare(old: dict, new: dict) -> list[str]:
    lines = []
    for k in sorted(set(old) | set(new)):
        if old.get(k) != new.get(k):
            lines.append(f"{k}:\n  before: {str(old.get(k))[:400]!r}\n  after:  {str(new.get(k))[:400]!r}")
    return lines


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    g = ap.add_mutually_exclusive_group(required=True)
    g.add_argument("--write", metavar="SNAP.json")
    g.add_argument("--check", metavar="SNAP.json")
    g.add_argument("--against", metavar="REV")
    ap.add_argument("--root", default=str(ROOT), help=argparse.SUPPRESS)
    args = ap.parse_args()
    root = Path(args.root).resolve()
    _bootstrap(root)
    if args.against:
        with tempfile.TemporaryDirectory() as tmp:
            tree, snap = Path(tmp) / "tree", Path(tmp) / "before.json"
            subprocess.run(["git", "-C", str(ROOT), "worktree", "add", "--detach", "-q", str(tree), args.against],
                           check=True)
            try:
                subprocess.run([sys.executable, str(tree / "scripts/bit_identity.py") if
                                (tree / "scripts/bit_identity.py").exists() else str(Path(__file__).resolve()),
                                "--root", str(tree), "--write", str(snap)], check=True, cwd=str(tree))
                old = json.loads(snap.read_text())
            finally:
                subprocess.run(["git", "-C", str(ROOT), "worktree", "remove", "--force", str(tree)], check=True)
        new = record(root)
    elif args.write:
        Path(args.write).write_text(json.dumps(record(root), indent=0, sort_keys=True))
        print(f"recorded {args.write}")
        return 0
    else:
        old = json.loads(Path(args.check).read_text())
        new = record(root)
    diff = compare(old, new)
    for line in diff:
        print(line)
    print(f"{len(new)} values, {len(diff)} differ")
    return 1 if diff else 0


if __name__ == "__main__":
    sys.exit(main())
