"""Stock ground stations see a flying vehicle, and see it right.

* The ground track (:mod:`flight_controller.navigation`) against references computed otherwise: the
  spherical-trigonometry destination formula, haversine distances, a flat-Earth step for short
  distances, and the ground distance as an adaptive quadrature of V cos(gamma).
* The controller's answers to a station, through a socket pair: the mode pymavlink names, the
  SYS_STATUS bits, HOME_POSITION on request, requests for messages it does not send, unsupported
  commands (one STATUSTEXT per command id), COMMAND_INT, the empty mission list, the start-point
  parameters.
* One real-time ``hsv up`` flight with each controller (``--fc-impl python`` and ``c``) with MAVProxy
  (from PyPI, ``--non-interactive``) connected for 20 s: no wrong mode name, no ``fence breach``, no
  repeated ``unsupported`` line, and its ``setspeed`` becomes the controller's commanded velocity (flight
  log); meanwhile a client that knows only the common dialect sees GLOBAL_POSITION_INT move as VFR_HUD's
  groundspeed and heading say, learns the autopilot (AUTOPILOT_VERSION on 520 and on REQUEST_MESSAGE
  148, only the capabilities the vehicle has), sees it in the air (EXTENDED_SYS_STATE) and its velocity
  in LOCAL_POSITION_NED (GLOBAL_POSITION_INT's int16 clipped), and sets ATTITUDE's rate for itself
  alone (MAV_CMD_SET_MESSAGE_INTERVAL, counted by the vehicle's clock).
* One lockstep flight at ten times real time with each controller: the vehicle's clock is the
  simulation's, so the fixes over their ``time_boot_ms`` still move at VFR_HUD's groundspeed; the
  frames of every component come numbered one by one on each station's link (a common-dialect client's
  loss counters read 0, while another station asks for messages of its own); and NaN is refused only in
  the parameters a command uses (DO_CHANGE_SPEED with NaN in param3 and param4 flown, in param2
  DENIED; every command of the table both ways).
"""

from __future__ import annotations

import contextlib
import itertools
import json
import math
import os
import signal
import subprocess
import sys
import threading
import time
from collections import Counter
from collections.abc import Iterator
from pathlib import Path
from types import SimpleNamespace
from typing import Any

import numpy as np
import pytest
from scipy.integrate import quad
from test_contract import FakeController, command, fc_and_station
from test_service import HSV, read_csv, service_artifact

from flight_controller.navigation import EARTH_RADIUS_M, DeadReckoning, StartPoint, great_circle_point
from hsv.orchestrator import free_port
from interfaces.state import FT_PER_M, M_PER_FT
from interfaces.topics import TelemetrySample

__all__ = ["FakeController", "fc_and_station", "service_artifact"]

MAVPROXY = Path(sys.executable).with_name("mavproxy.py")


# ------------------------------------------------------------------ references computed otherwise


def destination(lat_deg: float, lon_deg: float, bearing_deg: float, distance_m: float) -> tuple[float, float, float]:
    """The spherical-trigonometry destination point and its final bearing (deg)."""
    p1, l1, th = math.radians(lat_deg), math.radians(lon_deg), math.radians(bearing_deg)
    d = distance_m / EARTH_RADIUS_M
    p2 = math.asin(math.sin(p1) * math.cos(d) + math.cos(p1) * math.sin(d) * math.cos(th))
    l2 = l1 + math.atan2(math.sin(th) * math.sin(d) * math.cos(p1), math.cos(d) - math.sin(p1) * math.sin(p2))
    back = initial_bearing(math.degrees(p2), math.degrees(l2), lat_deg, lon_deg)
    return math.degrees(p2), (math.degrees(l2) + 540.0) % 360.0 - 180.0, (back + 180.0) % 360.0


def initial_bearing(lat1: float, lon1: float, lat2: float, lon2: float) -> float:
    p1, p2, dl = math.radians(lat1), math.radians(lat2), math.radians(lon2 - lon1)
    y = math.sin(dl) * math.cos(p2)
    x = math.cos(p1) * math.sin(p2) - math.sin(p1) * math.cos(p2) * math.cos(dl)
    return math.degrees(math.atan2(y, x)) % 360.0


def haversine_m(lat1: float, lon1: float, lat2: float, lon2: float) -> float:
    p1, p2 = math.radians(lat1), math.radians(lat2)
    a = math.sin((p2 - p1) / 2) ** 2 + math.cos(p1) * math.cos(p2) * math.sin(math.radians(lon2 - lon1) / 2) ** 2
    return 2.0 * EARTH_RADIUS_M * math.asin(math.sqrt(a))


def angle_diff_deg(a: float, b: float) -> float:
    return abs((a - b + 180.0) % 360.0 - 180.0)


# ------------------------------------------------------------------ the ground track


def test_great_circle_matches_spherical_trigonometry() -> None:
    rng = np.random.default_rng(13)
    for _ in range(300):
        lat, lon = rng.uniform(-85.0, 85.0), rng.uniform(-180.0, 180.0)
        heading, dist_m = rng.uniform(0.0, 360.0), rng.uniform(0.0, 8.0e6)
        got = great_circle_point(StartPoint(lat, lon, heading), dist_m)
        ref = destination(lat, lon, heading, dist_m)
        assert got[0] == pytest.approx(ref[0], abs=1e-9)
        assert angle_diff_deg(got[1], ref[1]) < 1e-9
        assert angle_diff_deg(got[2], ref[2]) < 1e-7
        around_m = min(dist_m, 2.0 * math.pi * EARTH_RADIUS_M - dist_m)  # the shorter way back
        assert haversine_m(lat, lon, got[0], got[1]) == pytest.approx(around_m, abs=1e-3)


def test_short_hop_matches_a_flat_earth_step() -> None:
    """10 km at 30 deg from 34 N: north = s cos 30, east = s sin 30 on the local tangent plane."""
    start = StartPoint(34.0, -119.2, 30.0)
    lat, lon, heading = great_circle_point(start, 10_000.0)
    north_m = math.radians(lat - start.latitude_deg) * EARTH_RADIUS_M
    east_m = math.radians(lon - start.longitude_deg) * EARTH_RADIUS_M * math.cos(math.radians(start.latitude_deg))
    assert north_m == pytest.approx(10_000.0 * math.cos(math.radians(30.0)), rel=1e-3)
    assert east_m == pytest.approx(10_000.0 * math.sin(math.radians(30.0)), rel=1e-3)
    assert heading == pytest.approx(30.0, abs=0.1)


