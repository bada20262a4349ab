"""Certified switched-LPV gains under PDT / MPDT switching, and the paper's baselines.

Entry point :func:`synthesize` (keyword-only); :func:`synthesize_methods` runs several designs in a
pool. The default formulation (``"sector"``) is :mod:`design.sector_design`; the two-step
formulations (``"region"``, ``"paper"``), for every method:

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

import dataclasses
import math
import multiprocessing
import time
from collections.abc import Callable, Sequence
from concurrent.futures import FIRST_COMPLETED, ProcessPoolExecutor, wait
from datetime import UTC, datetime
from typing import Any

import numpy as np
from numpy.typing import NDArray

from design.augment import AugmentedPolytope, FilterMatrices, actuator_filter, augment_polytope
from design.budget import BudgetFileError as BudgetFileError  # re-exported for the command line
from design.budget import RegionBudget as RegionBudget
from design.budget import load_budget as load_budget
from design.cascade import lift_flexible, plan_cascade, rigid_data
from design.certificate import CertificateReport, check_certificate
from design.dwell import default_dwell_times, dwell_time_bounds, gamma_bound, q_bar
from design.lmi import solve_lmi
from design.lmi_problem import FixedStates, GainBound, LMIData, LMIInfeasible, LMISolution, PoleRegion
from design.lpv import LPVModel, fit_lpv
from design.performance import PerformanceCertificate
from design.polytope import build_polytope, build_polytopes
from design.problem import (
    FLEX,
    RIGID,
    SOLVER_BALANCE,
    STATE_SCALE,
    envelope_partition_set,
    fit_trim_table,
    input_headroom,
    is_cascade,
    paper_vertex_data,
)
from design.problem import SynthesisError as SynthesisError  # re-exported: what a refused design raises
from design.schedule import (
    LevelTask,
    SectorSchedule,
    TrimPoint,
    certify_trims,
    describe_level,
    design_one_level,
    design_sector_schedule,
    level_tasks,
    region_report,
    trim_box_scale,
)
from design.sector import Analysis, Level, SaturatedLoop, analyse
from design.sector_design import certify_level, hinf_levels, saturated_loop, synthesize_sector, trim_headroom
from design.settings import FORMULATIONS as FORMULATIONS
from design.settings import DesignSettings, SynthesisResult
from design.settings import default_settings as default_settings
from interfaces.artifact import (
    IDX_XU,
    METHODS,
    N_CL_STATES,
    ActuatorFilter,
    Certificate,
    CertifiedRegion,
    Diagnostics,
    GainsArtifact,
    InputLimits,
    SolverInfo,
)
from interfaces.partitions import PartitionSet
from interfaces.schedule import SectorSet, box_vertices
from interfaces.state import N_OUTPUTS
from plant_sim.params import VehicleParams

Progress = Callable[[str], None]

def growth_level(s: DesignSettings) -> float:
    """1 / (the largest growth of V across switches): mu_max^Qbar under (M)PDT (Lemma 2), 1 for one X.

    Under (M)PDT a trajectory starting in {V_sigma(0) <= 1 / mu_max^Qbar} stays in
    {V_sigma(t) <= 1} (docs/synthesis.md, the certified region).
    """
    if s.method in ("arbitrary", "lpv"):
        return 1.0
    return math.exp(-q_bar(s.q_max) * math.log(max(s.mu)))


def _lmi_data(augs: list[AugmentedPolytope], scale: NDArray[np.float64], s: DesignSettings,
              headroom: NDArray[np.float64] | None = None) -> LMIData:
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


def _solve_two_step(
    full: LMIData, s: DesignSettings, say: Progress,
) -> tuple[LMISolution, LMISolution, NDArray[np.float64], NDArray[np.float64], CertificateReport, dict[str, Any]]:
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


def _problem(vehicle: VehicleParams, parts: PartitionSet, s: DesignSettings, lpv: LPVModel,
             filt: FilterMatrices | None) -> tuple[list[AugmentedPolytope], FilterMatrices, Any, InputLimits,
                                                   NDArray[np.float64]]:
    """The augmented polytopes, the filter, the trim table, the input limits and each mode's headroom."""
    f = filt if filt is not None else actuator_filter()
    polys = [build_polytope(lpv, parts.partitions[0])] if s.method == "lpv" else build_polytopes(lpv, parts)
    augs = [augment_polytope(p, f) for p in polys]
    trim_tab = fit_trim_table(lpv)
    limits = InputLimits(vehicle.phi_min, vehicle.phi_max, vehicle.delta_e_min_rad, vehicle.delta_e_max_rad)
    headroom = np.array([input_headroom(trim_tab, p.domain, limits) for p in parts.partitions])
    return augs, f, trim_tab, limits, headroom


