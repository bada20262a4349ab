"""The compiled (numba) paths of eq. (1): the plant's integrator and the batched RK4.

* :class:`HeldRK4` -- the RK4 steps of one control period at a held input as one compiled call,
  the formulas and order of operations of :meth:`plant_sim.model.ScalarModel.rk4_step` with
  ``math.cos``: equal to it to the bit.
* :class:`BatchRK4` -- fixed-step RK4 over (9, N) batches: a compiled loop over the columns for
  real batches (cos from the sine already taken: round-off), the numpy kernel of
  :func:`plant_sim.model.derivatives_batch` for complex ones (complex-step derivatives).

The per-state functions (:func:`_stage_columns`, :func:`_rk4_point`) take the vehicle's
constants as an array (:func:`_column_constants`), so a caller may fly a different vehicle per
trajectory (the campaign kernel, :mod:`hsv.campaign.kernel`). Compiled on first use and cached
on disk, so importing this module does not import numba.
"""

from __future__ import annotations

import math
from collections.abc import Callable

import numpy as np
from numpy.typing import NDArray

from plant_sim.model import _BatchKernel, _columns, paper_disturbance
from plant_sim.params import VehicleParams

_SQRT_COS_LIMIT_RAD = 1.5
"""Below this |angle| the compiled batch takes cos as sqrt(1 - sin^2) (exact to round-off up to pi/2)."""


def _column_constants(p: VehicleParams) -> NDArray[np.float64]:
    """The constants of :func:`_stage_columns`, in the order it unpacks them."""
    return np.array([
        p.h0_ft, 1.0 / p.hs_ft, p.mu_earth_ft3_per_s2, p.r_earth_ft,
        0.5 * p.area_ft2_per_ft * p.rho0_slug_per_ft3, 1.0 / p.mass_slug_per_ft,
        p.thrust_arm_ft / p.iyy_slugft2_per_ft, p.chord_ft / p.iyy_slugft2_per_ft,
        p.cl_alpha, p.cd_alpha2, p.cd_alpha, p.cm_alpha2, p.cm_alpha,
        2.0 * p.zeta1 * p.omega1_rad_per_s, p.omega1_rad_per_s**2,
        2.0 * p.zeta2 * p.omega2_rad_per_s, p.omega2_rad_per_s**2,
        p.n1_alpha2, p.n1_alpha, p.n1_0, p.n2_alpha2, p.n2_alpha,
        p.b1, p.b2, p.b3, p.b4, p.b5, p.b6, p.b7, p.b8,
        p.cl_de, p.cl_0, p.cd_de2, p.cd_de, p.cd_0, p.cm_0, p.cm_de, p.n2_de, p.n2_0,
    ])


def _cos_from_sin(x: float, s: float) -> float:
    """cos(x) given s = sin(x): sqrt(1 - s^2) on |x| < 1.5 rad (round-off of cos, a third of its cost)."""
    if -_SQRT_COS_LIMIT_RAD < x < _SQRT_COS_LIMIT_RAD:
        return math.sqrt(1.0 - s * s)
    return math.cos(x)


def _stage_columns(
    c: NDArray[np.float64], h: float, v: float, a: float, th: float, e1: float, e1d: float, e2: float, e2d: float,
    t3: float, t2: float, t1: float, t0: float, cl_u: float, cd_u: float, cm_u: float, n2_u: float,
    w1: float, w2: float, ug: float, ag: float, exact_cos: bool,
) -> tuple[float, float, float, float, float, float]:
    """The compiled twin of the scalar stage in :func:`_make_scalar` (same formulas, same order).

    ``exact_cos`` takes ``math.cos`` (then every operation is the scalar path's: equal to the
    bit); otherwise cos comes from the sine already taken (:func:`_cos_from_sin`, round-off).
    """
    va = v + ug
    qs = c[4] * math.exp((c[0] - h) * c[1]) * va * va
    r = c[3] + h
    g = c[2] / (r * r)
    aa = a + ag
    a2 = aa * aa
    thrust = ((t3 * aa + t2) * aa + t1) * aa + t0
    gam = th - a
    sg = math.sin(gam)
    sa = math.sin(a)
    if exact_cos:
        ca, cg = math.cos(a), math.cos(gam)
    else:
        ca, cg = _cos_from_sin_c(a, sa), _cos_from_sin_c(gam, sg)
    return (
        v * sg + w1,
        (thrust * ca - qs * ((c[9] * aa + c[10]) * aa + cd_u)) * c[5] - g * sg + w2,
        ((-thrust * sa - qs * (c[8] * aa + cl_u)) * c[5] + g * cg) / v,
        c[6] * thrust + c[7] * qs * ((c[11] * aa + c[12]) * aa + cm_u),
        -c[13] * e1d - c[14] * e1 + c[17] * a2 + c[18] * aa + c[19],
        -c[15] * e2d - c[16] * e2 + c[20] * a2 + c[21] * aa + n2_u,
    )


