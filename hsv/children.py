"""The child processes of ``hsv up``: one ``hsv`` subprocess each, its JSON event lines read on a thread."""

from __future__ import annotations

import contextlib
import json
import os
import queue
import signal
import subprocess
import sys
import threading
import time
from pathlib import Path
from typing import IO, Any

from ground_station.viewer import signal_until_exit


class ChildFailed(RuntimeError):
    """A child process exited or said it failed before it was done."""


class Child:
    """One ``hsv`` subprocess whose stdout carries JSON event lines."""

    def __init__(self, name: str, argv: list[str], run_dir: Path, *, stdin: bool = False,
                 env: dict[str, str] | None = None) -> None:
        self.name = name
        self.err_path = run_dir / f"{name}.stderr.log"
        self._err: IO[str] = self.err_path.open("w")
        env = dict(os.environ, PYTHONUNBUFFERED="1", **(env or {}))
        self.proc = subprocess.Popen(
            [sys.executable, "-m", "hsv", *argv], stdout=subprocess.PIPE, stderr=self._err,
            stdin=subprocess.PIPE if stdin else subprocess.DEVNULL, text=True, env=env,
            # a terminal's Ctrl-C (SIGINT to its foreground process group) reaches hsv up only: it stops the
            # children in order (the plant first, at a step's boundary; hsv.orchestrator, "Stopping")
            start_new_session=True,
        )
        self.events: queue.Queue[dict[str, Any]] = queue.Queue()
        self._reader = threading.Thread(target=self._read, name=f"{name}-stdout", daemon=True)
        self._reader.start()

    def _read(self) -> None:
        assert self.proc.stdout is not None
        for line in self.proc.stdout:
            line = line.strip()
            if not line:
                continue
            try:
                self.events.put(json.loads(line))
            except ValueError:
                self.events.put({"event": "text", "text": line})
        self.events.put({"event": "exit", "returncode": self.proc.wait()})

    def next_event(self, timeout_s: float) -> dict[str, Any] | None:
        """The next event line, or None after ``timeout_s``."""
        try:
            return self.events.get(timeout=timeout_s)
        except queue.Empty:
            return None

    def wait_event(self, name: str, timeout_s: float) -> dict[str, Any]:
        """Wait for event ``name``; raise :class:`ChildFailed` on exit, failure or timeout."""
        deadline = time.monotonic() + timeout_s
        while True:
            ev = self.next_event(max(0.0, deadline - time.monotonic()))
            if ev is None:
                raise ChildFailed(f"{self.name}: no '{name}' within {timeout_s:.0f} s ({self.tail()})")
            if ev.get("event") == name:
                return ev
            if ev.get("event") in ("exit", "failed"):
                raise ChildFailed(f"{self.name} {ev.get('event')} before '{name}': {ev} ({self.tail()})")

    def wait_done(self, timeout_s: float) -> dict[str, Any] | None:
        """The summary of the child's ``done`` (or ``failed``) line; None when it exits without one or none
        comes within ``timeout_s``."""
        deadline = time.monotonic() + timeout_s
        while True:
            ev = self.next_event(min(0.2, max(0.0, deadline - time.monotonic())))
            if ev is None:  # nothing more can come once its output is read to the end
                if (not self._reader.is_alive() and self.events.empty()) or time.monotonic() >= deadline:
                    return None
                continue
            if ev.get("event") in ("done", "failed") and isinstance(ev.get("summary"), dict):
                return dict(ev["summary"])
            if ev.get("event") == "exit":
                self.events.put(ev)  # a later wait sees the exit too
                return None

    def signal(self, sig: int = signal.SIGINT) -> None:
        """Send ``sig`` to the child if it still runs (SIGINT: it ends its flight and writes what it has)."""
        if self.proc.poll() is None:
            with contextlib.suppress(ProcessLookupError):
                self.proc.send_signal(sig)

    def send_line(self, text: str = "") -> None:
        """Write one line to the child's stdin (releases a plant hold)."""
        assert self.proc.stdin is not None
        self.proc.stdin.write(text + "\n")
        self.proc.stdin.flush()

    def tail(self, n: int = 5) -> str:
        """Last lines of the child's stderr."""
        self._err.flush()
        try:
            lines = self.err_path.read_text().strip().splitlines()
        except OSError:
            return ""
        return " | ".join(lines[-n:])

    def stop(self, timeout_s: float = 10.0, grace_s: float = 0.0) -> int | None:
        """Wait ``grace_s`` for the child to exit by itself, then SIGINT, SIGTERM and SIGKILL, each after
        ``timeout_s``; return the exit status."""
        with contextlib.suppress(subprocess.TimeoutExpired):
            self.proc.wait(grace_s)
        signal_until_exit(self.proc, (signal.SIGINT, signal.SIGTERM, signal.SIGKILL), timeout_s)
        if self.proc.stdin is not None:
            with contextlib.suppress(OSError):
                self.proc.stdin.close()
        self._err.close()
        return self.proc.poll()


def free_port() -> int:
    """A TCP port free on 127.0.0.1 now (a process started next binds it; tests and benchmarks)."""
    import socket

    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


def new_run_dir(runs_dir: Path) -> Path:
    """A fresh ``runs/<UTC time>-<n>`` directory (never an existing one)."""
    runs_dir.mkdir(parents=True, exist_ok=True)
    stamp = time.strftime("%Y%m%dT%H%M%SZ", time.gmtime())
    for n in range(1000):
        path = runs_dir / f"{stamp}-{n:03d}"
        try:
            path.mkdir()
            return path
        except FileExistsError:
            continue
    raise RuntimeError(f"no free run directory under {runs_dir}")
