"""Issue 6 on real processes (loopback): signed commands, bad input through the real ports, bad files,
nothing lost.

* Signing: with a key, unsigned, wrong-key, replayed and forged-future-timestamp commands sent to a
  running ``hsv fc`` are rejected and counted (``hsv gs status``, the controller's summary), the
  reference does not change, and the legitimate station is accepted afterwards.
* Fuzz through the ports of running processes: thousands of random / mutated / truncated frames and
  valid frames of unexpected types into the ground-station port (5760) of ``hsv fc`` and into both
  ends of the plant link (a fake plant feeding ``hsv fc``, a fake controller feeding ``hsv plant``);
  the processes keep serving and their counters show the rejections. NaN states -> failsafe, never a
  NaN command. Out-of-envelope and NaN references DENIED, unknown commands UNSUPPORTED. Zenoh payloads
  of the wrong size are counted by the bridge.
* Bad files: corrupt artifact, bad scenario, bad key -> exit 2 naming the file (and field).
* Nothing lost: SIGTERM of ``hsv up`` flushes the logs and writes ``summary.json`` marked interrupted.

The tests of a controller's links run with both controllers (the ``fc_impl`` fixture: ``hsv fc --impl
python`` and ``--impl c``, the C flight software): the same inputs, the same refusals and counts.
"""

from __future__ import annotations

import contextlib
import json
import math
import os
import random
import socket
import subprocess
import threading
import time
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import pytest
from test_service import HSV, Proc, free_port, read_csv, service_artifact, write_scenario

from interfaces.mavlink import load_dialect
from interfaces.signing import setup_ground_station_signing
from interfaces.state import M_PER_FT

__all__ = ["service_artifact"]  # the fixture, re-exported for this module

D = load_dialect()
GCS_SYS, GCS_COMP = 255, 190


def write_key(path: Path, key: bytes | None = None) -> Path:
    fd = os.open(path, os.O_CREAT | os.O_EXCL | os.O_WRONLY, 0o600)
    os.write(fd, key if key is not None else os.urandom(32))
    os.close(fd)
    return path


def speed_command(mav: Any, velocity_ftps: float) -> bytes:
    """COMMAND_LONG DO_CHANGE_SPEED packed (and signed, if ``mav`` signs) by ``mav``."""
    return bytes(mav.command_long_encode(1, 1, 178, 0, 0, velocity_ftps * M_PER_FT, -1, 0, 0, 0, 0).pack(mav))


def send_raw(port: int, *frames: bytes) -> None:
    """Send frames on a fresh connection, as a station would: after the vehicle's hello, then hang up
    and read until the vehicle closes (so every frame was read before the connection went)."""
    with socket.create_connection(("127.0.0.1", port), timeout=10) as sock:
        assert sock.recv(4096)  # the controller's HEARTBEAT
        for f in frames:
            sock.sendall(f)
        sock.shutdown(socket.SHUT_WR)
        with contextlib.suppress(OSError):
            while sock.recv(65536):
                pass


def start_realtime_pair(tmp: Path, artifact: Path, duration_s: float, *fc_extra: str,
                        plant_extra: tuple[str, ...] = ()) -> tuple[Proc, Proc, int]:
    """``hsv plant`` (real time, start gate) and ``hsv fc`` (zenoh off), linked and flying."""
    scenario = write_scenario(tmp / "rt.toml", duration_s)
    plant = Proc([*HSV, "plant", "--port", "0", "--scenario", str(scenario), "--start-gate",
                  "--log", str(tmp / "plant_log.csv"), *plant_extra], tmp / "plant.log", stdin=True)
    plant_port = int(plant.wait_event("ready")["port"])
    gs_port = free_port()
    while gs_port == plant_port:
        gs_port = free_port()
    fc = Proc([*HSV, "fc", "--artifact", str(artifact), "--plant-port", str(plant_port), "--gs-port", str(gs_port),
               "--zenoh-mode", "off", "--log", str(tmp / "fc_log.csv"), *fc_extra], tmp / "fc.log")
    fc.wait_event("ready")
    fc.wait_event("linked")
    plant.wait_event("hold")
    plant.send_line()
    return plant, fc, gs_port


# ------------------------------------------------------------------------------------------ signing


