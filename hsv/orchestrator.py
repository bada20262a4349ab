"""``hsv up``: start plant, flight controller and rerun bridge as OS processes, fly, summarise.

Bring-up order, each step waiting for the process's own ``ready`` line (never a fixed sleep):

1. ``hsv plant`` (TCP listener, start gate; in lockstep also a hold at every reference time);
2. ``hsv fc`` (artifact validated, ground-station port, zenoh listener on loopback, plant linked);
3. ``hsv gs bridge`` (connects to the controller's zenoh endpoint, multicast scouting off, sees
   its liveliness token);
4. the ground-station client connects to the controller; the references at t = 0 go out as
   MAVLink commands and the start gate opens.

Lockstep: the plant holds before the first control step at or after each reference time and
``hsv up`` sends that reference then (so the flight is that of :func:`hsv.sim.simulate` to the
bit, whatever the speed). Real time: references go out at their wall-clock times. A scenario's
injections (``[[injection]]``) carry their simulated start time: in lockstep they go out at a hold
like the references, in real time :data:`interfaces.injection.INJECTION_LEAD_S` ahead of it.

The run directory ``runs/<id>/`` (never overwritten) receives ``recording.rrd`` (bridge),
``flight_log.csv`` (every control step, columns of :data:`hsv.sim.CSV_COLUMNS`), ``fc_log.csv``
(the controller's telemetry, :data:`interfaces.topics.TELEMETRY_FIELDS`), ``plant_log.csv``
(latency and deadline per control step), the processes' stderr and ``summary.json``.

Stopping (SIGINT, SIGTERM; docs/service.md): the children run in sessions of their own, so a terminal's
Ctrl-C reaches ``hsv up`` alone, which stops them in order: the plant first (its flight ends at the next
step's boundary, every step it flew logged and answered), then it waits (:attr:`UpOptions.ready_timeout_s`
each) for the controller, which ends on the plant's close and announces the steps, the relay, and the
bridge, which logs them, writes the recording's summary document and compacts it. Then ``flight_log.csv``
and ``summary.json`` (``"interrupted": true``) are written from what they reported and the run directory
is named. A second Ctrl-C stops whatever still runs at once (SIGINT, SIGTERM, SIGKILL, 2 s apart) and still
writes what is there. A child that fails is met the same way (``"error"`` in the summary). The run
directory is named on every exit.
"""

from __future__ import annotations

import math
import selectors
import signal
import subprocess
import sys
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from hsv.children import Child, ChildFailed, free_port, new_run_dir
from hsv.up_stop import wind_down
from hsv.up_summary import up_summary
from interfaces.config_checks import check_choice
from interfaces.errors import UsageError
from interfaces.injection import INJECTION_LEAD_S
from interfaces.topics import (
    DEFAULT_GS_PORT,
    DEFAULT_PLANT_PORT,
    DEFAULT_VIEWER_GRPC_PORT,
    DEFAULT_VIEWER_WEB_PORT,
    DEFAULT_ZENOH_PORT,
)

__all__ = ["FC_IMPLS", "PLANT_LINKS", "Child", "ChildFailed", "Interrupted", "UpOptions", "free_port", "new_run_dir",
           "up"]


class Interrupted(KeyboardInterrupt):
    """SIGINT or SIGTERM of ``hsv up`` (raised by its handlers; ``args[0]``: the signal's name)."""


