"""Ground-station client: reference commands, status and live telemetry over MAVLink (TCP 5760).

The project's CLI speaks ft and ft/s; MAVLink speaks m and m/s, so the conversion happens here
at the boundary. A reference change is ``COMMAND_LONG`` MAV_CMD_DO_CHANGE_SPEED (178) and/or
MAV_CMD_DO_CHANGE_ALTITUDE (186) (or the rate-limited 43000/43001), each answered by
``COMMAND_ACK``; without an answer the command is resent with ``confirmation`` incremented
(MAVLink command protocol). A refusal comes with a STATUSTEXT giving the reason.

With a signing key every frame this station sends is MAVLink 2 signed
(:func:`interfaces.signing.setup_ground_station_signing`, with the lock-out fix); the vehicle's
telemetry may arrive unsigned.
"""

from __future__ import annotations

import math
import socket
import time
from dataclasses import dataclass
from typing import Any

from interfaces.mavlink import (
    COMPONENT_ID_AUTOPILOT,
    COMPONENT_ID_GCS,
    SYSTEM_ID_GCS,
    SYSTEM_ID_VEHICLE,
    MavlinkStream,
    load_dialect,
)
from interfaces.signing import setup_ground_station_signing
from interfaces.state import M_PER_FT
from interfaces.topics import DEFAULT_GS_PORT

MAV_CMD_DO_CHANGE_SPEED = 178
MAV_CMD_DO_CHANGE_ALTITUDE = 186
MAV_CMD_GUIDED_CHANGE_SPEED = 43000
MAV_CMD_GUIDED_CHANGE_ALTITUDE = 43001
SPEED_TYPE_AIRSPEED = 0
MAV_FRAME_GLOBAL = 0
SEVERITY_WARNING = 4
FAILSAFE_NAMES = {1: "state_lost", 2: "gcs_lost", 4: "state_rejected"}
"""SYS_STATUS ``errors_count3`` bits of the flight controller (``flight_controller.process.FAILSAFE_*``)."""


@dataclass(frozen=True)
class CommandResult:
    """The outcome of one reference command."""

    command: int
    result: int | None
    result_name: str
    attempts: int
    reason: str

    @property
    def accepted(self) -> bool:
        """True when the vehicle answered MAV_RESULT_ACCEPTED."""
        return self.result_name == "MAV_RESULT_ACCEPTED"


