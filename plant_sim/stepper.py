"""Fixed-step plant stepper: the nonlinear vehicle advanced under a held, saturated command.

Shared by the offline simulation (``hsv sim``) and the plant process (lockstep and real
time), so that both integrate exactly the same way: classical RK4 at ``dt_s`` (default
1 ms), the command held over the steps of one control period, the disturbances (w1 on H',
w2 on V') evaluated at the start of each plant step and held over it.

The steps of one :meth:`PlantStepper.advance` run as one compiled call
(:class:`plant_sim.compiled.HeldRK4`, numba), equal to the bit to as many calls of the
interpreted :meth:`plant_sim.model.ScalarModel.rk4_step` (``compiled=False`` runs those; both
run the one model, :mod:`plant_sim.equations`):
a control period of ten 1 ms steps costs a few microseconds instead of about 60 to 90.
The paper's disturbances are evaluated inside the compiled loop (the same bits as
:func:`paper_disturbance`); any other disturbance callable is called from Python, once per
plant step, before the compiled call.

Turbulence (optional, :class:`plant_sim.turbulence.DrydenGust` of one vehicle): the gust is
sampled every ``gust.dt_s`` (a whole number of plant steps, usually the control period) and
held over the plant steps of that sample, as the airspeed perturbation u_g and the angle of
attack perturbation alpha_g = w_g / V (:func:`plant_sim.equations.gust_angle_of_attack_rad`) with V
the airspeed at the sample's first step
(docs/model.md section 7a). An :meth:`PlantStepper.advance` that crosses a sample boundary
is split there, so the gust seen does not depend on how the steps are grouped.

Injection (:mod:`plant_sim.injection`): :attr:`PlantStepper.injected_gust` is added to the gust
held over every step, and :meth:`PlantStepper.kick` adds to the state at a boundary.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Sequence

import numpy as np

from plant_sim.compiled import HeldRK4
from plant_sim.equations import gust_angle_of_attack_rad, paper_disturbance
from plant_sim.model import ScalarModel
from plant_sim.params import VehicleParams
from plant_sim.turbulence import DrydenGust

__all__ = ["Disturbance", "PlantStepper", "paper_disturbance"]

Disturbance = Callable[[float], tuple[float, float]]


class PlantStepper:
    """The vehicle integrated at a fixed step under a held command.

    Parameters
    ----------
    params : VehicleParams
        The vehicle (its input limits saturate the command).
    dt_s : float
        Plant integration step.
    x0 : sequence of 9 float
        Initial state (order of :mod:`interfaces.state`).
    disturbance : callable t_s -> (w1, w2), optional
        Exogenous disturbances; None for none.
    compiled : bool
        Integrate with the compiled :class:`plant_sim.compiled.HeldRK4` (default), or step the
        interpreted :meth:`plant_sim.model.ScalarModel.rk4_step` (``compiled=False``: the reference; same bits).
    gust : DrydenGust, optional
        Turbulence of one vehicle (module docstring); its step must be a whole number of ``dt_s``.
    """

    def __init__(self, params: VehicleParams, *, dt_s: float = 1e-3, x0: Sequence[float],
                 disturbance: Disturbance | None = None, compiled: bool = True,
                 gust: DrydenGust | None = None) -> None:
        if not (math.isfinite(dt_s) and dt_s > 0):
            raise ValueError(f"plant step must be positive, got {dt_s!r}")
        if len(x0) != 9:
            raise ValueError(f"initial state needs 9 entries, got {len(x0)}")
        self._gust_source = gust
        self._gust_steps = 0
        self.gust: tuple[float, float, float] = (0.0, 0.0, 0.0)
        """The gust held now: (u_g ft/s, w_g ft/s, alpha_g rad)."""
        self.injected_gust: tuple[float, float] = (0.0, 0.0)
        """An injected gust (u ft/s, alpha rad) added to :attr:`gust` in the aerodynamic terms."""
        if gust is not None:
            if gust.state.shape[1] != 1:
                raise ValueError(f"the plant flies one vehicle's gusts, got {gust.state.shape[1]}")
            ratio = gust.dt_s / dt_s
            self._gust_steps = round(ratio)
            if self._gust_steps < 1 or abs(ratio - self._gust_steps) > 1e-9 * ratio:
                raise ValueError(f"gust step {gust.dt_s} s is not a whole multiple of the plant step {dt_s} s")
            self._gust_sample = gust.value[:, 0]
        self.params = params
        self.dt_s = dt_s
        self._model = ScalarModel(params, compiled=False)
        self._step = self._model.rk4_step
        self._held = HeldRK4(params) if compiled else None
        self._x = [float(v) for v in x0]
        self._xa = np.array(self._x)
        self._k = 0
        self._disturbance = disturbance
        self._no_disturbance: dict[int, np.ndarray] = {}
        self.saturated: tuple[bool, bool] = (False, False)

    @property
    def x(self) -> list[float]:
        """Current state (a copy)."""
        return list(self._x)

    @property
    def t_s(self) -> float:
        """Current simulated time, ``step_index * dt_s``."""
        return self._k * self.dt_s

    @property
    def step_index(self) -> int:
        """Number of plant steps taken."""
        return self._k

    def disturbance_at(self, t_s: float) -> tuple[float, float]:
        """The additive disturbances (w1 on H' ft/s, w2 on V' ft/s^2; paper eq. 1) at ``t_s``, zeros without one."""
        if self._disturbance is None:
            return (0.0, 0.0)
        w1, w2 = self._disturbance(t_s)
        return float(w1), float(w2)

    @property
    def gust_acting(self) -> tuple[float, float]:
        """The gust the aerodynamic terms saw over the last steps advanced: (u ft/s, alpha rad), the
        turbulence (:attr:`gust`) plus :attr:`injected_gust`."""
        return self.gust[0] + self.injected_gust[0], self.gust[2] + self.injected_gust[1]

    def kick(self, dx: Sequence[float]) -> None:
        """Add ``dx`` (9 entries, order of :mod:`interfaces.state`) to the state (an injected state kick)."""
        if len(dx) != 9 or not all(math.isfinite(v) for v in dx):
            raise ValueError(f"a state kick needs 9 finite entries, got {list(dx)!r}")
        self._x = [a + b for a, b in zip(self._x, dx, strict=True)]
        self._xa[:] = self._x

    def saturate(self, phi: float, delta_e_rad: float) -> tuple[float, float]:
        """Clip a command to the vehicle's input limits and record the flags in :attr:`saturated`."""
        p = self.params
        sp = not (p.phi_min <= phi <= p.phi_max)
        sd = not (p.delta_e_min_rad <= delta_e_rad <= p.delta_e_max_rad)
        self.saturated = (sp, sd)
        return min(max(phi, p.phi_min), p.phi_max), min(max(delta_e_rad, p.delta_e_min_rad), p.delta_e_max_rad)

    def advance(self, phi: float, delta_e_rad: float, n_steps: int) -> list[float]:
        """Hold the (saturated) command over ``n_steps`` RK4 steps; return the new state (a copy)."""
        if not (math.isfinite(phi) and math.isfinite(delta_e_rad)):
            raise ValueError(f"non-finite command phi={phi!r}, delta_e={delta_e_rad!r}")
        ph, de = self.saturate(phi, delta_e_rad)
        iu, ia = self.injected_gust
        if self._gust_source is None:
            return self._advance_held(ph, de, n_steps, (iu, ia))
        m = self._gust_steps
        while n_steps > 0:
            into = self._k % m
            if into == 0:
                if self._k > 0:
                    self._gust_sample = self._gust_source.advance(1)[0, :, 0]
                ug, wg = float(self._gust_sample[0]), float(self._gust_sample[1])
                self.gust = (ug, wg, gust_angle_of_attack_rad(wg, self._x[1]))
            seg = min(n_steps, m - into)
            self._advance_held(ph, de, seg, (self.gust[0] + iu, self.gust[2] + ia))
            n_steps -= seg
        return list(self._x)

    def _advance_held(self, ph: float, de: float, n_steps: int, gust: tuple[float, float]) -> list[float]:
        """``n_steps`` RK4 steps at the held (saturated) command and gust (u_g ft/s, alpha_g rad)."""
        dt = self.dt_s
        dist = self._disturbance
        k = self._k
        held = self._held
        if held is not None:
            if n_steps > 0:
                if dist is paper_disturbance:
                    held.advance_paper_disturbance(self._xa, ph, de, k, n_steps, dt, gust)
                elif dist is None:
                    w = self._no_disturbance.get(n_steps)
                    if w is None:
                        w = self._no_disturbance[n_steps] = np.zeros((n_steps, 2))
                    held.advance(self._xa, ph, de, w, dt, gust)
                else:
                    w = np.array([dist((k + i) * dt) for i in range(n_steps)], dtype=float)
                    held.advance(self._xa, ph, de, w, dt, gust)
                self._x = self._xa.tolist()
        else:
            x = self._x
            step = self._step
            ug, ag = gust
            if dist is None:
                for _ in range(n_steps):
                    x = step(x, ph, de, 0.0, 0.0, dt, ug, ag)
            else:
                for i in range(n_steps):
                    w1, w2 = dist((k + i) * dt)
                    x = step(x, ph, de, w1, w2, dt, ug, ag)
            self._x = x
        self._k = k + n_steps
        return list(self._x)
