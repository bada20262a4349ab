"""The C flight-controller process (``hsv fc --impl c``, build/fsw/hsv-fc) against the Python one, on real
processes on loopback (issue 20, items 1, 4 and the C half of 5).

* The same lockstep flight (``hsv plant --lockstep``, the references sent over the ground-station link at
  the plant's holds, as ``hsv up`` sends them) with each controller: the flight logs equal in every
  numeric column to 1e-9 of the column's scale but the wall-clock ones, the same modes and switch steps,
  the same ACKs for the same commands (accepted, DENIED outside the envelope or for a NaN, UNSUPPORTED,
  COMMAND_LONG_ONLY), the same summary keys and JSON formats.
* ``HSV_TELEMETRY`` on MAV_CMD_SET_MESSAGE_INTERVAL: one per control step (and every 5th for a 50 ms
  interval), each the step's flight-log row, nothing dropped.
* The serial plant link: the same flight over a pseudo-terminal pair (``hsv pty-pair``) equals the TCP one.
* SIGINT keeps the flight log (both controllers); refused artifacts and tables (exit 2); the zenoh
  options accepted and ignored with one line.

The signing, fuzz and failsafe tests of both controllers are tests/test_reliability.py and
tests/test_failsafe.py, parametrized by the ``fc_impl`` fixture (conftest.py).
"""

from __future__ import annotations

import contextlib
import json
import math
import os
import signal
import socket
import struct
import subprocess
import threading
import time
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import pytest
from test_service import HSV, Proc, read_csv, service_artifact

from interfaces.frames import FrameIntake
from interfaces.mavlink import MSG_ID_TELEMETRY, load_dialect, telemetry_sample_of
from interfaces.topics import TELEMETRY_FIELDS, TELEMETRY_STRUCT, WALL_CLOCK_FIELDS, TelemetrySample

__all__ = ["service_artifact"]

D = load_dialect()
PERIOD_S = 0.01
PAPER_S = 60.0
STEPS = round(PAPER_S / PERIOD_S)
TOLERANCE = 1e-9
FLOAT32_FIELDS = {name for name, code in zip(TELEMETRY_FIELDS, TELEMETRY_STRUCT.format.lstrip("<"), strict=True)
                  if code == "f"}
"""TelemetrySample fields HSV_TELEMETRY carries as float32 (interfaces.topics.TELEMETRY_STRUCT)."""


@pytest.fixture(scope="session")
def c_built() -> Path:
    """build/fsw/hsv-fc, built when missing or stale (these tests skip, saying why, without a C compiler)."""
    import shutil

    from hsv.fsw.build import compiler

    if compiler() is None or shutil.which("make") is None:
        pytest.skip("no C compiler (gcc, cc or $CC) and make here: the C flight controller cannot be built")
    from hsv.fsw.launch import ensure_built

    return ensure_built()


class TelemetryStation:
    """A ground station that asks for HSV_TELEMETRY (MAV_CMD_SET_MESSAGE_INTERVAL, param2 the interval in us)
    and reads everything on a thread until the controller closes the link at the end of the flight."""

    def __init__(self, port: int, interval_us: float) -> None:
        self.sock = socket.create_connection(("127.0.0.1", port), timeout=30)
        self.intake = FrameIntake(D.MAVLink(None, srcSystem=255, srcComponent=190))
        self.mav = D.MAVLink(None, srcSystem=255, srcComponent=191)
        self.samples: list[TelemetrySample] = []
        self.acks: list[Any] = []
        self._acked = threading.Event()
        self._heard = threading.Event()
        self.thread = threading.Thread(target=self._read, daemon=True)
        self.thread.start()
        assert self._heard.wait(30), "no HEARTBEAT from the controller"
        self.sock.sendall(self.mav.heartbeat_encode(6, 8, 0, 0, 0).pack(self.mav))
        self.sock.sendall(self.mav.command_long_encode(1, 1, 511, 0, float(MSG_ID_TELEMETRY), interval_us,
                                                       0, 0, 0, 0, 0).pack(self.mav))
        assert self._acked.wait(30), "no COMMAND_ACK for MAV_CMD_SET_MESSAGE_INTERVAL"

    def _read(self) -> None:
        self.sock.settimeout(300)
        while True:
            try:
                data = self.sock.recv(65536)
            except OSError:
                break
            if not data:
                break
            for msg in self.intake.feed(data):
                kind = msg.get_type()
                if kind == "HEARTBEAT":
                    self._heard.set()
                elif kind == "HSV_TELEMETRY":
                    self.samples.append(telemetry_sample_of(msg))
                elif kind == "COMMAND_ACK" and msg.command == 511:
                    self.acks.append(msg.result)
                    self._acked.set()

    def finish(self, timeout_s: float = 60.0) -> None:
        self.thread.join(timeout_s)
        assert not self.thread.is_alive(), "the controller did not close the station's link"
        self.sock.close()


