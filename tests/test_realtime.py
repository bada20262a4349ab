"""Entering the real-time loop and the controller's telemetry thread (interfaces/realtime.py, flight_controller)."""

from __future__ import annotations

import gc
import json
import os
import subprocess
import sys
import threading
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

import pytest

from flight_controller.telemetry import TelemetryPublisher
from interfaces.realtime import enter_realtime, keep_cpu_awake

HSV = [sys.executable, "-m", "hsv"]


def test_enter_realtime_freezes_the_heap_and_pins_the_thread() -> None:
    before = os.sched_getaffinity(0)
    cpu = min(before)
    try:
        assert enter_realtime(0, cpu) == []
        assert gc.get_freeze_count() > 0
        assert os.sched_getaffinity(0) == {cpu}
    finally:
        gc.unfreeze()
        os.sched_setaffinity(0, before)


def test_enter_realtime_reports_what_it_cannot_apply() -> None:
    before = os.sched_getaffinity(0)
    try:
        refused = enter_realtime(0, 4096)  # no such CPU
        assert len(refused) == 1 and "CPU 4096 refused" in refused[0]
        assert os.sched_getaffinity(0) == before
    finally:
        gc.unfreeze()


def test_a_cpu_that_does_not_exist_is_a_usage_error() -> None:
    proc = subprocess.run([*HSV, "plant", "--cpu", "4096", "--port", "0"], capture_output=True, text=True, timeout=60)
    assert proc.returncode == 2
    assert "CPU 4096 is not available" in proc.stderr
    proc = subprocess.run([*HSV, "plant", "--keep-cpu-awake", "--port", "0"], capture_output=True, text=True,
                          timeout=60)
    assert proc.returncode == 2
    assert "--keep-cpu-awake needs --cpu" in proc.stderr


class _Publisher:
    """A zenoh publisher stand-in whose puts wait for ``gate``."""

    def __init__(self) -> None:
        self.gate = threading.Event()
        self.payloads: list[bytes] = []

    def put(self, payload: bytes) -> None:
        self.gate.wait()
        self.payloads.append(payload)


def test_telemetry_thread_publishes_in_order_and_drops_only_when_full() -> None:
    stand_in = _Publisher()
    pub = TelemetryPublisher(stand_in, max_pending=3)
    # the thread takes the first batch and blocks in put; three more fill the queue; the fifth is dropped
    assert pub.put(b"0")
    deadline = threading.Event()
    while pub._queue.qsize() and not deadline.wait(0.01):  # until the thread holds batch 0
        pass
    assert [pub.put(bytes([48 + i])) for i in range(1, 5)] == [True, True, True, False]
    assert pub.dropped_batches == 1
    assert not pub.close(0.2)  # zenoh blocked: close gives up in time instead of hanging the shutdown
    stand_in.gate.set()
    assert pub.close(5.0)
    assert stand_in.payloads == [b"0", b"1", b"2", b"3"]


def test_telemetry_thread_counts_failed_puts() -> None:
    class Failing:
        def put(self, payload: bytes) -> None:
            raise RuntimeError("session closed")

    pub = TelemetryPublisher(Failing(), max_pending=10)
    assert pub.put(b"x") and pub.put(b"y")
    assert pub.close(5.0)
    assert pub.failed_puts == 2


def _wait(predicate: Callable[[], bool], timeout_s: float = 10.0) -> bool:
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        if predicate():
            return True
        time.sleep(0.02)  # polling period of the condition, not a fixed wait
    return False


def test_keep_cpu_awake_spins_at_idle_priority_on_its_cpu_and_stops() -> None:
    cpu = max(os.sched_getaffinity(0))
    spinner = keep_cpu_awake(cpu)
    try:
        assert _wait(lambda: os.sched_getscheduler(spinner.pid) == os.SCHED_IDLE)
        assert os.sched_getaffinity(spinner.pid) == {cpu}
    finally:
        spinner.terminate()
    assert spinner.wait(10) is not None


def test_keep_cpu_awake_dies_with_a_killed_parent() -> None:
    # a parent that starts the spinner, prints its pid and waits to be killed
    code = ("import sys, time\nfrom interfaces.realtime import keep_cpu_awake\n"
            f"p = keep_cpu_awake({min(os.sched_getaffinity(0))})\nprint(p.pid, flush=True)\ntime.sleep(60)\n")
    parent = subprocess.Popen([sys.executable, "-c", code], stdout=subprocess.PIPE, text=True)
    assert parent.stdout is not None
    pid = int(parent.stdout.readline())
    assert _wait(lambda: os.sched_getscheduler(pid) == os.SCHED_IDLE)
    parent.kill()
    parent.wait(10)

    def gone() -> bool:
        try:
            return Path(f"/proc/{pid}/stat").read_text().split()[2] == "Z"  # reaped by init, or a zombie
        except OSError:
            return True

    assert _wait(gone)


