"""Failsafes, detection times and restart on real processes (loopback).

Every detection time is measured from the signal the test sends (``time.monotonic`` is system-wide,
the processes stamp their ``failsafe`` events with it) and asserted against the configured timeout
with a documented slack: :data:`SLACK_S` covers scheduling delays of a loaded 2-core CI machine (a
process woken late, Python start-up of the neighbours); it never asserts real-time deadline counts.

* the controller SIGSTOPped / SIGKILLed -> the plant sees it (commands missing for ``--hold-periods``,
  or the link closed), holds the last command, then the trim command;
* the plant SIGSTOPped / SIGKILLed -> the controller's state-stream failsafe after
  ``--state-timeout-periods`` (reported by event, STATUSTEXT and SYS_STATUS), cleared when states return;
* the ground station SIGSTOPped / SIGKILLed -> the controller holds the reference after ``--gcs-timeout``;
* the controller SIGSTOPped / SIGKILLed -> its zenoh liveliness token disappears within one lease, and a
  ground station sees its link close (SIGKILL) or its heartbeats stop (SIGSTOP);
* the controller SIGKILLed mid-flight in lockstep and started again: it re-joins the waiting plant,
  the command does not jump, the vehicle stays in the envelope, the plant log records the gap.

The controller-side tests run with both controllers (the ``fc_impl`` fixture: ``hsv fc --impl python``
and ``--impl c``); the zenoh liveliness test is the Python controller's (the C one has no zenoh).
"""

from __future__ import annotations

import json
import os
import signal
import subprocess
import threading
import time
from pathlib import Path
from typing import Any

import pytest
from test_reliability import start_realtime_pair, write_key
from test_service import HSV, Proc, free_port, read_csv, service_artifact, write_scenario

__all__ = ["service_artifact"]

SLACK_S = 1.0
"""Allowed lateness of a detection on a loaded 2-core machine (scheduling, not the failsafe logic)."""
PERIOD_S = 0.01
ENDED_BY_TEST_S = 300.0
"""Scheduled length of the flights a test ends itself: no scheduling delay of a loaded machine between
the start and the test's signals may let such a flight complete on its own first (a 30 s one did once in
CI, and the plant's final state then ended it as "flight complete")."""


def wait_kind(proc: Proc, kind: str, after_s: float, timeout_s: float = 30.0,
              event: str = "failsafe") -> dict[str, Any]:
    """The first ``event`` line of ``kind`` stamped after ``after_s`` (earlier ones, e.g. load, skipped)."""
    deadline = time.monotonic() + timeout_s
    while True:
        ev = proc.wait_event(event, timeout_s=max(0.1, deadline - time.monotonic()))
        if ev.get("kind") == kind and ev["monotonic_s"] >= after_s:
            return ev


def flown(proc_log: Path, rows: int, timeout_s: float = 30.0) -> None:
    """Wait (polling) until the plant log holds ``rows`` rows: the flight is under way."""
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        if proc_log.exists() and proc_log.read_text().count("\n") > rows:
            return
        time.sleep(0.05)
    raise AssertionError(f"{proc_log} did not reach {rows} rows")