@dataclass(frozen=True)
class UpOptions:
    """Options of ``hsv up`` (see ``hsv up --help``)."""

    scenario: str = "paper"
    duration_s: float | None = None
    lockstep: bool = False
    speed_factor: float | None = None
    artifact: Path = Path("artifacts/gains-pdt.json")
    runs_dir: Path = Path("runs")
    viewer: str = "web"
    plant_port: int = DEFAULT_PLANT_PORT
    gs_port: int = DEFAULT_GS_PORT
    zenoh_port: int = DEFAULT_ZENOH_PORT
    grpc_port: int = DEFAULT_VIEWER_GRPC_PORT
    web_port: int = DEFAULT_VIEWER_WEB_PORT
    progress: bool = True
    rt_priority: int = 0
    cpu: int | None = None
    fc_cpu: int | None = None
    keep_cpu_awake: bool = False
    ready_timeout_s: float = 120.0
    signing_key_path: str | None = None
    state_timeout_periods: int = 10
    gcs_timeout_s: float = 5.0
    command_timeout_s: float = 10.0
    turbulence: str = "none"
    seed: int = 0
    fc_impl: str = "python"
    """``python`` (zenoh from the controller), ``c`` (the C flight software, zenoh through the relay) or
    ``python-relay`` (the Python controller with its zenoh off, through the relay: the relay's own test)."""
    plant_link: str = "tcp"
    """``tcp``, or ``serial``: the plant link over a pseudo-terminal pair (``hsv pty-pair``)."""
    baud: int = 921600
    web_bind: str = "127.0.0.1"
    """Address of the viewer's web and gRPC servers (``--web-bind``)."""
    viewer_linger_s: float | None = None
    """How long the viewer serves after the flight; None: until Ctrl-C in real time, not at all in lockstep."""


FC_IMPLS = ("python", "c", "python-relay")
PLANT_LINKS = ("tcp", "serial")


def _ensure_artifact(path: Path, progress: bool) -> None:
    if path.exists():
        return
    if progress:
        print(f"hsv up: {path} missing, synthesising the PDT gains ...", file=sys.stderr, flush=True)
    path.parent.mkdir(parents=True, exist_ok=True)
    status = subprocess.call([sys.executable, "-m", "hsv", "design", "synthesize", "--method", "pdt",
                              "--out", str(path)], stdout=subprocess.DEVNULL if not progress else None)
    if status != 0 or not path.exists():
        raise UsageError(f"synthesis of {path} failed (exit status {status})")


def _check_viewer(options: UpOptions) -> None:
    """The viewer's options: its ports free on ``--web-bind`` (else a usage error naming the flag, before anything
    starts), a warning for a non-loopback address."""
    from ground_station.viewer import check_port_free, exposure_warning

    if options.viewer_linger_s is not None and not options.viewer_linger_s >= 0:
        raise UsageError(f"--viewer-linger must be a number of seconds >= 0 (or inf), got {options.viewer_linger_s}")
    if options.viewer not in ("web", "spawn"):
        return
    check_port_free(options.web_bind, options.grpc_port, "--grpc-port")
    if options.viewer == "web":
        check_port_free(options.web_bind, options.web_port, "--web-port")
    if warning := exposure_warning(options.web_bind, "--web-bind"):
        print(f"hsv up: {warning}", file=sys.stderr, flush=True)


def up(options: UpOptions) -> dict[str, Any]:
    """Bring the service up, fly the scenario, shut down, write and return ``summary.json``."""
    from hsv.scenario import ScenarioError, load_scenario

    try:
        scenario = load_scenario(options.scenario)
    except (ScenarioError, OSError) as exc:
        raise UsageError(str(exc)) from exc
    if options.duration_s is not None:
        if not options.duration_s > 0:
            raise UsageError(f"--duration must be positive, got {options.duration_s}")
        scenario = scenario.with_duration(options.duration_s)
    if options.speed_factor is not None and not (options.lockstep and options.speed_factor > 0):
        raise UsageError("--speed-factor needs --lockstep and a positive value")
    check_choice("--fc-impl", options.fc_impl, FC_IMPLS, UsageError)
    check_choice("--plant-link", options.plant_link, PLANT_LINKS, UsageError)
    if options.baud <= 0:
        raise UsageError(f"--baud must be positive, got {options.baud}")
    _check_viewer(options)
    from interfaces.signing_keys import KeyFileError, configured_key_path, load_key

    key_path = configured_key_path(options.signing_key_path)
    try:
        key = load_key(key_path) if key_path is not None else None
    except KeyFileError as exc:
        raise UsageError(str(exc)) from exc
    _ensure_artifact(options.artifact, options.progress)
    run_dir = new_run_dir(options.runs_dir)
    flight = _Flight(options, scenario, run_dir, key_path, key)
    try:
        return flight.run()
    except KeyboardInterrupt as exc:
        return wind_down(flight, signal_name=str(exc.args[0]) if exc.args else "SIGINT")
    except ChildFailed as exc:
        wind_down(flight, error=str(exc))
        raise
    finally:
        flight.stop_all()
        if not flight.run_dir_named:
            print(f"hsv up: run directory {run_dir}", file=sys.stderr, flush=True)


