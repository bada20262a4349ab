"""The relay (``hsv gs relay``, issue 20 item 5): a controller without zenoh on the zenoh topics, tested against
the Python controller first (its HSV_TELEMETRY, its own zenoh off) and compared with what that controller
publishes directly in the same lockstep flight.

Two flights of the same scenario in lockstep (references sent at the plant's holds, so both flights are the
same to the bit): one with ``hsv fc`` publishing on zenoh itself, one with ``hsv fc --zenoh-mode off`` and the
relay. A test-side zenoh session (a client of ``hsv router``, multicast scouting off) records what each
publishes: the telemetry records (equal except the wall-clock fields), the events, the configuration and the
liveliness token. Then ``hsv up --fc-impl python-relay`` writes a recording with every step.
"""

from __future__ import annotations

import json
import threading
import time
from pathlib import Path
from typing import Any

import pytest
from test_service import HSV, Proc, free_port, hsv_up, read_csv, service_artifact, write_scenario

from interfaces.topics import (
    WALL_CLOCK_FIELDS,
    config_key,
    event_key,
    liveliness_key,
    telemetry_key,
    unpack_batch,
    zenoh_config_entries,
)

__all__ = ["service_artifact"]

DURATION_S = 6.0
STEPS = round(DURATION_S / 0.01)
REFERENCES = ((0.0, 8520.0, 86000.0), (2.0, 8540.0, 86040.0), (4.005, 8540.0, 86080.0))  # test_service's scenario


class Subscriber:
    """A zenoh client session recording the controller's telemetry batches and events."""

    def __init__(self, endpoint: str) -> None:
        import zenoh

        conf = zenoh.Config()
        for key, value in zenoh_config_entries(mode="client", connect=(endpoint,)).items():
            conf.insert_json5(key, value)
        self.session: Any = zenoh.open(conf)
        self.batches: list[bytes] = []
        self.events: list[dict[str, Any]] = []
        self.ended = threading.Event()
        self._subs = [self.session.declare_subscriber(telemetry_key(), self._on_telemetry),
                      self.session.declare_subscriber(event_key(), self._on_event)]

    def _on_telemetry(self, sample: Any) -> None:
        self.batches.append(sample.payload.to_bytes())

    def _on_event(self, sample: Any) -> None:
        event = json.loads(sample.payload.to_bytes())
        self.events.append(event)
        if event["kind"] == "flight_end":
            self.ended.set()

    def alive(self) -> bool:
        return any(r.ok is not None for r in self.session.liveliness().get(liveliness_key("fc"), timeout=1.0))

    def wait_alive(self, timeout_s: float = 60.0) -> None:
        deadline = time.monotonic() + timeout_s
        while not self.alive():
            assert time.monotonic() < deadline, "no alive/fc token"
            time.sleep(0.05)  # poll period of the liveliness query

    def config(self) -> dict[str, Any]:
        for reply in self.session.get(config_key(), timeout=5.0):
            if reply.ok is not None:
                return dict(json.loads(reply.ok.payload.to_bytes()))
        raise AssertionError("no fc/config reply")

    def close(self) -> None:
        self.session.close()


