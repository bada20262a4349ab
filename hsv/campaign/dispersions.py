"""Dispersion files: model uncertainty, initial-state offsets and sensor errors of a Monte Carlo campaign.

A dispersion file is TOML; the shipped ones live in ``hsv/dispersions`` and are named by their
stem (``default``). Layout::

    name = "default"
    description = "..."

    [vehicle]          # multiplicative factors on coefficient groups or single constants
    lift = { distribution = "uniform", low = 0.9, high = 1.1 }
    mass_slug_per_ft = { distribution = "normal", mean = 1.0, std = 0.02, low = 0.95, high = 1.05 }

    [initial]          # additive offsets from the trim of the scenario's start
    altitude_ft = { distribution = "uniform", low = -200.0, high = 200.0 }
    alpha_deg = { distribution = "uniform", low = -0.3, high = 0.3 }

    [sensor]
    delay_periods = 1  # transport delay of the measured state, whole control periods
    [sensor.noise_std] # white measurement noise, one standard deviation per channel
    alpha_deg = 0.01

``distribution`` is ``uniform`` (``low``, ``high``) or ``normal`` (``mean``, ``std``, optional
``low``/``high``: truncated by redrawing). Vehicle keys are a group of :data:`VEHICLE_GROUPS`
or a constant of the vehicle file (``plant_sim.params.VehicleParams``); every constant of a
group takes the group's one factor (the uncertainty of a coefficient group, e.g. the whole
lift curve 10 % high). Initial and noise keys are :data:`STATE_CHANNELS`.

Draws of run r of a campaign seeded s come from numpy's PCG64 seeded with
``SeedSequence(s, spawn_key=(r,))``: its first child draws the dispersions (in sorted key
order, vehicle then initial), the second the gusts, the third the sensor noise. Any run is
thus reproducible alone from (s, r).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Final, Literal

import numpy as np

from interfaces.input_files import finite_number, read_toml
from plant_sim.params import VehicleParams, physical_problem

DISPERSION_DIR = Path(__file__).resolve().parent.parent / "dispersions"

VEHICLE_GROUPS: Final[dict[str, tuple[str, ...]]] = {
    "lift": ("cl_alpha", "cl_de", "cl_0"),
    "drag": ("cd_alpha2", "cd_alpha", "cd_de2", "cd_de", "cd_0"),
    "moment": ("cm_alpha2", "cm_alpha", "cm_0", "cm_de"),
    "thrust": ("b1", "b2", "b3", "b4", "b5", "b6", "b7", "b8"),
    "flex_forcing": ("n1_alpha2", "n1_alpha", "n1_0", "n2_alpha2", "n2_alpha", "n2_de", "n2_0"),
    "flex_frequency": ("omega1_rad_per_s", "omega2_rad_per_s"),
    "flex_damping": ("zeta1", "zeta2"),
    "mass": ("mass_slug_per_ft",),
    "inertia": ("iyy_slugft2_per_ft",),
}
"""Coefficient groups a ``[vehicle]`` factor may scale (paper eq. 1, MODEL.md section 1)."""

STATE_CHANNELS: Final[dict[str, tuple[int, float]]] = {
    "altitude_ft": (0, 1.0),
    "velocity_ftps": (1, 1.0),
    "alpha_deg": (2, math.pi / 180.0),
    "theta_deg": (3, math.pi / 180.0),
    "pitch_rate_degps": (4, math.pi / 180.0),
    "eta1": (5, 1.0),
    "eta1_dot_per_s": (6, 1.0),
    "eta2": (7, 1.0),
    "eta2_dot_per_s": (8, 1.0),
}
"""Channels of ``[initial]`` and ``[sensor.noise_std]``: state index and factor to the state's unit."""

MAX_DELAY_PERIODS: Final[int] = 50
"""Largest transport delay accepted (0.5 s at the default 10 ms period)."""

_REDRAWS: Final[int] = 1000


class DispersionError(ValueError):
    """A dispersion file that cannot be used, or a draw that is not a physical vehicle (names file and field)."""


@dataclass(frozen=True)
class Distribution:
    """One random quantity.

    Attributes
    ----------
    kind : {"uniform", "normal"}
    a, b : float
        uniform: low, high; normal: mean, std.
    low, high : float
        Bounds (normal: truncation; +-inf for none).
    """

    kind: Literal["uniform", "normal"]
    a: float
    b: float
    low: float = -math.inf
    high: float = math.inf

    def draw(self, rng: np.random.Generator) -> float:
        """One sample (a truncated normal redraws until inside its bounds)."""
        if self.kind == "uniform":
            return float(rng.uniform(self.a, self.b))
        for _ in range(_REDRAWS):
            v = float(rng.normal(self.a, self.b))
            if self.low <= v <= self.high:
                return v
        raise DispersionError(f"normal({self.a}, {self.b}) fell outside [{self.low}, {self.high}] "
                              f"{_REDRAWS} times in a row")

    def to_json(self) -> dict[str, Any]:
        """The file's form of this distribution."""
        if self.kind == "uniform":
            return {"distribution": "uniform", "low": self.a, "high": self.b}
        out: dict[str, Any] = {"distribution": "normal", "mean": self.a, "std": self.b}
        if math.isfinite(self.low):
            out["low"] = self.low
        if math.isfinite(self.high):
            out["high"] = self.high
        return out


