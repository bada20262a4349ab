"""One model, no loss (issue 23): the model's runners against a baseline revision, A/B in one run.

Run as ``hsv bench one-model [--baseline REV] [--rounds N] [--quick]``; prints one JSON object.

The baseline (default ``ae3ced0``: the tree before issue 23, with the numpy batch kernel and the
campaign kernel's compiled twin of the model) is checked out with ``git worktree add --detach``
in a temporary directory, removed at the end (``--baseline-tree DIR`` takes a tree as it is
instead). Every measurement is a child process of this interpreter run in its tree, with the
tree's root first on ``sys.path`` (``PYTHONPATH``), one BLAS thread, and the tree's own numba
cache (the baseline's in the temporary directory, ``NUMBA_CACHE_DIR``; the current tree's where
the environment puts it); the children alternate between the trees, metric by metric, the
baseline first in odd rounds and the current tree first in even ones (so that neither always
runs second). A child times CPU (``time.process_time``) after a warm-up (numba's compile or cache
load, first calls; not timed) and reports the best of its repeats:

* ``plant_stepper_steps_per_s``: :class:`plant_sim.stepper.PlantStepper` (the compiled held RK4,
  the paper's disturbances) advanced 10 steps a control period, as the plant process calls it,
  over 1 s flights from the trim;
* ``batch_rk4_trajectory_steps_per_s``: :meth:`plant_sim.compiled.BatchRK4.integrate` of 1,000
  trajectories scattered around the trim;
* ``campaign_runs_per_s``: :func:`hsv.campaign.engine.fly_runs` in the child (one worker) on
  60 s ``paper`` flights, moderate turbulence, the ``none`` dispersions (as ``bench_campaign.py``);
* ``scalar_rk4_steps_per_s``, ``scalar_derivatives_per_s``: :class:`plant_sim.model.ScalarModel`
  (interpreted in the baseline, compiled by default since issue 23);
* ``linearize_per_s``: :func:`design.linearize.linearize` (complex step) at the trim.

The trim (9000 ft/s, 87500 ft; input + (0.01, 0.5 deg)) is computed here, in the current
tree, and given to both trees' children. Per metric the JSON holds both trees' medians and
samples, the ratio of the medians (current / baseline), each round's ratio (the spread: on a
shared machine only alternation and ratios mean anything), and ``within_5pct_or_faster``
(ratio >= 0.95, issue 23's acceptance).
"""

from __future__ import annotations

import argparse
import functools
import json
import math
import os
import statistics
import subprocess
import sys
import tempfile
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

from _common import ONE_BLAS_THREAD, argument_parser, machine

REPOSITORY = Path(__file__).resolve().parents[1]
DEFAULT_BASELINE = "ae3ced0"
DT_S = 1e-3
PERIOD_STEPS = 10
TOLERANCE = 0.95

# the children, and the metrics each reports
CHILDREN: dict[str, tuple[str, ...]] = {
    "stepper": ("plant_stepper_steps_per_s",),
    "batch": ("batch_rk4_trajectory_steps_per_s",),
    "campaign": ("campaign_runs_per_s",),
    "model": ("scalar_rk4_steps_per_s", "scalar_derivatives_per_s", "linearize_per_s"),
}
SIZES: dict[str, dict[str, float]] = {
    "full": {"repeats": 3, "flights": 300, "batch": 1000, "batch_steps": 100, "batch_blocks": 12, "runs": 40,
             "flight_s": 60.0, "scalar_steps": 50000, "linearize": 1500},
    "quick": {"repeats": 2, "flights": 5, "batch": 200, "batch_steps": 50, "batch_blocks": 2, "runs": 4,
              "flight_s": 10.0, "scalar_steps": 2000, "linearize": 30},
}


# ---- the child: one tree's measurement (imports the project from its PYTHONPATH) ----

def _cpu_s(run: Callable[[], object]) -> float:
    """CPU seconds of this process spent in ``run()``."""
    t0 = time.process_time()
    run()
    return time.process_time() - t0


