"""The switched-LPV law, the filter discretisation, the prefilter and the controller step."""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import pytest
import scipy.linalg
from scipy.integrate import solve_ivp

from flight_controller.controller import ControllerConfig, NonFiniteStateError, SwitchedLPVController
from flight_controller.law import SwitchedLPVLaw, discretise_filter, expm
from flight_controller.prefilter import PrefilterConfig, ReferencePrefilter
from interfaces import artifact as art_mod
from interfaces.artifact import IDX_XU
from interfaces.partitions import PartitionSet
from interfaces.weights import polytope_weights

OMEGA, ZETA = 12.0, 0.8


def filter_matrices() -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """The text's Au = [0 1; -144 -19.2] per channel, unity DC gain (MODEL.md section 3)."""
    blk = np.array([[0.0, 1.0], [-144.0, -19.2]])
    a_u = scipy.linalg.block_diag(blk, blk)
    b_u = np.zeros((4, 2))
    b_u[1, 0] = b_u[3, 1] = 144.0
    c_u = np.zeros((2, 4))
    c_u[0, 0] = c_u[1, 2] = 1.0
    return a_u, b_u, c_u


def synthetic_artifact(partitions: PartitionSet, seed: int = 1, method: str = "pdt",
                       gain_scale: float = 1e-3) -> art_mod.GainsArtifact:
    """A small artifact with random gains and a known trim table (independent of the synthesis)."""
    rng = np.random.default_rng(seed)
    n = partitions.n_modes
    gains = rng.normal(size=(n, 6, 2, 15)) * gain_scale
    coef = np.zeros((5, 5))
    coef[:, 0] = [0.02, 0.3, 0.2, 0.01, 0.002]   # alpha, phi, delta_e, eta1, eta2 at the centre
    coef[1, 1] = 0.05                             # phi grows with V
    coef[0, 3] = 0.001                            # alpha grows with H
    trim = art_mod.TrimTable(9000.0, 800.0, 87500.0, 2500.0, coef, np.zeros(5))
    a_u, b_u, c_u = filter_matrices()
    x = np.array([np.eye(15) * (1.0 + i) for i in range(n)])
    cert = art_mod.Certificate(
        x=x, w=np.einsum("ikab,ibc->ikac", gains, x), a=np.zeros((n, 6, 15, 15)), b=np.zeros((n, 6, 15, 2)),
        c=np.zeros((n, 6, 2, 15)), b1=np.zeros((15, 4)),
        scaling=np.diag(np.linspace(1.0, 3.0, 15)), common_x=False, min_margin=-1e-6)
    return art_mod.GainsArtifact(
        method=method, created_utc="2026-01-01T00:00:00Z", vehicle_name="test", vehicle_sha256="0" * 64,
        alpha=(0.005,) * n, mu=(1.65,) * n, q_max=3, dwell_time_s=(400.6,) * n, gamma0=1.2, beta=2.0, gamma=2.4,
        partitions=partitions, domains=tuple(p.domain for p in partitions.partitions), gains_physical=gains,
        input_limits=art_mod.InputLimits(0.05, 1.2, math.radians(-20.0), math.radians(20.0)),
        actuator_filter=art_mod.ActuatorFilter(OMEGA, ZETA, a_u, b_u, c_u), trim_table=trim, certificate=cert,
        solver=art_mod.SolverInfo("none", "test", 0.0), diagnostics=art_mod.Diagnostics(1.0, 1.0, None, {}))


def test_expm_matches_scipy() -> None:
    rng = np.random.default_rng(0)
    for scale in (1e-3, 0.3, 5.0, 40.0):
        a = rng.normal(size=(8, 8)) * scale
        np.testing.assert_allclose(expm(a), scipy.linalg.expm(a), rtol=1e-10, atol=1e-12)


