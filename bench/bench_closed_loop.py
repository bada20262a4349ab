"""Benchmark of the closed loop (plant, law and supervisor) in one process (offline-simulation issue).

Run as ``.venv/bin/python bench/bench_closed_loop.py [--artifact PATH] [--n-batch N]``; prints one
JSON object.

* **One trajectory**: the loop of ``hsv sim`` (:class:`plant_sim.stepper.PlantStepper` with the
  scalar RK4, :class:`flight_controller.controller.SwitchedLPVController` every 10th plant step,
  the paper's disturbances) on the first seconds of the ``paper`` scenario, in plant steps per
  second. Baseline in the same run: a straightforward loop -- numpy RK4 on one (9,) state with
  :func:`plant_sim.model.derivatives_batch`, and the law written directly from the artifact's
  accessors (``GainsArtifact.gain_at``, ``trim_at``) with ``scipy.linalg.expm`` for the filter.
* **Batched Monte Carlo**: N dispersed initial conditions (V +- 5 ft/s, H +- 5 ft, alpha
  +- 0.01 deg, Q +- 0.01 deg/s around the trim; the reference stays at the nominal trim; the
  dispersion was sized for the earlier paper-formulation gains, which departed from 20 ft or
  0.05 deg, and is kept so that the throughput stays comparable between runs), flown together with
  :class:`plant_sim.compiled.BatchRK4` and
  :class:`hsv.batch_controller.BatchSwitchedLPVController`, regulating about the nominal
  trim (no reference steps), in trajectory-steps per second.
  Baseline: the one-trajectory loop above run for each trajectory in turn.

* **Parts of one control step** (``parts``): ``PlantStepper.advance`` over one control period
  (10 RK4 steps at 1 ms with the paper's disturbances) on the compiled path (the default, as in
  ``hsv sim`` and the plant process) and, as its baseline in the same run, on the pure-Python
  scalar path (``compiled=False``; both final states must be equal to the bit), and one
  ``SwitchedLPVController.step`` while the prefilter moves the reference (trim re-evaluated
  every step).

Targets: >= 50,000 plant steps/s for one trajectory; >= 2,000,000 trajectory-steps/s batched.
One CPU, one BLAS thread; best of several repeats (the machine is shared).
"""

from __future__ import annotations

import json
import math
import os
import platform
import sys
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

from _common import ONE_BLAS_THREAD, argument_parser, pin_one_cpu

os.environ.update(ONE_BLAS_THREAD)  # before numpy is imported
sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

import numpy as np

from flight_controller.controller import SwitchedLPVController
from hsv.batch_controller import BatchSwitchedLPVController
from hsv.scenario import initial_state, load_scenario
from interfaces.artifact import GainsArtifact, load_artifact
from plant_sim.compiled import BatchRK4
from plant_sim.model import derivatives_batch
from plant_sim.params import VehicleParams, default_vehicle
from plant_sim.stepper import PlantStepper, paper_disturbance

TARGET_SINGLE_PLANT_STEPS_PER_S = 50_000.0
TARGET_BATCH_TRAJ_STEPS_PER_S = 2_000_000.0
DT_S = 1e-3
PERIOD_S = 1e-2
RATIO = 10


def fast_single(params: VehicleParams, art: GainsArtifact, x0: list[float],
                horizon_s: float) -> tuple[float, list[float]]:
    """The ``hsv sim`` loop; returns (wall seconds, final state)."""
    sc = load_scenario("paper")
    stepper = PlantStepper(params, dt_s=DT_S, x0=x0, disturbance=paper_disturbance)
    ctrl = SwitchedLPVController(art)
    ctrl.reset(0.0, x0)
    refs = list(sc.references)
    ri = 0
    x = x0
    n = round(horizon_s / PERIOD_S)
    t0 = time.perf_counter()
    for k in range(n):
        t = k * PERIOD_S
        while ri < len(refs) and refs[ri].t_s <= t + 1e-9:
            ctrl.set_reference(refs[ri].altitude_ft, refs[ri].velocity_ftps)
            ri += 1
        o = ctrl.step(t, x)
        x = stepper.advance(o.phi, o.delta_e_rad, RATIO)
    return time.perf_counter() - t0, x


