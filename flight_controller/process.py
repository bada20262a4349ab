"""The flight-controller process (``hsv fc``): a thin adapter around :class:`SwitchedLPVController`.

Links (SERVICE.md, ARCHITECTURE.md):

* **plant** -- MAVLink 2 over TCP, the controller connects to the plant (127.0.0.1:4560) and says
  hello with a HEARTBEAT. Per ``HSV_VEHICLE_STATE`` of step k it calls
  :meth:`SwitchedLPVController.step` (the law of eq. 14 and the dwell-time supervisor of
  Corollary 1), checks the command is finite and answers ``HSV_ACTUATOR_COMMAND`` for step k
  before anything else. The initial state (flag INITIAL) resets the controller; the final one
  (flag FINAL) ends the flight.
* **ground stations** -- MAVLink 2 over TCP, the controller listens on 127.0.0.1:5760 and serves
  any number of stations at once (non-blocking sends: a slow station never stalls the loop; one
  whose backlog passes 1 MiB is dropped). Streams (wall-clock rates): HEARTBEAT and SYS_STATUS
  1 Hz; ATTITUDE, VFR_HUD (airspeed m/s, altitude m MSL) and HSV_CONTROLLER_STATUS at
  ``gs_stream_hz``; STATUSTEXT on events. Commands: COMMAND_LONG 178/186 (DO_CHANGE_SPEED m/s,
  DO_CHANGE_ALTITUDE m) and 43000/43001 (GUIDED_CHANGE_SPEED/ALTITUDE, rate-limited), answered
  by COMMAND_ACK; a reference outside the envelope is DENIED, the reason goes out as STATUSTEXT
  and the reference is unchanged. Parameters (PARAM_REQUEST_LIST/READ, PARAM_SET ->
  PARAM_VALUE): :data:`PARAMETERS`.
* **zenoh** -- one :class:`interfaces.topics.TelemetrySample` per control step (published in
  batches of up to 20 records or 20 ms), JSON events, a configuration queryable and a liveliness
  token (:mod:`interfaces.topics`).

MAVLink command parameters are float32 in SI units: converted references are rounded to
:data:`REFERENCE_RESOLUTION` (0.01 ft, 0.01 ft/s; the float32 resolution is 0.0008 ft/s at
9000 ft/s and 0.0064 ft at 90000 ft) so that a ground station commanding 9100 ft/s sets exactly
9100 ft/s.
"""

from __future__ import annotations

import csv
import dataclasses
import json
import math
import queue
import selectors
import socket
import sys
import threading
import time
from array import array
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Protocol

from interfaces.envelope import Envelope
from interfaces.frames import FrameIntake, IntakeCounters
from interfaces.mavlink import (
    COMPONENT_ID_AUTOPILOT,
    MSG_ID_ACTUATOR_COMMAND,
    MSG_ID_VEHICLE_STATE,
    STATE_FLAG_FINAL,
    STATE_FLAG_INITIAL,
    STATE_FLAG_LOCKSTEP,
    STATE_FLAG_RESUME,
    SYSTEM_ID_VEHICLE,
    MavlinkStream,
    load_dialect,
)
from interfaces.realtime import enter_realtime
from interfaces.signing import (
    PLANT_LINK_ID,
    STRICT_POLICY,
    install_signing,
    is_authenticated,
    setup_controller_command_signing,
)
from interfaces.state import FT_PER_M, M_PER_FT
from interfaces.topics import (
    DEFAULT_VEHICLE,
    FLAG_INTEGRATOR_FROZEN,
    FLAG_SATURATED_DELTA_E,
    FLAG_SATURATED_PHI,
    TELEMETRY_BATCH_MAX,
    TELEMETRY_BATCH_PERIOD_S,
    TELEMETRY_FIELDS,
    TelemetrySample,
    config_key,
    encode_event,
    event_key,
    liveliness_key,
    telemetry_key,
    zenoh_config_entries,
)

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

