"""The plant link on a serial line (issue 20, item 5): ``hsv plant --serial``, ``hsv fc --plant-serial`` and
``hsv up --plant-link serial`` over a pseudo-terminal pair (``hsv pty-pair``).

The acceptance: a 60 s lockstep flight over the serial pair equals the TCP flight (the flight logs equal but
the wall-clock columns :data:`interfaces.topics.WALL_CLOCK_FIELDS`), and the bytes the pair carried are the
frames the two processes counted.
"""

from __future__ import annotations

import csv
import subprocess
import threading
import time
from pathlib import Path
from typing import Any

import pytest
from test_service import HSV, hsv_up, service_artifact, write_scenario

from interfaces.serial_link import PtyPair, SerialPort, line_seconds, open_serial
from interfaces.topics import WALL_CLOCK_FIELDS

__all__ = ["service_artifact"]

FLIGHT_S = 60.0
STEPS = round(FLIGHT_S / 0.01)


def test_open_serial_refuses_a_missing_device_with_its_reason() -> None:
    t0 = time.monotonic()
    with pytest.raises(ConnectionError, match=r"serial device /dev/hsv-no-such-tty not usable within 0\.2 s"):
        open_serial("/dev/hsv-no-such-tty", 921600, 0.2)
    assert time.monotonic() - t0 < 5.0
    with pytest.raises(ConnectionError, match="baud must be positive"):
        open_serial("/dev/null", 0, 0.0)


def _read_exactly(port: SerialPort, n: int, timeout_s: float = 5.0) -> bytes:
    import select

    got = b""
    deadline = time.monotonic() + timeout_s
    while len(got) < n and time.monotonic() < deadline:
        if select.select([port.fileno()], [], [], 0.1)[0]:
            try:
                got += port.recv(65536)
            except BlockingIOError:
                continue
    return got


def test_pty_pair_carries_every_byte_both_ways_and_counts_them() -> None:
    pair = PtyPair()
    thread = threading.Thread(target=pair.run, daemon=True)
    thread.start()
    a = b = None
    try:
        a, b = SerialPort(pair.devices[0], 921600), SerialPort(pair.devices[1], 921600)
        with pytest.raises(BlockingIOError):  # nothing there: EAGAIN, not an end of stream
            a.recv(100)
        payload = bytes(range(256)) * 400  # every byte value, raw (no echo, no CR/LF mapping, no flow control)
        a.sendall(payload)
        assert _read_exactly(b, len(payload)) == payload
        b.sendall(b"\x00\xfd\x11\x13\r\n")
        assert _read_exactly(a, 6) == b"\x00\xfd\x11\x13\r\n"
        assert (a.bytes_out, b.bytes_in, b.bytes_out, a.bytes_in) == (len(payload), len(payload), 6, 6)
    finally:
        for port in (a, b):
            if port is not None:
                port.close()
        pair.stop()
        thread.join(5)
        pair.close()
    assert pair.bytes == [len(payload), 6]
    assert line_seconds(1000, 10_000) == pytest.approx(1.0)  # 8N1: 10 bits a byte


def test_plant_without_its_serial_device_fails_with_the_reason(tmp_path: Path) -> None:
    scenario = write_scenario(tmp_path / "s.toml", 5.0)
    out = subprocess.run([*HSV, "plant", "--serial", "/dev/hsv-no-such-tty", "--scenario", str(scenario),
                          "--accept-timeout", "0.3"], capture_output=True, text=True, timeout=60)
    assert out.returncode == 1
    assert "serial device /dev/hsv-no-such-tty not usable" in out.stderr


def _without_wall_clock(path: Path) -> list[list[str]]:
    rows = list(csv.reader(path.read_text().splitlines()))
    keep = [i for i, name in enumerate(rows[0]) if name not in WALL_CLOCK_FIELDS]
    return [[r[i] for i in keep] for r in rows]


@pytest.fixture(scope="module")
def flights(tmp_path_factory: pytest.TempPathFactory, service_artifact: Path) -> dict[str, dict[str, Any]]:
    tmp = tmp_path_factory.mktemp("serial")
    scenario = write_scenario(tmp / "minute.toml", FLIGHT_S)
    return {"tcp": hsv_up(tmp, scenario, service_artifact),
            "serial": hsv_up(tmp, scenario, service_artifact, "--plant-link", "serial", "--baud", "921600")}


