"""Jacobian linearization of eq. (1) at a trim (MODEL.md section 2, step 2).

The default method is the complex step, exact to round-off; central differences are
kept as the independent check used by the tests.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Literal

import numpy as np

from interfaces.arrays import FloatArray
from interfaces.state import N_INPUTS, N_OUTPUTS, N_STATES, OUTPUT_INDICES
from plant_sim.model import derivatives_batch
from plant_sim.params import VehicleParams

Method = Literal["complex-step", "central"]


@dataclass(frozen=True)
class LinearModel:
    """x_delta' = A x_delta + B u_delta, y_delta = C x_delta (paper eq. 2)."""

    a: FloatArray
    b: FloatArray
    c: FloatArray


def output_matrix() -> FloatArray:
    """C of eq. (2): picks y = [H, V] from x."""
    c = np.zeros((N_OUTPUTS, N_STATES))
    for row, idx in enumerate(OUTPUT_INDICES):
        c[row, idx] = 1.0
    return c


def linearize(
    p: VehicleParams, x_eq: FloatArray, u_eq: FloatArray, *,
    method: Method = "complex-step",
) -> LinearModel:
    """Linearize eq. (1) at (x_eq, u_eq).

    Parameters
    ----------
    p : VehicleParams
        The vehicle.
    x_eq : ndarray, shape (9,)
        Trim state.
    u_eq : ndarray, shape (2,)
        Trim input.
    method : {"complex-step", "central"}
        Complex step (one batched complex evaluation, h = 1e-30) or central
        differences with steps relative to each coordinate's size.

    Returns
    -------
    LinearModel
    """
    n, m = N_STATES, N_INPUTS
    z0 = np.concatenate([np.asarray(x_eq, float), np.asarray(u_eq, float)])
    nz = n + m
    if method == "complex-step":
        h = 1e-30
        zc = np.repeat(z0[:, None], nz, axis=1).astype(complex)
        zc[np.arange(nz), np.arange(nz)] += 1j * h
        jac = derivatives_batch(p, zc[:n], zc[n:]).imag / h
    elif method == "central":
        steps = 1e-6 * np.maximum(np.abs(z0), 1e-2)
        zp = np.repeat(z0[:, None], nz, axis=1)
        zm = zp.copy()
        zp[np.arange(nz), np.arange(nz)] += steps
        zm[np.arange(nz), np.arange(nz)] -= steps
        f_plus = np.asarray(derivatives_batch(p, zp[:n], zp[n:]), dtype=np.float64)
        f_minus = np.asarray(derivatives_batch(p, zm[:n], zm[n:]), dtype=np.float64)
        jac = (f_plus - f_minus) / (2 * steps)
    else:  # pragma: no cover - guarded by the Literal type
        raise ValueError(f"unknown linearization method {method!r}")
    jac = np.asarray(jac, dtype=np.float64)
    return LinearModel(a=jac[:, :n].copy(), b=jac[:, n:].copy(), c=output_matrix())
