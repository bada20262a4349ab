"""The three processes on three hosts: network namespaces joined by veth pairs, as root.

plant (10.211.1.1) -- veth -- (10.211.1.2) fc (10.211.2.1) -- veth -- (10.211.2.2) ground station

Every address lives inside namespaces this test creates (and deletes). Skipped, with the reason,
where ``ip netns`` is not permitted (not root, no iproute2, no CAP_SYS_ADMIN).

Across the namespaces zenoh runs with credentials, as on a rig: ``hsv keygen --zenoh`` makes a set
(the listener's certificate names 10.211.2.1), the controller's peer session listens on
``tls/10.211.2.1:7447`` with the server certificate and the user dictionary, the bridge connects with
the client certificate and the password (``HSV_ZENOH_*``; ``tests/test_three_hosts_credentials.py``
shows a session without them refused). The single-host flights they are compared with stay open on
loopback.

The delay on the plant-controller link is ``tc netem`` where the kernel has it; where it has not
(sch_netem missing: "Specified qdisc kind is unknown"), a TCP relay in the controller's namespace
(``_delay_relay``) that holds every chunk the delay before passing it on, in both directions.
"""

from __future__ import annotations

import inspect
import json
import os
import shutil
import subprocess
import sys
import time
import uuid
from collections.abc import Iterator
from pathlib import Path
from typing import Any, cast

import numpy as np
import pytest
from test_service import HSV, Proc, read_csv, service_artifact

from interfaces.state import STATE_NAMES

__all__ = ["service_artifact"]

HOLD_SCENARIO = """
name = "three-hosts"
description = "hold the trim (no reference change: nothing but the links differ between the runs)"
duration_s = {duration}
disturbance = "paper"
[initial]
velocity_ftps = 8500.0
altitude_ft = 86000.0
"""


def _netns_unavailable() -> str | None:
    if os.geteuid() != 0:
        return "needs root (ip netns)"
    if shutil.which("ip") is None or shutil.which("iptables") is None:
        return "needs iproute2 (ip) and iptables"
    probe = f"hsvprobe{uuid.uuid4().hex[:6]}"
    made = subprocess.run(["ip", "netns", "add", probe], capture_output=True, text=True)
    if made.returncode != 0:
        return f"ip netns not permitted here: {made.stderr.strip()}"
    subprocess.run(["ip", "netns", "delete", probe], capture_output=True)
    return None


REASON = _netns_unavailable()
pytestmark = pytest.mark.skipif(REASON is not None, reason=REASON or "")


def _ip(*args: str) -> None:
    subprocess.run(["ip", *args], check=True, capture_output=True, text=True)


ZENOH_LISTENER = "10.211.2.1"
"""The controller's address on the ground-station link: its zenoh peer session listens there."""


