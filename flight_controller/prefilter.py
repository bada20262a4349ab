"""Reference prefilter: shapes operator reference steps before the tracking law sees them.

Two shapes, per channel (altitude, velocity), advanced once per control period:

* ``"rate"``: a trapezoidal ramp: the reference moves towards the target at the rate limit
  (rate_up up, rate_down down), reaching it and stopping with the acceleration limited to
  +- accel_max (the braking rate is sqrt(2 accel_max |r_c - r|)), so the ramp has no rate jump.
* ``"second_order"``: a critically damped (by default) second-order filter
  r'' = omega^2 (r_c - r) - 2 zeta omega r', discretised exactly (zero-order hold on r_c,
  matrix exponential computed once), with the acceleration r'' clipped to +- accel_max and
  the rate r' clipped to [-rate_down, rate_up]: a rate- and acceleration-limited
  second-order command shaper. Its output is smooth (continuous rate), so the trim
  (x_eq, u_eq) scheduled on it moves smoothly too. Without the acceleration limit the
  linear filter starts a step of size D with r'' = omega^2 D: 60 ft/s^2 for a 1500 ft
  altitude step at omega = 0.2 rad/s, a climb rate of 40 ft/s demanded within about one
  second, which drives the elevator to its limit.

The velocity rates are asymmetric because the vehicle is: at the trim, full fuel
(phi = 1.2) accelerates it at about 21 ft/s^2, the lowest fuel ratio (phi = 0.05)
decelerates it at only about 5.5 ft/s^2 (drag alone) over the envelope. The defaults,
10 ft/s^2 up and 3 ft/s^2 down, leave room for the tracking loop in both directions.

The filtered reference y_r enters the integrator x_e' = y - y_r (paper eq. 3) and the
trim x_eq(V_r, H_r), u_eq(V_r, H_r) around which the law acts.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Literal, get_args

from interfaces.config_checks import CheckedFields, one_of, positive

PrefilterType = Literal["rate", "second_order"]
PREFILTER_KINDS: tuple[PrefilterType, ...] = get_args(PrefilterType)
"""The shapes of :data:`PrefilterType`."""


@dataclass(frozen=True)
class PrefilterConfig(CheckedFields, label="prefilter"):
    """Settings of the reference prefilter.

    Attributes
    ----------
    kind : {"rate", "second_order"}
        Shape used by a plain reference command.
    velocity_rate_ftps2 : float
        Largest rate of increase of the filtered velocity reference, ft/s^2.
    velocity_decel_rate_ftps2 : float
        Largest rate of decrease of the filtered velocity reference, ft/s^2.
    altitude_rate_ftps : float
        Largest rate of the filtered altitude reference, ft/s.
    velocity_accel_ftps3 : float
        Largest |r''| of the second-order velocity shape (jerk of the reference), ft/s^3.
    altitude_accel_ftps2 : float
        Largest |r''| of the second-order altitude shape, ft/s^2.
    omega_rad_s : float
        Natural frequency of the second-order shape, rad/s.
    zeta : float
        Damping of the second-order shape.
    """

    kind: PrefilterType = one_of(PREFILTER_KINDS, "second_order")  # noqa: RUF009 (one_of returns a dataclasses.field)
    velocity_rate_ftps2: float = positive(10.0)
    velocity_decel_rate_ftps2: float = positive(3.0)
    altitude_rate_ftps: float = positive(40.0)
    velocity_accel_ftps3: float = positive(2.0)
    altitude_accel_ftps2: float = positive(2.0)
    omega_rad_s: float = positive(0.2)
    zeta: float = positive(1.0)


def _second_order_zoh(omega: float, zeta: float, dt: float) -> tuple[tuple[float, float, float, float],
                                                                       tuple[float, float]]:
    """Exact ZOH discretisation of [r, r']' = [[0, 1], [-w^2, -2 z w]] [r, r'] + [0, w^2] r_c.

    Returns (Ad as a00, a01, a10, a11) and (Bd as b0, b1).
    """
    # eigen-decomposition-free closed form via a 2x2 matrix exponential (Cayley-Hamilton)
    a = [[0.0, 1.0], [-omega * omega, -2.0 * zeta * omega]]
    tr = a[0][0] + a[1][1]
    det = a[0][0] * a[1][1] - a[0][1] * a[1][0]
    m = tr / 2.0
    disc = m * m - det
    em = math.exp(m * dt)
    if disc > 1e-14:
        s = math.sqrt(disc)
        c0 = em * (math.cosh(s * dt) - m * math.sinh(s * dt) / s)
        c1 = em * math.sinh(s * dt) / s
    elif disc < -1e-14:
        s = math.sqrt(-disc)
        c0 = em * (math.cos(s * dt) - m * math.sin(s * dt) / s)
        c1 = em * math.sin(s * dt) / s
    else:
        c0 = em * (1.0 - m * dt)
        c1 = em * dt
    # e^{A dt} = c0 I + c1 A
    a00 = c0 + c1 * a[0][0]
    a01 = c1 * a[0][1]
    a10 = c1 * a[1][0]
    a11 = c0 + c1 * a[1][1]
    # unity DC gain: Bd = (I - Ad) [1, 0]^T (the equilibrium for constant r_c is r = r_c, r' = 0)
    return (a00, a01, a10, a11), (1.0 - a00, -a10)


class ChannelPrefilter:
    """One channel of the prefilter (see the module docstring).

    Parameters
    ----------
    rate_up : float
        Largest r' (unit per second).
    rate_down : float
        Largest -r' (unit per second).
    accel_max : float
        Largest |r''| of the second-order shape (unit per second squared).
    omega_rad_s, zeta : float
        Second-order shape.
    dt_s : float
        Control period.
    """

    def __init__(self, rate_up: float, rate_down: float, accel_max: float, omega_rad_s: float, zeta: float,
                 dt_s: float) -> None:
        self.rate_up = rate_up
        self.rate_down = rate_down
        self.accel_max = accel_max
        self.dt_s = dt_s
        self._ad, self._bd = _second_order_zoh(omega_rad_s, zeta, dt_s)
        self.value = 0.0
        self.rate = 0.0
        self.target = 0.0
        self.kind: PrefilterType = "second_order"

    def reset(self, value: float) -> None:
        """Rest at ``value`` (rate zero, target ``value``)."""
        self.value = value
        self.rate = 0.0
        self.target = value

    def command(self, target: float, kind: PrefilterType) -> None:
        """New target, shaped by ``kind`` from the current value and rate."""
        self.target = target
        self.kind = kind

    def advance(self) -> float:
        """Advance one control period; return the new filtered value."""
        dv_max = self.accel_max * self.dt_s
        if self.kind == "rate":
            r, rd = self.value, self.rate
            err = self.target - r
            brake = math.sqrt(2.0 * self.accel_max * abs(err))
            want = min(self.rate_up, brake) if err >= 0.0 else -min(self.rate_down, brake)
            new_rd = rd + min(max(want - rd, -dv_max), dv_max)
            new_r = r + 0.5 * (rd + new_rd) * self.dt_s
            if (self.target - new_r) * err <= 0.0:
                new_r, new_rd = self.target, 0.0  # arrived: the braking rate is below one period's worth
            self.value, self.rate = new_r, new_rd
            return new_r
        a00, a01, a10, a11 = self._ad
        b0, b1 = self._bd
        r, rd = self.value, self.rate
        new_r = a00 * r + a01 * rd + b0 * self.target
        new_rd = a10 * r + a11 * rd + b1 * self.target
        if abs(new_rd - rd) > dv_max:
            # acceleration saturation: change the rate by the limit over this period
            new_rd = rd + (dv_max if new_rd > rd else -dv_max)
            new_r = r + 0.5 * (rd + new_rd) * self.dt_s
        if new_rd > self.rate_up or new_rd < -self.rate_down:
            # rate saturation: move at the limit over this period
            new_rd = self.rate_up if new_rd > 0.0 else -self.rate_down
            new_r = r + 0.5 * (rd + new_rd) * self.dt_s
        self.value, self.rate = new_r, new_rd
        return new_r


class ReferencePrefilter:
    """Altitude and velocity prefilter advanced once per control period.

    Parameters
    ----------
    config : PrefilterConfig
        Rates and shape.
    dt_s : float
        Control period.
    """

    def __init__(self, config: PrefilterConfig, dt_s: float) -> None:
        self.config = config
        self.altitude = ChannelPrefilter(config.altitude_rate_ftps, config.altitude_rate_ftps,
                                         config.altitude_accel_ftps2, config.omega_rad_s, config.zeta, dt_s)
        self.velocity = ChannelPrefilter(config.velocity_rate_ftps2, config.velocity_decel_rate_ftps2,
                                         config.velocity_accel_ftps3, config.omega_rad_s, config.zeta, dt_s)

    def reset(self, altitude_ft: float, velocity_ftps: float) -> None:
        """Rest at (H, V)."""
        self.altitude.reset(altitude_ft)
        self.velocity.reset(velocity_ftps)

    def command(self, altitude_ft: float, velocity_ftps: float, *, rate_limited: bool = False) -> None:
        """New targets; ``rate_limited`` selects the pure rate limiter for this command."""
        kind: PrefilterType = "rate" if rate_limited else self.config.kind
        self.altitude.command(altitude_ft, kind)
        self.velocity.command(velocity_ftps, kind)

    def advance(self) -> tuple[float, float]:
        """Advance one period; return (H_r, V_r)."""
        return self.altitude.advance(), self.velocity.advance()

    @property
    def value(self) -> tuple[float, float]:
        """Current (H_r, V_r)."""
        return self.altitude.value, self.velocity.value

    @property
    def target(self) -> tuple[float, float]:
        """Commanded (H_c, V_c)."""
        return self.altitude.target, self.velocity.target
