"""``hsv design trim | linearize | lpv | polytopes | poles | validate`` run as subprocesses."""

from __future__ import annotations

import json
import math
import subprocess
import sys
from pathlib import Path

import pytest

from plant_sim.params import DEFAULT_VEHICLE_PATH

HSV = Path(sys.executable).with_name("hsv")
CMD = [str(HSV)] if HSV.exists() else [sys.executable, "-m", "hsv.cli"]


def run(*args: str) -> subprocess.CompletedProcess[str]:
    return subprocess.run([*CMD, "design", *args], capture_output=True, text=True, timeout=120, check=False)


def test_trim_json_keys_and_values() -> None:
    r = run("trim", "--velocity", "9000", "--altitude", "87500", "--json")
    assert r.returncode == 0, r.stderr
    d = json.loads(r.stdout)
    for key in ("alpha_deg", "alpha_rad", "phi", "delta_e_deg", "delta_e_rad", "eta1", "eta2", "residual",
                "velocity_ftps", "altitude_ft", "iterations"):
        assert key in d, key
    assert round(d["alpha_deg"], 3) == 1.188 and round(d["phi"], 4) == 0.2818 and round(d["delta_e_deg"], 2) == 11.49
    assert d["alpha_rad"] == pytest.approx(math.radians(d["alpha_deg"]))
    assert d["residual"] < 1e-8


@pytest.mark.parametrize(("v", "h", "word"), [("7000", "87500", "velocity"), ("9000", "95000", "altitude")])
def test_trim_outside_envelope_exits_2(v: str, h: str, word: str) -> None:
    r = run("trim", "--velocity", v, "--altitude", h, "--json")
    assert r.returncode == 2 and r.stdout == ""
    lines = r.stderr.strip().splitlines()
    assert len(lines) == 1 and word in lines[0] and "envelope" in lines[0]


def test_bad_vehicle_file_exits_2_naming_file_and_field(tmp_path: Path) -> None:
    bad = tmp_path / "bad.toml"
    bad.write_text(DEFAULT_VEHICLE_PATH.read_text().replace("value = 300.0,", 'value = "x",', 1))
    r = run("trim", "--velocity", "9000", "--altitude", "87500", "--vehicle", str(bad))
    assert r.returncode == 2
    assert str(bad) in r.stderr and "mass_slug_per_ft" in r.stderr
    r = run("lpv", "--json", "--vehicle", str(tmp_path / "missing.toml"))
    assert r.returncode == 2 and "missing.toml" in r.stderr


def test_bad_partitions_file_exits_2(tmp_path: Path) -> None:
    bad = tmp_path / "parts.toml"
    bad.write_text("[envelope]\nvelocity_min_ftps = 8200.0\nvelocity_max_ftps = 9800.0\naltitude_min_ft = 85000.0\n")
    r = run("polytopes", "--json", "--partitions", str(bad))
    assert r.returncode == 2 and str(bad) in r.stderr and "altitude_max_ft" in r.stderr


def test_trim_grid_progress_and_worst_residual() -> None:
    r = run("trim", "--grid", "--n-velocity", "5", "--n-altitude", "3", "--json")
    assert r.returncode == 0, r.stderr
    d = json.loads(r.stdout)  # stdout holds the JSON only
    assert d["n_points"] == 15 and len(d["points"]) == 15
    assert d["worst_residual"] < 1e-8
    assert d["worst_residual"] == max(p["residual"] for p in d["points"])
    assert "15/15" in r.stderr


def test_linearize_json_shapes() -> None:
    for method in ("complex-step", "central"):
        r = run("linearize", "--velocity", "9000", "--altitude", "87500", "--json", "--method", method)
        assert r.returncode == 0, r.stderr
        d = json.loads(r.stdout)
        assert [len(d["A"]), len(d["A"][0])] == [9, 9]
        assert [len(d["B"]), len(d["B"][0])] == [9, 2]
        assert [len(d["C"]), len(d["C"][0])] == [2, 9]
        assert d["state_names"][:2] == ["altitude_ft", "velocity_ftps"] and len(d["state_names"]) == 9
        assert d["input_names"] == ["phi", "delta_e_rad"]
        assert round(d["A"][1][3], 2) == -31.95 and round(d["B"][1][0], 2) == 23.74
        assert d["C"][0][0] == 1.0 and d["C"][1][1] == 1.0
    r = run("linearize", "--velocity", "9000", "--altitude", "80000", "--json")
    assert r.returncode == 2 and "altitude" in r.stderr


def test_lpv_and_polytopes_json() -> None:
    r = run("lpv", "--json")
    assert r.returncode == 0, r.stderr
    d = json.loads(r.stdout)
    assert d["fit_error"]["worst_relative"] < 0.02
    assert len(d["coefficients"]["a21"]) == 5
    cmp = d["appendix_a"]
    assert cmp["tolerance_relative"] == 0.1 and len(cmp["points"]) == 5
    assert "a24" in cmp["agree"] and "b13" in cmp["disagree"]
    r = run("polytopes", "--json")
    assert r.returncode == 0, r.stderr
    d = json.loads(r.stdout)
    assert [p["name"] for p in d["polytopes"]] == ["low", "mid", "high"]
    for p in d["polytopes"]:
        assert p["n_vertices"] == 6
        assert p["approximation_error"]["vs_fit"] < 1e-12 and p["approximation_error"]["vs_trim"] < 0.02
        assert len(p["hosvd_singular_values"]["velocity"]) >= 3


def test_poles_and_validate_write_pngs(tmp_path: Path) -> None:
    r = run("poles", "--out", str(tmp_path), "--json", "--n-velocity", "9", "--n-altitude", "3")
    assert r.returncode == 0, r.stderr
    d = json.loads(r.stdout)
    png = Path(d["written"][0])
    assert png.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    assert d["n_trims"] == 27
    assert 1.5 < d["unstable_real_pole"][0] <= d["unstable_real_pole"][1] < 2.2
    assert d["flexible_mode_frequencies_radps"]["mode1"][0] == pytest.approx(21.17, abs=0.05)
    assert d["flexible_mode_frequencies_radps"]["mode2"][0] == pytest.approx(53.9, abs=0.05)
    r = run("validate", "--out", str(tmp_path), "--json")
    assert r.returncode == 0, r.stderr
    d = json.loads(r.stdout)
    assert Path(d["written"][0]).read_bytes()[:4] == b"\x89PNG"
    assert d["mode"] == "mid" and d["duration_s"] == pytest.approx(1.5)
    # Remark 1: the polytopic LPV model follows the nonlinear one within a few per cent over the horizon
    assert max(d["max_relative_difference"].values()) < 0.05
    assert d["max_abs_nonlinear_deviation"]["velocity_ftps"] > 0.01  # the input really moved the vehicle
    r = run("poles", "--out", str(tmp_path))
    assert r.returncode == 0 and r.stdout.strip() == str(tmp_path / "poles.png")