TELEMETRY_QUEUE_BATCHES = 2500
"""Telemetry batches the publishing thread may have queued (50 s of 1 kHz telemetry at 20 per batch)."""
TELEMETRY_CLOSE_S = 10.0
"""At the end of a flight, how long the queued telemetry may take to go out."""
GS_READ_BYTES = 1024
"""Most bytes read from a ground station per loop turn: parsing hostile input costs about 0.25 ms per
kilobyte (random bytes through :class:`interfaces.frames.FrameIntake`), and the loop must be back in
``select`` for the next state well within the control period."""
MAX_GS_BACKLOG_BYTES = 1 << 20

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
    """

    plant_host: str = "127.0.0.1"
    plant_port: int = 4560
    gs_host: str = "127.0.0.1"
    gs_port: int = 5760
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


class TelemetryPublisher:
    """zenoh puts of the telemetry batches on a thread of their own, off the control loop.

    A put from the loop cost 0.18 ms (median), 0.67 ms (p90) and up to 10 ms here (measured in a
    1 kHz soak, reliable with congestion control BLOCK): longer than the slack between two
    steps. The loop hands the batch over (:meth:`put`, a queue append) and the thread, started
    before :func:`interfaces.realtime.enter_realtime` so that it keeps the normal scheduler,
    blocks in zenoh instead. The queue is bounded: when zenoh cannot keep up for
    ``max_pending`` batches, further batches are dropped and counted, never waited for.

    Parameters
    ----------
    publisher : zenoh.Publisher
    max_pending : int
        Batches the queue holds.
    """

    def __init__(self, publisher: Any, max_pending: int) -> None:
        self._publisher = publisher
        self._queue: queue.Queue[bytes | None] = queue.Queue(maxsize=max_pending)
        self.dropped_batches = 0
        self.failed_puts = 0
        self._thread = threading.Thread(target=self._run, name="telemetry-put", daemon=True)
        self._thread.start()

    def _run(self) -> None:
        while (payload := self._queue.get()) is not None:
            try:
                self._publisher.put(payload)
            except Exception:  # a session closed under it: counted, never raised into the loop
                self.failed_puts += 1

    def put(self, payload: bytes) -> bool:
        """Queue one batch; False (and counted) when the queue is full."""
        try:
            self._queue.put_nowait(payload)
        except queue.Full:
            self.dropped_batches += 1
            return False
        return True

    def close(self, timeout_s: float) -> bool:
        """Let the thread publish what is queued, then stop it; False when it did not finish in time."""
        deadline = time.monotonic() + timeout_s
        while True:
            try:
                self._queue.put(None, timeout=max(0.0, deadline - time.monotonic()))
                break
            except queue.Full:
                if time.monotonic() >= deadline:
                    return False
        self._thread.join(max(0.0, deadline - time.monotonic()))
        return not self._thread.is_alive()


@dataclass
class FlightControllerSummary:
    """Counters of one flight as the controller saw it."""

    states_received: int = 0
    commands_sent: int = 0
    steps: int = 0
    switches: int = 0
    commands_accepted: int = 0
    commands_refused: int = 0
    deadline_misses: int = 0
    gs_clients: int = 0
    telemetry_published: int = 0
    telemetry_puts: int = 0
    telemetry_dropped: int = 0
    telemetry_failed_puts: int = 0
    commands_unsupported: int = 0
    commands_unauthenticated: int = 0
    states_rejected: int = 0
    state_losses: int = 0
    gcs_losses: int = 0
    resumes: int = 0
    held_steps: int = 0
    failsafe_events: list[dict[str, Any]] = field(default_factory=list)
    gs_link: dict[str, dict[str, int]] = field(default_factory=dict)
    plant_link: dict[str, dict[str, int]] = field(default_factory=dict)
    compute_us: array[float] = field(default_factory=lambda: array("d"))
    final_state: list[float] = field(default_factory=list)
    end_reason: str = ""

    def to_json(self) -> dict[str, Any]:
        """JSON form (compute time percentiles in microseconds)."""
        d = dataclasses.asdict(self)
        lat = sorted(d.pop("compute_us"))
        d["log_rows"] = self.steps
        d["compute_us"] = {
            "p50": lat[len(lat) // 2] if lat else None,
            "p99": lat[min(len(lat) - 1, round(0.99 * (len(lat) - 1)))] if lat else None,
            "max": lat[-1] if lat else None,
        }
        return d


class _GroundStation:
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


class FlightControllerProcess:
    """The event loop of ``hsv fc`` (see the module docstring).

    Parameters
    ----------
    config : FlightControllerConfig
        Addresses, timeouts, rates.
    controller : Controller
        The switched-LPV controller (pure code).
    emit : callable
        Receives one JSON-able dict per process event (``ready``, ``linked``, ``done``); ``hsv fc``
        prints them as JSON lines for orchestrators.
    """

    def __init__(
        self, config: FlightControllerConfig, controller: Controller, *, emit: Callable[[dict[str, Any]], None]
    ) -> None:
        self.config = config
        self.controller = controller
        self.emit = emit
        self.dialect = load_dialect()
        self.gs_mav: Any = self.dialect.MAVLink(None, srcSystem=SYSTEM_ID_VEHICLE, srcComponent=COMPONENT_ID_AUTOPILOT)
        # one decoder for every station: its signing stream table outlives a reconnect (no replay
        # after a station reconnects) and its counters are the link's
        self.gs_rx_mav: Any = self.dialect.MAVLink(None, srcSystem=SYSTEM_ID_VEHICLE,
                                                   srcComponent=COMPONENT_ID_AUTOPILOT)
        self.signed = config.signing_key is not None
        self.gs_guard = (setup_controller_command_signing(self.gs_rx_mav, config.signing_key)
                         if config.signing_key is not None else None)
        self.gs_counters = IntakeCounters()
        self.plant_intake: FrameIntake | None = None
        self.summary = FlightControllerSummary()
        self.stations: dict[int, _GroundStation] = {}
        self.sel = selectors.DefaultSelector()
        self._log: FlightLogWriter | None = None
        self.last: TelemetrySample | None = None
        self.last_out: Any = None
        self.flying = False
        self.linked = False
        self.lockstep = False
        self.plant_link_up = False
        self.done = False
        self.boot_s = time.monotonic()
        self.params: dict[str, Parameter] = {}
        self._init_parameters()
        self._zenoh: Any = None
        self._pub: TelemetryPublisher | None = None
        self._events: Any = None
        self._token: Any = None
        self._queryable: Any = None
        self._batch: list[bytes] = []
        self._batch_started_s = 0.0
        self.plant: MavlinkStream | None = None
        self._next_hb_s = 0.0
        self._next_stream_s = 0.0
        self._next_periodic_s = 0.0
        self.failsafe = 0
        self.last_state_s = time.monotonic()
        self.last_command: tuple[float, float] | None = None
        self.last_step = -1
        self._gcs_ever_heard = False
        self._gcs_last_heard_s = 0.0
        self._pending_resume: tuple[float, float] | None = None

    # ------------------------------------------------------------------ parameters

    PREFILTER_PARAMETERS: tuple[tuple[str, str, str, float, str], ...] = (
        ("HSV_RATE_V_UP", "velocity", "rate_up", 100.0, "ft/s^2"),
        ("HSV_RATE_V_DN", "velocity", "rate_down", 100.0, "ft/s^2"),
        ("HSV_RATE_H_UP", "altitude", "rate_up", 500.0, "ft/s"),
        ("HSV_RATE_H_DN", "altitude", "rate_down", 500.0, "ft/s"),
    )
    """(parameter, prefilter channel, attribute, maximum, unit) of the reference prefilter's rate limits."""

    def _init_parameters(self) -> None:
        cfg = self.config
        items = [
            Parameter("HSV_PLANT_TMO", cfg.plant_timeout_s, 0.1, 600.0, "s", "plant link loss timeout (real time)"),
            Parameter("HSV_GCS_TMO", cfg.gcs_timeout_s, 0.5, 600.0, "s", "ground-station loss report timeout"),
            Parameter("HSV_GS_RATE", cfg.gs_stream_hz, 0.1, 50.0, "Hz", "ATTITUDE/VFR_HUD/status stream rate"),
        ]
        pre = getattr(self.controller, "prefilter", None)
        for name, channel, attr, maximum, unit in self.PREFILTER_PARAMETERS:
            obj = getattr(pre, channel, None)
            if obj is not None and hasattr(obj, attr):
                items.append(Parameter(name, float(getattr(obj, attr)), 0.1, maximum, unit,
                                       f"prefilter {channel} {attr.replace('_', ' ')} limit"))
        self.params = {p.name: p for p in items}

    def _apply_parameter(self, name: str, value: float) -> None:
        pre = getattr(self.controller, "prefilter", None)
        for pname, channel, attr, _, _ in self.PREFILTER_PARAMETERS:
            if pname == name:
                setattr(getattr(pre, channel), attr, value)
        self.params[name].value = value

    # ------------------------------------------------------------------ set-up

    def _open_zenoh(self) -> None:
        cfg = self.config
        if not cfg.zenoh_mode:
            return
        import zenoh

        zconf = zenoh.Config()
        entries = zenoh_config_entries(mode=cfg.zenoh_mode, listen=cfg.zenoh_listen, connect=cfg.zenoh_connect)
        for key, value in entries.items():
            zconf.insert_json5(key, value)
        # the lease bounds how long the others take to see this process gone when it hangs
        # (a killed one closes its TCP links and is seen at once)
        zconf.insert_json5("transport/link/tx/lease", str(int(cfg.zenoh_lease_ms)))
        self._zenoh = zenoh.open(zconf)
        block = zenoh.CongestionControl.BLOCK
        self._pub = TelemetryPublisher(
            self._zenoh.declare_publisher(telemetry_key(cfg.vehicle), congestion_control=block,
                                          reliability=zenoh.Reliability.RELIABLE),
            TELEMETRY_QUEUE_BATCHES,
        )
        self._events = self._zenoh.declare_publisher(event_key(cfg.vehicle), congestion_control=block)
        self._token = self._zenoh.liveliness().declare_token(liveliness_key("fc", cfg.vehicle))
        description = json.dumps(cfg.description, sort_keys=True).encode()
        self._queryable = self._zenoh.declare_queryable(
            config_key(cfg.vehicle), lambda query: query.reply(config_key(cfg.vehicle), description)
        )

    def _connect_plant(self) -> MavlinkStream:
        cfg = self.config
        deadline = time.monotonic() + cfg.connect_timeout_s
        while True:
            try:
                sock = socket.create_connection((cfg.plant_host, cfg.plant_port), timeout=1.0)
                break
            except OSError as exc:
                if time.monotonic() > deadline:
                    raise ConnectionError(
                        f"plant at {cfg.plant_host}:{cfg.plant_port} not reachable within {cfg.connect_timeout_s} s"
                    ) from exc
                self._serve_gs_for(0.05)  # keep serving ground stations while retrying
        sock.settimeout(None)
        stream = MavlinkStream(sock, self.dialect, source_system=SYSTEM_ID_VEHICLE,
                               source_component=COMPONENT_ID_AUTOPILOT)
        if cfg.plant_signing_key is not None:
            install_signing(stream.mav, cfg.plant_signing_key, policy=STRICT_POLICY, link_id=PLANT_LINK_ID,
                            sign_outgoing=True)
        stream.send(self._heartbeat())  # the plant waits for our first message before it talks
        self.plant_intake = FrameIntake(stream.mav)
        return stream

    # ------------------------------------------------------------------ main loop

    def run(self) -> FlightControllerSummary:
        """Serve one flight: returns after the final state or when the plant link is lost."""
        cfg = self.config
        gs_srv = socket.socket(socket.AF_INET, socket.SOCK_STREAM)
        gs_srv.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
        gs_srv.bind((cfg.gs_host, cfg.gs_port))
        gs_srv.listen(8)
        gs_srv.setblocking(False)
        self.gs_srv = gs_srv
        self.sel.register(gs_srv, selectors.EVENT_READ, "accept")
        if cfg.log_path is not None:
            self._log = FlightLogWriter(cfg.log_path)
        try:
            self._open_zenoh()
            self.emit({"event": "ready", "gs_port": gs_srv.getsockname()[1], "zenoh": bool(self._zenoh)})
            plant = self._connect_plant()
            self.plant = plant
            self.plant_link_up = True
            self.sel.register(plant.sock, selectors.EVENT_READ, "plant")
            # after zenoh's threads exist: they keep normal priority and stay unpinned
            refused = enter_realtime(cfg.rt_priority, cfg.cpu)
            for why in refused:
                print(f"hsv fc: {why}", file=sys.stderr)
            self._loop()
        finally:
            self._shutdown()
        return self.summary

    def _serve_gs_for(self, duration_s: float) -> None:
        end = time.monotonic() + duration_s
        while True:
            remaining = end - time.monotonic()
            if remaining <= 0:
                return
            for key, _ in self.sel.select(remaining):
                self._dispatch(key.data, key.fileobj)
            self._periodic(time.monotonic())

    @property
    def state_timeout_s(self) -> float:
        """Wall time without a plant state after which the state-stream failsafe engages."""
        cfg = self.config
        if self.lockstep:
            return cfg.lockstep_state_timeout_s
        return cfg.state_timeout_periods * cfg.control_period_s

    def _loop(self) -> None:
        self.last_state_s = time.monotonic()
        while not self.done:
            now = time.monotonic()
            wait_s = max(0.0, min(self._next_periodic_s - now, 0.1))
            if self.flying and not self.failsafe & FAILSAFE_STATE_LOST:
                wait_s = min(wait_s, max(0.0, self.last_state_s + self.state_timeout_s - now))
            intake = self.plant_intake
            if intake is not None and intake.pending_bytes:
                wait_s = min(wait_s, IDLE_FLUSH_S)
            events = self.sel.select(wait_s)
            if not events and intake is not None and intake.pending_bytes:
                # the plant link went idle with a partial frame held back (a stray start marker may
                # hide a real state behind it): release it
                self._on_plant_messages(intake.flush())
                if self.done:
                    return
            if len(events) > 1:  # the plant's state first: a ground station's burst must not delay the command
                events.sort(key=lambda event: event[0].data != "plant")
            for key, _ in events:
                self._dispatch(key.data, key.fileobj)
                if self.done:
                    return
            now = time.monotonic()
            self._periodic(now)
            silent_s = now - self.last_state_s
            if self.flying and not self.failsafe & FAILSAFE_STATE_LOST and silent_s > self.state_timeout_s:
                self._engage(FAILSAFE_STATE_LOST, "state_lost", now, silent_s,
                             f"state stream lost ({silent_s:.3f} s): holding last command "
                             f"{self._command_text()}, controller state frozen")
                self.summary.state_losses += 1
            if self.flying and not self.lockstep and silent_s > self.params["HSV_PLANT_TMO"].value:
                self._statustext(2, f"plant link lost: no state for {silent_s:.1f} s")
                self.summary.end_reason = "plant timeout"
                return

    def _command_text(self) -> str:
        if self.last_command is None:
            return "(none yet: the plant holds its trim command)"
        return f"phi={self.last_command[0]:.4f} delta_e={self.last_command[1]:.5f} rad"

    def _engage(self, bit: int, kind: str, now: float, after_s: float, text: str) -> None:
        """Set a failsafe bit; report it by STATUSTEXT, a stdout event and the summary."""
        self.failsafe |= bit
        event = {"event": "failsafe", "kind": kind, "monotonic_s": now, "after_s": after_s, "step": self.last_step}
        self.summary.failsafe_events.append(event)
        self.emit(event)
        self._statustext(2 if bit != FAILSAFE_GCS_LOST else 4, text)

    def _clear(self, bit: int, kind: str, now: float, text: str) -> None:
        if not self.failsafe & bit:
            return
        self.failsafe &= ~bit
        event = {"event": "failsafe_cleared", "kind": kind, "monotonic_s": now, "step": self.last_step}
        self.summary.failsafe_events.append(event)
        self.emit(event)
        self._statustext(5, text)

    def _dispatch(self, kind: str, fileobj: Any) -> None:
        if kind == "accept":
            self._accept()
        elif kind == "plant" and self.plant is not None and self.plant_intake is not None:
            self._on_plant_messages(_receive(self.plant, self.plant_intake))
            if self.done:
                return
            if self.plant.closed:
                self.plant_link_up = False
                self.summary.end_reason = self.summary.end_reason or "plant disconnected"
                self.done = True
        else:
            station = self.stations.get(fileobj.fileno())
            if station is not None:
                self._on_gs_readable(station)

    # ------------------------------------------------------------------ plant link

    def _on_plant_messages(self, msgs: list[Any]) -> None:
        for msg in msgs:
            msg_id = msg.get_msgId()
            if msg_id == MSG_ID_VEHICLE_STATE:
                self.last_state_s = time.monotonic()
                self._on_state(msg)
                if self.done:
                    return
            elif msg_id == MSG_ID_ACTUATOR_COMMAND:
                # the plant's last applied command, sent before a RESUME state (restart)
                self._pending_resume = (float(msg.phi), float(msg.delta_e_rad))

    def _on_state(self, msg: Any) -> None:
        t0 = time.perf_counter()
        x = [msg.altitude_ft, msg.velocity_ftps, msg.alpha_rad, msg.theta_rad, msg.pitch_rate_radps,
             msg.eta1, msg.eta1_dot_per_s, msg.eta2, msg.eta2_dot_per_s]
        self.summary.states_received += 1
        self.summary.deadline_misses = msg.deadline_misses
        flags = msg.flags
        self.lockstep = bool(flags & STATE_FLAG_LOCKSTEP)
        now = time.monotonic()
        if self.failsafe & FAILSAFE_STATE_LOST:
            self._clear(FAILSAFE_STATE_LOST, "state_lost", now,
                        f"state stream back at step {msg.step}: resuming (integrator and filter kept)")
        if flags & STATE_FLAG_RESUME and not self.linked:
            self._resume(msg, x)  # then answer this step like any other
            if self.done:
                return
        if flags & STATE_FLAG_INITIAL:
            # one throw-away step warms the law's code paths (the first real-time steps would miss
            # their deadlines otherwise); reset then restores the controller's initial state
            self.controller.reset(msg.t_s, x)
            warm = self.controller.step(msg.t_s, x)
            self.controller.reset(msg.t_s, x)
            self.last_command = (float(warm.phi), float(warm.delta_e_rad))  # = the command of step 0
            self.linked = True
            self.emit({"event": "linked", "t_s": msg.t_s, "lockstep": self.lockstep})
            self._statustext(6, "plant linked, controller reset")
            return
        if flags & STATE_FLAG_FINAL:
            self.summary.final_state = x
            self.summary.end_reason = "flight complete"
            self.done = True
            return
        self.flying = True
        self.last_step = msg.step
        expected_t_s = msg.step * self.config.control_period_s
        if abs(msg.t_s - expected_t_s) > 1e-6 * max(1.0, expected_t_s):
            self._statustext(0, f"state time {msg.t_s} s at step {msg.step} does not match the control period "
                                f"{self.config.control_period_s} s")
            self.summary.end_reason = "controller failure: state time does not match the control period"
            self.done = True
            return
        if not all(math.isfinite(v) for v in [msg.t_s, *x]):
            # a corrupt state never reaches the law (its state would be poisoned): hold the last
            # safe command for this step and say so
            self.summary.states_rejected += 1
            if not self.failsafe & FAILSAFE_STATE_REJECTED:
                self._engage(FAILSAFE_STATE_REJECTED, "state_rejected", now, 0.0,
                             f"non-finite plant state at step {msg.step}: holding last command {self._command_text()}")
            self._hold_step(msg, t0)
            return
        self._clear(FAILSAFE_STATE_REJECTED, "state_rejected", now, f"plant state finite again at step {msg.step}")
        out = self.controller.step(msg.t_s, x)
        phi, de = float(out.phi), float(out.delta_e_rad)
        if not (math.isfinite(phi) and math.isfinite(de)):  # the law never gives one; never send it
            self.summary.states_rejected += 1
            self._engage(FAILSAFE_STATE_REJECTED, "command_nonfinite", now, 0.0,
                         f"non-finite command at step {msg.step}: holding last command {self._command_text()}")
            self._hold_step(msg, t0)
            return
        self.last_command = (phi, de)
        sat = FLAG_SATURATED_PHI if out.saturated_phi else 0
        sat |= FLAG_SATURATED_DELTA_E if out.saturated_delta_e else 0
        compute_us = (time.perf_counter() - t0) * 1e6
        plant = self.plant
        if plant is None or not self._to_plant(
            plant.mav.hsv_actuator_command_encode(msg.time_usec, msg.step, phi, de, compute_us, out.mode + 1, sat)
        ):
            return
        self.summary.commands_sent += 1
        self.summary.steps += 1
        self.summary.compute_us.append(compute_us)
        self.summary.switches = out.switches
        w = out.weights
        sample = TelemetrySample(
            msg.t_s, msg.step, x[0], x[1], x[2], x[3], x[4], x[5], x[6], x[7], x[8], phi, de,
            out.reference_altitude_ft, out.reference_velocity_ftps,
            out.commanded_altitude_ft, out.commanded_velocity_ftps,
            float(out.lyapunov), float(out.dwell_elapsed_s), float(self.config.dwell_required_s(out.mode)),
            float(w[0]), float(w[1]), float(w[2]), float(w[3]), float(w[4]), float(w[5]), compute_us,
            out.mode + 1, out.mode_proposed + 1, int(out.waiting),
            sat | (FLAG_INTEGRATOR_FROZEN if getattr(out, "integrator_frozen", False) else 0),
            out.switches, msg.deadline_misses,
        )
        self.last = sample
        self.last_out = out
        if self._log is not None:
            self._log.write(sample)
        if self._pub is not None:
            if not self._batch:
                self._batch_started_s = time.monotonic()
            self._batch.append(sample.pack())
            if len(self._batch) >= TELEMETRY_BATCH_MAX:
                self._publish_batch()

    def _to_plant(self, msg: Any) -> bool:
        """Send to the plant (:meth:`MavlinkStream.send_or_close`: a reset link ends the flight as
        "plant disconnected" at the loop's next read)."""
        return self.plant is not None and self.plant.send_or_close(msg)

    def _hold_step(self, msg: Any, t0: float) -> None:
        """Answer step ``msg.step`` with the last safe command (the controller is not stepped)."""
        plant = self.plant
        if plant is None or self.last_command is None:
            return
        phi, de = self.last_command
        compute_us = (time.perf_counter() - t0) * 1e6
        if not self._to_plant(plant.mav.hsv_actuator_command_encode(
                msg.time_usec, msg.step, phi, de, compute_us, (self.last.mode if self.last is not None else 1), 0)):
            return
        self.summary.commands_sent += 1
        self.summary.steps += 1
        self.summary.held_steps += 1
        if self.last is not None:  # the flight log keeps one row per step; a held row repeats the last state
            held = self.last._replace(t_s=msg.t_s, step=msg.step, phi=phi, delta_e_rad=de, compute_us=compute_us,
                                      deadline_misses=msg.deadline_misses)
            if self._log is not None:
                self._log.write(held)
            self.last = held

    def _resume(self, msg: Any, x: list[float]) -> None:
        """Re-join a running plant after a restart, without a jump in the command (bumpless start)."""
        u_last = self._pending_resume
        if not all(math.isfinite(v) for v in x):
            self._statustext(0, f"cannot resume at step {msg.step}: non-finite plant state")
            self.summary.end_reason = "controller failure: non-finite state at resume"
            self.done = True
            return
        bumpless_reset(self.controller, msg.t_s, x, u_last)
        self.last_command = u_last
        self.linked = True
        self.summary.resumes += 1
        self.emit({"event": "linked", "t_s": msg.t_s, "lockstep": self.lockstep, "resumed_at_step": msg.step})
        self._statustext(5, f"re-joined the plant at step {msg.step}, command continues from "
                            f"{self._command_text()}; reference = current (H, V)")

    def _publish_batch(self) -> None:
        """Put the pending telemetry records as one payload (:func:`interfaces.topics.unpack_batch`)."""
        if self._batch and self._pub is not None:
            if self._pub.put(b"".join(self._batch)):
                self.summary.telemetry_published += len(self._batch)
                self.summary.telemetry_puts += 1
            else:
                self.summary.telemetry_dropped += len(self._batch)
            self._batch.clear()

    # ------------------------------------------------------------------ ground stations

    def _accept(self) -> None:
        try:
            sock, _ = self.gs_srv.accept()
        except BlockingIOError:
            return
        stream = MavlinkStream(sock, self.dialect, source_system=SYSTEM_ID_VEHICLE,
                               source_component=COMPONENT_ID_AUTOPILOT)
        intake = FrameIntake(self.gs_rx_mav)
        intake.counters = self.gs_counters  # one count for the ground-station port
        station = _GroundStation(stream, time.monotonic(), intake)
        self.stations[sock.fileno()] = station
        self.sel.register(sock, selectors.EVENT_READ, "gs")
        self.summary.gs_clients += 1
        self._send_to(station, self._heartbeat())

    def _drop(self, station: _GroundStation) -> None:
        fd = station.stream.fileno()
        self.stations.pop(fd, None)
        try:
            self.sel.unregister(station.stream.sock)
        except (KeyError, ValueError):
            pass
        station.stream.close()

    def _send_to(self, station: _GroundStation, msg: Any) -> None:
        if not station.queue(msg.pack(self.gs_mav)):
            self._drop(station)

    def _broadcast(self, msg: Any) -> None:
        data = msg.pack(self.gs_mav)
        for station in list(self.stations.values()):
            if not station.queue(data):
                self._drop(station)

    def _on_gs_readable(self, station: _GroundStation) -> None:
        msgs = _receive(station.stream, station.intake, GS_READ_BYTES)
        if station.stream.closed:
            self._drop(station)
            return
        now = time.monotonic()
        station.last_bytes_s = now
        for msg in msgs:
            self._on_gs_message(station, msg, now)

    def _on_gs_message(self, station: _GroundStation, msg: Any, now: float) -> None:
        authentic = is_authenticated(msg) or not self.signed
        if authentic:  # with a key, only a signed message proves the station is there
            station.last_heard_s = now
            station.heard = True
            self._gcs_last_heard_s = now
            station.lost_reported = False
            self._gcs_ever_heard = True
            self._clear(FAILSAFE_GCS_LOST, "gcs_lost", now, "ground station back")
        kind = msg.get_type()
        if kind in ("COMMAND_LONG", "COMMAND_INT", "PARAM_SET", "SET_MODE") and not authentic:
            self.summary.commands_unauthenticated += 1  # the intake refuses these already; never act on one
            return
        if kind == "COMMAND_LONG":
            self._on_command(station, msg)
        elif kind == "PARAM_REQUEST_LIST":
            for i, p in enumerate(self.params.values()):
                self._send_to(station, self._param_value(p, i))
        elif kind == "PARAM_REQUEST_READ":
            self._on_param_read(station, msg)
        elif kind == "PARAM_SET":
            self._on_param_set(station, msg)

    def _on_command(self, station: _GroundStation, msg: Any) -> None:
        if msg.target_system not in (0, SYSTEM_ID_VEHICLE):
            return
        d = self.dialect
        if msg.command not in REFERENCE_COMMANDS:
            result, reason = d.MAV_RESULT_UNSUPPORTED, f"command {msg.command} unsupported"
            self.summary.commands_unsupported += 1
        else:
            result, reason = self._reference_command(msg)
        accepted = result == d.MAV_RESULT_ACCEPTED
        if msg.command in REFERENCE_COMMANDS:
            if accepted:
                self.summary.commands_accepted += 1
            else:
                self.summary.commands_refused += 1
        if reason:  # the reason first, so that a station holding the ACK has it already
            self._statustext(4 if not accepted else 6, reason)
        ack = self.gs_mav.command_ack_encode(msg.command, result, 0, 0, msg.get_srcSystem(), msg.get_srcComponent())
        self._send_to(station, ack)
        if self._events is not None:
            self._events.put(encode_event("command", command=msg.command, confirmation=msg.confirmation,
                                          accepted=accepted, reason=reason))

    def _reference_command(self, msg: Any) -> tuple[int, str]:
        """Apply a reference command; (MAV_RESULT, reason or acceptance note)."""
        d = self.dialect
        if not self.linked:
            return d.MAV_RESULT_TEMPORARILY_REJECTED, "not linked to the plant yet"
        pre = getattr(self.controller, "prefilter", None)
        if pre is not None:
            h_now, v_now = pre.target
        elif self.last is not None:
            h_now, v_now = self.last.commanded_altitude_ft, self.last.commanded_velocity_ftps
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

    def _param_value(self, p: Parameter, index: int) -> Any:
        return self.gs_mav.param_value_encode(
            p.name.encode(), p.value, self.dialect.MAV_PARAM_TYPE_REAL32, len(self.params), index
        )

    def _param_name(self, raw: Any) -> str:
        name = raw.decode(errors="replace") if isinstance(raw, bytes) else str(raw)
        return name.rstrip("\x00")

    def _on_param_read(self, station: _GroundStation, msg: Any) -> None:
        names = list(self.params)
        name = self._param_name(msg.param_id)
        if name in self.params:
            self._send_to(station, self._param_value(self.params[name], names.index(name)))
        elif 0 <= msg.param_index < len(names):
            self._send_to(station, self._param_value(self.params[names[msg.param_index]], msg.param_index))

    def _on_param_set(self, station: _GroundStation, msg: Any) -> None:
        name = self._param_name(msg.param_id)
        p = self.params.get(name)
        if p is None:
            self._statustext(4, f"unknown parameter {name}")
            return
        value = float(msg.param_value)
        if math.isfinite(value) and p.minimum <= value <= p.maximum:
            self._apply_parameter(name, value)
        else:
            self._statustext(4, f"{name}={value:g} refused: outside [{p.minimum:g}, {p.maximum:g}] {p.unit}")
        self._broadcast(self._param_value(p, list(self.params).index(name)))

    # ------------------------------------------------------------------ telemetry

    def _heartbeat(self) -> Any:
        d = self.dialect
        mode = self.last.mode if self.last is not None else 0
        status = d.MAV_STATE_ACTIVE if self.flying else d.MAV_STATE_STANDBY
        base = d.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED | d.MAV_MODE_FLAG_GUIDED_ENABLED
        return self.gs_mav.heartbeat_encode(d.MAV_TYPE_FIXED_WING, d.MAV_AUTOPILOT_GENERIC, base, mode, status)

    def _statustext(self, severity: int, text: str) -> None:
        data = text.encode()[:50 * 8]
        chunks = [data[i:i + 50] for i in range(0, len(data), 50)] or [b""]
        ident = (int(time.monotonic() * 1000) % 65535) + 1 if len(chunks) > 1 else 0
        for seq, chunk in enumerate(chunks):
            self._broadcast(self.gs_mav.statustext_encode(severity, chunk, ident, seq))
        if self._events is not None:
            self._events.put(encode_event("statustext", severity=severity, text=text))

    def _periodic(self, now: float) -> None:
        if self._batch and now - self._batch_started_s >= TELEMETRY_BATCH_PERIOD_S:
            self._publish_batch()
        if now >= self._next_hb_s:
            self._next_hb_s = now + self.config.heartbeat_period_s
            hb = self._heartbeat()
            self._broadcast(hb)
            if self.plant is not None and self.plant_link_up:
                self._to_plant(hb)
            self._broadcast(self._sys_status())
        gcs_tmo = self.params["HSV_GCS_TMO"].value
        for station in list(self.stations.values()):
            if not station.lost_reported and now - station.last_heard_s > gcs_tmo:
                station.lost_reported = True
                self._statustext(4, "ground station silent: reference holds")
            if station.intake.pending_bytes and now - station.last_bytes_s > 0.1:
                for msg in station.intake.flush():  # an idle stream with a false start held back
                    self._on_gs_message(station, msg, now)
        if self._gcs_ever_heard and not self.failsafe & FAILSAFE_GCS_LOST:
            heard = [st.last_heard_s for st in self.stations.values() if st.heard and not st.lost_reported]
            if not heard:
                last = self._gcs_last_heard_s
                self.summary.gcs_losses += 1
                self._engage(FAILSAFE_GCS_LOST, "gcs_lost", now, now - last,
                             f"ground station lost ({gcs_tmo:g} s without an authenticated message): "
                             "holding the current reference")
        if now >= self._next_stream_s:
            self._next_stream_s = now + 1.0 / self.params["HSV_GS_RATE"].value
            if self.last is not None and self.stations:
                for msg in self._stream_messages(self.last):
                    self._broadcast(msg)
        for station in list(self.stations.values()):
            if not station.flush():
                self._drop(station)
        if self._log is not None:
            self._log.flush_every(now, 1.0)
        self._next_periodic_s = min(self._next_hb_s, self._next_stream_s)

    def _sys_status(self) -> Any:
        """SYS_STATUS: ``errors_comm`` = frames rejected on the ground-station port, ``errors_count1`` =
        signing rejections, ``errors_count2`` = plant-link frames rejected, ``errors_count3`` = failsafe
        bits (:data:`FAILSAFE_STATE_LOST`, :data:`FAILSAFE_GCS_LOST`, :data:`FAILSAFE_STATE_REJECTED`),
        ``errors_count4`` = plant states rejected (all saturating at 65535)."""
        sensors = 0
        sig = self.gs_guard.counters.rejected if self.gs_guard is not None else 0
        plant_rej = self.plant_intake.counters.rejected if self.plant_intake is not None else 0

        def u16(n: int) -> int:
            return min(int(n), 0xFFFF)

        return self.gs_mav.sys_status_encode(sensors, sensors, sensors, 0, 0, -1, -1, 0,
                                             u16(self.gs_counters.rejected), u16(sig), u16(plant_rej),
                                             u16(self.failsafe), u16(self.summary.states_rejected))

    def link_report(self) -> None:
        """Copy the links' rejection counts into the summary."""
        self.summary.gs_link = {"frames": self.gs_counters.as_dict()}
        if self.gs_guard is not None:
            self.summary.gs_link["signing"] = self.gs_guard.counters.as_dict()
        if self.plant_intake is not None:
            self.summary.plant_link = self.plant_intake.report()

    def _stream_messages(self, s: TelemetrySample) -> list[Any]:
        mav = self.gs_mav
        boot_ms = int((time.monotonic() - self.boot_s) * 1000) & 0xFFFFFFFF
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
                s.phi, s.delta_e_rad, s.switches, s.deadline_misses, self.summary.states_received,
                self.summary.commands_refused, s.mode, s.mode_proposed, s.waiting, int(self.plant_link_up),
            ),
        ]

    # ------------------------------------------------------------------ end

    def _shutdown(self) -> None:
        if self._log is not None:
            self._log.close()
        for station in self.stations.values():
            station.intake.flush()  # a partial frame held back at the end is counted, not pending
        self.link_report()
        self._publish_batch()
        if self._pub is not None:
            if not self._pub.close(TELEMETRY_CLOSE_S):
                self._statustext(3, f"telemetry still queued after {TELEMETRY_CLOSE_S:g} s: not all of it went out")
            self.summary.telemetry_failed_puts = self._pub.failed_puts
        if self._events is not None:  # after the telemetry: the bridge counts the steps it announces
            self._events.put(encode_event("flight_end", steps=self.summary.steps, reason=self.summary.end_reason))
        for station in list(self.stations.values()):
            station.stream.sock.setblocking(True)
            station.stream.sock.settimeout(1.0)
            try:
                station.stream.sock.sendall(bytes(station.out))
            except OSError:
                pass
            self._drop(station)
        if self.plant is not None:
            self.plant.close()
        self.gs_srv.close()
        if self._zenoh is not None:
            self._token.undeclare()
            self._queryable.undeclare()
            self._zenoh.close()
        self.emit({"event": "done", "summary": self.summary.to_json()})


