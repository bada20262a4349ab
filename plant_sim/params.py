"""The vehicle parameter set: every constant of the model with its source.

The default set lives in ``plant_sim/data/vehicle_default.toml``; a user swaps the
vehicle by loading another file with :func:`load_vehicle`.
"""

from __future__ import annotations

import hashlib
import json
import math
from dataclasses import dataclass, fields
from pathlib import Path
from typing import Any

from interfaces.input_files import read_toml

DEFAULT_VEHICLE_PATH = Path(__file__).with_name("data") / "vehicle_default.toml"


class VehicleFileError(ValueError):
    """A vehicle file that cannot be read or holds a bad field (names the file and field)."""


@dataclass(frozen=True)
class VehicleParams:
    """Constants of the curve-fitted flexible vehicle (Zhang et al. 2019, eq. 1; MODEL.md section 1).

    Units: ft, s, slug, lbf, rad; per-unit-width quantities. Field names carry units
    where the quantity has one; aerodynamic coefficients are dimensionless.
    """

    mass_slug_per_ft: float
    iyy_slugft2_per_ft: float
    area_ft2_per_ft: float
    chord_ft: float
    thrust_arm_ft: float
    rho0_slug_per_ft3: float
    h0_ft: float
    hs_ft: float
    mu_earth_ft3_per_s2: float
    r_earth_ft: float
    cl_alpha: float
    cl_de: float
    cl_0: float
    cd_alpha2: float
    cd_alpha: float
    cd_de2: float
    cd_de: float
    cd_0: float
    cm_alpha2: float
    cm_alpha: float
    cm_0: float
    cm_de: float
    b1: float
    b2: float
    b3: float
    b4: float
    b5: float
    b6: float
    b7: float
    b8: float
    zeta1: float
    zeta2: float
    omega1_rad_per_s: float
    omega2_rad_per_s: float
    n1_alpha2: float
    n1_alpha: float
    n1_0: float
    n2_alpha2: float
    n2_alpha: float
    n2_de: float
    n2_0: float
    phi_min: float
    phi_max: float
    delta_e_min_rad: float
    delta_e_max_rad: float
    name: str = "unnamed"

    def values(self) -> dict[str, float]:
        """Return the numeric constants as a name -> value mapping."""
        return {f.name: getattr(self, f.name) for f in fields(self) if f.name != "name"}

    def sha256(self) -> str:
        """Hash of the numeric constants (canonical JSON, 17 significant digits).

        The gains artifact stores it so that a controller refuses gains designed for
        another vehicle.
        """
        canon = json.dumps({k: repr(float(v)) for k, v in sorted(self.values().items())})
        return hashlib.sha256(canon.encode()).hexdigest()

    def gravity_ftps2(self, altitude_ft: float) -> float:
        """Inverse-square gravity g(H) = mu_E / (R_E + H)^2 (MODEL.md section 1)."""
        return self.mu_earth_ft3_per_s2 / (self.r_earth_ft + altitude_ft) ** 2


_NUMERIC = [f.name for f in fields(VehicleParams) if f.name != "name"]


POSITIVE_FIELDS: tuple[str, ...] = (
    "mass_slug_per_ft", "iyy_slugft2_per_ft", "area_ft2_per_ft", "chord_ft", "rho0_slug_per_ft3", "hs_ft",
    "omega1_rad_per_s", "omega2_rad_per_s", "cl_alpha", "cd_0", "cd_alpha2")
"""Constants a physical vehicle has positive: mass, inertia, geometry, atmosphere, the flexible
modes' frequencies, the lift slope, the zero-lift drag and the drag's curvature in alpha."""
NON_NEGATIVE_FIELDS: tuple[str, ...] = ("zeta1", "zeta2")
"""Constants a physical vehicle has non-negative: the flexible modes' damping ratios."""


def physical_problem(values: dict[str, float]) -> str | None:
    """Why a set of constants is not a physical vehicle (naming the field), or None.

    Checks finiteness, :data:`POSITIVE_FIELDS`, :data:`NON_NEGATIVE_FIELDS` and that each input
    range is not empty.
    """
    for key, val in values.items():
        if not math.isfinite(val):
            return f"field '{key}' = {val!r} is not finite"
    for key in POSITIVE_FIELDS:
        if key in values and not values[key] > 0.0:
            return f"field '{key}' = {values[key]!r} must be positive"
    for key in NON_NEGATIVE_FIELDS:
        if key in values and not values[key] >= 0.0:
            return f"field '{key}' = {values[key]!r} must be >= 0"
    if values.get("phi_min", 0.0) >= values.get("phi_max", 1.0):
        return "field 'phi_min' must be below 'phi_max'"
    if values.get("delta_e_min_rad", 0.0) >= values.get("delta_e_max_rad", 1.0):
        return "field 'delta_e_min_rad' must be below 'delta_e_max_rad'"
    return None


def load_vehicle(path: str | Path | None = None) -> VehicleParams:
    """Load a vehicle parameter set from a TOML file.

    Parameters
    ----------
    path : str or Path, optional
        A file laid out like ``vehicle_default.toml`` (tables ``constants`` and
        ``limits``, each entry ``{ value = ..., source = "..." }`` or a bare number).
        Defaults to the shipped vehicle.

    Returns
    -------
    VehicleParams

    Raises
    ------
    VehicleFileError
        When the file is missing, not TOML, lacks a constant, has an unknown one,
        or holds a value that is not a finite number; the message names the file and
        the field.
    """
    p = Path(path) if path is not None else DEFAULT_VEHICLE_PATH
    raw = read_toml(p, "vehicle", VehicleFileError)
    merged: dict[str, Any] = {}
    for table in ("constants", "limits"):
        section = raw.get(table, {})
        if not isinstance(section, dict):
            raise VehicleFileError(f"{p}: [{table}] must be a table")
        merged.update(section)
    unknown = sorted(set(merged) - set(_NUMERIC))
    if unknown:
        raise VehicleFileError(f"{p}: unknown field(s) {', '.join(unknown)}")
    values: dict[str, float] = {}
    for key in _NUMERIC:
        if key not in merged:
            raise VehicleFileError(f"{p}: missing field '{key}'")
        entry = merged[key]
        val = entry.get("value") if isinstance(entry, dict) else entry
        if isinstance(val, bool) or not isinstance(val, (int, float)) or not math.isfinite(val):
            raise VehicleFileError(f"{p}: field '{key}' must be a finite number, got {val!r}")
        values[key] = float(val)
    why = physical_problem(values)
    if why is not None:
        raise VehicleFileError(f"{p}: {why}")
    name = raw.get("name", p.stem)
    return VehicleParams(name=str(name), **values)


def default_vehicle() -> VehicleParams:
    """Return the shipped vehicle (MODEL.md's constant table)."""
    return load_vehicle(DEFAULT_VEHICLE_PATH)
