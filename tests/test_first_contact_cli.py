"""A user's first contact with sdflang: installing it, the system packages, the README's first
commands, `python -m sdflang`, missing optional packages, pipes closed early, exit statuses, and
the warnings and errors of points, --set and --size.

Missing optional modules are simulated in a subprocess of the real console script: a
sitecustomize.py on PYTHONPATH puts an import hook first that raises ModuleNotFoundError for the
modules named in SDFLANG_TEST_BLOCK, as a missing module does. scripts/system-deps.sh runs with
fake apt-get, dpkg and id on a PATH of their own.
"""

from __future__ import annotations

import importlib.metadata
import json
import os
import re
import shutil
import struct
import subprocess
import sys
import zipfile
import zlib
from pathlib import Path

import numpy as np
import pytest
from test_cli import sdfc  # in-process sdfc, argparse exits as statuses

import sdflang

ROOT = Path(__file__).resolve().parent.parent
GYROID_1D = ROOT / "examples" / "dataset" / "gyroid_1d.sdf"
GYROID_3D = ROOT / "examples" / "dataset" / "gyroid_3d.sdf"
POROUS_28D = ROOT / "examples" / "dataset" / "porous_28d.sdf"
README = (ROOT / "README.md").read_text(encoding="utf-8")


def console_script() -> str:
    exe = Path(sys.executable).parent / "sdfc"
    found = str(exe) if exe.exists() else shutil.which("sdfc")
    assert found, "the sdfc console script is not installed"
    return found


def error_lines(err: str, prefix: str = "sdfc: error: ") -> list[str]:
    return [line for line in err.splitlines() if line.startswith(prefix)]


def write_png(path: Path, width: int = 4, height: int = 4) -> None:
    """A grey 8-bit RGB PNG, written by hand (no Pillow in the process that reads it)."""
    def chunk(kind: bytes, data: bytes) -> bytes:
        return struct.pack(">I", len(data)) + kind + data + struct.pack(">I", zlib.crc32(kind + data))

    rows = b"".join(b"\x00" + b"\x80" * (3 * width) for _ in range(height))
    path.write_bytes(b"\x89PNG\r\n\x1a\n" + chunk(b"IHDR", struct.pack(">IIBBBBB", width, height, 8, 2, 0, 0, 0))
                     + chunk(b"IDAT", zlib.compress(rows)) + chunk(b"IEND", b""))


# ==================================================================================================
# 6. a missing optional package names the pip extra that installs it
# ==================================================================================================
SITECUSTOMIZE = '''
import os
import sys

_BLOCKED = set(filter(None, os.environ.get("SDFLANG_TEST_BLOCK", "").split(",")))


class _Missing:
    """Imports of the blocked modules fail as imports of modules that are not installed do."""

    def find_spec(self, name, path=None, target=None):
        if name.partition(".")[0] in _BLOCKED:
            raise ModuleNotFoundError(f"No module named {name!r}", name=name)
        return None


sys.meta_path.insert(0, _Missing())
'''


def run_without(tmp_path: Path, modules: list[str], *argv, timeout: float = 120) -> subprocess.CompletedProcess:
    site = tmp_path / "site"
    site.mkdir(exist_ok=True)
    (site / "sitecustomize.py").write_text(SITECUSTOMIZE)
    env = dict(os.environ, SDFLANG_TEST_BLOCK=",".join(modules),
               PYTHONPATH=os.pathsep.join([str(site), *filter(None, [os.environ.get("PYTHONPATH")])]))
    return subprocess.run([console_script(), *map(str, argv)], cwd=ROOT, env=env, capture_output=True, text=True,
                          timeout=timeout)


@pytest.fixture
def volume(tmp_path, capsys) -> Path:
    path = tmp_path / "vol.npy"
    rc, _, err = sdfc(capsys, "sample", GYROID_1D, "-o", path, "--size", "8")
    assert rc == 0, err
    return path


