"""Service benchmark: lockstep speed over the real IPC path, real-time latency at 100 Hz and 1 kHz.

Prints one JSON object. Every figure has its baseline measured in the same run:

* ``baseline`` -- the in-process loop (:func:`hsv.sim.simulate`, no IPC) on the same scenario, the
  plant's RK4 integration per control period, one ``controller.step``, and a bare MAVLink TCP round
  trip between two processes (state message out, command back; pymavlink encode/parse included);
* ``lockstep`` -- ``hsv plant --lockstep`` and ``hsv fc`` as separate processes over TCP in five
  variants (:data:`LOCKSTEP_VARIANTS`, interleaved with the floor's ping-pong, best of ``--repeats``):
  bare (the default spin before blocking, no zenoh, no logs), blocking at once, with the CSV logs,
  with zenoh and the rerun bridge recording every step, and both as ``hsv up`` runs: steps per
  second, real-time factor
  (target >= 50 at 100 Hz control, 1 ms plant step); ``lockstep_no_telemetry`` and
  ``lockstep_with_telemetry`` repeat the bare and telemetry variants;
* ``lockstep_parts`` -- where a bare lockstep step's wall time goes (:func:`lockstep_parts`);
* ``realtime_100hz`` / ``realtime_1khz`` -- real-time flights (default 120 s each) with telemetry on:
  state-to-command latency p50/p99/max measured by the plant, deadline misses (target at 1 kHz:
  p99 <= 0.5 ms, no misses); with ``--rt-priority N`` also 1 kHz with plant and controller at
  SCHED_FIFO priority N, with and without telemetry;
* ``bound`` -- the per-step budget of the lockstep loop split into plant integration, controller
  step and the rest (IPC and message handling), from the measurements above.

Usage: ``python bench/bench_service.py [--artifact artifacts/gains-pdt.json] [--realtime-s 120]``.
"""

from __future__ import annotations

import json
import os
import socket
import subprocess
import sys
import tempfile
import textwrap
import time
from pathlib import Path
from typing import Any

from _common import argument_parser
from _service_common import free_port, hold_scenario_toml

from hsv.orchestrator import Child
from interfaces.percentiles import percentiles

DESCRIPTION = "service benchmark: hold the initial trim under the paper's disturbances"




def fly(tmp: Path, artifact: Path, *, period_s: float, duration_s: float, lockstep: bool,
        telemetry: bool, rt_priority: int = 0, cpu: str = "", spin_us: float | None = None,
        logs: bool = False, impl: str = "python") -> dict[str, Any]:
    """One flight through separate processes; the plant's, controller's and bridge's summaries.

    ``impl`` is the controller (``hsv fc --impl``; the C one has no zenoh: fly it with ``telemetry`` off).
    The returned ``released_to_done_s`` is this process's clock from the release of the plant at its hold
    (the first step follows at once) to the plant's done line (the last step's): the flight's wall time
    measured outside the plant.

    With ``rt_priority`` the plant runs one level above the controller (as ``hsv up`` starts them);
    ``cpu`` pins both loop threads to that CPU. ``spin_us`` sets both processes' ``--spin-us``
    (None: their default); ``logs`` writes the plant's and the controller's CSV logs as ``hsv up`` does.
    """
    run = Path(tempfile.mkdtemp(dir=tmp))
    scenario = run / "bench.toml"
    scenario.write_text(hold_scenario_toml(name="bench", description=DESCRIPTION, duration_s=duration_s,
                                            control_period_s=period_s))
    plant_port, gs_port, zenoh_port = free_port(), free_port(), free_port()
    zenoh_ep = f"tcp/127.0.0.1:{zenoh_port}"
    children: list[Child] = []
    spin = [] if spin_us is None else ["--spin-us", repr(spin_us)]
    try:
        plant = Child("plant", ["plant", "--port", str(plant_port), "--scenario", str(scenario), "--start-gate",
                                "--rt-priority", str(rt_priority + 1 if rt_priority else 0), "--cpu", cpu,
                                *(["--lockstep"] if lockstep else []), *spin,
                                *(["--log", str(run / "plant_log.csv")] if logs else [])],
                      run, stdin=True)
        children.append(plant)
        plant.wait_event("ready", 120)
        fc = Child("fc", ["fc", "--impl", impl, "--artifact", str(artifact), "--plant-port", str(plant_port),
                          "--gs-port", str(gs_port), "--control-period", repr(period_s),
                          "--zenoh-mode", "peer" if telemetry else "off",
                          "--zenoh-listen", zenoh_ep, "--zenoh-connect", "", "--rt-priority", str(rt_priority),
                          "--cpu", cpu, *spin, *(["--log", str(run / "fc_log.csv")] if logs else [])], run)
        children.append(fc)
        fc.wait_event("ready", 120)
        fc.wait_event("linked", 120)
        bridge = None
        if telemetry:
            bridge = Child("bridge", ["gs", "bridge", "--viewer", "none", "--rrd", str(run / "bench.rrd"),
                                      "--zenoh-listen", "", "--zenoh-connect", zenoh_ep], run)
            children.append(bridge)
            bridge.wait_event("ready", 120)
        plant.wait_event("hold", 120)
        released = time.monotonic()
        plant.send_line()
        out: dict[str, Any] = {"plant": plant.wait_event("done", duration_s * 20 + 120)["summary"]}
        out["released_to_done_s"] = time.monotonic() - released
        out["fc"] = fc.wait_event("done", 120)["summary"]
        if bridge is not None:
            out["bridge"] = bridge.wait_event("done", 120)["summary"]
        return out
    finally:
        for child in reversed(children):
            child.stop()


