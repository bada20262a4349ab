"""The flight-controller process (``hsv fc``): a thin adapter around :class:`SwitchedLPVController`.

Links (SERVICE.md, ARCHITECTURE.md):

* **plant** (here) -- MAVLink 2 over TCP, the controller connects to the plant (127.0.0.1:4560)
  and says hello with a HEARTBEAT. Per ``HSV_VEHICLE_STATE`` of step k it calls
  :meth:`SwitchedLPVController.step` (the law of eq. 14 and the dwell-time supervisor of
  Corollary 1), checks the command is finite and answers ``HSV_ACTUATOR_COMMAND`` for step k
  before anything else. The initial state (flag INITIAL) resets the controller; the final one
  (flag FINAL) ends the flight; a RESUME state re-joins a running plant without a jump.
* **ground stations** -- :class:`flight_controller.gs_server.GroundStationServer` (commands,
  parameters, streams), served by the same loop.
* **zenoh** -- :class:`flight_controller.telemetry.ZenohTelemetry` (one
  :class:`interfaces.topics.TelemetrySample` per control step, in batches off the loop; events;
  the configuration queryable; liveliness).

Failsafes (:class:`flight_controller.failsafe.Failsafe`): a silent state stream or a non-finite
state holds the last safe command; silent ground stations hold the reference. SIGINT and SIGTERM
(:func:`stop_handler`) end the flight between two messages: every step answered is in the log.
"""

from __future__ import annotations

import math
import selectors
import subprocess
import sys
import time
from collections.abc import Callable
from typing import Any

from flight_controller.failsafe import Failsafe
from flight_controller.fc_config import (
    FAILSAFE_STATE_LOST,
    FAILSAFE_STATE_REJECTED,
    IDLE_FLUSH_S,
    Controller,
    FlightControllerConfig,
    FlightControllerSummary,
)
from flight_controller.gs_server import GroundStationServer
from flight_controller.plant_link import PlantLink, connect_plant
from flight_controller.step_record import StepRecord
from flight_controller.telemetry import ZenohTelemetry
from interfaces.injection import Injection
from interfaces.mavlink import (
    MSG_ID_ACTUATOR_COMMAND,
    MSG_ID_VEHICLE_STATE,
    STATE_FLAG_FINAL,
    STATE_FLAG_INITIAL,
    STATE_FLAG_LOCKSTEP,
    STATE_FLAG_RESUME,
    load_dialect,
)
from interfaces.realtime import enter_realtime, keep_cpu_awake
from interfaces.topics import FLAG_SATURATED_DELTA_E, FLAG_SATURATED_PHI, TelemetrySample