def _rk4_point(
    c: NDArray[np.float64], h: float, v: float, a: float, th: float, q: float, e1: float, e1d: float, e2: float,
    e2d: float, t3: float, t2: float, t1: float, t0: float, cl_u: float, cd_u: float, cm_u: float, n2_u: float,
    w1: float, w2: float, ug: float, ag: float, dt: float, exact_cos: bool,
) -> tuple[float, float, float, float, float, float, float, float, float]:
    """One RK4 step of one state (the compiled twin of the scalar ``rk4_step``, same order of operations)."""
    hd = 0.5 * dt
    sixth = dt / 6.0
    dh1, dv1, da1, dq1, dr1, ds1 = _stage_columns_c(c, h, v, a, th, e1, e1d, e2, e2d,
                                                    t3, t2, t1, t0, cl_u, cd_u, cm_u, n2_u, w1, w2, ug, ag, exact_cos)
    da1 += q
    q2, r2, s2 = q + hd * dq1, e1d + hd * dr1, e2d + hd * ds1
    dh2, dv2, da2, dq2, dr2, ds2 = _stage_columns_c(c, h + hd * dh1, v + hd * dv1, a + hd * da1, th + hd * q,
                                                    e1 + hd * e1d, r2, e2 + hd * e2d, s2,
                                                    t3, t2, t1, t0, cl_u, cd_u, cm_u, n2_u, w1, w2, ug, ag, exact_cos)
    da2 += q2
    q3, r3, s3 = q + hd * dq2, e1d + hd * dr2, e2d + hd * ds2
    dh3, dv3, da3, dq3, dr3, ds3 = _stage_columns_c(c, h + hd * dh2, v + hd * dv2, a + hd * da2, th + hd * q2,
                                                    e1 + hd * r2, r3, e2 + hd * s2, s3,
                                                    t3, t2, t1, t0, cl_u, cd_u, cm_u, n2_u, w1, w2, ug, ag, exact_cos)
    da3 += q3
    q4, r4, s4 = q + dt * dq3, e1d + dt * dr3, e2d + dt * ds3
    dh4, dv4, da4, dq4, dr4, ds4 = _stage_columns_c(c, h + dt * dh3, v + dt * dv3, a + dt * da3, th + dt * q3,
                                                    e1 + dt * r3, r4, e2 + dt * s3, s4,
                                                    t3, t2, t1, t0, cl_u, cd_u, cm_u, n2_u, w1, w2, ug, ag, exact_cos)
    da4 += q4
    return (
        h + sixth * (dh1 + 2.0 * dh2 + 2.0 * dh3 + dh4),
        v + sixth * (dv1 + 2.0 * dv2 + 2.0 * dv3 + dv4),
        a + sixth * (da1 + 2.0 * da2 + 2.0 * da3 + da4),
        th + sixth * (q + 2.0 * q2 + 2.0 * q3 + q4),
        q + sixth * (dq1 + 2.0 * dq2 + 2.0 * dq3 + dq4),
        e1 + sixth * (e1d + 2.0 * r2 + 2.0 * r3 + r4),
        e1d + sixth * (dr1 + 2.0 * dr2 + 2.0 * dr3 + dr4),
        e2 + sixth * (e2d + 2.0 * s2 + 2.0 * s3 + s4),
        e2d + sixth * (ds1 + 2.0 * ds2 + 2.0 * ds3 + ds4),
    )


