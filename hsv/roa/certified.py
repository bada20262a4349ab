"""The certified set of a design as the region-of-attraction measurement uses it.

The box a design is certified over (:func:`certified_box`: a sector region's required box times its
box scale, or a saturation-free region's box), the trims at the envelope's corners where its
boundary is flown too (:func:`envelope_corner_cases`), and the certified set's alpha x H section
drawn on the map (:func:`certified_section`).
"""

from __future__ import annotations

import math
from typing import TYPE_CHECKING, Any

import numpy as np

from hsv.roa.flight import TrimCase
from interfaces.arrays import FloatArray

if TYPE_CHECKING:
    from interfaces.artifact import GainsArtifact
    from plant_sim.params import VehicleParams


def certified_box(region: Any) -> dict[str, float] | None:
    """The half-widths of an artifact's certified box: a sector region's required box x its box scale,
    a saturation-free region's box (None for none)."""
    if region is None:
        return None
    scale = float(getattr(region, "box_scale", 1.0))
    return {k: float(v) * scale for k, v in region.box.items()}


def envelope_corner_cases(artifact: GainsArtifact, params: VehicleParams) -> list[TrimCase]:
    """The trims at the four corners of the flight envelope (V and H at their limits)."""
    from hsv.roa.flight import trim_case

    e = artifact.partitions.envelope
    return [trim_case(params, v, h, f"envelope corner ({v:g} ft/s, {h:g} ft)")
            for v in (e.velocity_min_ftps, e.velocity_max_ftps) for h in (e.altitude_min_ft, e.altitude_max_ft)]


def certified_section(region: Any) -> FloatArray | None:
    """The alpha x H section of a sector-certified set: S (2, 2) with [alpha_deg, H_ft] S [.]' <= 1.

    The set {x' P x <= 1} with every other state at zero; None for an artifact without a sector
    region or with mode-wise P_i (the certified set is then an intersection, not one ellipse).
    """
    sector = getattr(region, "sector", None)
    if sector is None or sector.p.shape[0] != 1:
        return None
    from interfaces.schedule import SCHEDULE_STATES
    from interfaces.state import IDX_ALPHA, IDX_H

    r = list(SCHEDULE_STATES)
    idx = [r.index(IDX_ALPHA), r.index(IDX_H)]
    unit = np.array([math.pi / 180.0, 1.0])
    out: FloatArray = sector.p[0][np.ix_(idx, idx)] * np.outer(unit, unit)
    return out
