"""The plant's integrators: fixed-step RK4 (scalar and batched) against independent references.

* against ``scipy.integrate.solve_ivp`` (DOP853 at rtol 1e-11) on a trajectory around the
  (9000 ft/s, 87500 ft) trim with a small input and disturbance step;
* convergence order ~4 by halving the step;
* the scalar path, the batched path and a plain transcription of eq. (1) (MODEL.md section 1)
  agree to round-off;
* the batched path carries complex dtype (complex-step derivatives through the model and a step);
* a step dt <= 0 (or NaN) is a clear error.
"""

from __future__ import annotations

import math

import numpy as np
import pytest
from numpy.typing import NDArray
from scipy.integrate import solve_ivp

from design.trim import TrimPoint, trim
from plant_sim.compiled import BatchRK4
from plant_sim.model import ScalarModel, derivatives_batch
from plant_sim.params import VehicleParams

DT_S = 1e-3
HORIZON_S = 1.0

# Per-state floors for relative comparisons (H ft, V ft/s, alpha, theta rad, Q rad/s, eta, eta_dot).
STATE_FLOOR = np.array([1.0, 1.0, 1e-2, 1e-2, 1e-2, 1e-2, 1e-2, 1e-2, 1e-2])


def reference_rhs(p: VehicleParams, x: NDArray[np.float64], u: NDArray[np.float64],
                  w: NDArray[np.float64]) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
    """Eq. (1) transcribed term by term from MODEL.md section 1 (numpy, one column per state).

    Returns the derivatives and, per row, the sum of the magnitudes of the terms added up: a
    floating-point sum differs from another ordering of it by a few ulps of that sum.
    """
    h, v, a, th, q, e1, e1d, e2, e2d = x
    phi, de = u
    rho = p.rho0_slug_per_ft3 * np.exp(-(h - p.h0_ft) / p.hs_ft)
    qbar = 0.5 * rho * v**2
    g = p.mu_earth_ft3_per_s2 / (p.r_earth_ft + h) ** 2
    s = p.area_ft2_per_ft
    lift = qbar * s * (p.cl_alpha * a + p.cl_de * de + p.cl_0)
    drag = qbar * s * (p.cd_alpha2 * a**2 + p.cd_alpha * a + p.cd_de2 * de**2 + p.cd_de * de + p.cd_0)
    thrust = ((p.b1 * phi + p.b2) * a**3 + (p.b3 * phi + p.b4) * a**2 + (p.b5 * phi + p.b6) * a
              + (p.b7 * phi + p.b8))
    aero_moment = qbar * s * p.chord_ft * (p.cm_alpha2 * a**2 + p.cm_alpha * a + p.cm_0 + p.cm_de * de)
    moment = p.thrust_arm_ft * thrust + aero_moment
    gam = th - a
    n1 = p.n1_alpha2 * a**2 + p.n1_alpha * a + p.n1_0
    n2 = p.n2_alpha2 * a**2 + p.n2_alpha * a + p.n2_de * de + p.n2_0
    m, iyy = p.mass_slug_per_ft, p.iyy_slugft2_per_ft
    k1, c1 = p.omega1_rad_per_s**2, 2 * p.zeta1 * p.omega1_rad_per_s
    k2, c2 = p.omega2_rad_per_s**2, 2 * p.zeta2 * p.omega2_rad_per_s
    f = np.array([
        v * np.sin(gam) + w[0],
        (thrust * np.cos(a) - drag) / m - g * np.sin(gam) + w[1],
        (-thrust * np.sin(a) - lift) / (m * v) + q + g * np.cos(gam) / v,
        q,
        moment / iyy,
        e1d,
        -c1 * e1d - k1 * e1 + n1,
        e2d,
        -c2 * e2d - k2 * e2 + n2,
    ])
    big_t = np.abs(thrust) + np.abs(p.b1 * phi * a**3) + 1e4  # thrust's own terms are ~1e4 lbf
    size = np.array([
        np.abs(v * np.sin(gam)) + np.abs(w[0]),
        (big_t + np.abs(drag) + qbar * s) / m + g,
        (big_t + np.abs(lift) + qbar * s) / (m * v) + np.abs(q) + g / v,
        np.abs(q),
        (p.thrust_arm_ft * big_t + np.abs(aero_moment) + qbar * s * p.chord_ft) / iyy,
        np.abs(e1d),
        c1 * np.abs(e1d) + k1 * np.abs(e1) + np.abs(n1) + 1e3,
        np.abs(e2d),
        c2 * np.abs(e2d) + k2 * np.abs(e2) + np.abs(n2) + 1e3,
    ])
    return f, size


