"""Meshes and measurements on a two-process Dask LocalCluster: the same bytes as in one process,
also when a worker is killed in the middle of the run."""

from __future__ import annotations

import os
from pathlib import Path

import psutil
import pytest

import sdflang
from sdflang.geometry import measure_program, mesh_bytes
from sdflang.geometry.executor import cluster
from sdflang.geometry.mesh import mesh
from sdflang.geometry.sampler import Sampler

ROOT = Path(__file__).resolve().parent.parent
BOX = (-0.15, -0.15, -0.15, 0.15, 0.15, 0.15)
H = 0.3 / 40


@pytest.fixture(scope="module")
def client():
    with cluster(workers=2) as c:
        yield c


@pytest.fixture(scope="module")
def gyroid():
    prog = sdflang.load(ROOT / "examples/dataset/gyroid_3d.sdf")
    lat, v, f = mesh(Sampler(prog, "gyroid_3d", {}, "c"), BOX, H, block=10)
    return prog, mesh_bytes(v, f, "ply")


def test_two_workers_give_the_bytes_of_one_process(client, gyroid):
    prog, alone = gyroid
    assert len(client.scheduler_info()["workers"]) == 2
    lat, v, f = mesh(Sampler(prog, "gyroid_3d", {}, "c"), BOX, H, block=10, client=client)
    assert len(f) > 10000
    assert mesh_bytes(v, f, "ply") == alone


class _KillOneWorker:
    """A progress bar that kills one worker process when the first block comes back."""

    def __init__(self, client):
        self.pids = sorted(client.run(os.getpid).values())
        self.killed = None

    def update(self, n):
        if self.killed is None:
            self.killed = self.pids[0]
            psutil.Process(self.killed).kill()


def test_a_killed_worker_loses_nothing(client, gyroid):
    prog, alone = gyroid
    bar = _KillOneWorker(client)
    lat, v, f = mesh(Sampler(prog, "gyroid_3d", {}, "c"), BOX, H, block=6, client=client, progress=bar)
    assert bar.killed is not None
    assert not psutil.pid_exists(bar.killed) or psutil.Process(bar.killed).status() == psutil.STATUS_ZOMBIE
    assert mesh_bytes(v, f, "ply") == alone


def test_measure_on_the_cluster_equals_one_process(client):
    prog = sdflang.loads("sdf a(p) = length(p) - 0.5;\nsdf b(p) = 0.5 - length(p);\n")
    here = measure_program(prog, box=(-1, -1, -1, 1, 1, 1), resolution=24, block=8)
    there = measure_program(prog, box=(-1, -1, -1, 1, 1, 1), resolution=24, block=8, scheduler=client.scheduler.address)
    assert here == there
