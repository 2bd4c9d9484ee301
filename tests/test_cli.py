"""The `sdfc` command line, whose interface users rely on: options, outputs, exit codes and messages.

Most tests call `sdflang.cli.main` in-process (capsys captures stdout and stderr); one runs the
installed console script to prove the entry point exists. Values from `sdfc eval` are compared with
independent numpy formulas of the example programs, not with the evaluator itself.
"""

from __future__ import annotations

import io
import json
import math
import re
import shutil
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

import sdflang
from sdflang.cli import main
from sdflang.lipschitz import analyze

ROOT = Path(__file__).resolve().parent.parent
EXAMPLES = ROOT / "examples"
HELLO = EXAMPLES / "hello.sdf"
GYROID_1D = EXAMPLES / "dataset" / "gyroid_1d.sdf"
GYROID_5D = EXAMPLES / "dataset" / "gyroid_5d.sdf"
POROUS_28D = EXAMPLES / "dataset" / "porous_28d.sdf"
ALL_EXAMPLES = sorted(EXAMPLES.rglob("*.sdf"))


def sdfc(capsys, *argv) -> tuple[int, str, str]:
    """Run `sdfc ARGV...` in-process; argparse exits become their exit status."""
    capsys.readouterr()
    try:
        rc = main([str(a) for a in argv])
    except SystemExit as exc:
        rc = exc.code if isinstance(exc.code, int) else (0 if exc.code is None else 1)
    out, err = capsys.readouterr()
    assert "Traceback" not in out + err
    return rc, out, err


def assert_user_error(rc: int, out: str, err: str, *fragments: str) -> str:
    """Exit 1 with one clear `sdfc: error:` line holding every fragment; returns that line."""
    assert rc == 1, (rc, out, err)
    assert "Traceback" not in err
    lines = [ln for ln in err.splitlines() if ln.startswith("sdfc: error: ")]
    assert lines, f"no 'sdfc: error:' line in stderr:\n{err}"
    line = lines[0]
    for frag in fragments:
        assert frag in line, f"{frag!r} not in {line!r}"
    return line


# --- independent formulas of the example programs ---------------------------------------------
def gyroid(q):
    s, c = np.sin(q), np.cos(q)
    return s[:, 0] * c[:, 1] + s[:, 1] * c[:, 2] + s[:, 2] * c[:, 0]


def hello_ball(p, radius=1.0):
    return np.linalg.norm(p, axis=1) - radius


def hello_shell(p, radius=1.0, period=0.25, wall=0.05):
    k = 2.0 * math.pi / period
    return np.maximum(np.linalg.norm(p, axis=1) - radius, np.abs(gyroid(p * k)) / k - wall)


def gyroid_5d(p, eta=100.0, a=(7.0, 10.0, 15.0), t=1.2):
    k = 2.0 * math.pi / np.asarray(a, dtype=np.float64)
    x = p * eta
    r = (np.sin(k[0] * x[:, 0]) * np.cos(k[1] * x[:, 1]) + np.sin(k[1] * x[:, 1]) * np.cos(k[2] * x[:, 2])
         + np.sin(k[2] * x[:, 2]) * np.cos(k[0] * x[:, 0]) + t)
    return r / eta


def source_mat3(path: Path, name: str) -> np.ndarray:
    """The mat3(...) default of a param as written in the source: nine numbers, row-major."""
    m = re.search(rf"param {name}: mat3 = mat3\(([^)]*)\)", path.read_text())
    assert m, f"no mat3 param {name} in {path}"
    return np.array([float(x) for x in m.group(1).split(",")]).reshape(3, 3)


def porous_28d(p, T1, T2, T3, eta=30.0):
    def nu(x):
        s = np.sin(x[:, 0]) * np.cos(x[:, 1]) + np.sin(x[:, 1]) * np.cos(x[:, 2]) + np.sin(x[:, 2]) * np.cos(x[:, 0])
        return s * s

    def w(x):
        s = np.sin(x[:, 0]) * np.sin(x[:, 1]) + np.sin(x[:, 1]) * np.sin(x[:, 2]) + np.sin(x[:, 2]) * np.sin(x[:, 0])
        return s * s

    def apply(T):  # eta * T * p with T row-major: (M v)_i = sum_j M_ij v_j
        return (eta * p) @ np.asarray(T).T

    return np.minimum(0.1, nu(apply(T1)) + w(apply(T2)) * nu(apply(T3))) / eta