def test_the_blocking_hook_works(tmp_path):
    """The simulation itself: a blocked module does not import, and others do."""
    site = tmp_path / "site"
    site.mkdir()
    (site / "sitecustomize.py").write_text(SITECUSTOMIZE)
    env = dict(os.environ, SDFLANG_TEST_BLOCK="numpy", PYTHONPATH=str(site))
    proc = subprocess.run([sys.executable, "-c", "import json\ntry:\n import numpy\nexcept ModuleNotFoundError as e:"
                           "\n print('missing', e.name)"], env=env, capture_output=True, text=True, timeout=60)
    assert proc.stdout.strip() == "missing numpy", proc.stderr


@pytest.mark.parametrize("blocked, command, distribution, extra", [
    (["pyopencl"], ["eval", "--backend", "opencl"], "pyopencl", "opencl"),
    (["moderngl"], ["eval", "--backend", "glsl"], "moderngl", "glsl"),
    (["pyopencl"], ["render"], "pyopencl", "render"),
    (["PIL"], ["render"], "Pillow", "render"),
    (["scipy"], ["fit", "--method", "cmaes"], "SciPy", "fit"),
    (["cma"], ["fit", "--method", "cmaes"], "cma", "fit"),
    (["scipy"], ["fit", "--method", "powell", "--loss", "l2"], "SciPy", "fit"),
    (["PIL"], ["fit-image"], "Pillow", "render"),
])
def test_a_missing_optional_module_names_its_extra(tmp_path, capsys, volume, blocked, command, distribution, extra):
    out = tmp_path / "out"
    pts = tmp_path / "pts.npy"
    np.save(pts, np.zeros((4, 3)))
    if command[0] == "eval":
        argv = ["eval", GYROID_3D, "--points", pts, "-o", out, *command[1:]]
    elif command[0] == "render":
        argv = ["render", GYROID_3D, "-o", out, "--size", "8x8"]
    elif command[0] == "fit":
        argv = ["fit", GYROID_1D, "--target", volume, "--init", "eta=60", "--time-limit", "5", "--json", out,
                *command[1:]]
    else:
        png = tmp_path / "target.png"
        write_png(png)
        argv = ["fit", GYROID_1D, "--target", png, "--time-limit", "5", "--json", out]
    proc = run_without(tmp_path, blocked, *argv)
    assert "Traceback" not in proc.stderr, proc.stderr
    assert proc.returncode == 1, proc.stderr
    lines = error_lines(proc.stderr)
    assert len(lines) == 1, proc.stderr
    assert f"{distribution}, which is not installed" in lines[0]
    assert lines[0].endswith(f"pip install 'sdflang[{extra}]'"), lines[0]
    assert not out.exists()


def test_missing_tqdm_with_progress_on_warns_and_renders(tmp_path):
    pytest.importorskip("pyopencl")
    pytest.importorskip("PIL")
    out = tmp_path / "x.png"
    proc = run_without(tmp_path, ["tqdm"], "render", GYROID_3D, "-o", out, "--size", "8x8", "--progress", "on")
    assert proc.returncode == 0, proc.stderr
    assert "sdfc: warning: --progress on needs tqdm, which is not installed (pip install 'sdflang[render]')" \
        in proc.stderr
    assert out.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"


def test_an_unchecked_optional_import_is_still_a_diagnostic(capsys, monkeypatch):
    """The safety net of main: a command that meets a missing optional module no check foresaw."""
    import sdflang.cli as cli

    def cmd(args):
        raise ModuleNotFoundError("No module named 'skimage'", name="skimage")

    monkeypatch.setattr(cli, "cmd_check", cmd)
    rc, out, err = sdfc(capsys, "check", GYROID_1D)
    assert rc == 1
    assert error_lines(err) == ["sdfc: error: sdfc check needs scikit-image, which is not installed: "
                                "pip install 'sdflang[fit]'"]