ECHO = textwrap.dedent("""
    import socket, sys
    from interfaces.mavlink import MavlinkStream, load_dialect
    d = load_dialect()
    srv = socket.create_server(("127.0.0.1", 0))
    print(srv.getsockname()[1], flush=True)
    conn, _ = srv.accept()
    link = MavlinkStream(conn, d, source_system=1, source_component=1)
    enc = link.mav.hsv_actuator_command_encode
    while True:
        msgs = link.read_available()
        if link.closed:
            break
        for m in msgs:
            link.send(enc(m.time_usec, m.step, 0.2, 0.1, 0.0, 1, 0))
""")


def mavlink_round_trip_us(n: int = 3000) -> dict[str, float | None]:
    """Bare MAVLink state -> command round trip between two processes over TCP loopback.

    Both sides block in ``recv`` on a blocking socket and parse with pymavlink: the least a
    MAVLink exchange of these messages costs here, with the wake-ups a blocking read implies.
    """
    from interfaces.mavlink import MavlinkStream, load_dialect

    d = load_dialect()
    echo = subprocess.Popen([sys.executable, "-c", ECHO], stdout=subprocess.PIPE, text=True)
    try:
        assert echo.stdout is not None
        port = int(echo.stdout.readline())
        link = MavlinkStream(socket.create_connection(("127.0.0.1", port)), d, source_system=1, source_component=200)
        sock, mav = link.sock, link.mav
        enc = mav.hsv_vehicle_state_encode
        x = [85500.0, 8400.0, 0.02, 0.02, 0.0, 0.2, 0.0, 0.02, 0.0]
        rtt: list[float] = []
        for k in range(n):
            t0 = time.perf_counter()
            sock.sendall(enc(k * 10000, k, 10 * k, k * 0.01, *x, 0, 1, 0.1, 0.2, 1.0, 0.01).pack(mav))  # + truth
            answered = False
            while not answered:
                data = sock.recv(65536)
                if not data:
                    break
                answered = any(m.get_type() == "HSV_ACTUATOR_COMMAND" for m in mav.parse_buffer(data) or [])
            if not answered:
                break
            rtt.append((time.perf_counter() - t0) * 1e6)
        link.close()
        return percentiles(rtt[100:], mean=True)
    finally:
        echo.wait(10)


def in_process_baseline(artifact: Path, duration_s: float) -> dict[str, Any]:
    """The offline loop on the same scenario, and its two pure-code parts per control step."""
    import tomllib

    from flight_controller.controller import ControllerConfig, SwitchedLPVController
    from hsv.scenario import initial_state, scenario_from_dict
    from hsv.sim import simulate
    from interfaces.artifact import load_artifact
    from plant_sim.params import default_vehicle
    from plant_sim.stepper import PlantStepper

    scenario = scenario_from_dict(tomllib.loads(hold_scenario_toml(
        name="bench", description=DESCRIPTION, duration_s=duration_s, control_period_s=0.01)), "bench")
    art = load_artifact(artifact)
    res = simulate(scenario=scenario, artifact=art)
    params = default_vehicle()
    x0 = initial_state(scenario, params)
    stepper = PlantStepper(params, dt_s=0.001, x0=x0, disturbance=scenario.disturbance_fn())
    n = 2000
    t0 = time.perf_counter()
    for _ in range(n):
        stepper.advance(0.2, 0.1, 10)
    advance_us = (time.perf_counter() - t0) / n * 1e6
    ctrl = SwitchedLPVController(art, ControllerConfig(control_period_s=0.01))
    ctrl.reset(0.0, x0)
    t0 = time.perf_counter()
    for k in range(n):
        ctrl.step(k * 0.01, x0)
    step_us = (time.perf_counter() - t0) / n * 1e6
    return {
        "inprocess_steps_per_s": res.n_steps / res.wall_time_s,
        "inprocess_realtime_factor": scenario.duration_s / res.wall_time_s,
        "plant_advance_us_per_control_step": advance_us,
        "controller_step_us": step_us,
    }


