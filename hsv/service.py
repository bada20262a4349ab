"""``hsv plant``, ``hsv fc``, ``hsv router``: the processes of the real-time service (``hsv up``: :mod:`hsv.up_cli`).

``hsv plant``, ``hsv fc`` and ``hsv gs bridge`` each run one process, configured by flags and
environment variables (``HSV_*``, used by docker-compose); they print one JSON object per line on
stdout for orchestrators (``ready``, ``linked``, ``hold``, ``done``) and log to stderr. ``hsv up``
starts them as separate OS processes on loopback, waits for each to say it is ready, flies a
scenario whose reference schedule goes through the ground-station client as MAVLink commands,
and writes ``runs/<id>/`` (see :func:`up`).

Heavy imports (numpy, rerun, zenoh, design) happen inside the handlers; ``hsv fc`` never loads
cvxpy or ``design``.
"""

from __future__ import annotations

import argparse
import json
import os
import sys
from pathlib import Path
from typing import Any

from interfaces.errors import UsageError
from interfaces.signing_keys import add_signing_key_argument
from interfaces.topics import DEFAULT_GS_PORT, DEFAULT_PLANT_PORT, DEFAULT_VEHICLE, LOCAL_ZENOH_ENDPOINT

DEFAULT_ARTIFACT = Path("artifacts/gains-pdt.json")


def _cpu(text: str) -> int | None:
    """A CPU number for ``--cpu`` ("" = not pinned)."""
    if text == "":
        return None
    try:
        cpu = int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"a CPU number, got {text!r}") from None
    if cpu < 0 or cpu not in os.sched_getaffinity(0):
        raise argparse.ArgumentTypeError(f"CPU {cpu} is not available here (available: "
                                         f"{sorted(os.sched_getaffinity(0))})")
    return cpu


def _check_keep_cpu_awake(args: argparse.Namespace) -> None:
    """``--keep-cpu-awake`` keeps the CPU of ``--cpu`` awake: a usage error without one."""
    if args.keep_cpu_awake and args.cpu is None:
        raise UsageError("--keep-cpu-awake needs --cpu (the CPU to keep awake)")


def _add_keep_cpu_awake(p: argparse.ArgumentParser) -> None:
    """``--keep-cpu-awake`` of ``hsv up``, ``hsv plant`` and ``hsv fc`` (:func:`interfaces.realtime.keep_cpu_awake`)."""
    p.add_argument("--keep-cpu-awake", action="store_true", default=_env("HSV_KEEP_CPU_AWAKE", "0") == "1",
                   help="with --cpu: a SCHED_IDLE busy loop keeps that CPU from halting between steps (on a virtual "
                        "machine the wake-up from a halt costs most of the step's latency; it takes no time from "
                        "other tasks)")


def _add_loop_scheduling(p: argparse.ArgumentParser) -> None:
    """The loop's scheduling in ``hsv plant`` and ``hsv fc``.

    ``--rt-priority``, ``--cpu``, ``--keep-cpu-awake`` and ``--spin-us`` (how long the loop polls before it blocks).
    """
    p.add_argument("--rt-priority", type=int, default=int(_env("HSV_RT_PRIORITY", "0")),
                   help="run at SCHED_FIFO priority N (needs CAP_SYS_NICE; 0 = normal scheduling)")
    p.add_argument("--cpu", type=_cpu, default=_env("HSV_LOOP_CPU", ""),
                   help="pin the loop thread to this CPU (plant and controller on the same one: no cross-CPU "
                        "wake-up per step; default: $HSV_LOOP_CPU, unpinned)")
    _add_keep_cpu_awake(p)
    p.add_argument("--spin-us", type=float, default=float(_env("HSV_SPIN_US", "1000")),
                   help="lockstep: poll the link this long before blocking while the other process answers (real "
                        "time never spins); 0: always block (default: $HSV_SPIN_US or 1000)")