def station_mav(key: bytes | None = None, component: int = GCS_COMP) -> Any:
    """A sender with the ground station's ids, signing with ``key`` when one is given."""
    mav = D.MAVLink(None, srcSystem=GCS_SYS, srcComponent=component)
    if key is not None:
        setup_ground_station_signing(mav, key)
    return mav


@contextlib.contextmanager
def realtime_pair(tmp: Path, artifact: Path, duration_s: float, *fc_extra: str) -> Iterator[tuple[Proc, int]]:
    """:func:`start_realtime_pair` for a with-block (the controller and its ground-station port): both processes
    stopped at its end."""
    plant, fc, port = start_realtime_pair(tmp, artifact, duration_s, *fc_extra)
    try:
        yield fc, port
    finally:
        plant.stop()
        fc.stop()


@contextlib.contextmanager
def signed_pair(tmp: Path, artifact: Path, duration_s: float,
                fc_impl: str) -> Iterator[tuple[Proc, int, Path, bytes]]:
    """:func:`realtime_pair` with ``hsv fc --signing-key`` a new key; the key's file and bytes too."""
    from interfaces.signing_keys import load_key

    key_path = write_key(tmp / "gs.key")
    fc_extra = ("--signing-key", str(key_path), "--impl", fc_impl)
    with realtime_pair(tmp, artifact, duration_s, *fc_extra) as (fc, port):
        yield fc, port, key_path, load_key(key_path)


def test_signed_commands_only_and_no_lockout(tmp_path: Path, service_artifact: Path, fc_impl: str) -> None:
    from ground_station.client import GroundStationLink

    with signed_pair(tmp_path, service_artifact, 30.0, fc_impl) as (_, port, key_path, key):
        station = GroundStationLink("127.0.0.1", port, connect_timeout_s=30, signing_key=key)

        def commanded_v() -> float:
            st = station.status(timeout_s=5)["controller"]
            return float(st["commanded_velocity_ftps"])

        v0 = commanded_v()
        assert v0 == pytest.approx(8500.0, abs=1e-6)  # the initial state (no reference sent yet)
        # 1. unsigned, 2. signed with another key, 3. a forged frame with the station's ids and a far-future
        # timestamp (locks stock pymavlink 2.4.50 out), all for 8600 ft/s
        plain, forger, future = station_mav(), station_mav(os.urandom(32)), station_mav(os.urandom(32))
        future.signing.timestamp = future.signing.timestamp + 10**12
        send_raw(port, speed_command(plain, 8600.0), speed_command(forger, 8600.0), speed_command(future, 8600.0))
        # 4. a genuine signed command captured on the wire, delivered once, then replayed later
        captured = speed_command(station_mav(key, GCS_COMP + 1), 8560.0)
        send_raw(port, captured)
        # the legitimate station is still accepted after the forged future timestamp
        res = station.set_reference(velocity_ftps=8540.0)
        assert [r.result_name for r in res] == ["MAV_RESULT_ACCEPTED"]
        send_raw(port, captured)  # the replay: would set 8560 again
        status = station.status(timeout_s=5)
        assert commanded_v() == pytest.approx(8540.0, abs=1e-6)
        rej = status["rejected"]
        assert rej["signing"] >= 4 and rej["ground_station_frames"] >= 4
        # hsv gs status (another signed station) shows the counts too
        out = subprocess.run([*HSV, "gs", "status", "--json", "--port", str(port), "--signing-key", str(key_path)],
                             capture_output=True, text=True, timeout=60)
        assert out.returncode == 0, out.stderr
        assert json.loads(out.stdout)["rejected"]["signing"] >= 4
        station.close()
    log = read_csv(tmp_path / "fc_log.csv")
    commanded = {float(r["commanded_velocity_ftps"]) for r in log}
    assert 8600.0 not in commanded  # no forged reference ever reached the prefilter


