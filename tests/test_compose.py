"""docker-compose.yml: validated by ``docker-compose config`` (no Docker engine here), and its entry
points run as plain local processes with the compose environment (hosts mapped to 127.0.0.1,
ports chosen free, ``hsv router`` standing in for the eclipse/zenoh image).
"""

from __future__ import annotations

import json
import os
import shutil
import subprocess
import sys
import time
from pathlib import Path
from typing import Any

import pytest
from test_service import HSV, Proc, free_port, read_csv, service_artifact, write_scenario

__all__ = ["service_artifact"]  # the session fixture, shared with test_service

ROOT = Path(__file__).resolve().parent.parent
COMPOSE = ROOT / "docker-compose.yml"
COMPOSE_HOST = ROOT / "docker-compose.host.yml"
DOCKER_COMPOSE = shutil.which("docker-compose")
SYSTEM_PYTHON = "/usr/bin/python3"  # Debian's docker-compose depends on python3-yaml

needs_compose = pytest.mark.skipif(DOCKER_COMPOSE is None, reason="docker-compose (Debian package) not installed")


def compose_config(path: Path) -> subprocess.CompletedProcess[str]:
    assert DOCKER_COMPOSE is not None
    return subprocess.run([DOCKER_COMPOSE, "-f", str(path), "config"], capture_output=True, text=True, timeout=60,
                          cwd=path.parent)


def compose_as_json(path: Path = COMPOSE) -> dict[str, Any]:
    """The normalised compose file (``docker-compose config``) as a dict."""
    out = compose_config(path)
    assert out.returncode == 0, out.stderr
    conv = subprocess.run([SYSTEM_PYTHON, "-c", "import json,sys,yaml; print(json.dumps(yaml.safe_load(sys.stdin)))"],
                          input=out.stdout, capture_output=True, text=True, timeout=30)
    assert conv.returncode == 0, conv.stderr
    return dict(json.loads(conv.stdout))


@needs_compose
@pytest.mark.parametrize("path", [COMPOSE, COMPOSE_HOST], ids=["bridge", "host"])
def test_compose_file_is_valid_and_an_invalid_one_is_rejected(tmp_path: Path, path: Path) -> None:
    assert compose_config(path).returncode == 0, compose_config(path).stderr
    broken = tmp_path / "docker-compose.yml"
    broken.write_text(path.read_text().replace("condition: service_healthy", "condition: whenever", 1))
    assert compose_config(broken).returncode != 0


@needs_compose
def test_compose_services_endpoints_and_health_checks() -> None:
    services = compose_as_json()["services"]
    assert set(services) == {"zenoh", "rerun", "plant", "fc", "gs", "operator"}
    assert {svc["image"] for svc in services.values()} == {"hsv-slpv:latest"}  # the project's image only
    assert services["zenoh"]["command"][:2] == ["hsv", "router"]
    for name in ("fc", "gs"):
        env = services[name]["environment"]
        assert env["HSV_ZENOH_CONNECT"] == "tcp/zenoh:7447" and env["HSV_ZENOH_MODE"] == "client"
    for name in ("rerun", "plant", "fc"):
        assert services[name]["healthcheck"]["test"][:4] == ["CMD", "python", "-m", "hsv.healthcheck"]
    assert services["fc"]["depends_on"]["plant"]["condition"] == "service_healthy"
    assert services["gs"]["environment"]["HSV_GS_HOST"] == "fc"  # `docker compose run gs hsv gs set-ref ...`
    assert services["plant"]["environment"]["HSV_PLANT_SUMMARY"] == "/runs/summary.json"


@needs_compose
def test_host_network_file_is_the_same_stack_on_loopback() -> None:
    """docker-compose.host.yml: every service on the host's network, no port bindings (1.29 refuses them
    there), every address 127.0.0.1, and otherwise the same services, commands and health checks."""
    bridge, host = compose_as_json(COMPOSE)["services"], compose_as_json(COMPOSE_HOST)["services"]
    assert set(host) == set(bridge)
    for name, svc in host.items():
        assert svc["network_mode"] == "host" and "ports" not in svc, name
        assert svc["command"][:2] == bridge[name]["command"][:2], name
        assert svc.get("healthcheck", {}).get("test") == bridge[name].get("healthcheck", {}).get("test"), name
        text = json.dumps(svc)
        assert "0.0.0.0" not in text and not any(f"{n}:" in text for n in ("tcp/zenoh", "//rerun", "//fc")), name
        for key, value in svc.get("environment", {}).items():
            if key.endswith("_HOST"):
                assert value == "127.0.0.1", (name, key)


def _localise(value: str, ports: dict[str, int], tmp: Path, artifact: Path, scenario: Path, *,
              argument: bool = False) -> str:
    """Map a compose value to loopback: host names (not in command arguments), ports, paths."""
    if argument and value in ("plant", "fc"):
        return value  # the `hsv plant` / `hsv fc` subcommands
    table = {
        "tcp/zenoh:7447": f"tcp/127.0.0.1:{ports['zenoh']}",
        "tcp/127.0.0.1:7447": f"tcp/127.0.0.1:{ports['zenoh']}",
        "rerun+http://rerun:9876/proxy": f"rerun+http://127.0.0.1:{ports['grpc']}/proxy",
        "rerun+http://127.0.0.1:9876/proxy": f"rerun+http://127.0.0.1:{ports['grpc']}/proxy",
        "plant": "127.0.0.1", "fc": "127.0.0.1", "0.0.0.0": "127.0.0.1",
        "4560": str(ports["plant"]), "5760": str(ports["gs"]), "9876": str(ports["grpc"]), "9090": str(ports["web"]),
        "/app/artifacts/gains-pdt.json": str(artifact), "paper": str(scenario),
    }
    if value in table:
        return table[value]
    if value.startswith("/runs/"):
        return str(tmp / value[len("/runs/"):])
    return value


