"""No process outlives its starter: the session's leftover check, and a wrapper's child stopped with it.

``conftest.no_process_left_behind`` fails the suite when a process a test started (and everything
they started: the mark is inherited through the environment) is still running at the end.
"""

from __future__ import annotations

import subprocess
import sys
import time
from pathlib import Path

from conftest import marked_processes
from test_service import Proc, free_port


def _wait_until(cond: object, timeout_s: float = 20.0) -> bool:
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        if cond():  # type: ignore[operator]
            return True
        time.sleep(0.1)
    return False


def test_the_leftover_check_sees_a_started_process_and_its_end() -> None:
    child = subprocess.Popen([sys.executable, "-c", "import time; time.sleep(120)"])
    try:
        assert _wait_until(lambda: any(pid == child.pid for pid, _ in marked_processes()))
    finally:
        child.kill()
        child.wait()
    assert not any(pid == child.pid for pid, _ in marked_processes())


def test_stopping_the_rerun_wrapper_stops_the_viewer_it_started(tmp_path: Path) -> None:
    """``.venv/bin/rerun`` is a Python wrapper that starts the viewer binary as its child; the
    compose test started it this way and its child used to outlive the suite."""
    port = free_port()
    proc = Proc([str(Path(sys.executable).with_name("rerun")), "--serve-web", "--bind", "127.0.0.1", "--port",
                 str(port)], tmp_path / "rerun.log")
    try:
        assert _wait_until(lambda: sum("rerun" in cmd for _, cmd in marked_processes()) >= 2), marked_processes()
    finally:
        proc.stop()
    assert _wait_until(lambda: not any("--serve-web" in cmd for _, cmd in marked_processes()), 10.0), \
        marked_processes()
