"""Soak benchmark: N minutes (default 10) of real-time flight at 1 kHz control, telemetry on, signing on.

Three processes as ``hsv up`` starts them (``hsv plant`` real time, ``hsv fc`` with a signing key,
``hsv gs bridge`` recording every step), plus a signed ground station that heartbeats at 1 Hz,
changes the reference every minute (small steps inside the low-velocity partition) and, every
10 s, fires hostile input at the controller's ground-station port: an unsigned command, a command
signed with another key, a replay of a captured signed command and a burst of random bytes.

Prints one JSON object: deadline misses, late commands, state-to-command latency p50/p99/max
(measured by the plant), the controller's compute time, RSS of each process at the start (after
``--warmup-s``) and at the end with the growth in percent, the rejection counts of every link,
and the targets of issues 6 and 14 (no deadline misses, memory growth <= 5 %, p99 <= 0.5 ms, a
deadline-miss rate at most 3 times the floor's). Baselines in the same run: ``platform_floor``,
a bare two-process ping-pong on the same schedule, pinned and prioritised the same way, for
``--floor-s`` seconds, half before and half after the soak (what this machine's scheduling costs
without any of the service's code; ``miss_rate_over_floor`` is the soak's miss rate over it), and
the RSS samples every 10 s.

With ``--rt-priority N`` the controller's loop runs at SCHED_FIFO N and the plant's at N + 1;
``--cpu C`` pins both loop threads to CPU C (zenoh's and rerun's threads stay unpinned);
``--keep-cpu-awake`` adds the plant's SCHED_IDLE spinner on C (and one for the floor).

With ``--fc-impl python,c`` the soak is flown once with each controller, one after the other between the
two halves of the floor (the C one's telemetry through ``hsv gs relay``, as ``hsv up --fc-impl c`` runs
it): ``by_impl`` holds each flight's figures, ``deadline_misses_by_impl`` the misses, and the targets add
``c_misses_le_python`` (issue 20) and each flight's ``misses_le_3x_floor``.

Usage: ``python bench/bench_soak.py [--minutes 10] [--fc-impl python,c] [--artifact artifacts/gains-pdt.json]
[--keep DIR]``
(``--keep``: the plant and controller logs, the recording and the processes' output are copied to
``DIR``, a new directory; the signing key is not).
"""

from __future__ import annotations

import argparse
import json
import os
import random
import shutil
import socket
import sys
import tempfile
import time
from pathlib import Path
from typing import Any

from _common import argument_parser
from _service_common import free_port, hold_scenario_toml

from hsv.orchestrator import Child
from interfaces.percentiles import percentiles
from interfaces.realtime import keep_cpu_awake

DESCRIPTION = "soak: hold the trim at 1 kHz control under the paper's disturbances"




def rss_kib(pid: int) -> int | None:
    """Resident set size of ``pid`` in KiB (``VmRSS`` of /proc/PID/status)."""
    try:
        for line in Path(f"/proc/{pid}/status").read_text().splitlines():
            if line.startswith("VmRSS:"):
                return int(line.split()[1])
    except OSError:
        return None
    return None