def test_over_the_pole_and_along_the_equator() -> None:
    lat, lon, heading = great_circle_point(StartPoint(80.0, 10.0, 0.0), 2 * math.radians(10.0) * EARTH_RADIUS_M)
    assert lat == pytest.approx(80.0, abs=1e-9) and angle_diff_deg(lon, -170.0) < 1e-9
    assert angle_diff_deg(heading, 180.0) < 1e-9  # now flying south, on the other side
    lat, lon, heading = great_circle_point(StartPoint(0.0, 179.0, 90.0), math.radians(2.0) * EARTH_RADIUS_M)
    assert lat == pytest.approx(0.0, abs=1e-12) and lon == pytest.approx(-179.0, abs=1e-9)
    assert heading == pytest.approx(90.0, abs=1e-9)


def test_dead_reckoning_integrates_the_flown_ground_speed() -> None:
    """V(t) and gamma(t) at 100 Hz for 60 s: the distance equals the quadrature of V cos(gamma)."""

    def v_ftps(t: float) -> float:
        return 8500.0 + 60.0 * math.sin(0.3 * t)

    def gamma_rad(t: float) -> float:
        return 0.02 * math.cos(0.2 * t)

    ref_m = quad(lambda t: v_ftps(t) * math.cos(gamma_rad(t)) * M_PER_FT, 0.0, 60.0, epsabs=1e-9, limit=200)[0]
    start = StartPoint(34.0, -119.2, 270.0)
    every, sparse = DeadReckoning(start), DeadReckoning(start)
    for k in range(6001):
        t = k * 0.01
        every.update(k, t, v_ftps(t), gamma_rad(t))
        if k % 10 == 0:  # a loop that shows every tenth step only: the gaps are bridged
            sparse.update(k, t, v_ftps(t), gamma_rad(t))
    assert every.distance_m == pytest.approx(ref_m, rel=1e-7)
    assert sparse.distance_m == pytest.approx(ref_m, rel=1e-5)
    fix = every.fix()
    lat, lon, heading = destination(34.0, -119.2, 270.0, ref_m)
    assert haversine_m(fix.latitude_deg, fix.longitude_deg, lat, lon) < 0.1
    assert angle_diff_deg(fix.heading_deg, heading) < 1e-6
    assert fix.ground_speed_mps == pytest.approx(v_ftps(60.0) * math.cos(gamma_rad(60.0)) * M_PER_FT)
    assert fix.climb_mps == pytest.approx(v_ftps(60.0) * math.sin(gamma_rad(60.0)) * M_PER_FT)
    every.update(6000, 60.0, 1e9, 0.0)  # the same step again: nothing changes
    assert every.distance_m == pytest.approx(ref_m, rel=1e-7)
    every.update(0, 0.0, 8500.0, 0.0)  # a step before the last one: a new flight from the start point
    assert every.distance_m == 0.0 and every.fix().latitude_deg == pytest.approx(34.0)


# ------------------------------------------------------------------ what a station is answered


def sample(**values: float) -> TelemetrySample:
    required = {f: 0 for f in TelemetrySample._fields if f not in TelemetrySample._field_defaults}
    return TelemetrySample(**required)._replace(**values)  # type: ignore[arg-type]


def drain(reader: Any, timeout_s: float = 0.1) -> list[Any]:
    out = []
    while (m := reader.recv_match(None, timeout_s=timeout_s)) is not None:
        out.append(m)
    return out


def test_heartbeat_and_sys_status_read_right_by_stock_code(fc_and_station: Any) -> None:
    from pymavlink import mavutil

    proc, _, _, _ = fc_and_station
    d = proc.dialect
    hb = proc.gs.heartbeat()
    assert mavutil.mode_string_v10(hb) == "GUIDED"  # pymavlink's (and MAVProxy's) table for a fixed wing
    assert hb.autopilot == d.MAV_AUTOPILOT_GENERIC and not hb.base_mode & d.MAV_MODE_FLAG_SAFETY_ARMED
    proc.flying = True
    hb = proc.gs.heartbeat()
    assert hb.base_mode & d.MAV_MODE_FLAG_SAFETY_ARMED and hb.system_status == d.MAV_STATE_ACTIVE
    st = proc.gs.sys_status()
    fence = d.MAV_SYS_STATUS_GEOFENCE
    assert not st.onboard_control_sensors_present & fence and st.onboard_control_sensors_health & fence
    present = st.onboard_control_sensors_present
    assert present == st.onboard_control_sensors_enabled == st.onboard_control_sensors_health & present
    for absent in ("MAV_SYS_STATUS_SENSOR_3D_GYRO", "MAV_SYS_STATUS_SENSOR_GPS", "MAV_SYS_STATUS_SENSOR_RC_RECEIVER",
                   "MAV_SYS_STATUS_PREARM_CHECK", "MAV_SYS_STATUS_SENSOR_BATTERY"):
        assert not present & getattr(d, absent)
    proc.failsafe.bits = 1  # the state stream lost: the last command holds, the controllers are not healthy
    assert not proc.gs.sys_status().onboard_control_sensors_health & present
    assert proc.gs.heartbeat().system_status == d.MAV_STATE_CRITICAL


def test_home_position_and_requested_messages(fc_and_station: Any) -> None:
    proc, _, station, reader = fc_and_station
    d = proc.dialect
    proc.gs.on_command(station, command(410))  # MAV_CMD_GET_HOME_POSITION, as MAVProxy asks
    ack, home = drain(reader)
    assert (ack.get_type(), ack.command, ack.result) == ("COMMAND_ACK", 410, d.MAV_RESULT_ACCEPTED)
    assert home.get_type() == "HOME_POSITION" and (home.latitude, home.longitude, home.altitude) == (
        340000000, -1192000000, 0)
    proc.gs.on_command(station, command(512, 242))  # MAV_CMD_REQUEST_MESSAGE HOME_POSITION, as QGroundControl asks
    assert [m.get_type() for m in drain(reader)] == ["COMMAND_ACK", "HOME_POSITION"]
    proc.gs.on_command(station, command(512, 33))  # no step flown yet: no position to send
    (ack,) = drain(reader)
    assert ack.result == d.MAV_RESULT_DENIED
    proc.record.last = sample(step=3, t_s=0.03, velocity_ftps=9000.0, altitude_ft=87000.0, theta_rad=0.03,
                              alpha_rad=0.02)
    proc.gs.on_command(station, command(512, 33))
    ack, pos = drain(reader)
    assert ack.result == d.MAV_RESULT_ACCEPTED and pos.get_type() == "GLOBAL_POSITION_INT"
    assert pos.alt == pos.relative_alt == round(87000.0 * M_PER_FT * 1000) and pos.hdg == 27000
    assert pos.vy == -32768  # int16 cm/s saturates; VFR_HUD carries the speed
    proc.gs.on_command(station, command(512, 12345))  # a message this vehicle never sends
    (ack,) = drain(reader)
    assert ack.result == d.MAV_RESULT_DENIED
    assert proc.summary.commands_unsupported == 0 and proc.summary.commands_refused == 0


