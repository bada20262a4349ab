"""The three processes on three hosts: network namespaces joined by veth pairs, as root.

plant (10.211.1.1) -- veth -- (10.211.1.2) fc (10.211.2.1) -- veth -- (10.211.2.2) ground station

Every address lives inside namespaces this test creates (and deletes). Skipped, with the reason,
where ``ip netns`` is not permitted (not root, no iproute2, no CAP_SYS_ADMIN).
"""

from __future__ import annotations

import json
import os
import shutil
import subprocess
import sys
import time
import uuid
from collections.abc import Iterator
from pathlib import Path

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


@pytest.fixture
def hosts() -> Iterator[dict[str, str]]:
    """Three namespaces, the plant and ground-station links to the controller's; deleted afterwards."""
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
        yield {**ns, "plant_if": f"p{tag}", "fc_plant_if": f"f{tag}"}
    finally:
        for name in ns.values():
            subprocess.run(["ip", "netns", "delete", name], capture_output=True)


def _in(ns: str | None, argv: list[str]) -> list[str]:
    return ["ip", "netns", "exec", ns, *argv] if ns else argv


def fly(tmp: Path, artifact: Path, scenario: Path, hosts: dict[str, str] | None, *, lockstep: bool,
        during: object = None) -> dict[str, object]:
    """Plant, controller and rerun bridge, each on its host (or all on 127.0.0.1 when ``hosts`` is None)."""
    plant_ip, fc_plant_side, fc_gs_ip = ("10.211.1.1", "10.211.1.2", "10.211.2.1") if hosts else ("127.0.0.1",) * 3
    ns = hosts or {}
    procs: list[Proc] = []
    try:
        plant = Proc(_in(ns.get("plant"), [*HSV, "plant", "--host", plant_ip, "--port", "4560", "--scenario",
                                           str(scenario), "--log", str(tmp / "plant_log.csv"), "--start-gate",
                                           *(["--lockstep"] if lockstep else [])]), tmp / "plant.log", stdin=True)
        procs.append(plant)
        plant.wait_event("ready")
        fc = Proc(_in(ns.get("fc"), [*HSV, "fc", "--artifact", str(artifact), "--plant-host", plant_ip,
                                     "--plant-port", "4560", "--gs-host", fc_gs_ip, "--gs-port", "5760",
                                     "--zenoh-mode", "peer", "--zenoh-listen", f"tcp/{fc_gs_ip}:7447",
                                     "--zenoh-connect", "", "--log", str(tmp / "fc_log.csv")]), tmp / "fc.log")
        procs.append(fc)
        fc.wait_event("ready", 60)  # its zenoh listener is up: the bridge (a client) can connect
        bridge = Proc(_in(ns.get("gs"), [*HSV, "gs", "bridge", "--viewer", "none", "--rrd", str(tmp / "rec.rrd"),
                                         "--zenoh-mode", "client", "--zenoh-listen", "",
                                         "--zenoh-connect", f"tcp/{fc_gs_ip}:7447", "--fc-wait", "60"]),
                      tmp / "bridge.log")
        procs.append(bridge)
        bridge.wait_event("ready", 60)
        fc.wait_event("linked", 60)
        plant.wait_event("hold", 60)  # everyone is up: release step 0
        plant.send_line()
        if during is not None:
            during(fc)  # type: ignore[operator]
        plant_done = plant.wait_event("done", 120)["summary"]
        fc_done = fc.wait_event("done", 60)["summary"]
        bridge.wait_event("done", 60)
        assert fc_plant_side  # the controller's address on the plant link (documentation of the topology)
    finally:
        for p in reversed(procs):
            p.stop()
    return {"plant": plant_done, "fc": fc_done, "fc_events": fc}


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
    assert (tmp_path / "three" / "rec.rrd").stat().st_size > 0  # telemetry crossed to the third host


def test_plant_link_down_fires_the_failsafe_in_time_and_the_flight_recovers(
        hosts: dict[str, str], tmp_path: Path, service_artifact: Path) -> None:
    """Real time: the plant's link drops every packet for 1 s mid-flight. The controller's state-stream failsafe
    (10 periods = 0.1 s) fires within its timeout, clears when the link returns, and the flight ends."""
    scenario = tmp_path / "hold.toml"
    duration = 8.0
    scenario.write_text(HOLD_SCENARIO.format(duration=duration))
    events: list[dict[str, object]] = []

    def cut_link(fc: Proc) -> None:
        deadline = time.monotonic() + 30.0  # flying: the controller's log has rows
        while not (tmp_path / "fc_log.csv").exists() or len((tmp_path / "fc_log.csv").read_text().splitlines()) < 150:
            assert time.monotonic() < deadline, "the flight did not start"
            time.sleep(0.05)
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
