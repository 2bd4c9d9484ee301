"""`sdfc voxelize` and sdflang.geometry.volume: volumes that equal one dense evaluation.

The truth is the numpy reference evaluated once on the whole lattice (`evaluate_grid("numpy", ...)`,
which models the generated code's fast math bit for bit), not the block sampler the command runs:
each format, read back by its own reader, must equal it exactly, and the pyramid levels must
equal downsamples computed here with numpy's reduceat. Resuming is checked file by file against an
uninterrupted store; the Dask test runs a two-process LocalCluster, then kills one of its workers
in the middle of a block.
"""

from __future__ import annotations

import json
import math
import os
import shutil
import signal
import subprocess
import sys
import xml.etree.ElementTree as ET
from pathlib import Path

import numpy as np
import pytest

import sdflang
from sdflang.backends.runners import evaluate_grid
from sdflang.cli import main
from sdflang.geometry import volume
from sdflang.geometry.lattice import make_lattice, node_blocks

ROOT = Path(__file__).resolve().parent.parent
HELLO = ROOT / "examples" / "hello.sdf"
BALL_SRC = "import shapes;\nparam radius: float = 0.6 in [0.1, 2.0];\nsdf ball(p) = sd_sphere(p, radius);\n"
BOX = (-1.0, -1.0, -1.0, 1.0, 1.0, 1.0)
DIE_MARKER = "SDFC_TEST_DIE_MARKER"
# a voxelization that kills its own process (SIGKILL: no handler runs) after 10 chunks
KILLED_RUN = """
import os, signal, sys
import sdflang
from sdflang.geometry import volume

def on_block(index, done):
    if done == 10:
        os.kill(os.getpid(), signal.SIGKILL)

volume.voxelize(sdflang.load(sys.argv[1]), sys.argv[2], entry="shell", resolution=24, chunk=8, pyramid=1,
                on_block=on_block)
"""


@pytest.fixture(scope="module")
def hello():
    return sdflang.load(HELLO)


@pytest.fixture
def ball_file(tmp_path) -> Path:
    path = tmp_path / "ball.sdf"
    path.write_text(BALL_SRC)
    return path


def dense(program, box, n, entry=None, params=None) -> tuple:
    """The lattice of --resolution n and the reference values on all of it, (nz, ny, nx)."""
    lat = make_lattice(box, max(box[a + 3] - box[a] for a in range(3)) / n)
    values = evaluate_grid("numpy", program, lat.origin, (lat.h,) * 3, lat.shape, entry, params, math="fast")
    return lat, values


def sdfc(capsys, *argv) -> tuple[int, str, str]:
    capsys.readouterr()
    try:
        rc = main([str(a) for a in argv])
    except SystemExit as exc:
        rc = exc.code if isinstance(exc.code, int) else 1
    out, err = capsys.readouterr()
    assert "Traceback" not in out + err
    return rc, out, err


def assert_error(rc, err, *fragments) -> None:
    assert rc == 1, err
    line = next((ln for ln in err.splitlines() if ln.startswith("sdfc: error: ")), None)
    assert line is not None, err
    for frag in fragments:
        assert frag in line, (frag, line)


def read_vti(path: Path) -> tuple[dict, np.ndarray]:
    """The ImageData attributes and the raw appended array, parsed here from the bytes."""
    data = path.read_bytes()
    mark = data.index(b'<AppendedData encoding="raw">')
    start = data.index(b"_", mark) + 1
    nbytes = int.from_bytes(data[start:start + 8], "little")
    xml = data[:start - 1].decode() + "</AppendedData></VTKFile>"
    root = ET.fromstring(xml)
    image = root.find("ImageData")
    array = image.find("Piece/PointData/DataArray")
    dtype = {"Float32": "<f4", "UInt8": "u1"}[array.get("type")]
    nx, ny, nz = (int(v) + 1 for v in image.get("WholeExtent").split()[1::2])
    values = np.frombuffer(data[start + 8:start + 8 + nbytes], dtype=dtype).reshape(nz, ny, nx)
    assert data[start + 8 + nbytes:].split() == [b"</AppendedData>", b"</VTKFile>"]
    return dict(image.attrib), values


