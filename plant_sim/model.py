"""The nonlinear longitudinal model of the flexible hypersonic vehicle (Zhang et al. 2019, eq. 1).

Two paths evaluate the same equations:

* :class:`ScalarModel` -- plain Python floats, for the real-time loop (one state at a
  time; no numpy overhead). Its :meth:`ScalarModel.rk4_step` is the plant's integrator.
* :func:`derivatives_batch` -- numpy, state-major arrays of shape (9, N), for Monte
  Carlo runs, grids and complex-step linearization (complex dtype is supported).

State and input order are those of :mod:`interfaces.state`. Disturbances w1, w2
enter H' and V' additively (MODEL.md section 3). The flexible modes are driven by the
rigid body and do not feed back into it (paper eq. 1 and App. A).
"""

from __future__ import annotations

import math
from collections.abc import Callable, Sequence

import numpy as np
from numpy.typing import NDArray

from plant_sim.params import VehicleParams

ScalarState = list[float]
RhsFn = Callable[[Sequence[float], float, float, float, float], ScalarState]
StepFn = Callable[[Sequence[float], float, float, float, float, float], ScalarState]


def _make_rhs(p: VehicleParams) -> RhsFn:
    """Build the scalar right-hand side f(x, phi, delta_e, w1, w2) of eq. (1).

    Constants are bound as closure locals so that one evaluation does no attribute
    look-ups (the real-time loop evaluates it four times per RK4 step).
    """
    exp, sin, cos = math.exp, math.sin, math.cos
    rho0, h0, hs = p.rho0_slug_per_ft3, p.h0_ft, p.hs_ft
    mu_e, r_e = p.mu_earth_ft3_per_s2, p.r_earth_ft
    half_s = 0.5 * p.area_ft2_per_ft
    cbar, z_t = p.chord_ft, p.thrust_arm_ft
    inv_m, inv_iyy = 1.0 / p.mass_slug_per_ft, 1.0 / p.iyy_slugft2_per_ft
    cla, clde, cl0 = p.cl_alpha, p.cl_de, p.cl_0
    cda2, cda, cdde2, cdde, cd0 = p.cd_alpha2, p.cd_alpha, p.cd_de2, p.cd_de, p.cd_0
    cma2, cma, cm0, cmde = p.cm_alpha2, p.cm_alpha, p.cm_0, p.cm_de
    b1, b2, b3, b4, b5, b6, b7, b8 = p.b1, p.b2, p.b3, p.b4, p.b5, p.b6, p.b7, p.b8
    c1, k1 = 2.0 * p.zeta1 * p.omega1_rad_per_s, p.omega1_rad_per_s**2
    c2, k2 = 2.0 * p.zeta2 * p.omega2_rad_per_s, p.omega2_rad_per_s**2
    n1a2, n1a, n10 = p.n1_alpha2, p.n1_alpha, p.n1_0
    n2a2, n2a, n2de, n20 = p.n2_alpha2, p.n2_alpha, p.n2_de, p.n2_0
    inv_hs = 1.0 / hs

    def rhs(x: Sequence[float], phi: float, de: float, w1: float, w2: float) -> ScalarState:
        h, v, a, th, q, e1, e1d, e2, e2d = x
        qs = half_s * rho0 * exp((h0 - h) * inv_hs) * v * v
        r = r_e + h
        g = mu_e / (r * r)
        a2 = a * a
        lift = qs * (cla * a + clde * de + cl0)
        drag = qs * (cda2 * a2 + cda * a + cdde2 * de * de + cdde * de + cd0)
        thrust = (b1 * phi + b2) * a2 * a + (b3 * phi + b4) * a2 + (b5 * phi + b6) * a + (b7 * phi + b8)
        moment = z_t * thrust + qs * cbar * (cma2 * a2 + cma * a + cm0 + cmde * de)
        gam = th - a
        sg = sin(gam)
        return [
            v * sg + w1,
            (thrust * cos(a) - drag) * inv_m - g * sg + w2,
            (-thrust * sin(a) - lift) * inv_m / v + q + g * cos(gam) / v,
            q,
            moment * inv_iyy,
            e1d,
            -c1 * e1d - k1 * e1 + n1a2 * a2 + n1a * a + n10,
            e2d,
            -c2 * e2d - k2 * e2 + n2a2 * a2 + n2a * a + n2de * de + n20,
        ]

    return rhs


def _make_rk4(rhs: RhsFn) -> StepFn:
    """Build a classical fixed-step RK4 step with the inputs held over the step (ZOH)."""

    def rk4_step(x: Sequence[float], phi: float, de: float, w1: float, w2: float, dt: float) -> ScalarState:
        h2 = 0.5 * dt
        k1 = rhs(x, phi, de, w1, w2)
        x2 = [xi + h2 * ki for xi, ki in zip(x, k1, strict=True)]
        k2 = rhs(x2, phi, de, w1, w2)
        x3 = [xi + h2 * ki for xi, ki in zip(x, k2, strict=True)]
        k3 = rhs(x3, phi, de, w1, w2)
        x4 = [xi + dt * ki for xi, ki in zip(x, k3, strict=True)]
        k4 = rhs(x4, phi, de, w1, w2)
        s = dt / 6.0
        return [
            xi + s * (a + 2.0 * b + 2.0 * c + d)
            for xi, a, b, c, d in zip(x, k1, k2, k3, k4, strict=True)
        ]

    return rk4_step