def test_unsupported_commands_are_acked_each_time_and_said_once(fc_and_station: Any) -> None:
    proc, _, station, reader = fc_and_station
    d = proc.dialect
    for _ in range(5):
        proc.gs.on_command(station, command(400, 1))
        proc.gs.on_command(station, command(31010))
    got = drain(reader)
    acks = [m for m in got if m.get_type() == "COMMAND_ACK"]
    texts = [m.text for m in got if m.get_type() == "STATUSTEXT"]
    assert len(acks) == 10 and {a.result for a in acks} == {d.MAV_RESULT_UNSUPPORTED}
    assert texts == ["command 400 unsupported", "command 31010 unsupported"]
    assert proc.summary.commands_unsupported == 10
    msg = SimpleNamespace(get_type=lambda: "COMMAND_INT", command=178, get_srcSystem=lambda: 255,
                          get_srcComponent=lambda: 190)
    proc.gs.on_message(station, msg, 0.0)
    (ack,) = drain(reader)
    assert (ack.command, ack.result) == (178, d.MAV_RESULT_COMMAND_LONG_ONLY)
    for mission_type in (d.MAV_MISSION_TYPE_MISSION, d.MAV_MISSION_TYPE_FENCE, d.MAV_MISSION_TYPE_RALLY):
        proc.gs.on_message(station, SimpleNamespace(get_type=lambda: "MISSION_REQUEST_LIST", mission_type=mission_type,
                                                    get_srcSystem=lambda: 255, get_srcComponent=lambda: 190), 0.0)
        (count,) = drain(reader)
        assert (count.get_type(), count.count, count.mission_type) == ("MISSION_COUNT", 0, mission_type)


def test_message_intervals_are_each_stations_own(fc_and_station: Any) -> None:
    """MAV_CMD_SET_MESSAGE_INTERVAL's refusals (each with its reason), MAV_CMD_GET_MESSAGE_INTERVAL's answers, and
    the stream a station gets over 10 s of loop turns with ATTITUDE at 0.5 s and LOCAL_POSITION_NED stopped."""
    proc, _, station, reader = fc_and_station
    d = proc.dialect

    def ask(*params: float) -> tuple[Any, str]:
        proc.gs.on_command(station, command(*params))
        got = drain(reader)
        (ack,) = [m for m in got if m.get_type() == "COMMAND_ACK"]
        return ack, "".join(m.text for m in got if m.get_type() == "STATUSTEXT")  # chunks of 50

    for params, why in (((511, 30, -2), "interval -2 us refused"), ((511, 30, 3e9), "interval 3e+09 us refused"),
                        ((511, 0, 1e6), "HEARTBEAT's interval is fixed"), ((511, 242, 1e6), "message 242 is not")):
        ack, text = ask(*params)
        assert ack.result == d.MAV_RESULT_DENIED and text.startswith(why), (params, text)

    def interval(msg_id: float) -> int:
        proc.gs.on_command(station, command(510, msg_id))
        ack, answer = drain(reader)
        assert ack.result == d.MAV_RESULT_ACCEPTED and answer.message_id == int(msg_id)
        return int(answer.interval_us)

    assert [interval(i) for i in (0, 1, 245, 30, 32, 52004, 242)] == [1_000_000, 1_000_000, 1_000_000, 100_000,
                                                                     100_000, -1, 0]
    assert ask(510, 70000)[0].result == d.MAV_RESULT_DENIED  # beyond MESSAGE_INTERVAL's uint16 message_id
    assert ask(511, 30, 500_000)[0].result == d.MAV_RESULT_ACCEPTED
    assert ask(511, 32, -1)[0].result == d.MAV_RESULT_ACCEPTED
    assert ask(511, 74, 1)[0].result == d.MAV_RESULT_ACCEPTED  # 1 us: once per control step at most
    assert (interval(30), interval(32), interval(74)) == (500_000, -1, 10_000)
    proc.record.last = sample(step=3, t_s=0.03, velocity_ftps=8500.0, altitude_ft=86000.0)
    t0 = time.monotonic() + 1000.0
    kinds: Counter[str] = Counter()
    for k in range(1000):  # 10 s of loop turns, 10 ms apart
        proc.gs.periodic(t0 + k * 0.01)
        kinds.update(m.get_type() for m in drain(reader, timeout_s=0.0))
    while station.out:  # what the socket pair had no room for yet
        station.flush()
        kinds.update(m.get_type() for m in drain(reader))
    # each at its mean interval over the 10 s (a turn a hair early still sends: gcs_streams.DUE_SLACK_S)
    assert kinds["ATTITUDE"] == 20 and kinds["LOCAL_POSITION_NED"] == 0 and kinds["VFR_HUD"] == 1000
    assert kinds["GLOBAL_POSITION_INT"] == kinds["ALTITUDE"] == kinds["HSV_CONTROLLER_STATUS"] == 100
    assert kinds["HEARTBEAT"] == kinds["SYS_STATUS"] == kinds["EXTENDED_SYS_STATE"] == 10