def _sector_loop(vehicle: VehicleParams, partitions: PartitionSet, s: DesignSettings,
                 lpv: LPVModel) -> tuple[SaturatedLoop, list[TrimPoint]]:
    """The saturated loop of a sector design's polytopes and the trims of its frozen certificate."""
    assert s.sector is not None
    parts = envelope_partition_set(partitions) if s.method == "lpv" else partitions
    augs, _, _, limits, headroom = _problem(vehicle, parts, s, lpv, None)
    trims = certify_trims(partitions, [p.domain for p in parts.partitions],
                          trim_headroom(vehicle, limits, s.sector.headroom_fraction))
    return saturated_loop(augs, headroom, s.sector.headroom_fraction), trims


def design_levels(*, vehicle: VehicleParams, partitions: PartitionSet, settings: DesignSettings, lpv: LPVModel,
                  progress: Progress | None = None) -> SectorSchedule:
    """The sector schedule and region of a design (the same for every switched method on the same
    partitions and budget)."""
    if settings.sector is None:
        raise ValueError("design_levels needs the sector formulation")
    loop, trims = _sector_loop(vehicle, partitions, settings, lpv)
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
    filt: FilterMatrices | None = None,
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
    filt : FilterMatrices, optional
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
    augs, f, trim_tab, limits, headroom = _problem(vehicle, parts, s, lpv, filt)
    scale = np.array(STATE_SCALE) * np.array(SOLVER_BALANCE) if s.scaled else np.ones(N_CL_STATES)
    if s.sector is not None:
        return synthesize_sector(
            vehicle=vehicle, partitions=partitions, parts=parts, settings=s, augs=augs, filt=f, trim_table=trim_tab,
            limits=limits, headroom=headroom, scale=scale, dwell=(dwell_bounds, tuple(tau_used), beta_val), say=say,
            started=(t0, c0), schedule=levels, performance=performance)
    full = _lmi_data(augs, scale, s, headroom)
    try:
        step1, step2, x, w, report, how = _solve_two_step(full, s, say)
    except LMIInfeasible as exc:
        raise SynthesisError(f"{s.method}: LMIs infeasible: {exc}") from exc
    if not report.passed:
        raise SynthesisError(f"{s.method}: certificate check failed: " + "; ".join(report.failures))
    say(f"  certificate passed: min margin {report.min_margin:.3g}, interior {report.interior_max_eig}")

    k_solver = np.array([[w[i, k] @ np.linalg.inv(x[i]) for k in range(full.n_vertices)] for i in range(full.n_modes)])
    k_phys = k_solver / scale[None, None, None, :]
    g2 = step2.g
    gamma0 = math.sqrt(g2)
    gamma = beta_val * gamma0
    n = full.n_modes
    cert = Certificate(
        x=x, w=w, a=full.a, b=np.broadcast_to(full.b, (n, full.n_vertices, *full.b.shape)).copy(),
        c=np.broadcast_to(full.c[:N_OUTPUTS], (n, full.n_vertices, N_OUTPUTS, full.c.shape[1])).copy(), b1=full.b1,
        alpha=tuple(s.alpha), mu=tuple(s.mu), gamma0=gamma0, scaling=np.diag(scale),
        common_x=full.common_x, min_margin=report.min_margin,
    )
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
    art = GainsArtifact(
        method=s.method, created_utc=datetime.now(UTC).strftime("%Y-%m-%dT%H:%M:%SZ"),
        vehicle_name=vehicle.name, vehicle_sha256=vehicle.sha256(),
        alpha=tuple(s.alpha), mu=tuple(s.mu), q_max=s.q_max, dwell_time_s=dwell_bounds,
        gamma0=gamma0, beta=beta_val, gamma=gamma, partitions=parts,
        domains=tuple(p.domain for p in parts.partitions), gains_physical=k_phys,
        input_limits=limits,
        actuator_filter=ActuatorFilter(f.omega_n_rad_per_s, f.zeta, f.a_u, f.b_u, f.c_u),
        trim_table=trim_tab, certificate=cert,
        solver=SolverInfo(step2.solver, step2.status, step1.solve_time_s + step2.solve_time_s),
        diagnostics=Diagnostics(
            max_gain=float(np.abs(k_phys).max()), max_pole_modulus_rad_per_s=report.max_pole_modulus,
            interior_max_eig=report.interior_max_eig, settings=diag_settings,
        ),
        certified_region=region,
    )
    return SynthesisResult(art, report, step1, step2, total, time.process_time() - c0)


