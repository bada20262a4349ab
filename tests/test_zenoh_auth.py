"""zenoh credentials on loopback: ``hsv keygen --zenoh``, the checks of the ``HSV_ZENOH_*`` files, and a router
that admits only the deployment's sessions (the same across hosts: ``tests/test_three_hosts_credentials.py``)."""

from __future__ import annotations

import dataclasses
import ipaddress
import os
import shutil
import stat
import subprocess
import threading
import time
from pathlib import Path
from typing import Any

import pytest
from test_service import HSV, Proc, free_port, service_artifact

from hsv.cli import main as hsv_main
from hsv.keygen_zenoh import FILES, connector_env, listener_env
from interfaces.fc_zenoh import ZenohEndpoints
from interfaces.zenoh_auth import CREDENTIAL_VARIABLES, ZenohConnectError, ZenohCredentials

__all__ = ["service_artifact"]  # the session fixture, shared with test_service


@pytest.fixture(scope="module")
def keys(tmp_path_factory: pytest.TempPathFactory) -> Path:
    out = tmp_path_factory.mktemp("zenoh") / "keys"
    proc = subprocess.run([*HSV, "keygen", "--zenoh", str(out), "--zenoh-host", "127.0.0.1", "--zenoh-host",
                           "zenoh"], capture_output=True, text=True, timeout=60)
    assert proc.returncode == 0, proc.stderr
    password = (out / "password").read_text().strip()
    assert password not in proc.stdout + proc.stderr  # listed by path, never shown
    return out


