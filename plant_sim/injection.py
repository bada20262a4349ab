"""The plant's side of fault and disturbance injection (:mod:`interfaces.injection`).

``HSV_INJECTION`` messages from the controller are collected by :meth:`PlantInjections.arrive`
(they come just before the command of the step they start at); at each control step the plant
calls :meth:`PlantInjections.apply` once it has that step's command (or knows it has none), which
starts what is due and returns the command to hold over the period with the faults applied:

* gust: the injected (u_g ft/s, alpha_g rad) is handed to the stepper, added to the turbulence in
  every aerodynamic and propulsive term (docs/model.md section 7a);
* kick: added to the state (H, V, alpha, Q) at the boundary, before the period is integrated;
* actuator: the channel held at the position applied before the fault, or scaled by the
  effectiveness, before the plant's input saturation;
* link drop: the step's command is discarded (the last applied one is held) and the states of the
  next N - 1 steps are not sent (:meth:`PlantInjections.silenced`).

Late arrivals (real time: the message came after its step) start at the step they are seen.
"""

from __future__ import annotations

from typing import Any, Protocol

from interfaces.injection import (
    ACTUATOR_STUCK,
    CHANNEL_DELTA_E,
    CHANNEL_PHI,
    INJECT_ACTUATOR,
    INJECT_GUST,
    INJECT_KICK,
    INJECT_LINK_DROP,
    Injection,
    active_bits,
)


class Kickable(Protocol):
    """What injection needs of the stepper (:class:`plant_sim.stepper.PlantStepper`)."""

    def kick(self, dx: tuple[float, ...]) -> None: ...

    injected_gust: tuple[float, float]


class PlantInjections:
    """Injections received, acting and done in one flight (module docstring)."""

    def __init__(self) -> None:
        self.pending: list[Injection] = []
        self.acting: list[Injection] = []
        self.applied = 0
        """Injections started so far."""
        self.dropped_commands = 0
        """Commands discarded by link drops."""
        self.silent_steps = 0
        """Steps whose state a link drop kept from the controller."""
        self._stuck: dict[Injection, tuple[float, float]] = {}
        self._silent_until = -1

    def arrive(self, msg: Any) -> None:
        """Collect one ``HSV_INJECTION`` message (an unknown kind is ignored: the controller validated it)."""
        if msg.kind not in (INJECT_GUST, INJECT_KICK, INJECT_ACTUATOR, INJECT_LINK_DROP):
            return
        v = [float(x) for x in msg.values]
        inj = Injection(int(msg.kind), int(msg.step), int(msg.n_steps), (v[0], v[1], v[2], v[3]))
        self.pending.append(inj)

    def silenced(self, step: int) -> bool:
        """Whether a link drop keeps the state of ``step`` from the controller (and its command from the plant)."""
        return step < self._silent_until

    def apply(self, step: int, stepper: Kickable, command: tuple[float, float], held: tuple[float, float],
              previous: tuple[float, float], received: bool) -> tuple[tuple[float, float], tuple[float, float], int]:
        """Start what is due at ``step`` and give the commands of this period.

        Parameters
        ----------
        step : int
            The control step whose period is about to be integrated.
        stepper : Kickable
            Receives the kicks and the injected gust.
        command : tuple of float
            (phi, delta_e_rad) the plant would hold without injections (the command of this step,
            or the held one).
        held : tuple of float
            The last command received before this step (what a link drop holds).
        previous : tuple of float
            The command applied over the previous period (an actuator sticks there).
        received : bool
            Whether ``command`` is this step's fresh command (a link drop discards it).

        Returns
        -------
        tuple
            (the command to keep as the last received one, the command to apply with the faults,
            the kinds acting at this step).
        """
        due = [i for i in self.pending if i.start_step <= step]
        if due:
            self.pending = [i for i in self.pending if i.start_step > step]
            for inj in due:
                if inj.start_step < step:
                    inj = Injection(inj.kind, step, inj.n_steps, inj.values)
                self._start(inj, stepper, previous)
        self.acting = [i for i in self.acting if not i.ended(step)]
        if self.silenced(step) or any(i.kind == INJECT_LINK_DROP and i.start_step == step for i in self.acting):
            if received:
                self.dropped_commands += 1
            command = held
        phi, de = command
        gust_u, gust_alpha = 0.0, 0.0
        for inj in self.acting:
            if inj.kind == INJECT_GUST:
                gust_u += inj.values[0]
                gust_alpha += inj.values[1]
            elif inj.kind == INJECT_ACTUATOR:
                channel = int(inj.values[0])
                if int(inj.values[1]) == ACTUATOR_STUCK:
                    stuck_phi, stuck_de = self._stuck[inj]
                    phi = stuck_phi if channel & CHANNEL_PHI else phi
                    de = stuck_de if channel & CHANNEL_DELTA_E else de
                else:
                    phi = phi * inj.values[2] if channel & CHANNEL_PHI else phi
                    de = de * inj.values[2] if channel & CHANNEL_DELTA_E else de
        stepper.injected_gust = (gust_u, gust_alpha)
        return command, (phi, de), active_bits(self.acting, step)

    def _start(self, inj: Injection, stepper: Kickable, previous: tuple[float, float]) -> None:
        self.applied += 1
        self.acting.append(inj)
        if inj.kind == INJECT_KICK:
            dh, dv, da, dq = inj.values
            stepper.kick((dh, dv, da, 0.0, dq, 0.0, 0.0, 0.0, 0.0))
        elif inj.kind == INJECT_ACTUATOR:
            self._stuck[inj] = previous
        elif inj.kind == INJECT_LINK_DROP:
            self.silent_steps += inj.n_steps - 1
            self._silent_until = max(self._silent_until, inj.start_step + inj.n_steps)
