"""The daemon's last word on every command: which setpoint a tick sends, within the limits.

`command_for` turns the state machine's decision and the law's output into the tick's setpoint.
Whatever law flies (the exact paper law asks for ~10 rad/s near obstacles), what goes on the
wire respects `VehicleLimits`. The clips are the laws' own (`companion.control.kernel`). Pure.
"""

from __future__ import annotations

import numpy as np

from companion.control.base import VehicleLimits
from companion.control.kernel import clip_rate, clip_speed
from companion.daemon.machine import Setpoint
from companion.types import ControlOutput, VelocityCommand, vec3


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


def command_for(
    setpoint: Setpoint,
    output: ControlOutput | None,
    limits: VehicleLimits,
    climb_speed_m_s: float,
) -> tuple[VelocityCommand | None, frozenset[str]]:
    """The setpoint a tick sends for the machine's decision, limited, and what was clipped.

    Args:
        setpoint: What the decision says the tick sends.
        output: The law's output this tick; None if the law did not run or its command was not
            finite (then a ``control`` tick hovers: on the tick that enters navigating there
            is no output yet).
        limits: The vehicle's speed and yaw-rate limits.
        climb_speed_m_s: The take-off climb's vertical speed (PX4 climbs on setpoints).

    Returns:
        (command, names of the limits that clipped it); None if the tick sends nothing.
    """
    if setpoint == Setpoint.CONTROL and output is not None:
        return limit_command(output.command, limits)
    if setpoint in (Setpoint.NEUTRAL, Setpoint.CONTROL):
        return VelocityCommand.hover(), frozenset()
    if setpoint == Setpoint.CLIMB:
        return VelocityCommand(vec3(0.0, 0.0, -climb_speed_m_s), 0.0), frozenset()
    return None, frozenset()
