"""The controller's ground-station side: MAVLink 2 over TCP to any number of stations at once.

:class:`GroundStationServer` accepts stations on the ground-station port (127.0.0.1:5760),
sends without blocking (a slow station never stalls the loop; one whose backlog passes 1 MiB is
dropped), streams HEARTBEAT and SYS_STATUS (1 Hz), ATTITUDE, VFR_HUD, GLOBAL_POSITION_INT,
ALTITUDE and HSV_CONTROLLER_STATUS (``gs_stream_hz``; what stock stations make of them:
:mod:`flight_controller.gcs_messages`) and STATUSTEXT on events, answers the reference commands
(COMMAND_LONG 178/186 and the rate-limited 43000/43001, by COMMAND_ACK; a reference outside the
envelope is DENIED with its reason), the requests for messages (MAV_CMD_GET_HOME_POSITION,
MAV_CMD_REQUEST_MESSAGE), the mission list (empty) and the PARAM protocol, and tracks whether an
(authenticated, with signing) station is heard. Any other command is UNSUPPORTED, said once by
STATUSTEXT per command id.

``HSV_TELEMETRY`` (one control step's :class:`interfaces.topics.TelemetrySample`, what the
zenoh telemetry carries) goes to each station that asked for it with
MAV_CMD_SET_MESSAGE_INTERVAL (511, param1 = 52004): every step when param2 is 0 or at most the
control period in us, every ``round(param2 / period_us)``-th step (``step % n == 0``) when larger,
none after param2 = -1. The frames of a step go into the station's ordered backlog with everything
else (a STATUSTEXT never overtakes the steps before it) and are written in batches of up to
:data:`~interfaces.topics.TELEMETRY_BATCH_MAX` or :data:`~interfaces.topics.TELEMETRY_BATCH_PERIOD_S`,
like the zenoh batches; a station whose backlog passes
:data:`~flight_controller.fc_config.TELEMETRY_BACKLOG_BYTES` (the bounded queue) has its frames
dropped and counted (summary ``gs_telemetry_dropped``, a STATUSTEXT the first time) rather than its
link. The position shown is dead-reckoned from the flown trajectory
(:mod:`flight_controller.navigation`, from the ``HSV_START_*`` parameters); the reference
commands' units and rounding: :mod:`flight_controller.gcs_commands`. What it shows of the vehicle
and the failsafes it raises come through a :class:`VehicleView` (the process loop): the server
never touches the plant link.
"""

from __future__ import annotations

import math
import selectors
import time
from typing import Any, Protocol

from flight_controller.fc_config import (
    FAILSAFE_GCS_LOST,
    GS_READ_BYTES,
    MAV_CMD_SET_MESSAGE_INTERVAL,
    REFERENCE_COMMANDS,
    Controller,
    FlightControllerConfig,
    FlightControllerSummary,
    Parameter,
)
from flight_controller.gcs_commands import REQUEST_COMMANDS, reference_command, requested_message_id
from flight_controller.gcs_messages import heartbeat_message, home_position_message, stream_messages, sys_status_message
from flight_controller.gs_port import GroundStationConnection, StationPort, telemetry_every
from flight_controller.link import receive
from flight_controller.navigation import DeadReckoning
from flight_controller.parameters import START_PARAMETERS, ParameterProtocol, controller_parameters, start_point
from flight_controller.telemetry import ZenohTelemetry
from interfaces.injection import INJECTION_COMMANDS, Injection, InjectionError
from interfaces.mavlink import MSG_ID_TELEMETRY, SYSTEM_ID_VEHICLE
from interfaces.signing import is_authenticated, setup_controller_command_signing
from interfaces.topics import TELEMETRY_BATCH_PERIOD_S, TelemetrySample

__all__ = ["GroundStationConnection", "GroundStationServer", "StationPort", "VehicleView"]


class FailsafeReporter(Protocol):
    """The failsafe state the server reads and raises (:class:`flight_controller.failsafe.Failsafe`)."""

    bits: int

    def engage(self, bit: int, kind: str, now: float, after_s: float, text: str) -> None: ...

    def clear(self, bit: int, kind: str, now: float, text: str) -> None: ...


