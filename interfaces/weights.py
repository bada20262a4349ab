"""Weighting functions lambda_k(V, H) of the tensor-product polytopes (paper eq. 4).

Each partition's polytope is a tensor product of Bernstein bases: degree 2 in the
normalised velocity t and degree 1 in the normalised altitude s, so

    lambda_{2 i + j}(V, H) = b2_i(t) * b1_j(s),
    b2 = [(1-t)^2, 2 t (1-t), t^2],  b1 = [1-s, s],

with t = (V - V_lo)/(V_hi - V_lo), s = (H - H_lo)/(H_hi - H_lo) clipped to [0, 1].
The Bernstein polynomials are non-negative and sum to one (convexity), and they
reproduce the paper's fit form c0 + c1 V + c2 V^2 + c3 H + c4 V H exactly: the
vertex systems are the Bezier coefficients of the fitted polynomial (see
``design.polytope``). This module is shared by the design chain and the flight
controller, which evaluates it on line.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from interfaces.arrays import FloatArray

N_VERTICES = 6
"""Vertices per partition polytope: 3 (velocity, degree 2) x 2 (altitude, degree 1)."""


@dataclass(frozen=True)
class PolytopeDomain:
    """The box on which one partition's polytope is valid.

    Attributes
    ----------
    velocity_lo_ftps, velocity_hi_ftps, altitude_lo_ft, altitude_hi_ft : float
        The box; the weights are evaluated with (V, H) clipped to it.
    """

    velocity_lo_ftps: float
    velocity_hi_ftps: float
    altitude_lo_ft: float
    altitude_hi_ft: float

    def __post_init__(self) -> None:
        if not (self.velocity_hi_ftps > self.velocity_lo_ftps and self.altitude_hi_ft > self.altitude_lo_ft):
            raise ValueError(f"empty polytope domain {self}")

    def normalised(self, velocity_ftps: float, altitude_ft: float) -> tuple[float, float]:
        """(t, s) in [0, 1]^2, with (V, H) clipped to the box."""
        t = (velocity_ftps - self.velocity_lo_ftps) / (self.velocity_hi_ftps - self.velocity_lo_ftps)
        s = (altitude_ft - self.altitude_lo_ft) / (self.altitude_hi_ft - self.altitude_lo_ft)
        return min(max(t, 0.0), 1.0), min(max(s, 0.0), 1.0)

    def contains(self, velocity_ftps: float, altitude_ft: float) -> bool:
        """True when (V, H) is inside the closed box."""
        return (
            self.velocity_lo_ftps <= velocity_ftps <= self.velocity_hi_ftps
            and self.altitude_lo_ft <= altitude_ft <= self.altitude_hi_ft
        )


def bernstein_weights(t: float, s: float) -> FloatArray:
    """Tensor-product Bernstein weights at normalised (t, s) in [0, 1]^2.

    Returns
    -------
    ndarray, shape (6,)
        lambda_k with k = 2 i + j, i the velocity index (0..2), j the altitude index (0..1).
    """
    u = 1.0 - t
    r = 1.0 - s
    b0, b1, b2 = u * u, 2.0 * t * u, t * t
    return np.array([b0 * r, b0 * s, b1 * r, b1 * s, b2 * r, b2 * s])


def polytope_weights(domain: PolytopeDomain, velocity_ftps: float, altitude_ft: float) -> FloatArray:
    """lambda_k(V, H) >= 0, sum 1, of eq. (4) for one partition (clipped outside its box)."""
    t, s = domain.normalised(velocity_ftps, altitude_ft)
    return bernstein_weights(t, s)
