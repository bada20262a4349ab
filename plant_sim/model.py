"""The nonlinear longitudinal model of the flexible hypersonic vehicle (Zhang et al. 2019, eq. 1).

Four paths evaluate the same equations (tests check they agree to round-off, the first two
to the bit):

* :class:`ScalarModel` -- plain Python floats, one state at a time: the pure-Python
  reference of the plant's integrator (:meth:`ScalarModel.rk4_step`).
* :class:`plant_sim.compiled.HeldRK4` -- the plant's integrator: the RK4 steps of one control
  period (input held, per-step disturbances) as one numba-compiled call with the scalar path's
  formulas in its order of operations and ``math.cos``, equal to it to the bit.
* :func:`derivatives_batch` -- numpy, state-major arrays of shape (9, N), for grids and
  complex-step linearization (complex dtype is supported).
* :class:`plant_sim.compiled.BatchRK4` -- fixed-step RK4 over (9, N) batches: a numba-compiled
  loop over the columns for real batches, the numpy kernel of :func:`derivatives_batch` for
  complex ones.

State and input order are those of :mod:`interfaces.state`. Disturbances w1, w2
enter H' and V' additively (MODEL.md section 3); a gust enters as the air-relative speed and
angle of attack of the aerodynamic and propulsive terms (docs/model.md section 7a). The flexible
modes are driven by the rigid body and do not feed back into it (paper eq. 1 and App. A).
"""

from __future__ import annotations

import math
from collections.abc import Callable, Sequence

import numpy as np
from numpy.typing import NDArray

from plant_sim.params import VehicleParams

ScalarState = list[float]
RhsFn = Callable[..., ScalarState]
StepFn = Callable[..., ScalarState]


