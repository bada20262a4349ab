"""zenoh -> rerun bridge (``hsv gs bridge``): live telemetry in the rerun viewer and a ``.rrd`` file.

Subscribes to ``hsv/<vehicle>/fc/telemetry`` (one :class:`interfaces.topics.TelemetrySample` per
control step, several per payload) and ``hsv/<vehicle>/fc/event``, and logs them in batches with
``rr.send_columns`` (one call per entity per flush, ``flush_period_s`` apart; the series of an
entity are the instances of one batch), which keeps up at 1 kHz where one ``rr.log`` per scalar
would not (SERVICE.md: 35-47 us per ``rr.log``, 5-7 ms per 10,000 scalars with ``send_columns``).
Time lines: ``sim_time`` (simulated seconds, the layout's default) and ``step`` (control step index).

What is logged and how it is laid out is :mod:`ground_station.layout` (docs/operator.md), the
logging itself :class:`ground_station.recorder.FlightRecorder`; the plotted columns, the downrange
integration and the summary's numbers are :mod:`ground_station.derive`, the event log's lines
:mod:`ground_station.events`.

Viewer: ``web`` (default) starts a viewer process serving the web viewer and its gRPC server on
``bind_ip`` (127.0.0.1 unless asked; :mod:`ground_station.viewer`) and prints the URL; ``spawn``
starts a native viewer the same way; ``connect`` streams to a remote viewer
(``rerun+http://host:9876/proxy``); ``none`` only records. The recording is always written to
``rrd_path`` as well, with the default blueprint; it is opened once the controller is up (the
layout takes the control period and the limits from the controller's configuration).

The flight's part ends when the controller's ``flight_end`` event has come and every step it
announces has been logged (or on SIGINT/SIGTERM), after a final flush and the summary document;
the file is then compacted (``rerun rrd optimize``: the live stream's small chunks merged, so that it
opens fast). A viewer of ours keeps serving ``viewer_linger_s`` longer (a page still loading
receives the end of the flight), until SIGINT/SIGTERM or until a native viewer's window is closed.
"""

from __future__ import annotations

import json
import signal
import threading
import time
from collections import deque
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from ground_station.derive import FlightContext
from ground_station.layout import COUNT_ENTITY, SERIES, blueprint
from ground_station.recorder import FlightRecorder
from ground_station.viewer import RerunViewer, check_port_free, compact_recording, grpc_url
from interfaces.topics import (
    DEFAULT_VEHICLE,
    DEFAULT_VIEWER_GRPC_PORT,
    DEFAULT_VIEWER_WEB_PORT,
    LOCAL_ZENOH_ENDPOINT,
    config_key,
    event_key,
    liveliness_key,
    telemetry_key,
    zenoh_config_entries,
)
from interfaces.zenoh_auth import open_session

__all__ = ["COUNT_ENTITY", "SERIES", "BridgeConfig", "RerunBridge"]


@dataclass(frozen=True)
class BridgeConfig:
    """Configuration of the rerun bridge.

    Parameters
    ----------
    rrd_path : Path
        Recording written in every viewer mode.
    viewer : {"web", "spawn", "connect", "none"}
        Where the live stream goes besides the file.
    connect_url : str
        gRPC URL of a remote viewer (``viewer="connect"``).
    grpc_port, web_port : int
        Ports of the viewer's gRPC server (``viewer="web"`` and ``"spawn"``) and of the web viewer.
    bind_ip : str
        Address the viewer's servers bind (loopback unless the viewer is opened to a network on purpose).
    vehicle, zenoh_mode, zenoh_listen, zenoh_connect
        zenoh session (explicit endpoints, multicast scouting off).
    flush_period_s : float or None
        Batching period of ``send_columns``; None (the default) picks :func:`auto_flush_period_s` of
        the controller's control period (0.5 s, 2 s at 200 Hz and above). Each flush makes one chunk per
        entity of :data:`~ground_station.layout.SERIES` (17) and, when the flush has them, of the
        trajectory and of the events and their marks; the ``.rrd`` footer keeps a manifest entry
        per chunk in memory until the file is closed (about 650 bytes each, measured with
        rerun-sdk 0.41): one chunk per series (31) at 0.1 s grew the bridge by a third over a
        10-minute 1 kHz soak, at 0.5 s by 8.5 %; with the operator's layout (more entities) 0.5 s grew
        it by 14.8 % and 2 s by 0.8 % over 100 s of 1 kHz. The period is also the live view's delay.
    fc_wait_s : float
        How long to wait for the controller's liveliness token before giving up.
    end_grace_s : float
        After ``flight_end``, how long to wait for announced steps still in flight, counted from the
        latest row that arrived (a loaded machine delivers the last batches late, but it delivers them).
    viewer_linger_s : float
        After the flight, how long a viewer of ours keeps serving (``inf``: until SIGINT/SIGTERM).
    compact : bool
        Compact the finished recording (:func:`ground_station.viewer.compact_recording`).
    """

    rrd_path: Path
    viewer: str = "web"
    connect_url: str = f"rerun+http://127.0.0.1:{DEFAULT_VIEWER_GRPC_PORT}/proxy"
    grpc_port: int = DEFAULT_VIEWER_GRPC_PORT
    web_port: int = DEFAULT_VIEWER_WEB_PORT
    bind_ip: str = "127.0.0.1"
    vehicle: str = DEFAULT_VEHICLE
    zenoh_mode: str = "peer"
    zenoh_listen: tuple[str, ...] = ()
    zenoh_connect: tuple[str, ...] = (LOCAL_ZENOH_ENDPOINT,)
    flush_period_s: float | None = None
    fc_wait_s: float = 60.0
    end_grace_s: float = 5.0
    viewer_linger_s: float = 0.0
    compact: bool = True