class PlantView(Protocol):
    """What the ground-station side reads of the plant link (:class:`flight_controller.plant_link.PlantLink`)."""

    up: bool

    @property
    def frames_rejected(self) -> int: ...


class VehicleView(Protocol):
    """What the ground-station side reads of the flight (the process loop provides it)."""

    @property
    def last(self) -> TelemetrySample | None: ...

    @property
    def flying(self) -> bool: ...

    @property
    def linked(self) -> bool: ...

    @property
    def plant(self) -> PlantView: ...

    @property
    def failsafe(self) -> FailsafeReporter: ...


    def inject(self, command: int, params: tuple[float, ...]) -> Injection:
        """Queue an injection for the plant (raises :class:`InjectionError` with the reason)."""
        ...



class GroundStationServer(StationPort):
    """Ground stations of one controller (module docstring); the port itself: :class:`StationPort`.

    Parameters
    ----------
    config : FlightControllerConfig
    dialect : module
        The generated MAVLink dialect.
    controller : Controller
        Reference commands and prefilter parameters go to it.
    summary : FlightControllerSummary
        Receives the command and link counters.
    telemetry : ZenohTelemetry
        Command and STATUSTEXT events go out there too.
    vehicle : VehicleView
    selector : selectors.BaseSelector
        The loop's selector: the listening socket is registered with data ``"accept"``, stations with ``"gs"``.
    """

    def __init__(self, config: FlightControllerConfig, dialect: Any, controller: Controller,
                 summary: FlightControllerSummary, telemetry: ZenohTelemetry, vehicle: VehicleView,
                 selector: selectors.BaseSelector) -> None:
        super().__init__(dialect, selector)
        self.config = config
        self.controller = controller
        self.summary = summary
        self.telemetry = telemetry
        self.vehicle = vehicle
        self.signed = config.signing_key is not None
        self.guard = (setup_controller_command_signing(self.rx_mav, config.signing_key)
                      if config.signing_key is not None else None)
        self.params: dict[str, Parameter] = controller_parameters(config, controller)
        self.param_protocol = ParameterProtocol(self.params, controller, self.mav, dialect.MAV_PARAM_TYPE_REAL32)
        self.nav = DeadReckoning(start_point(self.params))
        self._unsupported_told: set[int] = set()  # command ids a STATUSTEXT said were unsupported
        self._next_hb_s = 0.0
        self._next_stream_s = 0.0
        self.next_due_s = 0.0
        """When :meth:`periodic` has work next (monotonic s)."""
        self._gcs_ever_heard = False
        self._gcs_last_heard_s = 0.0
        self._last_injection: tuple[Any, ...] | None = None

    def listen(self) -> int:
        """Bind and listen on the configured ground-station address; return the port."""
        return self.listen_on(self.config.gs_host, self.config.gs_port)

    def close(self) -> None:
        """Count what the stations held back, then :meth:`close_port`."""
        for station in self.stations.values():
            station.intake.flush()  # a partial frame held back at the end is counted, not pending
        self.link_report()
        self.close_port()

    def accept(self) -> None:
        """Take a waiting station (and greet it with a HEARTBEAT)."""
        station = self.take_station()
        if station is not None:
            self.summary.gs_clients += 1
            self.send_to(station, self.heartbeat())

    def on_readable(self, station: GroundStationConnection) -> None:
        msgs = receive(station.stream, station.intake, GS_READ_BYTES)
        if station.stream.closed:
            self.drop(station)
            return
        now = time.monotonic()
        station.last_bytes_s = now
        for msg in msgs:
            self.on_message(station, msg, now)

    def on_message(self, station: GroundStationConnection, msg: Any, now: float) -> None:
        authentic = is_authenticated(msg) or not self.signed
        if authentic:  # with a key, only a signed message proves the station is there
            station.last_heard_s = now
            station.heard = True
            self._gcs_last_heard_s = now
            station.lost_reported = False
            self._gcs_ever_heard = True
            self.vehicle.failsafe.clear(FAILSAFE_GCS_LOST, "gcs_lost", now, "ground station back")
        kind = msg.get_type()
        if kind in ("COMMAND_LONG", "COMMAND_INT", "PARAM_SET", "SET_MODE") and not authentic:
            self.summary.commands_unauthenticated += 1  # the intake refuses these already; never act on one
            return
        if kind == "COMMAND_LONG":
            self.on_command(station, msg)
        elif kind == "COMMAND_INT":
            self.send_to(station, self.mav.command_ack_encode(msg.command, self.dialect.MAV_RESULT_COMMAND_LONG_ONLY,
                                                              0, 0, msg.get_srcSystem(), msg.get_srcComponent()))
        elif kind == "MISSION_REQUEST_LIST":  # no mission, fence or rally points: an empty list of each
            self.send_to(station, self.mav.mission_count_encode(msg.get_srcSystem(), msg.get_srcComponent(), 0,
                                                                msg.mission_type))
        elif kind == "PARAM_REQUEST_LIST":
            for value in self.param_protocol.all_values():
                self.send_to(station, value)
        elif kind == "PARAM_REQUEST_READ":
            value = self.param_protocol.read(msg)
            if value is not None:
                self.send_to(station, value)
        elif kind == "PARAM_SET":
            self.on_param_set(station, msg)

    def on_command(self, station: GroundStationConnection, msg: Any) -> None:
        if msg.target_system not in (0, SYSTEM_ID_VEHICLE):
            return
        d = self.dialect
        if msg.command in INJECTION_COMMANDS:
            self.on_injection(station, msg)
            return
        if msg.command in REQUEST_COMMANDS:
            self.on_request(station, msg)
            return
        if msg.command == MAV_CMD_SET_MESSAGE_INTERVAL and math.isfinite(msg.param1) \
                and int(msg.param1) == MSG_ID_TELEMETRY:
            self.on_telemetry_interval(station, msg)
            return
        if msg.command not in REFERENCE_COMMANDS:
            result, reason = d.MAV_RESULT_UNSUPPORTED, ""
            self.summary.commands_unsupported += 1
            if msg.command not in self._unsupported_told:  # once per command id: stations resend requests
                self._unsupported_told.add(msg.command)
                reason = f"command {msg.command} unsupported"
        else:
            result, reason = reference_command(d, msg, self.controller, self.config.envelope, self.vehicle)
        accepted = result == d.MAV_RESULT_ACCEPTED
        if msg.command in REFERENCE_COMMANDS:
            if accepted:
                self.summary.commands_accepted += 1
            else:
                self.summary.commands_refused += 1
        if reason:  # the reason first, so that a station holding the ACK has it already
            self.statustext(4 if not accepted else 6, reason)
        ack = self.mav.command_ack_encode(msg.command, result, 0, 0, msg.get_srcSystem(), msg.get_srcComponent())
        self.send_to(station, ack)
        self.telemetry.event("command", command=msg.command, confirmation=msg.confirmation, accepted=accepted,
                             reason=reason)

    def on_injection(self, station: GroundStationConnection, msg: Any) -> None:
        """An injection command (:mod:`interfaces.injection`): queued for the plant and ACKed ACCEPTED, or
        DENIED with its reason. A resend of the last accepted one (the ACK was lost) is ACKed again, not
        queued twice."""
        d = self.dialect
        params = (msg.param1, msg.param2, msg.param3, msg.param4, msg.param5, msg.param6, msg.param7)
        key = (msg.get_srcSystem(), msg.get_srcComponent(), msg.command, params)
        reason = ""
        if msg.confirmation > 0 and key == self._last_injection:
            result = d.MAV_RESULT_ACCEPTED
        elif not self.vehicle.linked:
            result, reason = d.MAV_RESULT_TEMPORARILY_REJECTED, "injection refused: not linked to the plant yet"
        else:
            try:
                inj = self.vehicle.inject(msg.command, params)
            except InjectionError as exc:
                result, reason = d.MAV_RESULT_DENIED, f"injection refused: {exc}"
            else:
                result = d.MAV_RESULT_ACCEPTED
                reason = f"queued: {inj.describe(self.config.control_period_s)}"
                self._last_injection = key
        accepted = result == d.MAV_RESULT_ACCEPTED
        if reason:
            self.statustext(6 if accepted else 4, reason)
            if accepted:
                self.summary.injections_accepted += 1
            else:
                self.summary.injections_refused += 1
        self.send_to(station, self.mav.command_ack_encode(msg.command, result, 0, 0, msg.get_srcSystem(),
                                                          msg.get_srcComponent()))
        self.telemetry.event("command", command=msg.command, confirmation=msg.confirmation, accepted=accepted,
                             reason=reason)

    def on_telemetry_interval(self, station: GroundStationConnection, msg: Any) -> None:
        """MAV_CMD_SET_MESSAGE_INTERVAL for ``HSV_TELEMETRY`` (:func:`~flight_controller.gs_port.telemetry_every`)."""
        every = telemetry_every(msg.param2, self.config.control_period_s)
        if every is not None:
            station.telemetry_every = every
        result = self.dialect.MAV_RESULT_ACCEPTED if every is not None else self.dialect.MAV_RESULT_DENIED
        self.send_to(station, self.mav.command_ack_encode(msg.command, result, 0, 0, msg.get_srcSystem(),
                                                          msg.get_srcComponent()))

    def stream_telemetry(self, sample: TelemetrySample) -> None:
        """``sample`` as ``HSV_TELEMETRY`` to the stations that asked (:meth:`StationPort.send_telemetry`)."""
        self.send_telemetry(sample, self.summary, self.statustext)

    def on_request(self, station: GroundStationConnection, msg: Any) -> None:
        """MAV_CMD_GET_HOME_POSITION, MAV_CMD_REQUEST_MESSAGE (param1 the message id; the answer goes to
        the requester): ACCEPTED then the message, or DENIED for one this vehicle does not send."""
        d = self.dialect
        msg_id = requested_message_id(d, msg)
        available = {d.MAVLINK_MSG_ID_HEARTBEAT: self.heartbeat, d.MAVLINK_MSG_ID_SYS_STATUS: self.sys_status,
                     d.MAVLINK_MSG_ID_HOME_POSITION: self.home_position}
        last = self.vehicle.last
        streamed = {m.get_msgId(): m for m in self.stream_messages(last)} if last is not None else {}
        reply = available[msg_id]() if msg_id in available else streamed.get(msg_id)
        result = d.MAV_RESULT_ACCEPTED if reply is not None else d.MAV_RESULT_DENIED
        self.send_to(station, self.mav.command_ack_encode(msg.command, result, 0, 0, msg.get_srcSystem(),
                                                          msg.get_srcComponent()))
        if reply is not None:
            self.send_to(station, reply)

    def on_param_set(self, station: GroundStationConnection, msg: Any) -> None:
        """PARAM_SET within the parameter's bounds; the value now in force is echoed to every station (and
        a new start point moves the whole ground track: HOME_POSITION to every station)."""
        name, refusal = self.param_protocol.write(msg)
        if refusal:
            self.statustext(4, refusal)
        if name not in self.params:
            return
        self.broadcast(self.param_protocol.value(name))
        if name in START_PARAMETERS and not refusal:
            self.nav.start = start_point(self.params)
            self.broadcast(self.home_position())

    def heartbeat(self) -> Any:
        """HEARTBEAT (:func:`~flight_controller.gcs_messages.heartbeat_message`)."""
        return heartbeat_message(self.dialect, self.mav, flying=self.vehicle.flying,
                                 failsafe_bits=self.vehicle.failsafe.bits)

    def home_position(self) -> Any:
        """HOME_POSITION: the start point (:func:`~flight_controller.gcs_messages.home_position_message`)."""
        last = self.vehicle.last
        return home_position_message(self.mav, self.nav.start, last.t_s if last is not None else 0.0)

    def statustext(self, severity: int, text: str) -> None:
        """STATUSTEXT to every station (chunked past 50 bytes) and a ``statustext`` zenoh event."""
        data = text.encode()[:50 * 8]
        chunks = [data[i:i + 50] for i in range(0, len(data), 50)] or [b""]
        ident = (int(time.monotonic() * 1000) % 65535) + 1 if len(chunks) > 1 else 0
        for seq, chunk in enumerate(chunks):
            self.broadcast(self.mav.statustext_encode(severity, chunk, ident, seq))
        self.telemetry.event("statustext", severity=severity, text=text)

    def periodic(self, now: float) -> Any | None:
        """Heartbeats and SYS_STATUS, station timeouts, the ground-station failsafe, the streams, the
        backlogs; returns the heartbeat when one went out (the plant gets it too), else None."""
        hb = None
        if now >= self._next_hb_s:
            self._next_hb_s = now + self.config.heartbeat_period_s
            hb = self.heartbeat()
            self.broadcast(hb)
            self.broadcast(self.sys_status())
        gcs_tmo = self.params["HSV_GCS_TMO"].value
        for station in list(self.stations.values()):
            if not station.lost_reported and now - station.last_heard_s > gcs_tmo:
                station.lost_reported = True
                self.statustext(4, "ground station silent: reference holds")
            if station.intake.pending_bytes and now - station.last_bytes_s > 0.1:
                for msg in station.intake.flush():  # an idle stream with a false start held back
                    self.on_message(station, msg, now)
        failsafe = self.vehicle.failsafe
        if self._gcs_ever_heard and not failsafe.bits & FAILSAFE_GCS_LOST:
            heard = [st.last_heard_s for st in self.stations.values() if st.heard and not st.lost_reported]
            if not heard:
                last = self._gcs_last_heard_s
                self.summary.gcs_losses += 1
                failsafe.engage(FAILSAFE_GCS_LOST, "gcs_lost", now, now - last,
                                f"ground station lost ({gcs_tmo:g} s without an authenticated message): "
                                "holding the current reference")
        if self.vehicle.last is not None:
            self.track(self.vehicle.last)
        if now >= self._next_stream_s:
            self._next_stream_s = now + 1.0 / self.params["HSV_GS_RATE"].value
            if self.vehicle.last is not None and self.stations:
                for msg in self.stream_messages(self.vehicle.last):
                    self.broadcast(msg)
        due_s = min(self._next_hb_s, self._next_stream_s)
        for station in list(self.stations.values()):
            if station.release_due(now) and not station.flush():
                self.drop(station)
            elif station.held_frames:
                due_s = min(due_s, station.held_since_s + TELEMETRY_BATCH_PERIOD_S)
        self.next_due_s = due_s
        return hb

    def sys_status(self) -> Any:
        """SYS_STATUS of the controller's links and failsafes (:func:`sys_status_message`)."""
        sig = self.guard.counters.rejected if self.guard is not None else 0
        return sys_status_message(self.mav, linked=self.vehicle.linked, gs_rejected=self.counters.rejected,
                                  signing_rejected=sig, plant_rejected=self.vehicle.plant.frames_rejected,
                                  failsafe_bits=self.vehicle.failsafe.bits,
                                  states_rejected=self.summary.states_rejected)

    def link_report(self) -> None:
        """Copy the ground-station port's rejection counts into the summary."""
        self.summary.gs_link = {"frames": self.counters.as_dict()}
        if self.guard is not None:
            self.summary.gs_link["signing"] = self.guard.counters.as_dict()

    def track(self, s: TelemetrySample) -> None:
        """Take a step into the ground track (every step the loop shows: the track is the flown one)."""
        self.nav.update(s.step, s.t_s, s.velocity_ftps, s.theta_rad - s.alpha_rad)

    def stream_messages(self, s: TelemetrySample) -> list[Any]:
        """ATTITUDE, VFR_HUD, GLOBAL_POSITION_INT, ALTITUDE and HSV_CONTROLLER_STATUS of the step ``s``."""
        self.track(s)
        return stream_messages(self.mav, s, self.nav.fix(), self.summary, self.vehicle.plant.up)
