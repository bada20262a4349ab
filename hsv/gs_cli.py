"""``hsv gs ...``: the ground station's commands (set-ref, inject, status, watch, schedule, bridge, relay, check-web).

Thin handlers over :mod:`ground_station` (the MAVLink command client and the rerun bridge); the
shared option helpers come from :mod:`hsv.service`.
"""

from __future__ import annotations

import argparse
import json
import math
import os
import sys
from pathlib import Path
from typing import Any

from hsv.service import DEFAULT_ARTIFACT, _add_zenoh, _emit, _env, _load_scenario, _signing_key
from interfaces.cli_text import add_command
from interfaces.errors import UsageError
from interfaces.signing_keys import add_signing_key_argument
from interfaces.topics import DEFAULT_GS_PORT, DEFAULT_VIEWER_GRPC_PORT, DEFAULT_VIEWER_WEB_PORT, LOCAL_ZENOH_ENDPOINT


def _connect(args: argparse.Namespace) -> Any:
    """The ground-station link of ``--host``/``--port`` (signed with ``--signing-key``), or None after saying
    why it could not connect (the command then exits 3)."""
    from ground_station.client import GroundStationLink

    try:
        return GroundStationLink(args.host, args.port, connect_timeout_s=args.timeout, signing_key=_signing_key(args))
    except ConnectionError as exc:
        print(f"hsv gs: {exc}", file=sys.stderr)
        return None


def cmd_gs_set_ref(args: argparse.Namespace) -> int:
    """``hsv gs set-ref``: change the reference; exit 1 when refused, 3 when unanswered."""

    if args.velocity is None and args.altitude is None:
        raise UsageError("give --velocity FTPS and/or --altitude FT")
    link = _connect(args)
    if link is None:
        return 3
    try:
        results = link.set_reference(velocity_ftps=args.velocity, altitude_ft=args.altitude,
                                     rate_limited=args.rate_limited, ack_timeout_s=args.ack_timeout,
                                     retries=args.retries)
    except ValueError as exc:
        raise UsageError(str(exc)) from exc
    finally:
        link.close()
    status = 0
    for res in results:
        line = f"command {res.command}: {res.result_name} after {res.attempts} attempt(s)"
        if res.reason:
            line += f" -- {res.reason}"
        print(line)
        if res.result is None:
            status = max(status, 3)
        elif not res.accepted:
            status = max(status, 1)
    if args.json:
        print(json.dumps([{"command": r.command, "result": r.result_name, "attempts": r.attempts,
                           "reason": r.reason} for r in results]))
    return status


def injection_requests(args: argparse.Namespace) -> list[tuple[str, int, tuple[float, ...]]]:
    """The injections ``hsv gs inject``'s options ask for: (kind, command, params), one per kind given."""
    from interfaces.injection import InjectionError, injection_command

    at_s = -1.0 if args.at_s is None else args.at_s
    duration_s = args.duration if args.duration is not None else 0.0
    asked: list[tuple[str, dict[str, Any]]] = []
    if args.gust_alpha_deg is not None or args.gust_airspeed_ftps is not None:
        asked.append(("gust", {"alpha_deg": args.gust_alpha_deg or 0.0, "airspeed_ftps": args.gust_airspeed_ftps or 0.0,
                               "duration_s": duration_s}))
    kick = (args.kick_altitude_ft, args.kick_velocity_ftps, args.kick_alpha_deg, args.kick_q_degps)
    if any(v is not None for v in kick):
        dh, dv, da, dq = (v or 0.0 for v in kick)
        asked.append(("kick", {"altitude_ft": dh, "velocity_ftps": dv, "alpha_deg": da, "q_degps": dq}))
    if args.actuator is not None:
        if args.effectiveness is None and not args.stuck:
            raise UsageError("--actuator needs --stuck or --effectiveness F")
        if args.effectiveness is not None and args.stuck:
            raise UsageError("give --stuck or --effectiveness, not both")
        asked.append(("actuator", {"channel": args.actuator, "duration_s": duration_s,
                                   "mode": "stuck" if args.stuck else "effectiveness",
                                   "effectiveness": 1.0 if args.effectiveness is None else args.effectiveness}))
    elif args.stuck or args.effectiveness is not None:
        raise UsageError("--stuck and --effectiveness need --actuator phi|delta_e|both")
    if args.drop_link_periods is not None:
        asked.append(("link_drop", {"periods": args.drop_link_periods}))
    if not asked:
        raise UsageError("give at least one of --gust-alpha-deg/--gust-airspeed-ftps, --kick-*, --actuator, "
                         "--drop-link-periods")
    out = []
    for kind, fields in asked:
        try:
            command, params = injection_command(kind, at_s=at_s, **fields)
        except InjectionError as exc:
            raise UsageError(str(exc)) from exc
        out.append((kind, command, params))
    return out