def fly(tmp: Path, artifact: Path, *, relay: bool) -> dict[str, Any]:
    """One lockstep flight with a router and a recording subscriber; the relay or the controller publishing."""
    from ground_station.client import GroundStationLink

    scenario = write_scenario(tmp / "short.toml", DURATION_S)
    plant_port, gs_port, zenoh_port = free_port(), free_port(), free_port()
    endpoint = f"tcp/127.0.0.1:{zenoh_port}"
    procs: list[Proc] = []
    sub = None
    link = None
    out: dict[str, Any] = {}
    try:
        router = Proc([*HSV, "router", "--listen", endpoint], tmp / "router.log")
        procs.append(router)
        router.wait_event("ready")
        sub = Subscriber(endpoint)
        plant = Proc([*HSV, "plant", "--port", str(plant_port), "--scenario", str(scenario), "--lockstep",
                      "--start-gate", "--hold-at", "2.0,4.005"], tmp / "plant.log", stdin=True)
        procs.append(plant)
        plant.wait_event("ready")
        zenoh = ["--zenoh-mode", "off"] if relay else ["--zenoh-mode", "client", "--zenoh-listen", "",
                                                         "--zenoh-connect", endpoint]
        fc = Proc([*HSV, "fc", "--artifact", str(artifact), "--plant-port", str(plant_port), "--gs-port",
                   str(gs_port), *zenoh, "--log", str(tmp / "fc_log.csv"), "--summary", str(tmp / "fc.json")],
                  tmp / "fc.log")
        procs.append(fc)
        fc.wait_event("linked")
        if relay:
            rel = Proc([*HSV, "gs", "relay", "--port", str(gs_port), "--artifact", str(artifact), "--zenoh-mode",
                        "client", "--zenoh-listen", "", "--zenoh-connect", endpoint,
                        "--fc-summary", str(tmp / "fc.json")], tmp / "relay.log")
            procs.append(rel)
            rel.wait_event("ready")
        sub.wait_alive()
        out["config"] = sub.config()
        link = GroundStationLink("127.0.0.1", gs_port, connect_timeout_s=30.0)
        refs = list(REFERENCES)
        t, v, h = refs.pop(0)
        link.set_reference(velocity_ftps=v, altitude_ft=h)
        plant.wait_event("hold")  # the start gate
        plant.send_line()
        for t, v, h in refs:
            hold = plant.wait_event("hold")
            assert abs(hold["t_s"] - t) < 0.01
            link.set_reference(velocity_ftps=v, altitude_ft=h)
            plant.send_line()
        out["plant"] = plant.wait_event("done", timeout_s=120)["summary"]
        out["fc"] = fc.wait_event("done", timeout_s=60)["summary"]
        if relay:
            out["relay"] = rel.wait_event("done", timeout_s=60)["summary"]
        assert sub.ended.wait(30), "no flight_end"
        out["alive_after"] = sub.alive()
        out["batches"], out["events"] = list(sub.batches), list(sub.events)
        out["fc_log"] = read_csv(tmp / "fc_log.csv")
    finally:
        if link is not None:
            link.close()
        if sub is not None:
            sub.close()
        for proc in reversed(procs):
            proc.stop()
    return out


@pytest.fixture(scope="module")
def both(tmp_path_factory: pytest.TempPathFactory, service_artifact: Path) -> dict[str, dict[str, Any]]:
    return {"direct": fly(tmp_path_factory.mktemp("direct"), service_artifact, relay=False),
            "relay": fly(tmp_path_factory.mktemp("relay"), service_artifact, relay=True)}


def _records(flight: dict[str, Any]) -> list[tuple[Any, ...]]:
    wall = [i for i, name in enumerate(unpack_batch(flight["batches"][0])[0]._fields) if name in WALL_CLOCK_FIELDS]
    rows = [s for batch in flight["batches"] for s in unpack_batch(batch)]
    return [tuple(v for i, v in enumerate(s) if i not in wall) for s in rows]


def test_the_relay_publishes_every_step_as_the_controller_does(both: dict[str, dict[str, Any]]) -> None:
    direct, relay = both["direct"], both["relay"]
    for flight in (direct, relay):
        assert flight["plant"]["steps"] == flight["fc"]["steps"] == STEPS
    assert [r[1] for r in _records(relay)] == list(range(STEPS))  # every step, in order, once
    assert _records(relay) == _records(direct)  # the same records but the wall-clock fields
    from interfaces.topics import TELEMETRY_BATCH_MAX

    assert max(len(unpack_batch(b)) for b in relay["batches"]) <= TELEMETRY_BATCH_MAX
    r = relay["relay"]
    assert r["telemetry_received"] == r["telemetry_published"] == STEPS
    assert r["missing_steps"] == 0 and r["telemetry_dropped"] == 0
    assert relay["fc"]["gs_telemetry_sent"] == STEPS and relay["fc"]["gs_telemetry_dropped"] == 0
    assert relay["fc"]["telemetry_published"] == 0  # its own zenoh was off


def test_configuration_and_liveliness_are_the_controllers(both: dict[str, dict[str, Any]]) -> None:
    assert both["relay"]["config"] == both["direct"]["config"]
    assert both["relay"]["config"]["control_period_s"] == 0.01
    assert not both["relay"]["alive_after"] and not both["direct"]["alive_after"]  # withdrawn at the end


def _events(flight: dict[str, Any], kind: str) -> list[dict[str, Any]]:
    return [e for e in flight["events"] if e["kind"] == kind]


