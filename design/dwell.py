"""Dwell-time bounds and the non-weighted L2 gain (Zhang et al. 2019, Lemmas 1-2, Remarks 3 and 6).

With decay rates alpha_i, jump bounds mu_i and at most Q_max switches inside one
persistence period (Qbar = Q_max + 1):

    MPDT (Lemma 1, eq. 10):   tau_i > Qbar ln(mu_max) / alpha_i
    PDT  (Remark 3):          tau   > Qbar ln(mu) / alpha
    gain (Lemma 2, eq. 12):   gamma = beta gamma0,
        beta = sqrt( alpha_max e^(2 Qbar ln mu_max) / (alpha_min - Qbar ln(mu_max) / tau_min) ).

beta needs ``tau_min > Qbar ln(mu_max) / alpha_min``, which for MPDT is stricter than the
per-mode bound of the fastest-decaying mode; :func:`beta` says so when it is violated.
With mu = 1 (a common Lyapunov function: arbitrary switching, or a single LPV
controller) every bound is 0 and beta = sqrt(alpha_max / alpha_min) (1 for equal rates).
"""

from __future__ import annotations

import math
from collections.abc import Sequence


class DwellTimeError(ValueError):
    """A dwell time that violates the (M)PDT bound (the message gives the bound)."""


def _check(alpha: Sequence[float], mu: Sequence[float], q_max: int) -> None:
    if len(alpha) == 0 or len(alpha) != len(mu):
        raise ValueError(f"alpha and mu need one value per mode, got {len(alpha)} and {len(mu)}")
    if any(not (a > 0 and math.isfinite(a)) for a in alpha):
        raise ValueError(f"alpha must be positive, got {list(alpha)}")
    if any(not (m >= 1 and math.isfinite(m)) for m in mu):
        raise ValueError(f"mu must be >= 1, got {list(mu)}")
    if q_max < 0:
        raise ValueError(f"Q_max must be >= 0, got {q_max}")


def q_bar(q_max: int) -> int:
    """Qbar = Q_max + 1 (Lemma 1)."""
    return q_max + 1


def dwell_time_bounds(alpha: Sequence[float], mu: Sequence[float], q_max: int) -> tuple[float, ...]:
    """tau_i* = Qbar ln(mu_max) / alpha_i per mode, in s (Lemma 1 eq. 10; Remark 3 for PDT).

    Parameters
    ----------
    alpha : sequence of float
        Decay rates alpha_i > 0 (1/s); PDT passes the same value for every mode.
    mu : sequence of float
        Jump bounds mu_i >= 1.
    q_max : int
        Most switches inside one persistence period.
    """
    _check(alpha, mu, q_max)
    num = q_bar(q_max) * math.log(max(mu))
    return tuple(num / a for a in alpha)


def check_dwell_times(alpha: Sequence[float], mu: Sequence[float], q_max: int, tau_s: Sequence[float]) -> None:
    """Raise :class:`DwellTimeError` when some tau_i does not exceed its bound tau_i*."""
    bounds = dwell_time_bounds(alpha, mu, q_max)
    if len(tau_s) != len(bounds):
        raise ValueError(f"need one dwell time per mode ({len(bounds)}), got {len(tau_s)}")
    for i, (tau, bound) in enumerate(zip(tau_s, bounds, strict=True)):
        if not tau > bound:
            raise DwellTimeError(
                f"dwell time of mode {i} is {tau:g} s but (M)PDT needs tau > Qbar ln(mu_max)/alpha_i = "
                f"{q_bar(q_max)} ln({max(mu):g})/{alpha[i]:g} = {bound:.4g} s"
            )


def beta(alpha: Sequence[float], mu: Sequence[float], q_max: int, tau_min_s: float) -> float:
    """The factor beta of Lemma 2 (eq. 12): gamma = beta gamma0.

    Raises
    ------
    DwellTimeError
        When ``tau_min_s <= Qbar ln(mu_max) / alpha_min`` (the formula's denominator is not
        positive); the message gives that bound.
    """
    _check(alpha, mu, q_max)
    qln = q_bar(q_max) * math.log(max(mu))
    a_min, a_max = min(alpha), max(alpha)
    denom = a_min - qln / tau_min_s if tau_min_s > 0 else -math.inf
    if not denom > 0:
        raise DwellTimeError(
            f"tau_min = {tau_min_s:g} s: the gamma bound of Lemma 2 needs tau_min > Qbar ln(mu_max)/alpha_min = "
            f"{q_bar(q_max)} ln({max(mu):g})/{a_min:g} = {qln / a_min:.4g} s"
        )
    return math.sqrt(a_max * math.exp(2.0 * qln) / denom)


def default_dwell_times(alpha: Sequence[float], mu: Sequence[float], q_max: int) -> tuple[float, ...]:
    """Our default dwell times for evaluating gamma: twice each bound tau_i* (0 when mu = 1).

    For the paper's PDT parameters this is 801.2 s; for its MPDT parameters
    801.2, 572.2 and 445.0 s (so that tau_min also exceeds Qbar ln(mu_max)/alpha_min).
    """
    return tuple(2.0 * t for t in dwell_time_bounds(alpha, mu, q_max))


def gamma_bound(gamma0: float, alpha: Sequence[float], mu: Sequence[float], q_max: int,
                tau_s: Sequence[float]) -> tuple[float, float]:
    """(beta, gamma = beta gamma0) for the dwell times ``tau_s`` (checked against the bounds).

    With mu_max = 1 the switching is arbitrary under a common Lyapunov function and no
    dwell time is needed: beta = sqrt(alpha_max/alpha_min).
    """
    _check(alpha, mu, q_max)
    if max(mu) == 1.0:
        return math.sqrt(max(alpha) / min(alpha)), math.sqrt(max(alpha) / min(alpha)) * gamma0
    check_dwell_times(alpha, mu, q_max, tau_s)
    b = beta(alpha, mu, q_max, min(tau_s))
    return b, b * gamma0
