"""The compiled (numba) runners of eq. (1): the plant's integrator and the batched RK4.

Both fly the functions of :mod:`plant_sim.equations` (written once), compiled by
:func:`plant_sim.jit.compile_functions` on first use and cached on disk under a stamp of their
sources, so importing this module does not import numba:

* :class:`HeldRK4` -- the RK4 steps of one control period at a held input as one compiled call
  (:func:`rk4_held`), with cos itself: equal to the bit to as many interpreted
  :meth:`plant_sim.model.ScalarModel.rk4_step` calls (the same functions run by the interpreter).
* :class:`BatchRK4` -- fixed-step RK4 over (9, N) batches (:func:`rk4_columns`), float64 or
  complex128 (complex-step derivatives through a step), cos from the sine already taken.
"""

from __future__ import annotations

import sys
from collections.abc import Callable
from typing import Any

import numpy as np
from numpy.typing import NDArray

from interfaces.arrays import FloatArray
from plant_sim import equations
from plant_sim.equations import VehicleRunner, derivatives, held_terms, paper_disturbance, rk4_point, vehicle_constants
from plant_sim.jit import compile_functions
from plant_sim.params import VehicleParams

__all__ = ["BatchRK4", "HeldRK4", "compiled_equations", "compiled_runners", "vehicle_constants"]


_F64: np.dtype[Any] = np.dtype(np.float64)
_C128: np.dtype[Any] = np.dtype(np.complex128)


def _columns(a: Any) -> NDArray[Any]:
    """An input or disturbance array as rows over the batch: (2,) becomes (2, 1)."""
    arr: NDArray[Any] = np.asarray(a)
    return arr[:, None] if arr.ndim == 1 else arr


def rk4_columns(c: Any, x: Any, u: Any, w: Any, gust: Any, dt: float, out: Any) -> None:
    """One RK4 step (:func:`plant_sim.equations.rk4_point`) of every column of ``x`` (9, N) into ``out``.

    ``u`` (2, N) inputs, ``w`` (2, N) disturbances, ``gust`` (2, N) the held airspeed (ft/s) and
    angle-of-attack (rad) perturbations per column. cos comes from the sine already taken
    (:func:`plant_sim.equations.cos_from_sin`): round-off for real columns; for complex ones
    sqrt(1 - sin^2 z) is cos z near the real axis (|Re z| < pi/2), analytic, so a complex step
    through it still gives the derivative to round-off.
    """
    for j in range(x.shape[1]):
        t3, t2, t1, t0, cl_u, cd_u, cm_u, n2_u = held_terms(c, u[0, j], u[1, j])
        out[0, j], out[1, j], out[2, j], out[3, j], out[4, j], out[5, j], out[6, j], out[7, j], out[8, j] = (
            rk4_point(c, x[0, j], x[1, j], x[2, j], x[3, j], x[4, j], x[5, j], x[6, j], x[7, j], x[8, j],
                      t3, t2, t1, t0, cl_u, cd_u, cm_u, n2_u, w[0, j], w[1, j], gust[0, j], gust[1, j], dt,
                      False))


def derivatives_columns(c: Any, x: Any, u: Any, w: Any, out: Any) -> None:
    """:func:`plant_sim.equations.derivatives` of every column of ``x`` (9, N) into ``out`` (calm air)."""
    for j in range(x.shape[1]):
        out[0, j], out[1, j], out[2, j], out[3, j], out[4, j], out[5, j], out[6, j], out[7, j], out[8, j] = (
            derivatives(c, x[0, j], x[1, j], x[2, j], x[3, j], x[4, j], x[5, j], x[6, j], x[7, j], x[8, j],
                        u[0, j], u[1, j], w[0, j], w[1, j], 0.0, 0.0))


def rk4_state(c: Any, h: Any, v: Any, a: Any, th: Any, q: Any, e1: Any, e1d: Any, e2: Any, e2d: Any, phi: Any,
              de: Any, w1: Any, w2: Any, dt: float, ug: Any, ag: Any) -> tuple[Any, ...]:
    """One RK4 step of one state (:func:`plant_sim.equations.rk4_point`, cos itself) at held inputs and gust."""
    t3, t2, t1, t0, cl_u, cd_u, cm_u, n2_u = held_terms(c, phi, de)
    return rk4_point(c, h, v, a, th, q, e1, e1d, e2, e2d, t3, t2, t1, t0, cl_u, cd_u, cm_u, n2_u, w1, w2, ug, ag, dt,
                     True)


