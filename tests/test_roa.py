"""The measured region of attraction (hsv.roa, ``hsv design roa``) on the nonlinear saturated loop.

Artifacts: ``hsv design synthesize --method arbitrary --formulation region`` run as a subprocess
(the saturation-free certified box), and the session's default arbitrary design (the sector
certificate, ``gains_artifacts``). Flights are short (5-15 s) and the bisection has few
iterations, to keep the runtime small.
"""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from hsv.roa.flight import AXES, STATUS_DEPARTS, STATUS_RECOVERS, RecoveryRule, TrimCase, default_cases, fly, trim_case
from hsv.roa.region import (
    PointRegion,
    RegionResult,
    box_boundary_samples,
    certified_inside_measured,
    fly_certified_boundary,
    measure_roa,
    plot_roa_map,
    roa_map,
)
from interfaces.artifact import GainsArtifact, load_artifact
from plant_sim.params import VehicleParams

ROOT = Path(__file__).resolve().parents[1]
JSON_KEYS = {"method", "points", "certified_region", "certified_inside_measured", "rule", "map_png", "wall_s",
             "required_box", "required_inside_measured", "certified_box", "certified_boundary_recovered",
             "certified_boundary"}


def _hsv(*args: str, cwd: Path, timeout: float = 300.0) -> subprocess.CompletedProcess[str]:
    code = "import sys; from hsv.cli import main; sys.exit(main(sys.argv[1:]))"
    return subprocess.run([sys.executable, "-c", code, *args], capture_output=True, text=True, timeout=timeout,
                          cwd=cwd)


@pytest.fixture(scope="module")
def artifacts(tmp_path_factory: pytest.TempPathFactory, gains_artifacts: dict[str, Path]) -> dict[str, Path]:
    """``plain``: ``hsv design synthesize --method arbitrary --formulation region`` (the saturation-free
    box); ``sector``: the default (sector-certified) arbitrary design."""
    out = tmp_path_factory.mktemp("roa")
    res = _hsv("design", "synthesize", "--method", "arbitrary", "--formulation", "region",
               "--out", str(out / "gains.json"), cwd=out)
    assert res.returncode == 0, res.stderr
    return {"plain": out / "gains.json", "sector": gains_artifacts["arbitrary"]}


@pytest.fixture(scope="module")
def art(artifacts: dict[str, Path], vehicle: VehicleParams) -> GainsArtifact:
    return load_artifact(artifacts["plain"], expected_vehicle_sha256=vehicle.sha256())


@pytest.fixture(scope="module")
def paper_case(vehicle: VehicleParams) -> TrimCase:
    return trim_case(vehicle, 8400.0, 85500.0, "paper initial point")


RULE = RecoveryRule(horizon_s=15.0)


@pytest.fixture(scope="module")
def measured(art: GainsArtifact, vehicle: VehicleParams, paper_case: TrimCase) -> RegionResult:
    """Bisection at the paper's point: 15 s flights, 6 log-scale iterations (brackets within 1.16x)."""
    return measure_roa(art, vehicle, [paper_case], rule=RULE, iterations=6)


def _one_axis(axis: str, value: float) -> np.ndarray:
    off = np.zeros((len(AXES), 1))
    off[AXES.index(axis), 0] = value
    return off


def test_default_cases_are_the_partition_centres_and_the_paper_point(
    art: GainsArtifact, vehicle: VehicleParams,
) -> None:
    cases = default_cases(art, vehicle)
    assert len(cases) == art.partitions.n_modes + 1
    got = [(round(c.velocity_ftps, 2), c.altitude_ft) for c in cases]
    assert got == [(8466.67, 87500.0), (9000.0, 87500.0), (9533.33, 87500.0), (8400.0, 85500.0)]
    for c in cases:
        assert c.state[0] == c.altitude_ft and c.state[1] == c.velocity_ftps and c.state[2] == c.state[3]


def test_bisection_result_is_reproduced_flight_by_flight(
    measured: RegionResult, art: GainsArtifact, vehicle: VehicleParams, paper_case: TrimCase,
) -> None:
    """Each reported offset recovers and its bracket partner does not, flown alone (not in the batch)."""
    (pt,) = measured.points
    assert pt.trim_recovers
    assert measured.runs == 1 + 6
    bisected = 0
    for axis in AXES:
        neg, pos = pt.axes[axis]
        assert neg <= 0.0 <= pos
        for value, fail in zip((neg, pos), pt.failing[axis], strict=True):
            if fail is None:  # reached the search bound: the bound itself recovers
                assert abs(value) == measured.max_offsets[axis]
                continue
            assert np.sign(fail) == np.sign(value) or value == 0.0
            assert abs(fail) > abs(value)
            if value != 0.0:
                bisected += 1
                assert abs(fail) / abs(value) <= 1e4 ** (1 / 2**6) * (1 + 1e-9)  # log-scale resolution
            offs = np.concatenate([_one_axis(axis, value), _one_axis(axis, fail)], axis=1)
            (out,) = fly(art, vehicle, [paper_case], [offs], RULE)
            assert out.recovered.tolist() == [True, False], (axis, value, fail)
    assert bisected >= 5  # the region is bounded on most axes well inside the search bounds


