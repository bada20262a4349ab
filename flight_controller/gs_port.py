"""The ground-station port without its protocol: the listening socket, the stations, their ordered output.

:class:`StationPort` accepts stations and writes to them without blocking (a slow station never
stalls the loop; one whose backlog passes :data:`~flight_controller.fc_config.MAX_GS_BACKLOG_BYTES`
is dropped); :class:`GroundStationConnection` is one station: its parser, its backlog, its link
health, its :class:`~flight_controller.gcs_streams.StreamSchedule` of the stock messages and its
``HSV_TELEMETRY`` stream (:meth:`StationPort.send_telemetry`: frames in the ordered
backlog, written in batches, dropped and counted past
:data:`~flight_controller.fc_config.TELEMETRY_BACKLOG_BYTES`). The protocol on top:
:class:`flight_controller.gs_server.GroundStationServer`.
"""

from __future__ import annotations

import math
import selectors
import socket
import time
from collections.abc import Callable
from typing import Any, Protocol

from flight_controller.fc_config import MAX_GS_BACKLOG_BYTES, TELEMETRY_BACKLOG_BYTES
from flight_controller.gcs_streams import StreamSchedule
from interfaces.frames import FrameIntake, IntakeCounters
from interfaces.mavlink import (
    COMPONENT_ID_AUTOPILOT,
    COMPONENT_ID_HSV,
    FIRST_HSV_MSG_ID,
    SYSTEM_ID_VEHICLE,
    MavlinkStream,
    pack_frame,
    telemetry_message,
)
from interfaces.topics import TELEMETRY_BATCH_MAX, TELEMETRY_BATCH_PERIOD_S, TelemetrySample


class TelemetryCounts(Protocol):
    """Where the streamed frames are counted (:class:`flight_controller.fc_config.FlightControllerSummary`)."""

    gs_telemetry_sent: int
    gs_telemetry_dropped: int


def telemetry_every(interval_us: float, control_period_s: float) -> int | None:
    """Every how many control steps ``HSV_TELEMETRY`` goes out for a MAV_CMD_SET_MESSAGE_INTERVAL param2:
    1 for 0 or up to the period (in us), ``round(interval / period)`` when larger, 0 (none) for -1, None
    (refused) for another negative or a non-finite value."""
    if interval_us == -1.0:
        return 0
    if not (math.isfinite(interval_us) and interval_us >= 0.0):
        return None
    period_us = control_period_s * 1e6
    return 1 if interval_us <= period_us else max(1, round(interval_us / period_us))


class GroundStationConnection:
    """One connected ground station: parser, non-blocking output backlog, link health.

    Its frames are numbered for it alone (:meth:`frame`): the stream's sender for the autopilot's
    messages, :attr:`hsv_mav` for the HSV_* ones (:data:`~interfaces.mavlink.COMPONENT_ID_HSV`), each
    sequence consecutive on this link whatever the other stations are sent.
    """

    def __init__(self, stream: MavlinkStream, now_s: float, intake: FrameIntake | None = None) -> None:
        self.stream = stream
        self.hsv_mav: Any = type(stream.mav)(None, srcSystem=SYSTEM_ID_VEHICLE, srcComponent=COMPONENT_ID_HSV)
        self.intake = intake if intake is not None else FrameIntake(stream.mav)
        self.out = bytearray()
        self.last_heard_s = now_s
        self.last_bytes_s = now_s
        self.heard = False  # an (authenticated) message came from this station
        self.lost_reported = False
        self.schedule = StreamSchedule()
        """When each streamed stock message is due to this station (MAV_CMD_SET_MESSAGE_INTERVAL)."""
        self.telemetry_every = 0
        """Send ``HSV_TELEMETRY`` every this many control steps (0: not asked for)."""
        self.telemetry_sent = 0
        self.telemetry_dropped = 0
        self.held_frames = 0
        """``HSV_TELEMETRY`` frames at the end of :attr:`out` not yet offered to the socket (the open batch)."""
        self.held_since_s = 0.0
        stream.sock.setblocking(False)

    def frame(self, msg: Any) -> bytes:
        """``msg`` framed for this station: from the HSV component for an HSV_* message, else from the
        autopilot, with that component's next sequence number on this link (a frame then dropped for a
        full backlog shows the station a gap, as it should)."""
        packer = self.hsv_mav if msg.get_msgId() >= FIRST_HSV_MSG_ID else self.stream.mav
        return pack_frame(packer, msg)

    def queue(self, data: bytes) -> bool:
        """Queue bytes and send what the socket takes now (the open telemetry batch first, in order); False when
        the station must be dropped."""
        self.out += data
        return self.flush()

    def queue_telemetry(self, data: bytes, now_s: float) -> bool:
        """Append one ``HSV_TELEMETRY`` frame to the open batch; False (and counted) when the backlog is past
        :data:`~flight_controller.fc_config.TELEMETRY_BACKLOG_BYTES`."""
        if len(self.out) + len(data) > TELEMETRY_BACKLOG_BYTES:
            self.telemetry_dropped += 1
            return False
        if not self.held_frames:
            self.held_since_s = now_s
        self.out += data
        self.held_frames += 1
        self.telemetry_sent += 1
        return True

    def release_due(self, now_s: float) -> bool:
        """Whether :meth:`flush` should run now: a backlog with no open batch, or a batch that is full or old."""
        if not self.held_frames:
            return bool(self.out)
        return self.held_frames >= TELEMETRY_BATCH_MAX or now_s - self.held_since_s >= TELEMETRY_BATCH_PERIOD_S

    def flush(self) -> bool:
        """Send what the socket takes now (this closes the open telemetry batch); False when the station must
        be dropped."""
        self.held_frames = 0
        if self.out:
            try:
                sent = self.stream.sock.send(self.out)
            except BlockingIOError:
                sent = 0
            except OSError:
                return False
            del self.out[:sent]
        return len(self.out) <= MAX_GS_BACKLOG_BYTES


