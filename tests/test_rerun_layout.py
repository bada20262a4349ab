"""The operator's rerun layout (docs/operator.md): what the recording of a flight holds, read back.

* ``hsv up --lockstep`` flies the ``paper`` scenario cut to 60 s (the reference steps at 5 s: two
  accepted commands; the switch 1 -> 2 at 45.8 s) and the bridge records it. Read back with
  ``rerun.chunk.RrdReader``: the blueprint store makes ``sim_time`` the time panel's time line and
  holds the time-series, 3-D, text-log and text-document views; the recording has the event log
  with the switch and the accepted commands, marks at the switch, the 3-D trajectory (downrange
  equal to the integral of V cos(theta - alpha) over the flight log), the timing series and the
  tracking errors equal to H - H_ref and V - V_ref of the flight log, one row per control step,
  the plant's disturbances w1, w2 equal to the paper's formula, and the summary document.
* The switch gate's columns (:func:`ground_station.derive.derive_columns`) give exactly the
  supervisor's decision (:meth:`flight_controller.supervisor.Supervisor.may_switch`) along a
  chattering velocity under PDT with a small tau, T and Q.
"""

from __future__ import annotations

import csv
import json
import math
import os
import subprocess
import sys
from pathlib import Path
from typing import Any

import numpy as np
import pytest

from ground_station.layout import SERIES
from hsv.orchestrator import free_port

HSV = [sys.executable, "-m", "hsv"]
DURATION_S = 60.0


@pytest.fixture(scope="module")
def artifact(request: pytest.FixtureRequest) -> Path:
    """The PDT gains artifact (session fixture ``gains_artifacts``; ``HSV_TEST_ARTIFACT`` overrides)."""
    override = os.environ.get("HSV_TEST_ARTIFACT")
    return Path(override) if override else Path(request.getfixturevalue("gains_artifacts")["pdt"])


@pytest.fixture(scope="module")
def flight(tmp_path_factory: pytest.TempPathFactory, artifact: Path) -> dict[str, Any]:
    """A lockstep ``paper`` flight cut to :data:`DURATION_S`; its summary, flight log and recording."""
    import rerun.chunk as rc

    tmp = tmp_path_factory.mktemp("layout")
    argv = [*HSV, "up", "--lockstep", "--scenario", "paper", "--duration", repr(DURATION_S), "--artifact",
            str(artifact), "--viewer", "none", "--runs-dir", str(tmp / "runs"), "--plant-port", str(free_port()),
            "--gs-port", str(free_port()), "--zenoh-port", str(free_port()), "--json", "--quiet"]
    proc = subprocess.run(argv, capture_output=True, text=True, timeout=120)
    assert proc.returncode == 0, proc.stderr[-3000:]
    summary = json.loads(proc.stdout)
    run_dir = Path(summary["run_dir"])
    with (run_dir / "fc_log.csv").open() as fh:
        log = list(csv.DictReader(fh))
    reader = rc.RrdReader(run_dir / "recording.rrd")
    (recording,) = reader.recordings()
    (blueprint,) = reader.blueprints()
    return {"summary": summary, "log": log, "recording": _by_entity(reader, recording),
            "blueprint": _by_entity(reader, blueprint)}


def _by_entity(reader: Any, store: Any) -> dict[str, list[Any]]:
    out: dict[str, list[Any]] = {}
    for chunk in reader.stream(store=store):
        out.setdefault(chunk.entity_path, []).append(chunk.to_record_batch())
    return out


def _column(batches: list[Any], name: str) -> tuple[np.ndarray, list[Any]]:
    """(steps, values) of a temporal component over an entity's chunks, in step order."""
    steps: list[int] = []
    values: list[Any] = []
    for rb in batches:
        if name in rb.schema.names and "step" in rb.schema.names:
            steps += rb.column("step").to_pylist()
            values += rb.column(name).to_pylist()
    order = np.argsort(steps, kind="stable")
    return np.asarray(steps)[order], [values[i] for i in order]


def _log(flight: dict[str, Any], name: str) -> np.ndarray:
    return np.array([float(r[name]) for r in flight["log"]])


