"""Several designs at once (:func:`synthesize_methods`): the shared sector schedules and the designs in a process pool.

Every design is :func:`design.synthesis.synthesize`; what several share (the sector schedule's levels,
region and trims, :mod:`design.schedule`, and each level's H-infinity certificate,
:mod:`design.performance`) is computed once, as parallel tasks submitted as soon as what they need is there.
"""

from __future__ import annotations

import multiprocessing
from collections.abc import Callable, Sequence
from concurrent.futures import FIRST_COMPLETED, ProcessPoolExecutor, wait
from typing import Any

import numpy as np

from design.lpv import LPVModel, fit_lpv
from design.performance import PerformanceCertificate
from design.problem import SOLVER_BALANCE, STATE_SCALE, Progress, SynthesisError, envelope_partition_set
from design.schedule import (
    LevelTask,
    SectorSchedule,
    TrimPoint,
    describe_level,
    design_one_level,
    level_tasks,
    region_report,
    trim_box_scale,
)
from design.sector import Analysis, Level, SaturatedLoop, analyse
from design.sector_design import certify_level, hinf_levels
from design.settings import DesignSettings, SynthesisResult
from design.synthesis import design_levels, design_problem, sector_loop, synthesize
from interfaces.arrays import FloatArray
from interfaces.partitions import PartitionSet
from interfaces.schedule import SectorSet, box_vertices
from plant_sim.params import VehicleParams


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
        w[key] = sector_loop(w["vehicle"], w["partitions"], settings, w["lpv"])
    out: tuple[SaturatedLoop, list[TrimPoint]] = w[key]
    return out


def _worker_level(settings: DesignSettings, task: LevelTask, axes: SectorSet | None) -> Level | SynthesisError:
    assert settings.sector is not None
    try:
        return design_one_level(_worker_loop(settings)[0], settings.sector, task, axes)
    except RuntimeError as exc:
        return SynthesisError(f"sector schedule, {task[0]} level (Re < {task[1]:g}): {exc}")


def _worker_envelope(settings: DesignSettings, gains: FloatArray) -> Analysis | SynthesisError:
    assert settings.sector is not None
    loop, _ = _worker_loop(settings)
    try:
        return analyse(loop, gains, box_vertices(settings.sector.half_widths()), settings.sector.scale())
    except RuntimeError as exc:
        return SynthesisError(f"certified region: {exc}")


def _worker_trim(settings: DesignSettings, gains: FloatArray, index: int) -> dict[str, Any] | SynthesisError:
    assert settings.sector is not None
    loop, trims = _worker_loop(settings)
    try:
        return trim_box_scale(loop, gains, settings.sector, trims[index])
    except RuntimeError as exc:
        return SynthesisError(f"certified region at {trims[index].label}: {exc}")


def _worker_hinf(settings: DesignSettings, gains: FloatArray) -> PerformanceCertificate | SynthesisError:
    w = _WORKER_INPUTS
    parts = envelope_partition_set(w["partitions"]) if settings.method == "lpv" else w["partitions"]
    augs = design_problem(w["vehicle"], parts, settings, w["lpv"], None)[0]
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