def _make_scalar(p: VehicleParams) -> tuple[RhsFn, StepFn]:
    """Build the scalar right-hand side and RK4 step of eq. (1) for one vehicle.

    Constants are bound as closure locals so that an evaluation does no attribute
    look-ups, and the terms that depend only on the held input (thrust coefficients,
    the elevator parts of the coefficients) are formed once per step, not per stage.
    The RK4 step unpacks the state into locals and only builds a list for its result:
    the real-time loop calls it once per control period.

    Returns
    -------
    rhs, rk4_step : callable
        ``rhs(x, phi, delta_e, w1, w2, ug=0, ag=0) -> list`` and
        ``rk4_step(x, phi, delta_e, w1, w2, dt, ug=0, ag=0) -> list`` (classical RK4, inputs and
        gust held).
    """
    exp, sin, cos = math.exp, math.sin, math.cos
    h0, inv_hs = p.h0_ft, 1.0 / p.hs_ft
    mu_e, r_e = p.mu_earth_ft3_per_s2, p.r_earth_ft
    qs0 = 0.5 * p.area_ft2_per_ft * p.rho0_slug_per_ft3
    inv_m = 1.0 / p.mass_slug_per_ft
    zt_iyy, cbar_iyy = p.thrust_arm_ft / p.iyy_slugft2_per_ft, p.chord_ft / p.iyy_slugft2_per_ft
    cla, clde, cl0 = p.cl_alpha, p.cl_de, p.cl_0
    cda2, cda, cdde2, cdde, cd0 = p.cd_alpha2, p.cd_alpha, p.cd_de2, p.cd_de, p.cd_0
    cma2, cma, cm0, cmde = p.cm_alpha2, p.cm_alpha, p.cm_0, p.cm_de
    b1, b2, b3, b4, b5, b6, b7, b8 = p.b1, p.b2, p.b3, p.b4, p.b5, p.b6, p.b7, p.b8
    c1, k1 = 2.0 * p.zeta1 * p.omega1_rad_per_s, p.omega1_rad_per_s**2
    c2, k2 = 2.0 * p.zeta2 * p.omega2_rad_per_s, p.omega2_rad_per_s**2
    n1a2, n1a, n10 = p.n1_alpha2, p.n1_alpha, p.n1_0
    n2a2, n2a, n2de, n20 = p.n2_alpha2, p.n2_alpha, p.n2_de, p.n2_0

    def stage(
        h: float, v: float, a: float, th: float, e1: float, e1d: float, e2: float, e2d: float,
        t3: float, t2: float, t1: float, t0: float, cl_u: float, cd_u: float, cm_u: float, n2_u: float,
        w1: float, w2: float, ug: float, ag: float,
    ) -> tuple[float, float, float, float, float, float]:
        """(H', V', alpha' - Q, Q', eta1'', eta2'') at one state; t*, *_u are the held-input terms.

        ``ug``, ``ag``: the gust's airspeed (ft/s) and angle-of-attack (rad) perturbations; the
        aerodynamic and propulsive terms see V + ug and alpha + ag (docs/model.md section 7a).
        """
        va = v + ug
        qs = qs0 * exp((h0 - h) * inv_hs) * va * va
        r = r_e + h
        g = mu_e / (r * r)
        aa = a + ag
        a2 = aa * aa
        thrust = ((t3 * aa + t2) * aa + t1) * aa + t0
        gam = th - a
        sg = sin(gam)
        return (
            v * sg + w1,
            (thrust * cos(a) - qs * ((cda2 * aa + cda) * aa + cd_u)) * inv_m - g * sg + w2,
            ((-thrust * sin(a) - qs * (cla * aa + cl_u)) * inv_m + g * cos(gam)) / v,
            zt_iyy * thrust + cbar_iyy * qs * ((cma2 * aa + cma) * aa + cm_u),
            -c1 * e1d - k1 * e1 + n1a2 * a2 + n1a * aa + n10,
            -c2 * e2d - k2 * e2 + n2a2 * a2 + n2a * aa + n2_u,
        )

    def rhs(x: Sequence[float], phi: float, de: float, w1: float, w2: float, ug: float = 0.0,
            ag: float = 0.0) -> ScalarState:
        h, v, a, th, q, e1, e1d, e2, e2d = x
        dh, dv, da, dq, de1d, de2d = stage(
            h, v, a, th, e1, e1d, e2, e2d,
            b1 * phi + b2, b3 * phi + b4, b5 * phi + b6, b7 * phi + b8,
            clde * de + cl0, (cdde2 * de + cdde) * de + cd0, cm0 + cmde * de, n2de * de + n20, w1, w2, ug, ag,
        )
        return [dh, dv, da + q, q, dq, e1d, de1d, e2d, de2d]

    def rk4_step(x: Sequence[float], phi: float, de: float, w1: float, w2: float, dt: float, ug: float = 0.0,
                 ag: float = 0.0) -> ScalarState:
        if not dt > 0.0:
            raise ValueError(f"step must be positive, got {dt}")
        t3, t2, t1, t0 = b1 * phi + b2, b3 * phi + b4, b5 * phi + b6, b7 * phi + b8
        cl_u, cd_u, cm_u, n2_u = clde * de + cl0, (cdde2 * de + cdde) * de + cd0, cm0 + cmde * de, n2de * de + n20
        hd = 0.5 * dt
        h, v, a, th, q, e1, e1d, e2, e2d = x
        # stage 1 at x; the kinematic rows (theta' = Q, eta_i' = eta_i_dot) are read off the stage state
        dh1, dv1, da1, dq1, dr1, ds1 = stage(h, v, a, th, e1, e1d, e2, e2d,
                                             t3, t2, t1, t0, cl_u, cd_u, cm_u, n2_u, w1, w2, ug, ag)
        da1 += q
        q2, r2, s2 = q + hd * dq1, e1d + hd * dr1, e2d + hd * ds1
        dh2, dv2, da2, dq2, dr2, ds2 = stage(h + hd * dh1, v + hd * dv1, a + hd * da1, th + hd * q,
                                             e1 + hd * e1d, r2, e2 + hd * e2d, s2,
                                             t3, t2, t1, t0, cl_u, cd_u, cm_u, n2_u, w1, w2, ug, ag)
        da2 += q2
        q3, r3, s3 = q + hd * dq2, e1d + hd * dr2, e2d + hd * ds2
        dh3, dv3, da3, dq3, dr3, ds3 = stage(h + hd * dh2, v + hd * dv2, a + hd * da2, th + hd * q2,
                                             e1 + hd * r2, r3, e2 + hd * s2, s3,
                                             t3, t2, t1, t0, cl_u, cd_u, cm_u, n2_u, w1, w2, ug, ag)
        da3 += q3
        q4, r4, s4 = q + dt * dq3, e1d + dt * dr3, e2d + dt * ds3
        dh4, dv4, da4, dq4, dr4, ds4 = stage(h + dt * dh3, v + dt * dv3, a + dt * da3, th + dt * q3,
                                             e1 + dt * r3, r4, e2 + dt * s3, s4,
                                             t3, t2, t1, t0, cl_u, cd_u, cm_u, n2_u, w1, w2, ug, ag)
        da4 += q4
        s = dt / 6.0
        return [
            h + s * (dh1 + 2.0 * dh2 + 2.0 * dh3 + dh4),
            v + s * (dv1 + 2.0 * dv2 + 2.0 * dv3 + dv4),
            a + s * (da1 + 2.0 * da2 + 2.0 * da3 + da4),
            th + s * (q + 2.0 * q2 + 2.0 * q3 + q4),
            q + s * (dq1 + 2.0 * dq2 + 2.0 * dq3 + dq4),
            e1 + s * (e1d + 2.0 * r2 + 2.0 * r3 + r4),
            e1d + s * (dr1 + 2.0 * dr2 + 2.0 * dr3 + dr4),
            e2 + s * (e2d + 2.0 * s2 + 2.0 * s3 + s4),
            e2d + s * (ds1 + 2.0 * ds2 + 2.0 * ds3 + ds4),
        ]

    return rhs, rk4_step


