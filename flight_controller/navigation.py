"""Where the vehicle is over the Earth: the ground track of the flown trajectory from a start point.

The vehicle model is longitudinal and flat-Earth (paper eq. 1): altitude H and speed V, the
flight-path angle gamma = theta - alpha, no lateral dynamics. Its ground distance is
``s = integral of V cos(gamma) dt``; with no bank the vehicle does not turn, so it flies the
great circle that leaves the start point along the start heading. :class:`DeadReckoning`
integrates ``s`` from the control steps it is shown (trapezoid rule in simulated time) and
places the vehicle on that great circle of a spherical Earth (:data:`EARTH_RADIUS_M`), with
its current true heading (which changes along a great circle away from the equator).

The position is ``n(s) = n0 cos(s/R) + e0 sin(s/R)`` (``n0`` the start point's unit vector, ``e0``
the unit tangent along the start heading), so changing the start point or heading moves the
whole track at once and the distance flown is kept.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

from interfaces.state import M_PER_FT

EARTH_RADIUS_M = 6_371_008.8
"""Mean Earth radius (IUGG), m: the sphere the ground track is drawn on."""


@dataclass(frozen=True)
class TrackPoint:
    """A point of a ground track and the track's direction there.

    Attributes
    ----------
    latitude_deg, longitude_deg : float
        Position on the sphere (degrees; longitude in [-180, 180]).
    heading_deg : float
        True heading of the track at that point (degrees, clockwise from north).
    """

    latitude_deg: float
    longitude_deg: float
    heading_deg: float


@dataclass(frozen=True)
class StartPoint(TrackPoint):
    """Where and in which direction the flight starts: the great circle the track follows."""


@dataclass(frozen=True)
class GroundFix(TrackPoint):
    """The vehicle over the Earth at one control step (its heading in [0, 360)).

    Attributes
    ----------
    ground_speed_mps : float
        ``V cos(gamma)`` at that step, m/s.
    climb_mps : float
        ``V sin(gamma)``, m/s (up positive).
    distance_m : float
        Ground distance flown since the start, m.
    """

    ground_speed_mps: float
    climb_mps: float
    distance_m: float


class DeadReckoning:
    """Ground distance and great-circle position of the flown trajectory (module docstring).

    Parameters
    ----------
    start : StartPoint
    """

    def __init__(self, start: StartPoint) -> None:
        self.start = start
        self.distance_m = 0.0
        self._step = -1
        self._t_s = 0.0
        self._ground_speed_mps = 0.0
        self._climb_mps = 0.0

    def update(self, step: int, t_s: float, velocity_ftps: float, gamma_rad: float) -> None:
        """Take the control step ``step`` (simulated time ``t_s``; V in ft/s, gamma in rad).

        The distance grows by the trapezoid of the ground speed since the previous step shown
        (steps in between that were not shown are bridged). A step not after the previous one
        starts a new flight: the distance restarts at zero. The same step again changes nothing.
        """
        if step == self._step:
            return
        speed_mps = velocity_ftps * M_PER_FT
        ground_mps = speed_mps * math.cos(gamma_rad)
        if step < self._step or self._step < 0:
            self.distance_m = 0.0
        else:
            self.distance_m += 0.5 * (self._ground_speed_mps + ground_mps) * (t_s - self._t_s)
        self._step, self._t_s = step, t_s
        self._ground_speed_mps, self._climb_mps = ground_mps, speed_mps * math.sin(gamma_rad)

    def fix(self) -> GroundFix:
        """Position and heading after the distance flown (the start point before any step)."""
        lat_deg, lon_deg, heading_deg = great_circle_point(self.start, self.distance_m)
        return GroundFix(lat_deg, lon_deg, heading_deg, self._ground_speed_mps, self._climb_mps, self.distance_m)


def great_circle_point(start: StartPoint, distance_m: float) -> tuple[float, float, float]:
    """(latitude, longitude, true heading) in degrees after ``distance_m`` along the great circle
    leaving ``start`` on its heading (unit vectors on the sphere; defined everywhere, poles included)."""
    lat0, lon0, psi0 = (math.radians(v) for v in (start.latitude_deg, start.longitude_deg, start.heading_deg))
    n0 = (math.cos(lat0) * math.cos(lon0), math.cos(lat0) * math.sin(lon0), math.sin(lat0))
    north0 = (-math.sin(lat0) * math.cos(lon0), -math.sin(lat0) * math.sin(lon0), math.cos(lat0))
    east0 = (-math.sin(lon0), math.cos(lon0), 0.0)
    e0 = tuple(math.cos(psi0) * a + math.sin(psi0) * b for a, b in zip(north0, east0, strict=True))
    delta = distance_m / EARTH_RADIUS_M
    c, s = math.cos(delta), math.sin(delta)
    n = [c * a + s * b for a, b in zip(n0, e0, strict=True)]
    t = [c * b - s * a for a, b in zip(n0, e0, strict=True)]  # direction of travel at n
    lat = math.atan2(n[2], math.hypot(n[0], n[1]))
    lon = math.atan2(n[1], n[0])
    north = (-math.sin(lat) * math.cos(lon), -math.sin(lat) * math.sin(lon), math.cos(lat))
    east = (-math.sin(lon), math.cos(lon), 0.0)
    heading = math.atan2(sum(a * b for a, b in zip(t, east, strict=True)),
                         sum(a * b for a, b in zip(t, north, strict=True)))
    return math.degrees(lat), math.degrees(lon), wrap_360(math.degrees(heading))


def wrap_360(angle_deg: float) -> float:
    """An angle in [0, 360) degrees (``-1e-17 % 360.0`` is 360.0 in floating point: that case is 0)."""
    wrapped = angle_deg % 360.0
    return 0.0 if wrapped >= 360.0 else wrapped