class FlightControllerProcess:
    """The event loop of ``hsv fc`` (see the module docstring).

    Parameters
    ----------
    config : FlightControllerConfig
        Addresses, timeouts, rates.
    controller : Controller
        The switched-LPV controller (pure code).
    emit : callable
        Receives one JSON-able dict per process event (``ready``, ``linked``, ``done``); ``hsv fc``
        prints them as JSON lines for orchestrators.
    """

    gs: GroundStationServer
    """The ground-station side (commands, parameters, streams)."""

    def __init__(
        self, config: FlightControllerConfig, controller: Controller, *, emit: Callable[[dict[str, Any]], None]
    ) -> None:
        self.config = config
        self.controller = controller
        self.emit = emit
        self.dialect = load_dialect()
        self.summary = FlightControllerSummary()
        self.sel = selectors.DefaultSelector()
        self.telemetry = ZenohTelemetry(config, self.summary)
        self.last_step = -1
        self.failsafe = Failsafe(self.summary, emit, lambda sev, text: self.gs.statustext(sev, text),
                                 lambda: self.last_step, publish=self.telemetry.event)
        self.gs = GroundStationServer(config, self.dialect, controller, self.summary, self.telemetry, self, self.sel)
        self.record = StepRecord(config, self.summary, self.telemetry, self.gs.stream_telemetry)
        self.flying = False
        self.linked = False
        self.lockstep = False
        self.done = False
        self.plant = PlantLink(config, self.summary)
        self._next_periodic_s = 0.0
        self.last_state_s = time.monotonic()
        self.last_command: tuple[float, float] | None = None
        self._pending_resume: tuple[float, float] | None = None
        self._state_perf_s: float | None = None
        self.cycle_us = 0.0
        """Wall time between the last two plant states' arrivals (TelemetrySample.cycle_us)."""
        self.stop_requested = False  # by SIGINT/SIGTERM (stop_handler): the loop ends the flight, "interrupted"
        self.in_loop = False

    @property
    def last(self) -> TelemetrySample | None:
        """The last step's record (:class:`flight_controller.gs_server.VehicleView`)."""
        return self.record.last

    def inject(self, command: int, params: tuple[float, ...]) -> Injection:
        """Queue a ground station's injection command for the plant (:class:`InjectionRelay`); raises
        :class:`interfaces.injection.InjectionError` with the reason when it cannot be applied."""
        return self.plant.injections.request(command, params, self.last_step + 1)

    def run(self) -> FlightControllerSummary:
        """Serve one flight: returns after the final state or when the plant link is lost."""
        cfg = self.config
        gs_port = self.gs.listen()
        self.record.open()
        spinner = None
        try:
            self.telemetry.open()
            self.emit({"event": "ready", "gs_port": gs_port, "zenoh": self.telemetry.active})
            stream = connect_plant(self.config, self.dialect, self.gs.heartbeat(), self._serve_gs_for)
            self.plant.attach(stream)
            self.sel.register(stream.sock, selectors.EVENT_READ, "plant")
            spinner = _enter_loop_realtime(cfg)  # after zenoh's threads exist: they stay unpinned
            self.in_loop = True
            self._loop()
        except KeyboardInterrupt:
            self.summary.end_reason = "interrupted"  # before _shutdown: the done line and flight_end say so
            raise
        finally:
            self.in_loop = False
            if spinner is not None:
                spinner.terminate()
                spinner.wait(5)
            self._shutdown()
        return self.summary

    def _serve_gs_for(self, duration_s: float) -> None:
        end = time.monotonic() + duration_s
        while True:
            remaining = end - time.monotonic()
            if remaining <= 0:
                return
            for key, _ in self.sel.select(remaining):
                self._dispatch(key.data, key.fileobj)
            self._periodic(time.monotonic())

    def _loop(self) -> None:
        self.last_state_s = time.monotonic()
        while not self.done:
            if self.stop_requested:
                self.summary.end_reason = "interrupted"
                return
            now = time.monotonic()
            wait_s = max(0.0, min(self._next_periodic_s - now, 0.1))
            if self.flying and not self.failsafe.bits & FAILSAFE_STATE_LOST:
                wait_s = min(wait_s, max(0.0, self.last_state_s + state_timeout_s(self.config, self.lockstep) - now))
            intake = self.plant.intake
            if intake is not None and intake.pending_bytes:
                wait_s = min(wait_s, IDLE_FLUSH_S)
            elif self.flying and self.lockstep and self.config.spin_s > 0:
                msgs = self.plant.spin(wait_s)
                if msgs is not None:  # the state came while spinning: answer it, then look again
                    self._on_plant_messages(msgs)
                    if self.done or self._plant_closed():
                        return
                    self._periodic(time.monotonic())
                    continue
            events = self.sel.select(wait_s)
            if not events and intake is not None and intake.pending_bytes:
                # the plant link went idle with a partial frame held back (a stray start marker may
                # hide a real state behind it): release it
                self._on_plant_messages(intake.flush())
                if self.done:
                    return
            if len(events) > 1:  # the plant's state first: a ground station's burst must not delay the command
                events.sort(key=lambda event: event[0].data != "plant")
            for key, _ in events:
                self._dispatch(key.data, key.fileobj)
                if self.done:
                    return
            now = time.monotonic()
            self._periodic(now)
            silent_s = now - self.last_state_s
            timeout_s = state_timeout_s(self.config, self.lockstep)
            if self.flying and not self.failsafe.bits & FAILSAFE_STATE_LOST and silent_s > timeout_s:
                self.failsafe.engage(FAILSAFE_STATE_LOST, "state_lost", now, silent_s,
                                     f"state stream lost ({silent_s:.3f} s): holding last command "
                                     f"{command_text(self.last_command)}, controller state frozen")
                self.summary.state_losses += 1
            if self.flying and not self.lockstep and silent_s > self.gs.params["HSV_PLANT_TMO"].value:
                self.gs.statustext(2, f"plant link lost: no state for {silent_s:.1f} s")
                self.summary.end_reason = "plant timeout"
                return

    def _plant_closed(self) -> bool:
        """End the flight when the plant link closed (True then)."""
        if not self.plant.closed:
            return False
        self.plant.up = False
        self.summary.end_reason = self.summary.end_reason or "plant disconnected"
        self.done = True
        return True

    def _dispatch(self, kind: str, fileobj: Any) -> None:
        if kind == "accept":
            self.gs.accept()
        elif kind == "plant":
            self._on_plant_messages(self.plant.read())
            if self.done:
                return
            self._plant_closed()
        else:
            station = self.gs.stations.get(fileobj.fileno())
            if station is not None:
                self.gs.on_readable(station)

    def _on_plant_messages(self, msgs: list[Any]) -> None:
        for msg in msgs:
            msg_id = msg.get_msgId()
            if msg_id == MSG_ID_VEHICLE_STATE:
                self.last_state_s = time.monotonic()
                self._on_state(msg)
                if self.done:
                    return
            elif msg_id == MSG_ID_ACTUATOR_COMMAND:
                # the plant's last applied command, sent before a RESUME state (restart)
                self._pending_resume = (float(msg.phi), float(msg.delta_e_rad))

    def _on_state(self, msg: Any) -> None:
        t0 = time.perf_counter()
        self.cycle_us = (t0 - self._state_perf_s) * 1e6 if self._state_perf_s is not None else 0.0
        self._state_perf_s = t0
        x = [msg.altitude_ft, msg.velocity_ftps, msg.alpha_rad, msg.theta_rad, msg.pitch_rate_radps,
             msg.eta1, msg.eta1_dot_per_s, msg.eta2, msg.eta2_dot_per_s]
        self.summary.states_received += 1
        self.summary.deadline_misses = msg.deadline_misses
        flags = msg.flags
        self.lockstep = bool(flags & STATE_FLAG_LOCKSTEP)
        now = time.monotonic()
        if self.failsafe.bits & FAILSAFE_STATE_LOST:
            self.failsafe.clear(FAILSAFE_STATE_LOST, "state_lost", now,
                                f"state stream back at step {msg.step}: resuming (integrator and filter kept)")
        if flags & STATE_FLAG_RESUME and not self.linked:
            self._resume(msg, x)  # then answer this step like any other
            if self.done:
                return
        if flags & STATE_FLAG_INITIAL:
            # one throw-away step warms the law's code paths (the first real-time steps would miss
            # their deadlines otherwise); reset then restores the controller's initial state
            self.controller.reset(msg.t_s, x)
            warm = self.controller.step(msg.t_s, x)
            self.controller.reset(msg.t_s, x)
            self.last_command = (float(warm.phi), float(warm.delta_e_rad))  # = the command of step 0
            self.linked = True
            self.emit({"event": "linked", "t_s": msg.t_s, "lockstep": self.lockstep})
            self.gs.statustext(6, "plant linked, controller reset")
            return
        if flags & STATE_FLAG_FINAL:
            self.summary.final_state = x
            self.summary.end_reason = "flight complete"
            self.done = True
            return
        self.flying = True
        self.last_step = msg.step
        expected_t_s = msg.step * self.config.control_period_s
        if abs(msg.t_s - expected_t_s) > 1e-6 * max(1.0, expected_t_s):
            self.gs.statustext(0, f"state time {msg.t_s} s at step {msg.step} does not match the control period "
                                f"{self.config.control_period_s} s")
            self.summary.end_reason = "controller failure: state time does not match the control period"
            self.done = True
            return
        if not all(math.isfinite(v) for v in [msg.t_s, *x]):
            # a corrupt state never reaches the law (its state would be poisoned): hold the last
            # safe command for this step and say so
            self.summary.states_rejected += 1
            if not self.failsafe.bits & FAILSAFE_STATE_REJECTED:
                self.failsafe.engage(FAILSAFE_STATE_REJECTED, "state_rejected", now, 0.0,
                                     f"non-finite plant state at step {msg.step}: holding last command "
                                     f"{command_text(self.last_command)}")
            self._hold_step(msg, t0)
            return
        self.failsafe.clear(FAILSAFE_STATE_REJECTED, "state_rejected", now,
                            f"plant state finite again at step {msg.step}")
        out = self.controller.step(msg.t_s, x)
        phi, de = float(out.phi), float(out.delta_e_rad)
        if not (math.isfinite(phi) and math.isfinite(de)):  # the law never gives one; never send it
            self.summary.states_rejected += 1
            self.failsafe.engage(FAILSAFE_STATE_REJECTED, "command_nonfinite", now, 0.0,
                                 f"non-finite command at step {msg.step}: holding last command "
                                 f"{command_text(self.last_command)}")
            self._hold_step(msg, t0)
            return
        self.last_command = (phi, de)
        sat = FLAG_SATURATED_PHI if out.saturated_phi else 0
        sat |= FLAG_SATURATED_DELTA_E if out.saturated_delta_e else 0
        compute_us = (time.perf_counter() - t0) * 1e6
        if not self.plant.answer(msg, phi, de, compute_us, out.mode + 1, sat, self.gs.statustext, self.telemetry.event):
            return
        self.record.answered(msg, x, out, phi, de, compute_us, sat, self.plant.injections.bits(msg.step), self.cycle_us)

    def _hold_step(self, msg: Any, t0: float) -> None:
        """Answer step ``msg.step`` with the last safe command (the controller is not stepped)."""
        if self.last_command is None:
            return
        phi, de = self.last_command
        compute_us = (time.perf_counter() - t0) * 1e6
        if not self.plant.answer(msg, phi, de, compute_us, self.last.mode if self.last is not None else 1, 0,
                                 self.gs.statustext, self.telemetry.event):
            return
        self.record.held(msg, phi, de, compute_us, self.plant.injections.bits(msg.step), self.cycle_us)

    def _resume(self, msg: Any, x: list[float]) -> None:
        """Re-join a running plant after a restart, without a jump in the command (bumpless start)."""
        u_last = self._pending_resume
        if not all(math.isfinite(v) for v in x):
            self.gs.statustext(0, f"cannot resume at step {msg.step}: non-finite plant state")
            self.summary.end_reason = "controller failure: non-finite state at resume"
            self.done = True
            return
        bumpless_reset(self.controller, msg.t_s, x, u_last)
        self.last_command = u_last
        self.linked = True
        self.summary.resumes += 1
        self.emit({"event": "linked", "t_s": msg.t_s, "lockstep": self.lockstep, "resumed_at_step": msg.step})
        self.gs.statustext(5, f"re-joined the plant at step {msg.step}, command continues from "
                            f"{command_text(self.last_command)}; reference = current (H, V)")

    def _periodic(self, now: float) -> None:
        """Telemetry batches, the ground stations' periodic work (its heartbeat to the plant too), the log."""
        self.telemetry.due(now)
        hb = self.gs.periodic(now)
        if hb is not None and self.plant.up:
            self.plant.send(hb)
        self.record.flush_every(now)
        self._next_periodic_s = self.gs.next_due_s

    def link_report(self) -> None:
        """Copy the links' rejection counts into the summary."""
        self.gs.link_report()
        report = self.plant.report()
        if report is not None:
            self.summary.plant_link = report

    def _shutdown(self) -> None:
        self.record.close()
        for station in self.gs.stations.values():
            station.intake.flush()  # a partial frame held back at the end is counted, not pending
        self.link_report()
        self.telemetry.finish(lambda text: self.gs.statustext(3, text))
        self.gs.close()
        self.plant.close()
        self.telemetry.close()
        self.emit({"event": "done", "summary": self.summary.to_json()})