def test_filter_discretisation_is_exact() -> None:
    a_u, b_u, c_u = filter_matrices()
    h = 0.01
    a_d, b_d, c_avg, d_avg = discretise_filter(a_u, b_u, c_u, h)
    x0 = np.array([0.1, -0.5, 0.02, 0.3])
    v = np.array([0.7, -0.2])

    def rhs(_t: float, y: np.ndarray) -> np.ndarray:
        dx = a_u @ y[:4] + b_u @ v
        return np.concatenate([dx, c_u @ y[:4]])

    sol = solve_ivp(rhs, (0.0, h), np.concatenate([x0, np.zeros(2)]), rtol=1e-12, atol=1e-14)
    end = sol.y[:, -1]
    np.testing.assert_allclose(a_d @ x0 + b_d @ v, end[:4], rtol=1e-9, atol=1e-12)
    np.testing.assert_allclose(c_avg @ x0 + d_avg @ v, end[4:] / h, rtol=1e-9, atol=1e-12)
    # unity DC gain: a held v is reached in steady state
    xs = np.zeros(4)
    for _ in range(2000):
        xs = a_d @ xs + b_d @ v
    np.testing.assert_allclose(c_u @ xs, v, rtol=1e-9)


def test_law_against_hand_computed_gain(partitions: PartitionSet) -> None:
    art = synthetic_artifact(partitions)
    law = SwitchedLPVLaw(art.gains_physical, art.domains)
    v_ftps, h_ft, mode = 8900.0, 86300.0, 1
    x_cl = np.random.default_rng(3).normal(size=15)
    lam = law.weights(mode, v_ftps, h_ft)
    # Bernstein weights by hand: t, s on the mid domain [8683.3, 9316.7] x [85000, 90000]
    d = partitions.partitions[mode].domain
    t = (v_ftps - d.velocity_lo_ftps) / (d.velocity_hi_ftps - d.velocity_lo_ftps)
    s = (h_ft - 85000.0) / 5000.0
    hand = [(1 - t) ** 2 * (1 - s), (1 - t) ** 2 * s, 2 * t * (1 - t) * (1 - s), 2 * t * (1 - t) * s,
            t * t * (1 - s), t * t * s]
    np.testing.assert_allclose(lam, hand, rtol=1e-14)
    np.testing.assert_allclose(lam, polytope_weights(d, v_ftps, h_ft), rtol=1e-14)
    v = law.gain(mode, lam) @ x_cl
    expected = [sum(hand[k] * sum(art.gains_physical[mode, k, j, c] * x_cl[c] for c in range(15)) for k in range(6))
                for j in range(2)]
    np.testing.assert_allclose(v, expected, rtol=1e-12)
    # outside the domain the weights are those of the clipped point
    np.testing.assert_allclose(law.weights(mode, 9700.0, 91000.0), law.weights(mode, d.velocity_hi_ftps, 90000.0))


def test_controller_first_step_by_hand(partitions: PartitionSet) -> None:
    art = synthetic_artifact(partitions)
    cfg = ControllerConfig(control_period_s=0.01)
    ctrl = SwitchedLPVController(art, cfg)
    x = np.array([87000.0, 9100.0, 0.021, 0.03, 0.001, 0.01, 0.0, 0.002, 0.0])
    ctrl.reset(0.0, x)
    out = ctrl.step(0.0, x)
    # reference = current (H, V): trim at (9100, 87000) from the polynomial by hand
    vn, hn = (9100.0 - 9000.0) / 800.0, (87000.0 - 87500.0) / 2500.0
    alpha = 0.02 + 0.001 * hn
    phi_eq, de_eq = 0.3 + 0.05 * vn, 0.2
    x_eq = np.array([87000.0, 9100.0, alpha, alpha, 0.0, 0.01, 0.0, 0.002, 0.0])
    x_cl = np.concatenate([x - x_eq, np.zeros(6)])
    mode = partitions.mode_of(9100.0, 87000.0)
    assert out.mode == mode == 1
    lam = polytope_weights(art.domains[1], 9100.0, 87000.0)
    k = np.tensordot(lam, art.gains_physical[1], axes=1)
    v = k @ x_cl
    _, _, _, d_avg = discretise_filter(*filter_matrices(), 0.01)
    assert out.phi == pytest.approx(phi_eq + (d_avg @ v)[0], rel=1e-12)
    assert out.delta_e_rad == pytest.approx(de_eq + (d_avg @ v)[1], rel=1e-12)
    # Lyapunov value with P = T^-T X^-1 T^-1 (X = I for mode 0, 2 I for mode 1)
    t_inv = np.linalg.inv(art.certificate.scaling)
    assert out.lyapunov == pytest.approx(float(x_cl @ t_inv.T @ t_inv @ x_cl) / 2.0, rel=1e-12)
    # the integrator accumulated nothing (y = y_r) and the filter moved by B_d v
    np.testing.assert_allclose(ctrl.integrator, 0.0, atol=1e-15)
    assert out.reference_velocity_ftps == 9100.0 and not out.waiting