def test_a_third_beyond_the_alpha_bound_does_not_recover(
    measured: RegionResult, art: GainsArtifact, vehicle: VehicleParams, paper_case: TrimCase,
) -> None:
    (pt,) = measured.points
    neg, pos = pt.axes["alpha_deg"]
    assert 0.0 < pos < measured.max_offsets["alpha_deg"] and neg < 0.0
    offs = np.concatenate([_one_axis("alpha_deg", pos), _one_axis("alpha_deg", 1.3 * pos),
                           _one_axis("alpha_deg", 1.3 * neg)], axis=1)
    (out,) = fly(art, vehicle, [paper_case], [offs], RULE)
    assert out.recovered.tolist() == [True, False, False]


def test_seeds_enter_the_brackets(
    measured: RegionResult, art: GainsArtifact, vehicle: VehicleParams, paper_case: TrimCase,
) -> None:
    """A seed known to recover becomes the reported value; one known to fail becomes the failing end."""
    (pt,) = measured.points
    pos, fail = pt.axes["alpha_deg"][1], pt.failing["alpha_deg"][1]
    assert fail is not None
    (ok,) = measure_roa(art, vehicle, [paper_case], rule=RULE, iterations=0, seeds={"alpha_deg": pos}).points
    assert ok.axes["alpha_deg"][1] == pos and ok.failing["alpha_deg"][1] == measured.max_offsets["alpha_deg"]
    (ko,) = measure_roa(art, vehicle, [paper_case], rule=RULE, iterations=0, seeds={"alpha_deg": fail}).points
    assert ko.failing["alpha_deg"][1] == fail
    assert ko.axes["alpha_deg"][1] == pytest.approx(1e-4 * measured.max_offsets["alpha_deg"])  # the floor
    assert ko.axes["theta_deg"] == ok.axes["theta_deg"]  # other axes unaffected by the seed


def test_departed_columns_are_frozen_and_the_batch_goes_on(
    art: GainsArtifact, vehicle: VehicleParams, paper_case: TrimCase,
) -> None:
    """Huge offsets depart (no exception, no NaN leaking into the other columns); the trim recovers."""
    offs = np.concatenate([_one_axis("alpha_deg", 0.0), _one_axis("alpha_deg", 4.0), _one_axis("theta_deg", -4.0),
                           _one_axis("altitude_ft", 5000.0)], axis=1)
    mid = trim_case(vehicle, 9000.0, 87500.0)
    out_paper, out_mid = fly(art, vehicle, [paper_case, mid], [offs, offs[:, :1]], RecoveryRule(horizon_s=60.0))
    assert out_paper.departed.tolist() == [False, True, True, True]
    assert out_paper.status.tolist() == [STATUS_RECOVERS] + [STATUS_DEPARTS] * 3
    assert np.isnan(out_paper.altitude_error_ft[1:]).all()
    assert abs(out_paper.altitude_error_ft[0]) <= 1.0 and abs(out_paper.velocity_error_ftps[0]) <= 0.1
    assert out_mid.recovered.tolist() == [True]
    assert out_paper.clipped[1:].all()  # a departing flight saturated an input first


def test_certified_inside_measured_checks_every_axis_side_and_point(paper_case: TrimCase) -> None:
    axes = {"alpha_deg": (-0.2, 0.1), "theta_deg": (-0.3, 0.3), "q_degps": (-5.0, 4.0),
            "altitude_ft": (-50.0, 90.0), "velocity_ftps": (-6.0, 7.0)}
    ok = PointRegion(paper_case, True, axes, {k: (None, None) for k in AXES})
    res = RegionResult([ok, ok], RULE, {}, 0, 1)
    box = {"alpha_deg": 0.1, "theta_deg": 0.1, "q_degps": 0.2, "altitude_ft": 20.0, "velocity_ftps": 5.0}
    assert certified_inside_measured(res, box)
    for key, side in (("alpha_deg", 1), ("velocity_ftps", 0), ("altitude_ft", 0)):
        shrunk = dict(axes)
        lo, hi = shrunk[key]
        shrunk[key] = (lo, box[key] * 0.99) if side else (-box[key] * 0.99, hi)
        bad = PointRegion(paper_case, True, shrunk, ok.failing)
        assert not certified_inside_measured(RegionResult([ok, bad], RULE, {}, 0, 1), box), key