def downsample_truth(a: np.ndarray, kind: str) -> np.ndarray:
    """2x groups by reduceat (a last odd row is a group of one): mean for sdf, max for occupancy."""
    out = a.astype(np.float64) if kind == "sdf" else a
    counts = np.ones_like(out, dtype=np.float64)
    for axis in range(3):
        idx = np.arange(0, a.shape[axis], 2)
        if kind == "sdf":
            out = np.add.reduceat(out, idx, axis=axis)
            counts = np.add.reduceat(counts, idx, axis=axis)
        else:
            out = np.maximum.reduceat(out, idx, axis=axis)
    return (out / counts).astype(np.float32) if kind == "sdf" else out


def store_files(store: Path, log: bool = True) -> dict[str, bytes]:
    """Every file of a store and its bytes (the log of complete chunks only with ``log``)."""
    return {str(p.relative_to(store)): p.read_bytes() for p in sorted(store.rglob("*"))
            if p.is_file() and (log or p.name != volume.DONE_LOG)}


def same_store(a: Path, b: Path) -> bool:
    """Byte for byte the same store; the log of complete chunks the same lines, in any order
    (blocks run on a thread per core and finish in any order)."""
    lines = [sorted((s / volume.DONE_LOG).read_text().splitlines()) for s in (a, b)]
    return store_files(a, log=False) == store_files(b, log=False) and lines[0] == lines[1]


# --- every format equals the dense evaluation ------------------------------------------------------
def test_every_format_reads_back_as_the_dense_evaluation(hello, tmp_path, capsys, monkeypatch):
    lat, truth = dense(hello, BOX, 28, "shell")
    for name in ("v.npy", "v.vti", "v.tif", "v.zarr"):
        rc, out, err = sdfc(capsys, "voxelize", HELLO, "-o", tmp_path / name, "--resolution", 28, "--block", 8,
                            "--json", *(("--pyramid", 2) if name.endswith("zarr") else ()))
        assert rc == 0, err
        summary = json.loads(out)
        assert summary["shape"] == [28, 28, 28] and summary["voxel"] == lat.h and summary["origin"] == list(lat.origin)
    assert np.array_equal(np.load(tmp_path / "v.npy"), truth)

    attrs, values = read_vti(tmp_path / "v.vti")
    assert np.array_equal(values, truth)
    assert [float(v) for v in attrs["Origin"].split()] == list(lat.origin)
    assert [float(v) for v in attrs["Spacing"].split()] == [lat.h] * 3

    import tifffile

    with tifffile.TiffFile(tmp_path / "v.tif") as tif:
        assert len(tif.pages) == 28 and np.array_equal(tif.asarray(), truth)
        pixels = ET.fromstring(tif.ome_metadata).find(".//{*}Pixels")
        assert float(pixels.get("PhysicalSizeZ")) == pytest.approx(lat.h) and pixels.get("PhysicalSizeXUnit") == "mm"
        num, den = tif.pages[0].tags["XResolution"].value
        assert num / den == pytest.approx(1 / (lat.h * 0.1), rel=1e-6)  # pixels per centimetre
        assert not tif.is_bigtiff
    monkeypatch.setattr(volume, "BIGTIFF_AT", 0)  # as past 2 GiB
    volume.voxelize(hello, tmp_path / "big.tif", entry="shell", resolution=28, chunk=8)
    with tifffile.TiffFile(tmp_path / "big.tif") as tif:
        assert tif.is_bigtiff and np.array_equal(tif.asarray(), truth)

    import zarr

    group = zarr.open_group(str(tmp_path / "v.zarr"), mode="r")
    level0 = group["0"][:]
    for (x0, x1), (y0, y1), (z0, z1) in node_blocks(lat.shape, (8, 8, 8)):  # every chunk is its region
        assert np.array_equal(level0[z0:z1, y0:y1, x0:x1], truth[z0:z1, y0:y1, x0:x1])
    level1 = downsample_truth(truth, "sdf")
    np.testing.assert_allclose(group["1"][:], level1, rtol=1e-6, atol=1e-7)
    np.testing.assert_allclose(group["2"][:], downsample_truth(level1, "sdf"), rtol=1e-6, atol=1e-7)


