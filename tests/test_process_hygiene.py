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
from test_service import Proc, free_port, service_artifact

__all__ = ["service_artifact"]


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


def _hsv_processes_of(root: str) -> list[tuple[int, str]]:
    """Marked processes whose command line names this run's directory (its children say where they log)."""
    return [(pid, cmd) for pid, cmd in marked_processes() if root in cmd]


def test_hsv_up_leaves_nothing_behind_when_it_fails_at_start(tmp_path: Path, service_artifact: Path) -> None:
    """The plant's port is taken: ``hsv up`` fails at start (exit 1) and stops the children it started."""
    from held_port import taken_port
    from test_service import HSV, write_scenario

    scenario = write_scenario(tmp_path / "s.toml", 5.0)
    with taken_port() as plant_port:
        done = subprocess.run([*HSV, "up", "--lockstep", "--scenario", str(scenario), "--artifact",
                               str(service_artifact), "--viewer", "none", "--runs-dir", str(tmp_path / "runs"),
                               "--plant-port", str(plant_port), "--gs-port", str(free_port()),
                               "--zenoh-port", str(free_port())], capture_output=True, text=True, timeout=120)
    assert done.returncode != 0
    assert _wait_until(lambda: not _hsv_processes_of(str(tmp_path)), 15.0), _hsv_processes_of(str(tmp_path))


def test_hsv_up_leaves_nothing_behind_when_interrupted(tmp_path: Path, service_artifact: Path) -> None:
    """Ctrl-C while it flies: every child (plant, controller, bridge) is gone after ``hsv up`` exits."""
    from test_service import HSV, write_scenario

    scenario = write_scenario(tmp_path / "long.toml", 60.0)
    up = subprocess.Popen([*HSV, "up", "--scenario", str(scenario), "--artifact", str(service_artifact),
                           "--viewer", "none", "--runs-dir", str(tmp_path / "runs"), "--plant-port", str(free_port()),
                           "--gs-port", str(free_port()), "--zenoh-port", str(free_port())],
                          stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True)
    assert up.stderr is not None
    for line in up.stderr:  # progress lines: wait until it flies
        if "flying" in line:
            break
    assert len(_hsv_processes_of(str(tmp_path))) >= 3  # plant, controller, bridge (+ hsv up itself)
    up.send_signal(2)
    assert up.wait(60) == 130
    assert _wait_until(lambda: not _hsv_processes_of(str(tmp_path)), 15.0), _hsv_processes_of(str(tmp_path))
