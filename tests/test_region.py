"""The region formulation (saturation-free box): the certified box, the input bound and the budget file.

Every certified quantity is re-derived here from the artifact alone, in physical coordinates,
with numpy eigenvalues (never the solver's word), and the certified box is flown on the
nonlinear plant.
"""

from __future__ import annotations

import dataclasses
import itertools
import math
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from design.budget import BOX_AXES, BudgetFileError, RegionBudget, load_budget
from design.lmi import solve_lmi
from design.lmi_problem import LMIInfeasible, SolverOptions
from design.lpv import LPVModel
from design.problem import RIGID, SOLVER_BALANCE, STATE_SCALE, envelope_partition_set, fit_trim_table, input_headroom
from design.synthesis import SynthesisResult, default_settings, synthesize
from design.two_step import two_step_data
from interfaces.artifact import IDX_XU, GainsArtifact, InputLimits, load_artifact, save_artifact
from interfaces.partitions import PartitionSet
from plant_sim.params import VehicleParams

ROOT = Path(__file__).resolve().parents[1]
EXAMPLE = ROOT / "design" / "data" / "budget_example.toml"


@pytest.fixture(scope="module")
def region_design(vehicle: VehicleParams, partitions: PartitionSet, lpv_model: LPVModel) -> SynthesisResult:
    """Arbitrary switching (one X over three modes) under the shipped example budget."""
    budget, pole = load_budget(EXAMPLE)
    assert pole is not None
    s = default_settings("arbitrary", partitions.n_modes, formulation="region", region=budget, pole_region=pole,
                         interior_samples=20)
    return synthesize(vehicle=vehicle, partitions=partitions, settings=s, lpv=lpv_model)


def _physical_p(art: GainsArtifact, mode: int) -> np.ndarray:
    t = art.certificate.scaling
    return np.linalg.inv(t @ art.certificate.x[mode] @ t.T)


def _box_vertices(box: dict[str, float]) -> np.ndarray:
    out = []
    for signs in itertools.product((-1.0, 1.0), repeat=len(BOX_AXES)):
        v = np.zeros(15)
        for (key, idx, unit), sgn in zip(BOX_AXES, signs, strict=True):
            v[idx] = sgn * box[key] * unit
        out.append(v)
    return np.array(out)


def test_box_inside_the_ellipsoid_and_inputs_within_the_headroom(region_design: SynthesisResult) -> None:
    art = region_design.artifact
    reg = art.certified_region
    assert reg is not None and region_design.report.passed
    assert reg.box == {"alpha_deg": 0.01, "theta_deg": 0.01, "q_degps": 0.03, "altitude_ft": 1.5, "velocity_ftps": 0.6}
    verts = _box_vertices(reg.box)
    lim = art.input_limits
    for i in range(art.n_modes):
        p = _physical_p(art, i)
        # every one of the 32 box vertices (both signs) in {x' P_i x <= level box_level_i}
        assert np.max(np.einsum("vi,ij,vj->v", verts, p, verts)) <= reg.level * reg.box_level[i] * (1 + 1e-9)
        # max |u_j| over {x' P_i x <= level} = sqrt(level c_j P_i^-1 c_j'), u_j = filter output
        p_inv = np.linalg.inv(p)
        for j in range(2):
            reach = math.sqrt(reg.level * p_inv[IDX_XU + 2 * j, IDX_XU + 2 * j])
            assert reach <= reg.input_bound[i, j] * (1 + 1e-9)
        # the bound leaves the limits alone at every trim of the mode (headroom 0.8)
        assert np.all(reg.input_bound[i] < np.array([lim.phi_max - lim.phi_min, lim.delta_e_max_rad]) / 2)


def test_the_level_set_is_invariant_at_every_vertex(region_design: SynthesisResult) -> None:
    """d = 0: P (A + B K) + (A + B K)' P <= 0 at every vertex of every mode, physical coordinates."""
    art = region_design.artifact
    cert = art.certificate
    t, t_inv = cert.scaling, np.linalg.inv(cert.scaling)
    for i in range(art.n_modes):
        p = _physical_p(art, i)
        for k in range(6):
            acl = t @ cert.a[i, k] @ t_inv + t @ cert.b[i, k] @ art.gains(i)[k]
            lyap = p @ acl + acl.T @ p
            lam = np.linalg.eigvalsh(0.5 * (lyap + lyap.T))
            assert lam[-1] <= 1e-9 * np.abs(lam).max()