@pytest.fixture(scope="module")
def trim_point(vehicle: VehicleParams) -> TrimPoint:
    return trim(vehicle, 9000.0, 87500.0)


@pytest.fixture(scope="module")
def batch_cases(vehicle: VehicleParams, trim_point: TrimPoint) -> dict[str, NDArray[np.float64]]:
    """64 states scattered around the trim, inputs inside the limits, small disturbances."""
    rng = np.random.default_rng(20191105)
    n = 64
    x = trim_point.state[:, None] + rng.uniform(-1.0, 1.0, (9, n)) * np.array(
        [500.0, 200.0, 0.03, 0.03, 0.05, 0.2, 1.0, 0.05, 1.0])[:, None]
    u = np.vstack([rng.uniform(vehicle.phi_min, vehicle.phi_max, n),
                   rng.uniform(vehicle.delta_e_min_rad, vehicle.delta_e_max_rad, n)])
    w = rng.uniform(-0.2, 0.2, (2, n))
    return {"x": x, "u": u, "w": w}


def perturbed_input(tp: TrimPoint) -> tuple[float, float, float, float]:
    """(phi, delta_e, w1, w2): the trim input plus a small step, and small disturbances."""
    return tp.phi + 0.01, tp.delta_e_rad + math.radians(0.5), 0.05, 0.02


def test_rk4_matches_dop853_on_a_trajectory_around_trim(vehicle: VehicleParams, trim_point: TrimPoint) -> None:
    model = ScalarModel(vehicle)
    phi, de, w1, w2 = perturbed_input(trim_point)
    x0 = trim_point.state.tolist()
    n_steps = round(HORIZON_S / DT_S)
    sample_every = 50
    t_eval = np.arange(0, n_steps + 1, sample_every) * DT_S
    ref = solve_ivp(lambda _t, x: model.rhs(x, phi, de, w1, w2), (0.0, HORIZON_S), x0, method="DOP853",
                    rtol=1e-11, atol=1e-13 * STATE_FLOOR, t_eval=t_eval)
    assert ref.success
    x = x0
    rk4 = [x]
    for k in range(1, n_steps + 1):
        x = model.rk4_step(x, phi, de, w1, w2, DT_S)
        if k % sample_every == 0:
            rk4.append(x)
    got = np.array(rk4).T
    # The trajectory really moves (the step excites the rigid body and both flexible modes).
    assert np.ptp(ref.y[2]) > 1e-3 and np.ptp(ref.y[6]) > 0.1 and np.ptp(ref.y[8]) > 0.01
    # RK4's global error grows as (omega dt)^4 with the speed omega of a mode: the rigid body is slow
    # (|poles| of a few rad/s, measured error ~1e-13 of each state's peak at 1 ms), the flexible
    # modes are fast (omega2 dt = 0.054 at 1 ms: measured 1.0e-8 of eta2_dot's peak, dropping 16x
    # per halving of dt). Bounds: 1e-11 (rigid) and 3e-8 (flexible) of each state's peak magnitude;
    # DOP853 at rtol 1e-11 is well below them, and a second-order method misses by orders of magnitude.
    peak = np.abs(ref.y).max(axis=1, keepdims=True) + STATE_FLOOR[:, None]
    err = (np.abs(got - ref.y) / peak).max(axis=1)
    bound = np.array([1e-11] * 5 + [3e-8] * 4)
    assert np.all(err < bound), err


