"""The default formulation: level-scheduled gains certified by the generalized sector condition.

:func:`synthesize_sector` is the ``"sector"`` branch of :func:`design.synthesis.synthesize`:

1. the saturated loop of every vertex system (:mod:`design.sector`), with the headroom of the
   worst trim of each mode;
2. the schedule of levels (:func:`design.schedule.design_schedule`: outer, axes, ladder), one
   common P per level, so that every level's set holds under any switching of the modes and the
   method's supervisor (PDT, MPDT, arbitrary, none) is covered by it;
3. per level, the H-infinity certificate of eq. (15)/(17) that these gains carry in the method's
   class (:func:`design.performance.certify_gains`: mode-wise X_i with mu and alpha_i for PDT and
   MPDT, one X for arbitrary switching and the LPV polytope);
4. the certified region of the outer gains (:func:`design.schedule.certify_region`: the box scale
   envelope-wide and frozen at the four trims);
5. the artifact: the innermost level's gains and their certificate as ``gains`` / ``certificate``
   (what a version-1 reader flies: the law near the trim), all levels as ``schedule`` (the outer
   first; the certified region is the outer level's), re-checked
   (:func:`interfaces.schedule.verify_schedule`).

The gains do not depend on the switching class (one P per level certifies them all): what the
class changes is the supervisor, the dwell-time bound, beta and the H-infinity certificate.
``gamma0`` of the artifact is the innermost level's (the law near the trim, where it flies after any
offset and while it tracks); the outer level's is in its ``schedule`` entry, and every level's with
``hinf_levels = "all"`` in the budget.
"""

from __future__ import annotations

import time
from collections.abc import Callable

import numpy as np

from design.assemble import certificate_record, design_artifact
from design.augment import AugmentedPolytope
from design.performance import PerformanceCertificate, certify_gains
from design.problem import FLEX, RIGID, Progress, SynthesisError
from design.schedule import RegionReport, SectorBudget, SectorSchedule, certify_trims, design_sector_schedule
from design.sector import Level, SaturatedLoop, SectorError, loop_from_augmented
from design.settings import DesignSettings, SynthesisResult
from interfaces.arrays import FloatArray
from interfaces.artifact import (
    N_CL_STATES,
    ActuatorFilter,
    Diagnostics,
    InputLimits,
    SolverInfo,
    TrimTable,
)
from interfaces.partitions import PartitionSet
from interfaces.schedule import GainLevel, GainSchedule, SectorRegion, verify_schedule
from plant_sim.params import VehicleParams


def saturated_loop(augs: list[AugmentedPolytope], headroom: FloatArray, fraction: float) -> SaturatedLoop:
    """The saturated loop of a design's augmented polytopes (headroom per mode, times ``fraction``)."""
    return loop_from_augmented(np.array([ap.a for ap in augs]), augs[0].b, np.asarray(headroom) * fraction)


def trim_headroom(vehicle: VehicleParams, limits: InputLimits, fraction: float) -> Callable[[float, float], FloatArray]:
    """headroom_at(V, H): the exact level-flight trim's distance to the nearer limit per input (x fraction)."""
    from design.trim import trim

    lo = np.array([limits.phi_min, limits.delta_e_min_rad])
    hi = np.array([limits.phi_max, limits.delta_e_max_rad])

    def at(v: float, h: float) -> FloatArray:
        u = np.asarray(trim(vehicle, v, h).input, dtype=float)
        out: FloatArray = np.minimum(u - lo, hi - u) * fraction
        return out

    return at


def full_gains(levels_gains: FloatArray) -> FloatArray:
    """Gains on the schedule's states (..., m, 11) -> on all 15 closed-loop states (zero on the flexible ones)."""
    out = np.zeros((*levels_gains.shape[:-1], N_CL_STATES))
    out[..., list(RIGID)] = levels_gains
    return out


def sector_schedule(vehicle: VehicleParams, partitions: PartitionSet, parts: PartitionSet, budget: SectorBudget,
                    augs: list[AugmentedPolytope], limits: InputLimits, headroom: FloatArray,
                    say: Progress) -> SectorSchedule:
    """The schedule and the certified region of a design's polytopes (the same for every method on them)."""
    loop = saturated_loop(augs, headroom, budget.headroom_fraction)
    say(f"designing the schedule ({loop.n_modes} mode(s) x {loop.n_vertices} vertices, "
        f"{len(budget.ladder_pole_max_real) + 2} levels)")
    trims = certify_trims(partitions, [p.domain for p in parts.partitions],
                          trim_headroom(vehicle, limits, budget.headroom_fraction))
    try:
        return design_sector_schedule(loop, budget, trims, say)
    except (SectorError, RuntimeError) as exc:
        raise SynthesisError(f"sector schedule: {exc}") from exc


