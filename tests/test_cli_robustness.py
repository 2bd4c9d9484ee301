"""What `sdfc` does with inputs a tester tried to break it with: output names the OS refuses,
empty paths, standard output full or closed, an output that is also an input, render options
beyond float32, --function normalized without a bound, and --glsl-version for other targets.
Every one is a diagnostic with exit status 1, no traceback, and no file written.
"""

from __future__ import annotations

import errno
import io
import math
import os
import shutil
import subprocess
import sys
import warnings
from pathlib import Path

import numpy as np
import pytest
from test_cli import assert_user_error, sdfc

from sdflang import render as R
from sdflang.cli import build_parser, check_output_path, main
from sdflang.cli_paths import PATHS
from sdflang.diagnostics import SdfError

ROOT = Path(__file__).resolve().parent.parent
HELLO = ROOT / "examples" / "hello.sdf"
GYROID_3D = ROOT / "examples" / "dataset" / "gyroid_3d.sdf"
NO_BOUND = "sdf a(p) = min c in cells3(p * 1e30) { length(c.cell - p) };\n"  # cells of size 1e-30: no finite bound


@pytest.fixture
def work(tmp_path, monkeypatch):
    """A folder with copies of the example programs and a points file, as the working directory."""
    shutil.copy(HELLO, tmp_path / "hello.sdf")
    shutil.copy(GYROID_3D, tmp_path / "gyroid_3d.sdf")
    np.save(tmp_path / "pts.npy", np.array([[0.1, 0.2, 0.3], [1.5, 0.0, 0.0], [0.0, 0.0, 0.0]]))
    monkeypatch.chdir(tmp_path)
    return tmp_path


def listing(directory: Path) -> dict[str, bytes | None]:
    """Every name under a folder, with the bytes of each file: what a refused command must leave alone."""
    return {str(p.relative_to(directory)): (p.read_bytes() if p.is_file() else None)
            for p in sorted(directory.rglob("*"))}


# ==================================================================================================
# 1. output names the OS refuses: a diagnostic naming the option and the OS's reason
# ==================================================================================================
def too_long(directory: Path, suffix: str) -> str:
    return "a" * (os.pathconf(directory, "PC_NAME_MAX") + 45) + suffix


@pytest.mark.parametrize("argv,option,suffix", [
    (["eval", "hello.sdf", "--points", "pts.npy", "-o"], "-o", ".npy"),
    (["compile", "hello.sdf", "--target", "c", "-o"], "-o", ".c"),
    (["render", "gyroid_3d.sdf", "--size", "8x8", "-o"], "-o", ".png"),
    (["render", "gyroid_3d.sdf", "--size", "8x8", "-o", "r.png", "--stats"], "--stats", ".json"),
    (["sample", "gyroid_3d.sdf", "--size", "4", "-o"], "-o", ".npy"),
    (["mesh", "hello.sdf", "--resolution", "8", "-o"], "-o", ".stl"),
    (["slice", "hello.sdf", "--layer", "0.5", "--pixel", "0.5", "-o"], "-o", ""),
    (["voxelize", "hello.sdf", "--resolution", "8", "-o"], "-o", ".zarr"),
    (["fit", "gyroid_3d.sdf", "--target", "vol.npy", "--max-evals", "2", "--json"], "--json", ".json"),
])
def test_an_output_name_too_long_is_a_diagnostic(work, capsys, argv, option, suffix):
    np.save(work / "vol.npy", np.zeros((2, 2, 2)))
    before = listing(work)
    name = too_long(work, suffix)
    rc, out, err = sdfc(capsys, *argv, name)
    line = assert_user_error(rc, out, err, f"{option} '", "cannot write there", os.strerror(errno.ENAMETOOLONG))
    assert name not in line  # shortened
    assert listing(work) == before


