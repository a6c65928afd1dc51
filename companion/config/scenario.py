"""The scenario file: vehicle start and limits, goal(s), scripted obstacles, simulation settings.

The same file drives ``companion sim`` (offline closed loop), ``sitl_mock`` (ground-truth
obstacles) and ``companion demo``. Angles are degrees in YAML (``_deg``) and radians inside.
"""

from __future__ import annotations

import math
from pathlib import Path
from typing import Annotated, Literal

from pydantic import Field, model_validator

from companion import sim
from companion.config import Strict, load
from companion.config.controller import ControllerConfig
from companion.control.base import VehicleLimits
from companion.control.keepin import KeepIn
from companion.scenario import Circle, Linear, Motion, ScriptedObstacle, Static, Unicycle, Waypoints
from companion.types import Goal, vec3

Vec3 = tuple[float, float, float]
PositiveFloat = Annotated[float, Field(gt=0)]


class StaticMotion(Strict):
    """An obstacle that does not move."""

    type: Literal["static"]
    pos_ned_m: Vec3

    def build(self) -> Motion:
        """Return the pure motion model."""
        return Static(self.pos_ned_m)


class LinearMotion(Strict):
    """Constant velocity from a start point."""

    type: Literal["linear"]
    start_ned_m: Vec3
    vel_ned_m_s: Vec3

    def build(self) -> Motion:
        """Return the pure motion model."""
        return Linear(self.start_ned_m, self.vel_ned_m_s)


class CircleMotion(Strict):
    """Uniform motion on a horizontal circle (positive speed: North toward East)."""

    type: Literal["circle"]
    center_ned_m: Vec3
    radius_m: PositiveFloat
    speed_m_s: float = Field(ge=-50, le=50)
    phase_deg: float = 0.0

    def build(self) -> Motion:
        """Return the pure motion model."""
        return Circle(
            self.center_ned_m, self.radius_m, self.speed_m_s, math.radians(self.phase_deg)
        )


class UnicycleMotion(Strict):
    """The paper's model (1) at constant speed, yaw rate and path pitch (experiment obstacles)."""

    type: Literal["unicycle"]
    start_ned_m: Vec3
    heading_deg: float = 0.0
    speed_m_s: float = Field(ge=0, le=50)
    yaw_rate_rad_s: float = Field(default=0.0, ge=-10, le=10)
    pitch_deg: float = Field(default=0.0, ge=-90, le=90)

    def build(self) -> Motion:
        """Return the pure motion model."""
        return Unicycle(
            self.start_ned_m,
            math.radians(self.heading_deg),
            self.speed_m_s,
            self.yaw_rate_rad_s,
            math.radians(self.pitch_deg),
        )


class WaypointsMotion(Strict):
    """Straight legs at constant speed, back and forth (or looping)."""

    type: Literal["waypoints"]
    points_ned_m: list[Vec3] = Field(min_length=2)
    speed_m_s: PositiveFloat = Field(le=50)
    loop: bool = False

    def build(self) -> Motion:
        """Return the pure motion model."""
        return Waypoints(tuple(self.points_ned_m), self.speed_m_s, self.loop)


MotionConfig = Annotated[
    StaticMotion | LinearMotion | CircleMotion | UnicycleMotion | WaypointsMotion,
    Field(discriminator="type"),
]


class ObstacleConfig(Strict):
    """A scripted spherical obstacle."""

    id: str = Field(min_length=1, max_length=64)
    radius_m: PositiveFloat = Field(le=100)
    motion: MotionConfig

    def build(self) -> ScriptedObstacle:
        """Return the pure scripted obstacle."""
        return ScriptedObstacle(self.id, self.radius_m, self.motion.build())


class LimitsConfig(Strict):
    """Vehicle limits (see `VehicleLimits`)."""

    max_speed_m_s: PositiveFloat = Field(default=3.0, le=30)
    max_accel_m_s2: PositiveFloat = Field(default=3.0, le=30)
    max_yaw_rate_rad_s: PositiveFloat = Field(default=1.5, le=10)
    max_pitch_rate_rad_s: PositiveFloat = Field(default=1.5, le=10)
    tau_s: PositiveFloat = Field(default=0.4, le=5)

    def build(self) -> VehicleLimits:
        """Return the pure limits value."""
        return VehicleLimits(**self.model_dump())


class VehicleConfig(Strict):
    """Where the vehicle starts and what it can do."""

    start_ned_m: Vec3
    start_yaw_deg: float = 0.0
    radius_m: float = Field(
        default=0.0,
        ge=0,
        le=10,
        description="the vehicle's own radius, added to every obstacle's safety radius",
    )
    min_height_m: float | None = Field(
        default=None,
        ge=0.0,
        le=500.0,
        description=(
            "lowest height above home (NED z = 0) the default law may fly; null (the default): "
            "no floor in the simulation, free space like the paper's; a mission flying this "
            "scenario takes it unless it sets its own vehicle.min_height_m (else 1 m)"
        ),
    )
    limits: LimitsConfig = LimitsConfig()