def auto_flush_period_s(control_period_s: float | None) -> float:
    """The default batching period: 0.5 s, or 2 s when the controller runs at 200 Hz or faster (the
    footer's per-chunk memory, :class:`BridgeConfig`)."""
    return 2.0 if control_period_s is not None and control_period_s <= 0.005 else 0.5


class RerunBridge:
    """Batching zenoh subscriber that logs telemetry and events to rerun (see the module docstring)."""

    def __init__(self, config: BridgeConfig, *, emit: Callable[[dict[str, Any]], None]) -> None:
        self.config = config
        self.emit = emit
        self.queue: deque[bytes] = deque()
        self.events: deque[dict[str, Any]] = deque()
        self.flight_end: dict[str, Any] | None = None
        self.recorder: FlightRecorder | None = None
        self.stop = threading.Event()
        self.stop_signal = ""
        """The signal that stopped the bridge (SIGINT, SIGTERM), empty when none did."""
        self.wake = threading.Event()
        self.viewer: RerunViewer | None = None

    def _on_telemetry(self, sample: Any) -> None:
        self.queue.append(sample.payload.to_bytes())

    def _on_event(self, sample: Any) -> None:
        try:
            event = json.loads(sample.payload.to_bytes())
        except ValueError:
            return
        if not isinstance(event, dict):
            return
        self.events.append(event)
        if event.get("kind") == "flight_end":
            self.flight_end = event
            self.wake.set()

    def _start_viewer(self) -> RerunViewer | None:
        """The viewer process of ``web`` and ``spawn``, listening (see :class:`RerunViewer`)."""
        cfg = self.config
        if cfg.viewer not in ("web", "spawn", "connect", "none"):
            raise ValueError(f"viewer must be web, spawn, connect or none, not {cfg.viewer!r}")
        if cfg.viewer not in ("web", "spawn"):
            return None
        check_port_free(cfg.bind_ip, cfg.grpc_port, "--grpc-port")
        log = cfg.rrd_path.with_suffix(".viewer.log")
        if cfg.viewer == "web":
            check_port_free(cfg.bind_ip, cfg.web_port, "--web-port")
            viewer = RerunViewer.web(bind=cfg.bind_ip, grpc_port=cfg.grpc_port, web_port=cfg.web_port, log=log)
        else:
            viewer = RerunViewer.native(bind=cfg.bind_ip, grpc_port=cfg.grpc_port, log=log)
        try:
            viewer.wait_ready()
        except RuntimeError:
            viewer.stop()
            raise
        return viewer

    def _init_rerun(self, ctx: FlightContext) -> None:
        import rerun as rr

        cfg = self.config
        rr.init("hsv_slpv", spawn=False)
        sinks: list[Any] = [rr.FileSink(str(cfg.rrd_path))]
        if self.viewer is not None:
            sinks.append(rr.GrpcSink(grpc_url(cfg.bind_ip, cfg.grpc_port)))
        elif cfg.viewer == "connect":
            sinks.append(rr.GrpcSink(cfg.connect_url))
        rr.set_sinks(*sinks, default_blueprint=blueprint(control_period_s=ctx.control_period_s))

    @property
    def rows(self) -> int:
        """Control steps logged."""
        return self.recorder.rows if self.recorder is not None else 0

    def flush(self) -> int:
        """Log every queued sample and event (:meth:`FlightRecorder.log`); return the rows logged."""
        if self.recorder is None:
            return 0
        raw: list[bytes] = []
        while self.queue:
            raw.append(self.queue.popleft())
        return self.recorder.log(raw, self.events)

    def run(self) -> dict[str, Any]:
        """Subscribe, log until the flight ends (or a signal), flush, and return counters.

        SIGINT and SIGTERM end the recording at once, as the end of the flight would: the last flush, the
        summary document (:meth:`FlightRecorder.finish`, its reason the signal's when the flight's end had not
        come) and the compaction; ``interrupted`` in the counters says the flight's end did not come.
        """

        cfg = self.config
        cfg.rrd_path.parent.mkdir(parents=True, exist_ok=True)

        def on_signal(signum: int, frame: object) -> None:
            self.stop_signal = self.stop_signal or signal.Signals(signum).name
            self.stop.set()
            self.wake.set()

        for sig in (signal.SIGINT, signal.SIGTERM):
            signal.signal(sig, on_signal)
        # the HSV_ZENOH_* credentials checked before anything starts (a bad file: one line, exit 2)
        entries = zenoh_config_entries(mode=cfg.zenoh_mode, listen=cfg.zenoh_listen, connect=cfg.zenoh_connect)
        self.viewer = self._start_viewer()  # before zenoh's threads (RerunViewer forks with a preexec_fn)
        session: Any = open_session(entries)  # zenoh's Python objects are untyped
        try:
            sub = session.declare_subscriber(telemetry_key(cfg.vehicle), self._on_telemetry)
            ev = session.declare_subscriber(event_key(cfg.vehicle), self._on_event)
            token = session.liveliness().declare_token(liveliness_key("bridge", cfg.vehicle))
            if not self._wait_for_fc(session) and not self.stop.is_set():
                fc_key = liveliness_key("fc", cfg.vehicle)
                raise TimeoutError(f"no flight controller ({fc_key}) within {cfg.fc_wait_s} s")
            if not self.stop.is_set():
                self._record(session)
            sub.undeclare()
            ev.undeclare()
            token.undeclare()
        finally:
            session.close()
        expected = int(self.flight_end["steps"]) if self.flight_end else None
        rec = self.recorder
        compaction = compact_recording(cfg.rrd_path) if cfg.compact and cfg.rrd_path.is_file() else None
        return {"rows": self.rows, "expected_rows": expected, "last_step": rec.last_step if rec else -1,
                "bad_payloads": rec.bad_payloads if rec else 0, "rrd": str(cfg.rrd_path), "compaction": compaction,
                "interrupted": self.flight_end is None, "signal": self.stop_signal or None}

    def _record(self, session: Any) -> None:
        """Open the recording, log until the flight's end (every step it announces logged, or its grace over) or a
        signal, then the last flush and the summary document; the recording is closed on any exit."""
        import rerun as rr

        cfg = self.config
        ctx = FlightContext.from_config(self._query_config(session))
        self._init_rerun(ctx)
        try:
            self.recorder = FlightRecorder(ctx)
            self.recorder.log_static()
            self.emit({"event": "ready", "viewer_url": self.viewer.url if self.viewer is not None else None,
                       "rrd": str(cfg.rrd_path)})
            end_deadline: float | None = None
            rows_at_deadline = -1
            flush_period_s = cfg.flush_period_s or auto_flush_period_s(ctx.control_period_s)
            while not self.stop.is_set():
                self.wake.wait(flush_period_s)
                self.wake.clear()
                self.flush()
                if self.flight_end is not None:
                    if self.rows >= int(self.flight_end.get("steps", 0)):
                        break
                    if self.rows > rows_at_deadline:  # still arriving: the grace counts from the latest row
                        rows_at_deadline, end_deadline = self.rows, time.monotonic() + cfg.end_grace_s
                    if end_deadline is not None and time.monotonic() > end_deadline:
                        break
            self.flush()
            self.recorder.finish(self.flight_end, self.stop_signal)
        finally:
            rr.disconnect()

    def serve_after_flight(self) -> None:
        """Keep a viewer of ours serving for ``viewer_linger_s`` (``inf``: until SIGINT/SIGTERM), or until its
        native window is closed."""
        if self.viewer is None:
            return
        deadline = time.monotonic() + self.config.viewer_linger_s
        while not self.stop.is_set() and self.viewer.alive():
            remaining = deadline - time.monotonic()
            if remaining <= 0:
                return
            self.stop.wait(min(remaining, 0.5))  # also polls the native viewer's exit

    def close(self) -> None:
        """Stop the viewer of ours, if any."""
        if self.viewer is not None:
            self.viewer.stop()

    def _wait_for_fc(self, session: Any) -> bool:
        key = liveliness_key("fc", self.config.vehicle)
        deadline = time.monotonic() + self.config.fc_wait_s
        while time.monotonic() < deadline and not self.stop.is_set():
            replies = list(session.liveliness().get(key, timeout=1.0))
            if any(r.ok is not None for r in replies):
                return True
            time.sleep(0.05)  # poll period while the controller is not up yet
        return False

    def _query_config(self, session: Any) -> dict[str, Any]:
        for reply in session.get(config_key(self.config.vehicle), timeout=2.0):
            if reply.ok is not None:
                try:
                    return dict(json.loads(reply.ok.payload.to_bytes()))
                except ValueError:
                    return {}
        return {}