def _synthesize_job(
    vehicle: VehicleParams, partitions: PartitionSet, settings: DesignSettings, lpv: LPVModel,
    levels: SectorSchedule | None = None, performance: dict[int, PerformanceCertificate] | None = None,
) -> SynthesisResult | SynthesisError:
    try:
        return synthesize(vehicle=vehicle, partitions=partitions, settings=settings, lpv=lpv, levels=levels,
                          performance=performance)
    except SynthesisError as exc:
        return exc


def _levels_job(vehicle: VehicleParams, partitions: PartitionSet, settings: DesignSettings,
                lpv: LPVModel) -> SectorSchedule | SynthesisError:
    try:
        return design_levels(vehicle=vehicle, partitions=partitions, settings=settings, lpv=lpv)
    except SynthesisError as exc:
        return exc


_WORKER_INPUTS: dict[Any, Any] = {}
"""In a worker process of :func:`synthesize_methods`: the vehicle, partitions and LPV model (and its loops)."""


def _init_worker(vehicle: VehicleParams, partitions: PartitionSet, lpv: LPVModel) -> None:
    _WORKER_INPUTS.update(vehicle=vehicle, partitions=partitions, lpv=lpv)


def _worker_job(settings: DesignSettings, levels: SectorSchedule | None) -> SynthesisResult | SynthesisError:
    w = _WORKER_INPUTS
    return _synthesize_job(w["vehicle"], w["partitions"], settings, w["lpv"], levels)


def _worker_loop(settings: DesignSettings) -> tuple[SaturatedLoop, list[TrimPoint]]:
    w = _WORKER_INPUTS
    key = ("loop", _schedule_key(settings))
    if key not in w:
        w[key] = _sector_loop(w["vehicle"], w["partitions"], settings, w["lpv"])
    out: tuple[SaturatedLoop, list[TrimPoint]] = w[key]
    return out


def _worker_level(settings: DesignSettings, task: LevelTask, axes: SectorSet | None) -> Level | SynthesisError:
    assert settings.sector is not None
    try:
        return design_one_level(_worker_loop(settings)[0], settings.sector, task, axes)
    except RuntimeError as exc:
        return SynthesisError(f"sector schedule, {task[0]} level (Re < {task[1]:g}): {exc}")


def _worker_envelope(settings: DesignSettings, gains: NDArray[np.float64]) -> Analysis | SynthesisError:
    assert settings.sector is not None
    loop, _ = _worker_loop(settings)
    try:
        return analyse(loop, gains, box_vertices(settings.sector.half_widths()), settings.sector.scale())
    except RuntimeError as exc:
        return SynthesisError(f"certified region: {exc}")


def _worker_trim(settings: DesignSettings, gains: NDArray[np.float64], index: int) -> dict[str, Any] | SynthesisError:
    assert settings.sector is not None
    loop, trims = _worker_loop(settings)
    try:
        return trim_box_scale(loop, gains, settings.sector, trims[index])
    except RuntimeError as exc:
        return SynthesisError(f"certified region at {trims[index].label}: {exc}")


def _worker_hinf(settings: DesignSettings, gains: NDArray[np.float64]) -> PerformanceCertificate | SynthesisError:
    w = _WORKER_INPUTS
    parts = envelope_partition_set(w["partitions"]) if settings.method == "lpv" else w["partitions"]
    augs = _problem(w["vehicle"], parts, settings, w["lpv"], None)[0]
    scale = np.array(STATE_SCALE) * np.array(SOLVER_BALANCE)
    try:
        return certify_level(augs, scale, settings, gains)
    except RuntimeError as exc:
        return SynthesisError(f"{settings.method}: {exc}")


def _schedule_key(s: DesignSettings) -> tuple[bool, Any] | None:
    """Designs with the same key share their sector schedule (the polytopes and the budget)."""
    return None if s.sector is None else (s.method == "lpv", s.sector)