def _stepper(setup: dict[str, Any], size: dict[str, float]) -> dict[str, list[float]]:
    from plant_sim.params import default_vehicle
    from plant_sim.stepper import PlantStepper, paper_disturbance

    p = default_vehicle()
    x0, (phi, de) = setup["x0"], setup["u"]
    periods = round(1.0 / (DT_S * PERIOD_STEPS))
    n = int(size["flights"])

    def flights() -> list[PlantStepper]:
        return [PlantStepper(p, dt_s=DT_S, x0=x0, disturbance=paper_disturbance) for _ in range(n)]

    def fly(steppers: list[PlantStepper]) -> None:
        for st in steppers:
            for _ in range(periods):
                st.advance(phi, de, PERIOD_STEPS)

    fly(flights()[:1])  # warm-up
    steps = n * periods * PERIOD_STEPS
    rates = []
    for _ in range(int(size["repeats"])):
        steppers = flights()
        rates.append(steps / _cpu_s(functools.partial(fly, steppers)))
    return {"plant_stepper_steps_per_s": rates}


def _batch(setup: dict[str, Any], size: dict[str, float]) -> dict[str, list[float]]:
    import numpy as np

    from plant_sim.compiled import BatchRK4
    from plant_sim.params import default_vehicle

    n, n_steps, blocks = int(size["batch"]), int(size["batch_steps"]), int(size["batch_blocks"])
    rng = np.random.default_rng(2019)
    spread = np.array([50.0, 20.0, 2e-3, 2e-3, 1e-3, 1e-2, 1e-2, 1e-2, 1e-2])[:, None]
    xb = np.array(setup["x0"])[:, None] + spread * rng.uniform(-1.0, 1.0, (9, n))
    ub = np.repeat(np.array(setup["u"])[:, None], n, axis=1)
    rk4 = BatchRK4(default_vehicle())

    def fly() -> None:
        for _ in range(blocks):
            rk4.integrate(xb, ub, DT_S, n_steps)

    rk4.integrate(xb, ub, DT_S, 1)  # warm-up
    rates = [blocks * n * n_steps / _cpu_s(fly) for _ in range(int(size["repeats"]))]
    return {"batch_rk4_trajectory_steps_per_s": rates}


def _campaign(setup: dict[str, Any], size: dict[str, float]) -> dict[str, list[float]]:
    from hsv.campaign.dispersions import load_dispersions
    from hsv.campaign.engine import CampaignSpec, fly_runs
    from hsv.scenario import load_scenario
    from interfaces.artifact import load_artifact

    scenario = load_scenario("paper").with_duration(size["flight_s"])
    spec = CampaignSpec(scenario, load_artifact(setup["artifact"]), load_dispersions("none"), "moderate", 0)
    runs = list(range(int(size["runs"])))
    fly_runs(spec, runs[:1])  # warm-up: the kernel compiled or loaded, the spec's tables built
    rates = [len(runs) / _cpu_s(lambda: fly_runs(spec, runs)) for _ in range(int(size["repeats"]))]
    return {"campaign_runs_per_s": rates}


def _model(setup: dict[str, Any], size: dict[str, float]) -> dict[str, list[float]]:
    import numpy as np

    from design.linearize import linearize
    from plant_sim.model import ScalarModel
    from plant_sim.params import default_vehicle

    p = default_vehicle()
    model = ScalarModel(p)
    x0, (phi, de) = setup["x0"], setup["u"]
    n, n_lin = int(size["scalar_steps"]), int(size["linearize"])
    x_eq, u_eq = np.array(setup["x0"]), np.array(setup["u_trim"])

    def steps() -> None:
        x = x0
        for _ in range(n):
            x = model.rk4_step(x, phi, de, 0.05, 0.02, DT_S)

    def derivatives() -> None:
        for _ in range(n):
            model.rhs(x0, phi, de, 0.05, 0.02)

    def linearizations() -> None:
        for _ in range(n_lin):
            linearize(p, x_eq, u_eq)

    parts = {"scalar_rk4_steps_per_s": (n, steps), "scalar_derivatives_per_s": (n, derivatives),
             "linearize_per_s": (n_lin, linearizations)}
    out: dict[str, list[float]] = {name: [] for name in parts}
    for _count, run in parts.values():  # warm-up
        run()
    for _ in range(int(size["repeats"])):
        for name, (count, run) in parts.items():
            out[name].append(count / _cpu_s(run))
    return out


