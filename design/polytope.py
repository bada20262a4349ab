"""Tensor-product polytopic form of each partition (paper eq. 4; MODEL.md section 2, step 5).

The fitted entries are polynomials of degree 2 in V and 1 in H (with a V H term), so
on each partition's box they have an exact tensor-product representation in the
Bernstein bases of :mod:`interfaces.weights`: the 3 x 2 vertex systems are the Bezier
coefficients of the fit. This is the TP model transformation's convex (sum-normalised,
non-negative) form with the minimal rank, which the HOSVD of the sampled model
confirms (:func:`hosvd_singular_values`).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from design.lpv import LPVModel
from interfaces.arrays import FloatArray
from interfaces.partitions import Partition, PartitionSet
from interfaces.weights import N_VERTICES, bernstein_weights, polytope_weights


@dataclass(frozen=True)
class PartitionPolytope:
    """Vertex systems of one mode.

    Attributes
    ----------
    partition : Partition
        The mode's boxes; ``partition.domain`` is where the weights are defined.
    a : ndarray, shape (6, 9, 9)
    b : ndarray, shape (6, 9, 2)
        A_k, B_k with k = 2 i + j (velocity index i, altitude index j).
    """

    partition: Partition
    a: FloatArray
    b: FloatArray

    def evaluate(self, velocity_ftps: float, altitude_ft: float) -> tuple[FloatArray, FloatArray]:
        """(A, B) = sum_k lambda_k (A_k, B_k) at (V, H) (clipped to the domain)."""
        lam = polytope_weights(self.partition.domain, velocity_ftps, altitude_ft)
        return np.tensordot(lam, self.a, axes=1), np.tensordot(lam, self.b, axes=1)


# Bernstein collocation: rows = sample points (t, s) on a 3 x 2 grid, cols = weights
_T_NODES = (0.0, 0.5, 1.0)
_S_NODES = (0.0, 1.0)
_COLLOC = np.array([bernstein_weights(t, s) for t in _T_NODES for s in _S_NODES])


def build_polytope(lpv: LPVModel, partition: Partition) -> PartitionPolytope:
    """Vertex systems of one partition from the polynomial fit (exact Bezier conversion)."""
    d = partition.domain
    samples_a, samples_b = [], []
    for t in _T_NODES:
        for s in _S_NODES:
            v = d.velocity_lo_ftps + t * (d.velocity_hi_ftps - d.velocity_lo_ftps)
            h = d.altitude_lo_ft + s * (d.altitude_hi_ft - d.altitude_lo_ft)
            a, b = lpv.evaluate(v, h)
            samples_a.append(a)
            samples_b.append(b)
    sa = np.array(samples_a).reshape(N_VERTICES, -1)
    sb = np.array(samples_b).reshape(N_VERTICES, -1)
    va = np.linalg.solve(_COLLOC, sa).reshape(N_VERTICES, *samples_a[0].shape)
    vb = np.linalg.solve(_COLLOC, sb).reshape(N_VERTICES, *samples_b[0].shape)
    return PartitionPolytope(partition, va, vb)


def build_polytopes(lpv: LPVModel, partitions: PartitionSet) -> list[PartitionPolytope]:
    """One polytope per mode."""
    return [build_polytope(lpv, part) for part in partitions.partitions]


def hosvd_singular_values(lpv: LPVModel, partition: Partition, n: int = 21) -> dict[str, list[float]]:
    """Singular values of the sampled fitted model unfolded along V and along H.

    A TP model of rank 3 in V and 2 in H shows exactly 3 and 2 non-negligible values.
    """
    d = partition.domain
    vs = np.linspace(d.velocity_lo_ftps, d.velocity_hi_ftps, n)
    hs = np.linspace(d.altitude_lo_ft, d.altitude_hi_ft, n)
    tensor = np.empty((n, n, 9 * 9 + 9 * 2))
    for i, v in enumerate(vs):
        for j, h in enumerate(hs):
            a, b = lpv.evaluate(v, h)
            tensor[i, j] = np.concatenate([a.ravel(), b.ravel()])
    # scale each entry so that no single large entry dominates
    scale = np.max(np.abs(tensor), axis=(0, 1))
    tensor = tensor / np.where(scale > 0, scale, 1.0)
    sv_v = np.linalg.svd(tensor.reshape(n, -1), compute_uv=False)
    sv_h = np.linalg.svd(np.moveaxis(tensor, 1, 0).reshape(n, -1), compute_uv=False)
    return {"velocity": [float(x) for x in sv_v[:5]], "altitude": [float(x) for x in sv_h[:4]]}


def approximation_errors(
    lpv: LPVModel, polytope: PartitionPolytope, *, n_random: int = 500, seed: int = 0,
) -> dict[str, float]:
    """Worst relative error of the polytope against the fit and against the trim Jacobians.

    Returns
    -------
    dict
        ``vs_fit``: max over random points in the domain of max|poly - fit| / max|fit|
        (entry-wise scale); ``vs_trim``: the same against the Jacobians at the grid
        trims inside the domain.
    """
    rng = np.random.default_rng(seed)
    d = polytope.partition.domain
    ja = lpv.jac_a
    jb = lpv.jac_b
    scale = np.concatenate([np.max(np.abs(ja), axis=(0, 1)).ravel(), np.max(np.abs(jb), axis=(0, 1)).ravel()])
    scale = np.where(scale > 0, scale, 1.0)

    def rel(
        a1: FloatArray, b1: FloatArray, a2: FloatArray, b2: FloatArray,
    ) -> float:
        diff = np.concatenate([(a1 - a2).ravel(), (b1 - b2).ravel()])
        return float(np.max(np.abs(diff) / scale))

    worst_fit = 0.0
    for _ in range(n_random):
        v = rng.uniform(d.velocity_lo_ftps, d.velocity_hi_ftps)
        h = rng.uniform(d.altitude_lo_ft, d.altitude_hi_ft)
        pa, pb = polytope.evaluate(v, h)
        fa, fb = lpv.evaluate(v, h)
        worst_fit = max(worst_fit, rel(pa, pb, fa, fb))
    worst_trim = 0.0
    for i, v in enumerate(lpv.grid.velocities_ftps):
        for j, h in enumerate(lpv.grid.altitudes_ft):
            if d.contains(float(v), float(h)):
                pa, pb = polytope.evaluate(float(v), float(h))
                worst_trim = max(worst_trim, rel(pa, pb, ja[i, j], jb[i, j]))
    return {"vs_fit": worst_fit, "vs_trim": worst_trim}