def test_the_runners_name_the_extras(monkeypatch):
    """The library API (sdflang.backends.runners) says the same as sdfc."""
    from sdflang.backends import runners

    prog = sdflang.loads("sdf s(p) = length(p) - 0.5;")
    pts = np.zeros((2, 3), dtype=np.float32)
    monkeypatch.setattr(runners, "_CL", {})
    monkeypatch.setattr(runners, "_GL", {})
    monkeypatch.setitem(sys.modules, "pyopencl", None)
    monkeypatch.setitem(sys.modules, "moderngl", None)
    with pytest.raises(runners.BackendUnavailable) as exc:
        runners.evaluate("opencl", prog, pts)
    assert "pip install 'sdflang[opencl]'" in exc.value.diagnostics[0].message
    with pytest.raises(runners.BackendUnavailable) as exc:
        runners.evaluate_grid("opencl", prog, (0, 0, 0), (1, 1, 1), (2, 2, 2))
    assert "pip install 'sdflang[opencl]'" in exc.value.diagnostics[0].message
    with pytest.raises(runners.BackendUnavailable) as exc:
        runners.evaluate("glsl", prog, pts)
    assert "pip install 'sdflang[glsl]'" in exc.value.diagnostics[0].message


def test_no_opencl_platform_names_the_extra(monkeypatch):
    cl = pytest.importorskip("pyopencl")
    from sdflang.backends import runners

    monkeypatch.setattr(runners, "_CL", {})
    monkeypatch.setattr(cl, "get_platforms", lambda: [])
    with pytest.raises(runners.BackendUnavailable) as exc:
        runners.opencl_context()
    message = exc.value.diagnostics[0].message
    assert message.startswith("no OpenCL platform found") and "pip install 'sdflang[opencl]'" in message


# ==================================================================================================
# 7. the README's first commands run on a fresh machine, and say what make installs
# ==================================================================================================
def quick_start() -> str:
    start = README.index("## Quick start")
    return README[start:README.index("\n## ", start + 1)]


def test_quick_start_commands_use_the_venv():
    blocks = re.findall(r"```sh\n(.*?)```", quick_start(), re.S)
    lines = [ln.strip() for block in blocks for ln in block.splitlines() if ln.strip()]
    assert lines
    for line in lines:
        assert line.startswith(("make ", ".venv/bin/")), f"needs the venv on a fresh machine: {line}"


def test_quick_start_says_make_installs_the_checkout_editable():
    text = " ".join(quick_start().split())
    assert "from the package index, checks" not in text
    assert "installs sdflang from the package index" not in text
    recipe = re.search(r"^\$\(STAMP\):.*?(?=^\S)", (ROOT / "Makefile").read_text(), re.S | re.M).group(0)
    extras = re.search(r"pip install --quiet -e '\.\[([a-z,]+)\]'", recipe).group(1)
    assert {"test", "opencl", "glsl", "render", "fit", "geometry", "preview"} <= set(extras.split(","))
    assert f"editable, into `.venv` (`pip install -e '.[{extras}]'`" in text


# ==================================================================================================
# 8. scripts/system-deps.sh: waits for apt's locks, fails loudly, make writes no stamp then
# ==================================================================================================
PACKAGES = ["libegl1", "libegl-mesa0", "libgl1-mesa-dri", "chromium", "mesa-vulkan-drivers", "ocl-icd-opencl-dev",
            "pocl-opencl-icd"]

FAKE_DPKG = """#!/bin/sh
# dpkg -s PKG: installed when $FAKE_STATE/installed lists it
[ "$1" = -s ] || exit 2
grep -qx -- "$2" "$FAKE_STATE/installed" 2>/dev/null
"""

FAKE_APT_GET = """#!/bin/sh
# apt-get: `update` fails with apt's lock message while $FAKE_STATE/locks counts down; `install`
# fails, does nothing, or records its packages as installed ($FAKE_INSTALL = fail, noop, ok)
echo "$*" >> "$FAKE_STATE/apt.log"
cmd=
for a in "$@"; do
  case "$a" in update|install) cmd=$a;; esac
done
if [ "$cmd" = update ]; then
  n=$(cat "$FAKE_STATE/locks" 2>/dev/null || echo 0)
  if [ "$n" -gt 0 ]; then
    echo $((n - 1)) > "$FAKE_STATE/locks"
    echo "E: Could not get lock /var/lib/apt/lists/lock. It is held by process 4242 (apt-get)" >&2
    exit 100
  fi
  exit 0
fi
case "$FAKE_INSTALL" in
  fail) echo "E: Unable to locate package chromium" >&2; exit 100;;
  noop) exit 0;;
esac
for a in "$@"; do
  case "$a" in
    -*|install|*::*) ;;
    clang) printf '#!/bin/sh\\nexit 0\\n' > "$FAKE_BIN/clang"; chmod +x "$FAKE_BIN/clang";;
    *) echo "$a" >> "$FAKE_STATE/installed";;
  esac
done
exit 0
"""


