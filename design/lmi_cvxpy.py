"""The problem of eq. (15)/(17) modelled in cvxpy: the reference modelling, the unstructured variant, other solvers.

The *straightforward* formulation keeps the 21 x 21 vertex blocks of Theorem 1 and minimises
g directly; the *structured* one folds the disturbance channel (B1 B1^T / g, linear in h = 1/g
with g free). cvxpy is imported only when this module solves (1.4 s to import);
``tests/test_lmi_conic.py`` checks that it and :mod:`design.lmi_clarabel` give the same gamma0 and kappa.
"""

from __future__ import annotations

import importlib
import time
from typing import Any

import numpy as np

from design.lmi_problem import LMIInfeasible, LMIRequest, LMISolution


def _sym(m: Any) -> Any:
    return 0.5 * (m + m.T)


def solve_cvxpy(req: LMIRequest) -> LMISolution:
    """The problem modelled in cvxpy (the unstructured variants, and any solver but Clarabel)."""
    cp: Any = importlib.import_module("cvxpy")  # cvxpy's exports (bmat, reshape, ...) are not typed
    data, objective, g_fixed, opts = req.data, req.objective, req.g_fixed, req.options
    region, bound, fixed, structured = req.region, req.bound, req.fixed, req.structured

    n = data.a.shape[-1]
    m = data.b.shape[1]
    nd = data.b1.shape[1]
    nz = data.c.shape[0]
    eps = opts.margin

    n_x = 1 if data.common_x else data.n_modes
    if fixed is None:
        xvars = [cp.Variable((n, n), symmetric=True, name=f"X{i}") for i in range(n_x)]
        wvars = [[cp.Variable((m, n), name=f"W{i}_{k}") for k in range(data.n_vertices)]
                 for i in range(data.n_modes)]
        xs: list[Any] = list(xvars)
        ws: list[list[Any]] = [list(row) for row in wvars]
    else:
        nr = len(fixed.free)
        sel_r = np.eye(n)[:, list(fixed.free)]
        sel_f = np.eye(n)[:, [q for q in range(n) if q not in fixed.free]]
        nf = n - nr
        xvars = [cp.Variable((nr, nr), symmetric=True, name=f"X{i}") for i in range(n_x)]
        wvars = [[cp.Variable((m, nr), name=f"W{i}_{k}") for k in range(data.n_vertices)]
                 for i in range(data.n_modes)]
        xfs = [cp.Variable((nf, nf), symmetric=True, name=f"Xf{i}") for i in range(n_x)]
        xs = [sel_r @ xv @ sel_r.T + sel_f @ xf @ sel_f.T for xv, xf in zip(xvars, xfs, strict=True)]
        ws = [[wv @ sel_r.T for wv in row] for row in wvars]
    g: Any = cp.Variable(name="g", nonneg=True) if g_fixed is None and not structured else g_fixed
    kappa: Any = None
    if objective == "kappa":
        kappa = cp.Variable(name="kappa", nonneg=True)
    elif bound.kappa_cap is not None:
        kappa = float(bound.kappa_cap)

    cons: list[Any] = []
    eye_n = np.eye(n)
    if fixed is None:
        floor = bound.floor(n, eps)
        for x in xs:
            cons.append(x >> floor)
    else:
        full_floor = bound.floor(n, eps)
        others = [q for q in range(n) if q not in fixed.free]
        for xv in xvars:
            cons.append(xv >> full_floor[np.ix_(list(fixed.free), list(fixed.free))])
        for xf in xfs:
            cons.append(xf >> full_floor[np.ix_(others, others)])
    # structured: fold the -g I block by a Schur complement, B1 B1^T / g; with g free this is
    # linear in h = 1/g, so "minimise g" becomes the equivalent "maximise h"
    fold = structured
    h_inv: Any = None
    if fold and g_fixed is None:
        h_inv = cp.Variable(name="h", nonneg=True)
        b1b1: Any = h_inv * (data.b1 @ data.b1.T)
    elif fold and g_fixed is not None:
        b1b1 = data.b1 @ data.b1.T / req.folded_g()
    for i in range(data.n_modes):
        x = xs[0 if data.common_x else i]
        alpha = data.alpha[i]
        for k in range(data.n_vertices):
            w = ws[i][k]
            n_cl = data.a[i, k] @ x + data.b @ w
            he = n_cl + n_cl.T + alpha * x
            xc = x @ data.c.T if data.d is None else x @ data.c.T + w.T @ data.d.T
            if fold:
                blk = cp.bmat([[he + b1b1, xc], [xc.T, -np.eye(nz)]])
            else:
                blk = cp.bmat([
                    [he, data.b1, xc],
                    [data.b1.T, -g * np.eye(nd), np.zeros((nd, nz))],
                    [xc.T, np.zeros((nz, nd)), -np.eye(nz)],
                ])
            cons.append(_sym(blk) << -eps * np.eye(blk.shape[0]))
            if region.max_real_part is not None:
                cons.append(_sym(n_cl + n_cl.T - 2.0 * region.max_real_part * x) << -eps * eye_n)
            if region.disk_radius is not None:
                r, q = region.disk_radius, region.disk_center
                off = q * x + n_cl
                disk = cp.bmat([[-r * x, off], [off.T, -r * x]])
                cons.append(_sym(disk) << -eps * np.eye(2 * n))
            if kappa is not None:
                r_w = w if bound.channel_weights is None else np.diag(bound.channel_weights) @ w
                gb = cp.bmat([[kappa * np.eye(m), r_w], [r_w.T, x]])
                cons.append(_sym(gb) >> 0)
    if not data.common_x:
        for i in range(data.n_modes):
            for j in range(data.n_modes):
                if i != j:
                    cons.append(_sym(xs[j] - data.mu[j] * xs[i]) << -eps * eye_n)
    tau: Any = None
    if data.has_region:
        box_hat, rows_hat, v_norm2, c_norm2 = data.normalised_region()
        tau = cp.Variable(name="tau", nonneg=True)
        for li, (level, u_max) in enumerate(data.region_levels()):
            for v in box_hat:
                cons.append(_sym(xs[li] - (tau / level) * np.outer(v, v)) >> eps * eye_n)
            for j, cj in enumerate(rows_hat):
                cons.append(cj @ xs[li] @ cj <= tau * float(u_max[j]) ** 2 / (c_norm2[j] * v_norm2) - eps)

    t_cost: Any = None
    if objective == "cost":
        assert data.cost_points is not None
        t_cost = cp.Variable(name="t")
        for x in xs[:n_x]:
            for v in data.unit_cost_points()[0]:
                col = v[:, None]
                t11 = cp.reshape(t_cost, (1, 1), order="C")
                cons.append(_sym(cp.bmat([[t11, col.T], [col, x]])) >> eps * np.eye(n + 1))
    if objective == "gamma":
        obj = cp.Maximize(h_inv) if h_inv is not None else cp.Minimize(g)
    elif objective == "cost":
        obj = cp.Minimize(t_cost)
    else:
        obj = cp.Minimize(kappa)
    prob = cp.Problem(obj, cons)
    t0 = time.perf_counter()
    try:
        prob.solve(solver=opts.name, **opts.solver_kwargs())
    except cp.error.SolverError as exc:
        raise LMIInfeasible(f"{opts.name} failed: {exc}") from exc
    wall = time.perf_counter() - t0
    status = str(prob.status)
    if status not in (cp.OPTIMAL, cp.OPTIMAL_INACCURATE):
        raise LMIInfeasible(f"{opts.name} reports '{status}'")
    stats = prob.solver_stats
    x_val = np.array([xs[0 if data.common_x else i].value for i in range(data.n_modes)], dtype=float)
    w_val = np.array([[np.asarray(w.value, dtype=float) for w in row] for row in ws], dtype=float)
    if g_fixed is not None:
        g_val = float(g_fixed)
    elif h_inv is not None:
        if h_inv.value is None or not float(h_inv.value) > 0:
            raise LMIInfeasible(f"{opts.name}: no positive 1/gamma0^2 ('{status}')")
        g_val = 1.0 / float(h_inv.value)
    else:
        g_val = float(g.value)
    k_val = None if kappa is None else float(kappa.value if objective == "kappa" else kappa)
    return LMISolution(
        x=0.5 * (x_val + np.swapaxes(x_val, -1, -2)), w=w_val, g=g_val, kappa=k_val, status=status,
        solver=opts.name, solve_time_s=float(stats.solve_time) if stats.solve_time is not None else wall,
        wall_time_s=wall, iterations=stats.num_iters,
        build_time_s=float(getattr(prob, "compilation_time", None) or 0.0),
        sigma=None if tau is None else float(tau.value) / data.normalised_region()[2],
        cost=None if t_cost is None else float(t_cost.value) * data.unit_cost_points()[1],
    )
