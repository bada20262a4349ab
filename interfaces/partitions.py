"""Partitions of the envelope: the modes sigma of the switched LPV model (paper Fig. 2).

Read from a TOML file (``design/data/partitions.toml`` by default) and carried in the
gains artifact, so that the flight controller schedules exactly what was designed.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path
from typing import Any

from interfaces.envelope import Envelope
from interfaces.input_files import finite_number, read_toml, table_array
from interfaces.weights import PolytopeDomain

DEFAULT_PARTITIONS_PATH = Path(__file__).resolve().parent.parent / "design" / "data" / "partitions.toml"


class PartitionFileError(ValueError):
    """A partition file that cannot be read or holds a bad field (names file and field)."""


@dataclass(frozen=True)
class Partition:
    """One mode: its core box and the (wider) box its polytope covers.

    Attributes
    ----------
    name : str
        Human name of the mode.
    core : PolytopeDomain
        The partition proper (the partitions tile the envelope).
    domain : PolytopeDomain
        The core widened by the hysteresis overlap and clipped to the envelope: the
        polytope (and the gains) are valid here.
    """

    name: str
    core: PolytopeDomain
    domain: PolytopeDomain


@dataclass(frozen=True)
class PartitionSet:
    """The envelope, its partitions and the hysteresis overlaps."""

    envelope: Envelope
    partitions: tuple[Partition, ...]
    overlap_ftps: float
    overlap_ft: float

    @property
    def n_modes(self) -> int:
        """Number of modes."""
        return len(self.partitions)

    def mode_of(self, velocity_ftps: float, altitude_ft: float) -> int | None:
        """Index of the first partition whose core holds (V, H), or None."""
        for i, part in enumerate(self.partitions):
            if part.core.contains(velocity_ftps, altitude_ft):
                return i
        return None

    def to_json(self) -> dict[str, Any]:
        """JSON-ready form (stored in the gains artifact)."""
        e = self.envelope
        return {
            "envelope": {
                "velocity_min_ftps": e.velocity_min_ftps, "velocity_max_ftps": e.velocity_max_ftps,
                "altitude_min_ft": e.altitude_min_ft, "altitude_max_ft": e.altitude_max_ft,
            },
            "hysteresis": {"overlap_ftps": self.overlap_ftps, "overlap_ft": self.overlap_ft},
            "partition": [
                {
                    "name": p.name,
                    "velocity_min_ftps": p.core.velocity_lo_ftps, "velocity_max_ftps": p.core.velocity_hi_ftps,
                    "altitude_min_ft": p.core.altitude_lo_ft, "altitude_max_ft": p.core.altitude_hi_ft,
                }
                for p in self.partitions
            ],
        }


def _num(raw: dict[str, Any], key: str, where: str) -> float:
    return finite_number(raw, key, where, PartitionFileError)


def partitions_from_dict(raw: dict[str, Any], source: str = "<partitions>") -> PartitionSet:
    """Build and validate a :class:`PartitionSet` from its TOML/JSON form.

    Raises
    ------
    PartitionFileError
        On a missing or bad field, a partition outside the envelope, or partitions
        that do not tile the envelope's velocity range without gaps.
    """
    env_raw = raw.get("envelope")
    if not isinstance(env_raw, dict):
        raise PartitionFileError(f"{source}: missing table [envelope]")
    env = Envelope(
        _num(env_raw, "velocity_min_ftps", f"{source} [envelope]"),
        _num(env_raw, "velocity_max_ftps", f"{source} [envelope]"),
        _num(env_raw, "altitude_min_ft", f"{source} [envelope]"),
        _num(env_raw, "altitude_max_ft", f"{source} [envelope]"),
    )
    if not (env.velocity_max_ftps > env.velocity_min_ftps and env.altitude_max_ft > env.altitude_min_ft):
        raise PartitionFileError(f"{source} [envelope]: empty envelope")
    hyst = raw.get("hysteresis", {})
    if not isinstance(hyst, dict):
        raise PartitionFileError(f"{source}: [hysteresis] must be a table")
    ov_v = _num({"overlap_ftps": 0.0, **hyst}, "overlap_ftps", f"{source} [hysteresis]")
    ov_h = _num({"overlap_ft": 0.0, **hyst}, "overlap_ft", f"{source} [hysteresis]")
    if ov_v < 0 or ov_h < 0:
        raise PartitionFileError(f"{source} [hysteresis]: overlaps must be >= 0")
    parts: list[Partition] = []
    tables = table_array(raw.get("partition"), "partition", source, PartitionFileError, required=True)
    for n, (where, pr) in enumerate(tables):
        vlo, vhi = _num(pr, "velocity_min_ftps", where), _num(pr, "velocity_max_ftps", where)
        hlo, hhi = _num(pr, "altitude_min_ft", where), _num(pr, "altitude_max_ft", where)
        if not (vhi > vlo and hhi > hlo):
            raise PartitionFileError(f"{where}: empty box")
        tol = 1e-6
        if (vlo < env.velocity_min_ftps - tol or vhi > env.velocity_max_ftps + tol
                or hlo < env.altitude_min_ft - tol or hhi > env.altitude_max_ft + tol):
            raise PartitionFileError(f"{where}: box outside the envelope")
        core = PolytopeDomain(vlo, vhi, hlo, hhi)
        domain = PolytopeDomain(
            max(vlo - ov_v, env.velocity_min_ftps), min(vhi + ov_v, env.velocity_max_ftps),
            max(hlo - ov_h, env.altitude_min_ft), min(hhi + ov_h, env.altitude_max_ft),
        )
        parts.append(Partition(str(pr.get("name", f"mode{n}")), core, domain))
    # the cores must cover the envelope: check on a fine grid
    for k in range(101):
        v = env.velocity_min_ftps + (env.velocity_max_ftps - env.velocity_min_ftps) * k / 100
        for m in range(11):
            h = env.altitude_min_ft + (env.altitude_max_ft - env.altitude_min_ft) * m / 10
            if not any(p.core.contains(v, h) for p in parts):
                raise PartitionFileError(f"{source}: partitions leave ({v:g} ft/s, {h:g} ft) uncovered")
    return PartitionSet(env, tuple(parts), ov_v, ov_h)


def load_partitions(path: str | Path | None = None) -> PartitionSet:
    """Read a partition file (TOML); default: the shipped three velocity bands."""
    p = Path(path) if path is not None else DEFAULT_PARTITIONS_PATH
    return partitions_from_dict(read_toml(p, "partition", PartitionFileError), str(p))
