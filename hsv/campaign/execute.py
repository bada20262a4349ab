"""Where a campaign's chunks run: worker processes on this machine, or an existing Dask cluster.

The runs of every design are cut into chunks (:func:`plan_chunks`); each chunk is one call of
:func:`hsv.campaign.engine.fly_runs` on a worker. Locally the workers are a
``concurrent.futures.ProcessPoolExecutor`` (forked, on Linux, after the compiled kernel and the
designs' shared arrays are ready, so that a worker starts at once; they ignore Ctrl-C, so the
command decides what happens); with ``scheduler`` the same calls are submitted to a Dask
``distributed.Client`` connected to that address (the specs are scattered to every worker
once). Either way a run's result depends only on its spec and index: the executor changes the
speed, never the numbers.

Ctrl-C (KeyboardInterrupt) stops submitting, cancels the chunks not started, waits for those
running and returns what has finished, flagged ``interrupted``.
"""

from __future__ import annotations

import math
import multiprocessing
import signal
import time
from collections.abc import Callable, Sequence
from concurrent.futures import FIRST_COMPLETED, Future, ProcessPoolExecutor, wait
from dataclasses import dataclass
from typing import Any

from hsv.campaign import kernel
from hsv.campaign.engine import CampaignSpec, ChunkResult, fly_runs, shared_data

MAX_CHUNK_RUNS = 64
"""Largest chunk: about 5 s of work for the 420 s ``paper`` flight, so progress and Ctrl-C stay responsive."""

Progress = Callable[[str, int], None]
"""progress(method, runs_just_finished)."""


@dataclass
class CampaignRun:
    """What the executor brought back.

    Attributes
    ----------
    results : dict of method to ChunkResult
        Finished runs of each design, sorted by run index (a design with none is absent).
    wall_s : float
    method_wall_s : dict of method to float
        From the first chunk of that design submitted to its last one finished (chunks of several
        designs overlap at their boundaries).
    executor : str
        ``local(W workers)`` or ``dask(ADDRESS, W workers)``.
    interrupted : bool
    """

    results: dict[str, ChunkResult]
    wall_s: float
    method_wall_s: dict[str, float]
    executor: str
    interrupted: bool = False
    chunks: int = 0


def plan_chunks(runs: int, workers: int, chunk_size: int | None = None) -> list[list[int]]:
    """Run indices 0 .. runs - 1 cut into chunks: about eight per worker, at most :data:`MAX_CHUNK_RUNS`."""
    if runs < 1:
        raise ValueError(f"need at least one run, got {runs}")
    size = chunk_size if chunk_size is not None else max(1, min(MAX_CHUNK_RUNS, math.ceil(runs / (8 * workers))))
    if size < 1:
        raise ValueError(f"chunk size must be positive, got {size}")
    return [list(range(a, min(runs, a + size))) for a in range(0, runs, size)]


_worker_specs: list[CampaignSpec] = []


def _init_worker(specs: list[CampaignSpec]) -> None:
    """Worker start: keep the specs (their shared arrays are then built once per worker), ignore Ctrl-C."""
    signal.signal(signal.SIGINT, signal.SIG_IGN)
    _worker_specs[:] = specs


def _local_chunk(index: int, runs: list[int]) -> ChunkResult:
    return fly_runs(_worker_specs[index], runs)


def dask_chunk(spec: CampaignSpec, runs: list[int]) -> ChunkResult:
    """The task a Dask worker runs (``spec`` arrives once per worker through ``scatter``)."""
    return fly_runs(spec, runs)


def run_chunks(specs: Sequence[CampaignSpec], runs: int, *, workers: int, scheduler: str | None = None,
               chunk_size: int | None = None, progress: Progress | None = None) -> CampaignRun:
    """Fly ``runs`` runs of every spec (design) on the chosen executor (module docstring).

    Raises
    ------
    RuntimeError
        A chunk failed on a worker (the first error; the others are cancelled).
    OSError
        The Dask scheduler cannot be reached.
    """
    chunks = plan_chunks(runs, workers, chunk_size)
    tasks = [(i, c) for i in range(len(specs)) for c in chunks]
    if scheduler is not None:
        return _run_dask(list(specs), tasks, scheduler, progress)
    return _run_local(list(specs), tasks, workers, progress)


