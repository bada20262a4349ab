"""The controller's telemetry: zenoh (samples in batches, events, configuration, liveliness) and the flight log.

Off the control loop's critical path: the loop hands each step's
:class:`~interfaces.topics.TelemetrySample` to :meth:`ZenohTelemetry.add` (a list append); batches
of up to :data:`~interfaces.topics.TELEMETRY_BATCH_MAX` records or
:data:`~interfaces.topics.TELEMETRY_BATCH_PERIOD_S` go to a publishing thread
(:class:`interfaces.fc_zenoh.TelemetryPublisher`; the publishing itself is
:class:`interfaces.fc_zenoh.FlightControllerZenoh`, shared with the relay of the C controller).
The flight log (:class:`FlightLogWriter`) has one row per control step.
"""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

from flight_controller.fc_config import (
    TELEMETRY_CLOSE_S,
    TELEMETRY_QUEUE_BATCHES,
    FlightControllerConfig,
    FlightControllerSummary,
)
from interfaces.csv_log import CsvLog
from interfaces.fc_zenoh import FlightControllerZenoh, TelemetryPublisher, ZenohEndpoints
from interfaces.topics import FLAG_INTEGRATOR_FROZEN, TELEMETRY_FIELDS, TelemetrySample

__all__ = ["FlightLogWriter", "TelemetryPublisher", "ZenohTelemetry", "format_event", "telemetry_sample",
           "write_flight_log"]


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


class ZenohTelemetry(FlightControllerZenoh):
    """The controller's zenoh session: telemetry batches, events, the configuration queryable, liveliness
    (:class:`interfaces.fc_zenoh.FlightControllerZenoh`, which the relay of a controller without zenoh
    publishes through too).

    ``config.zenoh_mode == ""`` opens nothing: every method is then a no-op (``active`` False).

    Parameters
    ----------
    config : FlightControllerConfig
    summary : FlightControllerSummary
        Receives the telemetry counters.
    """

    def __init__(self, config: FlightControllerConfig, summary: FlightControllerSummary) -> None:
        endpoints = ZenohEndpoints(mode=config.zenoh_mode, listen=config.zenoh_listen, connect=config.zenoh_connect,
                                   vehicle=config.vehicle, lease_ms=config.zenoh_lease_ms)
        super().__init__(endpoints, config.description, summary, TELEMETRY_QUEUE_BATCHES)
        self.config = config
        self.summary = summary

    def finish(self, warn: Any) -> None:
        """Send what is queued (``warn(text)`` when it does not go out in time), then announce the end."""
        if not self.drain(TELEMETRY_CLOSE_S):
            warn(f"telemetry still queued after {TELEMETRY_CLOSE_S:g} s: not all of it went out")
        self.end(self.summary.steps, self.summary.end_reason, self.summary.to_json())


class FlightLogWriter(CsvLog):
    """The flight log: one row per control step, :data:`TELEMETRY_FIELDS` columns, floats in ``repr`` (exact)."""

    def __init__(self, path: Path) -> None:
        super().__init__(path, TELEMETRY_FIELDS)

    def write(self, sample: TelemetrySample) -> None:
        """Append one row."""
        self.write_row([repr(v) for v in sample])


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