def naive_single(params: VehicleParams, art: GainsArtifact, x0: list[float],
                 horizon_s: float) -> tuple[float, list[float]]:
    """Straightforward loop: numpy RK4 on (9,), law from the artifact accessors, scipy expm filter."""
    from scipy.linalg import expm

    sc = load_scenario("paper")
    f = art.actuator_filter
    m = np.zeros((6, 6))
    m[:4, :4], m[:4, 4:] = f.a_u, f.b_u
    e = expm(m * PERIOD_S)
    a_d, b_d = e[:4, :4], e[:4, 4:]
    x = np.array(x0, dtype=float)
    x_e = np.zeros(2)
    x_u = np.zeros(4)
    ref_h, ref_v = x[0], x[1]
    target_h, target_v = ref_h, ref_v
    rate_v, rate_h = 10.0, 40.0
    lim = art.input_limits
    refs = list(sc.references)
    ri = 0
    mode = art.partitions.mode_of(x[1], x[0]) or 0
    n = round(horizon_s / PERIOD_S)

    def rhs(xx: np.ndarray, uu: np.ndarray, w: np.ndarray) -> np.ndarray:
        return np.asarray(derivatives_batch(params, xx[:, None], uu[:, None], w[:, None])[:, 0])

    t0 = time.perf_counter()
    for k in range(n):
        t = k * PERIOD_S
        while ri < len(refs) and refs[ri].t_s <= t + 1e-9:
            target_h, target_v = refs[ri].altitude_ft, refs[ri].velocity_ftps
            ri += 1
        if not art.partitions.partitions[mode].domain.contains(x[1], x[0]):
            mode = art.partitions.mode_of(x[1], x[0]) or mode
        x_eq, u_eq = art.trim_at(ref_v, ref_h)
        k_rho = art.gain_at(mode, x[1], x[0])
        x_cl = np.concatenate([x - x_eq, x_e, x_u])
        v = k_rho @ x_cl
        u = np.clip(u_eq + f.c_u @ x_u, [lim.phi_min, lim.delta_e_min_rad], [lim.phi_max, lim.delta_e_max_rad])
        x_e = x_e + PERIOD_S * np.array([x[0] - ref_h, x[1] - ref_v])
        x_u = a_d @ x_u + b_d @ v
        ref_v += float(np.clip(target_v - ref_v, -rate_v * PERIOD_S, rate_v * PERIOD_S))
        ref_h += float(np.clip(target_h - ref_h, -rate_h * PERIOD_S, rate_h * PERIOD_S))
        for i in range(RATIO):
            w = np.array(paper_disturbance((k * RATIO + i) * DT_S))
            k1 = rhs(x, u, w)
            k2 = rhs(x + 0.5 * DT_S * k1, u, w)
            k3 = rhs(x + 0.5 * DT_S * k2, u, w)
            k4 = rhs(x + DT_S * k3, u, w)
            x = x + DT_S / 6.0 * (k1 + 2 * k2 + 2 * k3 + k4)
    return time.perf_counter() - t0, x.tolist()


def dispersed(x0: list[float], n: int, seed: int = 7) -> np.ndarray:
    """N initial states scattered around the trim (state-major, (9, N))."""
    rng = np.random.default_rng(seed)
    x = np.repeat(np.array(x0)[:, None], n, axis=1)
    x[0] += rng.uniform(-5.0, 5.0, n)
    x[1] += rng.uniform(-5.0, 5.0, n)
    x[2] += np.radians(rng.uniform(-0.01, 0.01, n))
    x[4] += np.radians(rng.uniform(-0.01, 0.01, n))
    return x


