"""The plant process (``hsv plant``): owns the simulated clock and integrates the vehicle.

PX4-SITL lockstep over TCP (SERVICE.md): the plant listens on 127.0.0.1:4560, the flight
controller connects and says hello with a HEARTBEAT. Every control period (default 10 ms of
simulated time, ``n = period / dt`` plant steps of 1 ms) the plant sends ``HSV_VEHICLE_STATE``
of control step k and then

* **lockstep**: waits for the ``HSV_ACTUATOR_COMMAND`` answering step k, holds it for the
  ``n`` plant steps (zero-order hold) and sends step k+1 -- as fast as possible, or paced at a
  speed factor (the pacing never changes the flight);
* **real time**: step k is due at the absolute wall-clock instant ``t0 + k * period`` (no drift);
  the command for step k must arrive before ``t0 + k * period + deadline_fraction * period``;
  otherwise the latest command received is held, and the step counts as a deadline miss.

Before step 0 the plant sends the initial state flagged ``HSV_STATE_FLAG_INITIAL`` (the
controller resets on it); after the last step, the final state flagged ``HSV_STATE_FLAG_FINAL``
(no answer expected either): ``steps + 2`` state messages, ``steps`` commands per flight.
The plant log has one row per control step, not per plant step (a documented decimation: each
row stands for ``period / dt`` RK4 steps under the same zero-order-hold command, and
``plant_steps == steps * period / dt`` is checked by the tests): state-to-command latency,
whether the deadline was missed, the command held, and the wall-clock gap when a restarted
controller re-joined at that step. SIGINT and SIGTERM (:class:`plant_sim.plant_io.StopRequest`) end the
flight at the next step's boundary, every step flown applied, logged and answered. The processes are thin: the
physics is :class:`plant_sim.stepper.PlantStepper`, the same object the offline simulation uses.
"""

from __future__ import annotations

import math
import selectors
import socket
import subprocess
import sys
import time
from collections.abc import Callable, Sequence
from typing import Any, Protocol

from interfaces.frames import FrameIntake
from interfaces.mavlink import (
    COMPONENT_ID_SIMULATOR,
    MSG_ID_ACTUATOR_COMMAND,
    MSG_ID_INJECTION,
    STATE_FLAG_FINAL,
    STATE_FLAG_INITIAL,
    STATE_FLAG_INPUT_SATURATED,
    STATE_FLAG_LOCKSTEP,
    STATE_FLAG_RESUME,
    SYSTEM_ID_VEHICLE,
    MavlinkStream,
    load_dialect,
)
from interfaces.realtime import enter_realtime, keep_cpu_awake
from interfaces.signing import PLANT_LINK_ID, STRICT_POLICY, install_signing
from plant_sim.injection import PlantInjections
from plant_sim.link_io import IDLE_FLUSH_S, PlantLinkError, listen, open_link, read_link
from plant_sim.plant_io import PlantConfig, PlantLog, PlantSummary, StopRequest

__all__ = ["IDLE_FLUSH_S", "PlantLinkError", "Stepper", "run_plant"]


class Stepper(Protocol):
    """What the plant process needs from :class:`plant_sim.stepper.PlantStepper`."""

    @property
    def x(self) -> Sequence[float]: ...

    @property
    def t_s(self) -> float: ...

    @property
    def step_index(self) -> int: ...

    @property
    def saturated(self) -> tuple[bool, bool]: ...

    @property
    def gust(self) -> tuple[float, float, float]: ...

    @property
    def gust_acting(self) -> tuple[float, float]: ...

    def disturbance_at(self, t_s: float) -> tuple[float, float]: ...

    def advance(self, phi: float, delta_e_rad: float, n_steps: int) -> list[float]: ...

    def kick(self, dx: tuple[float, ...]) -> None: ...

    injected_gust: tuple[float, float]


