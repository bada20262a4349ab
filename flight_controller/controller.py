"""The switched-LPV tracking controller: prefilter, supervisor, law, actuator filter, anti-windup.

One :meth:`SwitchedLPVController.step` per control period h (default 10 ms):

1. refuse a non-finite state (:class:`NonFiniteStateError`), never output NaN;
2. the prefiltered reference (H_r, V_r) schedules the equilibrium x_eq, u_eq (the artifact's
   trim table) and enters the integrator x_e' = y - y_r (paper eq. 3);
3. the supervisor picks the mode from the measured (V, H) (hysteresis, dwell-time gate);
4. the law gives the filter input v = K_i(rho) x_cl, x_cl = [x - x_eq, x_e, x_u] (eq. 14);
5. the command to the plant is u_eq + (period average of the filter output), clipped to the
   input limits (the plant clips too; the controller knows the limits);
6. anti-windup by **conditional integration** (clamping): the integrator update of this
   period is skipped when a channel is saturated and the update would push that channel's
   filter input further into the saturated direction (dv_j = [K_i(rho)]_{j, x_e} dx_e has
   the sign of the violated limit);
7. the filter state advances by its exact ZOH discretisation, the prefilter by one period.

**Reference feed-forward** (ours, :attr:`ControllerConfig.reference_feedforward`; not in the
paper): the trim table is level flight at constant speed, so while the prefiltered reference
climbs or accelerates, the law would see the climb as an error of theta and alpha and the
acceleration as a velocity lag. With it, the equilibrium is the steady climb and acceleration
of the linear model at the scheduling point: the deviations (d_alpha, d_theta, d_eta1, d_eta2,
d_phi, d_delta_e) solve the rows H, V, alpha, Q, eta1', eta2' of A(rho) dx + B(rho) du =
[H_r', V_r', 0, ...] with A(rho), B(rho) the certificate's vertex systems weighed by lambda
(eq. 4); x_eq and u_eq move by them (zero when the reference holds).
"""

from __future__ import annotations

import math
import operator
from collections.abc import Sequence
from dataclasses import dataclass, field
from typing import Any, cast

import numpy as np

from flight_controller.law import SwitchedLPVLaw, discretise_filter, integrator_frozen, saturate_command
from flight_controller.prefilter import PrefilterConfig, ReferencePrefilter
from flight_controller.supervisor import Supervisor, SwitchingClass, SwitchingRule
from flight_controller.switching import DwellParameters
from interfaces.arrays import FloatArray
from interfaces.artifact import IDX_XE, IDX_XU, GainsArtifact
from interfaces.config_checks import CheckedFields, positive
from interfaces.schedule import SCHEDULE_STATES, select_level
from interfaces.state import IDX_ALPHA, IDX_ETA1, IDX_ETA2, IDX_THETA, N_STATES
from interfaces.weights import N_VERTICES

METHOD_RULES: dict[str, SwitchingClass] = {"pdt": "pdt", "mpdt": "mpdt", "arbitrary": "arbitrary", "lpv": "none"}
"""The switching class each synthesis method certifies."""


class NonFiniteStateError(ValueError):
    """The state given to the controller holds NaN or infinity (the controller refuses it)."""


@dataclass(frozen=True)
class ControllerConfig(CheckedFields, label="controller"):
    """Tunable settings of the controller.

    Attributes
    ----------
    control_period_s : float
        Period h of :meth:`SwitchedLPVController.step` (the filter is discretised for it).
    prefilter : PrefilterConfig
        Reference shaping.
    anti_windup : bool
        Conditional integration on saturation (True) or plain integration.
    persistence_period_s : float
        Period of persistence T of the PDT/MPDT gate. The certificate does not depend on T;
        300 s covers the crossing of all three partitions in one T-portion and satisfies the
        paper's condition T < tau_min Q (Remark 3: 222.5 s x 3 = 667 s).
    initial_dwell_satisfied : bool
        The vehicle is taken to have dwelled in its initial mode before the first step.
    reference_feedforward : bool
        Move the equilibrium with the prefiltered reference's climb and acceleration (module
        docstring); False: the paper's law (level-flight trim only).
    """

    control_period_s: float = positive(0.01)
    prefilter: PrefilterConfig = field(default_factory=PrefilterConfig)
    anti_windup: bool = True
    persistence_period_s: float = positive(300.0)
    initial_dwell_satisfied: bool = True
    reference_feedforward: bool = True