def cmd_gs_inject(args: argparse.Namespace) -> int:
    """``hsv gs inject``: a fault or disturbance injection (:mod:`interfaces.injection`); exit 1 when refused,
    3 when unanswered."""

    requests = injection_requests(args)
    link = _connect(args)
    if link is None:
        return 3
    rows: list[dict[str, Any]] = []
    status = 0
    try:
        for kind, command, params in requests:
            res = link.command(command, params, ack_timeout_s=args.ack_timeout, retries=args.retries)
            rows.append({"injection": kind, "command": command, "result": res.result_name,
                         "attempts": res.attempts, "reason": res.reason})
            status = max(status, 3 if res.result is None else (0 if res.accepted else 1))
            if not args.json:
                print(f"{kind} (command {command}): {res.result_name}" + (f" -- {res.reason}" if res.reason else ""))
    finally:
        link.close()
    if args.json:
        print(json.dumps(rows))
    return status


def cmd_gs_status(args: argparse.Namespace) -> int:
    """``hsv gs status``: state, mode, references and link health."""
    from ground_station.client import GroundStationLink

    try:
        link = GroundStationLink(args.host, args.port, connect_timeout_s=args.timeout,
                                 signing_key=_signing_key(args))
    except ConnectionError as exc:
        print(json.dumps({"link": "down", "reason": str(exc)}) if args.json else f"link down: {exc}")
        return 3
    try:
        status = link.status(timeout_s=args.timeout)
    finally:
        link.close()
    if args.json:
        print(json.dumps(status, sort_keys=True))
    else:
        c = status.get("controller") or {}
        print(f"link up; t = {c.get('t_s', float('nan')):.2f} s, step {c.get('step')}")
        print(f"V = {c.get('velocity_ftps', float('nan')):.2f} ft/s (ref {c.get('reference_velocity_ftps', 0):.2f}, "
              f"commanded {c.get('commanded_velocity_ftps', 0):.2f})")
        print(f"H = {c.get('altitude_ft', float('nan')):.2f} ft (ref {c.get('reference_altitude_ft', 0):.2f}, "
              f"commanded {c.get('commanded_altitude_ft', 0):.2f})")
        print(f"mode {c.get('mode')} (proposed {c.get('mode_proposed')}, waiting {c.get('waiting')}), "
              f"dwell {c.get('dwell_elapsed_s', 0):.1f}/{c.get('dwell_required_s', 0):.1f} s, "
              f"switches {c.get('switches')}, deadline misses {c.get('deadline_misses')}, "
              f"plant link {c.get('plant_link')}")
        if "rejected" in status:
            print(f"rejected: {status['rejected']}; failsafe: {', '.join(status['failsafe']) or 'none'}")
    return 0


def cmd_gs_watch(args: argparse.Namespace) -> int:
    """``hsv gs watch``: live telemetry lines (HSV_CONTROLLER_STATUS, STATUSTEXT)."""

    link = _connect(args)
    if link is None:
        return 3
    shown = 0
    try:
        while args.count is None or shown < args.count:
            msg = link.stream.recv_match(None, timeout_s=args.timeout)
            if msg is None:
                print("hsv gs: no telemetry", file=sys.stderr)
                return 3
            kind = msg.get_type()
            if kind == "STATUSTEXT":
                text = msg.text.rstrip("\x00") if isinstance(msg.text, str) else msg.text.decode().rstrip("\x00")
                print(f"[statustext sev {msg.severity}] {text}", flush=True)
            elif kind == "HSV_CONTROLLER_STATUS":
                print(f"t={msg.time_usec / 1e6:8.2f}s  V={msg.sched_velocity_ftps:8.2f} ft/s  "
                      f"H={msg.sched_altitude_ft:9.2f} ft  mode={msg.mode}  Vr={msg.reference_velocity_ftps:8.2f}  "
                      f"Hr={msg.reference_altitude_ft:9.2f}  dwell={msg.dwell_elapsed_s:6.1f}s  "
                      f"misses={msg.deadline_misses}", flush=True)
                shown += 1
            elif kind == "HEARTBEAT":
                link.send_heartbeat()
    except KeyboardInterrupt:
        return 0
    finally:
        link.close()
    return 0