@pytest.mark.parametrize("import_line", ['import "{name}.sdf";', "import {name};"], ids=["file", "module"])
def test_an_import_name_too_long_is_a_located_diagnostic(work, capsys, import_line):
    name = "a" * (os.pathconf(work, "PC_NAME_MAX") + 45)
    (work / "imp.sdf").write_text(import_line.format(name=name) + "\nsdf a(p) = length(p) - 1.0;\n")
    rc, out, err = sdfc(capsys, "check", "imp.sdf")
    assert rc == 1 and "Traceback" not in err, err
    first = err.splitlines()[0]
    assert first.startswith("imp.sdf:1:1: error: cannot import '") and first.endswith(os.strerror(errno.ENAMETOOLONG))
    assert name not in first  # shortened


def test_check_output_path_turns_os_errors_into_diagnostics(work):
    """fit_cli.py and geometry/ call it directly: it reports what is_dir raises itself."""
    with pytest.raises(SdfError) as exc:
        check_output_path(too_long(work, ".json"), "--json")
    message = exc.value.diagnostics[0].message
    assert message.startswith("--json '") and message.endswith(f"cannot write there: {os.strerror(errno.ENAMETOOLONG)}")
    with pytest.raises(SdfError, match="the path is empty"):
        check_output_path("", "-o")


@pytest.mark.parametrize("argv,fragment", [
    (["check", ""], "FILE '': the path is empty"),
    (["eval", "hello.sdf", "--points", "", "-o", "o.npy"], "--points '': the path is empty"),
    (["eval", "hello.sdf", "--points", "pts.npy", "-o", ""], "-o '': the path is empty"),
])
def test_an_empty_path_says_so(work, capsys, argv, fragment):
    before = listing(work)
    rc, out, err = sdfc(capsys, *argv)
    assert_user_error(rc, out, err, fragment)
    assert "directory" not in err and listing(work) == before


# ==================================================================================================
# 2. standard output that cannot be written
# ==================================================================================================
class FailingStdout(io.TextIOBase):
    """A stdout whose writes fail as /dev/full's do (or with another OSError)."""

    def __init__(self, exc: OSError) -> None:
        self.exc = exc

    def write(self, text):
        raise self.exc

    def fileno(self):  # never pytest's own descriptor: _quiet_broken_pipe would point it at /dev/null
        raise io.UnsupportedOperation("fileno")


@pytest.mark.parametrize("argv", [["check", "hello.sdf"], ["check", "--json", "hello.sdf"],
                                  ["compile", "hello.sdf", "--target", "c"]])
def test_a_full_stdout_is_a_diagnostic(work, capsys, monkeypatch, argv):
    monkeypatch.setattr(sys, "stdout", FailingStdout(OSError(errno.ENOSPC, os.strerror(errno.ENOSPC))))
    rc = main(argv)
    err = capsys.readouterr().err
    assert rc == 1 and "Traceback" not in err
    assert err.strip() == f"sdfc: error: cannot write to standard output: {os.strerror(errno.ENOSPC)}"


@pytest.mark.parametrize("argv", [["check", "hello.sdf"], ["compile", "hello.sdf", "--target", "c"]])
def test_a_closed_stdout_is_a_diagnostic(work, capsys, monkeypatch, argv):
    monkeypatch.setattr(sys, "stdout", None)
    rc = main(argv)
    err = capsys.readouterr().err
    assert rc == 1 and err.strip() == "sdfc: error: cannot write to standard output: it is closed"


def test_a_closed_stdout_is_no_error_for_a_command_that_does_not_print(work, capsys, monkeypatch):
    monkeypatch.setattr(sys, "stdout", None)
    assert main(["eval", "hello.sdf", "--entry", "ball", "--points", "pts.npy", "-o", "o.npy"]) == 0
    pts = np.load(work / "pts.npy")
    np.testing.assert_allclose(np.load(work / "o.npy"), np.linalg.norm(pts, axis=1) - 1.0, rtol=1e-6, atol=1e-6)


