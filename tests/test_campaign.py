"""Monte Carlo campaigns (hsv.campaign): the compiled loop against hsv sim, reproducibility, Dask, bad files."""

from __future__ import annotations

import dataclasses
import json
from collections.abc import Iterator
from pathlib import Path

import numpy as np
import pytest

from hsv.campaign.dispersions import DispersionError, dispersions_from_dict, draw_run, load_dispersions
from hsv.campaign.engine import CampaignSpec, fly_runs
from hsv.cli import main
from hsv.scenario import load_scenario
from hsv.sim import simulate
from interfaces.artifact import GainsArtifact, load_artifact


@pytest.fixture(scope="module")
def pdt(gains_artifacts: dict[str, Path]) -> GainsArtifact:
    return load_artifact(gains_artifacts["pdt"])


def _spec(art: GainsArtifact, duration_s: float, dispersions: str = "none", turbulence: str = "none",
          seed: int = 1) -> CampaignSpec:
    return CampaignSpec(load_scenario("paper").with_duration(duration_s), art, load_dispersions(dispersions),
                        turbulence, seed)


def test_compiled_loop_equals_hsv_sim(pdt: GainsArtifact) -> None:
    """Nominal vehicle, calm and in turbulence: the kernel flies hsv sim's loop (round-off), the gusts to the bit.

    30 s of the paper scenario cross a reference step (prefilter, feed-forward) and a switch.
    """
    for turb in ("none", "moderate"):
        spec = _spec(pdt, 30.0, turbulence=turb, seed=5)
        rec = fly_runs(spec, [0], record=True).record
        assert rec is not None
        sim = simulate(scenario=spec.scenario, artifact=pdt, turbulence=turb, seed=5)
        assert np.array_equal(rec[:, 12].astype(int), sim.mode)
        assert np.max(np.abs(rec[:, 1:10] - sim.x) / np.maximum(1.0, np.abs(sim.x))) < 1e-9
        assert np.max(np.abs(rec[:, 10] - sim.phi)) < 1e-9 and np.max(np.abs(rec[:, 11] - sim.delta_e_rad)) < 1e-9
        assert np.array_equal(rec[:, 15:17], sim.gust)
        assert (np.ptp(sim.gust) > 1.0) == (turb != "none")


def test_a_run_does_not_depend_on_its_chunk(pdt: GainsArtifact) -> None:
    spec = _spec(pdt, 8.0, "default", "severe")
    many = fly_runs(spec, [0, 1, 2, 3, 4])
    alone = fly_runs(spec, [3])
    assert np.array_equal(many.final_state[3], alone.final_state[0])
    assert np.array_equal(many.envelope[3], alone.envelope[0], equal_nan=True)
    assert not np.array_equal(many.final_state[2], many.final_state[3])
    # the draws come from (seed, run) alone
    assert draw_run(spec.dispersions, 1, 3).values == dict(zip(spec.dispersions.draw_names, alone.draws[0],
                                                              strict=True))


def test_sensor_noise_and_delay_change_the_flight(pdt: GainsArtifact) -> None:
    base = _spec(pdt, 5.0)
    calm = fly_runs(base, [0]).final_state[0]
    zero = dataclasses.replace(base, dispersions=dispersions_from_dict({"sensor": {"noise_std": {"alpha_deg": 0.0}}}))
    assert np.array_equal(fly_runs(zero, [0]).final_state[0], calm)
    noisy = dataclasses.replace(base, dispersions=dispersions_from_dict({"sensor": {"noise_std": {"alpha_deg": 0.01}}}))
    assert not np.array_equal(fly_runs(noisy, [0]).final_state[0], calm)
    offset = {"alpha_deg": {"distribution": "uniform", "low": 0.2, "high": 0.2}}
    late = dataclasses.replace(base, dispersions=dispersions_from_dict({"sensor": {"delay_periods": 3},
                                                                        "initial": offset}))
    prompt = dataclasses.replace(late, dispersions=dataclasses.replace(late.dispersions, delay_periods=0))
    assert not np.array_equal(fly_runs(late, [0]).final_state[0], fly_runs(prompt, [0]).final_state[0])


@pytest.mark.parametrize(("raw", "message"), [
    ({"vehicle": {"lift_curve": {"distribution": "uniform", "low": 0.9, "high": 1.1}}}, "unknown key 'lift_curve'"),
    ({"vehicle": {"lift": {"distribution": "beta", "low": 0.9, "high": 1.1}}}, "'uniform' or 'normal'"),
    ({"vehicle": {"lift": {"distribution": "uniform", "low": 1.1, "high": 0.9}}}, "must not exceed"),
    ({"vehicle": {"mass": {"distribution": "normal", "mean": 1.0, "std": -1.0}}}, "'std' must be >= 0"),
    ({"initial": {"alpha_rad": {"distribution": "uniform", "low": 0, "high": 1}}}, "unknown key 'alpha_rad'"),
    ({"sensor": {"delay_periods": 1.5}}, "whole number"),
    ({"sensor": {"noise_std": {"alpha_deg": -1.0}}}, "must be >= 0"),
    ({"turbulence": "light"}, "unknown field"),
])
def test_bad_dispersion_files_name_the_field(raw: dict[str, object], message: str) -> None:
    with pytest.raises(DispersionError, match=message):
        dispersions_from_dict(raw, "bad.toml")


