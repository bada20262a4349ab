"""MAVLink 2 signing: policy, counted rejections, the forged-future-timestamp lock-out, key files.

Frames are packed and signed by pymavlink's own generated code (stock ``MAVLink`` objects for
the forger and the legitimate station), so the receiver is checked against the reference signer.
"""

from __future__ import annotations

import argparse
import hashlib
import os
import stat
import subprocess
import sys
import time
from pathlib import Path

import pymavlink
import pytest
from pymavlink import mavutil
from pymavlink.dialects.v20 import common

from hsv.cli import main as hsv_main
from interfaces.frames import FrameIntake
from interfaces.signing import (
    COMMAND_LINK_POLICY,
    COMMAND_MESSAGE_IDS,
    GROUND_STATION_LINK_ID,
    NEW_STREAM_WINDOW_TICKS,
    STRICT_POLICY,
    TIMESTAMP_TICKS_PER_S,
    SigningCounters,
    install_signing,
    is_authenticated,
    mavlink_timestamp_now,
    secure_mavlink_class,
    setup_controller_command_signing,
    setup_ground_station_signing,
)
from interfaces.signing_keys import (
    SIGNING_KEY_ENV,
    KeyFileError,
    add_signing_key_argument,
    configured_key_path,
    key_fingerprint,
    load_configured_key,
    load_key,
)

KEY = hashlib.sha256(b"test key, never a real one").digest()
OTHER_KEY = hashlib.sha256(b"another key").digest()
GCS_SYSTEM, GCS_COMPONENT = 255, 190
T0 = 37_000_000_000_000  # about 2026-09 in 10 us ticks since 2015 (a fixed clock for the tests)

MAV_CMD_DO_CHANGE_SPEED = 178


class FakeClock:
    """A settable signing clock (10 us ticks)."""

    def __init__(self, ticks: int = T0) -> None:
        self.ticks = ticks

    def __call__(self) -> int:
        return self.ticks


class Wire:
    """A ``file`` for pymavlink's ``MAVLink.send``: keeps each frame."""

    def __init__(self) -> None:
        self.frames: list[bytes] = []

    def write(self, data: bytes) -> None:
        self.frames.append(bytes(data))


def stock_station(key: bytes | None, timestamp: int, link_id: int = GROUND_STATION_LINK_ID) -> common.MAVLink:
    """A ground station built with stock pymavlink signing only (no project code)."""
    mav = common.MAVLink(Wire(), srcSystem=GCS_SYSTEM, srcComponent=GCS_COMPONENT)
    if key is not None:
        mav.signing.secret_key = key
        mav.signing.sign_outgoing = True
        mav.signing.link_id = link_id
        mav.signing.timestamp = timestamp
    return mav


def change_speed(mav: common.MAVLink, speed: float = 9000.0) -> bytes:
    mav.command_long_send(1, 1, MAV_CMD_DO_CHANGE_SPEED, 0, 0, speed, 0, 0, 0, 0, 0)
    return mav.file.frames[-1]


def heartbeat(mav: common.MAVLink) -> bytes:
    mav.heartbeat_send(common.MAV_TYPE_GCS, common.MAV_AUTOPILOT_INVALID, 0, 0, 0)
    return mav.file.frames[-1]


@pytest.fixture
def clock() -> FakeClock:
    return FakeClock()


@pytest.fixture
def controller(clock: FakeClock) -> tuple[FrameIntake, SigningCounters]:
    mav = common.MAVLink(None, srcSystem=1, srcComponent=1)
    guard = setup_controller_command_signing(mav, KEY, clock_ticks=clock)
    return FrameIntake(mav), guard.counters


def test_signed_command_accepted_and_authenticated(controller: tuple[FrameIntake, SigningCounters]) -> None:
    intake, counters = controller
    (msg,) = intake.feed(change_speed(stock_station(KEY, T0)))
    assert msg.get_type() == "COMMAND_LONG" and msg.param2 == 9000.0
    assert is_authenticated(msg)
    assert counters == SigningCounters(accepted_signed=1)


