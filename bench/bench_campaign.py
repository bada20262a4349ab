"""Campaign throughput: runs per second of 60 s ``paper`` flights in turbulence, per executor, against hsv sim.

Measured in one run, on the same campaign (PDT gains, ``--turbulence moderate``, the ``none``
dispersions so that the scalar baseline flies exactly the same thing):

* ``local_1``, ``local_2``: ``hsv campaign``'s local executor with 1 and 2 worker processes
  (target: 2 workers >= 1.8 x 1 worker; the floor is the machine's CPU count, reported);
* ``dask_2``: the same chunks through a loopback Dask cluster of 2 single-threaded workers
  (``hsv.campaign.cluster.loopback_cluster``; cluster start-up and a warm-up campaign excluded;
  target >= 0.8 x ``local_2``);
* ``scalar_sim``: the straightforward baseline, one scalar ``hsv.sim.simulate`` (the Python
  controller and the compiled plant, as ``hsv sim --turbulence moderate --seed K``) per run,
  in turn in this process (target: ``local_2`` >= 20 x); ``hsv_sim_process`` also times a
  few ``hsv sim`` commands run as processes, start-up included, for scale;
* ``default_dispersions_local_2``: for reference, the shipped dispersions (sensor noise draws
  and per-run vehicles) on 2 workers.

Worker start-up (spawn, imports, loading the compiled kernel from numba's cache) is inside the
local timings: a campaign pays it once.
"""

from __future__ import annotations

import json
import os
import platform
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np
from _common import argument_parser

from hsv.campaign.cluster import loopback_cluster
from hsv.campaign.dispersions import load_dispersions
from hsv.campaign.engine import CampaignSpec, fly_runs
from hsv.campaign.execute import run_chunks
from hsv.scenario import load_scenario
from hsv.sim import simulate
from interfaces.artifact import load_artifact


def _rate(spec: CampaignSpec, runs: int, workers: int, scheduler: str | None = None) -> float:
    res = run_chunks([spec], runs, workers=workers, scheduler=scheduler)
    assert res.results[spec.method].runs.size == runs
    return float(runs / res.wall_s)


def main() -> int:
    ap = argument_parser(__doc__)
    ap.add_argument("--duration", type=float, default=60.0, help="flight length, s (default 60)")
    ap.add_argument("--runs", type=int, default=1200, help="runs per executor measurement (default 1200)")
    ap.add_argument("--scalar-runs", type=int, default=8, help="runs of the scalar baseline (default 8)")
    ap.add_argument("--process-runs", type=int, default=2, help="hsv sim processes timed (default 2)")
    args = ap.parse_args()
    art = load_artifact(args.artifact)
    scenario = load_scenario("paper").with_duration(args.duration)
    spec = CampaignSpec(scenario, art, load_dispersions("none"), "moderate", 0)
    fly_runs(spec, [0])  # compile or load the kernel here before timing anything
    local_1 = _rate(spec, args.runs // 2, 1)
    local_2 = _rate(spec, args.runs, 2)
    with tempfile.TemporaryDirectory() as tmp, loopback_cluster(2, Path(tmp)) as address:
        _rate(spec, 8, 2, address)  # warm-up: the workers load the kernel
        dask_2 = _rate(spec, args.runs, 2, address)
    t0 = time.perf_counter()
    for k in range(args.scalar_runs):
        simulate(scenario=scenario, artifact=art, turbulence="moderate", seed=k)
    scalar = args.scalar_runs / (time.perf_counter() - t0)
    t0 = time.perf_counter()
    with tempfile.TemporaryDirectory() as tmp:
        for k in range(args.process_runs):
            # exit status 1 is "does not track" (a cut paper flight ends mid-manoeuvre): the run itself flew
            done = subprocess.run([sys.executable, "-m", "hsv", "sim", "--method", "pdt", "--artifact", args.artifact,
                                   "--duration", repr(args.duration), "--turbulence", "moderate", "--seed", str(k),
                                   "--out", tmp, "--quiet"], capture_output=True, text=True)
            if done.returncode not in (0, 1) or not (Path(tmp) / "timeseries.csv").exists():
                raise RuntimeError(f"hsv sim failed: {done.stderr[-2000:]}")
    process = args.process_runs / (time.perf_counter() - t0)
    dispersed = _rate(CampaignSpec(scenario, art, load_dispersions("default"), "moderate", 0), args.runs, 2)
    cpus = len(os.sched_getaffinity(0))
    steps_per_run = round(args.duration / scenario.plant_dt_s)
    out = {
        "benchmark": "campaign",
        "python": platform.python_version(),
        "numpy": np.__version__,
        "cpus": cpus,
        "scenario": "paper", "duration_s": args.duration, "turbulence": "moderate", "method": art.method,
        "runs_per_s": {"local_1": local_1, "local_2": local_2, "dask_2": dask_2, "scalar_sim": scalar,
                       "hsv_sim_process": process, "default_dispersions_local_2": dispersed},
        "plant_steps_per_s": {"local_1": local_1 * steps_per_run, "local_2": local_2 * steps_per_run},
        "ratios": {
            "local_2_over_local_1": local_2 / local_1, "floor_local_2_over_local_1": float(min(2, cpus)),
            "dask_2_over_local_2": dask_2 / local_2,
            "local_2_over_scalar_sim": local_2 / scalar, "local_2_over_hsv_sim_process": local_2 / process,
        },
        "targets": {"local_2_over_local_1": 1.8, "dask_2_over_local_2": 0.8, "local_2_over_scalar_sim": 20.0},
    }
    out["meets_targets"] = {k: out["ratios"][k] >= v for k, v in out["targets"].items()}
    print(json.dumps(out, indent=1))
    return 0


if __name__ == "__main__":
    sys.exit(main())
