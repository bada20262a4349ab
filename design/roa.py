"""The measured region of attraction of a gains design on the nonlinear, saturated plant.

The certificate of a design (:mod:`design.certificate`, the ``certified_region`` of the
artifact) is a statement about the *linear* closed loop. This module measures what the
design does on the nonlinear plant of :mod:`plant_sim.model` with the input limits of the
artifact, flown by the batched controller of :mod:`flight_controller.controller`:

* :func:`measure_roa`: at each trim (by default the centre of every partition and the
  paper's initial point), along each axis of the certified box (alpha, theta, Q, H, V, both
  signs), the largest initial offset from trim that **recovers**, by bisection; every
  axis, sign and point of one bisection iteration is one batched :class:`~plant_sim.model.BatchRK4`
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
from a 1 deg dive, docs/synthesis.md section 8), and from H +-200 ft or V +-50 ft/s they reach
1 ft and 0.1 ft/s after about 120 s. No disturbance (w = 0). The offsets are applied to the exact level-flight trim
of :func:`design.trim.trim`; every other state (flexible modes, controller integrators and
filter) starts at trim / zero.
"""

from __future__ import annotations

import itertools
import math
import time
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import TYPE_CHECKING, Any, Final

import numpy as np
from numpy.typing import NDArray

from interfaces.artifact import REGION_BOX_AXES, REGION_BOX_KEYS
from interfaces.state import IDX_ALPHA, IDX_H, IDX_V, N_STATES

if TYPE_CHECKING:
    from interfaces.artifact import CertifiedRegion, GainsArtifact
    from plant_sim.params import VehicleParams

FloatArray = NDArray[np.float64]
BoolArray = NDArray[np.bool_]
IntArray = NDArray[np.int64]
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
class RecoveryRule:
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

    horizon_s: float = 150.0
    departure_alpha_deg: float = 5.0
    altitude_tol_ft: float = 1.0
    velocity_tol_ftps: float = 0.1

    def __post_init__(self) -> None:
        for name in ("horizon_s", "departure_alpha_deg", "altitude_tol_ft", "velocity_tol_ftps"):
            value = getattr(self, name)
            if not (math.isfinite(value) and value > 0):
                raise ValueError(f"{name} must be finite and positive, got {value!r}")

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

    One :class:`~flight_controller.controller.BatchSwitchedLPVController` per trim (its
    reference is held at that trim) and one :class:`~plant_sim.model.BatchRK4` over all the
    columns. A departed column is frozen: its state is replaced by its trim and its input by
    the trim input, so that the batch goes on without NaN.

    Parameters
    ----------
    artifact : GainsArtifact
        The design.
    params : VehicleParams
        The vehicle.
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
    from flight_controller.controller import BatchSwitchedLPVController
    from plant_sim.model import BatchRK4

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


# ---------------------------------------------------------------- bisection along the axes


@dataclass(frozen=True)
class PointRegion:
    """The measured region along the axes at one trim.

    Attributes
    ----------
    case : TrimCase
        The trim.
    trim_recovers : bool
        The flight from the trim itself (zero offset) recovers; if not, every interval is [0, 0].
    axes : dict of str to (float, float)
        Per axis, [neg, pos]: the largest recovering offsets found (neg <= 0 <= pos, axis units).
    failing : dict of str to (float or None, float or None)
        Per axis and sign, the smallest offset found not to recover (signed), None when the
        search maximum recovers (the interval reaches the search bound).
    """

    case: TrimCase
    trim_recovers: bool
    axes: dict[str, tuple[float, float]]
    failing: dict[str, tuple[float | None, float | None]]

    def to_json(self) -> dict[str, Any]:
        """``{"velocity_ftps", "altitude_ft", "axes": {axis: [neg, pos]}}``."""
        return {"velocity_ftps": self.case.velocity_ftps, "altitude_ft": self.case.altitude_ft,
                "axes": {k: [float(v[0]), float(v[1])] for k, v in self.axes.items()}}


@dataclass(frozen=True)
class RegionResult:
    """The result of :func:`measure_roa`.

    Attributes
    ----------
    points : list of PointRegion
        One per trim.
    rule : RecoveryRule
        The recovery rule used.
    max_offsets : dict of str to float
        The search bounds per axis.
    iterations : int
        Bisection iterations after the first run (which flies the zero offset, the bounds and the floors).
    runs : int
        Batched runs flown.
    wall_s : float
        Wall time of the measurement.
    """

    points: list[PointRegion]
    rule: RecoveryRule
    max_offsets: dict[str, float]
    iterations: int
    runs: int
    wall_s: float = field(default=0.0)


