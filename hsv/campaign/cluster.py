"""A real Dask cluster on this machine's loopback: ``dask scheduler`` and ``dask worker`` processes.

For the tests, the benchmark and a user trying ``hsv campaign --scheduler`` before going to
several machines (docs/campaigns.md shows the multi-machine commands). Everything listens on
127.0.0.1, dashboards off; each process runs in its own session and is stopped with its
children (its process group) when the context ends.
"""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import time
from collections.abc import Iterator
from contextlib import contextmanager
from pathlib import Path
from typing import Any


def _start(cmd: list[str], log: Path) -> subprocess.Popen[bytes]:
    with log.open("wb") as fh:
        return subprocess.Popen(cmd, stdout=fh, stderr=subprocess.STDOUT, start_new_session=True)


def _stop(procs: list[subprocess.Popen[bytes]]) -> None:
    for p in reversed(procs):
        if p.poll() is None:
            os.killpg(p.pid, signal.SIGTERM)
    for p in procs:
        try:
            p.wait(timeout=20)
        except subprocess.TimeoutExpired:
            os.killpg(p.pid, signal.SIGKILL)
            p.wait()


@contextmanager
def loopback_cluster(n_workers: int, log_dir: Path, timeout_s: float = 120.0) -> Iterator[str]:
    """Start a scheduler and ``n_workers`` single-threaded workers on 127.0.0.1; yield the scheduler address.

    Waits (with a deadline, not a fixed sleep) for the scheduler file, then for every worker to
    register. Logs go to ``log_dir/{scheduler,worker<i>}.log``.

    Raises
    ------
    RuntimeError
        The scheduler died or the cluster was not up within ``timeout_s`` (the log is in the message).
    """
    import importlib

    dist: Any = importlib.import_module("distributed")  # untyped library
    log_dir.mkdir(parents=True, exist_ok=True)
    dask = str(Path(sys.executable).parent / "dask")
    sched_file = log_dir / "scheduler.json"
    sched_file.unlink(missing_ok=True)
    procs = [_start([dask, "scheduler", "--host", "127.0.0.1", "--port", "0", "--no-dashboard",
                     "--scheduler-file", str(sched_file)], log_dir / "scheduler.log")]
    try:
        deadline = time.monotonic() + timeout_s
        while not (sched_file.exists() and sched_file.stat().st_size > 0):
            if procs[0].poll() is not None or time.monotonic() > deadline:
                raise RuntimeError(f"the Dask scheduler did not start: {(log_dir / 'scheduler.log').read_text()}")
            time.sleep(0.05)
        address = str(json.loads(sched_file.read_text())["address"])
        for i in range(n_workers):
            procs.append(_start([dask, "worker", address, "--host", "127.0.0.1", "--nworkers", "1", "--nthreads", "1",
                                 "--no-dashboard", "--name", f"w{i}"], log_dir / f"worker{i}.log"))
        with dist.Client(address, timeout=timeout_s) as client:
            client.wait_for_workers(n_workers, timeout=max(1.0, deadline - time.monotonic()))
        yield address
    finally:
        _stop(procs)
