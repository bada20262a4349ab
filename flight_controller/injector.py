"""The controller's side of fault and disturbance injection (:mod:`interfaces.injection`).

A ground station's injection command is validated and queued here (:meth:`InjectionRelay.request`);
the process loop, answering the state of step k, first forwards every queued injection that starts
at or before k to the plant (``HSV_INJECTION``, before the ``HSV_ACTUATOR_COMMAND`` of step k:
:meth:`InjectionRelay.due`), so the plant applies it at that step boundary whatever the wall-clock
timing, and marks the flight log's ``injection`` column while it acts (:meth:`InjectionRelay.bits`).
"""

from __future__ import annotations

from interfaces.injection import Injection, active_bits, injection_from_command


class InjectionRelay:
    """Injections asked for, forwarded and acting in one flight.

    Parameters
    ----------
    control_period_s : float
        Converts start times and durations to control steps.
    """

    def __init__(self, control_period_s: float) -> None:
        self.control_period_s = control_period_s
        self.pending: list[Injection] = []
        """Accepted, not forwarded yet (sorted by start step)."""
        self.forwarded: list[Injection] = []
        """Sent to the plant, still acting or ended (for :meth:`bits`; ended ones are pruned)."""
        self.sent = 0
        """Injections forwarded so far (the ``seq`` of the next one)."""

    def request(self, command: int, params: tuple[float, ...], next_step: int) -> Injection:
        """Validate one injection command and queue it (raises :class:`InjectionError` with the reason)."""
        inj = injection_from_command(command, params, next_step=next_step, control_period_s=self.control_period_s)
        self.pending.append(inj)
        self.pending.sort(key=lambda i: i.start_step)
        return inj

    def due(self, step: int) -> list[Injection]:
        """The queued injections to forward with the command of ``step`` (a late one starts at ``step``)."""
        out: list[Injection] = []
        while self.pending and self.pending[0].start_step <= step:
            inj = self.pending.pop(0)
            if inj.start_step < step:  # queued for a step the loop never answered (a drop-out): start now
                inj = Injection(inj.kind, step, inj.n_steps, inj.values)
            out.append(inj)
        self.forwarded = [i for i in self.forwarded if not i.ended(step)] + out
        self.sent += len(out)
        return out

    def bits(self, step: int) -> int:
        """The kinds acting at ``step`` (:func:`interfaces.injection.active_bits`)."""
        return active_bits(self.forwarded, step) if self.forwarded else 0