def _add_plant_endpoint(p: argparse.ArgumentParser, prefix: str, serial_help: str) -> None:
    """The plant link's ends, ``hsv plant`` (``prefix`` "") and ``hsv fc`` ("plant-"): ``--{prefix}host``,
    ``--{prefix}port``, ``--{prefix}serial`` (help ``serial_help``) and ``--baud``, from the same $HSV_PLANT_*."""
    p.add_argument(f"--{prefix}host", default=_env("HSV_PLANT_HOST", "127.0.0.1"))
    p.add_argument(f"--{prefix}port", type=int, default=int(_env("HSV_PLANT_PORT", str(DEFAULT_PLANT_PORT))))
    p.add_argument(f"--{prefix}serial", metavar="DEVICE", default=_env("HSV_PLANT_SERIAL", ""), help=serial_help)
    _add_baud(p)


def _add_baud(p: argparse.ArgumentParser) -> None:
    """``--baud`` of ``hsv plant --serial`` and ``hsv fc --plant-serial`` (both ends must agree)."""
    p.add_argument("--baud", type=int, default=int(_env("HSV_PLANT_BAUD", "921600")),
                   help="serial line rate, 8N1 (default: $HSV_PLANT_BAUD or 921600: 100 Hz with room, not 1 kHz; "
                        "docs/service.md)")


def _spin_s(args: argparse.Namespace) -> float:
    if not (args.spin_us >= 0 and args.spin_us < 1e6):
        raise UsageError(f"--spin-us must be in [0, 1e6), got {args.spin_us}")
    return float(args.spin_us) * 1e-6


def _env(name: str, default: str) -> str:
    return os.environ.get(name, default)


def _emit(event: dict[str, Any]) -> None:
    print(json.dumps(event, sort_keys=True), flush=True)




def _signing_key(args: argparse.Namespace, attr: str = "signing_key") -> bytes | None:
    """The configured signing key; a bad key file is exit 2.

    ``signing_key``: ``--signing-key`` or ``$HSV_SIGNING_KEY`` (ground-station commands);
    ``plant_signing_key``: ``--plant-signing-key`` or ``$HSV_PLANT_SIGNING_KEY`` (the plant link).
    """
    from interfaces.signing_keys import PLANT_SIGNING_KEY_ENV, SIGNING_KEY_ENV, KeyFileError, load_configured_key

    environ = None
    if attr == "plant_signing_key":
        environ = {SIGNING_KEY_ENV: os.environ.get(PLANT_SIGNING_KEY_ENV, "")}
    try:
        return load_configured_key(getattr(args, attr, None), environ)
    except KeyFileError as exc:
        raise UsageError(str(exc)) from exc


def _on_stop_signals(handler: Any) -> None:
    """SIGINT and SIGTERM (also when started in the background, where a shell ignores SIGINT) both call
    ``handler``: the process ends its flight where nothing is half done, writes its log and summary, prints its
    ``done`` line and exits 130 (docs/service.md, "Stopping")."""
    import signal

    signal.signal(signal.SIGTERM, handler)
    signal.signal(signal.SIGINT, handler)


# ---------------------------------------------------------------------------------------- plant


def _load_scenario(name: str, duration_s: float | None) -> Any:
    from hsv.scenario import ScenarioError, load_scenario

    try:
        scenario = load_scenario(name)
    except (ScenarioError, OSError) as exc:
        raise UsageError(str(exc)) from exc
    if duration_s is not None:
        if not duration_s > 0:
            raise UsageError(f"--duration must be positive, got {duration_s}")
        scenario = scenario.with_duration(duration_s)
    return scenario


def _add_turbulence(p: argparse.ArgumentParser) -> None:
    """``--turbulence LEVEL --seed K``: the plant flies Dryden gusts (those of ``hsv sim`` with the same seed)."""
    p.add_argument("--turbulence", default=_env("HSV_TURBULENCE", "none"),
                   help="Dryden turbulence the plant flies: none, light, moderate, severe or an intensity in ft/s "
                        "(default: $HSV_TURBULENCE or none; logged in plant_log.csv)")
    p.add_argument("--seed", type=int, default=int(_env("HSV_TURBULENCE_SEED", "0")),
                   help="turbulence seed (the gusts of hsv sim --seed K and of campaign run 0 of seed K)")