def test_signing_counts_in_the_controller_summary(tmp_path: Path, service_artifact: Path, fc_impl: str) -> None:
    """The done summary (what ``hsv up`` puts in summary.json) counts every rejection by reason."""
    from ground_station.client import GroundStationLink

    with signed_pair(tmp_path, service_artifact, 6.0, fc_impl) as (fc, port, _, key):
        plain, other = station_mav(), station_mav(os.urandom(32))
        g = speed_command(station_mav(key, GCS_COMP + 2), 8530.0)
        send_raw(port, speed_command(plain, 8600.0), speed_command(plain, 8600.0), speed_command(other, 8600.0), g, g)
        station = GroundStationLink("127.0.0.1", port, connect_timeout_s=30, signing_key=key)
        assert station.set_reference(velocity_ftps=8540.0)[0].accepted
        station.close()
        summary = fc.wait_event("done", timeout_s=60)["summary"]
    sig = summary["gs_link"]["signing"]
    assert sig["unsigned"] == 2 and sig["bad_signature"] == 1 and sig["replay"] == 1
    assert summary["commands_accepted"] == 2  # the genuine capture once, the station once
    assert summary["gs_link"]["frames"]["bad_signature"] == 4


# ------------------------------------------------------------------------------------ fuzz the ports


def _drain(sock: socket.socket) -> None:
    """Read ``sock`` until the peer closes it (or resets it, or 60 s of silence)."""
    sock.settimeout(60)
    try:
        while sock.recv(65536):
            pass
    except OSError:
        pass


def _fuzz_frames(rng: random.Random, n: int, skip: str = "") -> list[bytes]:
    """Random bytes, bit-flipped / truncated / spliced valid frames, unknown ids, unexpected types.

    ``skip`` names the message the receiving side acts on (whole valid copies of it would not be bad input).
    """
    mav = station_mav()
    corpus = [
        bytes(mav.heartbeat_encode(6, 8, 0, 0, 0).pack(mav)),
        bytes(mav.param_request_list_encode(1, 1).pack(mav)),
        speed_command(mav, 8530.0),
        bytes(mav.hsv_vehicle_state_encode(0, 1, 10, 0.01, *([1.0] * 9), 0, 0).pack(mav)),  # wrong port
        bytes(mav.hsv_actuator_command_encode(0, 1, 0.2, 0.1, 1.0, 1, 0).pack(mav)),
        bytes(mav.attitude_encode(0, 0, 0, 0, 0, 0, 0).pack(mav)),
    ]
    whole = [f for f in corpus if not skip or D.MAVLink(None).parse_buffer(f)[0].get_type() != skip]
    out: list[bytes] = []
    for i in range(n):
        kind = i % 6
        base = bytearray(rng.choice(corpus))
        if kind == 0:
            out.append(bytes(rng.getrandbits(8) for _ in range(rng.randint(1, 300))))
        elif kind == 1:
            pos = rng.randrange(len(base))
            base[pos] ^= 1 << rng.randrange(8)
            out.append(bytes(base))
        elif kind == 2:
            out.append(bytes(base[: rng.randrange(1, len(base))]))  # truncated
        elif kind == 3:
            base[7:10] = bytes([rng.getrandbits(8), 0xFE, 0xFF])  # unknown message id (CRC cannot match)
            out.append(bytes(base))
        elif kind == 4:
            cut = rng.randrange(1, len(base))
            out.append(bytes(base[:cut]) + bytes(rng.choice(whole)))  # fragment then a whole frame
        else:
            out.append(bytes(rng.choice(whole)))  # valid frame, possibly of an unexpected type
    return out