def test_certificate_refuses_a_level_the_box_does_not_fit(region_design: SynthesisResult, vehicle: VehicleParams,
                                                         partitions: PartitionSet, lpv_model: LPVModel) -> None:
    from design.augment import augment_polytope
    from design.certificate import check_certificate
    from design.polytope import build_polytopes

    art = region_design.artifact
    reg = art.certified_region
    assert reg is not None
    s = default_settings("arbitrary", 3, formulation="region", region=load_budget(EXAMPLE)[0])
    scale = np.array(STATE_SCALE) * np.array(SOLVER_BALANCE)
    tt = fit_trim_table(lpv_model)
    head = np.array([input_headroom(tt, p.domain, art.input_limits) for p in partitions.partitions])
    data = two_step_data([augment_polytope(p) for p in build_polytopes(lpv_model, partitions)], scale, s, head)
    x, w, g = art.certificate.x, art.certificate.w, art.gamma0**2
    ok = check_certificate(data, x, w, g, region_sigma=1.0 / reg.level)
    assert ok.passed and ok.box_min_eig > 0 and ok.input_use < 1
    # the levels between which the certificate holds, from the physical P alone: the box needs
    # rho >= max v' P v / box_level, the inputs rho <= min u_j^2 / (c_j P^-1 c_j')
    verts = _box_vertices(reg.box)
    rho_box = max(float(np.max(np.einsum("vi,ij,vj->v", verts, _physical_p(art, i), verts))) / reg.box_level[i]
                  for i in range(art.n_modes))
    rho_in = min(float(reg.input_bound[i, j]) ** 2 / float(np.linalg.inv(_physical_p(art, i))[IDX_XU + 2 * j,
                                                                                          IDX_XU + 2 * j])
                 for i in range(art.n_modes) for j in range(2))
    assert rho_box <= reg.level <= rho_in
    small = check_certificate(data, x, w, g, region_sigma=1.0 / (0.98 * rho_box))
    assert not small.passed and small.box_min_eig < 0
    large = check_certificate(data, x, w, g, region_sigma=1.0 / (1.02 * rho_in))
    assert not large.passed and large.input_use > 1


def test_region_round_trips_through_the_artifact(region_design: SynthesisResult, tmp_path: Path) -> None:
    art = region_design.artifact
    back = load_artifact(save_artifact(art, tmp_path / "g.json"))
    assert back.certified_region is not None and art.certified_region is not None
    assert back.certified_region.to_json() == art.certified_region.to_json()
    assert region_design.summary()["certified_region"]["box"]["alpha_deg"] == 0.01


def test_certified_box_flies_the_nonlinear_plant_without_clipping(region_design: SynthesisResult,
                                                                 vehicle: VehicleParams) -> None:
    from design.trim import trim
    from hsv.batch_controller import BatchSwitchedLPVController
    from plant_sim.compiled import BatchRK4

    art = region_design.artifact
    reg = art.certified_region
    assert reg is not None
    lim = art.input_limits
    for v0, h0 in ((8466.67, 87500.0), (9533.33, 86000.0)):
        x_trim = np.array(trim(vehicle, v0, h0).state)
        offsets = _box_vertices(reg.box)[:, :9]
        x = x_trim[:, None] + offsets.T
        ctrl = BatchSwitchedLPVController(art, x.shape[1])
        ctrl.reset(0.0, x, h0, v0)
        rk = BatchRK4(vehicle)
        lo = np.array([[lim.phi_min], [lim.delta_e_min_rad]])
        hi = np.array([[lim.phi_max], [lim.delta_e_max_rad]])
        for k in range(3000):                       # 30 s
            u = ctrl.step(k * 0.01, x)
            assert np.all((u > lo) & (u < hi)), f"input clipped at t = {k * 0.01:.2f} s from the certified box"
            for _ in range(10):
                x = rk.step(x, u, 1e-3)
        # and it is recovering: alpha back within the box's own alpha half-width of the trim
        assert np.max(np.abs(x[2] - x_trim[2])) < math.radians(reg.box["alpha_deg"])


