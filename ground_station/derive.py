"""What the operator's layout plots, computed from the telemetry records of one flush.

:func:`derive_columns` turns a block of :class:`interfaces.topics.TelemetrySample` records (one row
per control step) into the named columns of :data:`ground_station.layout.SERIES`: tracking errors,
angles in degrees, the flight-path angle gamma = theta - alpha, the simulator's disturbances (the
``truth_*`` fields), log10 of the Lyapunov value, the
dwell gate's time and switches left (the rule of :class:`flight_controller.supervisor.Supervisor`:
a switch is admissible once the active mode has dwelled its tau, or when it can join the open
T-portion, that is its switches plus one stay within Q and its length plus the current interval
stays within T), the flags as lanes and the limits of the controller's configuration.
:class:`Trajectory` integrates the downrange distance, :class:`FlightStats` keeps the numbers of
the run's summary (constant memory over any flight).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Any

import numpy as np
from numpy.typing import NDArray

from ground_station.layout import DOWNRANGE_UNIT_FT, FLAG_LANES, TRAJECTORY_PERIOD_S
from interfaces.arrays import FloatArray, IntArray
from interfaces.topics import (
    FLAG_INTEGRATOR_FROZEN,
    FLAG_SATURATED_DELTA_E,
    FLAG_SATURATED_PHI,
    TELEMETRY_FIELDS,
)

INDEX: dict[str, int] = {name: i for i, name in enumerate(TELEMETRY_FIELDS)}
"""Column of each :data:`interfaces.topics.TELEMETRY_FIELDS` field in a telemetry table."""
LYAPUNOV_FLOOR = 1e-300
"""Smallest Lyapunov value whose log10 is taken (V_sigma is positive semi-definite)."""


@dataclass(frozen=True)
class FlightContext:
    """What the controller's configuration (``hsv/<vehicle>/fc/config``) tells the layout.

    Attributes
    ----------
    limits : dict
        ``phi_min``, ``phi_max``, ``delta_e_min_rad``, ``delta_e_max_rad`` (empty when not given).
    envelope : dict
        ``velocity_min_ftps``, ``velocity_max_ftps``, ``altitude_min_ft``, ``altitude_max_ft``.
    control_period_s : float or None
    rule : str
        Switching class (``pdt``, ``mpdt``, ``arbitrary``, ``none``; empty when not given).
    persistence_period_s, q_max : float or None
        T and Q of the (M)PDT rule.
    initial_dwell_satisfied : bool
        The first interval counts as a complete tau-portion.
    method : str
    """

    limits: dict[str, float] = field(default_factory=dict)
    envelope: dict[str, float] = field(default_factory=dict)
    control_period_s: float | None = None
    rule: str = ""
    persistence_period_s: float | None = None
    q_max: float | None = None
    initial_dwell_satisfied: bool = True
    method: str = ""

    @classmethod
    def from_config(cls, config: dict[str, Any]) -> FlightContext:
        """Read the configuration JSON (missing parts stay empty)."""
        sw = config.get("switching") or {}
        return cls(limits=dict(config.get("input_limits") or {}), envelope=dict(config.get("envelope") or {}),
                   control_period_s=config.get("control_period_s"), rule=str(sw.get("rule", "")),
                   persistence_period_s=sw.get("persistence_period_s"), q_max=sw.get("q_max"),
                   initial_dwell_satisfied=bool(sw.get("initial_dwell_satisfied", True)),
                   method=str(config.get("method", "")))

    @property
    def has_t_portion(self) -> bool:
        """Whether the rule has T-portions (PDT, MPDT) and the configuration gave T and Q."""
        return self.rule in ("pdt", "mpdt") and self.persistence_period_s is not None and self.q_max is not None


def derive_columns(table: FloatArray, ctx: FlightContext) -> dict[str, FloatArray]:
    """The plotted columns of a telemetry table (rows: steps, columns: :data:`INDEX`).

    A column the context cannot give (a limit, T and Q) is absent, for every table alike: the
    keys depend on ``ctx`` only, so an empty table gives the columns of every flush.
    """

    def col(name: str) -> FloatArray:
        return table[:, INDEX[name]]

    n = len(table)
    alpha, theta = col("alpha_rad"), col("theta_rad")
    flags = col("flags").astype(np.int64)
    out: dict[str, FloatArray] = {
        "H_ft": col("altitude_ft"), "H_ref_ft": col("reference_altitude_ft"), "H_cmd_ft": col("commanded_altitude_ft"),
        "V_ftps": col("velocity_ftps"), "V_ref_ftps": col("reference_velocity_ftps"),
        "V_cmd_ftps": col("commanded_velocity_ftps"),
        "H_err_ft": col("altitude_ft") - col("reference_altitude_ft"),
        "V_err_ftps": col("velocity_ftps") - col("reference_velocity_ftps"),
        "alpha_deg": np.degrees(alpha), "theta_deg": np.degrees(theta), "gamma_deg": np.degrees(theta - alpha),
        "q_degps": np.degrees(col("pitch_rate_radps")), "phi": col("phi"),
        "delta_e_deg": np.degrees(col("delta_e_rad")),
        "mode": col("mode"), "mode_proposed": col("mode_proposed"),
        "allowed": col("switch_allowed"), "waiting": col("waiting"),
        "log10_lyapunov": np.log10(np.maximum(col("lyapunov"), LYAPUNOV_FLOOR)),
        "compute_us": col("compute_us"), "cycle_us": col("cycle_us"),
        "eta1": col("eta1"), "eta2": col("eta2"),
        **{f"w{k}": col(f"w{k}") for k in range(6)},
        "w1_ftps": col("truth_w1_ftps"), "w2_ftps2": col("truth_w2_ftps2"),
        "gust_u_ftps": col("truth_gust_u_ftps"), "gust_alpha_deg": np.degrees(col("truth_gust_alpha_rad")),
    }
    for lane, bit in (("lane_sat_phi", FLAG_SATURATED_PHI), ("lane_sat_de", FLAG_SATURATED_DELTA_E),
                      ("lane_frozen", FLAG_INTEGRATOR_FROZEN)):
        out[lane] = np.where(flags & bit, FLAG_LANES[lane], np.nan)
    out["lane_injection"] = np.where(col("injection") != 0, FLAG_LANES["lane_injection"], np.nan)
    first_interval = (col("switches") == 0) & ctx.initial_dwell_satisfied
    out["tau_left_s"] = np.where(first_interval, 0.0, np.maximum(col("dwell_required_s") - col("dwell_elapsed_s"), 0.0))
    if ctx.has_t_portion:
        assert ctx.persistence_period_s is not None and ctx.q_max is not None
        switches_left = ctx.q_max - col("t_portion_switches")
        t_left = ctx.persistence_period_s - col("t_portion_elapsed_s") - col("dwell_elapsed_s")
        out["switches_left"] = switches_left
        out["t_left_s"] = np.where(switches_left >= 1, np.maximum(t_left, 0.0), 0.0)
    lim = ctx.limits
    if all(k in lim for k in ("phi_min", "phi_max", "delta_e_min_rad", "delta_e_max_rad")):
        out["phi_min"], out["phi_max"] = np.full(n, lim["phi_min"]), np.full(n, lim["phi_max"])
        out["delta_e_min_deg"] = np.full(n, math.degrees(lim["delta_e_min_rad"]))
        out["delta_e_max_deg"] = np.full(n, math.degrees(lim["delta_e_max_rad"]))
    env = ctx.envelope
    if all(k in env for k in ("velocity_min_ftps", "velocity_max_ftps", "altitude_min_ft", "altitude_max_ft")):
        out["V_min_ftps"] = np.full(n, env["velocity_min_ftps"])
        out["V_max_ftps"] = np.full(n, env["velocity_max_ftps"])
        out["H_min_ft"], out["H_max_ft"] = np.full(n, env["altitude_min_ft"]), np.full(n, env["altitude_max_ft"])
    if ctx.control_period_s:
        out["period_us"] = np.full(n, ctx.control_period_s * 1e6)
    return out


class Trajectory:
    """Downrange distance by integrating V cos(gamma) over simulated time (trapezoids), and the
    points of the 3-D view every :data:`ground_station.layout.TRAJECTORY_PERIOD_S`.

    Parameters
    ----------
    control_period_s : float or None
        Sets the decimation (every step when unknown).
    """

    def __init__(self, control_period_s: float | None) -> None:
        self.every = max(1, round(TRAJECTORY_PERIOD_S / control_period_s)) if control_period_s else 1
        self.downrange_ft = 0.0
        self._t_s: float | None = None
        self._ground_speed_ftps = 0.0
        self.start_altitude_ft: float | None = None
        self.last_point: tuple[float, float, float] | None = None

    def advance(self, t_s: FloatArray, steps: IntArray, velocity_ftps: FloatArray, gamma_rad: FloatArray,
                altitude_ft: FloatArray) -> tuple[NDArray[np.intp], FloatArray]:
        """Integrate over a block of consecutive steps; return the kept rows and their view positions
        (x downrange in :data:`~ground_station.layout.DOWNRANGE_UNIT_FT`, y 0, z altitude above the start, ft)."""
        ground = velocity_ftps * np.cos(gamma_rad)
        t_prev = t_s[0] if self._t_s is None else self._t_s
        g_prev = ground[0] if self._t_s is None else self._ground_speed_ftps
        dt = np.diff(t_s, prepend=t_prev)
        mean = 0.5 * (ground + np.concatenate([[g_prev], ground[:-1]]))
        x_ft = self.downrange_ft + np.cumsum(mean * dt)
        self.downrange_ft, self._t_s, self._ground_speed_ftps = float(x_ft[-1]), float(t_s[-1]), float(ground[-1])
        if self.start_altitude_ft is None:
            self.start_altitude_ft = float(altitude_ft[0])
        keep = np.flatnonzero(steps % self.every == 0)
        pos = np.column_stack([x_ft[keep] / DOWNRANGE_UNIT_FT, np.zeros(len(keep)),
                               altitude_ft[keep] - self.start_altitude_ft])
        return keep, pos


@dataclass
class FlightStats:
    """Running numbers of the flight for the summary document (constant memory)."""

    steps: int = 0
    t_first_s: float = math.nan
    t_last_s: float = math.nan
    sum_sq: dict[str, float] = field(default_factory=lambda: {"H_err_ft": 0.0, "V_err_ftps": 0.0})
    max_abs: dict[str, float] = field(default_factory=lambda: {"H_err_ft": 0.0, "V_err_ftps": 0.0, "alpha_deg": 0.0})
    steps_flagged: dict[str, int] = field(default_factory=lambda: {k: 0 for k in FLAG_LANES})
    waiting_steps: int = 0
    compute_max_us: float = 0.0
    cycle_max_us: float = 0.0
    lyapunov_first: float = math.nan
    lyapunov_last: float = math.nan
    last: dict[str, float] = field(default_factory=dict)
    time_in_mode_steps: dict[int, int] = field(default_factory=dict)

    def add(self, t_s: FloatArray, cols: dict[str, FloatArray], lyapunov: FloatArray, deadline_misses: float) -> None:
        """Account for one flush's rows."""
        if not len(t_s):
            return
        if self.steps == 0:
            self.t_first_s, self.lyapunov_first = float(t_s[0]), float(lyapunov[0])
        self.steps += len(t_s)
        self.t_last_s, self.lyapunov_last = float(t_s[-1]), float(lyapunov[-1])
        for k in self.sum_sq:
            self.sum_sq[k] += float(np.sum(cols[k] ** 2))
        for k in self.max_abs:
            self.max_abs[k] = max(self.max_abs[k], float(np.max(np.abs(cols[k]))))
        for k in self.steps_flagged:
            if k in cols:
                self.steps_flagged[k] += int(np.count_nonzero(~np.isnan(cols[k])))
        self.waiting_steps += int(np.count_nonzero(cols["waiting"]))
        self.compute_max_us = max(self.compute_max_us, float(np.max(cols["compute_us"])))
        self.cycle_max_us = max(self.cycle_max_us, float(np.max(cols["cycle_us"])))
        modes, counts = np.unique(cols["mode"].astype(np.int64), return_counts=True)
        for m, c in zip(modes.tolist(), counts.tolist(), strict=True):
            self.time_in_mode_steps[m] = self.time_in_mode_steps.get(m, 0) + c
        self.last = {k: float(cols[k][-1]) for k in ("H_ft", "V_ftps", "H_cmd_ft", "V_cmd_ftps")}
        self.last["deadline_misses"] = deadline_misses

    def rms(self, key: str) -> float:
        """Root mean square of a tracking error over the flight."""
        return math.sqrt(self.sum_sq[key] / self.steps) if self.steps else math.nan
