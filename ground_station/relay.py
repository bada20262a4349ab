"""MAVLink -> zenoh relay (``hsv gs relay``): a controller without zenoh on the zenoh topics, as if it had them.

The C flight software has no zenoh library (issue 20). The relay is a ground station of it: it
connects to the controller's ground-station port, asks for ``HSV_TELEMETRY`` at every control step
(MAV_CMD_SET_MESSAGE_INTERVAL, param1 52004, param2 0), and republishes through
:class:`interfaces.fc_zenoh.FlightControllerZenoh`, the Python controller's own publisher:

* every ``HSV_TELEMETRY`` as the :class:`~interfaces.topics.TelemetrySample` it carries (byte for
  byte the controller's record) in the same batches, and the ``mode_switch`` / ``supervisor_wait``
  events derived from consecutive samples by the same code;
* ``statustext`` for every STATUSTEXT, and the ``command``, ``injection`` and ``failsafe`` events
  derived from them and from SYS_STATUS (:mod:`ground_station.relay_events` says what cannot be
  derived and what is done instead);
* the ``fc/config`` queryable, built from the artifact the controller flies exactly as the Python
  controller builds it (``hsv gs relay --artifact``);
* the ``alive/fc`` liveliness token from the acknowledged telemetry request until the link closes;
* at the end of the link, ``flight_end``: with ``fc_summary`` (the controller's ``--summary``
  file) its steps, end reason and summary, else what the relay counted (steps relayed, switches,
  compute-time percentiles, telemetry published and missing, reason ``controller link closed``).

Steps that do not arrive (the controller dropped frames for a full backlog: its
``gs_telemetry_dropped``) are counted as ``missing_steps``. The relay serves one controller link,
then exits.
"""

from __future__ import annotations

import json
import selectors
import signal
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from ground_station.relay_events import EventDeriver, StatusTextAssembler
from interfaces.fc_zenoh import (
    TELEMETRY_CLOSE_S,
    TELEMETRY_QUEUE_BATCHES,
    FlightControllerZenoh,
    PublisherCounters,
    ZenohEndpoints,
)
from interfaces.mavlink import (
    COMPONENT_ID_AUTOPILOT,
    MAV_CMD_SET_MESSAGE_INTERVAL,
    MSG_ID_TELEMETRY,
    SYSTEM_ID_VEHICLE,
    telemetry_sample_of,
)
from interfaces.percentiles import percentiles
from interfaces.topics import DEFAULT_GS_PORT, TelemetrySample


@dataclass(frozen=True)
class RelayConfig:
    """Configuration of the relay.

    Parameters
    ----------
    gs_host, gs_port : str, int
        The controller's ground-station port.
    endpoints : ZenohEndpoints
        The zenoh session to publish on (the bridge's controller endpoint: listen where the Python
        controller would, or connect to the router).
    description : dict
        What ``fc/config`` serves (:func:`flight_controller.controller.controller_description`).
    control_period_s : float
        The controller's period (the interval's unit, the missing-step count).
    interval_us : float
        The requested interval: 0 every step, more: every ``round(interval / period)``-th.
    signing_key : bytes or None
        Sign what the relay sends (a controller with a key refuses unsigned commands).
    connect_timeout_s : float
        How long to retry reaching the controller.
    fc_summary : Path or None
        The controller's summary file (``hsv fc --summary``): read for ``flight_end`` when it appears
        within ``summary_wait_s`` after the link closed.
    summary_wait_s : float
    heartbeat_period_s : float
        The relay's HEARTBEAT period (the controller's ground-station failsafe hears it).
    ack_timeout_s, ack_retries : float, int
        The telemetry request's resends (confirmation + 1).
    """

    gs_host: str = "127.0.0.1"
    gs_port: int = DEFAULT_GS_PORT
    endpoints: ZenohEndpoints = field(default_factory=ZenohEndpoints)
    description: dict[str, Any] = field(default_factory=dict)
    control_period_s: float = 0.01
    interval_us: float = 0.0
    signing_key: bytes | None = field(default=None, repr=False)
    connect_timeout_s: float = 60.0
    fc_summary: Path | None = None
    summary_wait_s: float = 5.0
    heartbeat_period_s: float = 1.0
    ack_timeout_s: float = 1.0
    ack_retries: int = 5


