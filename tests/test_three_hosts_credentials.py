"""zenoh with credentials across hosts: a session without them cannot read or write the topics (root, netns).

The three hosts of ``tests/test_three_hosts.py`` (plant, controller, ground station; zenoh on TLS with the
credentials of ``hsv keygen --zenoh``) and a fourth, an intruder joined to the controller's host by its own
veth pair (10.211.3.2 -- 10.211.3.1, routed to the controller's zenoh listener on 10.211.2.1). While a
real-time flight streams its telemetry, the intruder opens zenoh sessions on the controller's listener:

* ``control``: the deployment's own client credentials. It must receive telemetry (the window is live and
  the intruder's host reaches the listener), and it publishes nothing;
* ``plain``: no credentials, plain TCP; ``ca_only``: TLS trusting the deployment's CA but without a
  certificate of it (all that an outsider who read the public ``ca.crt`` can do); ``wrong_password``: the
  right certificate and a wrong password; ``foreign_cert``: a certificate of another CA and the right
  password. Each of these, as a zenoh client (refused when it opens) and as a peer (a session that keeps
  retrying in the background), subscribes to the vehicle's keys and publishes fake telemetry and a fake
  ``flight_end`` event through the window.

Each refused session receives 0 samples, and the bridge records the flight as without the intruder: every
step, none of the fakes (no bad payload, no foreign step, no early end).
"""

from __future__ import annotations

import inspect
import json
import os
import subprocess
import sys
from collections.abc import Iterator
from pathlib import Path

import pytest
from test_service import HSV, Proc
from test_three_hosts import (
    HOLD_SCENARIO,
    REASON,
    ZENOH_LISTENER,
    _in,
    _ip,
    fly,
    hosts,
    service_artifact,
    wait_flying,
    zenoh_keys,
)

from interfaces.topics import DEFAULT_VEHICLE

__all__ = ["hosts", "service_artifact", "zenoh_keys"]  # the fixtures, shared with test_three_hosts

pytestmark = pytest.mark.skipif(REASON is not None, reason=REASON or "")

WINDOW_S = 3.0
"""How long each intruder session listens and publishes, while the flight streams."""


def _intruder(endpoint: str, vehicle: str, window_s: float, cases: list[dict[str, object]]) -> None:
    """Open each case's zenoh session (raw zenoh config: an intruder does not use our library), subscribe to the
    vehicle's keys, publish fakes (unless ``quiet``) for ``window_s``; print one JSON line per case. Runs as a
    process of its own in the intruder's namespace (``python -c`` of this function's source)."""
    import json
    import struct
    import threading
    import time

    import zenoh

    fake_record = struct.pack("<dI", 1e6, 999_999).ljust(64, b"\xff")  # wrong size: a bad payload if it arrived
    fake_end = json.dumps({"kind": "flight_end", "step": 0, "t_s": 0.0, "summary": {"steps": 1}}).encode()
    for case in cases:
        conf = zenoh.Config()
        conf.insert_json5("mode", json.dumps(case["mode"]))
        conf.insert_json5("connect/endpoints", json.dumps([f"{case['scheme']}/{endpoint}"]))
        conf.insert_json5("scouting/multicast/enabled", "false")
        for key, value in dict(case.get("config", {})).items():  # type: ignore[call-overload]
            conf.insert_json5(key, json.dumps(value))
        out: dict[str, object] = {"event": "case", "case": case["name"], "mode": case["mode"], "received": 0,
                                  "published": 0}
        try:
            session = zenoh.open(conf)
        except zenoh.ZError as exc:
            print(json.dumps({**out, "opened": False, "error": str(exc).split(" at /")[0]}), flush=True)
            continue
        got: list[bytes] = []  # samples from others (a session also receives its own puts: counted apart)
        own = [0]
        lock = threading.Lock()

        def on_sample(sample: zenoh.Sample, got: list[bytes] = got, own: list[int] = own,
                      lock: threading.Lock = lock) -> None:
            payload = sample.payload.to_bytes()
            with lock:
                if payload in (fake_record, fake_end):
                    own[0] += 1
                else:
                    got.append(payload)

        sub = session.declare_subscriber(f"hsv/{vehicle}/**", on_sample)
        published = 0
        deadline = time.monotonic() + window_s
        while time.monotonic() < deadline:
            if not case.get("quiet"):
                session.put(f"hsv/{vehicle}/fc/telemetry", fake_record)
                session.put(f"hsv/{vehicle}/fc/event", fake_end)
                published += 2
            time.sleep(0.05)
        sub.undeclare()
        session.close()
        with lock:
            print(json.dumps({**out, "opened": True, "received": len(got), "published": published,
                              "own_received": own[0]}), flush=True)
    print(json.dumps({"event": "done"}), flush=True)