def test_direct_and_cvxpy_modellers_agree_with_a_region(vehicle: VehicleParams, partitions: PartitionSet,
                                                       lpv_model: LPVModel) -> None:
    """The region LMIs written as conic data and modelled in cvxpy: the same gamma0 and level (LPV, one mode)."""
    from design.augment import augment_polytope
    from design.cascade import rigid_data
    from design.polytope import build_polytope

    budget, pole = load_budget(EXAMPLE)
    s = default_settings("lpv", 1, formulation="region", region=budget, pole_region=pole)
    env = envelope_partition_set(partitions)
    scale = np.array(STATE_SCALE) * np.array(SOLVER_BALANCE)
    head = np.array([input_headroom(fit_trim_table(lpv_model), env.partitions[0].domain,
                                    load_artifact_limits(vehicle))])
    full = two_step_data([augment_polytope(build_polytope(lpv_model, env.partitions[0]))], scale, s, head)
    data = rigid_data(full, RIGID)
    sols = [solve_lmi(data, objective="gamma", pole_region=pole,
                      options=SolverOptions(modeller=mod, tol_gap=1e-7, tol_feas=1e-7)) for mod in ("direct", "cvxpy")]
    assert sols[0].gamma0 == pytest.approx(sols[1].gamma0, rel=2e-3)
    assert sols[0].sigma is not None and sols[1].sigma is not None
    assert sols[0].sigma == pytest.approx(sols[1].sigma, rel=5e-2)
    # and a box no linear feedback can hold inside the headroom is reported infeasible
    huge = dataclasses.replace(budget, alpha_deg=5.0, theta_deg=5.0, velocity_ftps=300.0)
    bad = rigid_data(two_step_data([augment_polytope(build_polytope(lpv_model, env.partitions[0]))], scale,
                               dataclasses.replace(s, region=huge), head), RIGID)
    with pytest.raises(LMIInfeasible):
        solve_lmi(bad, objective="gamma", pole_region=pole)


def load_artifact_limits(vehicle: VehicleParams) -> InputLimits:
    """The vehicle's input limits in the artifact's form."""
    return InputLimits(vehicle.phi_min, vehicle.phi_max, vehicle.delta_e_min_rad, vehicle.delta_e_max_rad)


@pytest.mark.parametrize(("text", "needle"), [
    ("[box]\nalpha_deg = 'x'\n", "finite number"),
    ("[box]\nbeta_deg = 1.0\n", "no key 'beta_deg'"),
    ("[gains]\nx = 1\n", "unknown table [gains]"),
    ("[inputs]\nheadroom_fraction = 1.5\n", "headroom_fraction must be in (0, 1]"),
    ("[pole_region]\nmax_real_part = 0.1\n", "must be negative"),
    ("[box\n", "not a readable TOML"),
])
def test_bad_budget_files_are_refused_by_name(tmp_path: Path, text: str, needle: str) -> None:
    f = tmp_path / "b.toml"
    f.write_text(text)
    with pytest.raises(BudgetFileError, match=None) as info:
        load_budget(f)
    assert needle in str(info.value) and str(f) in str(info.value)


def test_synthesize_cli_refuses_a_bad_budget_and_writes_nothing(tmp_path: Path) -> None:
    f = tmp_path / "b.toml"
    f.write_text("[box]\nalpha_deg = -1.0\n")
    out = tmp_path / "g.json"
    # a file without a [sector] table is the region formulation's
    r = subprocess.run([sys.executable, "-c", "from hsv.cli import main; raise SystemExit(main())", "design",
                        "synthesize", "--method", "lpv", "--budget", str(f), "--out", str(out)],
                       capture_output=True, text=True, cwd=ROOT, timeout=120)
    assert r.returncode == 2, r.stderr
    assert "alpha_deg must be finite and >= 0" in r.stderr and not out.exists()


def test_region_budget_rejects_nonsense() -> None:
    with pytest.raises(ValueError, match="elevator_share"):
        RegionBudget(elevator_share=0.0)
    with pytest.raises(ValueError, match="velocity_ftps"):
        RegionBudget(velocity_ftps=math.nan)
