"""Model-accuracy check of the switched LPV model (the paper's Remark 1 and Fig. 3).

The same small input sequence around a trim drives the nonlinear model (eq. 1) and the
polytopic LPV model of the partition holding the trim (eqs. 2 and 4); the deviations of
every state from the trim are compared. The open loop is unstable (a real pole near
+1.8 rad/s), so the horizon is short (default 1.5 s): over it the deviations stay small
and the comparison measures the model, not the divergence.

Choices (ours; the paper gives neither the trim nor the sequence of its Fig. 3):
trim at the envelope centre (9000 ft/s, 87500 ft); a stepped input
u_delta = (+du, +de) on [0.25, 0.75) s, (-du, -de) on [0.75, 1.25) s, zero elsewhere,
with du = 0.01 in phi and de = 0.1 deg in elevator. The LPV model is scheduled on its
own (V, H) = trim + deviation, with the weights of eq. (4).
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any

import numpy as np

from design.lpv import relative_error
from design.polytope import PartitionPolytope
from design.trim import TrimPoint, trim
from interfaces.arrays import FloatArray
from interfaces.state import IDX_H, IDX_V, N_INPUTS, N_STATES, STATE_NAMES
from plant_sim.model import ScalarModel
from plant_sim.params import VehicleParams


@dataclass(frozen=True)
class StepSequence:
    """A stepped input deviation: +amplitude on [t1, t2), -amplitude on [t2, t3), zero elsewhere.

    Attributes
    ----------
    phi_step : float
        Fuel-ratio amplitude.
    elevator_step_rad : float
        Elevator amplitude, rad.
    t1_s, t2_s, t3_s : float
        Switching times, s.
    """

    phi_step: float = 0.01
    elevator_step_rad: float = math.radians(0.1)
    t1_s: float = 0.25
    t2_s: float = 0.75
    t3_s: float = 1.25

    def at(self, time_s: float) -> FloatArray:
        """u_delta(t) = [phi deviation, elevator deviation (rad)]."""
        if self.t1_s <= time_s < self.t2_s:
            sign = 1.0
        elif self.t2_s <= time_s < self.t3_s:
            sign = -1.0
        else:
            sign = 0.0
        return np.array([sign * self.phi_step, sign * self.elevator_step_rad])


@dataclass(frozen=True)
class ValidationResult:
    """Deviation trajectories of the nonlinear and the LPV model under the same input.

    Attributes
    ----------
    trim : TrimPoint
        The operating point.
    mode_name : str
        The partition whose polytope was used.
    time_s : ndarray, shape (n,)
    input_delta : ndarray, shape (n, 2)
        u - u_eq applied on [t_k, t_k+1).
    nonlinear_delta, lpv_delta : ndarray, shape (n, 9)
        x - x_eq of the nonlinear model and x_delta of the LPV model.
    """

    trim: TrimPoint
    mode_name: str
    time_s: FloatArray
    input_delta: FloatArray
    nonlinear_delta: FloatArray
    lpv_delta: FloatArray

    @property
    def difference(self) -> FloatArray:
        """LPV minus nonlinear deviation, shape (n, 9)."""
        return self.lpv_delta - self.nonlinear_delta

    def max_abs_difference(self) -> dict[str, float]:
        """max_t |x_delta,LPV - x_delta,NL| per state."""
        return {name: float(v) for name, v in zip(STATE_NAMES, np.max(np.abs(self.difference), axis=0), strict=True)}

    def max_relative_difference(self) -> dict[str, float]:
        """max_t |difference| / max_t |nonlinear deviation| per state (0 for a state that does not move)."""
        diff = np.max(np.abs(self.difference), axis=0)
        size = np.max(np.abs(self.nonlinear_delta), axis=0)
        rel = relative_error(diff, size)
        return {name: float(v) for name, v in zip(STATE_NAMES, rel, strict=True)}

    def to_json(self) -> dict[str, Any]:
        """JSON-ready summary (no trajectories)."""
        return {
            "trim": self.trim.to_json(),
            "mode": self.mode_name,
            "duration_s": float(self.time_s[-1]),
            "n_steps": len(self.time_s) - 1,
            "max_abs_difference": self.max_abs_difference(),
            "max_relative_difference": self.max_relative_difference(),
            "max_abs_nonlinear_deviation": {
                name: float(v)
                for name, v in zip(STATE_NAMES, np.max(np.abs(self.nonlinear_delta), axis=0), strict=True)
            },
        }


def _rk4_lpv(
    polytope: PartitionPolytope, x_eq: FloatArray, xd: FloatArray, ud: FloatArray,
    dt_s: float,
) -> FloatArray:
    """One RK4 step of x_delta' = A(rho) x_delta + B(rho) u_delta, rho = (V, H) of x_eq + x_delta."""

    def f(z: FloatArray) -> FloatArray:
        a, b = polytope.evaluate(float(x_eq[IDX_V] + z[IDX_V]), float(x_eq[IDX_H] + z[IDX_H]))
        return np.asarray(a @ z + b @ ud, dtype=np.float64)

    k1 = f(xd)
    k2 = f(xd + 0.5 * dt_s * k1)
    k3 = f(xd + 0.5 * dt_s * k2)
    k4 = f(xd + dt_s * k3)
    return xd + (dt_s / 6.0) * (k1 + 2.0 * k2 + 2.0 * k3 + k4)