@dataclass
class RelayCounters(PublisherCounters):
    """What the relay counted over one controller link."""

    telemetry_received: int = 0
    missing_steps: int = 0
    statustexts: int = 0
    events: dict[str, int] = field(default_factory=dict)
    first_step: int = -1
    last_step: int = -1
    compute_us: list[float] = field(default_factory=list)


class TelemetryRelay:
    """One controller link relayed to zenoh (module docstring).

    Parameters
    ----------
    config : RelayConfig
    emit : callable
        Receives the process events (``ready``, ``linked``); ``hsv gs relay`` prints them.
    """

    def __init__(self, config: RelayConfig, *, emit: Any) -> None:
        self.config = config
        self.emit = emit
        self.counters = RelayCounters()
        self.zenoh = FlightControllerZenoh(config.endpoints, config.description, self.counters, TELEMETRY_QUEUE_BATCHES)
        self.deriver = EventDeriver()
        self.texts = StatusTextAssembler()
        self.every = self._every(config.interval_us)
        self.stop = False
        self.link: Any = None
        self.acked = False
        self.end_reason = ""

    def _every(self, interval_us: float) -> int:
        period_us = self.config.control_period_s * 1e6
        return 1 if interval_us <= period_us else max(1, round(interval_us / period_us))

    def run(self) -> dict[str, Any]:
        """Relay until the controller's link closes (or SIGINT/SIGTERM); return the counters."""
        from ground_station.client import GroundStationLink

        cfg = self.config
        for sig in (signal.SIGINT, signal.SIGTERM):
            signal.signal(sig, self._on_signal)
        self.zenoh.open(token=False)
        linked_s = time.time()
        try:
            self.link = GroundStationLink(cfg.gs_host, cfg.gs_port, connect_timeout_s=cfg.connect_timeout_s,
                                          signing_key=cfg.signing_key)
            self.emit({"event": "linked", "gs": f"{cfg.gs_host}:{cfg.gs_port}"})
            self._loop()
        finally:
            self.zenoh.withdraw_token()
            if self.link is not None:
                self.link.close()
            if self.acked:  # a bridge that saw the token waits for the end
                self._finish(linked_s)
            self.zenoh.close()
        return self.report()

    def _on_signal(self, *_: Any) -> None:
        self.stop = True
        self.end_reason = self.end_reason or "relay interrupted"

    def _request(self, confirmation: int) -> None:
        mav = self.link.stream.mav
        self.link.stream.send(mav.command_long_encode(SYSTEM_ID_VEHICLE, COMPONENT_ID_AUTOPILOT,
                                                      MAV_CMD_SET_MESSAGE_INTERVAL, confirmation,
                                                      float(MSG_ID_TELEMETRY), float(self.config.interval_us),
                                                      0, 0, 0, 0, 0))

    def _loop(self) -> None:
        cfg = self.config
        stream = self.link.stream
        confirmation = 0
        self._request(confirmation)
        next_request_s = time.monotonic() + cfg.ack_timeout_s
        next_beat_s = time.monotonic() + cfg.heartbeat_period_s
        backlog: list[Any] = []
        while (m := stream.recv_match(None, timeout_s=0.0)) is not None:  # what came with the first HEARTBEAT
            backlog.append(m)
        self._handle(backlog)
        with selectors.DefaultSelector() as sel:
            sel.register(stream.sock, selectors.EVENT_READ)
            while not self.stop and not stream.closed:
                now = time.monotonic()
                wake = next_beat_s
                if not self.acked:
                    wake = min(wake, next_request_s)
                due = self.zenoh.due_at
                if due is not None:
                    wake = min(wake, due)
                if sel.select(max(0.0, wake - now)):
                    self._handle(stream.read_available())
                now = time.monotonic()
                self.zenoh.due(now)
                if now >= next_beat_s:
                    next_beat_s = now + cfg.heartbeat_period_s
                    if not stream.closed:
                        self.link.send_heartbeat()
                if not self.acked and now >= next_request_s:
                    confirmation += 1
                    if confirmation > cfg.ack_retries:
                        raise ConnectionError(f"the controller at {cfg.gs_host}:{cfg.gs_port} did not accept the "
                                              f"HSV_TELEMETRY request ({confirmation} attempts)")
                    self._request(confirmation)
                    next_request_s = now + cfg.ack_timeout_s
        if stream.closed:
            self.end_reason = self.end_reason or "controller link closed"

    def _handle(self, msgs: list[Any]) -> None:
        for msg in msgs:
            msg_id = msg.get_msgId()
            if msg_id == MSG_ID_TELEMETRY:
                self._on_sample(telemetry_sample_of(msg))
                continue
            kind = msg.get_type()
            if kind == "STATUSTEXT":
                whole = self.texts.add(msg.severity, msg.text, getattr(msg, "id", 0))
                if whole is not None:
                    self.counters.statustexts += 1
                    for event, fields in self.deriver.statustext(*whole):
                        self._event(event, fields)
            elif kind == "SYS_STATUS":
                for event, fields in self.deriver.sys_status(msg.errors_count3):
                    self._event(event, fields)
            elif kind == "COMMAND_ACK" and msg.command == MAV_CMD_SET_MESSAGE_INTERVAL and not self.acked:
                if msg.result != 0:
                    raise ConnectionError(f"the controller refused the HSV_TELEMETRY request (MAV_RESULT {msg.result})")
                self.acked = True
                self.zenoh.declare_token()
                self.emit({"event": "ready", "every_steps": self.every, "zenoh": self.zenoh.active})

    def _on_sample(self, sample: TelemetrySample) -> None:
        c = self.counters
        if c.last_step >= 0 and sample.step > c.last_step + self.every:
            c.missing_steps += (sample.step - c.last_step) // self.every - 1
        if c.first_step < 0:
            c.first_step = sample.step
        c.last_step = sample.step
        c.telemetry_received += 1
        c.compute_us.append(sample.compute_us)
        self.deriver.sample(sample.commanded_altitude_ft, sample.commanded_velocity_ftps)
        self.zenoh.add(sample)

    def _event(self, kind: str, fields: dict[str, Any]) -> None:
        self.counters.events[kind] = self.counters.events.get(kind, 0) + 1
        self.zenoh.event(kind, **fields)

    def _finish(self, linked_s: float) -> None:
        """Publish what is queued, then ``flight_end`` (module docstring)."""
        self.zenoh.drain(TELEMETRY_CLOSE_S)
        c = self.counters
        last: TelemetrySample | None = self.zenoh.last
        summary: dict[str, Any] = {
            "steps": c.telemetry_received, "switches": last.switches if last is not None else 0,
            "compute_us": percentiles(c.compute_us), "telemetry_published": c.telemetry_published,
            "telemetry_dropped": c.telemetry_dropped + c.missing_steps, "source": "relay",
            "relay": self.report(),
        }
        steps, reason = c.telemetry_received, self.end_reason or "controller link closed"
        fc = self._controller_summary(linked_s)
        if fc is not None:
            summary = {**fc, "relay": self.report()}
            steps, reason = int(fc.get("steps", steps)), str(fc.get("end_reason", reason))
        self.zenoh.end(steps, reason, summary)

    def _controller_summary(self, linked_s: float) -> dict[str, Any] | None:
        path = self.config.fc_summary
        if path is None:
            return None
        deadline = time.monotonic() + self.config.summary_wait_s
        while time.monotonic() < deadline and not self.stop:
            try:
                if path.stat().st_mtime >= linked_s - 1.0:
                    return dict(json.loads(path.read_text()))
            except (OSError, ValueError):
                pass
            time.sleep(0.05)  # poll period for the file the controller writes as it exits
        return None

    def report(self) -> dict[str, Any]:
        """The relay's counters (``done``)."""
        c = self.counters
        return {"telemetry_received": c.telemetry_received, "telemetry_published": c.telemetry_published,
                "telemetry_dropped": c.telemetry_dropped, "missing_steps": c.missing_steps,
                "first_step": c.first_step, "last_step": c.last_step, "every_steps": self.every,
                "statustexts": c.statustexts, "events": dict(c.events), "end_reason": self.end_reason}
