"""Pure geometry of a mission: geodetic goals to local NED, geofences, safety-zone tests."""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from companion.geodesy import GeoOrigin, LocalFrame, to_local_ned
from companion.types import FloatArray, Obstacles, vec3


def ned_from_geodetic(
    lat_deg: float, lon_deg: float, alt_amsl_m: float, origin: GeoOrigin, frame: LocalFrame
) -> FloatArray:
    """Local NED offset of a geodetic point from ``origin`` in the autopilot's ``frame``.

    The pose the daemon flies on is the autopilot's LOCAL_POSITION_NED, so a goal must be
    mapped with that autopilot's own projection (`companion.geodesy`): any other is off by
    ~0.1 % of the distance from the origin (11 cm at 100 m).
    """
    return vec3(*to_local_ned(lat_deg, lon_deg, alt_amsl_m, origin, frame))


@dataclass(frozen=True, slots=True)
class BoxFence:
    """An axis-aligned box in local NED."""

    min_ned_m: tuple[float, float, float]
    max_ned_m: tuple[float, float, float]

    def contains(self, pos_ned_m: FloatArray) -> bool:
        """True if ``pos_ned_m`` is inside (boundary included)."""
        return bool(np.all(pos_ned_m >= self.min_ned_m) and np.all(pos_ned_m <= self.max_ned_m))


@dataclass(frozen=True, slots=True)
class CylinderFence:
    """A vertical cylinder around ``center_ne_m`` between two heights above home."""

    center_ne_m: tuple[float, float]
    radius_m: float
    min_height_m: float
    max_height_m: float

    def contains(self, pos_ned_m: FloatArray) -> bool:
        """True if ``pos_ned_m`` is inside (boundary included)."""
        dn = float(pos_ned_m[0]) - self.center_ne_m[0]
        de = float(pos_ned_m[1]) - self.center_ne_m[1]
        height = -float(pos_ned_m[2])
        return (
            math.hypot(dn, de) <= self.radius_m and self.min_height_m <= height <= self.max_height_m
        )


Geofence = BoxFence | CylinderFence


def zone_containing(pos_ned_m: FloatArray, obstacles: Obstacles) -> str | None:
    """Id of the first obstacle whose safety sphere contains ``pos_ned_m`` (h_i <= 0), or None."""
    if obstacles.count == 0:
        return None
    # Plain floats: for the few obstacles of a flight this beats numpy's per-call overhead,
    # which matters on the 50-200 Hz tick.
    x, y, z = pos_ned_m.tolist()
    for k, ((ox, oy, oz), r) in enumerate(
        zip(obstacles.pos_ned_m.tolist(), obstacles.radius_m.tolist(), strict=True)
    ):
        if (x - ox) ** 2 + (y - oy) ** 2 + (z - oz) ** 2 <= r * r:
            return obstacles.ids[k] if k < len(obstacles.ids) else f"obstacle-{k}"
    return None


def closest_clearance(pos_ned_m: FloatArray, obstacles: Obstacles) -> tuple[str, float] | None:
    """(id, centre distance minus radius) of the closest obstacle, or None without obstacles."""
    if obstacles.count == 0:
        return None
    d = np.linalg.norm(obstacles.pos_ned_m - pos_ned_m, axis=1) - obstacles.radius_m
    k = int(np.argmin(d))
    name = obstacles.ids[k] if k < len(obstacles.ids) else f"obstacle-{k}"
    return name, float(d[k])
