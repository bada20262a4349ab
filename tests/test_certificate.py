"""The numpy certificate check: it re-certifies the stored designs and flips just past a bound."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from design.certificate import check_certificate
from design.lmi_problem import LMIData, PoleRegion
from design.problem import FLEX
from interfaces.artifact import GainsArtifact, load_artifact


def _data(art: GainsArtifact) -> tuple[LMIData, PoleRegion]:
    c = art.certificate
    data = LMIData(a=c.a, b=c.b[0, 0], b1=c.b1, c=c.c[0, 0], alpha=art.alpha, mu=art.mu, common_x=c.common_x)
    return data, PoleRegion(**art.diagnostics.settings["pole_region"])


@pytest.mark.parametrize("method", ["pdt", "mpdt", "arbitrary", "lpv"])
def test_stored_certificate_rechecks_and_matches_the_gains(gains_artifacts: dict[str, Path], method: str) -> None:
    art = load_artifact(gains_artifacts[method])
    data, region = _data(art)
    cert = art.certificate
    rep = check_certificate(data, cert.x, cert.w, art.gamma0**2, pole_region=region, interior_samples=50, seed=7)
    assert rep.passed, rep.failures
    assert rep.min_margin < 0 and cert.min_margin < 0
    assert rep.interior_max_eig is not None and rep.interior_max_eig < 0
    # K_phys = W X^-1 T^-1 (the artifact's scaling maps solver to physical coordinates)
    t_inv = np.linalg.inv(cert.scaling)
    for i in range(art.n_modes):
        for k in range(6):
            k_phys = cert.w[i, k] @ np.linalg.inv(cert.x[i]) @ t_inv
            np.testing.assert_allclose(art.gains(i)[k], k_phys, rtol=1e-9, atol=1e-12 * np.abs(k_phys).max())
            # physical closed loop at the vertex: stable, flexible modes left where they are
            a_phys = cert.scaling @ cert.a[i, k] @ t_inv
            b_phys = cert.scaling @ cert.b[i, k]
            ev = np.linalg.eigvals(a_phys + b_phys @ art.gains(i)[k])
            # the pole region the gains were designed in: the settings' (two-step formulations) or,
            # for a sector schedule, its innermost level's half-plane (the artifact's gains)
            bound = region.max_real_part if art.schedule is None else art.schedule.levels[-1].pole_max_real
            assert bound is not None and ev.real.max() < bound
            flex_open = np.linalg.eigvals(a_phys[np.ix_(FLEX, FLEX)])
            for lam in flex_open:
                assert np.min(np.abs(ev - lam)) < 1e-6 * abs(lam)
    assert np.all(art.gains_physical[:, :, :, list(FLEX)] == 0.0)


def test_check_rejects_a_solution_just_past_feasibility(gains_artifacts: dict[str, Path]) -> None:
    art = load_artifact(gains_artifacts["lpv"])
    data, region = _data(art)
    x, w, g = art.certificate.x, art.certificate.w, art.gamma0**2

    def lmi_worst(gg: float) -> float:
        return float(check_certificate(data, x, w, gg, pole_region=region).lmi_max_eig.max())

    assert lmi_worst(g) < 0
    lo, hi = 0.5 * g, g  # the vertex LMI fails at lo, holds at hi
    assert lmi_worst(lo) > 0
    for _ in range(60):
        mid = 0.5 * (lo + hi)
        lo, hi = (mid, hi) if lmi_worst(mid) > 0 else (lo, mid)
    g_crit = hi
    assert check_certificate(data, x, w, g_crit * (1 + 1e-6), pole_region=region).passed
    bad = check_certificate(data, x, w, g_crit * (1 - 1e-6), pole_region=region)
    assert not bad.passed and bad.min_margin > 0
    assert any("LMI (15)/(17) fails" in f for f in bad.failures)


def test_check_rejects_a_broken_coupling(gains_artifacts: dict[str, Path]) -> None:
    art = load_artifact(gains_artifacts["pdt"])
    data, region = _data(art)
    x = art.certificate.x.copy()
    g = art.gamma0**2
    # X_1 <= mu X_0 with mu = 1.65: scale X_1 up until the coupling just breaks
    eig = np.linalg.eigvals(np.linalg.solve(x[0], x[1])).real.max()
    t_crit = 1.65 / eig
    x_bad = x.copy()
    x_bad[1] = x[1] * t_crit * (1 + 1e-3)
    rep = check_certificate(data, x_bad, art.certificate.w, g, pole_region=region)
    assert not rep.passed and any("coupling" in f for f in rep.failures)
