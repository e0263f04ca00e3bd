"""A bake on a Dask cluster: its shards (usdbtf.pipeline.workarea) as tasks, then the merge in this process,
whose compression hands its passes over the raw store (block by block) and its textures' pages to
the same workers.

`usdbtf bake ... --workers N` starts a LocalCluster of N worker processes; `--scheduler ADDRESS`
submits to a running cluster whose workers see the same file system (the work area is where the
shards meet). Each task is `bake(..., shard=(k, N))`: it builds its own embree scene (they do not
pickle) and recomputes the precompute, which is deterministic, so any worker may run any shard and
the merge publishes the bytes one process would. The compression's units (usdbtf.compress.tucker's
block_*) are pure functions of the raw store and their arguments, reduced here in block order, and
a texture page (usdbtf.formats.textures.coefficient_page) a function of the stored arrays, so they too
give the same bytes on any worker. dask is imported only here.
"""

from __future__ import annotations

import os
import time
from collections import deque
from pathlib import Path

from usdbtf.errors import InputError, UsageError
from usdbtf.usd.stage import StageFile

# How often the work area is counted for the progress bar while the shards run.
POLL_SECONDS = 0.5
SCHEDULER_TIMEOUT = "10s"
# Compression tasks in flight per worker: enough to keep each busy while the parent takes the
# results in block order, few enough that the results waiting (a block's cores: up to 100 MB at
# 16x32 directions) stay small.
UNITS_IN_FLIGHT = 2


def _limit_numba(threads: int) -> None:
    import numba

    numba.set_num_threads(max(1, min(threads, numba.config.NUMBA_NUM_THREADS)))


def _run_shard(stage: str, out: str, settings, compress, prim_path, shard: tuple[int, int], threads: int) -> dict:
    """One shard, in a worker process. numba's threads are limited to the worker's share of the
    machine's cores: N workers each with every core would oversubscribe them."""
    _limit_numba(threads)
    from usdbtf.pipeline.bake import bake

    # checked where the bake was asked for: a worker of a farm sees the same shared paths
    return bake(StageFile(stage, prim_path), out, settings, compress=compress, shard=shard)


def _run_unit(unit, raw_dir: str, rect, threads: int, shared: tuple):
    """One compression unit, in a worker process: the store opened here, a thread pool of the
    worker's share of the cores, BLAS on one thread a task (as in-process)."""
    from concurrent.futures import ThreadPoolExecutor

    from threadpoolctl import threadpool_limits

    from usdbtf.formats.store import RawStore

    _limit_numba(threads)
    with threadpool_limits(1), ThreadPoolExecutor(threads) as pool:
        return unit(RawStore(raw_dir), rect, pool, *shared)


class _Mapped:
    """A memory-mapped .npy file (np.load(..., mmap_mode="r")) sent to a worker as its path, not its
    contents; the worker maps it again (a shared file system)."""

    def __init__(self, array):
        self.path, self.shape = array.filename, array.shape

    def open(self):
        import numpy as np

        array = np.load(self.path, mmap_mode="r")
        if array.shape != self.shape:
            raise ValueError(f"{self.path} changed while a task was sent with it")
        return array


def _run_page(page, threads: int, args: tuple) -> None:
    """One texture page (usdbtf.formats.textures.coefficient_page), in a worker process."""
    _limit_numba(threads)
    page(*[a.open() if isinstance(a, _Mapped) else a for a in args])


class ClusterUnits:
    """A compression's runner on a Dask cluster: as compress_store's units, each block's unit is a
    task, the results yielded in block order; as the textures' page runner (pages), each page of
    coefficient maps is a task. At most UNITS_IN_FLIGHT tasks a worker at once. The workers read
    the raw store and the compressed arrays, and write the pages, at the paths this process gives
    (a shared file system, as for the shards)."""

    def __init__(self, client, threads: int):
        self.client, self.threads = client, threads
        self.tasks = 0  # tasks submitted, for the summary

    def _in_order(self, fn, calls):
        """fn(*args) for each args of calls as tasks, a bounded number at once; their results in order."""
        client = self.client
        window = UNITS_IN_FLIGHT * max(1, len(client.scheduler_info()["workers"]))
        pending, waiting = iter(calls), deque()

        def submit_next() -> None:
            args = next(pending, None)
            if args is not None:
                waiting.append(client.submit(fn, *args, pure=False))
                self.tasks += 1

        for _ in range(window):
            submit_next()
        while waiting:
            result = waiting.popleft().result()  # a task's error, raised here as it was in its worker
            submit_next()
            yield result

    def __call__(self, unit, store, pool, blocks, *shared):
        shared_future = self.client.scatter([tuple(shared)], broadcast=True)[0]  # once, not per task
        return self._in_order(
            _run_unit, ((unit, str(store.path), rect, self.threads, shared_future) for rect in blocks)
        )

    def pages(self, page, pages: list[tuple]) -> None:
        import numpy as np

        scattered = {}  # an array the pages share (a side's exponents) is sent once, not per page

        def sent(a):
            if isinstance(a, np.memmap):
                return _Mapped(a)
            if isinstance(a, np.ndarray):
                if id(a) not in scattered:
                    scattered[id(a)] = self.client.scatter([a], broadcast=True)[0]
                return scattered[id(a)]
            return a

        calls = ((page, self.threads, tuple(sent(a) for a in args)) for args in pages)
        for _ in self._in_order(_run_page, calls):
            pass


