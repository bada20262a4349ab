"""The C flight software against the Python controller, back to back (issue 20).

The C library (``flight_controller/fsw``) is built once per run with the machine's compiler into
a temporary directory; without gcc or cc and make these tests skip and say so. Each comparison
drives both implementations with the same states and references and compares every output field
(relative to max(1, |value|)); the tolerance 1e-9 is the issue's flight-log bound, the measured
differences are about 1e-14.
"""

from __future__ import annotations

import fcntl
import json
import math
import os
import struct
import subprocess
import sys
from pathlib import Path
from typing import Any

import numpy as np
import pytest

from flight_controller.controller import ControllerConfig, NonFiniteStateError, SwitchedLPVController
from hsv.fsw.build import BuildError, build, compiler
from hsv.fsw.export import MAGIC, TABLES_VERSION, fnv1a64, tables_bytes
from interfaces.artifact import GainsArtifact, load_artifact

FIELDS = ("phi", "delta_e_rad", "mode", "mode_proposed", "waiting", "switches", "dwell_elapsed_s", "lyapunov",
          "reference_altitude_ft", "reference_velocity_ftps", "commanded_altitude_ft", "commanded_velocity_ftps",
          "saturated_phi", "saturated_delta_e", "integrator_frozen", "t_portion_switches", "t_portion_elapsed_s",
          "switch_allowed", "level", "level_value")
TOLERANCE = 1e-9
HEADER_BYTES = len(MAGIC) + 9 * 4 + 64 + 16


