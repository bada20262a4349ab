"""Clarabel's conic form written with numpy: packed PSD triangles and affine matrix variables.

Clarabel solves ``min q^T x  s.t.  A x + s = b, s in K``. A linear matrix inequality
G(x) = G0 + sum_j x_j G_j >= 0 is one PSD cone: its rows of b are svec(G0) and its rows of A are
-svec(G_j), with svec Clarabel's packing (upper triangle, column by column, off-diagonals times
sqrt 2). :class:`ConicData` assembles such cones (:mod:`design.lmi_clarabel` writes the LMIs of Theorem 1 /
Corollary 1 with it); :class:`ConicProblem` adds named variable blocks (symmetric, full, diagonal,
scalar matrices as coefficient tensors of their free entries) and one solve, for the smaller
problems of :mod:`design.sector` and :mod:`design.performance`.
"""

from __future__ import annotations

import math
import time
from collections.abc import Mapping
from dataclasses import dataclass, field
from typing import Any

import numpy as np
import scipy.sparse as sp
from numpy.typing import NDArray

from interfaces.arrays import FloatArray

CLARABEL_STATUS = {
    "Solved": "optimal", "AlmostSolved": "optimal_inaccurate", "PrimalInfeasible": "infeasible",
    "AlmostPrimalInfeasible": "infeasible_inaccurate", "DualInfeasible": "unbounded",
    "AlmostDualInfeasible": "unbounded_inaccurate", "MaxIterations": "user_limit", "MaxTime": "user_limit",
}
"""Clarabel's status names -> the cvxpy names used everywhere else (anything else: "solver_error")."""
ACCEPTED = ("optimal", "optimal_inaccurate")


def svec_pattern(d: int) -> tuple[NDArray[np.intp], NDArray[np.intp], FloatArray]:
    """Rows, columns and weights of Clarabel's packed PSD triangle (upper, column by column, sqrt 2)."""
    rows = np.array([i for j in range(d) for i in range(j + 1)], dtype=np.intp)
    cols = np.array([j for j in range(d) for _ in range(j + 1)], dtype=np.intp)
    return rows, cols, np.where(rows == cols, 1.0, math.sqrt(2.0))


def svec(m: FloatArray) -> FloatArray:
    """Pack the last two (symmetric) axes, shape (..., d, d) -> (..., d (d + 1) / 2)."""
    rows, cols, weight = svec_pattern(m.shape[-1])
    out: FloatArray = m[..., rows, cols] * weight
    return out


def sym_basis(n: int, idx: tuple[int, ...]) -> FloatArray:
    """Coefficient matrices of the free entries (p <= q) of a symmetric block on the states ``idx``.

    Entry order: column by column of the block's upper triangle. Shape (len(idx) (len(idx) + 1) / 2, n, n).
    """
    rows, cols, _ = svec_pattern(len(idx))
    out = np.zeros((rows.size, n, n))
    pos = np.arange(rows.size)
    r, c = np.asarray(idx)[rows], np.asarray(idx)[cols]
    out[pos, r, c] = 1.0
    out[pos, c, r] = 1.0
    return out

def with_border(top: FloatArray, d: int) -> FloatArray:
    """Embed (..., n, n) coefficient matrices in the top-left corner of (..., d, d) zeros."""
    out = np.zeros((*top.shape[:-2], d, d))
    n = top.shape[-1]
    out[..., :n, :n] = top
    return out

class ConicError(RuntimeError):
    """Clarabel did not return an accepted solution (infeasible, or a numerical stop)."""


