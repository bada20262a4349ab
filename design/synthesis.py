"""Certified switched-LPV gains under PDT / MPDT switching, and the paper's baselines.

Entry point :func:`synthesize` (keyword-only); :func:`design.synthesis_pool.synthesize_methods` runs
several designs in a pool. The default formulation (``"sector"``) is :mod:`design.sector_design`; the
two-step formulations (``"region"``, ``"paper"``, their LMI data and solves in :mod:`design.two_step`),
for every method:

1. Augment every vertex of every partition polytope (:mod:`design.augment`); for
   ``"lpv"`` one polytope covers the whole envelope.
2. Change state coordinates for the solver, x_phys = T x_solver with T diagonal
   (:data:`STATE_SCALE`), keeping d and z in physical units so that gamma0 keeps its
   meaning. The gain bound K X K^T <= kappa I is invariant under the change; the bound
   X >= x_min I is stated in solver coordinates.
3. Exploit the cascade structure of the default model (``structured=True``): the
   flexible states are driven by the rigid body but feed nothing back and are not in z.
   We take K = 0 on the flexible states and X_i = blockdiag(X_i,rigid, X_i,flex): the LMIs
   are solved on the 11 rigid states and X_i,flex = t P is lifted in closed form
   (:mod:`design.cascade`), or, where that lift does not apply, the 15-state problem is
   solved with the block-diagonal X (:class:`design.lmi_problem.FixedStates`). Either way the result
   is a certificate of eq. (15)/(17) as it stands, checked on the 15 states; the flexible
   modes stay exactly where they are in open loop (their sensors are not needed either).
   When the model couples the flexible states back into the rest, the full problem is
   solved instead.
4. Two-step design (MODEL.md section 4): minimise g = gamma0^2 with the gain bounded by
   ``kappa_cap`` (minimising gamma0 alone has no minimiser: its infimum, about 1, needs
   unbounded gains); then fix gamma0 = ``gamma0_factor`` x that optimum and minimise kappa
   (``formulation="paper"``) or the guaranteed cost over the cost box (``formulation="region"``,
   section 9 of docs/synthesis.md; the saturation budget adds the certified box and input bound).
   The default sector formulation (section 8) is :mod:`design.sector_design`.
5. Check the certificate with numpy (:mod:`design.certificate`); refuse it on failure.
6. Dwell times and gamma (:mod:`design.dwell`), the trim table, and the artifact.
"""

from __future__ import annotations

import math
import time
from typing import Any

import numpy as np

from design.assemble import certificate_record, design_artifact
from design.augment import AugmentedPolytope, actuator_filter, augment_polytope
from design.dwell import default_dwell_times, dwell_time_bounds, gamma_bound
from design.lmi_problem import LMIInfeasible, PoleRegion
from design.lpv import LPVModel, fit_lpv
from design.performance import PerformanceCertificate
from design.polytope import build_polytope, build_polytopes
from design.problem import (
    SOLVER_BALANCE,
    STATE_SCALE,
    Progress,
    envelope_partition_set,
    fit_trim_table,
    input_headroom,
)
from design.problem import SynthesisError as SynthesisError  # re-exported: what a refused design raises
from design.schedule import SectorSchedule, TrimPoint, certify_trims, design_sector_schedule
from design.sector import SaturatedLoop
from design.sector_design import saturated_loop, synthesize_sector, trim_headroom
from design.settings import DesignSettings, SynthesisResult
from design.settings import default_settings as default_settings  # re-exported for the callers of synthesize
from design.two_step import growth_level, solve_two_step, two_step_data
from interfaces.arrays import FloatArray
from interfaces.artifact import (
    METHODS,
    N_CL_STATES,
    ActuatorFilter,
    CertifiedRegion,
    Diagnostics,
    InputLimits,
    SolverInfo,
)
from interfaces.partitions import PartitionSet
from plant_sim.params import VehicleParams


