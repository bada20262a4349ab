"""docker-compose.yml: validated by ``docker-compose config`` (Debian's 1.29; no Docker engine here) and
by ``docker compose config`` (v2: Debian trixie's plugin in a private DOCKER_CONFIG, set up by
``scripts/compose-v2``), and its entry points run as plain local processes with the compose environment
(hosts mapped to 127.0.0.1, ports chosen free, the zenoh credentials written by the zenoh-keys service's
own command into a temporary directory standing in for ./runs/compose-keys).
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
# docker compose v2: the plugin scripts/compose-v2 installs (scripts/test runs it), else the CLI's own.
COMPOSE_V2_CONFIG = Path(os.environ.get("HSV_COMPOSE_V2_DIR", "/var/tmp/hsv-compose-v2")) / "docker-config"


def _compose_v2_env() -> tuple[dict[str, str] | None, str]:
    """The environment under which ``docker compose`` is v2 (no HSV_* variables: the files' defaults),
    or None and why not."""
    docker = shutil.which("docker")
    if docker is None:
        return None, "no docker CLI (Debian: docker.io)"
    base = {k: v for k, v in os.environ.items() if not k.startswith("HSV_") or k == "HSV_TEST_SESSION"}
    tried = []
    for env in (dict(base, DOCKER_CONFIG=str(COMPOSE_V2_CONFIG)), base):
        out = subprocess.run([docker, "compose", "version"], capture_output=True, text=True, timeout=30, env=env)
        version = out.stdout.split()[-1] if out.returncode == 0 and out.stdout.split() else ""
        if version.lstrip("v").startswith("2."):
            return env, version
        said = (out.stdout if out.returncode == 0 else out.stderr).strip().splitlines()
        tried.append(f"DOCKER_CONFIG={env.get('DOCKER_CONFIG', '(default)')}: {said[0] if said else out.returncode}")
    return None, "docker compose v2 not available (run scripts/compose-v2): " + "; ".join(tried)


COMPOSE_V2_ENV, COMPOSE_V2_VERSION = _compose_v2_env()
needs_compose_v2 = pytest.mark.skipif(COMPOSE_V2_ENV is None, reason=COMPOSE_V2_VERSION)


def compose_config(path: Path, env: dict[str, str] | None = None) -> subprocess.CompletedProcess[str]:
    assert DOCKER_COMPOSE is not None
    base = {k: v for k, v in os.environ.items() if not k.startswith("HSV_") or k == "HSV_TEST_SESSION"}
    return subprocess.run([DOCKER_COMPOSE, "-f", str(path), "config"], capture_output=True, text=True, timeout=60,
                          cwd=path.parent, env=dict(base, **(env or {})))


def compose_as_json(path: Path = COMPOSE, env: dict[str, str] | None = None) -> dict[str, Any]:
    """The normalised compose file (``docker-compose config``, the caller's ``env`` interpolated) as a dict."""
    out = compose_config(path, env)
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
    assert set(services) == SERVICES
    assert {svc["image"] for svc in services.values()} == {"hsv-slpv:latest"}  # the project's image only
    assert services["zenoh"]["command"] == ["hsv", "router", "--listen", "tls/0.0.0.0:7447"]
    # the C controller's telemetry through the relay: it runs only when HSV_FC_IMPL=c, on the router like fc
    assert services["relay"]["command"] == ["hsv", "gs", "relay", "--if-fc-impl", "c"]
    assert services["relay"]["environment"]["HSV_GS_HOST"] == "fc"
    assert services["relay"]["depends_on"]["fc"]["condition"] == "service_healthy"
    assert all(svc["environment"]["HSV_FC_IMPL"] == "python" for svc in services.values())  # the default
    for name in ("fc", "gs", "relay"):
        env = services[name]["environment"]
        assert env["HSV_ZENOH_CONNECT"] == "tls/zenoh:7447" and env["HSV_ZENOH_MODE"] == "client"
    _check_zenoh_credentials(services, str(ROOT / "runs" / "compose-keys"))
    for name in ("rerun", "plant", "fc"):
        assert services[name]["healthcheck"]["test"][:4] == ["CMD", "python", "-m", "hsv.healthcheck"]
    assert services["fc"]["depends_on"]["plant"]["condition"] == "service_healthy"
    assert services["gs"]["environment"]["HSV_GS_HOST"] == "fc"  # `docker compose run gs hsv gs set-ref ...`
    assert services["plant"]["environment"]["HSV_PLANT_SUMMARY"] == "/runs/summary.json"


SERVICES = {"zenoh-keys", "zenoh", "rerun", "plant", "fc", "gs", "relay", "operator"}
ZENOH_SESSIONS = ("zenoh", "fc", "gs", "relay")


def _check_zenoh_credentials(services: dict[str, Any], keys_dir: str) -> None:
    """zenoh-keys writes the set into ``keys_dir`` (kept when present); the router and its clients read it read-only
    from /run/hsv-zenoh, the router with the server certificate and the user dictionary, the clients with the
    client certificate and the password; the router starts only after the keys service has succeeded."""
    keys = services["zenoh-keys"]
    assert keys["command"][:4] == ["hsv", "keygen", "--zenoh", "/run/hsv-zenoh"] and "--if-missing" in keys["command"]
    assert {h for flag, h in zip(keys["command"], keys["command"][1:], strict=False) if flag == "--zenoh-host"} == {
        "zenoh", "localhost", "127.0.0.1"}  # one set serves both files' addresses
    assert f"{keys_dir}:/run/hsv-zenoh:rw" in keys["volumes"] or f"{keys_dir}:/run/hsv-zenoh" in keys["volumes"]
    assert services["zenoh"]["depends_on"]["zenoh-keys"]["condition"] == "service_completed_successfully"
    for name in ZENOH_SESSIONS:
        env, role = services[name]["environment"], "server" if name == "zenoh" else "client"
        assert f"{keys_dir}:/run/hsv-zenoh:ro" in services[name]["volumes"], name
        assert env["HSV_ZENOH_CA"] == "/run/hsv-zenoh/ca.crt", name
        assert (env["HSV_ZENOH_CERT"], env["HSV_ZENOH_KEY"]) == (f"/run/hsv-zenoh/{role}.crt",
                                                                 f"/run/hsv-zenoh/{role}.key"), name
        if role == "server":
            assert env["HSV_ZENOH_USERS"] == "/run/hsv-zenoh/users" and "HSV_ZENOH_USER" not in env
        else:
            assert (env["HSV_ZENOH_USER"], env["HSV_ZENOH_PASSWORD_FILE"]) == ("hsv", "/run/hsv-zenoh/password"), name
    for name in SERVICES - {"zenoh-keys", *ZENOH_SESSIONS}:
        assert not any(k.startswith("HSV_ZENOH_") for k in services[name].get("environment", {})), name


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
        assert "0.0.0.0" not in text and not any(f"{n}:" in text for n in ("tls/zenoh", "//rerun", "//fc")), name
        assert "tcp/" not in text, name  # zenoh on TLS
        for key, value in svc.get("environment", {}).items():
            if key.endswith("_HOST"):
                assert value == "127.0.0.1", (name, key)
    assert host["zenoh"]["command"] == ["hsv", "router", "--listen", "tls/127.0.0.1:7447"]
    _check_zenoh_credentials(host, str(ROOT / "runs" / "compose-keys"))


def compose_v2(*files: Path, args: tuple[str, ...] = ("--format", "json"), env: dict[str, str] | None = None,
               ) -> subprocess.CompletedProcess[str]:
    """``docker compose -f FILE [-f FILE ...] config ARGS`` (v2), from the checkout."""
    assert COMPOSE_V2_ENV is not None
    argv = ["docker", "compose"]
    for path in files:
        argv += ["-f", str(path)]
    return subprocess.run([*argv, "config", *args], capture_output=True, text=True, timeout=60, cwd=ROOT,
                          env=dict(COMPOSE_V2_ENV, **(env or {})))


def compose_v2_services(*files: Path, env: dict[str, str] | None = None) -> dict[str, Any]:
    out = compose_v2(*files, env=env)
    assert out.returncode == 0, out.stderr
    return dict(json.loads(out.stdout)["services"])


V2_FILES = {"bridge": (COMPOSE,), "host": (COMPOSE_HOST,), "host-as-override": (COMPOSE, COMPOSE_HOST)}


@needs_compose_v2
@pytest.mark.parametrize("files", list(V2_FILES.values()), ids=list(V2_FILES))
def test_compose_v2_accepts_the_files_and_rejects_a_broken_one(tmp_path: Path, files: tuple[Path, ...]) -> None:
    quiet = compose_v2(*files, args=("-q",))
    assert quiet.returncode == 0 and quiet.stdout == "", quiet.stderr
    broken = tmp_path / files[-1].name
    broken.write_text(files[-1].read_text().replace("condition: service_healthy", "condition: whenever", 1))
    out = compose_v2(*files[:-1], broken, args=("-q",))
    assert out.returncode != 0 and "condition" in out.stderr


@needs_compose_v2
def test_compose_v2_bridge_file_reaches_services_by_name() -> None:
    services = compose_v2_services(COMPOSE)
    assert set(services) == SERVICES
    assert {svc["image"] for svc in services.values()} == {"hsv-slpv:latest"}
    assert all("network_mode" not in svc for svc in services.values())  # the project's default bridge network
    published = {name: sorted((p.get("host_ip"), p["target"], int(p["published"])) for p in svc.get("ports", []))
                 for name, svc in services.items()}
    loop = "127.0.0.1"  # published on the host's loopback only: nothing reachable from the network
    assert published == {"zenoh": [(loop, 7447, 7447)], "rerun": [(loop, 9090, 9090), (loop, 9876, 9876)],
                         "plant": [], "fc": [(loop, 5760, 5760)], "gs": [], "relay": [], "operator": [],
                         "zenoh-keys": []}
    assert services["fc"]["environment"]["HSV_PLANT_HOST"] == "plant"
    assert services["gs"]["environment"]["HSV_RERUN_URL"] == "rerun+http://rerun:9876/proxy"
    for name in ("fc", "gs", "relay"):
        assert services[name]["environment"]["HSV_ZENOH_CONNECT"] == "tls/zenoh:7447", name
    assert services["zenoh"]["depends_on"]["zenoh-keys"]["condition"] == "service_completed_successfully"
    keys = services["zenoh-keys"]["volumes"][0]
    assert (keys["source"], keys["target"], keys.get("read_only", False)) == (str(ROOT / "runs" / "compose-keys"),
                                                                              "/run/hsv-zenoh", False)
    assert services["gs"]["depends_on"]["fc"]["condition"] == "service_healthy"
    volume = services["plant"]["volumes"][0]
    assert (volume["type"], volume["source"], volume["target"]) == ("bind", str(ROOT / "runs" / "compose"), "/runs")


@needs_compose_v2
@pytest.mark.parametrize("files", [V2_FILES["host"], V2_FILES["host-as-override"]], ids=["alone", "as-override"])
def test_compose_v2_host_file_puts_every_service_on_loopback(files: tuple[Path, ...]) -> None:
    """Alone or over docker-compose.yml: host networking, every address and bind 127.0.0.1, the same
    services, commands and health checks as the bridge file. As an override the base file's port bindings
    remain (v2 merges lists; the engine discards published ports under host networking); alone there are none."""
    bridge, host = compose_v2_services(COMPOSE), compose_v2_services(*files)
    assert set(host) == set(bridge)
    for name, svc in host.items():
        assert svc["network_mode"] == "host", name
        assert svc.get("ports", []) == (bridge[name].get("ports", []) if len(files) == 2 else []), name
        assert svc["command"][:2] == bridge[name]["command"][:2], name
        assert svc.get("healthcheck") == bridge[name].get("healthcheck"), name
        assert svc.get("depends_on") == bridge[name].get("depends_on"), name
        text = json.dumps({"command": svc["command"], "environment": svc.get("environment", {})})
        assert "0.0.0.0" not in text and not any(f"{n}:" in text for n in ("tls/zenoh", "//rerun", "//fc")), name
        for key, value in svc.get("environment", {}).items():
            if key.endswith("_HOST"):
                assert value == "127.0.0.1", (name, key)
    assert host["zenoh"]["command"] == ["hsv", "router", "--listen", "tls/127.0.0.1:7447"]
    assert host["rerun"]["command"][:4] == ["rerun", "--serve-web", "--bind", "127.0.0.1"]
    assert host["gs"]["environment"]["HSV_RERUN_URL"] == "rerun+http://127.0.0.1:9876/proxy"


@needs_compose_v2
@pytest.mark.parametrize("path", [COMPOSE, COMPOSE_HOST], ids=["bridge", "host"])
def test_compose_v2_interpolates_the_scenario_and_duration(path: Path) -> None:
    """``HSV_SCENARIO`` / ``HSV_DURATION`` / ``HSV_FC_IMPL`` from the caller's environment (scripts/compose-check
    flies 40 s, with each controller)."""
    default = compose_v2_services(path)
    chosen = compose_v2_services(path, env={"HSV_SCENARIO": "rapid", "HSV_DURATION": "40", "HSV_FC_IMPL": "c"})
    keys = ("HSV_SCENARIO", "HSV_DURATION", "HSV_FC_IMPL")
    for name in ("plant", "fc", "gs", "relay", "operator"):
        assert tuple(default[name]["environment"][k] for k in keys) == ("paper", "0", "python"), name
        assert tuple(chosen[name]["environment"][k] for k in keys) == ("rapid", "40", "c"), name


@needs_compose
@needs_compose_v2
@pytest.mark.parametrize("path", [COMPOSE, COMPOSE_HOST], ids=["bridge", "host"])
def test_compose_v2_and_1_29_read_the_same_stack(path: Path) -> None:
    old, new = compose_as_json(path)["services"], compose_v2_services(path)
    assert set(old) == set(new)
    for name in new:
        assert new[name]["command"] == old[name]["command"], name
        assert new[name].get("environment", {}) == old[name].get("environment", {}), name
        assert new[name].get("network_mode") == old[name].get("network_mode"), name
        assert new[name].get("healthcheck", {}).get("test") == old[name].get("healthcheck", {}).get("test"), name


def _localise(value: str, ports: dict[str, int], tmp: Path, artifact: Path, scenario: Path, *,
              argument: bool = False) -> str:
    """Map a compose value to loopback: host names (not in command arguments), ports, paths."""
    if argument and value in ("plant", "fc"):
        return value  # the `hsv plant` / `hsv fc` subcommands
    table = {
        "tls/zenoh:7447": f"tls/127.0.0.1:{ports['zenoh']}",
        "tls/127.0.0.1:7447": f"tls/127.0.0.1:{ports['zenoh']}",
        "tls/0.0.0.0:7447": f"tls/127.0.0.1:{ports['zenoh']}",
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
    if value == "/run/hsv-zenoh" or value.startswith("/run/hsv-zenoh/"):
        return str(tmp / "compose-keys" / value[len("/run/hsv-zenoh/"):])
    return value


def _needs_c(impl: str) -> None:
    if impl == "c":
        from hsv.fsw.build import compiler

        if compiler() is None or shutil.which("make") is None:
            pytest.skip("no C compiler (gcc, cc or $CC) or make: the C flight software cannot be built")


@needs_compose
@pytest.mark.parametrize(("path", "impl"), [(COMPOSE, "c"), (COMPOSE_HOST, "python")], ids=["bridge-c", "host-python"])
def test_compose_entry_points_run_as_plain_processes(tmp_path: Path, service_artifact: Path, path: Path,
                                                     impl: str) -> None:
    """Each service's command and environment as ``HSV_FC_IMPL=python|c docker compose up`` gives them, started as
    plain processes: with ``c`` the C flight software flies and the relay carries its telemetry to the bridge; with
    ``python`` the relay steps aside. Each file once and each controller once (``scripts/compose-check`` flies the
    host file in Docker with both controllers)."""
    _needs_c(impl)
    services = compose_as_json(path, {"HSV_FC_IMPL": impl})["services"]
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
        keys = start("zenoh-keys", *argv("zenoh-keys"))
        assert keys.p.wait(60) == 0, (tmp_path / "zenoh-keys.log").read_text()
        router = start("zenoh", *argv("zenoh"))  # on TLS, with the server certificate and the user dictionary
        router.wait_event("ready")
        healthy("rerun", start("rerun", *argv("rerun")))
        plant = start("plant", *argv("plant"))
        healthy("plant", plant)
        fc = start("fc", *argv("fc"))
        healthy("fc", fc)
        relay = start("relay", *argv("relay"))
        if impl == "python":
            relay.wait_event("skipped")
            assert relay.p.wait(30) == 0
        else:
            relay.wait_event("ready")
        bridge = start("gs", *argv("gs"))
        operator = start("operator", *argv("operator"))
        plant_done = plant.wait_event("done", timeout_s=60)["summary"]
        fc_done = fc.wait_event("done", timeout_s=30)["summary"]
        relay_done = relay.wait_event("done", timeout_s=30)["summary"] if impl == "c" else None
        bridge_done = bridge.wait_event("done", timeout_s=30)["summary"]
        assert operator.p.wait(30) == 0
        assert plant.p.wait(30) == 0 and fc.p.wait(30) == 0 and bridge.p.wait(30) == 0 and relay.p.wait(30) == 0
    finally:
        for proc in reversed(procs):
            proc.stop()
    steps = round(5.0 / 0.01)
    # real time without a start gate (as in compose): the recording starts when the bridge is up, then every step
    assert 0 < bridge_done["rows"] <= steps and bridge_done["last_step"] == steps - 1
    if relay_done is not None:
        assert relay_done["telemetry_published"] >= bridge_done["rows"] and relay_done["missing_steps"] == 0
        assert relay_done["last_step"] == steps - 1
        assert fc_done.get("telemetry_published", 0) == 0  # the C controller has no zenoh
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
        # 1: it ended on its own (the controller left) before the signal; 130: the signal ended it; -SIGTERM:
        # the signal landed while the interpreter was already exiting after its summary (seen once in CI)
        assert plant.p.wait(30) in (1, 130, -signal.SIGTERM)
    finally:
        plant.stop()
        if fc is not None:
            fc.stop()
    doc = json.loads((tmp_path / "summary.json").read_text())
    assert doc["process"] == "plant" and doc["steps"] > 0 and doc["end_reason"]
    assert json.loads((tmp_path / "fc.json").read_text())["process"] == "fc"
