"""The switched-LPV state-feedback law and the exact discretisation of the actuator filter.

Law (Zhang et al. 2019, eq. 14): in mode i at the scheduling point rho = (V, H),

    v = K_i(rho) x_cl,    K_i(rho) = sum_k lambda_k(rho) K_ik,

with the tensor-product Bernstein weights lambda_k of the mode's polytope (eq. 4; (V, H)
clipped to the mode's domain, so that a mode kept outside its partition uses the nearest
point of its polytope) and x_cl = [x - x_eq, x_e, x_u] (MODEL.md section 3). The output v
is the input of the actuator filter f'' = -omega_n^2 f - 2 zeta omega_n f' + omega_n^2 v.

The filter runs in the controller at the control period h with v held over the period
(zero-order hold), discretised exactly with a matrix exponential (Van Loan's block form):

    x_u(k+1) = A_d x_u(k) + B_d v(k),
    f_avg(k) = (1/h) int_0^h f(t_k + s) ds = C_avg x_u(k) + D_avg v(k).

The plant receives u_eq + f_avg, held over the period: the piecewise-constant input with
the same integral as the continuous filter output over every period.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from typing import Any

import numpy as np

from interfaces.arrays import FloatArray
from interfaces.schedule import SCHEDULE_STATES, select_level
from interfaces.weights import N_VERTICES, PolytopeDomain


def expm(a: FloatArray) -> FloatArray:
    """Matrix exponential by scaling and squaring with a Taylor series (small, dense matrices).

    The matrix is scaled by 2^-s until its 1-norm is below 0.5, the series is summed to
    machine precision (at most 30 terms) and squared back s times.
    """
    a = np.asarray(a, dtype=float)
    norm = float(np.max(np.sum(np.abs(a), axis=0))) if a.size else 0.0
    s = max(0, math.ceil(math.log2(norm / 0.5))) if norm > 0.5 else 0
    m = a / (2.0**s)
    out = np.eye(a.shape[0])
    term = np.eye(a.shape[0])
    for k in range(1, 31):
        term = term @ m / k
        out = out + term
        if float(np.max(np.abs(term))) < 1e-18 * max(1.0, float(np.max(np.abs(out)))):
            break
    for _ in range(s):
        out = out @ out
    return out


def discretise_filter(a_u: FloatArray, b_u: FloatArray, c_u: FloatArray, period_s: float,
                      ) -> tuple[FloatArray, FloatArray, FloatArray, FloatArray]:
    """Exact ZOH discretisation of the actuator filter plus its period-average output.

    Parameters
    ----------
    a_u, b_u, c_u : ndarray
        x_u' = a_u x_u + b_u v, f = c_u x_u (shapes (n, n), (n, m), (p, n)).
    period_s : float
        The control period h over which v is held.

    Returns
    -------
    a_d, b_d, c_avg, d_avg : ndarray
        x_u(k+1) = a_d x_u + b_d v, f_avg = c_avg x_u + d_avg v.
    """
    n, m = b_u.shape
    p = c_u.shape[0]
    big = np.zeros((n + m + p, n + m + p))
    big[:n, :n] = a_u
    big[:n, n:n + m] = b_u
    big[n + m:, :n] = c_u
    e = expm(big * period_s)
    a_d = e[:n, :n]
    b_d = e[:n, n:n + m]
    c_avg = e[n + m:, :n] / period_s
    d_avg = e[n + m:, n:n + m] / period_s
    return a_d, b_d, c_avg, d_avg


def bernstein_weights(t: float, s: float) -> tuple[float, float, float, float, float, float]:
    """The six tensor-product Bernstein weights of eq. (4) at normalised (t, s) in [0, 1]^2."""
    u = 1.0 - t
    r = 1.0 - s
    b0, b1, b2 = u * u, 2.0 * t * u, t * t
    return b0 * r, b0 * s, b1 * r, b1 * s, b2 * r, b2 * s


def clipped_weights(velocity_ftps: float, altitude_ft: float, v_lo: float, inv_v_width: float, h_lo: float,
                    inv_h_width: float) -> tuple[float, float, float, float, float, float]:
    """lambda_k(V, H) of eq. (4) on a mode's box (lower corner, inverse widths), (V, H) clipped to the box."""
    t = (velocity_ftps - v_lo) * inv_v_width
    s = (altitude_ft - h_lo) * inv_h_width
    t = 0.0 if t < 0.0 else (1.0 if t > 1.0 else t)
    s = 0.0 if s < 0.0 else (1.0 if s > 1.0 else s)
    return bernstein_weights(t, s)