def test_a_broken_pipe_on_stdout_still_ends_quietly(work, capsys, monkeypatch):
    monkeypatch.setattr(sys, "stdout", FailingStdout(BrokenPipeError(errno.EPIPE, os.strerror(errno.EPIPE))))
    assert main(["check", "hello.sdf"]) == 141
    assert capsys.readouterr().err == ""


def test_other_os_errors_are_not_taken_for_stdout_errors(work, monkeypatch):
    """An ENOSPC that is not stdout's (a bug, or a file a command writes unguarded) is not reported
    as one: only writes to stdout itself become that diagnostic."""
    import sdflang.cli as cli

    def cmd(args):
        raise OSError(errno.ENOSPC, os.strerror(errno.ENOSPC))

    monkeypatch.setattr(cli, "cmd_check", cmd)
    with pytest.raises(OSError) as exc:
        main(["check", "hello.sdf"])
    assert exc.value.errno == errno.ENOSPC


def console_script() -> str:
    exe = Path(sys.executable).parent / "sdfc"
    found = str(exe) if exe.exists() else shutil.which("sdfc")
    assert found, "the sdfc console script is not installed"
    return found


@pytest.mark.parametrize("argv", [["check", "hello.sdf"], ["compile", "hello.sdf", "--target", "c"]])
def test_the_console_script_with_stdout_on_dev_full(work, argv):
    """The real thing: stdout (only stdout: never an -o) redirected to /dev/full, and nothing more
    at exit (no second error when Python flushes what is still buffered)."""
    with open("/dev/full", "w") as full:
        proc = subprocess.run([console_script(), *argv], stdout=full, stderr=subprocess.PIPE, text=True, timeout=120)
    assert proc.returncode == 1
    assert proc.stderr == f"sdfc: error: cannot write to standard output: {os.strerror(errno.ENOSPC)}\n"


def test_the_console_script_with_stdout_closed(work):
    proc = subprocess.run(["sh", "-c", 'exec "$0" "$@" 1>&-', console_script(), "compile", "hello.sdf", "--target", "c"],
                          stderr=subprocess.PIPE, text=True, timeout=120)
    assert proc.returncode == 1
    assert proc.stderr == "sdfc: error: cannot write to standard output: it is closed\n"


