"""The controller's ground-station side: MAVLink 2 over TCP to any number of stations at once.

:class:`GroundStationServer` accepts stations on the ground-station port (127.0.0.1:5760),
sends without blocking (a slow station never stalls the loop; one whose backlog passes 1 MiB is
dropped), streams HEARTBEAT (1 Hz, fixed), SYS_STATUS and EXTENDED_SYS_STATE (1 Hz), ATTITUDE,
VFR_HUD, GLOBAL_POSITION_INT, ALTITUDE, LOCAL_POSITION_NED and HSV_CONTROLLER_STATUS
(``HSV_GS_RATE``), each station at the intervals it set (:mod:`flight_controller.gcs_streams`;
what stock stations make of the messages: :mod:`flight_controller.gcs_messages`), and STATUSTEXT
on events; answers the commands of :data:`flight_controller.gcs_commands.COMMAND_PARAMS` (the
reference commands COMMAND_LONG 178/186 and the rate-limited 43000/43001, a reference outside
the envelope DENIED with its reason; the requests for messages; the message intervals) and the
injections by COMMAND_ACK (:class:`flight_controller.gcs_commands.GcsCommands`), the mission list
(empty) and the PARAM protocol, and tracks whether an (authenticated, with signing) station is
heard. Any other command is UNSUPPORTED, said once by STATUSTEXT per command id.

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

import selectors
import time
from typing import Any, Protocol

from flight_controller.fc_config import (
    FAILSAFE_GCS_LOST,
    GS_READ_BYTES,
    Controller,
    FlightControllerConfig,
    FlightControllerSummary,
    Parameter,
)
from flight_controller.gcs_commands import MSG_ID_AUTOPILOT_VERSION, GcsCommands
from flight_controller.gcs_messages import (
    autopilot_version_message,
    extended_sys_state_message,
    heartbeat_message,
    home_position_message,
    project_version,
    stream_messages,
    sys_status_message,
)
from flight_controller.gcs_streams import MSG_EXTENDED_SYS_STATE, MSG_SYS_STATUS, STEP_STREAM, StreamTiming
from flight_controller.gs_port import GroundStationConnection, StationPort
from flight_controller.link import receive
from flight_controller.navigation import DeadReckoning
from flight_controller.parameters import START_PARAMETERS, ParameterProtocol, controller_parameters, start_point
from flight_controller.telemetry import ZenohTelemetry
from interfaces.frames import link_report
from interfaces.injection import Injection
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
        self.commands = GcsCommands(self)
        self.version = project_version()
        self._next_hb_s = 0.0
        self.next_due_s = 0.0
        """When :meth:`periodic` has work next (monotonic s)."""
        self._gcs_ever_heard = False
        self._gcs_last_heard_s = 0.0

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
        """A COMMAND_LONG (:meth:`flight_controller.gcs_commands.GcsCommands.on_command`)."""
        self.commands.on_command(station, msg)

    def stream_telemetry(self, sample: TelemetrySample) -> None:
        """``sample`` as ``HSV_TELEMETRY`` to the stations that asked (:meth:`StationPort.send_telemetry`)."""
        self.send_telemetry(sample, self.summary, self.statustext)

    def stream_timing(self) -> StreamTiming:
        """The default intervals of the streams now and the shortest one (the control period)."""
        return StreamTiming(self.config.heartbeat_period_s, 1.0 / self.params["HSV_GS_RATE"].value,
                            self.config.control_period_s)

    def message_now(self, msg_id: int) -> Any | None:
        """The message ``msg_id`` as it would be sent now (None: one this vehicle does not send, or one of
        the step's before the first step)."""
        d = self.dialect
        if msg_id == d.MAVLINK_MSG_ID_HEARTBEAT:
            return self.heartbeat()
        if msg_id == MSG_SYS_STATUS:
            return self.sys_status()
        if msg_id == MSG_EXTENDED_SYS_STATE:
            return extended_sys_state_message(self.mav, flying=self.vehicle.flying)
        if msg_id == d.MAVLINK_MSG_ID_HOME_POSITION:
            return self.home_position()
        if msg_id == MSG_ID_AUTOPILOT_VERSION:
            return autopilot_version_message(self.mav, self.version)
        last = self.vehicle.last
        if msg_id not in STEP_STREAM or last is None:
            return None
        return self.stream_messages(last)[STEP_STREAM.index(msg_id)]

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
        self.stream(now)
        due_s = min([self._next_hb_s, *(st.schedule.wake_s for st in self.stations.values())])
        for station in list(self.stations.values()):
            if station.release_due(now) and not station.flush():
                self.drop(station)
            elif station.held_frames:
                due_s = min(due_s, station.held_since_s + TELEMETRY_BATCH_PERIOD_S)
        self.next_due_s = due_s
        return hb

    def stream(self, now: float) -> None:
        """Each station the streamed messages due to it (:meth:`~flight_controller.gcs_streams.StreamSchedule.due`),
        each message built once for all; the step's before the first step are skipped (their time goes by)."""
        timing = self.stream_timing()
        step: list[Any] | None = None
        status: dict[int, Any] = {}
        for station in list(self.stations.values()):
            due = station.schedule.due(now, timing)
            if not due:
                continue
            msgs = []
            for msg_id in due:
                if msg_id in STEP_STREAM:
                    if step is None:
                        last = self.vehicle.last
                        step = self.stream_messages(last) if last is not None else []
                    if step:
                        msgs.append(step[STEP_STREAM.index(msg_id)])
                else:
                    if msg_id not in status:
                        status[msg_id] = self.message_now(msg_id)
                    msgs.append(status[msg_id])
            self.send_all(station, msgs)

    def sys_status(self) -> Any:
        """SYS_STATUS of the controller's links and failsafes (:func:`sys_status_message`)."""
        sig = self.guard.counters.rejected if self.guard is not None else 0
        return sys_status_message(self.mav, linked=self.vehicle.linked, gs_rejected=self.counters.rejected,
                                  signing_rejected=sig, plant_rejected=self.vehicle.plant.frames_rejected,
                                  failsafe_bits=self.vehicle.failsafe.bits,
                                  states_rejected=self.summary.states_rejected)

    def link_report(self) -> None:
        """Copy the ground-station port's rejection counts into the summary."""
        self.summary.gs_link = link_report(self.counters, self.guard)

    def track(self, s: TelemetrySample) -> None:
        """Take a step into the ground track (every step the loop shows: the track is the flown one)."""
        self.nav.update(s.step, s.t_s, s.velocity_ftps, s.theta_rad - s.alpha_rad)

    def stream_messages(self, s: TelemetrySample) -> list[Any]:
        """The messages of :data:`~flight_controller.gcs_streams.STEP_STREAM` of the step ``s``."""
        self.track(s)
        return stream_messages(self.mav, s, self.nav.fix(), self.nav.start, self.summary, self.vehicle.plant.up)
