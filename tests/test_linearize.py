"""Jacobian linearization (paper eq. 2): complex step vs central differences, hand-derived
entries, MODEL.md's check values, and the open-loop poles (paper Fig. 6a)."""

from __future__ import annotations

import math

import numpy as np
import pytest

from design.linearize import linearize
from design.lpv import LPVModel
from design.trim import trim
from interfaces.state import IDX_ALPHA, IDX_H, IDX_Q, IDX_THETA, IDX_V
from plant_sim.params import VehicleParams

POINTS = [(8200.0, 85000.0), (9000.0, 87500.0), (9800.0, 90000.0), (8500.0, 89000.0)]


@pytest.mark.parametrize(("v", "h"), POINTS)
def test_complex_step_matches_central_differences(vehicle: VehicleParams, v: float, h: float) -> None:
    tp = trim(vehicle, v, h)
    cs = linearize(vehicle, tp.state, tp.input, method="complex-step")
    cd = linearize(vehicle, tp.state, tp.input, method="central")
    for m_cs, m_cd in ((cs.a, cd.a), (cs.b, cd.b)):
        # entry-wise, relative to the row's largest entry (central differences lose ~1e-8 to round-off)
        scale = np.maximum(np.max(np.abs(m_cs), axis=1, keepdims=True), 1e-300)
        assert np.max(np.abs(m_cs - m_cd) / scale) < 1e-6
    assert np.array_equal(cs.c, cd.c)


def test_hand_derived_entries_and_check_values(vehicle: VehicleParams) -> None:
    p = vehicle
    v, h = 9000.0, 87500.0
    tp = trim(p, v, h)
    lm = linearize(p, tp.state, tp.input)
    a, b = lm.a, lm.b
    al = tp.alpha_rad
    g = p.mu_earth_ft3_per_s2 / (p.r_earth_ft + h) ** 2
    qbar = 0.5 * p.rho0_slug_per_ft3 * math.exp(-(h - p.h0_ft) / p.hs_ft) * v * v
    dt_dphi = p.b1 * al**3 + p.b3 * al**2 + p.b5 * al + p.b7
    # H' = V sin(theta - alpha); V' has -g sin(gamma); theta' = Q
    assert a[IDX_H, IDX_ALPHA] == pytest.approx(-v, rel=1e-12)
    assert a[IDX_H, IDX_THETA] == pytest.approx(v, rel=1e-12)
    assert a[IDX_V, IDX_THETA] == pytest.approx(-g, rel=1e-12)
    assert a[IDX_THETA, IDX_Q] == 1.0
    assert b[IDX_V, 0] == pytest.approx(dt_dphi * math.cos(al) / p.mass_slug_per_ft, rel=1e-10)
    assert b[IDX_Q, 0] == pytest.approx(p.thrust_arm_ft * dt_dphi / p.iyy_slugft2_per_ft, rel=1e-10)
    assert b[IDX_ALPHA, 1] == pytest.approx(
        -qbar * p.area_ft2_per_ft * p.cl_de / (p.mass_slug_per_ft * v), rel=1e-10)
    assert b[IDX_Q, 1] == pytest.approx(qbar * p.area_ft2_per_ft * p.chord_ft * p.cm_de / p.iyy_slugft2_per_ft,
                                        rel=1e-10)
    # MODEL.md check values, to the digits given: a24 = -31.95, b12 = 23.74, b15 = 0.1191
    assert round(a[1, 3], 2) == pytest.approx(-31.95, abs=1e-9)
    assert round(b[1, 0], 2) == pytest.approx(23.74, abs=1e-9)
    assert round(b[4, 0], 4) == pytest.approx(0.1191, abs=1e-9)
    # the flexible states do not feed back into the rigid body (MODEL.md section 1)
    assert np.all(a[:5, 5:] == 0.0)


def test_open_loop_poles_over_the_envelope(vehicle: VehicleParams, lpv_model: LPVModel) -> None:
    p = vehicle
    # independent reference for the flexible pairs: the damped frequency omega_i sqrt(1 - zeta_i^2)
    wd1 = p.omega1_rad_per_s * math.sqrt(1 - p.zeta1**2)
    wd2 = p.omega2_rad_per_s * math.sqrt(1 - p.zeta2**2)
    assert wd1 == pytest.approx(21.2, abs=0.05) and wd2 == pytest.approx(53.9, abs=0.05)
    nv, nh = lpv_model.jac_a.shape[:2]
    for a in lpv_model.jac_a.reshape(nv * nh, 9, 9):
        poles = np.linalg.eigvals(a)
        unstable = poles[poles.real > 1e-3]
        assert unstable.size == 1 and abs(unstable[0].imag) == 0.0
        assert 1.5 < unstable[0].real < 2.2  # the short-period divergence
        imag = np.sort(np.abs(poles.imag))
        assert imag[-1] == pytest.approx(wd2, abs=1e-6) and imag[-2] == pytest.approx(wd2, abs=1e-6)
        assert imag[-3] == pytest.approx(wd1, abs=1e-6) and imag[-4] == pytest.approx(wd1, abs=1e-6)
        flex = poles[np.abs(poles.imag) > 10]
        expected_re = [-p.zeta2 * p.omega2_rad_per_s] * 2 + [-p.zeta1 * p.omega1_rad_per_s] * 2
        assert np.allclose(sorted(flex.real), expected_re)
    tp = trim(p, 9000.0, 87500.0)
    centre = np.linalg.eigvals(linearize(p, tp.state, tp.input).a)
    assert max(centre.real) == pytest.approx(1.8, abs=0.05)
