"""The code's size rules, checked: no Python file over 800 lines, no function over 120 lines unless
a comment at its start says why ("Over 120 lines on purpose: ...")."""

from __future__ import annotations

import ast
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
FOLDERS = ("sdflang", "backends", "tests", "bench", "scripts")
FILE_LINES, FUNCTION_LINES = 800, 120
WHY = "Over 120 lines on purpose"


def _python_files() -> list[Path]:
    return sorted(p for d in FOLDERS for p in (ROOT / d).rglob("*.py"))


def test_no_python_file_is_over_800_lines():
    files = _python_files()
    assert len(files) > 50  # (the walk finds the tree)
    over = {str(p.relative_to(ROOT)): n for p in files if (n := len(p.read_text(encoding="utf-8").splitlines())) > FILE_LINES}
    assert not over, f"over {FILE_LINES} lines: {over}"


def test_no_function_is_over_120_lines_without_saying_why():
    over = []
    for p in _python_files():
        text = p.read_text(encoding="utf-8")
        lines = text.splitlines()
        for node in ast.walk(ast.parse(text)):
            if not isinstance(node, (ast.FunctionDef, ast.AsyncFunctionDef)):
                continue
            if node.end_lineno - node.lineno + 1 <= FUNCTION_LINES:
                continue
            start = node.body[1].lineno if isinstance(node.body[0], ast.Expr) and len(node.body) > 1 else node.body[0].lineno
            head = "\n".join(lines[node.lineno - 1:start + 2])  # the signature, the docstring and the first lines
            if WHY not in head:
                over.append(f"{p.relative_to(ROOT)}:{node.lineno} {node.name} ({node.end_lineno - node.lineno + 1} lines)")
    assert not over, "functions over 120 lines without a comment saying why:\n" + "\n".join(over)


def test_backends_readme_line_counts_are_the_files():
    """backends/README.md's table and its 'Today's targets take ...' sentence give real line counts."""
    import re

    text = (ROOT / "backends" / "README.md").read_text(encoding="utf-8")

    def count(name: str) -> int:
        return len((ROOT / "backends" / name).read_text(encoding="utf-8").splitlines())

    rows = re.findall(r"^\| `([\w/.]+)` \| (\d+) \|", text, flags=re.M)
    assert len(rows) >= 12
    for name, n in rows:
        assert int(n) == count(name), f"backends/README.md says {name} has {n} lines; it has {count(name)}"
    prose = re.search(r"Today's targets take (\d+) \(C\), (\d+) \(OpenCL\), (\d+) \(GLSL[^)]*\), (\d+) \(CUDA[^)]*\)\s+and (\d+) \(WGSL\)",
                      text)
    assert prose is not None
    files = ["target_c.py", "target_opencl.py", "target_glsl.py", "target_cuda.py", "target_wgsl.py"]
    assert [int(x) for x in prose.groups()] == [count(f) for f in files]