def _schedules_in_pool(pool: ProcessPoolExecutor, firsts: dict[Any, DesignSettings], settings: Sequence[DesignSettings],
                       n_trims: int, say: Progress) -> tuple[dict[Any, SectorSchedule | SynthesisError],
                                               dict[int, dict[int, PerformanceCertificate] | SynthesisError]]:
    """Every shared schedule's levels and region, and each sector design's H-infinity certificates, as
    parallel tasks submitted as soon as what they need is there: the outer and axes levels first; on
    the outer level, the envelope-wide region and each trim's; on the axes level, the ladder levels
    (the innermost first); on the innermost level, every design's H-infinity certificate. Returns the
    schedules by key and the certificates by design index."""
    tasks = {k: level_tasks(s.sector) for k, s in firsts.items() if s.sector is not None}
    pending: dict[Any, tuple[Any, ...]] = {}

    def submit(what: tuple[Any, ...], fn: Callable[..., Any], *args: Any) -> None:
        pending[pool.submit(fn, *args)] = what

    for k in tasks:
        submit((k, "level", 1), _worker_level, firsts[k], tasks[k][1], None)
        submit((k, "level", 0), _worker_level, firsts[k], tasks[k][0], None)
    levels: dict[Any, dict[int, Level | SynthesisError]] = {k: {} for k in tasks}
    envelope: dict[Any, Analysis | SynthesisError] = {}
    trims: dict[Any, dict[int, dict[str, Any] | SynthesisError]] = {k: {} for k in tasks}
    hinf: dict[int, PerformanceCertificate | SynthesisError] = {}
    while pending:
        finished, _ = wait(list(pending), return_when=FIRST_COMPLETED)
        for fut in finished:
            what = pending.pop(fut)
            got = fut.result()
            k, kind = what[0], what[1]
            if kind == "level":
                q = what[2]
                levels[k][q] = got
                if isinstance(got, Level) and q == 0:
                    for t in range(n_trims):
                        submit((k, "trim", t), _worker_trim, firsts[k], got.gains, t)
                    submit((k, "envelope"), _worker_envelope, firsts[k], got.gains)
                elif isinstance(got, Level) and q == 1:
                    for qq in range(len(tasks[k]) - 1, 1, -1):  # the innermost first: the certificates need it
                        submit((k, "level", qq), _worker_level, firsts[k], tasks[k][qq], got.certificate)
                elif isinstance(got, Level) and q == len(tasks[k]) - 1:
                    for i, s in enumerate(settings):
                        if _schedule_key(s) == k and s.sector is not None and \
                                hinf_levels(s.sector, len(tasks[k])) == [q]:
                            submit((k, "hinf", i), _worker_hinf, s, got.gains)
            elif kind == "trim":
                trims[k][what[2]] = got
            elif kind == "envelope":
                envelope[k] = got
            else:
                hinf[what[2]] = got
    out: dict[Any, SectorSchedule | SynthesisError] = {}
    for k, got_levels in levels.items():
        parts = [*got_levels.values(), envelope.get(k), *trims[k].values()]
        failed = [v for v in parts if isinstance(v, SynthesisError)]
        env = envelope.get(k)
        if failed or not isinstance(env, Analysis) or len(got_levels) != len(tasks[k]):
            out[k] = failed[0] if failed else SynthesisError("sector schedule: not designed")
            continue
        budget = firsts[k].sector
        assert budget is not None
        per_trim = [t for t in (trims[k][i] for i in range(n_trims)) if isinstance(t, dict)]
        region = region_report(env, env.box_scale, None, per_trim, budget, 0.0)
        sched = SectorSchedule([lv for lv in (got_levels[q] for q in range(len(tasks[k]))) if isinstance(lv, Level)],
                               region)
        out[k] = sched
        for task, level in zip(tasks[k], sched.levels, strict=True):
            say(describe_level(task, level))
    perf: dict[int, dict[int, PerformanceCertificate] | SynthesisError] = {}
    for i, got_p in hinf.items():
        n = len(tasks[_schedule_key(settings[i])])
        perf[i] = got_p if isinstance(got_p, SynthesisError) else {n - 1: got_p}
    return out, perf


