"""The sector budget, the level-scheduled gains and the certified region of any gains (docs/synthesis.md §8).

One quadratic function trades the slowest pole against the certified size (``hsv design tradeoff``:
the product of the two stays near 0.02). The default designs therefore fly a **schedule** of levels
(:mod:`interfaces.schedule`; after Wredenhagen and Belanger, Automatica 30 (1994), with the
generalized sector condition of :mod:`design.sector` in place of the saturation-free ellipsoids):

1. the **outer** level: the largest certified box s x (the required offsets: alpha and theta
   +-1 deg, q +-2 deg/s, H +-200 ft, V +-50 ft/s) with its linear poles in Re < -0.02;
2. the **axes** level: the largest s with each required offset *alone* (the ten face centres of
   the box) inside its set, poles in Re < -0.04;
3. a **ladder** of faster levels, each the largest fraction c of the axes level's set that it
   certifies (c^2 E_axes inside E_l), poles in Re < -0.046 ... -0.2 (independent of one another:
   :func:`design.synthesis_pool.synthesize_methods` designs them in parallel),

all with their poles in the disk |s| < 25 rad/s (the controller runs at 100 Hz behind a 12 rad/s
filter). The law moves inward as soon as the state is in a faster level's set, so an offset in the
box is flown by the outer gains until the state enters the ladder, then ever faster ones.

:func:`certify_region` is the analysis of ``hsv design certify`` for any gains: the box scale
envelope-wide (one common P, or mode-wise P_i with the (M)PDT growth; the better is used) and
frozen at each trim.
"""

from __future__ import annotations

import itertools
import math
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np

from design.problem import Progress
from design.sector import Analysis, Level, SaturatedLoop, SectorError, analyse, design_level, sector_scale
from interfaces.arrays import FloatArray
from interfaces.config_checks import CheckedFields, fraction, one_of, positive
from interfaces.partitions import PartitionSet
from interfaces.schedule import (
    DEFAULT_ENTRY_VALUE,
    REGION_BOX_KEYS,
    SectorSet,
    axis_points,
    box_half_widths,
    box_scale_of,
    box_vertices,
)
from interfaces.weights import polytope_weights

REQUIRED_BOX: dict[str, float] = {
    "alpha_deg": 1.0, "theta_deg": 1.0, "q_degps": 2.0, "altitude_ft": 200.0, "velocity_ftps": 50.0}
"""The offsets every default design must recover from and the certificate is measured against."""

PAPER_INITIAL_POINT: tuple[float, float] = (8400.0, 85500.0)
"""(V ft/s, H ft) where the paper's scenario starts (Section 4): one of the four trims of the certificate."""


HINF_LEVELS: tuple[str, ...] = ("inner", "ends", "all")
"""Choices of :attr:`SectorBudget.hinf_levels`."""


@dataclass(frozen=True)
class SectorBudget(CheckedFields, label="sector budget"):
    """The required box, the headroom the certificate may use and the levels of the schedule.

    Attributes
    ----------
    alpha_deg, theta_deg, q_degps, altitude_ft, velocity_ftps : float
        Half-widths of the required box (the box scale is measured against it).
    headroom_fraction : float
        Share of the distance from each trim input to its nearer limit (worst trim of the mode)
        the sector condition may saturate at (1: the actual limits).
    outer_pole_max_real, axes_pole_max_real : float
        Pole half-planes of the outer and the axes levels (rad/s, negative).
    ladder_pole_max_real : tuple of float
        The ladder's half-planes, each left of the one before (each level holds the largest fraction
        of the axes level's set it can).
    disk_radius_rad_per_s : float
        Every level's poles in |s| < this.
    entry_value : float
        The law moves inward to level j once x' P_j x <= this.
    hinf_levels : {"inner", "ends", "all"}
        Which levels get the H-infinity certificate of eq. (15)/(17): the innermost (what flies near
        the trim, after any offset and while tracking), also the outer one (what flies from the box's
        corners), or every level (about 1.3 s more per level and method).
    """

    alpha_deg: float = positive(1.0)
    theta_deg: float = positive(1.0)
    q_degps: float = positive(2.0)
    altitude_ft: float = positive(200.0)
    velocity_ftps: float = positive(50.0)
    headroom_fraction: float = fraction(1.0)
    outer_pole_max_real: float = -0.02
    axes_pole_max_real: float = -0.04
    ladder_pole_max_real: tuple[float, ...] = (-0.046, -0.052, -0.06, -0.07, -0.08, -0.094, -0.11, -0.13, -0.16,
                                               -0.2)
    disk_radius_rad_per_s: float = 25.0
    entry_value: float = fraction(DEFAULT_ENTRY_VALUE)
    hinf_levels: str = one_of(HINF_LEVELS, "inner")

    def __post_init__(self) -> None:
        super().__post_init__()
        poles = (self.outer_pole_max_real, self.axes_pole_max_real, *self.ladder_pole_max_real)
        if not all(math.isfinite(p) and p < 0 for p in poles):
            raise ValueError(f"pole half-planes must be negative, got {poles}")
        if any(b >= a for a, b in itertools.pairwise((self.axes_pole_max_real, *self.ladder_pole_max_real))):
            raise ValueError("each ladder level's half-plane must lie left of the one before (more negative)")
        if not (math.isfinite(self.disk_radius_rad_per_s) and self.disk_radius_rad_per_s > -min(poles)):
            raise ValueError(f"disk radius {self.disk_radius_rad_per_s!r} must exceed every half-plane's distance")

    def box(self) -> dict[str, float]:
        """The required box by :data:`REGION_BOX_KEYS`."""
        return {k: float(getattr(self, k)) for k in REGION_BOX_KEYS}

    def half_widths(self) -> FloatArray:
        """Half-widths on H, V, alpha, theta, q (physical: ft, ft/s, rad, rad, rad/s)."""
        return box_half_widths(self.box())

    def scale(self) -> FloatArray:
        """The solver scaling of :func:`design.sector.sector_scale`."""
        return sector_scale(self.half_widths())