def _wait_until(target_s: float) -> None:
    """Sleep, then spin, until ``time.perf_counter() >= target_s`` (sub-100-us wake-up)."""
    spin_s = 1e-4
    now = time.perf_counter()
    if target_s - now > spin_s:
        time.sleep(target_s - now - spin_s)
    while time.perf_counter() < target_s:
        pass


def run_plant(
    config: PlantConfig,
    stepper: Stepper,
    *,
    on_ready: Callable[[int], None] = lambda port: None,
    hold: Callable[[int, float], None] = lambda step, t_s: None,
    on_event: Callable[[dict[str, Any]], None] = lambda event: None,
    summary: PlantSummary | None = None,
    stop: StopRequest | None = None,
) -> PlantSummary:
    """Serve one flight to one flight controller (or, lockstep, to its restarts) and return what was measured.

    Parameters
    ----------
    config : PlantConfig
        Addresses, clock, mode and failsafe timeouts.
    stepper : Stepper
        The plant (state x_k at step 0 is the initial state); advanced in place.
    on_ready : callable
        Called with the bound port once the plant listens (readiness for orchestrators).
    hold : callable
        Lockstep hold points (:attr:`PlantConfig.hold_times_s`): called with (step, t_s) and
        returns when the flight may go on.
    on_event : callable
        Receives failsafe events (``failsafe`` with ``kind`` and ``monotonic_s``, ``rejoined``).
    summary : PlantSummary, optional
        Filled in place (so a caller interrupted by a signal still has the counts); the plant log
        is written however the flight ends.
    stop : StopRequest, optional
        A stop requested by a signal (``hsv plant`` installs its handler): the flight ends at the next
        step's boundary, ``summary.interrupted`` set, every step flown logged and its answer read.

    Raises
    ------
    PlantLinkError
        When the controller does not connect, or is lost in real time.
    """
    summary = summary if summary is not None else PlantSummary()
    flight = _Flight(config, stepper, hold, on_event, summary, stop or StopRequest())
    srv = listen(config.host, config.port) if not config.serial_device else None
    flight.srv = srv
    on_ready(srv.getsockname()[1] if srv is not None else 0)
    try:
        flight.fly()
    finally:
        if srv is not None:
            srv.close()
        flight.finish()
    return summary


def _await_late_answer(flight: _Flight, step: int, timeout_s: float = 2.0) -> None:
    """Read the link up to ``timeout_s`` for the late command answering ``step`` (real time, a stop before the next
    step): the controller logs a step once its answer went out, so that then every step flown is in its log."""
    perf = time.perf_counter
    deadline_s = perf() + timeout_s
    while flight.link is not None and not flight.link.closed and perf() < deadline_s:
        for msg in flight._read(deadline_s - perf()):
            if msg.get_msgId() == MSG_ID_ACTUATOR_COMMAND:
                flight.summary.commands_received += 1
                flight.summary.late_commands += 1
                if msg.step >= step:
                    return