@pytest.mark.parametrize("shape", [(1, 1, 1), (2, 3, 5), (7, 4, 9), (33, 18, 17), (16, 16, 16)])
def test_pyramid_levels_are_the_reduceat_means_to_the_bit(shape):
    """The C downsampler sums each group in the order of numpy's reduction along z, y, x and rounds
    once: the same float32 bits as reduceat; the occupancy is the max, in the input's dtype."""
    from sdflang.geometry.downsample import downsample

    rng = np.random.default_rng(sum(shape))
    a = (rng.standard_normal(shape) * rng.choice([1e-3, 1.0, 1e6], size=shape)).astype(np.float32)
    got = downsample(a, "sdf")
    assert got.dtype == np.float32
    assert np.array_equal(got.view(np.uint32), downsample_truth(a, "sdf").view(np.uint32))
    for occ in (a <= 0, (a <= 0).astype(np.uint8)):
        got = downsample(occ, "occupancy")
        assert got.dtype == occ.dtype and np.array_equal(got, downsample_truth(occ, "occupancy"))


def test_ome_zarr_metadata_reads_back_with_ome_zarr(hello, tmp_path):
    from ome_zarr.io import parse_url
    from ome_zarr.reader import Reader

    out = tmp_path / "occ.zarr"
    s = volume.voxelize(hello, out, entry="shell", box=(-1, -1, -0.5, 1, 1, 0.5), resolution=24, kind="occupancy",
                        chunk=8, pyramid=2, unit="micrometer")
    lat, truth = dense(hello, (-1, -1, -0.5, 1, 1, 0.5), 24, "shell")
    assert s["shape"] == [12, 24, 24] and s["dtype"] == "uint8" and s["downsample"] == "max"
    (node,) = list(Reader(parse_url(str(out)))())
    assert [a["name"] for a in node.metadata["axes"]] == ["z", "y", "x"]
    assert {a["unit"] for a in node.metadata["axes"]} == {"micrometer"}
    for level, transforms in enumerate(node.metadata["coordinateTransformations"]):
        f = 2 ** level
        assert transforms[0] == {"type": "scale", "scale": [lat.h * f] * 3}
        # the centre of element 0 of level l: the middle of level-0 voxels 0 .. 2^l - 1
        assert transforms[1]["translation"] == pytest.approx([lat.origin[a] + lat.h * (f - 1) / 2 for a in (2, 1, 0)])
    occ = (truth <= 0).astype(np.uint8)
    assert np.array_equal(np.asarray(node.data[0]), occ)
    assert np.array_equal(np.asarray(node.data[1]), downsample_truth(occ, "occupancy"))
    assert [d.shape for d in node.data] == [(12, 24, 24), (6, 12, 12), (3, 6, 6)]


def test_sphere_occupancy_count(tmp_path):
    """The voxels with centre inside r: between the volumes of the balls of radius r -/+ sqrt(3) h / 2
    (a voxel whose centre is inside lies in the larger ball; the voxels cover the smaller one), and
    equal to the count of centres inside r computed here in float64, up to the centres within
    float32 rounding of the surface."""
    program = sdflang.loads(BALL_SRC)
    r = 0.6
    out = tmp_path / "ball.npy"
    s = volume.voxelize(program, out, box=BOX, resolution=40, kind="occupancy", params={"radius": r}, chunk=16)
    h = s["voxel"]
    occ = np.load(out)
    assert occ.dtype == np.uint8 and set(np.unique(occ)) == {0, 1}
    count = int(occ.sum())

    def ball(radius):
        return 4 / 3 * math.pi * radius ** 3 / h ** 3

    assert ball(r - math.sqrt(3) * h / 2) <= count <= ball(r + math.sqrt(3) * h / 2)
    lat = make_lattice(BOX, h)
    z, y, x = np.meshgrid(*(lat.coords(a, 0, lat.shape[a]) for a in (2, 1, 0)), indexing="ij")
    dist = np.sqrt(x * x + y * y + z * z)
    assert np.sum(dist <= r - 1e-5) <= count <= np.sum(dist <= r + 1e-5)
    sdf = tmp_path / "ball16.npy"
    volume.voxelize(program, sdf, box=BOX, resolution=40, dtype="float16", params={"radius": r})
    field = np.load(sdf)
    assert field.dtype == np.float16 and np.array_equal(field <= 0, occ == 1)