def cmd_gs_schedule(args: argparse.Namespace) -> int:
    """``hsv gs schedule``: send a scenario's reference steps and injections at their simulated times (compose
    operator)."""

    scenario = _load_scenario(args.scenario, None)
    link = _connect(args)
    if link is None:
        return 3
    refused = 0
    # injections carry their own start time: they go out INJECTION_LEAD_S ahead of it
    from interfaces.injection import INJECTION_LEAD_S

    events: list[tuple[float, Any]] = sorted([*((r.t_s, r) for r in scenario.references),
                                              *((i.t_s - INJECTION_LEAD_S, i) for i in scenario.injections)],
                                             key=lambda e: e[0])
    try:
        for send_at_s, item in events:
            while True:  # the vehicle's simulated time comes with its status stream
                status = link.wait_for("HSV_CONTROLLER_STATUS", timeout_s=args.timeout)
                if status is None:
                    print("hsv gs: the vehicle stopped reporting", file=sys.stderr)
                    return 3
                if status.time_usec / 1e6 >= send_at_s - 1e-9:
                    break
                link.send_heartbeat()
            if hasattr(item, "command"):
                res = link.command(item.command, item.params)
                refused += 0 if res.accepted else 1
                print(json.dumps({"t_s": item.t_s, "injection": item.kind, "results": [res.result_name]}), flush=True)
                continue
            results = link.set_reference(velocity_ftps=item.velocity_ftps, altitude_ft=item.altitude_ft,
                                         rate_limited=scenario.rate_limited)
            refused += sum(1 for r in results if not r.accepted)
            print(json.dumps({"t_s": item.t_s, "velocity_ftps": item.velocity_ftps, "altitude_ft": item.altitude_ft,
                              "results": [r.result_name for r in results]}), flush=True)
    finally:
        link.close()
    return 1 if refused else 0


def cmd_gs_bridge(args: argparse.Namespace) -> int:
    """``hsv gs bridge``: zenoh telemetry -> rerun (web viewer by default) and a .rrd file."""
    from ground_station.rerun_bridge import BridgeConfig, RerunBridge
    from ground_station.viewer import exposure_warning
    from interfaces.topics import split_endpoints

    if args.flush_period is not None and not (math.isfinite(args.flush_period) and args.flush_period > 0):
        raise UsageError(f"--flush-period must be a positive number of seconds, got {args.flush_period}")
    if not args.viewer_linger >= 0:
        raise UsageError(f"--viewer-linger must be a number of seconds >= 0 (or inf), got {args.viewer_linger}")
    if args.viewer in ("web", "spawn") and (warning := exposure_warning(args.bind, "--bind")):
        print(f"hsv gs bridge: {warning}", file=sys.stderr)
    config = BridgeConfig(
        rrd_path=Path(args.rrd), viewer=args.viewer, connect_url=args.connect_url, grpc_port=args.grpc_port,
        web_port=args.web_port, bind_ip=args.bind, vehicle=args.vehicle, zenoh_mode=args.zenoh_mode,
        zenoh_listen=split_endpoints(args.zenoh_listen), zenoh_connect=split_endpoints(args.zenoh_connect),
        fc_wait_s=args.fc_wait, flush_period_s=args.flush_period, viewer_linger_s=args.viewer_linger,
        compact=not args.no_compact,
    )
    bridge = RerunBridge(config, emit=_emit)
    try:
        result = bridge.run()
        if (c := result["compaction"]) is not None:  # on stderr too: hsv up keeps it in bridge.stderr.log
            print(f"hsv gs bridge: recording compacted: {json.dumps(c, sort_keys=True)}", file=sys.stderr, flush=True)
        _emit({"event": "done", "summary": result})
        bridge.serve_after_flight()
    except (TimeoutError, RuntimeError) as exc:
        print(f"hsv gs bridge: {exc}", file=sys.stderr)
        return 1
    finally:
        bridge.close()
    return 130 if result["interrupted"] else 0  # stopped by a signal before the flight's end (docs/service.md)