class GoalConfig(Strict):
    """A goal: NED position, yaw at arrival, arrival tolerance."""

    pos_ned_m: Vec3
    yaw_deg: float = 0.0
    tolerance_m: PositiveFloat = Field(default=0.2, le=100)

    def build(self) -> Goal:
        """Return the pure goal value."""
        return Goal(vec3(*self.pos_ned_m), math.radians(self.yaw_deg))


class SimConfig(Strict):
    """Offline simulation settings (``companion sim``).

    Attributes:
        plant: ``lagged`` (first-order velocity response with the vehicle's ``tau_s`` and
            acceleration limit, like a real autopilot) or ``kinematic`` (the paper's model).
        duration_s: Stop after this simulated time if the goal is not reached.
        control_rate_hz: Rate of the law; the command is held between ticks.
        substeps: Integration steps per control tick (clearance is checked at each).
        hold_s: Keep flying this long after arrival (obstacles crossing the goal).
    """

    plant: Literal["kinematic", "lagged"] = "lagged"
    duration_s: PositiveFloat = Field(default=60.0, le=3600)
    control_rate_hz: PositiveFloat = Field(default=50.0, le=1000)
    substeps: int = Field(default=4, ge=1, le=100)
    hold_s: float = Field(default=0.0, ge=0, le=3600)

    def build(
        self,
        limits: VehicleLimits,
        tolerance_m: float,
        record: bool = True,
        keep_in: KeepIn | None = None,
    ) -> sim.SimConfig:
        """Return the simulator's own config for a vehicle with ``limits``.

        ``keep_in``: limits whose crossings the simulation reports (the law's own are its own).
        """
        plant: sim.Plant = (
            sim.LaggedPlant.from_limits(limits) if self.plant == "lagged" else sim.KinematicPlant()
        )
        return sim.SimConfig(
            plant=plant,
            control_rate_hz=self.control_rate_hz,
            substeps=self.substeps,
            max_duration_s=self.duration_s,
            arrive_tolerance_m=tolerance_m,
            hold_s=self.hold_s,
            record=record,
            keep_in=keep_in,
        )


class ScenarioConfig(Strict):
    """A whole scenario file."""

    version: Literal[1] = 1
    name: str = Field(min_length=1, max_length=128)
    description: str = ""
    vehicle: VehicleConfig
    goal: GoalConfig
    obstacles: list[ObstacleConfig] = Field(default_factory=list, max_length=1000)
    controller: ControllerConfig = Field(default_factory=ControllerConfig)
    sim: SimConfig = SimConfig()

    @model_validator(mode="after")
    def _unique_ids(self) -> ScenarioConfig:
        ids = [o.id for o in self.obstacles]
        dupes = sorted({i for i in ids if ids.count(i) > 1})
        if dupes:
            raise ValueError(f"obstacle ids must be unique, repeated: {', '.join(dupes)}")
        return self

    @model_validator(mode="after")
    def _goal_above_the_floor(self) -> ScenarioConfig:
        floor = self.vehicle.min_height_m
        if floor is None or self.controller.law != "default":
            return self
        lowest = floor + self.controller.safety.keep_in_margin_m - self.goal.tolerance_m
        if -self.goal.pos_ned_m[2] < lowest:
            raise ValueError(
                f"the goal is {-self.goal.pos_ned_m[2]:g} m above home, below where the default "
                f"law flies: vehicle.min_height_m {floor:g} + controller.safety.keep_in_margin_m "
                f"{self.controller.safety.keep_in_margin_m:g} - goal.tolerance_m"
            )
        return self

    def keep_in(self) -> KeepIn | None:
        """The keep-in limits: ``vehicle.min_height_m`` if set, else None."""
        floor = self.vehicle.min_height_m
        return None if floor is None else KeepIn.floor(floor)

    def scripted_obstacles(self) -> list[ScriptedObstacle]:
        """Return the obstacles as pure scripted obstacles, radii inflated by the vehicle's."""
        return [
            ScriptedObstacle(o.id, o.radius_m + self.vehicle.radius_m, o.motion.build())
            for o in self.obstacles
        ]


def load_scenario(path: str | Path) -> ScenarioConfig:
    """Read and validate a scenario YAML file.

    Raises:
        ConfigError: with the path and reason of every bad field.
    """
    return load(ScenarioConfig, path)