LevelTask = tuple[str, float]
"""One level of the schedule to design: ("outer" | "axes" | "ladder", its pole half-plane)."""


def level_tasks(budget: SectorBudget) -> list[LevelTask]:
    """The schedule's levels outer to inner: the outer, the axes and the ladder levels."""
    return [("outer", budget.outer_pole_max_real), ("axes", budget.axes_pole_max_real),
            *(("ladder", p) for p in budget.ladder_pole_max_real)]


def design_one_level(loop: SaturatedLoop, budget: SectorBudget, task: LevelTask,
                     axes: SectorSet | None = None) -> Level:
    """One level (module docstring); a ladder level needs the axes level's set (it holds the largest
    fraction c of it: c^2 E_axes inside E_l). The ladder levels are independent of one another."""
    kind, pole = task
    hw = budget.half_widths()
    r = budget.disk_radius_rad_per_s
    if kind == "outer":
        return design_level(loop, budget.scale(), pole_max_real=pole, disk_radius=r, points=box_vertices(hw))
    if kind == "axes":
        return design_level(loop, budget.scale(), pole_max_real=pole, disk_radius=r, points=axis_points(hw))
    if axes is None:
        raise ValueError("a ladder level needs the axes level's set")
    return design_level(loop, budget.scale(), pole_max_real=pole, disk_radius=r, nested=axes)


def describe_level(task: LevelTask, level: Level) -> str:
    """One progress line for a designed level."""
    kind, pole = task
    what = {"outer": "box scale", "axes": "each offset alone x", "ladder": "of the axes level's set:"}[kind]
    return f"  {kind} level (Re < {pole:g}): {what} {level.fraction:.3f}"


def design_schedule(loop: SaturatedLoop, budget: SectorBudget, progress: Progress | None = None) -> list[Level]:
    """The levels of the schedule, outer to inner (module docstring); raises SectorError if one fails."""
    say: Progress = progress if progress is not None else (lambda _m: None)
    t0 = time.perf_counter()
    levels: list[Level] = []
    for task in level_tasks(budget):
        levels.append(design_one_level(loop, budget, task, levels[1].certificate if len(levels) > 1 else None))
        say(describe_level(task, levels[-1]))
    say(f"  {len(levels)} levels in {time.perf_counter() - t0:.1f} s")
    return levels


@dataclass(frozen=True)
class TrimPoint:
    """A trim of the frozen certificate: where, which mode, its weights and its own headroom."""

    label: str
    velocity_ftps: float
    altitude_ft: float
    mode: int
    weights: FloatArray
    headroom: FloatArray


def certify_trims(partitions: PartitionSet, domains: Sequence[Any], headroom_at: Callable[[float, float], FloatArray],
                  ) -> list[TrimPoint]:
    """The four trims: the centre of each partition's core and the paper's initial point.

    ``domains`` are the design's polytope boxes (one for a single LPV polytope); the mode of a trim
    is the first whose box holds it. ``headroom_at(V, H)`` gives the headroom of the trim there.
    """
    pts = [(f"centre of {p.name}", 0.5 * (p.core.velocity_lo_ftps + p.core.velocity_hi_ftps),
            0.5 * (p.core.altitude_lo_ft + p.core.altitude_hi_ft)) for p in partitions.partitions]
    pts.append(("paper initial point", *PAPER_INITIAL_POINT))
    out = []
    for label, v, h in pts:
        mode = next((i for i, d in enumerate(domains)
                     if d.velocity_lo_ftps <= v <= d.velocity_hi_ftps and d.altitude_lo_ft <= h <= d.altitude_hi_ft), 0)
        lam = np.asarray(polytope_weights(domains[mode], v, h), dtype=float)
        out.append(TrimPoint(label, v, h, mode, lam, np.asarray(headroom_at(v, h), dtype=float)))
    return out


def frozen_loop(loop: SaturatedLoop, trim: TrimPoint) -> tuple[SaturatedLoop, FloatArray]:
    """The loop frozen at a trim (one mode, one vertex: the weighted system) and the weights to apply to gains."""
    lam = trim.weights
    a = np.tensordot(lam, loop.a[trim.mode], axes=1)[None, None]
    bp = np.tensordot(lam, loop.bp[trim.mode], axes=1)[None, None]
    return SaturatedLoop(a, loop.b, bp, loop.cs, trim.headroom[None, :]), lam


