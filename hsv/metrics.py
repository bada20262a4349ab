"""Results and metrics of a closed-loop run: the record (``SimResult``), tracking and switching metrics, L2 gain.

The measured L2 gain is that of the *linear* LPV closed loop (the certificate's vertex
systems, scheduled along the realised (sigma, V, H) of the nonlinear run, from zero initial
state under the scenario's d = [w1, w2, H_r - H_r(0), V_r - V_r(0)]), compared with the
certified gamma. ``hsv sim`` (:mod:`hsv.sim`) produces the records, :mod:`hsv.report` and the
service's summary read them.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from flight_controller.switching import SwitchingSequence, SwitchingVerdicts, check_all
from hsv.scenario import Scenario
from interfaces.arrays import BoolArray, FloatArray, IntArray
from interfaces.artifact import GainsArtifact

TOLERANCE_VELOCITY_FTPS = 1.0
"""Tracking tolerance on the final velocity error (acceptance: 'every method tracks')."""
TOLERANCE_ALTITUDE_FT = 10.0
"""Tracking tolerance on the final altitude error."""


def within_tolerance(final_error_velocity_ftps: float | FloatArray,
                     final_error_altitude_ft: float | FloatArray) -> BoolArray:
    """The acceptance rule 'tracks': final |V - V_c| and |H - H_c| within the tolerances above.

    Parameters
    ----------
    final_error_velocity_ftps, final_error_altitude_ft : float or ndarray
        The final errors against the operator's last reference (one run, or one per run).
    """
    out: BoolArray = ((np.abs(final_error_velocity_ftps) < TOLERANCE_VELOCITY_FTPS)
                              & (np.abs(final_error_altitude_ft) < TOLERANCE_ALTITUDE_FT))
    return out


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
    mode: IntArray
    mode_proposed: IntArray
    switches: IntArray
    waiting: BoolArray
    saturated_phi: BoolArray
    saturated_delta_e: BoolArray
    integrator_frozen: BoolArray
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
    injection: IntArray = field(default_factory=lambda: np.zeros(0, dtype=np.int64))
    """Kinds of :mod:`interfaces.injection` acting per step (the scenario's ``[[injection]]``)."""

    @property
    def n_steps(self) -> int:
        """Number of control steps."""
        return int(self.t_s.size)

    def switching_sequence(self) -> SwitchingSequence:
        """The realised switching signal (ends at the last control step)."""
        return SwitchingSequence.from_samples(self.t_s.tolist(), self.mode.tolist())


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


def step_metrics(t: FloatArray, y: FloatArray, cmd: FloatArray) -> StepMetrics:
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
    mh = step_metrics(t, h_act, result.commanded_altitude_ft)
    mv = step_metrics(t, v_act, result.commanded_velocity_ftps)
    seq = result.switching_sequence()
    verdicts = switching_verdicts(result, artifact)
    own = {"pdt": verdicts.pdt.admissible, "mpdt": verdicts.mpdt.admissible, "arbitrary": True,
           "lpv": seq.n_switches == 0}[result.method]
    lim = artifact.input_limits
    in_limits = bool(np.all((result.phi >= lim.phi_min) & (result.phi <= lim.phi_max)
                            & (result.delta_e_rad >= lim.delta_e_min_rad)
                            & (result.delta_e_rad <= lim.delta_e_max_rad)))
    saturated = int(np.sum(result.saturated_phi | result.saturated_delta_e))
    final_error_velocity_ftps = float(result.final_state[1] - result.commanded_velocity_ftps[-1])
    final_error_altitude_ft = float(result.final_state[0] - result.commanded_altitude_ft[-1])
    region = artifact.certified_region
    per_trim = getattr(region, "per_trim", None)
    out: dict[str, Any] = {
        "gamma0": artifact.gamma0,
        "gamma": artifact.gamma,
        "beta": artifact.beta,
        "box_scale": getattr(region, "box_scale", None),
        "box_scale_per_trim_min": None if not per_trim else float(min(t["box_scale"] for t in per_trim)),
        "gain_levels": 1 if artifact.schedule is None else len(artifact.schedule.levels),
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
        "final_error_velocity_ftps": final_error_velocity_ftps,
        "final_error_altitude_ft": final_error_altitude_ft,
        "rise_time_s": {"altitude_ft": mh.rise_time_s, "velocity_ftps": mv.rise_time_s},
        "settling_time_s": {"altitude_ft": mh.settling_time_s, "velocity_ftps": mv.settling_time_s},
        "overshoot_pct": {"altitude_ft": mh.overshoot_pct, "velocity_ftps": mv.overshoot_pct},
        "ise": {"altitude_ft2_s": float(np.trapezoid(h_err * h_err, dx=period)),
                "velocity_ft2_per_s": float(np.trapezoid(v_err * v_err, dx=period))},
        "max_abs_tracking_error": {"altitude_ft": float(np.max(np.abs(h_err))),
                                   "velocity_ftps": float(np.max(np.abs(v_err)))},
        "phi_range": [float(np.min(result.phi)), float(np.max(result.phi))],
        "delta_e_range_rad": [float(np.min(result.delta_e_rad)), float(np.max(result.delta_e_rad))],
        "tracks": bool(within_tolerance(final_error_velocity_ftps, final_error_altitude_ft)),
        "wall_time_s": result.wall_time_s,
        "steps": result.n_steps,
    }
    if with_l2:
        l2 = linear_l2_gain(result, artifact)
        out["measured_l2_gain"] = l2.measured_l2_gain
        out["l2_gain_within_certificate"] = bool(l2.measured_l2_gain <= artifact.gamma)
    return out


def json_default(obj: Any) -> Any:
    """``json.dumps(default=...)`` for numpy scalars (the metrics and summaries hold some)."""
    if isinstance(obj, (np.floating, np.integer, np.bool_)):
        return obj.item()
    raise TypeError(f"not JSON serialisable: {type(obj).__name__}")


def switching_verdicts(result: SimResult, artifact: GainsArtifact) -> SwitchingVerdicts:
    """DT/ADT/PDT/MPDT verdicts of the realised sequence with the artifact's dwell data.

    For designs without dwell-time data (arbitrary switching, LPV) the paper's PDT values
    tau = 4 ln(1.65)/0.005 are used so that the classes can still be compared.
    """
    from flight_controller.controller import ControllerConfig
    from flight_controller.switching import DwellParameters

    cfg = ControllerConfig()
    taus = tuple(artifact.dwell_time_s)
    n_modes = max(len(taus), artifact.partitions.n_modes)
    if not any(t > 0 for t in taus):
        taus = (4.0 * math.log(1.65) / 0.005,) * n_modes
    params = DwellParameters(taus, cfg.persistence_period_s, artifact.q_max if artifact.q_max > 0 else 3)
    return check_all(result.switching_sequence(), params)
