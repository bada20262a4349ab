"""Integration: the three processes for real on loopback (ports chosen free, zenoh multicast off).

* ``hsv up --lockstep`` flies a short scenario: summary keys, exact message counts, every control
  step in the flight log, the flight equal to :func:`hsv.sim.simulate` bit for bit (and unchanged
  by the speed factor), and a recording that passes ``rerun rrd verify`` with one row per step.
* ``hsv plant`` / ``hsv fc`` / ``hsv gs bridge`` / ``hsv router`` started one by one in real time:
  ``hsv gs set-ref`` mid-flight is ACCEPTED, an out-of-envelope reference is DENIED with its reason
  and changes nothing, and a plain pymavlink client that knows only the common dialect reads
  VFR_HUD with the vehicle's speed and altitude.
"""

from __future__ import annotations

import contextlib
import csv
import json
import os
import signal
import subprocess
import sys
import time
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import numpy as np
import pytest

from hsv.orchestrator import free_port
from interfaces.state import FT_PER_M, STATE_NAMES

HSV = [sys.executable, "-m", "hsv"]
RERUN = str(Path(sys.executable).with_name("rerun"))

SHORT_SCENARIO = """
name = "service-test"
description = "two reference steps inside the low-velocity partition (service tests)"
duration_s = {duration}
disturbance = "paper"
[initial]
velocity_ftps = 8500.0
altitude_ft = 86000.0
[[reference]]
t_s = 0.0
velocity_ftps = 8520.0
altitude_ft = 86000.0
[[reference]]
t_s = 2.0
velocity_ftps = 8540.0
altitude_ft = 86040.0
[[reference]]
t_s = 4.005
velocity_ftps = 8540.0
altitude_ft = 86080.0
"""




@pytest.fixture(scope="session")
def service_artifact(request: pytest.FixtureRequest) -> Path:
    """The PDT gains artifact (session fixture ``gains_artifacts``; ``HSV_TEST_ARTIFACT`` overrides)."""
    override = os.environ.get("HSV_TEST_ARTIFACT")
    if override:
        return Path(override)
    return Path(request.getfixturevalue("gains_artifacts")["pdt"])


def write_scenario(path: Path, duration_s: float) -> Path:
    path.write_text(SHORT_SCENARIO.format(duration=duration_s))
    return path


def hsv_up(tmp: Path, scenario: Path, artifact: Path, *extra: str) -> dict[str, Any]:
    argv = [*HSV, "up", "--lockstep", "--scenario", str(scenario), "--artifact", str(artifact), "--viewer", "none",
            "--runs-dir", str(tmp / "runs"), "--plant-port", str(free_port()), "--gs-port", str(free_port()),
            "--zenoh-port", str(free_port()), "--json", *extra]
    proc = subprocess.run(argv, capture_output=True, text=True, timeout=120)
    assert proc.returncode == 0, proc.stderr[-3000:]
    return dict(json.loads(proc.stdout))


def read_csv(path: Path) -> list[dict[str, str]]:
    with path.open() as fh:
        return list(csv.DictReader(fh))


@pytest.fixture(scope="module")
def lockstep_run(tmp_path_factory: pytest.TempPathFactory, service_artifact: Path) -> dict[str, Any]:
    tmp = tmp_path_factory.mktemp("lockstep")
    scenario = write_scenario(tmp / "short.toml", 6.0)
    summary = hsv_up(tmp, scenario, service_artifact)
    summary["_scenario"] = scenario
    summary["_tmp"] = tmp
    return summary


def test_summary_keys_and_exact_message_counts(lockstep_run: dict[str, Any]) -> None:
    s = lockstep_run
    for key in ("steps", "duration_s", "realtime_factor", "deadline_misses", "latency_ms", "switches", "admissible",
                "commands_accepted", "commands_refused", "tracking", "run_dir"):
        assert key in s, key
    assert set(s["latency_ms"]) >= {"p50", "p99", "max"}
    steps = round(6.0 / 0.01)
    assert s["steps"] == steps and s["duration_s"] == pytest.approx(6.0)
    m = s["messages"]
    # initial + one per step + final state; one command per step; one telemetry sample and rrd row per step
    assert m["plant_states_sent"] == m["fc_states_received"] == steps + 2
    assert m["plant_commands_received"] == m["fc_commands_sent"] == steps
    assert m["fc_telemetry_published"] == m["rrd_rows"] == steps
    assert s["deadline_misses"] == 0 and s["late_commands"] == 0
    # three reference steps, each a DO_CHANGE_SPEED and a DO_CHANGE_ALTITUDE
    assert s["commands_accepted"] == 6 and s["commands_refused"] == 0
    assert s["ok"] is True and s["admissible"] is True
    run_dir = Path(s["run_dir"])
    assert json.loads((run_dir / "summary.json").read_text())["steps"] == steps


