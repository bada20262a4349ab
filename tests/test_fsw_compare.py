"""``hsv fsw compare``: ``hsv up --lockstep`` with the Python controller and with the C flight software, the
flight logs compared (issue 20's acceptance, on a short flight with every injection kind and saturation).

* A 14 s scenario with a reference step, a gust, a kick large enough to saturate the inputs (anti-windup
  freezes the integrator), a stuck elevator and a dropped link: both flights equal in every numeric column
  to 1e-9 of its scale, the same modes, commands and injections accepted.
* The comparison can fail: one value of the C flight's log moved by 1e-7 of its column's scale, or one mode
  changed, is reported as a difference.
"""

from __future__ import annotations

import csv
import json
import shutil
import subprocess
from pathlib import Path
from typing import Any

import pytest
from test_service import HSV, service_artifact

from hsv.fsw.compare import compare_logs

__all__ = ["service_artifact"]

SCENARIO = """
name = "faults-short"
description = "every injection kind and a saturating kick in 14 s"
duration_s = 14.0
plant_dt_s = 0.001
control_period_s = 0.01
disturbance = "paper"
[initial]
velocity_ftps = 8400.0
altitude_ft = 85500.0
[[reference]]
t_s = 1.0
velocity_ftps = 8500.0
altitude_ft = 85700.0
[[injection]]
t_s = 2.0
kind = "gust"
alpha_deg = 1.0
airspeed_ftps = 50.0
duration_s = 1.0
[[injection]]
t_s = 4.0
kind = "kick"
velocity_ftps = -150.0
altitude_ft = -600.0
alpha_deg = 0.5
q_degps = 3.0
[[injection]]
t_s = 8.0
kind = "actuator"
channel = "delta_e"
mode = "stuck"
duration_s = 1.0
[[injection]]
t_s = 11.0
kind = "link_drop"
periods = 20
"""


@pytest.fixture(scope="module")
def compared(tmp_path_factory: pytest.TempPathFactory, service_artifact: Path) -> dict[str, Any]:
    from hsv.fsw.build import compiler

    if compiler() is None or shutil.which("make") is None:
        pytest.skip("no C compiler (gcc, cc or $CC) and make here: the C flight controller cannot be built")
    tmp = tmp_path_factory.mktemp("compare")
    scenario = tmp / "faults.toml"
    scenario.write_text(SCENARIO)
    r = subprocess.run([*HSV, "fsw", "compare", "--scenario", str(scenario), "--artifact", str(service_artifact),
                        "--runs-dir", str(tmp / "runs"), "--json"], capture_output=True, text=True, timeout=600)
    doc = json.loads(r.stdout)
    doc["_rc"] = r.returncode
    doc["_stderr"] = r.stderr
    return doc


def test_the_c_flight_equals_the_python_flight(compared: dict[str, Any]) -> None:
    assert compared["_rc"] == 0 and compared["equal"] is True, compared["_stderr"][-2000:]
    (s,) = compared["scenarios"]
    assert s["steps"] == s["steps_c"] and s["header_equal"] and s["modes_equal"]
    assert s["worst_relative_error"] <= 1e-9 and max(s["columns"].values()) == s["worst_relative_error"]
    assert {"altitude_ft", "velocity_ftps", "phi", "delta_e_rad", "lyapunov", "weight_0"} <= set(s["columns"])
    assert s["counts_equal"] and s["counts"]["injections_accepted"] == {"python": 4, "c": 4}
    assert s["counts"]["commands_accepted"]["python"] == s["counts"]["commands_accepted"]["c"] >= 1
    # the flight exercises what the comparison is for: saturation with the integrator frozen, injections
    assert s["saturated_steps"] > 0 and s["integrator_frozen_steps"] > 0 and s["injection_steps"] > 0
    # 20 periods of dropped state stream: neither controller logs a step it was not sent
    assert round(14.0 / 0.01) - 20 <= s["steps"] < round(14.0 / 0.01)


def _copy_with(src: Path, dst: Path, row: int, column: str, value: str) -> Path:
    with src.open(newline="") as fh:
        reader = csv.DictReader(fh)
        rows = list(reader)
        header = list(reader.fieldnames or [])
    rows[row][column] = value
    with dst.open("w", newline="") as fh:
        writer = csv.DictWriter(fh, fieldnames=header)
        writer.writeheader()
        writer.writerows(rows)
    return dst


def test_a_difference_is_reported(compared: dict[str, Any], tmp_path: Path) -> None:
    (s,) = compared["scenarios"]
    py_log = Path(s["runs"]["python"]) / "flight_log.csv"
    c_log = Path(s["runs"]["c"]) / "flight_log.csv"
    with c_log.open(newline="") as fh:
        rows = list(csv.DictReader(fh))
    scale = max(abs(float(r["altitude_ft"])) for r in rows)
    moved = _copy_with(c_log, tmp_path / "moved.csv", 500, "altitude_ft",
                       repr(float(rows[500]["altitude_ft"]) + 1e-7 * scale))
    res = compare_logs(py_log, moved)
    assert res["equal"] is False and res["worst_column"] == "altitude_ft"
    assert res["worst_relative_error"] == pytest.approx(1e-7, rel=1e-3)
    mode = _copy_with(c_log, tmp_path / "mode.csv", 600, "mode", str((int(rows[600]["mode"]) + 1) % 3))
    res = compare_logs(py_log, mode)
    assert res["equal"] is False and res["modes_equal"] is False and "switch_steps_c" in res
