"""The switched-LPV controller over N trajectories at once (the region of attraction, sector checks, benches).

:class:`BatchSwitchedLPVController` flies every column of a state-major (9, N) batch through the
law's compiled form, the functions the campaign kernel flies (:mod:`hsv.campaign.kernel`): one
numba loop over the columns (:func:`step_columns`) calling the compiled
:func:`flight_controller.supervisor.supervise_columns` and, per column, the law's step
:func:`flight_controller.law.control_step` (as the kernel does per run).
The reference is shared by all trajectories: the prefilter, the equilibrium and its rates are
computed once per step in Python by :class:`flight_controller.controller.SwitchedLPVController`.

It lives in ``hsv`` because the flight controller imports neither numba nor :mod:`plant_sim.jit`
(``tests/test_structure.py``); the Python controller stays the readable reference
(``tests/test_law.py`` holds the two equal to round-off).
"""

from __future__ import annotations

import sys
from collections.abc import Callable
from typing import Any

import numpy as np

from flight_controller import law, supervisor
from flight_controller.controller import (
    ControllerConfig,
    NonFiniteStateError,
    SwitchedLPVController,
    feedforward_matrices,
)
from flight_controller.law import control_step, discretise_filter, stacked_filter, step_scratch
from flight_controller.supervisor import BatchSupervisor, supervise_columns
from interfaces import schedule
from interfaces.arrays import FloatArray, IntArray
from interfaces.artifact import GainsArtifact
from plant_sim.jit import compile_functions

__all__ = ["BatchSwitchedLPVController", "compiled_step_columns", "step_columns"]


N_REF = 9
"""Columns of the shared reference of a step: H_r, V_r, H_r', V_r', alpha_eq, phi_eq, de_eq, eta1_eq, eta2_eq
(the first columns of the campaign's reference table, :data:`hsv.campaign.kernel.N_REF`; row 0 of
:func:`flight_controller.law.control_step`'s ``ref``)."""


def step_columns(
    x: Any, u: Any, t_s: float, ref: Any,
    domain: Any, core: Any, tau: Any, rule: int, q_max: int, period_s: float, initial_dwell: bool,
    mode: Any, entered_s: Any, first: Any, run_count: Any, run_len_s: Any, switches: Any, waiting: Any,
    lam_dom: Any, ff: Any, ff_on: bool, gains: Any, lyap: Any, entry_value: float, level: Any, tail: Any,
    fm: Any, lim: Any, anti_windup: bool, h: float,
) -> None:
    """One control period for every column of ``x`` (9, N); the commands go to ``u`` (2, N).

    ``ref`` (1, :data:`N_REF`) is the shared reference and equilibrium of the step. The supervisor's
    design arrays and state (``domain`` .. ``waiting``) are those of :func:`supervise_columns`
    (:meth:`BatchSupervisor.arguments`, :meth:`BatchSupervisor.state`); ``lam_dom`` (M, 4) the
    boxes of the weights; ``ff`` (M, 6, 6, 6) the feed-forward matrices, used when ``ff_on`` and
    the reference moves; ``gains`` (L, M, 6, 2, 15), ``lyap`` (L, 11, 11) the upper Cholesky
    factors of the levels' P_l and ``entry_value``; ``level`` (N,) the levels flown and ``tail``
    (6, N) the integrator and filter states [x_e; x_u], both updated in place; the filter ``fm``
    (:func:`flight_controller.law.stacked_filter`), ``lim`` = [phi_lo, phi_hi, de_lo, de_hi],
    ``anti_windup`` and the period ``h``: each column is one call of
    :func:`flight_controller.law.control_step` (the function the campaign kernel flies,
    :func:`hsv.campaign.kernel.fly_block`).
    """
    supervise_columns(domain, core, tau, rule, q_max, period_s, initial_dwell, t_s, x[1], x[0], mode, entered_s,
                      first, run_count, run_len_s, switches, waiting)
    xcl = np.empty(15)
    vals, kv, mm = step_scratch(gains.shape[0])
    for j in range(x.shape[1]):
        for i in range(9):
            xcl[i] = x[i, j]
        for i in range(6):
            xcl[9 + i] = tail[i, j]
        u[0, j], u[1, j], _, level[j] = control_step(
            xcl, ref, 0, mode[j], lam_dom, ff, ff_on, gains, lyap, entry_value, level[j], fm, lim, anti_windup, h,
            vals, kv, mm)
        for i in range(6):
            tail[i, j] = xcl[9 + i]

_compiled: dict[str, Any] = {}


