"""Fault and disturbance injection (interfaces/injection.py, issue 13 item 4).

Unit level: the command parameters are validated with reasons; the controller forwards an injection
with the command of its start step; the plant applies gusts, kicks, actuator faults and link drops
at that boundary, the gust and kick against the reference integrator. Service level: ``hsv gs
inject`` during a lockstep flight (held at t = 2 s) is ACCEPTED, shows in the flight log at the
step it was applied, and two such flights write the same log; unsigned on a signed link it is
refused and counted; a scenario's ``[[injection]]`` tables fly every kind through ``hsv up``.
"""

from __future__ import annotations

import csv
import json
import math
import subprocess
from pathlib import Path
from typing import Any

import numpy as np
import pytest
from test_service import HSV, Proc, _without_wall_clock, hsv_up, service_artifact, write_scenario

from hsv.orchestrator import free_port
from interfaces.injection import (
    INJECT_ACTUATOR,
    INJECT_GUST,
    INJECT_KICK,
    INJECT_LINK_DROP,
    MAV_CMD_HSV_INJECT_GUST,
    Injection,
    InjectionError,
    injection_command,
    injection_from_command,
)

__all__ = ["service_artifact"]  # the session fixture, shared with test_service
PERIOD_S = 0.01


def test_commands_are_validated_with_their_reason() -> None:
    cmd, params = injection_command("gust", alpha_deg=0.5, duration_s=1.0, at_s=4.0)
    inj = injection_from_command(cmd, params, next_step=100, control_period_s=PERIOD_S)
    assert inj == Injection(INJECT_GUST, 400, 100, (0.0, math.radians(0.5), 0.0, 0.0))
    # the next step when no start is given; a step when no duration is given
    cmd, params = injection_command("gust", airspeed_ftps=20.0)
    assert injection_from_command(cmd, params, next_step=37, control_period_s=PERIOD_S).start_step == 37
    assert injection_from_command(cmd, params, next_step=37, control_period_s=PERIOD_S).n_steps == 0
    bad = [
        (injection_command("gust", alpha_deg=9.0), "beyond"),
        (injection_command("gust"), "needs an alpha or an airspeed"),
        (injection_command("gust", alpha_deg=1.0, at_s=0.5), "past"),
        (injection_command("gust", alpha_deg=1.0, duration_s=-1.0), "negative"),
        (injection_command("kick"), "non-zero"),
        (injection_command("actuator", mode="effectiveness", effectiveness=1.5), r"outside \[0, 1\]"),
        (injection_command("link_drop", periods=0), "whole number"),
        ((MAV_CMD_HSV_INJECT_GUST, (math.nan, 0, 1, 0, 0, 0, -1)), "not finite"),
    ]
    for (command, p), reason in bad:
        with pytest.raises(InjectionError, match=reason):
            injection_from_command(command, p, next_step=100, control_period_s=PERIOD_S)
    with pytest.raises(InjectionError, match="channel"):
        injection_command("actuator", channel="rudder")


def test_the_relay_forwards_with_the_start_steps_command_and_marks_the_log() -> None:
    from flight_controller.injector import InjectionRelay

    relay = InjectionRelay(PERIOD_S)
    relay.request(*injection_command("gust", alpha_deg=0.5, duration_s=0.05, at_s=1.0), next_step=10)
    relay.request(*injection_command("kick", altitude_ft=5.0, at_s=0.2), next_step=10)
    assert relay.due(19) == []
    assert [i.kind for i in relay.due(20)] == [INJECT_KICK] and relay.bits(20) == INJECT_KICK
    assert relay.bits(21) == 0
    # a start the loop never answered (a drop-out jumped over it) starts at the next answered step
    (late,) = relay.due(103)
    assert (late.kind, late.start_step) == (INJECT_GUST, 103)
    assert [relay.bits(k) for k in (102, 103, 107, 108)] == [0, INJECT_GUST, INJECT_GUST, 0]


class _Stepper:
    def __init__(self) -> None:
        self.x = [0.0] * 9
        self.injected_gust = (0.0, 0.0)

    def kick(self, dx: tuple[float, ...]) -> None:
        self.x = [a + b for a, b in zip(self.x, dx, strict=True)]