@dataclass(frozen=True)
class ControlOutput:
    """What one control step returns (command plus status for telemetry).

    Attributes
    ----------
    phi, delta_e_rad : float
        The command to the plant (within the input limits).
    mode, mode_proposed : int
        Active mode, and the mode the partitions propose.
    waiting : bool
        Outside the active partition, but the dwell rule forbids the switch.
    weights : tuple of 6 float
        lambda_k of the active mode.
    switches : int
        Switches since reset.
    dwell_elapsed_s : float
        Time in the active mode.
    lyapunov : float
        x_cl' P_i x_cl with P_i = X_i^{-1} of the certificate (physical coordinates).
    reference_altitude_ft, reference_velocity_ftps : float
        The prefiltered reference used at this step.
    commanded_altitude_ft, commanded_velocity_ftps : float
        The operator's reference (prefilter target).
    saturated_phi, saturated_delta_e : bool
        Whether the command was clipped.
    integrator_frozen : bool
        Whether anti-windup skipped the integrator update.
    filter_input : tuple of 2 float
        v = K_i(rho) x_cl.
    t_portion_switches, t_portion_elapsed_s : int, float
        Switches and closed intervals' length of the open T-portion
        (:class:`flight_controller.supervisor.SupervisorDecision`).
    switch_allowed : bool
        Whether leaving the active mode at this step would keep the record admissible
        (:meth:`flight_controller.supervisor.Supervisor.may_switch`).
    level : int
        The gain level flown (0: the outer one; always 0 without a schedule).
    level_value : float
        x' P_l x of that level's certified set (<= 1 inside; 0 without a schedule).
    """

    phi: float
    delta_e_rad: float
    mode: int
    mode_proposed: int
    waiting: bool
    weights: tuple[float, ...]
    switches: int
    dwell_elapsed_s: float
    lyapunov: float
    reference_altitude_ft: float
    reference_velocity_ftps: float
    commanded_altitude_ft: float
    commanded_velocity_ftps: float
    saturated_phi: bool
    saturated_delta_e: bool
    integrator_frozen: bool = False
    filter_input: tuple[float, float] = (0.0, 0.0)
    t_portion_switches: int = 0
    t_portion_elapsed_s: float = 0.0
    switch_allowed: bool = False
    level: int = 0
    level_value: float = 0.0


FF_ROWS: tuple[int, ...] = (0, 1, 2, 4, 6, 8)
"""State equations of the feed-forward: H', V', alpha', Q', eta1'', eta2'' (the others hold by kinematics)."""
FF_COLUMNS: tuple[int, ...] = (IDX_ALPHA, IDX_THETA, IDX_ETA1, IDX_ETA2)
"""Plant-state unknowns of the feed-forward (then the two inputs)."""


FF_MAX_CONDITION = 1e10
"""Largest condition number of a vertex's feed-forward matrix for the feed-forward to be used."""


def feedforward_matrices(artifact: GainsArtifact) -> FloatArray | None:
    """Per mode and vertex, the 6 x 6 matrix of the feed-forward equations (module docstring).

    Columns: d_alpha, d_theta, d_eta1, d_eta2 (plant state, physical units), d_phi, d_delta_e; rows
    :data:`FF_ROWS` of [A | B] of the certificate's vertex system in physical coordinates (B is
    the plant input column of A_bar, reached through the actuator filter's output states).
    Shape (n_modes, 6, 6, 6); None when some vertex matrix is singular (condition number above
    :data:`FF_MAX_CONDITION`, e.g. a synthetic artifact): then the law runs without feed-forward.
    """
    cert = artifact.certificate
    t = cert.scaling
    t_inv = np.linalg.inv(t)
    a_phys = np.einsum("ij,mkjl,lp->mkip", t, cert.a, t_inv)
    out = np.empty((*a_phys.shape[:2], len(FF_ROWS), len(FF_ROWS)))
    rows = list(FF_ROWS)
    for m in range(a_phys.shape[0]):
        for k in range(a_phys.shape[1]):
            a = a_phys[m, k]
            cols = [a[:N_STATES, c] for c in FF_COLUMNS] + [a[:N_STATES, IDX_XU], a[:N_STATES, IDX_XU + 2]]
            out[m, k] = np.column_stack(cols)[rows]
    if not np.all(np.isfinite(out)) or float(np.max(np.linalg.cond(out))) > FF_MAX_CONDITION:
        return None
    return out


