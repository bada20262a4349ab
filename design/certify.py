"""The certified region of any gains artifact, and the speed/size trade-off of one quadratic function.

:func:`certify_artifact` is ``hsv design certify``: the generalized sector condition
(:mod:`design.sector`) applied to an artifact's gains (for a scheduled design, its outer level: the
set the box is certified in) on the artifact's own vertex systems and trim table, envelope-wide
(one common P, and for PDT/MPDT also mode-wise P_i with the growth mu^(Q_max + 1): the better is
reported) and frozen at the four trims (the partition centres and the paper's initial point, each
with its own headroom).

:func:`tradeoff` is ``hsv design tradeoff``: one-function designs (a single level of
:func:`design.sector.design_level`, the largest certified box for a pole half-plane) swept over
the half-plane, their slowest linear pole against their box scale, and where a scheduled law lands
(its outer level's box scale, its innermost level's slowest pole).
"""

from __future__ import annotations

import time
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from design.problem import Progress, input_headroom
from design.schedule import RegionReport, SectorBudget, TrimPoint, certify_region, certify_trims
from design.sector import SaturatedLoop, design_level, loop_from_augmented
from design.sector_design import trim_headroom
from interfaces.arrays import FloatArray
from interfaces.artifact import GainsArtifact
from interfaces.partitions import PartitionSet, load_partitions
from interfaces.schedule import SCHEDULE_STATES, box_vertices
from plant_sim.params import VehicleParams


def artifact_loop(art: GainsArtifact, headroom_fraction: float = 1.0) -> SaturatedLoop:
    """The saturated loop of an artifact's own vertex systems (physical), headroom from its trim table."""
    cert = art.certificate
    t = cert.scaling
    a_phys = np.einsum("ij,mkjl,lp->mkip", t, cert.a, np.linalg.inv(t))
    head = np.array([input_headroom(art.trim_table, d, art.input_limits) for d in art.domains]) * headroom_fraction
    return loop_from_augmented(a_phys, t @ cert.b[0, 0], head)


def outer_gains(art: GainsArtifact) -> FloatArray:
    """The gains the box is certified for, on the schedule's states: a schedule's outer level, else ``gains``."""
    g = art.gains_physical if art.schedule is None else art.schedule.levels[0].gains
    out: FloatArray = g[:, :, :, list(SCHEDULE_STATES)]
    return out


def artifact_trims(art: GainsArtifact, vehicle: VehicleParams, budget: SectorBudget) -> list[TrimPoint]:
    """The four trims of the frozen certificate (a single-polytope design: the shipped partitions' centres)."""
    parts: PartitionSet = art.partitions if art.n_modes > 1 else load_partitions()
    return certify_trims(parts, art.domains, trim_headroom(vehicle, art.input_limits, budget.headroom_fraction))


def certify_artifact(art: GainsArtifact, vehicle: VehicleParams, budget: SectorBudget | None = None,
                     progress: Progress | None = None) -> RegionReport:
    """The certified region of an artifact's gains (module docstring)."""
    b = budget if budget is not None else SectorBudget()
    modewise = (tuple(art.alpha), max(art.mu), art.q_max) if art.method in ("pdt", "mpdt") else None
    return certify_region(artifact_loop(art, b.headroom_fraction), outer_gains(art), b,
                          artifact_trims(art, vehicle, b), modewise=modewise, progress=progress)


DEFAULT_TRADEOFF_POLES: tuple[float, ...] = (-0.01, -0.015, -0.02, -0.03, -0.04, -0.05, -0.06, -0.08, -0.1, -0.13,
                                              -0.16, -0.2)
"""Pole half-planes of the one-function designs of ``hsv design tradeoff`` (rad/s)."""


@dataclass(frozen=True)
class TradeoffPoint:
    """One one-function design: its half-plane, its slowest linear pole and its certified box scale."""

    pole_max_real: float
    slowest_pole_real: float
    box_scale: float
    max_gain: float


def slowest_pole(loop: SaturatedLoop, gains: FloatArray) -> float:
    """The largest real part of the linear closed loop's poles over every vertex (rad/s)."""
    return float(max(np.linalg.eigvals(a).real.max() for a in loop.closed(gains).reshape(-1, *loop.a.shape[2:])))


def tradeoff(loop: SaturatedLoop, budget: SectorBudget, poles: Sequence[float],
             progress: Progress | None = None) -> list[TradeoffPoint]:
    """The largest certified box of one quadratic function per pole half-plane (module docstring)."""
    say: Progress = progress if progress is not None else (lambda _m: None)
    pts = box_vertices(budget.half_widths())
    out = []
    for pole in poles:
        t0 = time.perf_counter()
        lv = design_level(loop, budget.scale(), pole_max_real=pole, disk_radius=budget.disk_radius_rad_per_s,
                          points=pts)
        out.append(TradeoffPoint(float(pole), slowest_pole(loop, lv.gains), lv.fraction, float(np.abs(lv.gains).max())))
        say(f"  Re < {pole:g}: slowest pole {out[-1].slowest_pole_real:.4f} rad/s, box scale {lv.fraction:.3f} "
            f"({time.perf_counter() - t0:.1f} s)")
    return out


def plot_tradeoff(points: Sequence[TradeoffPoint], scheduled: dict[str, Any] | None, out_dir: Path) -> Path:
    """``tradeoff.png``: the box scale against the slowest pole, the scheduled law marked."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(6.4, 4.4))
    speed = [-p.slowest_pole_real for p in points]
    ax.plot(speed, [p.box_scale for p in points], "o-", label="one quadratic function (one level)")
    if scheduled is not None:
        ax.plot([-scheduled["slowest_pole_real"]], [scheduled["box_scale"]], "r*", markersize=14,
                label=f"scheduled law ({scheduled['levels']} levels)")
    ax.axhline(0.7, color="0.5", ls=":", lw=1, label="required envelope-wide (0.7)")
    ax.set_xscale("log")
    ax.set_yscale("log")
    ax.set_xlabel("speed: -(slowest linear pole real part), rad/s")
    ax.set_ylabel("certified box scale (x the required box)")
    ax.grid(True, which="both", alpha=0.3)
    ax.legend(fontsize=8)
    ax.set_title("speed against certified size (generalized sector condition)", fontsize=10)
    fig.tight_layout()
    out_dir.mkdir(parents=True, exist_ok=True)
    path = out_dir / "tradeoff.png"
    fig.savefig(path, dpi=120)
    plt.close(fig)
    return path
