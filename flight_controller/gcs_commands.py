"""Ground-station commands (COMMAND_LONG): which parameters each one uses, and what it does.

:data:`COMMAND_PARAMS` is the one table of the commands the vehicle answers and the parameters each uses.
MAVLink lets a station put NaN in a parameter a command does not use (MAVSDK and other client libraries
do), so only the used ones must be finite: NaN or an infinity in one of them is DENIED with a STATUSTEXT
saying which; anything in the others is ignored. The injection commands (:mod:`interfaces.injection`)
check all seven of theirs themselves. A command not in the table (nor an injection) is UNSUPPORTED.

The reference commands: parameters are float32 in SI units, and converted references are rounded to
:data:`~flight_controller.fc_config.REFERENCE_RESOLUTION` (0.01 ft, 0.01 ft/s) so that a ground
station commanding 9100 ft/s sets exactly 9100 ft/s. The requests: MAV_CMD_GET_HOME_POSITION,
MAV_CMD_REQUEST_MESSAGE, MAV_CMD_REQUEST_AUTOPILOT_CAPABILITIES (ACCEPTED, then the message to the
station that asked). The intervals: MAV_CMD_SET_MESSAGE_INTERVAL and MAV_CMD_GET_MESSAGE_INTERVAL
(:mod:`flight_controller.gcs_streams`; for ``HSV_TELEMETRY`` :func:`~flight_controller.gs_port.telemetry_every`).
"""

from __future__ import annotations

import math
from typing import Any, Protocol

from flight_controller.fc_config import (
    MAV_CMD_DO_CHANGE_ALTITUDE,
    MAV_CMD_DO_CHANGE_SPEED,
    MAV_CMD_GUIDED_CHANGE_ALTITUDE,
    MAV_CMD_GUIDED_CHANGE_SPEED,
    MAV_CMD_SET_MESSAGE_INTERVAL,
    REFERENCE_COMMANDS,
    REFERENCE_RESOLUTION,
    Controller,
    FlightControllerConfig,
    FlightControllerSummary,
)
from flight_controller.gcs_streams import INT32_MAX, MSG_HEARTBEAT, SCHEDULED, StreamTiming, interval_request
from flight_controller.gs_port import GroundStationConnection, telemetry_every
from interfaces.envelope import Envelope
from interfaces.injection import INJECTION_COMMANDS, Injection, InjectionError
from interfaces.mavlink import MSG_ID_TELEMETRY, SYSTEM_ID_VEHICLE
from interfaces.state import FT_PER_M
from interfaces.topics import TelemetrySample

MAV_CMD_GET_HOME_POSITION = 410
MAV_CMD_GET_MESSAGE_INTERVAL = 510
MAV_CMD_REQUEST_MESSAGE = 512
MAV_CMD_REQUEST_AUTOPILOT_CAPABILITIES = 520
MSG_ID_AUTOPILOT_VERSION = 148
UINT16_MAX = 65535

COMMAND_PARAMS: dict[int, tuple[int, ...]] = {
    MAV_CMD_DO_CHANGE_SPEED: (2,),  # the speed; 1 speed type (any: the vehicle has one speed), 3 throttle, 4: unused
    MAV_CMD_DO_CHANGE_ALTITUDE: (1,),  # the altitude; 2 frame (any: above sea level = above home = above terrain)
    MAV_CMD_GUIDED_CHANGE_SPEED: (2,),  # the speed; 1 speed type, 3 acceleration (the prefilter's rate limits)
    MAV_CMD_GUIDED_CHANGE_ALTITUDE: (7,),  # the altitude; 3 climb rate (the prefilter's rate limits)
    MAV_CMD_GET_HOME_POSITION: (),
    MAV_CMD_GET_MESSAGE_INTERVAL: (1,),  # the message id
    MAV_CMD_SET_MESSAGE_INTERVAL: (1, 2),  # id, interval us; 7 response target (always the station that asked)
    MAV_CMD_REQUEST_MESSAGE: (1,),  # the message id; 2-6 (none of the messages sent takes one), 7 response target
    MAV_CMD_REQUEST_AUTOPILOT_CAPABILITIES: (),  # 1 (1: the version): answered whatever it holds
}
"""Command id -> the parameters (1-7) it uses, which must be finite; the others may hold anything (NaN)."""


def nonfinite_param(msg: Any) -> int | None:
    """The first parameter :data:`COMMAND_PARAMS` says ``msg``'s command uses that is not finite (None: all are)."""
    for i in COMMAND_PARAMS.get(msg.command, ()):
        if not math.isfinite(getattr(msg, f"param{i}")):
            return i
    return None


class LinkedVehicle(Protocol):
    """What a reference command needs to know of the flight."""

    @property
    def linked(self) -> bool: ...

    @property
    def last(self) -> TelemetrySample | None: ...


class CommandedVehicle(LinkedVehicle, Protocol):
    """What the commands ask of the flight (the process loop provides it)."""

    def inject(self, command: int, params: tuple[float, ...]) -> Injection: ...