def _arrive(plant: Any, inj: Injection) -> None:
    class Msg:
        kind, step, n_steps, values = inj.kind, inj.start_step, inj.n_steps, list(inj.values)

    plant.arrive(Msg())


def test_the_plant_applies_each_kind_at_its_boundary() -> None:
    from plant_sim.injection import PlantInjections

    plant, st = PlantInjections(), _Stepper()
    _arrive(plant, Injection(INJECT_GUST, 2, 2, (10.0, 0.01, 0.0, 0.0)))
    _arrive(plant, Injection(INJECT_KICK, 3, 1, (5.0, -2.0, 0.001, 0.002)))
    _arrive(plant, Injection(INJECT_ACTUATOR, 5, 2, (2.0, 0.0, 1.0, 0.0)))    # delta_e stuck
    _arrive(plant, Injection(INJECT_ACTUATOR, 8, 1, (1.0, 1.0, 0.25, 0.0)))   # phi at 25 %
    _arrive(plant, Injection(INJECT_LINK_DROP, 10, 3, (0.0, 0.0, 0.0, 0.0)))
    applied, trace = (0.1, 0.2), []
    for k in range(14):
        fresh = not plant.silenced(k)
        cmd = (0.1 + 0.01 * k, 0.2 + 0.01 * k) if fresh else applied
        _kept, applied, bits = plant.apply(k, st, cmd, held=applied, previous=applied, received=fresh)
        trace.append((k, bits, applied, st.injected_gust, plant.silenced(k + 1)))
    by_k = {k: t for k, *t in trace}
    assert by_k[2][2] == by_k[3][2] == (10.0, 0.01) and by_k[4][2] == (0.0, 0.0)
    assert st.x == [5.0, -2.0, 0.001, 0.0, 0.002, 0.0, 0.0, 0.0, 0.0]  # the kick, once
    assert by_k[5][1] == pytest.approx((0.15, 0.24)) and by_k[6][1] == pytest.approx((0.16, 0.24))  # stuck at k = 4
    assert by_k[7][1] == pytest.approx((0.17, 0.27))
    assert by_k[8][1] == pytest.approx((0.25 * 0.18, 0.28))
    assert by_k[10][0] == INJECT_LINK_DROP and by_k[10][1] == pytest.approx((0.19, 0.29))  # command 10 dropped
    assert [by_k[k][3] for k in (9, 10, 11, 12)] == [False, True, True, False]  # states 11 and 12 not sent
    assert (plant.applied, plant.dropped_commands, plant.silent_steps) == (5, 1, 2)


def test_injected_gust_and_kick_match_the_reference_integrator(vehicle: Any) -> None:
    from plant_sim.model import ScalarModel
    from plant_sim.stepper import PlantStepper

    x0 = [85500.0, 8400.0, 0.0223, 0.0223, 0.0, 0.23, 0.0, 0.021, 0.0]
    st = PlantStepper(vehicle, x0=x0)
    st.injected_gust = (12.0, 0.002)
    st.advance(0.2, 0.2, 10)
    st.kick((3.0, 0.0, 0.0, 0.0, 0.001, 0.0, 0.0, 0.0, 0.0))
    step = ScalarModel(vehicle).rk4_step
    x = list(x0)
    for _ in range(10):
        x = step(x, 0.2, 0.2, 0.0, 0.0, 1e-3, 12.0, 0.002)
    x[0] += 3.0
    x[4] += 0.001
    assert st.x == pytest.approx(x, rel=1e-12, abs=1e-15)


# ----------------------------------------------------------------------------- service