def batch_run(params: VehicleParams, art: GainsArtifact, x0: np.ndarray,
              horizon_s: float) -> tuple[float, tuple[np.ndarray, tuple[float, float]]]:
    """N trajectories with BatchRK4 and the batched law.

    Returns (wall seconds, (final states (9, N), final prefiltered reference (H_r, V_r))).
    """
    sc = load_scenario("paper")
    n = x0.shape[1]
    ctrl = BatchSwitchedLPVController(art, n)
    ctrl.reset(0.0, x0, sc.initial_altitude_ft, sc.initial_velocity_ftps)
    rk = BatchRK4(params)
    x = x0.copy()
    w = np.zeros((2, n))
    steps = round(horizon_s / PERIOD_S)
    t0 = time.perf_counter()
    for k in range(steps):
        u = ctrl.step(k * PERIOD_S, x)
        for i in range(RATIO):
            w[0], w[1] = paper_disturbance((k * RATIO + i) * DT_S)
            x = rk.step(x, u, DT_S, w)
    return time.perf_counter() - t0, (x, ctrl.reference)


def sequential_run(params: VehicleParams, art: GainsArtifact, x0: np.ndarray, horizon_s: float) -> float:
    """Baseline for the batch: the one-trajectory loop for each column in turn (wall seconds)."""
    sc = load_scenario("paper")
    t0 = time.perf_counter()
    for j in range(x0.shape[1]):
        xs = x0[:, j].tolist()
        stepper = PlantStepper(params, dt_s=DT_S, x0=xs, disturbance=paper_disturbance)
        ctrl = SwitchedLPVController(art)
        ctrl.reset(0.0, xs, reference=(sc.initial_altitude_ft, sc.initial_velocity_ftps))
        x = xs
        for k in range(round(horizon_s / PERIOD_S)):
            o = ctrl.step(k * PERIOD_S, x)
            x = stepper.advance(o.phi, o.delta_e_rad, RATIO)
    return time.perf_counter() - t0


def step_parts(params: VehicleParams, art: GainsArtifact, x0: list[float], n: int,
               repeats: int) -> dict[str, Any]:
    """Microseconds per call of the two parts of a control step (best of ``repeats`` runs of ``n`` calls)."""
    finals = []
    timing: dict[str, float] = {}
    for name, compiled in (("plant_advance_us", True), ("plant_advance_python_us", False)):
        stepper = PlantStepper(params, dt_s=DT_S, x0=x0, disturbance=paper_disturbance, compiled=compiled)

        def advance(st: PlantStepper = stepper) -> tuple[float, None]:
            t0 = time.perf_counter()
            for _ in range(n):
                st.advance(0.29, 0.2, RATIO)
            return time.perf_counter() - t0, None

        timing[name] = best(advance, repeats) / n * 1e6
        finals.append(stepper.x)
    ctrl = SwitchedLPVController(art)
    ctrl.reset(0.0, x0)
    ctrl.set_reference(x0[0] + 500.0, x0[1] + 100.0)

    def control() -> tuple[float, None]:
        t0 = time.perf_counter()
        for k in range(n):
            ctrl.step(k * PERIOD_S, x0)
        return time.perf_counter() - t0, None

    timing["controller_step_us"] = best(control, repeats) / n * 1e6
    return {**timing, "plant_speedup": timing["plant_advance_python_us"] / timing["plant_advance_us"],
            "plant_paths_equal_to_the_bit": finals[0] == finals[1], "calls_per_measurement": n}


def best(fn: Callable[[], tuple[float, Any]], repeats: int) -> float:
    """Smallest wall time over ``repeats`` calls of ``fn`` (which returns (wall seconds, result))."""
    return min(float(fn()[0]) for _ in range(repeats))


