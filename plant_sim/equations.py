"""Eq. (1) of Zhang et al. (2019), written once: the forces and moment, the flexible modes, the RK4 stages.

Every runner of the vehicle calls these functions (docs/architecture.md):

* the plant's stepper (:class:`plant_sim.stepper.PlantStepper`) through the compiled held RK4
  (:class:`plant_sim.compiled.HeldRK4`), or interpreted (:class:`plant_sim.model.ScalarModel`,
  the reference: the same functions run by the interpreter, equal to the compiled ones to the bit);
* the batched RK4 (:class:`plant_sim.compiled.BatchRK4`), real and complex;
* the derivatives of grids, trim and the complex-step linearisation
  (:func:`plant_sim.model.derivatives_batch`, complex128);
* the campaign kernel (:mod:`hsv.campaign.kernel`), each run with its own dispersed constants.

They are plain functions of scalars (and the constants array), interpreted or compiled by numba
for float64 and complex128 (:mod:`plant_sim.jit`). The vehicle enters only through the
constants array of :func:`vehicle_constants` (39 entries, the order :func:`stage` reads them),
never through closed-over values, so a caller may fly a different vehicle per trajectory.

State and input order are those of :mod:`interfaces.state`. Disturbances w1, w2 enter H' and V'
additively (MODEL.md section 3); a gust enters as the air-relative speed V + u_g and angle of
attack alpha + alpha_g of the aerodynamic and propulsive terms, alpha_g = w_g / V
(:func:`gust_angle_of_attack_rad`; docs/model.md section 7a). The flexible modes are driven by
the rigid body and do not feed back into it (paper eq. 1 and App. A).
"""

from __future__ import annotations

import math
from typing import Any

import numpy as np

from interfaces.arrays import FloatArray
from plant_sim.jit import cos, exp, sin, sqrt
from plant_sim.params import VehicleParams

N_CONSTANTS = 39
"""Entries of :func:`vehicle_constants`."""

SQRT_COS_LIMIT_RAD = 1.5
"""Below this |angle| :func:`cos_from_sin` takes cos as sqrt(1 - sin^2) (exact to round-off up to pi/2)."""

Stage = tuple[Any, Any, Any, Any, Any, Any]
State = tuple[Any, Any, Any, Any, Any, Any, Any, Any, Any]
Held = tuple[Any, Any, Any, Any, Any, Any, Any, Any]


def vehicle_constants(p: VehicleParams) -> FloatArray:
    """The constants of eq. (1) for one vehicle, in the order :func:`stage` and :func:`held_terms` read them.

    0-3: h0, 1/hs, mu, R_E; 4: S rho0 / 2; 5: 1/m; 6: z_T / I_yy; 7: cbar / I_yy; 8-12: C_L^alpha,
    C_D^alpha2, C_D^alpha, C_M^alpha2, C_M^alpha; 13-16: 2 zeta_i omega_i, omega_i^2 (i = 1, 2);
    17-21: N_1^alpha2, N_1^alpha, N_1^0, N_2^alpha2, N_2^alpha; 22-29: beta_1 .. beta_8 (thrust);
    30-38: C_L^de, C_L^0, C_D^de2, C_D^de, C_D^0, C_M^0, C_M^de, N_2^de, N_2^0.
    """
    return np.array([
        p.h0_ft, 1.0 / p.hs_ft, p.mu_earth_ft3_per_s2, p.r_earth_ft,
        0.5 * p.area_ft2_per_ft * p.rho0_slug_per_ft3, 1.0 / p.mass_slug_per_ft,
        p.thrust_arm_ft / p.iyy_slugft2_per_ft, p.chord_ft / p.iyy_slugft2_per_ft,
        p.cl_alpha, p.cd_alpha2, p.cd_alpha, p.cm_alpha2, p.cm_alpha,
        2.0 * p.zeta1 * p.omega1_rad_per_s, p.omega1_rad_per_s**2,
        2.0 * p.zeta2 * p.omega2_rad_per_s, p.omega2_rad_per_s**2,
        p.n1_alpha2, p.n1_alpha, p.n1_0, p.n2_alpha2, p.n2_alpha,
        p.b1, p.b2, p.b3, p.b4, p.b5, p.b6, p.b7, p.b8,
        p.cl_de, p.cl_0, p.cd_de2, p.cd_de, p.cd_0, p.cm_0, p.cm_de, p.n2_de, p.n2_0,
    ])


class VehicleRunner:
    """A runner of eq. (1) for one vehicle: its parameters and their constants array.

    Parameters
    ----------
    params : VehicleParams
        The vehicle.
    """

    def __init__(self, params: VehicleParams) -> None:
        self.params = params
        self.constants = vehicle_constants(params)
        """:func:`vehicle_constants` of ``params``."""


