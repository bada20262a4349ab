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

import numpy as np
from numpy.typing import NDArray

from interfaces.weights import N_VERTICES, PolytopeDomain

FloatArray = NDArray[np.float64]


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


def bernstein_weights_into(t: float, s: float) -> list[float]:
    """The six tensor-product Bernstein weights as a list (same order as ``interfaces.weights``)."""
    u = 1.0 - t
    r = 1.0 - s
    b0, b1, b2 = u * u, 2.0 * t * u, t * t
    return [b0 * r, b0 * s, b1 * r, b1 * s, b2 * r, b2 * s]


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
        self._boxes = [(d.velocity_lo_ftps, 1.0 / (d.velocity_hi_ftps - d.velocity_lo_ftps),
                        d.altitude_lo_ft, 1.0 / (d.altitude_hi_ft - d.altitude_lo_ft)) for d in self.domains]

    def weights(self, mode: int, velocity_ftps: float, altitude_ft: float) -> list[float]:
        """lambda_k(V, H) of ``mode`` with (V, H) clipped to the mode's domain."""
        v0, iv, h0, ih = self._boxes[mode]
        t = (velocity_ftps - v0) * iv
        s = (altitude_ft - h0) * ih
        t = 0.0 if t < 0.0 else (1.0 if t > 1.0 else t)
        s = 0.0 if s < 0.0 else (1.0 if s > 1.0 else s)
        return bernstein_weights_into(t, s)

    def gain(self, mode: int, weights: Sequence[float]) -> FloatArray:
        """K_i(rho) = sum_k lambda_k K_ik, shape (2, 15)."""
        k: FloatArray = (np.asarray(weights) @ self._flat[mode]).reshape(self.n_inputs, self.n_states)
        return k

    def output(self, mode: int, weights: Sequence[float], x_cl: FloatArray) -> FloatArray:
        """The filter input v = K_i(rho) x_cl, shape (2,)."""
        out: FloatArray = self.gain(mode, weights) @ x_cl
        return out
