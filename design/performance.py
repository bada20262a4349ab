"""The weighted L2 gain that eq. (15)/(17) certifies for *given* gains, in the method's switching class.

Zhang et al. 2019, Theorem 1 (MPDT, eq. 15) and Corollary 1 (PDT, eq. 17) with K fixed: the vertex
blocks

    [ He((A_ik + B K_ik) X_i) + alpha_i X_i    B1      X_i C^T ]
    [ *                                         -g I    0       ]  <= -eps I,
    [ *                                         *       -I      ]

the coupling X_j - mu_j X_i <= -eps I (i != j; PDT and MPDT) or one common X (arbitrary switching,
one LPV polytope) are linear in (X_i, g), so the smallest g = gamma0^2 for the gains is one
semidefinite program. :func:`certify_gains` solves it on the rigid states with the disturbance
channel Schur-folded (maximise h = 1/g), lifts the flexible block of X_i in closed form
(:mod:`design.cascade`; the gains are zero on the flexible states, which feed nothing back) and
checks the 15-state certificate with numpy (:func:`design.certificate.check_certificate`).

This is how the sector-certified designs (:mod:`design.schedule`) get their gamma0, beta and gamma:
their gains come from the region certificate; each method's class then gives the H-infinity
certificate those gains carry.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
import scipy.linalg

from design.augment import AugmentedPolytope
from design.cascade import Cascade, lift_flexible, plan_cascade, rigid_data
from design.certificate import CertificateReport, check_certificate
from design.conic import ConicError, ConicProblem, ConicSettings, block
from design.lmi_problem import LMIData, LMIInfeasible, PoleRegion
from design.problem import paper_vertex_data
from interfaces.arrays import FloatArray

MARGIN = 1e-5
"""The certificate's margin eps (as :class:`design.lmi_problem.SolverOptions`); the rigid problem keeps more."""


@dataclass(frozen=True)
class PerformanceCertificate:
    """gamma0 of given gains and the matrices that prove it (solver coordinates of ``data``).

    Attributes
    ----------
    gamma0 : float
    x : ndarray (n_modes, 15, 15)
        X_i (repeated when common).
    w : ndarray (n_modes, n_vertices, m, 15)
        W_ik = K_ik X_i.
    report : CertificateReport
        The numpy check of eq. (15)/(17) at g = gamma0^2.
    scale : ndarray (15,)
        The coordinates of x and w: x_phys = diag(scale) x_solver.
    data : LMIData
        The vertex systems in those coordinates.
    flex_lift_t : float
        The flexible block X_f = t P of the closed-form lift (:mod:`design.cascade`).
    """

    gamma0: float
    x: FloatArray
    w: FloatArray
    report: CertificateReport
    scale: FloatArray
    data: LMIData
    flex_lift_t: float


def certify_gains(augs: list[AugmentedPolytope], scale: FloatArray, alpha: tuple[float, ...], mu: tuple[float, ...],
                  common_x: bool, gains: FloatArray, rigid: tuple[int, ...],
                  flex: tuple[int, ...]) -> PerformanceCertificate:
    """The smallest gamma0 of eq. (15)/(17) for physical gains (n_modes, n_vertices, m, 15).

    The problem is posed in coordinates balanced for these gains (:func:`balanced_scale`, starting
    from ``scale``), with the method's alpha, mu and Lyapunov structure (``common_x``: one X); the
    returned matrices are in those coordinates (``PerformanceCertificate.scale``).

    Raises
    ------
    design.lmi_problem.LMIInfeasible
        The gains carry no certificate of eq. (15)/(17) in this class: infeasible, the lift does not
        apply, or the numpy check fails.
    """
    base = paper_vertex_data(augs, scale, alpha, mu, common_x)
    balanced = balanced_scale(base, scale, gains * scale[None, None, None, :], rigid)
    full = paper_vertex_data(augs, balanced, alpha, mu, common_x)
    k_solver = gains * balanced[None, None, None, :]
    plan = plan_cascade(full, PoleRegion(), rigid, flex)
    if plan is None:
        raise LMIInfeasible("the flexible block cannot be lifted in closed form for this model")
    last: LMIInfeasible | None = None
    for factor in RIGID_MARGIN_FACTORS:
        try:
            return _certify(full, plan, k_solver, rigid, flex, balanced, factor)
        except LMIInfeasible as exc:
            last = exc
    assert last is not None
    raise last


RIGID_MARGIN_FACTORS: tuple[float, ...] = (1.1, 2.0, 5.0)
"""The rigid problem's margins in units of :data:`MARGIN`, tried in turn: the lift needs slack above eps."""


