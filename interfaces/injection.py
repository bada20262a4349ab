"""Fault and disturbance injection: the operator's HIL tool, from the ground station to the plant.

An injection is asked for by a ground station (``hsv gs inject``, or a scenario's ``[[injection]]``
table through ``hsv up``) as a ``COMMAND_LONG`` of the project's dialect, acknowledged by the
flight controller, and carried by it to the plant as ``HSV_INJECTION`` (52003) just before the
``HSV_ACTUATOR_COMMAND`` of the control step it starts at. The plant applies it at that step
boundary, so that a lockstep flight with the same injection at the same step writes the same log.

Kinds (bits of the flight log's ``injection`` column while active):

``gust`` (:data:`INJECT_GUST`)
    An airspeed and/or angle-of-attack perturbation (u_g ft/s, alpha_g rad) added to the
    aerodynamic terms like the Dryden gust (docs/model.md section 7a): a pulse of ``duration_s``,
    or a step for the rest of the flight when the duration is 0.
``kick`` (:data:`INJECT_KICK`)
    A state kick added once at the boundary: H (ft), V (ft/s), alpha (rad), Q (rad/s).
``actuator`` (:data:`INJECT_ACTUATOR`)
    phi, delta_e or both stuck at the position applied at the start, or their effectiveness scaled
    by a factor in [0, 1], for ``duration_s`` (0: the rest of the flight).
``link_drop`` (:data:`INJECT_LINK_DROP`)
    The plant link dropped for N control periods: the command of the start step and the states of
    the next N - 1 steps are lost (the plant holds its last applied command, the controller hears
    nothing: its state-lost failsafe decides, as with a real drop-out).

MAVLink command parameters (float32; param7 is the simulated start time in seconds, negative for
the next control step):

=====  =======================  ===========================================================
cmd    name                     param1 .. param4
=====  =======================  ===========================================================
52100  MAV_CMD_HSV_INJECT_GUST  alpha deg, airspeed ft/s, duration s, unused
52101  MAV_CMD_HSV_INJECT_KICK  H ft, V ft/s, alpha deg, Q deg/s
52102  MAV_CMD_HSV_INJECT_ACT   channel (1 phi, 2 delta_e, 3 both), mode (0 stuck, 1 scaled),
                                effectiveness, duration s
52103  MAV_CMD_HSV_INJECT_LINK  control periods N, unused, unused, unused
=====  =======================  ===========================================================
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Final

INJECT_GUST: Final[int] = 1
INJECT_KICK: Final[int] = 2
INJECT_ACTUATOR: Final[int] = 4
INJECT_LINK_DROP: Final[int] = 8
KIND_NAMES: Final[dict[int, str]] = {INJECT_GUST: "gust", INJECT_KICK: "kick", INJECT_ACTUATOR: "actuator",
                                     INJECT_LINK_DROP: "link_drop"}
"""Kind bit -> name (scenario files, events, logs)."""

MAV_CMD_HSV_INJECT_GUST: Final[int] = 52100
MAV_CMD_HSV_INJECT_KICK: Final[int] = 52101
MAV_CMD_HSV_INJECT_ACTUATOR: Final[int] = 52102
MAV_CMD_HSV_INJECT_LINK_DROP: Final[int] = 52103
INJECTION_COMMANDS: Final[dict[int, int]] = {
    MAV_CMD_HSV_INJECT_GUST: INJECT_GUST, MAV_CMD_HSV_INJECT_KICK: INJECT_KICK,
    MAV_CMD_HSV_INJECT_ACTUATOR: INJECT_ACTUATOR, MAV_CMD_HSV_INJECT_LINK_DROP: INJECT_LINK_DROP,
}
"""MAV_CMD id -> kind bit."""

CHANNEL_PHI: Final[int] = 1
CHANNEL_DELTA_E: Final[int] = 2
CHANNELS: Final[dict[str, int]] = {"phi": CHANNEL_PHI, "delta_e": CHANNEL_DELTA_E,
                                   "both": CHANNEL_PHI | CHANNEL_DELTA_E}
"""Actuator channel name -> bits (param1 of :data:`MAV_CMD_HSV_INJECT_ACTUATOR`)."""
ACTUATOR_STUCK: Final[int] = 0
ACTUATOR_SCALED: Final[int] = 1

MAX_GUST_ALPHA_DEG: Final[float] = 5.0
MAX_GUST_AIRSPEED_FTPS: Final[float] = 1000.0
MAX_KICK_ALTITUDE_FT: Final[float] = 10_000.0
MAX_KICK_VELOCITY_FTPS: Final[float] = 1000.0
MAX_KICK_ALPHA_DEG: Final[float] = 5.0
MAX_KICK_Q_DEGPS: Final[float] = 20.0
MAX_LINK_DROP_PERIODS: Final[int] = 100_000
"""Bounds an injection is refused beyond (an operator's typo must not fly)."""

INJECTION_LEAD_S: Final[float] = 0.5
"""Real time: an operator sends a scheduled injection this long before its start (``hsv up``, ``hsv gs
schedule``); it carries its start time, so it starts at its own step."""


class InjectionError(ValueError):
    """An injection that cannot be applied (the reason is the message)."""


@dataclass(frozen=True)
class Injection:
    """One injection, as the controller forwards it and the plant applies it.

    Attributes
    ----------
    kind : int
        One of the ``INJECT_*`` bits.
    start_step : int
        Control step k at whose boundary it starts (its command is the first affected).
    n_steps : int
        Control steps it lasts; 0 for the rest of the flight (a gust step, a permanent fault).
        A kick lasts one step; a link drop its N periods.
    values : tuple of 4 float
        gust: (u_g ft/s, alpha_g rad, 0, 0); kick: (dH ft, dV ft/s, dalpha rad, dQ rad/s);
        actuator: (channel bits, mode, effectiveness, 0); link drop: zeros.
    """

    kind: int
    start_step: int
    n_steps: int
    values: tuple[float, float, float, float]

    @property
    def name(self) -> str:
        """The kind's name."""
        return KIND_NAMES[self.kind]

    def active(self, step: int) -> bool:
        """Whether the injection acts at control step ``step``."""
        return step >= self.start_step and (self.n_steps == 0 or step < self.start_step + self.n_steps)

    def ended(self, step: int) -> bool:
        """Whether it acts at no step from ``step`` on."""
        return self.n_steps > 0 and step >= self.start_step + self.n_steps

    def describe(self, control_period_s: float) -> str:
        """One line for operators (STATUSTEXT, events)."""
        v = self.values
        lasting = "for the rest of the flight" if self.n_steps == 0 else f"for {self.n_steps} steps"
        at = f"at step {self.start_step} (t = {self.start_step * control_period_s:g} s)"
        if self.kind == INJECT_GUST:
            what = f"gust u = {v[0]:g} ft/s, alpha = {math.degrees(v[1]):g} deg"
        elif self.kind == INJECT_KICK:
            what = (f"kick dH = {v[0]:g} ft, dV = {v[1]:g} ft/s, dalpha = {math.degrees(v[2]):g} deg, "
                    f"dQ = {math.degrees(v[3]):g} deg/s")
            lasting = "once"
        elif self.kind == INJECT_ACTUATOR:
            chan = {CHANNEL_PHI: "phi", CHANNEL_DELTA_E: "delta_e"}.get(int(v[0]), "phi and delta_e")
            what = f"{chan} stuck" if int(v[1]) == ACTUATOR_STUCK else f"{chan} effectiveness {v[2]:g}"
        else:
            what = "plant link dropped"
        return f"inject {what} {at} {lasting}"


def _finite(params: tuple[float, ...]) -> None:
    if not all(math.isfinite(p) for p in params):
        raise InjectionError("a parameter is not finite")


def _bounded(name: str, value: float, limit: float, unit: str) -> float:
    if abs(value) > limit:
        raise InjectionError(f"{name} {value:g} {unit} is beyond +-{limit:g} {unit}")
    return value


def _duration_steps(duration_s: float, control_period_s: float) -> int:
    if duration_s < 0:
        raise InjectionError(f"duration {duration_s:g} s is negative")
    return round(duration_s / control_period_s)


def injection_from_command(command: int, params: tuple[float, ...], *, next_step: int,
                           control_period_s: float) -> Injection:
    """The injection a ``COMMAND_LONG`` asks for (module docstring), validated.

    Parameters
    ----------
    command : int
        A key of :data:`INJECTION_COMMANDS`.
    params : tuple of 7 float
        param1 .. param7.
    next_step : int
        The first control step the controller can still reach (a start in the past is refused).
    control_period_s : float
        Converts times to control steps (the nearest step).

    Raises
    ------
    InjectionError
        With the reason: an unknown command, a non-finite or out-of-bounds parameter, a start in
        the past, a duration that rounds to no step.
    """
    if command not in INJECTION_COMMANDS:
        raise InjectionError(f"command {command} is not an injection")
    if len(params) != 7:
        raise InjectionError(f"an injection has 7 parameters, got {len(params)}")
    _finite(params)
    p1, p2, p3, p4, _, _, at_s = params
    if at_s < 0:
        start = next_step
    else:
        start = round(at_s / control_period_s)
        if start < next_step:
            raise InjectionError(f"start t = {at_s:g} s is past (the next control step is "
                                 f"t = {next_step * control_period_s:g} s)")
    kind = INJECTION_COMMANDS[command]
    if kind == INJECT_GUST:
        alpha = _bounded("gust alpha", p1, MAX_GUST_ALPHA_DEG, "deg")
        speed = _bounded("gust airspeed", p2, MAX_GUST_AIRSPEED_FTPS, "ft/s")
        if alpha == 0 and speed == 0:
            raise InjectionError("a gust needs an alpha or an airspeed")
        n = _duration_steps(p3, control_period_s)
        if p3 > 0 and n == 0:
            raise InjectionError(f"duration {p3:g} s is shorter than half a control period")
        return Injection(kind, start, n, (speed, math.radians(alpha), 0.0, 0.0))
    if kind == INJECT_KICK:
        dh = _bounded("altitude kick", p1, MAX_KICK_ALTITUDE_FT, "ft")
        dv = _bounded("velocity kick", p2, MAX_KICK_VELOCITY_FTPS, "ft/s")
        da = _bounded("alpha kick", p3, MAX_KICK_ALPHA_DEG, "deg")
        dq = _bounded("pitch-rate kick", p4, MAX_KICK_Q_DEGPS, "deg/s")
        if dh == dv == da == dq == 0:
            raise InjectionError("a kick needs a non-zero H, V, alpha or Q")
        return Injection(kind, start, 1, (dh, dv, math.radians(da), math.radians(dq)))
    if kind == INJECT_ACTUATOR:
        channel, mode, effectiveness = round(p1), round(p2), p3
        if channel not in CHANNELS.values() or channel != p1:
            raise InjectionError(f"actuator channel {p1:g} is not 1 (phi), 2 (delta_e) or 3 (both)")
        if mode not in (ACTUATOR_STUCK, ACTUATOR_SCALED) or mode != p2:
            raise InjectionError(f"actuator fault mode {p2:g} is not 0 (stuck) or 1 (effectiveness)")
        if mode == ACTUATOR_SCALED and not 0.0 <= effectiveness <= 1.0:
            raise InjectionError(f"effectiveness {effectiveness:g} is outside [0, 1]")
        n = _duration_steps(p4, control_period_s)
        if p4 > 0 and n == 0:
            raise InjectionError(f"duration {p4:g} s is shorter than half a control period")
        return Injection(kind, start, n, (float(channel), float(mode),
                                          effectiveness if mode == ACTUATOR_SCALED else 1.0, 0.0))
    periods = round(p1)
    if periods != p1 or not 1 <= periods <= MAX_LINK_DROP_PERIODS:
        raise InjectionError(f"link drop of {p1:g} periods: a whole number in [1, {MAX_LINK_DROP_PERIODS}] needed")
    return Injection(kind, start, periods, (0.0, 0.0, 0.0, 0.0))


def active_bits(injections: list[Injection], step: int) -> int:
    """OR of the kinds acting at ``step`` (the flight log's ``injection`` column)."""
    bits = 0
    for inj in injections:
        if inj.active(step):
            bits |= inj.kind
    return bits


def injection_command(kind: str, *, at_s: float = -1.0, alpha_deg: float = 0.0, airspeed_ftps: float = 0.0,
                      duration_s: float = 0.0, altitude_ft: float = 0.0, velocity_ftps: float = 0.0,
                      q_degps: float = 0.0, channel: str = "both", mode: str = "stuck", effectiveness: float = 1.0,
                      periods: int = 1) -> tuple[int, tuple[float, ...]]:
    """The ``COMMAND_LONG`` (command, param1 .. param7) asking for one injection by name.

    Parameters
    ----------
    kind : str
        ``gust``, ``kick``, ``actuator`` or ``link_drop``.
    at_s : float
        Simulated start time, s; negative for the next control step.
    alpha_deg, airspeed_ftps : float
        gust: the perturbation; kick: ``alpha_deg`` is added to alpha.
    duration_s : float
        gust and actuator: how long, s (0: the rest of the flight).
    altitude_ft, velocity_ftps, q_degps : float
        kick: added to H, V and Q.
    channel, mode, effectiveness : str, str, float
        actuator: ``phi`` / ``delta_e`` / ``both``; ``stuck`` or ``effectiveness`` (scaled by it).
    periods : int
        link_drop: control periods N.

    Raises
    ------
    InjectionError
        An unknown kind, channel or mode.
    """
    if kind == "gust":
        return MAV_CMD_HSV_INJECT_GUST, (alpha_deg, airspeed_ftps, duration_s, 0.0, 0.0, 0.0, at_s)
    if kind == "kick":
        return MAV_CMD_HSV_INJECT_KICK, (altitude_ft, velocity_ftps, alpha_deg, q_degps, 0.0, 0.0, at_s)
    if kind == "actuator":
        if channel not in CHANNELS:
            raise InjectionError(f"actuator channel {channel!r} is not one of {', '.join(CHANNELS)}")
        if mode not in ("stuck", "effectiveness"):
            raise InjectionError(f"actuator fault {mode!r} is not 'stuck' or 'effectiveness'")
        code = ACTUATOR_STUCK if mode == "stuck" else ACTUATOR_SCALED
        return MAV_CMD_HSV_INJECT_ACTUATOR, (float(CHANNELS[channel]), float(code), effectiveness, duration_s,
                                             0.0, 0.0, at_s)
    if kind == "link_drop":
        return MAV_CMD_HSV_INJECT_LINK_DROP, (float(periods), 0.0, 0.0, 0.0, 0.0, 0.0, at_s)
    raise InjectionError(f"injection kind {kind!r} is not one of {', '.join(KIND_NAMES.values())}")