@pytest.fixture(scope="module")
def foreign(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """Another CA's set."""
    out = tmp_path_factory.mktemp("zenoh") / "foreign"
    assert hsv_main(["keygen", "--zenoh", str(out), "--zenoh-host", "127.0.0.1"]) == 0
    return out


def test_keygen_writes_a_complete_set_secrets_private_names_in_the_server_certificate(keys: Path) -> None:
    from cryptography import x509

    assert sorted(p.name for p in keys.iterdir()) == sorted(FILES)
    for name, mode in FILES.items():
        assert stat.S_IMODE((keys / name).stat().st_mode) == mode, name
    assert stat.S_IMODE(keys.stat().st_mode) == 0o700
    server = x509.load_pem_x509_certificate((keys / "server.crt").read_bytes())
    san = server.extensions.get_extension_for_class(x509.SubjectAlternativeName).value
    assert san.get_values_for_type(x509.IPAddress) == [ipaddress.ip_address("127.0.0.1")]
    assert san.get_values_for_type(x509.DNSName) == ["zenoh"]
    user, _, password = (keys / "users").read_text().strip().partition(":")
    assert user == "hsv" and password == (keys / "password").read_text().strip() and len(password) >= 32
    for env in (listener_env(keys), connector_env(keys)):  # what the processes will read passes
        assert ZenohCredentials.from_env(env) is not None


def test_keygen_refuses_to_overwrite_keeps_a_complete_set_and_refuses_a_partial_one(
        keys: Path, tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    before = (keys / "ca.crt").read_bytes()
    assert hsv_main(["keygen", "--zenoh", str(keys)]) == 2
    assert "refusing to overwrite" in capsys.readouterr().err
    assert hsv_main(["keygen", "--zenoh", str(keys), "--if-missing"]) == 0  # compose's keys service, 2nd start
    assert "kept" in capsys.readouterr().out and (keys / "ca.crt").read_bytes() == before
    partial = tmp_path / "partial"
    shutil.copytree(keys, partial)
    (partial / "client.key").unlink()
    assert hsv_main(["keygen", "--zenoh", str(partial), "--if-missing"]) == 2
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1 and "incomplete" in err and "client.key" in err
    assert hsv_main(["keygen", "--zenoh", str(partial), "--force"]) == 0
    assert (partial / "ca.crt").read_bytes() != before  # a new CA


def _broken(keys: Path, foreign: Path, tmp: Path, case: str) -> dict[str, str]:
    """Listener variables broken one way (``case``)."""
    env = listener_env(keys)
    bad = tmp / "bad"
    if case == "missing_file":
        env["HSV_ZENOH_CA"] = str(tmp / "nope.crt")
    elif case == "corrupt_ca":
        bad.write_text("-----BEGIN CERTIFICATE-----\nnot base64\n-----END CERTIFICATE-----\n")
        env["HSV_ZENOH_CA"] = str(bad)
    elif case == "not_a_ca":
        env["HSV_ZENOH_CA"] = str(keys / "server.crt")
    elif case == "foreign_cert":
        env["HSV_ZENOH_CERT"], env["HSV_ZENOH_KEY"] = str(foreign / "server.crt"), str(foreign / "server.key")
    elif case == "other_key":
        env["HSV_ZENOH_KEY"] = str(keys / "client.key")
    elif case == "readable_key":
        bad.write_bytes((keys / "server.key").read_bytes())
        bad.chmod(0o644)
        env["HSV_ZENOH_KEY"] = str(bad)
    elif case == "no_key":
        del env["HSV_ZENOH_KEY"]
    elif case == "user_without_password":
        env["HSV_ZENOH_USER"] = "hsv"
    elif case == "bad_dictionary":
        bad.write_text("hsv\n")
        bad.chmod(0o600)
        env["HSV_ZENOH_USERS"] = str(bad)
    return env


BROKEN = {"missing_file": "HSV_ZENOH_CA", "corrupt_ca": "not a PEM certificate", "not_a_ca": "not a CA certificate",
          "foreign_cert": "not issued by the CA", "other_key": "not the key of the certificate",
          "readable_key": "chmod 600", "no_key": "not HSV_ZENOH_KEY", "user_without_password": "go together",
          "bad_dictionary": "not user:password"}


@pytest.mark.parametrize("case", list(BROKEN))
def test_a_bad_credential_is_one_line_and_exit_2(keys: Path, foreign: Path, tmp_path: Path, case: str,
                                                 monkeypatch: pytest.MonkeyPatch,
                                                 capsys: pytest.CaptureFixture[str]) -> None:
    for var, value in _broken(keys, foreign, tmp_path, case).items():
        monkeypatch.setenv(var, value)
    assert hsv_main(["router", "--listen", f"tls/127.0.0.1:{free_port()}"]) == 2
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1 and BROKEN[case] in err, err
    assert "PRIVATE KEY" not in err and (keys / "password").read_text().strip() not in err


@pytest.mark.parametrize("scheme, with_keys", [("tcp", True), ("tls", False)])
def test_endpoints_must_match_the_credentials(keys: Path, scheme: str, with_keys: bool,
                                              monkeypatch: pytest.MonkeyPatch,
                                              capsys: pytest.CaptureFixture[str]) -> None:
    """With credentials a plain endpoint would bypass them; without, a tls/ one has no certificate."""
    for var in CREDENTIAL_VARIABLES:
        monkeypatch.delenv(var, raising=False)
    for var, value in (listener_env(keys) if with_keys else {}).items():
        monkeypatch.setenv(var, value)
    assert hsv_main(["router", "--listen", f"{scheme}/127.0.0.1:{free_port()}"]) == 2
    assert "tls/" in capsys.readouterr().err


def test_the_bridge_refuses_bad_credentials_before_it_starts_anything(keys: Path, tmp_path: Path) -> None:
    env = {**os.environ, **connector_env(keys), "HSV_ZENOH_PASSWORD_FILE": str(tmp_path / "missing")}
    proc = subprocess.run([*HSV, "gs", "bridge", "--viewer", "none", "--rrd", str(tmp_path / "rec.rrd"),
                           "--zenoh-mode", "client", "--zenoh-listen", "",
                           "--zenoh-connect", f"tls/127.0.0.1:{free_port()}"],
                          capture_output=True, text=True, timeout=60, env=env)
    assert proc.returncode == 2 and proc.stderr.strip().count("\n") == 0, proc.stderr
    assert "HSV_ZENOH_PASSWORD_FILE" in proc.stderr and "cannot open" in proc.stderr


@pytest.mark.parametrize("command", [["fc", "--plant-port", "1", "--zenoh-listen"], ["gs", "relay", "--zenoh-listen"]],
                         ids=["fc", "relay"])
def test_the_controller_and_the_relay_refuse_bad_credentials_before_they_connect(
        keys: Path, tmp_path: Path, service_artifact: Path, command: list[str]) -> None:
    bad = tmp_path / "client.key"
    bad.write_bytes((keys / "client.key").read_bytes())
    bad.chmod(0o640)
    env = {**os.environ, **connector_env(keys), "HSV_ZENOH_KEY": str(bad)}
    proc = subprocess.run([*HSV, *command, f"tls/127.0.0.1:{free_port()}", "--artifact", str(service_artifact)],
                          capture_output=True, text=True, timeout=120, env=env)
    assert proc.returncode == 2 and proc.stderr.strip().count("\n") == 0, proc.stderr
    assert f"HSV_ZENOH_KEY={bad}" in proc.stderr and "mode 0640" in proc.stderr


def test_the_router_admits_only_the_deployments_sessions(keys: Path, foreign: Path, tmp_path: Path) -> None:
    """A router with the listener's set; a session with the client set publishes to another one; the same client
    with a wrong password, with another CA's certificate, or without credentials, is refused when it opens."""
    port = free_port()
    endpoint = f"tls/127.0.0.1:{port}"
    router = Proc([*HSV, "router", "--listen", endpoint], tmp_path / "router.log",
                  env=dict(os.environ, **listener_env(keys)))
    try:
        router.wait_event("ready")
        creds = ZenohCredentials.from_env(connector_env(keys))
        assert creds is not None

        def client(credentials: ZenohCredentials | None, scheme: str = "tls") -> Any:
            return ZenohEndpoints(mode="client", connect=(f"{scheme}/127.0.0.1:{port}",),
                                  credentials=credentials).open()

        received: list[bytes] = []
        got = threading.Event()
        subscriber, publisher = client(creds), client(creds)
        try:
            subscriber.declare_subscriber("hsv/test/**", lambda s: (received.append(s.payload.to_bytes()), got.set()))
            deadline = time.monotonic() + 30.0
            while not got.is_set():  # until the subscription has propagated through the router
                assert time.monotonic() < deadline, "the authenticated sessions never met"
                publisher.put("hsv/test/x", b"hello")
                got.wait(0.1)
            assert received[0] == b"hello"
        finally:
            publisher.close()
            subscriber.close()
        # trusting the router's CA, presenting another CA's certificate (built directly: from_env refuses it)
        foreign_creds = dataclasses.replace(creds, cert_path=foreign / "client.crt", key_path=foreign / "client.key")
        for refused in (dataclasses.replace(creds, password="wrong"), foreign_creds):
            with pytest.raises(ZenohConnectError, match="did not open"):
                client(refused)
        with pytest.raises(ZenohConnectError):
            client(None, "tcp")  # a plain session at the TLS listener
    finally:
        router.stop()
