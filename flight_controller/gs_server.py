"""The controller's ground-station side: MAVLink 2 over TCP to any number of stations at once.

:class:`GroundStationServer` accepts stations on the ground-station port (127.0.0.1:5760),
sends without blocking (a slow station never stalls the loop; one whose backlog passes 1 MiB is
dropped), streams HEARTBEAT and SYS_STATUS (1 Hz), ATTITUDE, VFR_HUD and HSV_CONTROLLER_STATUS
(``gs_stream_hz``) and STATUSTEXT on events, answers the reference commands (COMMAND_LONG 178/186
and the rate-limited 43000/43001, by COMMAND_ACK; a reference outside the envelope is DENIED
with its reason) and the PARAM protocol, and tracks whether an (authenticated, with signing)
station is heard. What it shows of the vehicle and the failsafes it raises come through a
:class:`VehicleView` (the process loop): the server never touches the plant link.

MAVLink command parameters are float32 in SI units: converted references are rounded to
:data:`~flight_controller.fc_config.REFERENCE_RESOLUTION` (0.01 ft, 0.01 ft/s) so that a ground
station commanding 9100 ft/s sets exactly 9100 ft/s.
"""

from __future__ import annotations

import math
import selectors
import socket
import time
from typing import Any, Protocol

from flight_controller.fc_config import (
    FAILSAFE_GCS_LOST,
    GS_READ_BYTES,
    MAV_CMD_DO_CHANGE_ALTITUDE,
    MAV_CMD_DO_CHANGE_SPEED,
    MAV_CMD_GUIDED_CHANGE_ALTITUDE,
    MAV_CMD_GUIDED_CHANGE_SPEED,
    MAX_GS_BACKLOG_BYTES,
    REFERENCE_COMMANDS,
    REFERENCE_RESOLUTION,
    Controller,
    FlightControllerConfig,
    FlightControllerSummary,
    Parameter,
)
from flight_controller.link import receive
from flight_controller.parameters import apply_parameter, controller_parameters, parameter_name
from flight_controller.telemetry import ZenohTelemetry
from interfaces.frames import FrameIntake, IntakeCounters
from interfaces.mavlink import COMPONENT_ID_AUTOPILOT, SYSTEM_ID_VEHICLE, MavlinkStream
from interfaces.signing import is_authenticated, setup_controller_command_signing
from interfaces.state import FT_PER_M, M_PER_FT
from interfaces.topics import TelemetrySample


class FailsafeReporter(Protocol):
    """The failsafe state the server reads and raises (:class:`flight_controller.failsafe.Failsafe`)."""

    bits: int

    def engage(self, bit: int, kind: str, now: float, after_s: float, text: str) -> None: ...

    def clear(self, bit: int, kind: str, now: float, text: str) -> None: ...


class VehicleView(Protocol):
    """What the ground-station side reads of the flight (the process loop provides it)."""

    @property
    def last(self) -> TelemetrySample | None: ...

    @property
    def flying(self) -> bool: ...

    @property
    def linked(self) -> bool: ...

    @property
    def plant_link_up(self) -> bool: ...

    @property
    def failsafe(self) -> FailsafeReporter: ...

    @property
    def plant_frames_rejected(self) -> int: ...


class GroundStationConnection:
    """One connected ground station: parser, non-blocking output backlog, link health."""

    def __init__(self, stream: MavlinkStream, now_s: float, intake: FrameIntake | None = None) -> None:
        self.stream = stream
        self.intake = intake if intake is not None else FrameIntake(stream.mav)
        self.out = bytearray()
        self.last_heard_s = now_s
        self.last_bytes_s = now_s
        self.heard = False  # an (authenticated) message came from this station
        self.lost_reported = False
        stream.sock.setblocking(False)

    def queue(self, data: bytes) -> bool:
        """Queue bytes and send what the socket takes now; False when the station must be dropped."""
        self.out += data
        return self.flush()

    def flush(self) -> bool:
        """Send what the socket takes now; False when the station must be dropped."""
        if self.out:
            try:
                sent = self.stream.sock.send(self.out)
            except BlockingIOError:
                sent = 0
            except OSError:
                return False
            del self.out[:sent]
        return len(self.out) <= MAX_GS_BACKLOG_BYTES