def test_fuzz_ground_station_port_of_a_running_controller(tmp_path: Path, service_artifact: Path,
                                                          fc_impl: str) -> None:
    from ground_station.client import GroundStationLink

    rng = random.Random(5760)
    frames = _fuzz_frames(rng, 10_000)  # the 10,000 inputs per port
    with realtime_pair(tmp_path, service_artifact, 15.0, "--impl", fc_impl) as (fc, port):
        with socket.create_connection(("127.0.0.1", port), timeout=10) as sock:
            # the controller answers some fuzz frames (PARAM_REQUEST_LIST); a socket closed with those
            # answers unread would reset the connection and discard the input not read yet, so the
            # replies are drained until the controller, at the end of the input, closes its side
            drain = threading.Thread(target=_drain, args=(sock,), daemon=True)
            drain.start()
            for i in range(0, len(frames), 50):
                sock.sendall(b"".join(frames[i:i + 50]))
            sock.shutdown(socket.SHUT_WR)
            drain.join(timeout=60)
            assert not drain.is_alive(), "the controller did not read the fuzz input to its end within 60 s"
        station = GroundStationLink("127.0.0.1", port, connect_timeout_s=30)
        # the process still serves: commands are judged as before
        assert [r.result_name for r in station.set_reference(velocity_ftps=8540.0)] == ["MAV_RESULT_ACCEPTED"]
        assert station.set_reference(velocity_ftps=12000.0)[0].result_name == "MAV_RESULT_DENIED"
        nan_cmd = station.command(178, (0.0, math.nan, -1.0))
        assert nan_cmd.result_name == "MAV_RESULT_DENIED"
        assert station.command(31010, (1.0,)).result_name == "MAV_RESULT_UNSUPPORTED"
        # the controller reads the fuzz connection concurrently: wait (bounded) until its
        # rejection counter shows the bulk of it, as a status query sees it; the commanded velocity
        # a status carries is that of the last control step (one sent between the ACK and the next
        # step, as under load, still shows the previous command)
        deadline = time.monotonic() + 30.0

        def settled(st: dict[str, Any]) -> bool:
            return (st.get("rejected", {}).get("ground_station_frames", 0) > 1000
                    and (st.get("controller") or {}).get("commanded_velocity_ftps") == 8540.0)

        status = station.status(timeout_s=5)
        while not settled(status) and time.monotonic() < deadline:
            status = station.status(timeout_s=5)
        assert status["controller"]["commanded_velocity_ftps"] == pytest.approx(8540.0, abs=1e-6)
        assert status["rejected"]["ground_station_frames"] > 1000
        station.close()
        summary = fc.wait_event("done", timeout_s=60)["summary"]
    frames_count = summary["gs_link"]["frames"]
    assert frames_count["bad_crc"] > 300 and frames_count["truncated"] + frames_count["garbage"] > 100
    assert frames_count["bytes_in"] == frames_count["bytes_accepted"] + frames_count["bytes_discarded"]
    assert summary["commands_unsupported"] >= 1 and summary["commands_refused"] >= 2
    assert summary["end_reason"] == "flight complete"


class FakePlant:
    """A plant stand-in on loopback: the test sends states (and garbage) to a real ``hsv fc``."""

    def __init__(self) -> None:
        self.srv = socket.create_server(("127.0.0.1", 0))
        self.port = self.srv.getsockname()[1]
        self.mav = D.MAVLink(None, srcSystem=1, srcComponent=51)
        self.sock: socket.socket | None = None
        from interfaces.frames import FrameIntake

        self.intake = FrameIntake(D.MAVLink(None, srcSystem=1, srcComponent=51))
        self.backlog: list[Any] = []

    def accept(self) -> None:
        self.srv.settimeout(60)
        self.sock, _ = self.srv.accept()
        assert self.recv("HEARTBEAT") is not None

    def send(self, data: bytes) -> None:
        assert self.sock is not None
        self.sock.sendall(data)

    def state(self, k: int, x: list[float], flags: int) -> bytes:
        msg = self.mav.hsv_vehicle_state_encode(round(k * 1e4), k, 10 * k, k * 0.01, *x, 0, flags)
        return bytes(msg.pack(self.mav))

    def recv(self, kind: str, timeout_s: float = 10.0) -> Any:
        assert self.sock is not None
        deadline = time.monotonic() + timeout_s
        while True:
            while self.backlog:
                m = self.backlog.pop(0)
                if m.get_type() == kind:
                    return m
            self.sock.settimeout(max(0.01, deadline - time.monotonic()))
            try:
                data = self.sock.recv(65536)
            except TimeoutError:
                return None
            if not data:
                return None
            self.backlog.extend(self.intake.feed(data))

    def close(self) -> None:
        if self.sock is not None:
            self.sock.close()
        self.srv.close()


