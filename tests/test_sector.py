"""The sector-certified designs: certificates re-derived from the artifact alone, tampering, the law's levels.

The generalized sector condition (Gomes da Silva and Tarbouriech 2005) is re-derived here from the
artifact's own vertex systems with numpy eigenvalues, without the design package's checker:
for every level and the certified region, at every vertex of every mode,

    [[He(P (A + B K)), -P Bp + G' T], [*, -2 T]] < 0   and   (Cs - G)_j P^-1 (Cs - G)_j' <= u0_j^2.

Then the claims built on it: the box scale (>= 0.7 envelope-wide, >= 1.0 at the four trims), the
law's level rule in every runner, and flights of the certified boundary and of the required offsets.
"""

from __future__ import annotations

import json
import math
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from interfaces.artifact import ArtifactError, GainsArtifact, artifact_from_dict, load_artifact, to_json
from interfaces.schedule import SCHEDULE_STATES, SectorSet, select_level, select_levels
from plant_sim.params import VehicleParams

ROOT = Path(__file__).resolve().parents[1]
FILTER_OUTPUTS = (11, 13)
"""x_cl indices of f_phi, f_de: the plant input deviation the saturation clips (interfaces.artifact IDX_XU)."""


def _vertex_systems(art: GainsArtifact) -> tuple[np.ndarray, np.ndarray]:
    """(A_bar per mode and vertex, B_bar) in physical coordinates, from the stored certificate alone."""
    cert = art.certificate
    t = cert.scaling
    a = np.einsum("ij,mkjl,lp->mkip", t, cert.a, np.linalg.inv(t))
    return a, t @ cert.b[0, 0]


def _sector_eigs(art: GainsArtifact, sector: SectorSet, gains: np.ndarray) -> tuple[float, float]:
    """The largest eigenvalue of the (scaled) sector LMIs and the largest slab use, written out here."""
    a_full, b_full = _vertex_systems(art)
    r = list(SCHEDULE_STATES)
    d = sector.scale
    worst, use = -math.inf, 0.0
    for i in range(art.n_modes):
        p = sector.p[0 if sector.p.shape[0] == 1 else i]
        t = np.diag(sector.t[i])
        for k in range(6):
            a_cl = (a_full[i, k] + b_full @ gains[i, k])[np.ix_(r, r)]
            bp = np.zeros((len(r), 2))
            bp[:5] = a_full[i, k][np.ix_([0, 1, 2, 3, 4], list(FILTER_OUTPUTS))]
            g = sector.g[i, k]
            m = np.block([[p @ a_cl + a_cl.T @ p + sector.decay[i] * p, -p @ bp + g.T @ t],
                          [(-p @ bp + g.T @ t).T, -2.0 * t]])
            # congruence with diag(D^-1, T^-1/2): the sign is the LMI's, the numbers are of order one
            s = np.concatenate([1.0 / d, 1.0 / np.sqrt(sector.t[i])])
            ms = s[:, None] * m * s[None, :]
            p_s = p / np.outer(d, d)
            worst = max(worst, float(np.linalg.eigvalsh(0.5 * (ms + ms.T))[-1]) / float(np.linalg.eigvalsh(p_s)[-1]))
            cs = np.zeros((2, len(r)))
            cs[0, r.index(FILTER_OUTPUTS[0])] = cs[1, r.index(FILTER_OUTPUTS[1])] = 1.0
            rows = cs - g
            p_inv = np.linalg.inv(p)
            for j in range(2):
                use = max(use, float(rows[j] @ p_inv @ rows[j]) / float(sector.u0[i, j]) ** 2)
    return worst, use


def _required_vertices(box: dict[str, float]) -> np.ndarray:
    half = np.array([box["altitude_ft"], box["velocity_ftps"], math.radians(box["alpha_deg"]),
                     math.radians(box["theta_deg"]), math.radians(box["q_degps"])])
    out = []
    for signs in np.ndindex(2, 2, 2, 2, 2):
        v = np.zeros(len(SCHEDULE_STATES))
        v[:5] = half * (1.0 - 2.0 * np.array(signs))
        out.append(v)
    return np.array(out)