def cmd_plant(args: argparse.Namespace) -> int:
    """``hsv plant``: serve one flight to one flight controller."""
    from hsv.scenario import initial_trim
    from plant_sim.params import default_vehicle
    from plant_sim.plant_io import PlantConfig, PlantSummary, StopRequest
    from plant_sim.process import PlantLinkError, run_plant
    from plant_sim.stepper import PlantStepper

    scenario = _load_scenario(args.scenario, args.duration)
    x0, u0 = initial_trim(scenario, default_vehicle())  # as hsv sim
    try:
        holds = tuple(float(t) for t in args.hold_at.split(",") if t.strip()) if args.hold_at else ()
    except ValueError as exc:
        raise UsageError(f"--hold-at must be comma-separated seconds, got {args.hold_at!r}") from exc
    if args.speed_factor is not None and not args.speed_factor > 0:
        raise UsageError(f"--speed-factor must be positive, got {args.speed_factor}")
    if args.baud <= 0:
        raise UsageError(f"--baud must be positive, got {args.baud}")
    config = PlantConfig(
        host=args.host, port=args.port, serial_device=args.serial, baud=args.baud, dt_s=scenario.plant_dt_s,
        control_period_s=scenario.control_period_s,
        duration_s=scenario.duration_s, lockstep=args.lockstep, speed_factor=args.speed_factor,
        deadline_fraction=args.deadline_fraction, initial_command=u0, hold_times_s=holds,
        start_gate=args.start_gate, log_path=Path(args.log) if args.log else None,
        accept_timeout_s=args.accept_timeout, command_timeout_s=args.command_timeout,
        hold_periods=args.hold_periods, trim_after_periods=args.trim_after_periods,
        signing_key=_signing_key(args, "plant_signing_key"), rt_priority=args.rt_priority, cpu=args.cpu,
        keep_cpu_awake=args.keep_cpu_awake, spin_s=_spin_s(args),
    )
    _check_keep_cpu_awake(args)
    for name in ("command_timeout", "accept_timeout"):
        if not getattr(args, name) > 0:
            raise UsageError(f"--{name.replace('_', '-')} must be positive, got {getattr(args, name)}")
    from hsv.sim import turbulence_gust

    try:
        gust = turbulence_gust(args.turbulence, args.seed, scenario, scenario.control_period_s)
    except ValueError as exc:
        raise UsageError(str(exc)) from exc
    stepper = PlantStepper(default_vehicle(), dt_s=scenario.plant_dt_s, x0=x0, disturbance=scenario.disturbance_fn(),
                           gust=gust)

    def hold(step: int, t_s: float) -> None:
        _emit({"event": "hold", "step": step, "t_s": t_s})
        if not sys.stdin.readline():
            raise PlantLinkError("stdin closed during a hold")

    summary = PlantSummary()
    stop = StopRequest()
    _on_stop_signals(stop.handler)
    try:
        run_plant(config, stepper, on_ready=lambda port: _emit({"event": "ready", "port": port,
                                                                **({"serial": args.serial} if args.serial else {})}),
                  hold=hold, on_event=_emit, summary=summary, stop=stop)
    except PlantLinkError as exc:
        print(f"hsv plant: {exc}", file=sys.stderr)
        summary.end_reason = str(exc)
        _emit({"event": "failed", "reason": str(exc), "summary": summary.to_json()})
        return 1
    except KeyboardInterrupt:
        summary.interrupted = True
        summary.end_reason = "interrupted"
        _emit({"event": "done", "summary": summary.to_json()})
        return 130
    finally:
        _write_summary(args.summary, {"process": "plant", "scenario": scenario.name, **summary.to_json()})
    _emit({"event": "done", "summary": summary.to_json()})
    return 130 if summary.interrupted else 0


def _write_summary(path: str, doc: dict[str, Any]) -> None:
    """Write a process's summary JSON atomically (``--summary``; nothing when empty), on every exit."""
    if not path:
        return
    import json
    import os

    target = Path(path)
    target.parent.mkdir(parents=True, exist_ok=True)
    tmp = target.with_name(f".{target.name}.{os.getpid()}.tmp")
    tmp.write_text(json.dumps(doc, indent=2, sort_keys=True, default=str) + "\n")
    tmp.replace(target)


