"""Artificial potential field baseline (Khatib 1986, with the obstacles' velocities).

The classic the paper improves on, flown behind the same `ControlLaw` interface, with the same
speed and yaw-rate limits as the default law, for the campaign's comparison. Not a flight law:
the daemon's config does not offer it.

State / inputs / outputs / parameters:
    memory:  none (``None``): the field is a function of the current inputs only.
    inputs:  VehicleState (position, yaw), Obstacles (centres, velocities, radii), Goal.
    outputs: VelocityCommand (NED velocity, yaw rate) and Diagnostics (h_i, limits, phase).
    params:  `APFParams` and `VehicleLimits` (speed and yaw-rate clip).

The command, with e = p - g, n_i = p - o_i, clearance rho_i = |n_i| - R_i and closing speed
c_i = max(0, eta_i . n_i/|n_i|) (how fast the obstacle itself moves toward the vehicle; like
the default's law, the field does not use the measured velocity):
    u_att  = -k_att e, clipped to the cruise speed      (quadratic near the goal, conic far)
    rho0_i = rho0 + t_look c_i                          (a closing obstacle is felt earlier)
    u_rep  = sum_i k_rep (1/rho_i - 1/rho0_i) / rho_i^2 n_i/|n_i|       (rho_i < rho0_i)
    u_vel  = sum_i (1 - rho_i/rho0_i) c_i n_i/|n_i|     (match the obstacle's approach)
    u      = clip(u_att + u_rep + u_vel, v_max)
rho_i is floored at ``min_clearance_m`` (inside a zone the push is the largest the floor
gives, straight out). The heading follows the travel direction above 0.5 m/s and turns to
the goal yaw when slow, like the default's. Known weaknesses, kept because they are the
method's: local minima behind a static obstacle on the goal line (the vehicle stops: "stuck"),
and no model of the vehicle's lag.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from companion.control.base import VehicleLimits, check_params
from companion.control.kernel import clip_rate, clip_speed
from companion.frames import wrap_pi
from companion.types import (
    ControlOutput,
    Diagnostics,
    Goal,
    Obstacles,
    VehicleState,
    VelocityCommand,
)


@dataclass(frozen=True, slots=True)
class APFParams:
    """Parameters of `APFLaw`.

    Attributes:
        k_att_per_s: Attractive gain (u = -k e near the goal).
        cruise_speed_m_s: Clip of the attractive term (the default law's cruise speed).
        k_rep_m3_s: Repulsive gain of Khatib's FIRAS term.
        rho0_m: Influence distance of a zone (clearance) for a static obstacle.
        look_ahead_s: Influence distance added per m/s of closing speed.
        min_clearance_m: Floor of the clearance in the repulsive term.
        yaw_gain_per_s: Heading gain (as the default law's).
        yaw_travel_speed_m_s: Above this speed the nose follows the travel direction.
    """

    k_att_per_s: float = 1.0
    cruise_speed_m_s: float = 2.0
    k_rep_m3_s: float = 0.3
    rho0_m: float = 1.5
    look_ahead_s: float = 1.0
    min_clearance_m: float = 0.05
    yaw_gain_per_s: float = 1.5
    yaw_travel_speed_m_s: float = 0.5

    def __post_init__(self) -> None:
        check_params(
            self,
            positive=("k_att_per_s", "cruise_speed_m_s", "rho0_m", "min_clearance_m"),
            non_negative=("k_rep_m3_s", "look_ahead_s", "yaw_gain_per_s",
                          "yaw_travel_speed_m_s"),
        )  # fmt: skip


def travel_yaw_rate(
    ux: float,
    uy: float,
    speed: float,
    state: VehicleState,
    goal: Goal,
    *,
    gain_per_s: float,
    travel_speed_m_s: float,
    max_rate_rad_s: float,
) -> tuple[float, bool]:
    """The default's heading rule for the baselines: nose along travel when fast, else goal yaw.

    Returns:
        (yaw rate, True if it was clipped to ``max_rate_rad_s``).
    """
    target = math.atan2(uy, ux) if speed > travel_speed_m_s else float(goal.yaw_rad)
    return clip_rate(gain_per_s * wrap_pi(target - float(state.yaw_rad)), max_rate_rad_s)


class APFLaw:
    """Khatib-style potential field with velocity-aware repulsion (see the module docstring)."""

    name = "apf"

    def __init__(self, params: APFParams | None = None, limits: VehicleLimits | None = None):
        """Build the law (defaults: `APFParams()`, `VehicleLimits()`)."""
        self.params = params or APFParams()
        self.limits = limits or VehicleLimits()

    def initial_memory(self, state: VehicleState, goal: Goal) -> None:
        """No memory."""
        return None

    def step(
        self,
        memory: None,
        state: VehicleState,
        obstacles: Obstacles,
        goal: Goal,
        dt_s: float,
    ) -> tuple[ControlOutput, None]:
        """Evaluate the field once (see `ControlLaw.step`)."""
        prm = self.params
        p = np.asarray(state.pos_ned_m, np.float64).tolist()
        g = np.asarray(goal.pos_ned_m, np.float64).tolist()
        ux, uy, uz, _, _ = clip_speed(
            -prm.k_att_per_s * (p[0] - g[0]),
            -prm.k_att_per_s * (p[1] - g[1]),
            -prm.k_att_per_s * (p[2] - g[2]),
            prm.cruise_speed_m_s,
        )
        op = np.asarray(obstacles.pos_ned_m, np.float64).tolist()
        ov = np.asarray(obstacles.vel_ned_m_s, np.float64).tolist()
        rad = np.asarray(obstacles.radius_m, np.float64).tolist()
        h = []
        for (ox, oy, oz), (ex, ey, ez), r in zip(op, ov, rad, strict=True):
            nx, ny, nz = p[0] - ox, p[1] - oy, p[2] - oz
            dist = math.sqrt(nx * nx + ny * ny + nz * nz)
            h.append(dist * dist - r * r)
            if dist < 1e-9:
                continue
            nx, ny, nz = nx / dist, ny / dist, nz / dist
            closing = max(0.0, ex * nx + ey * ny + ez * nz)
            rho0 = prm.rho0_m + prm.look_ahead_s * closing
            rho = max(dist - r, prm.min_clearance_m)
            if rho >= rho0:
                continue
            k = prm.k_rep_m3_s * (1.0 / rho - 1.0 / rho0) / (rho * rho)
            k += (1.0 - rho / rho0) * closing
            ux, uy, uz = ux + k * nx, uy + k * ny, uz + k * nz
        limits = set()
        ux, uy, uz, speed, clipped = clip_speed(ux, uy, uz, self.limits.max_speed_m_s)
        if clipped:
            limits.add("speed")
        rate, clipped = travel_yaw_rate(
            ux, uy, speed, state, goal, gain_per_s=prm.yaw_gain_per_s,
            travel_speed_m_s=prm.yaw_travel_speed_m_s,
            max_rate_rad_s=self.limits.max_yaw_rate_rad_s,
        )  # fmt: skip
        if clipped:
            limits.add("yaw_rate")
        if not math.isfinite(ux + uy + uz + rate):
            ux, uy, uz, rate = 0.0, 0.0, 0.0, 0.0
            limits.add("numeric_fallback")
        out = ControlOutput(
            VelocityCommand(np.array((ux, uy, uz)), rate),
            Diagnostics(math.nan, np.array(h), limits_active=frozenset(limits), phase="navigate"),
        )
        return out, None