def test_anti_windup_conditional_integration(partitions: PartitionSet) -> None:
    art = synthetic_artifact(partitions, gain_scale=0.0)
    gains = art.gains_physical.copy()
    gains[..., 0, 9] = 1.0  # phi channel: v_phi = + x_e[H]; nothing else
    from dataclasses import replace
    art = replace(art, gains_physical=gains)
    ctrl = SwitchedLPVController(art, ControllerConfig(prefilter=PrefilterConfig(kind="rate")))
    x = np.array([87000.0, 9100.0, 0.02, 0.02, 0.0, 0.01, 0.0, 0.002, 0.0])
    ctrl.reset(0.0, x)
    x_high = x.copy()
    x_high[0] += 200.0  # above the reference: x_e[H] grows, v_phi grows, phi saturates at 1.2
    frozen = []
    for k in range(400):
        o = ctrl.step(k * 0.01, x_high)
        frozen.append(o.integrator_frozen)
        assert o.phi <= 1.2
    assert o.saturated_phi and frozen[-1]
    held = ctrl.integrator[0]
    # phi saturated high and the error still pushes up: the integrator stays put
    ctrl.step(4.0, x_high)
    assert ctrl.integrator[0] == held
    # error of the other sign pulls the command back: integration resumes at once
    x_low = x.copy()
    x_low[0] -= 200.0
    ctrl.step(4.01, x_low)
    assert ctrl.integrator[0] == pytest.approx(held - 2.0)
    # without anti-windup the integrator keeps growing while saturated
    plain = SwitchedLPVController(art, ControllerConfig(anti_windup=False))
    plain.reset(0.0, x)
    for k in range(400):
        plain.step(k * 0.01, x_high)
    assert plain.integrator[0] == pytest.approx(400 * 0.01 * 200.0)
    assert held < plain.integrator[0]


def test_non_finite_state_refused(partitions: PartitionSet) -> None:
    ctrl = SwitchedLPVController(synthetic_artifact(partitions))
    x = np.array([87000.0, 9100.0, 0.02, 0.02, 0.0, 0.01, 0.0, 0.002, 0.0])
    ctrl.reset(0.0, x)
    bad = x.copy()
    bad[2] = math.nan
    with pytest.raises(NonFiniteStateError, match=r"\[2\]"):
        ctrl.step(0.01, bad)
    bad[2] = math.inf
    with pytest.raises(NonFiniteStateError):
        ctrl.reset(0.0, bad)


def test_set_reference_outside_envelope_keeps_reference(partitions: PartitionSet) -> None:
    ctrl = SwitchedLPVController(synthetic_artifact(partitions))
    x = np.array([87000.0, 9100.0, 0.02, 0.02, 0.0, 0.01, 0.0, 0.002, 0.0])
    ctrl.reset(0.0, x)
    assert ctrl.set_reference(88000.0, 9200.0) is None
    why = ctrl.set_reference(95000.0, 9200.0)
    assert why is not None and "altitude" in why
    assert ctrl.set_reference(88000.0, math.nan) is not None
    o = ctrl.step(0.0, x)
    assert (o.commanded_altitude_ft, o.commanded_velocity_ftps) == (88000.0, 9200.0)