def held_terms(c: Any, phi: Any, de: Any) -> Held:
    """The terms of eq. (1) that depend only on the held input (formed once per step, not per stage).

    Returns (t3, t2, t1, t0, cl_u, cd_u, cm_u, n2_u): the thrust polynomial's coefficients in alpha
    (beta_1 phi + beta_2, ...) and the elevator parts of C_L, C_D, C_M and N_2.
    """
    return (c[22] * phi + c[23], c[24] * phi + c[25], c[26] * phi + c[27], c[28] * phi + c[29],
            c[30] * de + c[31], (c[32] * de + c[33]) * de + c[34], c[35] + c[36] * de, c[37] * de + c[38])


def gust_angle_of_attack_rad(w_gust_ftps: Any, airspeed_ftps: Any) -> Any:
    """alpha_g = w_g / V: the vertical gust's entry into the angle of attack (docs/model.md section 7a)."""
    return w_gust_ftps / airspeed_ftps


def cos_from_sin(x: Any, s: Any) -> Any:
    """cos(x) given s = sin(x): sqrt(1 - s^2) on |Re x| < 1.5 rad (round-off of cos, a third of its cost)."""
    if -SQRT_COS_LIMIT_RAD < x.real < SQRT_COS_LIMIT_RAD:
        return sqrt(1.0 - s * s)
    return cos(x)


def stage(
    c: Any, h: Any, v: Any, a: Any, th: Any, e1: Any, e1d: Any, e2: Any, e2d: Any,
    t3: Any, t2: Any, t1: Any, t0: Any, cl_u: Any, cd_u: Any, cm_u: Any, n2_u: Any,
    w1: Any, w2: Any, ug: Any, ag: Any, exact_cos: bool,
) -> Stage:
    """(H', V', alpha' - Q, Q', eta1'', eta2'') of eq. (1) at one state; t*, *_u from :func:`held_terms`.

    qbar = rho0 e^{-(H - h0)/hs} (V + u_g)^2 / 2, g = mu / (R_E + H), thrust polynomial in alpha,
    lift, drag and pitching moment quadratic in alpha and delta_e, the two flexible modes driven by
    alpha and delta_e. ``ug``, ``ag``: the gust's airspeed (ft/s) and angle-of-attack (rad)
    perturbations, seen by the aerodynamic and propulsive terms. ``exact_cos`` takes cos itself
    (every runner that must equal the scalar path to the bit); otherwise cos comes from the sine
    already taken (:func:`cos_from_sin`, round-off; the batched and campaign runners).
    """
    va = v + ug
    qs = c[4] * exp((c[0] - h) * c[1]) * va * va
    r = c[3] + h
    g = c[2] / (r * r)
    aa = a + ag
    a2 = aa * aa
    thrust = ((t3 * aa + t2) * aa + t1) * aa + t0
    gam = th - a
    sg = sin(gam)
    sa = sin(a)
    if exact_cos:
        ca, cg = cos(a), cos(gam)
    else:
        ca, cg = cos_from_sin(a, sa), cos_from_sin(gam, sg)
    return (
        v * sg + w1,
        (thrust * ca - qs * ((c[9] * aa + c[10]) * aa + cd_u)) * c[5] - g * sg + w2,
        ((-thrust * sa - qs * (c[8] * aa + cl_u)) * c[5] + g * cg) / v,
        c[6] * thrust + c[7] * qs * ((c[11] * aa + c[12]) * aa + cm_u),
        -c[13] * e1d - c[14] * e1 + c[17] * a2 + c[18] * aa + c[19],
        -c[15] * e2d - c[16] * e2 + c[20] * a2 + c[21] * aa + n2_u,
    )


def derivatives(
    c: Any, h: Any, v: Any, a: Any, th: Any, q: Any, e1: Any, e1d: Any, e2: Any, e2d: Any, phi: Any, de: Any,
    w1: Any, w2: Any, ug: Any, ag: Any,
) -> State:
    """x' = f(x, u, w) of eq. (1), the nine derivatives in the order of :mod:`interfaces.state` (exact cos)."""
    t3, t2, t1, t0, cl_u, cd_u, cm_u, n2_u = held_terms(c, phi, de)
    dh, dv, da, dq, de1d, de2d = stage(c, h, v, a, th, e1, e1d, e2, e2d, t3, t2, t1, t0, cl_u, cd_u, cm_u, n2_u,
                                       w1, w2, ug, ag, True)
    return dh, dv, da + q, q, dq, e1d, de1d, e2d, de2d


