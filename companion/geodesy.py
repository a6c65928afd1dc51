"""Geodetic (WGS84 latitude, longitude, altitude) <-> local NED, in the autopilot's own frame.

The pose the daemon flies on (LOCAL_POSITION_NED) is in the autopilot's local frame, and each
autopilot maps GNSS positions into that frame with its own projection. A geodetic goal or a
``wgs84`` obstacle track must be converted with the *same* projection, or it lands in a
slightly different place than the vehicle's pose says. The difference grows with the distance
from the origin: PX4's sphere of radius 6 371 000 m against ArduPilot's 6 378 100 m is 0.11 %,
i.e. 11 cm at 100 m and 1.1 m at 1 km. The frames (`LocalFrame`):

* ``px4``: PX4's ``MapProjection``, an azimuthal equidistant projection on a sphere of radius
  6 371 000 m (``CONSTANTS_RADIUS_OF_EARTH``), centred on the EKF origin.
* ``ardupilot``: ArduPilot's ``Location::get_distance_NED``, an equirectangular map with
  1e-7 deg = 0.011131884502145034 m (``LOCATION_SCALING_FACTOR``, from its
  ``RADIUS_OF_EARTH`` of 6 378 100 m) and the longitude scaled by the cosine of the two
  points' mean latitude.
* ``tangent``: the plane tangent to the WGS84 ellipsoid at the origin, exact (geodetic -> ECEF,
  difference with the origin, rotation into North-East-Down). For tracks that are not tied
  to an autopilot.

Down is minus the altitude difference in every frame (both autopilots use the GNSS altitude
difference, not the curvature drop). Altitudes must share the origin's datum (AMSL for the
autopilots' origins). All three are meant for objects within ~10 km of the origin.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Literal

Vec3 = tuple[float, float, float]
LocalFrame = Literal["px4", "ardupilot", "tangent"]

__all__ = [
    "ARDUPILOT_M_PER_DEG",
    "PX4_EARTH_RADIUS_M",
    "WGS84_A_M",
    "WGS84_F",
    "GeoOrigin",
    "LocalFrame",
    "ecef_from_geodetic",
    "frame_of_autopilot",
    "from_local_ned",
    "to_local_ned",
    "wgs84_to_ned",
]

WGS84_A_M = 6_378_137.0
"""WGS84 semi-major axis, metres."""
WGS84_F = 1.0 / 298.257223563
"""WGS84 flattening."""
_E2 = WGS84_F * (2.0 - WGS84_F)
PX4_EARTH_RADIUS_M = 6_371_000.0
"""PX4's CONSTANTS_RADIUS_OF_EARTH."""
ARDUPILOT_M_PER_DEG = 0.011131884502145034 * 1e7
"""ArduPilot's LOCATION_SCALING_FACTOR (metres per 1e-7 degree), per degree."""
_ARDUPILOT_MIN_LON_SCALE = 0.01  # ArduPilot's longitude_scale() floor (near the poles)


@dataclass(frozen=True, slots=True)
class GeoOrigin:
    """The geodetic position of the local NED frame's origin (the vehicle's EKF/home origin).

    Attributes:
        lat_deg: Latitude, degrees.
        lon_deg: Longitude, degrees.
        alt_m: Altitude, metres, positive up.
    """

    lat_deg: float
    lon_deg: float
    alt_m: float

    def __post_init__(self) -> None:
        if not (
            math.isfinite(self.alt_m)
            and -90.0 <= self.lat_deg <= 90.0
            and -180.0 <= self.lon_deg <= 180.0
        ):
            raise ValueError(f"invalid geodetic origin {self!r}")


def ecef_from_geodetic(lat_deg: float, lon_deg: float, alt_m: float) -> Vec3:
    """Earth-centred, Earth-fixed coordinates of a geodetic point, metres."""
    lat = math.radians(lat_deg)
    lon = math.radians(lon_deg)
    sin_lat = math.sin(lat)
    cos_lat = math.cos(lat)
    n_m = WGS84_A_M / math.sqrt(1.0 - _E2 * sin_lat * sin_lat)  # prime-vertical radius
    return (
        (n_m + alt_m) * cos_lat * math.cos(lon),
        (n_m + alt_m) * cos_lat * math.sin(lon),
        (n_m * (1.0 - _E2) + alt_m) * sin_lat,
    )


def wgs84_to_ned(lat_deg: float, lon_deg: float, alt_m: float, origin: GeoOrigin) -> Vec3:
    """Position of a geodetic point in the local NED tangent plane at ``origin``, metres.

    Args:
        lat_deg: Latitude of the point, degrees.
        lon_deg: Longitude of the point, degrees.
        alt_m: Altitude of the point, metres, positive up (same datum as the origin).
        origin: The local frame's origin.

    Returns:
        ``(north_m, east_m, down_m)``.
    """
    x, y, z = ecef_from_geodetic(lat_deg, lon_deg, alt_m)
    x0, y0, z0 = ecef_from_geodetic(origin.lat_deg, origin.lon_deg, origin.alt_m)
    dx, dy, dz = x - x0, y - y0, z - z0
    lat0 = math.radians(origin.lat_deg)
    lon0 = math.radians(origin.lon_deg)
    sl, cl = math.sin(lat0), math.cos(lat0)
    so, co = math.sin(lon0), math.cos(lon0)
    north_m = -sl * co * dx - sl * so * dy + cl * dz
    east_m = -so * dx + co * dy
    down_m = -cl * co * dx - cl * so * dy - sl * dz
    return (north_m, east_m, down_m)