class ScalarModel:
    """Scalar fast path of eq. (1): one state as 9 Python floats.

    Parameters
    ----------
    params : VehicleParams
        The vehicle.

    Attributes
    ----------
    rhs : callable
        ``rhs(x, phi, delta_e_rad, w1_ftps, w2_ftps2, ug_ftps=0, ag_rad=0) -> list`` of the 9 derivatives.
    rk4_step : callable
        ``rk4_step(x, phi, delta_e_rad, w1_ftps, w2_ftps2, dt_s, ug_ftps=0, ag_rad=0) -> list``, one
        RK4 step (the gust's airspeed and angle-of-attack perturbations held over it).
    """

    def __init__(self, params: VehicleParams) -> None:
        self.params = params
        self.rhs: RhsFn
        self.rk4_step: StepFn
        self.rhs, self.rk4_step = _make_scalar(params)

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


def _columns(a: NDArray[np.generic]) -> NDArray[np.generic]:
    """An input or disturbance array as rows over the batch: (2,) becomes (2, 1)."""
    a = np.asarray(a)
    return a[:, None] if a.ndim == 1 else a


class _BatchKernel:
    """Eq. (1) on a fixed batch size and dtype, with a preallocated workspace.

    For N ~ 1000 the cost of numpy is mostly per call, so the kernel makes few, larger
    calls, all writing into its workspace (``out=``):

    * one small matrix product per evaluation forms every polynomial in alpha (thrust
      split into its phi part and the rest, drag, lift, pitching moment), the flexible
      modes' restoring terms, and adds the held-input offsets set once per step;
    * sin and cos are taken once each on the stacked angles (-alpha, alpha - theta);
    * V' and alpha' V are formed together as two rows,
      ``T/m [cos a, -sin a] + qbar [-D, -L]/(m qbar) + g [-sin gamma, cos gamma]``,
      with 1/m, S/2, rho0 exp(h0/hs), cbar/Iyy folded into the coefficients.

    Parameters
    ----------
    p : VehicleParams
        The vehicle.
    n : int
        Number of trajectories (columns).
    dtype : numpy dtype
        float64, or complex128 for complex-step differentiation.
    """

    def __init__(self, p: VehicleParams, n: int, dtype: np.dtype[np.inexact]) -> None:
        inv_m = 1.0 / p.mass_slug_per_ft
        # qbar = k_qbar exp(-H/hs) V^2, with S/2 and the 1/m or cbar/Iyy of its consumers folded in
        k_qbar = 0.5 * p.area_ft2_per_ft * p.rho0_slug_per_ft3 * math.exp(p.h0_ft / p.hs_ft)
        k_force, k_moment = k_qbar * inv_m, k_qbar * p.chord_ft / p.iyy_slugft2_per_ft
        c1, k1 = 2.0 * p.zeta1 * p.omega1_rad_per_s, p.omega1_rad_per_s**2
        c2, k2 = 2.0 * p.zeta2 * p.omega2_rad_per_s, p.omega2_rad_per_s**2
        # basis rows: 1, a, a^2, a^3, eta1, eta1', eta2, eta2', then four held-input offsets
        # product rows: T_phi/m, T_rest/m, -D/(m qbar), -L/(m qbar), M_aero/(Iyy qbar), eta1'', eta2''
        coef = np.zeros((7, 12))
        coef[0, :4] = (p.b7 * inv_m, p.b5 * inv_m, p.b3 * inv_m, p.b1 * inv_m)
        coef[1, :4] = (p.b8 * inv_m, p.b6 * inv_m, p.b4 * inv_m, p.b2 * inv_m)
        coef[2, 1:3] = (-k_force * p.cd_alpha, -k_force * p.cd_alpha2)
        coef[3, 1] = -k_force * p.cl_alpha
        coef[4, 1:3] = (k_moment * p.cm_alpha, k_moment * p.cm_alpha2)
        coef[5, :6] = (p.n1_0, p.n1_alpha, p.n1_alpha2, 0.0, -k1, -c1)
        coef[6, 1:3] = (p.n2_alpha, p.n2_alpha2)
        coef[6, 6:8] = (-k2, -c2)
        coef[2:5, 8:11] = np.eye(3)
        coef[6, 11] = 1.0
        # held-input offsets as polynomials in delta_e: rows of [1, de, de^2]
        offsets = np.array([
            [-k_force * p.cd_0, -k_force * p.cd_de, -k_force * p.cd_de2],
            [-k_force * p.cl_0, -k_force * p.cl_de, 0.0],
            [k_moment * p.cm_0, k_moment * p.cm_de, 0.0],
            [p.n2_0, p.n2_de, 0.0],
        ])
        self.coef = coef.astype(dtype)
        self.offsets = offsets.astype(dtype)
        self.inv_hs = -1.0 / p.hs_ft
        self.r_earth_ft, self.mu = p.r_earth_ft, p.mu_earth_ft3_per_s2
        self.thrust_to_pitch = p.mass_slug_per_ft * p.thrust_arm_ft / p.iyy_slugft2_per_ft
        self.basis = np.zeros((12, n), dtype=dtype)
        self.basis[0] = 1.0
        self.elevator = np.ones((3, n), dtype=dtype)
        self.poly = np.empty((7, n), dtype=dtype)
        self.angles = np.empty((2, n), dtype=dtype)
        self.trig = np.empty((4, n), dtype=dtype)
        self.forces = np.empty((3, n), dtype=dtype)
        self.pair = np.empty((2, n), dtype=dtype)
        self.qbar = np.empty(n, dtype=dtype)
        self.g = np.empty(n, dtype=dtype)
        self.thrust = np.empty(n, dtype=dtype)
        self.phi = np.empty(n, dtype=dtype)
        self.w: NDArray[np.inexact] | None = None

    def set_inputs(self, u: NDArray[np.generic], w: NDArray[np.generic] | None) -> None:
        """Hold inputs ``u`` and disturbances ``w`` (2, N), (2, 1) or (2,); w None = none."""
        self.phi[...] = u[0]
        el = self.elevator
        el[1] = u[1]
        np.multiply(el[1], el[1], out=el[2])
        np.matmul(self.offsets, el, out=self.basis[8:12])
        self.w = None if w is None else np.broadcast_to(_columns(w), (2, self.phi.shape[0]))

    def evaluate(self, x: NDArray[np.generic], out: NDArray[np.inexact]) -> None:
        """Write f(x, u, w) into ``out`` (9, N) for the inputs of the last :meth:`set_inputs`."""
        b, m, qbar, g, t = self.basis, self.poly, self.qbar, self.g, self.thrust
        trig, forces, pair = self.trig, self.forces, self.pair
        h, v, a = x[0], x[1], x[2]
        b[1] = a
        np.multiply(a, a, out=b[2])
        np.multiply(b[2], a, out=b[3])
        b[4:8] = x[5:9]
        np.matmul(self.coef, b, out=m)
        np.multiply(h, self.inv_hs, out=qbar)
        np.exp(qbar, out=qbar)
        qbar *= v
        qbar *= v
        np.add(h, self.r_earth_ft, out=g)
        np.multiply(g, g, out=g)
        np.divide(self.mu, g, out=g)
        # trig rows: sin(-a), sin(a - theta) = -sin(gamma), cos(a), cos(gamma)
        np.negative(a, out=self.angles[0])
        np.subtract(a, x[3], out=self.angles[1])
        np.sin(self.angles, out=trig[0:2])
        np.cos(self.angles, out=trig[2:4])
        np.multiply(m[0], self.phi, out=t)
        t += m[1]
        np.multiply(qbar, m[2:5], out=forces)
        # [V', alpha' V] = T/m [cos a, -sin a] + [-D, -L]/m + g [-sin gamma, cos gamma]
        np.multiply(t, trig[2::-2], out=out[1:3])
        out[1:3] += forces[0:2]
        np.multiply(g, trig[1::2], out=pair)
        out[1:3] += pair
        out[2] /= v
        out[2] += x[4]
        # H' = V sin(gamma)
        np.multiply(v, trig[1], out=out[0])
        np.negative(out[0], out=out[0])
        # theta' = Q, eta_i' = eta_i_dot; eta_i'' from the product
        out[3:8:2] = x[4:9:2]
        out[6:9:2] = m[5:7]
        # Q' = (zT T + M_aero)/Iyy
        np.multiply(t, self.thrust_to_pitch, out=out[4])
        out[4] += forces[2]
        if self.w is not None:
            out[0] += self.w[0]
            out[1] += self.w[1]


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
    u : ndarray, shape (2, N) or (2, 1)
        Inputs [phi, delta_e].
    w : ndarray, shape (2, N), optional
        Disturbances [w1 (ft/s, on H'), w2 (ft/s^2, on V')].

    Returns
    -------
    ndarray, shape (9, N)
        The derivatives, same dtype as the promoted inputs.
    """
    x = np.asarray(x)
    u = np.asarray(u)
    dtype = np.result_type(x, u, float) if w is None else np.result_type(x, u, w, float)
    kernel = _BatchKernel(p, x.shape[1], dtype)
    kernel.set_inputs(u, w)
    out = np.empty(x.shape, dtype=dtype)
    kernel.evaluate(x, out)
    return out


def paper_disturbance(t_s: float) -> tuple[float, float]:
    """The paper's disturbances (Section 4): w1 = 0.1 e^-0.001t sin(0.1t + pi), w2 = 0.2 e^-0.001t sin(0.1t + pi).

    Also compiled (numba) into :meth:`HeldRK4.advance_paper_disturbance`, equal to the bit.

    Returns
    -------
    (w1 (ft/s, on H'), w2 (ft/s^2, on V'))
    """
    s = math.exp(-0.001 * t_s) * math.sin(0.1 * t_s + math.pi)
    return 0.1 * s, 0.2 * s