def rk4_stage(
    c: Any, h: Any, v: Any, a: Any, th: Any, q: Any, e1: Any, e1d: Any, e2: Any, e2d: Any, step: float,
    dh: Any, dv: Any, da: Any, dq: Any, dr: Any, ds: Any, qk: Any, rk: Any, sk: Any, held: Held,
    w1: Any, w2: Any, ug: Any, ag: Any, exact_cos: bool,
) -> tuple[Any, ...]:
    """An RK4 stage after the first, at the state x + step k of :func:`rk4_point`.

    k is the previous stage: its (H', V', alpha', Q', eta1'', eta2'') ``dh`` ... ``ds`` and its
    kinematic rows ``qk``, ``rk``, ``sk`` (theta', eta1', eta2'); ``held`` the eight terms of
    :func:`held_terms` (one argument: a call of more than 30 arguments is compiled as ``f(*args)``,
    which numba cannot inline). Returns this stage's six and its own kinematic rows (Q, eta1_dot,
    eta2_dot of the stage state, read off it, not evaluated).
    """
    qn, rn, sn = q + step * dq, e1d + step * dr, e2d + step * ds
    t3, t2, t1, t0, cl_u, cd_u, cm_u, n2_u = held
    dh_n, dv_n, da_n, dq_n, dr_n, ds_n = stage(c, h + step * dh, v + step * dv, a + step * da, th + step * qk,
                                               e1 + step * rk, rn, e2 + step * sk, sn,
                                               t3, t2, t1, t0, cl_u, cd_u, cm_u, n2_u, w1, w2, ug, ag, exact_cos)
    return dh_n, dv_n, da_n + qn, dq_n, dr_n, ds_n, qn, rn, sn


def rk4_point(
    c: Any, h: Any, v: Any, a: Any, th: Any, q: Any, e1: Any, e1d: Any, e2: Any, e2d: Any,
    t3: Any, t2: Any, t1: Any, t0: Any, cl_u: Any, cd_u: Any, cm_u: Any, n2_u: Any,
    w1: Any, w2: Any, ug: Any, ag: Any, dt: float, exact_cos: bool,
) -> State:
    """One classical RK4 step of one state at held input (t*, *_u), disturbances and gust.

    Stages 2-4 are :func:`rk4_stage` at half, half and one step; the kinematic rows (theta' = Q,
    eta_i' = eta_i_dot) are read off the stage states, not evaluated.
    """
    hd = 0.5 * dt
    sixth = dt / 6.0
    dh1, dv1, da1, dq1, dr1, ds1 = stage(c, h, v, a, th, e1, e1d, e2, e2d,
                                         t3, t2, t1, t0, cl_u, cd_u, cm_u, n2_u, w1, w2, ug, ag, exact_cos)
    da1 += q
    held = (t3, t2, t1, t0, cl_u, cd_u, cm_u, n2_u)
    dh2, dv2, da2, dq2, dr2, ds2, q2, r2, s2 = rk4_stage(c, h, v, a, th, q, e1, e1d, e2, e2d, hd,
                                                         dh1, dv1, da1, dq1, dr1, ds1, q, e1d, e2d, held,
                                                         w1, w2, ug, ag, exact_cos)
    dh3, dv3, da3, dq3, dr3, ds3, q3, r3, s3 = rk4_stage(c, h, v, a, th, q, e1, e1d, e2, e2d, hd,
                                                         dh2, dv2, da2, dq2, dr2, ds2, q2, r2, s2, held,
                                                         w1, w2, ug, ag, exact_cos)
    dh4, dv4, da4, dq4, dr4, ds4, q4, r4, s4 = rk4_stage(c, h, v, a, th, q, e1, e1d, e2, e2d, dt,
                                                         dh3, dv3, da3, dq3, dr3, ds3, q3, r3, s3, held,
                                                         w1, w2, ug, ag, exact_cos)
    return (
        h + sixth * (dh1 + 2.0 * dh2 + 2.0 * dh3 + dh4),
        v + sixth * (dv1 + 2.0 * dv2 + 2.0 * dv3 + dv4),
        a + sixth * (da1 + 2.0 * da2 + 2.0 * da3 + da4),
        th + sixth * (q + 2.0 * q2 + 2.0 * q3 + q4),
        q + sixth * (dq1 + 2.0 * dq2 + 2.0 * dq3 + dq4),
        e1 + sixth * (e1d + 2.0 * r2 + 2.0 * r3 + r4),
        e1d + sixth * (dr1 + 2.0 * dr2 + 2.0 * dr3 + dr4),
        e2 + sixth * (e2d + 2.0 * s2 + 2.0 * s3 + s4),
        e2d + sixth * (ds1 + 2.0 * ds2 + 2.0 * ds3 + ds4),
    )


def paper_disturbance(t_s: float) -> tuple[float, float]:
    """The paper's disturbances (Section 4): w1 = 0.1 e^-0.001t sin(0.1t + pi), w2 = 0.2 e^-0.001t sin(0.1t + pi).

    Returns
    -------
    (w1 (ft/s, on H'), w2 (ft/s^2, on V'))
    """
    s = math.exp(-0.001 * t_s) * math.sin(0.1 * t_s + math.pi)
    return 0.1 * s, 0.2 * s


COMPILED = ("held_terms", "gust_angle_of_attack_rad", "cos_from_sin", "stage", "derivatives", "rk4_stage",
            "rk4_point", "paper_disturbance")
"""The functions built by :func:`plant_sim.jit.compile_functions` (all inlined into their callers)."""