def cmd_gs_check_web(args: argparse.Namespace) -> int:
    """``hsv gs check-web URL``: the web viewer in headless Chromium (exit 1 when a check fails).

    Open URL (a loopback web viewer) in headless Chromium over the DevTools protocol: the hsv_slpv
    recording and every view of the layout shown, sim_time up to --until-sim-time, no console error of
    the app; requests off the machine are refused. Exit 1 when a check fails.
    """
    try:
        from ground_station.browser_check import BrowserError, check_web_viewer
    except ImportError as exc:  # websockets: a test extra
        raise UsageError(f"hsv gs check-web needs {exc.name} (pip install -e '.[test]')") from None
    if not (args.timeout > 0):
        raise UsageError(f"--timeout must be a positive number of seconds, got {args.timeout}")
    try:
        report = check_web_viewer(args.url, until_sim_time_s=args.until_sim_time, timeout_s=args.timeout,
                                  screenshot=Path(args.screenshot) if args.screenshot else None)
    except BrowserError as exc:
        raise UsageError(str(exc)) from None
    if args.json:
        print(json.dumps(report, sort_keys=True), flush=True)
    else:
        verdict = "ok" if report["ok"] else "FAILED: " + "; ".join(report["problems"])
        print(f"web viewer {verdict} (layout after {report['layout_s']} s, sim_time {report['sim_time_s']} s "
              f"after {report['loaded_s']} s, {len(report['blocked'])} off-machine request(s) blocked)")
    return 0 if report["ok"] else 1


def cmd_gs_relay(args: argparse.Namespace) -> int:
    """``hsv gs relay``: a controller's MAVLink telemetry (HSV_TELEMETRY, STATUSTEXT) republished on zenoh.

    Connect to the controller's ground-station port, ask for HSV_TELEMETRY every step and publish what
    the Python controller publishes on zenoh: telemetry batches, events, fc/config (from the artifact),
    the alive/fc token.
    """
    from ground_station.relay import RelayConfig, TelemetryRelay
    from interfaces.fc_zenoh import ZenohEndpoints
    from interfaces.topics import split_endpoints

    if args.if_fc_impl and os.environ.get("HSV_FC_IMPL", "python") != args.if_fc_impl:
        _emit({"event": "skipped", "reason": f"HSV_FC_IMPL is not {args.if_fc_impl}: the controller publishes "
                                              f"on zenoh itself"})
        return 0
    if args.zenoh_mode == "off":
        raise UsageError("the relay publishes on zenoh: --zenoh-mode peer or client")
    if not (math.isfinite(args.interval_us) and args.interval_us >= 0):
        raise UsageError(f"--interval-us must be 0 (every step) or a positive interval, got {args.interval_us}")
    from flight_controller.controller import controller_description
    from interfaces.artifact import ArtifactError, load_artifact

    try:
        artifact = load_artifact(args.artifact)
    except (ArtifactError, OSError) as exc:
        raise UsageError(str(exc)) from exc
    config = RelayConfig(
        gs_host=args.host, gs_port=args.port, signing_key=_signing_key(args),
        endpoints=ZenohEndpoints(mode=args.zenoh_mode, listen=split_endpoints(args.zenoh_listen),
                                 connect=split_endpoints(args.zenoh_connect), vehicle=args.vehicle,
                                 lease_ms=args.zenoh_lease_ms),
        description=controller_description(artifact, args.control_period), control_period_s=args.control_period,
        interval_us=args.interval_us, connect_timeout_s=args.timeout,
        fc_summary=Path(args.fc_summary) if args.fc_summary else None, summary_wait_s=args.summary_wait,
    )
    relay = TelemetryRelay(config, emit=_emit)
    try:
        result = relay.run()
    except ConnectionError as exc:
        print(f"hsv gs relay: {exc}", file=sys.stderr)
        _emit({"event": "done", "summary": relay.report(), "failed": str(exc)})
        return 3
    _emit({"event": "done", "summary": result})
    return 0