def test_start_point_parameters_move_the_track_and_home(fc_and_station: Any) -> None:
    proc, _, station, reader = fc_and_station
    proc.gs.on_param_set(station, SimpleNamespace(param_id=b"HSV_START_HDG", param_value=90.0))
    pv, home = drain(reader)
    assert pv.param_id == "HSV_START_HDG" and pv.param_value == 90.0 and home.get_type() == "HOME_POSITION"
    assert home.q[0] == pytest.approx(math.cos(math.radians(45.0)), abs=1e-6)
    proc.gs.on_param_set(station, SimpleNamespace(param_id=b"HSV_START_LAT", param_value=91.0))  # refused
    assert [m.get_type() for m in drain(reader)] == ["STATUSTEXT", "PARAM_VALUE"]
    assert proc.gs.nav.start == StartPoint(34.0, -119.2, 90.0)
    proc.record.last = sample(step=100, t_s=1.0, velocity_ftps=9000.0, altitude_ft=87000.0)
    proc.gs.nav.update(0, 0.0, 9000.0, 0.0)
    proc.gs.periodic(time.monotonic())  # the loop shows step 100: 1 s at 9000 ft/s, east
    fix = proc.gs.nav.fix()
    assert fix.distance_m == pytest.approx(9000.0 * M_PER_FT)
    assert fix.latitude_deg == pytest.approx(34.0, abs=1e-4) and fix.longitude_deg > -119.2


# ------------------------------------------------------------------ MAVProxy and a common-dialect client, for real

SCENARIO = """
name = "stock-gcs"
description = "level flight for stock ground stations"
duration_s = {duration}
disturbance = "none"
[initial]
velocity_ftps = 8500.0
altitude_ft = 86000.0
[[reference]]
t_s = 0.0
velocity_ftps = 8500.0
altitude_ft = 86000.0
"""
FLIGHT_S = 32.0
"""Real-time flight: MAVProxy starts once it flies and stays 20 s after it has seen the vehicle (the
common-dialect clients' tests, about 15 s, run meanwhile)."""
MAVPROXY_CONNECTED_S = 20.0
SETSPEED_MPS = 2600.0
"""MAVProxy's ``setspeed`` (m/s): 8530.18 ft/s after the controller's 0.01 ft/s rounding."""


class LineReader:
    """The lines a child writes to one of its pipes, read by a thread (the pipe never fills)."""

    def __init__(self, pipe: Any) -> None:
        self.lines: list[str] = []
        self.times_s: list[float] = []
        """When each line arrived (monotonic s)."""
        self.cond = threading.Condition()
        self.thread = threading.Thread(target=self._read, args=(pipe,), daemon=True)
        self.thread.start()

    def _read(self, pipe: Any) -> None:
        for line in pipe:
            with self.cond:
                self.lines.append(line.rstrip("\n"))
                self.times_s.append(time.monotonic())
                self.cond.notify_all()

    def wait_for(self, text: str, timeout_s: float) -> float:
        """Block until a line contains ``text``; the monotonic time the first such line arrived."""
        deadline = time.monotonic() + timeout_s
        with self.cond:
            while not any(text in line for line in self.lines):
                left = deadline - time.monotonic()
                if left <= 0 or not self.thread.is_alive():
                    raise AssertionError(f"no line with {text!r} within {timeout_s} s: {self.lines[-20:]}")
                self.cond.wait(min(left, 0.5))
            return next(t for line, t in zip(self.lines, self.times_s, strict=True) if text in line)

    def text(self) -> str:
        with self.cond:
            return "\n".join(self.lines)


def stop_group(p: subprocess.Popen[str], sig: int = signal.SIGTERM) -> None:
    """Signal a child's process group, SIGKILL after 10 s; nothing of the group is left."""
    with contextlib.suppress(ProcessLookupError, PermissionError):
        os.killpg(p.pid, sig)
    try:
        p.wait(10)
    except subprocess.TimeoutExpired:
        pass
    with contextlib.suppress(ProcessLookupError, PermissionError):
        os.killpg(p.pid, signal.SIGKILL)
    p.wait(10)


@pytest.fixture(scope="module")
def stock_flight(tmp_path_factory: pytest.TempPathFactory, service_artifact: Path,
                 fc_impl: str) -> Iterator[dict[str, Any]]:
    """``hsv up --fc-impl`` in real time with each controller (the Python one, then the C flight software);
    MAVProxy connected from the moment it flies."""
    if not MAVPROXY.exists():
        pytest.skip(f"MAVProxy is not installed ({MAVPROXY}: pip install -e '.[test]')")
    tmp = tmp_path_factory.mktemp("stock_gcs")
    scenario = tmp / "level.toml"
    scenario.write_text(SCENARIO.format(duration=FLIGHT_S))
    gs_port = free_port()
    argv = [*HSV, "up", "--scenario", str(scenario), "--artifact", str(service_artifact), "--viewer", "none",
            "--runs-dir", str(tmp / "runs"), "--plant-port", str(free_port()), "--gs-port", str(gs_port),
            "--zenoh-port", str(free_port()), "--fc-impl", fc_impl]  # progress on stderr, summary.json in the run
    up = subprocess.Popen(argv, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, stdin=subprocess.DEVNULL, text=True,
                          start_new_session=True)
    mavproxy: subprocess.Popen[str] | None = None
    try:
        up_err = LineReader(up.stderr)
        up_err.wait_for("flying", 90.0)  # the scenario's reference is in: MAVProxy's setspeed comes after it
        home = tmp / "home"
        home.mkdir()
        env = {k: v for k, v in os.environ.items() if k != "DISPLAY"}  # headless
        env.update(HOME=str(home), PYTHONUNBUFFERED="1")
        mavproxy = subprocess.Popen(
            [str(MAVPROXY), f"--master=tcp:127.0.0.1:{gs_port}", "--non-interactive",
             f"--cmd=setspeed {SETSPEED_MPS:g}", "--state-basedir", str(home)],
            cwd=tmp, env=env, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, stdin=subprocess.DEVNULL, text=True,
            start_new_session=True)
        yield {"up": up, "up_err": up_err, "mavproxy": mavproxy, "mavproxy_out": LineReader(mavproxy.stdout),
               "gs_port": gs_port, "tmp": tmp}
    finally:
        if mavproxy is not None:
            stop_group(mavproxy)
        stop_group(up, signal.SIGINT)


def listen_for_fixes(port: int, n_fixes: int, others: tuple[str, ...]) -> tuple[list[Any], list[Any], Any]:
    """A common-dialect client (system 253) on the ground-station port: its first ``n_fixes`` GLOBAL_POSITION_INTs
    (as many as 15 s bring), the ``others`` messages that came meanwhile, and the connection (closed; its
    ``mav_loss`` counts the frames it missed)."""
    from pymavlink import mavutil

    stock = mavutil.mavlink_connection(f"tcp:127.0.0.1:{port}", dialect="common", source_system=253)
    fixes: list[Any] = []
    rest: list[Any] = []
    try:
        stock.mav.heartbeat_send(mavutil.mavlink.MAV_TYPE_GCS, mavutil.mavlink.MAV_AUTOPILOT_INVALID, 0, 0, 0)
        deadline = time.monotonic() + 15.0
        while len(fixes) < n_fixes and time.monotonic() < deadline:
            m = stock.recv_match(type=["GLOBAL_POSITION_INT", *others], blocking=True, timeout=2)
            if m is not None:
                (fixes if m.get_type() == "GLOBAL_POSITION_INT" else rest).append(m)
    finally:
        stock.close()
    return fixes, rest, stock


