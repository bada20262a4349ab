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
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass, field
from typing import Any, Literal

import cvxpy as cp
import numpy as np
from numpy.typing import NDArray

Objective = Literal["gamma", "kappa"]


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
    """

    kappa_cap: float | None = None
    x_min: float = 0.0
    x_floor_diag: tuple[float, ...] | None = None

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
    tol_gap: float = 1e-7
    tol_feas: float = 1e-7
    iterative_refinement: bool = False
    direct_solve_method: str | None = "faer"
    max_threads: int = 1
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
    """

    a: NDArray[np.float64]
    b: NDArray[np.float64]
    b1: NDArray[np.float64]
    c: NDArray[np.float64]
    alpha: tuple[float, ...]
    mu: tuple[float, ...]
    common_x: bool = False

    @property
    def n_modes(self) -> int:
        """Number of modes."""
        return int(self.a.shape[0])

    @property
    def n_vertices(self) -> int:
        """Vertices per mode."""
        return int(self.a.shape[1])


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
        Including cvxpy compilation.
    iterations : int or None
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


def _sym(m: Any) -> Any:
    return 0.5 * (m + m.T)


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
    if objective == "kappa" and g_fixed is None:
        raise ValueError("objective 'kappa' needs g_fixed")
    n = data.a.shape[-1]
    m = data.b.shape[1]
    nd = data.b1.shape[1]
    nz = data.c.shape[0]
    eps = opts.margin
    region = pole_region if pole_region is not None else PoleRegion()
    bound = gain_bound if gain_bound is not None else GainBound()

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
        b1b1 = data.b1 @ data.b1.T / float(g_fixed)
    for i in range(data.n_modes):
        x = xs[0 if data.common_x else i]
        alpha = data.alpha[i]
        for k in range(data.n_vertices):
            w = ws[i][k]
            n_cl = data.a[i, k] @ x + data.b @ w
            he = n_cl + n_cl.T + alpha * x
            xc = x @ data.c.T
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
                gb = cp.bmat([[kappa * np.eye(m), w], [w.T, x]])
                cons.append(_sym(gb) >> 0)
    if not data.common_x:
        for i in range(data.n_modes):
            for j in range(data.n_modes):
                if i != j:
                    cons.append(_sym(xs[j] - data.mu[j] * xs[i]) << -eps * eye_n)

    if objective == "gamma":
        obj = cp.Maximize(h_inv) if h_inv is not None else cp.Minimize(g)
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
    )