def _wrap180(deg: float) -> float:
    return (deg + 180.0) % 360.0 - 180.0


def _px4_project(lat_deg: float, lon_deg: float, origin: GeoOrigin) -> tuple[float, float]:
    """PX4 MapProjection::project: azimuthal equidistant on PX4's sphere."""
    lat, d_lon = math.radians(lat_deg), math.radians(_wrap180(lon_deg - origin.lon_deg))
    lat0 = math.radians(origin.lat_deg)
    sin0, cos0 = math.sin(lat0), math.cos(lat0)
    sin_lat, cos_lat, cos_d_lon = math.sin(lat), math.cos(lat), math.cos(d_lon)
    arg = max(-1.0, min(1.0, sin0 * sin_lat + cos0 * cos_lat * cos_d_lon))
    c = math.acos(arg)
    k = c / math.sin(c) if abs(c) > 1e-12 else 1.0
    north = k * (cos0 * sin_lat - sin0 * cos_lat * cos_d_lon) * PX4_EARTH_RADIUS_M
    east = k * cos_lat * math.sin(d_lon) * PX4_EARTH_RADIUS_M
    return north, east


def _px4_reproject(north_m: float, east_m: float, origin: GeoOrigin) -> tuple[float, float]:
    """PX4 MapProjection::reproject, the inverse of `_px4_project`."""
    x, y = north_m / PX4_EARTH_RADIUS_M, east_m / PX4_EARTH_RADIUS_M
    c = math.hypot(x, y)
    if c < 1e-15:
        return origin.lat_deg, origin.lon_deg
    lat0 = math.radians(origin.lat_deg)
    sin0, cos0 = math.sin(lat0), math.cos(lat0)
    sin_c, cos_c = math.sin(c), math.cos(c)
    lat = math.asin(max(-1.0, min(1.0, cos_c * sin0 + x * sin_c * cos0 / c)))
    d_lon = math.atan2(y * sin_c, c * cos0 * cos_c - x * sin0 * sin_c)
    return math.degrees(lat), _wrap180(origin.lon_deg + math.degrees(d_lon))


def _ardupilot_lon_scale(lat_deg: float) -> float:
    return max(_ARDUPILOT_MIN_LON_SCALE, math.cos(math.radians(lat_deg)))


def to_local_ned(
    lat_deg: float, lon_deg: float, alt_m: float, origin: GeoOrigin, frame: LocalFrame
) -> Vec3:
    """Position of a geodetic point in the local NED ``frame`` at ``origin``, metres.

    Args:
        lat_deg: Latitude, degrees.
        lon_deg: Longitude, degrees.
        alt_m: Altitude, metres, positive up (the origin's datum).
        origin: The local frame's origin (the autopilot's EKF origin).
        frame: Whose projection (see the module docstring).

    Returns:
        ``(north_m, east_m, down_m)``.
    """
    if frame == "tangent":
        return wgs84_to_ned(lat_deg, lon_deg, alt_m, origin)
    down = -(alt_m - origin.alt_m)
    if frame == "px4":
        north, east = _px4_project(lat_deg, lon_deg, origin)
        return (north, east, down)
    north = (lat_deg - origin.lat_deg) * ARDUPILOT_M_PER_DEG
    scale = _ardupilot_lon_scale(0.5 * (lat_deg + origin.lat_deg))
    east = _wrap180(lon_deg - origin.lon_deg) * ARDUPILOT_M_PER_DEG * scale
    return (north, east, down)


def from_local_ned(
    north_m: float, east_m: float, down_m: float, origin: GeoOrigin, frame: LocalFrame
) -> Vec3:
    """Geodetic ``(lat_deg, lon_deg, alt_m)`` of a local NED point: the inverse of `to_local_ned`.

    For ``tangent`` the inverse is iterated (three Newton steps on the exact forward map; far
    below a millimetre within 10 km).
    """
    alt = origin.alt_m - down_m
    if frame == "px4":
        lat, lon = _px4_reproject(north_m, east_m, origin)
        return (lat, lon, alt)
    if frame == "ardupilot":
        lat = origin.lat_deg + north_m / ARDUPILOT_M_PER_DEG
        scale = _ardupilot_lon_scale(0.5 * (lat + origin.lat_deg))
        lon = _wrap180(origin.lon_deg + east_m / (ARDUPILOT_M_PER_DEG * scale))
        return (lat, lon, alt)
    lat, lon, alt = from_local_ned(north_m, east_m, down_m, origin, "ardupilot")
    for _ in range(3):
        n, e, d = wgs84_to_ned(lat, lon, alt, origin)
        lat += (north_m - n) / ARDUPILOT_M_PER_DEG
        lon += (east_m - e) / (ARDUPILOT_M_PER_DEG * _ardupilot_lon_scale(lat))
        alt -= down_m - d
    return (lat, _wrap180(lon), alt)


def frame_of_autopilot(autopilot: str) -> LocalFrame:
    """The local frame of an autopilot name (``px4``, ``ardupilot``); ``tangent`` otherwise."""
    if autopilot == "px4":
        return "px4"
    if autopilot == "ardupilot":
        return "ardupilot"
    return "tangent"