def test_events_derived_by_the_relay(both: dict[str, dict[str, Any]]) -> None:
    direct, relay = both["direct"], both["relay"]
    # from the telemetry, by the same code: identical
    for kind in ("mode_switch", "supervisor_wait"):
        assert _events(relay, kind) == _events(direct, kind), kind
    # the reference commands: the relay sees their STATUSTEXT; the id from the component that changed (a
    # reference that changed nothing, the same text again, cannot tell DO_CHANGE_SPEED from _ALTITUDE)
    keys = ("accepted", "reason", "step")
    relayed, published = _events(relay, "command"), _events(direct, "command")
    assert [{k: e.get(k) for k in keys} for e in relayed] == [{k: e.get(k) for k in keys} for e in published]
    assert len(relayed) == 6
    told = [i for i, e in enumerate(published) if i == 0 or e["reason"] != published[i - 1]["reason"]]
    assert len(told) == 4
    assert [relayed[i]["command"] for i in told] == [published[i]["command"] for i in told]
    # every STATUSTEXT the relay was there for (the direct controller's first one, "plant linked", came
    # before the relay connected)
    relayed = [(e["severity"], e["text"]) for e in _events(relay, "statustext")]
    direct_texts = [(e["severity"], e["text"]) for e in _events(direct, "statustext")]
    assert relayed and relayed == direct_texts[len(direct_texts) - len(relayed):]


def test_flight_end_carries_the_controllers_summary(both: dict[str, dict[str, Any]]) -> None:
    direct, relay = (_events(both[k], "flight_end") for k in ("direct", "relay"))
    assert len(direct) == len(relay) == 1
    assert relay[0]["steps"] == direct[0]["steps"] == STEPS
    assert relay[0]["reason"] == direct[0]["reason"] == "flight complete"
    assert relay[0]["summary"]["switches"] == direct[0]["summary"]["switches"]
    assert relay[0]["summary"]["relay"]["telemetry_published"] == STEPS
    assert both["relay"]["events"][-1]["kind"] == "flight_end"  # after everything else


def test_hsv_up_through_the_relay_records_every_step(tmp_path: Path, service_artifact: Path) -> None:
    """``hsv up --fc-impl python-relay``: the Python controller without zenoh, the relay, the bridge unchanged."""
    import rerun.chunk as rc

    from ground_station.rerun_bridge import COUNT_ENTITY, SERIES

    scenario = write_scenario(tmp_path / "short.toml", DURATION_S)
    s = hsv_up(tmp_path, scenario, service_artifact, "--fc-impl", "python-relay")
    assert s["ok"] is True and s["steps"] == STEPS and s["fc_impl"] == "python-relay"
    assert s["messages"]["rrd_rows"] == STEPS and s["messages"]["relay_telemetry_published"] == STEPS
    assert s["messages"]["fc_telemetry_published"] == 0
    rows: dict[str, int] = {}
    for chunk in rc.RrdReader(Path(s["run_dir"]) / "recording.rrd").store().stream():
        if not chunk.is_static:
            rows[chunk.entity_path] = rows.get(chunk.entity_path, 0) + chunk.num_rows
    assert rows["/" + COUNT_ENTITY] == STEPS
    assert all(rows["/" + entity] == STEPS for entity, _ in SERIES)


def test_hsv_up_with_the_c_controller_records_every_step(tmp_path: Path, service_artifact: Path) -> None:
    """``hsv up --fc-impl c``: the C flight software (no zenoh) through the relay; the bridge records every step and
    the flight is the Python controller's (issue 20: the same flight log to 1e-9 of each column's scale)."""
    import shutil

    from hsv.fsw.build import compiler

    if compiler() is None or shutil.which("make") is None:
        pytest.skip("no C compiler (gcc, cc or $CC) or make: the C flight software cannot be built")
    scenario = write_scenario(tmp_path / "short.toml", DURATION_S)
    c = hsv_up(tmp_path, scenario, service_artifact, "--fc-impl", "c")
    assert c["ok"] is True and c["steps"] == STEPS and c["fc_impl"] == "c"
    assert c["messages"]["rrd_rows"] == c["messages"]["relay_telemetry_published"] == STEPS
    assert c["messages"]["relay_missing_steps"] == 0 and c["messages"]["fc_gs_telemetry_dropped"] == 0
    assert c["commands_accepted"] == 6
    py = hsv_up(tmp_path, scenario, service_artifact)
    rows_c = read_csv(Path(c["run_dir"]) / "flight_log.csv")
    rows_py = read_csv(Path(py["run_dir"]) / "flight_log.csv")
    assert len(rows_c) == len(rows_py) == STEPS
    assert [r["mode"] for r in rows_c] == [r["mode"] for r in rows_py]
    for name in ("altitude_ft", "velocity_ftps", "phi", "delta_e_rad"):
        a = [float(r[name]) for r in rows_c]
        b = [float(r[name]) for r in rows_py]
        scale = max(abs(v) for v in b) or 1.0
        assert max(abs(x - y) for x, y in zip(a, b, strict=True)) <= 1e-9 * scale, name