def compiled_step_columns() -> Callable[..., None]:
    """:func:`step_columns` compiled by numba on first use (:func:`plant_sim.jit.compile_functions`, cached on disk
    under a stamp of the law's, the supervisor's and the level rule's sources), with their compiled functions."""
    if not _compiled:
        level = compile_functions(schedule, ("select_level",), inline=("select_level",))
        uses = {**compile_functions(law, law.COMPILED, inline=law.COMPILED, uses=level),
                **compile_functions(supervisor, supervisor.COMPILED, inline=supervisor.COMPILED)}
        _compiled.update(compile_functions(sys.modules[__name__], ("step_columns",), uses=uses))
    step: Callable[..., None] = _compiled["step_columns"]
    return step


class BatchSwitchedLPVController:
    """:class:`SwitchedLPVController` over N trajectories sharing one reference, flown by :func:`step_columns`.

    States are state-major (9, N) as in :class:`plant_sim.compiled.BatchRK4`; :meth:`step` returns
    the commands (2, N).

    Parameters
    ----------
    artifact : GainsArtifact
    n : int
        Number of trajectories.
    config : ControllerConfig, optional
    """

    def __init__(self, artifact: GainsArtifact, n: int, config: ControllerConfig | None = None) -> None:
        self.artifact = artifact
        self.n = n
        self.config = config if config is not None else ControllerConfig()
        self._scalar = SwitchedLPVController(artifact, self.config)  # the shared reference and trim
        self.supervisor = BatchSupervisor(artifact.partitions, self._scalar.rule, n)
        """The N supervisors' state (mode, switches, ...), stepped by :func:`step_columns`."""
        self.level: IntArray = np.zeros(n, dtype=np.int64)
        """The gain level each trajectory flies (0 without a schedule)."""
        self._tail = np.zeros((6, n))
        sched = artifact.schedule
        ff = feedforward_matrices(artifact) if self.config.reference_feedforward else None
        n_modes = len(artifact.partitions.partitions)
        filt = artifact.actuator_filter
        lim = artifact.input_limits
        # x' P_l x as |R_l x|^2 with P_l = R_l' R_l (flight_controller.law.scheduled_level)
        lyap = np.zeros((1, 11, 11)) if sched is None else np.swapaxes(np.linalg.cholesky(sched.lyapunov_stack()), 1, 2)
        self._law = (
            np.array(self._scalar.law.boxes),
            np.zeros((n_modes, 6, 6, 6)) if ff is None else np.ascontiguousarray(ff), ff is not None,
            np.ascontiguousarray(artifact.gains_physical[None] if sched is None
                                 else np.array([lv.gains for lv in sched.levels])),
            np.ascontiguousarray(lyap), 1.0 if sched is None else float(sched.entry_value),
        )
        self._filter = stacked_filter(*discretise_filter(filt.a_u, filt.b_u, filt.c_u, self.config.control_period_s))
        self._lim = np.array([lim.phi_min, lim.phi_max, lim.delta_e_min_rad, lim.delta_e_max_rad])
        self._step = compiled_step_columns()

    def reset(self, t_s: float, x: FloatArray, reference_altitude_ft: float, reference_velocity_ftps: float) -> None:
        """Start all trajectories (states (9, N)) with the reference at the given point."""
        if not np.all(np.isfinite(x)):
            raise NonFiniteStateError("batch state holds non-finite values")
        self._scalar.prefilter.reset(reference_altitude_ft, reference_velocity_ftps)
        self._tail[:] = 0.0
        self.level[:] = 0
        self.supervisor.reset(t_s, x[1], x[0])

    @property
    def reference(self) -> tuple[float, float]:
        """The current prefiltered reference (H_r, V_r)."""
        return self._scalar.prefilter.value

    def set_reference(self, altitude_ft: float, velocity_ftps: float, *, rate_limited: bool = False) -> str | None:
        """Command a new shared reference (as :meth:`SwitchedLPVController.set_reference`)."""
        return self._scalar.set_reference(altitude_ft, velocity_ftps, rate_limited=rate_limited)

    def step(self, t_s: float, x: FloatArray) -> FloatArray:
        """One control period for every trajectory; returns the saturated commands (2, N)."""
        x = np.ascontiguousarray(x, dtype=np.float64)
        if not np.all(np.isfinite(x)):
            raise NonFiniteStateError("batch state holds non-finite values")
        pf = self._scalar.prefilter
        h_r, v_r = pf.value
        x_eq, (phi_eq, de_eq) = self._scalar.equilibrium(v_r, h_r)
        ref = np.array([[h_r, v_r, pf.altitude.rate, pf.velocity.rate, x_eq[2], phi_eq, de_eq, x_eq[5], x_eq[7]]])
        u = np.empty((2, self.n))
        self._step(x, u, t_s, ref, *self.supervisor.arguments(), *self.supervisor.state(), *self._law, self.level,
                   self._tail, self._filter, self._lim, self.config.anti_windup, self.config.control_period_s)
        pf.advance()
        return u