def test_flight_log_has_every_control_step(lockstep_run: dict[str, Any]) -> None:
    from hsv.sim import CSV_COLUMNS

    rows = read_csv(Path(lockstep_run["run_dir"]) / "flight_log.csv")
    assert tuple(rows[0].keys()) == CSV_COLUMNS
    assert [int(r["step"]) for r in rows] == list(range(lockstep_run["steps"]))
    t = np.array([float(r["t_s"]) for r in rows])
    np.testing.assert_allclose(np.diff(t), 0.01, rtol=1e-9)


def test_lockstep_equals_offline_simulation(lockstep_run: dict[str, Any], service_artifact: Path) -> None:
    from hsv.scenario import load_scenario
    from hsv.sim import simulate
    from interfaces.artifact import load_artifact

    offline = simulate(scenario=load_scenario(lockstep_run["_scenario"]), artifact=load_artifact(service_artifact))
    rows = read_csv(Path(lockstep_run["run_dir"]) / "flight_log.csv")
    x = np.array([[float(r[n]) for n in STATE_NAMES] for r in rows])
    assert x.shape == offline.x.shape
    # same code, same steps, doubles on the wire: equal to the bit (round-off would be allowed)
    np.testing.assert_array_equal(x, offline.x)
    np.testing.assert_array_equal([float(r["phi"]) for r in rows], offline.phi)
    np.testing.assert_array_equal([float(r["delta_e_rad"]) for r in rows], offline.delta_e_rad)
    np.testing.assert_array_equal([int(r["mode"]) for r in rows], offline.mode)
    np.testing.assert_array_equal([float(r["commanded_velocity_ftps"]) for r in rows], offline.commanded_velocity_ftps)
    np.testing.assert_array_equal([float(r["reference_altitude_ft"]) for r in rows], offline.reference_altitude_ft)
    # tracking: the service's figures are the offline loop's, and the loop tracks the prefiltered reference
    h_err = offline.x[:, 0] - offline.reference_altitude_ft
    v_err = offline.x[:, 1] - offline.reference_velocity_ftps
    trk = lockstep_run["tracking"]
    assert trk["altitude_ft"]["rms_error"] == pytest.approx(float(np.sqrt(np.mean(h_err**2))), rel=1e-12)
    assert trk["velocity_ftps"]["rms_error"] == pytest.approx(float(np.sqrt(np.mean(v_err**2))), rel=1e-12)
    assert trk["altitude_ft"]["max_abs_error"] < 20.0
    assert trk["velocity_ftps"]["max_abs_error"] < 5.0


def test_speed_factor_does_not_change_the_flight(lockstep_run: dict[str, Any], service_artifact: Path) -> None:
    paced = hsv_up(lockstep_run["_tmp"], lockstep_run["_scenario"], service_artifact, "--speed-factor", "5")
    assert paced["run_dir"] != lockstep_run["run_dir"]  # a new run directory, the first one kept
    first = (Path(lockstep_run["run_dir"]) / "flight_log.csv").read_text()
    assert (Path(paced["run_dir"]) / "flight_log.csv").read_text() == first
    # the pace holds between the holds (a hold, the references sent, does not count against it)
    assert paced["duration_s"] / (paced["wall_s"] - paced["hold_wall_s"]) == pytest.approx(5.0, rel=0.2)
    assert paced["realtime_factor"] == pytest.approx(paced["duration_s"] / paced["wall_s"])


HOLDS_SCENARIO = """
name = "holds-test"
description = "a reference change every 5 s: a lockstep hold every 5 s"
duration_s = {duration}
disturbance = "none"
[initial]
velocity_ftps = 8500.0
altitude_ft = 86000.0
"""