@pytest.mark.parametrize("method", ["pdt", "lpv"])
def test_sector_certificates_rederived_from_the_artifact(gains_artifacts: dict[str, Path], method: str) -> None:
    art = load_artifact(gains_artifacts[method])
    assert art.schedule is not None and art.certified_region is not None
    levels = art.schedule.levels
    for q, lv in enumerate(levels):
        worst, use = _sector_eigs(art, lv.sector, lv.gains)
        assert worst < 0 and use <= 1.0 + 1e-9, f"level {q}: {worst}, {use}"
    region = art.certified_region
    worst, use = _sector_eigs(art, region.sector, levels[0].gains)
    assert worst < 0 and use <= 1.0 + 1e-9
    # the box scale from P alone: s^2 v' P v <= 1 at all 32 vertices of the required box
    verts = _required_vertices(region.box)
    reach = max(float(np.max(np.einsum("vi,ij,vj->v", verts, p, verts))) for p in region.sector.p)
    box_scale = 1.0 / math.sqrt(region.sector.growth * reach)
    assert box_scale == pytest.approx(region.box_scale, rel=1e-9)
    assert region.box_scale >= 0.7
    assert [t["label"] for t in region.per_trim] == ["centre of low", "centre of mid", "centre of high",
                                                     "paper initial point"]
    assert all(t["box_scale"] >= 1.0 for t in region.per_trim)
    # the gains are zero on the flexible states, the artifact's gains are the innermost level's
    assert np.all(np.array([lv.gains for lv in levels])[..., [5, 6, 7, 8]] == 0.0)
    assert np.array_equal(art.gains_physical, levels[-1].gains)
    # each ladder level holds its fraction of the axes level's set: c^2 x' P_axes x <= 1 => x' P_l x <= 1
    p_axes = levels[1].sector.p[0]
    for lv in levels[2:]:
        lo = np.linalg.cholesky(p_axes)
        m = np.linalg.solve(lo, np.linalg.solve(lo, lv.sector.p[0]).T)
        assert 1.0 / math.sqrt(float(np.linalg.eigvalsh(0.5 * (m + m.T))[-1])) >= lv.fraction * (1 - 1e-9)


def test_a_tampered_artifact_is_refused(gains_artifacts: dict[str, Path], tmp_path: Path) -> None:
    """Gains changed after the design, even with a recomputed content hash: the certificates no longer hold."""
    art = load_artifact(gains_artifacts["pdt"])
    doc = to_json(art)
    doc["schedule"]["levels"][0]["gains"] = (np.array(doc["schedule"]["levels"][0]["gains"]) * 3.0).tolist()
    del doc["content_sha256"]
    import hashlib

    from interfaces.artifact_write import canonical_json  # the loader's own canonical form, to forge a valid hash

    doc["content_sha256"] = hashlib.sha256(canonical_json(doc)).hexdigest()
    with pytest.raises(ArtifactError, match="sector certificates do not hold"):
        artifact_from_dict(doc, "tampered.json")
    path = tmp_path / "tampered.json"
    path.write_text(json.dumps(doc))
    res = subprocess.run([sys.executable, "-m", "hsv", "design", "certify", "--artifact", str(path), "--json"],
                         capture_output=True, text=True, timeout=120, cwd=ROOT)
    assert res.returncode == 2 and "sector certificates do not hold" in res.stderr and res.stdout == ""


def test_certify_cli_reports_the_region(gains_artifacts: dict[str, Path]) -> None:
    res = subprocess.run([sys.executable, "-m", "hsv", "design", "certify", "--artifact",
                          str(gains_artifacts["pdt"]), "--json"], capture_output=True, text=True, timeout=300,
                         cwd=ROOT)
    assert res.returncode == 0, res.stderr
    doc = json.loads(res.stdout)
    assert {"method", "certificate", "box_scale", "axes", "per_trim", "required", "seconds"} <= set(doc)
    assert doc["method"] == "pdt" and doc["certificate"] == "sector"
    assert set(doc["axes"]) == {"alpha_deg", "theta_deg", "q_degps", "altitude_ft", "velocity_ftps"}
    assert doc["required"] == {"alpha_deg": 1.0, "theta_deg": 1.0, "q_degps": 2.0, "altitude_ft": 200.0,
                               "velocity_ftps": 50.0}
    assert [set(t) >= {"velocity_ftps", "altitude_ft", "box_scale"} for t in doc["per_trim"]] == [True] * 4
    # the analysis certifies at least what the design stored (its own P is a candidate of the analysis)
    assert doc["box_scale"] >= 0.7 and doc["box_scale"] >= 0.98 * doc["stored_box_scale"]
    assert all(t["box_scale"] >= 1.0 for t in doc["per_trim"])
    # PDT: the mode-wise P with the growth 1.65^4 was tried too, and the common P certifies more
    assert doc["box_scale_modewise_p"] is not None and doc["box_scale_modewise_p"] < doc["box_scale_common_p"]
    assert "[certify]" in res.stderr


@settings(max_examples=300, deadline=None)
@given(st.lists(st.floats(0.0, 3.0), min_size=1, max_size=8), st.data(), st.floats(0.5, 1.0))
def test_the_vectorised_level_rule_is_the_scalar_one(values: list[float], data: st.DataObject,
                                                     entry: float) -> None:
    current = data.draw(st.integers(0, len(values) - 1))
    want = select_level(values, current, entry)
    got = select_levels(np.array(values)[:, None], np.array([current]), entry)
    assert int(got[0]) == want
    # the rule: inside the active level's set, never outward; outside, the innermost set holding the state
    if values[current] <= 1.0:
        assert want >= current
    else:
        assert values[want] <= 1.0 or want == 0


