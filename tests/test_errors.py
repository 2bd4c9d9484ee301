"""The error-case suite: one small program per user mistake, each with the diagnostic it must get.

Every case under tests/errors/ is either a file ``<case>.sdf`` or a directory ``<case>/`` holding
``main.sdf`` and the files it imports. The first line of the (main) file states the expectation:

    // expect: LINE:COL: error: <a substring of the message>
    // expect: lib.sdf:LINE:COL: error: ...      (the diagnostic is in another file of the case)
    // expect: LINE:COL: warning: ...            (a warning-only program: exit status 0)

Inputs that cannot carry such a header (empty, binary, not UTF-8) are the BYTE_CASES below,
written to a temporary directory by the test.

Each case runs ``sdfc check`` in-process, from the case's directory, and must print the
expected diagnostic first on stderr as ``FILE:LINE:COL: SEVERITY: MESSAGE``, followed by the
offending source line and a caret under the column; ``--json`` must report the same diagnostic.
No case may end in a traceback.
"""

from __future__ import annotations

import json
import re
from dataclasses import dataclass
from pathlib import Path

import pytest

from sdflang.cli import main

ERRORS = Path(__file__).resolve().parent / "errors"
MIN_CASES = 45

EXPECT = re.compile(
    r"^// expect: (?:(?P<file>[\w./-]+\.sdf):)?(?P<line>\d+):(?P<col>\d+): "
    r"(?P<severity>error|warning): (?P<message>\S.*)$"
)


@dataclass(frozen=True)
class Expect:
    line: int
    col: int
    severity: str
    message: str
    file: str | None = None  # relative to the case directory; None: the main file


@dataclass(frozen=True)
class Case:
    name: str
    directory: Path | None  # None for BYTE_CASES (written to tmp_path)
    main: str
    expect: Expect | None = None  # None: read from the main file's header
    data: bytes | None = None


# Inputs that cannot start with an `// expect:` line.
BYTE_CASES = {
    "empty_file": (b"", Expect(1, 1, "error", "empty file")),
    "whitespace_only_file": (b"  \n\t\n   \n", Expect(1, 1, "error", "empty file")),
    "nul_byte": (b"// a text file\nsdf a(p) = length(p)\x00 - 1.0;\n",
                 Expect(2, 21, "error", "contains a NUL byte")),
    "invalid_utf8": (b"// caf\xe9 au lait (latin-1)\nsdf a(p) = length(p) - 1.0;\n",
                     Expect(1, 7, "error", "not valid UTF-8")),
    "truncated_utf8_at_end": (b"sdf a(p) = length(p) - 1.0; // caf\xc3",
                              Expect(1, 35, "error", "not valid UTF-8")),
    "bom_then_type_error": (b"\xef\xbb\xbfsdf a(p) = length(p) + true;\n",
                            Expect(1, 24, "error", "'+' needs numbers, but this is a bool")),
}


def _collect() -> list[Case]:
    cases = []
    for p in sorted(ERRORS.iterdir()):
        if p.is_dir():
            cases.append(Case(p.name, p, "main.sdf"))
        elif p.suffix == ".sdf":
            cases.append(Case(p.stem, ERRORS, p.name))
    for name, (data, expect) in BYTE_CASES.items():
        cases.append(Case(name, None, f"{name}.sdf", expect, data))
    return cases


CASES = _collect()


def test_every_file_under_errors_is_a_case():
    """A misnamed file or a directory without main.sdf must not drop out of the suite silently."""
    for p in ERRORS.iterdir():
        if p.is_dir():
            assert (p / "main.sdf").is_file(), f"{p}: a multi-file case needs main.sdf"
        else:
            assert p.suffix == ".sdf", f"{p}: not an .sdf case"


def test_found_enough_cases():
    names = [c.name for c in CASES]
    assert len(names) == len(set(names)), "duplicate case names"
    assert len(CASES) >= MIN_CASES, f"only {len(CASES)} error cases found under {ERRORS}"


def _header(path: Path) -> Expect:
    first = path.read_text(encoding="utf-8").splitlines()[0]
    m = EXPECT.match(first)
    assert m, f"{path}: the first line must be '// expect: LINE:COL: error: MESSAGE', got {first!r}"
    return Expect(int(m["line"]), int(m["col"]), m["severity"], m["message"], m["file"])


def _source_line(path: Path, line: int) -> str:
    text = path.read_bytes().decode("utf-8", errors="replace").removeprefix("\ufeff")
    lines = text.split("\n")
    return lines[line - 1] if line <= len(lines) else ""


def _run(args, capsys):
    rc = main(args)
    captured = capsys.readouterr()
    return rc, captured.out, captured.err


@pytest.mark.parametrize("case", CASES, ids=[c.name for c in CASES])
def test_error_case(case: Case, tmp_path, monkeypatch, capsys):
    if case.data is not None:
        directory = tmp_path
        (directory / case.main).write_bytes(case.data)
        expect = case.expect
    else:
        directory = case.directory
        expect = _header(directory / case.main)
    monkeypatch.chdir(directory)
    shown = expect.file or case.main  # files are reported relative to the working directory

    rc, out, err = _run(["check", case.main], capsys)
    assert "Traceback" not in out + err
    assert rc == (1 if expect.severity == "error" else 0), f"exit status {rc}; stderr:\n{err}"

    lines = err.splitlines()
    assert len(lines) >= 3, f"expected a located diagnostic, got stderr:\n{err}"
    head = f"{shown}:{expect.line}:{expect.col}: {expect.severity}: "
    assert lines[0].startswith(head), f"expected {head}...\n got {lines[0]}"
    assert expect.message in lines[0][len(head):], f"expected the message to contain {expect.message!r}"

    source = _source_line(directory / shown, expect.line).expandtabs(1)
    if case.data is None:
        assert lines[1] == "    " + source, "the second line must be the offending source line"
    else:
        assert lines[1].startswith("    " + source[: expect.col - 1]), "the second line must be the source line"
    caret = lines[2]
    assert caret.startswith("    " + " " * (expect.col - 1) + "^"), f"caret not under column {expect.col}:\n{err}"
    assert set(caret.strip()) == {"^"}, f"the third line must be a caret line, got {caret!r}"
    if expect.severity == "warning":
        assert ": error: " not in err

    rc_json, out_json, err_json = _run(["check", case.main, "--json"], capsys)
    assert "Traceback" not in out_json + err_json
    assert rc_json == rc
    report = json.loads(out_json)
    found = [
        d for d in report["diagnostics"]
        if d.get("severity") == expect.severity and d.get("line") == expect.line
        and d.get("column") == expect.col and d.get("file") == shown
    ]
    assert found, f"no {expect.severity} at {shown}:{expect.line}:{expect.col} in {report['diagnostics']}"
    assert any(expect.message in d["message"] for d in found)


def test_long_expression_does_not_crash(tmp_path, monkeypatch, capsys):
    """A long (generated) sum is an ordinary program: it must compile, not hit Python's recursion limit."""
    src = "sdf a(p) = length(p)" + " + 0.001" * 1500 + " - 1.0;\n"
    (tmp_path / "long.sdf").write_text(src)
    monkeypatch.chdir(tmp_path)
    try:
        rc, out, err = _run(["check", "long.sdf"], capsys)
    except RecursionError:
        pytest.fail("sdfc check crashed with RecursionError on a 1500-term sum")
    assert rc == 0, err
    assert "Traceback" not in out + err
