"""The controller's failsafe state: bits reported in SYS_STATUS ``errors_count3``, each change reported.

:data:`~flight_controller.fc_config.FAILSAFE_STATE_LOST` (no plant state: the last safe command
holds), :data:`~flight_controller.fc_config.FAILSAFE_GCS_LOST` (no authenticated ground-station
message: the reference holds) and :data:`~flight_controller.fc_config.FAILSAFE_STATE_REJECTED` (a
non-finite state: the last safe command holds). Engaging or clearing one is reported by
STATUSTEXT, a process event (stdout JSON line), a ``failsafe`` zenoh event and the summary's
``failsafe_events``.
"""

from __future__ import annotations

from collections.abc import Callable
from typing import Any

from flight_controller.fc_config import FAILSAFE_GCS_LOST, FlightControllerSummary


class Failsafe:
    """The failsafe bits of one flight and their reports.

    Parameters
    ----------
    summary : FlightControllerSummary
        Receives every event in ``failsafe_events``.
    emit : callable
        The process's event sink (JSON-able dicts).
    statustext : callable
        ``statustext(severity, text)`` to the ground stations.
    step : callable
        The current control step (for the events).
    publish : callable, optional
        ``publish(kind, **fields)``: the zenoh event (:meth:`flight_controller.telemetry.ZenohTelemetry.event`).
    """

    def __init__(self, summary: FlightControllerSummary, emit: Callable[[dict[str, Any]], None],
                 statustext: Callable[[int, str], None], step: Callable[[], int],
                 publish: Callable[..., None] | None = None) -> None:
        self.bits = 0
        self._summary = summary
        self._emit = emit
        self._statustext = statustext
        self._step = step
        self._publish = publish

    def engage(self, bit: int, kind: str, now: float, after_s: float, text: str) -> None:
        """Set a bit; report it (severity critical, warning for the ground-station loss)."""
        self.bits |= bit
        event = {"event": "failsafe", "kind": kind, "monotonic_s": now, "after_s": after_s, "step": self._step()}
        self._summary.failsafe_events.append(event)
        self._emit(event)
        self._statustext(2 if bit != FAILSAFE_GCS_LOST else 4, text)
        if self._publish is not None:
            self._publish("failsafe", failsafe=kind, engaged=True, after_s=after_s, step=event["step"], text=text)

    def clear(self, bit: int, kind: str, now: float, text: str) -> None:
        """Clear a bit that is set; report it (severity notice). Nothing when it is not set."""
        if not self.bits & bit:
            return
        self.bits &= ~bit
        event = {"event": "failsafe_cleared", "kind": kind, "monotonic_s": now, "step": self._step()}
        self._summary.failsafe_events.append(event)
        self._emit(event)
        self._statustext(5, text)
        if self._publish is not None:
            self._publish("failsafe", failsafe=kind, engaged=False, step=event["step"], text=text)