# --- fixtures ------------------------------------------------------------------------------------
@pytest.fixture
def pts(tmp_path):
    """Point files: float32 and float64 (N, 3) and a few broken ones."""
    rng = np.random.default_rng(7)
    p64 = rng.uniform(-1.2, 1.2, (64, 3))
    small = rng.uniform(-0.1, 0.1, (32, 3))
    files = {
        "p64": p64, "p32": p64.astype(np.float32), "small64": small, "small32": small.astype(np.float32),
        "n2": np.zeros((5, 2)), "flat": np.zeros(3), "int": np.zeros((5, 3), dtype=np.int64),
        "f16": np.zeros((5, 3), dtype=np.float16), "big_endian": p64.astype(">f8"), "empty": np.zeros((0, 3)),
    }
    paths = {}
    for name, arr in files.items():
        paths[name] = tmp_path / f"{name}.npy"
        np.save(paths[name], arr)
    paths["npz"] = tmp_path / "archive.npz"
    np.savez(paths["npz"], points=p64)
    paths["garbage"] = tmp_path / "garbage.npy"
    paths["garbage"].write_bytes(b"this is not an npy file")
    return paths


def load_out(path: Path) -> np.ndarray:
    assert path.is_file(), f"{path} was not written"
    return np.load(path)


def no_temp_files(directory: Path) -> None:
    left = [p.name for p in directory.iterdir() if p.name.startswith(".sdfc-")]
    assert not left, f"temporary files left behind: {left}"


# ==================================================================================================
# --version, --help, usage errors
# ==================================================================================================
def test_version(capsys):
    rc, out, err = sdfc(capsys, "--version")
    assert rc == 0
    assert out.strip() == f"sdfc {sdflang.__version__}"
    version = re.search(r'^version = "([^"]+)"', (ROOT / "pyproject.toml").read_text(), re.M).group(1)
    assert sdflang.__version__ == version


def test_help_lists_the_commands(capsys):
    rc, out, err = sdfc(capsys, "--help")
    assert rc == 0
    assert out.startswith("usage: sdfc")
    assert "check" in out and "eval" in out and "--version" in out


@pytest.mark.parametrize("command, options", [
    ("check", ["--json", "FILE"]),
    ("eval", ["--points", "-o", "--output", "--entry", "--set", "--double", "--backend", "FILE"]),
])
def test_subcommand_help(capsys, command, options):
    rc, out, err = sdfc(capsys, command, "--help")
    assert rc == 0
    assert out.startswith(f"usage: sdfc {command}")
    for opt in options:
        assert opt in out


@pytest.mark.parametrize("argv", [[], ["frobnicate"], ["eval", str(HELLO)], ["eval", str(HELLO), "--points", "x.npy"]])
def test_usage_errors_exit_2_with_usage(capsys, argv):
    rc, out, err = sdfc(capsys, *argv)
    assert rc == 2
    assert "usage: sdfc" in err and "error:" in err


# ==================================================================================================
# sdfc check
# ==================================================================================================
def test_check_ok_summary(capsys, monkeypatch):
    monkeypatch.chdir(ROOT)
    rc, out, err = sdfc(capsys, "check", "examples/hello.sdf")
    assert rc == 0
    assert re.fullmatch(r"examples/hello\.sdf: ok: 2 entries \(shell, ball\), 3 params, \d+ IR nodes\n"
                        r"  shell: Lipschitz bound [0-9.]+ at the default params\n"
                        r"  ball: Lipschitz bound 1 at the default params\n", out), out
    assert err == ""
    rc, out, err = sdfc(capsys, "check", "examples/dataset/gyroid_1d.sdf")
    assert rc == 0
    assert re.fullmatch(r"examples/dataset/gyroid_1d\.sdf: ok: 1 entry \(gyroid_1d\), 1 param, \d+ IR nodes\n"
                        r"  gyroid_1d: Lipschitz bound 1\.73205 at the default params\n", out), out


@pytest.mark.parametrize("path", ALL_EXAMPLES, ids=lambda p: p.name)
def test_check_every_example(capsys, path):
    rc, out, err = sdfc(capsys, "check", path)
    assert rc == 0, err
    assert out.startswith(f"{path}: ok: ")


