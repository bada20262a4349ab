"""``hsv sim``: the nonlinear vehicle and the switched-LPV controller in one process, at fixed step.

Loop semantics (reproduced exactly by the lockstep service): at control step k,
t_k = k * control_period_s,

1. every reference step of the schedule with time <= t_k not yet applied is handed to
   ``controller.set_reference`` (in schedule order);
2. ``controller.step(t_k, x_k)`` gives the command;
3. the plant holds that command over control_period_s / plant_dt_s RK4 steps -> x_{k+1}.

Row k of the result holds t_k, x_k and the command and status computed from x_k. The run has
round(duration_s / control_period_s) rows; the state after the last row is ``final_state``.

Also here: the measured L2 gain of the *linear* LPV closed loop (the certificate's vertex
systems, scheduled along the realised (sigma, V, H) of the nonlinear run, from zero initial
state under the scenario's d = [w1, w2, H_r - H_r(0), V_r - V_r(0)]), compared with the
certified gamma; and the tracking metrics of the report.
"""

from __future__ import annotations

import csv
import math
import sys
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import NDArray

from flight_controller.controller import ControllerConfig, SwitchedLPVController
from flight_controller.prefilter import PrefilterConfig
from flight_controller.switching import SwitchingSequence, SwitchingVerdicts, check_all
from hsv.scenario import Scenario, initial_state
from interfaces.artifact import GainsArtifact
from interfaces.state import STATE_NAMES
from plant_sim.params import VehicleParams, default_vehicle
from plant_sim.stepper import PlantStepper
from plant_sim.turbulence import DrydenGust, turbulence_params

FloatArray = NDArray[np.float64]
Progress = Callable[[int, int], None]

METHODS: tuple[str, ...] = ("pdt", "mpdt", "arbitrary", "lpv")

TOLERANCE_VELOCITY_FTPS = 1.0
"""Tracking tolerance on the final velocity error (acceptance: 'every method tracks')."""
TOLERANCE_ALTITUDE_FT = 10.0
"""Tracking tolerance on the final altitude error."""

CSV_COLUMNS: tuple[str, ...] = (
    "method", "step", "t_s", *STATE_NAMES, "phi", "delta_e_rad", "mode", "mode_proposed", "waiting",
    "switches", "dwell_elapsed_s", "lyapunov", "reference_altitude_ft", "reference_velocity_ftps",
    "commanded_altitude_ft", "commanded_velocity_ftps", "saturated_phi", "saturated_delta_e",
    "integrator_frozen", "w1_ftps", "w2_ftps2", *(f"weight_{k}" for k in range(6)), "u_gust_ftps", "w_gust_ftps",
)
"""Columns of the flight log (``timeseries.csv``), one row per control step."""