def _collect(specs: list[CampaignSpec], parts: dict[int, list[ChunkResult]]) -> dict[str, ChunkResult]:
    return {specs[i].method: ChunkResult.concatenate(p) for i, p in sorted(parts.items()) if p}


def _run_local(specs: list[CampaignSpec], tasks: list[tuple[int, list[int]]], workers: int,
               progress: Progress | None) -> CampaignRun:
    t0 = time.perf_counter()
    parts: dict[int, list[ChunkResult]] = {}
    first: dict[int, float] = {}
    last: dict[int, float] = {}
    interrupted = False
    # fork (Linux): the workers inherit the compiled kernel and each spec's shared arrays, built here
    # once, instead of importing and building them again (about 2 s a worker); spawn elsewhere
    method = "fork" if "fork" in multiprocessing.get_all_start_methods() else "spawn"
    if method == "fork":
        kernel.compiled_fly_block()
        for spec in specs:
            shared_data(spec)
    ctx = multiprocessing.get_context(method)
    pool = ProcessPoolExecutor(max_workers=workers, mp_context=ctx, initializer=_init_worker, initargs=(specs,))
    pending: dict[Future[ChunkResult], tuple[int, list[int]]] = {}
    queue = list(tasks)
    try:
        # keep two chunks per worker in flight: the pool starts them in order, designs one after the other
        while queue or pending:
            while queue and len(pending) < 2 * workers:
                i, c = queue.pop(0)
                first.setdefault(i, time.perf_counter())
                pending[pool.submit(_local_chunk, i, c)] = (i, c)
            done, _ = wait(pending, return_when=FIRST_COMPLETED)
            for fut in done:
                i, c = pending.pop(fut)
                parts.setdefault(i, []).append(fut.result())
                last[i] = time.perf_counter()
                if progress is not None:
                    progress(specs[i].method, len(c))
    except KeyboardInterrupt:
        interrupted = True
        for fut in pending:
            fut.cancel()
        for fut, (i, _c) in pending.items():
            if not fut.cancelled():
                try:
                    parts.setdefault(i, []).append(fut.result())
                    last[i] = time.perf_counter()
                except Exception:
                    pass
    finally:
        pool.shutdown(wait=True, cancel_futures=True)
    wall = time.perf_counter() - t0
    return CampaignRun(_collect(specs, parts), wall, {specs[i].method: last[i] - first[i] for i in last},
                       f"local({workers} workers)", interrupted, len(tasks))


def _run_dask(specs: list[CampaignSpec], tasks: list[tuple[int, list[int]]], scheduler: str,
              progress: Progress | None) -> CampaignRun:
    import importlib

    dist: Any = importlib.import_module("distributed")  # untyped library: its objects are Any here
    t0 = time.perf_counter()
    parts: dict[int, list[ChunkResult]] = {}
    first: dict[int, float] = {}
    last: dict[int, float] = {}
    interrupted = False
    client = dist.Client(scheduler, timeout=30)
    try:
        n_workers = len(client.scheduler_info()["workers"])
        scattered: list[Any] = client.scatter(specs, broadcast=True)
        futures = []
        meta: dict[Any, tuple[int, list[int]]] = {}
        for i, c in tasks:
            first.setdefault(i, time.perf_counter())
            f = client.submit(dask_chunk, scattered[i], c, pure=False)
            meta[f.key] = (i, c)
            futures.append(f)
        collected: set[Any] = set()
        try:
            for fut in dist.as_completed(futures):
                i, c = meta[fut.key]
                parts.setdefault(i, []).append(fut.result())
                collected.add(fut.key)
                last[i] = time.perf_counter()
                if progress is not None:
                    progress(specs[i].method, len(c))
        except KeyboardInterrupt:
            interrupted = True
            client.cancel([f for f in futures if not f.done()])
            for f in futures:
                if f.key not in collected and f.status == "finished":
                    i, _c = meta[f.key]
                    parts.setdefault(i, []).append(f.result())
                    last[i] = time.perf_counter()
    finally:
        client.close()
    wall = time.perf_counter() - t0
    return CampaignRun(_collect(specs, parts), wall, {specs[i].method: last[i] - first[i] for i in last},
                       f"dask({scheduler}, {n_workers} workers)", interrupted, len(tasks))
