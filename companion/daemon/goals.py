"""The mission's goals in the local NED frame the daemon flies on. Pure.

A local goal is used as written. A geodetic goal needs the vehicle's origin and is mapped with
that autopilot's own projection (`companion.geometry.ned_from_geodetic`): the frame of the
LOCAL_POSITION_NED we fly on. Until the origin is known the goals are not ready.
"""

from __future__ import annotations

import math
from collections.abc import Sequence

from companion.config.mission import GoalEntry
from companion.geodesy import GeoOrigin, frame_of_autopilot
from companion.geometry import ned_from_geodetic
from companion.types import Goal, vec3


def resolve_goals(
    entries: Sequence[GoalEntry], origin: GeoOrigin | None, autopilot: str | None
) -> list[Goal] | None:
    """Every goal in local NED, or None while a geodetic goal waits for the origin.

    Args:
        entries: The mission's goals.
        origin: The vehicle's geodetic origin, None while it has reported none.
        autopilot: The autopilot's name (``px4``, ``ardupilot``), None until it is detected.
    """
    goals: list[Goal] = []
    for g in entries:
        yaw = math.radians(g.yaw_deg)
        if g.pos_ned_m is not None:
            goals.append(Goal(vec3(*g.pos_ned_m), yaw))
            continue
        if origin is None or autopilot is None:
            return None
        assert g.lat_deg is not None and g.lon_deg is not None and g.alt_amsl_m is not None
        frame = frame_of_autopilot(autopilot)
        pos = ned_from_geodetic(g.lat_deg, g.lon_deg, g.alt_amsl_m, origin, frame)
        goals.append(Goal(pos, yaw))
    return goals