@dataclass
class SimResult:
    """Per-control-step record of one closed-loop run.

    Attributes
    ----------
    method : str
        The artifact's method.
    scenario : Scenario
    t_s : ndarray (K,)
    x : ndarray (K, 9)
        State at each control step (before the command of that step acts).
    phi, delta_e_rad : ndarray (K,)
        Commands sent.
    mode, mode_proposed, switches : ndarray of int (K,)
    waiting, saturated_phi, saturated_delta_e, integrator_frozen : ndarray of bool (K,)
    dwell_elapsed_s, lyapunov : ndarray (K,)
    reference_altitude_ft, reference_velocity_ftps : ndarray (K,)
        The prefiltered reference.
    commanded_altitude_ft, commanded_velocity_ftps : ndarray (K,)
        The operator's reference.
    w : ndarray (K, 2)
        Disturbances at t_k.
    weights : ndarray (K, 6)
    final_state : ndarray (9,)
    wall_time_s : float
    plant_dt_s, control_period_s : float
    gust : ndarray (K, 2)
        Turbulence (u_g, w_g) held over control step k, ft/s (zero in calm air).
    """

    method: str
    scenario: Scenario
    t_s: FloatArray
    x: FloatArray
    phi: FloatArray
    delta_e_rad: FloatArray
    mode: NDArray[np.int64]
    mode_proposed: NDArray[np.int64]
    switches: NDArray[np.int64]
    waiting: NDArray[np.bool_]
    saturated_phi: NDArray[np.bool_]
    saturated_delta_e: NDArray[np.bool_]
    integrator_frozen: NDArray[np.bool_]
    dwell_elapsed_s: FloatArray
    lyapunov: FloatArray
    reference_altitude_ft: FloatArray
    reference_velocity_ftps: FloatArray
    commanded_altitude_ft: FloatArray
    commanded_velocity_ftps: FloatArray
    w: FloatArray
    weights: FloatArray
    final_state: FloatArray
    wall_time_s: float
    plant_dt_s: float
    control_period_s: float
    refused_references: list[str] = field(default_factory=list)
    gust: FloatArray = field(default_factory=lambda: np.zeros((0, 2)))

    @property
    def n_steps(self) -> int:
        """Number of control steps."""
        return int(self.t_s.size)

    def switching_sequence(self) -> SwitchingSequence:
        """The realised switching signal (ends at the last control step)."""
        return SwitchingSequence.from_samples(self.t_s.tolist(), self.mode.tolist())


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
    x0 = initial_state(scenario, params)
    disturbance = scenario.disturbance_fn()
    gust = turbulence_gust(turbulence, seed, scenario, period)
    stepper = PlantStepper(params, dt_s=dt, x0=x0, disturbance=disturbance, gust=gust)
    ctrl = SwitchedLPVController(artifact, cfg)
    ctrl.reset(0.0, x0)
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
    refused: list[str] = []
    x = x0
    every = max(1, n // 100)
    t_start = time.perf_counter()
    for k in range(n):
        t = k * period
        while ri < len(refs) and refs[ri].t_s <= t + 1e-9:
            why = ctrl.set_reference(refs[ri].altitude_ft, refs[ri].velocity_ftps, rate_limited=scenario.rate_limited)
            if why is not None:
                refused.append(f"t = {refs[ri].t_s} s: {why}")
            ri += 1
        o = ctrl.step(t, x)
        rows_x[k] = x
        out_f[k] = (t, o.phi, o.delta_e_rad, o.dwell_elapsed_s, o.lyapunov, o.reference_altitude_ft,
                    o.reference_velocity_ftps, o.commanded_altitude_ft, o.commanded_velocity_ftps, 0.0, 0.0)
        out_i[k] = (o.mode, o.mode_proposed, o.switches)
        out_b[k] = (o.waiting, o.saturated_phi, o.saturated_delta_e, o.integrator_frozen)
        wts[k] = o.weights
        if disturbance is not None:
            ws[k] = disturbance(t)
        x = stepper.advance(o.phi, o.delta_e_rad, ratio)
        gs[k] = stepper.gust[:2]
        if progress is not None and (k + 1) % every == 0:
            progress(k + 1, n)
    wall = time.perf_counter() - t_start
    return SimResult(
        method=artifact.method, scenario=scenario, t_s=out_f[:, 0].copy(), x=rows_x,
        phi=out_f[:, 1].copy(), delta_e_rad=out_f[:, 2].copy(), mode=out_i[:, 0].copy(),
        mode_proposed=out_i[:, 1].copy(), switches=out_i[:, 2].copy(), waiting=out_b[:, 0].copy(),
        saturated_phi=out_b[:, 1].copy(), saturated_delta_e=out_b[:, 2].copy(),
        integrator_frozen=out_b[:, 3].copy(), dwell_elapsed_s=out_f[:, 3].copy(), lyapunov=out_f[:, 4].copy(),
        reference_altitude_ft=out_f[:, 5].copy(), reference_velocity_ftps=out_f[:, 6].copy(),
        commanded_altitude_ft=out_f[:, 7].copy(), commanded_velocity_ftps=out_f[:, 8].copy(), w=ws,
        weights=wts, final_state=np.array(x), wall_time_s=wall, plant_dt_s=dt, control_period_s=period,
        refused_references=refused, gust=gs,
    )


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
            for k in range(r.n_steps):
                wr.writerow([
                    r.method, k, repr(float(r.t_s[k])), *(repr(float(v)) for v in r.x[k]),
                    repr(float(r.phi[k])), repr(float(r.delta_e_rad[k])), int(r.mode[k]), int(r.mode_proposed[k]),
                    int(r.waiting[k]), int(r.switches[k]), repr(float(r.dwell_elapsed_s[k])),
                    repr(float(r.lyapunov[k])), repr(float(r.reference_altitude_ft[k])),
                    repr(float(r.reference_velocity_ftps[k])), repr(float(r.commanded_altitude_ft[k])),
                    repr(float(r.commanded_velocity_ftps[k])), int(r.saturated_phi[k]), int(r.saturated_delta_e[k]),
                    int(r.integrator_frozen[k]), repr(float(r.w[k, 0])), repr(float(r.w[k, 1])),
                    *(repr(float(v)) for v in r.weights[k]), repr(float(gust[k, 0])), repr(float(gust[k, 1])),
                ])
    return p


# --------------------------------------------------------------------------- linear L2 gain


@dataclass(frozen=True)
class LinearGainResult:
    """Measured L2 gain of the linear LPV closed loop along a realised schedule.

    Attributes
    ----------
    measured_l2_gain : float
        sqrt(int z'z dt / int d'd dt).
    z_energy, d_energy : float
        The two integrals.
    """

    measured_l2_gain: float
    z_energy: float
    d_energy: float


def physical_vertex_systems(artifact: GainsArtifact) -> tuple[FloatArray, FloatArray, FloatArray, FloatArray]:
    """The certificate's vertex systems in physical coordinates (x_phys = T x_solver).

    Returns
    -------
    a : (n, 6, 15, 15), b : (n, 6, 15, 2), b1 : (15, 4), c : (n, 6, 2, 15)
    """
    cert = artifact.certificate
    t = cert.scaling
    t_inv = np.linalg.inv(t)
    a = np.einsum("ij,mkjl,lp->mkip", t, cert.a, t_inv)
    b = np.einsum("ij,mkjl->mkil", t, cert.b)
    b1 = t @ cert.b1
    c = np.einsum("mkij,jl->mkil", cert.c, t_inv)
    return a, b, b1, c


def performance_weights(artifact: GainsArtifact) -> tuple[FloatArray, FloatArray]:
    """The design's performance output weights: ([w_H, w_V], [r_phi, r_de]) of z = [w_H H, w_V V, r v].

    The paper's z = [H, V] ([1, 1], [0, 0]) unless the design used a saturation budget
    (``diagnostics.settings.region`` of the artifact: design.synthesis.RegionBudget). The
    certificate's C holds w_H and w_V already; the effort rows r v are not in it.
    """
    reg = artifact.diagnostics.settings.get("region")
    if not isinstance(reg, dict):
        return np.ones(2), np.zeros(2)
    return (np.array([float(reg["weight_altitude_per_ft"]), float(reg["weight_velocity_per_ftps"])]),
            np.array([float(reg["effort_phi"]), float(reg["effort_delta_e_per_rad"])]))


def linear_l2_gain(result: SimResult, artifact: GainsArtifact, *, weight_tol: float = 5e-3) -> LinearGainResult:
    """Measured L2 gain of the linear LPV closed loop (eq. 14) along the run's (sigma, V, H).

    z is the output the design certified (:func:`performance_weights`: the paper's [H, V], or
    [w_H H, w_V V, r_phi v_phi, r_de v_de] with the controller output v = K_i(rho) x).
    The closed loop x' = (A_i(rho) + B_i(rho) K_i(rho)) x + B1 d, z = C x is integrated from
    x(0) = 0 with (sigma, rho, d) held over each control period (exact matrix exponential),
    d = [w1, w2, H_r - H_r(0), V_r - V_r(0)] (the prefiltered reference, as a deviation from the
    initial trim); the integrals of z'z and d'd use the trapezoidal rule on the control steps.
    The discretisation is recomputed when the mode changes or a weight moves by more than
    ``weight_tol`` since the last one (the scheduling moves slowly; this bounds the cost: on the
    ``paper`` scenario the gain changes by 3e-8 relative between 1e-4 and the default 5e-3).
    """
    from scipy.linalg import expm

    a, b, b1, c = physical_vertex_systems(artifact)
    k_gain = artifact.gains_physical
    h = result.control_period_s
    d = np.column_stack([
        result.w[:, 0], result.w[:, 1],
        result.reference_altitude_ft - result.reference_altitude_ft[0],
        result.reference_velocity_ftps - result.reference_velocity_ftps[0],
    ])
    n = result.n_steps
    ns = a.shape[-1]
    # control steps at which the discretisation is (re)computed: mode change or weight drift
    modes = result.mode
    lams = result.weights
    recompute = np.zeros(n, dtype=bool)
    recompute[0] = True
    anchor = 0
    for k in range(1, n):
        if modes[k] != modes[anchor] or float(np.max(np.abs(lams[k] - lams[anchor]))) > weight_tol:
            recompute[k] = True
            anchor = k
    r_v = performance_weights(artifact)[1]
    x = np.zeros(ns)
    z = np.zeros((n, c.shape[-2] + 2))
    big = np.zeros((ns + 4, ns + 4))
    big[:ns, ns:] = b1 * h
    phi_d = gam_d = c_k = np.zeros(0)
    with np.errstate(over="ignore", invalid="ignore"):  # an unstable loop overflows to inf: reported as such
        for k in range(n):
            if recompute[k]:
                m = int(modes[k])
                lam = lams[k]
                acl = (np.tensordot(lam, a[m], axes=1)
                       + np.tensordot(lam, b[m], axes=1) @ np.tensordot(lam, k_gain[m], axes=1))
                big[:ns, :ns] = acl * h
                e = expm(big)
                phi_d, gam_d = e[:ns, :ns], e[:ns, ns:]
                # the certificate's C already carries w_H, w_V (it is the C the LMIs used)
                c_k = np.vstack([np.tensordot(lam, c[m], axes=1), r_v[:, None] * np.tensordot(lam, k_gain[m], axes=1)])
                if not np.all(np.isfinite(x)):
                    break
            z[k] = c_k @ x
            x = phi_d @ x + gam_d @ d[k]
        zz = float(np.trapezoid(np.sum(z * z, axis=1), dx=h))
    dd = float(np.trapezoid(np.sum(d * d, axis=1), dx=h))
    if not (math.isfinite(zz) and np.all(np.isfinite(x))):
        return LinearGainResult(math.inf, math.inf, dd)
    return LinearGainResult(math.sqrt(zz / dd) if dd > 0 else 0.0, zz, dd)


# --------------------------------------------------------------------------- metrics


@dataclass(frozen=True)
class StepMetrics:
    """Step-response figures of one output over the reference steps of a run.

    Rise time: 10 % to 90 % of each commanded step, measured from the step's time; settling
    time: from the step's time until the output stays within 2 % of the step size of the
    commanded value (until the next step of that output or the end); overshoot: largest
    excursion past the commanded value, in % of the step size. The figure reported is the
    worst over the steps (None when a step never rises or settles).
    """

    rise_time_s: float | None
    settling_time_s: float | None
    overshoot_pct: float | None
    n_steps: int


def _step_metrics(t: FloatArray, y: FloatArray, cmd: FloatArray) -> StepMetrics:
    changes = [k for k in range(1, t.size) if cmd[k] != cmd[k - 1]]
    if not changes:
        return StepMetrics(None, None, None, 0)
    ends = [*changes[1:], t.size]
    rises: list[float | None] = []
    settles: list[float | None] = []
    overs: list[float] = []
    for k0, k1 in zip(changes, ends, strict=True):
        y0, y1 = float(y[k0]), float(cmd[k0])
        size = y1 - y0
        if abs(size) < 1e-9:
            continue
        frac = (y[k0:k1] - y0) / size
        t_seg = t[k0:k1] - t[k0]
        i10 = np.flatnonzero(frac >= 0.1)
        i90 = np.flatnonzero(frac >= 0.9)
        rises.append(float(t_seg[i90[0]] - t_seg[i10[0]]) if i10.size and i90.size else None)
        outside = np.flatnonzero(np.abs(frac - 1.0) > 0.02)
        if outside.size == 0:
            settles.append(0.0)
        elif outside[-1] + 1 < frac.size:
            settles.append(float(t_seg[outside[-1] + 1]))
        else:
            settles.append(None)
        overs.append(max(0.0, float(np.max(frac) - 1.0) * 100.0))

    def worst(vals: list[float | None]) -> float | None:
        if not vals or any(v is None for v in vals):
            return None
        return max(v for v in vals if v is not None)

    return StepMetrics(worst(rises), worst(settles), max(overs) if overs else None, len(overs))


def method_metrics(result: SimResult, artifact: GainsArtifact, *, with_l2: bool = True) -> dict[str, Any]:
    """The metrics of one run (the ``--json`` object per method and the report's table)."""
    t = result.t_s
    h_act, v_act = result.x[:, 0], result.x[:, 1]
    h_err = h_act - result.reference_altitude_ft
    v_err = v_act - result.reference_velocity_ftps
    period = result.control_period_s
    mh = _step_metrics(t, h_act, result.commanded_altitude_ft)
    mv = _step_metrics(t, v_act, result.commanded_velocity_ftps)
    seq = result.switching_sequence()
    verdicts = switching_verdicts(result, artifact)
    own = {"pdt": verdicts.pdt.admissible, "mpdt": verdicts.mpdt.admissible, "arbitrary": True,
           "lpv": seq.n_switches == 0}[result.method]
    lim = artifact.input_limits
    in_limits = bool(np.all((result.phi >= lim.phi_min) & (result.phi <= lim.phi_max)
                            & (result.delta_e_rad >= lim.delta_e_min_rad)
                            & (result.delta_e_rad <= lim.delta_e_max_rad)))
    saturated = int(np.sum(result.saturated_phi | result.saturated_delta_e))
    final = result.final_state
    out: dict[str, Any] = {
        "gamma0": artifact.gamma0,
        "gamma": artifact.gamma,
        "beta": artifact.beta,
        "max_gain": float(np.max(np.abs(artifact.gains_physical))),
        "admissible": own,
        "admissible_by_class": verdicts.by_class(),
        "switches": seq.n_switches,
        "switch_times_s": list(seq.switch_times_s),
        "modes_visited": sorted(set(seq.modes)),
        "waiting_time_s": float(np.sum(result.waiting) * period),
        "inputs_within_limits": in_limits and saturated == 0,
        "saturated_steps": saturated,
        "integrator_frozen_steps": int(np.sum(result.integrator_frozen)),
        "final_error_velocity_ftps": float(final[1] - result.commanded_velocity_ftps[-1]),
        "final_error_altitude_ft": float(final[0] - result.commanded_altitude_ft[-1]),
        "rise_time_s": {"altitude_ft": mh.rise_time_s, "velocity_ftps": mv.rise_time_s},
        "settling_time_s": {"altitude_ft": mh.settling_time_s, "velocity_ftps": mv.settling_time_s},
        "overshoot_pct": {"altitude_ft": mh.overshoot_pct, "velocity_ftps": mv.overshoot_pct},
        "ise": {"altitude_ft2_s": float(np.trapezoid(h_err * h_err, dx=period)),
                "velocity_ft2_per_s": float(np.trapezoid(v_err * v_err, dx=period))},
        "max_abs_tracking_error": {"altitude_ft": float(np.max(np.abs(h_err))),
                                   "velocity_ftps": float(np.max(np.abs(v_err)))},
        "phi_range": [float(np.min(result.phi)), float(np.max(result.phi))],
        "delta_e_range_rad": [float(np.min(result.delta_e_rad)), float(np.max(result.delta_e_rad))],
        "tracks": bool(abs(final[1] - result.commanded_velocity_ftps[-1]) < TOLERANCE_VELOCITY_FTPS
                       and abs(final[0] - result.commanded_altitude_ft[-1]) < TOLERANCE_ALTITUDE_FT),
        "wall_time_s": result.wall_time_s,
        "steps": result.n_steps,
    }
    if with_l2:
        l2 = linear_l2_gain(result, artifact)
        out["measured_l2_gain"] = l2.measured_l2_gain
        out["l2_gain_within_certificate"] = bool(l2.measured_l2_gain <= artifact.gamma)
    return out


def switching_verdicts(result: SimResult, artifact: GainsArtifact) -> SwitchingVerdicts:
    """DT/ADT/PDT/MPDT verdicts of the realised sequence with the artifact's dwell data.

    For designs without dwell-time data (arbitrary switching, LPV) the paper's PDT values
    tau = 4 ln(1.65)/0.005 are used so that the classes can still be compared.
    """
    from flight_controller.switching import DwellParameters

    cfg = ControllerConfig()
    taus = tuple(artifact.dwell_time_s)
    n_modes = max(len(taus), artifact.partitions.n_modes)
    if not any(t > 0 for t in taus):
        taus = (4.0 * math.log(1.65) / 0.005,) * n_modes
    params = DwellParameters(taus, cfg.persistence_period_s, artifact.q_max if artifact.q_max > 0 else 3)
    return check_all(result.switching_sequence(), params)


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
    from hsv.cli import UsageError
    from interfaces.artifact import ArtifactError, load_artifact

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
    from hsv.cli import UsageError
    from interfaces.artifact import save_artifact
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
    """Handler of ``hsv sim``."""
    import json

    from hsv.cli import UsageError
    from hsv.scenario import ScenarioError, load_scenario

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
        print(json.dumps(doc, indent=1, default=_json_default))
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


def _json_default(obj: Any) -> Any:
    if isinstance(obj, (np.floating, np.integer)):
        return obj.item()
    raise TypeError(f"not JSON serialisable: {type(obj).__name__}")


def register(sub: Any) -> None:
    """Add ``hsv sim`` to the top-level subparsers."""
    p = sub.add_parser("sim", help="offline closed-loop simulation: nonlinear vehicle + switched-LPV law",
                       description="Fly a scenario on the nonlinear vehicle with the switched-LPV controller "
                                   "(Zhang et al. 2019, Section 4, Figs. 6-8) and write figures, report.md and "
                                   "timeseries.csv.")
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
    p.set_defaults(handler=run_command)