MEASURE: dict[str, Callable[[dict[str, Any], dict[str, float]], dict[str, list[float]]]] = {
    "stepper": _stepper, "batch": _batch, "campaign": _campaign, "model": _model,
}


def child(kind: str, setup_json: str, size_name: str) -> int:
    """Measure ``kind`` in the tree first on ``sys.path``; print its rates (each repeat) and where it imported from."""
    import plant_sim

    rates = MEASURE[kind](json.loads(setup_json), SIZES[size_name])
    print(json.dumps({"rates": rates, "plant_sim": str(Path(plant_sim.__file__).resolve().parent.parent)}))
    return 0


# ---- the parent: the baseline tree, the alternation, the report ----

def _git(*args: str, cwd: Path = REPOSITORY) -> str:
    """``git ARGS`` in ``cwd``; its output."""
    return subprocess.run(["git", *args], cwd=cwd, check=True, capture_output=True, text=True).stdout.strip()


def _setup(artifact: Path) -> dict[str, Any]:
    """The trim both trees fly from, computed in the current tree (bench_model.py's point and input)."""
    from design.trim import trim
    from plant_sim.params import default_vehicle

    tp = trim(default_vehicle(), 9000.0, 87500.0)
    return {"x0": tp.state.tolist(), "u_trim": [tp.phi, tp.delta_e_rad],
            "u": [tp.phi + 0.01, tp.delta_e_rad + math.radians(0.5)], "artifact": str(artifact)}


def _run_child(tree: Path, numba_cache: str | None, kind: str, setup: str, size: str) -> dict[str, Any]:
    """Run the ``kind`` child in ``tree`` (its root alone on ``PYTHONPATH``, numba's cache in ``numba_cache``
    or numba's default), check that it imported the project from ``tree``; its output."""
    env = {k: v for k, v in os.environ.items() if k not in ("PYTHONPATH", "NUMBA_CACHE_DIR")}
    env.update(ONE_BLAS_THREAD)
    env["PYTHONPATH"] = str(tree)
    if numba_cache is not None:
        env["NUMBA_CACHE_DIR"] = numba_cache
    done = subprocess.run([sys.executable, str(Path(__file__).resolve()), "--child", kind, "--setup", setup,
                           "--size", size], cwd=tree, env=env, capture_output=True, text=True)
    if done.returncode != 0:
        raise RuntimeError(f"{kind} child in {tree} failed: {done.stderr[-3000:]}")
    out: dict[str, Any] = json.loads(done.stdout.splitlines()[-1])
    if Path(out["plant_sim"]) != tree.resolve():
        raise RuntimeError(f"the {kind} child in {tree} imported the project from {out['plant_sim']}")
    return out


def _report(samples: dict[str, dict[str, list[float]]]) -> dict[str, Any]:
    """Per metric: both trees' medians and samples, the ratio of the medians, each round's ratio."""
    out: dict[str, Any] = {}
    for name in (m for ms in CHILDREN.values() for m in ms):
        base, cur = samples["baseline"][name], samples["current"][name]
        if not base:
            continue
        ratio = statistics.median(cur) / statistics.median(base)
        pairs = [c / b for b, c in zip(base, cur, strict=True)]
        out[name] = {"baseline_median": statistics.median(base), "current_median": statistics.median(cur),
                     "ratio": ratio, "round_ratios": pairs, "round_ratio_range": [min(pairs), max(pairs)],
                     "within_5pct_or_faster": ratio >= TOLERANCE,
                     "baseline_samples": base, "current_samples": cur}
    return out


