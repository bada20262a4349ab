"""The LMI builder on problems with known answers, and infeasibility reported as such."""

from __future__ import annotations

import numpy as np
import pytest

from design.lmi import solve_lmi
from design.lmi_problem import LMIData, LMIInfeasible, PoleRegion, SolverOptions
from design.lpv import LPVModel
from design.synthesis import SynthesisError, default_settings, synthesize
from interfaces.partitions import PartitionSet
from plant_sim.params import VehicleParams


def _hinf_norm_hamiltonian(a: np.ndarray, b: np.ndarray, c: np.ndarray) -> float:
    """||C (sI - A)^-1 B||_inf by bisection on the Hamiltonian test (D = 0, A stable).

    gamma > ||G||_inf iff [[A, B B^T / gamma^2], [-C^T C, -A^T]] has no imaginary eigenvalue.
    """
    def has_imag_eig(gamma: float) -> bool:
        h = np.block([[a, b @ b.T / gamma**2], [-c.T @ c, -a.T]])
        ev = np.linalg.eigvals(h)
        return bool(np.any(np.abs(ev.real) < 1e-9 * max(1.0, float(np.abs(ev).max()))))

    w = np.logspace(-3, 3, 2000)
    sweep = max(np.linalg.norm(c @ np.linalg.solve(1j * wk * np.eye(len(a)) - a, b), 2) for wk in w)
    lo, hi = 0.999 * sweep, 2.0 * sweep + 1.0
    assert has_imag_eig(lo) and not has_imag_eig(hi)
    for _ in range(80):
        mid = 0.5 * (lo + hi)
        lo, hi = (mid, hi) if has_imag_eig(mid) else (lo, mid)
    return hi


@pytest.mark.parametrize("structured", [True, False])  # maximise 1/g on 4 x 4 blocks, or minimise g on 6 x 6
def test_bounded_real_lemma_matches_the_hamiltonian_hinf_norm(structured: bool) -> None:
    # a lightly damped stable system with two disturbances and two outputs
    a = np.array([[-0.2, 3.0, 0.0], [-3.0, -0.2, 1.0], [0.0, 0.0, -1.5]])
    b1 = np.array([[1.0, 0.0], [0.0, 0.5], [1.0, 1.0]])
    c = np.array([[1.0, 0.0, 0.0], [0.0, 0.0, 2.0]])
    reference = _hinf_norm_hamiltonian(a, b1, c)
    data = LMIData(a=a[None, None], b=np.zeros((3, 1)), b1=b1, c=c, alpha=(0.0,), mu=(1.0,), common_x=True)
    opts = SolverOptions(margin=1e-10, tol_gap=1e-10, tol_feas=1e-10)
    sol = solve_lmi(data, objective="gamma", options=opts, structured=structured)
    assert sol.gamma0 == pytest.approx(reference, rel=1e-4)
    assert reference > 1.0  # the test is not trivial: a resonance above unity gain


def test_uncontrollable_unstable_mode_is_reported_infeasible() -> None:
    a = np.diag([0.5, -1.0, -2.0])  # the first mode is unstable and not reachable from b
    data = LMIData(
        a=a[None, None], b=np.array([[0.0], [1.0], [1.0]]), b1=np.ones((3, 1)), c=np.eye(3)[:1],
        alpha=(0.0,), mu=(1.0,), common_x=True,
    )
    with pytest.raises(LMIInfeasible, match="infeasible"):
        solve_lmi(data, objective="gamma")


def test_synthesis_with_an_unreachable_pole_region_is_infeasible_not_a_crash(
    vehicle: VehicleParams, lpv_model: LPVModel, partitions: PartitionSet,
) -> None:
    # Re(s) < -0.5 would need the flexible mode at -0.42 +- 21.2j to move, which the
    # gains cannot do (they are zero on the flexible states): infeasible
    s = default_settings("lpv", formulation="paper", pole_region=PoleRegion(max_real_part=-0.5))
    with pytest.raises(SynthesisError, match="infeasible"):
        synthesize(vehicle=vehicle, partitions=partitions, settings=s, lpv=lpv_model)