def test_blueprint_makes_sim_time_the_default_timeline(flight: dict[str, Any]) -> None:
    bp = flight["blueprint"]
    timelines = [v for rb in bp["/time_panel"] if "TimePanelBlueprint:timeline" in rb.schema.names
                 for v in rb.column("TimePanelBlueprint:timeline").to_pylist()]
    assert timelines == [["sim_time"]]
    classes = [c for path, batches in bp.items() if path.startswith("/view/") and path.count("/") == 2
               for rb in batches for c in rb.column("ViewBlueprint:class_identifier").to_pylist()]
    kinds = {c[0] for c in classes}
    assert {"TimeSeries", "3D", "TextLog", "TextDocument"} <= kinds
    assert classes.count(["TimeSeries"]) >= len(SERIES)  # every series entity has a whole-flight plot


def test_event_log_holds_the_switch_and_the_accepted_commands(flight: dict[str, Any]) -> None:
    s = flight["summary"]
    steps, texts = _column(flight["recording"]["/events"], "TextLog:text")
    _, levels = _column(flight["recording"]["/events"], "TextLog:level")
    lines = [t[0] for t in texts]
    switches = [line for line in lines if line.startswith("mode switch")]
    accepted = [line for line in lines if " accepted" in line]
    assert s["switches"] == len(switches) == 1 and switches[0].startswith("mode switch 1 -> 2")
    assert s["commands_accepted"] == len(accepted) == 2
    assert any(line.startswith("DO_CHANGE_SPEED accepted: reference") for line in accepted)
    assert lines[-1].startswith(f"flight ended after {s['steps']} steps")
    mode = _log(flight, "mode")
    switch_step = int(np.flatnonzero(np.diff(mode))[0]) + 1
    assert steps[lines.index(switches[0])] == switch_step  # logged at the step it happened
    assert levels[lines.index(switches[0])] == ["INFO"]
    # and marked on the tracking plots at the value plotted there
    mark_steps, marks = _column(flight["recording"]["/errors/altitude/marks/switch"], "Scalars:scalars")
    h_err = _log(flight, "altitude_ft") - _log(flight, "reference_altitude_ft")
    assert mark_steps.tolist() == [switch_step] and marks[0] == [pytest.approx(h_err[switch_step], abs=1e-9)]


def test_tracking_errors_and_timing_have_one_row_per_step(flight: dict[str, Any]) -> None:
    rec, n = flight["recording"], flight["summary"]["steps"]
    assert n == len(flight["log"]) == round(DURATION_S / 0.01)
    for entity, field, ref in (("/errors/altitude", "altitude_ft", "reference_altitude_ft"),
                               ("/errors/velocity", "velocity_ftps", "reference_velocity_ftps")):
        steps, values = _column(rec[entity], "Scalars:scalars")
        assert steps.tolist() == list(range(n))
        np.testing.assert_allclose([v[0] for v in values], _log(flight, field) - _log(flight, ref), rtol=0, atol=1e-9)
    steps, timing = _column(rec["/timing"], "Scalars:scalars")
    assert steps.tolist() == list(range(n))
    cycle, compute, period = np.array(timing).T
    np.testing.assert_allclose(compute, _log(flight, "compute_us"), rtol=1e-6)
    np.testing.assert_allclose(cycle, _log(flight, "cycle_us"), rtol=1e-6)
    # a cycle runs from one state's arrival to the next: it holds the previous step's compute time
    assert np.all(period == 10_000.0) and np.all(compute > 0.0) and np.all(cycle[1:] > compute[:-1])


def test_disturbances_are_the_papers_w1_w2_at_each_step(flight: dict[str, Any]) -> None:
    """The plant's truth (``HSV_VEHICLE_STATE`` extensions) reaches the recording: w1, w2 against the
    paper's formula (Section 4) written here, as float32; no turbulence in ``paper``: no gust."""
    steps, values = _column(flight["recording"]["/disturbances"], "Scalars:scalars")
    n = flight["summary"]["steps"]
    assert steps.tolist() == list(range(n))
    w1, w2, gust_u = np.array(values).T
    t = 0.01 * steps
    s = np.exp(-0.001 * t) * np.sin(0.1 * t + np.pi)
    np.testing.assert_array_equal(w1, (0.1 * s).astype(np.float32).astype(float))
    np.testing.assert_array_equal(w2, (0.2 * s).astype(np.float32).astype(float))
    assert np.all(gust_u == 0.0) and np.max(np.abs(w1)) > 0.09  # the disturbance is there, the gust is not
    np.testing.assert_array_equal(_log(flight, "truth_w1_ftps"), w1)  # the flight log holds the same
    _, angles = _column(flight["recording"]["/angles"], "Scalars:scalars")
    assert all(row[3] == 0.0 for row in angles)  # alpha_g, the fourth series of the angles plot


