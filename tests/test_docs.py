"""The docs a newcomer reads: a README of at most 200 lines, a module table that lists every
module, and links that lead somewhere."""

from __future__ import annotations

import re
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parent.parent
DOCS = ["README.md", "ARCHITECTURE.md", "bench/README.md", "backends/README.md", "examples/README.md"]


def test_readme_is_at_most_200_lines():
    assert len((ROOT / "README.md").read_text(encoding="utf-8").splitlines()) <= 200


def _named(table: str, path: Path) -> bool:
    """The module's path appears in the table, or its name does in a cell that starts with its
    directory (``sdflang/geometry/options.py``, ``cli.py``)."""
    rel = path.relative_to(ROOT).as_posix()
    if f"`{rel}`" in table:
        return True
    for line in table.splitlines():
        cell = line.split("|")[1] if line.startswith("|") else ""
        if f"`{path.parent.relative_to(ROOT).as_posix()}/" in cell and re.search(rf"`{re.escape(path.name)}`", cell):
            return True
        if "*" in cell:
            for pattern in re.findall(r"`([^`]*\*[^`]*)`", cell):
                if path.match(pattern) or Path(rel).match(pattern):
                    return True
    return False


def test_architecture_lists_every_module():
    table = (ROOT / "ARCHITECTURE.md").read_text(encoding="utf-8")
    modules = [p for p in sorted((ROOT / "sdflang").rglob("*.py")) + sorted((ROOT / "backends").rglob("*.py"))
               if "__pycache__" not in p.parts and p.name != "__init__.py"]
    modules += [p for p in sorted((ROOT / "backends").rglob("*")) if p.suffix in (".h", ".cl", ".glsl")]
    modules += sorted((ROOT / "scripts").glob("*"))
    missing = [p.relative_to(ROOT).as_posix() for p in modules if not _named(table, p)]
    assert not missing, f"ARCHITECTURE.md does not list: {missing}"


def test_bench_readme_lists_every_bench_script():
    text = (ROOT / "bench/README.md").read_text(encoding="utf-8")
    missing = [p.name for p in sorted((ROOT / "bench").glob("*.py")) if f"bench/{p.name}" not in text]
    assert not missing, f"bench/README.md does not describe: {missing}"


@pytest.mark.parametrize("doc", DOCS)
def test_relative_links_resolve(doc):
    path = ROOT / doc
    text = path.read_text(encoding="utf-8")
    broken = []
    for target in re.findall(r"\]\(([^)#\s]+)(?:#[^)]*)?\)", text):
        if "://" in target:
            continue
        if not (path.parent / target).exists():
            broken.append(target)
    assert not broken, f"{doc}: links to missing files: {broken}"