def _extra_commands(link: Any) -> list[str]:
    """Commands whose answers both controllers must give alike (they change nothing)."""
    results = [r.result_name for r in link.set_reference(velocity_ftps=12000.0)]  # outside the envelope
    results.append(link.command(178, (0.0, math.nan, -1.0)).result_name)  # a NaN speed
    results.append(link.command(31010, (1.0,)).result_name)  # a command no one implements
    results.append(link.command(178, (0.0, -1.0, -1.0)).result_name)  # "no change"
    mav = link.stream.mav
    link.stream.send(mav.command_int_encode(1, 1, 0, 186, 0, 0, 87_000.0, 0, 0, 0, 0, 0, 0.0))
    ack = link.wait_for("COMMAND_ACK", timeout_s=5, where=lambda m: m.command == 186)
    results.append(D.enums["MAV_RESULT"][ack.result].name if ack is not None else "NO_ACK")
    return results


def fly(tmp: Path, artifact: Path, impl: str, *, scenario: str = "paper", duration_s: float = PAPER_S,
        intervals: tuple[float, ...] = (), serial: tuple[str, str] | None = None) -> dict[str, Any]:
    """One lockstep flight of ``scenario`` with ``hsv fc --impl impl``: the references (and injections) go
    over the ground-station link at the plant's holds; ``intervals``: telemetry stations, one per interval."""
    from ground_station.client import GroundStationLink
    from hsv.scenario import load_scenario

    sc = load_scenario(scenario).with_duration(duration_s)
    refs = [r for r in sc.references if r.t_s < duration_s]
    injections = [i for i in sc.injections if i.t_s < duration_s]
    holds = sorted({r.t_s for r in refs if r.t_s > 0} | {i.t_s for i in injections if i.t_s > 0})
    plant_link = ["--serial", serial[0]] if serial else ["--port", "0"]
    plant = Proc([*HSV, "plant", "--lockstep", *plant_link, "--scenario", scenario, "--duration", repr(duration_s),
                  "--start-gate", "--hold-at", ",".join(repr(t) for t in holds), "--log", str(tmp / "plant_log.csv")],
                 tmp / "plant.log", stdin=True)
    fc: Proc | None = None
    stations: list[TelemetryStation] = []
    link = None
    out: dict[str, Any] = {"acks": [], "tmp": tmp}
    try:
        port = plant.wait_event("ready")["port"]
        fc_link = ["--plant-serial", serial[1]] if serial else ["--plant-port", str(port)]
        fc = Proc([*HSV, "fc", "--impl", impl, "--artifact", str(artifact), *fc_link, "--gs-port", "0",
                   "--zenoh-mode", "off", "--log", str(tmp / "fc_log.csv"), "--summary", str(tmp / "fc.json")],
                  tmp / "fc.log")
        out["ready"] = fc.wait_event("ready")
        gs_port = int(out["ready"]["gs_port"])
        out["linked"] = fc.wait_event("linked")
        stations = [TelemetryStation(gs_port, interval) for interval in intervals]
        link = GroundStationLink("127.0.0.1", gs_port, connect_timeout_s=30)

        def at(t_s: float) -> None:
            for r in refs:
                if r.t_s == t_s:
                    out["acks"] += [x.result_name for x in link.set_reference(velocity_ftps=r.velocity_ftps,
                                                                             altitude_ft=r.altitude_ft)]
            for i in injections:
                if i.t_s == t_s:
                    out["acks"].append(link.command(i.command, i.params).result_name)

        at(0.0)
        plant.wait_event("hold", timeout_s=60)  # the start gate
        plant.send_line()
        for k, t_s in enumerate(holds):
            hold = plant.wait_event("hold", timeout_s=120)
            assert abs(hold["t_s"] - t_s) < PERIOD_S, (hold, t_s)
            at(t_s)
            if k == 0:
                out["extra"] = _extra_commands(link)
            plant.send_line()
        out["plant"] = plant.wait_event("done", timeout_s=300)["summary"]
        out["fc"] = fc.wait_event("done", timeout_s=60)["summary"]
        out["rc"] = fc.p.wait(30)
        for st in stations:
            st.finish()
    finally:
        if link is not None:
            link.close()
        plant.stop()
        if fc is not None:
            fc.stop()
    out["stations"] = stations
    out["log"] = read_csv(tmp / "fc_log.csv")
    out["log_text"] = (tmp / "fc_log.csv").read_bytes()
    out["summary_file"] = (tmp / "fc.json").read_text()
    return out


