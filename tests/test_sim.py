"""``hsv sim``: closed-loop runs of the certified gains, measured vs certified L2 gain, outputs, CLI."""

from __future__ import annotations

import csv
import json
import subprocess
import sys
from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest

from design.augment import exogenous_matrix, performance_matrix
from flight_controller.controller import SwitchedLPVController
from hsv.metrics import SimResult, linear_l2_gain, method_metrics, performance_weights, physical_vertex_systems
from hsv.scenario import ScenarioError, initial_state, load_scenario, scenario_from_dict, shipped_scenarios
from hsv.sim import CSV_COLUMNS, METHODS, simulate, write_timeseries_csv
from interfaces.artifact import GainsArtifact, load_artifact
from plant_sim.params import VehicleParams
from plant_sim.stepper import PlantStepper

REPO = Path(__file__).resolve().parents[1]


@pytest.fixture(scope="module")
def artifacts(gains_artifacts: dict[str, Path]) -> dict[str, GainsArtifact]:
    return {m: load_artifact(gains_artifacts[m]) for m in METHODS}


@pytest.fixture(scope="module")
def paper_runs(artifacts: dict[str, GainsArtifact]) -> dict[str, SimResult]:
    """The full paper scenario, every method, 10 ms control with a 10 ms plant step.

    The 10 ms RK4 step (fastest open-loop modes, the flexible ones, at 54 rad/s: h omega = 0.54,
    well inside RK4's stability region) keeps the suite within its time budget; ``hsv sim`` runs at
    the default 1 ms, and the two agree on every verdict tested here.
    """
    sc = load_scenario("paper")
    return {m: simulate(scenario=sc, artifact=artifacts[m], plant_dt_s=1e-2) for m in METHODS}


def test_shipped_scenarios_cross_the_partitions() -> None:
    assert {"paper", "rapid"} <= set(shipped_scenarios())
    paper = load_scenario("paper")
    vs = [paper.initial_velocity_ftps, *(r.velocity_ftps for r in paper.references)]
    hs = [paper.initial_altitude_ft, *(r.altitude_ft for r in paper.references)]
    assert (min(vs), max(vs), min(hs), max(hs)) == (8400.0, 9600.0, 85500.0, 89000.0)
    rapid = load_scenario("rapid")
    signs = np.sign(np.array([r.velocity_ftps for r in rapid.references]) - 8733.3)
    assert np.count_nonzero(np.diff(signs)) >= 3  # repeated reversals across the low/mid boundary


@pytest.mark.parametrize("method", METHODS)
def test_paper_scenario_tracks_within_limits_and_admissible(method: str, paper_runs: dict[str, SimResult],
                                                            artifacts: dict[str, GainsArtifact]) -> None:
    res = paper_runs[method]
    m = method_metrics(res, artifacts[method], with_l2=False)
    assert abs(m["final_error_velocity_ftps"]) < 1.0, m
    assert abs(m["final_error_altitude_ft"]) < 10.0, m
    assert m["inputs_within_limits"], (m["phi_range"], m["delta_e_range_rad"], m["saturated_steps"])
    assert m["admissible"], m["admissible_by_class"]
    if method != "lpv":
        assert m["modes_visited"] == [0, 1, 2]
    else:
        assert m["switches"] == 0


def test_bandwidth_scenario_flies_every_design_with_its_faster_prefilter(artifacts: dict[str, GainsArtifact]) -> None:
    """The [prefilter] overrides reach the controller (3x faster shaping); every design tracks, unclipped."""
    sc = load_scenario("bandwidth")
    assert dict(sc.prefilter)["omega_rad_s"] == 0.6
    rises = {}
    for method in METHODS:
        res = simulate(scenario=sc, artifact=artifacts[method], plant_dt_s=1e-2)
        m = method_metrics(res, artifacts[method], with_l2=False)
        assert m["inputs_within_limits"] and m["admissible"], m
        assert abs(m["final_error_altitude_ft"]) < 1.0 and abs(m["final_error_velocity_ftps"]) < 1.0, m
        assert linear_l2_gain(res, artifacts[method]).measured_l2_gain <= artifacts[method].gamma
        rises[method] = m["rise_time_s"]["altitude_ft"]
    # the default prefilter (omega 0.2 rad/s) alone would give a 100 ft step a rise time of about 17 s
    assert max(rises.values()) < 10.0, rises