def saturate_command(u_phi: float, u_de: float, phi_lo: float, phi_hi: float, de_lo: float, de_hi: float,
                     ) -> tuple[float, float, bool, bool, bool, bool]:
    """(phi, delta_e, above_phi, above_de, below_phi, below_de): the command clipped to the input limits."""
    return (min(max(u_phi, phi_lo), phi_hi), min(max(u_de, de_lo), de_hi),
            u_phi > phi_hi, u_de > de_hi, u_phi < phi_lo, u_de < de_lo)


def integrator_frozen(above_phi: bool, above_de: bool, below_phi: bool, below_de: bool, dv_phi: float,
                      dv_de: float) -> bool:
    """Conditional integration: freeze x_e when its step dv = K_xe dx_e pushes a saturated input further out."""
    return ((above_phi and dv_phi > 0.0) or (below_phi and dv_phi < 0.0)
            or (above_de and dv_de > 0.0) or (below_de and dv_de < 0.0))


class SwitchedLPVLaw:
    """v = sum_k lambda_k(V, H) K_ik x_cl for the active mode i (eq. 14).

    Parameters
    ----------
    gains : ndarray, shape (n_modes, 6, 2, 15)
        Vertex gains K_ik in physical coordinates.
    domains : sequence of PolytopeDomain
        Each mode's polytope box.
    """

    def __init__(self, gains: FloatArray, domains: Sequence[PolytopeDomain]) -> None:
        g = np.asarray(gains, dtype=float)
        if g.ndim != 4 or g.shape[1] != N_VERTICES or g.shape[0] != len(domains):
            raise ValueError(f"gains of shape {g.shape} do not match {len(domains)} modes x {N_VERTICES} vertices")
        self.n_modes = g.shape[0]
        self.n_inputs = g.shape[2]
        self.n_states = g.shape[3]
        self.gains: FloatArray = g.copy()
        """K_ik, shape (n_modes, 6, n_inputs, n_states) (a copy of the argument)."""
        self._flat = self.gains.reshape(self.n_modes, N_VERTICES, self.n_inputs * self.n_states)
        self.domains = tuple(domains)
        self.boxes = tuple((d.velocity_lo_ftps, 1.0 / (d.velocity_hi_ftps - d.velocity_lo_ftps),
                            d.altitude_lo_ft, 1.0 / (d.altitude_hi_ft - d.altitude_lo_ft)) for d in self.domains)
        """Per mode (V_lo, 1 / V width, H_lo, 1 / H width): the arguments of :func:`clipped_weights`."""

    def weights(self, mode: int, velocity_ftps: float, altitude_ft: float) -> list[float]:
        """lambda_k(V, H) of ``mode`` with (V, H) clipped to the mode's domain."""
        v0, iv, h0, ih = self.boxes[mode]
        return list(clipped_weights(velocity_ftps, altitude_ft, v0, iv, h0, ih))

    def gain(self, mode: int, weights: Sequence[float]) -> FloatArray:
        """K_i(rho) = sum_k lambda_k K_ik, shape (2, 15)."""
        k: FloatArray = (np.asarray(weights) @ self._flat[mode]).reshape(self.n_inputs, self.n_states)
        return k

    def output(self, mode: int, weights: Sequence[float], x_cl: FloatArray) -> FloatArray:
        """The filter input v = K_i(rho) x_cl, shape (2,)."""
        out: FloatArray = self.gain(mode, weights) @ x_cl
        return out


# ---------------------------------------------------------------- the law's step on arrays (compiled form)
#
# The functions below take plain scalars and arrays and loop explicitly: the interpreter runs them
# (tests), and the campaign kernel (hsv.campaign.kernel) and the batch controller
# (hsv.batch_controller) compile them with numba (plant_sim.jit.compile_functions), so a campaign
# flies this code (control_step, the law's whole step after the supervisor). The Python controller
# (flight_controller.controller) runs the same steps with numpy products fused per mode; the tests
# hold the two equal to round-off (tests/test_campaign.py).

