"""The controller's telemetry: zenoh (samples in batches, events, configuration, liveliness) and the flight log.

Off the control loop's critical path: the loop hands each step's
:class:`~interfaces.topics.TelemetrySample` to :meth:`ZenohTelemetry.add` (a list append); batches
of up to :data:`~interfaces.topics.TELEMETRY_BATCH_MAX` records or
:data:`~interfaces.topics.TELEMETRY_BATCH_PERIOD_S` go to a publishing thread
(:class:`TelemetryPublisher`). The flight log (:class:`FlightLogWriter`) has one row per control
step.
"""

from __future__ import annotations

import csv
import json
import queue
import threading
import time
from pathlib import Path
from typing import Any

from flight_controller.fc_config import (
    TELEMETRY_CLOSE_S,
    TELEMETRY_QUEUE_BATCHES,
    FlightControllerConfig,
    FlightControllerSummary,
)
from interfaces.topics import (
    FLAG_INTEGRATOR_FROZEN,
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


def telemetry_sample(msg: Any, x: list[float], out: Any, phi: float, de: float, compute_us: float, sat: int,
                     dwell_required_s: float, injection: int = 0, *, cycle_us: float = 0.0) -> TelemetrySample:
    """The record of one control step: the plant's state message ``msg`` (its state ``x``), the
    controller's output ``out`` and the command (phi, de) sent; ``sat`` the saturation flags;
    ``injection`` the kinds of :mod:`interfaces.injection` acting at this step; ``cycle_us`` the wall
    time since the previous state arrived. The dwell gate's T-portion and ``switch_allowed`` come from
    ``out`` (:class:`flight_controller.controller.ControlOutput`), the ``truth_*`` disturbances from
    ``msg`` (recorded only)."""
    w = out.weights
    return TelemetrySample(
        msg.t_s, msg.step, x[0], x[1], x[2], x[3], x[4], x[5], x[6], x[7], x[8], phi, de,
        out.reference_altitude_ft, out.reference_velocity_ftps,
        out.commanded_altitude_ft, out.commanded_velocity_ftps,
        float(out.lyapunov), float(out.dwell_elapsed_s), float(dwell_required_s),
        float(w[0]), float(w[1]), float(w[2]), float(w[3]), float(w[4]), float(w[5]), compute_us,
        out.mode + 1, out.mode_proposed + 1, int(out.waiting),
        sat | (FLAG_INTEGRATOR_FROZEN if getattr(out, "integrator_frozen", False) else 0),
        out.switches, msg.deadline_misses, injection, cycle_us,
        float(out.t_portion_elapsed_s), out.t_portion_switches, int(out.switch_allowed),
        msg.truth_w1_ftps, msg.truth_w2_ftps2, msg.truth_gust_u_ftps, msg.truth_gust_alpha_rad,
    )


class ZenohTelemetry:
    """The controller's zenoh session: telemetry batches, events, the configuration queryable, liveliness.

    ``config.zenoh_mode == ""`` opens nothing: every method is then a no-op (``active`` False).

    Parameters
    ----------
    config : FlightControllerConfig
    summary : FlightControllerSummary
        Receives the telemetry counters.
    """

    def __init__(self, config: FlightControllerConfig, summary: FlightControllerSummary) -> None:
        self.config = config
        self.summary = summary
        self._session: Any = None
        self._pub: TelemetryPublisher | None = None
        self._events: Any = None
        self._token: Any = None
        self._queryable: Any = None
        self._batch: list[bytes] = []
        self._batch_started_s = 0.0
        self._last: TelemetrySample | None = None

    @property
    def active(self) -> bool:
        """Whether a session is open."""
        return self._session is not None

    def open(self) -> None:
        """Open the session (explicit endpoints, multicast scouting off) and declare everything."""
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
        self._session = zenoh.open(zconf)
        block = zenoh.CongestionControl.BLOCK
        self._pub = TelemetryPublisher(
            self._session.declare_publisher(telemetry_key(cfg.vehicle), congestion_control=block,
                                            reliability=zenoh.Reliability.RELIABLE),
            TELEMETRY_QUEUE_BATCHES,
        )
        self._events = self._session.declare_publisher(event_key(cfg.vehicle), congestion_control=block)
        self._token = self._session.liveliness().declare_token(liveliness_key("fc", cfg.vehicle))
        description = json.dumps(cfg.description, sort_keys=True).encode()
        self._queryable = self._session.declare_queryable(
            config_key(cfg.vehicle), lambda query: query.reply(config_key(cfg.vehicle), description)
        )

    def add(self, sample: TelemetrySample) -> None:
        """Queue one step's record (a full batch goes out at once) and publish the switching events of the step."""
        if self._pub is None:
            return
        self._switching_events(sample)
        if not self._batch:
            self._batch_started_s = time.monotonic()
        self._batch.append(sample.pack())
        if len(self._batch) >= TELEMETRY_BATCH_MAX:
            self.publish_batch()

    def due(self, now: float) -> None:
        """Publish a batch that has waited :data:`TELEMETRY_BATCH_PERIOD_S`."""
        if self._batch and now - self._batch_started_s >= TELEMETRY_BATCH_PERIOD_S:
            self.publish_batch()

    def publish_batch(self) -> None:
        """Put the pending records as one payload (:func:`interfaces.topics.unpack_batch`)."""
        if self._batch and self._pub is not None:
            if self._pub.put(b"".join(self._batch)):
                self.summary.telemetry_published += len(self._batch)
                self.summary.telemetry_puts += 1
            else:
                self.summary.telemetry_dropped += len(self._batch)
            self._batch.clear()

    def _switching_events(self, sample: TelemetrySample) -> None:
        """``mode_switch`` when the active mode changed at this step, ``supervisor_wait`` when the
        supervisor began or stopped holding a mode the partitions no longer propose."""
        prev, self._last = self._last, sample
        if prev is None:
            return
        if sample.mode != prev.mode:
            self.event("mode_switch", from_mode=prev.mode, to_mode=sample.mode, switches=sample.switches,
                       dwell_s=prev.dwell_elapsed_s + (sample.t_s - prev.t_s), tau_s=prev.dwell_required_s,
                       t_portion_switches=sample.t_portion_switches)
        if sample.waiting != prev.waiting:
            self.event("supervisor_wait", waiting=bool(sample.waiting), mode=sample.mode,
                       proposed=sample.mode_proposed, dwell_s=sample.dwell_elapsed_s, tau_s=sample.dwell_required_s,
                       t_portion_switches=sample.t_portion_switches, t_portion_elapsed_s=sample.t_portion_elapsed_s)

    def event(self, kind: str, **fields: Any) -> None:
        """Publish one JSON event (:func:`interfaces.topics.encode_event`); ``step`` and ``t_s``
        default to the last control step queued (the step after which the event happened)."""
        if self._events is not None:
            if self._last is not None:
                fields.setdefault("step", self._last.step)
                fields.setdefault("t_s", self._last.t_s)
            self._events.put(encode_event(kind, **fields))

    def finish(self, warn: Any) -> None:
        """Send what is queued (``warn(text)`` when it does not go out in time), then announce the end."""
        self.publish_batch()
        if self._pub is not None:
            if not self._pub.close(TELEMETRY_CLOSE_S):
                warn(f"telemetry still queued after {TELEMETRY_CLOSE_S:g} s: not all of it went out")
            self.summary.telemetry_failed_puts = self._pub.failed_puts
        # after the telemetry: the bridge counts the steps it announces
        self.event("flight_end", steps=self.summary.steps, reason=self.summary.end_reason,
                   summary=self.summary.to_json())

    def close(self) -> None:
        """Withdraw the liveliness token and the queryable, close the session."""
        if self._session is not None:
            self._token.undeclare()
            self._queryable.undeclare()
            self._session.close()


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