def test_rk4_convergence_order_is_four(vehicle: VehicleParams, trim_point: TrimPoint) -> None:
    model = ScalarModel(vehicle)
    phi, de, w1, w2 = perturbed_input(trim_point)
    x0 = trim_point.state.tolist()
    finals = []
    for dt in (4e-3, 2e-3, 1e-3):
        finals.append(np.array(model.integrate(x0, phi, de, dt, round(HORIZON_S / dt), w1, w2)))
    # Self-convergence: successive differences shrink by 2^p. H and V are left out: at these
    # steps their differences are at the round-off of adding ~1e3 increments to 87500 ft.
    rows = slice(2, 9)
    d1 = np.abs(finals[0] - finals[1])[rows]
    d2 = np.abs(finals[1] - finals[2])[rows]
    order = np.log2(d1 / d2)
    assert np.all((order > 3.8) & (order < 4.2)), order


def test_scalar_batched_and_reference_rhs_agree_to_roundoff(
    vehicle: VehicleParams, batch_cases: dict[str, NDArray[np.float64]],
) -> None:
    x, u, w = batch_cases["x"], batch_cases["u"], batch_cases["w"]
    ref, size = reference_rhs(vehicle, x, u, w)
    batched = derivatives_batch(vehicle, x, u, w)
    model = ScalarModel(vehicle)
    scalar = np.array([model.rhs(x[:, j].tolist(), u[0, j], u[1, j], w[0, j], w[1, j])
                       for j in range(x.shape[1])]).T
    tol = 1e-14 * size
    assert np.all(np.abs(batched - ref) <= tol), np.max(np.abs(batched - ref) / size)
    assert np.all(np.abs(scalar - ref) <= tol), np.max(np.abs(scalar - ref) / size)
    # without disturbances the same, and w=None means zero disturbances
    np.testing.assert_array_equal(derivatives_batch(vehicle, x, u), derivatives_batch(vehicle, x, u, 0 * w))


def test_scalar_and_batched_rk4_steps_agree_to_roundoff(
    vehicle: VehicleParams, batch_cases: dict[str, NDArray[np.float64]],
) -> None:
    x, u, w = batch_cases["x"], batch_cases["u"], batch_cases["w"]
    model = ScalarModel(vehicle)
    stepper = BatchRK4(vehicle)
    _, size = reference_rhs(vehicle, x, u, w)
    for dt in (1e-3, 5e-3):
        batched = stepper.step(x, u, dt, w)
        scalar = np.array([model.rk4_step(x[:, j].tolist(), u[0, j], u[1, j], w[0, j], w[1, j], dt)
                           for j in range(x.shape[1])]).T
        # an independent RK4 on the reference right-hand side
        k1 = reference_rhs(vehicle, x, u, w)[0]
        k2 = reference_rhs(vehicle, x + 0.5 * dt * k1, u, w)[0]
        k3 = reference_rhs(vehicle, x + 0.5 * dt * k2, u, w)[0]
        k4 = reference_rhs(vehicle, x + dt * k3, u, w)[0]
        ref = x + dt / 6 * (k1 + 2 * k2 + 2 * k3 + k4)
        tol = 1e-15 * np.abs(x) + 1e-13 * dt * size
        assert np.all(np.abs(batched - ref) <= tol)
        assert np.all(np.abs(scalar - ref) <= tol)
        assert batched.dtype == np.float64 and batched is not x
    # integrate == repeated steps; the input array is not modified
    x_copy = x.copy()
    np.testing.assert_array_equal(stepper.integrate(x, u, 1e-3, 3),
                                  stepper.step(stepper.step(stepper.step(x, u, 1e-3), u, 1e-3), u, 1e-3))
    np.testing.assert_array_equal(x, x_copy)
    # one input held for the whole batch may be given as (2,); disturbances likewise
    u_same, w_same = np.repeat(u[:, :1], x.shape[1], axis=1), np.repeat(w[:, :1], x.shape[1], axis=1)
    np.testing.assert_array_equal(stepper.step(x, u[:, 0], 1e-3, w[:, 0]), stepper.step(x, u_same, 1e-3, w_same))
    np.testing.assert_array_equal(derivatives_batch(vehicle, x, u[:, 0], w[:, 0]),
                                  derivatives_batch(vehicle, x, u_same, w_same))
    # the workspace is per batch size: a different N in between does not disturb the result
    np.testing.assert_array_equal(stepper.step(x[:, :5], u[:, :5], 1e-3), stepper.step(x, u, 1e-3)[:, :5])