def test_realtime_factor_covers_the_whole_flight_with_its_holds(tmp_path: Path, service_artifact: Path) -> None:
    """A 40 s lockstep flight at 10x with a hold every 5 s: the plant's wall time and real-time factor against
    this process's monotonic clock of ``hsv up``'s "flying" and "done" lines (a factor over the time since the
    last hold only would come out about eight times too high)."""
    duration_s = 40.0
    refs = "".join(f"[[reference]]\nt_s = {t:.1f}\nvelocity_ftps = {8500.0 + 4 * t:.1f}\naltitude_ft = 86000.0\n"
                   for t in np.arange(0.0, duration_s, 5.0))
    scenario = tmp_path / "holds.toml"
    scenario.write_text(HOLDS_SCENARIO.format(duration=duration_s) + refs)
    argv = [*HSV, "up", "--lockstep", "--speed-factor", "10", "--scenario", str(scenario), "--artifact",
            str(service_artifact), "--viewer", "none", "--runs-dir", str(tmp_path / "runs"), "--plant-port",
            str(free_port()), "--gs-port", str(free_port()), "--zenoh-port", str(free_port())]  # progress on stderr
    proc = subprocess.Popen(argv, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True)
    seen: dict[str, float] = {}
    try:
        assert proc.stderr is not None
        for line in proc.stderr:  # lines as they come, each stamped when read
            for tag in ("flying", "done:"):
                if line.startswith(f"hsv up: {tag}"):
                    seen.setdefault(tag, time.monotonic())
        assert proc.wait(120) == 0
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait()
    (run_dir,) = (tmp_path / "runs").iterdir()
    s = json.loads((run_dir / "summary.json").read_text())
    between_s = seen["done:"] - seen["flying"]
    assert s["commands_accepted"] == 16  # eight reference changes, seven of them at holds
    assert 0.0 < s["hold_wall_s"] < s["wall_s"]
    assert s["realtime_factor"] == pytest.approx(duration_s / s["wall_s"])
    # the plant's first step follows the release, its last precedes the controller's done: inside the lines,
    # less what the controller's shutdown takes (generous: a shared machine)
    assert 0.8 * between_s < s["wall_s"] < between_s + 0.05
    assert s["realtime_factor"] == pytest.approx(duration_s / between_s, rel=0.25)


def test_two_lockstep_runs_give_identical_flight_logs(lockstep_run: dict[str, Any], service_artifact: Path) -> None:
    again = hsv_up(lockstep_run["_tmp"], lockstep_run["_scenario"], service_artifact)
    assert again["run_dir"] != lockstep_run["run_dir"]
    for name in ("flight_log.csv", "fc_log.csv"):
        first = (Path(lockstep_run["run_dir"]) / name).read_text()
        second = (Path(again["run_dir"]) / name).read_text()
        if name == "fc_log.csv":  # the controller's compute and cycle times are wall-clock: compare everything else
            first, second = _without_wall_clock(first), _without_wall_clock(second)
        assert second == first, name
    # and the first run's files are untouched (a run directory is never overwritten)
    kept = json.loads((Path(lockstep_run["run_dir"]) / "summary.json").read_text())
    assert kept["run_dir"] == lockstep_run["run_dir"]


def _without_wall_clock(text: str) -> list[list[str]]:
    from interfaces.topics import WALL_CLOCK_FIELDS

    rows = list(csv.reader(text.splitlines()))
    keep = [i for i, name in enumerate(rows[0]) if name not in WALL_CLOCK_FIELDS]
    return [[r[i] for i in keep] for r in rows]


def test_every_plant_step_is_accounted_for(lockstep_run: dict[str, Any]) -> None:
    """The plant log is decimated to one row per control step (docs/service.md): every row stands for
    period / dt plant steps, and the plant's step count is exactly steps * period / dt."""
    s = lockstep_run
    rows = read_csv(Path(s["run_dir"]) / "plant_log.csv")
    assert [int(r["step"]) for r in rows] == list(range(s["steps"]))
    assert s["plant_steps"] == s["steps"] * 10  # dt 1 ms, control period 10 ms
    assert s["messages"]["rrd_rows"] == len(rows) == len(read_csv(Path(s["run_dir"]) / "flight_log.csv"))
    assert s["rejected"]["ground_station_link"]["frames"]["rejected"] == 0
    assert s["interrupted"] is False and s["signing"] == "off"