def test_check_warnings_go_to_stderr(capsys, tmp_path):
    src = tmp_path / "warn.sdf"
    src.write_text("param r: float = 1.0;\nparam u: float = 2.0;\nsdf s(p) = length(p) - r;\n")
    rc, out, err = sdfc(capsys, "check", src)
    assert rc == 0
    assert out.startswith(f"{src}: ok: 1 entry (s), 2 params")
    assert err.startswith(f"{src}:2:7: warning: param 'u' does not affect any sdf entry")
    assert "error" not in err


def test_check_errors_are_located_on_stderr(capsys, tmp_path):
    src = tmp_path / "bad.sdf"
    src.write_text("param r: float = 1.0;\nsdf s(p) = length(p) - qq;\n")
    rc, out, err = sdfc(capsys, "check", src)
    assert rc == 1
    assert out == ""
    lines = err.splitlines()
    assert lines[0] == f"{src}:2:24: error: unknown name 'qq'"
    assert lines[1].strip() == "sdf s(p) = length(p) - qq;"
    assert lines[2].strip() == "^^"


@pytest.mark.parametrize("make, fragment", [
    (lambda d: d / "missing.sdf", "cannot read"),
    (lambda d: d, "it is a directory"),
], ids=["missing", "directory"])
def test_check_unreadable_file(capsys, tmp_path, make, fragment):
    path = make(tmp_path)
    rc, out, err = sdfc(capsys, "check", path)
    assert_user_error(rc, out, err, f"'{path}'", fragment)
    rc, out, err = sdfc(capsys, "check", path, "--json")
    assert rc == 1
    report = json.loads(out)
    assert report["entries"] == []
    assert [d["severity"] for d in report["diagnostics"]] == ["error"]
    assert fragment in report["diagnostics"][0]["message"]


def test_check_json_schema_for_every_example(capsys):
    for path in ALL_EXAMPLES:
        rc, out, err = sdfc(capsys, "check", path, "--json")
        assert rc == 0, (path, err)
        report = json.loads(out)
        prog = sdflang.load(path)
        assert set(report) == {"file", "entries", "diagnostics"}
        assert report["file"] == str(path)
        assert [e["name"] for e in report["entries"]] == [e.name for e in prog.entries]
        assert isinstance(report["diagnostics"], list)
        for entry in report["entries"]:
            assert set(entry) == {"name", "lipschitz", "params"}
            bound = analyze(prog, entry["name"]).lipschitz
            assert entry["lipschitz"] == bound and (bound is None or bound > 0)
            assert [p["name"] for p in entry["params"]] == [p.name for p in prog.params]
            for p, info in zip(entry["params"], prog.params):
                assert set(p) == {"name", "type", "default", "min", "max", "field"}
                assert p["type"] == str(info.type)
                shape = {"float": (), "vec2": (2,), "vec3": (3,), "mat3": (3, 3)}[p["type"]]
                assert np.shape(p["default"]) == shape
                if info.lo is None:
                    assert p["min"] is None and p["max"] is None


def test_check_json_porous_28d_mat3_is_row_major(capsys):
    rc, out, err = sdfc(capsys, "check", POROUS_28D, "--json")
    assert rc == 0
    (entry,) = json.loads(out)["entries"]
    assert entry["name"] == "porous_28d" and entry["lipschitz"] > 0
    params = {p["name"]: p for p in entry["params"]}
    assert list(params) == ["eta", "T1", "T2", "T3"]
    assert params["eta"] == {"name": "eta", "type": "float", "default": 30.0, "min": 1.0, "max": 100.0, "field": "eta"}
    for name in ("T1", "T2", "T3"):
        p = params[name]
        assert p["type"] == "mat3"
        assert p["default"] == source_mat3(POROUS_28D, name).tolist()  # rows as written in the source
        assert p["min"] == -4.0 and p["max"] == 7.0
    assert params["T1"]["default"] == [[1.0, 2.0, -1.0], [0.5, 3.0, 1.5], [-2.0, 1.0, 4.0]]


def test_check_json_vec3_default_is_a_list(capsys):
    rc, out, err = sdfc(capsys, "check", GYROID_5D, "--json")
    assert rc == 0
    report = json.loads(out)
    assert report["entries"][0]["lipschitz"] > 0
    report["entries"][0]["lipschitz"] = None
    assert report == {
        "file": str(GYROID_5D),
        "entries": [{"name": "gyroid_5d", "lipschitz": None, "params": [
            {"name": "eta", "type": "float", "default": 100.0, "min": 1.0, "max": 500.0, "field": "eta"},
            {"name": "a", "type": "vec3", "default": [7.0, 10.0, 15.0], "min": 1.0, "max": 20.0, "field": "a"},
            {"name": "t", "type": "float", "default": 1.2, "min": -10.0, "max": 10.0, "field": "t"},
        ]}],
        "diagnostics": [],
    }