Weights = tuple[float, float, float, float, float, float]


def solve_feedforward(m: Any, altitude_rate_ftps: float, velocity_rate_ftps2: float,
                      ) -> tuple[float, float, float, float, float, float]:
    """Solve m d = [H_r', V_r', 0, 0, 0, 0] (6 x 6, Gaussian elimination with partial pivoting); m is overwritten."""
    b = np.zeros(6)
    b[0], b[1] = altitude_rate_ftps, velocity_rate_ftps2
    for col in range(6):
        piv = col
        best = abs(m[col, col])
        for r in range(col + 1, 6):
            if abs(m[r, col]) > best:
                best, piv = abs(m[r, col]), r
        if piv != col:
            for c in range(6):
                m[col, c], m[piv, c] = m[piv, c], m[col, c]
            b[col], b[piv] = b[piv], b[col]
        for r in range(col + 1, 6):
            f = m[r, col] / m[col, col]
            for c in range(col, 6):
                m[r, c] -= f * m[col, c]
            b[r] -= f * b[col]
    d = np.zeros(6)
    for r in range(5, -1, -1):
        acc = b[r]
        for c in range(r + 1, 6):
            acc -= m[r, c] * d[c]
        d[r] = acc / m[r, r]
    return d[0], d[1], d[2], d[3], d[4], d[5]


def feedforward_step(ff: Any, mode: int, lam: Weights, altitude_rate_ftps: float, velocity_rate_ftps2: float,
                     work: Any) -> tuple[float, float, float, float, float, float]:
    """[d_alpha, d_theta, d_eta1, d_eta2, d_phi, d_delta_e] of the feed-forward
    (:func:`flight_controller.controller.feedforward_deviation`): the six vertex matrices ``ff[mode]``
    (``ff`` (M, 6, 6, 6)) weighted by ``lam``, solved; ``work`` is a (6, 6) scratch matrix."""
    l0, l1, l2, l3, l4, l5 = lam
    for r in range(6):
        for q in range(6):
            work[r, q] = (l0 * ff[mode, 0, r, q] + l1 * ff[mode, 1, r, q] + l2 * ff[mode, 2, r, q]
                          + l3 * ff[mode, 3, r, q] + l4 * ff[mode, 4, r, q] + l5 * ff[mode, 5, r, q])
    return solve_feedforward(work, altitude_rate_ftps, velocity_rate_ftps2)


def quadratic_upper(r: Any, level: int, x_cl: Any) -> float:
    """x_r' P_l x_r = |R_l x_r|^2 with R_l = ``r[level]`` the upper Cholesky factor of P_l and x_r the
    schedule's states :data:`interfaces.schedule.SCHEDULE_STATES` of ``x_cl`` (half the products of x' P x)."""
    n = len(SCHEDULE_STATES)
    acc = 0.0
    for a in range(n):
        row = 0.0
        for b in range(a, n):
            row += r[level, a, b] * x_cl[SCHEDULE_STATES[b]]
        acc += row * row
    return acc


def scheduled_level(lyap_upper: Any, entry_value: float, x_cl: Any, level: int, values: Any) -> int:
    """The gain level to fly (:func:`interfaces.schedule.select_level`) from the levels' x_r' P_l x_r.

    ``lyap_upper`` (L, n, n): the upper Cholesky factors R_l of P_l = R_l' R_l; ``x_cl`` the
    closed-loop state (x_r its schedule's states, :func:`quadratic_upper`); ``values`` (L,)
    scratch. select_level reads the outer levels' values only when the state has left the active
    level's set: inside it, only the active and the inner levels' forms are evaluated.
    """
    values[level] = quadratic_upper(lyap_upper, level, x_cl)
    lo = 0 if values[level] > 1.0 else level
    for q in range(lo):
        values[q] = math.inf
    for q in range(lo, values.shape[0]):
        if q != level:
            values[q] = quadratic_upper(lyap_upper, q, x_cl)
    return select_level(values, level, entry_value)


