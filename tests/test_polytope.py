"""Partitions and tensor-product polytopes (paper eq. 4; MODEL.md section 2, steps 4-5)."""

from __future__ import annotations

import itertools

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from design.lpv import LPVModel
from design.polytope import PartitionPolytope, approximation_errors, hosvd_singular_values
from interfaces.partitions import PartitionSet
from interfaces.weights import N_VERTICES, PolytopeDomain, bernstein_weights, polytope_weights

DOMAIN = PolytopeDomain(8683.3, 9316.7, 85000.0, 90000.0)


@settings(max_examples=300, deadline=None)
@given(st.floats(7000.0, 11000.0), st.floats(80000.0, 95000.0))
def test_weights_are_convex_everywhere(v: float, h: float) -> None:
    lam = polytope_weights(DOMAIN, v, h)
    assert lam.shape == (N_VERTICES,)
    assert np.all(lam >= 0.0)
    assert lam.sum() == pytest.approx(1.0, abs=1e-14)


@settings(max_examples=200, deadline=None)
@given(st.floats(0.0, 1.0), st.floats(0.0, 1.0))
def test_bernstein_weights_reproduce_the_fit_basis(t: float, s: float) -> None:
    # the Bernstein weights reproduce 1, t, t^2, s, t s: the paper's fit form is exact in this basis
    lam = bernstein_weights(t, s)
    tk = np.array([0.0, 0.0, 0.5, 0.5, 1.0, 1.0])  # Bezier abscissae of t (degree 2), k = 2 i + j
    sk = np.array([0.0, 1.0, 0.0, 1.0, 0.0, 1.0])
    assert lam @ tk == pytest.approx(t, abs=1e-14)
    assert lam @ sk == pytest.approx(s, abs=1e-14)
    assert lam @ (tk * sk) == pytest.approx(t * s, abs=1e-14)


def test_partitions_default(partitions: PartitionSet) -> None:
    assert partitions.n_modes == 3
    cores = [p.core for p in partitions.partitions]
    assert cores[0].velocity_lo_ftps == 8200.0 and cores[-1].velocity_hi_ftps == 9800.0
    for left, right in itertools.pairwise(cores):
        assert left.velocity_hi_ftps == right.velocity_lo_ftps
    mid = partitions.partitions[1]
    assert mid.domain.velocity_lo_ftps == pytest.approx(mid.core.velocity_lo_ftps - partitions.overlap_ftps)
    assert mid.domain.velocity_hi_ftps == pytest.approx(mid.core.velocity_hi_ftps + partitions.overlap_ftps)
    assert partitions.partitions[0].domain.velocity_lo_ftps == 8200.0  # clipped to the envelope
    assert partitions.mode_of(8300.0, 86000.0) == 0 and partitions.mode_of(9700.0, 89000.0) == 2


def test_polytopes_reproduce_the_fit_exactly(lpv_model: LPVModel, polytopes: list[PartitionPolytope]) -> None:
    rng = np.random.default_rng(3)
    for poly in polytopes:
        d = poly.partition.domain
        assert poly.a.shape == (N_VERTICES, 9, 9) and poly.b.shape == (N_VERTICES, 9, 2)
        for _ in range(50):
            v = rng.uniform(d.velocity_lo_ftps, d.velocity_hi_ftps)
            h = rng.uniform(d.altitude_lo_ft, d.altitude_hi_ft)
            pa, pb = poly.evaluate(v, h)
            fa, fb = lpv_model.evaluate(v, h)
            np.testing.assert_allclose(pa, fa, rtol=1e-9, atol=1e-12 * np.abs(fa).max())
            np.testing.assert_allclose(pb, fb, rtol=1e-9, atol=1e-12 * np.abs(fb).max())
        # the corner vertices are the fit at the domain's corners (Bezier end-point interpolation)
        for k, (v, h) in ((0, (d.velocity_lo_ftps, d.altitude_lo_ft)), (5, (d.velocity_hi_ftps, d.altitude_hi_ft))):
            fa, _ = lpv_model.evaluate(v, h)
            np.testing.assert_allclose(poly.a[k], fa, rtol=1e-9, atol=1e-12 * np.abs(fa).max())
        err = approximation_errors(lpv_model, poly, n_random=100)
        assert err["vs_fit"] < 1e-12
        assert err["vs_trim"] < 0.02  # bounded by the fit error


def test_hosvd_rank_is_3_by_2(lpv_model: LPVModel, partitions: PartitionSet) -> None:
    sv = hosvd_singular_values(lpv_model, partitions.partitions[0])
    vel, alt = np.array(sv["velocity"]), np.array(sv["altitude"])
    assert vel[2] > 1e-6 * vel[0] and vel[3] < 1e-12 * vel[0]  # rank 3 in V (degree 2)
    assert alt[1] > 1e-6 * alt[0] and alt[2] < 1e-12 * alt[0]  # rank 2 in H (degree 1)