class _Flight:
    """The state of one flight across controller (re)connections."""

    def __init__(self, config: PlantConfig, stepper: Stepper, hold: Callable[[int, float], None],
                 on_event: Callable[[dict[str, Any]], None], summary: PlantSummary, stop: StopRequest) -> None:
        self.config = config
        self.stop = stop
        self.stepper = stepper
        self.hold = hold
        self.on_event = on_event
        self.summary = summary
        summary.lockstep = config.lockstep
        self.dialect = load_dialect()
        self.srv: socket.socket | None = None
        self.link: MavlinkStream | None = None
        self.intake: FrameIntake | None = None
        self.sel: selectors.BaseSelector | None = None
        self.spinner: subprocess.Popen[bytes] | None = None
        self.log: PlantLog | None = PlantLog(config.log_path) if config.log_path is not None else None
        self.command = config.initial_command
        self.applied = config.initial_command
        """The command applied over the last period (after injected actuator faults)."""
        self.injections = PlantInjections()
        self._spin_s = config.spin_s if config.lockstep else 0.0
        self.t0 = 0.0
        """The pacing origin (perf_counter s): step k is due at ``t0 + k * period`` (re-anchored at holds and clock
        slips)."""
        self.first_step_s = 0.0
        """perf_counter s when the first step went out (0: not yet); the flight's wall time runs from here."""
        self.last_step_s = 0.0
        """perf_counter s when the final state went out (0: not yet)."""

    # ------------------------------------------------------------------ link

    def _accept(self, why: str) -> None:
        """Wait for a controller; it says hello with a HEARTBEAT (on TCP after connecting; on a serial
        line the device is opened and the HEARTBEAT is the connection)."""
        cfg = self.config
        link = MavlinkStream(open_link(cfg, self.srv, why), self.dialect, source_system=SYSTEM_ID_VEHICLE,
                             source_component=COMPONENT_ID_SIMULATOR)
        if cfg.signing_key is not None:
            install_signing(link.mav, cfg.signing_key, policy=STRICT_POLICY, link_id=PLANT_LINK_ID,
                            sign_outgoing=True)
        self.intake = FrameIntake(link.mav)
        self.link = link
        self.sel = selectors.DefaultSelector()
        self.sel.register(link.sock, selectors.EVENT_READ)
        deadline = time.monotonic() + cfg.accept_timeout_s
        while time.monotonic() < deadline:
            if any(m.get_type() == "HEARTBEAT" for m in self._read(deadline - time.monotonic())):
                return
            if link.closed:
                break
        raise PlantLinkError("the flight controller connected but sent no HEARTBEAT")

    def _close_link(self) -> None:
        if self.intake is not None:
            rep = self.intake.report()
            for section, counts in rep.items():  # accumulate over the controller's connections
                acc = self.summary.link.setdefault(section, {})
                for key, value in counts.items():
                    acc[key] = acc.get(key, 0) + value
            self.intake = None
        if self.sel is not None:
            self.sel.close()
            self.sel = None
        if self.link is not None:
            self.link.close()
            self.link = None

    def _read(self, timeout_s: float) -> list[Any]:
        """Messages that arrive within ``timeout_s`` (:func:`plant_sim.link_io.read_link`)."""
        assert self.sel is not None and self.link is not None and self.intake is not None
        return read_link(self.link, self.sel, self.intake, self._spin_s, timeout_s)

    def _send_state(self, k: int, t_s: float, flags: int) -> None:
        assert self.link is not None
        st = self.stepper
        x = st.x
        w1, w2 = st.disturbance_at(t_s)
        gust_u, gust_alpha = st.gust_acting  # over the period that ended at this state (zeros at the first)
        if self._send(self.link.mav.hsv_vehicle_state_encode(
                round(t_s * 1e6), k, st.step_index, t_s, x[0], x[1], x[2], x[3], x[4], x[5], x[6], x[7],
                x[8], self.summary.deadline_misses, flags, w1, w2, gust_u, gust_alpha)):
            self.summary.states_sent += 1

    def _send(self, msg: Any) -> bool:
        """Send to the controller (:meth:`MavlinkStream.send_or_close`: a reset link is reported by the await)."""
        assert self.link is not None
        return self.link.send_or_close(msg)

    def _event(self, kind: str, **extra: Any) -> None:
        event = {"event": "failsafe", "kind": kind, "monotonic_s": time.monotonic(), **extra}
        self.on_event(event)

    # ------------------------------------------------------------------ flight

    def fly(self) -> None:
        cfg, st, summary = self.config, self.stepper, self.summary
        self._accept("start")
        lock_flag = STATE_FLAG_LOCKSTEP if cfg.lockstep else 0
        self._send_state(st.step_index // cfg.plant_steps_per_control, st.t_s, STATE_FLAG_INITIAL | lock_flag)
        if cfg.start_gate:
            self.hold(0, st.t_s)
        n_sub = cfg.plant_steps_per_control
        n_ctrl = cfg.control_steps
        period_s = cfg.control_period_s
        pace_s = period_s / cfg.speed_factor if (cfg.lockstep and cfg.speed_factor) else None
        holds = sorted(cfg.hold_times_s) if cfg.lockstep else []
        refused = enter_realtime(cfg.rt_priority, cfg.cpu)
        for why in refused:
            print(f"hsv plant: {why}", file=sys.stderr)
        if cfg.keep_cpu_awake and cfg.cpu is not None:
            self.spinner = keep_cpu_awake(cfg.cpu)
        perf = time.perf_counter
        self.t0 = perf()
        missed_in_row = 0
        answered = True
        self.stop.interruptible = False  # from here a signal ends the flight at a step's boundary
        for k in range(n_ctrl + 1):
            t_s = k * period_s  # t_k exactly as the offline loop computes it (hsv.sim.simulate)
            if self.stop.requested:  # the flight ends here, every step flown applied and logged
                self.last_step_s = perf()
                if not answered:
                    _await_late_answer(self, k - 1)
                summary.interrupted = True
                summary.end_reason = "interrupted"
                return
            while holds and holds[0] <= t_s + 1e-9 * period_s:
                holds.pop(0)
                hold_start_s = perf()
                self.stop.wait(self.hold, k, t_s)
                summary.hold_wall_s += perf() - hold_start_s
                self.t0 = perf() - (k * pace_s if pace_s else 0.0)  # a hold does not count against the pace
            if not cfg.lockstep:
                lag_s = perf() - (self.t0 + k * period_s)
                if lag_s > cfg.max_lag_periods * period_s:
                    # the plant itself was stopped or starved: re-anchor instead of rushing blind
                    summary.clock_slips += 1
                    self._event("clock_slip", step=k, lag_s=lag_s)
                    self.t0 = perf() - k * period_s
                _wait_until(self.t0 + k * period_s)
            elif pace_s:
                _wait_until(self.t0 + k * pace_s)
            final = k == n_ctrl
            silent = not final and self.injections.silenced(k)  # an injected link drop
            flags = lock_flag | (STATE_FLAG_FINAL if final else 0)
            if any(st.saturated):
                flags |= STATE_FLAG_INPUT_SATURATED
            sent_s = perf()
            if not self.first_step_s:
                self.first_step_s = sent_s
            if not silent:
                self._send_state(k, t_s, flags)
            if final:
                self.last_step_s = sent_s
                break
            gap = ""
            held = self.command
            if silent:
                cmd, late = None, None
            elif cfg.lockstep:
                cmd, gap_s = self._lockstep_command(k, t_s, flags)
                if gap_s is not None:
                    gap = f"{gap_s:.3f}"
                late = None
            else:
                due_s = self.t0 + k * period_s + cfg.deadline_fraction * period_s
                cmd, late = self._await_command(k, due_s)
            answered = silent or cmd is not None
            if silent:
                latency_us = math.nan
            elif cmd is None:
                summary.deadline_misses += 1
                missed_in_row += 1
                latency_us = math.nan
                if late is not None:
                    self.command = (late.phi, late.delta_e_rad)
                if missed_in_row == cfg.hold_periods:
                    summary.controller_losses += 1
                    self._event("command_lost", step=k, periods=missed_in_row)
                if missed_in_row > cfg.trim_after_periods:
                    self.command = cfg.initial_command  # the trim command
                    summary.trim_steps += 1
                else:
                    summary.held_steps += 1
            else:
                missed_in_row = 0
                if gap:  # answered by a re-joined controller: its wait is the gap, not a step's latency
                    latency_us = math.nan
                else:
                    latency_us = (perf() - sent_s) * 1e6
                    summary.latency_us.append(latency_us)
                self.command = (cmd.phi, cmd.delta_e_rad)
            injected = 0
            if self.injections.pending or self.injections.acting:
                self.command, applied, injected = self.injections.apply(k, st, self.command, held, self.applied,
                                                                        cmd is not None)
            else:
                applied = self.command
            self.applied = applied
            phi, delta_e = applied
            st.advance(phi, delta_e, n_sub)
            summary.steps = k + 1
            if self.log is not None:
                self.log.write(k, t_s, latency_us, int(cmd is None and not silent), phi, delta_e, gap, st.gust,
                               injected)
        summary.end_reason = "flight complete"

    def _lockstep_command(self, k: int, t_s: float, flags: int) -> tuple[Any, float | None]:
        """The command answering step ``k``; a lost controller is waited for (the clock stops)."""
        cmd, _ = self._await_command(k, None)
        if cmd is not None:
            return cmd, None
        lost_s = time.monotonic()
        self.summary.controller_losses += 1
        self._close_link()
        self.stop.wait(self._accept, f"re-join at step {k}")
        assert self.link is not None
        # the plant's last applied command first, so the controller can start bumpless
        self._send(self.link.mav.hsv_actuator_command_encode(
            round(t_s * 1e6), k - 1, self.command[0], self.command[1], 0.0, 0, 0))
        self._send_state(k, t_s, (flags & ~STATE_FLAG_FINAL) | STATE_FLAG_RESUME)
        gap_s = time.monotonic() - lost_s
        self.summary.rejoins += 1
        self.summary.gaps.append({"step": k, "t_s": t_s, "wall_s": gap_s})
        self.on_event({"event": "rejoined", "step": k, "t_s": t_s, "gap_wall_s": gap_s,
                       "monotonic_s": time.monotonic()})
        cmd, _ = self._await_command(k, None)
        if cmd is None:
            raise PlantLinkError(f"the re-joined controller did not answer step {k}")
        return cmd, gap_s

    def _await_command(self, step: int, due_s: float | None) -> tuple[Any, Any]:
        """(the command answering ``step`` or None, latest late one).

        Real time (``due_s`` given): None when the deadline passes first, also when this step's
        command is read only after it (the wait woke late); commands for earlier steps, or this
        one read late, are counted (``late_commands``) and the latest is returned.
        Lockstep: None when the controller disconnects or stays silent for ``command_timeout_s``
        (a ``failsafe`` event). Other messages (heartbeats) are ignored.
        """
        perf = time.perf_counter
        cfg, summary = self.config, self.summary
        limit_s = due_s if due_s is not None else perf() + cfg.command_timeout_s
        late = None
        backlog: list[Any] = []
        while True:
            while backlog:
                msg = backlog.pop(0)
                if msg.get_msgId() == MSG_ID_INJECTION:
                    self.injections.arrive(msg)  # before the command of its step: applied with it
                    continue
                if msg.get_msgId() != MSG_ID_ACTUATOR_COMMAND:
                    continue
                summary.commands_received += 1
                if msg.step == step:
                    if due_s is not None and perf() > due_s:  # read after its deadline (the wait woke late)
                        summary.late_commands += 1
                        return None, msg
                    return msg, late
                summary.late_commands += 1
                late = msg
            assert self.link is not None
            if self.link.closed:
                self._event("controller_disconnected", step=step)
                if due_s is not None:
                    raise PlantLinkError(f"the flight controller disconnected at step {step}")
                return None, late
            remaining = limit_s - perf()
            if remaining <= 0:
                if due_s is None:
                    self._event("command_timeout", step=step, timeout_s=cfg.command_timeout_s)
                return None, late
            backlog.extend(self._read(remaining))

    def finish(self) -> None:
        """Close the link, fill the summary and write the plant log (however the flight ended)."""
        if self.spinner is not None:
            self.spinner.terminate()
            self.spinner.wait(5)
            self.spinner = None
        self._close_link()
        st, summary = self.stepper, self.summary
        if self.first_step_s:  # from the first step to the last (or to now, when the flight ended before it)
            summary.wall_s = (self.last_step_s or time.perf_counter()) - self.first_step_s
        summary.plant_steps = st.step_index
        summary.duration_s = st.t_s
        summary.final_state = [float(v) for v in st.x]
        inj = self.injections
        summary.injections = {"applied": inj.applied, "dropped_commands": inj.dropped_commands,
                              "silent_steps": inj.silent_steps}
        if self.log is not None:
            self.log.close()
