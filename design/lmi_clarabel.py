"""The structured problem of eq. (15)/(17) written as Clarabel's conic data, without a modeller.

With Clarabel and the structured formulation (ours) the conic data ``min c^T x, A x + s = b,
s in K`` is written here: every block (the Schur-folded vertex LMI of Theorem 1, the coupling
X_j - mu_j X_i, the pole region, the gain bound, the certified region and the guaranteed cost)
is an affine matrix function of the stacked entries of X_i, W_ik and the scalar (h, kappa or t),
its coefficient matrices are formed with numpy for all entries at once, and Clarabel receives
them in its packed form (upper triangle, column by column, off-diagonals times sqrt 2). This is
the problem cvxpy would build from the same constraints (:mod:`design.lmi_cvxpy`), in the same
cone order, without its canonicalisation (about 0.2 to 1 s per solve here, and 1.4 s to import cvxpy).
"""

from __future__ import annotations

import time

import numpy as np

from design.conic import ConicData, ConicError, solve_clarabel, sym_basis, with_border
from design.lmi_problem import LMIInfeasible, LMIRequest, LMISolution


def solve_clarabel_direct(req: LMIRequest) -> LMISolution:
    """The structured problem (Schur-folded blocks) written as conic data and solved by Clarabel."""
    data, objective, g_fixed, opts = req.data, req.objective, req.g_fixed, req.options
    region, bound, fixed = req.region, req.bound, req.fixed
    t0 = time.perf_counter()
    n = data.a.shape[-1]
    m = data.b.shape[1]
    nz = data.c.shape[0]
    eps = opts.margin
    nm, nv = data.n_modes, data.n_vertices
    free = tuple(range(n)) if fixed is None else tuple(fixed.free)
    others = tuple(q for q in range(n) if q not in free)
    blocks = [free] + ([others] if others else [])
    x_basis = np.concatenate([sym_basis(n, blk) for blk in blocks])           # (px, n, n)
    w_basis = np.zeros((m * len(free), m, n))                                 # (pw, m, n), row by row
    for a_row in range(m):
        for b_col, q in enumerate(free):
            w_basis[a_row * len(free) + b_col, a_row, q] = 1.0
    px, pw = x_basis.shape[0], w_basis.shape[0]
    n_x = 1 if data.common_x else nm
    x_cols = [np.arange(j * px, (j + 1) * px) for j in range(n_x)]
    w_cols = [[np.arange(n_x * px + (i * nv + k) * pw, n_x * px + (i * nv + k + 1) * pw) for k in range(nv)]
              for i in range(nm)]
    scalar_col = n_x * px + nm * nv * pw
    has_scalar = objective in ("kappa", "cost") or g_fixed is None
    sigma_col = scalar_col + (1 if has_scalar else 0)
    has_region = data.has_region
    n_var = sigma_col + (1 if has_region else 0)
    kappa_const: float | None = None
    if objective in ("gamma", "cost") and bound.kappa_cap is not None:
        kappa_const = float(bound.kappa_cap)
    gain_bound = objective == "kappa" or kappa_const is not None
    cone = ConicData(n_var, scalar_col if has_scalar else None)
    scalar = np.array([scalar_col], dtype=np.intp)

    floor = bound.floor(n, eps)
    r_gain = np.ones(m) if bound.channel_weights is None else np.asarray(bound.channel_weights, dtype=float)
    start = 0
    for blk in blocks:
        nb = len(blk)
        size = nb * (nb + 1) // 2
        sub = x_basis[start:start + size][:, list(blk)][:, :, list(blk)]
        for cols in x_cols:
            cone.psd(-floor[np.ix_(list(blk), list(blk))], [(cols[start:start + size], sub)])
        start += size

    d_v = n + nz
    bw = np.einsum("rp,kpq->krq", data.b, w_basis)                           # B W for every basis entry
    he_w = bw + np.swapaxes(bw, 1, 2)
    xc = np.einsum("kpq,zq->kpz", x_basis, data.c)                            # X C^T
    b1b1 = data.b1 @ data.b1.T
    vert_const = np.zeros((d_v, d_v))
    vert_const[n:, n:] = np.eye(nz)                                            # -(-I)
    vert_const -= eps * np.eye(d_v)
    if g_fixed is not None:
        vert_const[:n, :n] -= b1b1 / req.folded_g()
    vert_w = -with_border(he_w, d_v)
    if data.d is not None:
        wd = np.einsum("kaq,za->kqz", w_basis, data.d)                        # W^T D^T
        vert_w[:, :n, n:] -= wd
        vert_w[:, n:, :n] -= np.swapaxes(wd, 1, 2)
    h_coef = -with_border(b1b1[None], d_v)
    for i in range(nm):
        li = 0 if data.common_x else i
        for k in range(nv):
            ax = np.einsum("rp,kpq->krq", data.a[i, k], x_basis)
            he_x = ax + np.swapaxes(ax, 1, 2)
            vx = np.zeros((px, d_v, d_v))
            vx[:, :n, :n] = he_x + data.alpha[i] * x_basis
            vx[:, :n, n:] = xc
            vx[:, n:, :n] = np.swapaxes(xc, 1, 2)
            terms = [(x_cols[li], -vx), (w_cols[i][k], vert_w)]
            if g_fixed is None:
                terms.append((scalar, h_coef))
            cone.psd(vert_const, terms)
            if region.max_real_part is not None:
                cone.psd(-eps * np.eye(n), [(x_cols[li], -(he_x - 2.0 * region.max_real_part * x_basis)),
                                            (w_cols[i][k], -he_w)])
            if region.disk_radius is not None:
                r, q_c = region.disk_radius, region.disk_center
                off_x = q_c * x_basis + ax
                dx = np.zeros((px, 2 * n, 2 * n))
                dx[:, :n, :n] = dx[:, n:, n:] = -r * x_basis
                dx[:, :n, n:] = off_x
                dx[:, n:, :n] = np.swapaxes(off_x, 1, 2)
                dw = np.zeros((pw, 2 * n, 2 * n))
                dw[:, :n, n:] = bw
                dw[:, n:, :n] = np.swapaxes(bw, 1, 2)
                cone.psd(-eps * np.eye(2 * n), [(x_cols[li], -dx), (w_cols[i][k], -dw)])
            if gain_bound:
                # [kappa I, W; W^T, X] >= 0 on the free states only: with X block diagonal and W zero
                # on the other states, the rest of the block is X_other >= floor, already imposed
                d_g = m + len(free)
                gx = np.zeros((px, d_g, d_g))
                gx[:, m:, m:] = x_basis[:, free][:, :, free]
                gw = np.zeros((pw, d_g, d_g))
                gw[:, :m, m:] = w_basis[:, :, free] * r_gain[None, :, None]
                gw[:, m:, :m] = np.swapaxes(gw[:, :m, m:], 1, 2)
                g_const = np.zeros((d_g, d_g))
                terms = [(x_cols[li], gx), (w_cols[i][k], gw)]
                if kappa_const is not None:
                    g_const[:m, :m] = kappa_const * np.eye(m)
                else:
                    k_coef = np.zeros((1, d_g, d_g))
                    k_coef[0, :m, :m] = np.eye(m)
                    terms.append((scalar, k_coef))
                cone.psd(g_const, terms)
    if not data.common_x:
        for i in range(nm):
            for j in range(nm):
                if i != j:
                    cone.psd(-eps * np.eye(n), [(x_cols[j], -x_basis), (x_cols[i], data.mu[j] * x_basis)])
    if has_region:
        # normalised: tau = sigma |v|^2 (|v| the box vertices' common norm), unit v and c_j,
        # so that the margin eps means the same as in the other blocks (X ~ 1 in these coordinates)
        sigma = np.array([sigma_col], dtype=np.intp)
        box_hat, rows_hat, v_norm2, c_norm2 = data.normalised_region()
        cxc = np.einsum("jp,kpq,jq->kj", rows_hat, x_basis, rows_hat)
        for li, (level, u_max) in enumerate(data.region_levels()):
            for v in box_hat:                                                 # X_i - (tau / level) v v^T >= eps I
                cone.psd(-eps * np.eye(n), [(x_cols[li], x_basis), (sigma, -np.outer(v, v)[None] / level)])
            for j in range(m):                                                # tau u_j^2/(|c_j|^2 |v|^2) - c_j X c_j^T
                cone.psd(np.array([[-eps]]), [(x_cols[li], -cxc[:, j][:, None, None]),
                                              (sigma, np.array([[[u_max[j] ** 2 / (c_norm2[j] * v_norm2)]]]))])

    if objective == "cost":
        # [[t, v^T], [v, X_i]] >= eps I: the guaranteed cost v^T X_i^-1 v of every cost point below t
        assert data.cost_points is not None
        t_coef = np.zeros((1, n + 1, n + 1))
        t_coef[0, 0, 0] = 1.0
        bx = np.zeros((px, n + 1, n + 1))
        bx[:, 1:, 1:] = x_basis
        pts = data.unit_cost_points()[0]
        for li in range(n_x):
            for v in pts:
                const = -eps * np.eye(n + 1)
                const[0, 1:] = const[1:, 0] = v
                cone.psd(const, [(x_cols[li], bx), (scalar, t_coef)])

    matrices = cone.matrices()
    q_vec = np.zeros(n_var)
    if has_scalar:
        q_vec[scalar_col] = -1.0 if objective == "gamma" else 1.0             # maximise h, or minimise kappa / t
    build = time.perf_counter() - t0
    try:
        sol, status = solve_clarabel(cone, matrices, q_vec, opts.solver_kwargs())
    except ConicError as exc:
        raise LMIInfeasible(str(exc)) from exc
    wall = time.perf_counter() - t0
    xs = np.asarray(sol.x, dtype=float)
    x_lyap = [np.tensordot(xs[cols], x_basis, axes=1) for cols in x_cols]
    x_val = np.array([x_lyap[0 if data.common_x else i] for i in range(nm)])
    w_val = np.array([[np.tensordot(xs[w_cols[i][k]], w_basis, axes=1) for k in range(nv)] for i in range(nm)])
    if g_fixed is not None:
        g_val = float(g_fixed)
    else:
        h_val = float(xs[scalar_col])
        if not h_val > 0:
            raise LMIInfeasible(f"{opts.name}: no positive 1/gamma0^2 ('{status}')")
        g_val = 1.0 / h_val
    k_val: float | None = None
    if objective == "kappa":
        k_val = float(xs[scalar_col])
    elif kappa_const is not None:
        k_val = kappa_const
    return LMISolution(
        x=0.5 * (x_val + np.swapaxes(x_val, -1, -2)), w=w_val, g=g_val, kappa=k_val, status=status,
        solver=opts.name, solve_time_s=float(sol.solve_time), wall_time_s=wall, iterations=int(sol.iterations),
        build_time_s=build, sigma=float(xs[sigma_col]) / data.normalised_region()[2] if has_region else None,
        cost=float(xs[scalar_col]) * data.unit_cost_points()[1] if objective == "cost" else None,
    )