def feedforward_deviation(matrices: FloatArray, lam: FloatArray, altitude_rate_ftps: float,
                          velocity_rate_ftps2: float) -> FloatArray:
    """[d_alpha, d_theta, d_eta1, d_eta2, d_phi, d_delta_e] for a reference climbing and accelerating.

    ``matrices`` is one mode's (6, 6, 6) of :func:`feedforward_matrices`, ``lam`` its weights
    (eq. 4). Zero when both rates are zero.
    """
    n = len(FF_ROWS)
    if altitude_rate_ftps == 0.0 and velocity_rate_ftps2 == 0.0:
        return np.zeros(n)
    # weights times the vertex matrices as one (6,) @ (6, 36) product: on the control step's path,
    # a fifth of the cost of tensordot
    m = (lam @ matrices.reshape(len(lam), n * n)).reshape(n, n)
    rhs = np.zeros(n)
    rhs[0], rhs[1] = altitude_rate_ftps, velocity_rate_ftps2
    return cast(FloatArray, np.linalg.solve(m, rhs))


def switching_rule(artifact: GainsArtifact, config: ControllerConfig) -> SwitchingRule:
    """The supervisor's rule for an artifact: its method's class, its tau_i and Q, the config's T."""
    kind = METHOD_RULES[artifact.method]
    params = DwellParameters(
        dwell_time_s=tuple(artifact.dwell_time_s), period_s=config.persistence_period_s,
        q_max=artifact.q_max, initial_dwell_satisfied=config.initial_dwell_satisfied,
    )
    return SwitchingRule(kind, params)


def controller_description(artifact: GainsArtifact, control_period_s: float) -> dict[str, Any]:
    """What ``hsv/<vehicle>/fc/config`` serves for a controller flying ``artifact`` at ``control_period_s``
    (:mod:`interfaces.topics`): the method, the modes and their dwell times, the switching rule, the
    control period, the input limits and the envelope. The Python controller's and, built from the
    same artifact by the relay, the C controller's (``hsv gs relay``)."""
    rule = switching_rule(artifact, ControllerConfig(control_period_s=control_period_s))
    lim = artifact.input_limits
    env = artifact.partitions.envelope
    return {
        "method": artifact.method,
        "n_modes": artifact.n_modes,
        "dwell_time_s": list(artifact.dwell_time_s),
        "switching": {"rule": rule.kind, "persistence_period_s": rule.params.period_s,
                      "q_max": rule.params.q_max,
                      "initial_dwell_satisfied": rule.params.initial_dwell_satisfied,
                      "tau_s": [rule.dwell_for(i) for i in range(artifact.n_modes)]},
        "control_period_s": control_period_s,
        "input_limits": {"phi_min": lim.phi_min, "phi_max": lim.phi_max,
                         "delta_e_min_rad": lim.delta_e_min_rad, "delta_e_max_rad": lim.delta_e_max_rad},
        "envelope": {"velocity_min_ftps": env.velocity_min_ftps, "velocity_max_ftps": env.velocity_max_ftps,
                     "altitude_min_ft": env.altitude_min_ft, "altitude_max_ft": env.altitude_max_ft},
    }