def rk4_held(c: Any, x: Any, phi: float, de: float, w: Any, dt: float, ug: float, ag: float) -> None:
    """``w.shape[0]`` RK4 steps of one state ``x`` (9,), in place, at held inputs and gust (ug, ag);
    step i with the disturbances ``w[i]``, cos itself (the bits of the interpreted path)."""
    t3, t2, t1, t0, cl_u, cd_u, cm_u, n2_u = held_terms(c, phi, de)
    h, v, a, th, q, e1, e1d, e2, e2d = x[0], x[1], x[2], x[3], x[4], x[5], x[6], x[7], x[8]
    for i in range(w.shape[0]):
        h, v, a, th, q, e1, e1d, e2, e2d = rk4_point(c, h, v, a, th, q, e1, e1d, e2, e2d, t3, t2, t1, t0,
                                                     cl_u, cd_u, cm_u, n2_u, w[i, 0], w[i, 1], ug, ag, dt, True)
    x[0], x[1], x[2], x[3], x[4], x[5], x[6], x[7], x[8] = h, v, a, th, q, e1, e1d, e2, e2d


def rk4_held_paper(c: Any, x: Any, phi: float, de: float, first_step: int, n_steps: int, dt: float,
                   ug: float, ag: float) -> None:
    """As :func:`rk4_held`, step i with :func:`plant_sim.equations.paper_disturbance` at t = (first_step + i) dt."""
    t3, t2, t1, t0, cl_u, cd_u, cm_u, n2_u = held_terms(c, phi, de)
    h, v, a, th, q, e1, e1d, e2, e2d = x[0], x[1], x[2], x[3], x[4], x[5], x[6], x[7], x[8]
    for i in range(n_steps):
        w1, w2 = paper_disturbance((first_step + i) * dt)
        h, v, a, th, q, e1, e1d, e2, e2d = rk4_point(c, h, v, a, th, q, e1, e1d, e2, e2d, t3, t2, t1, t0,
                                                     cl_u, cd_u, cm_u, n2_u, w1, w2, ug, ag, dt, True)
    x[0], x[1], x[2], x[3], x[4], x[5], x[6], x[7], x[8] = h, v, a, th, q, e1, e1d, e2, e2d


_RUNNERS = ("rk4_columns", "derivatives_columns", "rk4_state", "rk4_held", "rk4_held_paper")
_equations: dict[str, Any] = {}
_runners: dict[str, Callable[..., Any]] = {}


def compiled_equations() -> dict[str, Any]:
    """The compiled functions of :mod:`plant_sim.equations` (:data:`plant_sim.equations.COMPILED`), by name."""
    if not _equations:
        _equations.update(compile_functions(equations, equations.COMPILED, inline=equations.COMPILED))
    return _equations


def compiled_runners() -> dict[str, Callable[..., Any]]:
    """:func:`rk4_columns`, :func:`derivatives_columns`, :func:`rk4_state`, :func:`rk4_held` and
    :func:`rk4_held_paper` compiled."""
    if not _runners:
        _runners.update(compile_functions(sys.modules[__name__], _RUNNERS, uses=compiled_equations()))
    return _runners