def test_scenario_prefilter_table_is_checked(tmp_path: Path) -> None:
    base = (Path(__file__).resolve().parents[1] / "hsv" / "scenarios" / "bandwidth.toml").read_text()
    for line, needle in (("omega = 0.6", r"b\.toml \[prefilter\]: unknown field 'omega'"),
                         ("omega_rad_s = -1.0", "must be a positive"), ("omega_rad_s = 'fast'", "finite number")):
        f = tmp_path / "b.toml"
        f.write_text(base.replace("omega_rad_s = 0.6", line))
        with pytest.raises(ScenarioError, match=needle):
            load_scenario(f)


@pytest.mark.parametrize("scenario", ["paper", "rapid"])
def test_measured_l2_gain_within_certified_gamma(scenario: str, artifacts: dict[str, GainsArtifact],
                                                 paper_runs: dict[str, SimResult]) -> None:
    """sqrt(int z'z / int d'd) of the linear LPV loop along the realised schedule <= gamma, every method."""
    sc = load_scenario(scenario)
    for method in METHODS:
        art = artifacts[method]
        res = paper_runs[method] if scenario == "paper" else simulate(
            scenario=sc, artifact=art, plant_dt_s=1e-2, control_period_s=1e-2)
        l2 = linear_l2_gain(res, art)
        assert 0.0 < l2.measured_l2_gain <= art.gamma, (method, l2, art.gamma)


def test_measured_l2_gain_detects_a_bad_loop(artifacts: dict[str, GainsArtifact]) -> None:
    """Negated gains destabilise the linear loop: the measurement must exceed gamma (the test can fail)."""
    art = artifacts["pdt"]
    sc = load_scenario("paper").with_duration(30.0)
    res = simulate(scenario=sc, artifact=art, plant_dt_s=1e-2, control_period_s=1e-2)
    bad = replace(art, gains_physical=-art.gains_physical)
    assert linear_l2_gain(res, bad).measured_l2_gain > art.gamma


def test_certificate_coordinates(artifacts: dict[str, GainsArtifact]) -> None:
    """The certificate's B1 and C mapped to physical coordinates are the augmented plant's (MODEL.md section 3).

    C carries the design's performance weights: z = [w_H H, w_V V, ...] (hsv.sim.performance_weights).
    """
    for art in artifacts.values():
        _, _, b1, c = physical_vertex_systems(art)
        np.testing.assert_allclose(b1, exogenous_matrix(), atol=1e-9)
        w_hv, _ = performance_weights(art)
        # the region formulation's LQR-like z; the paper's and the sector formulation's z = [H, V]
        region_budget = art.diagnostics.settings.get("region")
        assert w_hv.tolist() == ([0.01, 0.1] if region_budget is not None else [1.0, 1.0])
        for m in range(c.shape[0]):
            for k in range(c.shape[1]):
                np.testing.assert_allclose(c[m, k], w_hv[:, None] * performance_matrix(), atol=1e-9)


def test_loop_semantics_replay(artifacts: dict[str, GainsArtifact], vehicle: VehicleParams) -> None:
    """Row k: the command is controller.step(t_k, x_k); holding it over the plant steps gives x_{k+1}."""
    art = artifacts["mpdt"]
    sc = load_scenario("rapid").with_duration(3.0)
    res = simulate(scenario=sc, artifact=art)
    assert res.n_steps == 300 and res.t_s[-1] == pytest.approx(2.99)
    ctrl = SwitchedLPVController(art)
    x0 = initial_state(sc, vehicle)
    np.testing.assert_array_equal(res.x[0], x0)
    ctrl.reset(0.0, x0)
    refs = list(sc.references)
    stepper = PlantStepper(vehicle, dt_s=1e-3, x0=x0, disturbance=sc.disturbance_fn())
    for k in range(res.n_steps):
        t = k * 0.01
        while refs and refs[0].t_s <= t + 1e-9:
            ctrl.set_reference(refs[0].altitude_ft, refs[0].velocity_ftps)
            refs.pop(0)
        o = ctrl.step(t, res.x[k])
        assert (o.phi, o.delta_e_rad) == (res.phi[k], res.delta_e_rad[k])
        x_next = stepper.advance(o.phi, o.delta_e_rad, 10)
        expected = res.x[k + 1] if k + 1 < res.n_steps else res.final_state
        np.testing.assert_array_equal(x_next, expected)