def lockstep_figures(out: dict[str, Any]) -> dict[str, Any]:
    p = out["plant"]
    return {"steps": p["steps"], "wall_s": p["wall_s"], "steps_per_s": p["steps"] / p["wall_s"],
            "step_us": 1e6 * p["wall_s"] / p["steps"],
            "realtime_factor": p["realtime_factor"], "latency_ms": p["latency_ms"],
            "controller_compute_us": out["fc"]["compute_us"], "rrd_rows": out.get("bridge", {}).get("rows")}


LOCKSTEP_VARIANTS: dict[str, dict[str, Any]] = {
    "bare": {"telemetry": False, "logs": False},
    "blocking": {"telemetry": False, "logs": False, "spin_us": 0.0},
    "with_logs": {"telemetry": False, "logs": True},
    "with_telemetry": {"telemetry": True, "logs": False},
    "as_hsv_up": {"telemetry": True, "logs": True},
}
"""Lockstep flights of the benchmark: ``bare`` is the service's default without zenoh and logs
(up to 1 ms of polling before each blocking read, ``--spin-us``); each other one changes one part
(blocking reads at once, the CSV logs, zenoh with the rerun bridge, or logs and zenoh as ``hsv up``
runs), so the differences are per-part costs per step."""


def lockstep_parts(runs: dict[str, dict[str, Any]], base: dict[str, Any]) -> dict[str, Any]:
    """Where a lockstep step's wall time goes, per part (us per control step), from the variants' medians.

    ``round_trip_seen_by_plant`` is the plant's mean state-to-command latency; in it the controller's
    compute and the bare MAVLink ping-pong of the floor, the rest being the service's message handling
    beyond the bare ping-pong (intake checks, the controller's bookkeeping before its answer, wake-ups,
    and the tail of the steps where another task had the CPU: ``round_trip_p50_us`` beside it shows
    how much of the mean that tail is). ``plant_side`` is the rest of the step: the plant's
    integration and its own bookkeeping. The last four are the differences between variants.
    """
    bare = runs["bare"]
    step = bare["step_us"]
    rtt = 1e3 * (bare["latency_ms"]["mean"] or 0.0)
    compute = bare["controller_compute_us"]["p50"] or 0.0
    ping = base["mavlink_tcp_round_trip_us"]["mean"] or 0.0
    return {
        "step_us": step,
        "round_trip_seen_by_plant_us": rtt,
        "round_trip_p50_us": 1e3 * (bare["latency_ms"]["p50"] or 0.0),
        "controller_compute_us": compute,
        "bare_ping_pong_us": ping,
        "handling_beyond_ping_pong_us": rtt - compute - ping,
        "plant_side_us": step - rtt,
        "plant_integration_us": base["plant_advance_us_per_control_step"],
        "spinning_saves_us": runs["blocking"]["step_us"] - step,
        "csv_logs_cost_us": runs["with_logs"]["step_us"] - step,
        "telemetry_cost_us": runs["with_telemetry"]["step_us"] - step,
        "as_hsv_up_cost_us": runs["as_hsv_up"]["step_us"] - step,
    }


def realtime_figures(out: dict[str, Any]) -> dict[str, Any]:
    p = out["plant"]
    return {"steps": p["steps"], "duration_s": p["duration_s"], "wall_s": p["wall_s"],
            "realtime_factor": p["realtime_factor"], "latency_ms": p["latency_ms"],
            "deadline_misses": p["deadline_misses"], "late_commands": p["late_commands"],
            "controller_compute_us": out["fc"]["compute_us"], "rrd_rows": out.get("bridge", {}).get("rows")}