class GroundStationServer:
    """Ground stations of one controller (module docstring).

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
        self.config = config
        self.dialect = dialect
        self.controller = controller
        self.summary = summary
        self.telemetry = telemetry
        self.vehicle = vehicle
        self.sel = selector
        self.mav: Any = dialect.MAVLink(None, srcSystem=SYSTEM_ID_VEHICLE, srcComponent=COMPONENT_ID_AUTOPILOT)
        # one decoder for every station: its signing stream table outlives a reconnect (no replay
        # after a station reconnects) and its counters are the link's
        self.rx_mav: Any = dialect.MAVLink(None, srcSystem=SYSTEM_ID_VEHICLE, srcComponent=COMPONENT_ID_AUTOPILOT)
        self.signed = config.signing_key is not None
        self.guard = (setup_controller_command_signing(self.rx_mav, config.signing_key)
                      if config.signing_key is not None else None)
        self.counters = IntakeCounters()
        self.stations: dict[int, GroundStationConnection] = {}
        self.params: dict[str, Parameter] = controller_parameters(config, controller)
        self.boot_s = time.monotonic()
        self._srv: socket.socket | None = None
        self._next_hb_s = 0.0
        self._next_stream_s = 0.0
        self.next_due_s = 0.0
        """When :meth:`periodic` has work next (monotonic s)."""
        self._gcs_ever_heard = False
        self._gcs_last_heard_s = 0.0

    def listen(self) -> int:
        """Bind and listen on the configured ground-station address; return the port."""
        srv = socket.socket(socket.AF_INET, socket.SOCK_STREAM)
        srv.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
        srv.bind((self.config.gs_host, self.config.gs_port))
        srv.listen(8)
        srv.setblocking(False)
        self._srv = srv
        self.sel.register(srv, selectors.EVENT_READ, "accept")
        return int(srv.getsockname()[1])

    def close(self) -> None:
        """Flush every station's backlog (blocking, 1 s each), drop them, close the port."""
        for station in self.stations.values():
            station.intake.flush()  # a partial frame held back at the end is counted, not pending
        self.link_report()
        for station in list(self.stations.values()):
            station.stream.sock.setblocking(True)
            station.stream.sock.settimeout(1.0)
            try:
                station.stream.sock.sendall(bytes(station.out))
            except OSError:
                pass
            self.drop(station)
        if self._srv is not None:
            self._srv.close()

    def accept(self) -> None:
        """Take a waiting station (and greet it with a HEARTBEAT)."""
        if self._srv is None:
            return
        try:
            sock, _ = self._srv.accept()
        except BlockingIOError:
            return
        stream = MavlinkStream(sock, self.dialect, source_system=SYSTEM_ID_VEHICLE,
                               source_component=COMPONENT_ID_AUTOPILOT)
        intake = FrameIntake(self.rx_mav)
        intake.counters = self.counters  # one count for the ground-station port
        station = GroundStationConnection(stream, time.monotonic(), intake)
        self.stations[sock.fileno()] = station
        self.sel.register(sock, selectors.EVENT_READ, "gs")
        self.summary.gs_clients += 1
        self.send_to(station, self.heartbeat())

    def drop(self, station: GroundStationConnection) -> None:
        fd = station.stream.fileno()
        self.stations.pop(fd, None)
        try:
            self.sel.unregister(station.stream.sock)
        except (KeyError, ValueError):
            pass
        station.stream.close()

    def send_to(self, station: GroundStationConnection, msg: Any) -> None:
        if not station.queue(msg.pack(self.mav)):
            self.drop(station)

    def broadcast(self, msg: Any) -> None:
        data = msg.pack(self.mav)
        for station in list(self.stations.values()):
            if not station.queue(data):
                self.drop(station)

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
        elif kind == "PARAM_REQUEST_LIST":
            for i, p in enumerate(self.params.values()):
                self.send_to(station, self.param_value(p, i))
        elif kind == "PARAM_REQUEST_READ":
            self.on_param_read(station, msg)
        elif kind == "PARAM_SET":
            self.on_param_set(station, msg)

    def on_command(self, station: GroundStationConnection, msg: Any) -> None:
        if msg.target_system not in (0, SYSTEM_ID_VEHICLE):
            return
        d = self.dialect
        if msg.command not in REFERENCE_COMMANDS:
            result, reason = d.MAV_RESULT_UNSUPPORTED, f"command {msg.command} unsupported"
            self.summary.commands_unsupported += 1
        else:
            result, reason = self.reference_command(msg)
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

    def reference_command(self, msg: Any) -> tuple[int, str]:
        """Apply a reference command; (MAV_RESULT, reason or acceptance note)."""
        d = self.dialect
        if not self.vehicle.linked:
            return d.MAV_RESULT_TEMPORARILY_REJECTED, "not linked to the plant yet"
        pre = getattr(self.controller, "prefilter", None)
        if pre is not None:
            h_now, v_now = pre.target
        elif self.vehicle.last is not None:
            h_now, v_now = self.vehicle.last.commanded_altitude_ft, self.vehicle.last.commanded_velocity_ftps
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
        why = self.config.envelope.why_outside(v_new, h_new)
        if why is None:
            why = self.controller.set_reference(
                h_new, v_new, rate_limited=cmd in (MAV_CMD_GUIDED_CHANGE_SPEED, MAV_CMD_GUIDED_CHANGE_ALTITUDE)
            )
        if why is not None:
            return d.MAV_RESULT_DENIED, f"reference refused: {why}"
        return d.MAV_RESULT_ACCEPTED, f"reference H={h_new:.2f} ft V={v_new:.2f} ft/s"

    def param_value(self, p: Parameter, index: int) -> Any:
        """PARAM_VALUE of one parameter (float32, its index among all)."""
        return self.mav.param_value_encode(
            p.name.encode(), p.value, self.dialect.MAV_PARAM_TYPE_REAL32, len(self.params), index
        )

    def on_param_read(self, station: GroundStationConnection, msg: Any) -> None:
        """PARAM_REQUEST_READ by name or index."""
        names = list(self.params)
        name = parameter_name(msg.param_id)
        if name in self.params:
            self.send_to(station, self.param_value(self.params[name], names.index(name)))
        elif 0 <= msg.param_index < len(names):
            self.send_to(station, self.param_value(self.params[names[msg.param_index]], msg.param_index))

    def on_param_set(self, station: GroundStationConnection, msg: Any) -> None:
        """PARAM_SET within the parameter's bounds; the value now in force is echoed to every station."""
        name = parameter_name(msg.param_id)
        p = self.params.get(name)
        if p is None:
            self.statustext(4, f"unknown parameter {name}")
            return
        value = float(msg.param_value)
        if math.isfinite(value) and p.minimum <= value <= p.maximum:
            apply_parameter(self.params, self.controller, name, value)
        else:
            self.statustext(4, f"{name}={value:g} refused: outside [{p.minimum:g}, {p.maximum:g}] {p.unit}")
        self.broadcast(self.param_value(p, list(self.params).index(name)))

    def heartbeat(self) -> Any:
        """HEARTBEAT: fixed wing, generic autopilot, custom mode = the active mode (1-based)."""
        d = self.dialect
        mode = self.vehicle.last.mode if self.vehicle.last is not None else 0
        status = d.MAV_STATE_ACTIVE if self.vehicle.flying else d.MAV_STATE_STANDBY
        base = d.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED | d.MAV_MODE_FLAG_GUIDED_ENABLED
        return self.mav.heartbeat_encode(d.MAV_TYPE_FIXED_WING, d.MAV_AUTOPILOT_GENERIC, base, mode, status)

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
        if now >= self._next_stream_s:
            self._next_stream_s = now + 1.0 / self.params["HSV_GS_RATE"].value
            if self.vehicle.last is not None and self.stations:
                for msg in self.stream_messages(self.vehicle.last):
                    self.broadcast(msg)
        for station in list(self.stations.values()):
            if not station.flush():
                self.drop(station)
        self.next_due_s = min(self._next_hb_s, self._next_stream_s)
        return hb

    def sys_status(self) -> Any:
        """SYS_STATUS of the controller's links and failsafes (:func:`sys_status_message`)."""
        sig = self.guard.counters.rejected if self.guard is not None else 0
        return sys_status_message(self.mav, self.counters.rejected, sig, self.vehicle.plant_frames_rejected,
                                  self.vehicle.failsafe.bits, self.summary.states_rejected)

    def link_report(self) -> None:
        """Copy the ground-station port's rejection counts into the summary."""
        self.summary.gs_link = {"frames": self.counters.as_dict()}
        if self.guard is not None:
            self.summary.gs_link["signing"] = self.guard.counters.as_dict()

    def stream_messages(self, s: TelemetrySample) -> list[Any]:
        """ATTITUDE, VFR_HUD (m/s, m MSL) and HSV_CONTROLLER_STATUS of the latest step."""
        return stream_messages(self.mav, s, self.boot_s, self.summary, self.vehicle.plant_link_up)