def test_an_unphysical_draw_names_the_coefficient(vehicle: object) -> None:
    disp = dispersions_from_dict({"vehicle": {"mass": {"distribution": "uniform", "low": -0.5, "high": -0.1}}},
                                 "neg.toml")
    with pytest.raises(DispersionError, match=r"run 4: .*'mass_slug_per_ft' .* must be positive .*factor"):
        draw_run(disp, 0, 4).vehicle(vehicle, disp, 4)  # type: ignore[arg-type]


def test_campaign_cli_case_replays_bit_for_bit(gains_artifacts: dict[str, Path], tmp_path: Path,
                                               capsys: pytest.CaptureFixture[str]) -> None:
    """A small campaign through the CLI; its worst run's case flown again alone gives the same bits."""
    import pyarrow.parquet as pq

    out = tmp_path / "c"
    art_dir = str(gains_artifacts["pdt"].parent)
    code = main(["campaign", "--method", "mpdt", "--runs", "6", "--duration", "12", "--seed", "9", "--workers", "2",
                 "--turbulence", "severe", "--out", str(out), "--artifacts-dir", art_dir, "--json", "--quiet"])
    assert code == 0
    doc = json.loads(capsys.readouterr().out)
    assert set(doc) >= {"runs", "methods", "wall_s", "runs_per_s", "executor"}
    assert set(doc["methods"]["mpdt"]) >= {
        "success_rate", "success_ci95", "departures", "clipped_runs", "inadmissible_runs",
        "worst_final_error_velocity_ftps", "worst_final_error_altitude_ft"}
    for name in ("summary.json", "runs.parquet", "report.md", "success_rate.png", "error_envelopes.png",
                 "dispersion_scatter.png"):
        assert (out / name).is_file(), name
    table = pq.read_table(out / "runs.parquet").to_pydict()
    assert table["run"] == list(range(6))
    cases = sorted((out / "cases").glob("*.json"))
    assert cases
    case = json.loads(cases[-1].read_text())
    assert main(["sim", "--case", str(cases[-1]), "--out", str(tmp_path / "r"), "--json"]) == 0
    replay = json.loads(capsys.readouterr().out)
    assert replay["matches_campaign"] is True
    row = table["run"].index(case["run"])
    assert [float.fromhex(h) for h in replay["outcome"]["final_state_hex"]] == [
        table[f"final_{n}"][row] for n in ("altitude_ft", "velocity_ftps", "alpha_rad", "theta_rad",
                                            "pitch_rate_radps", "eta1", "eta1_dot_per_s", "eta2", "eta2_dot_per_s")]
    # a tampered case is refused or reported different, never silently accepted
    case["draws"][next(iter(case["draws"]))] *= 1.01
    bad = tmp_path / "tampered.json"
    bad.write_text(json.dumps(case))
    assert main(["sim", "--case", str(bad), "--out", str(tmp_path / "r2"), "--quiet"]) == 1