class GroundStationLink:
    """A connection to the flight controller's ground-station port.

    Parameters
    ----------
    host, port : str, int
        The controller's ground-station listener (default 127.0.0.1:5760).
    connect_timeout_s : float
        How long to retry connecting and to wait for the first HEARTBEAT.
    signing_key : bytes or None
        Sign everything sent (commands, heartbeats) with this 32-byte key.
    link_id : int
        Signing link id (stations sharing a key use different ones).
    receive_buffer_bytes : int or None
        SO_RCVBUF set before connecting (None: the system's): a small one makes a station that stops reading
        fill its window early, as the tests of the controller's per-station backlog want.
    """

    def __init__(self, host: str = "127.0.0.1", port: int = DEFAULT_GS_PORT, *, connect_timeout_s: float = 10.0,
                 signing_key: bytes | None = None, link_id: int = 1, receive_buffer_bytes: int | None = None) -> None:
        self.dialect = load_dialect()
        deadline = time.monotonic() + connect_timeout_s
        while True:
            try:
                sock = _connect(host, port, receive_buffer_bytes)
                break
            except OSError as exc:
                if time.monotonic() > deadline:
                    raise ConnectionError(f"no flight controller at {host}:{port}: {exc}") from exc
                time.sleep(0.05)  # retry period of the connect poll, not a wait for readiness
        sock.settimeout(None)
        self.stream = MavlinkStream(sock, self.dialect, source_system=SYSTEM_ID_GCS, source_component=COMPONENT_ID_GCS)
        if signing_key is not None:
            setup_ground_station_signing(self.stream.mav, signing_key, link_id=link_id)
        self.status_texts: list[tuple[int, str]] = []
        self._chunks: dict[int, list[str]] = {}
        self.heartbeat = self.wait_for("HEARTBEAT", timeout_s=max(0.1, deadline - time.monotonic()))
        if self.heartbeat is None:
            raise ConnectionError(f"{host}:{port} sent no HEARTBEAT within {connect_timeout_s} s")
        self.send_heartbeat()

    def send_heartbeat(self) -> None:
        """Announce this ground station (MAV_TYPE_GCS)."""
        d = self.dialect
        self.stream.send(self.stream.mav.heartbeat_encode(d.MAV_TYPE_GCS, d.MAV_AUTOPILOT_INVALID, 0, 0, 0))

    def wait_for(self, msg_type: str, *, timeout_s: float, where: Any = None) -> Any:
        """Next message of ``msg_type`` (matching ``where(msg)`` if given) within the timeout, else None.

        STATUSTEXTs seen meanwhile are kept in :attr:`status_texts` as (severity, text), long ones
        reassembled from their MAVLink 2 chunks (``id``, ``chunk_seq``).
        """
        deadline = time.monotonic() + timeout_s
        while True:
            remaining = deadline - time.monotonic()
            if remaining <= 0:
                return None
            msg = self.stream.recv_match(None, timeout_s=remaining)
            if msg is None:
                return None
            kind = msg.get_type()
            if kind == "STATUSTEXT":
                self._on_statustext(msg)
            if kind == msg_type and (where is None or where(msg)):
                return msg

    def _on_statustext(self, msg: Any) -> None:
        text = _text(msg.text)
        ident = getattr(msg, "id", 0)
        if not ident:
            self.status_texts.append((msg.severity, text))
            return
        parts = self._chunks.setdefault(ident, [])
        parts.append(text)
        if len(text) < 50:  # the last chunk is shorter than the field (MAVLink STATUSTEXT chunking)
            self.status_texts.append((msg.severity, "".join(self._chunks.pop(ident))))

    def command(self, command: int, params: tuple[float, ...], *, ack_timeout_s: float = 1.0,
                retries: int = 3) -> CommandResult:
        """Send COMMAND_LONG and wait for its COMMAND_ACK, resending with confirmation + 1.

        Parameters
        ----------
        command : int
            MAV_CMD id.
        params : tuple of 7 float
            param1..param7 in MAVLink units.
        ack_timeout_s : float
            Wait per attempt.
        retries : int
            Resends after the first attempt.
        """
        p = list(params) + [0.0] * (7 - len(params))
        seen = len(self.status_texts)
        for confirmation in range(retries + 1):
            self.stream.send(self.stream.mav.command_long_encode(
                SYSTEM_ID_VEHICLE, COMPONENT_ID_AUTOPILOT, command, confirmation, *p))
            ack = self.wait_for("COMMAND_ACK", timeout_s=ack_timeout_s, where=lambda m: m.command == command)
            if ack is not None:
                # the vehicle sends the reason (a warning STATUSTEXT) before the ACK
                name = self.dialect.enums["MAV_RESULT"][ack.result].name
                reason = "" if ack.result == self.dialect.MAV_RESULT_ACCEPTED else "; ".join(
                    text for severity, text in self.status_texts[seen:] if severity <= SEVERITY_WARNING)
                return CommandResult(command, ack.result, name, confirmation + 1, reason)
        return CommandResult(command, None, "NO_ACK", retries + 1, "no COMMAND_ACK")

    def set_reference(self, *, velocity_ftps: float | None = None, altitude_ft: float | None = None,
                      rate_limited: bool = False, ack_timeout_s: float = 1.0, retries: int = 3) -> list[CommandResult]:
        """Change the velocity and/or altitude reference (ft/s, ft; sent in m/s, m).

        Returns one :class:`CommandResult` per command sent (velocity first). Stops at the
        first refusal, so a refused velocity never leaves a half-changed reference.
        """
        results: list[CommandResult] = []
        if velocity_ftps is not None:
            _finite("velocity", velocity_ftps)
            cmd = MAV_CMD_GUIDED_CHANGE_SPEED if rate_limited else MAV_CMD_DO_CHANGE_SPEED
            res = self.command(cmd, (SPEED_TYPE_AIRSPEED, velocity_ftps * M_PER_FT, -1.0 if not rate_limited else 0.0),
                               ack_timeout_s=ack_timeout_s, retries=retries)
            results.append(res)
            if not res.accepted:
                return results
        if altitude_ft is not None:
            _finite("altitude", altitude_ft)
            alt_m = altitude_ft * M_PER_FT
            if rate_limited:
                params: tuple[float, ...] = (0.0, 0.0, 0.0, 0.0, 0.0, 0.0, alt_m)
                cmd = MAV_CMD_GUIDED_CHANGE_ALTITUDE
            else:
                params = (alt_m, MAV_FRAME_GLOBAL)
                cmd = MAV_CMD_DO_CHANGE_ALTITUDE
            results.append(self.command(cmd, params, ack_timeout_s=ack_timeout_s, retries=retries))
        return results

    def status(self, *, timeout_s: float = 3.0) -> dict[str, Any]:
        """The latest HSV_CONTROLLER_STATUS, VFR_HUD and HEARTBEAT as one dict (ft, ft/s)."""
        status = self.wait_for("HSV_CONTROLLER_STATUS", timeout_s=timeout_s)
        hud = self.wait_for("VFR_HUD", timeout_s=timeout_s)
        sys_status = self.wait_for("SYS_STATUS", timeout_s=max(timeout_s, 1.5))  # 1 Hz
        out: dict[str, Any] = {"link": "up", "heartbeat_system_status": self.heartbeat.system_status}
        if sys_status is not None:
            bits = sys_status.errors_count3
            out["rejected"] = {
                "ground_station_frames": sys_status.errors_comm, "signing": sys_status.errors_count1,
                "plant_link_frames": sys_status.errors_count2, "plant_states": sys_status.errors_count4,
            }
            out["failsafe"] = [name for bit, name in FAILSAFE_NAMES.items() if bits & bit]
        if hud is not None:
            out["airspeed_mps"] = hud.airspeed
            out["altitude_m"] = hud.alt
        if status is None:
            out["controller"] = None
            return out
        out["controller"] = {
            "t_s": status.time_usec / 1e6, "step": status.step, "mode": status.mode,
            "mode_proposed": status.mode_proposed, "waiting": bool(status.waiting),
            "velocity_ftps": status.sched_velocity_ftps, "altitude_ft": status.sched_altitude_ft,
            "commanded_velocity_ftps": status.commanded_velocity_ftps,
            "commanded_altitude_ft": status.commanded_altitude_ft,
            "reference_velocity_ftps": status.reference_velocity_ftps,
            "reference_altitude_ft": status.reference_altitude_ft,
            "dwell_elapsed_s": status.dwell_elapsed_s, "dwell_required_s": status.dwell_required_s,
            "switches": status.switches, "deadline_misses": status.deadline_misses,
            "states_received": status.states_received, "commands_refused": status.commands_refused,
            "plant_link": "up" if status.plant_link else "down",
        }
        return out

    def close(self) -> None:
        """Close the connection."""
        self.stream.close()


def _connect(host: str, port: int, receive_buffer_bytes: int | None) -> socket.socket:
    """A TCP connection to ``host:port`` within 1 s, with SO_RCVBUF ``receive_buffer_bytes`` set before it when given
    (the window scale is agreed on at the connection's start)."""
    if receive_buffer_bytes is None:
        return socket.create_connection((host, port), timeout=1.0)
    family, kind, proto, _, address = socket.getaddrinfo(host, port, type=socket.SOCK_STREAM)[0]
    sock = socket.socket(family, kind, proto)
    try:
        sock.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, receive_buffer_bytes)
        sock.settimeout(1.0)
        sock.connect(address)
    except OSError:
        sock.close()
        raise
    return sock


def _text(raw: Any) -> str:
    text = raw.decode(errors="replace") if isinstance(raw, bytes) else str(raw)
    return text.rstrip("\x00")


def _finite(name: str, value: float) -> None:
    if not math.isfinite(value):
        raise ValueError(f"{name} must be finite, got {value!r}")
