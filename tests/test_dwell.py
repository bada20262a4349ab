"""Dwell-time bounds and beta (Lemmas 1-2, Remarks 3 and 6) against hand-computed values."""

from __future__ import annotations

import math

import pytest

from design.dwell import (
    DwellTimeError,
    beta,
    check_dwell_times,
    default_dwell_times,
    dwell_time_bounds,
    gamma_bound,
)


def test_pdt_and_mpdt_bounds_match_the_papers_parameters() -> None:
    # MODEL.md section 5: tau > 4 ln(1.65)/0.005 = 400.6 s; MPDT 400.6, 286.1, 222.5 s
    assert dwell_time_bounds((0.005,) * 3, (1.65,) * 3, 3) == pytest.approx((400.62,) * 3, abs=5e-3)
    mpdt = dwell_time_bounds((0.005, 0.007, 0.009), (1.65,) * 3, 3)
    assert mpdt == pytest.approx((400.620, 286.157, 222.567), abs=1e-3)
    # mu_max is used for every mode (Lemma 1, eq. 10)
    assert dwell_time_bounds((0.01, 0.01), (1.1, 2.0), 0) == pytest.approx((math.log(2.0) / 0.01,) * 2)


def test_beta_against_hand_values() -> None:
    # beta^2 = alpha_max mu^(2 Qbar) / (alpha_min - Qbar ln mu / tau), written with mu^(2 Qbar)
    # Table 2 row 1 at alpha = 0.2: mu 1.22, Q_max 3, tau 25.86 s
    hand = math.sqrt(0.2 * 1.22**8 / (0.2 - 4 * 0.19885086 / 25.86))
    assert hand == pytest.approx(2.40824, abs=1e-5)
    assert beta((0.2,) * 3, (1.22,) * 3, 3, 25.86) == pytest.approx(hand, rel=1e-7)
    # PDT at twice the bound: denominator alpha/2, so beta = sqrt(2 mu^(2 Qbar))
    assert beta((0.005,), (1.65,), 3, 801.2404606599827) == pytest.approx(math.sqrt(2 * 1.65**8), rel=1e-12)
    # MPDT: alpha_max in the numerator, alpha_min and tau_min in the denominator
    assert beta((0.005, 0.009), (1.65, 1.65), 3, 500.0) == pytest.approx(
        math.sqrt(0.009 * 1.65**8 / (0.005 - 4 * math.log(1.65) / 500.0)), rel=1e-12)


def test_gamma_falls_as_mu_and_q_fall_and_tau_grows() -> None:
    a = (0.2,)
    assert beta(a, (1.22,), 3, 25.86) > beta(a, (1.15,), 3, 25.86) > beta(a, (1.10,), 3, 25.86)
    assert beta(a, (1.10,), 5, 25.86) > beta(a, (1.10,), 4, 25.86) > beta(a, (1.10,), 3, 25.86)
    assert beta(a, (1.10,), 5, 25.86) > beta(a, (1.10,), 5, 33.77) > beta(a, (1.10,), 5, 40.12)


def test_a_dwell_time_below_the_bound_is_refused_with_the_bound() -> None:
    with pytest.raises(DwellTimeError, match=r"400\.6 s"):
        check_dwell_times((0.005,), (1.65,), 3, (400.0,))
    check_dwell_times((0.005,), (1.65,), 3, (400.7,))
    # MPDT: tau_min above each per-mode bound but not above Qbar ln(mu)/alpha_min: beta undefined
    with pytest.raises(DwellTimeError, match=r"tau_min > .*= 400\.6 s"):
        gamma_bound(1.2, (0.005, 0.009), (1.65, 1.65), 3, (401.0, 300.0))


def test_common_lyapunov_function_needs_no_dwell_time() -> None:
    assert dwell_time_bounds((0.005,) * 3, (1.0,) * 3, 3) == (0.0, 0.0, 0.0)
    assert default_dwell_times((0.005,), (1.0,), 3) == (0.0,)
    assert gamma_bound(1.3, (0.005,) * 3, (1.0,) * 3, 3, (0.0,) * 3) == (1.0, 1.3)
