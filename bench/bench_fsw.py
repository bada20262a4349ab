"""Flight-software benchmark: the C controller (``hsv fc --impl c``) against the Python one, in the same run.

Prints one JSON object:

* ``replayed_step_us`` -- the step alone on the same replayed states: the Python ``controller.step`` in
  this process, the C ``hsv_ctrl_step`` in a C program (bench/fsw_step_bench.c, the flight code's -O2;
  its commands checked against the Python ones), and the C step through ctypes (the call's cost in it);
* ``step_compute_us`` -- the compute per control step as each controller process measures it (from the
  state frame's arrival to the command's: decoding, the checks, the step, the bookkeeping), p50 / p99 /
  max over the lockstep flights below (a process that waited on its socket starts each step cold);
* ``lockstep`` -- ``hsv plant --lockstep`` with each controller as separate processes over TCP (no zenoh,
  no logs), interleaved ``--repeats`` times, the best of each: steps per second timed by this process from
  the plant's release to its done line (the first step to the last, not the plant's own counter, which is
  printed beside as ``plant_wall_s``), and the ratio C / Python;
* ``mavlink_tcp_round_trip_us`` -- a bare pymavlink ping-pong between two Python processes, interleaved
  with the flights (the load they met; the C loop's exchange is cheaper than this, so it is not a floor).

Targets (issue 20): C step compute p50 <= 2 us (the step alone); the lockstep loop with the C controller
>= 1.5x the rate with the Python one. The real-time soak of both controllers is ``bench_soak.py --fc-impl python,c``.

Usage: ``python bench/bench_fsw.py [--artifact artifacts/gains-pdt.json] [--lockstep-s 60] [--repeats 3]``.
"""

from __future__ import annotations

import json
import os
import subprocess
import sys
import tempfile
import time
from pathlib import Path
from typing import Any

from _common import argument_parser
from bench_service import fly, mavlink_round_trip_us

from interfaces.percentiles import percentiles


def step_bench_binary(tmp: Path) -> Path:
    """bench/fsw_step_bench.c compiled with the flight code's flags against build/fsw/libhsvfsw.so."""
    from hsv.fsw.build import LIBRARY, SOURCE, compiler

    cc = compiler() or "gcc"
    out = tmp / "fsw_step_bench"
    subprocess.run([cc, "-std=c11", "-O2", "-Wall", "-Wextra", "-Werror", f"-I{SOURCE / 'include'}",
                    str(Path(__file__).with_name("fsw_step_bench.c")), str(LIBRARY), f"-Wl,-rpath,{LIBRARY.parent}",
                    "-lm", "-o", str(out)], check=True)
    return out


def replayed_step_us(artifact: Path, tmp: Path, n: int = 20000) -> dict[str, Any]:
    """Per-step time of both controllers on the same states (a held trim with the paper's disturbance on
    the plant that feeds them, and a reference step, so the states move and the law does every step).

    ``python``: ``controller.step`` in this process. ``c``: ``hsv_ctrl_step`` timed alone in a C program
    (bench/fsw_step_bench.c, the flight code's -O2), with the sum of its commands against the Python
    controller's on the same states (``command_sum_relative_difference``). ``c_through_ctypes``: the same
    step called from Python through ctypes (the call's own cost included).
    """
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
    ref0 = (sc.initial_altitude_ft, sc.initial_velocity_ftps)
    ref = (sc.initial_altitude_ft + 200.0, sc.initial_velocity_ftps + 50.0)
    stepper = PlantStepper(vehicle, dt_s=0.001, x0=list(x0), disturbance=sc.disturbance_fn())
    py = SwitchedLPVController(art, cfg)
    rows = []
    py.reset(0.0, x0, reference=ref0)
    py.set_reference(*ref)
    for k in range(n):
        x = np.array(stepper.x, dtype=float)
        rows.append([k * 0.01, *x])
        out = py.step(k * 0.01, x)
        stepper.advance(out.phi, out.delta_e_rad, 10)
    timings: dict[str, list[float]] = {"python": [], "c_through_ctypes": []}
    python_sum = 0.0
    tables = tables_bytes(art, cfg)
    for name, ctrl in (("python", SwitchedLPVController(art, cfg)), ("c_through_ctypes",
                                                                    CController(tables, load_library()))):
        ctrl.reset(0.0, x0, reference=ref0)
        ctrl.set_reference(*ref)
        for r in rows:
            x = np.array(r[1:])
            t0 = time.perf_counter()
            o = ctrl.step(r[0], x)
            timings[name].append((time.perf_counter() - t0) * 1e6)
            if name == "python":
                python_sum += o.phi + o.delta_e_rad
    result: dict[str, Any] = {name: percentiles(v[100:], mean=True) for name, v in timings.items()}
    (tmp / "tables.bin").write_bytes(tables)
    (tmp / "states.bin").write_bytes(np.array(rows, dtype=float).tobytes())
    proc = subprocess.run([str(step_bench_binary(tmp)), str(tmp / "tables.bin"), str(tmp / "states.bin"),
                           *(repr(v) for v in (*ref0, *ref))], capture_output=True, text=True, check=True)
    c = json.loads(proc.stdout)
    c["command_sum_relative_difference"] = abs(c["command_sum"] - python_sum) / abs(python_sum)
    result["c"] = c
    return result


def main() -> int:
    ap = argument_parser(__doc__)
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
    lockstep: dict[str, dict[str, Any]] = {}
    pings: list[dict[str, float | None]] = []
    with tempfile.TemporaryDirectory() as tmpdir:
        tmp = Path(tmpdir)
        result["replayed_step_us"] = replayed_step_us(artifact, tmp)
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
    result["mavlink_tcp_round_trip_us"] = min(pings, key=lambda p: p["mean"] or 1e9)
    c_step_p50 = result["replayed_step_us"]["c"]["p50"]
    result["targets_met"] = {"c_step_p50_le_2_us": c_step_p50 <= 2.0, "c_lockstep_ge_1_5x_python": ratio >= 1.5,
                             "c_commands_equal_python": result["replayed_step_us"]["c"]
                             ["command_sum_relative_difference"] <= 1e-9}
    result["load_average_at_end"] = list(os.getloadavg())
    print(json.dumps(result, indent=2, sort_keys=True))
    return 0


if __name__ == "__main__":
    sys.exit(main())
