"""What the plant process is told and what it records: its configuration, its summary, its log.

Kept apart from the process loop (:mod:`plant_sim.process`) so that the loop reads on its own.
"""

from __future__ import annotations

import dataclasses
import math
import time
from array import array
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from interfaces.csv_log import CsvLog
from interfaces.frames import LinkReport
from interfaces.percentiles import percentiles
from interfaces.topics import DEFAULT_PLANT_PORT


@dataclass(frozen=True)
class PlantConfig:
    """Configuration of the plant process.

    Parameters
    ----------
    host, port : str, int
        TCP listen address for the flight controller (PX4's simulator port 4560; 0 picks one).
    serial_device : str
        When set, the link is this serial device instead of the TCP listener
        (:class:`interfaces.serial_link.SerialPort`): the same MAVLink byte stream and handshake
        (the plant opens the device and waits for the controller's HEARTBEAT).
    baud : int
        Line rate of ``serial_device`` (8N1).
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
        Wall-clock failsafe timeouts: waiting for the controller to connect (also a restarted one),
        and (lockstep) for one command. Lockstep: after ``command_timeout_s`` without the command
        (or at once when the controller disconnects) the controller is declared lost, the vehicle
        stays frozen in simulated time and the plant waits up to ``accept_timeout_s`` for a
        controller to re-join (:data:`STATE_FLAG_RESUME`).
    hold_periods, trim_after_periods : int
        Real time: after ``hold_periods`` consecutive steps without a command the controller is
        declared lost (a ``failsafe`` event); the last command is held for ``trim_after_periods``
        consecutive missed steps, then the trim command (``initial_command``) is applied.
    max_lag_periods : int
        Real time: when the plant itself fell more than this many periods behind its schedule
        (it was stopped or starved), the schedule is re-anchored at now (a ``clock_slip``) instead
        of rushing through the missed steps without commands.
    signing_key : bytes or None
        Sign the plant link (:data:`interfaces.signing.STRICT_POLICY`, both directions).
    hold_times_s : tuple of float
        Lockstep only: before sending the first control step with ``t >= T`` for each T, call the
        ``hold`` callback (``hsv up`` changes the reference there, so the flight does not depend on
        wall-clock timing).
    start_gate : bool
        Both modes: after the initial state, call ``hold`` once before step 0 (``hsv up`` waits
        there until every process is ready and the references of t = 0 are set).
    log_path : Path or None
        Plant log CSV (one row per control step).
    rt_priority : int
        SCHED_FIFO priority of the stepping thread (0: normal scheduling), set when the flight
        starts (:func:`interfaces.realtime.enter_realtime`).
    cpu : int or None
        CPU the stepping thread is pinned to (None: not pinned).
    keep_cpu_awake : bool
        With ``cpu``: keep that CPU from halting between steps for the flight
        (:func:`interfaces.realtime.keep_cpu_awake`; the controller pinned there profits too).
    spin_s : float
        Lockstep: poll the controller's socket this long before blocking on it while a command is
        awaited (the wake-up from a blocking wait is a large part of a lockstep step's IPC on a
        virtual machine). Real time never spins: pinned with the controller, the plant (one
        priority above it) would keep it from computing the answer. 0 never spins.
    """

    host: str = "127.0.0.1"
    port: int = DEFAULT_PLANT_PORT
    serial_device: str = ""
    baud: int = 921600
    dt_s: float = 1e-3
    control_period_s: float = 0.01
    duration_s: float = 60.0
    lockstep: bool = False
    speed_factor: float | None = None
    deadline_fraction: float = 0.9
    initial_command: tuple[float, float] = (0.0, 0.0)
    accept_timeout_s: float = 60.0
    command_timeout_s: float = 10.0
    hold_periods: int = 5
    trim_after_periods: int = 20
    max_lag_periods: int = 10
    signing_key: bytes | None = field(default=None, repr=False)
    hold_times_s: tuple[float, ...] = ()
    start_gate: bool = False
    log_path: Path | None = None
    rt_priority: int = 0
    cpu: int | None = None
    keep_cpu_awake: bool = False
    spin_s: float = 1e-3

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
    """What the plant measured over one flight (wall-clock latencies, simulated steps).

    ``wall_s`` is the wall time from the first control step to the last, holds included; ``hold_wall_s`` the
    part of it spent in lockstep holds (:attr:`PlantConfig.hold_times_s`, the start gate before the first step
    is not in either); the real-time factor is ``duration_s / wall_s``.
    """

    steps: int = 0
    plant_steps: int = 0
    duration_s: float = 0.0
    wall_s: float = 0.0
    hold_wall_s: float = 0.0
    deadline_misses: int = 0
    late_commands: int = 0
    states_sent: int = 0
    commands_received: int = 0
    latency_us: array[float] = field(default_factory=lambda: array("d"))
    lockstep: bool = False
    held_steps: int = 0
    trim_steps: int = 0
    controller_losses: int = 0
    rejoins: int = 0
    clock_slips: int = 0
    gaps: list[dict[str, Any]] = field(default_factory=list)
    link: LinkReport = field(default_factory=dict)
    interrupted: bool = False
    end_reason: str = ""
    injections: dict[str, int] = field(default_factory=dict)
    """Injections applied, commands a link drop discarded, states it kept from the controller."""
    final_state: list[float] = field(default_factory=list)
    """The state at ``duration_s`` (after the last step flown; ``hsv up`` rebuilds an interrupted flight with it)."""

    def to_json(self) -> dict[str, Any]:
        """JSON form: every field, with the latencies as percentiles in ms and the real-time factor."""
        d = dataclasses.asdict(self)
        d["latency_ms"] = percentiles(d.pop("latency_us"), divide_by=1000.0, mean=True)
        d["realtime_factor"] = self.duration_s / self.wall_s if self.wall_s > 0 else None
        return d