class CommandHost(Protocol):
    """What the commands need of the server (:class:`flight_controller.gs_server.GroundStationServer`)."""

    dialect: Any
    mav: Any
    config: FlightControllerConfig
    controller: Controller
    summary: FlightControllerSummary
    telemetry: Any

    @property
    def vehicle(self) -> CommandedVehicle: ...

    def send_to(self, station: GroundStationConnection, msg: Any) -> None: ...

    def statustext(self, severity: int, text: str) -> None: ...

    def message_now(self, msg_id: int) -> Any | None: ...

    def stream_timing(self) -> StreamTiming: ...


def param_msg_id(param: float) -> int:
    """A message id in a (finite) float parameter: truncated, -1 for one no message id can be."""
    return int(param) if abs(param) < 1e15 else -1


def requested_message_id(d: Any, msg: Any) -> int:
    """The message id a request command asks for (param1 of MAV_CMD_REQUEST_MESSAGE, which the table says is finite)."""
    if msg.command == MAV_CMD_GET_HOME_POSITION:
        return int(d.MAVLINK_MSG_ID_HOME_POSITION)
    if msg.command == MAV_CMD_REQUEST_AUTOPILOT_CAPABILITIES:
        return MSG_ID_AUTOPILOT_VERSION
    return param_msg_id(msg.param1)