def fake_system(tmp_path: Path, *, installed=(), uid=0, locks=0, install="ok", clang=True, debian=True,
                lock_wait=60, tools=("grep", "sleep", "cat")) -> tuple[dict, Path, Path]:
    """A PATH of fake apt-get, dpkg and id (and the few real tools the scripts use); returns the
    environment, the state directory and the bin directory."""
    bin_dir, state = tmp_path / "bin", tmp_path / "state"
    bin_dir.mkdir()
    state.mkdir()
    for tool in tools:
        real = shutil.which(tool)
        assert real, f"{tool} is needed to run scripts/system-deps.sh"
        (bin_dir / tool).symlink_to(real)
    scripts = {"id": f"#!/bin/sh\necho {uid}\n", "apt-get": FAKE_APT_GET}
    if debian:
        scripts["dpkg"] = FAKE_DPKG
    if clang:
        scripts["clang"] = "#!/bin/sh\nexit 0\n"
    for name, text in scripts.items():
        (bin_dir / name).write_text(text)
        (bin_dir / name).chmod(0o755)
    (state / "installed").write_text("".join(f"{p}\n" for p in installed))
    (state / "locks").write_text(f"{locks}\n")
    env = {"PATH": str(bin_dir), "FAKE_STATE": str(state), "FAKE_BIN": str(bin_dir), "FAKE_INSTALL": install,
           "SDFLANG_APT_LOCK_WAIT": str(lock_wait), "SDFLANG_APT_LOCK_POLL": "0.05", "HOME": str(tmp_path),
           "LC_ALL": "C"}
    return env, state, bin_dir


def system_deps(env: dict) -> subprocess.CompletedProcess:
    bash = shutil.which("bash")
    assert bash
    return subprocess.run([bash, str(ROOT / "scripts" / "system-deps.sh")], env=env, capture_output=True, text=True,
                          timeout=120)


def apt_calls(state: Path) -> list[str]:
    log = state / "apt.log"
    return log.read_text().splitlines() if log.exists() else []


def test_system_deps_waits_for_the_apt_lock_then_installs(tmp_path):
    env, state, _ = fake_system(tmp_path, locks=2)
    proc = system_deps(env)
    assert proc.returncode == 0, proc.stderr
    calls = apt_calls(state)
    updates = [re.sub(r"Timeout=\d+", "Timeout=N", c) for c in calls if "update" in c.split()]
    assert len(updates) == 3 and len(set(updates)) == 1     # twice locked, then through (the wait left shrinks)
    (install,) = [c.split() for c in calls if "install" in c.split()]
    assert install[-len(PACKAGES):] == PACKAGES
    assert any(a.startswith("DPkg::Lock::Timeout=") for a in install)    # and apt waits for dpkg's lock
    assert "waiting" in proc.stderr
    assert (state / "installed").read_text().split() == PACKAGES


def test_system_deps_installs_clang_when_there_is_none(tmp_path):
    env, state, bin_dir = fake_system(tmp_path, installed=PACKAGES, clang=False)
    proc = system_deps(env)
    assert proc.returncode == 0, proc.stderr
    (install,) = [c.split() for c in apt_calls(state) if "install" in c.split()]
    assert install[-1] == "clang" and (bin_dir / "clang").exists()


def test_system_deps_does_nothing_when_everything_is_there(tmp_path):
    env, state, _ = fake_system(tmp_path, installed=PACKAGES)
    proc = system_deps(env)
    assert proc.returncode == 0 and proc.stderr == ""
    assert apt_calls(state) == []


def test_system_deps_gives_up_on_a_lock_held_too_long(tmp_path):
    env, state, _ = fake_system(tmp_path, locks=10 ** 6, lock_wait=1)
    proc = system_deps(env)
    assert proc.returncode != 0
    assert "Could not get lock" in proc.stderr and "apt-get update failed" in proc.stderr
    assert not any("install" in c.split() for c in apt_calls(state))