def _rk4_columns(
    c: NDArray[np.float64], x: NDArray[np.float64], u: NDArray[np.float64], w: NDArray[np.float64],
    gust: NDArray[np.float64], dt: float, out: NDArray[np.float64],
) -> None:
    """One RK4 step of every column of ``x`` into ``out`` (compiled by numba; see :class:`BatchRK4`).

    ``gust`` (2, N): per column the held airspeed (ft/s) and angle-of-attack (rad) perturbations.
    """
    for j in range(x.shape[1]):
        phi, de = u[0, j], u[1, j]
        out[0, j], out[1, j], out[2, j], out[3, j], out[4, j], out[5, j], out[6, j], out[7, j], out[8, j] = (
            _rk4_point_c(c, x[0, j], x[1, j], x[2, j], x[3, j], x[4, j], x[5, j], x[6, j], x[7, j], x[8, j],
                         c[22] * phi + c[23], c[24] * phi + c[25], c[26] * phi + c[27], c[28] * phi + c[29],
                         c[30] * de + c[31], (c[32] * de + c[33]) * de + c[34], c[35] + c[36] * de,
                         c[37] * de + c[38], w[0, j], w[1, j], gust[0, j], gust[1, j], dt, False))


def _rk4_held(
    c: NDArray[np.float64], x: NDArray[np.float64], phi: float, de: float, w: NDArray[np.float64], dt: float,
    ug: float, ag: float,
) -> None:
    """``w.shape[0]`` RK4 steps of one state ``x`` (9,), in place, at held inputs and gust (ug, ag);
    step i with the disturbances ``w[i]`` (compiled by numba; see :class:`HeldRK4`). Exact cos: the
    result equals that many :meth:`ScalarModel.rk4_step` calls to the bit."""
    t3, t2, t1, t0 = c[22] * phi + c[23], c[24] * phi + c[25], c[26] * phi + c[27], c[28] * phi + c[29]
    cl_u, cd_u = c[30] * de + c[31], (c[32] * de + c[33]) * de + c[34]
    cm_u, n2_u = c[35] + c[36] * de, c[37] * de + c[38]
    h, v, a, th, q, e1, e1d, e2, e2d = x[0], x[1], x[2], x[3], x[4], x[5], x[6], x[7], x[8]
    for i in range(w.shape[0]):
        h, v, a, th, q, e1, e1d, e2, e2d = _rk4_point_c(c, h, v, a, th, q, e1, e1d, e2, e2d, t3, t2, t1, t0,
                                                        cl_u, cd_u, cm_u, n2_u, w[i, 0], w[i, 1], ug, ag, dt,
                                                        True)
    x[0], x[1], x[2], x[3], x[4], x[5], x[6], x[7], x[8] = h, v, a, th, q, e1, e1d, e2, e2d


def _rk4_held_paper(
    c: NDArray[np.float64], x: NDArray[np.float64], phi: float, de: float, first_step: int, n_steps: int, dt: float,
    ug: float, ag: float,
) -> None:
    """As :func:`_rk4_held`, step i with :func:`paper_disturbance` at t = (first_step + i) dt."""
    t3, t2, t1, t0 = c[22] * phi + c[23], c[24] * phi + c[25], c[26] * phi + c[27], c[28] * phi + c[29]
    cl_u, cd_u = c[30] * de + c[31], (c[32] * de + c[33]) * de + c[34]
    cm_u, n2_u = c[35] + c[36] * de, c[37] * de + c[38]
    h, v, a, th, q, e1, e1d, e2, e2d = x[0], x[1], x[2], x[3], x[4], x[5], x[6], x[7], x[8]
    for i in range(n_steps):
        w1, w2 = _paper_disturbance_c((first_step + i) * dt)
        h, v, a, th, q, e1, e1d, e2, e2d = _rk4_point_c(c, h, v, a, th, q, e1, e1d, e2, e2d, t3, t2, t1, t0,
                                                        cl_u, cd_u, cm_u, n2_u, w1, w2, ug, ag, dt, True)
    x[0], x[1], x[2], x[3], x[4], x[5], x[6], x[7], x[8] = h, v, a, th, q, e1, e1d, e2, e2d


_RK4Columns = Callable[
    [NDArray[np.float64], NDArray[np.float64], NDArray[np.float64], NDArray[np.float64], NDArray[np.float64], float,
     NDArray[np.float64]],
    None,
]
_RK4Held = Callable[[NDArray[np.float64], NDArray[np.float64], float, float, NDArray[np.float64], float, float, float],
                    None]
_RK4HeldPaper = Callable[[NDArray[np.float64], NDArray[np.float64], float, float, int, int, float, float, float], None]
_compiled: tuple[_RK4Columns, _RK4Held, _RK4HeldPaper] | None = None


