"""The saturation budget of the region formulation and the budget files of ``hsv design synthesize --budget``.

:class:`RegionBudget` (the saturation-free box, its headroom and LQR-like weights; docs/synthesis.md
section 9) and the reader of ``design/data/budget_example.toml``; the sector formulation's
budget is :class:`design.schedule.SectorBudget`, read from the same file's ``[sector]`` table.
"""

from __future__ import annotations

import itertools
import math
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from design.lmi_problem import PoleRegion
from design.schedule import HINF_LEVELS, SectorBudget
from interfaces.arrays import FloatArray
from interfaces.config_checks import CheckedFields, check_choice, fraction, nonnegative, one_of
from interfaces.input_files import read_toml
from interfaces.schedule import REGION_BOX_AXES

BOX_AXES: tuple[tuple[str, int, float], ...] = tuple((k, idx, unit) for k, (idx, unit) in REGION_BOX_AXES.items())
"""The axes of the certified deviation box (interfaces.artifact.REGION_BOX_AXES): key, closed-loop
state index, factor to the state's unit."""

COST_POINTS: tuple[str, ...] = ("vertices", "axes")
"""The point sets of the guaranteed-cost objective (:attr:`RegionBudget.cost_points`, ``[cost_box] points``)."""


@dataclass(frozen=True)
class RegionBudget(CheckedFields, label="region budget"):
    """The saturation budget: one for all four designs (the same set, bounds and effort weights).

    The closed loop must keep every input inside its headroom from any initial deviation in
    the box (the other closed-loop states at zero: integrators and filter start empty, the
    flexible modes at their trim), with a margin for the nonlinear plant (``headroom_fraction``).

    Besides the certified box, the budget sets the performance output and the cost box that
    step 2 of the design minimises the guaranteed cost over (Petersen's guaranteed-cost
    control: with d = 0 the z rows of eq. (15)/(17) make V(x0) a bound on the energy of z).
    The defaults are LQR-like weights (z = [0.01 H, 0.1 V, 10 v_phi, 100 v_de]) and the
    one-offset-at-a-time acceptance set of the saturation issue as the cost box; the
    docs/synthesis.md section on the certified region gives the measurements behind them.

    Attributes
    ----------
    alpha_deg, theta_deg, q_degps, altitude_ft, velocity_ftps : float
        Half-widths of the certified deviation box (physical units).
    headroom_fraction : float
        Share of the distance to each input limit, at the worst trim of the mode, that the
        linear certificate may use (the rest covers the nonlinear plant and the LPV fit).
    elevator_share : float
        A further share of that headroom for the elevator.
    effort_phi, effort_delta_e_per_rad : float
        Weights of the controller output v (the actuator filter's input) in the performance
        output z = [w_H H, w_V V, r_phi v_phi, r_de v_de].
    weight_altitude_per_ft, weight_velocity_per_ftps : float
        w_H and w_V of z (the paper's z is [H, V]: both 1).
    elevator_gain_weight : float
        R = diag(1, this) in a kappa step 2: R K X K^T R <= kappa I.
    cost_points : {"vertices", "axes"}
        The cost box's vertices (one of each +- pair) or its face centres.
    cost_alpha_deg, cost_theta_deg, cost_q_degps, cost_altitude_ft, cost_velocity_ftps : float
        Half-widths of the cost box (all 0: the certified box).
    """

    alpha_deg: float = nonnegative(0.01)
    theta_deg: float = nonnegative(0.01)
    q_degps: float = nonnegative(0.03)
    altitude_ft: float = nonnegative(1.5)
    velocity_ftps: float = nonnegative(0.6)
    headroom_fraction: float = fraction(0.8)
    elevator_share: float = fraction(1.0)
    effort_phi: float = nonnegative(10.0)
    effort_delta_e_per_rad: float = nonnegative(100.0)
    weight_altitude_per_ft: float = nonnegative(0.01)
    weight_velocity_per_ftps: float = nonnegative(0.1)
    elevator_gain_weight: float = nonnegative(1.0)
    cost_points: str = one_of(COST_POINTS, "vertices")
    cost_alpha_deg: float = nonnegative(1.0)
    cost_theta_deg: float = nonnegative(1.0)
    cost_q_degps: float = nonnegative(2.0)
    cost_altitude_ft: float = nonnegative(200.0)
    cost_velocity_ftps: float = nonnegative(50.0)

    def box(self) -> dict[str, float]:
        """The box half-widths by axis name (as in ``certified_region``)."""
        return {key: float(getattr(self, key)) for key, _, _ in BOX_AXES}

    def cost_box(self) -> dict[str, float]:
        """The box of the guaranteed-cost objective: the ``cost_*`` half-widths, or the certified box."""
        cost = {key: float(getattr(self, f"cost_{key}")) for key, _, _ in BOX_AXES}
        return cost if any(v > 0 for v in cost.values()) else self.box()

    def cost_point_set(self, n_states: int) -> FloatArray:
        """The points of the guaranteed-cost objective (``cost_points``: box vertices or face centres)."""
        box = self.cost_box()
        return axis_points(box, n_states) if self.cost_points == "axes" else box_vertices(box, n_states)

    def box_vertices(self, n_states: int) -> FloatArray:
        """One vertex of each +- pair of the certified box, physical closed-loop coordinates (n_box, n_states)."""
        return box_vertices(self.box(), n_states)