@pytest.mark.parametrize("install, message", [("fail", "apt-get install failed"), ("noop", "still missing")])
def test_system_deps_fails_loudly_when_a_package_is_not_installed(tmp_path, install, message):
    env, state, _ = fake_system(tmp_path, install=install)
    proc = system_deps(env)
    assert proc.returncode != 0
    assert message in proc.stderr and "chromium" in proc.stderr.split(message)[1]


@pytest.mark.parametrize("case", ["not root", "not Debian"])
def test_system_deps_only_warns_without_root_or_debian(tmp_path, case):
    env, state, _ = fake_system(tmp_path, uid=1000 if case == "not root" else 0, debian=case != "not Debian")
    proc = system_deps(env)
    assert proc.returncode == 0
    assert "warning" in proc.stderr
    if case == "not root":
        assert "missing libegl1 libegl-mesa0 libgl1-mesa-dri chromium" in proc.stderr
    assert apt_calls(state) == []


def test_make_writes_no_stamp_when_system_deps_fails(tmp_path):
    """The Makefile's setup stops at a failed scripts/system-deps.sh and writes no .installed stamp:
    a fake python (which would make a venv whose pip succeeds) must never run."""
    make = shutil.which("make")
    if make is None:
        pytest.skip("make is not installed")
    env, state, bin_dir = fake_system(tmp_path, install="fail",
                                      tools=("grep", "sleep", "cat", "bash", "rm", "touch", "mkdir", "chmod"))
    fake_python = bin_dir / "fake-python"
    fake_python.write_text('#!/bin/sh\n# fake-python -m venv DIR\necho "$*" >> "$FAKE_STATE/python.log"\n'
                           'mkdir -p "$3/bin"\nprintf \'#!/bin/sh\\nexit 0\\n\' > "$3/bin/pip"\nchmod +x "$3/bin/pip"\n')
    fake_python.chmod(0o755)
    venv = tmp_path / "venv"
    proc = subprocess.run([make, "-C", str(ROOT), f"VENV={venv}", f"PY={fake_python}", "setup"], env=env,
                          capture_output=True, text=True, timeout=120)
    assert proc.returncode != 0, proc.stdout + proc.stderr
    assert not (venv / ".installed").exists()
    assert not (state / "python.log").exists()


def test_readme_names_the_system_packages():
    text = " ".join(quick_start().split())
    assert "`libegl1 libegl-mesa0 libgl1-mesa-dri`" in text and "`chromium`" in text
    assert "`pocl-opencl-icd`" in text and "`clang` if none" in text
    assert "waits up to 10 minutes" in text and "exits non-zero" in text


# ==================================================================================================
# 9. the package configuration: a quiet build, and every data file in the wheel
# ==================================================================================================
def test_the_wheel_builds_without_warnings_and_holds_the_data_files(tmp_path):
    """Builds the wheel from a copy of the sources (a few seconds; no network: no build isolation,
    the setuptools of the test extra)."""
    try:
        setuptools_version = importlib.metadata.version("setuptools")
    except importlib.metadata.PackageNotFoundError:
        pytest.skip("setuptools is not installed (pip install 'sdflang[test]')")
    if int(setuptools_version.split(".")[0]) < 77:
        pytest.skip(f"setuptools {setuptools_version} is older than 77 (pip install 'sdflang[test]')")
    src = tmp_path / "src"
    src.mkdir()
    for name in ("pyproject.toml", "README.md", "LICENSE"):
        shutil.copy(ROOT / name, src / name)
    for name in ("sdflang", "backends", "stdlib"):
        shutil.copytree(ROOT / name, src / name, ignore=shutil.ignore_patterns("__pycache__", "*.pyc"))
    proc = subprocess.run([sys.executable, "-m", "pip", "wheel", "--no-deps", "--no-build-isolation", "--no-index",
                           "--no-cache-dir", "-w", str(tmp_path / "dist"), str(src)],
                          capture_output=True, text=True, timeout=300)
    assert proc.returncode == 0, proc.stdout + proc.stderr
    output = proc.stdout + proc.stderr
    assert "Warning" not in output and "warning:" not in output.lower(), output
    (wheel,) = (tmp_path / "dist").glob("sdflang-*.whl")
    names = set(zipfile.ZipFile(wheel).namelist())
    data = {"sdflang/grammar.lark"}
    data |= {f"sdflang/stdlib/{p.name}" for p in (ROOT / "stdlib").glob("*.sdf")}
    for sub, pattern in (("c", "*.h"), ("opencl", "*.cl"), ("glsl", "*.glsl")):
        data |= {f"sdflang/backends/{sub}/{p.name}" for p in (ROOT / "backends" / sub).glob(pattern)}
    data |= {f"sdflang/preview/static/{p.name}" for p in (ROOT / "sdflang/preview/static").iterdir()}
    assert {"sdflang/stdlib/shapes.sdf", "sdflang/backends/c/prelude.h", "sdflang/backends/opencl/tracer.cl", "sdflang/backends/opencl/packets.cl",
            "sdflang/backends/glsl/prelude.glsl", "sdflang/preview/static/preview.js"} <= data
    assert data <= names, sorted(data - names)
    assert "sdflang/__main__.py" in names and "sdflang/backends/runners.py" in names
    meta = zipfile.ZipFile(wheel).read("sdflang-0.1.0.dist-info/METADATA").decode()
    assert "License-Expression: Apache-2.0" in meta.splitlines()
    assert "sdflang-0.1.0.dist-info/licenses/LICENSE" in names