def platform_floor(seconds: float, cpu: str, priority: int, deadline_s: float = 0.9e-3,
                   work_s: float = 100e-6, fc_cpu: str = "") -> dict[str, Any]:
    """The machine's own floor: a bare two-process TCP ping-pong on the soak's 1 kHz schedule.

    One process plays the plant (sleeps to each step, sends 60 bytes, waits for the answer), the
    other the controller (``work_s`` of spinning per step, about the law's median, then answers),
    pinned (``cpu``; the controller stand-in on ``fc_cpu`` when given) and prioritised like the soak's
    plant and controller. Misses against the same ``deadline_s`` are what the machine's scheduling
    costs without any of the service's code.
    """
    n = int(seconds * 1000)
    srv = socket.create_server(("127.0.0.1", 0))
    port = srv.getsockname()[1]

    def realtime(prio: int, on: str = cpu) -> None:
        if on:
            os.sched_setaffinity(0, {int(on)})
        if prio:
            os.sched_setscheduler(0, os.SCHED_FIFO, os.sched_param(prio))

    pid = os.fork()
    if pid == 0:  # the controller stand-in
        try:
            realtime(priority, fc_cpu or cpu)
            c = socket.create_connection(("127.0.0.1", port))
            c.setsockopt(socket.IPPROTO_TCP, socket.TCP_NODELAY, 1)
            while data := c.recv(100):
                t = time.perf_counter()
                while time.perf_counter() - t < work_s:
                    pass
                c.sendall(data)
        finally:
            os._exit(0)
    sock, _ = srv.accept()
    srv.close()
    sock.setsockopt(socket.IPPROTO_TCP, socket.TCP_NODELAY, 1)
    parent_sched = os.sched_getscheduler(0), os.sched_getparam(0), os.sched_getaffinity(0)
    realtime(priority + 1 if priority else 0)
    lat = []
    t0 = time.perf_counter()
    try:
        for k in range(n):
            target = t0 + k * 1e-3
            if target - time.perf_counter() > 1e-4:
                time.sleep(target - time.perf_counter() - 1e-4)
            while time.perf_counter() < target:
                pass
            a = time.perf_counter()
            sock.sendall(b"x" * 60)
            sock.recv(100)
            lat.append(time.perf_counter() - a)
    finally:
        sock.close()
        os.waitpid(pid, 0)
        os.sched_setscheduler(0, parent_sched[0], parent_sched[1])
        os.sched_setaffinity(0, parent_sched[2])
    return {"steps": n, "seconds": seconds, "work_us": work_s * 1e6,
            "deadline_misses": sum(1 for v in lat if v > deadline_s),
            "latency_ms": percentiles(lat, divide_by=1e-3)}


def hostile_burst(port: int, other_key: bytes, captured: bytes | None, rng: random.Random) -> None:
    """Unsigned command, wrong-key command, a replay and random bytes on a fresh connection."""
    from interfaces.mavlink import load_dialect
    from interfaces.signing import setup_ground_station_signing

    d = load_dialect()
    with socket.create_connection(("127.0.0.1", port), timeout=5) as sock:
        plain = d.MAVLink(None, srcSystem=200, srcComponent=190)
        cmd = plain.command_long_encode(1, 1, 178, 0, 0, 9999.0 * 0.3048, -1, 0, 0, 0, 0)
        sock.sendall(cmd.pack(plain))
        forger = d.MAVLink(None, srcSystem=255, srcComponent=190)
        setup_ground_station_signing(forger, other_key)
        sock.sendall(cmd.pack(forger))
        if captured:
            sock.sendall(captured)
        sock.sendall(bytes(rng.getrandbits(8) for _ in range(2000)))