def test_campaign_cli_refuses_bad_input(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    bad = tmp_path / "d.toml"
    bad.write_text('[vehicle]\nmass = { distribution = "uniform", low = -2.0, high = -1.0 }\n')
    assert main(["campaign", "--runs", "3", "--dispersions", str(bad), "--out", str(tmp_path / "o")]) == 2
    assert "mass_slug_per_ft" in capsys.readouterr().err
    assert main(["campaign", "--runs", "3", "--turbulence", "stormy", "--out", str(tmp_path / "o")]) == 2
    assert "light, moderate, severe" in capsys.readouterr().err
    assert main(["campaign", "--runs", "0", "--out", str(tmp_path / "o")]) == 2
    capsys.readouterr()
    injected = tmp_path / "inject.toml"
    injected.write_text('name = "i"\nduration_s = 2.0\n[initial]\nvelocity_ftps = 8500.0\naltitude_ft = 86000.0\n'
                        '[[injection]]\nt_s = 1.0\nkind = "kick"\naltitude_ft = 5.0\n')
    assert main(["campaign", "--runs", "3", "--scenario", str(injected), "--out", str(tmp_path / "o")]) == 2
    assert "[[injection]]" in capsys.readouterr().err
    assert not (tmp_path / "o").exists()


@pytest.fixture
def dask_cluster(tmp_path: Path) -> Iterator[str]:
    """A Dask scheduler and two single-threaded workers as processes on 127.0.0.1 (no dashboard)."""
    from hsv.campaign.cluster import loopback_cluster

    with loopback_cluster(2, tmp_path / "dask") as address:
        assert address.startswith("tcp://127.0.0.1:")
        yield address


def test_dask_cluster_equals_the_local_run(dask_cluster: str, gains_artifacts: dict[str, Path], tmp_path: Path,
                                           capsys: pytest.CaptureFixture[str]) -> None:
    """200 runs through a real loopback Dask cluster of two workers equal the local run, run for run."""
    import pyarrow.parquet as pq

    common = ["campaign", "--method", "pdt", "--runs", "200", "--duration", "4", "--seed", "42", "--turbulence",
              "moderate", "--artifact", str(gains_artifacts["pdt"]), "--json", "--quiet"]
    assert main([*common, "--out", str(tmp_path / "local"), "--workers", "2"]) == 0
    local_doc = json.loads(capsys.readouterr().out)
    assert main([*common, "--out", str(tmp_path / "dask"), "--scheduler", dask_cluster]) == 0
    dask_doc = json.loads(capsys.readouterr().out)
    assert local_doc["executor"].startswith("local(2") and dask_doc["executor"].startswith(f"dask({dask_cluster}, 2")
    a = pq.read_table(tmp_path / "local" / "runs.parquet").to_pydict()
    b = pq.read_table(tmp_path / "dask" / "runs.parquet").to_pydict()
    assert a.keys() == b.keys() and len(a["run"]) == 200
    for key in a:
        assert np.array_equal(np.asarray(a[key]), np.asarray(b[key]), equal_nan=np.asarray(a[key]).dtype.kind == "f"), \
            key
    assert local_doc["methods"] == dask_doc["methods"]


def test_compiled_loop_equals_the_scalar_law_through_saturation(pdt: GainsArtifact, vehicle: object) -> None:
    """From a dispersed start that saturates an input (anti-windup active), kernel == scalar loop (round-off)."""
    from flight_controller.controller import SwitchedLPVController
    from hsv.campaign.engine import controller_config
    from plant_sim.stepper import PlantStepper

    offset = {"velocity_ftps": {"distribution": "uniform", "low": 100.0, "high": 100.0},
              "alpha_deg": {"distribution": "uniform", "low": -1.0, "high": -1.0}}
    spec = dataclasses.replace(_spec(pdt, 15.0), dispersions=dispersions_from_dict({"initial": offset}))
    res = fly_runs(spec, [0], record=True)
    assert res.record is not None and res.clipped_steps[0] > 0
    sc = spec.scenario
    ctrl = SwitchedLPVController(pdt, controller_config(sc))
    x = res.record[0, 1:10].tolist()
    ctrl.reset(0.0, x, reference=(sc.initial_altitude_ft, sc.initial_velocity_ftps))
    st = PlantStepper(vehicle, dt_s=sc.plant_dt_s, x0=x, disturbance=sc.disturbance_fn())  # type: ignore[arg-type]
    ratio = round(sc.control_period_s / sc.plant_dt_s)
    frozen = 0
    for k in range(res.record.shape[0]):
        for r in sc.references:
            if abs(r.t_s - k * sc.control_period_s) < 1e-9:
                ctrl.set_reference(r.altitude_ft, r.velocity_ftps)
        o = ctrl.step(k * sc.control_period_s, x)
        frozen += o.integrator_frozen
        assert np.max(np.abs(np.array(x) - res.record[k, 1:10]) / np.maximum(1.0, np.abs(np.array(x)))) < 1e-9, k
        assert abs(o.delta_e_rad - res.record[k, 11]) < 1e-9 and int(res.record[k, 12]) == o.mode
        x = st.advance(o.phi, o.delta_e_rad, ratio)
    assert frozen > 0


def test_ctrl_c_keeps_what_has_finished(pdt: GainsArtifact) -> None:
    """A KeyboardInterrupt in the command (Ctrl-C) after the first chunk: the chunks running then finish
    and are kept, the others are cancelled, and the result says it was interrupted."""
    from hsv.campaign.execute import run_chunks

    calls: list[int] = []

    def progress(method: str, n: int) -> None:
        calls.append(n)
        if len(calls) == 1:
            raise KeyboardInterrupt

    spec = _spec(pdt, 2.0)
    run = run_chunks([spec], 60, workers=2, chunk_size=2, progress=progress)
    assert run.interrupted
    done = run.results["pdt"].runs
    assert 2 <= done.size < 60 and np.all(np.diff(done) > 0)
    assert np.array_equal(run.results["pdt"].final_state[0], fly_runs(spec, [int(done[0])]).final_state[0])