@pytest.mark.parametrize(
    "send", [change_speed, lambda m: (m.param_set_send(1, 1, b"KP", 2.0, 9), m.file.frames[-1])[1]]
)
def test_unsigned_command_rejected_and_counted(controller: tuple[FrameIntake, SigningCounters], send: object) -> None:
    intake, counters = controller
    assert intake.feed(send(stock_station(None, 0))) == []  # type: ignore[operator]
    assert counters.unsigned == 1 and counters.rejected == 1
    assert intake.counters.bad_signature == 1


def test_unsigned_heartbeat_allowed_but_not_authenticated(controller: tuple[FrameIntake, SigningCounters]) -> None:
    intake, counters = controller
    (msg,) = intake.feed(heartbeat(stock_station(None, 0)))
    assert msg.get_type() == "HEARTBEAT" and not is_authenticated(msg)
    assert counters == SigningCounters(accepted_unsigned=1)
    assert COMMAND_LINK_POLICY.accepts_unsigned(common.MAVLINK_MSG_ID_HEARTBEAT)
    # ids checked against the generated dialect, not against our own constants
    assert {common.MAVLINK_MSG_ID_COMMAND_LONG, common.MAVLINK_MSG_ID_COMMAND_INT} <= COMMAND_MESSAGE_IDS
    assert {common.MAVLINK_MSG_ID_PARAM_SET, common.MAVLINK_MSG_ID_SET_MODE} <= COMMAND_MESSAGE_IDS
    assert not any(COMMAND_LINK_POLICY.accepts_unsigned(i) for i in COMMAND_MESSAGE_IDS)
    assert STRICT_POLICY.accepts_unsigned(common.MAVLINK_MSG_ID_HEARTBEAT) is False


def test_wrong_key_rejected_even_for_a_message_allowed_unsigned(
    controller: tuple[FrameIntake, SigningCounters],
) -> None:
    intake, counters = controller
    forger = stock_station(OTHER_KEY, T0)
    assert intake.feed(change_speed(forger)) == []
    # a signed frame that fails is never downgraded to "unsigned but allowed"
    assert intake.feed(heartbeat(forger)) == []
    assert counters == SigningCounters(bad_signature=2)
    report = intake.report()
    assert report["signing"]["bad_signature"] == 2 and report["signing"]["rejected"] == 2
    assert report["frames"]["bad_signature"] == 2 and report["frames"]["accepted"] == 0


def test_replayed_and_older_frames_rejected(controller: tuple[FrameIntake, SigningCounters]) -> None:
    intake, counters = controller
    station = stock_station(KEY, T0 + 100)
    first = change_speed(station)
    assert len(intake.feed(first)) == 1
    assert intake.feed(first) == []  # byte-identical replay
    station.signing.timestamp = T0 + 50  # older timestamp, fresh signature
    assert intake.feed(change_speed(station)) == []
    assert counters == SigningCounters(accepted_signed=1, replay=2)


def test_stale_new_stream_rejected_at_one_minute(controller: tuple[FrameIntake, SigningCounters]) -> None:
    intake, counters = controller
    old = stock_station(KEY, T0 - NEW_STREAM_WINDOW_TICKS - 1)
    assert intake.feed(change_speed(old)) == []
    assert counters.stale == 1
    # a different stream (other link id) just inside the window is accepted
    recent = stock_station(KEY, T0 - NEW_STREAM_WINDOW_TICKS + 10, link_id=7)
    assert len(intake.feed(change_speed(recent))) == 1
    assert counters == SigningCounters(accepted_signed=1, stale=1)


def _lockout_scenario(receiver: common.MAVLink) -> tuple[bool, bool, bool]:
    """Legitimate frame, forged far-future frame on the same stream, legitimate frame again."""
    receiver.robust_parsing = True
    legit = stock_station(KEY, T0)
    forger = stock_station(OTHER_KEY, T0 + 10**9)  # 10^4 s in the future, same (link, system, component)

    def accepted(frame: bytes) -> bool:
        msgs = receiver.parse_buffer(frame) or []
        return any(m.get_type() == "COMMAND_LONG" for m in msgs)

    return (
        accepted(change_speed(legit, 9000.0)),
        accepted(change_speed(forger, 9800.0)),
        accepted(change_speed(legit, 9100.0)),
    )