@pytest.fixture(scope="module")
def paper(tmp_path_factory: pytest.TempPathFactory, service_artifact: Path, c_built: Path) -> dict[str, Any]:
    """The first 60 s of ``paper`` flown by both controllers, each with a station streaming every step and
    one every 50 ms."""
    return {impl: fly(tmp_path_factory.mktemp(f"paper-{impl}"), service_artifact, impl, intervals=(0.0, 50_000.0))
            for impl in ("python", "c")}


def column_differences(a: list[dict[str, str]], b: list[dict[str, str]]) -> dict[str, float]:
    """Largest |a - b| per column relative to the column's scale max(1, max |a|), wall-clock columns left out."""
    out = {}
    for name in TELEMETRY_FIELDS:
        if name in WALL_CLOCK_FIELDS:
            continue
        xa = [float(r[name]) for r in a]
        xb = [float(r[name]) for r in b]
        scale = max(1.0, max(abs(v) for v in xa))
        out[name] = max(abs(p - q) for p, q in zip(xa, xb, strict=True)) / scale
    return out


def switch_steps(rows: list[dict[str, str]]) -> list[int]:
    return [int(rows[i]["step"]) for i in range(1, len(rows)) if rows[i]["switches"] != rows[i - 1]["switches"]]


def test_the_c_flight_log_equals_the_python_controllers(paper: dict[str, Any]) -> None:
    py, c = paper["python"], paper["c"]
    assert py["rc"] == c["rc"] == 0
    assert len(py["log"]) == len(c["log"]) == py["fc"]["steps"] == c["fc"]["steps"] == STEPS
    assert c["plant"]["steps"] == STEPS and c["plant"]["deadline_misses"] == 0
    worst = column_differences(py["log"], c["log"])
    print("largest relative difference per column:", {k: f"{v:.1e}" for k, v in worst.items() if v})
    assert all(v <= TOLERANCE for v in worst.values()), {k: v for k, v in worst.items() if v > TOLERANCE}
    for name in ("step", "mode", "mode_proposed", "waiting", "flags", "switches", "injection", "switch_allowed",
                 "t_portion_switches"):
        assert [r[name] for r in py["log"]] == [r[name] for r in c["log"]], name
    assert switch_steps(c["log"]) == switch_steps(py["log"]) and len(switch_steps(c["log"])) >= 1
    # the same text too, but where the last digits of a computed value may differ: the header, the line ends
    assert c["log_text"].split(b"\r\n")[0] == py["log_text"].split(b"\r\n")[0]
    assert c["log_text"].count(b"\r\n") == py["log_text"].count(b"\r\n") == STEPS + 1


def test_reference_commands_are_acked_as_by_the_python_controller(paper: dict[str, Any]) -> None:
    py, c = paper["python"], paper["c"]
    assert c["acks"] == py["acks"] and c["acks"] and set(c["acks"]) == {"MAV_RESULT_ACCEPTED"}
    assert c["extra"] == py["extra"] == ["MAV_RESULT_DENIED", "MAV_RESULT_DENIED", "MAV_RESULT_UNSUPPORTED",
                                         "MAV_RESULT_ACCEPTED", "MAV_RESULT_COMMAND_LONG_ONLY"]
    for key in ("commands_accepted", "commands_refused", "commands_unsupported", "switches", "steps",
                "states_received", "commands_sent", "held_steps", "states_rejected", "end_reason",
                "gs_telemetry_sent", "gs_telemetry_dropped"):
        assert c["fc"][key] == py["fc"][key], key
    assert c["fc"]["final_state"] == pytest.approx(py["fc"]["final_state"], rel=TOLERANCE, abs=TOLERANCE)
    assert c["fc"]["commands_accepted"] == len(c["acks"]) + 1  # and the "no change" speed


