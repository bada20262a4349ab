"""The LMI problem of Theorem 1 (MPDT, eq. 15) and Corollary 1 (PDT, eq. 17): its data, options and solution.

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

This module owns the statement (:class:`LMIData`, the constraint options, :class:`LMISolution`)
and the scalings both builders share (the Schur fold's g, the certified region's normalisation);
:func:`design.lmi.solve_lmi` builds and solves it (:mod:`design.lmi_clarabel` or :mod:`design.lmi_cvxpy`).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Any, Literal

import numpy as np

from interfaces.arrays import FloatArray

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

    def floor(self, n: int, margin: float) -> FloatArray:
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


class VertexSystems:
    """Vertex systems of the polytopes, one A per mode and vertex: ``a`` of shape (n_modes, n_vertices, n, n)."""

    a: FloatArray

    @property
    def n_modes(self) -> int:
        """Number of modes."""
        return int(self.a.shape[0])

    @property
    def n_vertices(self) -> int:
        """Vertices per mode."""
        return int(self.a.shape[1])


@dataclass(frozen=True)
class LMIData(VertexSystems):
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

    a: FloatArray
    b: FloatArray
    b1: FloatArray
    c: FloatArray
    alpha: tuple[float, ...]
    mu: tuple[float, ...]
    common_x: bool = False
    d: FloatArray | None = None
    box: FloatArray | None = None
    box_level: tuple[float, ...] = ()
    input_rows: FloatArray | None = None
    input_bound: FloatArray | None = None
    cost_points: FloatArray | None = None

    @property
    def has_region(self) -> bool:
        """True when the certified box and the input bound are imposed (they go together)."""
        if (self.box is None) != (self.input_rows is None or self.input_bound is None):
            raise ValueError("the certified box and the input bound are imposed together")
        return self.box is not None

    def region_bounds(self, mode: int) -> tuple[float, FloatArray]:
        """The box level and the input bounds mode ``mode``'s X_i must meet (with a region imposed).

        With one common X (arbitrary switching) the strictest level and bounds over the modes.
        """
        levels = list(self.box_level) if self.box_level else [1.0] * self.n_modes
        bounds = np.asarray(self.input_bound, dtype=float)
        if self.common_x:
            return min(levels), bounds.min(axis=0)
        return levels[mode], bounds[mode]

    def region_levels(self) -> list[tuple[float, FloatArray]]:
        """:meth:`region_bounds` per distinct Lyapunov matrix (one for a common X)."""
        return [self.region_bounds(i) for i in range(1 if self.common_x else self.n_modes)]

    def normalised_region(self) -> tuple[FloatArray, FloatArray, float, FloatArray]:
        """Unit box vertices, unit input rows, the vertices' squared norm and the rows' squared norms.

        The region LMIs are imposed in these terms with tau = sigma |v|^2: X_i - (tau / level_i) v^ v^^T
        >= eps I and tau u_j^2 / (|c_j|^2 |v|^2) - c^_j X_i c^_j^T >= eps, the same conditions as
        above with margins on the scale of X.
        """
        box = np.asarray(self.box, dtype=float)
        rows = np.asarray(self.input_rows, dtype=float)
        v_norm2 = float(np.max(np.sum(box**2, axis=1)))
        c_norm2 = np.sum(rows**2, axis=1)
        return box / math.sqrt(v_norm2), rows / np.sqrt(c_norm2)[:, None], v_norm2, c_norm2

    def unit_cost_points(self) -> tuple[FloatArray, float]:
        """The cost points divided by their largest norm, and that norm squared (the bound is solved as t / |v|^2)."""
        pts = np.asarray(self.cost_points, dtype=float)
        norm2 = float(np.max(np.sum(pts**2, axis=1)))
        return pts / math.sqrt(norm2), norm2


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

    x: FloatArray
    w: FloatArray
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

    def gains(self) -> FloatArray:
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


@dataclass(frozen=True)
class LMIRequest:
    """One solve as posed to a builder (:func:`design.lmi.solve_lmi` checks and completes it).

    Attributes
    ----------
    data : LMIData
    objective : {"gamma", "kappa", "cost"}
    g_fixed : float or None
        gamma0^2 when fixed (objectives "kappa" and "cost").
    region : PoleRegion
    bound : GainBound
    options : SolverOptions
    fixed : FixedStates or None
    structured : bool
        Schur-fold the disturbance channel.
    """

    data: LMIData
    objective: Objective
    g_fixed: float | None
    region: PoleRegion
    bound: GainBound
    options: SolverOptions
    fixed: FixedStates | None
    structured: bool

    def folded_g(self) -> float:
        """The g of the Schur fold that keeps the unfolded block's margin (g fixed).

        [[He, B1, X C^T], [B1^T, -g I, 0], [C X, 0, -I]] <= -eps I holds iff g > eps and the folded
        [[He + B1 B1^T / (g - eps), X C^T], [C X, -I]] <= -eps I: folding with ``g - eps`` makes the
        margin imposed on the 17 x 17 block the margin of eq. (15)/(17) as the certificate checks it.
        """
        g, eps = float(self.g_fixed if self.g_fixed is not None else 0.0), self.options.margin
        if not g > eps:
            raise LMIInfeasible(f"gamma0^2 = {g:g} is not above the margin {eps:g}")
        return g - eps