# ------------------------------------------------------------------------------- flight controller


def cmd_fc(args: argparse.Namespace) -> int:
    """``hsv fc``: load and validate the artifact, fly one flight, serve ground stations."""
    from flight_controller.controller import ControllerConfig, SwitchedLPVController, controller_description
    from flight_controller.fc_config import FlightControllerConfig
    from flight_controller.process import FlightControllerProcess, stop_handler
    from interfaces.artifact import ArtifactError, load_artifact
    from interfaces.topics import split_endpoints

    impl = "python" if args.impl == "python-relay" else args.impl  # hsv up's relay flight runs the Python one
    if impl not in ("python", "c"):
        raise UsageError(f"--impl must be python or c, got {args.impl!r}")
    from hsv.fsw.launch import check_options, run_c

    if impl == "c":
        return run_c(args)  # execs build/fsw/hsv-fc: returns only on a refusal
    check_options(args)  # the same checks, the same messages, for both controllers
    try:
        artifact = load_artifact(args.artifact)
    except (ArtifactError, OSError) as exc:
        raise UsageError(str(exc)) from exc
    controller = SwitchedLPVController(artifact, ControllerConfig(control_period_s=args.control_period))
    env = artifact.partitions.envelope
    description = controller_description(artifact, args.control_period)
    config = FlightControllerConfig(
        plant_host=args.plant_host, plant_port=args.plant_port, plant_serial=args.plant_serial, plant_baud=args.baud,
        gs_host=args.gs_host, gs_port=args.gs_port,
        vehicle=args.vehicle, zenoh_mode="" if args.zenoh_mode == "off" else args.zenoh_mode,
        zenoh_listen=split_endpoints(args.zenoh_listen), zenoh_connect=split_endpoints(args.zenoh_connect),
        envelope=env, dwell_required_s=controller.rule.dwell_for, control_period_s=args.control_period,
        log_path=Path(args.log) if args.log else None, description=description,
        start_latitude_deg=args.start_lat, start_longitude_deg=args.start_lon, start_heading_deg=args.start_heading,
        connect_timeout_s=args.connect_timeout, signing_key=_signing_key(args),
        plant_signing_key=_signing_key(args, "plant_signing_key"),
        state_timeout_periods=args.state_timeout_periods, lockstep_state_timeout_s=args.lockstep_state_timeout,
        gcs_timeout_s=args.gcs_timeout, plant_timeout_s=args.plant_timeout, zenoh_lease_ms=args.zenoh_lease_ms,
        rt_priority=args.rt_priority, cpu=args.cpu, keep_cpu_awake=args.keep_cpu_awake, spin_s=_spin_s(args),
    )
    process = FlightControllerProcess(config, controller, emit=_emit)
    _on_stop_signals(stop_handler(process))
    try:
        summary = process.run()
    except ConnectionError as exc:
        print(f"hsv fc: {exc}", file=sys.stderr)
        return 1
    except KeyboardInterrupt:
        process.summary.end_reason = process.summary.end_reason or "interrupted"
        return 130
    finally:
        _write_summary(args.summary, {"process": "fc", "method": artifact.method, **process.summary.to_json()})
    if summary.end_reason == "interrupted":
        return 130
    return 0 if summary.end_reason in ("flight complete", "plant disconnected") else 1


# ------------------------------------------------------------------------------- ground station


def cmd_router(args: argparse.Namespace) -> int:
    """``hsv router``: a zenoh router in pure Python (split deployments without the eclipse/zenoh image).

    With the ``HSV_ZENOH_*`` credentials (:mod:`interfaces.zenoh_auth`) it listens on ``tls/`` endpoints only
    and admits only sessions with a certificate of the CA (and a user of its dictionary).
    """
    import signal
    import threading

    from interfaces.topics import split_endpoints, zenoh_config_entries
    from interfaces.zenoh_auth import ZenohConnectError, open_session

    entries = zenoh_config_entries(mode="router", listen=split_endpoints(args.listen))  # HSV_ZENOH_* credentials
    try:
        session: Any = open_session(entries)  # zenoh's Python objects are untyped
    except ZenohConnectError as exc:
        print(f"hsv router: {exc}", file=sys.stderr)
        return 1
    stop = threading.Event()
    for sig in (signal.SIGINT, signal.SIGTERM):
        signal.signal(sig, lambda *_: stop.set())
    _emit({"event": "ready", "listen": args.listen})
    stop.wait()
    session.close()
    return 0