def test_a_lockstep_minute_over_the_serial_pair_equals_the_tcp_flight(flights: dict[str, dict[str, Any]]) -> None:
    tcp, serial = flights["tcp"], flights["serial"]
    for s in (tcp, serial):
        assert s["ok"] is True and s["steps"] == STEPS
        assert s["messages"]["plant_states_sent"] == s["messages"]["fc_states_received"] == STEPS + 2
        assert s["messages"]["plant_commands_received"] == s["messages"]["fc_commands_sent"] == STEPS
        assert s["rejected"]["plant_link_at_fc"]["frames"]["rejected"] == 0
        assert s["rejected"]["command_link_at_plant"]["frames"]["rejected"] == 0
    assert (tcp["plant_link"], serial["plant_link"]) == ("tcp", "serial")
    tcp_dir, serial_dir = Path(tcp["run_dir"]), Path(serial["run_dir"])
    assert (serial_dir / "flight_log.csv").read_text() == (tcp_dir / "flight_log.csv").read_text()
    assert _without_wall_clock(serial_dir / "fc_log.csv") == _without_wall_clock(tcp_dir / "fc_log.csv")
    assert serial["messages"]["rrd_rows"] == STEPS


def test_the_pair_carried_the_frames_of_every_step(flights: dict[str, dict[str, Any]]) -> None:
    """Bytes per step each way: the state (HSV_VEHICLE_STATE, MAVLink 2 trims its trailing zero bytes) and the
    command (HSV_ACTUATOR_COMMAND) of every step, the initial and final states, the controller's heartbeats."""
    carried = flights["serial"]["plant_link_bytes"]
    rejected = flights["serial"]["rejected"]
    assert carried["plant_to_fc"] == rejected["plant_link_at_fc"]["frames"]["bytes_accepted"]
    assert carried["fc_to_plant"] == rejected["command_link_at_plant"]["frames"]["bytes_accepted"]
    down, up = carried["plant_to_fc"] / STEPS, carried["fc_to_plant"] / STEPS
    assert 100 < down < 135  # a 9-double state frame: 129 bytes untrimmed
    assert 40 < up < 50  # a command frame: 46 bytes, plus a 21-byte heartbeat a wall second
    assert carried["baud"] == 921600


def test_the_c_controller_over_the_serial_pair_flies_the_tcp_flight(tmp_path: Path, service_artifact: Path,
                                                                     flights: dict[str, dict[str, Any]]) -> None:
    """The same acceptance with the C flight software on the serial pair (its own serial link), against the Python
    controller's TCP flight above: the same modes and states (the C step equals the Python one to round-off)."""
    import shutil

    from hsv.fsw.build import compiler

    if compiler() is None or shutil.which("make") is None:
        pytest.skip("no C compiler (gcc, cc or $CC) or make: the C flight software cannot be built")
    scenario = write_scenario(tmp_path / "minute.toml", FLIGHT_S)
    c = hsv_up(tmp_path, scenario, service_artifact, "--fc-impl", "c", "--plant-link", "serial")
    assert c["ok"] is True and c["steps"] == STEPS and (c["fc_impl"], c["plant_link"]) == ("c", "serial")
    assert c["messages"]["rrd_rows"] == STEPS
    carried = c["plant_link_bytes"]
    assert carried["plant_to_fc"] == flights["serial"]["plant_link_bytes"]["plant_to_fc"]  # the same states
    rows_c = list(csv.DictReader((Path(c["run_dir"]) / "flight_log.csv").open()))
    rows_tcp = list(csv.DictReader((Path(flights["tcp"]["run_dir"]) / "flight_log.csv").open()))
    assert [r["mode"] for r in rows_c] == [r["mode"] for r in rows_tcp]
    for name in ("altitude_ft", "velocity_ftps", "phi", "delta_e_rad"):
        a, b = [float(r[name]) for r in rows_c], [float(r[name]) for r in rows_tcp]
        scale = max(abs(v) for v in b) or 1.0
        assert max(abs(x - y) for x, y in zip(a, b, strict=True)) <= 1e-9 * scale, name
