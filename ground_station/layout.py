"""The operator's rerun layout: what each entity holds, in which colours, and the default blueprint.

The recording's entities (:data:`SERIES`, one ``Scalars`` batch per control step each, its series
the instances, named and coloured by a static ``SeriesLines``), the event marks drawn on the plots
(:data:`MARKS`, ``SeriesPoints`` at the events' times), the 3-D trajectory (:data:`TRAJECTORY`), the
event log (:data:`EVENTS_ENTITY`, ``TextLog``) and the run's summary (:data:`SUMMARY_ENTITY`,
``TextDocument``), and :func:`blueprint`, the default layout (docs/operator.md):

* the time line ``sim_time`` (simulated seconds), following the newest data;
* tab *Whole flight*: every plot from the first step to the newest, 4 x 4 cells (the flexible
  modes and the disturbances share the last one);
* tab *Live (last 30 s)*: the plots an operator watches, a trailing 30 s window;
* on the right, always in view: the 3-D trajectory, the event log and the summary.

Each series of a plot has its own named colour (:data:`PALETTE`; no two alike on one plot); limits
(input limits, envelope, the control period) are thin red lines; the Lyapunov value is shown as
log10; angles are in degrees. The disturbances are the simulator's truth (the plant reports them,
the law never reads them): w1 and w2 at the step, the gust over the period that ended at it.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any, Final

PALETTE: Final[dict[str, tuple[int, int, int, int]]] = {
    "sky": (86, 180, 233, 255),
    "orange": (230, 159, 0, 255),
    "green": (0, 205, 140, 255),
    "yellow": (240, 228, 66, 255),
    "purple": (204, 121, 167, 255),
    "white": (235, 235, 235, 255),
    "blue": (70, 110, 255, 255),
    "red": (235, 45, 45, 255),
    "grey": (150, 150, 150, 255),
    "sky band": (86, 180, 233, 90),
    "orange band": (230, 159, 0, 110),
}
"""Named colours (Okabe-Ito where it has them, brightened for the viewer's dark background); ``red``
is kept for limits; a ``band`` is a translucent wide line under a thin one (the two stay visible
where they coincide: a reference and the value tracking it, the proposed and the active mode)."""

MODE_COLOURS: Final[tuple[str, ...]] = ("sky", "orange", "green", "purple", "yellow", "white")
"""Colour of mode sigma = 1, 2, ... in the 3-D view (cycled past six modes)."""


@dataclass(frozen=True)
class Series:
    """One line of a plot.

    Attributes
    ----------
    name : str
        Legend name, with its unit.
    column : str
        Name of the column in :func:`ground_station.derive.derive_columns`'s output.
    colour : str
        Key of :data:`PALETTE`.
    width : float
        Line width in points.
    bound : bool
        A limit (a constant): hidden in the live tab's altitude and velocity plots, whose axes then
        follow the flight.
    carries_marks : bool
        The plot's event marks sit on this series (:func:`marked`).
    """

    name: str
    column: str
    colour: str
    width: float = 1.5
    bound: bool = False
    carries_marks: bool = False


def limit(name: str, column: str) -> Series:
    """A limit drawn as a thin red line."""
    return Series(name, column, "red", 1.0, bound=True)


def marked(series: tuple[Series, ...]) -> Series:
    """The series a plot's event marks sit on: the one that carries them, else the first that is
    neither a band nor a limit."""
    return next((s for s in series if s.carries_marks), None) or next(
        s for s in series if not s.bound and not s.colour.endswith("band"))


SERIES: Final[tuple[tuple[str, tuple[Series, ...]], ...]] = (
    ("altitude", (Series("H_ref (band)", "H_ref_ft", "orange band", 8.0), Series("H_cmd", "H_cmd_ft", "white", 1.0),
                  Series("H", "H_ft", "sky", 2.0, carries_marks=True), limit("envelope", "H_min_ft"),
                  limit("envelope", "H_max_ft"))),
    ("velocity", (Series("V_ref (band)", "V_ref_ftps", "orange band", 8.0), Series("V_cmd", "V_cmd_ftps", "white", 1.0),
                  Series("V", "V_ftps", "sky", 2.0, carries_marks=True), limit("envelope", "V_min_ftps"),
                  limit("envelope", "V_max_ftps"))),
    ("errors/altitude", (Series("H - H_ref", "H_err_ft", "sky"),)),
    ("errors/velocity", (Series("V - V_ref", "V_err_ftps", "orange"),)),
    ("angles", (Series("theta (band)", "theta_deg", "sky band", 8.0), Series("alpha", "alpha_deg", "orange"),
                Series("gamma", "gamma_deg", "green"),
                Series("alpha_g (gust, last period)", "gust_alpha_deg", "yellow"))),
    ("pitch_rate", (Series("q", "q_degps", "purple"),)),
    ("inputs/phi", (Series("phi", "phi", "green", 2.0), limit("min", "phi_min"), limit("max", "phi_max"))),
    ("inputs/delta_e", (Series("delta_e", "delta_e_deg", "yellow", 2.0), limit("min", "delta_e_min_deg"),
                        limit("max", "delta_e_max_deg"))),
    ("mode", (Series("proposed (band)", "mode_proposed", "sky band", 8.0), Series("sigma", "mode", "sky", 2.0))),
    ("dwell/time_left", (Series("tau-portion left", "tau_left_s", "orange"),
                         Series("T-portion left", "t_left_s", "sky"))),
    ("dwell/gate", (Series("T-portion switches left", "switches_left", "green", 2.0),
                    Series("switch allowed", "allowed", "white", 1.0),
                    Series("waiting", "waiting", "purple", 1.0))),
    ("lyapunov", (Series("log10 V_sigma", "log10_lyapunov", "purple"),)),
    ("flags", (Series("phi saturated", "lane_sat_phi", "green", 4.0),
               Series("delta_e saturated", "lane_sat_de", "yellow", 4.0),
               Series("integrator frozen", "lane_frozen", "purple", 4.0),
               Series("injection acting", "lane_injection", "orange", 4.0))),
    ("timing", (Series("cycle (state to state)", "cycle_us", "sky"), Series("compute", "compute_us", "orange"),
                limit("control period", "period_us"))),
    ("weights", tuple(Series(f"lambda_{k}", f"w{k}", c) for k, c in
                      enumerate(("sky", "orange", "green", "yellow", "purple", "white")))),
    ("flex", (Series("eta1", "eta1", "sky"), Series("eta2", "eta2", "orange"))),
    ("disturbances", (Series("w1 on H' (ft/s)", "w1_ftps", "sky"), Series("w2 on V' (ft/s^2)", "w2_ftps2", "orange"),
                      Series("u_g gust, last period (ft/s)", "gust_u_ftps", "green"))),
)
"""Every per-step entity: (entity path, its series). One entity holds its series as the instances of
one ``Scalars`` batch per step, so that a flush makes one chunk per entity (see
:class:`ground_station.rerun_bridge.BridgeConfig`). A series whose column the flight does not
have (a limit the controller's configuration does not give) is left out."""

COUNT_ENTITY: Final[str] = "altitude"
"""Entity whose row count equals the number of control steps logged."""

FLAG_LANES: Final[dict[str, float]] = {"lane_frozen": 1.0, "lane_sat_de": 2.0, "lane_sat_phi": 3.0,
                                       "lane_injection": 4.0}
"""Height of each flag's lane in the ``flags`` plot (drawn where the flag is set, a gap elsewhere)."""


@dataclass(frozen=True)
class MarkKind:
    """How one kind of event is marked on the plots.

    Attributes
    ----------
    name : str
        Legend name.
    marker : str
        ``rerun.components.MarkerShape`` name.
    colour : str
        Key of :data:`PALETTE`.
    plots : tuple of str
        Entities of :data:`SERIES` it is drawn on (at the value of their :func:`marked` series).
    """

    name: str
    marker: str
    colour: str
    plots: tuple[str, ...]


_TRACKING = ("altitude", "velocity", "errors/altitude", "errors/velocity")
MARKS: Final[dict[str, MarkKind]] = {
    "switch": MarkKind("mode switch", "Diamond", "white",
                       (*_TRACKING, "mode", "dwell/time_left", "lyapunov", "angles")),
    "wait": MarkKind("supervisor waits", "Circle", "purple", ("mode", "dwell/time_left", "dwell/gate")),
    "command": MarkKind("command accepted", "Up", "green", _TRACKING),
    "refused": MarkKind("command refused", "Cross", "red", _TRACKING),
    "failsafe": MarkKind("failsafe", "Asterisk", "red", (*_TRACKING, "mode", "timing")),
    "injection": MarkKind("injection", "Square", "yellow", (*_TRACKING, "angles")),
    "deadline_miss": MarkKind("deadline missed", "Cross", "red", ("timing",)),
}
"""Event marks (``<plot>/marks/<kind>``): one ``SeriesPoints`` entity per plot and kind."""

EVENTS_ENTITY: Final[str] = "events"
"""``TextLog`` of the events: switches, waits, commands, failsafes, injections, status texts, the end."""
SUMMARY_ENTITY: Final[str] = "summary"
"""``TextDocument`` (markdown) of the run's summary, logged at the end of the flight."""
TRAJECTORY: Final[str] = "trajectory"
"""3-D view root (z up): ``path`` (``LineStrips3D`` segments coloured by mode) and ``vehicle``
(``Transform3D`` at the position, pitched by theta, with a ``Boxes3D`` body coloured by mode)."""
TRAJECTORY_PERIOD_S: Final[float] = 0.1
"""Simulated time between two points of the 3-D trajectory."""
DOWNRANGE_UNIT_FT: Final[float] = 1000.0
"""The 3-D view's x is downrange in thousands of feet and z is the altitude above the start in feet:
the vertical scale is 1000 times the horizontal one (a 3500 ft climb over 3.8 million feet)."""
VEHICLE_HALF_SIZE: Final[tuple[float, float, float]] = (150.0, 45.0, 30.0)
"""Half sizes of the vehicle's body in the 3-D view (view units)."""
LIVE_WINDOW_S: Final[float] = 30.0
"""Length of the live tab's trailing window."""

_WHOLE_FLIGHT = (
    ("altitude", "Altitude H (ft)"), ("velocity", "Velocity V (ft/s)"),
    ("errors/altitude", "Tracking error H - H_ref (ft)"), ("errors/velocity", "Tracking error V - V_ref (ft/s)"),
    ("angles", "Angles (deg): theta, alpha, gamma = theta - alpha"), ("pitch_rate", "Pitch rate q (deg/s)"),
    ("inputs/phi", "Fuel ratio phi against its limits"),
    ("inputs/delta_e", "Elevator delta_e against its limits (deg)"),
    ("mode", "Mode sigma (line) and proposed (band)"), ("dwell/time_left", "Switch gate: time left (s)"),
    ("dwell/gate", "Switch gate: T-portion budget, allowed (1/0), waiting (1/0)"),
    ("lyapunov", "Lyapunov value V_sigma (log10)"),
    ("flags", "Saturation, anti-windup, injections (lanes)"), ("timing", "Timing (us): cycle, compute, period"),
    ("weights", "Polytope weights lambda"), ("flex", "Flexible modes eta1, eta2"),
    ("disturbances", "Disturbances (simulator truth): w1, w2, airspeed gust"),
)
_STACKED = ("flex", "disturbances")
"""Plots of the whole-flight tab that share its last cell, one above the other (4 x 4 cells)."""
_LIVE = ("altitude", "velocity", "errors/altitude", "errors/velocity", "angles", "pitch_rate", "inputs/phi",
         "inputs/delta_e", "mode", "dwell/time_left", "lyapunov", "timing")


TRAJECTORY_TITLE: Final[str] = "Trajectory by mode: x downrange (kft), z H - H0 (ft)"
"""The 3-D view's title."""


def view_titles() -> list[str]:
    """The titles of the default layout's views: the whole-flight tab's, the live tab's, then the side's."""
    titles = dict(_WHOLE_FLIGHT)
    return [*titles.values(), *(titles[e] for e in _LIVE), TRAJECTORY_TITLE, "Events", "Summary"]


def blueprint(*, control_period_s: float | None = None) -> Any:
    """The default layout (module docstring); ``control_period_s`` bounds the timing plot's axis."""
    import rerun as rr
    import rerun.blueprint as rrb
    from rerun.blueprint.encodings import TextLogColumn, TimelineColumn

    whole = rrb.TimeRange(start=rrb.TimeRangeBoundary.infinite(), end=rrb.TimeRangeBoundary.infinite())
    trailing = rrb.TimeRange(start=rrb.TimeRangeBoundary.cursor_relative(seconds=-LIVE_WINDOW_S),
                             end=rrb.TimeRangeBoundary.cursor_relative(seconds=0.0))

    series = dict(SERIES)

    def plot(entity: str, title: str, time_range: Any) -> Any:
        axis_y = None
        if entity == "timing" and control_period_s:
            axis_y = rrb.ScalarAxis(range=(0.0, 1.5e6 * control_period_s))
        elif entity == "flags":
            axis_y = rrb.ScalarAxis(range=(0.0, 5.0))
        overrides: dict[Any, Any] | None = None  # rerun types the keys invariantly (EntityPath | str)
        if time_range is trailing and entity in ("altitude", "velocity"):
            visible = [not s.bound for s in series[entity]]
            overrides = {f"/{entity}": rr.SeriesLines.from_fields(visible_series=visible)}
        return rrb.TimeSeriesView(name=title, origin=f"/{entity}", axis_y=axis_y, overrides=overrides,
                                  time_ranges=rrb.VisibleTimeRange("sim_time", range=time_range),
                                  axis_x=rrb.TimeAxis(view_range=time_range),
                                  plot_legend=rrb.PlotLegend(corner="LeftTop"))

    titles = dict(_WHOLE_FLIGHT)
    cells = [plot(e, t, whole) for e, t in _WHOLE_FLIGHT if e not in _STACKED]
    cells.append(rrb.Vertical(*(plot(e, titles[e], whole) for e in _STACKED)))
    tabs = rrb.Tabs(
        rrb.Grid(*cells, grid_columns=4, name="Whole flight"),
        rrb.Grid(*(plot(e, titles[e], trailing) for e in _LIVE), grid_columns=4,
                 name=f"Live (last {LIVE_WINDOW_S:g} s)"),
        active_tab=0,
    )
    side = rrb.Vertical(
        rrb.Spatial3DView(name=TRAJECTORY_TITLE,
                          origin=f"/{TRAJECTORY}", time_ranges=rrb.VisibleTimeRange("sim_time", range=whole)),
        rrb.TextLogView(name="Events", origin=f"/{EVENTS_ENTITY}",
                        rows=rrb.TextLogRows(filter_by_log_level=["CRITICAL", "ERROR", "WARN", "INFO"]),
                        columns=rrb.TextLogColumns(
                            timeline_columns=[TimelineColumn("sim_time"), TimelineColumn("step", visible=False)],
                            text_log_columns=[TextLogColumn("LogLevel"), TextLogColumn("Body"),
                                              TextLogColumn("EntityPath", visible=False)])),
        rrb.TextDocumentView(name="Summary", origin=f"/{SUMMARY_ENTITY}"),
        row_shares=[2.0, 2.0, 1.6],
    )
    return rrb.Blueprint(
        rrb.Horizontal(tabs, side, column_shares=[3.0, 1.0]),
        rrb.TimePanel(timeline="sim_time", play_state="following", state="collapsed"),
        rrb.BlueprintPanel(state="collapsed"),
        rrb.SelectionPanel(state="collapsed"),
        auto_views=False,
    )