def _receive(stream: MavlinkStream, intake: FrameIntake, max_bytes: int = 65536) -> list[Any]:
    """Read what the socket holds now (up to ``max_bytes``) through the never-raising intake; mark the stream
    closed at EOF."""
    try:
        data = stream.sock.recv(max_bytes)
    except (BlockingIOError, InterruptedError):
        return []
    except OSError:
        stream.closed = True
        return []
    if not data:
        stream.closed = True
        return intake.flush()
    msgs = intake.feed(data)
    stream.messages_received += len(msgs)
    return msgs


def bumpless_reset(controller: Controller, t_s: float, x: list[float], u_last: tuple[float, float] | None) -> None:
    """Reset the controller at ``(t_s, x)`` so that its next command continues ``u_last``.

    After :meth:`SwitchedLPVController.reset` (reference = current (H, V), mode from the partition)
    the actuator filter's output is set to ``u_last - u_eq`` with zero rates, and the integrator
    ``x_e`` so that the filter input ``v = K x_cl`` equals that output (the filter starts in
    equilibrium, eq. 14 with the closed-loop state ``x_cl = [x - x_eq, x_e, x_u]``): the command
    neither jumps nor starts a transient. When ``u_last`` is unknown, or the integrator block of
    the gain is singular, the plain reset is kept (filter and integrator at zero).
    """
    import numpy as np

    from interfaces.artifact import IDX_XE, IDX_XU

    controller.reset(t_s, x)
    impl: Any = controller
    if u_last is None or not hasattr(impl, "_x_u"):
        return
    altitude_ft, velocity_ftps = float(x[0]), float(x[1])
    x_eq, u_eq = impl.equilibrium(velocity_ftps, altitude_ft)
    f = np.array([u_last[0] - u_eq[0], u_last[1] - u_eq[1]])
    x_u = np.array([f[0], 0.0, f[1], 0.0])
    mode = impl.supervisor.mode
    k = impl.law.gain(mode, impl.law.weights(mode, velocity_ftps, altitude_ft))
    v_rest = k[:, :IDX_XE] @ (np.asarray(x, dtype=float) - x_eq) + k[:, IDX_XU:] @ x_u
    try:
        x_e = np.linalg.solve(k[:, IDX_XE:IDX_XU], f - v_rest)
    except np.linalg.LinAlgError:
        x_e = np.zeros(2)
    impl._x_u[:] = x_u
    if np.all(np.isfinite(x_e)):
        impl._x_e[:] = x_e


