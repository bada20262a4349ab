"""What the controller keeps of each answered control step: the summary's counters, the flight log, the telemetry.

The process loop answers the plant first and then hands the step to :class:`StepRecord`, which
counts it, builds its :class:`interfaces.topics.TelemetrySample`, appends it to the flight log
(:class:`flight_controller.telemetry.FlightLogWriter`, when configured) and queues it for zenoh
(:class:`flight_controller.telemetry.ZenohTelemetry`) and for the ground stations that asked for it.
A held step (the last safe command repeated by a failsafe) repeats the last row with the new time,
command and counters.
"""

from __future__ import annotations

from collections.abc import Callable
from typing import Any

from flight_controller.fc_config import FlightControllerConfig, FlightControllerSummary
from flight_controller.telemetry import FlightLogWriter, ZenohTelemetry, telemetry_sample
from interfaces.topics import TelemetrySample


class StepRecord:
    """The record of one flight's steps (module docstring).

    Parameters
    ----------
    config : FlightControllerConfig
        ``log_path`` (the flight log) and the dwell-time bounds per mode.
    summary : FlightControllerSummary
        Receives the step counters and compute times.
    telemetry : ZenohTelemetry
        Receives every sample.
    stations : callable, optional
        Receives every sample too (the ground stations' ``HSV_TELEMETRY``,
        :meth:`flight_controller.gs_server.GroundStationServer.stream_telemetry`).
    """

    def __init__(self, config: FlightControllerConfig, summary: FlightControllerSummary,
                 telemetry: ZenohTelemetry, stations: Callable[[TelemetrySample], None] | None = None) -> None:
        self.config = config
        self.summary = summary
        self.telemetry = telemetry
        self.stations = stations
        self.log: FlightLogWriter | None = None
        self.last: TelemetrySample | None = None
        """The last step's sample (what ground stations are shown)."""

    def open(self) -> None:
        """Start the flight log when one is configured."""
        if self.config.log_path is not None:
            self.log = FlightLogWriter(self.config.log_path)

    def answered(self, msg: Any, x: list[float], out: Any, phi: float, delta_e_rad: float, compute_us: float,
                 sat: int, injection: int, cycle_us: float) -> None:
        """A step answered by the law (eq. 14): counted, logged and published."""
        s = self.summary
        s.commands_sent += 1
        s.steps += 1
        s.compute_us.append(compute_us)
        s.switches = out.switches
        dwell_s = self.config.dwell_required_s(out.mode)
        sample = telemetry_sample(msg, x, out, phi, delta_e_rad, compute_us, sat, dwell_s, injection, cycle_us=cycle_us)
        self.last = sample
        if self.log is not None:
            self.log.write(sample)
        self.telemetry.add(sample)
        if self.stations is not None:
            self.stations(sample)

    def held(self, msg: Any, phi: float, delta_e_rad: float, compute_us: float, injection: int,
             cycle_us: float) -> None:
        """A step answered with the last safe command: the flight log keeps one row per step, a held row
        repeats the last state (with this state's time, counters and ``truth_*`` disturbances)."""
        s = self.summary
        s.commands_sent += 1
        s.steps += 1
        s.held_steps += 1
        if self.last is None:
            return
        held = self.last._replace(t_s=msg.t_s, step=msg.step, phi=phi, delta_e_rad=delta_e_rad, compute_us=compute_us,
                                  deadline_misses=msg.deadline_misses, cycle_us=cycle_us, injection=injection,
                                  truth_w1_ftps=msg.truth_w1_ftps, truth_w2_ftps2=msg.truth_w2_ftps2,
                                  truth_gust_u_ftps=msg.truth_gust_u_ftps,
                                  truth_gust_alpha_rad=msg.truth_gust_alpha_rad)
        if self.log is not None:
            self.log.write(held)
        self.last = held

    def flush_every(self, now_s: float) -> None:
        """Flush the flight log at least every :data:`interfaces.csv_log.FLUSH_PERIOD_S`."""
        if self.log is not None:
            self.log.flush_due(now_s)

    def close(self) -> None:
        """Close the flight log."""
        if self.log is not None:
            self.log.close()