def test_a_common_dialect_client_sees_the_position_move_as_speed_and_heading_say(stock_flight: dict[str, Any]) -> None:
    fixes, huds, stock = listen_for_fixes(stock_flight["gs_port"], 40, ("VFR_HUD",))  # 4 s of the 10 Hz stream
    assert len(fixes) >= 40 and huds
    assert stock.mav_loss == 0, (stock.mav_loss, stock.mav_count)  # every component's frames numbered one by one
    first, last = fixes[0], fixes[-1]
    dt_s = (last.time_boot_ms - first.time_boot_ms) / 1000.0
    assert dt_s > 3.0
    lat1, lon1, lat2, lon2 = first.lat * 1e-7, first.lon * 1e-7, last.lat * 1e-7, last.lon * 1e-7
    ground_mps = float(np.median([h.groundspeed for h in huds]))
    assert 8400.0 * M_PER_FT < ground_mps < 8650.0 * M_PER_FT
    assert haversine_m(lat1, lon1, lat2, lon2) / dt_s == pytest.approx(ground_mps, rel=0.03)
    assert angle_diff_deg(initial_bearing(lat1, lon1, lat2, lon2), first.hdg / 100.0) < 0.5
    assert all(angle_diff_deg(h.heading, last.hdg / 100.0) <= 1.0 for h in huds[-3:])
    # near the default start point, west-bound, at the vehicle's altitude (mm above sea level)
    assert haversine_m(34.0, -119.2, lat1, lon1) < 120_000.0 and lon2 < lon1
    assert 85_900.0 < last.alt / 1000.0 * FT_PER_M < 86_100.0 and last.relative_alt == last.alt
    assert abs(last.vz) < 1000 and last.vy == -32768  # climbing little; westward speed beyond int16 cm/s


@contextlib.contextmanager
def common_client(port: int, source_system: int) -> Iterator[Any]:
    """A pymavlink client that knows only the common dialect, announced by a GCS heartbeat."""
    from pymavlink import mavutil

    client = mavutil.mavlink_connection(f"tcp:127.0.0.1:{port}", dialect="common", source_system=source_system)
    try:
        client.mav.heartbeat_send(mavutil.mavlink.MAV_TYPE_GCS, mavutil.mavlink.MAV_AUTOPILOT_INVALID, 0, 0, 0)
        yield client
    finally:
        client.close()


def send_command(client: Any, command: int, *params: float) -> None:
    """COMMAND_LONG to the vehicle; the parameters not given are NaN (unused, as MAVLink allows)."""
    p = [*params, *([math.nan] * (7 - len(params)))]
    client.mav.command_long_send(1, 1, command, 0, *p)


def collect(client: Any, types: list[str], seconds: float) -> list[Any]:
    """The messages of ``types`` that arrive within ``seconds``, in order."""
    out = []
    deadline = time.monotonic() + seconds
    while (left := deadline - time.monotonic()) > 0:
        m = client.recv_match(type=types, blocking=True, timeout=min(left, 1.0))
        if m is not None:
            out.append(m)
    return out


def until_ack(client: Any, command: int, types: list[str] | None = None,
              timeout_s: float = 15.0) -> tuple[Any, list[Any]]:
    """Read until the COMMAND_ACK of ``command``: (the ACK, the messages of ``types`` that came before it)."""
    before: list[Any] = []
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        m = client.recv_match(type=["COMMAND_ACK", *(types or [])], blocking=True, timeout=1.0)
        if m is None:
            continue
        if m.get_type() == "COMMAND_ACK" and m.command == command:
            return m, before
        before.append(m)
    raise AssertionError(f"no COMMAND_ACK of {command} within {timeout_s} s")


def rate_hz(msgs: list[Any]) -> float:
    """Messages per simulated second, by their ``time_boot_ms`` (the vehicle's clock)."""
    span_s = (msgs[-1].time_boot_ms - msgs[0].time_boot_ms) / 1000.0
    return (len(msgs) - 1) / float(span_s)