def design_problem(vehicle: VehicleParams, parts: PartitionSet, s: DesignSettings, lpv: LPVModel,
             filt: ActuatorFilter | None) -> tuple[list[AugmentedPolytope], ActuatorFilter, Any, InputLimits,
                                                   FloatArray]:
    """The augmented polytopes, the filter, the trim table, the input limits and each mode's headroom."""
    f = filt if filt is not None else actuator_filter()
    polys = [build_polytope(lpv, parts.partitions[0])] if s.method == "lpv" else build_polytopes(lpv, parts)
    augs = [augment_polytope(p, f) for p in polys]
    trim_tab = fit_trim_table(lpv)
    limits = InputLimits(vehicle.phi_min, vehicle.phi_max, vehicle.delta_e_min_rad, vehicle.delta_e_max_rad)
    headroom = np.array([input_headroom(trim_tab, p.domain, limits) for p in parts.partitions])
    return augs, f, trim_tab, limits, headroom


def sector_loop(vehicle: VehicleParams, partitions: PartitionSet, s: DesignSettings,
                 lpv: LPVModel) -> tuple[SaturatedLoop, list[TrimPoint]]:
    """The saturated loop of a sector design's polytopes and the trims of its frozen certificate."""
    assert s.sector is not None
    parts = envelope_partition_set(partitions) if s.method == "lpv" else partitions
    augs, _, _, limits, headroom = design_problem(vehicle, parts, s, lpv, None)
    trims = certify_trims(partitions, [p.domain for p in parts.partitions],
                          trim_headroom(vehicle, limits, s.sector.headroom_fraction))
    return saturated_loop(augs, headroom, s.sector.headroom_fraction), trims


def design_levels(*, vehicle: VehicleParams, partitions: PartitionSet, settings: DesignSettings, lpv: LPVModel,
                  progress: Progress | None = None) -> SectorSchedule:
    """The sector schedule and region of a design (the same for every switched method on the same
    partitions and budget)."""
    if settings.sector is None:
        raise ValueError("design_levels needs the sector formulation")
    loop, trims = sector_loop(vehicle, partitions, settings, lpv)
    try:
        return design_sector_schedule(loop, settings.sector, trims, progress)
    except RuntimeError as exc:
        raise SynthesisError(f"sector schedule: {exc}") from exc


