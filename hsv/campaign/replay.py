"""``hsv sim --case FILE``: one campaign run flown again alone, compared with its campaign result."""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

import numpy as np

from interfaces.errors import UsageError
from interfaces.input_files import read_json


def replay_case(args: Any) -> int:
    """``hsv sim --case FILE``: fly one campaign run again, alone, and compare it with its campaign result."""
    from hsv.campaign.dispersions import DispersionError, RunDraws, dispersions_from_dict
    from hsv.campaign.engine import CampaignSpec, fly_runs
    from hsv.campaign.kernel import N_REC
    from hsv.campaign.outputs import CASE_KIND, artifact_sha256, run_outcome
    from hsv.scenario import ScenarioError, scenario_from_dict
    from interfaces.artifact import ArtifactError, load_artifact
    from interfaces.state import STATE_NAMES
    from plant_sim.params import default_vehicle

    path = Path(args.case)
    case = read_json(path, "case", UsageError)
    if not isinstance(case, dict) or case.get("kind") != CASE_KIND or case.get("version") != 1:
        raise UsageError(f"{path}: not a campaign case (kind {CASE_KIND!r}, version 1)")
    try:
        art_path = Path(args.artifact) if args.artifact else Path(case["artifact"]["path"])
        if not art_path.exists():
            raise UsageError(f"{path}: its artifact {art_path} is missing (give --artifact PATH)")
        if artifact_sha256(art_path) != case["artifact"]["sha256"]:
            raise UsageError(f"{path}: {art_path} is not the artifact the campaign flew (SHA-256 differs)")
        vehicle = default_vehicle()
        art = load_artifact(art_path, expected_vehicle_sha256=vehicle.sha256())
        scenario = scenario_from_dict(case["scenario"], f"{path} scenario")
        disp = dispersions_from_dict(case["dispersions"], f"{path} dispersions")
        draws = RunDraws({k: float(case["draws"][k]) for k in disp.draw_names})
        spec = CampaignSpec(scenario, art, disp, str(case["turbulence"]), int(case["seed"]), vehicle)
        run = int(case["run"])
    except (KeyError, TypeError, ValueError) as exc:
        if isinstance(exc, (ArtifactError, ScenarioError, DispersionError)):
            raise UsageError(str(exc)) from exc
        raise UsageError(f"{path}: malformed case: {exc!r}") from exc
    res = fly_runs(spec, [run], record=True, draws=[draws])
    outcome = run_outcome(res, 0)
    same = outcome == case.get("outcome")
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    rec = res.record if res.record is not None else np.zeros((0, N_REC))
    header = ["t_s", *STATE_NAMES, "phi", "delta_e_rad", "mode", "reference_altitude_ft", "reference_velocity_ftps",
              "u_gust_ftps", "w_gust_ftps", "saturated"]
    np.savetxt(out / "timeseries.csv", rec, delimiter=",", header=",".join(header), comments="", fmt="%.17g")
    doc = {"case": str(path), "run": run, "method": art.method, "seed": spec.seed, "outcome": outcome,
           "campaign_outcome": case.get("outcome"), "matches_campaign": same, "out": str(out)}
    (out / "case_result.json").write_text(json.dumps(doc, indent=1) + "\n")
    if args.json:
        print(json.dumps(doc, indent=1))
    else:
        print(f"run {run} ({art.method}): success={outcome['success']} departed={outcome['departed']} "
              f"final errors V={outcome['final_error_velocity_ftps']} ft/s H={outcome['final_error_altitude_ft']} ft;"
              f" {'bit-identical to' if same else 'DIFFERENT from'} the campaign's result; outputs in {out}")
    return 0 if same else 1
