"""Pieces shared by the benchmarks: one BLAS thread, one CPU, the machine's description, the parser."""

from __future__ import annotations

import argparse
import os
import platform
from pathlib import Path
from typing import Any

__all__ = ["ONE_BLAS_THREAD", "argument_parser", "cpu_model", "machine", "pin_one_cpu"]

ONE_BLAS_THREAD: dict[str, str] = {"OPENBLAS_NUM_THREADS": "1", "OMP_NUM_THREADS": "1", "MKL_NUM_THREADS": "1"}
"""``os.environ.update(ONE_BLAS_THREAD)`` before numpy is imported: one BLAS/OpenMP thread
(``OPENBLAS_CORETYPE``, if set, is left as it is)."""

DEFAULT_ARTIFACT = "artifacts/gains-pdt.json"


def argument_parser(doc: str | None) -> argparse.ArgumentParser:
    """A benchmark's parser: the first line of its docstring ``doc``, and ``--artifact`` (the gains to fly)."""
    ap = argparse.ArgumentParser(description=(doc or "").splitlines()[0])
    ap.add_argument("--artifact", default=DEFAULT_ARTIFACT, help=f"gains artifact to fly (default {DEFAULT_ARTIFACT})")
    return ap


def pin_one_cpu() -> int | None:
    """Pin this process to one CPU (the last allowed one); return it, or None if unsupported."""
    if not hasattr(os, "sched_setaffinity"):
        return None
    cpu = max(os.sched_getaffinity(0))
    os.sched_setaffinity(0, {cpu})
    return cpu


def cpu_model() -> str:
    """The CPU's model name (``/proc/cpuinfo``, else :func:`platform.processor`)."""
    try:
        for line in Path("/proc/cpuinfo").read_text().splitlines():
            if line.startswith("model name"):
                return line.split(":", 1)[1].strip()
    except OSError:
        pass
    return platform.processor()


def machine() -> dict[str, Any]:
    """The machine a benchmark ran on: CPU model and count, load average, Python."""
    return {"cpu_model": cpu_model(), "cpus": os.cpu_count(),
            "load_average": list(os.getloadavg()) if hasattr(os, "getloadavg") else None,
            "python": platform.python_version()}