def test_recording_verifies_and_has_one_row_per_step(lockstep_run: dict[str, Any]) -> None:
    import rerun.chunk as rc

    from ground_station.rerun_bridge import COUNT_ENTITY, SERIES

    rrd = Path(lockstep_run["run_dir"]) / "recording.rrd"
    verify = subprocess.run([RERUN, "rrd", "verify", str(rrd)], capture_output=True, text=True, timeout=60)
    assert verify.returncode == 0, verify.stderr[-2000:]
    rows: dict[str, int] = {}
    for chunk in rc.RrdReader(rrd).store().stream():
        if not chunk.is_static:  # the static SeriesLines names
            rows[chunk.entity_path] = rows.get(chunk.entity_path, 0) + chunk.num_rows
    assert rows["/" + COUNT_ENTITY] == lockstep_run["steps"]
    assert all(rows["/" + entity] == lockstep_run["steps"] for entity, _ in SERIES)


# ------------------------------------------------------------------------------ real time, one by one


class Proc:
    """A child ``hsv`` process with JSON event lines on stdout."""

    def __init__(self, argv: list[str], log: Path, *, stdin: bool = False, env: dict[str, str] | None = None) -> None:
        self.log = log.open("w")
        # its own process group: stop() ends it with every process it started (a wrapper's child too)
        self.p = subprocess.Popen(argv, stdout=subprocess.PIPE, stderr=self.log,
                                  stdin=subprocess.PIPE if stdin else subprocess.DEVNULL,
                                  text=True, env=dict(env if env is not None else os.environ, PYTHONUNBUFFERED="1"),
                                  start_new_session=True)

    def send_line(self) -> None:
        assert self.p.stdin is not None
        self.p.stdin.write("\n")
        self.p.stdin.flush()

    def wait_event(self, name: str, timeout_s: float = 60.0) -> dict[str, Any]:
        """The next event line ``name`` (earlier lines of other events are skipped).

        Lines are split from the raw descriptor's bytes here: a buffered ``readline`` after ``select``
        would strand a line that came in the same chunk as the one before it (a C process prints
        ``ready`` and ``linked`` within microseconds) in the reader's buffer, where ``select`` cannot see it.
        """
        import selectors

        assert self.p.stdout is not None
        fd = self.p.stdout.fileno()
        pending: bytearray = self.__dict__.setdefault("_pending", bytearray())
        deadline = time.monotonic() + timeout_s
        with selectors.DefaultSelector() as sel:
            sel.register(fd, selectors.EVENT_READ)
            while True:
                while b"\n" in pending:
                    cut = pending.index(b"\n") + 1
                    line = bytes(pending[:cut])
                    del pending[:cut]
                    ev = json.loads(line)
                    if ev.get("event") == name:
                        return dict(ev)
                remaining = deadline - time.monotonic()
                if remaining <= 0 or not sel.select(remaining):
                    break
                chunk = os.read(fd, 65536)
                if not chunk:
                    raise AssertionError(f"process exited waiting for {name}: rc {self.p.wait()}")
                pending += chunk
        raise AssertionError(f"no {name} within {timeout_s} s")

    def stop(self) -> None:
        """SIGTERM to the process group, SIGKILL after 10 s; then nothing of the group is left."""
        for sig in (signal.SIGTERM, signal.SIGKILL):
            with contextlib.suppress(ProcessLookupError, PermissionError):
                os.killpg(self.p.pid, sig)
            try:
                self.p.wait(10)
                break
            except subprocess.TimeoutExpired:
                continue
        with contextlib.suppress(ProcessLookupError, PermissionError):
            os.killpg(self.p.pid, signal.SIGKILL)  # children that outlived their parent
        self.log.close()


REALTIME_S = 25.0
"""Real-time flight of the one-by-one test: long enough for four ``hsv gs`` commands on a loaded machine
(each starts a Python process); the test checks the flight was still going when they were answered."""