def test_check_json_params_without_range_and_warnings(capsys, tmp_path):
    src = tmp_path / "noranges.sdf"
    src.write_text(
        "param r: float = 1.5;\n"
        "param v: vec3 = vec3(1, 2, 3);\n"
        "param M: mat3 = mat3(2.0);\n"
        "param b: vec3 = vec3(0.5) in [vec3(0.0, 0.0, 0.0), vec3(1.0, 2.0, 3.0)];\n"
        "param unused: float = 0.0;\n"
        "sdf s(p) = length(M * p - v * b) - r;\n"
        "sdf t(p) = s_helper(p);\n"
        "fn s_helper(p: vec3) = p.x;\n"
    )
    rc, out, err = sdfc(capsys, "check", src, "--json")
    assert rc == 0
    report = json.loads(out)
    assert [e["name"] for e in report["entries"]] == ["s", "t"]
    params = report["entries"][0]["params"]
    assert report["entries"][1]["params"] == params  # every entry lists the program's params
    assert params[0] == {"name": "r", "type": "float", "default": 1.5, "min": None, "max": None, "field": "r"}
    assert params[1] == {"name": "v", "type": "vec3", "default": [1.0, 2.0, 3.0], "min": None, "max": None, "field": "v"}
    assert params[2] == {"name": "M", "type": "mat3", "default": [[2.0, 0.0, 0.0], [0.0, 2.0, 0.0], [0.0, 0.0, 2.0]],
                         "min": None, "max": None, "field": "M"}
    assert params[3] == {"name": "b", "type": "vec3", "default": [0.5, 0.5, 0.5], "min": [0.0, 0.0, 0.0],
                         "max": [1.0, 2.0, 3.0], "field": "b"}
    (warning,) = report["diagnostics"]
    assert warning["severity"] == "warning"
    assert warning["message"] == "param 'unused' does not affect any sdf entry"
    assert (warning["line"], warning["column"]) == (5, 7)
    assert warning["file"] == str(src)


def test_check_json_with_errors(capsys, tmp_path):
    src = tmp_path / "bad.sdf"
    src.write_text("param r: float = 1.0;\nsdf s(p) = length(p) - qq;\nsdf t(p) = bogus(p);\n")
    rc, out, err = sdfc(capsys, "check", src, "--json")
    assert rc == 1
    report = json.loads(out)
    assert set(report) == {"file", "entries", "diagnostics"}
    assert report["file"] == str(src)
    assert report["entries"] == []
    errors = [d for d in report["diagnostics"] if d["severity"] == "error"]
    assert len(errors) == 2
    for d in errors:
        assert {"severity", "line", "column", "message"} <= set(d)
        assert isinstance(d["line"], int) and isinstance(d["column"], int)
    assert (errors[0]["line"], errors[0]["column"], errors[0]["message"]) == (2, 24, "unknown name 'qq'")
    assert errors[1]["line"] == 3 and "bogus" in errors[1]["message"]


def test_check_json_syntax_error(capsys, tmp_path):
    src = tmp_path / "syntax.sdf"
    src.write_text("sdf s(p) = 1.0 +;\n")
    rc, out, err = sdfc(capsys, "check", src, "--json")
    assert rc == 1
    (d,) = json.loads(out)["diagnostics"]
    assert d["severity"] == "error" and (d["line"], d["column"]) == (1, 17)
    assert d["message"].startswith("unexpected ';'")


class FakeStdin:
    """What sdfc reads for FILE '-': sys.stdin.buffer."""

    def __init__(self, data: bytes):
        self.buffer = io.BytesIO(data)


