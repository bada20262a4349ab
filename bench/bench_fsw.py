"""Flight-software benchmark: the C controller (``hsv fc --impl c``) against the Python one, in the same run.

Prints one JSON object:

* ``step_compute_us`` -- the controller's compute per control step as each process measures it around its
  step (state in, command out: the law, the prefilter, the supervisor), p50 / p99 / max over lockstep
  flights of the same scenario; and in this process on the same replayed states, ``controller.step`` of
  the Python controller against the C library's ``hsv_ctrl_step`` through ctypes (the ctypes call's own
  cost is in the latter: an upper bound on the C step);
* ``lockstep`` -- ``hsv plant --lockstep`` with each controller as separate processes over TCP (no zenoh,
  no logs), interleaved ``--repeats`` times, the best of each: steps per second timed by this process from
  the plant's release to its done line (the first step to the last, not the plant's own counter, which is
  printed beside as ``plant_wall_s``), and the ratio C / Python;
* ``floor`` -- the machine's bound for the lockstep loop: a bare MAVLink TCP ping-pong between two
  processes plus the plant's integration per control period plus the C step, and the C loop's rate
  over it.

Targets (issue 20): C step compute p50 <= 2 us; the lockstep loop with the C controller >= 1.5x the rate
with the Python one. The real-time soak of both controllers is ``bench_soak.py --fc-impl python,c``.

Usage: ``python bench/bench_fsw.py [--artifact artifacts/gains-pdt.json] [--lockstep-s 60] [--repeats 3]``.
"""

from __future__ import annotations

import argparse
import json
import os
import sys
import tempfile
import time
from pathlib import Path
from typing import Any

from bench_service import fly, in_process_baseline, mavlink_round_trip_us, percentiles


def replayed_step_us(artifact: Path, n: int = 20000) -> dict[str, Any]:
    """Per-step time of both controllers in this process on the same states (a held trim with the
    paper's disturbance acting on the plant that feeds them: the states move, the law does every step)."""
    import numpy as np

    from flight_controller.controller import ControllerConfig, SwitchedLPVController
    from hsv.fsw.binding import CController, load_library
    from hsv.fsw.export import tables_bytes
    from hsv.scenario import initial_state, load_scenario
    from interfaces.artifact import load_artifact
    from plant_sim.params import default_vehicle
    from plant_sim.stepper import PlantStepper

    art = load_artifact(artifact)
    cfg = ControllerConfig(control_period_s=0.01)
    sc = load_scenario("paper")
    vehicle = default_vehicle()
    x0 = initial_state(sc, vehicle)
    stepper = PlantStepper(vehicle, dt_s=0.001, x0=list(x0), disturbance=sc.disturbance_fn())
    py = SwitchedLPVController(art, cfg)
    states = []
    py.reset(0.0, x0, reference=(sc.initial_altitude_ft, sc.initial_velocity_ftps))
    py.set_reference(sc.initial_altitude_ft + 200.0, sc.initial_velocity_ftps + 50.0)
    for k in range(n):
        x = np.array(stepper.x, dtype=float)
        states.append(x)
        out = py.step(k * 0.01, x)
        stepper.advance(out.phi, out.delta_e_rad, 10)
    timings: dict[str, list[float]] = {"python": [], "c": []}
    c = CController(tables_bytes(art, cfg), load_library())
    for name, ctrl in (("python", SwitchedLPVController(art, cfg)), ("c", c)):
        ctrl.reset(0.0, x0, reference=(sc.initial_altitude_ft, sc.initial_velocity_ftps))
        ctrl.set_reference(sc.initial_altitude_ft + 200.0, sc.initial_velocity_ftps + 50.0)
        for k, x in enumerate(states):
            t0 = time.perf_counter()
            ctrl.step(k * 0.01, x)
            timings[name].append((time.perf_counter() - t0) * 1e6)
    return {name: percentiles(v[100:]) for name, v in timings.items()}


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--artifact", default="artifacts/gains-pdt.json")
    ap.add_argument("--lockstep-s", type=float, default=60.0, help="simulated seconds of each lockstep flight")
    ap.add_argument("--repeats", type=int, default=3, help="lockstep flights per controller (the best counts)")
    args = ap.parse_args()
    artifact = Path(args.artifact)
    if not artifact.exists():
        print(f"bench_fsw: {artifact} missing (hsv design synthesize --method pdt --out {artifact})", file=sys.stderr)
        return 2
    from hsv.fsw.launch import ensure_built

    ensure_built()
    result: dict[str, Any] = {"cpus": os.cpu_count(), "load_average_at_start": list(os.getloadavg()),
                              "lockstep_s": args.lockstep_s, "repeats": args.repeats}
    result["replayed_step_us"] = replayed_step_us(artifact)
    lockstep: dict[str, dict[str, Any]] = {}
    pings: list[dict[str, float | None]] = []
    with tempfile.TemporaryDirectory() as tmpdir:
        tmp = Path(tmpdir)
        for _ in range(args.repeats):  # interleaved: a change of the machine's load hits both alike
            pings.append(mavlink_round_trip_us())
            for impl in ("python", "c"):
                out = fly(tmp, artifact, period_s=0.01, duration_s=args.lockstep_s, lockstep=True, telemetry=False,
                          impl=impl)
                steps = int(out["plant"]["steps"])
                fig = {"steps": steps, "wall_s": out["released_to_done_s"],
                       "steps_per_s": steps / out["released_to_done_s"],
                       "realtime_factor": args.lockstep_s / out["released_to_done_s"],
                       "plant_wall_s": out["plant"]["wall_s"], "compute_us": out["fc"]["compute_us"],
                       "fc_steps": out["fc"]["steps"]}
                if impl not in lockstep or fig["steps_per_s"] > lockstep[impl]["steps_per_s"]:
                    lockstep[impl] = fig
    result["lockstep"] = lockstep
    result["step_compute_us"] = {impl: fig["compute_us"] for impl, fig in lockstep.items()}
    ratio = lockstep["c"]["steps_per_s"] / lockstep["python"]["steps_per_s"]
    result["lockstep_c_over_python"] = ratio
    ping = min(pings, key=lambda p: p["mean"] or 1e9)
    plant_us = in_process_baseline(artifact, 5.0)["plant_advance_us_per_control_step"]
    c_p50 = lockstep["c"]["compute_us"]["p50"] or 0.0
    floor_steps_per_s = 1e6 / (plant_us + c_p50 + (ping["mean"] or 0.0))
    result["floor"] = {"mavlink_tcp_round_trip_us": ping, "plant_advance_us_per_control_step": plant_us,
                       "c_step_us": c_p50, "steps_per_s": floor_steps_per_s,
                       "c_lockstep_fraction_of_floor": lockstep["c"]["steps_per_s"] / floor_steps_per_s}
    result["targets_met"] = {"c_step_p50_le_2_us": c_p50 <= 2.0, "c_lockstep_ge_1_5x_python": ratio >= 1.5}
    result["load_average_at_end"] = list(os.getloadavg())
    print(json.dumps(result, indent=2, sort_keys=True))
    return 0


if __name__ == "__main__":
    sys.exit(main())