def test_prefilter_rate_and_second_order() -> None:
    cfg = PrefilterConfig(kind="second_order", velocity_rate_ftps2=10.0, velocity_decel_rate_ftps2=2.0,
                          altitude_rate_ftps=40.0, omega_rad_s=0.2)
    pf = ReferencePrefilter(cfg, 0.01)
    pf.reset(85000.0, 8400.0)
    pf.command(86000.0, 8900.0)
    hs, vs = [85000.0], [8400.0]
    for _ in range(20000):
        h, v = pf.advance()
        hs.append(h)
        vs.append(v)
    dv = np.diff(vs) / 0.01
    dh = np.diff(hs) / 0.01
    assert np.max(np.abs(dv)) <= 10.0 + 1e-9 and np.max(np.abs(dh)) <= 40.0 + 1e-9
    assert np.max(np.abs(np.diff(dv))) / 0.01 <= 2.0 + 1e-6  # reference jerk limit (ft/s^3)
    assert np.max(np.abs(np.diff(dh))) / 0.01 <= 2.0 + 1e-6  # altitude acceleration limit (ft/s^2)
    assert vs[-1] == pytest.approx(8900.0, abs=1e-6) and hs[-1] == pytest.approx(86000.0, abs=1e-6)
    assert max(vs) <= 8900.0 + 0.5  # critically damped: no real overshoot
    # rate-limited (trapezoidal) ramp: accelerates at <= 2 ft/s^3, cruises at the deceleration limit, stops
    pf.command(86000.0, 8800.0, rate_limited=True)
    ramp = [8900.0] + [pf.advance()[1] for _ in range(6000)]
    rates = np.diff(ramp) / 0.01
    assert np.min(rates) == pytest.approx(-2.0, abs=1e-9)  # the deceleration limit of this config
    arrive = int(np.flatnonzero(np.array(ramp) == 8800.0)[0])
    # acceleration limit everywhere but the arrival step, which snaps the last few hundredths of a ft/s
    assert np.max(np.abs(np.diff(rates[:arrive - 1]))) / 0.01 <= 2.0 + 1e-6
    assert abs(ramp[arrive] - ramp[arrive - 1]) < 0.01
    assert ramp[-1] == 8800.0 and min(ramp) >= 8800.0  # arrives without overshoot
    cruise = np.flatnonzero(np.abs(rates + 2.0) < 1e-9)
    assert cruise.size > 1000
    # second-order deceleration: the rate never goes below -2 ft/s^2
    pf.command(86000.0, 8700.0)
    down = [pf.advance()[1] for _ in range(20000)]
    assert np.min(np.diff(down)) / 0.01 >= -2.0 - 1e-9 and down[-1] == pytest.approx(8700.0, abs=1e-6)
    # without rate saturation the second-order step follows the analytic critically damped response
    slow = ReferencePrefilter(PrefilterConfig(omega_rad_s=0.2, velocity_rate_ftps2=1e9, velocity_decel_rate_ftps2=1e9,
                                              altitude_rate_ftps=1e9), 0.01)
    slow.reset(0.0, 0.0)
    slow.command(0.0, 1.0)
    for _ in range(1000):
        _, r = slow.advance()
    t = 10.0
    assert r == pytest.approx(1.0 - (1.0 + 0.2 * t) * math.exp(-0.2 * t), rel=1e-9)


def test_batch_controller_equals_scalar_controllers(partitions: PartitionSet) -> None:
    from hsv.batch_controller import BatchSwitchedLPVController

    art = synthetic_artifact(partitions, seed=5, gain_scale=3e-3)
    rng = np.random.default_rng(11)
    n = 4
    base = np.array([87000.0, 8700.0, 0.02, 0.02, 0.0, 0.01, 0.0, 0.002, 0.0])
    xs = base[:, None] + rng.normal(size=(9, n)) * np.array([300.0, 60.0, 1e-3, 1e-3, 1e-3, 1e-3, 0, 1e-3, 0])[:, None]
    batch = BatchSwitchedLPVController(art, n)
    batch.reset(0.0, xs, 87000.0, 8700.0)
    scalars = [SwitchedLPVController(art) for _ in range(n)]
    for j, c in enumerate(scalars):
        c.reset(0.0, xs[:, j], reference=(87000.0, 8700.0))
    for k in range(300):
        if k == 5:
            assert batch.set_reference(87500.0, 8900.0) is None
            for c in scalars:
                c.set_reference(87500.0, 8900.0)
        t = k * 0.01
        x_k = xs + rng.normal(size=(9, n)) * np.array([1.0, 5.0, 1e-4, 1e-4, 1e-4, 0, 0, 0, 0])[:, None]
        u = batch.step(t, x_k)
        for j, c in enumerate(scalars):
            o = c.step(t, x_k[:, j])
            np.testing.assert_allclose(u[:, j], [o.phi, o.delta_e_rad], rtol=1e-13, atol=1e-14)
        xs = xs + np.array([0.0, 1.0, 0, 0, 0, 0, 0, 0, 0])[:, None]  # drift across the low/mid boundary