def reference_command(d: Any, msg: Any, controller: Controller, envelope: Envelope,
                      vehicle: LinkedVehicle) -> tuple[int, str]:
    """Apply a reference command (COMMAND_LONG 178/186/43000/43001, its used parameter finite); (MAV_RESULT,
    reason or acceptance note).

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


class GcsCommands:
    """The COMMAND_LONGs of the ground stations, answered by COMMAND_ACK (module docstring).

    Parameters
    ----------
    host : CommandHost
        The server: where the answers go, what the messages are.
    """

    def __init__(self, host: CommandHost) -> None:
        self.host = host
        self._unsupported_told: set[int] = set()  # command ids a STATUSTEXT said were unsupported
        self._last_injection: tuple[Any, ...] | None = None

    def ack(self, station: GroundStationConnection, msg: Any, result: int) -> None:
        self.host.send_to(station, self.host.mav.command_ack_encode(msg.command, result, 0, 0, msg.get_srcSystem(),
                                                                    msg.get_srcComponent()))

    def on_command(self, station: GroundStationConnection, msg: Any) -> None:
        """A COMMAND_LONG for this vehicle (or every vehicle): checked against :data:`COMMAND_PARAMS`, then done."""
        if msg.target_system not in (0, SYSTEM_ID_VEHICLE):
            return
        cmd = msg.command
        if cmd in INJECTION_COMMANDS:
            self.on_injection(station, msg)
            return
        bad = nonfinite_param(msg)
        if cmd in REFERENCE_COMMANDS or bad is not None or cmd not in COMMAND_PARAMS:
            self.on_reference_or_refused(station, msg, bad)
        elif cmd == MAV_CMD_SET_MESSAGE_INTERVAL:
            self.on_set_interval(station, msg)
        elif cmd == MAV_CMD_GET_MESSAGE_INTERVAL:
            self.on_get_interval(station, msg)
        else:
            self.on_request(station, msg)

    def on_reference_or_refused(self, station: GroundStationConnection, msg: Any, bad: int | None) -> None:
        """A reference command, a command with a used parameter not finite (DENIED), or an unsupported one: ACKed,
        the reason (or acceptance note) first by STATUSTEXT, counted, and a ``command`` zenoh event."""
        host, d, cmd = self.host, self.host.dialect, msg.command
        if cmd not in COMMAND_PARAMS:
            result, reason = d.MAV_RESULT_UNSUPPORTED, ""
            host.summary.commands_unsupported += 1
            if cmd not in self._unsupported_told:  # once per command id: stations resend requests
                self._unsupported_told.add(cmd)
                reason = f"command {cmd} unsupported"
        elif bad is not None:
            what = "reference" if cmd in REFERENCE_COMMANDS else f"command {cmd}"
            result, reason = d.MAV_RESULT_DENIED, f"{what} refused: param{bad} is not finite"
        else:
            result, reason = reference_command(d, msg, host.controller, host.config.envelope, host.vehicle)
        accepted = result == d.MAV_RESULT_ACCEPTED
        if cmd in REFERENCE_COMMANDS:
            if accepted:
                host.summary.commands_accepted += 1
            else:
                host.summary.commands_refused += 1
        if reason:  # the reason first, so that a station holding the ACK has it already
            host.statustext(4 if not accepted else 6, reason)
        self.ack(station, msg, result)
        host.telemetry.event("command", command=cmd, confirmation=msg.confirmation, accepted=accepted, reason=reason)

    def on_injection(self, station: GroundStationConnection, msg: Any) -> None:
        """An injection command (:mod:`interfaces.injection`): queued for the plant and ACKed ACCEPTED, or
        DENIED with its reason. A resend of the last accepted one (the ACK was lost) is ACKed again, not
        queued twice."""
        host, d = self.host, self.host.dialect
        params = (msg.param1, msg.param2, msg.param3, msg.param4, msg.param5, msg.param6, msg.param7)
        key = (msg.get_srcSystem(), msg.get_srcComponent(), msg.command, params)
        reason = ""
        if msg.confirmation > 0 and key == self._last_injection:
            result = d.MAV_RESULT_ACCEPTED
        elif not host.vehicle.linked:
            result, reason = d.MAV_RESULT_TEMPORARILY_REJECTED, "injection refused: not linked to the plant yet"
        else:
            try:
                inj = host.vehicle.inject(msg.command, params)
            except InjectionError as exc:
                result, reason = d.MAV_RESULT_DENIED, f"injection refused: {exc}"
            else:
                result = d.MAV_RESULT_ACCEPTED
                reason = f"queued: {inj.describe(host.config.control_period_s)}"
                self._last_injection = key
        accepted = result == d.MAV_RESULT_ACCEPTED
        if reason:
            host.statustext(6 if accepted else 4, reason)
            if accepted:
                host.summary.injections_accepted += 1
            else:
                host.summary.injections_refused += 1
        self.ack(station, msg, result)
        host.telemetry.event("command", command=msg.command, confirmation=msg.confirmation, accepted=accepted,
                             reason=reason)

    def on_request(self, station: GroundStationConnection, msg: Any) -> None:
        """MAV_CMD_GET_HOME_POSITION, MAV_CMD_REQUEST_MESSAGE (param1 the message id),
        MAV_CMD_REQUEST_AUTOPILOT_CAPABILITIES: ACCEPTED then the message (to the station that asked), or DENIED
        for one this vehicle does not send (or a streamed one before the first step)."""
        d = self.host.dialect
        reply = self.host.message_now(requested_message_id(d, msg))
        self.ack(station, msg, d.MAV_RESULT_ACCEPTED if reply is not None else d.MAV_RESULT_DENIED)
        if reply is not None:
            self.host.send_to(station, reply)

    def on_set_interval(self, station: GroundStationConnection, msg: Any) -> None:
        """MAV_CMD_SET_MESSAGE_INTERVAL for the station that asked: ``HSV_TELEMETRY`` every N steps
        (:func:`~flight_controller.gs_port.telemetry_every`), a streamed message's interval
        (:mod:`flight_controller.gcs_streams`); DENIED with the reason for an interval out of range, HEARTBEAT or
        a message that is not streamed."""
        d, msg_id = self.host.dialect, param_msg_id(msg.param1)
        reason = ""
        if msg_id == MSG_ID_TELEMETRY:
            every = telemetry_every(msg.param2, self.host.config.control_period_s)
            if every is not None:
                station.telemetry_every = every
            ok = every is not None
        elif msg_id in SCHEDULED:
            asked = interval_request(msg.param2)
            if asked is not None:
                station.schedule.ask(msg_id, asked)
            ok = asked is not None
        else:
            ok = False
            reason = ("HEARTBEAT's interval is fixed (the link's liveness)" if msg_id == MSG_HEARTBEAT
                      else f"message {msg_id} is not streamed")
        if not ok and not reason:
            reason = f"interval {msg.param2:g} us refused: 0 (default), -1 (stop) or 1 to 2147483647 us"
        if reason:
            self.host.statustext(4, reason)
        self.ack(station, msg, d.MAV_RESULT_ACCEPTED if ok else d.MAV_RESULT_DENIED)

    def on_get_interval(self, station: GroundStationConnection, msg: Any) -> None:
        """MAV_CMD_GET_MESSAGE_INTERVAL: ACCEPTED, then MESSAGE_INTERVAL with the interval in force for this
        station (us; -1 stopped, 0 a message not streamed)."""
        msg_id = param_msg_id(msg.param1)
        if not 0 <= msg_id <= UINT16_MAX:  # MESSAGE_INTERVAL's message_id is uint16
            self.ack(station, msg, self.host.dialect.MAV_RESULT_DENIED)
            return
        timing = self.host.stream_timing()
        if msg_id == MSG_ID_TELEMETRY:
            every = station.telemetry_every
            interval_us = round(every * self.host.config.control_period_s * 1e6) if every else -1
        elif msg_id in SCHEDULED:
            interval_s = station.schedule.interval_s(msg_id, timing)
            interval_us = round(interval_s * 1e6) if interval_s is not None else -1
        elif msg_id == MSG_HEARTBEAT:
            interval_us = round(timing.status_s * 1e6)
        else:
            interval_us = 0
        self.ack(station, msg, self.host.dialect.MAV_RESULT_ACCEPTED)
        self.host.send_to(station, self.host.mav.message_interval_encode(msg_id, min(interval_us, INT32_MAX)))