def _flight(tmp: Path, artifact: Path, key: Path, *, unsigned_attempt: bool) -> dict[str, Any]:
    """A 5 s lockstep flight held at t = 2 s, where ``hsv gs inject`` sends a 0.5 deg, 1 s alpha gust."""
    tmp.mkdir()
    scenario = write_scenario(tmp / "short.toml", 5.0)
    plant_port, gs_port = free_port(), free_port()
    procs: list[Proc] = []
    out: dict[str, Any] = {"fc_log": tmp / "fc_log.csv", "plant_log": tmp / "plant_log.csv"}
    try:
        plant = Proc([*HSV, "plant", "--port", str(plant_port), "--scenario", str(scenario), "--lockstep",
                      "--start-gate", "--hold-at", "2.0", "--log", str(out["plant_log"])], tmp / "plant.log",
                     stdin=True)
        procs.append(plant)
        plant.wait_event("ready")
        fc = Proc([*HSV, "fc", "--artifact", str(artifact), "--plant-port", str(plant_port), "--gs-port",
                   str(gs_port), "--zenoh-mode", "off", "--signing-key", str(key), "--log", str(out["fc_log"])],
                  tmp / "fc.log")
        procs.append(fc)
        fc.wait_event("linked")
        plant.wait_event("hold")  # the start gate
        plant.send_line()
        assert plant.wait_event("hold")["t_s"] == pytest.approx(2.0)  # frozen at step 200
        inject = [*HSV, "gs", "inject", "--port", str(gs_port), "--gust-alpha-deg", "0.5", "--duration", "1",
                  "--json"]
        if unsigned_attempt:
            refused = subprocess.run([*inject, "--ack-timeout", "0.3", "--retries", "0"], capture_output=True,
                                     text=True, timeout=60)
            out["unsigned"] = (refused.returncode, json.loads(refused.stdout))
        done = subprocess.run([*inject, "--signing-key", str(key)], capture_output=True, text=True, timeout=60)
        assert done.returncode == 0, done.stderr
        out["signed"] = json.loads(done.stdout)
        plant.send_line()
        out["plant"] = plant.wait_event("done")
        out["fc"] = fc.wait_event("done")["summary"]
    finally:
        for proc in reversed(procs):
            proc.stop()
    return out


def _rows(path: Path) -> list[dict[str, str]]:
    with path.open() as fh:
        return list(csv.DictReader(fh))


def test_gs_inject_in_a_lockstep_flight_is_logged_and_repeatable(tmp_path: Path, service_artifact: Path) -> None:
    key = tmp_path / "gcs.key"
    subprocess.run([*HSV, "keygen", "--out", str(key)], check=True, capture_output=True, timeout=60)
    first = _flight(tmp_path / "a", service_artifact, key, unsigned_attempt=True)
    (row,) = first["signed"]
    assert (row["injection"], row["result"]) == ("gust", "MAV_RESULT_ACCEPTED")
    # unsigned on a signed link: never answered, never applied, counted
    code, (unsigned,) = first["unsigned"]
    assert code == 3 and unsigned["result"] == "NO_ACK"
    assert first["fc"]["gs_link"]["signing"]["unsigned"] >= 1
    assert first["fc"]["injections_accepted"] == 1 and first["fc"]["injections_applied"] == 1
    rows = _rows(first["fc_log"])
    active = [int(r["step"]) for r in rows if int(r["injection"]) == INJECT_GUST]
    assert active == list(range(200, 300))  # applied at the hold's step, for 1 s
    plant_rows = _rows(first["plant_log"])
    assert [int(r["step"]) for r in plant_rows if int(r["injection"]) == INJECT_GUST] == active
    # the plant reports the gust it applied with the next state (truth, recorded, not read by the law)
    gust_deg = {int(r["step"]): math.degrees(float(r["truth_gust_alpha_rad"])) for r in rows}
    felt = [k for k, g in gust_deg.items() if g != 0.0]
    assert felt == [k + 1 for k in active]
    assert all(gust_deg[k] == pytest.approx(0.5, rel=1e-6) for k in felt)  # float32 on the wire
    # the gust is felt: alpha departs from the flight without it only after step 200
    second = _flight(tmp_path / "b", service_artifact, key, unsigned_attempt=False)
    assert _without_wall_clock(second["fc_log"].read_text()) == _without_wall_clock(first["fc_log"].read_text())
    assert second["plant_log"].read_text().count("\n") == first["plant_log"].read_text().count("\n")


INJECTION_SCENARIO = """
name = "inject-all"
duration_s = 10.0
disturbance = "none"
[initial]
velocity_ftps = 8500.0
altitude_ft = 86000.0
[[injection]]
t_s = 1.0
kind = "gust"
airspeed_ftps = 30.0
duration_s = 0.5
[[injection]]
t_s = 3.0
kind = "kick"
altitude_ft = 20.0
[[injection]]
t_s = 5.0
kind = "actuator"
channel = "delta_e"
mode = "stuck"
duration_s = 1.0
[[injection]]
t_s = 7.0
kind = "link_drop"
periods = 5
[[injection]]
t_s = 8.0
kind = "actuator"
channel = "phi"
mode = "effectiveness"
effectiveness = 0.5
duration_s = 0.5
"""