def test_forged_future_timestamp_does_not_lock_out_the_station(clock: FakeClock) -> None:
    receiver = common.MAVLink(None, srcSystem=1, srcComponent=1)
    guard = setup_controller_command_signing(receiver, KEY, clock_ticks=clock)
    assert _lockout_scenario(receiver) == (True, False, True)
    assert guard.counters == SigningCounters(accepted_signed=2, bad_signature=1)
    # the forged frame never entered the stream table
    assert receiver.signing.stream_timestamps == {(GROUND_STATION_LINK_ID, GCS_SYSTEM, GCS_COMPONENT): T0 + 1}


def test_upstream_bug_stock_pymavlink_locks_out_the_station() -> None:
    """Documents WHY interfaces.signing exists: stock check_signature stores the timestamp before checking.

    If this fails, the installed pymavlink no longer has the bug: the project's fix stays correct
    but is then redundant; update docs/security.md.
    """
    stock = common.MAVLink(None, srcSystem=1, srcComponent=1)
    stock.signing.secret_key = KEY
    stock.signing.timestamp = T0
    stock.signing.allow_unsigned_callback = lambda mav, msg_id: False
    outcome = _lockout_scenario(stock)
    assert outcome[:2] == (True, False)
    if outcome[2]:
        pytest.fail(
            f"pymavlink {getattr(pymavlink, '__version__', '?')} no longer locks out a station after a forged "
            "future-timestamp frame (upstream fixed the 2.4.50 bug); the fix in interfaces/signing.py is now "
            "redundant - update docs/security.md and this test"
        )


def test_send_timestamp_follows_the_clock_so_a_restarted_receiver_accepts(clock: FakeClock) -> None:
    station_mav = common.MAVLink(Wire(), srcSystem=GCS_SYSTEM, srcComponent=GCS_COMPONENT)
    setup_ground_station_signing(station_mav, KEY, clock_ticks=clock)
    stock = stock_station(KEY, T0, link_id=5)
    change_speed(station_mav), change_speed(stock)
    clock.ticks += 3600 * TIMESTAMP_TICKS_PER_S  # an hour of running
    restarted = common.MAVLink(None, srcSystem=1, srcComponent=1)
    guard = setup_controller_command_signing(restarted, KEY, clock_ticks=clock)
    intake = FrameIntake(restarted)
    assert len(intake.feed(change_speed(station_mav))) == 1
    assert intake.feed(change_speed(stock)) == []  # stock sender: timestamp only +1 per frame -> stale
    assert guard.counters == SigningCounters(accepted_signed=1, stale=1)


def test_ground_station_side_accepts_unsigned_telemetry(clock: FakeClock) -> None:
    gs = common.MAVLink(None, srcSystem=GCS_SYSTEM, srcComponent=GCS_COMPONENT)
    guard = setup_ground_station_signing(gs, KEY, clock_ticks=clock)
    vehicle = common.MAVLink(Wire(), srcSystem=1, srcComponent=1)
    vehicle.attitude_send(1000, 0.0, 0.02, 0.0, 0.0, 0.0, 0.0)
    (msg,) = FrameIntake(gs).feed(vehicle.file.frames[-1])
    assert msg.get_type() == "ATTITUDE" and guard.counters == SigningCounters(accepted_unsigned=1)


def test_secure_class_works_for_another_dialect_and_is_cached() -> None:
    from pymavlink.dialects.v20 import ardupilotmega

    cls = secure_mavlink_class(ardupilotmega.MAVLink)
    assert issubclass(cls, ardupilotmega.MAVLink)
    assert secure_mavlink_class(ardupilotmega.MAVLink) is cls and secure_mavlink_class(cls) is cls
    with pytest.raises(ValueError, match="32 bytes"):
        install_signing(common.MAVLink(None), b"short", policy=COMMAND_LINK_POLICY, link_id=0, sign_outgoing=False)