def soak(args: argparse.Namespace, artifact: Path, impl: str, keep: Path | None) -> dict[str, Any]:
    """One soak flight with the ``impl`` controller (``hsv fc --impl``): its figures (see the module's docstring).

    The C controller has no zenoh: ``hsv gs relay`` (signed, as ``hsv up --fc-impl c`` starts it) asks for its
    HSV_TELEMETRY every step and publishes it where the Python controller would, for the bridge to record.
    """
    from ground_station.client import GroundStationLink
    from interfaces.signing_keys import load_key

    duration_s = args.minutes * 60.0
    rng = random.Random(6)
    fc_cpu = args.fc_cpu or args.cpu
    with tempfile.TemporaryDirectory() as tmpdir:
        run = Path(tmpdir)
        key_path = run / "soak.key"
        fd = os.open(key_path, os.O_CREAT | os.O_EXCL | os.O_WRONLY, 0o600)
        os.write(fd, os.urandom(32))
        os.close(fd)
        key = load_key(key_path)
        scenario = run / "soak.toml"
        scenario.write_text(hold_scenario_toml(name="soak", description=DESCRIPTION, duration_s=duration_s,
                                                control_period_s=0.001))
        plant_port, gs_port, zenoh_port = free_port(), free_port(), free_port()
        zenoh_ep = f"tcp/127.0.0.1:{zenoh_port}"
        children: list[Child] = []
        fc_spinners = ([keep_cpu_awake(int(fc_cpu))] if args.keep_cpu_awake and fc_cpu and fc_cpu != args.cpu
                       else [])
        # on one CPU the plant must preempt the controller's bookkeeping when a command arrives
        plant_priority = args.rt_priority + 1 if args.rt_priority else 0
        relay_done: dict[str, Any] | None = None
        try:
            plant = Child("plant", ["plant", "--port", str(plant_port), "--scenario", str(scenario), "--start-gate",
                                    "--rt-priority", str(plant_priority), "--cpu", args.cpu,
                                    *(["--keep-cpu-awake"] if args.keep_cpu_awake else []),
                                    "--log", str(run / "plant_log.csv")],
                          run, stdin=True)
            children.append(plant)
            plant.wait_event("ready", 120)
            fc = Child("fc", ["fc", "--impl", impl, "--artifact", str(artifact), "--plant-port", str(plant_port),
                              "--gs-port", str(gs_port), "--control-period", "0.001",
                              "--zenoh-mode", "peer" if impl == "python" else "off",
                              "--zenoh-listen", zenoh_ep, "--zenoh-connect", "", "--signing-key", str(key_path),
                              "--rt-priority", str(args.rt_priority), "--cpu", fc_cpu], run)
            children.append(fc)
            fc.wait_event("ready", 120)
            fc.wait_event("linked", 120)
            relay = None
            if impl != "python":
                relay = Child("relay", ["gs", "relay", "--port", str(gs_port), "--artifact", str(artifact),
                                        "--control-period", "0.001", "--zenoh-mode", "peer", "--zenoh-listen",
                                        zenoh_ep, "--zenoh-connect", "", "--signing-key", str(key_path)], run)
                children.append(relay)
                relay.wait_event("ready", 120)
            bridge = Child("bridge", ["gs", "bridge", "--viewer", "none", "--rrd", str(run / "soak.rrd"),
                                      "--zenoh-listen", "", "--zenoh-connect", zenoh_ep], run)
            children.append(bridge)
            bridge.wait_event("ready", 120)
            station = GroundStationLink("127.0.0.1", gs_port, connect_timeout_s=60, signing_key=key)
            plant.wait_event("hold", 120)
            plant.send_line()
            t0 = time.monotonic()
            rss: dict[str, list[tuple[float, int | None]]] = {c.name: [] for c in children}
            captured: bytes | None = None
            next_beat = next_hostile = next_ref = next_rss = t0
            ref_high = False
            accepted = refused = bursts = 0
            while time.monotonic() - t0 < duration_s - 2.0:
                now = time.monotonic()
                if now >= next_rss:
                    next_rss = now + 10.0
                    for c in children:
                        rss[c.name].append((now - t0, rss_kib(c.proc.pid)))
                if now >= next_beat:
                    next_beat = now + 1.0
                    station.send_heartbeat()
                if now >= next_ref and now - t0 > 5.0:
                    next_ref = now + 60.0
                    ref_high = not ref_high
                    results = station.set_reference(velocity_ftps=8410.0 if ref_high else 8400.0)
                    accepted += sum(r.accepted for r in results)
                    refused += sum(not r.accepted for r in results)
                    if captured is None:  # keep a genuine signed command to replay later
                        m = station.stream.mav.command_long_encode(1, 1, 178, 0, 0, 8400.0 * 0.3048, -1, 0, 0, 0, 0)
                        captured = m.pack(station.stream.mav)
                        station.stream.send_bytes(captured)
                if now >= next_hostile and now - t0 > 10.0:
                    next_hostile = now + 10.0
                    hostile_burst(gs_port, os.urandom(32), captured, rng)
                    bursts += 1
                station.wait_for("COMMAND_ACK", timeout_s=0.2)  # drains telemetry, keeps STATUSTEXTs
            status = station.status(timeout_s=5)
            station.close()
            for c in children:
                rss[c.name].append((time.monotonic() - t0, rss_kib(c.proc.pid)))
            plant_done = plant.wait_event("done", 300)["summary"]
            fc_done = fc.wait_event("done", 120)["summary"]
            if relay is not None:
                relay_done = relay.wait_event("done", 120).get("summary")
            bridge_done = bridge.wait_event("done", 120)["summary"]
        finally:
            for child in reversed(children):
                child.stop()
            for spinner in fc_spinners:
                spinner.terminate()
                spinner.wait(5)
            if keep is not None:
                shutil.copytree(run, keep, ignore=shutil.ignore_patterns("*.key"))
    memory: dict[str, Any] = {}
    for name, samples in rss.items():
        valid = [(t, v) for t, v in samples if v is not None]
        start = next((v for t, v in valid if t >= args.warmup_s), None)
        end = valid[-1][1] if valid else None
        memory[name] = {"rss_start_kib": start, "rss_end_kib": end,
                        "growth_percent": 100.0 * (end - start) / start if start and end else None,
                        "samples_kib": [v for _, v in valid]}
    out: dict[str, Any] = {
        "fc_impl": impl,
        "steps": plant_done["steps"], "duration_s": plant_done["duration_s"], "wall_s": plant_done["wall_s"],
        "realtime_factor": plant_done["realtime_factor"], "deadline_misses": plant_done["deadline_misses"],
        "late_commands": plant_done["late_commands"], "latency_ms": plant_done["latency_ms"],
        "controller_compute_us": fc_done["compute_us"], "rrd_rows": bridge_done["rows"],
        "bridge_bad_payloads": bridge_done.get("bad_payloads"), "memory": memory,
        "commands": {"accepted": accepted, "refused": refused, "hostile_bursts": bursts},
        "rejected": {"ground_station_link": fc_done["gs_link"], "plant_link_at_fc": fc_done["plant_link"],
                     "command_link_at_plant": plant_done["link"],
                     "commands_unsupported": fc_done["commands_unsupported"],
                     "states_rejected": fc_done["states_rejected"]},
        "failsafe": {"controller_events": len(fc_done["failsafe_events"]),
                     "plant_held_steps": plant_done["held_steps"], "plant_trim_steps": plant_done["trim_steps"],
                     "clock_slips": plant_done["clock_slips"]},
        "gs_status_at_end": status,
    }
    if relay_done is not None:
        out["relay"] = relay_done
    growth = [m["growth_percent"] for m in memory.values() if m["growth_percent"] is not None]
    out["targets_met"] = {"no_deadline_misses": plant_done["deadline_misses"] == 0,
                          "memory_growth_le_5_percent": bool(growth) and max(growth) <= 5.0,
                          "p99_le_0_5_ms": (plant_done["latency_ms"]["p99"] or 1e9) <= 0.5}
    return out