def test_check_reads_stdin(capsys, monkeypatch):
    monkeypatch.setattr(sys, "stdin", FakeStdin(b"param r: float = 2.0;\nsdf s(p) = length(p) - r;\n"))
    rc, out, err = sdfc(capsys, "check", "-")
    assert rc == 0
    assert ": ok: 1 entry (s), 1 param" in out
    monkeypatch.setattr(sys, "stdin", FakeStdin(b"sdf s(p) = length(p) - r;\n"))
    rc, out, err = sdfc(capsys, "check", "-")
    assert rc == 1
    assert err.startswith("<stdin>:1:24: error: unknown name 'r'")
    monkeypatch.setattr(sys, "stdin", FakeStdin(b"sdf s(p) = length(p) - 1.0;\n"))
    rc, out, err = sdfc(capsys, "check", "-", "--json")
    assert rc == 0
    assert [e["name"] for e in json.loads(out)["entries"]] == ["s"]
    monkeypatch.setattr(sys, "stdin", FakeStdin(b"sdf s(p) = \xff;\n"))
    rc, out, err = sdfc(capsys, "check", "-")
    assert rc == 1 and err.startswith("<stdin>:1:12: error: file is not valid UTF-8")


def test_installed_console_script(tmp_path):
    exe = ROOT / ".venv" / "bin" / "sdfc"
    exe = str(exe) if exe.exists() else shutil.which("sdfc")
    assert exe, "the sdfc console script is not installed"
    proc = subprocess.run([exe, "check", "examples/dataset/gyroid_1d.sdf", "--json"], cwd=ROOT,
                          capture_output=True, text=True, timeout=60)
    assert proc.returncode == 0, proc.stderr
    report = json.loads(proc.stdout)
    assert report["file"] == "examples/dataset/gyroid_1d.sdf"
    assert report["entries"] == [{"name": "gyroid_1d", "lipschitz": analyze(sdflang.load(ROOT / "examples/dataset/gyroid_1d.sdf")).lipschitz,
                                  "params": [{"name": "eta", "type": "float", "default": 100.0, "min": 1.0, "max": 500.0,
                                              "field": "eta"}]}]
    proc = subprocess.run([exe, "check", str(tmp_path / "missing.sdf")], capture_output=True, text=True, timeout=60)
    assert proc.returncode == 1
    assert proc.stderr.startswith("sdfc: error: cannot read") and "Traceback" not in proc.stderr


# ==================================================================================================
# sdfc eval: values
# ==================================================================================================
@pytest.mark.parametrize("points", ["p32", "p64"])
def test_eval_default_entry_is_the_first(capsys, tmp_path, pts, points):
    out_path = tmp_path / "out.npy"
    rc, out, err = sdfc(capsys, "eval", HELLO, "--points", pts[points], "-o", out_path)
    assert rc == 0, err
    values = load_out(out_path)
    assert values.shape == (64,) and values.dtype == np.float32
    p = np.load(pts[points]).astype(np.float64)
    np.testing.assert_allclose(values, hello_shell(p), rtol=0, atol=2e-5)
    no_temp_files(tmp_path)


@pytest.mark.parametrize("points", ["p32", "p64"])
def test_eval_double(capsys, tmp_path, pts, points):
    out_path = tmp_path / "out.npy"
    rc, out, err = sdfc(capsys, "eval", HELLO, "--points", pts[points], "-o", out_path, "--double")
    assert rc == 0, err
    values = load_out(out_path)
    assert values.shape == (64,) and values.dtype == np.float64
    p = np.load(pts[points]).astype(np.float64)
    np.testing.assert_allclose(values, hello_shell(p), rtol=1e-12, atol=1e-12)


def test_eval_entry_selects_ball(capsys, tmp_path, pts):
    out_path = tmp_path / "ball.npy"
    rc, out, err = sdfc(capsys, "eval", HELLO, "--entry", "ball", "--points", pts["p64"], "-o", out_path, "--double")
    assert rc == 0, err
    np.testing.assert_allclose(load_out(out_path), hello_ball(np.load(pts["p64"])), rtol=1e-14, atol=1e-14)
    rc, out, err = sdfc(capsys, "eval", HELLO, "--entry", "shell", "--points", pts["p64"], "-o", out_path, "--double")
    assert rc == 0
    np.testing.assert_allclose(load_out(out_path), hello_shell(np.load(pts["p64"])), rtol=1e-12, atol=1e-12)


def test_eval_set_float(capsys, tmp_path, pts):
    out_path = tmp_path / "out.npy"
    rc, out, err = sdfc(capsys, "eval", HELLO, "--entry", "ball", "--set", "radius=1.5",
                        "--points", pts["p32"], "-o", out_path)
    assert rc == 0, err
    values = load_out(out_path)
    assert values.dtype == np.float32
    np.testing.assert_allclose(values, hello_ball(np.load(pts["p32"]).astype(np.float64), 1.5), atol=1e-6)
    rc, out, err = sdfc(capsys, "eval", HELLO, "--set", "radius=0.5", "--set", "period=0.5", "--set", "wall=0.1",
                        "--points", pts["p64"], "-o", out_path, "--double")
    assert rc == 0, err
    np.testing.assert_allclose(load_out(out_path), hello_shell(np.load(pts["p64"]), 0.5, 0.5, 0.1), atol=1e-12)


