"""The controller's tunables served by the MAVLink PARAM protocol (PARAM_REQUEST_LIST/READ, PARAM_SET).

``HSV_PLANT_TMO`` and ``HSV_GCS_TMO`` (failsafe timeouts), ``HSV_GS_RATE`` (the ground-station
stream rate) and the reference prefilter's rate limits ``HSV_RATE_{V,H}_{UP,DN}``.
"""

from __future__ import annotations

from typing import Any

from flight_controller.fc_config import Controller, FlightControllerConfig, Parameter

PREFILTER_PARAMETERS: tuple[tuple[str, str, str, float, str], ...] = (
    ("HSV_RATE_V_UP", "velocity", "rate_up", 100.0, "ft/s^2"),
    ("HSV_RATE_V_DN", "velocity", "rate_down", 100.0, "ft/s^2"),
    ("HSV_RATE_H_UP", "altitude", "rate_up", 500.0, "ft/s"),
    ("HSV_RATE_H_DN", "altitude", "rate_down", 500.0, "ft/s"),
)
"""(parameter, prefilter channel, attribute, maximum, unit) of the reference prefilter's rate limits."""


def controller_parameters(cfg: FlightControllerConfig, controller: Controller) -> dict[str, Parameter]:
    """The parameters with their current values (the prefilter's when the controller has one)."""
    items = [
        Parameter("HSV_PLANT_TMO", cfg.plant_timeout_s, 0.1, 600.0, "s", "plant link loss timeout (real time)"),
        Parameter("HSV_GCS_TMO", cfg.gcs_timeout_s, 0.5, 600.0, "s", "ground-station loss report timeout"),
        Parameter("HSV_GS_RATE", cfg.gs_stream_hz, 0.1, 50.0, "Hz", "ATTITUDE/VFR_HUD/status stream rate"),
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


def parameter_name(raw: Any) -> str:
    """A PARAM_* message's ``param_id`` as text (bytes or str, NUL padding removed)."""
    name = raw.decode(errors="replace") if isinstance(raw, bytes) else str(raw)
    return name.rstrip("\x00")
