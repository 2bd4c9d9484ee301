"""Running independent blocks: in this process, or on a dask.distributed cluster.

``run_blocks(fn, sampler, blocks, ...)`` calls ``fn(sampler, block)`` for every block and yields
``(index, result)`` pairs as blocks finish (in any order; callers that need an order sort or
place by index). Without a cluster the blocks run here on a thread per core. ``workers=N`` starts a LocalCluster of N
one-thread worker processes; ``scheduler=ADDR`` connects to a running cluster. On a cluster the
sampler is sent to every worker once (it carries the generated source, which each worker
compiles once); a block whose worker dies is run again elsewhere (dask reschedules the lost
tasks; ``retries`` covers errors raised inside a task), and at most ``window`` blocks are in
flight, so results stream to the writer and memory stays bounded.
"""

from __future__ import annotations

import contextlib
import copy
import itertools
import os
import sys
import uuid
from collections.abc import Callable, Iterator, Sequence
from concurrent.futures import FIRST_COMPLETED, ThreadPoolExecutor, wait

from ..diagnostics import error

RETRIES = 3


def _dask():
    try:
        import distributed  # noqa: F401
    except ImportError as exc:
        raise error("--workers and --scheduler need dask.distributed, which "
                    f"{'is not installed' if isinstance(exc, ModuleNotFoundError) else f'does not import ({exc})'}: "
                    "pip install 'sdflang[geometry]'") from None
    import distributed

    return distributed


@contextlib.contextmanager
def cluster(workers: int | None = None, scheduler: str | None = None):
    """A dask Client for --workers/--scheduler, or None to run in this process."""
    if workers is not None and scheduler is not None:
        raise error("give --workers or --scheduler, not both")
    if workers is None and scheduler is None:
        yield None
        return
    distributed = _dask()
    import logging

    for name in ("distributed", "distributed.nanny", "distributed.scheduler", "distributed.worker"):
        logging.getLogger(name).setLevel(logging.ERROR)
    if workers is not None:
        if workers < 1:
            raise error(f"--workers {workers}: must be at least 1")
        local = distributed.LocalCluster(n_workers=workers, threads_per_worker=1, processes=True,
                                         dashboard_address=":0", silence_logs=40)
        try:
            with distributed.Client(local) as client:
                yield client
        finally:
            local.close()
        return
    try:
        client = distributed.Client(scheduler, timeout=20)
    except (OSError, TimeoutError, ValueError) as exc:
        raise error(f"--scheduler '{scheduler}': cannot connect: {exc}") from None
    with client:
        yield client


def run_blocks(fn: Callable, sampler, blocks: Sequence, client=None, progress=None,
               weights: Sequence[int] | None = None, window: int | None = None) -> Iterator[tuple[int, object]]:
    """Yield (index, fn(sampler, blocks[index])) for every block. ``progress`` is a tqdm bar
    (or None) advanced by ``weights[index]`` (voxels) as each block finishes."""
    def advance(i: int) -> None:
        if progress is not None:
            progress.update(weights[i] if weights is not None else 1)

    if client is None:
        threads = min(len(blocks), os.cpu_count() or 1)
        if threads <= 1:
            for i, block in enumerate(blocks):
                result = fn(sampler, block)
                advance(i)
                yield i, result
            return
        # one block per thread (numpy, the generated C and marching cubes release the GIL), each
        # sampled by that thread alone; at most 2 blocks per thread in flight
        alone = copy.copy(sampler)
        alone.threads = 1
        with ThreadPoolExecutor(threads) as pool:
            todo = iter(enumerate(blocks))
            running = {}
            for i, block in itertools.islice(todo, 2 * threads):
                running[pool.submit(fn, alone, block)] = i
            while running:
                finished, _ = wait(running, return_when=FIRST_COMPLETED)
                for fut in sorted(finished, key=running.get):
                    i = running.pop(fut)
                    for j, block in itertools.islice(todo, 1):
                        running[pool.submit(fn, alone, block)] = j
                    advance(i)
                    yield i, fut.result()
        return
    distributed = _dask()
    nworkers = max(1, len(client.scheduler_info().get("workers", {})))
    window = window or 2 * nworkers + 2
    sampler.threads = 1
    # hash=False: a fresh key per run (content-hashed keys of consecutive runs collide with the
    # release of the previous run's copy: "lost dependencies")
    state = {"remote": client.scatter(sampler, broadcast=True, hash=False), "copy": 0}
    run = uuid.uuid4().hex
    pending: dict[str, tuple[int, int]] = {}  # task key -> (block, the copy of the sampler it reads)
    lost: dict[int, int] = {}  # block -> how often its sampler copy was lost under it
    queue = distributed.as_completed()
    todo = iter(enumerate(blocks))

    def submit(i: int, block) -> None:
        key = f"sdf-block-{run}-{i}" + (f"-r{lost[i]}" if i in lost else "")
        fut = client.submit(fn, state["remote"], block, pure=False, retries=RETRIES, key=key)
        pending[fut.key] = (i, state["copy"])
        queue.add(fut)

    def submit_next() -> bool:
        for i, block in todo:
            submit(i, block)
            return True
        return False

    for _ in range(window):
        if not submit_next():
            break
    for fut in queue:
        i, copy_ = pending.pop(fut.key)
        try:
            result = fut.result()
        except Exception as exc:  # a task that failed RETRIES times: report it, stop the rest
            if fut.status == "cancelled" and lost.get(i, 0) < RETRIES:
                # a killed worker can take the scattered sampler with it (the scheduler then
                # forgets the tasks that read it): scatter it again, once per loss, and resubmit
                if copy_ == state["copy"]:
                    state["remote"] = client.scatter(sampler, broadcast=True, hash=False)
                    state["copy"] += 1
                lost[i] = lost.get(i, 0) + 1
                submit(i, blocks[i])
                continue
            for other in list(queue.futures):
                other.cancel()
            raise error(f"block {i} failed on the cluster: {type(exc).__name__}: {exc}") from None
        fut.release()
        advance(i)
        submit_next()
        yield i, result


def progress_bar(total: int, desc: str, enabled: bool | None = None):
    """A tqdm bar over voxels on stderr (shown when stderr is a terminal unless told)."""
    if enabled is None:
        enabled = sys.stderr.isatty()
    if not enabled:
        return contextlib.nullcontext(None)
    from tqdm import tqdm

    return tqdm(total=total, desc=desc, unit="vox", unit_scale=True, file=sys.stderr, dynamic_ncols=True)