# ==================================================================================================
# 11. python -m sdflang; the licence, authors and URLs of the installed package
# ==================================================================================================
def test_python_m_sdflang_is_sdfc():
    proc = subprocess.run([sys.executable, "-m", "sdflang", "--version"], cwd=ROOT, capture_output=True, text=True,
                          timeout=60)
    assert proc.returncode == 0, proc.stderr
    assert proc.stdout == f"sdfc {sdflang.__version__}\n"
    proc = subprocess.run([sys.executable, "-m", "sdflang", "check", str(GYROID_1D), "--json"], cwd=ROOT,
                          capture_output=True, text=True, timeout=60)
    assert proc.returncode == 0, proc.stderr
    assert [e["name"] for e in json.loads(proc.stdout)["entries"]] == ["gyroid_1d"]
    proc = subprocess.run([sys.executable, "-m", "sdflang", "check"], cwd=ROOT, capture_output=True, text=True,
                          timeout=60)
    assert proc.returncode == 2 and "sdfc check: error:" in proc.stderr


def test_the_installed_metadata_has_a_licence_authors_and_urls():
    meta = importlib.metadata.metadata("sdflang")
    assert meta["License-Expression"] == "Apache-2.0"
    assert meta["Author-email"] or meta["Author"]
    urls = dict(u.split(", ", 1) for u in meta.get_all("Project-URL") or [])
    assert {"Homepage", "Documentation"} <= set(urls)
    for url in urls.values():
        assert url.startswith("https://") and "pypi" not in url


def test_the_repository_has_the_apache_license():
    text = (ROOT / "LICENSE").read_text(encoding="utf-8")
    assert text.split()[:4] == ["Apache", "License", "Version", "2.0,"]
    assert "Grant of Patent License" in text and "END OF TERMS AND CONDITIONS" in text
    assert re.search(r"Apache License 2\.0 \(\[`LICENSE`\]\(LICENSE\)\),[^.]*patent grant", " ".join(README.split()))


# ==================================================================================================
# 12. a pipe closed early; usage errors exit 2, every other error 1
# ==================================================================================================
@pytest.mark.parametrize("argv", [
    ["check", GYROID_3D, "--json"],
    ["check", POROUS_28D, "--ir"],
    ["compile", POROUS_28D, "--target", "c"],
])
def test_a_closed_pipe_ends_quietly(argv):
    read, write = os.pipe()
    os.close(read)                              # the reader is gone before sdfc writes
    try:
        proc = subprocess.Popen([console_script(), *map(str, argv)], cwd=ROOT, stdout=write, stderr=subprocess.PIPE)
    finally:
        os.close(write)
    err = proc.communicate(timeout=120)[1].decode()
    assert err == ""
    assert proc.returncode == 141


