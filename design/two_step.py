"""The two-step formulations (``"region"``, ``"paper"``): the LMI data and the two solves of Theorem 1 / Corollary 1.

Steps 2 to 5 of :mod:`design.synthesis`: the vertex data of eq. (15)/(17) in solver coordinates
(with the region budget's weighted output, control effort, cost points, certified box and input
bound, docs/synthesis.md section 9), step 1 (minimise gamma0 under the gain cap), step 2 (gamma0
fixed at ``gamma0_factor`` x the optimum; minimise kappa or the guaranteed cost), the cascade
reduction of the flexible states (:mod:`design.cascade`) and the numpy certificate check
(:mod:`design.certificate`).
"""

from __future__ import annotations

import dataclasses
import math
from typing import Any

import numpy as np

from design.augment import AugmentedPolytope
from design.cascade import lift_flexible, plan_cascade, rigid_data
from design.certificate import CertificateReport, check_certificate
from design.dwell import q_bar
from design.lmi import solve_lmi
from design.lmi_problem import FixedStates, GainBound, LMIData, LMIInfeasible, LMISolution
from design.problem import FLEX, RIGID, SOLVER_BALANCE, STATE_SCALE, Progress, is_cascade, paper_vertex_data
from design.settings import DesignSettings
from interfaces.arrays import FloatArray
from interfaces.artifact import IDX_XU


def growth_level(s: DesignSettings) -> float:
    """1 / (the largest growth of V across switches): mu_max^Qbar under (M)PDT (Lemma 2), 1 for one X.

    Under (M)PDT a trajectory starting in {V_sigma(0) <= 1 / mu_max^Qbar} stays in
    {V_sigma(t) <= 1} (docs/synthesis.md, the certified region).
    """
    if s.method in ("arbitrary", "lpv"):
        return 1.0
    return math.exp(-q_bar(s.q_max) * math.log(max(s.mu)))


def two_step_data(augs: list[AugmentedPolytope], scale: FloatArray, s: DesignSettings,
                   headroom: FloatArray | None = None) -> LMIData:
    """The vertex LMI data of eq. (15)/(17) in solver coordinates, with the region budget's terms when it has one.

    The budget weights z's altitude and velocity rows and adds the control effort (z = C x + D v),
    the cost points, and with ``headroom`` (each mode's input headroom) the certified box and the
    input bound (docs/synthesis.md section 9).
    """
    data = paper_vertex_data(augs, scale, s.alpha, s.mu, s.method == "arbitrary" or len(augs) == 1)
    c = data.c
    ti = 1.0 / scale
    r = s.region
    if r is None:
        return data
    n, m = c.shape[1], augs[0].b.shape[1]
    effort = np.diag([r.effort_phi, r.effort_delta_e_per_rad])
    c_w = np.diag([r.weight_altitude_per_ft, r.weight_velocity_per_ftps]) @ c
    data = dataclasses.replace(data, c=np.vstack([c_w, np.zeros((m, n))]),
                               d=np.vstack([np.zeros((c.shape[0], m)), effort]))
    pts = r.cost_point_set(n)
    if pts.shape[0] > 0:
        data = dataclasses.replace(data, cost_points=pts * ti[None, :])
    box = r.box_vertices(n)
    if box.shape[0] == 0 or headroom is None:
        return data
    input_rows = np.zeros((m, n))
    for j in range(m):
        input_rows[j, IDX_XU + 2 * j] = scale[IDX_XU + 2 * j]              # u_j = f_j (filter output)
    return dataclasses.replace(
        data, box=box * ti[None, :], box_level=(growth_level(s),) * len(augs),
        input_rows=input_rows, input_bound=np.array(headroom) * np.array(
            [r.headroom_fraction, r.headroom_fraction * r.elevator_share])[None, :],
    )


RIGID_MARGIN_FACTOR = 1.1
"""The rigid-only problem of the cascade reduction is solved with margins this factor above the
certificate's, so that the lifted 15-state blocks keep ``eps`` (:func:`design.cascade.lift_flexible`)."""


