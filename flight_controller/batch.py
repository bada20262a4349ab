"""The switched-LPV controller over N trajectories at once (Monte Carlo batches, the region of attraction).

Same law (with the gain level of the schedule), filter, anti-windup, feed-forward and supervisor rule as
:class:`flight_controller.controller.SwitchedLPVController`, vectorised with numpy over state-major
(9, N) arrays; the reference is shared by all trajectories.
"""

from __future__ import annotations

import numpy as np
from numpy.typing import NDArray

from flight_controller.controller import (
    FF_COLUMNS,
    FF_ROWS,
    ControllerConfig,
    NonFiniteStateError,
    SwitchedLPVController,
)
from interfaces.artifact import IDX_XE, IDX_XU, GainsArtifact
from interfaces.schedule import SCHEDULE_STATES, select_levels

FloatArray = NDArray[np.float64]


class BatchSwitchedLPVController:
    """:class:`SwitchedLPVController` over N trajectories sharing one reference (Monte Carlo runs).

    Same law, filter, anti-windup and supervisor rule, vectorised with numpy; states are
    state-major (9, N) as in :class:`plant_sim.compiled.BatchRK4`. Returns the commands (2, N).

    Parameters
    ----------
    artifact : GainsArtifact
    n : int
        Number of trajectories.
    config : ControllerConfig, optional
    """

    def __init__(self, artifact: GainsArtifact, n: int, config: ControllerConfig | None = None) -> None:
        from flight_controller.supervisor import BatchSupervisor

        self.artifact = artifact
        self.n = n
        self.config = config if config is not None else ControllerConfig()
        self._scalar = SwitchedLPVController(artifact, self.config)  # reference, trim and filter data
        self.supervisor = BatchSupervisor(artifact.partitions, self._scalar.rule, n)
        sched = artifact.schedule
        # (levels, modes, 6, 2, 15): one level without a schedule
        self._k = (artifact.gains_physical[None] if sched is None else np.array([lv.gains for lv in sched.levels]))
        self._p = None if sched is None else sched.lyapunov_stack()
        self._entry = 1.0 if sched is None else sched.entry_value
        self.level = np.zeros(n, dtype=np.int64)
        self._dom = np.array([[d.velocity_lo_ftps, d.velocity_hi_ftps, d.altitude_lo_ft, d.altitude_hi_ft]
                              for d in artifact.domains])
        self._x_e = np.zeros((2, n))
        self._x_u = np.zeros((4, n))
        lim = artifact.input_limits
        self._lo = np.array([[lim.phi_min], [lim.delta_e_min_rad]])
        self._hi = np.array([[lim.phi_max], [lim.delta_e_max_rad]])

    def reset(self, t_s: float, x: FloatArray, reference_altitude_ft: float, reference_velocity_ftps: float) -> None:
        """Start all trajectories (states (9, N)) with the reference at the given point."""
        if not np.all(np.isfinite(x)):
            raise NonFiniteStateError("batch state holds non-finite values")
        self._scalar.prefilter.reset(reference_altitude_ft, reference_velocity_ftps)
        self._x_e[:] = 0.0
        self._x_u[:] = 0.0
        self.level[:] = 0
        self.supervisor.reset(t_s, x[1], x[0])

    @property
    def reference(self) -> tuple[float, float]:
        """The current prefiltered reference (H_r, V_r)."""
        return self._scalar.prefilter.value

    def set_reference(self, altitude_ft: float, velocity_ftps: float, *, rate_limited: bool = False) -> str | None:
        """Command a new shared reference (as :meth:`SwitchedLPVController.set_reference`)."""
        return self._scalar.set_reference(altitude_ft, velocity_ftps, rate_limited=rate_limited)

    def weights(self, mode: NDArray[np.int64], velocity_ftps: FloatArray, altitude_ft: FloatArray) -> FloatArray:
        """lambda_k per trajectory, shape (N, 6), with (V, H) clipped to each active domain."""
        d = self._dom[mode]
        t = np.clip((velocity_ftps - d[:, 0]) / (d[:, 1] - d[:, 0]), 0.0, 1.0)
        s = np.clip((altitude_ft - d[:, 2]) / (d[:, 3] - d[:, 2]), 0.0, 1.0)
        u, r = 1.0 - t, 1.0 - s
        b0, b1, b2 = u * u, 2.0 * t * u, t * t
        return np.stack([b0 * r, b0 * s, b1 * r, b1 * s, b2 * r, b2 * s], axis=1)

    def step(self, t_s: float, x: FloatArray) -> FloatArray:
        """One control period for every trajectory; returns the saturated commands (2, N)."""
        if not np.all(np.isfinite(x)):
            raise NonFiniteStateError("batch state holds non-finite values")
        sc = self._scalar
        h_r, v_r = sc.prefilter.value
        x_eq, u_eq = sc.equilibrium(v_r, h_r)
        mode, _ = self.supervisor.step(t_s, x[1], x[0])
        lam = self.weights(mode, x[1], x[0])
        # the shared equilibrium broadcasts over the columns; per-column only with the feed-forward
        x_eq_n: FloatArray = x_eq[:, None]
        u_eq_n: FloatArray = np.array(u_eq)[:, None]
        h_rate, v_rate = sc.prefilter.altitude.rate, sc.prefilter.velocity.rate
        if sc._ff is not None and (h_rate != 0.0 or v_rate != 0.0):
            m = np.einsum("nv,nvij->nij", lam, sc._ff[mode])        # (N, 6, 6)
            rhs = np.zeros((self.n, len(FF_ROWS), 1))
            rhs[:, 0, 0], rhs[:, 1, 0] = h_rate, v_rate
            dev = np.linalg.solve(m, rhs)[:, :, 0].T                 # (6, N)
            x_eq_n = np.repeat(x_eq_n, self.n, axis=1)
            x_eq_n[list(FF_COLUMNS)] += dev[:4]
            u_eq_n = u_eq_n + dev[4:]
        x_cl = np.concatenate([x - x_eq_n, self._x_e, self._x_u], axis=0)  # (15, N)
        if self._p is not None:
            x_r = x_cl[list(SCHEDULE_STATES)]
            self.level = select_levels(np.einsum("in,lij,jn->ln", x_r, self._p, x_r), self.level, self._entry)
        k = np.einsum("nv,nvij->nij", lam, self._k[self.level, mode])  # (N, 2, 15)
        v = np.einsum("nij,jn->in", k, x_cl)                          # (2, N)
        f_avg = sc._c_avg @ self._x_u + sc._d_avg @ v
        u = u_eq_n + f_avg
        sat_hi = u > self._hi
        sat_lo = u < self._lo
        h = self.config.control_period_s
        dxe = np.stack([x[0] - h_r, x[1] - v_r]) * h
        if self.config.anti_windup and bool(np.any(sat_hi | sat_lo)):
            dv = np.einsum("nij,jn->in", k[:, :, IDX_XE:IDX_XU], dxe)
            frozen = np.any((sat_hi & (dv > 0.0)) | (sat_lo & (dv < 0.0)), axis=0)
            self._x_e += np.where(frozen[None, :], 0.0, dxe)
        else:
            self._x_e += dxe
        self._x_u = sc._a_d @ self._x_u + sc._b_d @ v
        sc.prefilter.advance()
        out: FloatArray = np.clip(u, self._lo, self._hi)
        return out