def test_mavutil_connections_on_loopback_forgery_then_legitimate(monkeypatch: pytest.MonkeyPatch) -> None:
    """The documented integration: install on ``conn.mav``; mavutil's own recv_match path goes through the fix."""
    monkeypatch.setenv("MAVLINK20", "1")  # a MAVLink 2 dialect from the start (no auto-switch replacing .mav)
    monkeypatch.setattr(mavutil, "mavlink", mavutil.mavlink)  # restore mavutil's global dialect afterwards
    monkeypatch.setattr(mavutil, "current_dialect", mavutil.current_dialect)
    rx = mavutil.mavlink_connection("udpin:127.0.0.1:0", dialect="common", source_system=1, source_component=1)
    port = rx.port.getsockname()[1]
    gs = mavutil.mavlink_connection(f"udpout:127.0.0.1:{port}", source_system=GCS_SYSTEM, source_component=190)
    forger = mavutil.mavlink_connection(f"udpout:127.0.0.1:{port}", source_system=GCS_SYSTEM, source_component=190)
    try:
        guard = setup_controller_command_signing(rx.mav, KEY)
        setup_ground_station_signing(gs.mav, KEY)
        forger.setup_signing(
            OTHER_KEY, link_id=GROUND_STATION_LINK_ID, initial_timestamp=mavlink_timestamp_now() + 10**9
        )
        received: list[float] = []
        for conn, speed in ((gs, 9000.0), (forger, 9800.0), (gs, 9100.0)):
            conn.mav.command_long_send(1, 1, MAV_CMD_DO_CHANGE_SPEED, 0, 0, speed, 0, 0, 0, 0, 0)
            deadline = time.monotonic() + 2.0  # poll until this frame has been judged, accepted or not
            judged = guard.counters.accepted_signed + guard.counters.rejected + 1
            while guard.counters.accepted_signed + guard.counters.rejected < judged and time.monotonic() < deadline:
                msg = rx.recv_match(type="COMMAND_LONG", blocking=True, timeout=0.05)
                if msg is not None:
                    received.append(msg.param2)
        assert received == [9000.0, 9100.0]
        assert guard.counters == SigningCounters(accepted_signed=2, bad_signature=1)
    finally:
        for conn in (rx, gs, forger):
            conn.close()


def test_install_refuses_a_mavlink1_dialect() -> None:
    from pymavlink.dialects.v10 import common as common_v1

    with pytest.raises(ValueError, match="MAVLink 2"):
        setup_controller_command_signing(common_v1.MAVLink(None), KEY)


# ---------------------------------------------------------------- key files


def test_keygen_writes_private_32_byte_key_and_never_prints_it(tmp_path: Path) -> None:
    out = tmp_path / "fleet.key"
    hsv = [str(Path(sys.executable).with_name("hsv")), "keygen", "--out", str(out)]  # the installed entry point
    proc = subprocess.run(hsv, capture_output=True, text=True, timeout=60)
    assert proc.returncode == 0, proc.stderr
    info = out.stat()
    assert stat.S_IMODE(info.st_mode) == 0o600 and info.st_size == 32
    key = out.read_bytes()
    text = proc.stdout + proc.stderr
    assert key.hex() not in text.lower() and key.hex().upper() not in text
    assert key_fingerprint(key) in proc.stdout and str(out) in proc.stdout
    assert load_key(out) == key
    again = subprocess.run(hsv, capture_output=True, text=True, timeout=60)
    assert again.returncode == 2 and again.stderr.count("\n") == 1 and "already exists" in again.stderr
    assert out.read_bytes() == key


