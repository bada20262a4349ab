"""Ctrl-C and SIGTERM lose nothing (issue 21, item 2), on real processes on loopback.

* ``hsv up`` in real time, SIGINT to its process group as a terminal's Ctrl-C after 20 s of flight: the run
  directory is named, ``flight_log.csv`` holds every step the plant flew (its count in ``summary.json``),
  ``summary.json`` says interrupted, the recording has its summary document; exit status 130.
* Each process stopped alone by SIGTERM writes what it has and exits 130: the plant (its log and summary
  hold every step flown, and the controller, which ends on the plant's close, logged each of them), the
  flight controller (both implementations: its log, its done line and ``--summary`` say interrupted) and
  the rerun bridge (the summary document, its reason the signal, and the compaction).

Every wait polls a condition (progress lines, a log's rows, event lines) with a generous timeout.
"""

from __future__ import annotations

import json
import os
import re
import signal
import subprocess
import time
from pathlib import Path
from typing import Any

from test_service import HSV, Proc, free_port, read_csv, service_artifact, write_scenario

__all__ = ["service_artifact"]  # the fixture, imported for its use here

FLIGHT_S = 20.0
"""How far the real-time ``hsv up`` flight goes before its Ctrl-C (simulated seconds)."""


def _summary_documents(rrd: Path) -> list[tuple[int, str]]:
    """(step, markdown) of every summary document in a recording (rerun's chunk reader)."""
    import rerun.chunk as rc

    reader = rc.RrdReader(rrd)
    (recording,) = reader.recordings()
    docs: list[tuple[int, str]] = []
    for chunk in reader.stream(store=recording):
        if chunk.entity_path == "/summary":
            batch = chunk.to_record_batch()
            if "TextDocument:text" in batch.schema.names:
                texts = batch.column("TextDocument:text").to_pylist()  # one list of strings per row
                docs += [(step, "".join(text)) for step, text in zip(batch.column("step").to_pylist(), texts,
                                                                    strict=True)]
    return docs


def _rows_of(path: Path) -> int:
    """Data rows written to a CSV log so far (0 before it exists)."""
    return max(0, path.read_bytes().count(b"\n") - 1) if path.exists() else 0


def _wait_for(condition: Any, timeout_s: float, what: str) -> None:
    deadline = time.monotonic() + timeout_s
    while not condition():
        assert time.monotonic() < deadline, f"{what} within {timeout_s} s"
        time.sleep(0.05)


def _sigterm_once_logged(proc: Proc, log: Path, rows: int, done_timeout_s: float = 30.0) -> tuple[dict[str, Any], int]:
    """SIGTERM ``proc`` once ``log`` has more than ``rows`` rows; its done event's summary and its exit status."""
    _wait_for(lambda: _rows_of(log) > rows, 60.0, f"{log.name} did not grow")
    proc.p.send_signal(signal.SIGTERM)
    done = proc.wait_event("done", timeout_s=done_timeout_s)["summary"]
    return done, proc.p.wait(30)


def _realtime_pair(tmp: Path, artifact: Path, fc_extra: tuple[str, ...] = (), plant_extra: tuple[str, ...] = (),
                   *, zenoh: tuple[str, ...] = ("--zenoh-mode", "off")) -> tuple[Proc, Proc]:
    """``hsv plant`` (real time, a 300 s flight, its start gate) and ``hsv fc``, linked (the gate still shut)."""
    scenario = write_scenario(tmp / "rt.toml", 300.0)
    plant = Proc([*HSV, "plant", "--port", "0", "--scenario", str(scenario), "--start-gate",
                  "--log", str(tmp / "plant_log.csv"), *plant_extra], tmp / "plant.log", stdin=True)
    port = int(plant.wait_event("ready")["port"])
    fc = Proc([*HSV, "fc", "--artifact", str(artifact), "--plant-port", str(port), "--gs-port", str(free_port()),
               *zenoh, "--log", str(tmp / "fc_log.csv"), *fc_extra], tmp / "fc.log")
    try:
        fc.wait_event("linked")
        plant.wait_event("hold")
    except BaseException:
        fc.stop()
        plant.stop()
        raise
    return plant, fc