def test_head_of_a_pipe_gets_the_first_line():
    proc = subprocess.run(f"'{console_script()}' check '{POROUS_28D}' --ir | head -1", shell=True, cwd=ROOT,
                          capture_output=True, text=True, timeout=120)
    assert proc.stderr == ""
    assert proc.stdout.count("\n") == 1


@pytest.mark.parametrize("argv, last_line", [
    (["check"], "sdfc check: error: the following arguments are required: FILE"),
    (["eval", GYROID_1D, "--points", "p.npy", "-o", "o.npy", "--backend", "cuda"],
     "sdfc eval: error: argument --backend: invalid choice: 'cuda'"),
    (["compile", GYROID_1D, "--target", "c", "--bound-leaves", "many"],
     "sdfc compile: error: argument --bound-leaves: invalid int value: 'many'"),
    (["frobnicate"], "sdfc: error: argument COMMAND: invalid choice: 'frobnicate'"),
])
def test_usage_errors_exit_2_with_the_command_in_the_prefix(capsys, argv, last_line):
    rc, out, err = sdfc(capsys, *argv)
    assert rc == 2
    assert err.startswith("usage: sdfc")
    assert err.splitlines()[-1].startswith(last_line)


def test_other_errors_exit_1_located_or_with_sdfc_error(capsys, tmp_path):
    rc, out, err = sdfc(capsys, "check", tmp_path / "missing.sdf")
    assert rc == 1 and err.startswith(f"sdfc: error: cannot read '{tmp_path / 'missing.sdf'}'")
    bad = tmp_path / "bad.sdf"
    bad.write_text("sdf s(p) = length(p) - r;\n")
    rc, out, err = sdfc(capsys, "check", bad)
    assert rc == 1 and err.startswith(f"{bad}:1:")
    assert err.splitlines()[0].split(": ", 2)[1] == "error"
    rc, out, err = sdfc(capsys, "render", GYROID_3D, "-o", tmp_path / "x.png", "--size", "0x0")
    assert rc == 1 and err.startswith("sdfc: error: ")


def test_readme_documents_the_exit_statuses():
    text = " ".join(README[README.index("## The CLI"):].split())
    assert "**2**: a usage error" in text and "`sdfc COMMAND: error: MESSAGE`" in text
    assert "**1**: every other error" in text and "`FILE:LINE:COL: error: MESSAGE`" in text
    assert "**141**" in text and "**130**" in text
    assert "for command-line problems), exit status 1" not in text


# ==================================================================================================
# 13. points that are not finite; --set twice; sizes below 1
# ==================================================================================================
def backend_available(backend: str) -> None:
    from sdflang.backends import runners

    try:
        if backend == "c":
            runners.c_compiler()
        elif backend == "opencl":
            runners.opencl_context()
    except runners.BackendUnavailable as exc:
        pytest.skip(f"the {backend} backend is unavailable: {exc.diagnostics[0].message}")


@pytest.mark.parametrize("backend", ["numpy", "c", "opencl"])
def test_points_that_are_not_finite_are_said_once(capsys, tmp_path, backend):
    backend_available(backend)
    src = tmp_path / "ball.sdf"
    src.write_text("sdf ball(p) = length(p) - 0.5;\n")
    pts = np.array([[0.1, 0.2, 0.3], [np.nan, 0, 0], [np.inf, 0, 0], [0, -np.inf, 0], [0.5, 0, 0], [1e39, 0, 0]])
    np.save(tmp_path / "p.npy", pts)
    out = tmp_path / "v.npy"
    rc, _, err = sdfc(capsys, "eval", src, "--points", tmp_path / "p.npy", "-o", out, "--backend", backend)
    assert rc == 0
    # float32: 1e39 is beyond it, infinite; |p| - 0.5 is NaN at NaN and +inf at the infinite points
    assert err.splitlines() == ["sdfc: warning: 4 of 6 points are not finite in float32 (the first at index 1; "
                                "1 of them only beyond float32: use --double); their values are 1 NaN, 3 +inf"]
    v = np.load(out)
    assert np.isnan(v[1]) and (v[[2, 3, 5]] == np.inf).all()
    assert v[0] == pytest.approx(np.sqrt(0.14) - 0.5, abs=1e-6) and v[4] == pytest.approx(0.0, abs=1e-7)
    rc, _, err = sdfc(capsys, "eval", src, "--points", tmp_path / "p.npy", "-o", out, "--backend", backend,
                      "--double")
    assert rc == 0
    assert err.splitlines() == ["sdfc: warning: 3 of 6 points are not finite (the first at index 1); "
                                "their values are 1 NaN, 2 +inf"]
    assert np.load(out)[5] == pytest.approx(1e39 - 0.5, rel=1e-12)