@pytest.mark.parametrize("bound", ["radius=0.1", "radius=2", "radius=2.0", "wall=0"])
def test_eval_set_accepts_the_range_bounds(capsys, tmp_path, pts, bound):
    out_path = tmp_path / "out.npy"
    rc, out, err = sdfc(capsys, "eval", HELLO, "--set", bound, "--points", pts["p32"], "-o", out_path)
    assert rc == 0, err
    assert load_out(out_path).shape == (64,)


def test_eval_set_vec3(capsys, tmp_path, pts):
    out_path = tmp_path / "out.npy"
    p = np.load(pts["small64"])
    rc, out, err = sdfc(capsys, "eval", GYROID_5D, "--set", "a=7,10,15", "--points", pts["small64"], "-o", out_path,
                        "--double")
    assert rc == 0, err
    default = load_out(out_path)
    np.testing.assert_allclose(default, gyroid_5d(p), rtol=1e-10, atol=1e-13)
    rc, out, err = sdfc(capsys, "eval", GYROID_5D, "--set", "a=6, 12.5, 19", "--set", "t=-2",
                        "--points", pts["small64"], "-o", out_path, "--double")
    assert rc == 0, err
    np.testing.assert_allclose(load_out(out_path), gyroid_5d(p, a=(6.0, 12.5, 19.0), t=-2.0), rtol=1e-10, atol=1e-13)
    rc, out, err = sdfc(capsys, "eval", GYROID_5D, "--set", "a=7,10,15", "--points", pts["small32"], "-o", out_path)
    assert rc == 0, err
    values = load_out(out_path)
    assert values.dtype == np.float32
    np.testing.assert_allclose(values, gyroid_5d(np.load(pts["small32"]).astype(np.float64)), rtol=0, atol=2e-6)


def test_eval_set_mat3_row_major(capsys, tmp_path, pts):
    out_path = tmp_path / "out.npy"
    p = np.load(pts["small64"])
    T1, T2, T3 = (source_mat3(POROUS_28D, n) for n in ("T1", "T2", "T3"))
    rc, out, err = sdfc(capsys, "eval", POROUS_28D, "--points", pts["small64"], "-o", out_path, "--double")
    assert rc == 0, err
    np.testing.assert_allclose(load_out(out_path), porous_28d(p, T1, T2, T3), rtol=1e-10, atol=1e-13)
    new_T1 = np.array([[2.0, -1.0, 0.5], [3.0, 1.0, -4.0], [0.0, 6.5, 1.0]])
    nine = ",".join(repr(float(x)) for x in new_T1.reshape(-1))
    rc, out, err = sdfc(capsys, "eval", POROUS_28D, "--set", f"T1={nine}", "--set", "eta=20",
                        "--points", pts["small64"], "-o", out_path, "--double")
    assert rc == 0, err
    got = load_out(out_path)
    np.testing.assert_allclose(got, porous_28d(p, new_T1, T2, T3, eta=20.0), rtol=1e-10, atol=1e-13)
    assert not np.allclose(got, porous_28d(p, new_T1.T, T2, T3, eta=20.0))  # really row-major, not columns


def test_eval_backend_numpy(capsys, tmp_path, pts):
    a, b = tmp_path / "a.npy", tmp_path / "b.npy"
    assert sdfc(capsys, "eval", HELLO, "--points", pts["p64"], "-o", a)[0] == 0
    rc, out, err = sdfc(capsys, "eval", HELLO, "--backend", "numpy", "--points", pts["p64"], "-o", b)
    assert rc == 0, err
    np.testing.assert_array_equal(load_out(a), load_out(b))


def test_eval_empty_points(capsys, tmp_path, pts):
    out_path = tmp_path / "out.npy"
    rc, out, err = sdfc(capsys, "eval", HELLO, "--points", pts["empty"], "-o", out_path)
    assert rc == 0, err
    values = load_out(out_path)
    assert values.shape == (0,) and values.dtype == np.float32


