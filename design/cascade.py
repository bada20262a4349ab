"""Cascade reduction: solve the LMIs on the rigid states, then lift the flexible block in closed form.

In the default model the flexible states (eta1, eta1_dot, eta2, eta2_dot) are driven by the rigid
body but feed nothing back and are not in z (:func:`design.problem.is_cascade`). With K = 0 on
them and X_i = blockdiag(X_i,r, X_i,f), every block of the certificate (eq. (15)/(17) of Zhang
et al. 2019, the Chilali-Gahinet pole-region blocks, the coupling X_j - mu_j X_i of Theorem 1 /
Corollary 1) is, with X_i,f = t P,

    M(t) = M0 + t M1,

where M0 is the block at X_i,f = 0 (its rigid part is the rigid-only LMI) and M1 is supported on
the flexible rows only, with flexible part He(A_ff P) + alpha_i P, He(A_ff P) + 2 sigma P or
(1 - mu_j) P: negative definite when P solves the Lyapunov equation
He((A_ff + sigma I) P) = -I of the (open-loop, damped) flexible modes and mu_j > 1. The flexible
rows enter M0 only through the coupling A_fr X_r. By the Schur complement, M(t) <= -eps I holds
as soon as the rigid part of M0 is below -eps I and

    t (-M1_ff) >= eps I + M0_ff + M0_fr S^-1 M0_rf,   S = -(M0_rr + eps I),

a smallest t per block in closed form (:func:`lift_flexible`). So the 15-state problem is solved
exactly by the 11-state one (smaller blocks: 17 x 17 -> 13 x 13 with the Schur fold, 15 -> 11;
66 + 10 -> 66 unknowns per X_i) plus one scalar, and its infimum of gamma0 is that of the rigid
problem (the 15-state problem reaches it only as X_f grows without bound). The lifted matrices are
then checked like any other solution (:func:`design.certificate.check_certificate`).
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass

import numpy as np
import scipy.linalg

from design.certificate import region_blocks, vertex_block
from design.lmi_problem import LMIData, LMIInfeasible, PoleRegion
from interfaces.arrays import FloatArray


@dataclass(frozen=True)
class Cascade:
    """The rigid/flexible split of the closed-loop states and the flexible Lyapunov matrix.

    Attributes
    ----------
    rigid, flex : tuple of int
        Closed-loop state indices (solver coordinates).
    p : ndarray (n_flex, n_flex)
        P > 0 with He((A_ff + sigma I) P) = -I; X_i,f = t P in every mode.
    """

    rigid: tuple[int, ...]
    flex: tuple[int, ...]
    p: FloatArray


def rigid_data(full: LMIData, rigid: tuple[int, ...]) -> LMIData:
    """The vertex systems restricted to the rigid states (what the solver sees)."""
    r = np.array(rigid)
    return dataclasses.replace(
        full, a=full.a[:, :, r][:, :, :, r], b=full.b[r], b1=full.b1[r], c=full.c[:, r],
        box=None if full.box is None else full.box[:, r],
        input_rows=None if full.input_rows is None else full.input_rows[:, r],
        cost_points=None if full.cost_points is None else full.cost_points[:, r])


def _flex_rates(full: LMIData, region: PoleRegion) -> list[float]:
    """The decay rates the flexible block must meet: alpha_i (eq. (15)/(17)) and 2 sigma (pole region)."""
    rates = [float(a) for a in full.alpha]
    if region.max_real_part is not None:
        rates.append(-2.0 * float(region.max_real_part))
    return rates


def plan_cascade(full: LMIData, region: PoleRegion, rigid: tuple[int, ...], flex: tuple[int, ...]) -> Cascade | None:
    """P for the flexible block, or None when the closed-form lift does not apply.

    It applies when every flexible part of M1 is negative definite: He(A_ff,ik P) + rate P < 0
    at every vertex for every rate of :func:`_flex_rates`, mu_j > 1 between distinct Lyapunov
    matrices, and no disk region (its block is not covered here).
    """
    if region.disk_radius is not None or (region.max_real_part is not None and region.max_real_part >= 0):
        return None
    if not full.common_x and any(m <= 1.0 for m in full.mu):
        return None
    f = np.array(flex)
    a_ff = full.a[:, :, f][:, :, :, f]
    sigma = 0.5 * max(_flex_rates(full, region))
    try:
        p = scipy.linalg.solve_continuous_lyapunov(a_ff[0, 0] + sigma * np.eye(f.size), -np.eye(f.size))
    except (np.linalg.LinAlgError, ValueError):
        return None
    p = 0.5 * (p + p.T)
    if not np.all(np.isfinite(p)) or np.linalg.eigvalsh(p)[0] <= 0:
        return None
    for rate in _flex_rates(full, region):
        for a_ik in a_ff.reshape(-1, f.size, f.size):
            if np.linalg.eigvalsh(a_ik @ p + p @ a_ik.T + rate * p)[-1] >= 0:
                return None
    return Cascade(tuple(rigid), tuple(flex), p)


def _assemble(full: LMIData, plan: Cascade, x_r: FloatArray, w_r: FloatArray,
              t: float) -> tuple[FloatArray, FloatArray]:
    nm, nv, n = full.n_modes, full.n_vertices, full.a.shape[-1]
    r, f = np.array(plan.rigid), np.array(plan.flex)
    x = np.zeros((nm, n, n))
    w = np.zeros((nm, nv, full.b.shape[1], n))
    for i in range(nm):
        x[i][np.ix_(r, r)] = x_r[i]
        x[i][np.ix_(f, f)] = t * plan.p
        w[i][:, :, r] = w_r[i]
    return x, w


def _smallest_t(m0: FloatArray, m1: FloatArray, eps: float, where: str) -> float:
    """Smallest t >= 0 with M0 + t M1 <= -eps I (M1 negative definite on its support)."""
    support = np.flatnonzero(np.any(m1 != 0.0, axis=1))
    rest = np.setdiff1d(np.arange(m0.shape[0]), support)
    s = -(m0[np.ix_(rest, rest)] + eps * np.eye(rest.size))
    try:
        s_chol = np.linalg.cholesky(s)
        l_chol = np.linalg.cholesky(-m1[np.ix_(support, support)])
    except np.linalg.LinAlgError as exc:
        raise LMIInfeasible(f"cascade lift: the rigid solution misses the margin {eps:g} at {where}") from exc
    coupling = scipy.linalg.solve_triangular(s_chol, m0[np.ix_(rest, support)], lower=True)
    need = eps * np.eye(support.size) + m0[np.ix_(support, support)] + coupling.T @ coupling
    scaled = scipy.linalg.solve_triangular(l_chol, scipy.linalg.solve_triangular(l_chol, need, lower=True).T,
                                           lower=True)
    return max(0.0, float(np.linalg.eigvalsh(0.5 * (scaled + scaled.T))[-1]))


def lift_flexible(
    full: LMIData, plan: Cascade, x_r: FloatArray, w_r: FloatArray, g: float, *,
    region: PoleRegion, margin: float, x_floor_flex: FloatArray, safety: float = 2.0,
) -> tuple[FloatArray, FloatArray, float]:
    """The 15-state X_i and W_ik from a rigid-only solution: X_i,f = t P with the smallest safe t.

    Parameters
    ----------
    full : LMIData
        The 15-state vertex systems (solver coordinates).
    plan : Cascade
        From :func:`plan_cascade`.
    x_r : ndarray (n_modes, n_rigid, n_rigid)
    w_r : ndarray (n_modes, n_vertices, m, n_rigid)
        The rigid-only solution (its blocks must be below ``-margin I`` with some slack).
    g : float
        gamma0^2 at which the vertex blocks are evaluated.
    region : PoleRegion
    margin : float
        Every block of the lifted solution is below ``-margin I`` (in exact arithmetic).
    x_floor_flex : ndarray (n_flex, n_flex)
        X_i,f must dominate it (the design's X >= x_min bound).
    safety : float
        t is this factor above the largest per-block bound (covers rounding).

    Returns
    -------
    x : ndarray (n_modes, n, n)
    w : ndarray (n_modes, n_vertices, m, n)
    t : float

    Raises
    ------
    design.lmi_problem.LMIInfeasible
        A rigid block does not reach ``-margin`` (no t can help).
    """
    x0, w0 = _assemble(full, plan, x_r, w_r, 0.0)
    x1, _ = _assemble(full, plan, x_r, w_r, 1.0)
    p_min = float(np.linalg.eigvalsh(plan.p)[0])
    t_need = float(np.linalg.eigvalsh(x_floor_flex)[-1]) / p_min
    for i in range(full.n_modes):
        for k in range(full.n_vertices):
            a, w_ik = full.a[i, k], w0[i, k]
            b0 = vertex_block(a, full.b, full.b1, full.c, x0[i], w_ik, full.alpha[i], g, full.d)
            b1 = vertex_block(a, full.b, full.b1, full.c, x1[i], w_ik, full.alpha[i], g, full.d)
            t_need = max(t_need, _smallest_t(b0, b1 - b0, margin, f"mode {i}, vertex {k}"))
            for r0, r1 in zip(region_blocks(a, full.b, x0[i], w_ik, region),
                              region_blocks(a, full.b, x1[i], w_ik, region), strict=True):
                t_need = max(t_need, _smallest_t(r0, r1 - r0, margin, f"pole region, mode {i}, vertex {k}"))
    if not full.common_x:
        for i in range(full.n_modes):
            for j in range(full.n_modes):
                if i != j:
                    c0 = x0[j] - full.mu[j] * x0[i]
                    c1 = x1[j] - full.mu[j] * x1[i]
                    t_need = max(t_need, _smallest_t(c0, c1 - c0, margin, f"coupling X_{j} <= mu X_{i}"))
    t = safety * max(t_need, 1e-12)
    x, w = _assemble(full, plan, x_r, w_r, t)
    return x, w, t