def test_scalar_and_batch_controllers_fly_the_same_levels(gains_artifacts: dict[str, Path],
                                                          vehicle: VehicleParams) -> None:
    """From an alpha offset the law climbs the ladder, in the same steps in both runners."""
    from design.trim import trim
    from flight_controller.controller import SwitchedLPVController
    from hsv.batch_controller import BatchSwitchedLPVController
    from plant_sim.compiled import BatchRK4

    art = load_artifact(gains_artifacts["pdt"])
    tp = trim(vehicle, 9000.0, 87500.0)
    x = np.array(tp.state, dtype=float)
    x[2] += math.radians(0.8)
    scalar = SwitchedLPVController(art)
    batch = BatchSwitchedLPVController(art, 1)
    scalar.reset(0.0, x)
    batch.reset(0.0, x[:, None], 87500.0, 9000.0)
    rk = BatchRK4(vehicle)
    xb = x[:, None].copy()
    levels = []
    for k in range(3000):
        out = scalar.step(k * 0.01, xb[:, 0])
        u = batch.step(k * 0.01, xb)
        assert int(batch.level[0]) == out.level
        assert u[0, 0] == pytest.approx(out.phi, abs=1e-14) and u[1, 0] == pytest.approx(out.delta_e_rad, abs=1e-14)
        levels.append(out.level)
        for _ in range(10):
            xb = rk.step(xb, u, 1e-3)
    assert levels[0] < len(art.schedule.levels) - 1 if art.schedule is not None else False
    assert np.all(np.diff(levels) >= 0)  # no disturbance: the level only moves inward
    assert levels[-1] > levels[0]


def test_required_offsets_recover_fast_and_the_certified_box_recovers(gains_artifacts: dict[str, Path],
                                                                      vehicle: VehicleParams) -> None:
    """At the paper's point: each required offset alone within 5 ft and 0.5 ft/s after 60 s, and the 32
    vertices of the certified box (its box scale x the required box) within 1 ft and 0.1 ft/s after 150 s."""
    from hsv.roa.flight import AXES, REQUIRED_BOX, RecoveryRule, fly, trim_case

    art = load_artifact(gains_artifacts["mpdt"])
    case = trim_case(vehicle, 8400.0, 85500.0, "paper initial point")
    singles = np.zeros((5, 10))
    for j, key in enumerate(AXES):
        singles[j, 2 * j], singles[j, 2 * j + 1] = REQUIRED_BOX[key], -REQUIRED_BOX[key]
    (fast,) = fly(art, vehicle, [case], [singles], RecoveryRule(horizon_s=60.0, altitude_tol_ft=5.0,
                                                                velocity_tol_ftps=0.5))
    assert not fast.departed.any() and fast.settled.all(), (fast.altitude_error_ft, fast.velocity_error_ftps)
    region = art.certified_region
    assert region is not None
    half = np.array([REQUIRED_BOX[k] * region.box_scale for k in AXES])
    corners = np.array(list(np.ndindex(*(2,) * 5))).T * 2.0 - 1.0
    (box,) = fly(art, vehicle, [case], [corners * half[:, None]], RecoveryRule(horizon_s=150.0))
    assert not box.departed.any() and box.settled.all()


def test_tradeoff_cli_lists_one_function_designs_and_the_scheduled_law(gains_artifacts: dict[str, Path],
                                                                        tmp_path: Path) -> None:
    res = subprocess.run([sys.executable, "-m", "hsv", "design", "tradeoff", "--out", str(tmp_path / "t"),
                          "--artifact", str(gains_artifacts["lpv"]), "--poles=-0.02,-0.08", "--json"],
                         capture_output=True, text=True, timeout=300, cwd=ROOT)
    assert res.returncode == 0, res.stderr
    doc = json.loads(res.stdout)
    slow, fast = doc["one_function"]
    assert slow["slowest_pole_real"] < -0.02 and fast["slowest_pole_real"] < -0.08
    # one quadratic function: faster means a smaller certified box
    assert fast["box_scale"] < slow["box_scale"]
    sched = doc["scheduled"]
    # the scheduled law: the slow design's box and a pole faster than the fast one
    assert sched["levels"] == 12 and sched["box_scale"] >= 0.7 and sched["slowest_pole_real"] < -0.08
    assert (tmp_path / "t" / "tradeoff.png").read_bytes()[:4] == b"\x89PNG"
    assert json.loads((tmp_path / "t" / "tradeoff.json").read_text())["one_function"] == doc["one_function"]