def main() -> int:
    ap = argument_parser(__doc__)
    ap.add_argument("--minutes", type=float, default=10.0)
    ap.add_argument("--warmup-s", type=float, default=20.0, help="RSS at start is sampled this long into the flight")
    ap.add_argument("--rt-priority", type=int, default=0)
    ap.add_argument("--cpu", default="", help="pin the plant's and the controller's loop threads to this CPU")
    ap.add_argument("--fc-cpu", default="", help="pin the controller's loop thread to this CPU instead (with "
                    "--keep-cpu-awake it is kept awake too)")
    ap.add_argument("--keep-cpu-awake", action="store_true",
                    help="with --cpu: keep that CPU from halting (interfaces.realtime.keep_cpu_awake), floor too")
    ap.add_argument("--floor-s", type=float, default=120.0,
                    help="seconds of the bare ping-pong baseline, half before and half after the soak (0: skip)")
    ap.add_argument("--fc-impl", default="python",
                    help="comma-separated controllers to soak one after the other: python, c (default python)")
    ap.add_argument("--keep", metavar="DIR", help="copy the run's logs and recording here (a new directory)")
    args = ap.parse_args()
    artifact = Path(args.artifact)
    impls = [s.strip() for s in args.fc_impl.split(",") if s.strip()]
    if not impls or any(i not in ("python", "c") for i in impls) or len(set(impls)) != len(impls):
        print(f"bench_soak: --fc-impl {args.fc_impl!r}: a comma-separated list of python and c", file=sys.stderr)
        return 2
    if args.keep and Path(args.keep).exists():
        print(f"bench_soak: {args.keep} exists (a run directory is never overwritten)", file=sys.stderr)
        return 2
    if not artifact.exists():
        print(f"bench_soak: {artifact} missing (hsv design synthesize --method pdt --out {artifact})", file=sys.stderr)
        return 2
    if args.keep_cpu_awake and not args.cpu:
        print("bench_soak: --keep-cpu-awake needs --cpu", file=sys.stderr)
        return 2
    if "c" in impls:
        from hsv.fsw.launch import ensure_built

        ensure_built()
    result: dict[str, Any] = {"cpus": os.cpu_count(), "load_average_at_start": list(os.getloadavg()),
                              "minutes": args.minutes, "control_hz": 1000, "telemetry": True, "signing": True}
    result["keep_cpu_awake"] = args.keep_cpu_awake
    fc_cpu = args.fc_cpu or args.cpu
    result["cpus_of_the_loops"] = {"plant": args.cpu, "controller": fc_cpu}
    # the plant keeps its own CPU awake (hsv plant --keep-cpu-awake); a controller CPU of its own gets one here
    awake_cpus = sorted({c for c in (args.cpu, fc_cpu) if c}) if args.keep_cpu_awake else []
    floors: list[dict[str, Any]] = []

    def measure_floor(seconds: float) -> None:
        spinners = [keep_cpu_awake(int(c)) for c in awake_cpus]
        try:
            floors.append(platform_floor(seconds, args.cpu, args.rt_priority, fc_cpu=fc_cpu))
        finally:
            for spinner in spinners:
                spinner.terminate()
                spinner.wait(5)

    if args.floor_s > 0:  # half before the soaks, half after: a change of the machine's load hits both
        measure_floor(args.floor_s / 2)
    keep = Path(args.keep) if args.keep else None
    flights = {impl: soak(args, artifact, impl, None if keep is None else
                          (keep if len(impls) == 1 else keep / impl)) for impl in impls}
    first = flights[impls[0]]
    result.update(first)  # the first controller's figures at the top level, as with one controller
    result["targets_met"] = dict(first["targets_met"])
    if len(impls) > 1:
        result["by_impl"] = flights
        misses = {impl: f["deadline_misses"] for impl, f in flights.items()}
        result["deadline_misses_by_impl"] = misses
        if "c" in misses and "python" in misses:
            result["targets_met"]["c_misses_le_python"] = misses["c"] <= misses["python"]
    if args.floor_s > 0:
        measure_floor(args.floor_s / 2)
        steps = sum(f["steps"] for f in floors)
        misses_floor = sum(f["deadline_misses"] for f in floors)
        floor_rate = misses_floor / steps
        result["platform_floor"] = {"runs": floors, "steps": steps, "deadline_misses": misses_floor,
                                    "deadline_miss_percent": 100.0 * floor_rate}
        for f in flights.values():
            rate = f["deadline_misses"] / max(1, f["steps"])
            f["deadline_miss_percent"] = 100.0 * rate
            # with no miss in the floor, one miss per floor's worth of steps is the smallest rate it can show
            f["miss_rate_over_floor"] = rate / max(floor_rate, 1.0 / steps)
            f["targets_met"]["misses_le_3x_floor"] = f["miss_rate_over_floor"] <= 3.0
        for key in ("deadline_miss_percent", "miss_rate_over_floor"):
            result[key] = first[key]
        result["targets_met"]["misses_le_3x_floor"] = first["targets_met"]["misses_le_3x_floor"]
    result["load_average_at_end"] = list(os.getloadavg())
    print(json.dumps(result, indent=2, sort_keys=True))
    return 0


if __name__ == "__main__":
    sys.exit(main())
