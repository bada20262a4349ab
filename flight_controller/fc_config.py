"""What the flight-controller process is told and what it counts: configuration, parameters, summary.

Also the constants of its links: the failsafe bits it reports in SYS_STATUS, the reference
commands it accepts and the limits that keep its loop responsive. Those it shares with
:mod:`ground_station.relay` (the telemetry queue's bound and close timeout, MAV_CMD_SET_MESSAGE_INTERVAL)
are defined in :mod:`interfaces.fc_zenoh` and :mod:`interfaces.mavlink` and re-exported here.
"""

from __future__ import annotations

import dataclasses
from array import array
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Protocol

from interfaces.envelope import Envelope
from interfaces.fc_zenoh import TELEMETRY_CLOSE_S as TELEMETRY_CLOSE_S
from interfaces.fc_zenoh import TELEMETRY_QUEUE_BATCHES as TELEMETRY_QUEUE_BATCHES
from interfaces.fc_zenoh import PublisherCounters
from interfaces.frames import LinkReport
from interfaces.mavlink import MAV_CMD_SET_MESSAGE_INTERVAL as MAV_CMD_SET_MESSAGE_INTERVAL
from interfaces.percentiles import percentiles
from interfaces.topics import DEFAULT_GS_PORT, DEFAULT_PLANT_PORT, DEFAULT_VEHICLE

FAILSAFE_STATE_LOST = 1
"""SYS_STATUS ``errors_count3`` bit: no plant state for the state timeout; the last safe command holds."""
FAILSAFE_GCS_LOST = 2
"""SYS_STATUS ``errors_count3`` bit: no authenticated ground-station message for ``HSV_GCS_TMO``; reference holds."""
FAILSAFE_STATE_REJECTED = 4
"""SYS_STATUS ``errors_count3`` bit: the latest plant state was rejected (non-finite); the last safe command holds."""

MAV_CMD_DO_CHANGE_SPEED = 178
MAV_CMD_DO_CHANGE_ALTITUDE = 186
MAV_CMD_GUIDED_CHANGE_SPEED = 43000
MAV_CMD_GUIDED_CHANGE_ALTITUDE = 43001
REFERENCE_COMMANDS = (
    MAV_CMD_DO_CHANGE_SPEED, MAV_CMD_DO_CHANGE_ALTITUDE, MAV_CMD_GUIDED_CHANGE_SPEED, MAV_CMD_GUIDED_CHANGE_ALTITUDE,
)
REFERENCE_RESOLUTION = 0.01
"""Converted references are rounded to this many ft (ft/s)."""

GS_READ_BYTES = 1024
"""Most bytes read from a ground station per loop turn: parsing hostile input costs about 0.25 ms per
kilobyte (random bytes through :class:`interfaces.frames.FrameIntake`), and the loop must be back in
``select`` for the next state well within the control period."""
MAX_GS_BACKLOG_BYTES = 1 << 20
TELEMETRY_BACKLOG_BYTES = 1 << 18
"""A station's backlog past which its ``HSV_TELEMETRY`` frames are dropped (and counted) instead of queued:
about 1,100 frames of 229 bytes, 1.1 s of 1 kHz telemetry beyond what the kernel's socket buffer holds,
well below :data:`MAX_GS_BACKLOG_BYTES` (a station is dropped there), so a slow recorder loses
telemetry it is told about (the step numbers have a gap, the summary counts it) rather than its link."""

IDLE_FLUSH_S = 0.002
"""A link idle this long with a partial frame held back is flushed (:meth:`FrameIntake.flush`)."""


class Controller(Protocol):
    """What the process needs from :class:`flight_controller.controller.SwitchedLPVController`."""

    def reset(self, t_s: float, x: list[float]) -> None: ...

    def set_reference(self, altitude_ft: float, velocity_ftps: float, *, rate_limited: bool = False) -> str | None: ...

    def step(self, t_s: float, x: list[float]) -> Any: ...