def test_box_boundary_samples_are_the_vertices_and_face_centres() -> None:
    box = {"alpha_deg": 0.1, "theta_deg": 0.2, "q_degps": 0.3, "altitude_ft": 4.0, "velocity_ftps": 5.0}
    s = box_boundary_samples(box)
    half = np.array([box[k] for k in AXES])
    assert s.shape == (5, 42)
    verts, faces = s[:, :32], s[:, 32:]
    assert np.array_equal(np.abs(verts), np.repeat(half[:, None], 32, axis=1))
    assert len({tuple(v) for v in verts.T}) == 32
    assert np.array_equal(np.abs(faces).sum(axis=0), np.repeat(half, 2))
    assert (np.count_nonzero(faces, axis=0) == 1).all()


def test_boundary_flights_report_clipping(art: GainsArtifact, vehicle: VehicleParams, paper_case: TrimCase) -> None:
    rule = RecoveryRule(horizon_s=5.0)
    tiny = {"alpha_deg": 1e-4, "theta_deg": 1e-4, "q_degps": 1e-4, "altitude_ft": 1e-3, "velocity_ftps": 1e-3}
    huge = {"alpha_deg": 4.0, "theta_deg": 4.0, "q_degps": 20.0, "altitude_ft": 5000.0, "velocity_ftps": 300.0}
    (small,) = fly_certified_boundary(art, vehicle, [paper_case], box=tiny, rule=rule)
    (large,) = fly_certified_boundary(art, vehicle, [paper_case], box=huge, rule=rule)
    assert small.offsets.shape == (5, 42)
    assert not small.any_clipped and not small.outcome.departed.any()
    # from the huge box every flight clips an input or departs (a few depart within the first
    # control periods, before any command reaches a limit), and most clip
    out = large.outcome
    assert large.any_clipped and (out.clipped | out.departed).all() and out.clipped.mean() > 0.8


def test_the_certified_box_boundary_flies_without_clipping(
    artifacts: dict[str, Path], vehicle: VehicleParams,
) -> None:
    """The certified box of a saturation-aware design: no input clipped, no departure, at every trim."""
    candidates = [load_artifact(p) for p in artifacts.values()]
    with_region = [a for a in candidates if getattr(a, "certified_region", None) is not None]
    if not with_region:
        pytest.skip("this synthesis writes no certified_region")
    a = with_region[0]
    flights = fly_certified_boundary(a, vehicle, rule=RecoveryRule(horizon_s=10.0))
    assert len(flights) == a.partitions.n_modes + 1
    for f in flights:
        assert not f.any_clipped, f.case.label
        assert not f.outcome.departed.any(), f.case.label


def test_map_classifies_and_is_drawn_with_the_box(
    measured: RegionResult, art: GainsArtifact, vehicle: VehicleParams, paper_case: TrimCase, tmp_path: Path,
) -> None:
    (pt,) = measured.points
    wa = 3.0 * max(-pt.axes["alpha_deg"][0], pt.axes["alpha_deg"][1])
    wh = 3.0 * max(-pt.axes["altitude_ft"][0], pt.axes["altitude_ft"][1])
    m = roa_map(art, vehicle, paper_case, alpha_half_width_deg=wa, altitude_half_width_ft=wh, n_points=5, rule=RULE)
    assert m.status.shape == (5, 5)
    assert m.status[2, 2] == STATUS_RECOVERS  # the trim
    assert m.status[2, 0] != STATUS_RECOVERS and m.status[2, 4] != STATUS_RECOVERS  # 3x the alpha extent
    assert m.status[0, 2] != STATUS_RECOVERS and m.status[4, 2] != STATUS_RECOVERS  # 3x the altitude extent
    assert sum(m.counts().values()) == 25
    box = {k: 0.5 * min(-pt.axes[k][0], pt.axes[k][1]) for k in AXES}
    png = plot_roa_map(m, tmp_path / "sub" / "map.png", box=box, measured=pt)
    assert png.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"


