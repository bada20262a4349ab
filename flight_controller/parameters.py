"""The controller's tunables served by the MAVLink PARAM protocol (PARAM_REQUEST_LIST/READ, PARAM_SET).

``HSV_PLANT_TMO`` and ``HSV_GCS_TMO`` (failsafe timeouts), ``HSV_GS_RATE`` (the ground-station
stream rate), the start point of the ground track ``HSV_START_LAT``, ``HSV_START_LON``,
``HSV_START_HDG`` (:mod:`flight_controller.navigation`) and the reference prefilter's rate limits
``HSV_RATE_{V,H}_{UP,DN}``. :class:`ParameterProtocol` answers the PARAM messages.
"""

from __future__ import annotations

import math
from typing import Any

from flight_controller.fc_config import Controller, FlightControllerConfig, Parameter
from flight_controller.navigation import StartPoint

PREFILTER_PARAMETERS: tuple[tuple[str, str, str, float, str], ...] = (
    ("HSV_RATE_V_UP", "velocity", "rate_up", 100.0, "ft/s^2"),
    ("HSV_RATE_V_DN", "velocity", "rate_down", 100.0, "ft/s^2"),
    ("HSV_RATE_H_UP", "altitude", "rate_up", 500.0, "ft/s"),
    ("HSV_RATE_H_DN", "altitude", "rate_down", 500.0, "ft/s"),
)
"""(parameter, prefilter channel, attribute, maximum, unit) of the reference prefilter's rate limits."""

START_PARAMETERS = ("HSV_START_LAT", "HSV_START_LON", "HSV_START_HDG")
"""The start point's latitude, longitude and true heading (deg)."""


def controller_parameters(cfg: FlightControllerConfig, controller: Controller) -> dict[str, Parameter]:
    """The parameters with their current values (the prefilter's when the controller has one)."""
    items = [
        Parameter("HSV_PLANT_TMO", cfg.plant_timeout_s, 0.1, 600.0, "s", "plant link loss timeout (real time)"),
        Parameter("HSV_GCS_TMO", cfg.gcs_timeout_s, 0.5, 600.0, "s", "ground-station loss report timeout"),
        Parameter("HSV_GS_RATE", cfg.gs_stream_hz, 0.1, 50.0, "Hz", "ATTITUDE/VFR_HUD/status stream rate"),
        Parameter("HSV_START_LAT", cfg.start_latitude_deg, -90.0, 90.0, "deg", "ground track start latitude"),
        Parameter("HSV_START_LON", cfg.start_longitude_deg, -180.0, 180.0, "deg", "ground track start longitude"),
        Parameter("HSV_START_HDG", cfg.start_heading_deg, 0.0, 360.0, "deg", "ground track start true heading"),
    ]
    pre = getattr(controller, "prefilter", None)
    for name, channel, attr, maximum, unit in PREFILTER_PARAMETERS:
        obj = getattr(pre, channel, None)
        if obj is not None and hasattr(obj, attr):
            items.append(Parameter(name, float(getattr(obj, attr)), 0.1, maximum, unit,
                                   f"prefilter {channel} {attr.replace('_', ' ')} limit"))
    return {p.name: p for p in items}


def apply_parameter(params: dict[str, Parameter], controller: Controller, name: str, value: float) -> None:
    """Set a (checked) value: the prefilter's limit takes it at once."""
    pre = getattr(controller, "prefilter", None)
    for pname, channel, attr, _, _ in PREFILTER_PARAMETERS:
        if pname == name:
            setattr(getattr(pre, channel), attr, value)
    params[name].value = value


def start_point(params: dict[str, Parameter]) -> StartPoint:
    """The ground track's start point as the parameters now say."""
    lat, lon, heading = (params[name].value for name in START_PARAMETERS)
    return StartPoint(lat, lon, heading)


def parameter_name(raw: Any) -> str:
    """A PARAM_* message's ``param_id`` as text (bytes or str, NUL padding removed)."""
    name = raw.decode(errors="replace") if isinstance(raw, bytes) else str(raw)
    return name.rstrip("\x00")


class ParameterProtocol:
    """PARAM_VALUE answers of one controller's parameters (float32, indexed in their order).

    Parameters
    ----------
    params : dict of str to Parameter
        The parameters (:func:`controller_parameters`); values change in place.
    controller : Controller
        Takes the prefilter's limits.
    mav : pymavlink MAVLink
        Encoder of the answers.
    param_type : int
        ``MAV_PARAM_TYPE_REAL32`` of the dialect.
    """

    def __init__(self, params: dict[str, Parameter], controller: Controller, mav: Any, param_type: int) -> None:
        self.params = params
        self.controller = controller
        self.mav = mav
        self.param_type = param_type

    def value(self, name: str) -> Any:
        """PARAM_VALUE of one parameter."""
        return self.mav.param_value_encode(name.encode(), self.params[name].value, self.param_type, len(self.params),
                                           list(self.params).index(name))

    def all_values(self) -> list[Any]:
        """PARAM_REQUEST_LIST: every PARAM_VALUE in order."""
        return [self.value(name) for name in self.params]

    def read(self, msg: Any) -> Any | None:
        """PARAM_REQUEST_READ by name or index: its PARAM_VALUE, or None for neither."""
        names = list(self.params)
        name = parameter_name(msg.param_id)
        if name in self.params:
            return self.value(name)
        if 0 <= msg.param_index < len(names):
            return self.value(names[msg.param_index])
        return None

    def write(self, msg: Any) -> tuple[str, str]:
        """PARAM_SET within the parameter's bounds: (name, refusal text or "").

        An unknown name is refused; a known one's value now in force is :meth:`value` (echoed
        whether the write was taken or refused)."""
        name = parameter_name(msg.param_id)
        p = self.params.get(name)
        if p is None:
            return name, f"unknown parameter {name}"
        value = float(msg.param_value)
        if not (math.isfinite(value) and p.minimum <= value <= p.maximum):
            return name, f"{name}={value:g} refused: outside [{p.minimum:g}, {p.maximum:g}] {p.unit}"
        apply_parameter(self.params, self.controller, name, value)
        return name, ""
