"""The message contract and the process adapters without the full service.

Dialect generation and exact double round trips, stock-dialect compatibility, the telemetry record,
zenoh configuration, the controller's command boundary (units, rounding, DENIED leaves the reference
unchanged, parameters), the plant's real-time deadline accounting, the ground station's resend with
confirmation + 1, run directories and the health check.
"""

from __future__ import annotations

import socket
import struct
import threading
from pathlib import Path
from types import SimpleNamespace
from typing import Any

import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from interfaces import mavlink as mav_mod
from interfaces.envelope import Envelope
from interfaces.mavlink import MavlinkStream, load_dialect
from interfaces.state import M_PER_FT, STATE_NAMES
from interfaces.topics import (
    TELEMETRY_FIELDS,
    TELEMETRY_STRUCT,
    TelemetrySample,
    unpack_batch,
    zenoh_config_entries,
)

finite = st.floats(allow_nan=False, allow_infinity=False, width=64)


def test_dialect_is_generated_into_the_cache(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.setenv("HSV_MAVLINK_CACHE", str(tmp_path))
    monkeypatch.setattr(mav_mod, "_loaded", {})
    d = load_dialect()
    assert list(tmp_path.glob("*/hsv_dialect.py"))
    assert d.MAVLINK_MSG_ID_HSV_VEHICLE_STATE == 52000
    assert d.MAVLINK_MSG_ID_HSV_ACTUATOR_COMMAND == 52001
    assert d.MAVLINK_MSG_ID_HSV_CONTROLLER_STATUS == 52002
    assert d.MAVLINK_MSG_ID_VFR_HUD == 74  # common.xml is included
    state = d.MAVLink_hsv_vehicle_state_message
    # the state fields are the contract's state names, in order, carried as doubles
    assert [f for f in state.fieldnames if f in STATE_NAMES] == list(STATE_NAMES)
    types = dict(zip(state.fieldnames, state.fieldtypes, strict=True))
    assert all(types[n] == "double" for n in STATE_NAMES) and types["t_s"] == "double"


@settings(max_examples=60, deadline=None)
@given(st.lists(finite, min_size=10, max_size=10), st.integers(0, 2**32 - 1))
def test_state_and_command_round_trip_exactly(values: list[float], step: int) -> None:
    d = load_dialect()
    tx, rx = d.MAVLink(None, 1, 200), d.MAVLink(None)
    t_s, *x = values
    buf = tx.hsv_vehicle_state_encode(123, step, 7, t_s, *x, 0, 1).pack(tx)
    (msg,) = rx.parse_buffer(buf)
    assert [getattr(msg, n) for n in STATE_NAMES] == x and msg.t_s == t_s and msg.step == step
    buf = tx.hsv_actuator_command_encode(123, step, x[0], x[1], 1.0, 2, 3).pack(tx)
    (cmd,) = rx.parse_buffer(buf)
    assert (cmd.phi, cmd.delta_e_rad, cmd.step) == (x[0], x[1], step)


def test_stock_common_parser_reads_standard_messages_around_private_ones() -> None:
    from pymavlink.dialects.v20 import common

    d = load_dialect()
    tx = d.MAVLink(None, 1, 1)
    status = tx.hsv_controller_status_encode(0, 1, 9000.0, 87500.0, 1.0, 2.0, [0.1] * 6, 3.0, 1, 2, 3, 4, 0.3, 0.1,
                                             0, 0, 1, 0, 1, 1, 0, 1).pack(tx)
    hud = tx.vfr_hud_encode(9000.0 * M_PER_FT, 0.0, 0, 30, 87500.0 * M_PER_FT, 0.0).pack(tx)
    rx = common.MAVLink(None)
    rx.robust_parsing = True
    msgs = rx.parse_buffer(status + hud) or []
    kinds = [m.get_type() for m in msgs]
    assert kinds[-1] == "VFR_HUD" and "HSV_CONTROLLER_STATUS" not in kinds
    assert msgs[-1].airspeed == pytest.approx(2743.2, abs=1e-3)


@settings(max_examples=40, deadline=None)
@given(st.lists(finite, min_size=18, max_size=18))
def test_telemetry_sample_round_trip(values: list[float]) -> None:
    f64 = values[:16]
    f32 = [struct.unpack("<f", struct.pack("<f", min(max(v, -3e38), 3e38)))[0] for v in values[16:]]
    sample = TelemetrySample(1.5, 7, *f64[:9], f64[9], f64[10], *f64[11:16], f32[0], f32[1],
                             0.1, 0.2, 0.3, 0.4, 0.0, 0.0, 12.5, 2, 3, 1, 5, 4, 9)
    payload = sample.pack()
    assert len(payload) == TELEMETRY_STRUCT.size
    back = TelemetrySample.unpack(payload)
    assert back.altitude_ft == sample.altitude_ft and back.lyapunov == sample.lyapunov
    assert (back.mode, back.flags, back.switches, back.deadline_misses) == (2, 5, 4, 9)
    assert back.w0 == pytest.approx(0.1, rel=1e-7)
    with pytest.raises(ValueError, match="bytes"):
        TelemetrySample.unpack(payload[:-1])
    assert set(STATE_NAMES) <= set(TELEMETRY_FIELDS)
    batch = unpack_batch(payload + sample._replace(step=8).pack() + sample._replace(step=9).pack())
    assert [b.step for b in batch] == [7, 8, 9] and batch[0] == back
    with pytest.raises(ValueError, match="multiple"):
        unpack_batch(payload + b"x")


def test_zenoh_config_turns_multicast_off_and_checks_the_mode() -> None:
    cfg = zenoh_config_entries(mode="client", connect=("tcp/127.0.0.1:7447",))
    assert cfg["scouting/multicast/enabled"] == "false"
    assert cfg["connect/endpoints"] == '["tcp/127.0.0.1:7447"]' and cfg["mode"] == '"client"'
    with pytest.raises(ValueError, match="zenoh mode"):
        zenoh_config_entries(mode="mesh")


# ------------------------------------------------------------------ the controller's command boundary


class FakeController:
    """Records references; refuses none itself (the process checks the envelope first)."""

    def __init__(self) -> None:
        self.prefilter = SimpleNamespace(target=(86000.0, 8500.0),
                                         velocity=SimpleNamespace(rate_up=10.0, rate_down=3.0),
                                         altitude=SimpleNamespace(rate_up=40.0, rate_down=40.0))
        self.calls: list[tuple[float, float, bool]] = []

    def set_reference(self, altitude_ft: float, velocity_ftps: float, *, rate_limited: bool = False) -> str | None:
        self.calls.append((altitude_ft, velocity_ftps, rate_limited))
        self.prefilter.target = (altitude_ft, velocity_ftps)
        return None

    def reset(self, t_s: float, x: list[float]) -> None:
        pass

    def step(self, t_s: float, x: list[float]) -> Any:
        raise AssertionError("not flown here")


@pytest.fixture()
def fc_and_station() -> Any:
    from flight_controller.fc_config import FlightControllerConfig
    from flight_controller.gs_server import GroundStationConnection
    from flight_controller.process import FlightControllerProcess

    ctrl = FakeController()
    proc = FlightControllerProcess(FlightControllerConfig(zenoh_mode="", envelope=Envelope()), ctrl,
                                   emit=lambda e: None)
    proc.linked = True
    ours, theirs = socket.socketpair()
    station = GroundStationConnection(MavlinkStream(ours, proc.dialect, source_system=1, source_component=1), 0.0)
    reader = MavlinkStream(theirs, proc.dialect, source_system=255, source_component=190)
    proc.gs.stations[ours.fileno()] = station  # broadcasts (STATUSTEXT, PARAM_VALUE) reach it
    yield proc, ctrl, station, reader
    ours.close()
    theirs.close()


def command(cmd: int, *params: float) -> Any:
    p = [*params, *([0.0] * (7 - len(params)))]
    f32 = [struct.unpack("<f", struct.pack("<f", v))[0] for v in p]  # COMMAND_LONG params are float32
    return SimpleNamespace(target_system=1, command=cmd, confirmation=0, get_srcSystem=lambda: 255,
                           get_srcComponent=lambda: 190, **{f"param{i + 1}": v for i, v in enumerate(f32)})


def test_speed_and_altitude_commands_convert_units_and_round(fc_and_station: Any) -> None:
    proc, ctrl, station, reader = fc_and_station
    proc.gs.on_command(station, command(178, 0, 9100.0 * M_PER_FT, -1))
    proc.gs.on_command(station, command(186, 88000.0 * M_PER_FT, 0))
    proc.gs.on_command(station, command(43000, 0, 9200.0 * M_PER_FT, 0))
    proc.gs.on_command(station, command(43001, 0, 0, 0, 0, 0, 0, 88500.0 * M_PER_FT))
    # float32 metres would give 9100.0008 ft/s; the boundary rounds to 0.01 ft(/s)
    assert ctrl.calls == [(86000.0, 9100.0, False), (88000.0, 9100.0, False), (88000.0, 9200.0, True),
                          (88500.0, 9200.0, True)]
    acks = [reader.recv_match("COMMAND_ACK", timeout_s=2.0) for _ in range(4)]
    assert [a.result for a in acks] == [0, 0, 0, 0] and [a.command for a in acks] == [178, 186, 43000, 43001]
    assert proc.summary.commands_accepted == 4


def test_out_of_envelope_is_denied_with_reason_and_changes_nothing(fc_and_station: Any) -> None:
    proc, ctrl, station, reader = fc_and_station
    proc.gs.on_command(station, command(178, 0, 12000.0 * M_PER_FT, -1))
    proc.gs.on_command(station, command(186, 70000.0 * M_PER_FT, 0))
    assert ctrl.calls == [] and ctrl.prefilter.target == (86000.0, 8500.0)
    texts, acks = [], []
    while len(acks) < 2:
        m = reader.recv_match(None, timeout_s=2.0)
        assert m is not None
        if m.get_type() == "STATUSTEXT":
            texts.append(m.text)
        elif m.get_type() == "COMMAND_ACK":
            acks.append(m)
            assert texts, "the reason precedes the ACK"
    assert [a.result for a in acks] == [proc.dialect.MAV_RESULT_DENIED] * 2
    assert "outside the envelope" in "".join(texts)
    assert proc.summary.commands_refused == 2


def test_unsupported_command_and_parameters(fc_and_station: Any) -> None:
    proc, ctrl, station, reader = fc_and_station
    proc.gs.on_command(station, command(400, 1))  # arm/disarm: not ours
    assert reader.recv_match("COMMAND_ACK", timeout_s=2.0).result == proc.dialect.MAV_RESULT_UNSUPPORTED
    proc.gs.on_param_set(station, SimpleNamespace(param_id=b"HSV_RATE_V_DN", param_value=8.0))
    assert ctrl.prefilter.velocity.rate_down == 8.0 and ctrl.prefilter.velocity.rate_up == 10.0
    pv = reader.recv_match("PARAM_VALUE", timeout_s=2.0)
    assert pv.param_id == "HSV_RATE_V_DN" and pv.param_value == 8.0
    proc.gs.on_param_set(station, SimpleNamespace(param_id=b"HSV_RATE_V_DN", param_value=1e6))
    assert ctrl.prefilter.velocity.rate_down == 8.0  # out of range: refused, current value echoed
    assert reader.recv_match("PARAM_VALUE", timeout_s=2.0).param_value == 8.0
    assert {"HSV_PLANT_TMO", "HSV_GCS_TMO", "HSV_RATE_V_UP", "HSV_RATE_H_DN"} <= set(proc.gs.params)


# ------------------------------------------------------------------ plant: real-time deadlines


class RecordingStepper:
    """Integrates nothing: records the command held over each control period."""

    def __init__(self) -> None:
        self.x = [86000.0, 8500.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0]
        self.step_index = 0
        self.t_s = 0.0
        self.saturated = (False, False)
        self.gust = (0.0, 0.0, 0.0)
        self.gust_acting = (0.0, 0.0)
        self.held: list[tuple[float, float]] = []

    def disturbance_at(self, t_s: float) -> tuple[float, float]:
        return (0.0, 0.0)

    def advance(self, phi: float, delta_e_rad: float, n_steps: int) -> list[float]:
        self.held.append((phi, delta_e_rad))
        self.step_index += n_steps
        return self.x


def test_realtime_plant_counts_missed_and_late_commands_and_holds_the_latest() -> None:
    from plant_sim.plant_io import PlantConfig
    from plant_sim.process import run_plant

    period = 0.05
    cfg = PlantConfig(port=0, dt_s=0.025, control_period_s=period, duration_s=10 * period, lockstep=False,
                      deadline_fraction=0.5, initial_command=(0.5, 0.0), accept_timeout_s=10.0)
    stepper = RecordingStepper()
    ready = threading.Event()
    port: list[int] = []
    result: dict[str, Any] = {}

    def plant() -> None:
        result["summary"] = run_plant(cfg, stepper, on_ready=lambda p: (port.append(p), ready.set()))

    th = threading.Thread(target=plant)
    th.start()
    assert ready.wait(10)
    d = load_dialect()
    link = MavlinkStream(socket.create_connection(("127.0.0.1", port[0])), d, source_system=1, source_component=1)
    link.send(link.mav.heartbeat_encode(1, 8, 0, 0, 0))
    pending: list[Any] = []
    while True:
        msg = link.recv_match("HSV_VEHICLE_STATE", timeout_s=10.0)
        assert msg is not None
        if msg.flags & 8:  # initial state: no answer
            continue
        if msg.flags & 2:  # final state
            break
        k = msg.step
        if k == 3:
            continue  # never answered: a miss, the command of step 2 stays held
        if k == 6:
            pending.append(msg)  # answered after its deadline: a miss, then a late command
            continue
        for late in pending:
            link.send(link.mav.hsv_actuator_command_encode(late.time_usec, late.step, 0.6, 0.06, 0.0, 1, 0))
        pending.clear()
        link.send(link.mav.hsv_actuator_command_encode(msg.time_usec, k, 0.1 * k, 0.01 * k, 0.0, 1, 0))
    th.join(10)
    link.close()
    s = result["summary"]
    assert s.deadline_misses == 2 and s.late_commands == 1 and s.steps == 10
    assert s.states_sent == 12 and s.commands_received == 9
    held = stepper.held
    assert held[2] == pytest.approx((0.2, 0.02)) and held[3] == held[2]  # step 3: missing -> latest held
    assert held[6] == held[5]  # step 6: late -> the previous command is held over its period
    assert held[7] == pytest.approx((0.7, 0.07))  # the late command of 6 was superseded by 7, on time
    assert s.plant_steps == 20  # 10 periods of 2 plant steps


def test_realtime_plant_reports_a_controller_reset_between_steps_and_does_not_crash() -> None:
    from plant_sim.plant_io import PlantConfig
    from plant_sim.process import PlantLinkError, run_plant

    period = 0.05
    cfg = PlantConfig(port=0, dt_s=0.025, control_period_s=period, duration_s=20 * period, lockstep=False,
                      initial_command=(0.5, 0.0), accept_timeout_s=10.0)
    ready = threading.Event()
    port: list[int] = []
    events: list[dict[str, Any]] = []
    result: dict[str, Any] = {}

    def plant() -> None:
        try:
            run_plant(cfg, RecordingStepper(), on_ready=lambda p: (port.append(p), ready.set()),
                      on_event=events.append)
        except Exception as exc:  # the test inspects what escaped
            result["error"] = exc

    th = threading.Thread(target=plant)
    th.start()
    assert ready.wait(10)
    d = load_dialect()
    sock = socket.create_connection(("127.0.0.1", port[0]))
    link = MavlinkStream(sock, d, source_system=1, source_component=1)
    link.send(link.mav.heartbeat_encode(1, 8, 0, 0, 0))
    while True:
        msg = link.recv_match("HSV_VEHICLE_STATE", timeout_s=10.0)
        assert msg is not None
        if msg.flags & 8:
            continue
        link.send(link.mav.hsv_actuator_command_encode(msg.time_usec, msg.step, 0.5, 0.0, 0.0, 1, 0))
        if msg.step == 2:
            break
    # the controller dies right after answering: its socket resets, and the plant's next act is a send
    sock.setsockopt(socket.SOL_SOCKET, socket.SO_LINGER, struct.pack("ii", 1, 0))
    sock.close()
    th.join(10)
    assert not th.is_alive()
    assert isinstance(result.get("error"), PlantLinkError), result
    assert "disconnected" in str(result["error"])
    assert [e["kind"] for e in events if e.get("event") == "failsafe"] == ["controller_disconnected"]


def test_controller_marks_a_plant_link_reset_under_a_send_closed_and_does_not_raise(fc_and_station: Any) -> None:
    proc = fc_and_station[0]
    ours, theirs = socket.socketpair()
    from interfaces.frames import FrameIntake

    proc.plant.attach(MavlinkStream(ours, proc.dialect, source_system=1, source_component=1))
    assert isinstance(proc.plant.intake, FrameIntake)
    assert proc.plant.send(proc.gs.heartbeat())
    theirs.close()  # the plant died after sending its state
    assert not proc.plant.send(proc.gs.heartbeat())  # EPIPE: no exception into the loop
    assert proc.plant.closed
    proc._dispatch("plant", ours)  # the loop's next look at the link ends the flight
    assert proc.done and proc.summary.end_reason == "plant disconnected"
    ours.close()


# ------------------------------------------------------------------ ground station: resend


def test_set_ref_resends_with_confirmation_incremented() -> None:
    from ground_station.client import GroundStationLink

    d = load_dialect()
    srv = socket.create_server(("127.0.0.1", 0))
    confirmations: list[int] = []

    def vehicle() -> None:
        conn, _ = srv.accept()
        link = MavlinkStream(conn, d, source_system=1, source_component=1)
        link.send(link.mav.heartbeat_encode(1, 8, 0, 0, 0))
        while True:
            msg = link.recv_match("COMMAND_LONG", timeout_s=5.0)
            if msg is None:
                break
            confirmations.append(msg.confirmation)
            if msg.confirmation >= 1:  # the first attempt is "lost"
                link.send(link.mav.command_ack_encode(msg.command, 0, 0, 0, 255, 190))
                break
        link.close()

    th = threading.Thread(target=vehicle)
    th.start()
    gs = GroundStationLink("127.0.0.1", srv.getsockname()[1], connect_timeout_s=5.0)
    (res,) = gs.set_reference(velocity_ftps=9000.0, ack_timeout_s=0.3, retries=3)
    gs.close()
    th.join(10)
    srv.close()
    assert confirmations == [0, 1] and res.accepted and res.attempts == 2


# ------------------------------------------------------------------ run directories, health check


def test_run_directories_are_never_reused(tmp_path: Path) -> None:
    from hsv.orchestrator import new_run_dir

    dirs = {new_run_dir(tmp_path) for _ in range(3)}
    assert len(dirs) == 3 and all(d.is_dir() for d in dirs)


def test_healthcheck_sees_listening_ports_without_connecting() -> None:
    from hsv.healthcheck import listening

    srv = socket.create_server(("127.0.0.1", 0))
    port = srv.getsockname()[1]
    assert listening(port)
    srv.close()
    assert not listening(port)


def test_hsv_fc_never_loads_cvxpy_or_the_design_chain(tmp_path: Path) -> None:
    import subprocess
    import sys

    code = (
        "import sys\n"
        "from hsv.cli import main\n"
        f"rc = main(['fc', '--artifact', {str(tmp_path / 'missing.json')!r}])\n"
        "heavy = sorted(m for m in sys.modules if m == 'cvxpy' or m.startswith('cvxpy.')\n"
        "               or (m.startswith('design.') and not m.startswith('design.cli')))\n"
        "print(rc, heavy)\n"
    )
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=60)
    assert out.stdout.strip() == "2 []", out.stdout + out.stderr
    assert "missing.json" in out.stderr  # the refusal names the file


def test_state_flag_constants_match_the_generated_dialect() -> None:
    """The flags the processes use are the dialect's HSV_STATE_FLAGS enum (one contract)."""
    from interfaces import mavlink as contract

    dialect = contract.load_dialect()
    names = ["LOCKSTEP", "FINAL", "INPUT_SATURATED", "INITIAL", "RESUME"]
    for name in names:
        assert getattr(contract, f"STATE_FLAG_{name}") == getattr(dialect, f"HSV_STATE_FLAG_{name}"), name
    values = [getattr(contract, f"STATE_FLAG_{n}") for n in names]
    assert len(set(values)) == len(values)