def measure_roa(
    artifact: GainsArtifact, params: VehicleParams, cases: Sequence[TrimCase] | None = None, *,
    rule: RecoveryRule | None = None, iterations: int = 8, max_offsets: Mapping[str, float] | None = None,
    floor_fraction: float = 1e-4, seeds: Mapping[str, float] | Sequence[Mapping[str, float]] | None = None,
    progress: Progress | None = None,
) -> RegionResult:
    """The largest recovering offset along each axis and sign at each trim, by bisection.

    "Recovers" is the rule of :class:`RecoveryRule`: no departure (|alpha - alpha_trim| > 5 deg
    or a non-finite state at any time) and, after the horizon (60 s), |H - H_ref| <= 1 ft and
    |V - V_ref| <= 0.1 ft/s with the reference held at the trim.

    The first batched run flies, at every trim, the zero offset and each axis and sign at its
    search maximum, at the floor ``floor_fraction`` x maximum and at the ``seeds`` (e.g. the
    certified half-widths). Per axis and sign the bracket is then [largest recovering offset
    below the smallest failing one, smallest failing one]: an axis whose maximum recovers
    reports the maximum, one whose floor fails reports 0. The open brackets are bisected:
    each iteration flies the midpoint of every open bracket -- every axis, sign and trim
    together in one :class:`~plant_sim.model.BatchRK4` run -- and keeps the half whose ends
    differ. With ``floor_fraction > 0`` the midpoint is the geometric mean (bisection in log
    scale: the same relative resolution, at worst (1 / floor_fraction)^(2^-iterations),
    whatever the size of the region); with ``floor_fraction = 0`` it is the arithmetic mean,
    from [0, maximum]. The reported value is the recovering end of the final bracket, an offset
    actually flown and found to recover. Bisection assumes the recovering offsets along an
    axis form an interval from zero; where they do not, the value is a recovering offset whose
    bracket partner (:attr:`PointRegion.failing`) departs or does not settle. A seed is
    therefore inside the reported interval exactly when it was flown and recovered and no
    smaller offset failed. If the trim itself (zero offset) does not recover, every interval
    is [0, 0].

    Parameters
    ----------
    artifact : GainsArtifact
        The design.
    params : VehicleParams
        The vehicle.
    cases : sequence of TrimCase, optional
        The trims (default :func:`default_cases`: the partition centres and the paper's initial point).
    rule : RecoveryRule, optional
        Horizon and tolerances.
    iterations : int
        Bisection iterations after the first run (>= 0).
    max_offsets : mapping of str to float, optional
        Search bound per axis (default :data:`DEFAULT_MAX_OFFSETS`; missing axes take the default).
    floor_fraction : float
        Lower end of the log-scale search as a fraction of the maximum, in [0, 1); 0 for linear bisection.
    seeds : mapping of str to float, optional
        Offset magnitudes per axis also flown (both signs) in the first run, e.g. the certified box.
    progress : callable, optional
        Called with a line of text after every run.

    Returns
    -------
    RegionResult
    """
    t_start = time.perf_counter()
    rule = rule if rule is not None else RecoveryRule()
    if iterations < 0:
        raise ValueError(f"iterations must be >= 0, got {iterations}")
    if not 0.0 <= floor_fraction < 1.0:
        raise ValueError(f"floor_fraction must be in [0, 1), got {floor_fraction!r}")
    bounds = dict(DEFAULT_MAX_OFFSETS)
    seed_list: list[Mapping[str, float]] = (
        [] if seeds is None else [seeds] if isinstance(seeds, Mapping) else list(seeds))
    for name, given in (("max_offsets", max_offsets), *(("seeds", sd) for sd in seed_list)):
        unknown = set(given or {}) - set(AXES)
        if unknown:
            raise ValueError(f"{name}: unknown axes {sorted(unknown)}; expected some of {list(AXES)}")
    bounds.update({k: float(v) for k, v in (max_offsets or {}).items()})
    for key, value in bounds.items():
        if not (math.isfinite(value) and value > 0):
            raise ValueError(f"search maximum of {key} must be finite and positive, got {value!r}")
    seed_rows = [np.array([float(sd.get(k, 0.0)) for k in AXES]) for sd in seed_list]
    for sd, row in zip(seed_list, seed_rows, strict=True):
        if not (np.isfinite(row).all() and (row >= 0).all()):
            raise ValueError(f"seeds must be finite and >= 0, got {dict(sd)}")
    cases = list(cases) if cases is not None else default_cases(artifact, params)
    say = progress if progress is not None else (lambda _msg: None)
    n_cases, n_axes = len(cases), len(AXES)
    # one bracket per (trim, axis, sign): sign index 0 negative, 1 positive
    shape = (n_cases, n_axes, 2)
    sign = np.array([-1.0, 1.0])
    maxima = np.broadcast_to(np.array([bounds[k] for k in AXES])[None, :, None], shape).copy()
    levels = [maxima]
    if floor_fraction > 0:
        levels.append(maxima * floor_fraction)
    for row in seed_rows:
        if row.any():
            levels.append(np.broadcast_to(np.minimum(row, maxima[0, :, 0])[None, :, None], shape).copy())

    def offsets_of(mags: FloatArray, which: BoolArray) -> FloatArray:
        """Offsets (5, M) of the selected (axis, sign) entries of one trim, magnitudes ``mags`` (5, 2)."""
        ax, sg = np.nonzero(which)
        off = np.zeros((n_axes, ax.size))
        off[ax, np.arange(ax.size)] = sign[sg] * mags[ax, sg]
        return off

    # run 1: the zero offset, then every level (maximum, floor, seeds) where it is > 0
    offs = [np.concatenate([np.zeros((n_axes, 1))] + [offsets_of(lv[i], lv[i] > 0) for lv in levels], axis=1)
            for i in range(n_cases)]
    outs = fly(artifact, params, cases, offs, rule)
    runs = 1
    trim_ok = np.array([bool(out.recovered[0]) for out in outs])
    flown = np.stack(levels)                       # (n_levels, *shape)
    recovered = np.zeros(flown.shape, dtype=bool)  # meaningful where flown > 0
    for i, out in enumerate(outs):
        j = 1
        for li, lv in enumerate(levels):
            which = lv[i] > 0
            k = int(which.sum())
            recovered[li, i][which] = out.recovered[j:j + k]
            j += k
    failed = (flown > 0) & ~recovered
    bad = np.min(np.where(failed, flown, np.inf), axis=0)               # smallest failing magnitude
    good = np.max(np.where(recovered & (flown < bad), flown, 0.0), axis=0)  # largest recovering below it
    good[~trim_ok], bad[~trim_ok] = 0.0, 0.0
    open_ = np.isfinite(bad) & (good < bad) & ((good > 0) | (floor_fraction == 0))
    n_reach = int((~np.isfinite(bad)).sum())
    say(f"run 1/{iterations + 1}: {int(trim_ok.sum())}/{n_cases} trims recover, {n_reach} of "
        f"{bad.size} axis-signs recover at the search maximum, {int(open_.sum())} brackets to bisect")
    for it in range(iterations):
        if not open_.any():
            break
        hi = np.where(np.isfinite(bad), bad, maxima)
        mid = np.sqrt(good * hi) if floor_fraction > 0 else 0.5 * (good + hi)
        offs = [offsets_of(mid[i], open_[i]) for i in range(n_cases)]
        outs = fly(artifact, params, cases, offs, rule)
        runs += 1
        for i, out in enumerate(outs):
            ax, sg = np.nonzero(open_[i])
            rec = out.recovered
            good[i, ax[rec], sg[rec]] = mid[i, ax[rec], sg[rec]]
            bad[i, ax[~rec], sg[~rec]] = mid[i, ax[~rec], sg[~rec]]
        lo_hi = (bad / good)[open_] if floor_fraction > 0 else (bad - good)[open_]
        say(f"run {it + 2}/{iterations + 1}: {int(open_.sum())} brackets, widest "
            f"{'hi/lo' if floor_fraction > 0 else 'hi - lo'} = {float(np.max(lo_hi)):.4g}")
    points = []
    for i, case in enumerate(cases):
        axes = {k: (-float(good[i, a, 0]), float(good[i, a, 1])) for a, k in enumerate(AXES)}
        failing = {k: (None if not np.isfinite(bad[i, a, 0]) else -float(bad[i, a, 0]),
                       None if not np.isfinite(bad[i, a, 1]) else float(bad[i, a, 1])) for a, k in enumerate(AXES)}
        points.append(PointRegion(case, bool(trim_ok[i]), axes, failing))
    return RegionResult(points, rule, bounds, iterations, runs, time.perf_counter() - t_start)