def test_fuzz_plant_link_into_the_controller_and_nan_state_failsafe(tmp_path: Path, service_artifact: Path,
                                                                    fc_impl: str) -> None:
    from hsv.scenario import initial_state, load_scenario
    from plant_sim.params import default_vehicle

    scenario = load_scenario(write_scenario(tmp_path / "s.toml", 5.0))
    x0 = [float(v) for v in initial_state(scenario, default_vehicle())]
    fake = FakePlant()
    fc = Proc([*HSV, "fc", "--impl", fc_impl, "--artifact", str(service_artifact), "--plant-port", str(fake.port),
               "--gs-port", str(free_port()), "--zenoh-mode", "off"], tmp_path / "fc.log")
    rng = random.Random(4560)
    garbage = _fuzz_frames(rng, 10_200, skip="HSV_VEHICLE_STATE")  # 34 per step, 300 steps
    try:
        fc.wait_event("ready")
        fake.accept()
        fake.send(fake.state(0, x0, 8 | 1))  # INITIAL | LOCKSTEP
        fc.wait_event("linked")
        commands = []
        for k in range(300):
            x = list(x0)
            if k in (100, 101):
                x[2] = math.nan if k == 100 else math.inf  # corrupt states
            fake.send(b"".join(garbage[34 * k:34 * k + 34]) + fake.state(k, x, 1))
            cmd = fake.recv("HSV_ACTUATOR_COMMAND")
            assert cmd is not None and cmd.step == k, k
            commands.append((cmd.phi, cmd.delta_e_rad))
        fake.send(fake.state(300, x0, 1 | 2))  # FINAL
        summary = fc.wait_event("done", timeout_s=30)["summary"]
    finally:
        fake.close()
        fc.stop()
    assert all(math.isfinite(p) and math.isfinite(d) for p, d in commands)
    assert commands[100] == commands[99] and commands[101] == commands[99]  # the last safe command held
    assert summary["states_rejected"] == 2 and summary["held_steps"] == 2
    assert [e["kind"] for e in summary["failsafe_events"]] == ["state_rejected", "state_rejected"]
    frames = summary["plant_link"]["frames"]
    assert frames["rejected"] > 1000 and frames["bytes_in"] == frames["bytes_accepted"] + frames["bytes_discarded"]
    assert summary["steps"] == 300


def test_fuzz_command_link_into_the_plant(tmp_path: Path) -> None:
    scenario = write_scenario(tmp_path / "s.toml", 5.0)
    plant = Proc([*HSV, "plant", "--lockstep", "--port", "0", "--scenario", str(scenario),
                  "--log", str(tmp_path / "plant_log.csv")], tmp_path / "plant.log")
    rng = random.Random(4561)
    garbage = _fuzz_frames(rng, 10_000, skip="HSV_ACTUATOR_COMMAND")  # 20 per step, 500 steps
    mav = D.MAVLink(None, srcSystem=1, srcComponent=1)
    from interfaces.frames import FrameIntake

    intake = FrameIntake(D.MAVLink(None, srcSystem=1, srcComponent=1))
    try:
        port = plant.wait_event("ready")["port"]
        with socket.create_connection(("127.0.0.1", port), timeout=30) as sock:
            sock.sendall(garbage[0] + bytes(mav.heartbeat_encode(1, 0, 0, 0, 0).pack(mav)))
            answered = 0
            states: list[Any] = []
            while True:
                while not states:
                    data = sock.recv(65536)
                    assert data, "the plant closed the link"
                    states = [m for m in intake.feed(data) if m.get_type() == "HSV_VEHICLE_STATE"]
                st = states.pop(0)
                if st.flags & 2:
                    break
                if st.flags & 8:
                    continue
                cmd = bytes(mav.hsv_actuator_command_encode(st.time_usec, st.step, 0.28, 0.2, 1.0, 1, 0).pack(mav))
                i = 20 * answered % len(garbage)
                sock.sendall(b"".join(garbage[i:i + 20]) + cmd)
                answered += 1
        summary = plant.wait_event("done", timeout_s=60)["summary"]
    finally:
        plant.stop()
    assert answered == summary["steps"] == 500
    assert summary["commands_received"] == 500 and summary["deadline_misses"] == 0
    frames = summary["link"]["frames"]
    assert frames["rejected"] > 1000 and frames["bytes_in"] == frames["bytes_accepted"] + frames["bytes_discarded"]
    assert len(read_csv(tmp_path / "plant_log.csv")) == 500