def test_a_common_dialect_client_learns_the_autopilot_and_sees_it_in_the_air(stock_flight: dict[str, Any]) -> None:
    """AUTOPILOT_VERSION on MAV_CMD_REQUEST_AUTOPILOT_CAPABILITIES and on REQUEST_MESSAGE 148 (NaN in the
    parameters they do not use), with only the capabilities the vehicle has; EXTENDED_SYS_STATE in the air;
    LOCAL_POSITION_NED carrying the hypersonic velocity that GLOBAL_POSITION_INT's int16 clips."""
    from importlib import metadata

    from pymavlink.dialects.v20 import common as c

    with common_client(stock_flight["gs_port"], 251) as stock:
        versions = []
        for cmd, params in ((520, (1.0,)), (512, (148.0,))):
            send_command(stock, cmd, *params)
            ack, _ = until_ack(stock, cmd)
            assert ack.result == c.MAV_RESULT_ACCEPTED, (cmd, ack)
            assert (ack.progress, ack.result_param2) == (0, 0)  # the C library's trimmed zeros stay zeros
            version = stock.recv_match(type="AUTOPILOT_VERSION", blocking=True, timeout=10)
            assert version is not None, cmd
            versions.append(version)
        stock.mav.command_int_send(1, 1, 0, 178, 0, 0, 0.0, 2600.0, 0.0, 0.0, 0, 0, 0.0)
        ack, _ = until_ack(stock, 178)
        assert ack.result == c.MAV_RESULT_COMMAND_LONG_ONLY  # so the COMMAND_INT bit must be clear
        msgs = collect(stock, ["EXTENDED_SYS_STATE", "LOCAL_POSITION_NED", "GLOBAL_POSITION_INT", "VFR_HUD",
                               "ATTITUDE"], 2.5)
    for version in versions:
        caps = version.capabilities
        assert caps == c.MAV_PROTOCOL_CAPABILITY_MAVLINK2 | c.MAV_PROTOCOL_CAPABILITY_PARAM_ENCODE_C_CAST
        for absent in ("COMMAND_INT", "MISSION_INT", "MISSION_FENCE", "MISSION_RALLY", "FTP", "SET_ATTITUDE_TARGET",
                       "SET_POSITION_TARGET_LOCAL_NED", "SET_POSITION_TARGET_GLOBAL_INT", "TERRAIN",
                       "FLIGHT_TERMINATION"):
            assert not caps & getattr(c, f"MAV_PROTOCOL_CAPABILITY_{absent}"), absent
        project = metadata.version("hsv-slpv")
        major, minor, patch = (int(x) for x in project.split(".")[:3])
        v = version.flight_sw_version
        assert (v >> 24, (v >> 16) & 0xFF, (v >> 8) & 0xFF) == (major, minor, patch), (hex(v), project)
        assert v & 0xFF == c.FIRMWARE_VERSION_TYPE_OFFICIAL  # a plain N.N.N version
    attitudes = [m for m in msgs if m.get_type() == "ATTITUDE"]
    assert attitudes and all((m.roll, m.rollspeed, m.yawspeed) == (0.0, 0.0, 0.0) for m in attitudes)  # no bank
    states = [m for m in msgs if m.get_type() == "EXTENDED_SYS_STATE"]
    assert states and all(s.landed_state == c.MAV_LANDED_STATE_IN_AIR for s in states)
    assert all(s.vtol_state == c.MAV_VTOL_STATE_UNDEFINED for s in states)
    local = [m for m in msgs if m.get_type() == "LOCAL_POSITION_NED"]
    fixes = {m.time_boot_ms: m for m in msgs if m.get_type() == "GLOBAL_POSITION_INT"}
    ground_mps = float(np.median([m.groundspeed for m in msgs if m.get_type() == "VFR_HUD"]))
    assert len(local) >= 10 and ground_mps > 2500.0
    print(f"LOCAL_POSITION_NED |v_xy| {min(math.hypot(p.vx, p.vy) for p in local):.1f} - "
          f"{max(math.hypot(p.vx, p.vy) for p in local):.1f} m/s, VFR_HUD groundspeed median {ground_mps:.1f} m/s")
    for p in local:
        assert math.hypot(p.vx, p.vy) == pytest.approx(ground_mps, rel=0.02)  # what GLOBAL_POSITION_INT clips
        assert abs(p.vx) < 0.05 * ground_mps and p.vy < 0.0 and abs(p.vz) < 10.0  # west, level, from home
        fix = fixes.get(p.time_boot_ms)  # the same step's fix: x, y is the ground distance from home
        if fix is not None:
            assert math.hypot(p.x, p.y) == pytest.approx(haversine_m(34.0, -119.2, fix.lat * 1e-7, fix.lon * 1e-7),
                                                         rel=1e-3, abs=1.0)
            assert -p.z == pytest.approx(fix.alt / 1000.0, abs=0.5) and fix.vy == -32768  # int16 cm/s clipped
    assert sum(p.time_boot_ms in fixes for p in local) >= 10
    flown_m = math.hypot(local[-1].x, local[-1].y) - math.hypot(local[0].x, local[0].y)
    assert flown_m / ((local[-1].time_boot_ms - local[0].time_boot_ms) / 1000.0) == pytest.approx(ground_mps, rel=0.03)


def test_set_message_interval_sets_attitudes_rate_for_that_station_only(stock_flight: dict[str, Any]) -> None:
    """MAV_CMD_SET_MESSAGE_INTERVAL (NaN in param3-7): ATTITUDE at 4 Hz by the vehicle's clock, then stopped (none
    after the ACK, while another station still gets it at the default 10 Hz), then back to the default;
    MAV_CMD_GET_MESSAGE_INTERVAL answers each. HEARTBEAT's is fixed: DENIED."""
    from pymavlink.dialects.v20 import common as c

    port = stock_flight["gs_port"]
    types = ["ATTITUDE", "VFR_HUD"]

    def interval(client: Any) -> int:
        send_command(client, 510, 30.0)
        ack, _ = until_ack(client, 510)
        assert ack.result == c.MAV_RESULT_ACCEPTED
        answer = client.recv_match(type="MESSAGE_INTERVAL", blocking=True, timeout=10)
        assert answer is not None and answer.message_id == 30
        return int(answer.interval_us)

    with common_client(port, 250) as stock, common_client(port, 249) as other:
        assert interval(stock) == 100_000  # the default, HSV_GS_RATE = 10 Hz
        send_command(stock, 511, 30.0, 250_000.0)
        assert until_ack(stock, 511)[0].result == c.MAV_RESULT_ACCEPTED
        got = collect(stock, types, 3.0)
        attitudes = [m for m in got if m.get_type() == "ATTITUDE"]
        huds = [m for m in got if m.get_type() == "VFR_HUD"]
        assert len(attitudes) >= 6 and len(huds) >= 15
        print(f"ATTITUDE at 250000 us: {rate_hz(attitudes):.2f} Hz by time_boot_ms, {len(attitudes)} against "
              f"{len(huds)} VFR_HUD")
        assert 3.0 <= rate_hz(attitudes) <= 4.4, [m.time_boot_ms for m in attitudes]
        assert 0.3 <= len(attitudes) / len(huds) <= 0.5
        assert interval(stock) == 250_000

        send_command(stock, 511, 30.0, -1.0)  # stop
        assert until_ack(stock, 511)[0].result == c.MAV_RESULT_ACCEPTED
        other.recv_match(type="ATTITUDE", blocking=True, timeout=10)  # the other station reads from now on
        got = collect(stock, types, 1.5)
        assert [m for m in got if m.get_type() == "ATTITUDE"] == [] and len(got) >= 8
        theirs = collect(other, ["ATTITUDE"], 1.0)
        assert len(theirs) >= 5 and rate_hz(theirs) >= 7.0  # the other station's stream is its own
        assert interval(stock) == -1

        send_command(stock, 511, 30.0, 0.0)  # the default again
        assert until_ack(stock, 511)[0].result == c.MAV_RESULT_ACCEPTED
        got = collect(stock, types, 1.5)
        attitudes = [m for m in got if m.get_type() == "ATTITUDE"]
        assert len(attitudes) >= 8 and rate_hz(attitudes) >= 7.0
        assert interval(stock) == 100_000

        send_command(stock, 511, 0.0, 2_000_000.0)  # HEARTBEAT: the link's liveness, not ours to slow
        ack, before = until_ack(stock, 511, ["STATUSTEXT"])
        assert ack.result == c.MAV_RESULT_DENIED and any("HEARTBEAT" in m.text for m in before)