def solve_two_step(
    full: LMIData, s: DesignSettings, say: Progress,
) -> tuple[LMISolution, LMISolution, FloatArray, FloatArray, CertificateReport, dict[str, Any]]:
    """Steps 1 and 2 and the certificate check; also what the cascade reduction did (for the diagnostics)."""
    region = s.pole_region
    cascade = s.structured and is_cascade(full)
    plan = plan_cascade(full, region, RIGID, FLEX) if cascade else None
    # the cascade reduction when its closed-form lift applies; else K = 0 on the flexible states
    # with a block-diagonal X on the 15-state problem (a non-default pole region, mu = 1, ...)
    fixed = FixedStates(RIGID) if cascade and plan is None else None
    data = rigid_data(full, RIGID) if plan is not None else full
    # the unstructured variants use Clarabel's own defaults (qdldl, tolerances 1e-8, refinement)
    opts = s.solver if s.structured else dataclasses.replace(
        s.solver, tol_gap=1e-8, tol_feas=1e-8, iterative_refinement=True, direct_solve_method=None)
    if plan is not None:
        opts = dataclasses.replace(opts, margin=RIGID_MARGIN_FACTOR * opts.margin)
    # the same bound in either coordinates: X_solver >= x_min I, i.e. X_phys >= x_min T T^T
    floor_diag = s.x_min / np.array(SOLVER_BALANCE) ** 2 if s.scaled else s.x_min * np.array(STATE_SCALE) ** 2
    kept = list(RIGID) if plan is not None else list(range(full.a.shape[-1]))
    floor = GainBound(x_floor_diag=tuple(floor_diag[kept]))
    say(f"step 1: minimise gamma0 with K X K^T <= {s.kappa_cap:g} I "
        f"({data.n_modes} mode(s) x {data.n_vertices} vertices, {data.a.shape[-1]} states)")
    # step 1 only supplies the number gamma0_opt (its matrices are discarded): a looser gap suffices
    opts1 = dataclasses.replace(opts, tol_gap=1e-4) if s.structured else opts
    step1 = solve_lmi(data, objective="gamma", pole_region=region, structured=s.structured, options=opts1,
                      gain_bound=dataclasses.replace(floor, kappa_cap=s.kappa_cap), fixed=fixed)
    g2 = (s.gamma0_factor * step1.gamma0) ** 2
    say(f"  gamma0 optimum {step1.gamma0:.6g} ({step1.status}, {step1.solve_time_s:.2f} s); "
        f"step 2: gamma0 = {math.sqrt(g2):.6g}, minimise " +
        ("the guaranteed cost over the cost box" if s.step2_objective == "cost" else "kappa"))
    if s.step2_objective == "cost":
        try:
            step2 = solve_lmi(data, objective="cost", g_fixed=g2, pole_region=region, gain_bound=floor,
                              structured=s.structured, options=opts, fixed=fixed)
        except LMIInfeasible as exc:
            # a numerical stop of the fast settings (faer, no refinement): once more with Clarabel's
            # defaults (qdldl, iterative refinement), which are slower but more robust
            refined = dataclasses.replace(opts, iterative_refinement=True, direct_solve_method=None)
            say(f"  step 2 stopped ({exc}); again with iterative refinement")
            step2 = solve_lmi(data, objective="cost", g_fixed=g2, pole_region=region, gain_bound=floor,
                              structured=s.structured, options=refined, fixed=fixed)
        say(f"  guaranteed cost over the box {step2.cost:.4g} ({step2.status}, {step2.solve_time_s:.2f} s); "
            "checking the certificate")
    else:
        weights = None if s.region is None else (1.0, s.region.elevator_gain_weight)
        step2 = solve_lmi(data, objective="kappa", g_fixed=g2, pole_region=region,
                          gain_bound=dataclasses.replace(floor, channel_weights=weights), structured=s.structured,
                          options=opts, fixed=fixed)
        say(f"  kappa {step2.kappa:.4g} ({step2.status}, {step2.solve_time_s:.2f} s); checking the certificate")
    x, w = step2.x, step2.w
    how: dict[str, Any] = {"cascade_reduction": "rigid_lift" if plan is not None else
                           "block_diagonal" if fixed is not None else "none"}
    if plan is not None:
        x, w, t = lift_flexible(full, plan, x, w, g2, region=region, margin=s.solver.margin,
                                x_floor_flex=np.diag(floor_diag[list(FLEX)]))
        how["flex_lift_t"] = t
        say(f"  flexible block lifted: X_f = {t:.3g} P")
    report = check_certificate(full, x, w, g2, pole_region=region, interior_samples=s.interior_samples,
                               region_sigma=step2.sigma)
    return step1, step2, x, w, report, how
