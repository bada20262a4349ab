"""The augmented tracking plant (eqs. 3, 14; MODEL.md section 3)."""

from __future__ import annotations

import numpy as np

from design.augment import actuator_filter, augment, augment_polytope, exogenous_matrix, performance_matrix
from design.polytope import PartitionPolytope
from interfaces.artifact import IDX_XE, IDX_XU, N_CL_STATES
from interfaces.state import IDX_H, IDX_V
from interfaces.weights import polytope_weights


def test_filter_is_the_papers_au_with_unity_dc_gain() -> None:
    f = actuator_filter()
    np.testing.assert_allclose(f.a_u[:2, :2], [[0.0, 1.0], [-144.0, -19.2]])
    np.testing.assert_allclose(f.a_u[2:, 2:], [[0.0, 1.0], [-144.0, -19.2]])
    dc = f.c_u @ np.linalg.solve(-f.a_u, f.b_u)  # static gain C (-A)^-1 B
    np.testing.assert_allclose(dc, np.eye(2), atol=1e-12)
    ev = np.linalg.eigvals(f.a_u)
    np.testing.assert_allclose(sorted(ev.imag), [-7.2, -7.2, 7.2, 7.2], atol=1e-9)
    np.testing.assert_allclose(ev.real, -9.6, atol=1e-9)


def test_block_structure(polytopes: list[PartitionPolytope]) -> None:
    a, b = polytopes[1].a[0], polytopes[1].b[0]
    f = actuator_filter()
    v = augment(a, b, f)
    assert v.a.shape == (N_CL_STATES, N_CL_STATES) and v.b.shape == (15, 2) and v.b1.shape == (15, 4)
    np.testing.assert_array_equal(v.a[:9, :9], a)
    np.testing.assert_array_equal(v.a[:9, IDX_XU:], b @ f.c_u)  # plant input = filter output
    np.testing.assert_array_equal(v.a[IDX_XE, IDX_H], 1.0)
    np.testing.assert_array_equal(v.a[IDX_XE + 1, IDX_V], 1.0)
    np.testing.assert_array_equal(v.b[:IDX_XU], 0.0)
    np.testing.assert_array_equal(v.b[IDX_XU:], f.b_u)  # the controller drives the filter input
    b1 = exogenous_matrix()
    assert b1[IDX_H, 0] == 1.0 and b1[IDX_V, 1] == 1.0 and b1[IDX_XE, 2] == -1.0 and b1[IDX_XE + 1, 3] == -1.0
    assert np.count_nonzero(b1) == 4
    c = performance_matrix()
    assert c[0, IDX_H] == 1.0 and c[1, IDX_V] == 1.0 and np.count_nonzero(c) == 2


def test_augmented_polytope_is_affine_in_the_weights(polytopes: list[PartitionPolytope]) -> None:
    # B_bar is vertex independent, so A_bar(rho) = sum_k lambda_k A_bar_k exactly: no cross terms
    poly = polytopes[0]
    ap = augment_polytope(poly)
    rng = np.random.default_rng(3)
    d = poly.partition.domain
    for _ in range(20):
        vel = rng.uniform(d.velocity_lo_ftps, d.velocity_hi_ftps)
        alt = rng.uniform(d.altitude_lo_ft, d.altitude_hi_ft)
        a, b = poly.evaluate(vel, alt)
        direct = augment(a, b, actuator_filter()).a
        lam = polytope_weights(d, vel, alt)
        np.testing.assert_allclose(np.tensordot(lam, ap.a, axes=1), direct, rtol=1e-12, atol=1e-9)
