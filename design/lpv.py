"""Polynomial LPV fit of the trim Jacobians (MODEL.md section 2, step 3; paper App. A).

Every entry of A and B is fitted by least squares over a trim grid as

    p(V, H) = c0 + c1 V + c2 V^2 + c3 H + c4 V H,

the form of the paper's Appendix A. The fit is computed in normalised coordinates
v = (V - V_c)/V_s, h = (H - H_c)/H_s for conditioning and reported in the paper's
raw form.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass

import numpy as np

from design.linearize import linearize, output_matrix
from design.trim import TrimGrid, trim_grid
from interfaces.arrays import FloatArray
from interfaces.envelope import DEFAULT_ENVELOPE, Envelope
from interfaces.paper_form import N_TERMS, TERM_NAMES, NormalisedBasis, paper_basis
from interfaces.state import N_INPUTS, N_STATES
from plant_sim.params import VehicleParams

__all__ = ["TERM_NAMES", "LPVModel", "fit_lpv", "jacobians_on_grid", "relative_error"]


def relative_error(err: FloatArray, size: FloatArray) -> FloatArray:
    """``err / size`` entry by entry, 0 where ``size`` is 0 (an entry that is identically zero)."""
    out: FloatArray = np.where(size > 0, err / np.where(size > 0, size, 1.0), 0.0)
    return out


@dataclass(frozen=True)
class LPVModel(NormalisedBasis):
    """A(V, H), B(V, H) as polynomials of the paper's form, with fit diagnostics.

    Attributes
    ----------
    v_center_ftps, v_scale_ftps, h_center_ft, h_scale_ft : float
        The normalisation v = (V - v_center)/v_scale, h = (H - h_center)/h_scale
        (:class:`interfaces.paper_form.NormalisedBasis`, whose ``basis`` gives the regressors).
    coef_a : ndarray, shape (9, 9, 5)
        Coefficients in normalised coordinates, basis [1, v, v^2, h, v h].
    coef_b : ndarray, shape (9, 2, 5)
    grid : TrimGrid
        The trims the fit was made on.
    jac_a, jac_b : ndarray, shapes (nV, nH, 9, 9) and (nV, nH, 9, 2)
        The trim Jacobians on that grid.
    """

    coef_a: FloatArray
    coef_b: FloatArray
    grid: TrimGrid
    jac_a: FloatArray
    jac_b: FloatArray

    def evaluate(self, velocity_ftps: float, altitude_ft: float) -> tuple[FloatArray, FloatArray]:
        """Return (A, B) of the fitted LPV model at (V, H) (paper eq. 2)."""
        phi = self.basis(velocity_ftps, altitude_ft)
        return self.coef_a @ phi, self.coef_b @ phi

    @property
    def c(self) -> FloatArray:
        """C of eq. (2) (constant)."""
        return output_matrix()

    def raw_coefficients(self) -> tuple[FloatArray, FloatArray]:
        """Coefficients in the paper's raw form c0 + c1 V + c2 V^2 + c3 H + c4 V H.

        Returns
        -------
        tuple of ndarray
            Shapes (9, 9, 5) and (9, 2, 5).
        """
        vc, vs, hc, hs = self.v_center_ftps, self.v_scale_ftps, self.h_center_ft, self.h_scale_ft
        # normalised basis = M @ raw basis [1, V, V^2, H, VH]
        m = np.zeros((N_TERMS, N_TERMS))
        m[0, 0] = 1.0
        m[1, 0], m[1, 1] = -vc / vs, 1.0 / vs
        m[2, 0], m[2, 1], m[2, 2] = vc * vc / vs**2, -2.0 * vc / vs**2, 1.0 / vs**2
        m[3, 0], m[3, 3] = -hc / hs, 1.0 / hs
        m[4, 0], m[4, 1], m[4, 3], m[4, 4] = vc * hc / (vs * hs), -hc / (vs * hs), -vc / (vs * hs), 1.0 / (vs * hs)
        return self.coef_a @ m, self.coef_b @ m

    def fit_errors(self) -> dict[str, FloatArray]:
        """Per-entry fit errors over the grid.

        Returns
        -------
        dict
            ``abs_a`` (9, 9) and ``abs_b`` (9, 2): max |fit - Jacobian|;
            ``rel_a``, ``rel_b``: that divided by max |Jacobian| of the entry
            (0 where the entry is identically zero).
        """
        vs = self.grid.velocities_ftps
        hs = self.grid.altitudes_ft
        vv, hh = np.meshgrid(vs, hs, indexing="ij")
        phi = self.basis(vv, hh)  # (nV, nH, 5)
        fa = np.einsum("ijt,vht->vhij", self.coef_a, phi)
        fb = np.einsum("ijt,vht->vhij", self.coef_b, phi)
        out: dict[str, FloatArray] = {}
        for key, fit, jac in (("a", fa, self.jac_a), ("b", fb, self.jac_b)):
            err = np.max(np.abs(fit - jac), axis=(0, 1))
            scale = np.max(np.abs(jac), axis=(0, 1))
            out[f"abs_{key}"] = err
            out[f"rel_{key}"] = relative_error(err, scale)
        return out

    def worst_relative_fit_error(self) -> float:
        """The largest relative fit error over all entries of A and B."""
        e = self.fit_errors()
        return float(max(e["rel_a"].max(), e["rel_b"].max()))


def jacobians_on_grid(p: VehicleParams, grid: TrimGrid) -> tuple[FloatArray, FloatArray]:
    """Complex-step Jacobians (A, B) at every trim of the grid."""
    nv, nh = len(grid.velocities_ftps), len(grid.altitudes_ft)
    ja = np.empty((nv, nh, N_STATES, N_STATES))
    jb = np.empty((nv, nh, N_STATES, N_INPUTS))
    for i, row in enumerate(grid.points):
        for j, tp in enumerate(row):
            lm = linearize(p, tp.state, tp.input)
            ja[i, j], jb[i, j] = lm.a, lm.b
    return ja, jb


def fit_lpv(
    p: VehicleParams, *, envelope: Envelope = DEFAULT_ENVELOPE, n_velocity: int = 17, n_altitude: int = 11,
    progress: Callable[[int, int], None] | None = None,
) -> LPVModel:
    """Trim on a grid, linearize, and fit the paper's polynomial form to every entry.

    Parameters
    ----------
    p : VehicleParams
        The vehicle.
    envelope : Envelope
        The fit region.
    n_velocity, n_altitude : int
        Grid size (at least 3 and 2: the form has 5 terms).
    progress : callable, optional
        ``progress(done, total)`` while trimming.
    """
    if n_velocity < 3 or n_altitude < 2:
        raise ValueError("the fit needs at least 3 velocities and 2 altitudes")
    vs = np.linspace(envelope.velocity_min_ftps, envelope.velocity_max_ftps, n_velocity)
    hs = np.linspace(envelope.altitude_min_ft, envelope.altitude_max_ft, n_altitude)
    grid = trim_grid(p, vs, hs, envelope=envelope, progress=progress)
    ja, jb = jacobians_on_grid(p, grid)
    vc = 0.5 * (envelope.velocity_min_ftps + envelope.velocity_max_ftps)
    vsc = 0.5 * (envelope.velocity_max_ftps - envelope.velocity_min_ftps)
    hc = 0.5 * (envelope.altitude_min_ft + envelope.altitude_max_ft)
    hsc = 0.5 * (envelope.altitude_max_ft - envelope.altitude_min_ft)
    vv, hh = np.meshgrid((vs - vc) / vsc, (hs - hc) / hsc, indexing="ij")
    phi = paper_basis(vv, hh).reshape(-1, N_TERMS)
    sol_a, *_ = np.linalg.lstsq(phi, ja.reshape(-1, N_STATES * N_STATES), rcond=None)
    sol_b, *_ = np.linalg.lstsq(phi, jb.reshape(-1, N_STATES * N_INPUTS), rcond=None)
    coef_a = np.asarray(sol_a.T.reshape(N_STATES, N_STATES, N_TERMS), dtype=np.float64)
    coef_b = np.asarray(sol_b.T.reshape(N_STATES, N_INPUTS, N_TERMS), dtype=np.float64)
    return LPVModel(v_center_ftps=vc, v_scale_ftps=vsc, h_center_ft=hc, h_scale_ft=hsc, coef_a=coef_a,
                    coef_b=coef_b, grid=grid, jac_a=ja, jac_b=jb)