def _add_inject_options(q: argparse.ArgumentParser) -> None:
    """Options of ``hsv gs inject`` (interfaces/injection.py holds the bounds each is checked against)."""
    g = q.add_argument_group("gust (added to the aerodynamic terms, like turbulence)")
    g.add_argument("--gust-alpha-deg", type=float, default=None, help="angle-of-attack gust, deg")
    g.add_argument("--gust-airspeed-ftps", type=float, default=None, help="airspeed gust, ft/s")
    k = q.add_argument_group("state kick (added once at a control-step boundary)")
    k.add_argument("--kick-altitude-ft", type=float, default=None, help="added to H, ft")
    k.add_argument("--kick-velocity-ftps", type=float, default=None, help="added to V, ft/s")
    k.add_argument("--kick-alpha-deg", type=float, default=None, help="added to alpha, deg")
    k.add_argument("--kick-q-degps", type=float, default=None, help="added to the pitch rate Q, deg/s")
    a = q.add_argument_group("actuator fault")
    a.add_argument("--actuator", choices=["phi", "delta_e", "both"], default=None, help="the faulty channel(s)")
    a.add_argument("--stuck", action="store_true", help="held at the position applied when the fault starts")
    a.add_argument("--effectiveness", type=float, default=None, help="applied command scaled by this, in [0, 1]")
    q.add_argument("--drop-link-periods", type=int, default=None,
                   help="drop the plant link for N control periods (commands and states lost)")
    q.add_argument("--duration", type=float, default=None,
                   help="gust pulse / actuator fault duration, s (default: the rest of the flight)")
    q.add_argument("--at-s", type=float, default=None,
                   help="simulated start time, s (default: the next control step; a lockstep flight needs it to be "
                        "repeatable)")
    q.add_argument("--ack-timeout", type=float, default=1.0, help="wait per attempt, s")
    q.add_argument("--retries", type=int, default=3, help="resends with confirmation + 1")
    q.add_argument("--json", action="store_true", help="one JSON list of the results")


