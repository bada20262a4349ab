"""Benchmark of the vehicle model and its RK4 integrator (vehicle-model issue, acceptance item "bench/").

Run as ``.venv/bin/python bench/bench_model.py``; prints one JSON object.

Measures model evaluations and RK4 steps per second on the scalar path (one trajectory,
:class:`plant_sim.model.ScalarModel`) and the batched path (1,000 trajectories,
:func:`plant_sim.model.derivatives_batch`, :class:`plant_sim.compiled.BatchRK4`), each against
baselines in the same run:

* a straightforward per-step implementation: eq. (1) with numpy on one (9,) state and a
  textbook RK4 on it (looped over the trajectories for the batched case);
* ``scipy.integrate.solve_ivp`` (RK45 and DOP853) on the same trajectories and horizon
  (for the batch: one ODE of 9 x 1,000 states), counted as trajectory-steps of 1 ms per second.

Both paths run the one model (:mod:`plant_sim.equations`): the scalar path interpreted, the
batched RK4 numba-compiled, for real batches and for complex ones (complex-step derivatives
through a step, reported beside it), with the first step's time (numba load, compile or cache).

Setup: trim at (9000 ft/s, 87500 ft); input = trim + (0.01 in phi, 0.5 deg elevator), small
disturbances; horizon 1 s at dt = 1 ms (the open-loop unstable vehicle stays near the trim);
the batch scatters the initial states around the trim. Pinned to one CPU, one BLAS thread.
Best of several repeats (the machine is shared; the best run is the one least disturbed).
"""

from __future__ import annotations

import json
import math
import os
import sys
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

from _common import ONE_BLAS_THREAD, machine, pin_one_cpu

os.environ.update(ONE_BLAS_THREAD)  # before numpy is imported
sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

import numpy as np
from scipy.integrate import solve_ivp

from design.trim import trim
from interfaces.arrays import FloatArray
from plant_sim.compiled import BatchRK4
from plant_sim.model import ScalarModel, derivatives_batch
from plant_sim.params import VehicleParams, default_vehicle

TARGET_SCALAR_STEPS_PER_S = 100_000.0
TARGET_BATCH_TRAJ_STEPS_PER_S = 5_000_000.0
DT_S = 1e-3
HORIZON_S = 1.0
N_BATCH = 1000
REPEATS = 7


def best_time(fn: Callable[[], object], repeats: int = REPEATS) -> float:
    """Smallest wall time of ``repeats`` calls of ``fn``."""
    best = math.inf
    for _ in range(repeats):
        t0 = time.perf_counter()
        fn()
        best = min(best, time.perf_counter() - t0)
    return best


def naive_rhs(p: VehicleParams, x: FloatArray, u: FloatArray,
              w: FloatArray) -> FloatArray:
    """Eq. (1) written straight from MODEL.md with numpy on one (9,) state: the baseline."""
    h, v, a, th, q, e1, e1d, e2, e2d = x
    phi, de = u
    qbar = 0.5 * p.rho0_slug_per_ft3 * np.exp(-(h - p.h0_ft) / p.hs_ft) * v**2
    g = p.mu_earth_ft3_per_s2 / (p.r_earth_ft + h) ** 2
    s = p.area_ft2_per_ft
    lift = qbar * s * (p.cl_alpha * a + p.cl_de * de + p.cl_0)
    drag = qbar * s * (p.cd_alpha2 * a**2 + p.cd_alpha * a + p.cd_de2 * de**2 + p.cd_de * de + p.cd_0)
    thrust = (p.b1 * phi + p.b2) * a**3 + (p.b3 * phi + p.b4) * a**2 + (p.b5 * phi + p.b6) * a + (p.b7 * phi + p.b8)
    moment = p.thrust_arm_ft * thrust + qbar * s * p.chord_ft * (p.cm_alpha2 * a**2 + p.cm_alpha * a + p.cm_0
                                                                  + p.cm_de * de)
    gam = th - a
    return np.array([
        v * np.sin(gam) + w[0],
        (thrust * np.cos(a) - drag) / p.mass_slug_per_ft - g * np.sin(gam) + w[1],
        (-thrust * np.sin(a) - lift) / (p.mass_slug_per_ft * v) + q + g * np.cos(gam) / v,
        q,
        moment / p.iyy_slugft2_per_ft,
        e1d,
        -2 * p.zeta1 * p.omega1_rad_per_s * e1d - p.omega1_rad_per_s**2 * e1
        + p.n1_alpha2 * a**2 + p.n1_alpha * a + p.n1_0,
        e2d,
        -2 * p.zeta2 * p.omega2_rad_per_s * e2d - p.omega2_rad_per_s**2 * e2
        + p.n2_alpha2 * a**2 + p.n2_alpha * a + p.n2_de * de + p.n2_0,
    ])