def test_mavproxy_names_the_mode_raises_no_alarm_and_sets_the_speed(stock_flight: dict[str, Any]) -> None:
    from pymavlink import mavutil

    out: LineReader = stock_flight["mavproxy_out"]
    seen_s = out.wait_for("online system 1", 30.0)
    out.wait_for("DO_CHANGE_SPEED: ACCEPTED", 30.0)
    time.sleep(max(0.0, seen_s + MAVPROXY_CONNECTED_S - time.monotonic()))  # connected for 20 s, as a user is
    assert stock_flight["up"].poll() is None, "the flight ended before MAVProxy's 20 s"
    stop_group(stock_flight["mavproxy"])
    text = out.text()
    print(text)
    wrong = set(mavutil.mode_mapping_apm.values()) - {"GUIDED"}
    modes = {line.split("Mode ", 1)[1].strip() for line in text.splitlines() if "Mode " in line}
    prompts = {line.split(">", 1)[0] for line in text.splitlines() if line.split(">", 1)[0] in wrong | {"GUIDED"}}
    assert modes == {"GUIDED"} and prompts <= {"GUIDED"}, text
    assert "fence breach" not in text, text
    unsupported = Counter(line for line in text.splitlines() if "unsupported" in line)
    assert all(n == 1 for n in unsupported.values()), unsupported
    assert "ARMED" in text and "DISARMED" not in text

    up: subprocess.Popen[str] = stock_flight["up"]
    assert up.wait(60) == 0, stock_flight["up_err"].text()
    (run_dir,) = (stock_flight["tmp"] / "runs").iterdir()
    summary = json.loads((run_dir / "summary.json").read_text())
    rows = read_csv(run_dir / "flight_log.csv")
    commanded = [float(r["commanded_velocity_ftps"]) for r in rows]
    target_ftps = round(SETSPEED_MPS * FT_PER_M, 2)
    assert commanded[0] == 8500.0 and commanded[-1] == pytest.approx(target_ftps, abs=1e-6)
    assert float(rows[-1]["reference_velocity_ftps"]) > 8500.0  # the prefilter follows MAVProxy's speed
    assert summary["commands_accepted"] >= 3  # two of the scenario, MAVProxy's setspeed


# ------------------------------------------------------------------ the vehicle's clock in lockstep

PACED_FLIGHT_S = 150.0
"""Lockstep at 10x: 15 s of wall time, for the clients of two tests (3 s and 2.5 s of it)."""


@pytest.fixture(scope="module")
def paced_flight(tmp_path_factory: pytest.TempPathFactory, service_artifact: Path,
                 fc_impl: str) -> Iterator[dict[str, Any]]:
    """``hsv up --lockstep --speed-factor 10`` with each controller, flying (its "flying" line seen)."""
    tmp = tmp_path_factory.mktemp("paced_gcs")
    scenario = tmp / "level.toml"
    scenario.write_text(SCENARIO.format(duration=PACED_FLIGHT_S))
    gs_port = free_port()
    argv = [*HSV, "up", "--lockstep", "--speed-factor", "10", "--scenario", str(scenario), "--artifact",
            str(service_artifact), "--viewer", "none", "--runs-dir", str(tmp / "runs"), "--plant-port",
            str(free_port()), "--gs-port", str(gs_port), "--zenoh-port", str(free_port()), "--fc-impl", fc_impl]
    up = subprocess.Popen(argv, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, stdin=subprocess.DEVNULL, text=True,
                          start_new_session=True)
    try:
        up_err = LineReader(up.stderr)
        up_err.wait_for("flying", 90.0)
        yield {"up": up, "up_err": up_err, "gs_port": gs_port}
    finally:
        stop_group(up, signal.SIGINT)


def test_lockstep_fixes_move_at_the_groundspeed_by_the_vehicles_clock(paced_flight: dict[str, Any]) -> None:
    """At 10x the fixes cover ten times the ground per wall second; by ``time_boot_ms`` they move at VFR_HUD's
    groundspeed (by the wall clock they would seem ten times faster)."""
    # 3 s of the 10 Hz stream, 30 s of flight
    fixes, huds, _ = listen_for_fixes(paced_flight["gs_port"], 30, ("VFR_HUD", "ALTITUDE", "ATTITUDE"))
    assert len(fixes) >= 30
    first, last = fixes[0], fixes[-1]
    dt_s = (last.time_boot_ms - first.time_boot_ms) / 1000.0
    assert dt_s > 5.0  # 3 s listened at up to 10x (slower when the machine is busy)
    ground = [h.groundspeed for h in huds if h.get_type() == "VFR_HUD"]
    ground_mps = float(np.median(ground))
    assert 8400.0 * M_PER_FT < ground_mps < 8650.0 * M_PER_FT
    distance_m = haversine_m(first.lat * 1e-7, first.lon * 1e-7, last.lat * 1e-7, last.lon * 1e-7)
    assert distance_m / dt_s == pytest.approx(ground_mps, rel=0.03)
    # every stamp is a control step's simulated time (10 ms steps), and the other messages carry the same clock
    assert all(f.time_boot_ms % 10 == 0 for f in fixes)
    altitude_us = [m.time_usec for m in huds if m.get_type() == "ALTITUDE"]
    attitude_ms = [m.time_boot_ms for m in huds if m.get_type() == "ATTITUDE"]
    assert altitude_us and attitude_ms
    assert first.time_boot_ms <= altitude_us[-1] / 1000 <= last.time_boot_ms + 1000
    assert first.time_boot_ms <= attitude_ms[-1] <= last.time_boot_ms + 1000