@pytest.fixture(scope="session")
def fsw_library(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """``libhsvfsw.so`` built once for the run (the pytest-xdist workers share it under a lock)."""
    if compiler() is None:
        pytest.skip("no C compiler (gcc, cc or $CC) on this machine: the C flight software cannot be built")
    base = tmp_path_factory.getbasetemp()
    out = (base.parent if os.environ.get("PYTEST_XDIST_WORKER") else base) / "fsw-build"
    out.mkdir(exist_ok=True)
    with (out / ".lock").open("w") as lock:
        fcntl.flock(lock, fcntl.LOCK_EX)
        library = out / "libhsvfsw.so"
        if not library.exists():
            try:
                build(out)
            except BuildError as exc:
                pytest.fail(f"the C flight software does not build: {exc}")
    return library


def _pair(path: Path, library: Path, config: ControllerConfig | None = None) -> tuple[Any, Any]:
    from hsv.fsw.binding import CController, load_library

    art = load_artifact(path)
    cfg = config if config is not None else ControllerConfig()
    return SwitchedLPVController(art, cfg), CController(tables_bytes(art, cfg), load_library(library))


def _compare(py_out: Any, c_out: Any, worst: dict[str, float], where: str) -> None:
    for name in FIELDS:
        a, b = float(getattr(py_out, name)), float(getattr(c_out, name))
        err = abs(a - b) / max(1.0, abs(a))
        assert err <= TOLERANCE, f"{where}: {name} python {a!r} C {b!r}"
        worst[name] = max(worst.get(name, 0.0), err)
    for k in range(6):
        assert abs(py_out.weights[k] - c_out.weights[k]) <= TOLERANCE, f"{where}: weight {k}"
    for k in range(2):
        assert abs(py_out.filter_input[k] - c_out.filter_input[k]) <= TOLERANCE * max(1.0, abs(py_out.filter_input[k]))


def _fly(py: Any, cc: Any, scenario_name: str, duration_s: float, dx: dict[int, float] | None = None,
         method_config: ControllerConfig | None = None) -> dict[str, Any]:
    """Fly both controllers on one plant (the Python output drives it) and compare every step."""
    from hsv.scenario import initial_state, load_scenario
    from plant_sim.params import default_vehicle
    from plant_sim.stepper import PlantStepper

    sc = load_scenario(scenario_name)
    vehicle = default_vehicle()
    x = np.array(initial_state(sc, vehicle))
    for i, d in (dx or {}).items():
        x[i] += d
    ref = (sc.initial_altitude_ft, sc.initial_velocity_ftps)
    py.reset(0.0, x, reference=ref)
    cc.reset(0.0, x, reference=ref)
    stepper = PlantStepper(vehicle, dt_s=sc.plant_dt_s, x0=x.tolist(), disturbance=sc.disturbance_fn())
    ratio = round(sc.control_period_s / sc.plant_dt_s)
    refs = list(sc.references)
    worst: dict[str, float] = {}
    seen: dict[str, set[int]] = {"mode": set(), "level": set()}
    counts = {"saturated": 0, "frozen": 0, "waiting": 0, "accepted": 0}
    for k in range(round(duration_s / sc.control_period_s)):
        t = k * sc.control_period_s
        while refs and refs[0].t_s <= t + 1e-9:
            r = refs.pop(0)
            a = py.set_reference(r.altitude_ft, r.velocity_ftps, rate_limited=sc.rate_limited)
            b = cc.set_reference(r.altitude_ft, r.velocity_ftps, rate_limited=sc.rate_limited)
            assert (a is None) == (b is None), (a, b)
            counts["accepted"] += a is None
        o = py.step(t, x)
        c = cc.step(t, x)
        _compare(o, c, worst, f"{scenario_name} step {k}")
        seen["mode"].add(o.mode)
        seen["level"].add(o.level)
        counts["saturated"] += bool(o.saturated_phi or o.saturated_delta_e)
        counts["frozen"] += bool(o.integrator_frozen)
        counts["waiting"] += bool(o.waiting)
        x = np.asarray(stepper.advance(o.phi, o.delta_e_rad, ratio))
    return {"worst": worst, "switches": int(o.switches), **seen, **counts}


@pytest.mark.parametrize(("method", "scenario", "duration_s"), [
    ("pdt", "paper", 420.0), ("mpdt", "rapid", 120.0), ("arbitrary", "rapid", 120.0), ("lpv", "bandwidth", 120.0),
])
def test_whole_flights_equal_the_python_controller(fsw_library: Path, gains_artifacts: dict[str, Path], method: str,
                                                   scenario: str, duration_s: float) -> None:
    py, cc = _pair(gains_artifacts[method], fsw_library)
    res = _fly(py, cc, scenario, duration_s)
    assert res["accepted"] >= 1
    if method != "lpv":
        assert res["switches"] >= 1 and len(res["mode"]) >= 2, res


def test_saturated_start_freezes_the_integrator_in_both(fsw_library: Path, gains_artifacts: dict[str, Path]) -> None:
    py, cc = _pair(gains_artifacts["pdt"], fsw_library)
    res = _fly(py, cc, "paper", 30.0, dx={1: 20.0, 2: math.radians(-0.5)})
    assert res["saturated"] > 0 and res["frozen"] > 0, res
    assert len(res["level"]) >= 3, res   # the scheduled law moves inward through its certified levels


def test_random_states_switching_and_waiting_equal(fsw_library: Path, gains_artifacts: dict[str, Path]) -> None:
    """States that jump across the envelope: proposals, the dwell gate's waits, saturation."""
    art: GainsArtifact = load_artifact(gains_artifacts["mpdt"])
    env = art.partitions.envelope
    py, cc = _pair(gains_artifacts["mpdt"], fsw_library)
    rng = np.random.default_rng(20)
    x0 = np.array(art.trim_at(8400.0, 85500.0)[0])
    py.reset(0.0, x0)
    cc.reset(0.0, x0)
    worst: dict[str, float] = {}
    waited = saturated = 0
    x = x0.copy()
    for k in range(4000):
        t = k * 0.01
        if k % 400 == 0:
            h_r = rng.uniform(env.altitude_min_ft, env.altitude_max_ft)
            v_r = rng.uniform(env.velocity_min_ftps, env.velocity_max_ftps)
            assert (py.set_reference(h_r, v_r) is None) == (cc.set_reference(h_r, v_r) is None)
        if k % 50 == 0:   # a new neighbourhood: anywhere in the envelope
            x[0] = rng.uniform(env.altitude_min_ft, env.altitude_max_ft)
            x[1] = rng.uniform(env.velocity_min_ftps, env.velocity_max_ftps)
        x[0] += rng.normal(0.0, 20.0)
        x[1] += rng.normal(0.0, 2.0)
        x[2:] = x0[2:] + rng.normal(0.0, 1.0, 7) * np.array([0.02, 0.02, 0.01, 0.2, 0.1, 0.2, 0.1])
        o = py.step(t, x)
        c = cc.step(t, x)
        _compare(o, c, worst, f"random step {k}")
        waited += bool(o.waiting)
        saturated += bool(o.saturated_phi or o.saturated_delta_e)
    assert o.switches >= 3 and waited > 0 and saturated > 0, (o.switches, waited, saturated)


def test_references_outside_the_envelope_are_refused_by_both(fsw_library: Path,
                                                              gains_artifacts: dict[str, Path]) -> None:
    py, cc = _pair(gains_artifacts["pdt"], fsw_library)
    x0 = np.array(load_artifact(gains_artifacts["pdt"]).trim_at(8400.0, 85500.0)[0])
    py.reset(0.0, x0)
    cc.reset(0.0, x0)
    for h, v in ((85500.0, 7000.0), (85500.0, 12000.0), (70000.0, 8400.0), (99000.0, 8400.0),
                 (float("nan"), 8400.0), (85500.0, float("inf"))):
        a, b = py.set_reference(h, v), cc.set_reference(h, v)
        assert a is not None and b is not None, (h, v, a, b)
    assert py.set_reference(86000.0, 8500.0) is None and cc.set_reference(86000.0, 8500.0) is None
    worst: dict[str, float] = {}
    for k in range(300):
        _compare(py.step(k * 0.01, x0), cc.step(k * 0.01, x0), worst, f"after refusals step {k}")


def test_non_finite_states_are_refused_by_both(fsw_library: Path, gains_artifacts: dict[str, Path]) -> None:
    from hsv.fsw.binding import FswError

    py, cc = _pair(gains_artifacts["pdt"], fsw_library)
    x0 = np.array(load_artifact(gains_artifacts["pdt"]).trim_at(8400.0, 85500.0)[0])
    py.reset(0.0, x0)
    cc.reset(0.0, x0)
    for i, bad in ((0, float("nan")), (4, float("inf")), (8, float("-inf"))):
        x = x0.copy()
        x[i] = bad
        with pytest.raises(NonFiniteStateError):
            py.step(0.0, x)
        with pytest.raises(FswError, match="non-finite"):
            cc.step(0.0, x)
        with pytest.raises(FswError, match="non-finite"):
            cc.reset(0.0, x)
    # the refusals changed nothing: the next steps are still equal
    worst: dict[str, float] = {}
    for k in range(100):
        _compare(py.step(k * 0.01, x0), cc.step(k * 0.01, x0), worst, f"after NaN step {k}")


def _refusal(data: bytes, library: Path) -> str:
    from hsv.fsw.binding import CController, FswError, load_library

    with pytest.raises(FswError) as exc:
        CController(data, load_library(library))
    return str(exc.value)


def test_corrupt_truncated_and_mismatched_tables_are_refused(fsw_library: Path,
                                                             gains_artifacts: dict[str, Path]) -> None:
    good = tables_bytes(load_artifact(gains_artifacts["pdt"]))
    assert good[:8] == MAGIC and struct.unpack_from("<I", good, 8)[0] == TABLES_VERSION
    n_doubles, checksum = struct.unpack_from("<QQ", good, HEADER_BYTES - 16)
    assert len(good) == HEADER_BYTES + 8 * n_doubles and checksum == fnv1a64(good[HEADER_BYTES:])
    flipped = bytearray(good)
    flipped[HEADER_BYTES + 8 * 100 + 3] ^= 0x10
    assert "checksum" in _refusal(bytes(flipped), fsw_library)
    assert "truncated" in _refusal(good[: len(good) - 8], fsw_library)
    assert "truncated" in _refusal(good[:20], fsw_library)
    assert "magic" in _refusal(b"NOTTABLE" + good[8:], fsw_library)
    newer = bytearray(good)
    struct.pack_into("<I", newer, 8, TABLES_VERSION + 1)
    assert "version" in _refusal(bytes(newer), fsw_library)
    many = bytearray(good)
    struct.pack_into("<I", many, 12, 99)
    assert "modes" in _refusal(bytes(many), fsw_library)
    nan_payload = bytearray(good)
    struct.pack_into("<d", nan_payload, HEADER_BYTES, float("nan"))
    struct.pack_into("<Q", nan_payload, HEADER_BYTES - 8, fnv1a64(bytes(nan_payload[HEADER_BYTES:])))
    assert "finite" in _refusal(bytes(nan_payload), fsw_library)


def _hsv(*args: str) -> subprocess.CompletedProcess[str]:
    return subprocess.run([sys.executable, "-m", "hsv", *args], capture_output=True, text=True, timeout=120)


def test_export_cli_writes_tables_and_refuses_bad_artifacts(tmp_path: Path, gains_artifacts: dict[str, Path]) -> None:
    out = tmp_path / "pdt.tables"
    proc = _hsv("fsw", "export", "--artifact", str(gains_artifacts["pdt"]), "--out", str(out), "--json")
    assert proc.returncode == 0, proc.stderr
    doc = json.loads(proc.stdout)
    art = load_artifact(gains_artifacts["pdt"])
    assert doc["bytes"] == out.stat().st_size == len(tables_bytes(art))
    assert doc["artifact_sha256"] == out.read_bytes()[HEADER_BYTES - 80: HEADER_BYTES - 16].decode()
    assert doc["levels"] == len(art.schedule.levels) if art.schedule is not None else 1
    missing = _hsv("fsw", "export", "--artifact", str(tmp_path / "nope.json"), "--out", str(tmp_path / "x"))
    assert missing.returncode == 2 and "nope.json" in missing.stderr
    corrupt = tmp_path / "corrupt.json"
    corrupt.write_text(gains_artifacts["pdt"].read_text()[:-200])
    bad = _hsv("fsw", "export", "--artifact", str(corrupt), "--out", str(tmp_path / "y"))
    assert bad.returncode == 2 and not (tmp_path / "y").exists()


def test_build_cli_reports_the_library(tmp_path: Path, fsw_library: Path) -> None:
    proc = _hsv("fsw", "build", "--json")
    assert proc.returncode == 0, proc.stderr
    doc = json.loads(proc.stdout)
    assert Path(doc["library"]).is_file() and doc["seconds"] >= 0.0
    assert doc["compiler"].split()[0] in {"gcc", "cc", "clang", os.environ.get("CC", "gcc")}
