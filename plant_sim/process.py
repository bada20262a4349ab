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
The plant log has one row per control step (not per plant step): state-to-command
latency, whether the deadline was missed, and the command held. The processes are thin: the
physics is :class:`plant_sim.stepper.PlantStepper`, the same object the offline simulation uses.
"""

from __future__ import annotations

import csv
import math
import selectors
import socket
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Protocol

from interfaces.mavlink import (
    COMPONENT_ID_SIMULATOR,
    MSG_ID_ACTUATOR_COMMAND,
    SYSTEM_ID_VEHICLE,
    MavlinkStream,
    load_dialect,
)

STATE_FLAG_LOCKSTEP = 1
STATE_FLAG_FINAL = 2
STATE_FLAG_INPUT_SATURATED = 4
STATE_FLAG_INITIAL = 8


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

    def advance(self, phi: float, delta_e_rad: float, n_steps: int) -> list[float]: ...


@dataclass(frozen=True)
class PlantConfig:
    """Configuration of the plant process.

    Parameters
    ----------
    host, port : str, int
        TCP listen address for the flight controller (PX4's simulator port 4560; 0 picks one).
    dt_s : float
        Plant integration step, s.
    control_period_s : float
        Control period (state/command exchange), s; a whole multiple of ``dt_s``.
    duration_s : float
        Simulated flight duration, s (``round(duration / period)`` control steps).
    lockstep : bool
        Lockstep (wait for every command) or real time (absolute deadlines).
    speed_factor : float or None
        Lockstep pacing (simulated seconds per wall second); None runs as fast as possible.
        Real time always runs at factor 1.
    deadline_fraction : float
        Real time: the command of step k is on time when it arrives within this fraction of the
        period after the state was due.
    initial_command : tuple of float
        (phi, delta_e_rad) held until the first command arrives (real time), usually the trim input.
    accept_timeout_s, command_timeout_s : float
        Wall-clock failsafe timeouts: waiting for the controller to connect, and (lockstep) for
        one command. The lockstep timeout is a link-loss detector, independent of the speed factor.
    hold_times_s : tuple of float
        Lockstep only: before sending the first control step with ``t >= T`` for each T, call the
        ``hold`` callback (``hsv up`` changes the reference there, so the flight does not depend on
        wall-clock timing).
    start_gate : bool
        Both modes: after the initial state, call ``hold`` once before step 0 (``hsv up`` waits
        there until every process is ready and the references of t = 0 are set).
    log_path : Path or None
        Plant log CSV (one row per control step).
    """

    host: str = "127.0.0.1"
    port: int = 4560
    dt_s: float = 1e-3
    control_period_s: float = 0.01
    duration_s: float = 60.0
    lockstep: bool = False
    speed_factor: float | None = None
    deadline_fraction: float = 0.9
    initial_command: tuple[float, float] = (0.0, 0.0)
    accept_timeout_s: float = 60.0
    command_timeout_s: float = 10.0
    hold_times_s: tuple[float, ...] = ()
    start_gate: bool = False
    log_path: Path | None = None

    @property
    def plant_steps_per_control(self) -> int:
        """Plant steps per control period (validated to be a whole number)."""
        ratio = self.control_period_s / self.dt_s
        n = round(ratio)
        if n < 1 or abs(ratio - n) > 1e-9 * ratio:
            raise ValueError(f"control period {self.control_period_s} s is not a multiple of dt {self.dt_s} s")
        return n

    @property
    def control_steps(self) -> int:
        """Number of control steps of the flight."""
        return round(self.duration_s / self.control_period_s)


@dataclass
class PlantSummary:
    """What the plant measured over one flight (wall-clock latencies, simulated steps)."""

    steps: int = 0
    plant_steps: int = 0
    duration_s: float = 0.0
    wall_s: float = 0.0
    deadline_misses: int = 0
    late_commands: int = 0
    states_sent: int = 0
    commands_received: int = 0
    latency_us: list[float] = field(default_factory=list)
    lockstep: bool = False

    def to_json(self) -> dict[str, Any]:
        """JSON form with latency percentiles in ms and the real-time factor."""
        lat = sorted(self.latency_us)

        def pct(q: float) -> float | None:
            if not lat:
                return None
            return lat[min(len(lat) - 1, round(q * (len(lat) - 1)))] / 1000.0

        return {
            "steps": self.steps,
            "plant_steps": self.plant_steps,
            "duration_s": self.duration_s,
            "wall_s": self.wall_s,
            "realtime_factor": self.duration_s / self.wall_s if self.wall_s > 0 else None,
            "deadline_misses": self.deadline_misses,
            "late_commands": self.late_commands,
            "states_sent": self.states_sent,
            "commands_received": self.commands_received,
            "latency_ms": {"p50": pct(0.5), "p99": pct(0.99), "max": lat[-1] / 1000.0 if lat else None},
            "lockstep": self.lockstep,
        }


class PlantLinkError(RuntimeError):
    """The flight controller did not connect, disconnected, or stopped answering."""


def _listen(host: str, port: int) -> socket.socket:
    srv = socket.socket(socket.AF_INET, socket.SOCK_STREAM)
    srv.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
    srv.bind((host, port))
    srv.listen(1)
    return srv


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
) -> PlantSummary:
    """Serve one flight to one flight controller and return what was measured.

    Parameters
    ----------
    config : PlantConfig
        Addresses, clock and mode.
    stepper : Stepper
        The plant (state x_k at step 0 is the initial state); advanced in place.
    on_ready : callable
        Called with the bound port once the plant listens (readiness for orchestrators).
    hold : callable
        Lockstep hold points (:attr:`PlantConfig.hold_times_s`): called with (step, t_s) and
        returns when the flight may go on.

    Raises
    ------
    PlantLinkError
        When the controller does not connect, disconnects or (lockstep) stops answering.
    """
    dialect = load_dialect()
    n_sub = config.plant_steps_per_control
    n_ctrl = config.control_steps
    srv = _listen(config.host, config.port)
    on_ready(srv.getsockname()[1])
    srv.settimeout(config.accept_timeout_s)
    try:
        conn, _ = srv.accept()
    except TimeoutError as exc:
        raise PlantLinkError(f"no flight controller connected within {config.accept_timeout_s} s") from exc
    finally:
        srv.close()
    link = MavlinkStream(conn, dialect, source_system=SYSTEM_ID_VEHICLE, source_component=COMPONENT_ID_SIMULATOR)
    try:
        return _fly(config, stepper, link, n_sub, n_ctrl, hold)
    finally:
        link.close()


def _fly(
    config: PlantConfig,
    stepper: Stepper,
    link: MavlinkStream,
    n_sub: int,
    n_ctrl: int,
    hold: Callable[[int, float], None],
) -> PlantSummary:
    if link.recv_match("HEARTBEAT", timeout_s=config.accept_timeout_s) is None:
        raise PlantLinkError("the flight controller connected but sent no HEARTBEAT")
    summary = PlantSummary(lockstep=config.lockstep)
    mav = link.mav
    encode_state = mav.hsv_vehicle_state_encode
    sel = selectors.DefaultSelector()
    sel.register(link.sock, selectors.EVENT_READ)
    period_s = config.control_period_s
    pace_s = period_s / config.speed_factor if (config.lockstep and config.speed_factor) else None
    holds = sorted(config.hold_times_s) if config.lockstep else []
    phi, delta_e = config.initial_command
    x = stepper.x
    link.send(
        encode_state(0, 0, stepper.step_index, stepper.t_s, x[0], x[1], x[2], x[3], x[4], x[5], x[6], x[7], x[8],
                     0, STATE_FLAG_INITIAL | (STATE_FLAG_LOCKSTEP if config.lockstep else 0))
    )
    summary.states_sent += 1
    if config.start_gate:
        hold(0, stepper.t_s)
    rows: list[tuple[int, float, float, int, float, float]] = []
    backlog: list[Any] = []
    perf = time.perf_counter
    t0 = perf()
    for k in range(n_ctrl + 1):
        t_s = k * period_s  # t_k exactly as the offline loop computes it (hsv.sim.simulate)
        while holds and holds[0] <= t_s + 1e-9 * period_s:
            holds.pop(0)
            hold(k, t_s)
            t0 = perf() - (k * pace_s if pace_s else 0.0)  # a hold does not count against the pace
        if not config.lockstep:
            _wait_until(t0 + k * period_s)
        elif pace_s:
            _wait_until(t0 + k * pace_s)
        final = k == n_ctrl
        flags = (STATE_FLAG_LOCKSTEP if config.lockstep else 0) | (STATE_FLAG_FINAL if final else 0)
        if any(stepper.saturated):
            flags |= STATE_FLAG_INPUT_SATURATED
        x = stepper.x
        sent_s = perf()
        link.send(
            encode_state(
                round(t_s * 1e6), k, stepper.step_index, t_s, x[0], x[1], x[2], x[3], x[4], x[5], x[6], x[7], x[8],
                summary.deadline_misses, flags,
            )
        )
        summary.states_sent += 1
        if final:
            break
        due_s = None if config.lockstep else t0 + k * period_s + config.deadline_fraction * period_s
        cmd, late = _await_command(link, sel, backlog, k, due_s, config.command_timeout_s, summary)
        if cmd is None:
            summary.deadline_misses += 1
            latency_us = math.nan
            if late is not None:
                phi, delta_e = late.phi, late.delta_e_rad
        else:
            latency_us = (perf() - sent_s) * 1e6
            summary.latency_us.append(latency_us)
            phi, delta_e = cmd.phi, cmd.delta_e_rad
        stepper.advance(phi, delta_e, n_sub)
        rows.append((k, t_s, latency_us, int(cmd is None), phi, delta_e))
    summary.wall_s = perf() - t0
    summary.steps = n_ctrl
    summary.plant_steps = stepper.step_index
    summary.duration_s = stepper.t_s
    sel.close()
    if config.log_path is not None:
        _write_log(config.log_path, rows)
    return summary


def _await_command(
    link: MavlinkStream,
    sel: selectors.BaseSelector,
    backlog: list[Any],
    step: int,
    due_s: float | None,
    timeout_s: float,
    summary: PlantSummary,
) -> tuple[Any, Any]:
    """Return (the command answering ``step`` or None when ``due_s`` passes first, latest late one).

    Commands for earlier steps that arrive late are counted (``late_commands``); in real time
    the latest of them is held when the command of ``step`` misses its deadline. Other messages
    (heartbeats) are ignored.
    """
    perf = time.perf_counter
    limit_s = due_s if due_s is not None else perf() + timeout_s
    late = None
    while True:
        while backlog:
            msg = backlog.pop(0)
            if msg.get_msgId() != MSG_ID_ACTUATOR_COMMAND:
                continue
            summary.commands_received += 1
            if msg.step == step:
                return msg, late
            summary.late_commands += 1
            late = msg
        remaining = limit_s - perf()
        if remaining <= 0:
            if due_s is None:
                raise PlantLinkError(f"no command for step {step} within {timeout_s} s")
            return None, late
        if sel.select(remaining):
            backlog.extend(link.read_available())
            if link.closed:
                raise PlantLinkError(f"the flight controller disconnected at step {step}")


def _write_log(path: Path, rows: list[tuple[int, float, float, int, float, float]]) -> None:
    path.parent.mkdir(parents=True, exist_ok=True)
    with path.open("w", newline="") as fh:
        w = csv.writer(fh)
        w.writerow(["step", "t_s", "latency_us", "deadline_missed", "phi_held", "delta_e_rad_held"])
        for k, t_s, lat, miss, phi, de in rows:
            w.writerow([k, repr(t_s), "" if math.isnan(lat) else f"{lat:.1f}", miss, repr(phi), repr(de)])