@dataclass(frozen=True)
class Dispersions:
    """A parsed dispersion file (module docstring).

    Attributes
    ----------
    name, description, source : str
    vehicle : tuple of (key, Distribution)
        Factor per group or constant, sorted by key.
    initial : tuple of (channel, Distribution)
        Offset per state channel (file units), sorted by key.
    noise_std : tuple of (channel, float)
        Measurement noise per channel (file units), sorted by key.
    delay_periods : int
    """

    name: str
    description: str = ""
    source: str = "<dispersions>"
    vehicle: tuple[tuple[str, Distribution], ...] = ()
    initial: tuple[tuple[str, Distribution], ...] = ()
    noise_std: tuple[tuple[str, float], ...] = ()
    delay_periods: int = 0

    @property
    def draw_names(self) -> tuple[str, ...]:
        """Column names of the draws: ``vehicle.<key>`` factors, then ``initial.<channel>`` offsets."""
        return (*(f"vehicle.{k}" for k, _ in self.vehicle), *(f"initial.{k}" for k, _ in self.initial))

    def noise_std_state(self) -> np.ndarray:
        """Noise standard deviation per state entry (9,), in the state's units."""
        out = np.zeros(9)
        for key, std in self.noise_std:
            idx, unit = STATE_CHANNELS[key]
            out[idx] = std * unit
        return out

    def to_json(self) -> dict[str, Any]:
        """The file's content as a JSON-able dict (written into cases and the summary)."""
        return {
            "name": self.name, "description": self.description,
            "vehicle": {k: d.to_json() for k, d in self.vehicle},
            "initial": {k: d.to_json() for k, d in self.initial},
            "sensor": {"delay_periods": self.delay_periods, "noise_std": dict(self.noise_std)},
        }


@dataclass(frozen=True)
class RunDraws:
    """The dispersions drawn for one run.

    Attributes
    ----------
    values : dict of str to float
        By :attr:`Dispersions.draw_names`.
    """

    values: dict[str, float] = field(default_factory=dict)

    def vehicle(self, nominal: VehicleParams, dispersions: Dispersions, run: int) -> VehicleParams:
        """The perturbed vehicle: nominal constants times the drawn factors.

        Raises
        ------
        DispersionError
            The draw is not a physical vehicle (names the run, the constant, its value and the factor).
        """
        vals = nominal.values()
        scale: dict[str, tuple[float, str]] = {}
        for key, _ in dispersions.vehicle:
            factor = self.values[f"vehicle.{key}"]
            for name in VEHICLE_GROUPS.get(key, (key,)):
                prev = scale.get(name, (1.0, ""))
                scale[name] = (prev[0] * factor, f"{prev[1]} x {key}" if prev[1] else key)
        for name, (factor, _) in scale.items():
            vals[name] = vals[name] * factor
        why = physical_problem(vals)
        if why is not None:
            bad = why.split("'")[1] if "'" in why else ""
            how = f" (nominal {nominal.values()[bad]!r} x factor {scale[bad][0]!r} of {scale[bad][1]})" \
                if bad in scale else ""
            raise DispersionError(f"{dispersions.source}: run {run}: the drawn vehicle is not physical: {why}{how}")
        return VehicleParams(name=f"{nominal.name}+run{run}", **vals)

    def initial_offset(self, dispersions: Dispersions) -> np.ndarray:
        """The drawn offset from the trim state (9,), in the state's units."""
        out = np.zeros(9)
        for key, _ in dispersions.initial:
            idx, unit = STATE_CHANNELS[key]
            out[idx] += self.values[f"initial.{key}"] * unit
        return out


def run_seeds(seed: int, run: int) -> tuple[np.random.SeedSequence, np.random.SeedSequence, np.random.SeedSequence]:
    """The three seed sequences of run ``run`` of a campaign seeded ``seed``: draws, gusts, sensor noise."""
    a, b, c = np.random.SeedSequence(seed, spawn_key=(run,)).spawn(3)
    return a, b, c


def draw_run(dispersions: Dispersions, seed: int, run: int) -> RunDraws:
    """The draws of one run (module docstring): reproducible from (seed, run) alone."""
    rng = np.random.Generator(np.random.PCG64(run_seeds(seed, run)[0]))
    values = {f"vehicle.{k}": d.draw(rng) for k, d in dispersions.vehicle}
    values.update({f"initial.{k}": d.draw(rng) for k, d in dispersions.initial})
    return RunDraws(values)


def _num(raw: dict[str, Any], key: str, where: str) -> float:
    return finite_number(raw, key, where, DispersionError)