def test_controller_stopped_then_killed_is_seen_by_the_plant(tmp_path: Path, service_artifact: Path) -> None:
    hold, trim = 5, 20
    plant, fc, _ = start_realtime_pair(tmp_path, service_artifact, ENDED_BY_TEST_S,
                                       plant_extra=("--hold-periods", str(hold), "--trim-after-periods", str(trim)))
    try:
        flown(tmp_path / "plant_log.csv", 100)
        t_stop = time.monotonic()
        os.kill(fc.p.pid, signal.SIGSTOP)
        ev = wait_kind(plant, "command_lost", t_stop)
        detection_s = ev["monotonic_s"] - t_stop
        # no earlier than the hold: counted in missed periods below (a step missed under load just
        # before the signal is one of them, so the wall-clock lower bound would not hold there)
        assert detection_s <= hold * PERIOD_S + SLACK_S, detection_s
        lost_step = int(ev["step"])
        time.sleep(0.4)  # let the plant pass the trim fallback (20 periods)
        os.kill(fc.p.pid, signal.SIGCONT)
        t_kill = time.monotonic()
        os.kill(fc.p.pid, signal.SIGKILL)
        ev = wait_kind(plant, "controller_disconnected", t_kill)
        assert ev["monotonic_s"] - t_kill <= SLACK_S
        fail = plant.wait_event("failed", timeout_s=30)
    finally:
        plant.stop()
        fc.stop()
    s = fail["summary"]
    assert s["controller_losses"] >= 1 and s["trim_steps"] >= 1 and s["held_steps"] >= hold
    rows = read_csv(tmp_path / "plant_log.csv")
    assert len(rows) == s["steps"]  # flushed although the flight failed
    # the loss was declared at the hold-th period missed in a row, not before
    assert [r["deadline_missed"] for r in rows[lost_step - hold:lost_step + 1]] == ["0", *["1"] * hold]
    # the held command, then the trim command (the plant's initial command) after `trim` missed steps
    from design.trim import trim as trim_point
    from plant_sim.params import default_vehicle

    trim_phi, trim_de = (float(u) for u in trim_point(default_vehicle(), 8500.0, 86000.0).input)
    missed = [r["deadline_missed"] == "1" for r in rows]
    start = next(i for i in range(1, len(rows) - trim - 1) if all(missed[i:i + trim + 2]))
    assert rows[start]["phi_held"] == rows[start - 1]["phi_held"]  # held
    assert float(rows[start + trim + 1]["phi_held"]) == trim_phi  # then the trim command
    assert float(rows[start + trim + 1]["delta_e_rad_held"]) == trim_de


def test_plant_stopped_then_killed_is_seen_by_the_controller(tmp_path: Path, service_artifact: Path,
                                                             fc_impl: str) -> None:
    from ground_station.client import GroundStationLink

    periods = 10
    plant, fc, port = start_realtime_pair(tmp_path, service_artifact, ENDED_BY_TEST_S,
                                          "--state-timeout-periods", str(periods), "--impl", fc_impl)
    try:
        station = GroundStationLink("127.0.0.1", port, connect_timeout_s=30)
        flown(tmp_path / "plant_log.csv", 100)
        t_stop = time.monotonic()
        os.kill(plant.p.pid, signal.SIGSTOP)
        ev = wait_kind(fc, "state_lost", t_stop)
        detection_s = ev["monotonic_s"] - t_stop
        # not before the timeout of silence (counted from the last state, which a loaded machine may
        # have delivered a period or more before the signal), and within it of the signal
        assert ev["after_s"] > periods * PERIOD_S, ev
        assert detection_s <= periods * PERIOD_S + SLACK_S, detection_s
        deadline = time.monotonic() + 10.0  # SYS_STATUS is 1 Hz and older ones are queued: poll
        while "state_lost" not in station.status(timeout_s=5).get("failsafe", []):
            assert time.monotonic() < deadline, "SYS_STATUS never showed state_lost"
        assert any("state stream lost" in text for _, text in station.status_texts)
        t_cont = time.monotonic()
        os.kill(plant.p.pid, signal.SIGCONT)
        cleared = wait_kind(fc, "state_lost", t_cont, event="failsafe_cleared")
        assert cleared["monotonic_s"] - t_cont <= SLACK_S
        slip = wait_kind(plant, "clock_slip", t_stop)  # the plant re-anchors its clock instead of rushing
        assert slip["lag_s"] > 0.1
        station.close()
        t_kill = time.monotonic()
        os.kill(plant.p.pid, signal.SIGKILL)
        done = fc.wait_event("done", timeout_s=30)
        assert time.monotonic() - t_kill <= 5.0 + SLACK_S  # the done line includes the shutdown
    finally:
        plant.stop()
        fc.stop()
    s = done["summary"]
    assert s["end_reason"] == "plant disconnected" and s["state_losses"] >= 1
    assert len(read_csv(tmp_path / "fc_log.csv")) == s["steps"]  # the flight log is complete