def test_eval_big_endian_float64_points(capsys, tmp_path, pts):
    """A '>f8' .npy file holds float64 points like any other (numpy writes them on big-endian hosts)."""
    out_path = tmp_path / "out.npy"
    rc, out, err = sdfc(capsys, "eval", HELLO, "--entry", "ball", "--points", pts["big_endian"], "-o", out_path,
                        "--double")
    assert rc == 0, err
    np.testing.assert_allclose(load_out(out_path), hello_ball(np.load(pts["p64"])), rtol=1e-14, atol=1e-14)


def test_eval_reads_program_from_stdin(capsys, monkeypatch, tmp_path, pts):
    monkeypatch.setattr(sys, "stdin", FakeStdin(b"param r: float = 0.5;\nsdf s(p) = length(p) - r;\n"))
    out_path = tmp_path / "out.npy"
    rc, out, err = sdfc(capsys, "eval", "-", "--points", pts["p64"], "-o", out_path, "--double", "--set", "r=0.25")
    assert rc == 0, err
    np.testing.assert_allclose(load_out(out_path), hello_ball(np.load(pts["p64"]), 0.25), atol=1e-14)


def test_eval_warnings_go_to_stderr(capsys, tmp_path, pts):
    src = tmp_path / "warn.sdf"
    src.write_text("param u: float = 2.0;\nsdf s(p) = length(p);\n")
    out_path = tmp_path / "out.npy"
    rc, out, err = sdfc(capsys, "eval", src, "--points", pts["p64"], "-o", out_path)
    assert rc == 0
    assert err.startswith(f"{src}:1:7: warning: param 'u' does not affect any sdf entry")
    assert load_out(out_path).shape == (64,)


# ==================================================================================================
# sdfc eval: errors -- exit 1, one clear `sdfc: error:` line, no traceback, no output file
# ==================================================================================================
EVAL_ERRORS = [
    # (id, program, extra argv, points key, fragments of the error line)
    ("unknown_entry", HELLO, ["--entry", "nope"], "p32", ["no sdf entry 'nope'", "(entries: shell, ball)"]),
    ("entry_typo", HELLO, ["--entry", "bal"], "p32", ["no sdf entry 'bal'", "did you mean 'ball'?", "shell, ball"]),
    ("unknown_set_name", HELLO, ["--set", "radiu=1"], "p32", ["no param 'radiu'", "did you mean 'radius'?"]),
    ("set_name_no_params", GYROID_1D, ["--set", "zeta=1"], "p32", ["no param 'zeta'", "did you mean 'eta'?"]),
    ("float_given_two", HELLO, ["--set", "radius=1,2"], "p32", ["'radius'", "float", "got 2"]),
    ("vec3_given_two", GYROID_5D, ["--set", "a=7,10"], "p32", ["'a'", "vec3", "3 numbers", "got 2"]),
    ("vec3_given_four", GYROID_5D, ["--set", "a=7,10,15,1"], "p32", ["'a'", "vec3", "got 4"]),
    ("mat3_given_eight", POROUS_28D, ["--set", "T1=1,2,3,4,5,6,1,2"], "p32", ["'T1'", "mat3", "9 numbers", "got 8"]),
    ("mat3_given_three", POROUS_28D, ["--set", "T1=1,2,3"], "p32", ["'T1'", "mat3", "got 3"]),
    ("non_numeric", HELLO, ["--set", "radius=abc"], "p32", ["radius=abc", "'abc' is not a number"]),
    ("non_numeric_component", GYROID_5D, ["--set", "a=7,x,15"], "p32", ["a=7,x,15", "not a number"]),
    ("empty_value", HELLO, ["--set", "radius="], "p32", ["radius=", "not a number"]),
    ("no_equals", HELLO, ["--set", "radius"], "p32", ["'radius'", "expected NAME=VALUE"]),
    ("no_name", HELLO, ["--set", "=1"], "p32", ["expected NAME=VALUE"]),
    ("nan", HELLO, ["--set", "radius=nan"], "p32", ["radius=nan", "finite"]),
    ("inf", HELLO, ["--set", "radius=1e999"], "p32", ["finite"]),
    ("above_range", HELLO, ["--set", "radius=5"], "p32", ["radius", "5", "outside the declared range [0.1, 2]"]),
    ("below_range", HELLO, ["--set", "wall=-0.01"], "p32", ["wall", "-0.01", "outside the declared range [0, 0.5]"]),
    ("just_above_range", HELLO, ["--set", "radius=2.0000001"], "p32", ["2.0000001", "outside the declared range"]),
    ("vec3_component_out_of_range", GYROID_5D, ["--set", "a=7,10,25"], "p32", ["component 2", "25", "[1, 20]"]),
    ("mat3_component_out_of_range", POROUS_28D, ["--set", "T1=1,2,3,4,5,6,7,8,9"], "p32", ["T1", "component 7", "8", "[-4, 7]"]),
    ("missing_points", HELLO, [], "missing", ["--points", "missing.npy", "no such file"]),
    ("points_n2", HELLO, [], "n2", ["--points", "(N, 3)", "(5, 2)"]),
    ("points_1d", HELLO, [], "flat", ["--points", "(N, 3)", "(3,)"]),
    ("points_int", HELLO, [], "int", ["--points", "float32 or float64", "int64"]),
    ("points_float16", HELLO, [], "f16", ["--points", "float32 or float64", "float16"]),
    ("points_npz", HELLO, [], "npz", ["--points", "archive.npz", ".npz"]),
    ("points_garbage", HELLO, [], "garbage", ["--points", "garbage.npy", "not a readable .npy"]),
    ("points_directory", HELLO, [], "dir", ["--points"]),
]


