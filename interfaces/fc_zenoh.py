"""What a flight controller publishes on zenoh, and how: one implementation for the Python controller and the relay.

The Python controller (:class:`flight_controller.telemetry.ZenohTelemetry`) and the ground-station
relay of a controller without zenoh (:class:`ground_station.relay.TelemetryRelay`, the C flight
software's path to the topics) publish through :class:`FlightControllerZenoh`, so a bridge cannot
tell them apart: the same keys (:mod:`interfaces.topics`), the same packed
:class:`~interfaces.topics.TelemetrySample` records in batches of up to
:data:`~interfaces.topics.TELEMETRY_BATCH_MAX` within
:data:`~interfaces.topics.TELEMETRY_BATCH_PERIOD_S`, reliable with congestion control BLOCK, put
from a thread of their own (:class:`TelemetryPublisher`), the same events derived from consecutive
samples (``mode_switch``, ``supervisor_wait``), the ``fc/config`` queryable and the ``alive/fc``
liveliness token. zenoh is imported when a session opens (the contract itself needs no zenoh).
"""

from __future__ import annotations

import json
import queue
import threading
import time
from dataclasses import dataclass
from typing import Any, Final, Literal

from interfaces.topics import (
    DEFAULT_VEHICLE,
    TELEMETRY_BATCH_MAX,
    TELEMETRY_BATCH_PERIOD_S,
    TelemetrySample,
    config_key,
    encode_event,
    event_key,
    liveliness_key,
    telemetry_key,
    zenoh_config_entries,
)
from interfaces.zenoh_auth import ZenohCredentials, open_session

TELEMETRY_QUEUE_BATCHES: Final[int] = 2500
"""Telemetry batches the publishing thread may have queued (50 s of 1 kHz telemetry at 20 per batch):
the ``max_pending`` of the controller's and the relay's :class:`FlightControllerZenoh`."""
TELEMETRY_CLOSE_S: Final[float] = 10.0
"""At the end of a flight, how long the queued telemetry may take to go out (:meth:`FlightControllerZenoh.drain`)."""


@dataclass
class PublisherCounters:
    """Where :class:`FlightControllerZenoh` counts (the relay's and the controller's summary extend it)."""

    telemetry_published: int = 0
    telemetry_puts: int = 0
    telemetry_dropped: int = 0
    telemetry_failed_puts: int = 0


@dataclass(frozen=True)
class ZenohEndpoints:
    """A zenoh session of the service: explicit endpoints, multicast scouting off, credentials.

    Parameters
    ----------
    mode : str
        ``"peer"`` or ``"client"``; ``""`` opens nothing.
    listen, connect : tuple of str
        Endpoints (``tcp/127.0.0.1:7447``; ``tls/HOST:7447`` with credentials).
    vehicle : str
        Vehicle name in the keys.
    lease_ms : int
        The lease: a hung process's liveliness token disappears for the others within it.
    credentials : ZenohCredentials, "env" or None
        ``"env"`` (the default) reads and checks the ``HSV_ZENOH_*`` files when the endpoints are built
        (:mod:`interfaces.zenoh_auth`), so that a bad file stops the process before it starts anything;
        None: no credentials.
    """

    mode: str = "peer"
    listen: tuple[str, ...] = ()
    connect: tuple[str, ...] = ()
    vehicle: str = DEFAULT_VEHICLE
    lease_ms: int = 10000
    credentials: ZenohCredentials | Literal["env"] | None = "env"

    def __post_init__(self) -> None:
        if self.credentials == "env":
            object.__setattr__(self, "credentials", ZenohCredentials.from_env() if self.mode else None)
        if self.mode:
            self.config_entries()  # the endpoints checked against the credentials now, not at open

    def config_entries(self) -> dict[str, str]:
        """The session's config entries (:func:`interfaces.topics.zenoh_config_entries`) and its lease."""
        entries = zenoh_config_entries(mode=self.mode, listen=self.listen, connect=self.connect,
                                       credentials=self.credentials)
        # the lease bounds how long the others take to see this process gone when it hangs
        # (a killed one closes its TCP links and is seen at once)
        entries["transport/link/tx/lease"] = str(int(self.lease_ms))
        return entries

    def open(self) -> Any:
        """A new session (zenoh imported here); :class:`~interfaces.zenoh_auth.ZenohConnectError` when it fails."""
        return open_session(self.config_entries())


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