def solve_clarabel(data: ConicData, matrices: tuple[Any, FloatArray], q_vec: FloatArray,
                   settings: Mapping[str, Any]) -> tuple[Any, str]:
    """Minimise q^T x subject to the cones of ``data`` with Clarabel (no quadratic term).

    Parameters
    ----------
    data : ConicData
        The cones (its nonnegative row first, then the PSD cones in order).
    matrices : (A, b)
        ``data.matrices()``, assembled by the caller (so that its build time includes them).
    q_vec : ndarray (n_var,)
        The linear objective.
    settings : mapping of str to object
        Clarabel ``DefaultSettings`` attributes (``tol_gap_abs``, ``max_threads``, ...); not verbose.

    Returns
    -------
    solution, status
        Clarabel's solution and its status in cvxpy's names (:data:`CLARABEL_STATUS`).

    Raises
    ------
    ConicError
        Clarabel failed, or its status is not :data:`ACCEPTED`.
    """
    import clarabel

    cones: list[Any] = [clarabel.NonnegativeConeT(1)] if data.nonneg else []
    cones += [clarabel.PSDTriangleConeT(d) for d in data.psd_dims]
    s = clarabel.DefaultSettings()
    s.verbose = False
    for key, value in settings.items():
        setattr(s, key, value)
    a_mat, b_vec = matrices
    try:
        sol = clarabel.DefaultSolver(sp.csc_matrix((data.n_var, data.n_var)), q_vec, a_mat, b_vec, cones, s).solve()
    except (ValueError, RuntimeError) as exc:
        raise ConicError(f"Clarabel failed: {exc}") from exc
    status = CLARABEL_STATUS.get(str(sol.status), "solver_error")
    if status not in ACCEPTED:
        raise ConicError(f"Clarabel reports '{status}'")
    return sol, status


class ConicData:
    """Clarabel's ``A x + s = b, s in K`` assembled cone by cone.

    Each PSD cone is G(x) = G0 + sum_j x_j G_j >= 0 with s = svec(G(x)): its rows of b are
    svec(G0) and its rows of A are -svec(G_j). One nonnegative row (the scalar variable >= 0)
    comes first, as cvxpy orders its cones.
    """

    def __init__(self, n_var: int, nonneg_col: int | None) -> None:
        self.n_var = n_var
        self.rows: list[NDArray[np.intp]] = []
        self.cols: list[NDArray[np.intp]] = []
        self.vals: list[FloatArray] = []
        self.b: list[FloatArray] = []
        self.psd_dims: list[int] = []
        self.n_rows = 0
        self.nonneg = nonneg_col is not None
        if nonneg_col is not None:
            self.rows.append(np.array([0], dtype=np.intp))
            self.cols.append(np.array([nonneg_col], dtype=np.intp))
            self.vals.append(np.array([-1.0]))
            self.b.append(np.zeros(1))
            self.n_rows = 1

    def psd(self, const: FloatArray, terms: list[tuple[NDArray[np.intp], FloatArray]]) -> None:
        """Append G0 + sum x_j G_j >= 0; ``terms``: (columns (k,), coefficient matrices (k, d, d))."""
        d = const.shape[0]
        self.b.append(svec(const))
        for cols, coef in terms:
            packed = -svec(coef)
            j, r = np.nonzero(packed)
            self.rows.append(self.n_rows + r)
            self.cols.append(cols[j])
            self.vals.append(packed[j, r])
        self.n_rows += d * (d + 1) // 2
        self.psd_dims.append(d)

    def matrices(self) -> tuple[Any, FloatArray]:
        """(A as CSC, b)."""
        a = sp.csc_matrix((np.concatenate(self.vals), (np.concatenate(self.rows), np.concatenate(self.cols))),
                          shape=(self.n_rows, self.n_var))
        return a, np.concatenate(self.b)


@dataclass(frozen=True)
class Variable:
    """A block of decision variables: the columns of its free entries and their coefficient matrices.

    ``basis[p]`` is the matrix the block takes when entry p is 1 and the others 0, so the block's
    value is ``tensordot(x[cols], basis, 1)``.
    """

    cols: NDArray[np.intp]
    basis: FloatArray

    def value(self, x: FloatArray) -> FloatArray:
        """The block's value at the solution vector x."""
        out: FloatArray = np.tensordot(x[self.cols], self.basis, axes=1)
        return out


@dataclass(frozen=True)
class ConicSettings:
    """Clarabel settings of :meth:`ConicProblem.solve` (one thread: repeatable sums)."""

    tol_gap: float = 1e-8
    tol_feas: float = 1e-8
    max_iter: int = 200
    direct_solve_method: str | None = "faer"
    iterative_refinement: bool = True
    extra: dict[str, Any] = field(default_factory=dict)

    def clarabel(self) -> dict[str, Any]:
        """The settings in Clarabel's names (one thread; ``extra`` last, over the others)."""
        out: dict[str, Any] = {"tol_gap_abs": self.tol_gap, "tol_gap_rel": self.tol_gap, "tol_feas": self.tol_feas,
                               "max_iter": self.max_iter, "max_threads": 1,
                               "iterative_refinement_enable": self.iterative_refinement}
        if self.direct_solve_method is not None:
            out["direct_solve_method"] = self.direct_solve_method
        return {**out, **self.extra}