def main() -> int:
    ap = argument_parser(__doc__)
    ap.add_argument("--lockstep-s", type=float, default=60.0, help="simulated seconds of each lockstep flight")
    ap.add_argument("--repeats", type=int, default=3, help="lockstep flights per variant (the best one counts)")
    ap.add_argument("--realtime-s", type=float, default=120.0, help="wall seconds of each real-time flight")
    ap.add_argument("--skip-realtime", action="store_true")
    ap.add_argument("--rt-priority", type=int, default=0,
                    help="also fly 1 kHz with the controller at SCHED_FIFO priority N and the plant at N + 1")
    ap.add_argument("--cpu", default="", help="with --rt-priority: pin both loop threads to this CPU")
    args = ap.parse_args()
    artifact = Path(args.artifact)
    if not artifact.exists():
        print(f"bench_service: {artifact} missing (hsv design synthesize --method pdt --out {artifact})",
              file=sys.stderr)
        return 2
    result: dict[str, Any] = {"cpus": os.cpu_count(), "load_average_at_start": list(os.getloadavg())}
    with tempfile.TemporaryDirectory() as tmpdir:
        tmp = Path(tmpdir)
        result["baseline"] = in_process_baseline(artifact, args.lockstep_s)
        lockstep: dict[str, dict[str, Any]] = {}
        pings: list[dict[str, float | None]] = []
        for _ in range(args.repeats):  # interleaved, so a load change hits every variant and the floor alike
            pings.append(mavlink_round_trip_us())
            for name, options in LOCKSTEP_VARIANTS.items():
                fig = lockstep_figures(fly(tmp, artifact, period_s=0.01, duration_s=args.lockstep_s, lockstep=True,
                                           **options))
                if name not in lockstep or fig["step_us"] < lockstep[name]["step_us"]:
                    lockstep[name] = fig  # the best of the repeats: the machine's noise only slows
        result["lockstep"] = lockstep
        # the best of the repeats, as for the variants
        result["baseline"]["mavlink_tcp_round_trip_us"] = min(pings, key=lambda p: p["mean"] or 1e9)
        result["baseline"]["mavlink_tcp_round_trip_us_repeats"] = pings
        bare = lockstep["bare"]
        result["lockstep_no_telemetry"] = bare
        result["lockstep_with_telemetry"] = lockstep["with_telemetry"]
        result["telemetry_overhead_us_per_step"] = lockstep["with_telemetry"]["step_us"] - bare["step_us"]
        step_us = bare["step_us"]
        base = result["baseline"]
        result["lockstep_parts"] = lockstep_parts(lockstep, base)
        compute = bare["controller_compute_us"]["p50"] or 0.0
        result["bound"] = {
            "lockstep_step_us": step_us,
            "plant_integration_us": base["plant_advance_us_per_control_step"],
            "controller_step_us_in_fc": compute,
            "ipc_and_handling_us": step_us - base["plant_advance_us_per_control_step"] - compute,
            "bare_mavlink_round_trip_us_p50": base["mavlink_tcp_round_trip_us"]["p50"],
            # like for like with the lockstep's wall time per step: the ping-pong's mean exchange
            "best_possible_realtime_factor": 1e4 / (base["plant_advance_us_per_control_step"] + compute
                                                    + (base["mavlink_tcp_round_trip_us"]["mean"] or 0.0)),
        }
        if not args.skip_realtime:
            result["realtime_100hz"] = realtime_figures(fly(tmp, artifact, period_s=0.01, duration_s=args.realtime_s,
                                                            lockstep=False, telemetry=True))
            result["realtime_1khz"] = realtime_figures(fly(tmp, artifact, period_s=0.001, duration_s=args.realtime_s,
                                                           lockstep=False, telemetry=True))
            if args.rt_priority > 0:
                for telemetry in (True, False):
                    key = "realtime_1khz_sched_fifo" + ("" if telemetry else "_no_telemetry")
                    result[key] = realtime_figures(fly(tmp, artifact, period_s=0.001, duration_s=args.realtime_s,
                                                       lockstep=False, telemetry=telemetry,
                                                       rt_priority=args.rt_priority, cpu=args.cpu))
    # the platform's floor for this design: a bare MAVLink ping-pong of the same messages between two
    # processes plus the measured compute of one plant period and one controller step (issue 14)
    floor = result["bound"]["best_possible_realtime_factor"]
    lockstep_rtf = result["lockstep_no_telemetry"]["realtime_factor"]
    result["floor_realtime_factor"] = floor
    result["realtime_factor"] = lockstep_rtf
    result["fraction_of_floor"] = lockstep_rtf / floor if floor else None
    targets: dict[str, Any] = {"lockstep_ge_50x": lockstep_rtf >= 50.0,
                               "lockstep_ge_0_7_of_floor": bool(floor) and lockstep_rtf / floor >= 0.7}
    best = "realtime_1khz_sched_fifo" if "realtime_1khz_sched_fifo" in result else "realtime_1khz"
    if best in result:
        rt = result[best]
        targets["rt_1khz_run_judged"] = best
        targets["rt_1khz_p99_le_0_5_ms"] = (rt["latency_ms"]["p99"] or 1e9) <= 0.5
        targets["rt_1khz_no_deadline_misses"] = rt["deadline_misses"] == 0
    result["targets_met"] = targets
    result["load_average_at_end"] = list(os.getloadavg())
    print(json.dumps(result, indent=2, sort_keys=True))
    return 0


if __name__ == "__main__":
    sys.exit(main())