def _certify(full: LMIData, plan: Cascade, k_solver: FloatArray, rigid: tuple[int, ...], flex: tuple[int, ...],
             balanced: FloatArray, factor: float) -> PerformanceCertificate:
    data = rigid_data(full, rigid)
    k_r = k_solver[:, :, :, list(rigid)]
    eps = factor * MARGIN
    n, nz = data.a.shape[-1], data.c.shape[0]
    prob = ConicProblem()
    n_x = 1 if data.common_x else data.n_modes
    xs = [prob.symmetric(n) for _ in range(n_x)]
    h = prob.scalar()
    d = n + nz
    # h = (gamma_ref / gamma0)^2 with gamma_ref a sampled lower bound of gamma0 (the largest vertex H-infinity
    # norm of the alpha/2-shifted loop): h is of order 1 however large gamma0 is (the gentle gains of the
    # outer levels have gamma0 in the hundreds, and 1/gamma0^2 fell below the solver's tolerances)
    gamma_ref = _sampled_gain(data, k_r)
    b1b1 = data.b1 @ data.b1.T / gamma_ref**2
    const = -eps * np.eye(d)
    const[n:, n:] += np.eye(nz)
    for x in xs:
        prob.psd(-eps * np.eye(n), [(x, x.basis)])
    for i in range(data.n_modes):
        x = xs[0 if data.common_x else i]
        for k in range(data.n_vertices):
            a_cl = data.a[i, k] + data.b @ k_r[i, k]
            ax = np.einsum("rq,pqc->prc", a_cl, x.basis)
            cx = np.einsum("zq,pqc->pzc", data.c, x.basis)
            he = ax + np.swapaxes(ax, 1, 2) + data.alpha[i] * x.basis
            prob.psd(const, [(x, -block(d, [(0, 0, he), (n, 0, cx)])), (h, -block(d, [(0, 0, b1b1[None])]))])
    if not data.common_x:
        for i in range(data.n_modes):
            for j in range(data.n_modes):
                if i != j:
                    prob.psd(-eps * np.eye(n), [(xs[j], -xs[j].basis), (xs[i], data.mu[j] * xs[i].basis)])
    sol = None
    last: ConicError | None = None
    for extra in ({"equilibrate_enable": False}, {}):  # Clarabel's equilibration stopped at its first step here
        try:
            sol = prob.solve([(h, -np.ones(1))], ConicSettings(tol_gap=1e-7, tol_feas=1e-8, extra=extra))
            break
        except ConicError as exc:
            last = exc
    if sol is None:
        raise LMIInfeasible(f"eq. (15)/(17) for the given gains: {last}")
    h_val = float(h.value(sol.x)[0, 0]) / gamma_ref**2
    if not h_val > 0:
        raise LMIInfeasible("eq. (15)/(17) for the given gains: no positive 1/gamma0^2")
    # the folded block at h is the unfolded one at g = 1/h + eps (design.lmi_problem.LMIRequest.folded_g); a hair above
    g = 1.0 / h_val + 2.0 * MARGIN
    x_r = np.array([xs[0 if data.common_x else i].value(sol.x) for i in range(data.n_modes)])
    x_r = 0.5 * (x_r + np.swapaxes(x_r, 1, 2))
    w_r = np.einsum("ikmc,icq->ikmq", k_r, x_r)
    try:
        x_full, w_full, lift_t = lift_flexible(full, plan, x_r, w_r, g, region=PoleRegion(), margin=MARGIN,
                                               x_floor_flex=np.zeros((len(flex), len(flex))))
    except RuntimeError as exc:
        raise LMIInfeasible(f"flexible lift: {exc}") from exc
    report = check_certificate(full, x_full, w_full, g, interior_samples=50)
    if not report.passed:
        raise LMIInfeasible("certificate of eq. (15)/(17) fails: " + "; ".join(report.failures))
    return PerformanceCertificate(math.sqrt(g), x_full, w_full, report, balanced, full, lift_t)


def balanced_scale(full: LMIData, scale: FloatArray, k_solver: FloatArray, rigid: tuple[int, ...]) -> FloatArray:
    """Solver scaling for the H-infinity analysis of gains: ``scale`` x sqrt(diag(gramian)) on the rigid states.

    X of eq. (15)/(17) is of the order of the reachability gramian of (A_cl + alpha / 2 I, B1 / gamma0):
    with the gentle gains of the outer levels its diagonal spans ten orders of magnitude in the
    coordinates of ``scale``, and Clarabel stopped on numerical errors; in these coordinates X ~ 1.
    The gramian is that of the first vertex of the first mode.
    """
    data = rigid_data(full, rigid)
    r = list(rigid)
    k_r = k_solver[:, :, :, r]
    n = data.a.shape[-1]
    a = data.a[0, 0] + data.b @ k_r[0, 0] + 0.5 * data.alpha[0] * np.eye(n)
    b1 = data.b1 / _sampled_gain(data, k_r)
    gram = scipy.linalg.solve_continuous_lyapunov(a, -b1 @ b1.T)
    g = np.sqrt(np.maximum(np.abs(np.diag(gram)), 1e-300))
    out = np.asarray(scale, dtype=float).copy()
    out[r] *= g
    return out


def _sampled_gain(data: LMIData, k_r: FloatArray) -> float:
    """The largest sampled H-infinity norm over the vertices of (A_cl + alpha_i / 2 I, B1, C): gamma0 >= it."""
    n = data.a.shape[-1]
    freqs = np.concatenate([[0.0], np.logspace(-4, 3, 240)])
    eye = np.eye(n)
    best = 1e-6
    for i in range(data.n_modes):
        for k in range(data.n_vertices):
            a = data.a[i, k] + data.b @ k_r[i, k] + 0.5 * data.alpha[i] * eye
            lhs = 1j * freqs[:, None, None] * eye[None] - a[None]
            with np.errstate(all="ignore"):
                resp = data.c[None] @ np.linalg.solve(lhs, np.broadcast_to(data.b1, (freqs.size, *data.b1.shape)))
            sv = np.linalg.svd(resp, compute_uv=False)[:, 0]
            best = max(best, float(np.max(sv[np.isfinite(sv)], initial=0.0)))
    return best