class StationPort:
    """The ground-station port without its protocol: the listening socket, the stations, their output.

    Parameters
    ----------
    dialect : module
        The generated MAVLink dialect.
    selector : selectors.BaseSelector
        The loop's selector: the listening socket is registered with data ``"accept"``, stations with ``"gs"``.
    """

    def __init__(self, dialect: Any, selector: selectors.BaseSelector) -> None:
        self.dialect = dialect
        self.sel = selector
        self.mav: Any = dialect.MAVLink(None, srcSystem=SYSTEM_ID_VEHICLE, srcComponent=COMPONENT_ID_AUTOPILOT)
        # one decoder for every station: its signing stream table outlives a reconnect (no replay
        # after a station reconnects) and its counters are the link's
        self.rx_mav: Any = dialect.MAVLink(None, srcSystem=SYSTEM_ID_VEHICLE, srcComponent=COMPONENT_ID_AUTOPILOT)
        self.counters = IntakeCounters()
        self.stations: dict[int, GroundStationConnection] = {}
        self._srv: socket.socket | None = None

    def listen_on(self, host: str, port: int) -> int:
        """Bind and listen on ``host:port``; return the port."""
        srv = socket.socket(socket.AF_INET, socket.SOCK_STREAM)
        srv.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
        srv.bind((host, port))
        srv.listen(8)
        srv.setblocking(False)
        self._srv = srv
        self.sel.register(srv, selectors.EVENT_READ, "accept")
        return int(srv.getsockname()[1])

    def close_port(self) -> None:
        """Send every station's backlog (blocking, 1 s each), drop them, close the port."""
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

    def take_station(self) -> GroundStationConnection | None:
        """Accept a waiting station (None when there is none)."""
        if self._srv is None:
            return None
        try:
            sock, _ = self._srv.accept()
        except BlockingIOError:
            return None
        stream = MavlinkStream(sock, self.dialect, source_system=SYSTEM_ID_VEHICLE,
                               source_component=COMPONENT_ID_AUTOPILOT)
        intake = FrameIntake(self.rx_mav)
        intake.counters = self.counters  # one count for the ground-station port
        station = GroundStationConnection(stream, time.monotonic(), intake)
        self.stations[sock.fileno()] = station
        self.sel.register(sock, selectors.EVENT_READ, "gs")
        return station

    def drop(self, station: GroundStationConnection) -> None:
        fd = station.stream.fileno()
        self.stations.pop(fd, None)
        try:
            self.sel.unregister(station.stream.sock)
        except (KeyError, ValueError):
            pass
        station.stream.close()

    def send_to(self, station: GroundStationConnection, msg: Any) -> None:
        if not station.queue(station.frame(msg)):
            self.drop(station)

    def send_all(self, station: GroundStationConnection, msgs: list[Any]) -> None:
        """``msgs`` to one station, in order (the rest not once it is dropped)."""
        for msg in msgs:
            if not station.queue(station.frame(msg)):
                self.drop(station)
                return

    def broadcast(self, msg: Any) -> None:
        """``msg`` to every station, framed for each (:meth:`GroundStationConnection.frame`)."""
        for station in list(self.stations.values()):
            if not station.queue(station.frame(msg)):
                self.drop(station)

    def send_telemetry(self, sample: TelemetrySample, counts: TelemetryCounts,
                       say: Callable[[int, str], None]) -> None:
        """Queue ``sample`` as ``HSV_TELEMETRY`` (encoded once, framed for each) for every station that asked
        for this step (``step % every == 0``); a full batch is written at once. A frame a station's backlog has no room
        for is counted (``counts``), and ``say(severity, text)`` tells the stations the first time."""
        msg: Any = None
        now = 0.0
        for station in list(self.stations.values()):
            every = station.telemetry_every
            if not every or sample.step % every:
                continue
            if msg is None:
                msg = telemetry_message(self.mav, sample)
                now = time.monotonic()
            if station.queue_telemetry(station.frame(msg), now):
                counts.gs_telemetry_sent += 1
                if station.held_frames >= TELEMETRY_BATCH_MAX and not station.flush():
                    self.drop(station)
                continue
            counts.gs_telemetry_dropped += 1
            if station.telemetry_dropped == 1:
                say(4, f"telemetry to a ground station dropped from step {sample.step}: its backlog is full "
                       f"(counted in gs_telemetry_dropped)")