class HeldRK4(VehicleRunner):
    """Several RK4 steps of one state at a held input, in one compiled call (the plant's integrator).

    The compiled :func:`rk4_held` runs the functions of :mod:`plant_sim.equations` with cos
    itself, so ``n`` steps equal ``n`` interpreted :meth:`plant_sim.model.ScalarModel.rk4_step`
    calls to the bit, at a fraction of the cost: one call replaces a control period's worth of
    Python-level steps. Constructed from the vehicle's parameters (:class:`plant_sim.equations.VehicleRunner`).
    """

    def __init__(self, params: VehicleParams) -> None:
        super().__init__(params)
        runners = compiled_runners()
        self._kernel, self._kernel_paper = runners["rk4_held"], runners["rk4_held_paper"]
        # the first call compiles or loads the machine code (0.1 s to seconds): do it now, not in a real-time step
        x = np.array([87500.0, 9000.0, 0.02, 0.02, 0.0, 0.0, 0.0, 0.0, 0.0])
        self._kernel(self.constants, x, 0.3, 0.2, np.zeros((1, 2)), 1e-3, 0.0, 0.0)
        self._kernel_paper(self.constants, x, 0.3, 0.2, 0, 1, 1e-3, 0.0, 0.0)

    def advance(self, x: FloatArray, phi: float, delta_e_rad: float, w: FloatArray,
                dt_s: float, gust: tuple[float, float] = (0.0, 0.0)) -> None:
        """Advance ``x`` (float64, shape (9,), C order) in place by ``len(w)`` steps of ``dt_s``.

        Step i holds the disturbances ``w[i] = (w1_ftps, w2_ftps2)``; ``w`` is float64 of shape (n, 2).
        ``gust`` = (airspeed ft/s, angle of attack rad) perturbation, held over the steps.
        """
        if not dt_s > 0.0:
            raise ValueError(f"step must be positive, got {dt_s}")
        self._kernel(self.constants, x, float(phi), float(delta_e_rad), w, dt_s, float(gust[0]), float(gust[1]))

    def advance_paper_disturbance(self, x: FloatArray, phi: float, delta_e_rad: float, first_step: int,
                                  n_steps: int, dt_s: float, gust: tuple[float, float] = (0.0, 0.0)) -> None:
        """As :meth:`advance`, step i holding :func:`paper_disturbance` at t = (first_step + i) dt_s.

        The disturbance is evaluated in the compiled loop (same bits as the Python function).
        """
        if not dt_s > 0.0:
            raise ValueError(f"step must be positive, got {dt_s}")
        self._kernel_paper(self.constants, x, float(phi), float(delta_e_rad), int(first_step), int(n_steps), dt_s,
                           float(gust[0]), float(gust[1]))


class BatchRK4(VehicleRunner):
    """Fixed-step RK4 over a batch of trajectories (state-major arrays, shape (9, N)).

    One compiled loop over the columns (:func:`rk4_columns`) for float64 batches and complex128
    ones (complex-step derivatives through a step). Constructed from the vehicle's parameters
    (:class:`plant_sim.equations.VehicleRunner`).
    """

    def __init__(self, params: VehicleParams) -> None:
        super().__init__(params)
        self._zeros: dict[tuple[int, np.dtype[Any]], NDArray[Any]] = {}

    def _held(self, a: NDArray[Any] | None, n: int, dtype: np.dtype[Any]) -> NDArray[Any]:
        """``a`` (2, N), (2, 1) or (2,) as a C-ordered (2, n) array of ``dtype``; None: zeros (kept per n, dtype)."""
        if a is None:
            z = self._zeros.get((n, dtype))
            if z is None:
                z = self._zeros[(n, dtype)] = np.zeros((2, n), dtype=dtype)
            return z
        return np.ascontiguousarray(np.broadcast_to(_columns(a), (2, n)), dtype=dtype)

    def step(
        self, x: FloatArray, u: FloatArray, dt_s: float,
        w: FloatArray | None = None, gust: FloatArray | None = None,
    ) -> FloatArray:
        """Advance every column of ``x`` by one RK4 step of ``dt_s`` at held inputs ``u``.

        ``gust`` (2, N) or (2,): airspeed (ft/s) and angle-of-attack (rad) perturbations.
        Returns a new array (``x`` is not modified); float64 unless an argument is complex,
        then complex (complex-step differentiation through a step).
        """
        if not dt_s > 0.0:
            raise ValueError(f"step must be positive, got {dt_s}")
        x = np.asarray(x)
        u = np.asarray(u)
        dtype = _F64
        for a in (x, u, w, gust):
            if a is not None and np.iscomplexobj(a):
                dtype = _C128
        n = x.shape[1]
        out = np.empty((9, n), dtype=dtype)
        compiled_runners()["rk4_columns"](
            self.constants, np.ascontiguousarray(x, dtype=dtype), self._held(u, n, dtype), self._held(w, n, dtype),
            self._held(gust, n, dtype), float(dt_s), out)
        return out

    def integrate(
        self, x0: FloatArray, u: FloatArray, dt_s: float, n_steps: int,
    ) -> FloatArray:
        """Integrate ``n_steps`` steps at constant inputs; ``x0`` has shape (9, N)."""
        if not dt_s > 0.0:
            raise ValueError(f"step must be positive, got {dt_s}")
        x = np.array(x0, dtype=np.float64)
        for _ in range(n_steps):
            x = self.step(x, u, dt_s)
        return x
