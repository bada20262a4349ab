"""The LMI problems of Theorem 1 (MPDT, eq. 15) and Corollary 1 (PDT, eq. 17) in cvxpy.

Decision variables (solver coordinates, see :mod:`design.synthesis` for the scaling):
X_i = X_i^T > 0 per mode, W_ik per mode and vertex, g = gamma0^2. For every mode i
and vertex k,

    [ He(A_ik X_i + B W_ik) + alpha_i X_i    B1      X_i C^T ]
    [ *                                      -g I    0       ]  <= -eps I,
    [ *                                      *       -I      ]

and for every ordered pair i != j, X_j - mu_j X_i <= -eps I (PDT: one alpha, one mu;
arbitrary switching: one common X, no coupling). Margins ``eps`` replace the strict
inequalities. Gains: K_ik = W_ik X_i^-1.

Optional constraints:

* a Chilali-Gahinet LMI region for the closed-loop poles at every vertex: the
  half-plane Re(s) < -h, He(A X + B W) + 2 h X <= -eps I, and the disk |s + q| < r,
  [[-r X, q X + A X + B W], [*, -r X]] <= -eps I (:class:`PoleRegion`);
* a gain bound [[kappa I, W_ik], [W_ik^T, X_i]] >= 0, i.e. K_ik X_i K_ik^T <= kappa I,
  with X_i >= x_min I (:class:`GainBound`).

Two formulations share this code. The *structured* one (ours) Schur-eliminates the
disturbance channel: the rows and columns of B1 and -g I fold into B1 B1^T / g, so each
vertex LMI is 17 x 17 instead of 21 x 21. With g fixed (step 2 of the two-step design)
that term is constant; with g free (step 1) it is linear in h = 1/g, and minimising g is
solved as the equivalent problem of maximising h. The *straightforward* one keeps the
21 x 21 blocks and minimises g directly. The solver is always named.

Two builders produce the solver's problem. With Clarabel and the structured formulation
(ours), :func:`solve_lmi` writes the conic data ``min c^T x, A x + s = b, s in K`` itself:
every block is an affine matrix function of the stacked entries of X_i, W_ik and the
scalar (h or kappa), its coefficient matrices are formed with numpy for all entries at
once, and Clarabel receives them in its packed form (upper triangle, column by column,
off-diagonals times sqrt 2). This is the problem cvxpy would build from the same
constraints, in the same cone order, without its canonicalisation (about 0.2 to 1 s per
solve here, and 1.4 s to import cvxpy). Every other case (the unstructured variants, SCS)
is modelled in cvxpy, imported only then.
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass, field
from typing import Any, Literal

import numpy as np
import scipy.sparse as sp
from numpy.typing import NDArray

from design.conic import ACCEPTED, CLARABEL_STATUS, ConicData, sym_basis, with_border

Objective = Literal["gamma", "kappa", "cost"]


class LMIInfeasible(RuntimeError):
    """The LMI problem has no solution (solver status infeasible), or the solver failed."""


@dataclass(frozen=True)
class PoleRegion:
    """Chilali-Gahinet LMI region for the closed-loop poles at every vertex.

    Attributes
    ----------
    max_real_part : float or None
        Half-plane Re(s) < max_real_part (negative), or None. The performance LMI already
        implies Re(s) < -alpha_i/2.
    disk_radius : float or None
        Disk |s + disk_center| < disk_radius (rad/s), or None.
    disk_center : float
        q >= 0: the disk is centred at -q.
    """

    max_real_part: float | None = None
    disk_radius: float | None = None
    disk_center: float = 0.0

    def to_json(self) -> dict[str, float | None]:
        """JSON-ready description."""
        return {"max_real_part": self.max_real_part, "disk_radius": self.disk_radius, "disk_center": self.disk_center}


@dataclass(frozen=True)
class GainBound:
    """The gain bound K X K^T <= kappa I with X >= x_min I (solver coordinates).

    Attributes
    ----------
    kappa_cap : float or None
        In a gamma-minimising solve: the fixed bound kappa <= kappa_cap (None: no bound).
    x_min : float
        X_i >= x_min I.
    x_floor_diag : tuple of float or None
        Instead of x_min: X_i >= diag(x_floor_diag) (the same bound stated in other coordinates).
    channel_weights : tuple of float or None
        R = diag(channel_weights): the bound becomes R K X K^T R <= kappa I, so that a channel
        weighted r may use 1/r of the others' output over the ellipsoid (None: R = I).
    """

    kappa_cap: float | None = None
    x_min: float = 0.0
    x_floor_diag: tuple[float, ...] | None = None
    channel_weights: tuple[float, ...] | None = None

    def floor(self, n: int, margin: float) -> NDArray[np.float64]:
        """The matrix X_i must dominate."""
        if self.x_floor_diag is not None:
            return np.diag(np.maximum(np.array(self.x_floor_diag), margin))
        return max(self.x_min, margin) * np.eye(n)


@dataclass(frozen=True)
class SolverOptions:
    """Solver name and tolerances (Clarabel names; others get their defaults).

    Our defaults: Clarabel's supernodal ``faer`` factorisation without iterative refinement,
    on one thread (a multi-threaded factorisation sums in a varying order, and two runs then
    differ in gamma0 by about 1e-5 relative; one thread is as fast here and repeatable); the
    certificate check, not the solver, decides acceptance.
    """

    name: str = "CLARABEL"
    margin: float = 1e-5
    tol_gap: float = 1e-6
    tol_feas: float = 1e-6
    iterative_refinement: bool = False
    direct_solve_method: str | None = "faer"
    max_threads: int = 1
    modeller: str = "direct"
    """``"direct"``: Clarabel's conic data written with numpy (fast); ``"cvxpy"``: the same
    problem modelled in cvxpy and handed to Clarabel through it (the reference modelling;
    ``tests/test_lmi_conic.py`` checks that both give the same gamma0 and kappa)."""
    extra: dict[str, Any] = field(default_factory=dict)

    def solver_kwargs(self) -> dict[str, Any]:
        """Keyword arguments for ``Problem.solve``."""
        kw: dict[str, Any] = dict(self.extra)
        if self.name == "CLARABEL":
            kw.setdefault("tol_gap_abs", self.tol_gap)
            kw.setdefault("tol_gap_rel", self.tol_gap)
            kw.setdefault("tol_feas", self.tol_feas)
            kw.setdefault("iterative_refinement_enable", self.iterative_refinement)
            if self.direct_solve_method is not None:
                kw.setdefault("direct_solve_method", self.direct_solve_method)
            kw.setdefault("max_threads", self.max_threads)
        return kw


@dataclass(frozen=True)
class LMIData:
    """Vertex systems in solver coordinates.

    Attributes
    ----------
    a : ndarray (n_modes, n_vertices, n, n)
    b : ndarray (n, m)
        Input matrix (vertex independent).
    b1 : ndarray (n, n_d)
    c : ndarray (n_z, n)
    alpha, mu : tuple of float
        Per mode.
    common_x : bool
        One X for every mode (arbitrary switching); no coupling constraints.
    d : ndarray (n_z, m), optional
        Feedthrough of the controller output into z (z = C x + D v: control effort in the
        performance output); None for none. Its LMI column is X C^T + W^T D^T.
    box : ndarray (n_box, n), optional
        Points (the vertices of the certified deviation box, one of each +- pair) that every
        mode's ellipsoid {x : x^T X_i^-1 x <= rho box_level_i} contains. The level rho = 1/sigma
        is one decision variable for all modes: v^T X_i^-1 v <= box_level_i / sigma, i.e. the
        LMI X_i - (sigma / box_level_i) v v^T >= 0, linear in (X_i, sigma) (Boyd et al. 1994,
        sec. 5.2.2, with the level free).
    box_level : tuple of float
        Per mode: 1 / (the growth of V across switches), so that trajectories from the box
        stay in {x^T X_i^-1 x <= rho} (docs/synthesis.md, the certified region).
    input_rows, input_bound : ndarray (m, n) and (n_modes, m), optional
        Input channel j is c_j x (the actuator filter's output); over {x^T X_i^-1 x <= rho} it
        stays within +-input_bound[i, j]: c_j X_i c_j^T <= sigma input_bound[i, j]^2
        (Boyd et al. 1994, sec. 7.2.3). ``box`` and the input bound go together.
    cost_points : ndarray (n_p, n), optional
        Initial states whose guaranteed cost v^T X_i^-1 v >= integral of |z|^2 (d = 0: the z rows
        of the performance LMI make V a bound on the output energy; Petersen and McFarlane's
        guaranteed-cost control) ``objective="cost"`` minimises.
    """

    a: NDArray[np.float64]
    b: NDArray[np.float64]
    b1: NDArray[np.float64]
    c: NDArray[np.float64]
    alpha: tuple[float, ...]
    mu: tuple[float, ...]
    common_x: bool = False
    d: NDArray[np.float64] | None = None
    box: NDArray[np.float64] | None = None
    box_level: tuple[float, ...] = ()
    input_rows: NDArray[np.float64] | None = None
    input_bound: NDArray[np.float64] | None = None
    cost_points: NDArray[np.float64] | None = None

    @property
    def n_modes(self) -> int:
        """Number of modes."""
        return int(self.a.shape[0])

    @property
    def n_vertices(self) -> int:
        """Vertices per mode."""
        return int(self.a.shape[1])

    @property
    def has_region(self) -> bool:
        """True when the certified box and the input bound are imposed (they go together)."""
        if (self.box is None) != (self.input_rows is None or self.input_bound is None):
            raise ValueError("the certified box and the input bound are imposed together")
        return self.box is not None


@dataclass(frozen=True)
class LMISolution:
    """Returned matrices and how the solve went.

    Attributes
    ----------
    x : ndarray (n_modes, n, n)
        X_i (repeated when common).
    w : ndarray (n_modes, n_vertices, m, n)
    g : float
        gamma0^2 used in (or returned by) the solve.
    kappa : float or None
    status : str
    solver : str
    solve_time_s : float
        Solver time as reported by the solver.
    wall_time_s : float
        Building (our conic data, or cvxpy compilation) and solving.
    iterations : int or None
    build_time_s : float
        Of ``wall_time_s``: building the solver's data (cvxpy: its compilation time).
    sigma : float or None
        1 / rho, the level of the certified region (None when no region was imposed).
    cost : float or None
        With ``objective="cost"``: the bound t on v^T X_i^-1 v over the cost points.
    """

    x: NDArray[np.float64]
    w: NDArray[np.float64]
    g: float
    kappa: float | None
    status: str
    solver: str
    solve_time_s: float
    wall_time_s: float
    iterations: int | None
    build_time_s: float = 0.0
    sigma: float | None = None
    cost: float | None = None

    @property
    def gamma0(self) -> float:
        """sqrt(g)."""
        return math.sqrt(self.g)

    def gains(self) -> NDArray[np.float64]:
        """K_ik = W_ik X_i^-1 in solver coordinates, shape (n_modes, n_vertices, m, n)."""
        out = np.empty_like(self.w)
        for i in range(self.w.shape[0]):
            xinv = np.linalg.inv(self.x[i])
            for k in range(self.w.shape[1]):
                out[i, k] = self.w[i, k] @ xinv
        return out


@dataclass(frozen=True)
class FixedStates:
    """States that the gains do not use, with a Lyapunov block of their own.

    X_i = blockdiag(X_i,free, X_i,other) after permutation (no cross terms) and
    W_ik = [W_ik,free, 0]: K_ik is zero on the other states.

    Attributes
    ----------
    free : tuple of int
        Indices of the states whose X block and gain columns are free; the other
        states get a symmetric block of their own.
    """

    free: tuple[int, ...]





def _folded_g(g: float, eps: float) -> float:
    """The g of the Schur fold that keeps the unfolded block's margin (g fixed).

    [[He, B1, X C^T], [B1^T, -g I, 0], [C X, 0, -I]] <= -eps I holds iff g > eps and the folded
    [[He + B1 B1^T / (g - eps), X C^T], [C X, -I]] <= -eps I: folding with ``g - eps`` makes the
    margin imposed on the 17 x 17 block the margin of eq. (15)/(17) as the certificate checks it.
    """
    if not g > eps:
        raise LMIInfeasible(f"gamma0^2 = {g:g} is not above the margin {eps:g}")
    return g - eps


def _region_levels(data: LMIData) -> list[tuple[float, NDArray[np.float64]]]:
    """Per distinct Lyapunov matrix: the box level and the input bounds it must meet.

    With one common X (arbitrary switching) the strictest level and bounds over the modes.
    """
    levels = list(data.box_level) if data.box_level else [1.0] * data.n_modes
    bounds = np.asarray(data.input_bound, dtype=float)
    if data.common_x:
        return [(min(levels), bounds.min(axis=0))]
    return [(levels[i], bounds[i]) for i in range(data.n_modes)]


def _region_normalised(data: LMIData) -> tuple[NDArray[np.float64], NDArray[np.float64], float, NDArray[np.float64]]:
    """Unit box vertices, unit input rows, the vertices' squared norm and the rows' squared norms.

    The region LMIs are imposed in these terms with tau = sigma |v|^2: X_i - (tau / level_i) v^ v^^T
    >= eps I and tau u_j^2 / (|c_j|^2 |v|^2) - c^_j X_i c^_j^T >= eps, the same conditions as in
    :class:`LMIData` with margins on the scale of X.
    """
    box = np.asarray(data.box, dtype=float)
    rows = np.asarray(data.input_rows, dtype=float)
    v_norm2 = float(np.max(np.sum(box**2, axis=1)))
    c_norm2 = np.sum(rows**2, axis=1)
    return box / math.sqrt(v_norm2), rows / np.sqrt(c_norm2)[:, None], v_norm2, c_norm2


def _unit_points(points: NDArray[np.float64] | None) -> tuple[NDArray[np.float64], float]:
    """Points divided by their largest norm, and that norm squared (the cost bound is solved as t / |v|^2)."""
    pts = np.asarray(points, dtype=float)
    norm2 = float(np.max(np.sum(pts**2, axis=1)))
    return pts / math.sqrt(norm2), norm2


def _solve_clarabel_direct(
    data: LMIData, *, objective: Objective, g_fixed: float | None, region: PoleRegion, bound: GainBound,
    opts: SolverOptions, fixed: FixedStates | None,
) -> LMISolution:
    """The structured problem (Schur-folded blocks) written as conic data and solved by Clarabel."""
    import clarabel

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
        vert_const[:n, :n] -= b1b1 / _folded_g(float(g_fixed), eps)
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
        box_hat, rows_hat, v_norm2, c_norm2 = _region_normalised(data)
        cxc = np.einsum("jp,kpq,jq->kj", rows_hat, x_basis, rows_hat)
        for li, (level, u_max) in enumerate(_region_levels(data)):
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
        pts = _unit_points(data.cost_points)[0]
        for li in range(n_x):
            for v in pts:
                const = -eps * np.eye(n + 1)
                const[0, 1:] = const[1:, 0] = v
                cone.psd(const, [(x_cols[li], bx), (scalar, t_coef)])

    a_mat, b_vec = cone.matrices()
    q_vec = np.zeros(n_var)
    if has_scalar:
        q_vec[scalar_col] = -1.0 if objective == "gamma" else 1.0             # maximise h, or minimise kappa / t
    cones: list[Any] = [clarabel.NonnegativeConeT(1)] if cone.nonneg else []
    cones += [clarabel.PSDTriangleConeT(d) for d in cone.psd_dims]
    settings = clarabel.DefaultSettings()
    settings.verbose = False
    for key, value in opts.solver_kwargs().items():
        setattr(settings, key, value)
    build = time.perf_counter() - t0
    try:
        solver = clarabel.DefaultSolver(sp.csc_matrix((n_var, n_var)), q_vec, a_mat, b_vec, cones, settings)
        sol = solver.solve()
    except (ValueError, RuntimeError) as exc:
        raise LMIInfeasible(f"{opts.name} failed: {exc}") from exc
    wall = time.perf_counter() - t0
    status = CLARABEL_STATUS.get(str(sol.status), "solver_error")
    if status not in ACCEPTED:
        raise LMIInfeasible(f"{opts.name} reports '{status}'")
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
        build_time_s=build, sigma=float(xs[sigma_col]) / _region_normalised(data)[2] if has_region else None,
        cost=float(xs[scalar_col]) * _unit_points(data.cost_points)[1] if objective == "cost" else None,
    )


def _sym(m: Any) -> Any:
    return 0.5 * (m + m.T)


def _solve_cvxpy(
    data: LMIData, *, objective: Objective, g_fixed: float | None, region: PoleRegion, bound: GainBound,
    structured: bool, opts: SolverOptions, fixed: FixedStates | None,
) -> LMISolution:
    """The problem modelled in cvxpy (the unstructured variants, and any solver but Clarabel)."""
    import importlib

    cp: Any = importlib.import_module("cvxpy")  # cvxpy's exports (bmat, reshape, ...) are not typed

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
        b1b1 = data.b1 @ data.b1.T / _folded_g(float(g_fixed), eps)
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
        box_hat, rows_hat, v_norm2, c_norm2 = _region_normalised(data)
        tau = cp.Variable(name="tau", nonneg=True)
        for li, (level, u_max) in enumerate(_region_levels(data)):
            for v in box_hat:
                cons.append(_sym(xs[li] - (tau / level) * np.outer(v, v)) >> eps * eye_n)
            for j, cj in enumerate(rows_hat):
                cons.append(cj @ xs[li] @ cj <= tau * float(u_max[j]) ** 2 / (c_norm2[j] * v_norm2) - eps)

    t_cost: Any = None
    if objective == "cost":
        assert data.cost_points is not None
        t_cost = cp.Variable(name="t")
        for x in xs[:n_x]:
            for v in _unit_points(data.cost_points)[0]:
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
        sigma=None if tau is None else float(tau.value) / _region_normalised(data)[2],
        cost=None if t_cost is None else float(t_cost.value) * _unit_points(data.cost_points)[1],
    )


def solve_lmi(
    data: LMIData,
    *,
    objective: Objective,
    g_fixed: float | None = None,
    pole_region: PoleRegion | None = None,
    gain_bound: GainBound | None = None,
    structured: bool = True,
    options: SolverOptions | None = None,
    fixed: FixedStates | None = None,
) -> LMISolution:
    """Build and solve eq. (15)/(17) with the optional pole region and gain bound.

    Parameters
    ----------
    data : LMIData
        The vertex systems (solver coordinates).
    objective : {"gamma", "kappa"}
        Minimise g = gamma0^2, or minimise kappa with g fixed to ``g_fixed``.
    g_fixed : float, optional
        Required for ``objective="kappa"``.
    pole_region, gain_bound : optional
        See :class:`PoleRegion`, :class:`GainBound`. With ``objective="kappa"`` the gain
        bound's kappa is the objective; with "gamma" its ``kappa_cap`` (if any) is fixed.
    structured : bool
        Schur-eliminate the disturbance channel (17 x 17 blocks; with g free, maximise 1/g).
    options : SolverOptions, optional
        Solver and tolerances (default: Clarabel).
    fixed : FixedStates, optional
        Restrict X_i to block-diagonal form and K_ik to zero on the non-free states:
        fewer decision variables, the same full-size blocks.

    Raises
    ------
    LMIInfeasible
        When the solver reports infeasibility or fails.
    """
    opts = options if options is not None else SolverOptions()
    if objective in ("kappa", "cost") and g_fixed is None:
        raise ValueError(f"objective {objective!r} needs g_fixed")
    if objective == "cost" and data.cost_points is None:
        raise ValueError("objective 'cost' needs cost points (LMIData.cost_points)")
    if objective == "gamma" and g_fixed is not None:
        raise ValueError("objective 'gamma' minimises g: no g_fixed")
    region = pole_region if pole_region is not None else PoleRegion()
    bound = gain_bound if gain_bound is not None else GainBound()
    if opts.modeller not in ("direct", "cvxpy"):
        raise ValueError(f"modeller must be 'direct' or 'cvxpy', got {opts.modeller!r}")
    if structured and opts.name == "CLARABEL" and opts.modeller == "direct":
        return _solve_clarabel_direct(data, objective=objective, g_fixed=g_fixed, region=region, bound=bound,
                                      opts=opts, fixed=fixed)
    return _solve_cvxpy(data, objective=objective, g_fixed=g_fixed, region=region, bound=bound,
                        structured=structured, opts=opts, fixed=fixed)