def sys_status_message(mav: Any, gs_rejected: int, signing_rejected: int, plant_rejected: int, failsafe_bits: int,
                       states_rejected: int) -> Any:
    """SYS_STATUS: ``errors_comm`` = frames rejected on the ground-station port, ``errors_count1`` =
    signing rejections, ``errors_count2`` = plant-link frames rejected, ``errors_count3`` = failsafe
    bits (:data:`~flight_controller.fc_config.FAILSAFE_STATE_LOST`, ``FAILSAFE_GCS_LOST``,
    ``FAILSAFE_STATE_REJECTED``), ``errors_count4`` = plant states rejected (all saturating at 65535)."""
    sensors = 0

    def u16(n: int) -> int:
        return min(int(n), 0xFFFF)

    return mav.sys_status_encode(sensors, sensors, sensors, 0, 0, -1, -1, 0, u16(gs_rejected), u16(signing_rejected),
                                 u16(plant_rejected), u16(failsafe_bits), u16(states_rejected))


def stream_messages(mav: Any, s: TelemetrySample, boot_s: float, summary: FlightControllerSummary,
                    plant_link_up: bool) -> list[Any]:
    """ATTITUDE, VFR_HUD (airspeed m/s, altitude m MSL) and HSV_CONTROLLER_STATUS of one step."""
    boot_ms = int((time.monotonic() - boot_s) * 1000) & 0xFFFFFFFF
    gamma = s.theta_rad - s.alpha_rad
    speed_mps = s.velocity_ftps * M_PER_FT
    climb_mps = speed_mps * math.sin(gamma)
    throttle = int(min(100.0, max(0.0, 100.0 * s.phi)))
    return [
        mav.attitude_encode(boot_ms, 0.0, s.theta_rad, 0.0, 0.0, s.pitch_rate_radps, 0.0),
        mav.vfr_hud_encode(speed_mps, speed_mps, 0, throttle, s.altitude_ft * M_PER_FT, climb_mps),
        mav.hsv_controller_status_encode(
            round(s.t_s * 1e6), s.step, s.velocity_ftps, s.altitude_ft, s.dwell_elapsed_s, s.dwell_required_s,
            [s.w0, s.w1, s.w2, s.w3, s.w4, s.w5], s.lyapunov,
            s.commanded_altitude_ft, s.commanded_velocity_ftps, s.reference_altitude_ft, s.reference_velocity_ftps,
            s.phi, s.delta_e_rad, s.switches, s.deadline_misses, summary.states_received,
            summary.commands_refused, s.mode, s.mode_proposed, s.waiting, int(plant_link_up),
        ),
    ]
