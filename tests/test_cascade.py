"""The cascade reduction: rigid-only LMIs plus the closed-form lift of the flexible block (design/cascade.py)."""

from __future__ import annotations

import dataclasses
from pathlib import Path

import numpy as np

from design.cascade import lift_flexible, plan_cascade, rigid_data
from design.certificate import check_certificate
from design.lmi import solve_lmi
from design.lmi_problem import GainBound, LMIData, PoleRegion, SolverOptions
from design.lpv import LPVModel
from design.synthesis import default_settings, synthesize
from interfaces.artifact import load_artifact
from interfaces.partitions import PartitionSet
from plant_sim.params import VehicleParams

RIGID = (0, 1)
FLEX = (2, 3)
REGION = PoleRegion(max_real_part=-0.1)


def _cascade_data(n_modes: int = 2, mu: float = 1.5) -> LMIData:
    """Two modes x two vertices: an unstable rigid pair driving a damped oscillator that feeds nothing back."""
    a = np.zeros((n_modes, 2, 4, 4))
    for i in range(n_modes):
        for k in range(2):
            a[i, k, :2, :2] = [[0.3 + 0.1 * k, 1.0], [-0.5 * i, -0.4 - 0.2 * k]]   # rigid, unstable
            a[i, k, 2:, 2:] = [[0.0, 1.0], [-25.0, -1.5]]                         # omega 5, zeta 0.15
            a[i, k, 3, 0] = 2.0 + k                                               # driven by the rigid state
    b = np.array([[0.0], [1.0], [0.0], [0.0]])
    b1 = np.array([[0.5], [1.0], [0.0], [0.0]])
    c = np.array([[1.0, 0.0, 0.0, 0.0]])
    return LMIData(a=a, b=b, b1=b1, c=c, alpha=(0.05,) * n_modes, mu=(mu,) * n_modes, common_x=n_modes == 1)


def test_lift_certifies_the_full_problem_and_its_t_is_the_smallest() -> None:
    full = _cascade_data()
    plan = plan_cascade(full, REGION, RIGID, FLEX)
    assert plan is not None and np.all(np.linalg.eigvalsh(plan.p) > 0)
    eps = 1e-4
    rigid = rigid_data(full, RIGID)
    opts = SolverOptions(margin=1.1 * eps)
    best = solve_lmi(rigid, objective="gamma", pole_region=REGION, options=opts, gain_bound=GainBound(kappa_cap=100.0))
    sol = solve_lmi(rigid, objective="kappa", g_fixed=(1.2 * best.gamma0) ** 2, pole_region=REGION, options=opts,
                    gain_bound=GainBound())
    x, w, t = lift_flexible(full, plan, sol.x, sol.w, sol.g, region=REGION, margin=eps,
                            x_floor_flex=np.zeros((2, 2)), safety=2.0)
    report = check_certificate(full, x, w, sol.g, pole_region=REGION)
    assert report.passed, report.failures
    assert report.min_margin < -eps
    assert np.all(w[:, :, :, list(FLEX)] == 0.0) and np.all(x[:, :2, 2:] == 0.0)
    # half the smallest t: some block of the full problem is above -eps (the closed form is not loose)
    x_half, w_half, _ = lift_flexible(full, plan, sol.x, sol.w, sol.g, region=REGION, margin=eps,
                                      x_floor_flex=np.zeros((2, 2)), safety=0.5)
    assert check_certificate(full, x_half, w_half, sol.g, pole_region=REGION).min_margin > -eps
    assert t > 0


def test_the_lift_is_refused_where_it_does_not_apply() -> None:
    assert plan_cascade(_cascade_data(mu=1.0), REGION, RIGID, FLEX) is None          # X_j <= X_i - eps needs mu > 1
    assert plan_cascade(_cascade_data(), PoleRegion(max_real_part=-2.0), RIGID, FLEX) is None  # modes too slow
    disk = PoleRegion(max_real_part=-0.1, disk_radius=100.0, disk_center=0.0)
    assert plan_cascade(_cascade_data(), disk, RIGID, FLEX) is None


def test_default_designs_use_the_lift(gains_artifacts: dict[str, Path]) -> None:
    for method, path in gains_artifacts.items():
        settings = load_artifact(path).diagnostics.settings
        assert settings["cascade_reduction"] == "rigid_lift", method
        assert settings["flex_lift_t"] > 1.0


def test_without_the_lift_the_block_diagonal_problem_is_solved(
    vehicle: VehicleParams, lpv_model: LPVModel, partitions: PartitionSet,
) -> None:
    # a disk region switches the lift off: the 15-state problem with K = 0 on the flexible states
    s = default_settings("lpv", 1, formulation="paper")
    s = dataclasses.replace(s, pole_region=PoleRegion(max_real_part=-0.1, disk_radius=200.0, disk_center=0.0))
    res = synthesize(vehicle=vehicle, partitions=partitions, settings=s, lpv=lpv_model)
    assert res.artifact.diagnostics.settings["cascade_reduction"] == "block_diagonal"
    assert res.report.passed and res.report.min_margin < 0
    assert res.report.max_pole_modulus <= 200.0
