"""A CSV log written as a flight goes: the plant's log and the controller's flight log.

Constant memory over a long flight (a row is written when its step is done), flushed at least every
:data:`FLUSH_PERIOD_S` and closed on any exit of the process loop (including SIGTERM and Ctrl-C), so
at most the last period is lost to a SIGKILL.
"""

from __future__ import annotations

import csv
import time
from collections.abc import Iterable, Sequence
from pathlib import Path
from typing import Any

FLUSH_PERIOD_S = 1.0
"""Longest time between flushes of a log, s (monotonic clock)."""


class CsvLog:
    """One CSV file: its header at creation, then :meth:`write_row` per step.

    Parameters
    ----------
    path : Path
        The file (its directory is made); an existing file is replaced.
    header : sequence of str
        The column names, written as the first row.
    """

    def __init__(self, path: Path, header: Sequence[str]) -> None:
        path.parent.mkdir(parents=True, exist_ok=True)
        self._fh = path.open("w", newline="")
        self._w = csv.writer(self._fh)
        self._w.writerow(header)
        self._flushed_s = time.monotonic()
        self.rows = 0
        """Rows written after the header."""

    def write_row(self, row: Iterable[Any]) -> None:
        """Append one row (the values as :mod:`csv` writes them: format them first for exactness)."""
        self._w.writerow(row)
        self.rows += 1

    def flush_due(self, now_s: float) -> None:
        """Flush when the last flush is :data:`FLUSH_PERIOD_S` old at ``now_s`` (:func:`time.monotonic`)."""
        if now_s - self._flushed_s >= FLUSH_PERIOD_S:
            self._fh.flush()
            self._flushed_s = now_s

    def close(self) -> None:
        """Flush and close (again: nothing)."""
        if not self._fh.closed:
            self._fh.close()
