"""The measured region of attraction: bisection per axis, the certified box's boundary, the alpha x H map.

Built on the batched flights of :mod:`hsv.roa.flight` (its module docstring states the rule).
"""

from __future__ import annotations

import itertools
import math
import time
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np

if TYPE_CHECKING:
    from interfaces.artifact import CertifiedRegion, GainsArtifact
    from plant_sim.params import VehicleParams

from hsv.roa.certified import certified_box
from hsv.roa.flight import (
    AXES,
    DEFAULT_MAX_OFFSETS,
    STATUS_NAMES,
    FlightOutcome,
    Progress,
    RecoveryRule,
    TrimCase,
    default_cases,
    fly,
)
from interfaces.arrays import BoolArray, FloatArray, IntArray
from interfaces.config_checks import check_positive


@dataclass(frozen=True)
class AtTrim:
    """A result about one trim: the region along the axes, the boundary's flights or the map.

    Attributes
    ----------
    case : TrimCase
        The trim the flights start from, offset, and are judged against.
    """

    case: TrimCase


@dataclass(frozen=True)
class PointRegion(AtTrim):
    """The measured region along the axes at one trim.

    Attributes
    ----------
    trim_recovers : bool
        The flight from the trim itself (zero offset) recovers; if not, every interval is [0, 0].
    axes : dict of str to (float, float)
        Per axis, [neg, pos]: the largest recovering offsets found (neg <= 0 <= pos, axis units).
    failing : dict of str to (float or None, float or None)
        Per axis and sign, the smallest offset found not to recover (signed), None when the
        search maximum recovers (the interval reaches the search bound).
    """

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
    together in one :class:`~plant_sim.compiled.BatchRK4` run -- and keeps the half whose ends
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
        check_positive(f"search maximum of {key}", value)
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
class BoundaryFlight(AtTrim):
    """The certified box's boundary flown about one trim.

    Attributes
    ----------
    offsets : ndarray (5, M)
        The sampled boundary points (:func:`box_boundary_samples`).
    outcome : FlightOutcome
        What each flight did (``clipped``: an input reached a limit).
    """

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
    artifact, params, cases, rule
        As in :func:`measure_roa`.
    box : mapping of str to float, optional
        Half-widths per axis (default: the artifact's certified box, :func:`certified_box`).

    Raises
    ------
    ValueError
        No ``box`` given and the artifact has no certified region.
    """
    if box is None:
        box = certified_box(getattr(artifact, "certified_region", None))
        if box is None:
            raise ValueError("the artifact has no certified region (an older artifact); give box=")
    cases = list(cases) if cases is not None else default_cases(artifact, params)
    samples = box_boundary_samples(box)
    outs = fly(artifact, params, cases, [samples] * len(cases), rule)
    return [BoundaryFlight(c, samples, o) for c, o in zip(cases, outs, strict=True)]


# ---------------------------------------------------------------- 2-D map


@dataclass(frozen=True)
class RegionMap(AtTrim):
    """Recovers / does not settle / departs over a grid of (alpha, altitude) offsets at one trim.

    Attributes
    ----------
    alpha_offsets_deg : ndarray (n_alpha,)
    altitude_offsets_ft : ndarray (n_altitude,)
    status : ndarray of int (n_altitude, n_alpha)
        :data:`STATUS_RECOVERS`, :data:`STATUS_NO_SETTLE` or :data:`STATUS_DEPARTS`.
    rule : RecoveryRule
    """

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
    check_positive("alpha_half_width_deg", alpha_half_width_deg)
    check_positive("altitude_half_width_ft", altitude_half_width_ft)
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
    measured: PointRegion | None = None, title: str = "", section: FloatArray | None = None,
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
    section : ndarray (2, 2), optional
        The certified set's alpha x H section {[a, h] S [a, h]' <= 1} (a in deg, h in ft), drawn
        as an ellipse (:func:`certified_section`).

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
    if section is not None:
        t = np.linspace(0.0, 2.0 * math.pi, 361)
        vals, vecs = np.linalg.eigh(section)
        pts = vecs @ (np.vstack([np.cos(t), np.sin(t)]) / np.sqrt(vals)[:, None])
        (ell,) = ax.plot(pts[0], pts[1], color="black", linestyle="--", linewidth=1.5,
                         label="certified set (sector condition), alpha x H section")
        handles.append(ell)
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
    section: FloatArray | None = None,
) -> tuple[float, float]:
    """Map extents (alpha_deg, altitude_ft): ``factor`` x the larger of the measured extent and the
    certified half-width on each axis, capped at the search maximum (the search maximum when both are 0),
    and at least 1.1 x the certified set's section (``section``: S of [alpha_deg, H_ft] S [.]' <= 1), so
    that the map shows what the certified set covers."""
    out = []
    reach = None if section is None else np.sqrt(np.diag(np.linalg.inv(section)))
    for q, key in enumerate(("alpha_deg", "altitude_ft")):
        neg, pos = measured.axes[key]
        ext = max(-neg, pos, float(box[key]) if box is not None else 0.0)
        cap = float(max_offsets[key])
        width = min(factor * ext, cap) if ext > 0 else cap
        out.append(width if reach is None else max(width, 1.1 * float(reach[q])))
    return out[0], out[1]