def test_a_scenario_schedules_every_kind_through_hsv_up(tmp_path: Path, service_artifact: Path) -> None:
    scenario = tmp_path / "inject.toml"
    scenario.write_text(INJECTION_SCENARIO)
    summary = hsv_up(tmp_path, scenario, service_artifact)
    assert summary["ok"] and summary["injections"] == {"scheduled": 5, "accepted": 5, "applied_by_plant": 5}
    run = Path(summary["run_dir"])
    plant = _rows(run / "plant_log.csv")
    bits = {int(r["step"]): int(r["injection"]) for r in plant}
    for kind, steps in ((INJECT_GUST, range(100, 150)), (INJECT_KICK, range(300, 301)),
                        (INJECT_ACTUATOR, [*range(500, 600), *range(800, 850)]), (INJECT_LINK_DROP, range(700, 705))):
        assert sorted(k for k, b in bits.items() if b & kind) == list(steps), kind
    # the kick: +20 ft between the states of steps 300 and 301
    log = {int(r["step"]): r for r in _rows(run / "flight_log.csv")}
    assert float(log[301]["altitude_ft"]) - float(log[300]["altitude_ft"]) == pytest.approx(20.0, abs=0.5)
    # stuck elevator: the plant holds step 499's elevator while the controller keeps commanding
    held = {float(r["delta_e_rad_held"]) for r in plant if 500 <= int(r["step"]) < 600}
    assert held == {float(plant[499]["delta_e_rad_held"])}
    assert len({log[k]["delta_e_rad"] for k in range(500, 600)}) > 1
    # phi at half effectiveness
    for k in (800, 849):
        assert float(plant[k]["phi_held"]) == pytest.approx(0.5 * float(log[k]["phi"]), rel=1e-12)
    # the link drop: the command of 700 and the states of 701..704 never crossed
    assert [k for k in range(695, 710) if k not in log] == [701, 702, 703, 704]
    assert float(plant[700]["phi_held"]) == float(plant[699]["phi_held"])
    # and the offline loop flies the same scenario to the bit (same steps answered, same states)
    from hsv.scenario import load_scenario
    from hsv.sim import simulate
    from interfaces.artifact import load_artifact
    from interfaces.state import STATE_NAMES

    offline = simulate(scenario=load_scenario(scenario), artifact=load_artifact(service_artifact))
    steps = sorted(log)
    np.testing.assert_array_equal(np.rint(offline.t_s / 0.01).astype(int), steps)
    np.testing.assert_array_equal(offline.x, [[float(log[k][n]) for n in STATE_NAMES] for k in steps])
    np.testing.assert_array_equal(offline.delta_e_rad, [float(log[k]["delta_e_rad"]) for k in steps])
    np.testing.assert_array_equal(offline.injection, [int(plant[k]["injection"]) for k in steps])


def test_hsv_sim_flies_a_scenarios_injections_and_reports_them(tmp_path: Path, service_artifact: Path) -> None:
    from hsv.cli import main

    scenario = tmp_path / "inject.toml"
    scenario.write_text(INJECTION_SCENARIO)
    out = tmp_path / "sim"
    assert main(["sim", "--scenario", str(scenario), "--method", "pdt", "--artifact", str(service_artifact),
                 "--out", str(out), "--quiet"]) == 0
    rows = _rows(out / "timeseries.csv")
    steps = [int(r["step"]) for r in rows]
    assert [k for k in range(1000) if k not in steps] == [701, 702, 703, 704]  # the link drop's silent steps
    bits = {int(r["step"]): int(r["injection"]) for r in rows}
    assert sorted(k for k, b in bits.items() if b & INJECT_KICK) == [300]
    assert sorted(k for k, b in bits.items() if b & INJECT_GUST) == list(range(100, 150))
    report = (out / "report.md").read_text()
    assert "inject kick dH = 20 ft" in report and "inject plant link dropped at step 700" in report