def stacked_filter(a_d: Any, b_d: Any, c_avg: Any, d_avg: Any) -> Any:
    """The filter's discretisation (:func:`discretise_filter`) as one (6, 6) map [f_avg; x_u(k+1)] =
    [C_avg D_avg; A_d B_d] [x_u; v], the form :func:`control_step` reads."""
    fm = np.empty((6, 6))
    for r in range(2):
        for q in range(4):
            fm[r, q] = c_avg[r, q]
        for q in range(2):
            fm[r, 4 + q] = d_avg[r, q]
    for r in range(4):
        for q in range(4):
            fm[2 + r, q] = a_d[r, q]
        for q in range(2):
            fm[2 + r, 4 + q] = b_d[r, q]
    return fm


def step_scratch(n_levels: int) -> tuple[Any, Any, Any]:
    """The scratch arrays of :func:`control_step`: the levels' values, K(rho) (2, 15) and the
    feed-forward's (6, 6), allocated once by a caller that steps many times."""
    return np.empty(n_levels), np.empty((2, 15)), np.empty((6, 6))


def control_step(x_cl: Any, ref: Any, k: int, mode: int, lam_dom: Any, ff: Any, ff_on: bool, gains: Any, lyap: Any,
                 entry_value: float, level: int, fm: Any, lim: Any, anti_windup: bool, h: float, values: Any,
                 k_work: Any, m_work: Any) -> tuple[float, float, bool, int]:
    """One control period of the law after the supervisor, in the active ``mode``: the compiled form of
    :meth:`flight_controller.controller.SwitchedLPVController.step` (module docstring).

    The weights lambda_k(V, H) of eq. (4) at the measured (V, H), clipped to the mode's box
    (:func:`clipped_weights`); the equilibrium x_eq = (H_r, V_r, alpha, theta = alpha, 0, eta1, 0,
    eta2, 0), u_eq and, with the feed-forward on and the reference moving, its climb and
    acceleration deviation (:func:`feedforward_step`); x_cl = [x - x_eq, x_e, x_u]; the gain level
    l (:func:`scheduled_level` on the schedule's states, when there are levels to choose from);
    v = K^l_i(rho) x_cl with K^l_i(rho) = sum_k lambda_k K^l_ik (eq. 14); u = u_eq + f_avg with
    f_avg = C_avg x_u + D_avg v, clipped to the input limits (:func:`saturate_command`); x_e + dx_e
    with dx_e = (H - H_r, V - V_r) h unless :func:`integrator_frozen`; A_d x_u + B_d v.

    The campaign kernel inlines it in its hot loop, where every array view and every array handed
    down one more call costs reference counting: the tables are passed whole with their indices
    (``ref`` and ``k``, ``ff`` and ``mode``), the filter as one map and x_cl carries the state in
    and out.

    Parameters
    ----------
    x_cl : ndarray, shape (15,)
        In: [x; x_e; x_u], the measured state and the integrator and filter states. Out: [x - x_eq;
        x_e; x_u] with x_e and x_u those of the next period.
    ref : ndarray, shape (K, >= 9)
        The reference table; row ``k`` is H_r, V_r, H_r', V_r', alpha_eq, phi_eq, de_eq, eta1_eq,
        eta2_eq (:data:`hsv.campaign.kernel.N_REF`).
    k : int
        The row of ``ref`` to fly.
    mode : int
        The active mode (the supervisor's decision).
    lam_dom : ndarray, shape (M, 4)
        Per mode the box of :func:`clipped_weights` (V_lo, 1 / V width, H_lo, 1 / H width).
    ff : ndarray, shape (M, 6, 6, 6)
        The feed-forward's vertex matrices, used when ``ff_on`` and H_r' or V_r' is not zero.
    ff_on : bool
    gains : ndarray, shape (L, M, 6, 2, 15)
        The vertex gains K^l_ik per level and mode.
    lyap : ndarray, shape (L, 11, 11)
        The upper Cholesky factors R_l of the levels' P_l = R_l' R_l (:func:`scheduled_level`).
    entry_value : float
        The schedule's inward threshold (:func:`interfaces.schedule.select_level`).
    level : int
        The level flown in the last period.
    fm : ndarray, shape (6, 6)
        The filter's discretisation, :func:`stacked_filter`.
    lim : ndarray, shape (4,)
        [phi_lo, phi_hi, de_lo, de_hi].
    anti_windup : bool
        Conditional integration on.
    h : float
        The control period (s).
    values, k_work, m_work : ndarray
        Scratch, :func:`step_scratch` of the number of levels L.

    Returns
    -------
    (phi, delta_e, saturated, level)
        The clipped command, whether it was clipped, and the level flown.
    """
    h_r, v_r, h_rate, v_rate = ref[k, 0], ref[k, 1], ref[k, 2], ref[k, 3]
    lam = clipped_weights(x_cl[1], x_cl[0], lam_dom[mode, 0], lam_dom[mode, 1], lam_dom[mode, 2], lam_dom[mode, 3])
    ea, u_eq_phi, u_eq_de, e1q, e2q = ref[k, 4], ref[k, 5], ref[k, 6], ref[k, 7], ref[k, 8]
    et = ea
    if ff_on and (h_rate != 0.0 or v_rate != 0.0):
        da, dth, d1, d2, dp, dd = feedforward_step(ff, mode, lam, h_rate, v_rate, m_work)
        ea, et, e1q, e2q = ea + da, et + dth, e1q + d1, e2q + d2
        u_eq_phi, u_eq_de = u_eq_phi + dp, u_eq_de + dd
    x_cl[0] -= h_r
    x_cl[1] -= v_r
    x_cl[2] -= ea
    x_cl[3] -= et
    x_cl[5] -= e1q
    x_cl[7] -= e2q
    if gains.shape[0] > 1:
        level = scheduled_level(lyap, entry_value, x_cl, level, values)
    # eq. (14): K^l_i(rho) and v
    l0, l1, l2, l3, l4, l5 = lam
    for r in range(2):
        for q in range(15):
            k_work[r, q] = (l0 * gains[level, mode, 0, r, q] + l1 * gains[level, mode, 1, r, q]
                            + l2 * gains[level, mode, 2, r, q] + l3 * gains[level, mode, 3, r, q]
                            + l4 * gains[level, mode, 4, r, q] + l5 * gains[level, mode, 5, r, q])
    v0 = 0.0
    v1 = 0.0
    for q in range(15):
        v0 += k_work[0, q] * x_cl[q]
        v1 += k_work[1, q] * x_cl[q]
    # the filter's period average, saturation, conditional integration, the filter's next state
    xu0, xu1, xu2, xu3 = x_cl[11], x_cl[12], x_cl[13], x_cl[14]
    f0 = fm[0, 0] * xu0 + fm[0, 1] * xu1 + fm[0, 2] * xu2 + fm[0, 3] * xu3 + fm[0, 4] * v0 + fm[0, 5] * v1
    f1 = fm[1, 0] * xu0 + fm[1, 1] * xu1 + fm[1, 2] * xu2 + fm[1, 3] * xu3 + fm[1, 4] * v0 + fm[1, 5] * v1
    phi, de, hi0, hi1, lo0, lo1 = saturate_command(u_eq_phi + f0, u_eq_de + f1, lim[0], lim[1], lim[2], lim[3])
    saturated = hi0 or hi1 or lo0 or lo1
    dxe_h, dxe_v = x_cl[0] * h, x_cl[1] * h
    frozen = anti_windup and saturated and integrator_frozen(
        hi0, hi1, lo0, lo1, k_work[0, 9] * dxe_h + k_work[0, 10] * dxe_v, k_work[1, 9] * dxe_h + k_work[1, 10] * dxe_v)
    if not frozen:
        x_cl[9], x_cl[10] = x_cl[9] + dxe_h, x_cl[10] + dxe_v
    for r in range(4):
        x_cl[11 + r] = (fm[2 + r, 0] * xu0 + fm[2 + r, 1] * xu1 + fm[2 + r, 2] * xu2 + fm[2 + r, 3] * xu3
                        + fm[2 + r, 4] * v0 + fm[2 + r, 5] * v1)
    return phi, de, saturated, level


COMPILED = ("bernstein_weights", "clipped_weights", "saturate_command", "integrator_frozen", "solve_feedforward",
            "feedforward_step", "quadratic_upper", "scheduled_level", "stacked_filter", "step_scratch",
            "control_step")
"""The functions the campaign kernel and the batch controller compile (callees first;
:func:`plant_sim.jit.compile_functions`)."""