def test_summary_and_json_lines_as_hsv_fc_writes_them(paper: dict[str, Any]) -> None:
    py, c = paper["python"], paper["c"]
    assert set(c["fc"]) == set(py["fc"])
    assert set(c["fc"]["compute_us"]) == {"p50", "p99", "max"} and c["fc"]["compute_us"]["p50"] > 0
    for key in ("gs_link", "plant_link"):
        assert set(c["fc"][key]) == set(py["fc"][key]) and set(c["fc"][key]["frames"]) == set(py["fc"][key]["frames"])
    assert c["fc"]["plant_link"]["frames"] == py["fc"]["plant_link"]["frames"]  # byte for byte the same stream
    doc = json.loads(c["summary_file"])
    assert c["summary_file"] == json.dumps(doc, indent=2, sort_keys=True) + "\n"
    assert set(doc) == set(json.loads(py["summary_file"])) and doc["process"] == "fc" and doc["method"] == "pdt"
    assert c["ready"] == {"event": "ready", "gs_port": c["ready"]["gs_port"], "zenoh": False}
    assert set(c["linked"]) == set(py["linked"]) and c["linked"]["lockstep"] is True


def test_telemetry_streams_one_record_per_step(paper: dict[str, Any]) -> None:
    py, c = paper["python"], paper["c"]
    for flight in (py, c):
        every, fifth = flight["stations"]
        assert [s.step for s in every.samples] == list(range(STEPS))  # every step once, in order
        assert [s.step for s in fifth.samples] == list(range(0, STEPS, 5))
        assert every.acks == fifth.acks == [D.MAV_RESULT_ACCEPTED]
        assert flight["fc"]["gs_telemetry_sent"] == STEPS + STEPS // 5 and flight["fc"]["gs_telemetry_dropped"] == 0
        # each record is the step's flight-log row (float32 fields as float32)
        for sample, row in zip(every.samples, flight["log"], strict=True):
            for name, value in zip(TELEMETRY_FIELDS, sample, strict=True):
                logged = float(row[name])
                if name in FLOAT32_FIELDS:
                    logged = struct.unpack("<f", struct.pack("<f", logged))[0]
                assert value == logged, (sample.step, name, value, row[name])
    # and the two controllers' streams are the same records but the wall clock
    wall = {TELEMETRY_FIELDS.index(name) for name in WALL_CLOCK_FIELDS}
    for a, b in zip(py["stations"][0].samples, c["stations"][0].samples, strict=True):
        for i, (x, y) in enumerate(zip(a, b, strict=True)):
            if i not in wall:
                assert abs(x - y) <= TOLERANCE * max(1.0, abs(x)), (a.step, TELEMETRY_FIELDS[i], x, y)


# ----------------------------------------------------------------------------------------------- serial


@contextlib.contextmanager
def pty_pair(tmp: Path) -> Iterator[tuple[str, str, Proc]]:
    pair = Proc([*HSV, "pty-pair"], tmp / "pty.log")
    try:
        a, b = pair.wait_event("ready")["devices"]
        yield str(a), str(b), pair
    finally:
        pair.stop()


def test_the_serial_flight_equals_the_tcp_flight(tmp_path: Path, service_artifact: Path,
                                                 paper: dict[str, Any]) -> None:
    """The C controller on a pseudo-terminal pair (``hsv plant --serial`` / ``hsv fc --plant-serial``): the
    first 20 s equal the TCP flight's first 20 s (the same references at the same steps) to the bit."""
    duration_s = 20.0
    with pty_pair(tmp_path) as (plant_dev, fc_dev, _):
        flight = fly(tmp_path, service_artifact, "c", duration_s=duration_s, serial=(plant_dev, fc_dev))
    n = round(duration_s / PERIOD_S)
    assert flight["rc"] == 0 and flight["fc"]["steps"] == n and flight["fc"]["end_reason"] == "flight complete"
    tcp = paper["c"]["log"][:n]
    keep = [name for name in TELEMETRY_FIELDS if name not in WALL_CLOCK_FIELDS]
    assert [[r[k] for k in keep] for r in flight["log"]] == [[r[k] for k in keep] for r in tcp]
    assert flight["acks"] == paper["c"]["acks"]
    frames = flight["fc"]["plant_link"]["frames"]
    assert frames["rejected"] == 0 and frames["accepted"] == n + 2


# ----------------------------------------------------------------------------------------- interrupted