def naive_rk4_step(p: VehicleParams, x: FloatArray, u: FloatArray,
                   w: FloatArray, dt: float) -> FloatArray:
    """Textbook RK4 on :func:`naive_rhs`: the per-step baseline."""
    k1 = naive_rhs(p, x, u, w)
    k2 = naive_rhs(p, x + 0.5 * dt * k1, u, w)
    k3 = naive_rhs(p, x + 0.5 * dt * k2, u, w)
    k4 = naive_rhs(p, x + dt * k3, u, w)
    result: FloatArray = x + dt / 6.0 * (k1 + 2.0 * k2 + 2.0 * k3 + k4)
    return result


def rate(count: float, seconds: float) -> float:
    return count / seconds


def bench_scalar(p: VehicleParams, x0: list[float], phi: float, de: float, w1: float, w2: float) -> dict[str, object]:
    model = ScalarModel(p)
    rhs, step = model.rhs, model.rk4_step
    n_steps = round(HORIZON_S / DT_S)
    n_evals = 20_000

    def evals() -> None:
        for _ in range(n_evals):
            rhs(x0, phi, de, w1, w2)

    def trajectory() -> list[float]:
        x = x0
        for _ in range(n_steps):
            x = step(x, phi, de, w1, w2, DT_S)
        return x

    x0a, ua, wa = np.array(x0), np.array([phi, de]), np.array([w1, w2])
    n_naive_evals, n_naive_steps = 2000, 200

    def naive_evals() -> None:
        for _ in range(n_naive_evals):
            naive_rhs(p, x0a, ua, wa)

    def naive_trajectory() -> None:
        x = x0a
        for _ in range(n_naive_steps):
            x = naive_rk4_step(p, x, ua, wa, DT_S)

    out: dict[str, object] = {
        "rhs_evals_per_s": rate(n_evals, best_time(evals)),
        "rk4_steps_per_s": rate(n_steps, best_time(trajectory)),
    }
    naive = {
        "rhs_evals_per_s": rate(n_naive_evals, best_time(naive_evals, 3)),
        "rk4_steps_per_s": rate(n_naive_steps, best_time(naive_trajectory, 3)),
    }
    baselines: dict[str, object] = {"naive_numpy_rk4": naive}
    final = np.array(trajectory())
    for method in ("RK45", "DOP853"):
        def ivp(method: str = method) -> Any:  # scipy's OdeResult (untyped)
            return solve_ivp(lambda _t, x: rhs(x, phi, de, w1, w2), (0.0, HORIZON_S), x0, method=method,
                             rtol=1e-9, atol=1e-12)
        sol = solve_ivp(lambda _t, x: rhs(x, phi, de, w1, w2), (0.0, HORIZON_S), x0, method=method,
                        rtol=1e-9, atol=1e-12)
        wall = best_time(ivp, 3)
        baselines[f"solve_ivp_{method}"] = {
            "rtol": 1e-9, "atol": 1e-12, "nfev": int(sol.nfev), "wall_s": wall,
            "equivalent_rk4_steps_per_s": rate(n_steps, wall),
            "max_abs_diff_from_rk4_at_end": float(np.max(np.abs(sol.y[:, -1] - final))),
        }
    out["baselines"] = baselines
    rk4 = float(out["rk4_steps_per_s"])  # type: ignore[arg-type]
    out["speedup_rk4_vs_naive"] = rk4 / naive["rk4_steps_per_s"]
    for method in ("RK45", "DOP853"):
        b = baselines[f"solve_ivp_{method}"]
        out[f"speedup_rk4_vs_solve_ivp_{method}"] = rk4 / b["equivalent_rk4_steps_per_s"]  # type: ignore[index]
    return out