def test_every_station_sees_each_components_frames_numbered_one_by_one(paced_flight: dict[str, Any]) -> None:
    """A common-dialect client counts no loss (pymavlink's ``mav_loss``) while a second station is answered
    messages of its own (REQUEST_MESSAGE HOME_POSITION); a client of the project's dialect sees the autopilot's
    and the HSV component's sequence numbers each advance by one (with the C controller the relay is a third
    station, sent HSV_TELEMETRY every step that the others are not)."""
    import socket

    from pymavlink import mavutil

    from interfaces.mavlink import COMPONENT_ID_AUTOPILOT, COMPONENT_ID_HSV, load_dialect

    d = load_dialect()
    port = paced_flight["gs_port"]
    stock = mavutil.mavlink_connection(f"tcp:127.0.0.1:{port}", dialect="common", source_system=253)
    asker = socket.create_connection(("127.0.0.1", port), timeout=10)
    ours = socket.create_connection(("127.0.0.1", port), timeout=10)
    ask_mav = d.MAVLink(None, srcSystem=252, srcComponent=190)
    parser = d.MAVLink(None)
    parser.robust_parsing = True
    seqs: dict[tuple[int, int], list[int]] = {}
    known = 0
    try:
        ours.setblocking(False)
        deadline = time.monotonic() + 2.5
        next_ask = 0.0
        while time.monotonic() < deadline:
            if time.monotonic() >= next_ask:
                next_ask = time.monotonic() + 0.2
                asker.sendall(ask_mav.command_long_encode(1, 1, 512, 0, 242, 0, 0, 0, 0, 0, 0).pack(ask_mav))
                ask_mav.seq = (ask_mav.seq + 1) % 256
            if stock.recv_match(blocking=True, timeout=0.05) is not None:
                known += 1
            with contextlib.suppress(BlockingIOError):
                for m in parser.parse_buffer(ours.recv(65536)) or []:
                    if m.get_type() != "BAD_DATA":
                        seqs.setdefault((m.get_srcSystem(), m.get_srcComponent()), []).append(m.get_seq())
    finally:
        stock.close()
        asker.close()
        ours.close()
    assert known > 30 and stock.mav_count > 30
    assert stock.mav_loss == 0, (stock.mav_loss, stock.mav_count)
    assert set(seqs) == {(1, COMPONENT_ID_AUTOPILOT), (1, COMPONENT_ID_HSV)}
    for component, numbers in seqs.items():
        assert len(numbers) > 10, component
        assert all((b - a) % 256 == 1 for a, b in itertools.pairwise(numbers)), (component, numbers)


NAN_SPEED_MPS = 2610.0
"""DO_CHANGE_SPEED of the common-dialect client in the paced flight: 8562.99 ft/s after the 0.01 ft/s rounding."""


def test_nan_is_refused_only_in_the_parameters_a_command_uses(paced_flight: dict[str, Any]) -> None:
    """A common-dialect client's DO_CHANGE_SPEED with NaN in param3 and param4 (unused) is ACCEPTED and flown (the
    commanded velocity becomes it and the vehicle speeds up); with NaN in param2 (the speed) DENIED, with the
    reason first and nothing changed. Then every command of the table: NaN in each parameter it uses is DENIED
    (naming it), NaN in all the others is not (each answered as with numbers there)."""
    from pymavlink.dialects.v20 import common as c

    from flight_controller.gcs_commands import COMMAND_PARAMS
    from ground_station.client import GroundStationLink

    port = paced_flight["gs_port"]
    target_ftps = round(NAN_SPEED_MPS * FT_PER_M, 2)
    ours = GroundStationLink(port=port, connect_timeout_s=30.0)  # the project's dialect: HSV_CONTROLLER_STATUS
    try:
        with common_client(port, 248) as stock:
            stock.mav.command_long_send(1, 1, 178, 0, 0.0, NAN_SPEED_MPS, math.nan, math.nan, 0.0, 0.0, 0.0)
            ack, _ = until_ack(stock, 178)
            assert ack.result == c.MAV_RESULT_ACCEPTED
            status = ours.wait_for("HSV_CONTROLLER_STATUS", timeout_s=20.0,
                                   where=lambda m: abs(m.commanded_velocity_ftps - target_ftps) < 0.01)
            assert status is not None, "the commanded velocity never became the speed asked for"
            # flown: the prefilter's reference and the vehicle (its scheduling velocity) both 30 of the 63 ft/s up
            # (one status where both hold: the vehicle may pass 8530 ft/s a step before the reference shown does)
            speeding = ours.wait_for("HSV_CONTROLLER_STATUS", timeout_s=20.0,
                                     where=lambda m: min(m.sched_velocity_ftps, m.reference_velocity_ftps) > 8530.0)
            assert speeding is not None, "the vehicle never flew the speed asked for"

            stock.mav.command_long_send(1, 1, 178, 0, 0.0, math.nan, -1.0, 0.0, 0.0, 0.0, 0.0)
            ack, before = until_ack(stock, 178, ["STATUSTEXT"])
            assert ack.result == c.MAV_RESULT_DENIED
            assert [m.text for m in before] == ["reference refused: param2 is not finite"]
            status = ours.wait_for("HSV_CONTROLLER_STATUS", timeout_s=20.0)
            assert status is not None and abs(status.commanded_velocity_ftps - target_ftps) < 0.01

            # every command of the table: the same numbers (no change to the flight) with NaN here or there
            altitude_m = 86000.0 * M_PER_FT
            numbers = {178: (0.0, NAN_SPEED_MPS), 186: (altitude_m,), 43000: (0.0, NAN_SPEED_MPS),
                       43001: (0.0, 0.0, 0.0, 0.0, 0.0, 0.0, altitude_m), 410: (), 510: (30.0,), 511: (30.0, 0.0),
                       512: (242.0,), 520: (1.0,)}
            assert set(numbers) == set(COMMAND_PARAMS)
            for cmd, used in COMMAND_PARAMS.items():
                base = [*numbers[cmd], *([0.0] * (7 - len(numbers[cmd])))]
                for i in used:
                    p = list(base)
                    p[i - 1] = math.nan
                    stock.mav.command_long_send(1, 1, cmd, 0, *p)
                    ack, before = until_ack(stock, cmd, ["STATUSTEXT"])
                    assert ack.result == c.MAV_RESULT_DENIED, (cmd, i)
                    assert any(f"param{i} is not finite" in m.text for m in before), (cmd, i, before)
                p = [v if i + 1 in used else math.nan for i, v in enumerate(base)]
                stock.mav.command_long_send(1, 1, cmd, 0, *p)
                ack, before = until_ack(stock, cmd, ["STATUSTEXT"])
                assert ack.result == c.MAV_RESULT_ACCEPTED, (cmd, ack, [m.text for m in before])
                assert not any("not finite" in m.text for m in before), cmd
    finally:
        ours.close()