@pytest.mark.parametrize("program, extra, points, fragments", [c[1:] for c in EVAL_ERRORS], ids=[c[0] for c in EVAL_ERRORS])
def test_eval_user_errors(capsys, tmp_path, pts, program, extra, points, fragments):
    points_path = {"missing": tmp_path / "missing.npy", "dir": tmp_path}.get(points) or pts[points]
    out_path = tmp_path / "out.npy"
    rc, out, err = sdfc(capsys, "eval", program, "--points", points_path, "-o", out_path, *extra)
    assert_user_error(rc, out, err, *fragments)
    assert not out_path.exists(), "the output file was created by a failed eval"
    no_temp_files(tmp_path)


def test_eval_failure_leaves_an_existing_output_untouched(capsys, tmp_path, pts):
    out_path = tmp_path / "out.npy"
    np.save(out_path, np.arange(3.0))
    before = out_path.read_bytes()
    rc, out, err = sdfc(capsys, "eval", HELLO, "--points", pts["p64"], "-o", out_path, "--set", "radius=99")
    assert_user_error(rc, out, err, "outside the declared range")
    assert out_path.read_bytes() == before
    no_temp_files(tmp_path)


def test_eval_output_in_missing_directory(capsys, tmp_path, pts):
    out_path = tmp_path / "no" / "such" / "dir" / "out.npy"
    rc, out, err = sdfc(capsys, "eval", HELLO, "--points", pts["p64"], "-o", out_path)
    assert_user_error(rc, out, err, "-o", "does not exist")
    assert not out_path.parent.exists()


def test_eval_output_is_a_directory(capsys, tmp_path, pts):
    rc, out, err = sdfc(capsys, "eval", HELLO, "--points", pts["p64"], "-o", tmp_path)
    assert_user_error(rc, out, err, "-o", "is a directory")
    no_temp_files(tmp_path)


@pytest.mark.parametrize("which", ["missing", "directory"])
def test_eval_program_unreadable(capsys, tmp_path, pts, which):
    program = tmp_path / "missing.sdf" if which == "missing" else tmp_path / "adir"
    if which == "directory":
        program.mkdir()
    out_path = tmp_path / "out.npy"
    rc, out, err = sdfc(capsys, "eval", program, "--points", pts["p64"], "-o", out_path)
    assert_user_error(rc, out, err, f"cannot read '{program}'", "directory" if which == "directory" else "")
    assert not out_path.exists()


def test_eval_program_with_errors(capsys, tmp_path, pts):
    src = tmp_path / "bad.sdf"
    src.write_text("sdf s(p) = length(p) - r;\n")
    out_path = tmp_path / "out.npy"
    rc, out, err = sdfc(capsys, "eval", src, "--points", pts["p64"], "-o", out_path)
    assert rc == 1
    assert err.startswith(f"{src}:1:24: error: unknown name 'r'")
    assert not out_path.exists()


def test_eval_unknown_backend_is_a_usage_error(capsys, tmp_path, pts):
    out_path = tmp_path / "out.npy"
    rc, out, err = sdfc(capsys, "eval", HELLO, "--backend", "fortran", "--points", pts["p64"], "-o", out_path)
    assert rc == 2
    assert "invalid choice" in err and "numpy" in err
    assert not out_path.exists()
