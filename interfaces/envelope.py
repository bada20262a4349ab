"""The flight envelope: the scheduling region V x H of the switched LPV model."""

from __future__ import annotations

import math
from dataclasses import dataclass


@dataclass(frozen=True)
class Envelope:
    """Rectangular flight envelope in velocity and altitude (Zhang et al. 2019, Section 4).

    Parameters
    ----------
    velocity_min_ftps, velocity_max_ftps : float
        Velocity range, ft/s.
    altitude_min_ft, altitude_max_ft : float
        Altitude range, ft.
    """

    velocity_min_ftps: float = 8200.0
    velocity_max_ftps: float = 9800.0
    altitude_min_ft: float = 85000.0
    altitude_max_ft: float = 90000.0

    def contains(self, velocity_ftps: float, altitude_ft: float) -> bool:
        """Return True when (V, H) is finite and inside the closed envelope."""
        if not (math.isfinite(velocity_ftps) and math.isfinite(altitude_ft)):
            return False
        return (
            self.velocity_min_ftps <= velocity_ftps <= self.velocity_max_ftps
            and self.altitude_min_ft <= altitude_ft <= self.altitude_max_ft
        )

    def why_outside(self, velocity_ftps: float, altitude_ft: float) -> str | None:
        """Explain why (V, H) is not in the envelope, or None when it is."""
        if not math.isfinite(velocity_ftps):
            return f"velocity {velocity_ftps} ft/s is not finite"
        if not math.isfinite(altitude_ft):
            return f"altitude {altitude_ft} ft is not finite"
        if not self.velocity_min_ftps <= velocity_ftps <= self.velocity_max_ftps:
            return (
                f"velocity {velocity_ftps:g} ft/s outside the envelope "
                f"[{self.velocity_min_ftps:g}, {self.velocity_max_ftps:g}] ft/s"
            )
        if not self.altitude_min_ft <= altitude_ft <= self.altitude_max_ft:
            return (
                f"altitude {altitude_ft:g} ft outside the envelope "
                f"[{self.altitude_min_ft:g}, {self.altitude_max_ft:g}] ft"
            )
        return None


DEFAULT_ENVELOPE = Envelope()