@dataclass(frozen=True)
class RegionReport:
    """``certified_region`` of ``hsv design certify`` / ``synthesize`` (one analysed gain set)."""

    certificate: SectorSet
    structure: str
    box_scale: float
    box_scale_common: float
    box_scale_modewise: float | None
    axes: dict[str, float]
    per_trim: list[dict[str, Any]]
    required: dict[str, float]
    seconds: float

    def to_json(self) -> dict[str, Any]:
        """The JSON keys of the issue's contract (and the structure of P that certified the box)."""
        return {"certificate": "sector", "box_scale": self.box_scale, "axes": self.axes, "per_trim": self.per_trim,
                "required": self.required, "lyapunov_structure": self.structure,
                "box_scale_common_p": self.box_scale_common, "box_scale_modewise_p": self.box_scale_modewise,
                "seconds": self.seconds}


def axis_reach(cert: SectorSet, budget: SectorBudget) -> dict[str, float]:
    """The largest offset along each axis alone inside the certified set (axis units)."""
    hw = budget.half_widths()
    pts = axis_points(hw)
    return {key: float(getattr(budget, key)) * box_scale_of(cert, pts[q:q + 1])
            for q, key in enumerate(REGION_BOX_KEYS)}


def trim_box_scale(loop: SaturatedLoop, gains: FloatArray, budget: SectorBudget, trim: TrimPoint) -> dict[str, Any]:
    """The box scale frozen at one trim (the weighted system there, its own headroom): a ``per_trim`` entry."""
    fl, lam = frozen_loop(loop, trim)
    k = np.tensordot(lam, gains[trim.mode], axes=1)[None, None]
    an = analyse(fl, k, box_vertices(budget.half_widths()), budget.scale())
    return {"label": trim.label, "velocity_ftps": trim.velocity_ftps, "altitude_ft": trim.altitude_ft,
            "box_scale": an.box_scale}


def certify_region(loop: SaturatedLoop, gains: FloatArray, budget: SectorBudget, trims: Sequence[TrimPoint], *,
                   modewise: tuple[tuple[float, ...], float, int] | None = None,
                   progress: Progress | None = None) -> RegionReport:
    """The certified region of gains (n_modes, n_vertices, m, n on the schedule's states).

    Envelope-wide: one common P over every vertex of every mode (any switching) and, with
    ``modewise`` = (alpha, mu, Q_max) of a (M)PDT design, mode-wise P_i with the growth
    mu^(Q_max + 1); the larger box scale is reported. Frozen at each trim (:func:`trim_box_scale`):
    the weighted system there, its own headroom, reference held.
    """
    say: Progress = progress if progress is not None else (lambda _m: None)
    t0 = time.perf_counter()
    verts = box_vertices(budget.half_widths())
    common = analyse(loop, gains, verts, budget.scale())
    say(f"  envelope-wide, one P: box scale {common.box_scale:.3f}")
    best = common
    mw_scale: float | None = None
    if modewise is not None and loop.n_modes > 1:
        try:
            mw = analyse(loop, gains, verts, budget.scale(), modewise=modewise)
            mw_scale = mw.box_scale
            say(f"  envelope-wide, mode-wise P with growth {mw.certificate.growth:.3g}: box scale {mw_scale:.3f}")
            if mw.box_scale > best.box_scale:
                best = mw
        except SectorError as exc:
            say(f"  mode-wise P: no certificate ({exc})")
    per_trim = []
    for tp in trims:
        per_trim.append(trim_box_scale(loop, gains, budget, tp))
        say(f"  frozen at {tp.label} ({tp.velocity_ftps:g} ft/s, {tp.altitude_ft:g} ft): box scale "
            f"{per_trim[-1]['box_scale']:.3f}")
    return region_report(best, common.box_scale, mw_scale, per_trim, budget, time.perf_counter() - t0)


def region_report(best: Analysis, common_scale: float, modewise_scale: float | None,
                  per_trim: list[dict[str, Any]], budget: SectorBudget, seconds: float) -> RegionReport:
    """The :class:`RegionReport` of an envelope-wide analysis and the frozen ones."""
    return RegionReport(best.certificate, best.structure, best.box_scale, common_scale, modewise_scale,
                        axis_reach(best.certificate, budget), per_trim, budget.box(), seconds)


@dataclass(frozen=True)
class SectorSchedule:
    """A designed schedule and the certified region of its outer gains (shared by the switched methods)."""

    levels: list[Level]
    region: RegionReport


def design_sector_schedule(loop: SaturatedLoop, budget: SectorBudget, trims: Sequence[TrimPoint],
                           progress: Progress | None = None) -> SectorSchedule:
    """:func:`design_schedule`, then :func:`certify_region` of the outer level (common P)."""
    levels = design_schedule(loop, budget, progress)
    return SectorSchedule(levels, certify_region(loop, levels[0].gains, budget, trims, progress=progress))