class SwitchedLPVController:
    """Switched-LPV tracking controller of Zhang et al. (2019), Fig. 4, flying a gains artifact.

    Parameters
    ----------
    artifact : GainsArtifact
        Certified gains, partitions, trim table, filter and input limits.
    config : ControllerConfig
        Control period, prefilter, anti-windup, persistence period.
    """

    def __init__(self, artifact: GainsArtifact, config: ControllerConfig | None = None) -> None:
        self.artifact = artifact
        self.config = config if config is not None else ControllerConfig()
        h = self.config.control_period_s
        self.law = SwitchedLPVLaw(artifact.gains_physical, artifact.domains)
        filt = artifact.actuator_filter
        self._a_d, self._b_d, self._c_avg, self._d_avg = discretise_filter(filt.a_u, filt.b_u, filt.c_u, h)
        self.rule = switching_rule(artifact, self.config)
        self.supervisor = Supervisor(artifact.partitions, self.rule)
        self.prefilter = ReferencePrefilter(self.config.prefilter, h)
        lim = artifact.input_limits
        self._lo = (lim.phi_min, lim.delta_e_min_rad)
        self._hi = (lim.phi_max, lim.delta_e_max_rad)
        tt = artifact.trim_table
        self._trim_norm = (tt.v_center_ftps, 1.0 / tt.v_scale_ftps, tt.h_center_ft, 1.0 / tt.h_scale_ft)
        self._trim_coef = np.array(tt.coefficients, dtype=float)
        self._trim_rows = [tuple(row) for row in self._trim_coef.tolist()]
        cert = artifact.certificate
        t_inv = np.linalg.inv(cert.scaling)
        self._lyap = np.array([t_inv.T @ np.linalg.inv(x) @ t_inv for x in cert.x])
        sched = artifact.schedule
        level_gains = [artifact.gains_physical] if sched is None else [lv.gains for lv in sched.levels]
        fused = [self._fused_matrices(g) for g in level_gains]
        self._stacks = [f[0] for f in fused]
        self._filter_v = fused[0][1]
        self._k_xe = [f[2] for f in fused]
        # the schedule's certified sets as one (n_levels n, n) matrix: P_l x_r for every level in one product
        self._entry = 1.0 if sched is None else sched.entry_value
        self._p_stack = None if sched is None else sched.lyapunov_stack().reshape(-1, len(SCHEDULE_STATES))
        self._n_levels = len(level_gains)
        self._level = 0
        # rows of the fused matrices: 2 per vertex, then the filter's [f_avg; x_u(k+1)], then P_i
        self._filter_row = N_VERTICES * self.law.n_inputs
        self._lyap_row = self._stacks[0][0].shape[0] - self.law.n_states
        # the tail of x_cl: x_e = integral of (y - y_r) and x_u = actuator filter state, with views
        # _x_e and _x_u (written in place by flight_controller.process.bumpless_reset)
        self._tail = np.zeros(self.law.n_states - IDX_XE)
        self._x_e = self._tail[:IDX_XU - IDX_XE]
        self._x_u = self._tail[IDX_XU - IDX_XE:]
        self._trim_key: tuple[float, float] | None = None
        self._eq = (0.0, 0.0, 0.0, 0.0, 0.0, 0.0)
        self._u_eq = (0.0, 0.0)
        self._ff = feedforward_matrices(artifact) if self.config.reference_feedforward else None

    def _fused_matrices(self, gains: FloatArray) -> tuple[list[FloatArray], list[tuple[float, float]],
                                                          list[tuple[tuple[float, ...], ...]]]:
        """Per mode, everything of one step that is linear in x_cl as one matrix (one product per step).

        Rows of mode i's (12 + 2 + n_u + 15, 15) matrix: the six vertex gains K_ik (row 2k + j:
        input j of vertex k; the law weighs these six products, eq. 14), the filter's response
        to its own state ([C_avg; A_d] x_u of [f_avg; x_u(k+1)] = [C_avg D_avg; A_d B_d] [x_u; v]),
        and P_i (the Lyapunov value x_cl' P_i x_cl). Also returns the filter's response to v
        per row ([D_avg; B_d] as pairs) and, per mode, the six vertex gains of (input j, integrator
        state c) for (j, c) = (0, H), (0, V), (1, H), (1, V) (the anti-windup test). ``gains`` are one
        level's (modes, 6, 2, 15).
        """
        n_u = self._a_d.shape[0]
        n_modes, n_vert, n_in, n_cl = gains.shape
        x_part = np.zeros((n_in + n_u, n_cl))
        x_part[:n_in, IDX_XU:] = self._c_avg
        x_part[n_in:, IDX_XU:] = self._a_d
        v_part = np.vstack([self._d_avg, self._b_d])
        stacks = [np.ascontiguousarray(np.vstack([gains[i].reshape(n_vert * n_in, n_cl), x_part, self._lyap[i]]))
                  for i in range(n_modes)]
        k_xe = [tuple(tuple(gains[i, :, j, c].tolist()) for j in range(n_in) for c in (IDX_XE, IDX_XE + 1))
                for i in range(n_modes)]
        return stacks, [(float(r[0]), float(r[1])) for r in v_part], k_xe

    # ------------------------------------------------------------------ reference

    def equilibrium(self, velocity_ftps: float, altitude_ft: float) -> tuple[FloatArray, tuple[float, float]]:
        """(x_eq, u_eq) at (V, H) from the artifact's trim table (same as ``GainsArtifact.trim_at``)."""
        alpha, phi, de, eta1, eta2 = self._trim(velocity_ftps, altitude_ft)
        x = np.zeros(N_STATES)
        x[0], x[1], x[2], x[3], x[5], x[7] = altitude_ft, velocity_ftps, alpha, alpha, eta1, eta2
        return x, (phi, de)

    def _trim(self, velocity_ftps: float, altitude_ft: float) -> tuple[float, float, float, float, float]:
        """[alpha_rad, phi, delta_e_rad, eta1, eta2] of the trim table at (V, H), as Python floats."""
        vc, iv, hc, ih = self._trim_norm
        v = (velocity_ftps - vc) * iv
        hh = (altitude_ft - hc) * ih
        v2, vh = v * v, v * hh
        alpha, phi, de, eta1, eta2 = [c0 + c1 * v + c2 * v2 + c3 * hh + c4 * vh
                                      for c0, c1, c2, c3, c4 in self._trim_rows]
        return alpha, phi, de, eta1, eta2

    def reset(self, t_s: float, x: Sequence[float] | FloatArray, *,
              reference: tuple[float, float] | None = None) -> None:
        """Start at time ``t_s`` in state ``x``: filter and integrator at zero, mode from the partition.

        The reference (prefilter state and target) starts at the current (H, V), or at
        ``reference`` = (altitude_ft, velocity_ftps) when given (dispersed Monte Carlo starts).
        """
        xs = self._checked(x)
        altitude_ft, velocity_ftps = xs[0], xs[1]
        if reference is None:
            self.prefilter.reset(altitude_ft, velocity_ftps)
        else:
            self.prefilter.reset(float(reference[0]), float(reference[1]))
        self._tail[:] = 0.0
        self._trim_key = None
        self._level = 0
        self.supervisor.reset(t_s, velocity_ftps, altitude_ft)

    def set_reference(self, altitude_ft: float, velocity_ftps: float, *, rate_limited: bool = False) -> str | None:
        """Command a new reference; None when accepted, else the reason (the reference is unchanged).

        ``rate_limited`` shapes this command with the pure rate limiter instead of the
        configured prefilter.
        """
        why = self.artifact.partitions.envelope.why_outside(velocity_ftps, altitude_ft)
        if why is not None:
            return why
        self.prefilter.command(float(altitude_ft), float(velocity_ftps), rate_limited=rate_limited)
        return None

    # ------------------------------------------------------------------ step

    @staticmethod
    def _checked(x: Sequence[float] | FloatArray) -> list[float]:
        """The state as 9 Python floats; refuses a wrong length and NaN or infinity."""
        if isinstance(x, np.ndarray):
            if x.shape != (N_STATES,):
                raise ValueError(f"state must have {N_STATES} entries, got shape {x.shape}")
            xs = list(map(float, x.tolist()))
        else:
            xs = list(map(float, x))
            if len(xs) != N_STATES:
                raise ValueError(f"state must have {N_STATES} entries, got shape ({len(xs)},)")
        # a sum of finite numbers is finite unless it overflows: the entry-wise check runs only then
        if not math.isfinite(sum(xs)):
            bad = [i for i, v in enumerate(xs) if not math.isfinite(v)]
            if bad:
                raise NonFiniteStateError(f"state entries {bad} are not finite: {xs}")
        return xs

    def step(self, t_s: float, x: Sequence[float] | FloatArray) -> ControlOutput:
        """One control period at time ``t_s`` with measured state ``x``; see the module docstring.

        The products linear in x_cl (the six vertex gains, the filter's own response, P_i x_cl)
        are one matrix-vector product (:meth:`_fused_matrices`); the rest is scalar arithmetic
        on Python floats, which for a handful of numbers costs less than numpy's per-call overhead.
        """
        xs = self._checked(x)
        altitude_ft, velocity_ftps = xs[0], xs[1]
        h_r, v_r = self.prefilter.value
        key = (h_r, v_r)
        if key != self._trim_key:
            alpha, phi_eq, de_eq, eta1, eta2 = self._trim(v_r, h_r)
            self._eq = (h_r, v_r, alpha, alpha, eta1, eta2)
            self._u_eq = (phi_eq, de_eq)
            self._trim_key = key
        dec = self.supervisor.step(t_s, velocity_ftps, altitude_ft)
        mode = dec.mode
        lam = self.law.weights(mode, velocity_ftps, altitude_ft)
        eh, ev, ea, et, e1, e2 = self._eq
        u_eq_phi, u_eq_de = self._u_eq
        ff = self._ff
        if ff is not None:
            h_rate, v_rate = self.prefilter.altitude.rate, self.prefilter.velocity.rate
            if h_rate != 0.0 or v_rate != 0.0:
                da, dt, d1, d2, dp, dd = feedforward_deviation(ff[mode], np.asarray(lam), h_rate, v_rate).tolist()
                ea, et, e1, e2 = ea + da, et + dt, e1 + d1, e2 + d2
                u_eq_phi, u_eq_de = u_eq_phi + dp, u_eq_de + dd
        tail = self._tail.tolist()
        x_cl = [altitude_ft - eh, velocity_ftps - ev, xs[2] - ea, xs[3] - et, xs[4], xs[5] - e1, xs[6], xs[7] - e2,
                xs[8], *tail]
        x_arr = np.array(x_cl)
        level, level_value = self._select_level(x_arr)
        y = (self._stacks[level][mode] @ x_arr).tolist()
        l0, l1, l2, l3, l4, l5 = lam
        v0 = l0 * y[0] + l1 * y[2] + l2 * y[4] + l3 * y[6] + l4 * y[8] + l5 * y[10]
        v1 = l0 * y[1] + l1 * y[3] + l2 * y[5] + l3 * y[7] + l4 * y[9] + l5 * y[11]
        # [f_avg; x_u(k+1)] = [C_avg; A_d] x_u (rows 12..) + [D_avg; B_d] v
        n_v, n_p = self._filter_row, self._lyap_row
        out = [yr + d0 * v0 + d1 * v1 for yr, (d0, d1) in zip(y[n_v:n_p], self._filter_v, strict=True)]
        lyap = sum(map(operator.mul, x_cl, y[n_p:]))
        u_phi = u_eq_phi + out[0]
        u_de = u_eq_de + out[1]
        lo, hi = self._lo, self._hi
        phi, de, hi_phi, hi_de, lo_phi, lo_de = saturate_command(u_phi, u_de, lo[0], hi[0], lo[1], hi[1])

        h = self.config.control_period_s
        dxe_h = (altitude_ft - h_r) * h
        dxe_v = (velocity_ftps - v_r) * h
        frozen = False
        if self.config.anti_windup and (hi_phi or hi_de or lo_phi or lo_de):
            # dv_j = [K_i(rho)]_{j, x_e} dx_e with K_i(rho) = sum_k lambda_k K_ik
            k0h, k0v, k1h, k1v = (sum(map(operator.mul, lam, col)) for col in self._k_xe[level][mode])
            frozen = integrator_frozen(hi_phi, hi_de, lo_phi, lo_de, k0h * dxe_h + k0v * dxe_v,
                                       k1h * dxe_h + k1v * dxe_v)
        if not frozen:
            tail[0] += dxe_h
            tail[1] += dxe_v
        tail[IDX_XU - IDX_XE:] = out[2:]
        self._tail[:] = tail
        c_h, c_v = self.prefilter.target
        self.prefilter.advance()
        return ControlOutput(
            phi=phi, delta_e_rad=de, mode=mode, mode_proposed=dec.proposed, waiting=dec.waiting,
            weights=tuple(lam), switches=self.supervisor.switches, dwell_elapsed_s=dec.dwell_elapsed_s,
            lyapunov=lyap, reference_altitude_ft=h_r, reference_velocity_ftps=v_r,
            commanded_altitude_ft=c_h, commanded_velocity_ftps=c_v,
            saturated_phi=hi_phi or lo_phi, saturated_delta_e=hi_de or lo_de,
            integrator_frozen=frozen, filter_input=(v0, v1), t_portion_switches=dec.t_portion_switches,
            t_portion_elapsed_s=dec.t_portion_elapsed_s, switch_allowed=self.supervisor.may_switch(t_s),
            level=level, level_value=level_value,
        )

    def _select_level(self, x_cl: FloatArray) -> tuple[int, float]:
        """The level to fly (:func:`interfaces.schedule.select_level`) and its x' P_l x (0 and 0 without schedule)."""
        if self._p_stack is None:
            return 0, 0.0
        x_r = x_cl[list(SCHEDULE_STATES)]
        values = ((self._p_stack @ x_r).reshape(self._n_levels, -1) @ x_r).tolist()
        self._level = select_level(values, self._level, self._entry)
        return self._level, values[self._level]

    # ------------------------------------------------------------------ introspection

    @property
    def integrator(self) -> FloatArray:
        """x_e = integral of (y - y_r), [ft s, ft]."""
        return self._x_e.copy()

    @property
    def filter_state(self) -> FloatArray:
        """x_u = [f_phi, f_phi_dot, f_de, f_de_dot]."""
        return self._x_u.copy()
