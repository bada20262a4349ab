"""``hsv up``: plant, flight controller and ground station as separate processes on loopback, one flight.

The options; the bring-up itself is :mod:`hsv.orchestrator`.
"""

from __future__ import annotations

import argparse
import json
import sys
from typing import Any

from hsv.service import (
    DEFAULT_ARTIFACT,
    _add_baud,
    _add_failsafe_timeouts,
    _add_keep_cpu_awake,
    _add_turbulence,
    _check_keep_cpu_awake,
    _cpu,
    _env,
)
from interfaces.cli_text import add_command
from interfaces.errors import UsageError
from interfaces.signing_keys import add_signing_key_argument
from interfaces.topics import (
    DEFAULT_GS_PORT,
    DEFAULT_PLANT_PORT,
    DEFAULT_VIEWER_GRPC_PORT,
    DEFAULT_VIEWER_WEB_PORT,
    DEFAULT_ZENOH_PORT,
)


def cmd_up(args: argparse.Namespace) -> int:
    """``hsv up``: bring up plant, controller and bridge; fly; write runs/<id>/.

    Start the three processes on loopback, fly a scenario, write runs/<id>/.
    """
    import signal
    from pathlib import Path

    from hsv.orchestrator import ChildFailed, Interrupted, UpOptions, up

    _check_keep_cpu_awake(args)
    if args.fc_cpu is not None and args.cpu is None:
        raise UsageError("--fc-cpu needs --cpu (the plant's CPU)")

    def interrupted(signum: int, frame: object) -> None:
        raise Interrupted(signal.Signals(signum).name)

    # Ctrl-C and SIGTERM both end the flight and shut the children down in order, the plant first, keeping what
    # was flown (hsv.orchestrator, "Stopping"; a shell starts background jobs with SIGINT ignored, so install the
    # handlers explicitly)
    signal.signal(signal.SIGINT, interrupted)
    signal.signal(signal.SIGTERM, interrupted)
    options = UpOptions(
        scenario=args.scenario, duration_s=args.duration, lockstep=args.lockstep, speed_factor=args.speed_factor,
        artifact=Path(args.artifact), runs_dir=Path(args.runs_dir), viewer=args.viewer,
        plant_port=args.plant_port, gs_port=args.gs_port, zenoh_port=args.zenoh_port,
        grpc_port=args.grpc_port, web_port=args.web_port, progress=not args.json and not args.quiet,
        rt_priority=args.rt_priority, cpu=args.cpu, fc_cpu=args.fc_cpu, keep_cpu_awake=args.keep_cpu_awake,
        signing_key_path=args.signing_key,
        state_timeout_periods=args.state_timeout_periods, gcs_timeout_s=args.gcs_timeout,
        command_timeout_s=args.command_timeout, turbulence=args.turbulence, seed=args.seed,
        fc_impl=args.fc_impl, plant_link=args.plant_link, baud=args.baud, web_bind=args.web_bind,
        viewer_linger_s=args.viewer_linger,
    )
    try:
        summary = up(options)
    except ChildFailed as exc:
        print(f"hsv up: {exc}", file=sys.stderr)
        return 1
    if args.json:
        print(json.dumps(summary, sort_keys=True, indent=2))
    if summary.get("interrupted"):
        return 130  # SIGINT or SIGTERM, what was flown written (docs/service.md, "Stopping")
    return 0 if summary.get("ok") else 1


def register(sub: Any) -> None:
    """Add ``up`` to the top-level subparsers."""
    scenario_default = _env("HSV_SCENARIO", "paper")

    p = add_command(sub, "up", cmd_up, help="bring up plant, flight controller and ground station; fly a scenario")
    p.add_argument("--scenario", default=scenario_default, help="scenario name or TOML path (default paper)")
    p.add_argument("--duration", type=float, default=None, help="cut the flight to S simulated seconds")
    p.add_argument("--lockstep", action="store_true", help="deterministic lockstep, faster than real time")
    p.add_argument("--speed-factor", type=float, default=None, help="lockstep pacing (default: as fast as possible)")
    p.add_argument("--artifact", default=_env("HSV_ARTIFACT", str(DEFAULT_ARTIFACT)),
                   help="gains artifact (synthesised with the PDT method when missing)")
    p.add_argument("--runs-dir", default="runs", help="parent of the run directory")
    p.add_argument("--viewer", default="web", choices=["web", "spawn", "connect", "none"],
                   help="rerun viewer: web (default), spawn, connect or none (the .rrd is always written)")
    p.add_argument("--plant-port", type=int, default=DEFAULT_PLANT_PORT)
    p.add_argument("--gs-port", type=int, default=DEFAULT_GS_PORT)
    p.add_argument("--zenoh-port", type=int, default=DEFAULT_ZENOH_PORT)
    p.add_argument("--grpc-port", type=int, default=DEFAULT_VIEWER_GRPC_PORT)
    p.add_argument("--web-port", type=int, default=DEFAULT_VIEWER_WEB_PORT)
    p.add_argument("--web-bind", default="127.0.0.1", metavar="ADDR",
                   help="address of the viewer's web and gRPC servers (default 127.0.0.1; another address opens the "
                        "flight's telemetry to that network, with a warning)")
    p.add_argument("--viewer-linger", type=float, default=None, metavar="S",
                   help="keep the viewer serving S seconds after the flight (inf: until Ctrl-C); default: until Ctrl-C "
                        "in real time (the page receives the end of the flight), not at all in lockstep")
    p.add_argument("--rt-priority", type=int, default=0,
                   help="run the controller's loop at SCHED_FIFO priority N and the plant's at N + 1 "
                        "(needs CAP_SYS_NICE)")
    p.add_argument("--cpu", type=_cpu, default=_env("HSV_LOOP_CPU", ""),
                   help="pin the plant's and the controller's loop threads to this CPU (default: $HSV_LOOP_CPU, "
                        "unpinned)")
    p.add_argument("--fc-cpu", type=_cpu, default=_env("HSV_FC_CPU", ""),
                   help="with --cpu: pin the controller's loop thread to this CPU instead (with --keep-cpu-awake "
                        "it is kept awake too; default: $HSV_FC_CPU, the plant's)")
    _add_keep_cpu_awake(p)
    _add_turbulence(p)
    p.add_argument("--fc-impl", default=_env("HSV_FC_IMPL", "python"), choices=["python", "c", "python-relay"],
                   help="the flight controller: python (publishes on zenoh itself), c (the C flight software, hsv fc "
                        "--impl c, its telemetry on zenoh through hsv gs relay) or python-relay (the Python one "
                        "through the relay, the relay's test); default: $HSV_FC_IMPL or python")
    p.add_argument("--plant-link", default=_env("HSV_PLANT_LINK", "tcp"), choices=["tcp", "serial"],
                   help="the plant link: tcp (default) or serial, over a pseudo-terminal pair (hsv pty-pair)")
    _add_baud(p)
    p.add_argument("--json", action="store_true", help="print summary.json on stdout")
    p.add_argument("--quiet", action="store_true", help="no progress lines")
    add_signing_key_argument(p)
    _add_failsafe_timeouts(p, fc=True, plant=True)
