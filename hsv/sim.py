"""``hsv sim``: the nonlinear vehicle and the switched-LPV controller in one process, at fixed step.

Loop semantics (reproduced exactly by the lockstep service): at control step k,
t_k = k * control_period_s,

1. every reference step of the schedule with time <= t_k not yet applied is handed to
   ``controller.set_reference`` (in schedule order);
2. ``controller.step(t_k, x_k)`` gives the command;
3. the plant holds that command over control_period_s / plant_dt_s RK4 steps -> x_{k+1}.

Row k of the result holds t_k, x_k and the command and status computed from x_k. The run has
round(duration_s / control_period_s) rows; the state after the last row is ``final_state``.
The record and its metrics (tracking, switching, the linear L2 gain) are in :mod:`hsv.metrics`.

A scenario's injections (``[[injection]]``) act as the plant process applies them
(:class:`plant_sim.injection.PlantInjections`, the same code): at step 3, before the period is
integrated, a gust, a state kick or an actuator fault starts at its step; a link drop discards
the command of its first step (the plant holds the last one) and keeps the next N - 1 states from
the controller, which is not stepped then, and those steps have no row (as in the service's log).
"""

from __future__ import annotations

import csv
import sys
import time
from collections.abc import Callable, Sequence
from dataclasses import replace
from pathlib import Path
from typing import Any

import numpy as np

from flight_controller.controller import ControllerConfig, SwitchedLPVController
from flight_controller.prefilter import PrefilterConfig
from hsv.metrics import SimResult, json_default, method_metrics
from hsv.scenario import Scenario, initial_trim
from interfaces.artifact import GainsArtifact
from interfaces.cli_text import add_command
from interfaces.state import STATE_NAMES
from plant_sim.injection import PlantInjections
from plant_sim.params import VehicleParams, default_vehicle
from plant_sim.stepper import PlantStepper
from plant_sim.turbulence import DrydenGust, turbulence_params

Progress = Callable[[int, int], None]

METHODS: tuple[str, ...] = ("pdt", "mpdt", "arbitrary", "lpv")

CSV_COLUMNS: tuple[str, ...] = (
    "method", "step", "t_s", *STATE_NAMES, "phi", "delta_e_rad", "mode", "mode_proposed", "waiting",
    "switches", "dwell_elapsed_s", "lyapunov", "reference_altitude_ft", "reference_velocity_ftps",
    "commanded_altitude_ft", "commanded_velocity_ftps", "saturated_phi", "saturated_delta_e",
    "integrator_frozen", "w1_ftps", "w2_ftps2", *(f"weight_{k}" for k in range(6)), "u_gust_ftps", "w_gust_ftps",
    "injection",
)
"""Columns of the flight log (``timeseries.csv``), one row per control step."""