def test_cli_json(artifacts: dict[str, Path], tmp_path: Path) -> None:
    path = artifacts["sector"]
    res = _hsv("design", "roa", "--artifact", str(path), "--horizon", "5", "--iterations", "1",
               "--map-points", "3", "--out", str(tmp_path / "maps"), "--json", cwd=tmp_path)
    assert res.returncode == 0, res.stderr
    doc = json.loads(res.stdout)
    assert set(doc) == JSON_KEYS
    art = load_artifact(path)
    assert doc["method"] == "arbitrary"
    assert len(doc["points"]) == art.partitions.n_modes + 1
    for p in doc["points"]:
        assert set(p) == {"velocity_ftps", "altitude_ft", "axes"}
        assert list(p["axes"]) == list(AXES)
        for neg, pos in p["axes"].values():
            assert neg <= 0.0 <= pos
    assert doc["points"][-1]["velocity_ftps"] == 8400.0 and doc["points"][-1]["altitude_ft"] == 85500.0
    region = art.certified_region
    assert region is not None and doc["certified_region"]["certificate"] == "sector"
    scale = doc["certified_region"]["box_scale"]
    assert doc["certified_box"] == pytest.approx({k: v * scale for k, v in region.box.items()})
    assert isinstance(doc["certified_inside_measured"], bool)
    # the boundary flown at the four trims and the envelope's four corners, 42 points each
    assert [b["flights"] for b in doc["certified_boundary"]] == [42] * 8
    assert doc["certified_boundary_recovered"] == all(b["recovered"] == 42 for b in doc["certified_boundary"])
    assert "|alpha - alpha_trim| > 5 deg" in doc["rule"] and "after 5 s" in doc["rule"]
    assert Path(doc["map_png"]).read_bytes()[:4] == b"\x89PNG"
    assert doc["wall_s"] > 0
    assert "[roa] run 2/2" in res.stderr  # progress on stderr


def test_cli_table_without_map(artifacts: dict[str, Path], tmp_path: Path) -> None:
    res = _hsv("design", "roa", "--artifact", str(artifacts["plain"]), "--horizon", "2", "--iterations", "0",
               "--map-points", "0", "--out", str(tmp_path), cwd=tmp_path)
    assert res.returncode == 0, res.stderr
    assert "paper initial point: V = 8400 ft/s, H = 85500 ft" in res.stdout
    assert "alpha (deg)" in res.stdout and "V (ft/s)" in res.stdout
    assert not list(tmp_path.glob("*.png"))


@pytest.mark.parametrize("case", ["corrupt", "missing", "bad_vehicle", "map_points"])
def test_cli_errors_exit_2_with_one_line(case: str, artifacts: dict[str, Path], tmp_path: Path) -> None:
    args = ["--artifact", str(artifacts["plain"])]
    if case == "corrupt":
        bad = tmp_path / "gains.json"
        bad.write_text(artifacts["plain"].read_text()[:500])
        args = ["--artifact", str(bad)]
    elif case == "missing":
        args = ["--artifact", str(tmp_path / "nope.json")]
    elif case == "bad_vehicle":
        veh = tmp_path / "veh.toml"
        veh.write_text("mass_slug_per_ft = 'heavy'\n")
        args += ["--vehicle", str(veh)]
    else:
        args += ["--map-points", "1"]
    res = _hsv("design", "roa", *args, "--json", cwd=tmp_path, timeout=60.0)
    assert res.returncode == 2, res.stderr
    lines = res.stderr.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith("hsv: error:"), res.stderr
    assert res.stdout == ""


@pytest.mark.parametrize("method", ["pdt", "lpv"])
def test_default_designs_recover_from_the_required_offsets(gains_artifacts: dict[str, Path], vehicle: VehicleParams,
                                                          method: str) -> None:
    """The shipped default designs fly the hard cases of the required set for real (150 s rule).

    The 1 deg dive (alpha +1 or theta -1 deg: the elevator's nose-down headroom is the limit), H -200 ft
    and V +50 ft/s, at the paper's point and the centre of the high band.
    """
    from hsv.roa.flight import REQUIRED_BOX

    a = load_artifact(gains_artifacts[method], expected_vehicle_sha256=vehicle.sha256())
    offs = np.concatenate([_one_axis("alpha_deg", REQUIRED_BOX["alpha_deg"]),
                           _one_axis("theta_deg", -REQUIRED_BOX["theta_deg"]),
                           _one_axis("altitude_ft", -REQUIRED_BOX["altitude_ft"]),
                           _one_axis("velocity_ftps", REQUIRED_BOX["velocity_ftps"])], axis=1)
    cases = [trim_case(vehicle, 8400.0, 85500.0, "paper"), trim_case(vehicle, 9533.33, 87500.0, "high")]
    outs = fly(a, vehicle, cases, [offs, offs], RecoveryRule())
    for out in outs:
        assert out.recovered.all(), (out.status, out.altitude_error_ft, out.velocity_error_ftps)
