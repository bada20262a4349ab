"""The measured region of attraction of a gains design on the nonlinear, saturated plant.

The certificate of a design (:mod:`design.certificate`, the ``certified_region`` of the
artifact) is a statement about the *linear* closed loop. This module measures what the
design does on the nonlinear plant of :mod:`plant_sim.model` with the input limits of the
artifact, flown by the batched controller of :mod:`hsv.batch_controller`:

* :func:`measure_roa`: at each trim (by default the centre of every partition and the
  paper's initial point), along each axis of the certified box (alpha, theta, Q, H, V, both
  signs), the largest initial offset from trim that **recovers**, by bisection; every
  axis, sign and point of one bisection iteration is one batched :class:`~plant_sim.compiled.BatchRK4`
  run (the controller runs every 10 ms, the plant integrates at 1 ms, command held);
* :func:`roa_map`: a 2-D map (alpha offset x altitude offset) of recovers / does not settle /
  departs at one trim, in one batched run, and :func:`plot_roa_map` to draw it with the
  certified box;
* :func:`certified_inside_measured`: every measured interval contains the certified half-width
  (the half-widths are flown as seeds of the bisection, so the answer does not hinge on its resolution);
* :func:`fly_certified_boundary`: the vertices and face centres of the certified box flown on
  the nonlinear loop, reporting whether any input was clipped.

The rule (:class:`RecoveryRule`, also in the JSON of ``hsv design roa``): a flight **departs**
when |alpha - alpha_trim| > 5 deg or the state is not finite at any plant step; it
**recovers** when it does not depart and, at the end of the horizon (150 s), |H - H_ref| <= 1 ft
and |V - V_ref| <= 0.1 ft/s, with the reference held at the trim (H, V); otherwise it **does
not settle**. The horizon is 150 s, not 60 s: the slowest closed-loop poles of the default
designs sit at Re about -0.03 rad/s (the velocity loop's thrust authority; faster loops depart
from a 1 deg dive, docs/synthesis.md section 9), and from H +-200 ft or V +-50 ft/s they reach
1 ft and 0.1 ft/s after about 120 s. No disturbance (w = 0). The offsets are applied to the exact level-flight trim
of :func:`design.trim.trim`; every other state (flexible modes, controller integrators and
filter) starts at trim / zero.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from typing import TYPE_CHECKING, Final

import numpy as np

from interfaces.arrays import BoolArray, FloatArray, IntArray
from interfaces.config_checks import CheckedFields, positive
from interfaces.schedule import REGION_BOX_AXES, REGION_BOX_KEYS
from interfaces.state import IDX_ALPHA, IDX_H, IDX_V, N_STATES

if TYPE_CHECKING:
    from interfaces.artifact import GainsArtifact
    from plant_sim.params import VehicleParams

Progress = Callable[[str], None]

DEG: Final[float] = math.pi / 180.0

AXES: Final[tuple[str, ...]] = REGION_BOX_KEYS
"""The offset axes, as the keys of the certified box (``CertifiedRegion.box``)."""

AXIS_STATE: Final[dict[str, tuple[int, float]]] = REGION_BOX_AXES
"""Per axis: the state index it offsets and the factor from the axis unit to the state unit."""

DEFAULT_MAX_OFFSETS: Final[dict[str, float]] = {
    "alpha_deg": 5.0, "theta_deg": 5.0, "q_degps": 10.0, "altitude_ft": 2000.0, "velocity_ftps": 300.0,
}
"""Largest offset searched per axis (axis units); a design that recovers from it reports it."""

DT_S: Final[float] = 1e-3
CONTROL_PERIOD_S: Final[float] = 1e-2

STATUS_RECOVERS: Final[int] = 0
STATUS_NO_SETTLE: Final[int] = 1
STATUS_DEPARTS: Final[int] = 2
STATUS_NAMES: Final[tuple[str, ...]] = ("recovers", "does not settle", "departs")


@dataclass(frozen=True)
class RecoveryRule(CheckedFields, label="recovery rule"):
    """When a flight from an offset initial state recovers.

    Attributes
    ----------
    horizon_s : float
        Simulated time of every flight.
    departure_alpha_deg : float
        Departure: |alpha - alpha_trim| above this at any plant step (or a non-finite state).
    altitude_tol_ft, velocity_tol_ftps : float
        Settled: |H - H_ref| and |V - V_ref| within these at the end of the horizon.
    """

    horizon_s: float = positive(150.0)
    departure_alpha_deg: float = positive(5.0)
    altitude_tol_ft: float = positive(1.0)
    velocity_tol_ftps: float = positive(0.1)

    def describe(self) -> str:
        """The rule in one sentence (the ``rule`` of ``hsv design roa --json``)."""
        return (f"recovers: no departure (|alpha - alpha_trim| > {self.departure_alpha_deg:g} deg or a non-finite "
                f"state at any 1 ms plant step) and, after {self.horizon_s:g} s, |H - H_ref| <= "
                f"{self.altitude_tol_ft:g} ft and |V - V_ref| <= {self.velocity_tol_ftps:g} ft/s, reference held "
                f"at the trim (H, V); nonlinear plant, input limits of the artifact, controller every "
                f"{CONTROL_PERIOD_S * 1e3:g} ms, no disturbance; one axis offset from the exact trim at a time")


@dataclass(frozen=True)
class TrimCase:
    """A level-flight trim the region is measured about.

    Attributes
    ----------
    label : str
        Name of the point (partition name or ``"paper initial point"``).
    velocity_ftps, altitude_ft : float
        The trim point, also the held reference.
    state : ndarray (9,)
        The trim state (:func:`design.trim.trim`).
    input : ndarray (2,)
        The trim input [phi, delta_e_rad].
    """

    label: str
    velocity_ftps: float
    altitude_ft: float
    state: FloatArray
    input: FloatArray

    @property
    def alpha_rad(self) -> float:
        """The trim angle of attack."""
        return float(self.state[IDX_ALPHA])


def trim_case(params: VehicleParams, velocity_ftps: float, altitude_ft: float, label: str = "") -> TrimCase:
    """The :class:`TrimCase` at (V, H); raises :class:`design.trim.TrimError` when it cannot be trimmed."""
    from design.trim import trim

    tp = trim(params, velocity_ftps, altitude_ft)
    return TrimCase(label or f"V {velocity_ftps:g} ft/s, H {altitude_ft:g} ft", float(velocity_ftps),
                    float(altitude_ft), np.array(tp.state, dtype=float), np.array(tp.input, dtype=float))


REQUIRED_BOX: Final[dict[str, float]] = {
    "alpha_deg": 1.0, "theta_deg": 1.0, "q_degps": 2.0, "altitude_ft": 200.0, "velocity_ftps": 50.0}
"""The one-offset-at-a-time set every shipped design must recover from (the saturation issue's
acceptance list); ``hsv design roa`` flies it as a seed and reports ``required_inside_measured``."""


def default_cases(artifact: GainsArtifact, params: VehicleParams) -> list[TrimCase]:
    """The centre of every partition (core box), then the paper's initial point.

    The partitions are the artifact's; a single-mode design (``lpv``, one polytope over the
    envelope) is measured at the centres of the shipped partitions, so that all four methods
    are measured at the same trims.
    """
    from hsv.scenario import load_scenario
    from interfaces.partitions import load_partitions

    cases = []
    parts = artifact.partitions if artifact.n_modes > 1 else load_partitions()
    for part in parts.partitions:
        c = part.core
        cases.append(trim_case(params, 0.5 * (c.velocity_lo_ftps + c.velocity_hi_ftps),
                               0.5 * (c.altitude_lo_ft + c.altitude_hi_ft), f"centre of {part.name}"))
    sc = load_scenario("paper")
    cases.append(trim_case(params, sc.initial_velocity_ftps, sc.initial_altitude_ft, "paper initial point"))
    return cases


def initial_states(case: TrimCase, offsets: FloatArray) -> FloatArray:
    """The trim state plus ``offsets`` (5, N) in axis units (:data:`AXES` order) -> states (9, N)."""
    off = np.asarray(offsets, dtype=float)
    if off.ndim != 2 or off.shape[0] != len(AXES):
        raise ValueError(f"offsets must have shape ({len(AXES)}, N), got {off.shape}")
    x = np.repeat(case.state[:, None], off.shape[1], axis=1)
    for row, key in enumerate(AXES):
        idx, unit = AXIS_STATE[key]
        x[idx] += off[row] * unit
    return x


@dataclass(frozen=True)
class FlightOutcome:
    """What a batch of flights about one trim did (one entry per column).

    Attributes
    ----------
    departed : ndarray of bool (N,)
        Departed (rule of :class:`RecoveryRule`).
    settled : ndarray of bool (N,)
        Not departed and within the tolerances at the end of the horizon: **recovers**.
    clipped : ndarray of bool (N,)
        A command reached an input limit at some control step before any departure.
    altitude_error_ft, velocity_error_ftps : ndarray (N,)
        H - H_ref and V - V_ref at the end (NaN for departed flights).
    """

    departed: BoolArray
    settled: BoolArray
    clipped: BoolArray
    altitude_error_ft: FloatArray
    velocity_error_ftps: FloatArray

    @property
    def recovered(self) -> BoolArray:
        """The flights that recover (same as ``settled``)."""
        return self.settled

    @property
    def status(self) -> IntArray:
        """Per flight: :data:`STATUS_RECOVERS`, :data:`STATUS_NO_SETTLE` or :data:`STATUS_DEPARTS`."""
        out = np.full(self.departed.shape, STATUS_NO_SETTLE, dtype=np.int64)
        out[self.settled] = STATUS_RECOVERS
        out[self.departed] = STATUS_DEPARTS
        return out


def fly(
    artifact: GainsArtifact, params: VehicleParams, cases: Sequence[TrimCase], offsets: Sequence[FloatArray],
    rule: RecoveryRule | None = None,
) -> list[FlightOutcome]:
    """Fly every offset of every trim on the nonlinear saturated loop, all in one batched run.

    One :class:`~hsv.batch_controller.BatchSwitchedLPVController` per trim (its
    reference is held at that trim) and one :class:`~plant_sim.compiled.BatchRK4` over all the
    columns. A departed column is frozen: its state is replaced by its trim and its input by
    the trim input, so that the batch goes on without NaN.

    Parameters
    ----------
    artifact : GainsArtifact
        The design: the batched law flies its gains; a command at its input limits counts as ``clipped``.
    params : VehicleParams
        The vehicle the plant integrates.
    cases : sequence of TrimCase
        The trims.
    offsets : sequence of ndarray (5, N_i)
        Per trim, the initial offsets in axis units (:data:`AXES` order); N_i may be 0.
    rule : RecoveryRule, optional
        Horizon and recovery rule (default :class:`RecoveryRule`).

    Returns
    -------
    list of FlightOutcome
        One per trim, in the order of ``cases``.
    """
    from hsv.batch_controller import BatchSwitchedLPVController
    from plant_sim.compiled import BatchRK4

    rule = rule if rule is not None else RecoveryRule()
    if len(cases) != len(offsets):
        raise ValueError(f"{len(cases)} trims but {len(offsets)} offset arrays")
    x0s = [initial_states(c, o) for c, o in zip(cases, offsets, strict=True)]
    counts = [x.shape[1] for x in x0s]
    n = sum(counts)
    if n == 0:
        return [_outcome(np.zeros(0, dtype=bool), np.zeros(0, dtype=bool), np.zeros((N_STATES, 0)), cases[i], rule)
                for i in range(len(cases))]
    bounds = np.cumsum([0, *counts])
    slices = [slice(int(bounds[i]), int(bounds[i + 1])) for i in range(len(cases))]
    x = np.concatenate(x0s, axis=1)
    x_trim = np.concatenate([np.repeat(c.state[:, None], k, axis=1) for c, k in zip(cases, counts, strict=True)],
                            axis=1)
    u_trim = np.concatenate([np.repeat(c.input[:, None], k, axis=1) for c, k in zip(cases, counts, strict=True)],
                            axis=1)
    alpha_trim = x_trim[IDX_ALPHA].copy()
    controllers = []
    for case, sl, k in zip(cases, slices, counts, strict=True):
        if k:
            ctrl = BatchSwitchedLPVController(artifact, k)
            ctrl.reset(0.0, x[:, sl], case.altitude_ft, case.velocity_ftps)
            controllers.append((ctrl, sl))
    lim = artifact.input_limits
    lo = np.array([[lim.phi_min], [lim.delta_e_min_rad]])
    hi = np.array([[lim.phi_max], [lim.delta_e_max_rad]])
    rk = BatchRK4(params)
    threshold_rad = rule.departure_alpha_deg * DEG
    ratio = round(CONTROL_PERIOD_S / DT_S)
    steps = round(rule.horizon_s / CONTROL_PERIOD_S)
    departed = np.zeros(n, dtype=bool)
    clipped = np.zeros(n, dtype=bool)
    u = np.empty((2, n))
    dev = np.empty(n)
    with np.errstate(all="ignore"):  # frozen columns' controller states may overflow; they are discarded
        for k in range(steps):
            t_s = k * CONTROL_PERIOD_S
            for ctrl, sl in controllers:
                u[:, sl] = ctrl.step(t_s, x[:, sl])
            clipped |= ~departed & np.any((u <= lo) | (u >= hi), axis=0)
            if departed.any():
                u[:, departed] = u_trim[:, departed]
            for _ in range(ratio):
                x = rk.step(x, u, DT_S)
                dev = np.abs(np.subtract(x[IDX_ALPHA], alpha_trim, out=dev), out=dev)
                if not dev.max() <= threshold_rad:  # also true for NaN
                    bad = ~(dev <= threshold_rad)
                    departed |= bad
                    x[:, bad] = x_trim[:, bad]
            finite = np.isfinite(x).all(axis=0)
            if not finite.all():
                departed |= ~finite
                x[:, ~finite] = x_trim[:, ~finite]
            if departed.all():
                break
    return [_outcome(departed[sl], clipped[sl], x[:, sl], case, rule) for case, sl in zip(cases, slices, strict=True)]


def _outcome(departed: BoolArray, clipped: BoolArray, x_final: FloatArray, case: TrimCase,
             rule: RecoveryRule) -> FlightOutcome:
    """Classify the final states of the flights about one trim."""
    dh = np.where(departed, np.nan, x_final[IDX_H] - case.altitude_ft)
    dv = np.where(departed, np.nan, x_final[IDX_V] - case.velocity_ftps)
    with np.errstate(invalid="ignore"):
        settled = ~departed & (np.abs(dh) <= rule.altitude_tol_ft) & (np.abs(dv) <= rule.velocity_tol_ftps)
    return FlightOutcome(departed.copy(), settled, clipped.copy(), dh, dv)