@pytest.mark.parametrize("sig", [signal.SIGSTOP, signal.SIGKILL])
def test_ground_station_lost_holds_the_reference(tmp_path: Path, service_artifact: Path, sig: int,
                                                 fc_impl: str) -> None:
    from ground_station.client import GroundStationLink
    from interfaces.signing_keys import load_key

    gcs_tmo = 1.5
    key_path = write_key(tmp_path / "gs.key")
    plant, fc, port = start_realtime_pair(tmp_path, service_artifact, ENDED_BY_TEST_S, "--signing-key", str(key_path),
                                          "--gcs-timeout", repr(gcs_tmo), "--impl", fc_impl)
    watch = None
    try:
        station = GroundStationLink("127.0.0.1", port, connect_timeout_s=30, signing_key=load_key(key_path))
        assert station.set_reference(velocity_ftps=8530.0)[0].accepted
        station.close()  # the signed operator leaves; `hsv gs watch` stays, answering heartbeats (signed)
        log = (tmp_path / "watch.log").open("w")
        watch = subprocess.Popen([*HSV, "gs", "watch", "--port", str(port), "--signing-key", str(key_path)],
                                 stdout=subprocess.DEVNULL, stderr=log)
        observer = GroundStationLink("127.0.0.1", port, connect_timeout_s=30)  # unsigned: never counts as heard
        first = fc.wait_event("failsafe", timeout_s=30)  # the operator left before watch answered: engaged ...
        assert first["kind"] == "gcs_lost"
        wait_kind(fc, "gcs_lost", 0.0, event="failsafe_cleared")  # ... and cleared by watch's signed heartbeat
        t_sig = time.monotonic()
        os.kill(watch.pid, sig)
        ev = wait_kind(fc, "gcs_lost", t_sig)
        detection_s = ev["monotonic_s"] - t_sig
        assert ev["after_s"] >= gcs_tmo - 0.01 or sig == signal.SIGKILL
        # the last heartbeat came up to one heartbeat period (1 s) before the signal
        assert detection_s <= gcs_tmo + SLACK_S, detection_s
        deadline = time.monotonic() + 10.0  # SYS_STATUS is 1 Hz and older ones are queued: poll
        while "gcs_lost" not in (status := observer.status(timeout_s=5)).get("failsafe", []):
            assert time.monotonic() < deadline, "SYS_STATUS never showed gcs_lost"
        assert status["controller"]["commanded_velocity_ftps"] == pytest.approx(8530.0, abs=1e-6)  # holds
        observer.close()
    finally:
        if watch is not None:
            with_suppress_kill(watch)
        plant.stop()
        fc.stop()


def with_suppress_kill(proc: subprocess.Popen[bytes]) -> None:
    if proc.poll() is None:
        os.kill(proc.pid, signal.SIGCONT)
        proc.kill()
    proc.wait()


@pytest.mark.parametrize("sig", [signal.SIGKILL, signal.SIGSTOP])
def test_zenoh_liveliness_sees_a_dead_controller_within_one_lease(tmp_path: Path, service_artifact: Path,
                                                                  sig: int) -> None:
    import zenoh

    from ground_station.client import GroundStationLink
    from interfaces.topics import liveliness_key, zenoh_config_entries

    lease_ms = 2000
    gs_port = free_port()
    zenoh_ep = f"tcp/127.0.0.1:{free_port()}"
    scenario = write_scenario(tmp_path / "s.toml", 60.0)
    plant = Proc([*HSV, "plant", "--port", str(free_port()), "--scenario", str(scenario), "--start-gate"],
                 tmp_path / "plant.log", stdin=True)
    port = plant.wait_event("ready")["port"]
    fc = Proc([*HSV, "fc", "--artifact", str(service_artifact), "--plant-port", str(port), "--gs-port",
               str(gs_port), "--zenoh-mode", "peer", "--zenoh-listen", zenoh_ep, "--zenoh-connect", "",
               "--zenoh-lease-ms", str(lease_ms)], tmp_path / "fc.log")
    conf = zenoh.Config()
    for key, value in zenoh_config_entries(mode="peer", connect=(zenoh_ep,)).items():
        conf.insert_json5(key, value)
    gone = threading.Event()
    alive = threading.Event()
    gone_at: list[float] = []

    def on_token(sample: Any) -> None:
        if sample.kind == zenoh.SampleKind.DELETE:
            gone_at.append(time.monotonic())
            gone.set()
        else:
            alive.set()

    session = None
    try:
        fc.wait_event("ready")
        session = zenoh.open(conf)
        sub = session.liveliness().declare_subscriber(liveliness_key("fc", "hsv1"), on_token, history=True)
        assert alive.wait(30)
        fc.wait_event("linked")
        station = GroundStationLink("127.0.0.1", gs_port, connect_timeout_s=30)
        t_sig = time.monotonic()
        os.kill(fc.p.pid, sig)
        assert gone.wait(lease_ms / 1000 + 10)
        detection_s = gone_at[0] - t_sig
        bound_s = (0.0 if sig == signal.SIGKILL else lease_ms / 1000) + SLACK_S
        assert detection_s <= bound_s, detection_s
        sub.undeclare()
        # MAVLink: a killed controller closes the station's link; a hung one stops its 1 Hz heartbeat
        while station.wait_for("HEARTBEAT", timeout_s=0.2) is not None:  # what was queued before the signal
            pass
        assert station.wait_for("HEARTBEAT", timeout_s=2.5) is None
        assert station.stream.closed == (sig == signal.SIGKILL)
        station.close()
    finally:
        if fc.p.poll() is None:
            os.kill(fc.p.pid, signal.SIGCONT)
        fc.stop()
        plant.stop()
        if session is not None:
            session.close()