def simulate(*, scenario: Scenario, artifact: GainsArtifact, plant_dt_s: float | None = None,
             control_period_s: float | None = None, progress: Progress | None = None,
             vehicle: VehicleParams | None = None, prefilter: PrefilterConfig | None = None,
             controller_config: ControllerConfig | None = None, turbulence: str = "none",
             seed: int = 0) -> SimResult:
    """Fly ``scenario`` on the nonlinear vehicle with the controller of ``artifact``.

    Parameters
    ----------
    scenario : Scenario
        Initial trim, reference schedule, disturbance, duration.
    artifact : GainsArtifact
        The gains to fly.
    plant_dt_s, control_period_s : float, optional
        Override the scenario's steps (the period must be a whole multiple of the plant step).
    progress : callable, optional
        ``progress(done_steps, total_steps)``, called about 100 times.
    vehicle : VehicleParams, optional
        Default: the shipped vehicle.
    prefilter : PrefilterConfig, optional
        Reference shaping (default: the controller's, with the scenario's ``[prefilter]`` overrides).
    controller_config : ControllerConfig, optional
        Full controller settings (its control period is replaced by the run's).
    turbulence : str
        A level of :func:`plant_sim.turbulence.turbulence_params` (at the scenario's initial
        altitude, flown through at its initial speed), sampled every control period.
    seed : int
        Turbulence seed: the gusts are those of run 0 of a campaign with this seed
        (:func:`hsv.campaign.dispersions.run_seeds`), bit for bit.

    Returns
    -------
    SimResult
    """
    params = vehicle if vehicle is not None else default_vehicle()
    dt = float(plant_dt_s if plant_dt_s is not None else scenario.plant_dt_s)
    period = float(control_period_s if control_period_s is not None else scenario.control_period_s)
    ratio_f = period / dt
    ratio = round(ratio_f)
    if ratio < 1 or abs(ratio_f - ratio) > 1e-9 * ratio_f:
        raise ValueError(f"control period {period} s is not a whole multiple of the plant step {dt} s")
    base = controller_config if controller_config is not None else ControllerConfig()
    overrides: dict[str, Any] = dict(scenario.prefilter)  # numeric fields, checked when the scenario was read
    shaping = prefilter if prefilter is not None else replace(base.prefilter, **overrides)
    cfg = replace(base, control_period_s=period, prefilter=shaping)
    x0, u0 = initial_trim(scenario, params)
    disturbance = scenario.disturbance_fn()
    gust = turbulence_gust(turbulence, seed, scenario, period)
    stepper = PlantStepper(params, dt_s=dt, x0=x0, disturbance=disturbance, gust=gust)
    ctrl = SwitchedLPVController(artifact, cfg)
    ctrl.reset(0.0, x0)
    plan = scheduled_injections(scenario, period)
    if plan is not None:
        held = applied = u0  # the plant's initial (trim) command
    n = round(scenario.duration_s / period)
    refs = list(scenario.references)
    ri = 0
    rows_x = np.empty((n, 9))
    out_f = np.empty((n, 11))
    out_i = np.empty((n, 3), dtype=np.int64)
    out_b = np.empty((n, 4), dtype=bool)
    wts = np.empty((n, 6))
    ws = np.zeros((n, 2))
    gs = np.zeros((n, 2))
    bits = np.zeros(n, dtype=np.int64)
    refused: list[str] = []
    x = x0
    every = max(1, n // 100)
    j = 0  # rows written: the steps the controller answered
    t_start = time.perf_counter()
    for k in range(n):
        t = k * period
        if progress is not None and k and k % every == 0:
            progress(k, n)
        while ri < len(refs) and refs[ri].t_s <= t + 1e-9:
            why = ctrl.set_reference(refs[ri].altitude_ft, refs[ri].velocity_ftps, rate_limited=scenario.rate_limited)
            if why is not None:
                refused.append(f"t = {refs[ri].t_s} s: {why}")
            ri += 1
        if plan is not None and plan.silenced(k):  # a link drop: the state never reaches the controller
            held, applied, _ = plan.apply(k, stepper, held, held, applied, False)
            x = stepper.advance(applied[0], applied[1], ratio)
            continue
        o = ctrl.step(t, x)
        rows_x[j] = x
        out_f[j] = (t, o.phi, o.delta_e_rad, o.dwell_elapsed_s, o.lyapunov, o.reference_altitude_ft,
                    o.reference_velocity_ftps, o.commanded_altitude_ft, o.commanded_velocity_ftps, 0.0, 0.0)
        out_i[j] = (o.mode, o.mode_proposed, o.switches)
        out_b[j] = (o.waiting, o.saturated_phi, o.saturated_delta_e, o.integrator_frozen)
        wts[j] = o.weights
        if disturbance is not None:
            ws[j] = disturbance(t)
        if plan is not None:
            held, applied, bits[j] = plan.apply(k, stepper, (o.phi, o.delta_e_rad), held, applied, True)
            x = stepper.advance(applied[0], applied[1], ratio)
        else:
            x = stepper.advance(o.phi, o.delta_e_rad, ratio)
        gs[j] = stepper.gust[:2]
        j += 1
    if progress is not None:
        progress(n, n)
    wall = time.perf_counter() - t_start
    return SimResult(
        method=artifact.method, scenario=scenario, t_s=out_f[:j, 0].copy(), x=rows_x[:j],
        phi=out_f[:j, 1].copy(), delta_e_rad=out_f[:j, 2].copy(), mode=out_i[:j, 0].copy(),
        mode_proposed=out_i[:j, 1].copy(), switches=out_i[:j, 2].copy(), waiting=out_b[:j, 0].copy(),
        saturated_phi=out_b[:j, 1].copy(), saturated_delta_e=out_b[:j, 2].copy(),
        integrator_frozen=out_b[:j, 3].copy(), dwell_elapsed_s=out_f[:j, 3].copy(), lyapunov=out_f[:j, 4].copy(),
        reference_altitude_ft=out_f[:j, 5].copy(), reference_velocity_ftps=out_f[:j, 6].copy(),
        commanded_altitude_ft=out_f[:j, 7].copy(), commanded_velocity_ftps=out_f[:j, 8].copy(), w=ws[:j],
        weights=wts[:j], final_state=np.array(x), wall_time_s=wall, plant_dt_s=dt, control_period_s=period,
        refused_references=refused, gust=gs[:j], injection=bits[:j],
    )


def scheduled_injections(scenario: Scenario, control_period_s: float) -> PlantInjections | None:
    """The scenario's ``[[injection]]`` entries as the plant holds them before the flight
    (:meth:`hsv.scenario.Scenario.planned_injections`; None: none)."""
    if not scenario.injections:
        return None
    plan = PlantInjections()
    plan.pending.extend(scenario.planned_injections(control_period_s))
    return plan


def turbulence_gust(level: str, seed: int, scenario: Scenario, period_s: float) -> DrydenGust | None:
    """The gusts of ``hsv sim --turbulence LEVEL --seed K``: those of campaign run 0 of seed K (None: calm).

    Raises
    ------
    ValueError
        An unknown level.
    """
    from hsv.campaign.dispersions import run_seeds

    p = turbulence_params(level, scenario.initial_altitude_ft)
    if p is None:
        return None
    return DrydenGust(p, scenario.initial_velocity_ftps, period_s, run_seeds(seed, 0)[1])


def write_timeseries_csv(result: SimResult | Sequence[SimResult], path: str | Path) -> Path:
    """Write the flight log: one row per control step, columns :data:`CSV_COLUMNS`.

    Several results (``hsv sim --method all``) are stacked, told apart by the ``method`` column.
    """
    results = [result] if isinstance(result, SimResult) else list(result)
    p = Path(path)
    p.parent.mkdir(parents=True, exist_ok=True)
    with p.open("w", newline="") as fh:
        wr = csv.writer(fh)
        wr.writerow(CSV_COLUMNS)
        for r in results:
            gust = r.gust if r.gust.shape[0] == r.n_steps else np.zeros((r.n_steps, 2))
            injection = r.injection if r.injection.shape[0] == r.n_steps else np.zeros(r.n_steps, dtype=np.int64)
            # the step from the time: a link drop leaves steps out of a service flight's log
            steps = np.rint(r.t_s / r.control_period_s).astype(np.int64)
            # columns as Python lists: csv writes a float as repr() would, an int as itself
            cols: list[list[Any]] = [
                [r.method] * r.n_steps, steps.tolist(), r.t_s.tolist(), *(r.x[:, i].tolist() for i in range(9)),
                r.phi.tolist(), r.delta_e_rad.tolist(), r.mode.tolist(), r.mode_proposed.tolist(),
                r.waiting.astype(np.int64).tolist(), r.switches.tolist(), r.dwell_elapsed_s.tolist(),
                r.lyapunov.tolist(), r.reference_altitude_ft.tolist(), r.reference_velocity_ftps.tolist(),
                r.commanded_altitude_ft.tolist(), r.commanded_velocity_ftps.tolist(),
                r.saturated_phi.astype(np.int64).tolist(), r.saturated_delta_e.astype(np.int64).tolist(),
                r.integrator_frozen.astype(np.int64).tolist(), r.w[:, 0].tolist(), r.w[:, 1].tolist(),
                *(r.weights[:, i].tolist() for i in range(6)), gust[:, 0].tolist(), gust[:, 1].tolist(),
                injection.astype(np.int64).tolist(),
            ]
            wr.writerows(zip(*cols, strict=True))
    return p

# --------------------------------------------------------------------------- CLI


def _progress_printer(label: str) -> Progress:
    def show(done: int, total: int) -> None:
        if sys.stderr.isatty():
            print(f"\r{label}: {100 * done // total:3d} %", end="" if done < total else "\n", file=sys.stderr,
                  flush=True)
        elif done == total or done * 4 // total != (done - max(1, total // 100)) * 4 // total:
            print(f"{label}: {100 * done // total} %", file=sys.stderr, flush=True)
    return show


def obtain_artifact(method: str, *, artifact_path: str | None, artifacts_dir: Path) -> tuple[GainsArtifact, Path]:
    """Load ``artifact_path`` or ``artifacts_dir/gains-<method>.json``, synthesising the latter if missing."""
    from interfaces.artifact import ArtifactError, load_artifact
    from interfaces.errors import UsageError

    params = default_vehicle()
    path = Path(artifact_path) if artifact_path else artifacts_dir / f"gains-{method}.json"
    if not path.exists() and artifact_path is None:
        print(f"hsv sim: {path} missing, synthesising the {method} gains ...", file=sys.stderr, flush=True)
        _synthesise(method, path)
    try:
        art = load_artifact(path, expected_vehicle_sha256=params.sha256())
    except ArtifactError as exc:
        raise UsageError(str(exc)) from exc
    return art, path


def _synthesise(method: str, path: Path) -> None:
    """Run the synthesis of the design chain for one method (default settings) and write its artifact."""
    from design.synthesis import SynthesisError, default_settings, synthesize
    from interfaces.artifact import save_artifact
    from interfaces.errors import UsageError
    from interfaces.partitions import load_partitions

    partitions = load_partitions()
    n_modes = 1 if method == "lpv" else partitions.n_modes
    try:
        res = synthesize(vehicle=default_vehicle(), partitions=partitions, settings=default_settings(method, n_modes),
                         progress=lambda msg: print(f"  {msg}", file=sys.stderr, flush=True))
    except SynthesisError as exc:
        raise UsageError(f"synthesis of the {method} gains failed: {exc}") from exc
    save_artifact(res.artifact, path)


def run_command(args: Any) -> int:
    """Handler of ``hsv sim``.

    Fly a scenario on the nonlinear vehicle with the switched-LPV controller (Zhang et al. 2019,
    Section 4, Figs. 6-8) and write figures, report.md and timeseries.csv.
    """
    import json

    from hsv.scenario import ScenarioError, load_scenario
    from interfaces.errors import UsageError

    if args.case is not None:
        from hsv.campaign.replay import replay_case

        return replay_case(args)
    try:
        scenario = load_scenario(args.scenario)
    except ScenarioError as exc:
        raise UsageError(str(exc)) from exc
    if args.duration is not None:
        if not args.duration > 0:
            raise UsageError("--duration must be positive")
        scenario = scenario.with_duration(args.duration)
    methods = list(METHODS) if args.method == "all" else [args.method]
    if args.artifact and len(methods) > 1:
        raise UsageError("--artifact takes one method (not --method all)")
    out_dir = Path(args.out)
    out_dir.mkdir(parents=True, exist_ok=True)
    results: list[SimResult] = []
    artifacts: list[GainsArtifact] = []
    metrics: dict[str, Any] = {}
    for m in methods:
        art, path = obtain_artifact(m, artifact_path=args.artifact, artifacts_dir=Path(args.artifacts_dir))
        try:
            res = simulate(scenario=scenario, artifact=art, plant_dt_s=args.plant_dt,
                           control_period_s=args.control_period, turbulence=args.turbulence, seed=args.seed,
                           progress=None if args.quiet else _progress_printer(f"{scenario.name}/{art.method}"))
        except ValueError as exc:
            raise UsageError(str(exc)) from exc
        results.append(res)
        artifacts.append(art)
        met = method_metrics(res, art)
        met["artifact"] = str(path)
        metrics[art.method] = met
    write_timeseries_csv(results, out_dir / "timeseries.csv")
    from hsv.report import write_report

    write_report(out_dir, scenario, results, artifacts, metrics)
    doc = {"scenario": scenario.name, "out": str(out_dir), "methods": metrics}
    if args.json:
        print(json.dumps(doc, indent=1, default=json_default))
    else:
        for name, met in metrics.items():
            print(f"{name:9s} tracks={met['tracks']} admissible={met['admissible']} "
                  f"inputs_within_limits={met['inputs_within_limits']} switches={met['switches']} "
                  f"gamma={met['gamma']:.3g} measured={met['measured_l2_gain']:.3g} "
                  f"final errors V={met['final_error_velocity_ftps']:+.3g} ft/s "
                  f"H={met['final_error_altitude_ft']:+.3g} ft")
        print(f"outputs in {out_dir}")
    ok = all(m["tracks"] and m["admissible"] and m["inputs_within_limits"] for m in metrics.values())
    return 0 if ok else 1


def register(sub: Any) -> None:
    """Add ``hsv sim`` to the top-level subparsers."""
    p = add_command(sub, "sim", run_command,
                    help="offline closed-loop simulation: nonlinear vehicle + switched-LPV law")
    p.add_argument("--scenario", default="paper", help="shipped scenario name (paper, rapid) or a TOML file")
    p.add_argument("--method", default="all", choices=[*METHODS, "all"], help="gains to fly (default: all)")
    p.add_argument("--out", default="runs/sim", help="output directory")
    p.add_argument("--artifact", default=None, help="gains artifact to fly (one method)")
    p.add_argument("--artifacts-dir", default="artifacts",
                   help="where gains-<method>.json live (synthesised there when missing)")
    p.add_argument("--plant-dt", type=float, default=None, help="plant step, s (default: the scenario's, 1 ms)")
    p.add_argument("--control-period", type=float, default=None,
                   help="control period, s (default: the scenario's, 10 ms)")
    p.add_argument("--duration", type=float, default=None, help="cut the scenario to this duration, s")
    p.add_argument("--turbulence", default="none",
                   help="Dryden turbulence: none, light, moderate, severe or an intensity in ft/s (default: none)")
    p.add_argument("--seed", type=int, default=0, help="turbulence seed (the gusts of campaign run 0 of this seed)")
    p.add_argument("--case", default=None,
                   help="fly one campaign run again from its case file (DIR/cases/*.json), bit for bit; "
                        "writes timeseries.csv and case_result.json into --out")
    p.add_argument("--json", action="store_true", help="print the metrics as JSON")
    p.add_argument("--quiet", action="store_true", help="no progress on stderr")