# ---------------------------------------------------------------- certified box


def certified_inside_measured(result: RegionResult, region: CertifiedRegion | Mapping[str, float]) -> bool:
    """Whether the certified box lies inside the measured region along every axis, at every trim.

    True when, at every point and for every axis, the measured [neg, pos] contains
    [-half-width, +half-width] of the certified box (``region.box`` or a mapping of half-widths).
    Measure with ``measure_roa(..., seeds=box)`` so that the half-widths themselves are flown:
    the answer then does not depend on the resolution of the bisection.
    """
    box = region if isinstance(region, Mapping) else region.box
    return all(iv[0] <= -float(box[k]) and iv[1] >= float(box[k])
               for p in result.points for k, iv in p.axes.items() if k in box)


def box_boundary_samples(box: Mapping[str, float]) -> FloatArray:
    """Sampled points of the boundary of the 5-D box: its 32 vertices, then its 10 face centres.

    Returns offsets (5, 42) in axis units (:data:`AXES` order); axes of zero half-width give
    repeated points (flown anyway, harmless).
    """
    half = np.array([float(box[k]) for k in AXES])
    verts = np.array(list(itertools.product((-1.0, 1.0), repeat=len(AXES)))).T * half[:, None]
    faces = np.zeros((len(AXES), 2 * len(AXES)))
    for a in range(len(AXES)):
        faces[a, 2 * a], faces[a, 2 * a + 1] = -half[a], half[a]
    out: FloatArray = np.concatenate([verts, faces], axis=1)
    return out


