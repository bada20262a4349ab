"""The nonlinear longitudinal model of the flexible hypersonic vehicle (Zhang et al. 2019, eq. 1): entry points.

The equations are written once, in :mod:`plant_sim.equations`; this module holds

* :class:`ScalarModel` -- one state at a time on Python floats, a compiled call per step, or with
  ``compiled=False`` the same functions run by the interpreter: the readable reference of the
  plant's integrator, equal to the bit to the compiled :class:`plant_sim.compiled.HeldRK4`;
* :func:`derivatives_batch` -- the derivatives of state-major arrays (9, N), float64 or
  complex128 (grids, trim, complex-step linearisation), one compiled loop over the columns
  (:func:`plant_sim.compiled.derivatives_columns`).

The batched integrator is :class:`plant_sim.compiled.BatchRK4`. State and input order are those
of :mod:`interfaces.state`; disturbances and gusts enter as :mod:`plant_sim.equations` describes.
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from typing import Any

import numpy as np
from numpy.typing import NDArray

from plant_sim.compiled import _columns, compiled_equations, compiled_runners, rk4_state
from plant_sim.equations import VehicleRunner, derivatives, paper_disturbance, vehicle_constants
from plant_sim.params import VehicleParams

__all__ = ["ScalarModel", "ScalarState", "derivatives_batch", "paper_disturbance"]

ScalarState = list[float]


class ScalarModel(VehicleRunner):
    """Eq. (1) on one state as 9 Python floats (:mod:`plant_sim.equations`), compiled or interpreted.

    Parameters
    ----------
    params : VehicleParams
        The vehicle.
    compiled : bool
        Call the numba-compiled functions (default; a call per step), or run the same functions in
        the interpreter (the readable reference: equal to the compiled ones to the bit).
    """

    def __init__(self, params: VehicleParams, *, compiled: bool = True) -> None:
        super().__init__(params)
        self.compiled = compiled
        self._c: Any
        self._rhs: Callable[..., tuple[float, ...]]
        self._step: Callable[..., tuple[float, ...]]
        if compiled:
            self._c = self.constants
            self._rhs, self._step = compiled_equations()["derivatives"], compiled_runners()["rk4_state"]
        else:
            # a tuple of Python floats: the interpreter indexes it faster than an array, same values
            self._c = tuple(self.constants.tolist())
            self._rhs, self._step = derivatives, rk4_state

    def rhs(self, x: Sequence[float], phi: float, delta_e_rad: float, w1_ftps: float, w2_ftps2: float,
            ug_ftps: float = 0.0, ag_rad: float = 0.0) -> ScalarState:
        """The 9 derivatives of eq. (1) (:func:`plant_sim.equations.derivatives`)."""
        h, v, a, th, q, e1, e1d, e2, e2d = x
        return list(self._rhs(self._c, h, v, a, th, q, e1, e1d, e2, e2d, phi, delta_e_rad, w1_ftps, w2_ftps2,
                              ug_ftps, ag_rad))

    def rk4_step(self, x: Sequence[float], phi: float, delta_e_rad: float, w1_ftps: float, w2_ftps2: float,
                 dt_s: float, ug_ftps: float = 0.0, ag_rad: float = 0.0) -> ScalarState:
        """One RK4 step (:func:`plant_sim.compiled.rk4_state`, cos itself), inputs and gust held over it."""
        if not dt_s > 0.0:
            raise ValueError(f"step must be positive, got {dt_s}")
        h, v, a, th, q, e1, e1d, e2, e2d = x
        return list(self._step(self._c, h, v, a, th, q, e1, e1d, e2, e2d, phi, delta_e_rad, w1_ftps, w2_ftps2, dt_s,
                               ug_ftps, ag_rad))

    def integrate(
        self, x0: Sequence[float], phi: float, delta_e_rad: float, dt_s: float, n_steps: int,
        w1_ftps: float = 0.0, w2_ftps2: float = 0.0,
    ) -> ScalarState:
        """Integrate ``n_steps`` RK4 steps at constant input from ``x0``; return the final state."""
        if not dt_s > 0.0:
            raise ValueError(f"step must be positive, got {dt_s}")
        x = list(x0)
        for _ in range(n_steps):
            x = self.rk4_step(x, phi, delta_e_rad, w1_ftps, w2_ftps2, dt_s)
        return x


def derivatives_batch(
    p: VehicleParams,
    x: NDArray[np.generic],
    u: NDArray[np.generic],
    w: NDArray[np.generic] | None = None,
) -> NDArray[np.generic]:
    """Eq. (1) on state-major arrays (:func:`plant_sim.equations.derivatives` per column, compiled).

    Parameters
    ----------
    p : VehicleParams
        The vehicle.
    x : ndarray, shape (9, N)
        States, one column per trajectory (real or complex).
    u : ndarray, shape (2, N), (2, 1) or (2,)
        Inputs [phi, delta_e].
    w : ndarray, shape (2, N), optional
        Disturbances [w1 (ft/s, on H'), w2 (ft/s^2, on V')].

    Returns
    -------
    ndarray, shape (9, N)
        The derivatives: float64, or complex128 when an argument is complex.
    """
    x = np.asarray(x)
    parts = [x, np.asarray(u)] + ([] if w is None else [np.asarray(w)])
    dtype = np.dtype(np.float64) if np.result_type(*parts, float) == np.float64 else np.dtype(np.complex128)
    n = x.shape[1]
    u_cols = np.ascontiguousarray(np.broadcast_to(_columns(u), (2, n)), dtype=dtype)
    w_cols = np.zeros((2, n), dtype=dtype) if w is None else np.ascontiguousarray(
        np.broadcast_to(_columns(w), (2, n)), dtype=dtype)
    out = np.empty((9, n), dtype=dtype)
    compiled_runners()["derivatives_columns"](vehicle_constants(p), np.ascontiguousarray(x, dtype=dtype), u_cols,
                                              w_cols, out)
    return out