def test_bridge_counts_zenoh_payloads_of_the_wrong_size(tmp_path: Path) -> None:
    import zenoh

    from interfaces.topics import (
        TelemetrySample,
        encode_event,
        event_key,
        liveliness_key,
        telemetry_key,
        zenoh_config_entries,
    )

    ep = f"tcp/127.0.0.1:{free_port()}"
    conf = zenoh.Config()
    for key, value in zenoh_config_entries(mode="peer", listen=(ep,)).items():
        conf.insert_json5(key, value)
    session = zenoh.open(conf)
    bridge = Proc([*HSV, "gs", "bridge", "--viewer", "none", "--rrd", str(tmp_path / "t.rrd"), "--zenoh-mode", "peer",
                   "--zenoh-listen", "", "--zenoh-connect", ep, "--fc-wait", "60"], tmp_path / "bridge.log")
    try:
        token = session.liveliness().declare_token(liveliness_key("fc", "hsv1"))
        bridge.wait_event("ready")
        pub = session.declare_publisher(telemetry_key("hsv1"))
        events = session.declare_publisher(event_key("hsv1"))
        deadline = time.monotonic() + 30.0  # the bridge's subscriptions reach this session: poll
        while not (pub.matching_status.matching and events.matching_status.matching):
            assert time.monotonic() < deadline, "the bridge never subscribed"
            time.sleep(0.02)
        ints = {"step", "mode", "mode_proposed", "waiting", "flags", "switches", "deadline_misses", "injection",
                "t_portion_switches", "switch_allowed"}
        sample = TelemetrySample(*[1 if f in ints else 1.0 for f in TelemetrySample._fields])
        packed = sample.pack()
        bad = [b"", b"\x00", packed[:-1], packed + b"\x01", os.urandom(7)]
        for payload in bad:
            if payload:
                pub.put(payload)
        for k in range(5):
            pub.put(sample._replace(step=k).pack())
        events.put(encode_event("flight_end", steps=5, reason="test"))
        summary = bridge.wait_event("done", timeout_s=60)["summary"]
        token.undeclare()
    finally:
        bridge.stop()
        session.close()
    assert summary["rows"] == 5 and summary["bad_payloads"] == 4


# -------------------------------------------------------------------------------------- bad files


def test_bad_artifact_scenario_and_key_files_exit_2_naming_the_file(tmp_path: Path, service_artifact: Path) -> None:
    corrupt = tmp_path / "corrupt.json"
    corrupt.write_text('{"format": "hsv-gains", "method": ')
    r = subprocess.run([*HSV, "fc", "--artifact", str(corrupt), "--zenoh-mode", "off"], capture_output=True,
                       text=True, timeout=60)
    assert r.returncode == 2 and str(corrupt) in r.stderr
    mismatched = tmp_path / "mismatched.json"
    raw = json.loads(service_artifact.read_text())
    raw["n_modes"] = int(raw.get("n_modes", 3)) + 1
    mismatched.write_text(json.dumps(raw))
    r = subprocess.run([*HSV, "fc", "--artifact", str(mismatched), "--zenoh-mode", "off"], capture_output=True,
                       text=True, timeout=60)
    assert r.returncode == 2 and str(mismatched) in r.stderr
    bad_scenario = tmp_path / "bad.toml"
    bad_scenario.write_text(write_scenario(tmp_path / "ok.toml", 5.0).read_text().replace("duration_s = 5.0",
                                                                                            'duration_s = "long"'))
    r = subprocess.run([*HSV, "up", "--scenario", str(bad_scenario), "--artifact", str(service_artifact),
                        "--viewer", "none", "--runs-dir", str(tmp_path / "runs")], capture_output=True, text=True,
                       timeout=60)
    assert r.returncode == 2 and str(bad_scenario) in r.stderr and "duration_s" in r.stderr
    assert not (tmp_path / "runs").exists() or not any((tmp_path / "runs").iterdir())
    loose = tmp_path / "loose.key"
    loose.write_bytes(os.urandom(32))
    loose.chmod(0o644)
    for argv in (["fc", "--artifact", str(service_artifact), "--zenoh-mode", "off"], ["gs", "status"],
                 ["up", "--artifact", str(service_artifact), "--viewer", "none", "--runs-dir", str(tmp_path / "r")]):
        r = subprocess.run([*HSV, *argv, "--signing-key", str(loose)], capture_output=True, text=True, timeout=60)
        assert r.returncode == 2 and str(loose) in r.stderr, (argv, r.stderr)
    short = write_key(tmp_path / "short.key", b"x" * 31)
    env = dict(os.environ, HSV_SIGNING_KEY=str(short))
    r = subprocess.run([*HSV, "gs", "status"], capture_output=True, text=True, timeout=60, env=env)
    assert r.returncode == 2 and str(short) in r.stderr


# ------------------------------------------------------------------------------------- nothing lost