# ==================================================================================================
# 3. an output that is also an input: refused before any work, the input left as it was
# ==================================================================================================
@pytest.mark.parametrize("argv,fragment", [
    (["compile", "hello.sdf", "--target", "c", "-o", "hello.sdf"], "-o 'hello.sdf': is also an input (FILE)"),
    (["eval", "hello.sdf", "--points", "pts.npy", "-o", "pts.npy"], "-o 'pts.npy': is also an input (--points)"),
    (["eval", "hello.sdf", "--points", "pts.npy", "-o", "hello.sdf"], "-o 'hello.sdf': is also an input (FILE)"),
    (["eval", "hello.sdf", "--points", "pts.npy", "-o", "./sub/../hello.sdf"], "is also an input (FILE)"),
    (["eval", "hard.sdf", "--points", "pts.npy", "-o", "hello.sdf"], "-o 'hello.sdf': is also an input (FILE)"),
    (["eval", "hello.sdf", "--points", "pts.npy", "-o", "soft.sdf"], "-o 'soft.sdf': is also an input (FILE)"),
    (["render", "gyroid_3d.sdf", "-o", "x.png", "--heatmap", "gyroid_3d.sdf"],
     "--heatmap 'gyroid_3d.sdf': is also an input (FILE)"),
    (["render", "gyroid_3d.sdf", "-o", "x.png", "--stats", "gyroid_3d.sdf"],
     "--stats 'gyroid_3d.sdf': is also an input (FILE)"),
    (["fit", "gyroid_3d.sdf", "--target", "vol.npy", "--json", "vol.npy"], "--json 'vol.npy': is also an input (--target)"),
    (["fit", "gyroid_3d.sdf", "--target", "vol.npy", "--json", "vol.json"],
     "--json 'vol.json': is also an input (the sidecar of --target 'vol.npy')"),
    (["fit", "gyroid_3d.sdf", "--target", "img.png", "--validate", "vol.npy", "--json", "gyroid_3d.sdf"],
     "--json 'gyroid_3d.sdf': is also an input (FILE)"),
    (["sample", "vol.json", "-o", "vol.npy"], "-o 'vol.npy': its sidecar 'vol.json' is also an input (FILE)"),
    (["sample", "gyroid_3d.sdf", "-o", "gyroid_3d.sdf"], "-o 'gyroid_3d.sdf': is also an input (FILE)"),
    (["mesh", "hello.sdf", "-o", "hello.sdf"], "-o 'hello.sdf': is also an input (FILE)"),
    (["voxelize", "hello.sdf", "-o", "hello.sdf"], "-o 'hello.sdf': is also an input (FILE)"),
    (["slice", "hello.sdf", "--layer", "0.5", "--pixel", "0.5", "-o", "hello.sdf"], "is also an input (FILE)"),
    (["slice", "stack/p.sdf", "--layer", "0.5", "--pixel", "0.5", "-o", "stack", "--overwrite"],
     "-o 'stack': holds an input (FILE 'stack/p.sdf')"),
    (["voxelize", "v.zarr/p.sdf", "--resolution", "8", "-o", "v.zarr", "--overwrite"],
     "-o 'v.zarr': holds an input (FILE 'v.zarr/p.sdf')"),
])
def test_an_output_that_is_an_input_is_refused(work, capsys, argv, fragment):
    (work / "sub").mkdir()
    os.link(work / "hello.sdf", work / "hard.sdf")
    (work / "soft.sdf").symlink_to("hello.sdf")
    shutil.copy(GYROID_3D, work / "vol.json")  # a program named like a sidecar
    np.save(work / "vol.npy", np.zeros((2, 2, 2)))
    for folder in ("stack", "v.zarr"):
        (work / folder).mkdir()
        shutil.copy(HELLO, work / folder / "p.sdf")
    before = listing(work)
    rc, out, err = sdfc(capsys, *argv)
    assert_user_error(rc, out, err, fragment)
    assert listing(work) == before


def test_an_output_beside_its_inputs_is_written(work, capsys):
    """The control: other names are no inputs, and the command runs (values from numpy)."""
    rc, _, err = sdfc(capsys, "eval", "hello.sdf", "--entry", "ball", "--points", "pts.npy", "-o", "out.npy")
    assert rc == 0, err
    pts = np.load(work / "pts.npy")
    np.testing.assert_allclose(np.load(work / "out.npy"), np.linalg.norm(pts, axis=1) - 1.0, rtol=1e-6, atol=1e-6)


def test_every_command_names_its_paths():
    """PATHS knows every command of the parser, and each dest it names is one of that command's options."""
    sub = next(a for a in build_parser()._actions if a.dest == "command")
    assert set(PATHS) == set(sub.choices)
    for command, (ins, outs) in PATHS.items():
        dests = {a.dest for a in sub.choices[command]._actions}
        assert set(ins) | set(outs) <= dests, command


