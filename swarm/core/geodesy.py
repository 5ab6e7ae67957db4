"""Geodetic <-> local NED conversion (pure): the swarm's one shared world frame.

Every vehicle has a local frame of its own (PX4's: its origin where its estimator
started, usually where it booted); the swarm flies in one frame anchored at a
geodetic origin (the scenario's ``[world] origin``). A point is carried between the
two through latitude and longitude with the azimuthal equidistant projection PX4
itself uses for its local frame (``MapProjection``, radius 6 371 000 m): exact
distances along great circles through the origin, and under 1 mm of error per km
across a field a few km wide.

Angles are degrees at the interface, radians inside; distances metres; altitudes
metres above mean sea level (AMSL), NED's down = -(alt - alt_origin).
"""

from __future__ import annotations

import math
from typing import NamedTuple

#: PX4's CONSTANTS_RADIUS_OF_EARTH, m (its map projection's sphere).
EARTH_RADIUS_M = 6_371_000.0


class Geodetic(NamedTuple):
    """A point on the WGS-84 surface as PX4 reports it: degrees, degrees, m AMSL."""

    lat: float
    lon: float
    alt: float


def check_geodetic(point: tuple[float, float, float], name: str = "origin") -> Geodetic:
    """point as a Geodetic, or ValueError naming what is out of range."""
    lat, lon, alt = (float(v) for v in point)
    if not all(math.isfinite(v) for v in (lat, lon, alt)):
        raise ValueError(f"{name}: lat, lon, alt must be finite, got {point!r}")
    if not -90.0 < lat < 90.0:  # the projection is singular at the poles
        raise ValueError(f"{name}: latitude {lat} is not in (-90, 90) degrees")
    if not -180.0 <= lon <= 180.0:
        raise ValueError(f"{name}: longitude {lon} is not in [-180, 180] degrees")
    if not -500.0 <= alt <= 10_000.0:
        raise ValueError(f"{name}: altitude {alt} m is not in [-500, 10000] m AMSL")
    return Geodetic(lat, lon, alt)


def to_ned(origin: Geodetic, point: Geodetic) -> tuple[float, float, float]:
    """point in the NED frame at origin: (north, east, down), m."""
    lat0, lon0 = math.radians(origin.lat), math.radians(origin.lon)
    lat, lon = math.radians(point.lat), math.radians(point.lon)
    sin_lat0, cos_lat0 = math.sin(lat0), math.cos(lat0)
    sin_lat, cos_lat = math.sin(lat), math.cos(lat)
    cos_dlon = math.cos(lon - lon0)
    arg = min(1.0, max(-1.0, sin_lat0 * sin_lat + cos_lat0 * cos_lat * cos_dlon))
    c = math.acos(arg)
    k = c / math.sin(c) if abs(c) > 1e-12 else 1.0
    north = k * (cos_lat0 * sin_lat - sin_lat0 * cos_lat * cos_dlon) * EARTH_RADIUS_M
    east = k * cos_lat * math.sin(lon - lon0) * EARTH_RADIUS_M
    return north, east, -(point.alt - origin.alt)


def from_ned(origin: Geodetic, north: float, east: float, down: float = 0.0) -> Geodetic:
    """The geodetic point at (north, east, down) m in the NED frame at origin."""
    x, y = north / EARTH_RADIUS_M, east / EARTH_RADIUS_M
    c = math.hypot(x, y)
    lat0, lon0 = math.radians(origin.lat), math.radians(origin.lon)
    if c < 1e-15:
        lat, lon = lat0, lon0
    else:
        sin_c, cos_c = math.sin(c), math.cos(c)
        lat = math.asin(cos_c * math.sin(lat0) + x * sin_c * math.cos(lat0) / c)
        lon = lon0 + math.atan2(y * sin_c,
                                c * math.cos(lat0) * cos_c - x * math.sin(lat0) * sin_c)
    lon_deg = (math.degrees(lon) + 180.0) % 360.0 - 180.0
    return Geodetic(math.degrees(lat), lon_deg, origin.alt - down)


__all__ = ["EARTH_RADIUS_M", "Geodetic", "check_geodetic", "from_ned", "to_ned"]
