"""HSV_TELEMETRY on the Python controller's ground-station port (issue 20, item 4): asked for with
MAV_CMD_SET_MESSAGE_INTERVAL, one per control step (or every N-th), byte for byte the flight log's records,
and a station that does not read has its frames dropped and counted, never its link nor the others' steps.

Real processes on 127.0.0.1 (a lockstep flight of ``hsv plant`` and ``hsv fc`` with zenoh off), every
message counted.
"""

from __future__ import annotations

import threading
from pathlib import Path
from typing import Any

import pytest
from test_service import HSV, Proc, free_port, read_csv, service_artifact, write_scenario

from interfaces.mavlink import MSG_ID_TELEMETRY, telemetry_sample_of
from interfaces.topics import TelemetrySample

__all__ = ["service_artifact"]

DURATION_S = 150.0
"""Long enough for the stalled station to fill the kernel's socket buffers (about 2.8 MB here) and its backlog."""
MAV_CMD_SET_MESSAGE_INTERVAL = 511


class Station:
    """A ground station (:class:`ground_station.client.GroundStationLink`) that collects every HSV_TELEMETRY and
    STATUSTEXT on a thread until the controller closes the link."""

    def __init__(self, port: int) -> None:
        from ground_station.client import GroundStationLink

        self.link = GroundStationLink("127.0.0.1", port, connect_timeout_s=30.0)
        self.samples: list[TelemetrySample] = []
        self.texts: list[str] = []
        self._thread: threading.Thread | None = None

    def ask(self, interval_us: float) -> str:
        """SET_MESSAGE_INTERVAL for HSV_TELEMETRY; the result's name."""
        return self.link.command(MAV_CMD_SET_MESSAGE_INTERVAL, (float(MSG_ID_TELEMETRY), interval_us)).result_name

    def collect(self) -> None:
        self._thread = threading.Thread(target=self._run, daemon=True)
        self._thread.start()

    def _run(self) -> None:
        import selectors

        stream = self.link.stream
        with selectors.DefaultSelector() as sel:
            sel.register(stream.sock, selectors.EVENT_READ)
            while not stream.closed:
                if not sel.select(1.0):
                    self.link.send_heartbeat()
                    continue
                for msg in stream.read_available():
                    if msg.get_msgId() == MSG_ID_TELEMETRY:
                        self.samples.append(telemetry_sample_of(msg))
                    elif msg.get_type() == "STATUSTEXT":
                        self.texts.append(msg.text)

    def join(self, timeout_s: float = 60.0) -> None:
        assert self._thread is not None
        self._thread.join(timeout_s)
        assert not self._thread.is_alive(), "the controller never closed the station's link"


def stalled_station(port: int) -> Any:
    """A station with a 4 KiB receive window (set before connecting) that asks for every step and never reads."""
    from ground_station.client import GroundStationLink

    link = GroundStationLink("127.0.0.1", port, connect_timeout_s=30.0, receive_buffer_bytes=4096)
    ack = link.command(MAV_CMD_SET_MESSAGE_INTERVAL, (float(MSG_ID_TELEMETRY), 10_000.0), ack_timeout_s=10.0)
    assert ack.result_name == "MAV_RESULT_ACCEPTED"
    return link


@pytest.fixture(scope="module")
def streamed_flight(tmp_path_factory: pytest.TempPathFactory, service_artifact: Path) -> dict[str, Any]:
    tmp = tmp_path_factory.mktemp("gs_telemetry")
    scenario = write_scenario(tmp / "short.toml", DURATION_S)
    plant_port, gs_port = free_port(), free_port()
    plant = Proc([*HSV, "plant", "--port", str(plant_port), "--scenario", str(scenario), "--lockstep", "--start-gate"],
                 tmp / "plant.log", stdin=True)
    fc = None
    try:
        plant.wait_event("ready")
        fc = Proc([*HSV, "fc", "--artifact", str(service_artifact), "--plant-port", str(plant_port),
                   "--gs-port", str(gs_port), "--zenoh-mode", "off", "--log", str(tmp / "fc_log.csv")],
                  tmp / "fc.log")
        fc.wait_event("linked")
        every, fifth, stopped = Station(gs_port), Station(gs_port), Station(gs_port)
        stalled = stalled_station(gs_port)
        results = {"every": every.ask(0.0), "fifth": fifth.ask(5 * 0.01e6), "stopped": stopped.ask(1.0),
                   "stopped_off": stopped.ask(-1.0), "bad": every.ask(-5.0), "every_again": every.ask(0.0)}
        for station in (every, fifth, stopped):
            station.collect()
        plant.wait_event("hold")
        plant.send_line()  # the start gate
        plant_done = plant.wait_event("done", timeout_s=120)["summary"]
        fc_done = fc.wait_event("done", timeout_s=60)["summary"]
        for station in (every, fifth, stopped):
            station.join()
        stalled.close()
    finally:
        plant.stop()
        if fc is not None:
            fc.stop()
    return {"tmp": tmp, "plant": plant_done, "fc": fc_done, "results": results, "every": every, "fifth": fifth,
            "stopped": stopped}


def test_the_interval_command_is_acked(streamed_flight: dict[str, Any]) -> None:
    r = streamed_flight["results"]
    assert {k: v for k, v in r.items() if k != "bad"} == dict.fromkeys(
        ("every", "fifth", "stopped", "stopped_off", "every_again"), "MAV_RESULT_ACCEPTED")
    assert r["bad"] == "MAV_RESULT_DENIED"  # a negative interval other than -1
    assert streamed_flight["fc"]["commands_unsupported"] == 0


def test_every_step_streamed_equals_the_flight_log_byte_for_byte(streamed_flight: dict[str, Any]) -> None:
    steps = round(DURATION_S / 0.01)
    assert streamed_flight["plant"]["steps"] == streamed_flight["fc"]["steps"] == steps
    got = streamed_flight["every"].samples
    assert [s.step for s in got] == list(range(steps))
    rows = read_csv(streamed_flight["tmp"] / "fc_log.csv")
    assert len(rows) == steps
    for sample, row in zip(got, rows, strict=True):
        logged = TelemetrySample(*[int(v) if isinstance(d, int) else float(v)
                                   for v, d in zip(row.values(), sample, strict=True)])
        assert sample.pack() == logged.pack(), sample.step


def test_decimated_and_stopped_streams(streamed_flight: dict[str, Any]) -> None:
    steps = round(DURATION_S / 0.01)
    assert [s.step for s in streamed_flight["fifth"].samples] == list(range(0, steps, 5))
    assert streamed_flight["stopped"].samples == []  # asked for, then -1 before the flight


def test_a_station_that_does_not_read_loses_counted_frames_not_its_link(streamed_flight: dict[str, Any]) -> None:
    fc = streamed_flight["fc"]
    steps = round(DURATION_S / 0.01)
    every = steps + steps // 5  # the two reading stations got everything they asked for
    assert fc["gs_telemetry_dropped"] > 0
    # every step went to the stalled station (10,000 us: the period, every step) or was counted as dropped
    assert fc["gs_telemetry_sent"] + fc["gs_telemetry_dropped"] == every + steps
    assert fc["gs_clients"] == 4
    told = [t for t in streamed_flight["every"].texts if "telemetry to a ground station dropped" in t]
    assert len(told) == 1
