"""``hsv design synthesize`` / ``table2`` as subprocesses, and the four certified designs."""

from __future__ import annotations

import json
import math
import subprocess
import sys
from pathlib import Path

import pytest

from design.trim import trim
from interfaces.artifact import load_artifact
from plant_sim.params import VehicleParams


def _hsv(*args: str, cwd: Path, timeout: float = 120.0) -> subprocess.CompletedProcess[str]:
    code = "import sys; from hsv.cli import main; sys.exit(main(sys.argv[1:]))"
    return subprocess.run([sys.executable, "-c", code, *args], capture_output=True, text=True, timeout=timeout,
                          cwd=cwd)


@pytest.mark.parametrize("method", ["pdt", "mpdt", "arbitrary", "lpv"])
def test_every_method_is_certified_with_negative_margins(
    gains_artifacts: dict[str, Path], vehicle: VehicleParams, method: str,
) -> None:
    art = load_artifact(gains_artifacts[method], expected_vehicle_sha256=vehicle.sha256())
    assert art.method == method
    assert art.certificate.min_margin < 0
    assert art.diagnostics.interior_max_eig is not None and art.diagnostics.interior_max_eig < 0
    # the innermost level's L2 gain to z = [H, V] (the paper's designs, whose gains are ten times
    # larger and which depart from a 0.05 deg offset, reach 1.2; perfect tracking is 1)
    assert 1.0 < art.gamma0 < 10.0
    assert art.diagnostics.max_pole_modulus_rad_per_s < 60.0  # the flexible mode at 53.9 rad/s stays
    assert art.diagnostics.max_gain < 1e4
    # the sector certificate over the required box: >= 0.7 envelope-wide, >= 1.0 at every trim
    region = art.certified_region
    assert region is not None and art.schedule is not None and len(art.schedule.levels) == 12
    assert region.box_scale >= 0.7
    assert len(region.per_trim) == 4 and all(tr["box_scale"] >= 1.0 for tr in region.per_trim)
    if method in ("pdt", "mpdt"):
        assert art.gamma == pytest.approx(art.beta * art.gamma0)
        assert art.dwell_time_s[0] == pytest.approx(4 * math.log(1.65) / 0.005)
    else:
        assert art.beta == 1.0 and art.dwell_time_s == (0.0,) * art.n_modes


def test_trim_table_reproduces_the_trim(gains_artifacts: dict[str, Path], vehicle: VehicleParams) -> None:
    art = load_artifact(gains_artifacts["pdt"])
    for vel, alt in ((9000.0, 87500.0), (8300.0, 85500.0), (9700.0, 89500.0)):
        tp = trim(vehicle, vel, alt)
        x_eq, u_eq = art.trim_at(vel, alt)
        err = art.trim_table.max_abs_fit_error
        assert abs(x_eq[2] - tp.alpha_rad) <= 2 * err[0] + 1e-12
        assert abs(u_eq[0] - tp.phi) <= 2 * err[1] + 1e-12
        assert abs(u_eq[1] - tp.delta_e_rad) <= 2 * err[2] + 1e-12
        assert x_eq[3] == x_eq[2] and x_eq[0] == alt and x_eq[1] == vel
    assert art.trim_table.max_abs_fit_error[1] < 2e-3  # phi ~0.28: the paper form fits it to ~0.4 %


def test_cli_lpv_writes_the_artifact_and_repeats_gamma0(gains_artifacts: dict[str, Path], tmp_path: Path) -> None:
    out = tmp_path / "g.json"
    res = _hsv("design", "synthesize", "--method", "lpv", "--out", str(out), "--json", cwd=tmp_path)
    assert res.returncode == 0, res.stderr
    summary = json.loads(res.stdout)
    for key in ("method", "gamma0", "gamma", "beta", "dwell_time_s", "certificate_min_margin", "solve_time_s",
                "status", "max_gain", "max_pole_modulus"):
        assert key in summary
    assert summary["certificate_min_margin"] < 0
    assert "[synthesize]" in res.stderr  # progress on stderr
    art = load_artifact(out)
    # a second, independent run (the session fixture) gives the same gamma0
    assert art.gamma0 == pytest.approx(load_artifact(gains_artifacts["lpv"]).gamma0, rel=1e-6)
    assert summary["gamma0"] == pytest.approx(art.gamma0, rel=1e-12)


def test_cli_refuses_a_dwell_time_below_the_bound(tmp_path: Path) -> None:
    out = tmp_path / "g.json"
    res = _hsv("design", "synthesize", "--method", "pdt", "--dwell-time", "300", "--out", str(out), cwd=tmp_path)
    assert res.returncode == 2
    assert "400.6 s" in res.stderr
    assert not out.exists()


def test_cli_bad_vehicle_file_is_a_usage_error(tmp_path: Path) -> None:
    bad = tmp_path / "veh.toml"
    bad.write_text("mass_slug_per_ft = 'heavy'\n")
    res = _hsv("design", "synthesize", "--vehicle", str(bad), "--out", str(tmp_path / "g.json"), cwd=tmp_path)
    assert res.returncode == 2
    assert str(bad) in res.stderr


def test_cli_infeasible_design_exits_nonzero_and_writes_nothing(tmp_path: Path) -> None:
    out = tmp_path / "g.json"
    res = _hsv("design", "synthesize", "--method", "lpv", "--formulation", "region", "--pole-max-real", "-0.5",
               "--out", str(out), cwd=tmp_path)
    assert res.returncode == 1
    assert "nothing written" in res.stderr and "infeasible" in res.stderr
    assert not out.exists()


def test_cli_cvxpy_modeller_gives_the_same_design(tmp_path: Path) -> None:
    """The LMIs modelled in cvxpy (Clarabel through cvxpy) give the direct-data design's gamma0 (region formulation)."""
    summaries = []
    for modeller in ("direct", "cvxpy"):
        out = tmp_path / f"lpv-{modeller}.json"
        proc = subprocess.run(
            [sys.executable, "-m", "hsv", "design", "synthesize", "--method", "lpv", "--formulation", "region",
             "--modeller", modeller, "--out", str(out), "--json"],
            capture_output=True, text=True, timeout=300,
        )
        assert proc.returncode == 0, proc.stderr
        summaries.append(json.loads(proc.stdout))
    assert all(s["certificate_min_margin"] < 0 for s in summaries)
    # gamma0 = 2 x the step-1 optimum, which is solved to a 1e-4 duality gap: the two modellers'
    # solver paths agree to a few 1e-4
    assert summaries[1]["gamma0"] == pytest.approx(summaries[0]["gamma0"], rel=5e-4)
