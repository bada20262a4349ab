"""State and input order of the vehicle, defined once (Zhang et al. 2019, eq. 1).

Every array that holds a vehicle state or an input uses this order. Units are in
the names: ft, s, rad.
"""

from __future__ import annotations

from typing import Final

STATE_NAMES: Final[tuple[str, ...]] = (
    "altitude_ft",
    "velocity_ftps",
    "alpha_rad",
    "theta_rad",
    "pitch_rate_radps",
    "eta1",
    "eta1_dot_per_s",
    "eta2",
    "eta2_dot_per_s",
)
"""State x = [H, V, alpha, theta, Q, eta1, eta1_dot, eta2, eta2_dot] (paper eq. 1)."""

STATE_SYMBOLS: Final[tuple[str, ...]] = (
    "H", "V", "alpha", "theta", "Q", "eta1", "eta1_dot", "eta2", "eta2_dot",
)

INPUT_NAMES: Final[tuple[str, ...]] = ("phi", "delta_e_rad")
"""Input u = [phi, delta_e]: fuel-equivalence ratio (dimensionless), elevator (rad)."""

INPUT_SYMBOLS: Final[tuple[str, ...]] = ("phi", "delta_e")

OUTPUT_NAMES: Final[tuple[str, ...]] = ("altitude_ft", "velocity_ftps")
"""Tracked output y = [H, V] (MODEL.md section 2)."""

N_STATES: Final[int] = 9
N_INPUTS: Final[int] = 2
N_OUTPUTS: Final[int] = 2

IDX_H: Final[int] = 0
IDX_V: Final[int] = 1
IDX_ALPHA: Final[int] = 2
IDX_THETA: Final[int] = 3
IDX_Q: Final[int] = 4
IDX_ETA1: Final[int] = 5
IDX_ETA1_DOT: Final[int] = 6
IDX_ETA2: Final[int] = 7
IDX_ETA2_DOT: Final[int] = 8

IDX_PHI: Final[int] = 0
IDX_DELTA_E: Final[int] = 1

OUTPUT_INDICES: Final[tuple[int, int]] = (IDX_H, IDX_V)

FT_PER_M: Final[float] = 1.0 / 0.3048
M_PER_FT: Final[float] = 0.3048