def test_trajectory_is_the_integral_of_the_ground_speed(flight: dict[str, Any]) -> None:
    rec = flight["recording"]
    steps, strips = _column(rec["/trajectory/path"], "LineStrips3D:strips")
    assert steps.tolist() == list(range(0, flight["summary"]["steps"], 10))  # every 0.1 s
    assert all(len(row) == 1 and len(row[0]) == 2 for row in strips)  # a row is one segment
    starts, ends = np.array([row[0][0] for row in strips]), np.array([row[0][1] for row in strips])
    np.testing.assert_array_equal(starts[1:], ends[:-1])  # one connected path
    t, v = _log(flight, "t_s"), _log(flight, "velocity_ftps")
    gamma = _log(flight, "theta_rad") - _log(flight, "alpha_rad")
    ground = v * np.cos(gamma)
    x_ft = np.concatenate([[0.0], np.cumsum(0.5 * (ground[1:] + ground[:-1]) * np.diff(t))])
    np.testing.assert_allclose(ends[:, 0], x_ft[steps] / 1000.0, rtol=1e-6)  # float32 positions
    h = _log(flight, "altitude_ft")
    np.testing.assert_allclose(ends[:, 2], h[steps] - h[0], rtol=1e-6, atol=1e-6)
    _, translation = _column(rec["/trajectory/vehicle"], "Transform3D:translation")
    np.testing.assert_array_equal(np.array([row[0] for row in translation]), ends)  # the vehicle on the path
    # about V t: the flight-path angle stays small
    assert math.isclose(ends[-1, 0], float(np.mean(v[: steps[-1] + 1])) * t[steps[-1]] / 1000.0, rel_tol=1e-3)


def test_summary_document_at_the_end(flight: dict[str, Any]) -> None:
    steps, texts = _column(flight["recording"]["/summary"], "TextDocument:text")
    assert steps.tolist() == [flight["summary"]["steps"] - 1]
    text = texts[0][0]
    assert text.startswith("# Flight summary") and "**flight complete**" in text
    rms = flight["summary"]["tracking"]["altitude_ft"]["rms_error"]
    assert f"| H - H_ref (ft) | {rms:.3f} |" in text
    assert "| commands accepted / refused | 2 / 0 |" in text


def test_switch_gate_columns_give_the_supervisors_decision(partitions: Any) -> None:
    """Allowed exactly when the tau-portion is done or the T-portion has a switch and time left."""
    from flight_controller.supervisor import Supervisor, SwitchingRule
    from flight_controller.switching import DwellParameters
    from ground_station.derive import INDEX, FlightContext, derive_columns

    period_s, q_max, dt, h = 3.005, 2, 0.01, 87500.0  # tau and T off the step grid: no ties
    rule = SwitchingRule("pdt", DwellParameters((5.005,) * 3, period_s, q_max, initial_dwell_satisfied=False))
    sup = Supervisor(partitions, rule)
    boundary = partitions.partitions[0].core.velocity_hi_ftps
    velocities = [boundary + (200.0 if math.sin(0.9 * k * dt) > 0 else -200.0) for k in range(4000)]
    sup.reset(0.0, velocities[0], h)
    table = np.zeros((len(velocities), len(INDEX)))
    for k, v in enumerate(velocities):
        d = sup.step(k * dt, v, h)
        for name, value in (("switches", sup.switches), ("dwell_required_s", rule.dwell_for(d.mode)),
                            ("dwell_elapsed_s", d.dwell_elapsed_s), ("t_portion_switches", d.t_portion_switches),
                            ("t_portion_elapsed_s", d.t_portion_elapsed_s), ("waiting", d.waiting),
                            ("switch_allowed", sup.may_switch(k * dt))):
            table[k, INDEX[name]] = value
    cols = derive_columns(table, FlightContext(rule="pdt", persistence_period_s=period_s, q_max=q_max,
                                               initial_dwell_satisfied=False))
    allowed = cols["allowed"] == 1.0
    assert sup.switches >= 4 and allowed.any() and not allowed.all() and cols["waiting"].any()
    predicted = (cols["tau_left_s"] == 0.0) | ((cols["switches_left"] >= 1) & (cols["t_left_s"] > 0.0))
    np.testing.assert_array_equal(predicted, allowed)