def synthesize_methods(
    *,
    vehicle: VehicleParams,
    partitions: PartitionSet,
    settings: Sequence[DesignSettings],
    lpv: LPVModel | None = None,
    jobs: int = 1,
    progress: Progress | None = None,
) -> list[SynthesisResult | SynthesisError]:
    """Several independent designs (e.g. the four methods), in ``jobs`` processes.

    Every design is the single-process :func:`synthesize` (Clarabel on one thread), so the
    results do not depend on ``jobs``. The sector formulation's schedule depends only on the
    polytopes and the budget: it is designed once for the switched methods (pdt, mpdt, arbitrary
    on the same partitions) and once for ``"lpv"``, then each method certifies its class. With
    ``jobs > 1`` the work runs in a pool of worker processes: the schedules' levels (the ladder's
    in parallel) and regions first, then the designs, the largest first. The workers are forked
    where the platform allows: no second import, and they inherit the LPV model (fitted once) bit
    for bit, so their results equal the serial ones exactly.

    Parameters
    ----------
    vehicle, partitions, lpv
        As for :func:`synthesize` (the LPV model is fitted once here when omitted).
    settings : sequence of DesignSettings
        One per design.
    jobs : int
        Worker processes (1: in this process, one after the other).
    progress : callable, optional
        One line per finished design.

    Returns
    -------
    list
        Per design, in the order of ``settings``: its result, or the SynthesisError that refused it.
    """
    say: Progress = progress if progress is not None else (lambda _msg: None)
    if jobs < 1:
        raise ValueError(f"jobs must be at least 1, got {jobs}")
    if lpv is None:
        say("fitting the LPV model")
        lpv = fit_lpv(vehicle, envelope=partitions.envelope)
    out: list[SynthesisResult | SynthesisError | None] = [None] * len(settings)
    keys = [_schedule_key(s) for s in settings]
    firsts = {k: settings[i] for i, k in reversed(list(enumerate(keys))) if k is not None}
    # the largest schedules first (the switched methods' three modes before the one LPV polytope): the
    # pool runs its tasks in the order they are submitted, and the long ones first pack it best
    firsts = dict(sorted(firsts.items(), key=lambda item: item[1].method == "lpv"))

    def done(i: int, res: SynthesisResult | SynthesisError) -> None:
        out[i] = res
        what = f"{res.total_time_s:.2f} s" if isinstance(res, SynthesisResult) else f"refused: {res}"
        say(f"{settings[i].method}: {what}")

    # longest first: the number of vertex blocks, then one X per mode before a common X
    order = sorted(range(len(settings)), key=lambda i: (
        -(1 if settings[i].method == "lpv" else partitions.n_modes), settings[i].method in ("arbitrary", "lpv")))
    if jobs == 1:
        shared = {k: _levels_job(vehicle, partitions, s, lpv) for k, s in firsts.items()}
        for i, s in enumerate(settings):
            got = shared.get(keys[i])
            done(i, got if isinstance(got, SynthesisError) else _synthesize_job(vehicle, partitions, s, lpv, got))
        return [r for r in out if r is not None]
    # forked workers inherit the inputs as they are in memory: a pickled copy of the LPV model
    # is C-contiguous where the fitted one holds strided views, which changes the rounding
    # of the polytope products (1e-15) and, through the solver's path, gamma0 by ~1e-5
    methods = multiprocessing.get_all_start_methods()
    ctx = multiprocessing.get_context("fork" if "fork" in methods else "spawn")
    with ProcessPoolExecutor(max_workers=jobs, mp_context=ctx, initializer=_init_worker,
                             initargs=(vehicle, partitions, lpv)) as pool:
        # the trims of the frozen certificate: the partitions' centres and the paper's initial point
        shared, perf = _schedules_in_pool(pool, firsts, settings, partitions.n_modes + 1, say)
        futures = {}
        for i in order:
            got = shared.get(keys[i])
            got_perf = perf.get(i)
            if isinstance(got, SynthesisError) or isinstance(got_perf, SynthesisError):
                failure = got if isinstance(got, SynthesisError) else got_perf
                assert isinstance(failure, SynthesisError)
                done(i, failure)
            elif got_perf is not None:
                # the certificates are done: the artifact is assembled here (no solve left)
                done(i, _synthesize_job(vehicle, partitions, settings[i], lpv, got, got_perf))
            else:
                futures[i] = pool.submit(_worker_job, settings[i], got)
        for i in order:
            if i in futures:
                done(i, futures[i].result())
    return [r for r in out if r is not None]