@dataclass(eq=False)
class _Flight:
    """One ``hsv up`` flight: its options and run directory, its children and what they reported."""

    o: UpOptions
    scenario: Any
    run_dir: Path
    key_path: Path | None
    key: bytes | None
    stopped: bool = False
    children: list[Child] = field(default_factory=list)
    link: Any = None
    accepted: int = 0
    refused: int = 0
    injections_accepted: int = 0
    refusals: list[str] = field(default_factory=list)
    interrupted: bool = False
    viewer_url: str | None = None
    done: dict[str, dict[str, Any]] = field(default_factory=dict)
    """The children's ``done`` summaries as they come (plant, fc, relay, bridge)."""
    flying: bool = False
    """The start gate is open (the controller follows the plant's end from then on)."""
    run_dir_named: bool = False
    t_wall0: float = field(default_factory=time.monotonic)
    serial_bytes: dict[str, Any] | None = None

    def _say(self, text: str) -> None:
        if self.o.progress:
            print(f"hsv up: {text}", file=sys.stderr, flush=True)

    @property
    def relayed(self) -> bool:
        """Whether the controller's zenoh side is the relay (``hsv gs relay``)."""
        return self.o.fc_impl != "python"

    def _serial_pair(self) -> tuple[list[str], list[str]]:
        """The plant's and the controller's serial options (a pseudo-terminal pair started here), or none."""
        if self.o.plant_link != "serial":
            return [], []
        pair = Child("pty-pair", ["pty-pair"], self.run_dir)
        self.children.append(pair)
        a, b = pair.wait_event("ready", self.o.ready_timeout_s)["devices"]
        self._say(f"serial plant link: {a} <-> {b} ({self.o.baud} baud; a pseudo-terminal has no line rate)")
        baud = ["--baud", str(self.o.baud)]
        return ["--serial", a, *baud], ["--plant-serial", b, *baud]

    def _start_relay(self, zenoh_ep: str) -> Child | None:
        """The relay of a controller without zenoh, on the endpoint the bridge expects (ready: telemetry asked
        for, alive/fc declared)."""
        if not self.relayed:
            return None
        o = self.o
        relay = Child("relay", ["gs", "relay", "--port", str(o.gs_port), "--artifact", str(o.artifact),
                                "--control-period", repr(self.scenario.control_period_s), "--zenoh-mode", "peer",
                                "--zenoh-listen", zenoh_ep, "--zenoh-connect", "",
                                "--fc-summary", str(self.run_dir / "fc_summary.json"),
                                "--timeout", repr(o.ready_timeout_s),
                                *(["--signing-key", str(self.key_path)] if self.key_path is not None else [])],
                      self.run_dir)
        self.children.append(relay)
        relay.wait_event("ready", o.ready_timeout_s)
        self._say(f"relay ready: the {o.fc_impl} controller's MAVLink telemetry on zenoh {zenoh_ep}")
        return relay

    def _start(self) -> tuple[Child, Child, Child, Child | None]:
        o, sc = self.o, self.scenario
        plant_serial, fc_serial = self._serial_pair()
        source = sc.source if sc.source and Path(sc.source).exists() else o.scenario
        later = sorted({t for t in [*(r.t_s for r in sc.references), *(i.t_s for i in sc.injections)] if t > 1e-9})
        # one level above the controller: on a shared CPU an arriving command preempts its bookkeeping
        plant_priority = o.rt_priority + 1 if o.rt_priority else 0
        pin = ["--cpu", str(o.cpu)] if o.cpu is not None else []
        awake = ["--keep-cpu-awake"] if o.keep_cpu_awake and o.cpu is not None else []
        fc_cpu = o.fc_cpu if o.fc_cpu is not None else o.cpu
        fc_pin = ["--cpu", str(fc_cpu)] if fc_cpu is not None else []
        if awake and fc_cpu != o.cpu:
            fc_pin += awake  # a controller CPU of its own: the plant keeps only its own awake
        plant_argv = ["plant", "--port", str(o.plant_port), "--scenario", str(source), *pin, *awake,
                      "--duration", repr(sc.duration_s), "--start-gate", "--rt-priority", str(plant_priority),
                      "--log", str(self.run_dir / "plant_log.csv"), "--command-timeout", repr(o.command_timeout_s),
                      "--turbulence", o.turbulence, "--seed", str(o.seed), *plant_serial]
        if o.lockstep:
            plant_argv.append("--lockstep")
            if later:
                plant_argv += ["--hold-at", ",".join(repr(t) for t in later)]
            if o.speed_factor:
                plant_argv += ["--speed-factor", repr(o.speed_factor)]
        plant = Child("plant", plant_argv, self.run_dir, stdin=True)
        self.children.append(plant)
        plant.wait_event("ready", o.ready_timeout_s)
        self._say(f"plant ready on {plant_serial[1] if plant_serial else f'127.0.0.1:{o.plant_port}'}")
        zenoh_ep = f"tcp/127.0.0.1:{o.zenoh_port}"
        # the Python controller publishes on zenoh itself; the C one (and python-relay) through the relay
        zenoh = (["--zenoh-mode", "off"] if self.relayed else
                 ["--zenoh-mode", "peer", "--zenoh-listen", zenoh_ep, "--zenoh-connect", ""])
        impl = ["--impl", "c"] if o.fc_impl == "c" else []
        fc = Child("fc", ["fc", *impl, "--artifact", str(o.artifact), "--plant-port", str(o.plant_port),
                          *fc_serial, "--gs-port", str(o.gs_port), "--control-period", repr(sc.control_period_s),
                          *zenoh, "--rt-priority", str(o.rt_priority), *fc_pin,
                          "--state-timeout-periods", str(o.state_timeout_periods),
                          "--gcs-timeout", repr(o.gcs_timeout_s),
                          *(["--signing-key", str(self.key_path)] if self.key_path is not None else []),
                          "--summary", str(self.run_dir / "fc_summary.json"),
                          "--log", str(self.run_dir / "fc_log.csv")], self.run_dir,
                   env={"HSV_FC_IMPL": "c" if o.fc_impl == "c" else "python"})
        self.children.append(fc)
        fc.wait_event("ready", o.ready_timeout_s)
        fc.wait_event("linked", o.ready_timeout_s)
        self._say(f"flight controller ({o.fc_impl}) ready, ground stations on 127.0.0.1:{o.gs_port}")
        relay = self._start_relay(zenoh_ep)
        bridge = Child("bridge", ["gs", "bridge", "--rrd", str(self.run_dir / "recording.rrd"),
                                  "--viewer", o.viewer, "--grpc-port", str(o.grpc_port),
                                  "--web-port", str(o.web_port), "--bind", o.web_bind,
                                  "--viewer-linger", repr(self.viewer_linger_s), "--zenoh-mode", "peer",
                                  "--zenoh-listen", "", "--zenoh-connect", zenoh_ep,
                                  "--fc-wait", repr(o.ready_timeout_s)], self.run_dir)
        self.children.append(bridge)
        ev = bridge.wait_event("ready", o.ready_timeout_s)
        if ev.get("viewer_url"):
            self.viewer_url = ev["viewer_url"]
            self._say(f"rerun viewer: {ev['viewer_url']}")
        return plant, fc, bridge, relay

    def _send_reference(self, ref: Any) -> None:
        results = self.link.set_reference(velocity_ftps=ref.velocity_ftps, altitude_ft=ref.altitude_ft,
                                          rate_limited=self.scenario.rate_limited)
        for res in results:
            if res.accepted:
                self.accepted += 1
            else:
                self.refused += 1
                self.refusals.append(f"t = {ref.t_s} s: {res.result_name} {res.reason}")
        self._say(f"reference t = {ref.t_s:g} s: V = {ref.velocity_ftps:g} ft/s, H = {ref.altitude_ft:g} ft -> "
                  + ", ".join(r.result_name for r in results))

    def _send_injection(self, inj: Any) -> None:
        res = self.link.command(inj.command, inj.params)
        if res.accepted:
            self.injections_accepted += 1
        else:
            self.refusals.append(f"injection t = {inj.t_s} s: {res.result_name} {res.reason}")
        self._say(f"injection t = {inj.t_s:g} s: {inj.kind} -> {res.result_name}")

    def _send_due(self, refs: list[Any], injections: list[Any], t_s: float) -> None:
        """Send the references and injections scheduled at or before ``t_s`` (an injection carries its own
        start time, so it may go out ahead of it)."""
        tol = 1e-9 * max(1.0, t_s)
        while refs and refs[0].t_s <= t_s + tol:
            self._send_reference(refs.pop(0))
        while injections and injections[0].t_s <= t_s + tol:
            self._send_injection(injections.pop(0))

    def run(self) -> dict[str, Any]:
        from ground_station.client import GroundStationLink

        o, sc = self.o, self.scenario
        plant, fc, bridge, relay = self._start()
        self.link = GroundStationLink("127.0.0.1", o.gs_port, connect_timeout_s=o.ready_timeout_s,
                                      signing_key=self.key)
        refs = list(sc.references)
        injections = list(sc.injections)
        self._send_due(refs, injections, 0.0)
        plant.wait_event("hold", o.ready_timeout_s)  # the start gate
        plant.send_line()
        self.flying = True
        t_flight0 = time.monotonic()
        self._say(f"flying '{sc.name}' for {sc.duration_s:g} s ({'lockstep' if o.lockstep else 'real time'})")
        self.done["plant"] = p = self._fly(plant, refs, injections, t_flight0)["summary"]
        self.done["fc"] = f = fc.wait_event("done", o.ready_timeout_s)["summary"]
        # said when the flight is over, before the logs are merged (seconds for a long flight)
        rtf = p["realtime_factor"]
        self._say(f"done: {p['steps']} steps, real-time factor {'-' if rtf is None else f'{rtf:.1f}'}, "
                  f"deadline misses {p['deadline_misses']}, switches {f['switches']}; {self.run_dir}")
        if relay is not None:
            self.done["relay"] = relay.wait_event("done", o.ready_timeout_s)["summary"]
        self.done["bridge"] = b = bridge.wait_event("done", o.ready_timeout_s)["summary"]
        if (c := b.get("compaction")) is not None:
            self._say(f"recording compacted: {c['chunks_before']} -> {c.get('chunks_after', c.get('error'))} chunks")
        self.link.close()
        self.link = None
        self.serial_bytes = serial_bytes = self._stop_serial_pair()
        for child in self.children:
            if child is not bridge or not self.viewer_linger_s:
                child.proc.wait(timeout=o.ready_timeout_s)
        summary = up_summary(self, p, f, b, time.monotonic() - self.t_wall0, self.done.get("relay"), serial_bytes)
        self._linger(bridge)
        return summary

    @property
    def viewer_linger_s(self) -> float:
        """Seconds the bridge's viewer serves after the flight (``inf``: until Ctrl-C)."""
        if self.o.viewer not in ("web", "spawn"):
            return 0.0
        if self.o.viewer_linger_s is not None:
            return self.o.viewer_linger_s
        return 0.0 if self.o.lockstep else math.inf

    def _linger(self, bridge: Child) -> None:
        """While the viewer serves after the flight (summary written): wait for the bridge's end, or Ctrl-C."""
        if bridge.proc.poll() is not None:
            return
        until = "Ctrl-C" if math.isinf(self.viewer_linger_s) else f"{self.viewer_linger_s:g} s or Ctrl-C"
        print(f"hsv up: flight over, summary in {self.run_dir}; the viewer serves {self.viewer_url or ''} "
              f"until {until}", file=sys.stderr, flush=True)
        try:
            bridge.proc.wait()
        except KeyboardInterrupt:
            self.stop_all()

    def _stop_serial_pair(self) -> dict[str, Any] | None:
        """Stop the pseudo-terminal pair (it copies until told) and return what it carried each way."""
        pair = next((c for c in self.children if c.name == "pty-pair"), None)
        if pair is None:
            return None
        pair.proc.send_signal(signal.SIGINT)
        done = pair.wait_event("done", self.o.ready_timeout_s)
        return {"plant_to_fc": done["bytes"]["a_to_b"], "fc_to_plant": done["bytes"]["b_to_a"],
                "baud": self.o.baud}

    def _fly(self, plant: Child, refs: list[Any], injections: list[Any], t_flight0: float) -> dict[str, Any]:
        o, sc = self.o, self.scenario
        sel = selectors.DefaultSelector()
        sel.register(self.link.stream.sock, selectors.EVENT_READ)
        next_beat = time.monotonic() + 1.0
        last_status: Any = None
        while True:
            timeout = 0.2
            if not o.lockstep and refs:
                timeout = max(0.0, min(timeout, t_flight0 + refs[0].t_s - time.monotonic()))
            if not o.lockstep and injections:
                timeout = max(0.0, min(timeout, t_flight0 + injections[0].t_s - INJECTION_LEAD_S - time.monotonic()))
            ev = plant.next_event(timeout)
            if ev is not None:
                kind = ev.get("event")
                if kind == "hold":
                    self._send_due(refs, injections, ev["t_s"])
                    plant.send_line()
                elif kind == "done":
                    return ev
                elif kind in ("exit", "failed"):
                    if isinstance(ev.get("summary"), dict):
                        self.done["plant"] = ev["summary"]  # what it flew, for the summary of the failed run
                    raise ChildFailed(f"plant {kind}: {ev} ({plant.tail()})")
            now = time.monotonic()
            if not o.lockstep:
                while refs and now >= t_flight0 + refs[0].t_s:
                    self._send_reference(refs.pop(0))
                while injections and now >= t_flight0 + injections[0].t_s - INJECTION_LEAD_S:
                    self._send_injection(injections.pop(0))
            for msg in self._drain(sel):
                if msg.get_type() == "HSV_CONTROLLER_STATUS":
                    last_status = msg
            if now >= next_beat:
                next_beat = now + 1.0
                self.link.send_heartbeat()
                if last_status is not None:
                    s = last_status
                    self._say(f"t = {s.time_usec / 1e6:7.2f}/{sc.duration_s:g} s  V = {s.sched_velocity_ftps:8.2f} "
                              f"ft/s  H = {s.sched_altitude_ft:9.2f} ft  mode {s.mode}  "
                              f"misses {s.deadline_misses}")

    def _drain(self, sel: selectors.BaseSelector) -> list[Any]:
        out: list[Any] = []
        while sel.select(0):
            msgs = self.link.stream.read_available()
            out.extend(msgs)
            if self.link.stream.closed or not msgs:
                break
        return out

    def stop_all(self, timeout_s: float = 10.0) -> None:
        """Stop every child still running (SIGINT, SIGTERM, SIGKILL, ``timeout_s`` apart), the last started first."""
        if self.stopped:
            return
        self.stopped = True
        if self.link is not None:
            self.link.close()
            self.link = None
        for child in reversed(self.children):
            child.stop(timeout_s)