# ==================================================================================================
# 4. render options beyond float32 (the tracer's precision)
# ==================================================================================================
@pytest.mark.parametrize("args,fragment", [
    *[([f"--{name}", "inf"], f"--{name} inf: must be a positive number that float32 holds")
      for name in ("precision", "eps", "gain", "gate-scale", "relax", "band")],
    (["--precision", "1e300"], "--precision 1e+300: must be a positive number that float32 holds"),
    (["--eps", "1e-45"], "--eps 1e-45: must be a positive number that float32 holds"),
    (["--delta-min", "1e-50"], "--delta-min 1e-50"),
    (["--t-min", "1e300", "--t-max", "inf"], "--t-min 1e+300: must be at most"),
    (["--t-max", "1e300"], "--t-max 1e+300: must be at most"),
    (["--color", "1e300,0,0"], "--color: components must lie within +-1e9"),
    (["--background", "0,0,-2e9"], "--background: components must lie within +-1e9"),
    (["--box=-1e300,-1,-1,1e300,1,1"], "--box: coordinates must lie within +-1e9"),
    (["--box=0,0,0,1e-50,1,1"], "--box: each max must exceed its min"),  # equal in float32
])
def test_render_options_beyond_float32_are_refused(work, capsys, args, fragment):
    with warnings.catch_warnings():
        warnings.simplefilter("error")  # no RuntimeWarning from the float32 casts either
        rc, out, err = sdfc(capsys, "render", "gyroid_3d.sdf", "-o", "x.png", "--size", "8x8", *args)
    assert_user_error(rc, out, err, fragment)
    assert "Warning" not in err and not (work / "x.png").exists()


def test_render_options_are_checked_for_every_caller():
    """_check is what render and render_batch (a fit's renders) both run."""
    for opts in (R.RenderOptions(precision=math.inf), R.RenderOptions(t_max=1e300), R.RenderOptions(gain=1e39),
                 R.RenderOptions(albedo=(1e10, 0.0, 0.0))):
        with pytest.raises(SdfError):
            R._check(opts)
    R._check(R.RenderOptions(t_max=math.inf))  # no limit but the box
    R._check(R.RenderOptions(precision=float(np.finfo(np.float32).max), eps=float(np.finfo(np.float32).tiny)))


def test_render_t_max_inf_is_the_box(work, capsys):
    """--t-max inf (no limit) ends the march where the ray leaves the box, as the default 1e30
    does inside the default box (spec/render.md): the same image."""
    pytest.importorskip("pyopencl")
    pytest.importorskip("PIL")
    common = ["render", "hello.sdf", "--size", "12x12"]
    for name, extra in (("inf.png", ["--t-max", "inf"]), ("default.png", [])):
        rc, _, err = sdfc(capsys, *common, "-o", name, *extra)
        if rc == 1 and "OpenCL" in err:
            pytest.skip(f"no OpenCL device: {err}")
        assert rc == 0, err
    assert (work / "inf.png").read_bytes() == (work / "default.png").read_bytes()


# ==================================================================================================
# 5. eval --function normalized needs a finite bound, as render does
# ==================================================================================================
def test_normalized_without_a_bound_is_refused(work, capsys):
    (work / "nb.sdf").write_text(NO_BOUND)
    rc, out, err = sdfc(capsys, "eval", "nb.sdf", "--points", "pts.npy", "-o", "o.npy", "--function", "normalized")
    assert_user_error(rc, out, err, "entry 'a' has no Lipschitz bound at these params, which --function normalized needs")
    assert not (work / "o.npy").exists()


def test_normalized_with_a_bound_divides_by_it(work, capsys):
    """The control: a sphere of radius 2 scaled by 3 (L = 3): f / L is |p| - 2 (numpy)."""
    (work / "s.sdf").write_text("sdf s(p) = 3.0 * (length(p) - 2.0);\n")
    rc, _, err = sdfc(capsys, "eval", "s.sdf", "--points", "pts.npy", "-o", "o.npy", "--function", "normalized",
                      "--double")
    assert rc == 0, err
    pts = np.load(work / "pts.npy")
    # the bound is 3 padded for rounding (1e-9 of it), not more
    np.testing.assert_allclose(np.load(work / "o.npy"), np.linalg.norm(pts, axis=1) - 2.0, rtol=1e-8, atol=0)


# ==================================================================================================
# 6. --glsl-version is for --target glsl only, as --glsl-mode is
# ==================================================================================================
@pytest.mark.parametrize("target", ["c", "opencl", "cuda", "wgsl"])
def test_glsl_version_for_another_target_is_refused(work, capsys, target):
    rc, out, err = sdfc(capsys, "compile", "hello.sdf", "--target", target, "--glsl-version", "300es")
    assert_user_error(rc, out, err, "--glsl-version 300es: only for --target glsl")
    assert out == ""