def synthesize_sector(
    *, vehicle: VehicleParams, partitions: PartitionSet, parts: PartitionSet, settings: DesignSettings,
    augs: list[AugmentedPolytope], filt: ActuatorFilter, trim_table: TrimTable, limits: InputLimits,
    headroom: FloatArray, scale: FloatArray, dwell: tuple[tuple[float, ...], tuple[float, ...], float],
    say: Progress, started: tuple[float, float], schedule: SectorSchedule | None = None,
    performance: dict[int, PerformanceCertificate] | None = None,
) -> SynthesisResult:
    """The sector formulation's design (module docstring); ``schedule`` reuses one designed before and
    ``performance`` the levels' H-infinity certificates computed before (:func:`hinf_levels`).

    ``dwell`` is (dwell-time bounds, dwell times used, beta); ``started`` the wall and CPU clocks at
    the start of the synthesis; ``partitions`` the input set (its core centres are the trims of the
    frozen certificate), ``parts`` the design's modes (one for ``"lpv"``).

    Raises
    ------
    SynthesisError
        A level, its H-infinity certificate or the region cannot be certified.
    """
    s = settings
    budget = s.sector
    if budget is None:
        raise ValueError("synthesize_sector needs a sector budget (DesignSettings.sector)")
    t_solve = time.perf_counter()
    if schedule is None:
        schedule = sector_schedule(vehicle, partitions, parts, budget, augs, limits, headroom, say)
    levels = schedule.levels
    perfs = dict(performance) if performance is not None else {}
    try:
        for q in hinf_levels(budget, len(levels)):
            if q not in perfs:
                perfs[q] = certify_level(augs, scale, s, levels[q].gains)
            say(f"  level {q}: eq. (15)/(17) in the {s.method} class: gamma0 {perfs[q].gamma0:.4g}")
    except RuntimeError as exc:
        raise SynthesisError(f"{s.method}: {exc}") from exc
    solve_time = time.perf_counter() - t_solve
    return _artifact(vehicle, parts, s, augs, filt, trim_table, limits, dwell, levels, perfs, schedule.region,
                     started, solve_time)


def hinf_levels(budget: SectorBudget, n_levels: int) -> list[int]:
    """The levels that get the H-infinity certificate (the budget's ``hinf_levels``), innermost last."""
    last = n_levels - 1
    return {"inner": [last], "ends": sorted({0, last}), "all": list(range(n_levels))}[budget.hinf_levels]


def certify_level(augs: list[AugmentedPolytope], scale: FloatArray, s: DesignSettings,
                  gains: FloatArray) -> PerformanceCertificate:
    """The H-infinity certificate of eq. (15)/(17) that one level's gains (on the schedule's states) carry
    in the method's class (:func:`design.performance.certify_gains`)."""
    common = s.method == "arbitrary" or len(augs) == 1
    return certify_gains(augs, scale, s.alpha, s.mu, common, full_gains(gains), RIGID, FLEX)


def _artifact(vehicle: VehicleParams, parts: PartitionSet, s: DesignSettings, augs: list[AugmentedPolytope],
              filt: ActuatorFilter, trim_table: TrimTable, limits: InputLimits,
              dwell: tuple[tuple[float, ...], tuple[float, ...], float], levels: list[Level],
              perfs: dict[int, PerformanceCertificate], region: RegionReport, started: tuple[float, float],
              solve_time: float) -> SynthesisResult:
    budget = s.sector
    assert budget is not None
    bounds, tau_used, beta = dwell
    inner = perfs[max(perfs)]
    full = inner.data
    gamma0 = inner.gamma0
    schedule = GainSchedule(tuple(
        GainLevel(gains=full_gains(lv.gains), sector=lv.certificate, pole_max_real=lv.pole_max_real,
                  fraction=lv.fraction, gamma0=None if q not in perfs else perfs[q].gamma0,
                  x=None if q not in perfs else perfs[q].x, scaling=None if q not in perfs else perfs[q].scale)
        for q, lv in enumerate(levels)),
        budget.entry_value)
    sector_region = SectorRegion(region.certificate, region.required, region.box_scale, region.axes,
                                 tuple(region.per_trim), region.structure)
    gains = schedule.levels[-1].gains
    failures = verify_schedule(schedule, sector_region, gains, np.array([ap.a for ap in augs]), augs[0].b)
    if failures:
        raise SynthesisError(f"{s.method}: the schedule's re-check fails: " + "; ".join(failures))
    cert = certificate_record(full, inner.x, inner.w, inner.scale, inner.report.min_margin)
    moduli = [max_pole_modulus(augs, lv.gains) for lv in schedule.levels]
    total = time.perf_counter() - started[0]
    art = design_artifact(
        vehicle=vehicle, parts=parts, s=s, filt=filt, trim_table=trim_table, limits=limits, dwell_bounds=bounds,
        gamma0=gamma0, beta=beta, gains=gains, certificate=cert, solver=SolverInfo("CLARABEL", "certified", solve_time),
        diagnostics=Diagnostics(
            max_gain=float(max(np.abs(lv.gains).max() for lv in schedule.levels)),
            max_pole_modulus_rad_per_s=float(max(moduli)), interior_max_eig=inner.report.interior_max_eig,
            settings=s.to_json() | {"dwell_time_used_s": list(tau_used), "formulation": "sector",
                                    "cascade_reduction": "rigid_lift", "flex_lift_t": inner.flex_lift_t,
                                    "region_seconds": region.seconds, "certificate_margins": {
                                        str(q): p.report.min_margin for q, p in perfs.items()}},
        ),
        certified_region=sector_region, schedule=schedule,
    )
    return SynthesisResult(art, inner.report, None, None, total, time.process_time() - started[1], solve_time)


def max_pole_modulus(augs: list[AugmentedPolytope], gains: FloatArray) -> float:
    """Largest closed-loop eigenvalue modulus of A_ik + B K_ik over every vertex (rad/s)."""
    return float(max(np.abs(np.linalg.eigvals(ak + augs[0].b @ k)).max()
                     for ap, kk in zip(augs, gains, strict=True) for ak, k in zip(ap.a, kk, strict=True)))
