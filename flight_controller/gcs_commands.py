"""Ground-station commands decided from their parameters: the reference commands and the message requests.

MAVLink command parameters are float32 in SI units: converted references are rounded to
:data:`~flight_controller.fc_config.REFERENCE_RESOLUTION` (0.01 ft, 0.01 ft/s) so that a ground
station commanding 9100 ft/s sets exactly 9100 ft/s.
"""

from __future__ import annotations

import math
from typing import Any, Protocol

from flight_controller.fc_config import (
    MAV_CMD_DO_CHANGE_ALTITUDE,
    MAV_CMD_DO_CHANGE_SPEED,
    MAV_CMD_GUIDED_CHANGE_ALTITUDE,
    MAV_CMD_GUIDED_CHANGE_SPEED,
    REFERENCE_RESOLUTION,
    Controller,
)
from interfaces.envelope import Envelope
from interfaces.state import FT_PER_M
from interfaces.topics import TelemetrySample

MAV_CMD_GET_HOME_POSITION = 410
MAV_CMD_REQUEST_MESSAGE = 512
REQUEST_COMMANDS = (MAV_CMD_GET_HOME_POSITION, MAV_CMD_REQUEST_MESSAGE)
"""Commands asking for one message (answered by COMMAND_ACK, then the message)."""


class LinkedVehicle(Protocol):
    """What a reference command needs to know of the flight."""

    @property
    def linked(self) -> bool: ...

    @property
    def last(self) -> TelemetrySample | None: ...


def requested_message_id(d: Any, msg: Any) -> int:
    """The message id a request command asks for (-1 for a non-finite MAV_CMD_REQUEST_MESSAGE param1)."""
    if msg.command == MAV_CMD_GET_HOME_POSITION:
        return int(d.MAVLINK_MSG_ID_HOME_POSITION)
    return int(msg.param1) if math.isfinite(msg.param1) else -1


def reference_command(d: Any, msg: Any, controller: Controller, envelope: Envelope,
                      vehicle: LinkedVehicle) -> tuple[int, str]:
    """Apply a reference command (COMMAND_LONG 178/186/43000/43001); (MAV_RESULT, reason or acceptance note).

    A reference outside ``envelope`` or refused by the controller is DENIED and changes nothing;
    MAV_CMD_DO_CHANGE_SPEED with speed -1 ("no change") is ACCEPTED without a note."""
    if not vehicle.linked:
        return d.MAV_RESULT_TEMPORARILY_REJECTED, "not linked to the plant yet"
    pre = getattr(controller, "prefilter", None)
    if pre is not None:
        h_now, v_now = pre.target
    elif vehicle.last is not None:
        h_now, v_now = vehicle.last.commanded_altitude_ft, vehicle.last.commanded_velocity_ftps
    else:
        return d.MAV_RESULT_TEMPORARILY_REJECTED, "no reference yet"
    h_new, v_new = h_now, v_now
    cmd = msg.command
    if not all(math.isfinite(p) for p in (msg.param1, msg.param2, msg.param7)):
        return d.MAV_RESULT_DENIED, "reference refused: a parameter is not finite"
    if cmd in (MAV_CMD_DO_CHANGE_SPEED, MAV_CMD_GUIDED_CHANGE_SPEED):
        speed_mps = msg.param2
        if cmd == MAV_CMD_DO_CHANGE_SPEED and speed_mps == -1.0:
            return d.MAV_RESULT_ACCEPTED, ""
        v_new = round(speed_mps * FT_PER_M / REFERENCE_RESOLUTION) * REFERENCE_RESOLUTION
    else:
        alt_m = msg.param1 if cmd == MAV_CMD_DO_CHANGE_ALTITUDE else msg.param7
        h_new = round(alt_m * FT_PER_M / REFERENCE_RESOLUTION) * REFERENCE_RESOLUTION
    why = envelope.why_outside(v_new, h_new)
    if why is None:
        why = controller.set_reference(
            h_new, v_new, rate_limited=cmd in (MAV_CMD_GUIDED_CHANGE_SPEED, MAV_CMD_GUIDED_CHANGE_ALTITUDE)
        )
    if why is not None:
        return d.MAV_RESULT_DENIED, f"reference refused: {why}"
    return d.MAV_RESULT_ACCEPTED, f"reference H={h_new:.2f} ft V={v_new:.2f} ft/s"