@dataclass(frozen=True)
class BoundaryFlight:
    """The certified box's boundary flown about one trim.

    Attributes
    ----------
    case : TrimCase
        The trim.
    offsets : ndarray (5, M)
        The sampled boundary points (:func:`box_boundary_samples`).
    outcome : FlightOutcome
        What each flight did (``clipped``: an input reached a limit).
    """

    case: TrimCase
    offsets: FloatArray
    outcome: FlightOutcome

    @property
    def any_clipped(self) -> bool:
        """Some flight clipped an input."""
        return bool(self.outcome.clipped.any())


def fly_certified_boundary(
    artifact: GainsArtifact, params: VehicleParams, cases: Sequence[TrimCase] | None = None, *,
    box: Mapping[str, float] | None = None, rule: RecoveryRule | None = None,
) -> list[BoundaryFlight]:
    """Fly the vertices and face centres of the certified box at every trim; report clipping.

    Parameters
    ----------
    artifact : GainsArtifact
        The design.
    params : VehicleParams
        The vehicle.
    cases : sequence of TrimCase, optional
        The trims (default :func:`default_cases`).
    box : mapping of str to float, optional
        Half-widths per axis (default: the artifact's ``certified_region.box``).
    rule : RecoveryRule, optional
        Horizon and recovery rule.

    Raises
    ------
    ValueError
        No ``box`` given and the artifact has no certified region.
    """
    if box is None:
        region = getattr(artifact, "certified_region", None)
        if region is None:
            raise ValueError("the artifact has no certified region (an older artifact); give box=")
        box = region.box
    cases = list(cases) if cases is not None else default_cases(artifact, params)
    samples = box_boundary_samples(box)
    outs = fly(artifact, params, cases, [samples] * len(cases), rule)
    return [BoundaryFlight(c, samples, o) for c, o in zip(cases, outs, strict=True)]


# ---------------------------------------------------------------- 2-D map


@dataclass(frozen=True)
class RegionMap:
    """Recovers / does not settle / departs over a grid of (alpha, altitude) offsets at one trim.

    Attributes
    ----------
    case : TrimCase
        The trim.
    alpha_offsets_deg : ndarray (n_alpha,)
    altitude_offsets_ft : ndarray (n_altitude,)
    status : ndarray of int (n_altitude, n_alpha)
        :data:`STATUS_RECOVERS`, :data:`STATUS_NO_SETTLE` or :data:`STATUS_DEPARTS`.
    rule : RecoveryRule
    """

    case: TrimCase
    alpha_offsets_deg: FloatArray
    altitude_offsets_ft: FloatArray
    status: IntArray
    rule: RecoveryRule

    def counts(self) -> dict[str, int]:
        """Number of grid points per outcome."""
        return {name: int((self.status == s).sum()) for s, name in enumerate(STATUS_NAMES)}