def validate_lpv(
    p: VehicleParams, polytopes: list[PartitionPolytope], *, velocity_ftps: float = 9000.0,
    altitude_ft: float = 87500.0, duration_s: float = 1.5, dt_s: float = 1e-3,
    sequence: StepSequence | None = None,
) -> ValidationResult:
    """Drive the nonlinear and the polytopic LPV model with the same input deviation (Remark 1, Fig. 3).

    Parameters
    ----------
    p : VehicleParams
        The vehicle.
    polytopes : list of PartitionPolytope
        One per mode; the first whose core holds the trim point is used.
    velocity_ftps, altitude_ft : float
        The trim point.
    duration_s, dt_s : float
        Horizon and fixed RK4 step of both models.
    sequence : StepSequence, optional
        The input deviation; default :class:`StepSequence`.

    Returns
    -------
    ValidationResult
    """
    if not (duration_s > 0 and dt_s > 0 and dt_s <= duration_s):
        raise ValueError(f"need 0 < dt_s <= duration_s, got dt_s={dt_s}, duration_s={duration_s}")
    seq = sequence if sequence is not None else StepSequence()
    tp = trim(p, velocity_ftps, altitude_ft)
    chosen = [poly for poly in polytopes if poly.partition.core.contains(velocity_ftps, altitude_ft)]
    if not chosen:
        raise ValueError(f"no partition holds ({velocity_ftps:g} ft/s, {altitude_ft:g} ft)")
    poly = chosen[0]
    n = round(duration_s / dt_s)
    time_s = np.arange(n + 1, dtype=np.float64) * dt_s
    x_eq, u_eq = tp.state, tp.input
    model = ScalarModel(p)
    x_nl = [float(c) for c in x_eq]
    xd = np.zeros(N_STATES)
    nl = np.zeros((n + 1, N_STATES))
    lp = np.zeros((n + 1, N_STATES))
    ud_hist = np.zeros((n + 1, N_INPUTS))
    for k in range(n):
        ud = seq.at(float(time_s[k]))
        ud_hist[k] = ud
        x_nl = model.rk4_step(x_nl, float(u_eq[0] + ud[0]), float(u_eq[1] + ud[1]), 0.0, 0.0, dt_s)
        xd = _rk4_lpv(poly, x_eq, xd, ud, dt_s)
        nl[k + 1] = np.asarray(x_nl) - x_eq
        lp[k + 1] = xd
    ud_hist[n] = seq.at(float(time_s[n]))
    return ValidationResult(tp, poly.partition.name, time_s, ud_hist, nl, lp)