def test_points_whose_values_are_all_nan(capsys, tmp_path):
    rng = np.random.default_rng(3)
    pts = rng.uniform(-1, 1, (1000, 3))
    pts[17, 0], pts[400, 1], pts[999, 2] = np.nan, np.inf, -np.inf
    np.save(tmp_path / "p.npy", pts)
    rc, _, err = sdfc(capsys, "eval", GYROID_1D, "--points", tmp_path / "p.npy", "-o", tmp_path / "v.npy",
                      "--double")
    assert rc == 0
    assert err.splitlines() == ["sdfc: warning: 3 of 1000 points are not finite (the first at index 17); "
                                "their values are NaN"]
    v = np.load(tmp_path / "v.npy")
    ok = np.isfinite(pts).all(axis=1)
    assert np.isnan(v[~ok]).all()
    expected = np.sin(pts[ok] * 100.0).sum(axis=1) / 100.0          # eq. 14 at eta = 100
    np.testing.assert_allclose(v[ok], expected, rtol=0, atol=1e-12)


def test_finite_points_give_no_warning(capsys, tmp_path):
    np.save(tmp_path / "p.npy", np.zeros((5, 3)))
    rc, _, err = sdfc(capsys, "eval", GYROID_1D, "--points", tmp_path / "p.npy", "-o", tmp_path / "v.npy")
    assert rc == 0 and err == ""


@pytest.mark.parametrize("command", ["eval", "sample"])
def test_a_param_set_twice_is_an_error(capsys, tmp_path, command):
    np.save(tmp_path / "p.npy", np.zeros((5, 3)))
    out = tmp_path / "v.npy"
    extra = ["--points", tmp_path / "p.npy"] if command == "eval" else ["--size", "4"]
    rc, _, err = sdfc(capsys, command, GYROID_1D, "-o", out, *extra, "--set", "eta=5", "--set", "eta=6")
    assert rc == 1
    assert error_lines(err) == ["sdfc: error: --set eta is given twice: 'eta=5' and 'eta=6'"]
    assert not out.exists()


@pytest.mark.parametrize("size", ["0x0", "0x16", "16x0"])
def test_render_sizes_below_1(capsys, tmp_path, size):
    out = tmp_path / "x.png"
    rc, _, err = sdfc(capsys, "render", GYROID_3D, "-o", out, "--size", size)
    assert rc == 1
    assert err.splitlines() == [f"sdfc: error: --size '{size}': sizes must be at least 1"]
    assert not out.exists()


def test_render_size_of_other_digits_is_not_a_size(capsys, tmp_path):
    rc, _, err = sdfc(capsys, "render", GYROID_3D, "-o", tmp_path / "x.png", "--size", "\u00b2x2")
    assert rc == 1 and err.splitlines() == ["sdfc: error: --size '\u00b2x2': expected WIDTHxHEIGHT, e.g. 512x512"]


def test_fit_render_size_below_1_names_its_option(capsys, tmp_path, volume):
    pytest.importorskip("scipy")
    pytest.importorskip("cma")
    rc, _, err = sdfc(capsys, "fit", GYROID_1D, "--target", volume, "--render-size", "0x4", "--time-limit", "5")
    assert rc == 1
    assert error_lines(err) == ["sdfc: error: --render-size '0x4': sizes must be at least 1"]


def test_sample_sizes_below_2(capsys, tmp_path):
    out = tmp_path / "v.npy"
    for size in ("0", "1", "4,1,4"):
        rc, _, err = sdfc(capsys, "sample", GYROID_1D, "-o", out, "--size", size)
        assert rc == 1
        assert err.splitlines() == [f"sdfc: error: --size '{size}': sizes must be at least 2"]
    assert not out.exists()