def test_recorder_logs_waits_refusals_and_failsafes(tmp_path: Path) -> None:
    """Events the short flight does not have, through the recorder alone: their lines, levels and marks."""
    from collections import deque

    import rerun as rr
    import rerun.chunk as rc

    from ground_station.derive import FlightContext
    from ground_station.recorder import FlightRecorder
    from interfaces.topics import TelemetrySample

    ints = {"step", "mode", "mode_proposed", "waiting", "flags", "switches", "deadline_misses", "injection",
            "t_portion_switches", "switch_allowed"}
    base = TelemetrySample(*[1 if f in ints else 1.0 for f in TelemetrySample._fields])
    rows = [base._replace(step=k, t_s=0.01 * k, altitude_ft=86000.0 + k, waiting=int(k >= 5), deadline_misses=k // 4)
            for k in range(10)]
    events = deque([
        {"kind": "supervisor_wait", "waiting": True, "mode": 1, "proposed": 2, "dwell_s": 3.0, "tau_s": 400.0,
         "t_portion_switches": 3, "t_portion_elapsed_s": 10.0, "step": 5, "t_s": 0.05},
        {"kind": "command", "command": 178, "accepted": False, "reason": "reference refused: outside the envelope",
         "step": 6, "t_s": 0.06},
        {"kind": "failsafe", "failsafe": "state_lost", "engaged": True, "text": "state stream lost", "step": 7,
         "t_s": 0.07},
        {"kind": "statustext", "severity": 2, "text": "state stream lost", "step": 7, "t_s": 0.07},
        {"kind": "flight_end", "steps": 10, "reason": "flight complete", "step": 9, "t_s": 0.09},
    ])
    rr.init("hsv_slpv", spawn=False)
    rr.save(str(tmp_path / "r.rrd"))
    recorder = FlightRecorder(FlightContext(control_period_s=0.01))
    recorder.log_static()
    assert recorder.log([b"".join(r.pack() for r in rows[:8])], deque()) == 8
    assert recorder.log([b"".join(r.pack() for r in rows[8:]), b"short"], events) == 2
    recorder.finish({"kind": "flight_end", "steps": 10, "reason": "flight complete"})
    rr.disconnect()
    assert (recorder.rows, recorder.bad_payloads, recorder.last_step) == (10, 1, 9)
    reader = rc.RrdReader(tmp_path / "r.rrd")
    rec = _by_entity(reader, reader.recordings()[0])
    steps, texts = _column(rec["/events"], "TextLog:text")
    _, levels = _column(rec["/events"], "TextLog:level")
    log = dict(zip(steps.tolist(), zip([t[0] for t in texts], [lv[0] for lv in levels], strict=True), strict=False))
    assert log[5][1] == "WARN" and log[5][0].startswith("supervisor waits: the partitions propose mode 2")
    assert log[6] == ("DO_CHANGE_SPEED refused: reference refused: outside the envelope", "WARN")
    assert [line for k, line in zip(steps, zip(texts, levels, strict=True), strict=True) if k == 7] == [
        (["failsafe state_lost engaged: state stream lost"], ["CRITICAL"]),
        (["STATUSTEXT (critical): state stream lost"], ["DEBUG"])]
    for entity, step, value in (("/mode/marks/wait", 5, 1.0), ("/altitude/marks/refused", 6, 86006.0),
                                ("/altitude/marks/failsafe", 7, 86007.0)):
        assert _column(rec[entity], "Scalars:scalars") == (np.array([step]), [[value]])
    misses, _ = _column(rec["/timing/marks/deadline_miss"], "Scalars:scalars")
    assert misses.tolist() == [4, 8]  # where the plant's counter rose
    _, doc = _column(rec["/summary"], "TextDocument:text")
    assert "| supervisor waits | 1 (0.05 s waiting) |" in doc[0][0] and "| failsafes engaged | 1 |" in doc[0][0]
    assert "| commands accepted / refused | 0 / 1 |" in doc[0][0]