@dataclass(frozen=True)
class FlightControllerConfig:
    """Configuration of the flight-controller process.

    Parameters
    ----------
    plant_host, plant_port : str, int
        Where the plant listens (PX4's simulator port 4560).
    plant_serial : str
        When set, the plant link is this serial device instead of TCP
        (:class:`interfaces.serial_link.SerialPort`; the same byte stream and handshake).
    plant_baud : int
        Line rate of ``plant_serial`` (8N1).
    gs_host, gs_port : str, int
        Ground-station listen address (ArduPilot SITL's 5760; 0 picks a free port).
    vehicle : str
        Vehicle name in the zenoh key expressions.
    zenoh_mode, zenoh_listen, zenoh_connect : str, tuple of str, tuple of str
        zenoh session (explicit TCP endpoints, multicast scouting off); ``zenoh_mode=""`` disables
        zenoh.
    envelope : Envelope
        Flight envelope references must lie in (the artifact's).
    dwell_required_s : callable
        Dwell-time bound of a (0-based) mode, for telemetry.
    connect_timeout_s : float
        How long to retry connecting to the plant.
    plant_timeout_s, gcs_timeout_s : float
        Failsafe timeouts (wall clock): the plant link is declared lost in real time (the flight
        ends), and the ground stations are reported lost (default five heartbeat periods; the
        reference holds).
    state_timeout_periods : int
        Real time: no plant state for this many control periods -> the state-stream failsafe (the
        last safe command holds, reported by STATUSTEXT, SYS_STATUS and a ``failsafe`` event).
    lockstep_state_timeout_s : float
        Lockstep: the same failsafe after this many wall seconds (the plant owns the clock and
        may pause, e.g. while ``hsv up`` sends a reference at a hold point).
    signing_key : bytes or None
        MAVLink 2 signing key: with a key, every state-changing ground-station message must be
        signed (:data:`interfaces.signing.COMMAND_LINK_POLICY`) and only authenticated messages
        keep the ground-station link alive.
    plant_signing_key : bytes or None
        Sign the plant link too (:data:`interfaces.signing.STRICT_POLICY`, both directions).
    zenoh_lease_ms : int
        zenoh lease: a hung controller's liveliness token disappears for the others within it.
    heartbeat_period_s, gs_stream_hz : float
        Heartbeat period and the rate of ATTITUDE/VFR_HUD/HSV_CONTROLLER_STATUS.
    control_period_s : float
        The controller's period; a state whose time is not ``step * period`` ends the flight.
    log_path : Path or None
        Flight log CSV: one row per control step, columns :data:`interfaces.topics.TELEMETRY_FIELDS`.
    description : dict
        JSON served on ``hsv/<vehicle>/fc/config`` (input limits, envelope, dwell times).
    rt_priority : int
        SCHED_FIFO priority of the control loop's thread (0: normal scheduling), set once zenoh
        runs and the plant is linked (:func:`interfaces.realtime.enter_realtime`).
    cpu : int or None
        CPU the control loop's thread is pinned to (None: not pinned); same time as ``rt_priority``.
    keep_cpu_awake : bool
        With ``cpu``: a SCHED_IDLE busy loop keeps that CPU from halting between steps (for a
        controller on a CPU of its own; the plant keeps its own one awake).
    spin_s : float
        Lockstep: poll the plant socket this long before blocking on it
        (:func:`flight_controller.link.spin_receive`; the wake-up from a blocking read is a large part
        of a lockstep step here). Real time never spins: measured at 1 kHz with both loops pinned
        to one CPU, spinning tripled the deadline misses. 0 never spins.
    start_latitude_deg, start_longitude_deg, start_heading_deg : float
        Where the ground track shown to ground stations starts and its true heading
        (:mod:`flight_controller.navigation`; parameters ``HSV_START_LAT``, ``HSV_START_LON``,
        ``HSV_START_HDG``). Default: over the Pacific off Point Mugu, California, heading west.
    """

    plant_host: str = "127.0.0.1"
    plant_port: int = DEFAULT_PLANT_PORT
    plant_serial: str = ""
    plant_baud: int = 921600
    gs_host: str = "127.0.0.1"
    gs_port: int = DEFAULT_GS_PORT
    vehicle: str = DEFAULT_VEHICLE
    zenoh_mode: str = "peer"
    zenoh_listen: tuple[str, ...] = ()
    zenoh_connect: tuple[str, ...] = ()
    envelope: Envelope = field(default_factory=Envelope)
    dwell_required_s: Callable[[int], float] = lambda mode: 0.0
    connect_timeout_s: float = 60.0
    plant_timeout_s: float = 5.0
    gcs_timeout_s: float = 5.0
    state_timeout_periods: int = 10
    lockstep_state_timeout_s: float = 2.0
    signing_key: bytes | None = field(default=None, repr=False)
    plant_signing_key: bytes | None = field(default=None, repr=False)
    zenoh_lease_ms: int = 10000
    heartbeat_period_s: float = 1.0
    gs_stream_hz: float = 10.0
    control_period_s: float = 0.01
    rt_priority: int = 0
    cpu: int | None = None
    keep_cpu_awake: bool = False
    spin_s: float = 1e-3
    start_latitude_deg: float = 34.0
    start_longitude_deg: float = -119.2
    start_heading_deg: float = 270.0
    log_path: Path | None = None
    description: dict[str, Any] = field(default_factory=dict)


@dataclass
class Parameter:
    """One tunable of the parameter protocol (a float with bounds and a unit)."""

    name: str
    value: float
    minimum: float
    maximum: float
    unit: str
    description: str


@dataclass
class FlightControllerSummary(PublisherCounters):
    """Counters of one flight as the controller saw it (the telemetry publisher's from :class:`PublisherCounters`)."""

    states_received: int = 0
    commands_sent: int = 0
    steps: int = 0
    switches: int = 0
    commands_accepted: int = 0
    commands_refused: int = 0
    deadline_misses: int = 0
    gs_clients: int = 0
    commands_unsupported: int = 0
    commands_unauthenticated: int = 0
    states_rejected: int = 0
    state_losses: int = 0
    gcs_losses: int = 0
    resumes: int = 0
    held_steps: int = 0
    injections_accepted: int = 0
    injections_refused: int = 0
    injections_applied: int = 0
    gs_telemetry_sent: int = 0
    """``HSV_TELEMETRY`` frames queued to ground stations (all stations)."""
    gs_telemetry_dropped: int = 0
    """``HSV_TELEMETRY`` frames not queued because the station's backlog was full (:data:`TELEMETRY_BACKLOG_BYTES`)."""
    failsafe_events: list[dict[str, Any]] = field(default_factory=list)
    gs_link: LinkReport = field(default_factory=dict)
    plant_link: LinkReport = field(default_factory=dict)
    compute_us: array[float] = field(default_factory=lambda: array("d"))
    final_state: list[float] = field(default_factory=list)
    end_reason: str = ""

    def to_json(self) -> dict[str, Any]:
        """JSON form (compute time percentiles in microseconds)."""
        d = dataclasses.asdict(self)
        compute_us = d.pop("compute_us")
        d["log_rows"] = self.steps
        d["compute_us"] = percentiles(compute_us)
        return d