def _client(workers: int | None, scheduler: str | None):
    # The scheduler's and workers' own log lines are for cluster operators, not on a bake's stderr
    # (a user's setting wins; worker processes inherit it).
    os.environ.setdefault("DASK_LOGGING__DISTRIBUTED", "error")
    try:
        from dask.distributed import Client, LocalCluster
    except ImportError:
        raise UsageError("--workers and --scheduler need dask: pip install 'usdbtf[cluster]'") from None
    if scheduler is not None:
        try:
            return Client(scheduler, timeout=SCHEDULER_TIMEOUT), None
        except (OSError, TimeoutError) as exc:
            raise InputError(f"cannot reach the Dask scheduler at {scheduler}: {exc}") from None
    cluster = LocalCluster(n_workers=workers, threads_per_worker=1, processes=True, dashboard_address=None)
    return Client(cluster), cluster


def bake_on_cluster(
    stage_path: str | StageFile,
    out: str | Path | None,
    settings,
    compress,
    *,
    workers: int | None = None,
    scheduler: str | None = None,
    resume: bool = False,
    progress=None,
) -> dict:
    """Bake as shards on a Dask cluster, then merge. Without resume an unfinished bake's work area
    is removed first (with a note), as an in-process bake does. Returns the merge's summary with a
    "cluster" entry (workers, shards, and the seconds the shards and the merge took)."""
    from usdbtf.pipeline.bake import data_dir_for, default_output, merge
    from usdbtf.pipeline.workarea import WorkArea
    from usdbtf.usd.stage import stage_file

    source = stage_file(stage_path)
    stage, prim_path = source.path, source.prim
    out = Path(out) if out is not None else default_output(stage)
    if not out.parent.is_dir():
        raise InputError(f"output folder {out.parent} does not exist")
    started = time.perf_counter()
    area = WorkArea(out, data_dir_for(out))
    client, cluster = _client(workers, scheduler)
    try:
        # shared with the shards: a whole bake of the same output started meanwhile is refused
        with area.locked(shared=True):
            if not resume and area.path.exists():
                area.discard()
            shards = _run_shards(client, stage, out, settings, compress, prim_path, scheduler, progress)
        merge_started = time.perf_counter()
        units = ClusterUnits(client, _worker_threads(client, scheduler))
        summary = merge(out, progress=progress, compress_units=units)
    finally:
        client.close()
        if cluster is not None:
            cluster.close()
    summary["seconds"]["shade"] = round(shards[0], 3)  # the cluster's, in place of the merge's none
    summary["seconds"]["total"] = round(time.perf_counter() - started, 3)
    summary["cluster"] = {
        "workers": shards[1],
        "shards": shards[2],
        "scheduler": scheduler or "LocalCluster",
        "shards_seconds": round(shards[0], 3),
        "merge_seconds": round(time.perf_counter() - merge_started, 3),
        "compression_tasks": units.tasks,
        "total_seconds": round(time.perf_counter() - started, 3),
    }
    return summary


def merge_on_cluster(
    out: str | Path, *, workers: int | None = None, scheduler: str | None = None, progress=None
) -> dict:
    """usdbtf merge with the compression's passes on a Dask cluster (a farm's merge task that fans
    out to one): pipeline.merge's summary with a "cluster" entry."""
    from usdbtf.pipeline.bake import merge

    started = time.perf_counter()
    client, cluster = _client(workers, scheduler)
    try:
        units = ClusterUnits(client, _worker_threads(client, scheduler))
        summary = merge(out, progress=progress, compress_units=units)
        n = len(client.scheduler_info()["workers"])
    finally:
        client.close()
        if cluster is not None:
            cluster.close()
    summary["cluster"] = {
        "workers": n,
        "scheduler": scheduler or "LocalCluster",
        "compression_tasks": units.tasks,
        "merge_seconds": round(time.perf_counter() - started, 3),
    }
    return summary


def _run_shards(client, stage, out, settings, compress, prim_path, scheduler, progress) -> tuple[float, int, int]:
    """Every shard on the cluster, one per worker; returns (seconds, workers, shards)."""
    from usdbtf.formats.store import plan_layout

    started = time.perf_counter()
    n = len(client.scheduler_info()["workers"]) or 1
    threads = _worker_threads(client, scheduler)
    w, h = settings.resolution
    d = len(settings.directions)
    layout = plan_layout(h, w, d, d, dtype=settings.raw_dtype)
    shards = min(n, layout.view_groups)
    tasks = [(k, shards) for k in range(1, shards + 1)]
    futures = client.map(
        _run_shard,
        [stage] * shards,
        [str(out)] * shards,
        [settings] * shards,
        [compress] * shards,
        [prim_path] * shards,
        tasks,
        [threads] * shards,
        pure=False,
    )
    _follow(futures, out, d, layout.views_per_chunk, progress)
    for f in futures:
        f.result()  # a shard's error, raised here as it was in its worker
    return time.perf_counter() - started, n, shards


def _worker_threads(client, scheduler: str | None) -> int:
    """The threads each worker's tasks use: this machine's cores divided among a LocalCluster's
    workers; all of a machine's cores on a cluster of its own machines (one worker a machine)."""
    cores = os.cpu_count() or 1
    return max(1, cores // (len(client.scheduler_info()["workers"]) or 1)) if scheduler is None else cores


def _follow(futures, out: Path, views: int, views_per_group: int, progress) -> None:
    """Until every shard has ended: the views done, counted from the work area's markers, into
    progress (the same bar as an in-process bake's)."""
    from usdbtf.pipeline.bake import data_dir_for
    from usdbtf.pipeline.workarea import GROUPS, WorkArea

    area = WorkArea(out, data_dir_for(out))
    while True:
        finished = all(f.done() for f in futures)
        if progress is not None and (area.path / GROUPS).is_dir():
            progress("shade", min(views, views_per_group * len(area.done_groups())), views)
        if finished:
            return
        time.sleep(POLL_SECONDS)