def test_flight_controller_imports_no_design_chain() -> None:
    """The law, supervisor and checker load numpy and the contract only (never cvxpy, scipy or design)."""
    import subprocess
    import sys

    code = ("import sys, flight_controller.controller, flight_controller.switching, flight_controller.supervisor; "
            "print(sorted({m.split('.')[0] for m in sys.modules} & {'design', 'cvxpy', 'scipy', 'matplotlib'}))")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=60, check=True)
    assert out.stdout.strip() == "[]"


def test_reference_feedforward_is_the_steady_climb_of_the_linear_model(gains_artifacts: dict[str, Path]) -> None:
    """The feed-forward deviation makes H' and V' the reference's rates and alpha', Q', eta'' zero."""
    from flight_controller.controller import FF_COLUMNS, feedforward_deviation, feedforward_matrices
    from hsv.metrics import physical_vertex_systems

    art = art_mod.load_artifact(gains_artifacts["pdt"])
    ff = feedforward_matrices(art)
    assert ff is not None
    a, _, _, _ = physical_vertex_systems(art)
    lam = art.weights(1, 9000.0, 87500.0)
    dev = feedforward_deviation(ff[1], lam, 30.0, 5.0)
    assert np.all(feedforward_deviation(ff[1], lam, 0.0, 0.0) == 0.0)
    a_l = np.tensordot(lam, a[1], axes=1)
    dx = np.zeros(15)
    dx[list(FF_COLUMNS)] = dev[:4]
    dx[IDX_XU], dx[IDX_XU + 2] = dev[4], dev[5]           # the filter outputs carry the input deviation
    rate = (a_l @ dx)[:9]
    np.testing.assert_allclose(rate[[0, 1, 2, 4, 6, 8]], [30.0, 5.0, 0.0, 0.0, 0.0, 0.0], atol=1e-9)
    # kinematics: the climb is a flight-path angle of about H'/V
    assert dev[1] - dev[0] == pytest.approx(30.0 / 9000.0, rel=0.05)


def test_batch_equals_scalar_with_the_feedforward_active(gains_artifacts: dict[str, Path]) -> None:
    from hsv.batch_controller import BatchSwitchedLPVController

    art = art_mod.load_artifact(gains_artifacts["pdt"])
    n = 3
    xs = np.array([[87000.0, 8700.0, 0.0301, 0.0301, 0.0, 0.0, 0.0, 0.0, 0.0]] * n).T
    xs[1] += np.array([-20.0, 0.0, 40.0])
    batch = BatchSwitchedLPVController(art, n)
    batch.reset(0.0, xs, 87000.0, 8700.0)
    scalars = [SwitchedLPVController(art) for _ in range(n)]
    off = SwitchedLPVController(art, ControllerConfig(reference_feedforward=False))
    off.reset(0.0, xs[:, 0], reference=(87000.0, 8700.0))
    for j, c in enumerate(scalars):
        c.reset(0.0, xs[:, j], reference=(87000.0, 8700.0))
    differs = False
    for k in range(200):
        if k == 2:
            assert batch.set_reference(87600.0, 8800.0) is None
            for c in (*scalars, off):
                c.set_reference(87600.0, 8800.0)
        u = batch.step(k * 0.01, xs)
        for j, c in enumerate(scalars):
            o = c.step(k * 0.01, xs[:, j])
            np.testing.assert_allclose(u[:, j], [o.phi, o.delta_e_rad], rtol=1e-13, atol=1e-14)
        o_off = off.step(k * 0.01, xs[:, 0])
        differs = differs or abs(o_off.phi - u[0, 0]) > 1e-6
    assert differs  # the reference moved: the feed-forward changed the command