class FlightLogWriter:
    """The flight log, written as the flight goes (constant memory over a long flight).

    One row per control step, :data:`TELEMETRY_FIELDS` columns, floats in ``repr`` (exact); the
    file is flushed at least every second and closed on any exit of the process loop (including
    SIGTERM and Ctrl-C), so at most the last second is lost on SIGKILL.
    """

    def __init__(self, path: Path) -> None:
        path.parent.mkdir(parents=True, exist_ok=True)
        self._fh = path.open("w", newline="")
        self._w = csv.writer(self._fh)
        self._w.writerow(TELEMETRY_FIELDS)
        self._flushed_s = time.monotonic()
        self.rows = 0

    def write(self, sample: TelemetrySample) -> None:
        """Append one row."""
        self._w.writerow([repr(v) for v in sample])
        self.rows += 1

    def flush_every(self, now_s: float, period_s: float) -> None:
        """Flush when the last flush is ``period_s`` old."""
        if now_s - self._flushed_s >= period_s:
            self._fh.flush()
            self._flushed_s = now_s

    def close(self) -> None:
        """Flush and close."""
        if not self._fh.closed:
            self._fh.close()


def write_flight_log(path: Path, rows: list[TelemetrySample]) -> None:
    """Write a whole flight log at once (same format as :class:`FlightLogWriter`)."""
    log = FlightLogWriter(path)
    try:
        for s in rows:
            log.write(s)
    finally:
        log.close()


def format_event(event: dict[str, Any]) -> str:
    """One JSON line for stdout."""
    return json.dumps(event, sort_keys=True)