def _compiled_kernels() -> tuple[_RK4Columns, _RK4Held, _RK4HeldPaper]:
    """Compile :func:`_rk4_columns`, :func:`_rk4_held` and :func:`_rk4_held_paper` with numba on
    first use (cached on disk), so importing this module does not import numba."""
    global _compiled, _cos_from_sin_c, _stage_columns_c, _rk4_point_c, _paper_disturbance_c
    if _compiled is None:
        import numba

        _cos_from_sin_c = numba.njit(cache=True, inline="always")(_cos_from_sin)
        _stage_columns_c = numba.njit(cache=True, inline="always")(_stage_columns)
        _rk4_point_c = numba.njit(cache=True, inline="always")(_rk4_point)
        _paper_disturbance_c = numba.njit(cache=True, inline="always")(paper_disturbance)
        _compiled = (numba.njit(cache=True)(_rk4_columns), numba.njit(cache=True)(_rk4_held),
                     numba.njit(cache=True)(_rk4_held_paper))
    return _compiled


# names the compiled kernels resolve at compile time (set by _compiled_kernels)
_cos_from_sin_c: Callable[[float, float], float] = _cos_from_sin
_stage_columns_c: Callable[..., tuple[float, float, float, float, float, float]] = _stage_columns
_rk4_point_c: Callable[..., tuple[float, float, float, float, float, float, float, float, float]] = _rk4_point
_paper_disturbance_c: Callable[[float], tuple[float, float]] = paper_disturbance


class HeldRK4:
    """Several RK4 steps of one state at a held input, in one compiled call (the plant's integrator).

    The numba-compiled loop :func:`_rk4_held` runs the scalar path's formulas in the scalar
    path's order with ``math.cos``, so ``n`` steps equal ``n`` calls of
    :meth:`ScalarModel.rk4_step` to the bit, at a fraction of the cost: one call replaces a
    control period's worth of Python-level steps.

    Parameters
    ----------
    params : VehicleParams
        The vehicle.
    """

    def __init__(self, params: VehicleParams) -> None:
        self.params = params
        self._constants = _column_constants(params)
        _, self._kernel, self._kernel_paper = _compiled_kernels()
        # the first call compiles or loads the machine code (0.1 s to seconds): do it now, not in a real-time step
        x = np.array([87500.0, 9000.0, 0.02, 0.02, 0.0, 0.0, 0.0, 0.0, 0.0])
        self._kernel(self._constants, x, 0.3, 0.2, np.zeros((1, 2)), 1e-3, 0.0, 0.0)
        self._kernel_paper(self._constants, x, 0.3, 0.2, 0, 1, 1e-3, 0.0, 0.0)

    def advance(self, x: NDArray[np.float64], phi: float, delta_e_rad: float, w: NDArray[np.float64],
                dt_s: float, gust: tuple[float, float] = (0.0, 0.0)) -> None:
        """Advance ``x`` (float64, shape (9,), C order) in place by ``len(w)`` steps of ``dt_s``.

        Step i holds the disturbances ``w[i] = (w1_ftps, w2_ftps2)``; ``w`` is float64 of shape (n, 2).
        ``gust`` = (airspeed ft/s, angle of attack rad) perturbation, held over the steps.
        """
        if not dt_s > 0.0:
            raise ValueError(f"step must be positive, got {dt_s}")
        self._kernel(self._constants, x, float(phi), float(delta_e_rad), w, dt_s, float(gust[0]), float(gust[1]))

    def advance_paper_disturbance(self, x: NDArray[np.float64], phi: float, delta_e_rad: float, first_step: int,
                                  n_steps: int, dt_s: float, gust: tuple[float, float] = (0.0, 0.0)) -> None:
        """As :meth:`advance`, step i holding :func:`paper_disturbance` at t = (first_step + i) dt_s.

        The disturbance is evaluated in the compiled loop (same bits as the Python function).
        """
        if not dt_s > 0.0:
            raise ValueError(f"step must be positive, got {dt_s}")
        self._kernel_paper(self._constants, x, float(phi), float(delta_e_rad), int(first_step), int(n_steps), dt_s,
                           float(gust[0]), float(gust[1]))