@pytest.fixture
def intruder_host(hosts: dict[str, str]) -> Iterator[str]:
    """A fourth namespace on its own veth pair to the controller's host, routed to its listener; deleted after."""
    name = f"hsvi{hosts['plant'][4:]}"
    inner, outer = f"i{hosts['plant'][4:]}", f"j{hosts['plant'][4:]}"
    try:
        _ip("netns", "add", name)
        _ip("-n", name, "link", "set", "lo", "up")
        _ip("link", "add", inner, "netns", name, "type", "veth", "peer", "name", outer, "netns", hosts["fc"])
        _ip("-n", name, "addr", "add", "10.211.3.2/24", "dev", inner)
        _ip("-n", hosts["fc"], "addr", "add", "10.211.3.1/24", "dev", outer)
        _ip("-n", name, "link", "set", inner, "up")
        _ip("-n", hosts["fc"], "link", "set", outer, "up")
        _ip("-n", name, "route", "add", "default", "via", "10.211.3.1")
        yield name
    finally:
        subprocess.run(["ip", "netns", "delete", name], capture_output=True)


def _cases(keys: Path, foreign: Path) -> list[dict[str, object]]:
    tls = "transport/link/tls/"
    ca = {f"{tls}root_ca_certificate": str(keys / "ca.crt"), f"{tls}enable_mtls": True}
    password = (keys / "password").read_text().strip()

    def cert(where: Path) -> dict[str, object]:
        return {f"{tls}connect_certificate": str(where / "client.crt"),
                f"{tls}connect_private_key": str(where / "client.key")}

    def user(secret: str) -> dict[str, object]:
        return {"transport/auth/usrpwd/user": "hsv", "transport/auth/usrpwd/password": secret}

    refused = {"plain": ("tcp", {}), "ca_only": ("tls", ca),
               "wrong_password": ("tls", {**ca, **cert(keys), **user(password + "x")}),
               "foreign_cert": ("tls", {**ca, **cert(foreign), **user(password)})}
    cases: list[dict[str, object]] = [{"name": "control", "mode": "client", "scheme": "tls", "quiet": True,
                                       "config": {**ca, **cert(keys), **user(password)}}]
    for mode in ("client", "peer"):
        cases += [{"name": name, "mode": mode, "scheme": scheme, "config": config}
                  for name, (scheme, config) in refused.items()]
    return cases


def test_a_session_without_the_credentials_cannot_read_or_write_the_topics(
        hosts: dict[str, str], intruder_host: str, tmp_path: Path, service_artifact: Path) -> None:
    keys = Path(hosts["zenoh_keys"])
    foreign = tmp_path / "foreign"  # a complete set of another CA: a valid-looking certificate, not this deployment's
    subprocess.run([*HSV, "keygen", "--zenoh", str(foreign), "--zenoh-host", ZENOH_LISTENER], check=True,
                   capture_output=True, timeout=60)
    cases = _cases(keys, foreign)
    duration_s = 4.0 + WINDOW_S * len(cases) + 4.0  # the intruder's cases one after the other, inside the flight
    scenario = tmp_path / "hold.toml"
    scenario.write_text(HOLD_SCENARIO.format(duration=duration_s))
    results: list[dict[str, object]] = []

    def intrude(fc: Proc) -> None:
        wait_flying(tmp_path / "fc_log.csv", 100)
        source = (f"{inspect.getsource(_intruder)}\n_intruder({f'{ZENOH_LISTENER}:7447'!r}, {DEFAULT_VEHICLE!r}, "
                  f"{WINDOW_S!r}, {cases!r})\n")
        env = {k: v for k, v in os.environ.items() if not k.startswith("HSV_ZENOH_")}
        probe = Proc(_in(intruder_host, [sys.executable, "-c", source]), tmp_path / "intruder.log", env=env)
        try:
            for _ in cases:
                results.append(probe.wait_event("case", timeout_s=WINDOW_S + 30.0))
            probe.wait_event("done", 30.0)
        finally:
            probe.stop()

    out = fly(tmp_path, service_artifact, scenario, hosts, lockstep=False, during=intrude)
    print(json.dumps({"intruder": results}), file=sys.stderr)
    control, refused = results[0], results[1:]
    assert control["case"] == "control" and control["opened"] and int(control["received"]) > 0, control  # type: ignore[call-overload]
    assert len(refused) == 8
    for r in refused:
        assert r["received"] == 0, r
        assert r["opened"] == (r["mode"] == "peer"), r  # a client is refused when it opens; a peer keeps retrying
        if r["opened"]:
            # it published through the whole window, and its session worked (its own puts came back to it)
            assert int(r["published"]) > 0 and int(r["own_received"]) > 0, r  # type: ignore[call-overload]
    steps = round(duration_s / 0.01)
    plant, fc, bridge = out["plant"], out["fc"], out["bridge"]
    assert plant["steps"] == steps and fc["end_reason"] == "flight complete"  # type: ignore[index]
    # the recording as without the intruder: every step, no fake record (bad payload, foreign step), no early end
    assert bridge["rows"] == bridge["expected_rows"] == steps, bridge  # type: ignore[index]
    assert bridge["bad_payloads"] == 0 and bridge["last_step"] == steps - 1, bridge  # type: ignore[index]
    assert (tmp_path / "rec.rrd").stat().st_size > 0