def test_sigint_keeps_the_flight_log(tmp_path: Path, service_artifact: Path, fc_impl: str) -> None:
    """SIGINT mid-flight (real time): the log holds every step answered, the done line is printed, the
    summary file says interrupted, the exit status is 130, for both controllers."""
    from test_reliability import start_realtime_pair

    plant, fc, _ = start_realtime_pair(tmp_path, service_artifact, 300.0, "--impl", fc_impl, "--summary",
                                       str(tmp_path / "fc.json"))
    try:
        log = tmp_path / "fc_log.csv"
        deadline = time.monotonic() + 30.0
        while not (log.exists() and log.read_bytes().count(b"\n") > 150):  # flushed every second: poll
            assert time.monotonic() < deadline, "the flight log did not grow"
            time.sleep(0.05)
        os.kill(fc.p.pid, signal.SIGINT)
        done = fc.wait_event("done", timeout_s=30)["summary"]
        rc = fc.p.wait(30)
    finally:
        plant.stop()
        fc.stop()
    text = log.read_bytes()
    assert rc == 130 and text.endswith(b"\r\n")
    assert len(read_csv(log)) == done["steps"] == done["commands_sent"] > 100
    assert json.loads((tmp_path / "fc.json").read_text())["end_reason"] == "interrupted"


# ---------------------------------------------------------------------------------------- refusals, flags


def test_refused_artifacts_and_tables_exit_2_naming_the_file(tmp_path: Path, service_artifact: Path,
                                                             c_built: Path) -> None:
    missing = tmp_path / "missing.json"
    r = subprocess.run([*HSV, "fc", "--impl", "c", "--artifact", str(missing)], capture_output=True, text=True,
                       timeout=120)
    assert r.returncode == 2 and str(missing) in r.stderr, r.stderr
    corrupt = tmp_path / "corrupt.json"
    corrupt.write_text('{"format": "hsv-gains", "method": ')
    r = subprocess.run([*HSV, "fc", "--artifact", str(corrupt)], capture_output=True, text=True, timeout=120,
                       env=dict(os.environ, HSV_FC_IMPL="c"))
    assert r.returncode == 2 and str(corrupt) in r.stderr, r.stderr
    r = subprocess.run([*HSV, "fc", "--impl", "fortran", "--artifact", str(service_artifact)], capture_output=True,
                       text=True, timeout=120)
    assert r.returncode == 2 and "--impl" in r.stderr
    from hsv.fsw.export import tables_bytes
    from interfaces.artifact import load_artifact

    good = tables_bytes(load_artifact(service_artifact))
    for name, data, why in (("truncated", good[:-8], "payload size"), ("flipped", good[:200] + bytes([good[200] ^ 1])
                                                                       + good[201:], "checksum"),
                            ("empty", b"", "empty")):
        path = tmp_path / f"{name}.tables"
        path.write_bytes(data)
        r = subprocess.run([str(c_built), "--tables", str(path), "--gs-port", "0"], capture_output=True, text=True,
                           timeout=30)
        assert r.returncode == 2 and str(path) in r.stderr and why in r.stderr, (name, r.stderr)
        assert r.stdout == ""  # refused before anything started: no ready line


def test_zenoh_options_are_ignored_with_one_line(tmp_path: Path, service_artifact: Path, c_built: Path) -> None:
    fc = Proc([*HSV, "fc", "--impl", "c", "--artifact", str(service_artifact), "--gs-port", "0", "--plant-port", "1",
               "--connect-timeout", "0.5", "--zenoh-mode", "peer", "--zenoh-listen", "tcp/127.0.0.1:7999"],
              tmp_path / "fc.log")
    try:
        ready = fc.wait_event("ready")
        done = fc.wait_event("done", timeout_s=30)
        rc = fc.p.wait(30)
    finally:
        fc.stop()
    stderr = (tmp_path / "fc.log").read_text().splitlines()
    assert ready["zenoh"] is False and done["summary"]["steps"] == 0
    assert rc == 1 and any("not reachable within 0.5 s" in line for line in stderr)  # as hsv fc: exit 1
    assert sum("zenoh" in line for line in stderr) == 1


def test_hsv_fsw_build_reports_the_executable(c_built: Path) -> None:
    r = subprocess.run([*HSV, "fsw", "build", "--json"], capture_output=True, text=True, timeout=600)
    assert r.returncode == 0, r.stderr
    doc = json.loads(r.stdout)
    assert {"library", "executable", "compiler", "seconds"} <= set(doc)
    assert Path(doc["executable"]) == c_built and c_built.exists() and os.access(c_built, os.X_OK)