def stop_handler(process: FlightControllerProcess) -> Callable[[int, object], None]:
    """The SIGINT/SIGTERM handler of ``hsv fc``: inside the loop the flight ends between two messages (every step
    answered is logged); before it (connecting to the plant) :class:`KeyboardInterrupt` at once. Either way the
    log is closed, the summary is final and ``done`` is emitted, its end reason ``interrupted``."""

    def handler(signum: int, frame: object) -> None:
        process.stop_requested = True
        if not process.in_loop:
            raise KeyboardInterrupt

    return handler


def state_timeout_s(cfg: FlightControllerConfig, lockstep: bool) -> float:
    """Wall time without a plant state after which the state-stream failsafe engages."""
    return cfg.lockstep_state_timeout_s if lockstep else cfg.state_timeout_periods * cfg.control_period_s


def command_text(last_command: tuple[float, float] | None) -> str:
    """The last safe command as reported in a failsafe's STATUSTEXT."""
    if last_command is None:
        return "(none yet: the plant holds its trim command)"
    return f"phi={last_command[0]:.4f} delta_e={last_command[1]:.5f} rad"


def bumpless_reset(controller: Controller, t_s: float, x: list[float], u_last: tuple[float, float] | None) -> None:
    """Reset the controller at ``(t_s, x)`` so that its next command continues ``u_last``.

    After :meth:`SwitchedLPVController.reset` (reference = current (H, V), mode from the partition)
    the actuator filter's output is set to ``u_last - u_eq`` with zero rates, and the integrator
    ``x_e`` so that the filter input ``v = K x_cl`` equals that output (the filter starts in
    equilibrium, eq. 14 with the closed-loop state ``x_cl = [x - x_eq, x_e, x_u]``): the command
    neither jumps nor starts a transient. When ``u_last`` is unknown, or the integrator block of
    the gain is singular, the plain reset is kept (filter and integrator at zero).
    """
    import numpy as np

    from interfaces.artifact import IDX_XE, IDX_XU

    controller.reset(t_s, x)
    impl: Any = controller
    if u_last is None or not hasattr(impl, "_x_u"):
        return
    altitude_ft, velocity_ftps = float(x[0]), float(x[1])
    x_eq, u_eq = impl.equilibrium(velocity_ftps, altitude_ft)
    f = np.array([u_last[0] - u_eq[0], u_last[1] - u_eq[1]])
    x_u = np.array([f[0], 0.0, f[1], 0.0])
    mode = impl.supervisor.mode
    k = impl.law.gain(mode, impl.law.weights(mode, velocity_ftps, altitude_ft))
    v_rest = k[:, :IDX_XE] @ (np.asarray(x, dtype=float) - x_eq) + k[:, IDX_XU:] @ x_u
    try:
        x_e = np.linalg.solve(k[:, IDX_XE:IDX_XU], f - v_rest)
    except np.linalg.LinAlgError:
        x_e = np.zeros(2)
    impl._x_u[:] = x_u
    if np.all(np.isfinite(x_e)):
        impl._x_e[:] = x_e


def _enter_loop_realtime(cfg: FlightControllerConfig) -> subprocess.Popen[bytes] | None:
    """Put the loop's thread at ``cfg.rt_priority`` on ``cfg.cpu`` (refusals said on stderr) and keep that
    CPU awake when asked (:func:`interfaces.realtime.keep_cpu_awake`; the caller stops the spinner)."""
    for why in enter_realtime(cfg.rt_priority, cfg.cpu):
        print(f"hsv fc: {why}", file=sys.stderr)
    return keep_cpu_awake(cfg.cpu) if cfg.keep_cpu_awake and cfg.cpu is not None else None