def test_spin_receive_returns_what_comes_gives_up_and_sees_the_end() -> None:
    """flight_controller.link.spin_receive: the first bytes' messages, None after the spin, [] at EOF."""
    import socket

    from flight_controller.link import spin_receive
    from interfaces.frames import FrameIntake
    from interfaces.mavlink import MavlinkStream, load_dialect

    d = load_dialect()
    a, b = socket.socketpair()
    stream = MavlinkStream(a, d, source_system=1, source_component=1)
    intake = FrameIntake(stream.mav)
    sender = d.MAVLink(None, srcSystem=1, srcComponent=200)
    t0 = time.perf_counter()
    assert spin_receive(stream, intake, 0.02) is None
    assert time.perf_counter() - t0 >= 0.02
    threading.Timer(0.005, lambda: b.sendall(sender.heartbeat_encode(1, 1, 0, 0, 0).pack(sender))).start()
    msgs = spin_receive(stream, intake, 5.0)
    assert msgs is not None and [m.get_type() for m in msgs] == ["HEARTBEAT"]
    b.close()
    assert spin_receive(stream, intake, 5.0) == [] and stream.closed
    a.close()


def _processes() -> dict[int, tuple[int, list[str]]]:
    """pid -> (parent pid, argv) of every process readable in /proc."""
    out: dict[int, tuple[int, list[str]]] = {}
    for entry in Path("/proc").iterdir():
        if not entry.name.isdigit():
            continue
        try:
            argv = (entry / "cmdline").read_bytes().split(b"\0")
            ppid = int(next(line for line in (entry / "status").read_text().splitlines()
                            if line.startswith("PPid:")).split()[1])
        except (OSError, StopIteration, ValueError):
            continue
        out[int(entry.name)] = (ppid, [a.decode(errors="replace") for a in argv if a])
    return out


def test_the_flag_combinations_that_cannot_work_are_usage_errors() -> None:
    for argv, message in ((["up", "--fc-cpu", "0"], "--fc-cpu needs --cpu"),
                          (["fc", "--keep-cpu-awake", "--artifact", "missing.json"], "--keep-cpu-awake needs --cpu")):
        proc = subprocess.run([*HSV, *argv], capture_output=True, text=True, timeout=60)
        assert proc.returncode == 2 and message in proc.stderr, proc.stderr


def test_hsv_up_pins_the_controller_to_its_own_cpu_and_keeps_it_awake(tmp_path: Path, gains_artifacts: dict[str, Path]
                                                                      ) -> None:
    """``--cpu P --fc-cpu C --keep-cpu-awake``: the controller's loop thread on C with a SCHED_IDLE spinner
    of its own there (the plant keeps P awake), and every one of them gone when the flight ends."""
    from hsv.orchestrator import free_port

    cpus = sorted(os.sched_getaffinity(0))
    if len(cpus) < 2:
        pytest.skip("needs two CPUs")
    plant_cpu, fc_cpu = cpus[-1], cpus[0]
    gs_port = free_port()
    up = subprocess.Popen([*HSV, "up", "--scenario", "paper", "--duration", "6", "--artifact",
                           str(gains_artifacts["pdt"]), "--viewer", "none", "--runs-dir", str(tmp_path / "runs"),
                           "--plant-port", str(free_port()), "--gs-port", str(gs_port), "--zenoh-port",
                           str(free_port()), "--cpu", str(plant_cpu), "--fc-cpu", str(fc_cpu), "--keep-cpu-awake",
                           "--json", "--quiet"], stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    seen: dict[str, Any] = {}
    try:
        def pinned() -> bool:
            procs = _processes()
            fc = [pid for pid, (_, argv) in procs.items() if "fc" in argv and str(gs_port) in argv]
            if len(fc) != 1 or os.sched_getaffinity(fc[0]) != {fc_cpu}:
                return False
            spinners = [pid for pid, (ppid, _) in procs.items() if ppid == fc[0]]
            if len(spinners) != 1 or os.sched_getscheduler(spinners[0]) != os.SCHED_IDLE:
                return False
            seen.update(fc=fc[0], spinner=spinners[0], spinner_cpus=os.sched_getaffinity(spinners[0]))
            return True

        assert _wait(pinned, timeout_s=60.0), "the controller was never pinned with its spinner"
        out, err = up.communicate(timeout=120)
    finally:
        if up.poll() is None:
            up.kill()
            up.wait()
    assert up.returncode == 0 and json.loads(out)["ok"], err[-2000:]
    assert seen["spinner_cpus"] == {fc_cpu}
    assert not any(pid in _processes() for pid in (seen["fc"], seen["spinner"]))