def main() -> int:
    ap = argument_parser(__doc__)
    ap.add_argument("--n-batch", type=int, default=1000, help="Monte Carlo trajectories (>= 100)")
    ap.add_argument("--horizon", type=float, default=10.0, help="simulated seconds per measurement")
    ap.add_argument("--repeats", type=int, default=3)
    args = ap.parse_args()
    cpu = pin_one_cpu()
    params = default_vehicle()
    art = load_artifact(args.artifact, expected_vehicle_sha256=params.sha256())
    x0 = initial_state(load_scenario("paper"), params)
    horizon = args.horizon
    plant_steps = round(horizon / DT_S)

    parts = step_parts(params, art, x0, 2000, args.repeats)
    fast_s = best(lambda: fast_single(params, art, x0, horizon), args.repeats)
    naive_h = min(horizon, 2.0)
    naive_s = best(lambda: naive_single(params, art, x0, naive_h), 1)
    _, xf_fast = fast_single(params, art, x0, naive_h)
    _, xf_naive = naive_single(params, art, x0, naive_h)

    xb = dispersed(x0, args.n_batch)
    batch_s = best(lambda: batch_run(params, art, xb, horizon), args.repeats)
    _, (xb_final, (h_ref, v_ref)) = batch_run(params, art, xb, horizon)
    n_seq = min(10, args.n_batch)
    seq_h = min(horizon, 2.0)
    seq_s = best(lambda: (sequential_run(params, art, xb[:, :n_seq], seq_h), None), 1)
    # agreement: the batched loop against the scalar loop on the first trajectory (same law, same steps)
    _, (xb_short, _) = batch_run(params, art, xb[:, :1].copy(), 1.0)
    st = PlantStepper(params, dt_s=DT_S, x0=xb[:, 0].tolist(), disturbance=paper_disturbance)
    ctrl = SwitchedLPVController(art)
    sc = load_scenario("paper")
    ctrl.reset(0.0, xb[:, 0].tolist(), reference=(sc.initial_altitude_ft, sc.initial_velocity_ftps))
    xs = xb[:, 0].tolist()
    for k in range(100):
        o = ctrl.step(k * PERIOD_S, xs)
        xs = st.advance(o.phi, o.delta_e_rad, RATIO)
    agree = float(np.max(np.abs(np.array(xs) - xb_short[:, 0]) / np.maximum(1.0, np.abs(xb_short[:, 0]))))

    single = plant_steps / fast_s
    single_naive = round(naive_h / DT_S) / naive_s
    batch = plant_steps * args.n_batch / batch_s
    seq = round(seq_h / DT_S) * n_seq / seq_s
    out = {
        "benchmark": "closed_loop",
        "artifact": args.artifact,
        "method": art.method,
        "python": platform.python_version(),
        "numpy": np.__version__,
        "cpu_pinned": cpu,
        "plant_dt_s": DT_S,
        "control_period_s": PERIOD_S,
        "single": {
            "horizon_s": horizon,
            "plant_steps_per_s": single,
            "baseline_plant_steps_per_s": single_naive,
            "speedup": single / single_naive,
            "target_plant_steps_per_s": TARGET_SINGLE_PLANT_STEPS_PER_S,
            "meets_target": single >= TARGET_SINGLE_PLANT_STEPS_PER_S,
            "final_state_rel_diff_vs_baseline": float(np.max(np.abs(np.array(xf_fast) - np.array(xf_naive))
                                                             / np.maximum(1.0, np.abs(np.array(xf_naive))))),
            "baseline": "numpy RK4 on one (9,) state + law from GainsArtifact.gain_at/trim_at, scipy expm filter",
        },
        "parts": parts,
        "batch": {
            "n_trajectories": args.n_batch,
            "horizon_s": horizon,
            "trajectory_steps_per_s": batch,
            "baseline_trajectory_steps_per_s": seq,
            "speedup": batch / seq,
            "target_trajectory_steps_per_s": TARGET_BATCH_TRAJ_STEPS_PER_S,
            "meets_target": batch >= TARGET_BATCH_TRAJ_STEPS_PER_S,
            "all_finite": bool(np.all(np.isfinite(xb_final))),
            "fraction_regulated_within_1ftps_10ft": float(np.mean((np.abs(xb_final[1] - v_ref) < 1.0)
                                                                  & (np.abs(xb_final[0] - h_ref) < 10.0))),
            "final_velocity_spread_ftps": [float(np.min(xb_final[1])), float(np.max(xb_final[1]))],
            "batch_vs_scalar_rel_diff_1s": agree,
            "baseline": f"the one-trajectory loop run for {n_seq} trajectories in turn over {seq_h:g} s",
        },
    }
    print(json.dumps(out, indent=1))
    return 0 if math.isfinite(batch) else 1


if __name__ == "__main__":
    sys.exit(main())
