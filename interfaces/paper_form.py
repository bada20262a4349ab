"""The paper's polynomial form over the envelope (App. A): p(V, H) = c0 + c1 V + c2 V^2 + c3 H + c4 V H.

The LPV fit of the trim Jacobians (:class:`design.lpv.LPVModel`, eq. 2) and the gains artifact's
trim table (:class:`interfaces.artifact_schema.TrimTable`) are polynomials of this form, fitted
and evaluated in the normalised coordinates v = (V - v_center)/v_scale, h = (H - h_center)/h_scale
for conditioning. :class:`NormalisedBasis` holds that normalisation and gives the regressors
[1, v, v^2, h, v h] of :func:`paper_basis` at a point, for both.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Final

import numpy as np
from numpy.typing import ArrayLike

from interfaces.arrays import FloatArray

N_TERMS: Final[int] = 5
"""Terms of the form."""
TERM_NAMES: Final[tuple[str, ...]] = ("1", "V", "V^2", "H", "VH")
"""The terms in the paper's raw form, in the order of the coefficients."""


def paper_basis(v: ArrayLike, h: ArrayLike) -> FloatArray:
    """Regressors [1, v, v^2, h, v h] of normalised coordinates, stacked on the last axis.

    Parameters
    ----------
    v, h : float or ndarray
        Normalised velocity and altitude (the same shape).

    Returns
    -------
    ndarray
        Shape ``(*shape, 5)``.
    """
    v = np.asarray(v, float)
    h = np.asarray(h, float)
    out: FloatArray = np.stack([np.ones_like(v), v, v * v, h, v * h], axis=-1)
    return out


@dataclass(frozen=True)
class NormalisedBasis:
    """The normalisation of (V, H) a paper-form polynomial is fitted in, and its regressors there.

    Attributes
    ----------
    v_center_ftps, v_scale_ftps, h_center_ft, h_scale_ft : float
        v = (V - v_center)/v_scale, h = (H - h_center)/h_scale.
    """

    v_center_ftps: float
    v_scale_ftps: float
    h_center_ft: float
    h_scale_ft: float

    def basis(self, velocity_ftps: ArrayLike, altitude_ft: ArrayLike) -> FloatArray:
        """Regressor vector(s) [1, v, v^2, h, v h] at (V, H), scalars or arrays of the same shape."""
        v = (np.asarray(velocity_ftps, float) - self.v_center_ftps) / self.v_scale_ftps
        h = (np.asarray(altitude_ft, float) - self.h_center_ft) / self.h_scale_ft
        return paper_basis(v, h)
