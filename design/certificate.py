"""Independent numpy check of an LMI solution (never trust a solver status alone).

At the returned matrices, in the solver's coordinates, :func:`check_certificate`
evaluates with ``numpy.linalg.eigvalsh``:

* every vertex block of eq. (15)/(17) (the full 21 x 21 form, whatever the solver saw);
* the pole-region blocks (half-plane and disk), when a region was imposed;
* every coupling X_j - mu_j X_i (i != j) and X_i > 0;
* the closed-loop eigenvalues of A_ik + B K_ik at every vertex;
* optionally, the vertex block and the closed-loop eigenvalues at random convex
  combinations of the vertices (the interior of the polytope). Because the augmented
  input matrix is vertex independent (:mod:`design.augment`), the block is affine in the
  weights and the interior cannot be worse than the vertices; the sample confirms it.

``min_margin`` is the largest of all the quantities that must be negative: a
certificate is accepted only when it is negative.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

from design.lmi_problem import LMIData, PoleRegion
from interfaces.arrays import FloatArray


@dataclass(frozen=True)
class CertificateReport:
    """The outcome of :func:`check_certificate`.

    Attributes
    ----------
    lmi_max_eig : ndarray (n_modes, n_vertices)
        Largest eigenvalue of each vertex block of eq. (15)/(17).
    region_max_eig : ndarray (n_modes, n_vertices)
        Largest eigenvalue of the pole-region blocks (-inf when no region).
    coupling_max_eig : float
        Largest eigenvalue of X_j - mu_j X_i over i != j (-inf for one X).
    x_min_eig : ndarray (n_modes,)
        Smallest eigenvalue of each X_i.
    closed_loop_max_real : ndarray (n_modes, n_vertices)
        Largest real part of the closed-loop eigenvalues at each vertex.
    max_pole_modulus : float
        Largest closed-loop eigenvalue modulus over all vertices (rad/s).
    interior_max_eig : float or None
        Largest vertex-block eigenvalue at random interior points (None: not sampled).
    interior_max_real : float or None
        Largest closed-loop real part at those points.
    min_margin : float
        The largest of all quantities that must be negative.
    failures : list of str
        What failed (empty when passed).
    box_min_eig : float
        Smallest eigenvalue of [[level_i, v^T], [v, X_i]] over the box vertices and modes
        (+inf when no box was imposed): the box is inside every scaled ellipsoid when positive.
    input_use : float
        Largest sqrt(c_j X_i c_j^T) / input_bound[i, j]: the share of the input headroom the
        ellipsoid {x^T X_i^-1 x <= 1} can use (0 when no bound was imposed; must be below 1).
    """

    lmi_max_eig: FloatArray
    region_max_eig: FloatArray
    coupling_max_eig: float
    x_min_eig: FloatArray
    closed_loop_max_real: FloatArray
    max_pole_modulus: float
    interior_max_eig: float | None
    interior_max_real: float | None
    min_margin: float
    failures: list[str] = field(default_factory=list)
    box_min_eig: float = float("inf")
    input_use: float = 0.0

    @property
    def passed(self) -> bool:
        """True when every checked quantity is negative."""
        return not self.failures


def vertex_block(
    a: FloatArray, b: FloatArray, b1: FloatArray, c: FloatArray,
    x: FloatArray, w: FloatArray, alpha: float, g: float,
    d: FloatArray | None = None,
) -> FloatArray:
    """The matrix of eq. (15)/(17) at one vertex (must be negative definite).

    With ``d`` (z = C x + D v, control effort in z) the last column is X C^T + W^T D^T.
    """
    n_cl = a @ x + b @ w
    nd, nz = b1.shape[1], c.shape[0]
    cx = c @ x if d is None else c @ x + d @ w
    top = np.hstack([n_cl + n_cl.T + alpha * x, b1, cx.T])
    mid = np.hstack([b1.T, -g * np.eye(nd), np.zeros((nd, nz))])
    bot = np.hstack([cx, np.zeros((nz, nd)), -np.eye(nz)])
    m = np.vstack([top, mid, bot])
    out: FloatArray = 0.5 * (m + m.T)
    return out


def region_blocks(
    a: FloatArray, b: FloatArray, x: FloatArray, w: FloatArray,
    region: PoleRegion,
) -> list[FloatArray]:
    """The Chilali-Gahinet blocks of the imposed region (each must be negative definite)."""
    n_cl = a @ x + b @ w
    out = []
    if region.max_real_part is not None:
        out.append(n_cl + n_cl.T - 2.0 * region.max_real_part * x)
    if region.disk_radius is not None:
        r, q = region.disk_radius, region.disk_center
        off = q * x + n_cl
        m = np.block([[-r * x, off], [off.T, -r * x]])
        out.append(0.5 * (m + m.T))
    return out


def _lam_max(m: FloatArray) -> float:
    return float(np.linalg.eigvalsh(0.5 * (m + m.T))[-1])


def check_certificate(
    data: LMIData, x: FloatArray, w: FloatArray, g: float, *,
    pole_region: PoleRegion | None = None, interior_samples: int = 0, seed: int = 0,
    region_sigma: float | None = None,
) -> CertificateReport:
    """Evaluate every condition of the certificate at the given matrices.

    Parameters
    ----------
    data : LMIData
        Vertex systems in the coordinates of ``x`` and ``w``.
    x : ndarray (n_modes, n, n)
    w : ndarray (n_modes, n_vertices, m, n)
    g : float
        gamma0^2.
    pole_region : PoleRegion, optional
        The region that was imposed (checked when given).
    interior_samples : int
        Random convex combinations of the vertices checked per mode.
    seed : int
        Seed for those samples.
    region_sigma : float, optional
        sigma = 1/rho of the certified region (required when ``data`` imposes one).
    """
    nm, nv = data.n_modes, data.n_vertices
    region = pole_region if pole_region is not None else PoleRegion()
    failures: list[str] = []
    lmi = np.empty((nm, nv))
    reg = np.full((nm, nv), -np.inf)
    clr = np.empty((nm, nv))
    xmin = np.array([float(np.linalg.eigvalsh(x[i])[0]) for i in range(nm)])
    modulus = 0.0
    for i in range(nm):
        if xmin[i] <= 0:
            failures.append(f"X_{i} is not positive definite (smallest eigenvalue {xmin[i]:.3g})")
            continue
        xinv = np.linalg.inv(x[i])
        for k in range(nv):
            lmi[i, k] = _lam_max(vertex_block(data.a[i, k], data.b, data.b1, data.c, x[i], w[i, k], data.alpha[i], g,
                                              data.d))
            blocks = region_blocks(data.a[i, k], data.b, x[i], w[i, k], region)
            if blocks:
                reg[i, k] = max(_lam_max(bk) for bk in blocks)
            ev = np.linalg.eigvals(data.a[i, k] + data.b @ (w[i, k] @ xinv))
            clr[i, k] = float(ev.real.max())
            modulus = max(modulus, float(np.abs(ev).max()))
    if failures:
        lmi[:] = np.inf
        clr[:] = np.inf
    coupling = -np.inf
    if not data.common_x:
        for i in range(nm):
            for j in range(nm):
                if i != j:
                    coupling = max(coupling, _lam_max(x[j] - data.mu[j] * x[i]))
    interior_eig: float | None = None
    interior_re: float | None = None
    if interior_samples > 0 and not failures:
        rng = np.random.default_rng(seed)
        interior_eig, interior_re = -np.inf, -np.inf
        for i in range(nm):
            xinv = np.linalg.inv(x[i])
            for lam in rng.dirichlet(np.ones(nv), size=interior_samples):
                a_l = np.tensordot(lam, data.a[i], axes=1)
                w_l = np.tensordot(lam, w[i], axes=1)
                blk = vertex_block(a_l, data.b, data.b1, data.c, x[i], w_l, data.alpha[i], g, data.d)
                interior_eig = max(interior_eig, _lam_max(blk))
                ev = np.linalg.eigvals(a_l + data.b @ (w_l @ xinv))
                interior_re = max(interior_re, float(ev.real.max()))
    box_eig, input_use, input_excess = _region_checks(data, x, region_sigma)
    if box_eig <= 0:
        failures.append(f"certified box not inside the scaled Lyapunov ellipsoid: smallest eigenvalue {box_eig:.3g}")
    if input_use >= 1:
        failures.append(f"input bound c X c^T <= u^2 fails: the ellipsoid reaches {input_use:.3g} x the headroom")
    worst_lmi = float(lmi.max())
    if worst_lmi >= 0:
        mode, vertex = (int(q) for q in np.unravel_index(int(np.argmax(lmi)), lmi.shape))
        failures.append(f"LMI (15)/(17) fails at mode {mode}, vertex {vertex}: largest eigenvalue {worst_lmi:.3g}")
    worst_reg = float(reg.max())
    if worst_reg >= 0:
        failures.append(f"pole-region LMI fails: largest eigenvalue {worst_reg:.3g}")
    if coupling >= 0:
        failures.append(f"coupling X_j < mu_j X_i fails: largest eigenvalue {coupling:.3g}")
    worst_re = float(clr.max())
    if worst_re >= 0:
        failures.append(f"closed loop unstable at a vertex: largest real part {worst_re:.3g}")
    if interior_eig is not None and interior_eig >= 0:
        failures.append(f"LMI fails inside the polytope: largest eigenvalue {interior_eig:.3g}")
    candidates = [worst_lmi, worst_reg, coupling, -float(xmin.min()), -box_eig, input_excess]
    if interior_eig is not None:
        candidates.append(interior_eig)
    return CertificateReport(
        lmi_max_eig=lmi, region_max_eig=reg, coupling_max_eig=float(coupling), x_min_eig=xmin,
        closed_loop_max_real=clr, max_pole_modulus=modulus, interior_max_eig=interior_eig,
        interior_max_real=interior_re, min_margin=float(max(candidates)), failures=failures,
        box_min_eig=box_eig, input_use=input_use,
    )


def _region_checks(data: LMIData, x: FloatArray, sigma: float | None) -> tuple[float, float, float]:
    """(smallest box-LMI eigenvalue, largest input-headroom share, largest c X c^T - sigma u^2) over the modes.

    The box LMI is checked as [[rho level_i, v^T], [v, X_i]] >= 0 with rho = 1/sigma, the input
    bound as c_j X_i c_j^T <= sigma u_j^2. Every mode's X_i is checked against its own level and
    bounds; a common X (arbitrary switching) against the strictest of all modes (as
    :func:`design.lmi.solve_lmi` imposes them, :meth:`design.lmi_problem.LMIData.region_bounds`).
    """
    box_eig, use, excess = float("inf"), 0.0, -float("inf")
    if not data.has_region:
        return box_eig, use, excess
    if sigma is None or not sigma > 0:
        return -float("inf"), float("inf"), float("inf")
    box, rows = np.asarray(data.box, dtype=float), np.asarray(data.input_rows, dtype=float)
    n = x.shape[-1]
    for i in range(data.n_modes):
        level, u_max = data.region_bounds(i)
        for v in box:
            m = np.zeros((n + 1, n + 1))
            m[0, 0] = level / sigma
            m[0, 1:] = m[1:, 0] = v
            m[1:, 1:] = x[i]
            box_eig = min(box_eig, float(np.linalg.eigvalsh(0.5 * (m + m.T))[0]))
        for j, cj in enumerate(rows):
            reach = float(cj @ x[i] @ cj)
            use = max(use, math.sqrt(max(reach, 0.0) / sigma) / float(u_max[j]))
            excess = max(excess, reach - sigma * float(u_max[j]) ** 2)
    return box_eig, use, excess