@pytest.fixture(scope="module")
def realtime_service(tmp_path_factory: pytest.TempPathFactory, service_artifact: Path) -> Iterator[dict[str, Any]]:
    tmp = tmp_path_factory.mktemp("realtime")
    scenario = write_scenario(tmp / "rt.toml", REALTIME_S)
    plant_port, gs_port, zenoh_port = free_port(), free_port(), free_port()
    zenoh_ep = f"tcp/127.0.0.1:{zenoh_port}"
    procs: list[Proc] = []
    try:
        router = Proc([*HSV, "router", "--listen", zenoh_ep], tmp / "router.log")
        procs.append(router)
        router.wait_event("ready")
        plant = Proc([*HSV, "plant", "--port", str(plant_port), "--scenario", str(scenario), "--start-gate",
                      "--log", str(tmp / "plant_log.csv")], tmp / "plant.log", stdin=True)
        procs.append(plant)
        plant.wait_event("ready")
        fc = Proc([*HSV, "fc", "--artifact", str(service_artifact), "--plant-port", str(plant_port),
                   "--gs-port", str(gs_port), "--zenoh-mode", "client", "--zenoh-listen", "",
                   "--zenoh-connect", zenoh_ep,
                   "--log", str(tmp / "fc_log.csv")], tmp / "fc.log")
        procs.append(fc)
        fc.wait_event("ready")
        fc.wait_event("linked")
        bridge = Proc([*HSV, "gs", "bridge", "--viewer", "none", "--rrd", str(tmp / "rt.rrd"), "--zenoh-mode", "client",
                       "--zenoh-listen", "", "--zenoh-connect", zenoh_ep], tmp / "bridge.log")
        procs.append(bridge)
        bridge.wait_event("ready")
        plant.wait_event("hold")  # the start gate: every process is up, the flight may begin
        plant.send_line()
        yield {"tmp": tmp, "gs_port": gs_port, "plant": plant, "fc": fc, "bridge": bridge}
    finally:
        for proc in reversed(procs):
            proc.stop()


def gs(port: int, *args: str) -> subprocess.CompletedProcess[str]:
    return subprocess.run([*HSV, "gs", *args, "--port", str(port)], capture_output=True, text=True, timeout=60)


def test_realtime_reference_changes_and_a_complete_flight(realtime_service: dict[str, Any]) -> None:
    """Mid-flight: ACCEPTED, DENIED (nothing changes), a stock client; then every step accounted for."""
    from pymavlink import mavutil

    port = realtime_service["gs_port"]
    # a stock client that knows only common.xml reads VFR_HUD (m/s, m) with the vehicle's speed and altitude
    stock = mavutil.mavlink_connection(f"tcp:127.0.0.1:{port}", dialect="common", source_system=254)
    try:
        hud = stock.recv_match(type="VFR_HUD", blocking=True, timeout=30)
        assert hud is not None
        v_ftps, h_ft = hud.airspeed * FT_PER_M, hud.alt * FT_PER_M
        assert 8400.0 < v_ftps < 8650.0 and 85900.0 < h_ft < 86200.0
        # a second station at the same time (hsv gs status) sees the same vehicle
        status = json.loads(gs(port, "status", "--json").stdout)["controller"]
        assert abs(status["velocity_ftps"] - v_ftps) < 5.0 and abs(status["altitude_ft"] - h_ft) < 5.0
        assert status["step"] > 0
        assert stock.recv_match(type="HEARTBEAT", blocking=True, timeout=5) is not None  # still served
    finally:
        stock.close()

    ok = gs(port, "set-ref", "--velocity", "8560", "--altitude", "86100")
    assert ok.returncode == 0, ok.stdout + ok.stderr
    assert ok.stdout.count("MAV_RESULT_ACCEPTED") == 2

    bad = gs(port, "set-ref", "--velocity", "12000", "--altitude", "86100")
    assert bad.returncode == 1
    assert "MAV_RESULT_DENIED" in bad.stdout and "outside the envelope" in bad.stdout

    after = json.loads(gs(port, "status", "--json").stdout)["controller"]
    assert after["commanded_velocity_ftps"] == pytest.approx(8560.0, abs=1e-3)
    assert after["commanded_altitude_ft"] == pytest.approx(86100.0, abs=1e-2)
    assert after["commands_refused"] == 1
    assert after["t_s"] < REALTIME_S  # all of it happened mid-flight

    svc = realtime_service
    done = svc["plant"].wait_event("done", timeout_s=60)["summary"]
    fc_done = svc["fc"].wait_event("done", timeout_s=30)["summary"]
    bridge_done = svc["bridge"].wait_event("done", timeout_s=30)["summary"]
    steps = round(REALTIME_S / 0.01)
    assert done["steps"] == fc_done["commands_sent"] == steps
    assert done["states_sent"] == fc_done["states_received"] == steps + 2
    assert bridge_done["rows"] == steps
    # absolute deadlines: no drift, unless the plant itself was starved and re-anchored (a counted clock slip)
    assert done["realtime_factor"] <= 1.02
    if done["clock_slips"] == 0:
        assert done["realtime_factor"] == pytest.approx(1.0, rel=0.02)
    # every miss is in the plant log (how many is timing on a shared runner: bench/ measures that)
    plant_rows = read_csv(svc["tmp"] / "plant_log.csv")
    assert len(plant_rows) == steps
    assert sum(int(r["deadline_missed"]) for r in plant_rows) == done["deadline_misses"]
    assert done["plant_steps"] == steps * 10
    rows = read_csv(svc["tmp"] / "fc_log.csv")
    assert [int(r["step"]) for r in rows] == list(range(steps))
    commanded = {float(r["commanded_velocity_ftps"]) for r in rows}
    assert 8560.0 in commanded and max(commanded) <= 8560.0  # the denied 12000 ft/s never became a reference


