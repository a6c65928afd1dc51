"""The daemon's last word on every command: the vehicle's speed and yaw-rate limits.

Whatever law flies (the exact paper law asks for ~10 rad/s near obstacles), what goes on the
wire respects `VehicleLimits`. The clips are the laws' own (`companion.control.kernel`). Pure.
"""

from __future__ import annotations

import numpy as np

from companion.control.base import VehicleLimits
from companion.control.kernel import clip_rate, clip_speed
from companion.types import VelocityCommand


def limit_command(
    command: VelocityCommand, limits: VehicleLimits
) -> tuple[VelocityCommand, frozenset[str]]:
    """Clip the speed (keeping the direction) and the yaw rate; name what was clipped."""
    ux, uy, uz = command.vel_ned_m_s.tolist()
    ux, uy, uz, _, fast = clip_speed(ux, uy, uz, limits.max_speed_m_s)
    yaw_rate, turning = clip_rate(command.yaw_rate_rad_s, limits.max_yaw_rate_rad_s)
    if not (fast or turning):
        return command, frozenset()
    active = ({"daemon_speed"} if fast else set()) | ({"daemon_yaw_rate"} if turning else set())
    vel = np.array((ux, uy, uz)) if fast else command.vel_ned_m_s
    return VelocityCommand(vel, yaw_rate), frozenset(active)
