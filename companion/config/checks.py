"""Checks the schema cannot express: a mission or scenario that validates but cannot be flown.

Each check returns ``(field_path, reason)`` pairs like the schema's, so ``companion validate``
and ``companion run`` report both kinds the same way:

* a goal inside the safety zone of a static obstacle (the radius plus the vehicle's): the law
  yields outside the zone and the goal is never reached;
* a goal outside the geofence: the geofence failsafe would fire on the way;
* a takeoff height above the geofence's ceiling (the climb would leave it);
* a pose timeout shorter than two periods of the requested pose stream: the pose would be
  stale between two samples and the ``pose_stale`` failsafe fire on a healthy link;
* a scenario whose goal or start is inside a static obstacle's zone (a mission flies from
  wherever the vehicle is, so only the scenario's own goal is checked for it).

Rates of 0 (loop, pose stream, simulation) are refused by the schema itself. Geodetic goals
are checked by the daemon once the vehicle reports its origin: their NED position is not known
before.
"""

from __future__ import annotations

import math
from collections.abc import Sequence

import numpy as np

from companion.config.mission import Mission
from companion.config.scenario import ObstacleConfig, ScenarioConfig, StaticMotion
from companion.errors import ConfigError

__all__ = ["check_mission", "mission_problems", "scenario_problems"]

Problems = list[tuple[str, str]]


def _static_zone_problems(
    where: str,
    pos_ned_m: Sequence[float],
    obstacles: Sequence[tuple[str, ObstacleConfig]],
    vehicle_radius_m: float,
    what: str,
) -> Problems:
    out: Problems = []
    for name, o in obstacles:
        if not isinstance(o.motion, StaticMotion):
            continue
        distance = math.dist(pos_ned_m, o.motion.pos_ned_m)
        zone = o.radius_m + vehicle_radius_m
        if distance <= zone:
            out.append((where, f"{what} is inside the safety zone of static obstacle "
                        f"'{o.id}' ({name}): {distance:.2f} m from its centre, zone radius "
                        f"{zone:.2f} m ({o.radius_m:g} + vehicle {vehicle_radius_m:g})"))
    return out


def mission_problems(mission: Mission) -> Problems:
    """Everything wrong with a schema-valid mission (empty: it can be flown)."""
    cfg = mission.config
    out: Problems = []
    vehicle_radius = cfg.vehicle_radius_m
    if vehicle_radius is None:
        vehicle_radius = mission.scenario.vehicle.radius_m if mission.scenario else 0.0
    obstacles: list[tuple[str, ObstacleConfig]] = []
    if mission.scenario is not None and cfg.obstacles_from != "tracks":
        obstacles += [(f"scenario obstacles[{k}]", o)
                      for k, o in enumerate(mission.scenario.obstacles)]  # fmt: skip
    obstacles += [(f"obstacles[{k}]", o) for k, o in enumerate(cfg.obstacles)]
    fence = cfg.geofence.build() if cfg.geofence is not None else None
    for k, goal in enumerate(mission.goals):
        if goal.pos_ned_m is None:
            continue  # geodetic: needs the vehicle's origin
        where = f"goals[{k}].pos_ned_m" if cfg.goals else "scenario goal.pos_ned_m"
        out += _static_zone_problems(where, goal.pos_ned_m, obstacles, vehicle_radius, "the goal")
        if fence is not None and not fence.contains(np.asarray(goal.pos_ned_m, dtype=float)):
            out.append((where, f"the goal {tuple(goal.pos_ned_m)} is outside the geofence "
                        f"({cfg.geofence.type if cfg.geofence else ''})"))  # fmt: skip
    if cfg.geofence is not None and cfg.takeoff_height_m > cfg.geofence.ceiling_m:
        out.append(("takeoff_height_m", f"{cfg.takeoff_height_m:g} m is above the geofence's "
                    f"ceiling ({cfg.geofence.ceiling_m:g} m above home)"))  # fmt: skip
    pose_period = 1.0 / cfg.control.pose_rate_hz
    if cfg.failsafe.pose_timeout_s < 2.0 * pose_period:
        out.append(("failsafe.pose_timeout_s", f"{cfg.failsafe.pose_timeout_s:g} s is shorter "
                    "than two pose periods at control.pose_rate_hz "
                    f"{cfg.control.pose_rate_hz:g} ({2 * pose_period:g} s): the pose would go "
                    "stale between samples"))  # fmt: skip
    return out


def scenario_problems(scenario: ScenarioConfig) -> Problems:
    """Everything wrong with a schema-valid scenario."""
    obstacles = [(f"obstacles[{k}]", o) for k, o in enumerate(scenario.obstacles)]
    radius = scenario.vehicle.radius_m
    return _static_zone_problems(
        "goal.pos_ned_m", scenario.goal.pos_ned_m, obstacles, radius, "the goal"
    ) + _static_zone_problems(
        "vehicle.start_ned_m", scenario.vehicle.start_ned_m, obstacles, radius, "the start"
    )


def check_mission(mission: Mission) -> Mission:
    """Return ``mission`` if it can be flown.

    Raises:
        ConfigError: listing every problem with its field path.
    """
    problems = mission_problems(mission)
    if problems:
        raise ConfigError(mission.path, problems)
    return mission