def roa_map(
    artifact: GainsArtifact, params: VehicleParams, case: TrimCase, *, alpha_half_width_deg: float,
    altitude_half_width_ft: float, n_points: int = 21, rule: RecoveryRule | None = None,
) -> RegionMap:
    """The outcome over an ``n_points`` x ``n_points`` grid of (alpha, H) offsets, one batched run.

    The grid spans [-half-width, +half-width] on both axes (other axes at trim).
    """
    if n_points < 2:
        raise ValueError(f"the map needs at least 2 points per axis, got {n_points}")
    for name, v in (("alpha_half_width_deg", alpha_half_width_deg), ("altitude_half_width_ft", altitude_half_width_ft)):
        if not (math.isfinite(v) and v > 0):
            raise ValueError(f"{name} must be finite and positive, got {v!r}")
    rule = rule if rule is not None else RecoveryRule()
    da = np.linspace(-alpha_half_width_deg, alpha_half_width_deg, n_points)
    dh = np.linspace(-altitude_half_width_ft, altitude_half_width_ft, n_points)
    aa, hh = np.meshgrid(da, dh)  # (n_altitude, n_alpha)
    off = np.zeros((len(AXES), aa.size))
    off[AXES.index("alpha_deg")] = aa.ravel()
    off[AXES.index("altitude_ft")] = hh.ravel()
    (out,) = fly(artifact, params, [case], [off], rule)
    return RegionMap(case, da, dh, out.status.reshape(aa.shape), rule)


def plot_roa_map(
    rmap: RegionMap, path: str | Path, *, box: Mapping[str, float] | None = None,
    measured: PointRegion | None = None, title: str = "",
) -> Path:
    """Write the map as a PNG (matplotlib, Agg), with the certified box as a rectangle.

    Parameters
    ----------
    rmap : RegionMap
        The map.
    path : str or Path
        The PNG to write (parent directories are created).
    box : mapping of str to float, optional
        Certified half-widths; its alpha_deg x altitude_ft rectangle is drawn.
    measured : PointRegion, optional
        The measured axis intervals at the same trim, drawn as a cross.
    title : str
        Figure title (default: the trim).

    Returns
    -------
    Path
        The written file.
    """
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    from matplotlib.colors import BoundaryNorm, ListedColormap
    from matplotlib.patches import Patch, Rectangle

    out = Path(path)
    out.parent.mkdir(parents=True, exist_ok=True)
    colours = ["#4daf4a", "#ffbf00", "#e41a1c"]
    cmap = ListedColormap(colours)
    norm = BoundaryNorm([-0.5, 0.5, 1.5, 2.5], cmap.N)
    fig, ax = plt.subplots(figsize=(7.5, 6), layout="constrained")
    ax.pcolormesh(rmap.alpha_offsets_deg, rmap.altitude_offsets_ft, rmap.status, cmap=cmap, norm=norm,
                  shading="nearest")
    handles: list[Any] = [Patch(color=c, label=n) for c, n in zip(colours, STATUS_NAMES, strict=True)]
    if box is not None:
        wa, wh = float(box["alpha_deg"]), float(box["altitude_ft"])
        ax.add_patch(Rectangle((-wa, -wh), 2 * wa, 2 * wh, fill=False, edgecolor="black", linewidth=2.0))
        handles.append(Patch(facecolor="none", edgecolor="black", linewidth=2.0,
                             label=f"certified box (+-{wa:g} deg, +-{wh:g} ft)"))
    if measured is not None:
        a, h = measured.axes["alpha_deg"], measured.axes["altitude_ft"]
        (line,) = ax.plot([a[0], a[1]], [0.0, 0.0], color="navy", marker="|", markersize=14, linewidth=1.5,
                          label="measured along the axes (bisection)")
        ax.plot([0.0, 0.0], [h[0], h[1]], color="navy", marker="_", markersize=14, linewidth=1.5)
        handles.append(line)
    ax.set_xlabel("initial alpha offset from trim (deg)")
    ax.set_ylabel("initial altitude offset from trim (ft)")
    c = rmap.case
    ax.set_title(title or f"region of attraction at V = {c.velocity_ftps:g} ft/s, H = {c.altitude_ft:g} ft "
                          f"({rmap.rule.horizon_s:g} s)")
    fig.legend(handles=handles, loc="outside lower center", ncols=3, fontsize=8)
    fig.savefig(out, dpi=110)
    plt.close(fig)
    return out


def map_half_widths(
    measured: PointRegion, box: Mapping[str, float] | None, max_offsets: Mapping[str, float], factor: float = 1.5,
) -> tuple[float, float]:
    """Map extents (alpha_deg, altitude_ft): ``factor`` x the larger of the measured extent and the
    certified half-width on each axis, capped at the search maximum (the search maximum when both are 0)."""
    out = []
    for key in ("alpha_deg", "altitude_ft"):
        neg, pos = measured.axes[key]
        ext = max(-neg, pos, float(box[key]) if box is not None else 0.0)
        cap = float(max_offsets[key])
        out.append(min(factor * ext, cap) if ext > 0 else cap)
    return out[0], out[1]