def test_ctrl_c_shuts_every_process_down(tmp_path: Path, service_artifact: Path) -> None:
    from hsv.healthcheck import listening

    scenario = write_scenario(tmp_path / "long.toml", 60.0)
    plant_port, gs_port, zenoh_port = free_port(), free_port(), free_port()
    argv = [*HSV, "up", "--scenario", str(scenario), "--artifact", str(service_artifact), "--viewer", "none",
            "--runs-dir", str(tmp_path / "runs"), "--plant-port", str(plant_port), "--gs-port", str(gs_port),
            "--zenoh-port", str(zenoh_port)]
    up = subprocess.Popen(argv, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True)
    assert up.stderr is not None
    for line in up.stderr:  # progress lines: wait until it flies
        if "flying" in line:
            break
    assert listening(gs_port) and listening(zenoh_port)  # the controller's listeners
    up.send_signal(2)  # SIGINT, as Ctrl-C
    assert up.wait(60) == 130
    assert not listening(gs_port) and not listening(zenoh_port)


def test_the_plant_flies_and_logs_turbulence_as_hsv_sim(lockstep_run: dict[str, Any], service_artifact: Path) -> None:
    """``hsv up --turbulence severe --seed 3``: the plant owns the gusts; the flight equals hsv sim's to the bit."""
    from hsv.scenario import load_scenario
    from hsv.sim import simulate
    from interfaces.artifact import load_artifact

    gusty = hsv_up(lockstep_run["_tmp"], lockstep_run["_scenario"], service_artifact, "--turbulence", "severe",
                   "--seed", "3")
    assert gusty["turbulence"] == {"level": "severe", "seed": 3}
    offline = simulate(scenario=load_scenario(lockstep_run["_scenario"]), artifact=load_artifact(service_artifact),
                       turbulence="severe", seed=3)
    rows = read_csv(Path(gusty["run_dir"]) / "flight_log.csv")
    np.testing.assert_array_equal(np.array([[float(r[n]) for n in STATE_NAMES] for r in rows]), offline.x)
    plant = read_csv(Path(gusty["run_dir"]) / "plant_log.csv")
    gust = np.array([[float(r["u_gust_ftps"]), float(r["w_gust_ftps"])] for r in plant])
    np.testing.assert_array_equal(gust, offline.gust)
    assert np.std(gust[:, 1]) > 1.0  # severe: sigma 7.2 ft/s
    calm = read_csv(Path(lockstep_run["run_dir"]) / "flight_log.csv")
    assert rows[-1]["altitude_ft"] != calm[-1]["altitude_ft"]