@pytest.fixture(scope="module")
def zenoh_keys(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """A set of zenoh credentials (``hsv keygen --zenoh``) whose listener certificate names the controller."""
    keys = tmp_path_factory.mktemp("zenoh") / "keys"
    subprocess.run([*HSV, "keygen", "--zenoh", str(keys), "--zenoh-host", ZENOH_LISTENER], check=True,
                   capture_output=True, timeout=60)
    return keys


@pytest.fixture
def hosts(zenoh_keys: Path) -> Iterator[dict[str, str]]:
    """Three namespaces, the plant and ground-station links to the controller's; deleted afterwards
    (``zenoh_keys``: the credentials directory)."""
    tag = uuid.uuid4().hex[:6]
    ns = {"plant": f"hsvp{tag}", "fc": f"hsvf{tag}", "gs": f"hsvg{tag}"}
    try:
        for name in ns.values():
            _ip("netns", "add", name)
            _ip("-n", name, "link", "set", "lo", "up")
        links = ((("plant", f"p{tag}", "10.211.1.1/24"), ("fc", f"f{tag}", "10.211.1.2/24")),
                 (("fc", f"h{tag}", "10.211.2.1/24"), ("gs", f"g{tag}", "10.211.2.2/24")))
        for (a, ia, addr_a), (b, ib, addr_b) in links:
            _ip("link", "add", ia, "netns", ns[a], "type", "veth", "peer", "name", ib, "netns", ns[b])
            _ip("-n", ns[a], "addr", "add", addr_a, "dev", ia)
            _ip("-n", ns[b], "addr", "add", addr_b, "dev", ib)
            _ip("-n", ns[a], "link", "set", ia, "up")
            _ip("-n", ns[b], "link", "set", ib, "up")
        yield {**ns, "plant_if": f"p{tag}", "fc_plant_if": f"f{tag}", "gs_if": f"g{tag}",
               "fc_gs_if": f"h{tag}", "zenoh_keys": str(zenoh_keys)}
    finally:
        for name in ns.values():
            subprocess.run(["ip", "netns", "delete", name], capture_output=True)


def _in(ns: str | None, argv: list[str]) -> list[str]:
    return ["ip", "netns", "exec", ns, *argv] if ns else argv


def fly(tmp: Path, artifact: Path, scenario: Path, hosts: dict[str, str] | None, *, lockstep: bool,
        during: object = None, plant_via: tuple[str, int] | None = None,
        fc_options: tuple[str, ...] = ()) -> dict[str, object]:
    """Plant, controller and rerun bridge, each on its host (or all on 127.0.0.1 when ``hosts`` is None).
    ``plant_via``: the (address, port) the controller connects to for the plant (a relay) instead of the plant;
    ``fc_options``: more options of ``hsv fc``. Across hosts zenoh runs on TLS with the credentials of
    ``hosts["zenoh_keys"]`` (module docstring); on one host it is open, on loopback."""
    from hsv.keygen_zenoh import connector_env, listener_env

    plant_ip, fc_plant_side, fc_gs_ip = ("10.211.1.1", "10.211.1.2", ZENOH_LISTENER) if hosts else ("127.0.0.1",) * 3
    fc_plant_host, fc_plant_port = plant_via or (plant_ip, 4560)
    ns = hosts or {}
    keys = Path(ns["zenoh_keys"]) if hosts else None
    scheme = "tls" if keys else "tcp"
    fc_env = dict(os.environ, **listener_env(keys)) if keys else None
    bridge_env = dict(os.environ, **connector_env(keys)) if keys else None
    procs: list[Proc] = []
    try:
        plant = Proc(_in(ns.get("plant"), [*HSV, "plant", "--host", plant_ip, "--port", "4560", "--scenario",
                                           str(scenario), "--log", str(tmp / "plant_log.csv"), "--start-gate",
                                           *(["--lockstep"] if lockstep else [])]), tmp / "plant.log", stdin=True)
        procs.append(plant)
        plant.wait_event("ready")
        fc = Proc(_in(ns.get("fc"), [*HSV, "fc", "--artifact", str(artifact), "--plant-host", fc_plant_host,
                                     "--plant-port", str(fc_plant_port), "--gs-host", fc_gs_ip, "--gs-port", "5760",
                                     "--zenoh-mode", "peer", "--zenoh-listen", f"{scheme}/{fc_gs_ip}:7447",
                                     "--zenoh-connect", "", "--log", str(tmp / "fc_log.csv"), *fc_options]),
                  tmp / "fc.log", env=fc_env)
        procs.append(fc)
        fc.wait_event("ready", 60)  # its zenoh listener is up: the bridge (a client) can connect
        bridge = Proc(_in(ns.get("gs"), [*HSV, "gs", "bridge", "--viewer", "none", "--rrd", str(tmp / "rec.rrd"),
                                         "--zenoh-mode", "client", "--zenoh-listen", "",
                                         "--zenoh-connect", f"{scheme}/{fc_gs_ip}:7447", "--fc-wait", "60"]),
                      tmp / "bridge.log", env=bridge_env)
        procs.append(bridge)
        bridge.wait_event("ready", 60)
        fc.wait_event("linked", 60)
        plant.wait_event("hold", 60)  # everyone is up: release step 0
        plant.send_line()
        if during is not None:
            during(fc)  # type: ignore[operator]
        plant_done = plant.wait_event("done", 120)["summary"]
        fc_done = fc.wait_event("done", 60)["summary"]
        bridge_done = bridge.wait_event("done", 60)["summary"]
        assert fc_plant_side  # the controller's address on the plant link (documentation of the topology)
    finally:
        for p in reversed(procs):
            p.stop()
    return {"plant": plant_done, "fc": fc_done, "fc_events": fc, "bridge": bridge_done}


def wait_flying(log: Path, lines: int, timeout_s: float = 30.0) -> None:
    """Wait until the controller's flight log ``log`` has ``lines`` lines (flying: it has rows)."""
    deadline = time.monotonic() + timeout_s
    while not log.exists() or len(log.read_text().splitlines()) < lines:
        assert time.monotonic() < deadline, "the flight did not start"
        time.sleep(0.05)


def _cut(hosts: dict[str, str], action: str) -> None:
    """Drop (``-A``) or pass again (``-D``) every packet arriving on the plant link, at both ends: the
    link is down for TCP (it retransmits), the sockets see no error."""
    for ns, dev in ((hosts["plant"], hosts["plant_if"]), (hosts["fc"], hosts["fc_plant_if"])):
        subprocess.run(["ip", "netns", "exec", ns, "iptables", action, "INPUT", "-i", dev, "-j", "DROP"], check=True,
                       capture_output=True)


def _without_compute(rows: list[dict[str, str]]) -> list[dict[str, str]]:
    from interfaces.topics import WALL_CLOCK_FIELDS

    return [{k: v for k, v in r.items() if k not in WALL_CLOCK_FIELDS} for r in rows]


def test_three_host_lockstep_log_equals_the_single_host_log(hosts: dict[str, str], tmp_path: Path,
                                                           service_artifact: Path) -> None:
    scenario = tmp_path / "hold.toml"
    scenario.write_text(HOLD_SCENARIO.format(duration=4.0))
    (tmp_path / "one").mkdir()
    (tmp_path / "three").mkdir()
    one = fly(tmp_path / "one", service_artifact, scenario, None, lockstep=True)
    three = fly(tmp_path / "three", service_artifact, scenario, hosts, lockstep=True)
    steps = round(4.0 / 0.01)
    assert one["plant"]["steps"] == three["plant"]["steps"] == steps  # type: ignore[index]
    a, b = read_csv(tmp_path / "one" / "fc_log.csv"), read_csv(tmp_path / "three" / "fc_log.csv")
    assert len(a) == len(b) == steps
    assert _without_compute(a) == _without_compute(b)
    # and both are the offline loop's flight, to the bit
    from hsv.scenario import load_scenario
    from hsv.sim import simulate
    from interfaces.artifact import load_artifact

    offline = simulate(scenario=load_scenario(scenario), artifact=load_artifact(service_artifact))
    np.testing.assert_array_equal(np.array([[float(r[n]) for n in STATE_NAMES] for r in b]), offline.x)
    assert (tmp_path / "three" / "rec.rrd").stat().st_size > 0  # telemetry crossed to the third host (over TLS)
    assert one["bridge"]["rows"] == three["bridge"]["rows"] == steps  # type: ignore[index]  # every step recorded


def test_plant_link_down_fires_the_failsafe_in_time_and_the_flight_recovers(
        hosts: dict[str, str], tmp_path: Path, service_artifact: Path) -> None:
    """Real time: the plant's link drops every packet for 1 s mid-flight. The controller's state-stream failsafe
    (10 periods = 0.1 s) fires within its timeout, clears when the link returns, and the flight ends."""
    scenario = tmp_path / "hold.toml"
    duration = 8.0
    scenario.write_text(HOLD_SCENARIO.format(duration=duration))
    events: list[dict[str, object]] = []

    def cut_link(fc: Proc) -> None:
        wait_flying(tmp_path / "fc_log.csv", 150)
        _cut(hosts, "-A")
        down_s = time.monotonic()
        failsafe = fc.wait_event("failsafe", 5.0)
        events.append({**failsafe, "seen_after_s": time.monotonic() - down_s})
        while time.monotonic() - down_s < 1.0:
            time.sleep(0.01)
        _cut(hosts, "-D")
        events.append(fc.wait_event("failsafe_cleared", 10.0))

    out = fly(tmp_path, service_artifact, scenario, hosts, lockstep=False, during=cut_link)
    fired, cleared = events
    assert fired["kind"] == "state_lost" and cleared["kind"] == "state_lost"
    timeout_s = 10 * 0.01
    assert timeout_s <= float(fired["after_s"]) <= timeout_s + 0.05  # type: ignore[arg-type]
    assert float(fired["seen_after_s"]) < 0.5  # type: ignore[arg-type]
    plant, fc = out["plant"], out["fc"]
    assert plant["steps"] == round(duration / 0.01) and plant["end_reason"] == "flight complete"  # type: ignore[index]
    assert fc["end_reason"] == "flight complete" and fc["state_losses"] == 1  # type: ignore[index]
    assert plant["deadline_misses"] > 0  # type: ignore[index]  # the outage was real
    print(json.dumps({"failsafe_after_s": fired["after_s"], "deadline_misses": plant["deadline_misses"]}),  # type: ignore[index]
          file=sys.stderr)


def test_ground_station_link_down_holds_the_reference_in_time_and_recovers(
        hosts: dict[str, str], tmp_path: Path, service_artifact: Path) -> None:
    """Real time: a station on the ground-station host heartbeats (``hsv gs watch``); its link is taken down
    (``ip link set ... down``) for 3.5 s. The controller's ground-station-loss failsafe (``--gcs-timeout 2``)
    fires within its timeout of the last message heard, clears when the link is up again and a station
    is heard, and the flight completes."""
    scenario = tmp_path / "hold.toml"
    duration = 14.0
    scenario.write_text(HOLD_SCENARIO.format(duration=duration))
    events: list[dict[str, object]] = []
    gcs_timeout_s = 2.0  # twice the stations' heartbeat period (a shorter one flaps with the heartbeat's jitter)
    stations: list[Proc] = []

    def station() -> Proc:
        """A station on the ground-station host, once it hears the vehicle (it answers its heartbeats)."""
        watch = Proc(_in(hosts["gs"], [*HSV, "gs", "watch", "--host", "10.211.2.1", "--port", "5760",
                                       "--timeout", "60"]), tmp_path / f"watch{len(stations)}.log")
        stations.append(watch)  # stopped when the flight has ended
        deadline = time.monotonic() + 30.0
        assert watch.p.stdout is not None
        while not watch.p.stdout.readline().startswith("t="):
            assert time.monotonic() < deadline, "the station heard nothing"
        return watch

    def cut_gs_link(fc: Proc) -> None:
        station()
        time.sleep(1.5)  # a heartbeat of the station's reaches the controller (1 Hz)
        _ip("-n", hosts["gs"], "link", "set", hosts["gs_if"], "down")
        down_s = time.monotonic()
        failsafe = fc.wait_event("failsafe", 10.0)
        events.append({**failsafe, "seen_after_s": time.monotonic() - down_s})
        while time.monotonic() - down_s < 3.5:
            time.sleep(0.01)
        _ip("-n", hosts["gs"], "link", "set", hosts["gs_if"], "up")
        up_s = time.monotonic()
        station()  # a station connects again, as stock ground stations do (the first one gave up on its link)
        cleared = fc.wait_event("failsafe_cleared", 20.0)
        events.append({**cleared, "seen_after_s": time.monotonic() - up_s})

    try:
        out = fly(tmp_path, service_artifact, scenario, hosts, lockstep=False, during=cut_gs_link,
                  fc_options=("--gcs-timeout", repr(gcs_timeout_s)))
    finally:
        for station in stations:
            station.stop()
    fired, cleared = events
    assert fired["kind"] == "gcs_lost" and cleared["kind"] == "gcs_lost"
    # measured from the last message heard: at least the timeout, at most one check of the loop (10 Hz) more
    assert gcs_timeout_s <= float(fired["after_s"]) <= gcs_timeout_s + 0.3  # type: ignore[arg-type]
    assert float(fired["seen_after_s"]) <= gcs_timeout_s + 0.3  # type: ignore[arg-type]
    plant, fc = out["plant"], out["fc"]
    assert plant["end_reason"] == "flight complete" and fc["end_reason"] == "flight complete"  # type: ignore[index]
    assert fc["gcs_losses"] == 1, fc["failsafe_events"]  # type: ignore[index]
    print(json.dumps({"gcs_lost_after_s": fired["after_s"], "seen_after_link_down_s": fired["seen_after_s"],
                      "cleared_after_link_up_s": cleared["seen_after_s"]}), file=sys.stderr)


# ------------------------------------------------------------------ delay on the plant-controller link


def _delay_relay(listen_host: str, listen_port: int, target_host: str, target_port: int, delay_s: float) -> None:
    """A TCP relay that holds every chunk ``delay_s`` (from its arrival) before forwarding it, in both
    directions, in order. Runs as a process of its own (``python -c`` of this function's source): JSON lines
    on stdout, ``ready`` once listening, ``closed`` per connection with the holds it measured (ms)."""
    import json
    import queue
    import socket
    import threading
    import time

    def pump(src: socket.socket, dst: socket.socket, held: list[float]) -> None:
        chunks: queue.Queue[tuple[float, bytes]] = queue.Queue()

        def forward() -> None:
            while True:
                arrived, data = chunks.get()
                while (left := arrived + delay_s - time.monotonic()) > 0:
                    time.sleep(left)
                if not data:
                    dst.shutdown(socket.SHUT_WR)
                    return
                dst.sendall(data)
                held.append(time.monotonic() - arrived)

        sender = threading.Thread(target=forward, daemon=True)
        sender.start()
        while True:
            try:
                data = src.recv(65536)
            except OSError:
                data = b""
            chunks.put((time.monotonic(), data))
            if not data:
                break
        sender.join()

    def serve(client: socket.socket) -> None:
        try:
            upstream = socket.create_connection((target_host, target_port), timeout=5.0)
        except OSError:
            client.close()
            return
        upstream.settimeout(None)
        for sock in (client, upstream):
            sock.setsockopt(socket.IPPROTO_TCP, socket.TCP_NODELAY, 1)
        held: dict[str, list[float]] = {"to_plant": [], "to_fc": []}
        ways = [threading.Thread(target=pump, args=(client, upstream, held["to_plant"])),
                threading.Thread(target=pump, args=(upstream, client, held["to_fc"]))]
        for way in ways:
            way.start()
        for way in ways:
            way.join()
        client.close()
        upstream.close()

        def stats(values: list[float]) -> dict[str, float | int | None]:
            ms = sorted(v * 1e3 for v in values)

            def at(q: float) -> float | None:
                return ms[min(len(ms) - 1, round(q * (len(ms) - 1)))] if ms else None

            return {"chunks": len(ms), "min": ms[0] if ms else None, "p50": at(0.5), "p99": at(0.99),
                    "max": ms[-1] if ms else None}

        print(json.dumps({"event": "closed", "delay_ms": delay_s * 1e3,
                          **{way: stats(values) for way, values in held.items()}}), flush=True)

    server = socket.create_server((listen_host, listen_port))
    print(json.dumps({"event": "ready"}), flush=True)
    while True:
        client, _ = server.accept()
        threading.Thread(target=serve, args=(client,), daemon=True).start()


def _netem(hosts: dict[str, str], delay_ms: float) -> str | None:
    """``tc netem`` delay on both ends of the plant link (each direction ``delay_ms``); None when it worked,
    else what tc said (the kernel has no sch_netem)."""
    for ns, dev in ((hosts["plant"], hosts["plant_if"]), (hosts["fc"], hosts["fc_plant_if"])):
        out = subprocess.run(["ip", "netns", "exec", ns, "tc", "qdisc", "replace", "dev", dev, "root", "netem",
                              "delay", f"{delay_ms}ms"], capture_output=True, text=True)
        if out.returncode != 0:
            return (out.stderr or out.stdout).strip() or f"tc exited {out.returncode}"
    return None


RELAY_PORT = 4561
"""The relay listens on the controller's own address of the plant link (10.211.1.2) and forwards to the
plant (10.211.1.1:4560): every byte still crosses the veth pair, held the delay on the way."""


def _fly_delayed(hosts: dict[str, str], tmp: Path, artifact: Path, scenario: Path, delay_ms: float,
                 method: str) -> dict[str, object]:
    """One real-time flight with ``delay_ms`` one way on the plant link, by ``method`` (netem or relay)."""
    tmp.mkdir()
    if method == "netem":
        assert _netem(hosts, delay_ms) is None
        out = fly(tmp, artifact, scenario, hosts, lockstep=False)
        out["plant_log"] = read_csv(tmp / "plant_log.csv")
        return out
    source = f"{inspect.getsource(_delay_relay)}\n_delay_relay('10.211.1.2', {RELAY_PORT}, '10.211.1.1', 4560, " \
             f"{delay_ms / 1e3!r})\n"
    relay = Proc(_in(hosts["fc"], [sys.executable, "-c", source]), tmp / "relay.log")
    try:
        relay.wait_event("ready", 30)
        out = fly(tmp, artifact, scenario, hosts, lockstep=False, plant_via=("10.211.1.2", RELAY_PORT))
        out["relay"] = relay.wait_event("closed", 30)  # the plant closed the link at the end of the flight
    finally:
        relay.stop()
    out["plant_log"] = read_csv(tmp / "plant_log.csv")
    return out


def _figures(out: dict[str, object]) -> dict[str, Any]:
    """What the plant and the controller reported (their summaries), the relay's holds, where it ended."""
    plant, fc = cast(dict[str, Any], out["plant"]), cast(dict[str, Any], out["fc"])
    relay = cast("dict[str, Any] | None", out.get("relay"))
    final = dict(zip(STATE_NAMES, fc["final_state"], strict=True))
    on_time_ms = [float(r["latency_us"]) / 1e3 for r in cast(list[dict[str, str]], out["plant_log"])
                  if r["deadline_missed"] == "0"]
    return {**{key: plant[key] for key in ("steps", "deadline_misses", "late_commands", "held_steps", "trim_steps",
                                           "controller_losses", "latency_ms", "end_reason")},
            "fc_deadline_misses": fc["deadline_misses"], "fc_compute_us": fc["compute_us"],
            "final_altitude_ft": final["altitude_ft"], "final_velocity_ftps": final["velocity_ftps"],
            "on_time_latency_ms": {"min": min(on_time_ms, default=None), "max": max(on_time_ms, default=None)},
            "on_time_after_the_deadline": sum(ms > 9.0 for ms in on_time_ms),  # counted on time, read too late
            "relay_held_ms": None if relay is None else {way: relay[way] for way in ("to_plant", "to_fc")}}


def test_delay_on_the_plant_link(hosts: dict[str, str], tmp_path: Path, service_artifact: Path) -> None:
    """Real time at 100 Hz (a command is on time within 0.9 x 10 ms of its step): one-way delays of 0, 2 and
    5 ms on the plant-controller link. 2 ms (a 4 ms round trip) fits: the state-to-command latency rises by
    the round trip and the loop holds. 5 ms (a 10 ms round trip) cannot: no command can reach the plant
    within 9 ms, the plant counts (nearly) every step a deadline miss, holds the late commands, declares the
    controller lost after 5 periods and flies its trim command after 20 in a row."""
    scenario = tmp_path / "hold.toml"
    duration = 3.0
    scenario.write_text(HOLD_SCENARIO.format(duration=duration))
    netem_error = _netem(hosts, 0.0)
    method = "netem" if netem_error is None else "relay"
    flights = {ms: _figures(_fly_delayed(hosts, tmp_path / f"{ms}ms", service_artifact, scenario, ms, method))
               for ms in (0.0, 2.0, 5.0)}
    print(json.dumps({"method": method, "netem": netem_error or "available", "one_way_delay_ms": flights}),
          file=sys.stderr)
    steps = round(duration / 0.01)
    base, near, far = flights[0.0], flights[2.0], flights[5.0]
    for fig in flights.values():
        assert fig["steps"] == steps and fig["end_reason"] == "flight complete", fig
        assert fig["fc_deadline_misses"] == fig["deadline_misses"], fig  # the controller sees the plant's counter
    if method == "relay":  # what the relay measured: it held every chunk at least the delay, both ways
        for ms, fig in flights.items():
            for way, held in fig["relay_held_ms"].items():
                assert held["chunks"] > steps // 2 and held["min"] >= ms, (ms, way, held)  # reads may coalesce
    # 0 and 2 ms: the loop holds (0-1 misses of 300 on a quiet machine; a burst of the shared machine's other
    # work can cost a quarter of a 3 s flight, and costs the 5 ms flight nothing it has not lost already);
    # the latency grows by the added round trip (4 ms; at least 3 ms at the median whatever the load does)
    assert base["deadline_misses"] < steps // 2 and near["deadline_misses"] < steps // 2, (base, near)
    p50 = {ms: fig["latency_ms"]["p50"] for ms, fig in ((0.0, base), (2.0, near))}
    assert p50[2.0] >= 4.0 and p50[2.0] - p50[0.0] >= 3.0, p50
    # 5 ms: no command can be on time. The plant counts most steps missed; the few it counts on time took at
    # least the 10 ms round trip too (read after their deadline: the plant's wait for them woke up late, and it
    # does not check the deadline again after the read -- 0-24 of 300 steps, more on a loaded machine)
    fewest = far["on_time_latency_ms"]["min"]
    assert fewest is None or fewest >= 10.0, far
    assert far["deadline_misses"] >= steps // 2 and far["late_commands"] >= far["deadline_misses"] - 5, far
    assert far["held_steps"] + far["trim_steps"] == far["deadline_misses"], far
    assert far["controller_losses"] >= 1 and far["trim_steps"] > 0, far