# --- resuming a zarr store ---------------------------------------------------------------------
def test_interrupted_zarr_resumes_to_the_same_store(hello, tmp_path, monkeypatch):
    args = dict(entry="shell", box=BOX, resolution=24, chunk=8, pyramid=1)
    whole = tmp_path / "whole.zarr"
    volume.voxelize(hello, whole, **args)

    def stop_after(k):
        def on_block(index, done):
            if done == k:
                raise KeyboardInterrupt
        return on_block

    part = tmp_path / "part.zarr"
    with pytest.raises(KeyboardInterrupt):
        volume.voxelize(hello, part, on_block=stop_after(10), **args)
    assert len(volume.read_done(part, 27)) == 10
    assert json.loads((part / "zarr.json").read_text())["attributes"]["sdfc"]["complete"] is False

    sampled = []
    real = volume._zarr_block

    def counting(sampler, block):
        sampled.append(block[1])
        return real(sampler, block)

    monkeypatch.setattr(volume, "_zarr_block", counting)
    s = volume.voxelize(hello, part, **args)
    assert (s["computed"], s["skipped"]) == (17, 10) and len(sampled) == 17
    assert same_store(part, whole)
    again = volume.voxelize(hello, part, **args)
    assert again["computed"] == 0 and len(sampled) == 17

    killed = tmp_path / "killed.zarr"
    run = subprocess.run([sys.executable, "-c", KILLED_RUN, str(HELLO), str(killed)], cwd=ROOT, timeout=120)
    assert run.returncode == -signal.SIGKILL
    assert len(volume.read_done(killed, 27)) == 10
    s = volume.voxelize(hello, killed, **args)
    assert (s["computed"], s["skipped"]) == (17, 10) and len(sampled) == 34
    assert same_store(killed, whole)


def test_zarr_store_with_other_arguments_is_refused(ball_file, tmp_path, capsys, monkeypatch):
    out = tmp_path / "b.zarr"
    assert sdfc(capsys, "voxelize", ball_file, "-o", out, "--resolution", 16, "--block", 8)[0] == 0
    before = store_files(out)
    rc, _, err = sdfc(capsys, "voxelize", ball_file, "-o", out, "--resolution", 20, "--block", 8)
    assert_error(rc, err, "other arguments", "voxel", "--overwrite")
    rc, _, err = sdfc(capsys, "voxelize", ball_file, "-o", out, "--resolution", 16, "--block", 8, "--set", "radius=0.5")
    assert_error(rc, err, "other arguments", "params")
    assert store_files(out) == before
    real = shutil.disk_usage
    with monkeypatch.context() as m:  # --overwrite removes the old store only once the new one fits
        m.setattr(shutil, "disk_usage", lambda path: real(path)._replace(free=1000))
        rc, _, err = sdfc(capsys, "voxelize", ball_file, "-o", out, "--resolution", 20, "--block", 8, "--overwrite")
        assert_error(rc, err, "needs about")
    assert store_files(out) == before
    rc, out_text, err = sdfc(capsys, "voxelize", ball_file, "-o", out, "--resolution", 20, "--block", 8,
                             "--overwrite", "--json")
    assert rc == 0 and json.loads(out_text)["shape"] == [20, 20, 20]
    other = tmp_path / "other.zarr"
    other.mkdir()
    (other / "notes.txt").write_text("mine")
    rc, _, err = sdfc(capsys, "voxelize", ball_file, "-o", other, "--resolution", 16, "--overwrite")
    assert_error(rc, err, "not a store written by sdfc voxelize")
    assert (other / "notes.txt").read_text() == "mine"