def bench_batch(p: VehicleParams, x0: FloatArray, u: FloatArray,
                w: FloatArray) -> dict[str, object]:
    n = x0.shape[1]
    stepper = BatchRK4(p)
    n_steps = round(HORIZON_S / DT_S)
    n_evals = 200

    def evals() -> None:
        for _ in range(n_evals):
            derivatives_batch(p, x0, u, w)

    def trajectory() -> FloatArray:
        x = x0
        for _ in range(n_steps):
            x = stepper.step(x, u, DT_S, w)
        return x

    t0 = time.perf_counter()
    stepper.step(x0, u, DT_S, w)
    first_step_s = time.perf_counter() - t0
    final = trajectory()

    x0_complex = x0 + 1e-30j * np.ones_like(x0)

    def complex_trajectory() -> None:
        # a complex batch (complex-step derivatives through the steps), the same compiled model in complex128
        x = x0_complex
        for _ in range(n_steps):
            x = stepper.step(x, u, DT_S, w)

    out: dict[str, object] = {
        "n_trajectories": n,
        "trajectory_evals_per_s": rate(n_evals * n, best_time(evals)),
        "trajectory_steps_per_s": rate(n_steps * n, best_time(trajectory)),
        "complex_trajectory_steps_per_s": rate(n_steps * n, best_time(complex_trajectory, 3)),
        "first_step_s_including_numba_load": first_step_s,
        "final_state_finite": bool(np.all(np.isfinite(final))),
    }
    # per-step baseline: the naive numpy RK4 looped over trajectories (a subset, rates per trajectory-step)
    n_sub, n_sub_steps = 20, 20

    def naive_loop() -> None:
        for j in range(n_sub):
            x = x0[:, j]
            for _ in range(n_sub_steps):
                x = naive_rk4_step(p, x, u[:, j], w[:, j], DT_S)

    naive_rate = rate(n_sub * n_sub_steps, best_time(naive_loop, 3))
    baselines: dict[str, object] = {"naive_numpy_rk4_looped": {"trajectory_steps_per_s": naive_rate}}
    flat_shape = x0.shape

    def batch_rhs(_t: float, y: FloatArray) -> FloatArray:
        return np.asarray(derivatives_batch(p, y.reshape(flat_shape), u, w), dtype=np.float64).ravel()

    for method in ("RK45", "DOP853"):
        def ivp(method: str = method) -> Any:  # scipy's OdeResult (untyped)
            return solve_ivp(batch_rhs, (0.0, HORIZON_S), x0.ravel(), method=method, rtol=1e-9, atol=1e-12)
        t0 = time.perf_counter()
        sol = ivp()
        wall = time.perf_counter() - t0
        baselines[f"solve_ivp_{method}"] = {
            "rtol": 1e-9, "atol": 1e-12, "nfev": int(sol.nfev), "wall_s": wall,
            "equivalent_trajectory_steps_per_s": rate(n_steps * n, wall),
            "max_abs_diff_from_rk4_at_end": float(np.max(np.abs(sol.y[:, -1].reshape(flat_shape) - final))),
        }
    out["baselines"] = baselines
    traj = float(out["trajectory_steps_per_s"])  # type: ignore[arg-type]
    out["speedup_vs_naive_looped"] = traj / naive_rate
    for method in ("RK45", "DOP853"):
        b = baselines[f"solve_ivp_{method}"]
        out[f"speedup_vs_solve_ivp_{method}"] = traj / b["equivalent_trajectory_steps_per_s"]  # type: ignore[index]
    return out


def main() -> int:
    cpu = pin_one_cpu()
    p = default_vehicle()
    tp = trim(p, 9000.0, 87500.0)
    phi, de = tp.phi + 0.01, tp.delta_e_rad + math.radians(0.5)
    w1, w2 = 0.05, 0.02
    x0 = tp.state.tolist()
    rng = np.random.default_rng(2019)
    spread = np.array([50.0, 20.0, 2e-3, 2e-3, 1e-3, 1e-2, 1e-2, 1e-2, 1e-2])[:, None]
    xb = tp.state[:, None] + spread * rng.uniform(-1.0, 1.0, (9, N_BATCH))
    ub = np.repeat(np.array([[phi], [de]]), N_BATCH, axis=1)
    wb = np.repeat(np.array([[w1], [w2]]), N_BATCH, axis=1)

    scalar = bench_scalar(p, x0, phi, de, w1, w2)
    batch = bench_batch(p, xb, ub, wb)
    s_rate = float(scalar["rk4_steps_per_s"])  # type: ignore[arg-type]
    b_rate = float(batch["trajectory_steps_per_s"])  # type: ignore[arg-type]
    result = {
        "benchmark": "plant_sim.model: eq. (1) evaluations and fixed-step RK4",
        "machine": {
            **machine(), "pinned_cpu": cpu, "blas_threads": 1,
            "OPENBLAS_CORETYPE": os.environ.get("OPENBLAS_CORETYPE"), "numpy": np.__version__,
        },
        "setup": {
            "trim": {"velocity_ftps": 9000.0, "altitude_ft": 87500.0},
            "input": {"phi": phi, "delta_e_rad": de}, "disturbance": {"w1_ftps": w1, "w2_ftps2": w2},
            "dt_s": DT_S, "horizon_s": HORIZON_S, "repeats_best_of": REPEATS,
        },
        "scalar": scalar,
        "batched": batch,
        "targets": {
            "scalar_rk4_steps_per_s": {"target": TARGET_SCALAR_STEPS_PER_S, "measured": s_rate,
                                       "met": s_rate >= TARGET_SCALAR_STEPS_PER_S},
            "batched_trajectory_steps_per_s": {"target": TARGET_BATCH_TRAJ_STEPS_PER_S, "measured": b_rate,
                                               "met": b_rate >= TARGET_BATCH_TRAJ_STEPS_PER_S},
        },
    }
    print(json.dumps(result, indent=2))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