def test_sigterm_of_hsv_up_flushes_logs_and_marks_the_summary_interrupted(tmp_path: Path,
                                                                          service_artifact: Path) -> None:
    scenario = write_scenario(tmp_path / "long.toml", 60.0)
    argv = [*HSV, "up", "--scenario", str(scenario), "--artifact", str(service_artifact), "--viewer", "none",
            "--runs-dir", str(tmp_path / "runs"), "--plant-port", str(free_port()), "--gs-port", str(free_port()),
            "--zenoh-port", str(free_port())]
    up = subprocess.Popen(argv, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True)
    assert up.stderr is not None
    for line in up.stderr:
        if line.startswith("hsv up: t ="):  # a progress line of the flight (1 Hz): it is under way
            break
    up.terminate()
    assert up.wait(60) == 130
    (run_dir,) = list((tmp_path / "runs").iterdir())
    summary = json.loads((run_dir / "summary.json").read_text())
    assert summary["interrupted"] is True and summary["ok"] is False
    plant_rows = read_csv(run_dir / "plant_log.csv")
    fc_rows = read_csv(run_dir / "fc_log.csv")
    assert summary["steps"] == len(plant_rows) > 0
    assert [int(r["step"]) for r in plant_rows] == list(range(len(plant_rows)))
    # the controller answered every step the plant applied (a last command may be in flight)
    assert len(plant_rows) - 1 <= len(fc_rows) <= len(plant_rows) + 1


def test_hsv_up_with_a_signing_key_from_the_environment(tmp_path: Path, service_artifact: Path) -> None:
    """``hsv up`` signs its schedule's commands with ``$HSV_SIGNING_KEY``; summary.json counts them."""
    key_path = write_key(tmp_path / "up.key")
    scenario = write_scenario(tmp_path / "s.toml", 5.0)
    argv = [*HSV, "up", "--lockstep", "--scenario", str(scenario), "--artifact", str(service_artifact),
            "--viewer", "none", "--runs-dir", str(tmp_path / "runs"), "--plant-port", str(free_port()),
            "--gs-port", str(free_port()), "--zenoh-port", str(free_port()), "--json"]
    r = subprocess.run(argv, capture_output=True, text=True, timeout=120,
                       env=dict(os.environ, HSV_SIGNING_KEY=str(key_path)))
    assert r.returncode == 0, r.stderr[-2000:]
    s = json.loads(r.stdout)
    assert s["signing"] == "required for commands" and s["commands_accepted"] == 6
    sig = s["rejected"]["ground_station_link"]["signing"]
    assert sig["accepted_signed"] >= 6 and sig["rejected"] == 0
    assert key_path.read_bytes().hex() not in (Path(s["run_dir"]) / "fc.stderr.log").read_text() + r.stdout


def test_signed_plant_link_flies_with_every_frame_signed(tmp_path: Path, service_artifact: Path, fc_impl: str) -> None:
    """``--plant-signing-key`` / ``$HSV_PLANT_SIGNING_KEY`` on both ends: the lockstep flight completes
    and every frame on the plant link, both ways, verified against the key."""
    key_path = write_key(tmp_path / "plant.key")
    scenario = write_scenario(tmp_path / "s.toml", 5.0)
    plant = Proc([*HSV, "plant", "--lockstep", "--port", "0", "--scenario", str(scenario)], tmp_path / "plant.log",
                 env=dict(os.environ, HSV_PLANT_SIGNING_KEY=str(key_path)))
    fc = None
    try:
        port = plant.wait_event("ready")["port"]
        fc = Proc([*HSV, "fc", "--impl", fc_impl, "--artifact", str(service_artifact), "--plant-port", str(port),
                   "--gs-port", str(free_port()), "--zenoh-mode", "off", "--plant-signing-key", str(key_path)],
                  tmp_path / "fc.log")
        done = plant.wait_event("done", timeout_s=60)["summary"]
        fc_done = fc.wait_event("done", timeout_s=30)["summary"]
    finally:
        plant.stop()
        if fc is not None:
            fc.stop()
    assert done["steps"] == fc_done["steps"] == 500 and done["deadline_misses"] == 0
    assert done["link"]["signing"]["accepted_signed"] >= 501 and done["link"]["signing"]["rejected"] == 0
    assert fc_done["plant_link"]["signing"]["accepted_signed"] == 502