@needs_compose
@pytest.mark.parametrize("path", [COMPOSE, COMPOSE_HOST], ids=["bridge", "host"])
def test_compose_entry_points_run_as_plain_processes(tmp_path: Path, service_artifact: Path, path: Path) -> None:
    services = compose_as_json(path)["services"]
    ports = {name: free_port() for name in ("zenoh", "plant", "gs", "grpc", "web")}
    scenario = write_scenario(tmp_path / "compose.toml", 5.0)

    def argv(name: str) -> tuple[list[str], dict[str, str]]:
        svc = services[name]
        cmd = [_localise(a, ports, tmp_path, service_artifact, scenario, argument=True) for a in svc["command"]]
        env = {k: _localise(str(v), ports, tmp_path, service_artifact, scenario)
               for k, v in svc.get("environment", {}).items()}
        if cmd[0] == "hsv":
            cmd = [*HSV, *cmd[1:]]
        elif cmd[0] == "rerun":
            cmd = [str(Path(sys.executable).with_name("rerun")), *cmd[1:]]
        return cmd, env

    def healthy(name: str, proc: Proc, timeout_s: float = 60.0) -> None:
        test = [_localise(a, ports, tmp_path, service_artifact, scenario, argument=True)
                for a in services[name]["healthcheck"]["test"]]
        assert test[:2] == ["CMD", "python"]
        deadline = time.monotonic() + timeout_s
        while subprocess.run([sys.executable, *test[2:]], timeout=30).returncode != 0:
            assert proc.p.poll() is None, f"{name} exited: {(tmp_path / f'{name}.log').read_text()[-2000:]}"
            assert time.monotonic() < deadline, f"{name} never became healthy"
            time.sleep(0.1)  # poll period of the health check (compose polls every 2 s)

    procs: list[Proc] = []

    def start(name: str, cmd: list[str], env: dict[str, str]) -> Proc:
        proc = Proc(cmd, tmp_path / f"{name}.log", env=dict(os.environ, **env))
        procs.append(proc)
        return proc

    try:
        router = start("zenoh", [*HSV, "router", "--listen", f"tcp/127.0.0.1:{ports['zenoh']}"], {})
        router.wait_event("ready")
        healthy("rerun", start("rerun", *argv("rerun")))
        plant = start("plant", *argv("plant"))
        healthy("plant", plant)
        fc = start("fc", *argv("fc"))
        healthy("fc", fc)
        bridge = start("gs", *argv("gs"))
        operator = start("operator", *argv("operator"))
        plant_done = plant.wait_event("done", timeout_s=60)["summary"]
        fc_done = fc.wait_event("done", timeout_s=30)["summary"]
        bridge.wait_event("done", timeout_s=30)
        assert operator.p.wait(30) == 0
        assert plant.p.wait(30) == 0 and fc.p.wait(30) == 0 and bridge.p.wait(30) == 0
    finally:
        for proc in reversed(procs):
            proc.stop()
    steps = round(5.0 / 0.01)
    assert plant_done["steps"] == fc_done["commands_sent"] == steps
    assert fc_done["commands_accepted"] == 6 and fc_done["commands_refused"] == 0  # the scenario's 3 steps
    assert len(read_csv(tmp_path / "fc_log.csv")) == steps
    assert (tmp_path / "recording.rrd").stat().st_size > 0
    summary = json.loads((tmp_path / "summary.json").read_text())  # the plant's, written at its exit
    assert summary["process"] == "plant" and summary["steps"] == steps
    assert json.loads((tmp_path / "fc_summary.json").read_text())["commands_sent"] == steps


def test_plant_and_controller_write_their_summaries_on_sigterm(tmp_path: Path, service_artifact: Path) -> None:
    """A stack stopped by ``docker compose down`` (SIGTERM to every container) still leaves summary.json."""
    import signal

    ports = {name: free_port() for name in ("plant", "gs")}
    scenario = write_scenario(tmp_path / "long.toml", 600.0)
    plant = Proc([*HSV, "plant", "--port", str(ports["plant"]), "--scenario", str(scenario),
                  "--summary", str(tmp_path / "summary.json"), "--log", str(tmp_path / "plant_log.csv")],
                 tmp_path / "plant.log")
    fc = None
    try:
        plant.wait_event("ready")
        fc = Proc([*HSV, "fc", "--artifact", str(service_artifact), "--plant-port", str(ports["plant"]),
                   "--gs-port", str(ports["gs"]), "--zenoh-mode", "off", "--summary", str(tmp_path / "fc.json")],
                  tmp_path / "fc.log")
        fc.wait_event("linked")
        deadline = time.monotonic() + 30.0  # flying: the plant's log has rows (flushed every second)
        while len((tmp_path / "plant_log.csv").read_text().splitlines()) < 10:
            assert time.monotonic() < deadline, "the flight did not start"
            time.sleep(0.1)
        fc.p.send_signal(signal.SIGTERM)
        assert fc.p.wait(30) == 130
        plant.p.send_signal(signal.SIGTERM)  # it was waiting for its controller to re-join, or flying on
        assert plant.p.wait(30) in (1, 130)
    finally:
        plant.stop()
        if fc is not None:
            fc.stop()
    doc = json.loads((tmp_path / "summary.json").read_text())
    assert doc["process"] == "plant" and doc["steps"] > 0 and doc["end_reason"]
    assert json.loads((tmp_path / "fc.json").read_text())["process"] == "fc"