def test_glsl_version_for_glsl_is_taken(work, capsys):
    rc, out, err = sdfc(capsys, "compile", "hello.sdf", "--target", "glsl", "--glsl-version", "300es")
    assert rc == 0, err
    assert out.startswith("#version 300 es")


def test_a_source_that_never_ends_is_refused(work, capsys, monkeypatch):
    """/dev/zero (a device that never ends) and a standard input over 64 MiB: refused after reading
    64 MiB and one byte, not read until memory runs out."""
    from sdflang.parser import MAX_SOURCE_BYTES

    assert MAX_SOURCE_BYTES == 64 << 20
    rc, out, err = sdfc(capsys, "check", "/dev/zero")
    assert_user_error(rc, out, err, "cannot read '/dev/zero': larger than 64 MiB")

    class Stdin:
        buffer = io.BytesIO(b" " * (MAX_SOURCE_BYTES + 1))

    monkeypatch.setattr(sys, "stdin", Stdin)
    rc, out, err = sdfc(capsys, "check", "-")
    assert_user_error(rc, out, err, "cannot read standard input: larger than 64 MiB")


@pytest.mark.parametrize("decl,label,value", [("param r: float = 1e39 in [0.0, 1e40];", "default", "1e+39"),
                                              ("param r: float = 1.0 in [0.0, 1e40];", "range", "1e+40")])
def test_a_declaration_beyond_float32_is_refused_for_float_code(work, capsys, decl, label, value):
    """Float code holds params as float32 (3.4e38 at most): the declaration is refused, located;
    with --double the code holds it, and no numpy warning escapes."""
    (work / "big.sdf").write_text(decl + "\nsdf a(p) = length(p) - r;\n")
    rc, out, err = sdfc(capsys, "compile", "big.sdf", "--target", "c", "-o", "big.c")
    assert rc == 1 and "Traceback" not in err and not (work / "big.c").exists()
    assert err.splitlines()[0] == (f"big.sdf:1:1: error: param 'r': its {label} reaches {value}, beyond float32 "
                                   "(|x| <= 3.403e+38), in which the generated code holds params (use --double)")
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        rc, out, err = sdfc(capsys, "compile", "big.sdf", "--target", "c", "--double", "-o", "big.c")
    assert rc == 0, err
    assert "double" in (work / "big.c").read_text()


@pytest.mark.parametrize("argv", [["mesh", "big.sdf", "--resolution", "8", "-o", "m.stl"],
                                  ["measure", "big.sdf", "--resolution", "8"],
                                  ["voxelize", "big.sdf", "--resolution", "8", "-o", "v.npy"],
                                  ["render", "big.sdf", "--size", "8x8", "-o", "r.png"]])
def test_a_default_beyond_float32_is_refused_where_float_code_samples(work, capsys, argv):
    """The geometry commands sample blocks with the float grid kernels (params in float32): a default
    of 1e39 is a located error at the declaration, and --set a value within float32 works."""
    (work / "big.sdf").write_text("param r: float = 1e39 in [0.0, 1e40];\nsdf a(p) = length(p) - r;\n")
    before = listing(work)
    rc, out, err = sdfc(capsys, *argv)
    assert rc == 1 and "Traceback" not in err and listing(work) == before
    what = "render" if argv[0] == "render" else f"sdfc {argv[0]}'s block sampling"
    assert err.splitlines()[0] == ("big.sdf:1:1: error: param 'r': its default 1e+39 is beyond float32 (|x| <= "
                                   f"3.403e+38), in which {what} computes; give --set r=...")
    if argv[0] != "render":
        with warnings.catch_warnings():
            warnings.simplefilter("error")
            rc, out, err = sdfc(capsys, *argv, "--set", "r=0.5")
        assert rc == 0, err