def synthesize(
    *,
    vehicle: VehicleParams,
    partitions: PartitionSet,
    settings: DesignSettings,
    lpv: LPVModel | None = None,
    filt: ActuatorFilter | None = None,
    progress: Progress | None = None,
    levels: SectorSchedule | None = None,
    performance: dict[int, PerformanceCertificate] | None = None,
) -> SynthesisResult:
    """Design and certify switched-LPV gains (Theorem 1 / Corollary 1 of Zhang et al. 2019).

    Parameters
    ----------
    vehicle : VehicleParams
    partitions : PartitionSet
        The modes (ignored for ``"lpv"``, which uses the whole envelope).
    settings : DesignSettings
        See :func:`default_settings`.
    lpv : LPVModel, optional
        A fitted model (fitted here when omitted).
    filt : ActuatorFilter, optional
        The actuator filter (default omega_n 12 rad/s, zeta 0.8).
    progress : callable, optional
        Receives one line per stage.
    levels : design.schedule.SectorSchedule, optional
        The sector formulation's schedule and region, designed before for the same polytopes and
        budget (:func:`design_levels`; the switched methods share it).
    performance : dict, optional
        The sector schedule's H-infinity certificates by level, computed before for this method.

    Raises
    ------
    SynthesisError
        Infeasible, or the certificate check failed (nothing is returned to write).
    design.dwell.DwellTimeError
        A requested dwell time below the bound.
    """
    say: Progress = progress if progress is not None else (lambda _msg: None)
    t0 = time.perf_counter()
    c0 = time.process_time()
    s = settings
    if s.method not in METHODS:
        raise ValueError(f"method must be one of {METHODS}, got {s.method!r}")
    parts = envelope_partition_set(partitions) if s.method == "lpv" else partitions
    if len(s.alpha) != parts.n_modes or len(s.mu) != parts.n_modes:
        raise ValueError(f"alpha and mu need {parts.n_modes} values for {parts.n_modes} modes")
    if s.method in ("arbitrary", "lpv") and any(m != 1.0 for m in s.mu):
        raise ValueError(f"method {s.method!r} uses one Lyapunov matrix: mu must be 1")
    if s.sector is not None and (s.region is not None or s.pole_region != PoleRegion()):
        raise ValueError("the sector formulation sets its levels' pole regions in its budget (SectorBudget): a "
                         "pole region or a region budget applies to the two-step formulations")
    dwell_bounds = dwell_time_bounds(s.alpha, s.mu, s.q_max)
    tau_used = s.dwell_time_s if s.dwell_time_s is not None else default_dwell_times(s.alpha, s.mu, s.q_max)
    beta_val, _ = gamma_bound(1.0, s.alpha, s.mu, s.q_max, tau_used)  # checks tau before solving

    if lpv is None:
        say("fitting the LPV model")
        lpv = fit_lpv(vehicle, envelope=parts.envelope)
    augs, f, trim_tab, limits, headroom = design_problem(vehicle, parts, s, lpv, filt)
    scale = np.array(STATE_SCALE) * np.array(SOLVER_BALANCE) if s.scaled else np.ones(N_CL_STATES)
    if s.sector is not None:
        return synthesize_sector(
            vehicle=vehicle, partitions=partitions, parts=parts, settings=s, augs=augs, filt=f, trim_table=trim_tab,
            limits=limits, headroom=headroom, scale=scale, dwell=(dwell_bounds, tuple(tau_used), beta_val), say=say,
            started=(t0, c0), schedule=levels, performance=performance)
    full = two_step_data(augs, scale, s, headroom)
    try:
        step1, step2, x, w, report, how = solve_two_step(full, s, say)
    except LMIInfeasible as exc:
        raise SynthesisError(f"{s.method}: LMIs infeasible: {exc}") from exc
    if not report.passed:
        raise SynthesisError(f"{s.method}: certificate check failed: " + "; ".join(report.failures))
    say(f"  certificate passed: min margin {report.min_margin:.3g}, interior {report.interior_max_eig}")

    k_solver = np.array([[w[i, k] @ np.linalg.inv(x[i]) for k in range(full.n_vertices)] for i in range(full.n_modes)])
    k_phys = k_solver / scale[None, None, None, :]
    g2 = step2.g
    gamma0 = math.sqrt(g2)
    n = full.n_modes
    cert = certificate_record(full, x, w, scale, report.min_margin)
    total = time.perf_counter() - t0
    diag_settings = s.to_json() | {
        "dwell_time_used_s": list(tau_used), "kappa": step2.kappa, "gamma0_opt": step1.gamma0,
        **how,
        "solve_time_step1_s": step1.solve_time_s, "solve_time_step2_s": step2.solve_time_s,
    }
    region = None
    if full.has_region:
        assert s.region is not None and full.input_bound is not None and step2.sigma is not None
        level = growth_level(s)
        region = CertifiedRegion(box=s.region.box(), level=1.0 / step2.sigma, box_level=(level,) * n,
                                 growth=1.0 / level, input_bound=np.array(full.input_bound))
    art = design_artifact(
        vehicle=vehicle, parts=parts, s=s, filt=f, trim_table=trim_tab, limits=limits, dwell_bounds=dwell_bounds,
        gamma0=gamma0, beta=beta_val, gains=k_phys, certificate=cert,
        solver=SolverInfo(step2.solver, step2.status, step1.solve_time_s + step2.solve_time_s),
        diagnostics=Diagnostics(
            max_gain=float(np.abs(k_phys).max()), max_pole_modulus_rad_per_s=report.max_pole_modulus,
            interior_max_eig=report.interior_max_eig, settings=diag_settings,
        ),
        certified_region=region,
    )
    return SynthesisResult(art, report, step1, step2, total, time.process_time() - c0)