def test_ctrl_c_of_a_realtime_hsv_up_keeps_every_step_flown(tmp_path: Path, service_artifact: Path) -> None:
    up = subprocess.Popen([*HSV, "up", "--scenario", "paper", "--artifact", str(service_artifact), "--viewer", "none",
                           "--runs-dir", str(tmp_path / "runs"), "--plant-port", str(free_port()),
                           "--gs-port", str(free_port()), "--zenoh-port", str(free_port())],
                          stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True, start_new_session=True)
    lines: list[str] = []
    try:
        assert up.stderr is not None
        for line in up.stderr:  # the 1 Hz progress lines carry the simulated time
            lines.append(line)
            if (m := re.match(r"hsv up: t =\s*([\d.]+)/", line)) and float(m.group(1)) >= FLIGHT_S:
                break
        assert any("flying" in line for line in lines), "".join(lines)
        os.killpg(up.pid, signal.SIGINT)  # as a terminal's Ctrl-C: the whole foreground process group
        _, rest = up.communicate(timeout=120)
        lines.append(rest)
    finally:
        if up.poll() is None:
            os.killpg(up.pid, signal.SIGKILL)
            up.wait()
    output = "".join(lines)
    assert up.returncode == 130, output[-3000:]
    (run_dir,) = (tmp_path / "runs").iterdir()
    assert "interrupted by SIGINT" in output and f"in {run_dir}" in output.splitlines()[-1], output[-2000:]
    summary = json.loads((run_dir / "summary.json").read_text())
    assert summary["interrupted"] is True and summary["ok"] is False and summary["signal"] == "SIGINT"
    steps = summary["steps"]
    flight = read_csv(run_dir / "flight_log.csv")
    assert len(flight) == steps >= 1900, (len(flight), steps)  # 100 Hz for about 20 s
    assert [int(r["step"]) for r in flight] == list(range(steps))
    assert len(read_csv(run_dir / "plant_log.csv")) == steps
    assert summary["messages"]["rrd_rows"] == steps  # the bridge logged every step flown
    ((doc_step, doc),) = _summary_documents(run_dir / "recording.rrd")
    assert doc_step == steps - 1 and f"after {steps} control steps" in doc, doc[:300]


def test_sigterm_of_the_plant_alone_ends_the_flight_at_a_step_boundary(tmp_path: Path,
                                                                       service_artifact: Path) -> None:
    plant, fc = _realtime_pair(tmp_path, service_artifact, ("--summary", str(tmp_path / "fc.json")),
                               ("--summary", str(tmp_path / "plant.json")))
    try:
        plant.send_line()  # the start gate
        done, rc = _sigterm_once_logged(plant, tmp_path / "plant_log.csv", 200)
        assert rc == 130
        fc_done = fc.wait_event("done", timeout_s=60)["summary"]  # the controller ends on the plant's close
        assert fc.p.wait(30) == 0
    finally:
        plant.stop()
        fc.stop()
    steps = done["steps"]
    assert done["interrupted"] is True and done["end_reason"] == "interrupted" and steps > 200
    assert json.loads((tmp_path / "plant.json").read_text())["steps"] == steps
    assert len(done["final_state"]) == 9 and done["plant_steps"] == steps * 10  # whole steps, 1 ms RK4 each
    assert [int(r["step"]) for r in read_csv(tmp_path / "plant_log.csv")] == list(range(steps))
    # every step flown was answered, and logged by the controller
    assert [int(r["step"]) for r in read_csv(tmp_path / "fc_log.csv")] == list(range(steps))
    assert done["commands_received"] == fc_done["commands_sent"] == steps
    assert fc_done["end_reason"] == "plant disconnected"


def test_sigterm_of_the_flight_controller_alone_keeps_its_log(tmp_path: Path, service_artifact: Path,
                                                              fc_impl: str) -> None:
    plant, fc = _realtime_pair(tmp_path, service_artifact, ("--impl", fc_impl, "--summary", str(tmp_path / "fc.json")))
    try:
        plant.send_line()
        done, rc = _sigterm_once_logged(fc, tmp_path / "fc_log.csv", 150)
    finally:
        plant.stop()
        fc.stop()
    assert rc == 130
    assert len(read_csv(tmp_path / "fc_log.csv")) == done["steps"] == done["commands_sent"] > 150
    assert done["end_reason"] == "interrupted"
    assert json.loads((tmp_path / "fc.json").read_text())["end_reason"] == "interrupted"


def test_sigterm_of_the_bridge_alone_writes_the_summary_document_and_compacts(tmp_path: Path,
                                                                            service_artifact: Path) -> None:
    zenoh_ep = f"tcp/127.0.0.1:{free_port()}"
    plant, fc = _realtime_pair(tmp_path, service_artifact,
                               zenoh=("--zenoh-mode", "peer", "--zenoh-listen", zenoh_ep, "--zenoh-connect", ""))
    bridge = None
    try:
        bridge = Proc([*HSV, "gs", "bridge", "--viewer", "none", "--rrd", str(tmp_path / "t.rrd"), "--zenoh-mode",
                       "peer", "--zenoh-listen", "", "--zenoh-connect", zenoh_ep, "--fc-wait", "60"],
                      tmp_path / "bridge.log")
        bridge.wait_event("ready")
        plant.send_line()
        done, rc = _sigterm_once_logged(bridge, tmp_path / "fc_log.csv", 300, done_timeout_s=60.0)
    finally:
        for proc in (bridge, fc, plant):
            if proc is not None:
                proc.stop()
    assert rc == 130
    rows = done["rows"]
    assert done["interrupted"] is True and done["signal"] == "SIGTERM" and done["expected_rows"] is None
    assert rows > 0 and done["last_step"] == rows - 1
    assert "chunks_after" in done["compaction"], done["compaction"]  # compacted, as at a flight's end
    ((doc_step, doc),) = _summary_documents(tmp_path / "t.rrd")
    assert doc_step == rows - 1
    assert f"**recording stopped by SIGTERM before the flight's end** after {rows} control steps" in doc, doc[:300]