# ------------------------------------------------------------------------------------------ restart


def test_controller_killed_mid_flight_rejoins_the_lockstep_plant(tmp_path: Path, service_artifact: Path,
                                                                  fc_impl: str) -> None:
    from interfaces.artifact import load_artifact

    duration_s = 12.0
    scenario = write_scenario(tmp_path / "s.toml", duration_s)
    plant = Proc([*HSV, "plant", "--lockstep", "--speed-factor", "4", "--port", "0", "--scenario", str(scenario),
                  "--log", str(tmp_path / "plant_log.csv"), "--accept-timeout", "60"], tmp_path / "plant.log")
    port = plant.wait_event("ready")["port"]

    def start_fc(n: int) -> Proc:
        return Proc([*HSV, "fc", "--impl", fc_impl, "--artifact", str(service_artifact), "--plant-port", str(port),
                     "--gs-port", str(free_port()), "--zenoh-mode", "off",
                     "--log", str(tmp_path / f"fc{n}_log.csv")], tmp_path / f"fc{n}.log")

    fc1 = start_fc(1)
    fc2 = None
    try:
        fc1.wait_event("linked")
        flown(tmp_path / "plant_log.csv", 300)
        t_kill = time.monotonic()
        os.kill(fc1.p.pid, signal.SIGKILL)
        ev = wait_kind(plant, "controller_disconnected", t_kill)
        assert ev["monotonic_s"] - t_kill <= SLACK_S
        fc2 = start_fc(2)
        linked = fc2.wait_event("linked")
        rejoined = plant.wait_event("rejoined")
        assert linked["resumed_at_step"] == rejoined["step"]
        done = plant.wait_event("done", timeout_s=60)["summary"]
        fc2_done = fc2.wait_event("done", timeout_s=30)["summary"]
    finally:
        plant.stop()
        fc1.stop()
        if fc2 is not None:
            fc2.stop()
    k = rejoined["step"]
    steps = round(duration_s / PERIOD_S)
    assert done["steps"] == steps and done["plant_steps"] == steps * 10 and done["rejoins"] == 1
    assert done["gaps"][0]["step"] == k and done["gaps"][0]["wall_s"] > 0
    rows = read_csv(tmp_path / "plant_log.csv")
    assert [int(r["step"]) for r in rows] == list(range(steps))  # every step, the gap marked
    assert [int(r["step"]) for r in rows if r["controller_gap_s"]] == [k]
    # no jump: the first command of the new controller continues the last applied one
    phi = [float(r["phi_held"]) for r in rows]
    de = [float(r["delta_e_rad_held"]) for r in rows]
    typical_phi = max(abs(phi[i] - phi[i - 1]) for i in range(k - 50, k))
    typical_de = max(abs(de[i] - de[i - 1]) for i in range(k - 50, k))
    assert abs(phi[k] - phi[k - 1]) <= 5 * typical_phi + 1e-4
    assert abs(de[k] - de[k - 1]) <= 5 * typical_de + 1e-5
    # the vehicle stays in the envelope and holds its altitude and speed through the restart
    env = load_artifact(service_artifact).partitions.envelope
    fc2_rows = read_csv(tmp_path / "fc2_log.csv")
    assert int(fc2_rows[0]["step"]) == k and len(fc2_rows) == steps - k == fc2_done["steps"]
    for r in fc2_rows:
        v, h = float(r["velocity_ftps"]), float(r["altitude_ft"])
        assert env.why_outside(v, h) is None, (r["step"], v, h)
        assert abs(h - 86000.0) < 50.0 and abs(v - 8500.0) < 10.0, (r["step"], v, h)
    assert json.loads(json.dumps(done))["controller_losses"] == 1
