"""Scripted obstacle motion: pure functions of time, shared by the simulator and sitl_mock.

Each motion model answers ``state_at(t_s) -> (pos_ned_m, vel_ned_m_s)`` exactly (closed form,
no integration), so the simulator, the mock vehicle's ground truth and the daemon's scripted
obstacles agree to the last bit at the same instant.
"""

from __future__ import annotations

import itertools
import math
from collections.abc import Sequence
from dataclasses import dataclass
from typing import Protocol

import numpy as np

from companion.types import FloatArray, Obstacles, vec3


class Motion(Protocol):
    """A closed-form trajectory of an obstacle centre."""

    def state_at(self, t_s: float) -> tuple[FloatArray, FloatArray]:
        """Return (position NED m, velocity NED m/s) at time ``t_s`` after scenario start."""
        ...


@dataclass(frozen=True, slots=True)
class Static:
    """An obstacle that does not move."""

    pos_ned_m: tuple[float, float, float]

    def state_at(self, t_s: float) -> tuple[FloatArray, FloatArray]:
        """See `Motion.state_at`."""
        return vec3(*self.pos_ned_m), np.zeros(3)

    def state_lists(self, t_s: float) -> tuple[list[float], list[float]]:
        """`state_at` as plain float lists (the simulator's fast path, the same bits)."""
        return list(self.pos_ned_m), [0.0, 0.0, 0.0]


@dataclass(frozen=True, slots=True)
class Linear:
    """Constant velocity from a start point."""

    start_ned_m: tuple[float, float, float]
    vel_ned_m_s: tuple[float, float, float]

    def state_at(self, t_s: float) -> tuple[FloatArray, FloatArray]:
        """See `Motion.state_at`."""
        pos, vel = self.state_lists(t_s)
        return np.array(pos, dtype=np.float64), np.array(vel, dtype=np.float64)

    def state_lists(self, t_s: float) -> tuple[list[float], list[float]]:
        """`state_at` as plain float lists (the simulator's fast path, the same bits)."""
        (x, y, z), (vx, vy, vz) = self.start_ned_m, self.vel_ned_m_s
        return [x + vx * t_s, y + vy * t_s, z + vz * t_s], [vx, vy, vz]


@dataclass(frozen=True, slots=True)
class Unicycle:
    """The paper's model (1) with constant speed, yaw rate and path pitch.

    With a non-zero yaw rate this is a helix (a horizontal circle when pitch is 0), the motion of
    the virtual obstacles in the paper's experiments (v = 0.3 m/s, r = 0.65 rad/s and
    v = 0.5 m/s, r = 1 rad/s).
    """

    start_ned_m: tuple[float, float, float]
    heading_rad: float
    speed_m_s: float
    yaw_rate_rad_s: float = 0.0
    pitch_rad: float = 0.0

    def state_at(self, t_s: float) -> tuple[FloatArray, FloatArray]:
        """See `Motion.state_at`."""
        v_h = self.speed_m_s * math.cos(self.pitch_rad)
        v_d = -self.speed_m_s * math.sin(self.pitch_rad)
        psi0, r = self.heading_rad, self.yaw_rate_rad_s
        psi = psi0 + r * t_s
        if abs(r) < 1e-9:
            dn, de = v_h * math.cos(psi0) * t_s, v_h * math.sin(psi0) * t_s
        else:
            dn = v_h / r * (math.sin(psi) - math.sin(psi0))
            de = -v_h / r * (math.cos(psi) - math.cos(psi0))
        x0, y0, z0 = self.start_ned_m
        pos = vec3(x0 + dn, y0 + de, z0 + v_d * t_s)
        vel = vec3(v_h * math.cos(psi), v_h * math.sin(psi), v_d)
        return pos, vel


@dataclass(frozen=True, slots=True)
class Circle:
    """Uniform motion on a horizontal circle.

    Attributes:
        center_ned_m: Circle centre.
        radius_m: Circle radius.
        speed_m_s: Tangential speed (positive: counter-clockwise seen from above, i.e. N to W).
        phase_rad: Angle of the start point from North, toward East.
    """

    center_ned_m: tuple[float, float, float]
    radius_m: float
    speed_m_s: float
    phase_rad: float = 0.0

    def state_at(self, t_s: float) -> tuple[FloatArray, FloatArray]:
        """See `Motion.state_at`."""
        pos, vel = self.state_lists(t_s)
        return np.array(pos, dtype=np.float64), np.array(vel, dtype=np.float64)

    def state_lists(self, t_s: float) -> tuple[list[float], list[float]]:
        """`state_at` as plain float lists (the simulator's fast path, the same bits)."""
        omega = self.speed_m_s / self.radius_m if self.radius_m > 0 else 0.0
        ang = self.phase_rad + omega * t_s
        cx, cy, cz = self.center_ned_m
        c, s = math.cos(ang), math.sin(ang)
        pos = [cx + self.radius_m * c, cy + self.radius_m * s, cz]
        return pos, [-self.radius_m * omega * s, self.radius_m * omega * c, 0.0]


@dataclass(frozen=True, slots=True)
class Waypoints:
    """Straight legs between points at constant speed; ping-pong or loop at the end.

    Attributes:
        points_ned_m: At least two points.
        speed_m_s: Speed along every leg (> 0).
        loop: If true, the last point connects back to the first; otherwise the path is
            flown back and forth.
    """

    points_ned_m: tuple[tuple[float, float, float], ...]
    speed_m_s: float
    loop: bool = False

    def state_at(self, t_s: float) -> tuple[FloatArray, FloatArray]:
        """See `Motion.state_at`."""
        pts = [vec3(*p) for p in self.points_ned_m]
        if self.loop:
            pts.append(pts[0])
        else:
            pts = pts + pts[-2::-1]
        legs = [(a, b, float(np.linalg.norm(b - a))) for a, b in itertools.pairwise(pts)]
        total = sum(length for _, _, length in legs)
        if total <= 0.0 or self.speed_m_s <= 0.0:
            return pts[0].copy(), np.zeros(3)
        s = (self.speed_m_s * t_s) % total
        for a, b, length in legs:
            if s <= length and length > 0.0:
                direction = (b - a) / length
                return a + direction * s, direction * self.speed_m_s
            s -= length
        a, b, length = legs[-1]
        return b.copy(), (b - a) / max(length, 1e-12) * self.speed_m_s


@dataclass(frozen=True, slots=True)
class ScriptedObstacle:
    """A spherical obstacle whose centre follows a scripted motion."""

    id: str
    radius_m: float
    motion: Motion


def obstacles_at(scripted: Sequence[ScriptedObstacle], t_s: float) -> Obstacles:
    """Stack the states of scripted obstacles at time ``t_s`` into an `Obstacles` value."""
    if not scripted:
        return Obstacles.empty()
    states = [o.motion.state_at(t_s) for o in scripted]
    return Obstacles(
        pos_ned_m=np.array([s[0] for s in states]),
        vel_ned_m_s=np.array([s[1] for s in states]),
        radius_m=np.array([o.radius_m for o in scripted], dtype=np.float64),
        ids=tuple(o.id for o in scripted),
    )