def measure(baseline_tree: Path, baseline_cache: str | None, kinds: list[str], rounds: int, size: str,
            artifact: Path) -> dict[str, Any]:
    """Alternate the trees' children ``rounds`` times per kind; each child's best repeat is a sample."""
    setup = json.dumps(_setup(artifact))
    trees = {"baseline": (baseline_tree, baseline_cache), "current": (REPOSITORY, os.environ.get("NUMBA_CACHE_DIR"))}
    samples: dict[str, dict[str, list[float]]] = {t: {m: [] for ms in CHILDREN.values() for m in ms} for t in trees}
    wall_s: dict[str, dict[str, list[float]]] = {t: {k: [] for k in kinds} for t in trees}
    for r in range(rounds):
        order = ["baseline", "current"] if r % 2 == 0 else ["current", "baseline"]
        for kind in kinds:
            for t in order:
                t0 = time.perf_counter()
                rates = _run_child(*trees[t], kind, setup, size)["rates"]
                wall_s[t][kind].append(time.perf_counter() - t0)
                for name, reps in rates.items():
                    samples[t][name].append(max(reps))
    return {"metrics": _report(samples), "children_wall_s": wall_s}


def main() -> int:
    ap = argument_parser(__doc__)
    ap.add_argument("--baseline", default=DEFAULT_BASELINE,
                    help=f"revision to compare with (default {DEFAULT_BASELINE})")
    ap.add_argument("--baseline-tree", type=Path, help="a tree to compare with as it is (instead of --baseline)")
    ap.add_argument("--rounds", type=int, default=6, help="A/B rounds per metric (default 6)")
    ap.add_argument("--only", default=",".join(CHILDREN), help=f"children to run (default {','.join(CHILDREN)})")
    ap.add_argument("--quick", action="store_true", help="small sizes and 2 rounds (a check that it runs)")
    ap.add_argument("--child", choices=sorted(CHILDREN), help=argparse.SUPPRESS)
    ap.add_argument("--setup", help=argparse.SUPPRESS)
    ap.add_argument("--size", default="full", help=argparse.SUPPRESS)
    args = ap.parse_args()
    if args.child:
        return child(args.child, args.setup, args.size)
    kinds = [k for k in args.only.split(",") if k]
    if unknown := sorted(set(kinds) - set(CHILDREN)):
        ap.error(f"unknown children {unknown} (choose from {', '.join(CHILDREN)})")
    rounds, size = (2, "quick") if args.quick else (args.rounds, "full")
    artifact = (REPOSITORY / args.artifact).resolve()
    modified = _git("status", "--porcelain", "--untracked-files=no").splitlines()
    result: dict[str, Any] = {"benchmark": "one model: plant stepper, batched RK4, campaign kernel, scalar model "
                                           "and linearize, current tree against a baseline, alternating (CPU time)",
                              "machine_at_start": machine(),
                              "current": {"tree": str(REPOSITORY), "head": _git("rev-parse", "HEAD"),
                                          "modified": modified},
                              "rounds": rounds, "size": SIZES[size], "tolerance_ratio": TOLERANCE}
    t0 = time.perf_counter()
    with tempfile.TemporaryDirectory(prefix="bench-one-model-") as tmp:
        if args.baseline_tree is not None:
            tree, cache = args.baseline_tree.resolve(), os.environ.get("NUMBA_CACHE_DIR")
            result["baseline"] = {"tree": str(tree), "head": _git("rev-parse", "HEAD", cwd=tree)}
        else:
            tree, cache = Path(tmp) / "baseline", str(Path(tmp) / "numba-cache")
            _git("worktree", "add", "--detach", str(tree), args.baseline)
            result["baseline"] = {"revision": args.baseline, "commit": _git("rev-parse", "HEAD", cwd=tree)}
        try:
            result.update(measure(tree, cache, kinds, rounds, size, artifact))
        finally:
            if args.baseline_tree is None:
                _git("worktree", "remove", "--force", str(tree))
    result["wall_s"] = time.perf_counter() - t0
    result["machine_at_end"] = machine()
    result["all_within_5pct_or_faster"] = all(m["within_5pct_or_faster"] for m in result["metrics"].values())
    print(json.dumps(result, indent=2))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