def _distribution(raw: Any, where: str) -> Distribution:
    if not isinstance(raw, dict):
        raise DispersionError(f"{where}: must be a table like {{ distribution = \"uniform\", low = .., high = .. }}")
    kind = raw.get("distribution")
    allowed = {"uniform": {"distribution", "low", "high"}, "normal": {"distribution", "mean", "std", "low", "high"}}
    if kind not in allowed:
        raise DispersionError(f"{where}: field 'distribution' must be 'uniform' or 'normal', got {kind!r}")
    extra = sorted(set(raw) - allowed[kind])
    if extra:
        raise DispersionError(f"{where}: unknown field(s) {', '.join(extra)} for a {kind} distribution")
    if kind == "uniform":
        lo, hi = _num(raw, "low", where), _num(raw, "high", where)
        if not lo <= hi:
            raise DispersionError(f"{where}: 'low' ({lo}) must not exceed 'high' ({hi})")
        return Distribution("uniform", lo, hi, lo, hi)
    mean, std = _num(raw, "mean", where), _num(raw, "std", where)
    if not std >= 0.0:
        raise DispersionError(f"{where}: 'std' must be >= 0, got {std}")
    lo = _num(raw, "low", where) if "low" in raw else -math.inf
    hi = _num(raw, "high", where) if "high" in raw else math.inf
    if not lo <= mean <= hi:
        raise DispersionError(f"{where}: the mean {mean} must lie within [low, high] = [{lo}, {hi}]")
    return Distribution("normal", mean, std, lo, hi)


def dispersions_from_dict(raw: dict[str, Any], source: str = "<dispersions>") -> Dispersions:
    """Validate a parsed dispersion file (module docstring).

    Raises
    ------
    DispersionError
        An unknown table or key, a bad distribution, a bad delay; the message names file and field.
    """
    known_tables = {"name", "description", "vehicle", "initial", "sensor"}
    unknown = sorted(set(raw) - known_tables)
    if unknown:
        raise DispersionError(f"{source}: unknown field(s) {', '.join(unknown)} (expected {sorted(known_tables)})")
    name = raw.get("name", Path(source).stem)
    desc = raw.get("description", "")
    if not isinstance(name, str) or not isinstance(desc, str):
        raise DispersionError(f"{source}: 'name' and 'description' must be strings")
    constants = set(VehicleParams.__dataclass_fields__) - {"name"}
    tables: dict[str, tuple[tuple[str, Distribution], ...]] = {}
    for table, keys in (("vehicle", set(VEHICLE_GROUPS) | constants), ("initial", set(STATE_CHANNELS))):
        sec = raw.get(table, {})
        if not isinstance(sec, dict):
            raise DispersionError(f"{source}: [{table}] must be a table")
        for key in sec:
            if key not in keys:
                hint = f"groups {sorted(VEHICLE_GROUPS)} or a vehicle constant" if table == "vehicle" \
                    else f"one of {sorted(STATE_CHANNELS)}"
                raise DispersionError(f"{source} [{table}]: unknown key {key!r} (expected {hint})")
        tables[table] = tuple((k, _distribution(sec[k], f"{source} [{table}] {k}")) for k in sorted(sec))
    sensor = raw.get("sensor", {})
    if not isinstance(sensor, dict):
        raise DispersionError(f"{source}: [sensor] must be a table")
    extra = sorted(set(sensor) - {"delay_periods", "noise_std"})
    if extra:
        raise DispersionError(f"{source} [sensor]: unknown field(s) {', '.join(extra)}")
    delay = sensor.get("delay_periods", 0)
    if isinstance(delay, bool) or not isinstance(delay, int) or not 0 <= delay <= MAX_DELAY_PERIODS:
        raise DispersionError(f"{source} [sensor]: 'delay_periods' must be a whole number in "
                              f"[0, {MAX_DELAY_PERIODS}], got {delay!r}")
    noise = sensor.get("noise_std", {})
    if not isinstance(noise, dict):
        raise DispersionError(f"{source} [sensor.noise_std]: must be a table")
    noise_std: list[tuple[str, float]] = []
    for key in sorted(noise):
        if key not in STATE_CHANNELS:
            raise DispersionError(f"{source} [sensor.noise_std]: unknown channel {key!r} "
                                  f"(expected one of {sorted(STATE_CHANNELS)})")
        std = _num(noise, key, f"{source} [sensor.noise_std]")
        if std < 0.0:
            raise DispersionError(f"{source} [sensor.noise_std]: '{key}' must be >= 0, got {std}")
        noise_std.append((key, std))
    return Dispersions(name, desc, source, tables["vehicle"], tables["initial"], tuple(noise_std), delay)


def load_dispersions(name_or_path: str | Path) -> Dispersions:
    """A shipped dispersion file by name (``default``, ``none``) or a file by path.

    Raises
    ------
    DispersionError
        Unknown name, unreadable file or a bad field.
    """
    p = Path(name_or_path)
    if not p.suffix and not p.exists():
        p = DISPERSION_DIR / f"{name_or_path}.toml"
        if not p.exists():
            shipped = ", ".join(sorted(q.stem for q in DISPERSION_DIR.glob("*.toml")))
            raise DispersionError(f"unknown dispersion file {str(name_or_path)!r} (shipped: {shipped})")
    return dispersions_from_dict(read_toml(p, "dispersion", DispersionError), str(p))