class ScalarModel:
    """Scalar fast path of eq. (1): one state as 9 Python floats.

    Parameters
    ----------
    params : VehicleParams
        The vehicle.

    Attributes
    ----------
    rhs : callable
        ``rhs(x, phi, delta_e_rad, w1_ftps, w2_ftps2) -> list`` of the 9 derivatives.
    rk4_step : callable
        ``rk4_step(x, phi, delta_e_rad, w1_ftps, w2_ftps2, dt_s) -> list``, one RK4 step.
    """

    def __init__(self, params: VehicleParams) -> None:
        self.params = params
        self.rhs: RhsFn = _make_rhs(params)
        self.rk4_step: StepFn = _make_rk4(self.rhs)

    def integrate(
        self, x0: Sequence[float], phi: float, delta_e_rad: float, dt_s: float, n_steps: int,
        w1_ftps: float = 0.0, w2_ftps2: float = 0.0,
    ) -> ScalarState:
        """Integrate ``n_steps`` RK4 steps at constant input from ``x0``; return the final state."""
        if not dt_s > 0.0:
            raise ValueError(f"step must be positive, got {dt_s}")
        x = list(x0)
        step = self.rk4_step
        for _ in range(n_steps):
            x = step(x, phi, delta_e_rad, w1_ftps, w2_ftps2, dt_s)
        return x


def derivatives_batch(
    p: VehicleParams,
    x: NDArray[np.generic],
    u: NDArray[np.generic],
    w: NDArray[np.generic] | None = None,
) -> NDArray[np.generic]:
    """Vectorised eq. (1) on state-major arrays.

    Parameters
    ----------
    p : VehicleParams
        The vehicle.
    x : ndarray, shape (9, N)
        States, one column per trajectory (real or complex).
    u : ndarray, shape (2, N)
        Inputs [phi, delta_e].
    w : ndarray, shape (2, N), optional
        Disturbances [w1 (ft/s, on H'), w2 (ft/s^2, on V')].

    Returns
    -------
    ndarray, shape (9, N)
        The derivatives, same dtype as the promoted inputs.
    """
    h, v, a, th, q, e1, e1d, e2, e2d = x
    phi, de = u
    qs = (0.5 * p.area_ft2_per_ft * p.rho0_slug_per_ft3) * np.exp((p.h0_ft - h) / p.hs_ft) * v * v
    r = p.r_earth_ft + h
    g = p.mu_earth_ft3_per_s2 / (r * r)
    a2 = a * a
    lift = qs * (p.cl_alpha * a + p.cl_de * de + p.cl_0)
    drag = qs * (p.cd_alpha2 * a2 + p.cd_alpha * a + p.cd_de2 * de * de + p.cd_de * de + p.cd_0)
    thrust = ((p.b1 * phi + p.b2) * a + (p.b3 * phi + p.b4)) * a2 + (p.b5 * phi + p.b6) * a + (p.b7 * phi + p.b8)
    moment = p.thrust_arm_ft * thrust + (qs * p.chord_ft) * (p.cm_alpha2 * a2 + p.cm_alpha * a + p.cm_0 + p.cm_de * de)
    gam = th - a
    sg = np.sin(gam)
    inv_mv = 1.0 / (p.mass_slug_per_ft * v)
    out = np.empty(np.broadcast_shapes(x.shape, (9, np.shape(phi)[-1] if np.ndim(phi) else 1)),
                   dtype=np.result_type(x, u, float))
    out[0] = v * sg
    out[1] = (thrust * np.cos(a) - drag) / p.mass_slug_per_ft - g * sg
    out[2] = (-thrust * np.sin(a) - lift) * inv_mv + q + g * np.cos(gam) / v
    out[3] = q
    out[4] = moment / p.iyy_slugft2_per_ft
    out[5] = e1d
    out[6] = (-2.0 * p.zeta1 * p.omega1_rad_per_s) * e1d - p.omega1_rad_per_s**2 * e1 + (p.n1_alpha2 * a + p.n1_alpha) * a + p.n1_0
    out[7] = e2d
    out[8] = ((-2.0 * p.zeta2 * p.omega2_rad_per_s) * e2d - p.omega2_rad_per_s**2 * e2
              + (p.n2_alpha2 * a + p.n2_alpha) * a + p.n2_de * de + p.n2_0)
    if w is not None:
        out[0] += w[0]
        out[1] += w[1]
    return out


class BatchRK4:
    """Fixed-step RK4 over a batch of trajectories (state-major arrays, shape (9, N)).

    Parameters
    ----------
    params : VehicleParams
        The vehicle.
    """

    def __init__(self, params: VehicleParams) -> None:
        self.params = params

    def step(
        self, x: NDArray[np.float64], u: NDArray[np.float64], dt_s: float,
        w: NDArray[np.float64] | None = None,
    ) -> NDArray[np.float64]:
        """Advance every column of ``x`` by one RK4 step of ``dt_s`` at held inputs ``u``."""
        p = self.params
        k1 = derivatives_batch(p, x, u, w)
        k2 = derivatives_batch(p, x + (0.5 * dt_s) * k1, u, w)
        k3 = derivatives_batch(p, x + (0.5 * dt_s) * k2, u, w)
        k4 = derivatives_batch(p, x + dt_s * k3, u, w)
        k2 += k3
        k2 *= 2.0
        k2 += k1
        k2 += k4
        k2 *= dt_s / 6.0
        return np.asarray(x + k2, dtype=np.float64)

    def integrate(
        self, x0: NDArray[np.float64], u: NDArray[np.float64], dt_s: float, n_steps: int,
    ) -> NDArray[np.float64]:
        """Integrate ``n_steps`` steps at constant inputs; ``x0`` has shape (9, N)."""
        if not dt_s > 0.0:
            raise ValueError(f"step must be positive, got {dt_s}")
        x = np.array(x0, dtype=np.float64)
        for _ in range(n_steps):
            x = self.step(x, u, dt_s)
        return x