def test_batched_complex_dtype_gives_complex_step_derivatives(
    vehicle: VehicleParams, batch_cases: dict[str, NDArray[np.float64]],
) -> None:
    x, u = batch_cases["x"][:, :8], batch_cases["u"][:, :8]
    rng = np.random.default_rng(7)
    dx = rng.standard_normal(x.shape) * np.array([10.0, 10.0, 1e-3, 1e-3, 1e-3, 1e-2, 1e-2, 1e-2, 1e-2])[:, None]
    du = rng.standard_normal(u.shape) * np.array([1e-2, 1e-3])[:, None]
    h = 1e-30
    stepper = BatchRK4(vehicle)
    eps = 1e-6
    # model: directional derivative along (dx, du) by complex step vs central differences
    fc = derivatives_batch(vehicle, x + 1j * h * dx, u + 1j * h * du)
    assert fc.dtype == np.complex128
    fd = (derivatives_batch(vehicle, x + eps * dx, u + eps * du)
          - derivatives_batch(vehicle, x - eps * dx, u - eps * du)) / (2 * eps)
    np.testing.assert_allclose(fc.real, derivatives_batch(vehicle, x, u), rtol=1e-15, atol=0)
    np.testing.assert_allclose(fc.imag / h, fd, rtol=1e-6, atol=1e-9 * np.abs(fd).max())
    # one RK4 step: the same through the integrator
    sc = stepper.step(x + 1j * h * dx, u + 1j * h * du, 1e-3)
    assert sc.dtype == np.complex128
    sd = (stepper.step(x + eps * dx, u + eps * du, 1e-3) - stepper.step(x - eps * dx, u - eps * du, 1e-3)) / (2 * eps)
    # (complex batches run the numpy kernel, real ones the compiled loop: equal to round-off)
    np.testing.assert_allclose(sc.real, stepper.step(x, u, 1e-3), rtol=1e-14, atol=1e-15)
    scale = np.abs(sd).max(axis=1, keepdims=True)
    assert np.all(np.abs(sc.imag / h - sd) <= 1e-6 * scale), np.max(np.abs(sc.imag / h - sd) / scale)


@pytest.mark.parametrize("dt", [0.0, -1e-3, math.nan])
def test_bad_step_is_a_clear_error(vehicle: VehicleParams, trim_point: TrimPoint, dt: float) -> None:
    model = ScalarModel(vehicle)
    stepper = BatchRK4(vehicle)
    x = trim_point.state
    u = trim_point.input
    with pytest.raises(ValueError, match="step must be positive"):
        model.rk4_step(x.tolist(), u[0], u[1], 0.0, 0.0, dt)
    with pytest.raises(ValueError, match="step must be positive"):
        model.integrate(x.tolist(), u[0], u[1], dt, 10)
    with pytest.raises(ValueError, match="step must be positive"):
        stepper.step(x[:, None], u[:, None], dt)
    with pytest.raises(ValueError, match="step must be positive"):
        stepper.integrate(x[:, None], u[:, None], dt, 10)