class FlightControllerZenoh:
    """A flight controller's zenoh side: telemetry batches, events, the configuration queryable, liveliness.

    Every method is a no-op before :meth:`open` and when ``endpoints.mode`` is ``""`` (``active`` False).

    Parameters
    ----------
    endpoints : ZenohEndpoints
    description : dict
        JSON served on ``hsv/<vehicle>/fc/config``.
    counters : PublisherCounters
        Receives the telemetry counters.
    max_pending : int
        Batches the publishing thread may have queued (:class:`TelemetryPublisher`).
    """

    def __init__(self, endpoints: ZenohEndpoints, description: dict[str, Any], counters: PublisherCounters,
                 max_pending: int) -> None:
        self.endpoints = endpoints
        self.description = description
        self.counters = counters
        self.max_pending = max_pending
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

    @property
    def last(self) -> TelemetrySample | None:
        """The last sample queued."""
        return self._last

    def open(self, *, token: bool = True) -> None:
        """Open the session and declare the publishers, the queryable and (``token``) the liveliness token."""
        if not self.endpoints.mode:
            return
        import zenoh

        vehicle = self.endpoints.vehicle
        self._session = self.endpoints.open()
        block = zenoh.CongestionControl.BLOCK
        self._pub = TelemetryPublisher(
            self._session.declare_publisher(telemetry_key(vehicle), congestion_control=block,
                                            reliability=zenoh.Reliability.RELIABLE),
            self.max_pending,
        )
        self._events = self._session.declare_publisher(event_key(vehicle), congestion_control=block)
        description = json.dumps(self.description, sort_keys=True).encode()
        self._queryable = self._session.declare_queryable(
            config_key(vehicle), lambda query: query.reply(config_key(vehicle), description)
        )
        if token:
            self.declare_token()

    def declare_token(self) -> None:
        """Declare ``hsv/<vehicle>/alive/fc`` (once; a no-op without a session)."""
        if self._session is not None and self._token is None:
            self._token = self._session.liveliness().declare_token(liveliness_key("fc", self.endpoints.vehicle))

    def withdraw_token(self) -> None:
        """Undeclare the liveliness token (a no-op when none is declared)."""
        if self._token is not None:
            self._token.undeclare()
            self._token = None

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

    @property
    def due_at(self) -> float | None:
        """When the open batch is due (monotonic s), None without one."""
        return self._batch_started_s + TELEMETRY_BATCH_PERIOD_S if self._batch else None

    def publish_batch(self) -> None:
        """Put the pending records as one payload (:func:`interfaces.topics.unpack_batch`)."""
        if self._batch and self._pub is not None:
            if self._pub.put(b"".join(self._batch)):
                self.counters.telemetry_published += len(self._batch)
                self.counters.telemetry_puts += 1
            else:
                self.counters.telemetry_dropped += len(self._batch)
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

    def drain(self, timeout_s: float) -> bool:
        """Send what is queued; False when it did not go out within ``timeout_s`` (the thread is stopped)."""
        self.publish_batch()
        if self._pub is None:
            return True
        done = self._pub.close(timeout_s)
        self.counters.telemetry_failed_puts = self._pub.failed_puts
        return done

    def end(self, steps: int, reason: str, summary: dict[str, Any]) -> None:
        """The ``flight_end`` event (after the telemetry: the bridge counts the steps it announces)."""
        self.event("flight_end", steps=steps, reason=reason, summary=summary)

    def close(self) -> None:
        """Withdraw the liveliness token and the queryable, close the session."""
        if self._session is not None:
            self.withdraw_token()
            self._queryable.undeclare()
            self._session.close()
            self._session = None