# ------------------------------------------------------------------------------------ registration


def _add_failsafe_timeouts(p: argparse.ArgumentParser, *, fc: bool, plant: bool) -> None:
    """The failsafe timeouts (docs/security.md); ``hsv up`` passes them on to its children."""
    if fc:
        p.add_argument("--state-timeout-periods", type=int, default=10,
                       help="real time: controller failsafe after N control periods without a plant state")
        p.add_argument("--gcs-timeout", type=float, default=5.0,
                       help="ground station lost after S s without an (authenticated) message (5 heartbeats)")
    if plant:
        p.add_argument("--command-timeout", type=float, default=10.0,
                       help="lockstep: controller lost after S wall seconds without its command")
    if plant and not fc:
        p.add_argument("--hold-periods", type=int, default=5,
                       help="real time: controller lost after N periods without a command (last one holds)")
        p.add_argument("--trim-after-periods", type=int, default=20,
                       help="real time: after N periods without a command the trim command is applied")


def _add_zenoh(p: argparse.ArgumentParser, *, mode: str, listen: str, connect: str) -> None:
    p.add_argument("--vehicle", default=_env("HSV_VEHICLE", DEFAULT_VEHICLE), help="vehicle name in zenoh keys")
    p.add_argument("--zenoh-mode", default=_env("HSV_ZENOH_MODE", mode), choices=["peer", "client", "off"],
                   help="zenoh session mode ('off' disables zenoh)")
    p.add_argument("--zenoh-listen", default=_env("HSV_ZENOH_LISTEN", listen),
                   help="comma-separated zenoh listen endpoints (tcp/HOST:PORT)")
    p.add_argument("--zenoh-connect", default=_env("HSV_ZENOH_CONNECT", connect),
                   help="comma-separated zenoh connect endpoints (tcp/HOST:PORT; a router in compose)")