def test_timeseries_csv(artifacts: dict[str, GainsArtifact], tmp_path: Path) -> None:
    sc = load_scenario("paper").with_duration(1.0)
    runs = [simulate(scenario=sc, artifact=artifacts[m]) for m in ("pdt", "lpv")]
    path = write_timeseries_csv(runs, tmp_path / "ts.csv")
    with path.open() as fh:
        rows = list(csv.reader(fh))
    assert tuple(rows[0]) == CSV_COLUMNS
    assert len(rows) == 1 + 2 * 100
    assert rows[1][0] == "pdt" and rows[-1][0] == "lpv"
    k = CSV_COLUMNS.index("velocity_ftps")
    assert float(rows[1][k]) == runs[0].x[0, 1]  # repr round-trips exactly


def test_bad_scenario_names_file_and_field(tmp_path: Path) -> None:
    with pytest.raises(ScenarioError, match="unknown scenario"):
        load_scenario("nope")
    bad = tmp_path / "bad.toml"
    bad.write_text('duration_s = 10.0\n[initial]\nvelocity_ftps = 8400.0\naltitude_ft = "high"\n')
    with pytest.raises(ScenarioError, match=r"bad\.toml.*altitude_ft"):
        load_scenario(bad)
    with pytest.raises(ScenarioError, match="t_s"):
        scenario_from_dict({"duration_s": 10.0, "initial": {"velocity_ftps": 8400.0, "altitude_ft": 86000.0},
                            "reference": [{"t_s": 20.0, "velocity_ftps": 8500.0, "altitude_ft": 86000.0}]})
    with pytest.raises(ScenarioError, match="outside the envelope"):
        scenario_from_dict({"duration_s": 10.0, "initial": {"velocity_ftps": 10400.0, "altitude_ft": 86000.0}})
    with pytest.raises(ScenarioError, match="whole multiple"):
        scenario_from_dict({"duration_s": 10.0, "plant_dt_s": 0.003, "control_period_s": 0.01,
                            "initial": {"velocity_ftps": 8400.0, "altitude_ft": 86000.0}})
    proc = subprocess.run([sys.executable, "-m", "hsv", "sim", "--scenario", str(bad), "--out", str(tmp_path)],
                          capture_output=True, text=True, timeout=60, cwd=REPO)
    assert proc.returncode == 2
    assert "bad.toml" in proc.stderr and "altitude_ft" in proc.stderr and "Traceback" not in proc.stderr


def test_cli_sim_json_and_outputs(gains_artifacts: dict[str, Path], tmp_path: Path) -> None:
    scen = tmp_path / "short.toml"
    scen.write_text(
        'name = "short"\nduration_s = 15.0\ndisturbance = "paper"\n'
        '[initial]\nvelocity_ftps = 8700.0\naltitude_ft = 86000.0\n'
        '[[reference]]\nt_s = 1.0\nvelocity_ftps = 8900.0\naltitude_ft = 86100.0\n')
    out = tmp_path / "out"
    proc = subprocess.run(
        [sys.executable, "-m", "hsv", "sim", "--scenario", str(scen), "--method", "mpdt",
         "--artifact", str(gains_artifacts["mpdt"]), "--out", str(out), "--json", "--quiet"],
        capture_output=True, text=True, timeout=120, cwd=REPO)
    assert proc.returncode in (0, 1), proc.stderr  # 1: a 15 s run need not settle within the tolerance
    doc = json.loads(proc.stdout)
    met = doc["methods"]["mpdt"]
    for key in ("gamma", "measured_l2_gain", "admissible", "inputs_within_limits", "switches",
                "final_error_velocity_ftps", "final_error_altitude_ft"):
        assert key in met
    assert set(met["rise_time_s"]) == {"altitude_ft", "velocity_ftps"}
    assert set(met["settling_time_s"]) == {"altitude_ft", "velocity_ftps"}
    assert met["switches"] == 1 and met["admissible"]  # 8700 -> 8900 ft/s leaves the low band's overlap
    for name in ("fig6_poles.png", "fig7_tracking.png", "fig8_inputs.png", "switching.png", "report.md",
                 "timeseries.csv"):
        assert (out / name).stat().st_size > 0, name
    with (out / "timeseries.csv").open() as fh:
        assert sum(1 for _ in fh) == 1 + 1500
    assert "measured L2 gain" in (out / "report.md").read_text()
