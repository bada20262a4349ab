"""The directly written conic data (ours) against the same LMIs modelled in cvxpy.

Independent reference: the cvxpy model of the *unfolded* problem (21 x 21 form of eq. 15,
minimise g directly), a different formulation of the same feasible set, solved through
cvxpy's own canonicalisation. On small, well-posed problems (no cascade, so the optimum is
attained) both must give the same gamma0 and kappa, and the direct solution must pass the
numpy certificate check.
"""

from __future__ import annotations

import numpy as np
import pytest

from design.certificate import check_certificate
from design.lmi import solve_lmi
from design.lmi_problem import FixedStates, GainBound, LMIData, PoleRegion, SolverOptions


def _data() -> LMIData:
    rng = np.random.default_rng(7)
    n, m = 4, 1
    a = np.empty((2, 2, n, n))
    for i in range(2):
        for k in range(2):
            q = rng.standard_normal((n, n))
            a[i, k] = q - (np.max(np.linalg.eigvals(q).real) + 0.3 + 0.2 * k) * np.eye(n)  # stable, distinct
    return LMIData(a=a, b=rng.standard_normal((n, m)), b1=rng.standard_normal((n, 2)), c=rng.standard_normal((1, n)),
                   alpha=(0.1, 0.2), mu=(1.5, 1.5))


@pytest.mark.parametrize("fixed", [None, FixedStates((0, 1, 3))])
def test_direct_conic_data_matches_the_cvxpy_model(fixed: FixedStates | None) -> None:
    data = _data()
    region = PoleRegion(max_real_part=-0.05, disk_radius=30.0, disk_center=1.0)
    cap = GainBound(kappa_cap=4.0, x_min=1e-2)
    opts = SolverOptions(tol_gap=1e-8, tol_feas=1e-8)
    ref_opts = SolverOptions(tol_gap=1e-8, tol_feas=1e-8, direct_solve_method=None, iterative_refinement=True)
    s1 = solve_lmi(data, objective="gamma", pole_region=region, gain_bound=cap, options=opts, fixed=fixed)
    r1 = solve_lmi(data, objective="gamma", pole_region=region, gain_bound=cap, options=ref_opts, fixed=fixed,
                   structured=False)
    assert s1.build_time_s > 0 and s1.status == "optimal"
    assert s1.gamma0 == pytest.approx(r1.gamma0, rel=1e-5)
    g2 = (1.2 * s1.gamma0) ** 2
    floor = GainBound(x_min=1e-2)
    s2 = solve_lmi(data, objective="kappa", g_fixed=g2, pole_region=region, gain_bound=floor, options=opts, fixed=fixed)
    r2 = solve_lmi(data, objective="kappa", g_fixed=g2, pole_region=region, gain_bound=floor, options=ref_opts,
                   fixed=fixed, structured=False)
    assert s2.kappa is not None and r2.kappa is not None
    assert s2.kappa == pytest.approx(r2.kappa, rel=1e-4)
    report = check_certificate(data, s2.x, s2.w, g2, pole_region=region)
    assert report.passed, report.failures
    k = s2.gains()
    for i in range(2):
        for v in range(2):
            # the gain bound K X K^T <= kappa I holds at the returned matrices
            assert np.linalg.eigvalsh(k[i, v] @ s2.x[i] @ k[i, v].T).max() <= s2.kappa * (1 + 1e-6)
            if fixed is not None:
                assert np.all(k[i, v][:, 2] == 0.0)  # no gain on the state outside ``free``