def register(sub: Any) -> None:
    """Add ``plant``, ``fc`` and ``router`` to the top-level subparsers (``up``: :mod:`hsv.up_cli`)."""
    scenario_default = _env("HSV_SCENARIO", "paper")

    p = sub.add_parser("plant", help=f"run the plant simulator process (clock owner, TCP {DEFAULT_PLANT_PORT})")
    _add_plant_endpoint(p, "", "the controller's link on this serial device instead of the TCP listener (the same "
                              "MAVLink stream; the controller's HEARTBEAT opens it; default: $HSV_PLANT_SERIAL, TCP)")
    p.add_argument("--scenario", default=scenario_default)
    p.add_argument("--duration", type=float, default=float(_env("HSV_DURATION", "0")) or None,
                   help="cut the flight to S simulated seconds (default: $HSV_DURATION, else the scenario's)")
    p.add_argument("--lockstep", action="store_true", default=_env("HSV_LOCKSTEP", "0") == "1")
    p.add_argument("--speed-factor", type=float, default=None)
    p.add_argument("--deadline-fraction", type=float, default=0.9,
                   help="real time: a command is on time within this fraction of the period")
    p.add_argument("--hold-at", default="", help="lockstep: comma-separated times to hold at (stdin releases)")
    p.add_argument("--start-gate", action="store_true", help="hold before step 0 until a line arrives on stdin")
    p.add_argument("--accept-timeout", type=float, default=600.0, help="wait this long for the controller")
    p.add_argument("--log", default=_env("HSV_PLANT_LOG", ""), help="plant log CSV (one row per control step)")
    _add_loop_scheduling(p)
    p.add_argument("--plant-signing-key", metavar="PATH", default=None,
                   help="sign the plant link with this key (default: $HSV_PLANT_SIGNING_KEY; none: unsigned)")
    _add_turbulence(p)
    p.add_argument("--summary", default=_env("HSV_PLANT_SUMMARY", ""),
                   help="write the plant's summary JSON here at exit, also on SIGTERM (default: $HSV_PLANT_SUMMARY)")
    _add_failsafe_timeouts(p, fc=False, plant=True)
    p.set_defaults(handler=cmd_plant)

    p = sub.add_parser("fc", help=f"run the flight controller process (GS on TCP {DEFAULT_GS_PORT})")
    p.add_argument("--artifact", default=_env("HSV_ARTIFACT", str(DEFAULT_ARTIFACT)))
    p.add_argument("--impl", default=_env("HSV_FC_IMPL", "python"),
                   help="python (flight_controller/) or c (the C flight software, build/fsw/hsv-fc, built when "
                        "missing; the same flags, ports and keys, no zenoh: its telemetry reaches zenoh through hsv gs "
                        "relay); default: $HSV_FC_IMPL or python")
    _add_plant_endpoint(p, "plant-", "reach the plant on this serial device instead of TCP (hsv plant --serial on "
                                     "the other end; default: $HSV_PLANT_SERIAL, TCP)")
    p.add_argument("--gs-host", default=_env("HSV_GS_HOST", "127.0.0.1"))
    p.add_argument("--gs-port", type=int, default=int(_env("HSV_GS_PORT", str(DEFAULT_GS_PORT))))
    p.add_argument("--control-period", type=float, default=float(_env("HSV_CONTROL_PERIOD_S", "0.01")))
    p.add_argument("--connect-timeout", type=float, default=600.0)
    p.add_argument("--log", default=_env("HSV_FC_LOG", ""), help="flight log CSV (one row per control step)")
    p.add_argument("--summary", default=_env("HSV_FC_SUMMARY", ""),
                   help="write the controller's summary JSON here at exit, also on SIGTERM (default: $HSV_FC_SUMMARY)")
    p.add_argument("--start-lat", type=float, default=float(_env("HSV_START_LAT", "34.0")),
                   help="latitude (deg) where the ground track shown to ground stations starts (parameter "
                        "HSV_START_LAT; default: $HSV_START_LAT or 34.0)")
    p.add_argument("--start-lon", type=float, default=float(_env("HSV_START_LON", "-119.2")),
                   help="its longitude, deg (HSV_START_LON; default: $HSV_START_LON or -119.2)")
    p.add_argument("--start-heading", type=float, default=float(_env("HSV_START_HDG", "270.0")),
                   help="its true heading, deg (HSV_START_HDG; default: $HSV_START_HDG or 270, west)")
    _add_loop_scheduling(p)
    _add_zenoh(p, mode="peer", listen=LOCAL_ZENOH_ENDPOINT, connect="")
    add_signing_key_argument(p)
    p.add_argument("--plant-signing-key", metavar="PATH", default=None,
                   help="sign the plant link (default: $HSV_PLANT_SIGNING_KEY; the plant needs the same key)")
    _add_failsafe_timeouts(p, fc=True, plant=False)
    p.add_argument("--lockstep-state-timeout", type=float, default=2.0,
                   help="lockstep: state-stream failsafe after S wall seconds without a state")
    p.add_argument("--plant-timeout", type=float, default=5.0,
                   help="real time: the flight ends after S seconds without a state")
    p.add_argument("--zenoh-lease-ms", type=int, default=int(_env("HSV_ZENOH_LEASE_MS", "10000")),
                   help="zenoh lease: a hung controller disappears for the others within it")
    p.set_defaults(handler=cmd_fc)

    p = sub.add_parser("router", help="zenoh router in pure Python (explicit endpoints, no multicast; "
                                      "HSV_ZENOH_* credentials: mutual TLS, user/password)")
    p.add_argument("--listen", default=_env("HSV_ZENOH_LISTEN", LOCAL_ZENOH_ENDPOINT),
                   help="comma-separated listen endpoints")
    p.set_defaults(handler=cmd_router)