class StopRequest:
    """SIGINT/SIGTERM of the plant process: the flight ends at the next control step's boundary.

    :meth:`handler` (installed by ``hsv plant`` for both signals) records the request; the loop of
    :func:`plant_sim.process.run_plant` reads :attr:`requested` before each step, so the flight stops
    with every step it flew applied, logged and answered (never half a step). Where the plant waits
    with no step under way (for the controller to connect or re-join, in a hold), :attr:`interruptible`
    is set and the handler raises :class:`KeyboardInterrupt` at once.
    """

    def __init__(self) -> None:
        self.requested = False
        self.signal_name = ""
        self.interruptible = True
        """True outside the stepping loop and inside its waits without a step under way."""

    def handler(self, signum: int, frame: object) -> None:
        """The signal handler (``signal.signal(SIGINT, stop.handler)``)."""
        import signal

        self.requested = True
        self.signal_name = signal.Signals(signum).name
        if self.interruptible:
            raise KeyboardInterrupt

    def wait(self, wait: Callable[..., None], *args: Any) -> None:
        """``wait(*args)``, a wait with no step under way (a hold, a controller re-joining): interruptible."""
        self.interruptible = True
        try:
            if self.requested:
                raise KeyboardInterrupt
            wait(*args)
        finally:
            self.interruptible = False


class PlantLog(CsvLog):
    """The plant log (:class:`interfaces.csv_log.CsvLog`): one row per control step."""

    def __init__(self, path: Path) -> None:
        super().__init__(path, ["step", "t_s", "latency_us", "deadline_missed", "phi_held", "delta_e_rad_held",
                                "controller_gap_s", "u_gust_ftps", "w_gust_ftps", "injection"])

    def write(self, k: int, t_s: float, lat: float, miss: int, phi: float, de: float, gap: str,
              gust: tuple[float, ...], injection: int = 0) -> None:
        """One control step: the command held over it (after injected faults), the gust, the injection bits."""
        self.write_row([k, repr(t_s), "" if math.isnan(lat) else f"{lat:.1f}", miss, repr(phi), repr(de), gap,
                        repr(gust[0]), repr(gust[1]), injection])
        self.flush_due(time.monotonic())