@dataclass(frozen=True)
class ConicSolution:
    """The solution vector, Clarabel's status (cvxpy names) and the times."""

    x: FloatArray
    status: str
    solve_time_s: float
    build_time_s: float
    iterations: int


class ConicProblem:
    """LMIs in affine matrix variables, written as Clarabel's conic data.

    Variables are added with :meth:`symmetric`, :meth:`matrix`, :meth:`diagonal` and
    :meth:`scalar`; :meth:`psd` adds G0 + sum over (variable, coefficients) >= 0 with
    coefficients of shape (entries of the variable, d, d) (:func:`block` places sub-blocks).
    """

    def __init__(self) -> None:
        self.n_var = 0
        self._cones: list[tuple[FloatArray, list[tuple[Variable, FloatArray]]]] = []
        self._t0 = time.perf_counter()

    def _add(self, basis: FloatArray) -> Variable:
        cols = np.arange(self.n_var, self.n_var + basis.shape[0], dtype=np.intp)
        self.n_var += basis.shape[0]
        return Variable(cols, basis)

    def symmetric(self, n: int) -> Variable:
        """A symmetric n x n matrix (n (n + 1) / 2 entries)."""
        return self._add(sym_basis(n, tuple(range(n))))

    def matrix(self, rows: int, cols: int) -> Variable:
        """A full rows x cols matrix (row by row)."""
        basis = np.zeros((rows * cols, rows, cols))
        basis[np.arange(rows * cols), np.repeat(np.arange(rows), cols), np.tile(np.arange(cols), rows)] = 1.0
        return self._add(basis)

    def diagonal(self, n: int) -> Variable:
        """A diagonal n x n matrix."""
        basis = np.zeros((n, n, n))
        basis[np.arange(n), np.arange(n), np.arange(n)] = 1.0
        return self._add(basis)

    def scalar(self) -> Variable:
        """A scalar (as a 1 x 1 matrix)."""
        return self._add(np.ones((1, 1, 1)))

    def psd(self, const: FloatArray, terms: list[tuple[Variable, FloatArray]]) -> None:
        """Add const + sum_v sum_p x_(v, p) coef_v[p] >= 0 (every matrix symmetric, d x d)."""
        d = const.shape[0]
        for var, coef in terms:
            if coef.shape != (var.cols.size, d, d):
                raise ValueError(f"coefficients of shape {coef.shape} for a {var.cols.size}-entry variable, "
                                 f"block {d} x {d}")
        self._cones.append((const, terms))

    def solve(self, objective: list[tuple[Variable, FloatArray]],
              settings: ConicSettings | None = None) -> ConicSolution:
        """Minimise sum_v c_v^T x_v subject to the cones (:func:`solve_clarabel`); raises :class:`ConicError`."""
        opts = settings if settings is not None else ConicSettings()
        data = ConicData(self.n_var, None)
        for const, terms in self._cones:
            data.psd(const, [(var.cols, coef) for var, coef in terms])
        matrices = data.matrices()
        q_vec = np.zeros(self.n_var)
        for var, c in objective:
            q_vec[var.cols] += c
        build = time.perf_counter() - self._t0
        sol, status = solve_clarabel(data, matrices, q_vec, opts.clarabel())
        return ConicSolution(np.asarray(sol.x, dtype=float), status, float(sol.solve_time), build,
                             int(sol.iterations))


def block(d: int, parts: list[tuple[int, int, FloatArray]]) -> FloatArray:
    """Coefficient tensors (p, d, d) assembled from sub-blocks.

    Each part (row, col, c) with c of shape (p, r, k) goes to [row:row + r, col:col + k]; a part off
    the diagonal (row != col) also puts its transpose at [col:col + k, row:row + r]. Parts on the
    diagonal must be symmetric themselves.
    """
    p = parts[0][2].shape[0]
    out = np.zeros((p, d, d))
    for r0, c0, c in parts:
        r, k = c.shape[1:]
        out[:, r0:r0 + r, c0:c0 + k] += c
        if r0 != c0:
            out[:, c0:c0 + k, r0:r0 + r] += np.swapaxes(c, 1, 2)
    return out
