"""Augmented tracking plant (Zhang et al. 2019, eqs. 3 and 14; MODEL.md section 3).

The closed-loop state is ``x_cl = [x_delta (9), x_e (2), x_u (4)]`` (see
:mod:`interfaces.artifact` for the names): the plant deviation, the integral of the
tracking error ``x_e' = y - y_r`` with ``y = [H, V]``, and a second-order actuator filter
per input channel whose input ``v`` is the controller output and whose output is the
plant input deviation. With ``d = [w1, w2, H_r, V_r]`` and ``z = [x_delta_H, x_delta_V]``:

    x_cl' = A_bar x_cl + B_bar v + B1 d,     z = C_bar x_cl,

    A_bar = [[A, 0, B C_u], [C, 0, 0], [0, 0, A_u]],   B_bar = [0; 0; B_u].

Because the plant input passes through the (parameter-independent) filter, ``B_bar`` does
not depend on the scheduling point: the closed loop ``A_bar(rho) + B_bar K(rho)`` is affine
in the weights lambda_k, with no cross-vertex terms ``A_k + B_bar K_l``. The vertex LMIs
(15)/(17) therefore certify the whole polytope.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from design.linearize import output_matrix
from design.polytope import PartitionPolytope
from interfaces.arrays import FloatArray
from interfaces.artifact import IDX_XE, IDX_XU, N_CL_STATES, N_EXOGENOUS, ActuatorFilter
from interfaces.state import IDX_H, IDX_V, N_INPUTS, N_OUTPUTS, N_STATES

DEFAULT_FILTER_OMEGA_RAD_PER_S = 12.0
"""Actuator-filter natural frequency: the text's Au = [0 1; -144 -19.2] (MODEL.md section 3)."""
DEFAULT_FILTER_ZETA = 0.8
"""Actuator-filter damping: 2 zeta omega_n = 19.2."""


def actuator_filter(
    omega_n_rad_per_s: float = DEFAULT_FILTER_OMEGA_RAD_PER_S, zeta: float = DEFAULT_FILTER_ZETA,
) -> ActuatorFilter:
    """Second-order filter f'' = -omega_n^2 f - 2 zeta omega_n f' + omega_n^2 v per channel.

    State order per channel ``[f, f']``; channels ``[phi, delta_e]``.
    """
    if omega_n_rad_per_s <= 0 or zeta <= 0:
        raise ValueError("the actuator filter needs omega_n > 0 and zeta > 0")
    w2 = omega_n_rad_per_s**2
    blk = np.array([[0.0, 1.0], [-w2, -2.0 * zeta * omega_n_rad_per_s]])
    a_u = np.zeros((2 * N_INPUTS, 2 * N_INPUTS))
    b_u = np.zeros((2 * N_INPUTS, N_INPUTS))
    c_u = np.zeros((N_INPUTS, 2 * N_INPUTS))
    for ch in range(N_INPUTS):
        a_u[2 * ch:2 * ch + 2, 2 * ch:2 * ch + 2] = blk
        b_u[2 * ch + 1, ch] = w2
        c_u[ch, 2 * ch] = 1.0
    return ActuatorFilter(omega_n_rad_per_s, zeta, a_u, b_u, c_u)


@dataclass(frozen=True)
class AugmentedVertex:
    """One vertex of the augmented plant, physical units.

    Attributes
    ----------
    a : ndarray (15, 15)
    b : ndarray (15, 2)
        B_bar (the same at every vertex).
    b1 : ndarray (15, 4)
    c : ndarray (2, 15)
    """

    a: FloatArray
    b: FloatArray
    b1: FloatArray
    c: FloatArray


def exogenous_matrix() -> FloatArray:
    """B1: w1 -> H', w2 -> V', H_r -> x_e[0] with -1, V_r -> x_e[1] with -1."""
    b1 = np.zeros((N_CL_STATES, N_EXOGENOUS))
    b1[IDX_H, 0] = 1.0
    b1[IDX_V, 1] = 1.0
    b1[IDX_XE, 2] = -1.0
    b1[IDX_XE + 1, 3] = -1.0
    return b1


def performance_matrix() -> FloatArray:
    """C_bar: z = [x_delta_H, x_delta_V]."""
    c = np.zeros((N_OUTPUTS, N_CL_STATES))
    c[0, IDX_H] = 1.0
    c[1, IDX_V] = 1.0
    return c


def augment(a: FloatArray, b: FloatArray, filt: ActuatorFilter) -> AugmentedVertex:
    """Augmented plant (eq. 14) of one linear model x' = A x + B u.

    Parameters
    ----------
    a : ndarray (9, 9)
    b : ndarray (9, 2)
    filt : ActuatorFilter
    """
    ab = np.zeros((N_CL_STATES, N_CL_STATES))
    ab[:N_STATES, :N_STATES] = a
    ab[:N_STATES, IDX_XU:] = b @ filt.c_u
    ab[IDX_XE:IDX_XU, :N_STATES] = output_matrix()
    ab[IDX_XU:, IDX_XU:] = filt.a_u
    bb = np.zeros((N_CL_STATES, N_INPUTS))
    bb[IDX_XU:, :] = filt.b_u
    return AugmentedVertex(ab, bb, exogenous_matrix(), performance_matrix())


@dataclass(frozen=True)
class AugmentedPolytope:
    """The augmented vertex systems of one mode.

    Attributes
    ----------
    a : ndarray (6, 15, 15)
    b : ndarray (15, 2)
        B_bar, vertex independent.
    b1 : ndarray (15, 4)
    c : ndarray (2, 15)
    polytope : PartitionPolytope
        The plant polytope it came from.
    """

    a: FloatArray
    b: FloatArray
    b1: FloatArray
    c: FloatArray
    polytope: PartitionPolytope


def augment_polytope(poly: PartitionPolytope, filt: ActuatorFilter | None = None) -> AugmentedPolytope:
    """Augment every vertex of one partition polytope."""
    f = filt if filt is not None else actuator_filter()
    verts = [augment(poly.a[k], poly.b[k], f) for k in range(poly.a.shape[0])]
    return AugmentedPolytope(np.array([v.a for v in verts]), verts[0].b, verts[0].b1, verts[0].c, poly)