def test_keygen_refuses_overwrite_unless_forced_and_ignores_umask(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    out = tmp_path / "k.key"
    old_umask = os.umask(0)
    try:
        assert hsv_main(["keygen", "--out", str(out)]) == 0
        first = out.read_bytes()
        assert stat.S_IMODE(out.stat().st_mode) == 0o600
        assert hsv_main(["keygen", "--out", str(out)]) == 2
        assert "already exists" in capsys.readouterr().err
        assert out.read_bytes() == first
        assert hsv_main(["keygen", "--out", str(out), "--force"]) == 0
    finally:
        os.umask(old_umask)
    assert out.read_bytes() != first and stat.S_IMODE(out.stat().st_mode) == 0o600
    assert sorted(p.name for p in tmp_path.iterdir()) == ["k.key"]  # no temporary left behind


def test_load_key_refuses_readable_wrong_size_and_missing(tmp_path: Path) -> None:
    key_file = tmp_path / "k.key"
    key_file.write_bytes(KEY)
    key_file.chmod(0o644)
    with pytest.raises(KeyFileError, match=r"k\.key: .*mode 0644"):
        load_key(key_file)
    key_file.chmod(0o600)
    assert load_key(key_file) == KEY
    short = tmp_path / "short.key"
    short.write_bytes(KEY[:16])
    short.chmod(0o600)
    with pytest.raises(KeyFileError, match=r"short\.key: .*16 bytes, expected 32"):
        load_key(short)
    with pytest.raises(KeyFileError, match=r"absent\.key: cannot open"):
        load_key(tmp_path / "absent.key")


def test_key_path_from_option_then_environment(tmp_path: Path) -> None:
    key_file = tmp_path / "k.key"
    key_file.write_bytes(KEY)
    key_file.chmod(0o600)
    env = {SIGNING_KEY_ENV: str(key_file)}
    assert configured_key_path("cli.key", env) == Path("cli.key")
    assert configured_key_path(None, env) == key_file
    assert configured_key_path(None, {SIGNING_KEY_ENV: ""}) is None
    assert load_configured_key(None, env) == KEY
    assert load_configured_key(None, {}) is None
    parser = argparse.ArgumentParser()
    add_signing_key_argument(parser)
    assert parser.parse_args([]).signing_key is None
    assert load_configured_key(parser.parse_args(["--signing-key", str(key_file)]).signing_key, {}) == KEY


def test_timestamp_epoch_is_2015_in_10us_ticks() -> None:
    assert mavlink_timestamp_now(1_420_070_400.0) == 0
    assert mavlink_timestamp_now(1_420_070_401.5) == 150_000
    assert abs(mavlink_timestamp_now() - (time.time() - 1_420_070_400) * 1e5) < 1e5


def test_plant_link_strict_policy_on_the_runtime_generated_project_dialect(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch, clock: FakeClock
) -> None:
    """Signing both ways on the plant link, with the dialect mavgen builds at start (interfaces.mavlink)."""
    from interfaces.mavlink import load_dialect
    from interfaces.signing import PLANT_LINK_ID

    monkeypatch.setenv("HSV_MAVLINK_CACHE", str(tmp_path))
    dialect = load_dialect()
    controller = dialect.MAVLink(None, srcSystem=1, srcComponent=1)
    plant = dialect.MAVLink(None, srcSystem=1, srcComponent=200)
    install_signing(controller, KEY, policy=STRICT_POLICY, link_id=PLANT_LINK_ID, sign_outgoing=True, clock_ticks=clock)
    plant_guard = install_signing(
        plant, KEY, policy=STRICT_POLICY, link_id=PLANT_LINK_ID, sign_outgoing=True, clock_ticks=clock
    )
    command = dialect.MAVLink_hsv_actuator_command_message(
        time_usec=20_000, step=1, phi=0.2818, delta_e_rad=0.2005, compute_us=80.0, mode=2, flags=0
    )
    intake = FrameIntake(plant)
    (msg,) = intake.feed(command.pack(controller))
    assert msg.get_type() == "HSV_ACTUATOR_COMMAND" and is_authenticated(msg) and msg.phi == 0.2818
    unsigned = dialect.MAVLink(None, srcSystem=1, srcComponent=1)
    assert intake.feed(command.pack(unsigned)) == [] and intake.feed(heartbeat_frame(dialect)) == []
    assert plant_guard.counters == SigningCounters(accepted_signed=1, unsigned=2)


def heartbeat_frame(dialect: object) -> bytes:
    mav = dialect.MAVLink(None, srcSystem=255, srcComponent=190)  # type: ignore[attr-defined]
    return bytes(mav.heartbeat_encode(6, 8, 0, 0, 0).pack(mav))