def register(sub: Any) -> None:
    """Add ``hsv gs`` and its actions to the top-level subparsers."""
    scenario_default = _env("HSV_SCENARIO", "paper")
    gs = sub.add_parser("gs", help="ground station: set-ref, inject, status, watch, schedule, bridge, relay, check-web")
    gsub = gs.add_subparsers(dest="gs_command", metavar="ACTION")
    gsub.required = True
    for name, fn, help_text in (("set-ref", cmd_gs_set_ref, "change the reference (ft/s, ft)"),
                                ("inject", cmd_gs_inject, "inject a gust, state kick, actuator fault or link drop"),
                                ("status", cmd_gs_status, "print state, mode, references and link health"),
                                ("watch", cmd_gs_watch, "live telemetry in the terminal"),
                                ("schedule", cmd_gs_schedule, "send a scenario's references at their times")):
        q = add_command(gsub, name, fn, help=help_text)
        q.add_argument("--host", default=_env("HSV_GS_HOST", "127.0.0.1"))
        q.add_argument("--port", type=int, default=int(_env("HSV_GS_PORT", str(DEFAULT_GS_PORT))))
        q.add_argument("--timeout", type=float, default=10.0, help="connect / telemetry timeout, s")
        if name == "set-ref":
            q.add_argument("--velocity", type=float, default=None, help="velocity reference, ft/s")
            q.add_argument("--altitude", type=float, default=None, help="altitude reference, ft")
            q.add_argument("--rate-limited", action="store_true", help="use MAV_CMD_GUIDED_CHANGE_* (43000/43001)")
            q.add_argument("--ack-timeout", type=float, default=1.0, help="wait per attempt, s")
            q.add_argument("--retries", type=int, default=3, help="resends with confirmation + 1")
            q.add_argument("--json", action="store_true")
        if name == "inject":
            _add_inject_options(q)
        add_signing_key_argument(q)
        if name == "status":
            q.add_argument("--json", action="store_true")
        if name == "watch":
            q.add_argument("--count", type=int, default=None, help="stop after N status lines")
        if name == "schedule":
            q.add_argument("--scenario", default=scenario_default, help="scenario whose references to send")
    q = add_command(gsub, "bridge", cmd_gs_bridge, help="zenoh telemetry -> rerun viewer and .rrd")
    q.add_argument("--rrd", default=_env("HSV_RRD", "recording.rrd"))
    q.add_argument("--viewer", default=_env("HSV_VIEWER", "web"), choices=["web", "spawn", "connect", "none"])
    q.add_argument("--connect-url",
                   default=_env("HSV_RERUN_URL", f"rerun+http://127.0.0.1:{DEFAULT_VIEWER_GRPC_PORT}/proxy"))
    q.add_argument("--grpc-port", type=int, default=DEFAULT_VIEWER_GRPC_PORT)
    q.add_argument("--web-port", type=int, default=DEFAULT_VIEWER_WEB_PORT)
    q.add_argument("--bind", default=_env("HSV_BIND", "127.0.0.1"),
                   help="address of the viewer's web and gRPC servers (default $HSV_BIND, else 127.0.0.1; another "
                        "opens the flight's telemetry to that network, with a warning)")
    q.add_argument("--viewer-linger", type=float, default=0.0, metavar="S",
                   help="web/spawn: keep the viewer serving S seconds after the flight (inf: until SIGINT/SIGTERM), "
                        "so that a page still loading receives the end")
    q.add_argument("--no-compact", action="store_true",
                   help="leave the finished recording as streamed (default: compacted with rerun rrd optimize)")
    q.add_argument("--fc-wait", type=float, default=600.0, help="wait this long for the controller's token")
    q.add_argument("--flush-period", type=float, default=float(_env("HSV_BRIDGE_FLUSH_S", "0")) or None,
                   help="seconds between send_columns batches (default $HSV_BRIDGE_FLUSH_S, else 0.5, 2 at 200 Hz "
                        "control and faster; shorter: livelier view, more memory)")
    _add_zenoh(q, mode="peer", listen="", connect=LOCAL_ZENOH_ENDPOINT)
    q = add_command(gsub, "check-web", cmd_gs_check_web,
                    help="open the web viewer in headless Chromium and check what it shows")
    q.add_argument("url", metavar="URL",
                   help=f"the viewer's page, e.g. http://127.0.0.1:{DEFAULT_VIEWER_WEB_PORT}/?url=...")
    q.add_argument("--until-sim-time", type=float, default=None, metavar="S",
                   help="wait until the page has loaded the flight up to S simulated seconds (its end)")
    q.add_argument("--timeout", type=float, default=600.0, help="give up after this many seconds (default 600)")
    q.add_argument("--screenshot", default=None, metavar="PNG", help="save the page at the end")
    q.add_argument("--json", action="store_true", help="print the report as one JSON line")
    q = add_command(gsub, "relay", cmd_gs_relay,
                    help="a controller without zenoh (the C one) on the zenoh topics: its MAVLink "
                         "telemetry republished")
    q.add_argument("--host", default=_env("HSV_GS_HOST", "127.0.0.1"), help="the controller's ground-station host")
    q.add_argument("--port", type=int, default=int(_env("HSV_GS_PORT", str(DEFAULT_GS_PORT))))
    q.add_argument("--timeout", type=float, default=600.0, help="wait this long for the controller, s")
    q.add_argument("--artifact", default=_env("HSV_ARTIFACT", str(DEFAULT_ARTIFACT)),
                   help="the gains artifact the controller flies (fc/config is built from it)")
    q.add_argument("--control-period", type=float, default=float(_env("HSV_CONTROL_PERIOD_S", "0.01")))
    q.add_argument("--interval-us", type=float, default=0.0,
                   help="HSV_TELEMETRY interval asked for (0: every control step, the recording's need)")
    q.add_argument("--fc-summary", default=_env("HSV_FC_SUMMARY", ""),
                   help="the controller's --summary file: flight_end carries it when it appears after the link "
                        "closes (default: $HSV_FC_SUMMARY; none: what the relay counted)")
    q.add_argument("--summary-wait", type=float, default=5.0, help="wait this long for --fc-summary, s")
    q.add_argument("--if-fc-impl", default="", metavar="IMPL",
                   help="run only when $HSV_FC_IMPL is IMPL (compose: the relay of the C controller), else exit 0")
    q.add_argument("--zenoh-lease-ms", type=int, default=int(_env("HSV_ZENOH_LEASE_MS", "10000")))
    add_signing_key_argument(q)
    _add_zenoh(q, mode="peer", listen=LOCAL_ZENOH_ENDPOINT, connect="")