# --- bad input -------------------------------------------------------------------------------------
def test_bad_input_is_a_clear_error_and_writes_nothing(ball_file, tmp_path, capsys, monkeypatch):
    d = tmp_path
    cases = [
        (("--box", "0,0,0,0,1,1", "-o", d / "a.npy"), ("size 0 along x",)),
        (("--box", "0,0,0,1,-1,1", "-o", d / "a.npy"), ("along y", "positive")),
        (("--voxel", "3", "-o", d / "a.npy"), ("--voxel 3 is larger than the box",)),
        (("--dtype", "uint8", "-o", d / "a.npy"), ("uint8", "--kind occupancy")),
        (("--dtype", "float16", "-o", d / "a.vti"), ("float16", ".vti")),
        (("-o", d / "a.png"), ("unknown volume format",)),
        (("-o", d / "missing" / "a.npy"), ("does not exist",)),
        (("-o", d / "missing" / "a.zarr"), ("does not exist",)),
        (("--pyramid", "4", "--block", "12", "-o", d / "a.zarr"), ("2^4 must divide --block 12",)),
    ]
    for argv, fragments in cases:
        rc, _, err = sdfc(capsys, "voxelize", ball_file, *argv, *(() if "--voxel" in argv else ("--resolution", 8)))
        assert_error(rc, err, *fragments)
    assert sorted(p.name for p in d.iterdir()) == ["ball.sdf"]

    real = shutil.disk_usage
    monkeypatch.setattr(shutil, "disk_usage", lambda path: real(path)._replace(free=100_000))
    for name in ("big.npy", "big.tif", "big.vti", "big.zarr"):
        rc, _, err = sdfc(capsys, "voxelize", ball_file, "--resolution", 40, "-o", d / name)
        assert_error(rc, err, "needs about 25", "KiB but its filesystem has 97.7 KiB free")
    assert sorted(p.name for p in d.iterdir()) == ["ball.sdf"]
    monkeypatch.setattr(shutil, "disk_usage", real)

    if os.geteuid() == 0:  # root writes through any mode bits: /proc takes no new files
        unwritable = Path("/proc")
    else:
        unwritable = d / "locked"
        unwritable.mkdir(mode=0o500)
    for name in ("a.npy", "a.zarr"):
        rc, _, err = sdfc(capsys, "voxelize", ball_file, "--resolution", 8, "-o", unwritable / name)
        assert_error(rc, err, "cannot write")
        assert not (unwritable / name).exists()


def test_interrupted_file_leaves_nothing(tmp_path):
    program = sdflang.loads(BALL_SRC)

    def interrupt(index, done):
        raise KeyboardInterrupt

    for name in ("a.npy", "a.tif", "a.vti"):
        with pytest.raises(KeyboardInterrupt):
            volume.voxelize(program, tmp_path / name, resolution=16, chunk=4, on_block=interrupt)
    assert list(tmp_path.iterdir()) == []
    (tmp_path / "a.npy").write_bytes(b"old")  # a file replaced only when the new one is whole
    with pytest.raises(KeyboardInterrupt):
        volume.voxelize(program, tmp_path / "a.npy", resolution=16, chunk=4, on_block=interrupt)
    assert [p.name for p in tmp_path.iterdir()] == ["a.npy"] and (tmp_path / "a.npy").read_bytes() == b"old"


# --- Dask ------------------------------------------------------------------------------------------
def dying_block(sampler, block):
    """The zarr block, but the worker that first samples the chunk at (8, 8, 8) dies doing it."""
    marker = Path(os.environ[DIE_MARKER])
    if tuple(block[1]) == (8, 8, 8) and not marker.exists():
        marker.write_text(str(os.getpid()))
        os._exit(1)
    return volume._zarr_block(sampler, block)


def test_two_worker_cluster_and_a_killed_worker_give_the_same_store(hello, tmp_path, monkeypatch, capsys):
    distributed = pytest.importorskip("distributed")
    args = dict(entry="shell", box=BOX, resolution=24, chunk=8, pyramid=1)
    here = tmp_path / "here.zarr"
    volume.voxelize(hello, here, **args)
    marker = tmp_path / "died"
    monkeypatch.setenv(DIE_MARKER, str(marker))
    with distributed.LocalCluster(n_workers=2, threads_per_worker=1, processes=True, dashboard_address=":0",
                                  silence_logs=50) as cluster:
        address = cluster.scheduler_address
        two = tmp_path / "two.zarr"
        volume.voxelize(hello, two, scheduler=address, **args)
        assert store_files(two, log=False) == store_files(here, log=False)
        assert volume.read_done(two, 27) == set(range(27))  # the log in the order blocks finished

        rc, _, err = sdfc(capsys, "voxelize", HELLO, "-o", tmp_path / "t.tif", "--resolution", 24, "--block", 4,
                          "--scheduler", address)
        assert rc == 0, err
        import tifffile

        assert np.array_equal(tifffile.imread(tmp_path / "t.tif"), dense(hello, BOX, 24, "shell")[1])

        with distributed.Client(cluster) as client:
            pids = set(client.run(os.getpid).values())
        monkeypatch.setattr(volume, "_zarr_block", dying_block)
        killed = tmp_path / "killed.zarr"
        volume.voxelize(hello, killed, scheduler=address, **args)
        assert marker.exists() and int(marker.read_text()) in pids  # a worker did die, mid-block
    assert store_files(killed, log=False) == store_files(here, log=False)
    assert volume.read_done(killed, 27) == set(range(27))
