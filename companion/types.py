"""Frozen value types shared by every layer.

Every physical field carries its frame and unit in its name (``pos_ned_m``,
``yaw_rate_rad_s``). NED is North-East-Down, SI units and radians throughout;
conversion to wire units happens only in the MAVLink and Zenoh codecs.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
import numpy.typing as npt

FloatArray = npt.NDArray[np.float64]


def vec3(x: float, y: float, z: float) -> FloatArray:
    """Return a fresh float64 3-vector."""
    return np.array((x, y, z), dtype=np.float64)


@dataclass(frozen=True, slots=True)
class VehicleState:
    """What the controller knows about the vehicle at one instant.

    Attributes:
        pos_ned_m: Position in the local NED frame, metres, shape (3,).
        vel_ned_m_s: Measured velocity in NED, m/s, shape (3,).
        yaw_rad: Heading, from North toward East, radians.
    """

    pos_ned_m: FloatArray
    vel_ned_m_s: FloatArray
    yaw_rad: float


@dataclass(frozen=True, slots=True)
class Goal:
    """A navigation goal.

    Attributes:
        pos_ned_m: Goal position in NED, metres, shape (3,).
        yaw_rad: Desired heading at the goal (the paper's goal-frame rotation).
    """

    pos_ned_m: FloatArray
    yaw_rad: float = 0.0


@dataclass(frozen=True, slots=True)
class Obstacles:
    """Moving spherical obstacles, stacked for vectorised laws.

    Attributes:
        pos_ned_m: Centres in NED, metres, shape (m, 3).
        vel_ned_m_s: Velocities in NED, m/s, shape (m, 3).
        radius_m: Safety-sphere radii, metres, shape (m,).
        ids: One identifier per obstacle (for logs and diagnostics).
    """

    pos_ned_m: FloatArray
    vel_ned_m_s: FloatArray
    radius_m: FloatArray
    ids: tuple[str, ...] = ()

    @property
    def count(self) -> int:
        """Number of obstacles."""
        return int(self.radius_m.shape[0])

    @staticmethod
    def empty() -> Obstacles:
        """Return a set of zero obstacles."""
        return Obstacles(np.zeros((0, 3)), np.zeros((0, 3)), np.zeros(0), ())


@dataclass(frozen=True, slots=True)
class VelocityCommand:
    """A velocity + yaw-rate setpoint, the only thing sent to the autopilot.

    Attributes:
        vel_ned_m_s: Commanded velocity in NED, m/s, shape (3,).
        yaw_rate_rad_s: Commanded heading rate, rad/s (0 holds heading).
    """

    vel_ned_m_s: FloatArray
    yaw_rate_rad_s: float

    @staticmethod
    def hover() -> VelocityCommand:
        """Zero velocity, hold heading."""
        return VelocityCommand(np.zeros(3), 0.0)


@dataclass(frozen=True, slots=True)
class Diagnostics:
    """What a control law reports about one evaluation (pure data, for logs).

    Attributes:
        v1: Value of the Lyapunov function V1 (nan where undefined).
        h: Barrier values h_i = |p - o_i|^2 - R_i^2 per obstacle, m^2, shape (m,).
        alpha_star_rad: Desired heading angle alpha* (paper law) or nan.
        theta_star_rad: Desired path pitch theta* (paper law) or nan.
        limits_active: Names of the limits and fallbacks that changed the command.
        phase: Short name of the law's regime (e.g. ``navigate``, ``captured``, ``escape``).
    """

    v1: float
    h: FloatArray
    alpha_star_rad: float = float("nan")
    theta_star_rad: float = float("nan")
    limits_active: frozenset[str] = field(default_factory=frozenset)
    phase: str = "navigate"


@dataclass(frozen=True, slots=True)
class ControlOutput:
    """A command and the diagnostics of the evaluation that produced it."""

    command: VelocityCommand
    diagnostics: Diagnostics


@dataclass(frozen=True, slots=True)
class ObstacleSnapshot:
    """Obstacles at one instant.

    Attributes:
        obstacles: Positions, velocities and radii (NED, SI).
        fresh: False if the source's data is too old to trust (a failsafe input).
        scenario_t_s: The scripted clock at this instant (nan for live sources).
    """

    obstacles: Obstacles
    fresh: bool = True
    scenario_t_s: float = float("nan")