class BatchRK4:
    """Fixed-step RK4 over a batch of trajectories (state-major arrays, shape (9, N)).

    Real batches run a numba-compiled loop over the columns (:func:`_rk4_columns`, the same
    stage formulas as the scalar path, compiled on first use and cached on disk); complex
    batches (complex-step derivatives through a step) run the numpy kernel
    :class:`_BatchKernel`, whose workspace for a batch size is allocated once and reused.

    Parameters
    ----------
    params : VehicleParams
        The vehicle.
    """

    def __init__(self, params: VehicleParams) -> None:
        self.params = params
        self._constants = _column_constants(params)
        self._kernels: dict[tuple[int, np.dtype[np.inexact]], tuple[_BatchKernel, NDArray[np.inexact]]] = {}
        self._no_disturbance: dict[int, NDArray[np.float64]] = {}
        self._no_gust: dict[int, NDArray[np.float64]] = {}

    def _workspace(self, n: int, dtype: np.dtype[np.inexact]) -> tuple[_BatchKernel, NDArray[np.inexact]]:
        key = (n, dtype)
        ws = self._kernels.get(key)
        if ws is None:
            ws = (_BatchKernel(self.params, n, dtype), np.empty((3, 9, n), dtype=dtype))
            self._kernels[key] = ws
        return ws

    def step(
        self, x: NDArray[np.float64], u: NDArray[np.float64], dt_s: float,
        w: NDArray[np.float64] | None = None, gust: NDArray[np.float64] | None = None,
    ) -> NDArray[np.float64]:
        """Advance every column of ``x`` by one RK4 step of ``dt_s`` at held inputs ``u``.

        ``gust`` (2, N) or (2,): airspeed (ft/s) and angle-of-attack (rad) perturbations, real
        batches only (the numpy kernel of complex-step linearisation is the calm-air model).
        Returns a new array (``x`` is not modified); float64 unless an argument is complex,
        then complex (complex-step differentiation through a step).
        """
        if not dt_s > 0.0:
            raise ValueError(f"step must be positive, got {dt_s}")
        x = np.asarray(x)
        u_cols = _columns(u)
        w_cols = None if w is None else _columns(w)
        dtype = np.result_type(x, u_cols, float) if w_cols is None else np.result_type(x, u_cols, w_cols, float)
        n = x.shape[1]
        if dtype == np.float64:
            out = np.empty((9, n))
            if w_cols is None:
                w_held = self._no_disturbance.get(n)
                if w_held is None:
                    w_held = self._no_disturbance[n] = np.zeros((2, n))
            else:
                w_held = np.ascontiguousarray(np.broadcast_to(w_cols, (2, n)), dtype=np.float64)
            if gust is None:
                g_held = self._no_gust.get(n)
                if g_held is None:
                    g_held = self._no_gust[n] = np.zeros((2, n))
            else:
                g_held = np.ascontiguousarray(np.broadcast_to(_columns(gust), (2, n)), dtype=np.float64)
            _compiled_kernels()[0](
                self._constants, np.ascontiguousarray(x, dtype=np.float64),
                np.ascontiguousarray(np.broadcast_to(u_cols, (2, n)), dtype=np.float64), w_held, g_held,
                float(dt_s), out,
            )
            return out
        if gust is not None:
            raise ValueError("a gust input needs a real (float64) batch")
        return self._step_numpy(x, u_cols, dt_s, w_cols, dtype)

    def _step_numpy(
        self, x: NDArray[np.generic], u: NDArray[np.generic], dt_s: float, w: NDArray[np.generic] | None,
        dtype: np.dtype[np.inexact],
    ) -> NDArray[np.float64]:
        """RK4 step on the numpy kernel (any dtype; used for complex batches)."""
        kernel, (acc, k, y) = self._workspace(x.shape[1], dtype)
        kernel.set_inputs(u, w)
        half = 0.5 * dt_s
        kernel.evaluate(x, acc)
        np.multiply(acc, half, out=y)
        y += x
        kernel.evaluate(y, k)
        acc += k
        acc += k
        np.multiply(k, half, out=y)
        y += x
        kernel.evaluate(y, k)
        acc += k
        acc += k
        np.multiply(k, dt_s, out=y)
        y += x
        kernel.evaluate(y, k)
        acc += k
        acc *= dt_s / 6.0
        result: NDArray[np.float64] = np.add(acc, x)
        return result

    def integrate(
        self, x0: NDArray[np.float64], u: NDArray[np.float64], dt_s: float, n_steps: int,
    ) -> NDArray[np.float64]:
        """Integrate ``n_steps`` steps at constant inputs; ``x0`` has shape (9, N)."""
        if not dt_s > 0.0:
            raise ValueError(f"step must be positive, got {dt_s}")
        x = np.array(x0, dtype=np.float64)
        for _ in range(n_steps):
            x = self.step(x, u, dt_s)
        return x