def axis_points(box: dict[str, float], n_states: int) -> FloatArray:
    """A box's face centres (one axis at a time, both signs), physical closed-loop coordinates."""
    out = []
    for key, idx, unit in BOX_AXES:
        for sgn in (1.0, -1.0):
            if box[key] > 0:
                v = np.zeros(n_states)
                v[idx] = sgn * box[key] * unit
                out.append(v)
    return np.array(out) if out else np.zeros((0, n_states))


def box_vertices(box: dict[str, float], n_states: int) -> FloatArray:
    """One vertex of each +- pair of a box (half-widths by :data:`BOX_AXES` key), physical coordinates."""
    half = [(idx, box[key] * unit) for key, idx, unit in BOX_AXES if box[key] > 0]
    if not half:
        return np.zeros((0, n_states))
    out = []
    for signs in itertools.product((1.0, -1.0), repeat=len(half) - 1):
        v = np.zeros(n_states)
        for (idx, h), sgn in zip(half, (1.0, *signs), strict=True):
            v[idx] = sgn * h
        out.append(v)
    return np.array(out)



class BudgetFileError(ValueError):
    """A budget file that cannot be read or holds a bad value (the message names the file and key)."""


_SECTOR_KEYS: tuple[str, ...] = (
    "alpha_deg", "theta_deg", "q_degps", "altitude_ft", "velocity_ftps", "headroom_fraction", "outer_pole_max_real",
    "axes_pole_max_real", "ladder_pole_max_real", "disk_radius_rad_per_s", "entry_value", "hinf_levels",
)
"""Keys of the ``[sector]`` table (:class:`design.schedule.SectorBudget`)."""

_BUDGET_TABLES: dict[str, tuple[str, ...]] = {
    "sector": _SECTOR_KEYS,
    "box": tuple(key for key, _, _ in BOX_AXES),
    "cost_box": (*(key for key, _, _ in BOX_AXES), "points"),
    "inputs": ("headroom_fraction", "elevator_share"),
    "performance": ("weight_altitude_per_ft", "weight_velocity_per_ftps", "effort_phi", "effort_delta_e_per_rad",
                    "elevator_gain_weight"),
    "pole_region": ("max_real_part",),
}


def load_budget(path: str | Path) -> tuple[RegionBudget, PoleRegion | None]:
    """Read a budget file (TOML; ``design/data/budget_example.toml`` shows every key).

    Returns the :class:`RegionBudget` and the pole region it asks for (None: the default).

    Raises
    ------
    BudgetFileError
        Missing or malformed file, an unknown table or key, a non-numeric or out-of-range value.
    """
    p, raw = _read(path)
    values: dict[str, Any] = {}
    pole: PoleRegion | None = None
    for table, body in raw.items():
        if table == "sector":
            continue
        for key, val in body.items():
            if table == "cost_box" and key == "points":
                check_choice(f"{p}: [cost_box] points", val, COST_POINTS, BudgetFileError)
                values["cost_points"] = val
                continue
            if not _number(val):
                raise BudgetFileError(f"{p}: [{table}] {key} must be a finite number, got {val!r}")
            if table == "pole_region":
                if not val < 0:
                    raise BudgetFileError(f"{p}: [pole_region] max_real_part must be negative, got {val!r}")
                pole = PoleRegion(max_real_part=float(val))
            else:
                values[f"cost_{key}" if table == "cost_box" else key] = float(val)
    try:
        return RegionBudget(**values), pole
    except ValueError as exc:
        raise BudgetFileError(f"{p}: {exc}") from exc


def _read(path: str | Path) -> tuple[Path, dict[str, dict[str, Any]]]:
    """The budget file's tables (unknown tables and keys refused)."""
    p = Path(path)
    raw = read_toml(p, "budget", BudgetFileError)
    for table, body in raw.items():
        if table not in _BUDGET_TABLES or not isinstance(body, dict):
            raise BudgetFileError(f"{p}: unknown table [{table}] (expected {sorted(_BUDGET_TABLES)})")
        for key in body:
            if key not in _BUDGET_TABLES[table]:
                raise BudgetFileError(f"{p}: [{table}] has no key {key!r} (expected {list(_BUDGET_TABLES[table])})")
    return p, raw


def has_sector_table(path: str | Path) -> bool:
    """True when the budget file holds a ``[sector]`` table (the default formulation's budget)."""
    return "sector" in _read(path)[1]


def load_sector_budget(path: str | Path) -> SectorBudget:
    """The ``[sector]`` table of a budget file as a :class:`design.schedule.SectorBudget` (missing keys: defaults).

    Raises
    ------
    BudgetFileError
        Missing or malformed file, an unknown key, a value of the wrong type or out of range.
    """
    p, raw = _read(path)
    body = raw.get("sector", {})
    values: dict[str, Any] = {}
    for key, val in body.items():
        if key == "hinf_levels":
            check_choice(f"{p}: [sector] hinf_levels", val, HINF_LEVELS, BudgetFileError)
            values[key] = val
        elif key == "ladder_pole_max_real":
            if not isinstance(val, list) or not val or not all(_number(v) for v in val):
                raise BudgetFileError(f"{p}: [sector] ladder_pole_max_real must be a non-empty list of numbers")
            values[key] = tuple(float(v) for v in val)
        elif not _number(val):
            raise BudgetFileError(f"{p}: [sector] {key} must be a finite number, got {val!r}")
        else:
            values[key] = float(val)
    try:
        return SectorBudget(**values)
    except ValueError as exc:
        raise BudgetFileError(f"{p}: [sector] {exc}") from exc


def _number(val: Any) -> bool:
    return not isinstance(val, bool) and isinstance(val, int | float) and math.isfinite(val)
