"""The mission file: how the daemon connects, engages, flies its goals and fails safe.

A mission names a scenario file for its obstacles and vehicle limits (``scenario:``, a path
relative to the mission file) and may list inline obstacles too; its goals default to the
scenario's goal. ``obstacles_from`` picks where the controller's obstacles come from:
``scripted`` (default: the scenario's and the inline ones), ``tracks`` (only live tracks over
Zenoh, configured by the ``zenoh:`` and ``tracks:`` sections; the scenario's obstacles are then
NOT used, or they would be counted twice) or ``both``. Angles are degrees in YAML (``_deg``)
and radians inside; every duration is seconds, every distance metres. Examples:
``configs/missions/sec41_px4.yaml``, ``configs/missions/sec41_tracks_px4.yaml`` (tracks).
"""

from __future__ import annotations

from pathlib import Path
from typing import Annotated, Any, ClassVar, Literal

from pydantic import Field, field_validator, model_validator

from companion.commands import FailsafeActions, SafeAction
from companion.config import Strict, read_yaml, validate
from companion.config.controller import ControllerConfig
from companion.config.scenario import LimitsConfig, ObstacleConfig, ScenarioConfig, load_scenario
from companion.config.service import FlightLogsConfig, LogConfig
from companion.config.tracks import TracksConfig, ZenohConfig
from companion.control.base import ControlLaw, VehicleLimits
from companion.control.keepin import KeepIn
from companion.errors import ConfigError
from companion.geometry import BoxFence, CylinderFence
from companion.ident import IdentParams, ResponseModel
from companion.mavlink.ardupilot import ARDUPILOT
from companion.mavlink.flavour import Flavour, check_safe_mode
from companion.mavlink.px4 import PX4
from companion.mavlink.url import LinkUrl, parse_url
from companion.timing import MAX_EARLY_FRACTION

ObstaclesFrom = Literal["scripted", "tracks", "both"]
Backend = Literal["pymavlink", "mavsdk"]
PositiveFloat = Annotated[float, Field(gt=0)]
Vec3 = tuple[float, float, float]


class SigningConfig(Strict):
    """MAVLink 2 signing: sign everything, accept only packets signed with the same key."""

    key_file: str = Field(
        description="32-byte key as 64 hex digits (or 32 raw bytes); mode 600, owned by the daemon"
    )
    timestamp_file: str | None = Field(
        default=None,
        description=(
            "where the last signing timestamp is kept across restarts; null: "
            "$STATE_DIRECTORY/signing.timestamp under systemd, else <key_file>.timestamp"
        ),
    )
    link_id: int = Field(default=0, ge=0, le=255, description="our link id in each signature")


class ConnectionConfig(Strict):
    """The MAVLink link."""

    url: str = Field(default="udpin:127.0.0.1:14540", description="udpin/udpout/tcp/serial URL")
    backend: Backend = Field(
        default="pymavlink",
        description=(
            "the vehicle backend: pymavlink (default) or mavsdk (PX4 only, MAVSDK embedded in "
            "the daemon)"
        ),
    )
    system_id: int | None = Field(
        default=None, ge=1, le=255, description="our system id; null adopts the vehicle's"
    )
    vehicle_system_id: int | None = Field(
        default=None,
        ge=1,
        le=255,
        description="fly only the autopilot with this system id; null: the first autopilot heard",
    )
    connect_timeout_s: PositiveFloat | None = Field(
        default=30.0, description="give up if no autopilot heartbeat arrives (null: wait forever)"
    )
    signing: SigningConfig | None = Field(default=None, description="MAVLink 2 signing (off)")
    reconnect_initial_s: PositiveFloat = Field(
        default=0.25, le=60.0, description="first wait before reopening a lost TCP / serial link"
    )
    reconnect_max_s: PositiveFloat = Field(
        default=5.0, le=300.0, description="longest wait between reopen attempts (doubling)"
    )

    @model_validator(mode="after")
    def _backoff_ordered(self) -> ConnectionConfig:
        if self.reconnect_max_s < self.reconnect_initial_s:
            raise ValueError("reconnect_max_s must be at least reconnect_initial_s")
        return self

    @model_validator(mode="after")
    def _backend_supports(self) -> ConnectionConfig:
        if self.backend == "mavsdk" and self.signing is not None:
            # Checked here so the error names both fields; MAVSDK 4.1 has no signing API.
            raise ValueError(
                "backend mavsdk cannot sign (MAVSDK has no MAVLink signing API): "
                "use backend pymavlink with signing, or remove signing"
            )
        return self

    @field_validator("url")
    @classmethod
    def _valid_url(cls, value: str) -> str:
        parse_url(value)
        return value

    def link_url(self) -> LinkUrl:
        """The parsed URL."""
        return parse_url(self.url)


class ControlConfig(Strict):
    """The control loop (the law itself is the ``controller:`` section)."""

    rate_hz: PositiveFloat = Field(default=50.0, le=1000.0)
    pose_rate_hz: PositiveFloat = Field(
        default=50.0, le=1000.0, description="LOCAL_POSITION_NED and ATTITUDE rate to request"
    )
    climb_speed_m_s: PositiveFloat = Field(
        default=1.0, le=5.0, description="vertical speed of a PX4 takeoff by setpoints"
    )
    phase_lock: bool = Field(
        default=True,
        description=(
            "shift the tick grid (at most 5 % of a period per tick) so each tick runs just "
            "after a pose arrives, when the pose rate is the loop rate or a whole multiple of "
            "it and steady; the loop stays fixed-rate and never waits for a pose"
        ),
    )
    early_wake: bool = Field(
        default=True,
        description=(
            "start a tick as soon as a fresh pose (position and attitude both newer than the "
            "last tick's) is in, if its deadline is at most early_wake_window of a period "
            "away; never twice per deadline, never later than the deadline, never sooner than "
            "(1 - early_wake_window) of a period after the previous tick; without poses the "
            "loop ticks on its deadlines"
        ),
    )
    early_wake_window: float = Field(
        default=0.2,
        gt=0.0,
        le=MAX_EARLY_FRACTION,
        description="how early a tick may start, as a fraction of the period",
    )
    setpoint: Literal["velocity", "position_velocity"] = Field(
        default="position_velocity",
        description=(
            "velocity: velocity + yaw rate only; position_velocity: also a position (where the "
            "vehicle is now, plus setpoint_lookahead_s of the command), so that PX4 holds the "
            "last position target when the setpoints stop instead of flying the last velocity"
        ),
    )
    hold_goal_position: bool = Field(
        default=True,
        description=(
            "position_velocity while holding with no obstacle near and the safety filter idle: "
            "the setpoint's position is the goal (at most 0.5 m from the vehicle), so the "
            "autopilot's own position loop helps hold it"
        ),
    )
    setpoint_lookahead_s: float = Field(
        default=0.0,
        ge=0.0,
        le=1.0,
        description="how far ahead along the command the position of a position_velocity "
        "setpoint lies",
    )


class GoalEntry(Strict):
    """One goal: either ``pos_ned_m`` (local NED) or ``lat_deg``/``lon_deg``/``alt_amsl_m``.

    A geodetic goal is converted to local NED with the vehicle's origin (GPS_GLOBAL_ORIGIN)
    once the vehicle reports it.
    """

    pos_ned_m: Vec3 | None = None
    lat_deg: float | None = Field(default=None, ge=-90.0, le=90.0)
    lon_deg: float | None = Field(default=None, ge=-180.0, le=180.0)
    alt_amsl_m: float | None = Field(default=None, ge=-500.0, le=10000.0)
    yaw_deg: float = 0.0
    tolerance_m: PositiveFloat | None = Field(default=None, le=100.0)

    @model_validator(mode="after")
    def _one_form(self) -> GoalEntry:
        geo = (self.lat_deg, self.lon_deg, self.alt_amsl_m)
        if self.pos_ned_m is not None:
            if any(v is not None for v in geo):
                raise ValueError("give pos_ned_m or lat_deg/lon_deg/alt_amsl_m, not both")
        elif any(v is None for v in geo):
            raise ValueError("give pos_ned_m, or all of lat_deg, lon_deg and alt_amsl_m")
        return self

    @property
    def geodetic(self) -> bool:
        """True for a lat/lon/alt goal."""
        return self.pos_ned_m is None


class _ActionModes(Strict):
    """The autopilot mode each safe action commands."""

    _flavour: ClassVar[Flavour]

    @field_validator("hold", "land", "rtl", check_fields=False)
    @classmethod
    def _no_stick_mode(cls, value: str) -> str:
        return check_safe_mode(cls._flavour, value)

    def names(self) -> dict[str, str]:
        """Action -> mode name."""
        return self.model_dump()


class Px4ActionModes(_ActionModes):
    """PX4: Hold is autonomous already (AUTO.LOITER ignores the sticks)."""

    _flavour: ClassVar[Flavour] = PX4
    hold: str = "AUTO.LOITER"
    land: str = "AUTO.LAND"
    rtl: str = "AUTO.RTL"


class ArduPilotActionModes(_ActionModes):
    """ArduCopter: hold is BRAKE (LOITER flies the sticks: an idle throttle descends)."""

    _flavour: ClassVar[Flavour] = ARDUPILOT
    hold: str = "BRAKE"
    land: str = "LAND"
    rtl: str = "RTL"


class ActionModesConfig(Strict):
    """Per autopilot, the mode of each safe action (stick modes are refused)."""

    px4: Px4ActionModes = Px4ActionModes()
    ardupilot: ArduPilotActionModes = ArduPilotActionModes()

    def for_autopilot(self) -> dict[str, dict[str, str]]:
        """``{"px4": {action: mode}, "ardupilot": {...}}``."""
        return {"px4": self.px4.names(), "ardupilot": self.ardupilot.names()}


class FailsafeConfig(Strict):
    """Freshness limits and what to do when one is broken."""

    pose_timeout_s: PositiveFloat = Field(default=0.3, le=10.0)
    # MAVLink's usual 5 s: the pose timeout is the fast liveness check; this one guards our
    # knowledge of the mode and must not trip on a couple of lost 1 Hz heartbeats.
    heartbeat_timeout_s: PositiveFloat = Field(default=5.0, le=60.0)
    overrun_streak: int = Field(default=5, ge=1, le=1000)
    # The state machine's own frozen dataclass, validated field by field (one definition).
    actions: FailsafeActions = Field(default_factory=FailsafeActions)
    on_stop: SafeAction = Field(default="hold", description="commanded on SIGINT/SIGTERM")
    modes: ActionModesConfig = ActionModesConfig()
    min_height_margin_m: PositiveFloat = Field(
        default=0.5,
        le=100.0,
        description="how far below vehicle.min_height_m the min_height failsafe fires",
    )
    max_setpoint_loss_s: PositiveFloat | None = Field(
        default=1.0,
        le=60.0,
        description=(
            "longest the autopilot may fly on after our setpoints stop (GUID_TIMEOUT, "
            "COM_OF_LOSS_T): checked before engaging, refused if larger; null: no check"
        ),
    )


class BoxFenceConfig(Strict):
    """An axis-aligned box in local NED."""

    type: Literal["box"]
    min_ned_m: Vec3
    max_ned_m: Vec3

    @model_validator(mode="after")
    def _ordered(self) -> BoxFenceConfig:
        if any(lo >= hi for lo, hi in zip(self.min_ned_m, self.max_ned_m, strict=True)):
            raise ValueError("min_ned_m must be below max_ned_m on every axis")
        return self

    def build(self) -> BoxFence:
        """The pure fence."""
        return BoxFence(self.min_ned_m, self.max_ned_m)

    @property
    def ceiling_m(self) -> float:
        """The highest height above home inside the fence."""
        return -self.min_ned_m[2]


class CylinderFenceConfig(Strict):
    """A vertical cylinder between two heights above home."""

    type: Literal["cylinder"]
    center_ne_m: tuple[float, float] = (0.0, 0.0)
    radius_m: PositiveFloat
    min_height_m: float = -1.0
    max_height_m: PositiveFloat

    @model_validator(mode="after")
    def _ordered(self) -> CylinderFenceConfig:
        if self.min_height_m >= self.max_height_m:
            raise ValueError("min_height_m must be below max_height_m")
        return self

    def build(self) -> CylinderFence:
        """The pure fence."""
        return CylinderFence(self.center_ne_m, self.radius_m, self.min_height_m, self.max_height_m)

    @property
    def ceiling_m(self) -> float:
        """The highest height above home inside the fence."""
        return self.max_height_m


GeofenceConfig = Annotated[BoxFenceConfig | CylinderFenceConfig, Field(discriminator="type")]


class IdentificationConfig(Strict):
    """Identification of the autopilot's velocity response in flight (`companion.ident`)."""

    enabled: bool = Field(
        default=True,
        description=(
            "fit tau and the command delay from the flight; once confident the safety filter "
            "assumes the slower of the configured and the identified tau (never faster)"
        ),
    )
    predict_delay: bool = Field(
        default=True, description="predict the state forward by the identified command delay"
    )
    lead_goal: bool = Field(
        default=True,
        description=(
            "once identified, the law sees the goal moved back by tau times the velocity: its "
            "goal term acts on where the vehicle coasts to (no overshoot or ringing at the goal)"
        ),
    )
    warn_ratio: float = Field(
        default=1.5,
        ge=1.0,
        le=10.0,
        description="warn once when the identified tau exceeds this times the configured",
    )
    max_delay_s: float = Field(default=0.4, ge=0.0, le=1.0, description="largest delay fitted")
    memory_s: PositiveFloat = Field(
        default=60.0, le=3600.0, description="half-life of the fit, in seconds of excited flight"
    )

    correct_drift: bool = Field(
        default=True,
        description=(
            "navigating or holding with no obstacle near and the safety filter idle, take the "
            "drift of the autopilot's position estimate beyond its velocity estimate off the "
            "command (PX4 SIH: its velocity estimate is up to 0.9 m/s off for seconds)"
        ),
    )
    drift_min_clearance_m: float = Field(
        default=2.0, ge=0.0, le=100.0,
        description="no drift correction with an obstacle surface closer than this",
    )  # fmt: skip
    max_drift_correction_m_s: float = Field(
        default=1.0, gt=0.0, le=5.0, description="largest drift correction (norm)"
    )

    def build(self, configured_tau_s: float) -> ResponseModel:
        """The daemon's `ResponseModel` for a filter configured with ``configured_tau_s``."""
        block = IdentParams().block_s
        params = IdentParams(max_delay_s=self.max_delay_s, memory_blocks=self.memory_s / block)
        return ResponseModel(
            configured_tau_s,
            params,
            predict_delay=self.predict_delay,
            warn_ratio=self.warn_ratio,
            enabled=self.enabled,
            lead_goal=self.lead_goal,
        )


class VehicleConfig(Strict):
    """The vehicle's own keep-in limits."""

    min_height_m: float = Field(
        default=1.0, ge=0.0, le=500.0, description="lowest height above home the law may fly"
    )


class MissionConfig(Strict):
    """A whole mission file."""

    version: Literal[1] = 1
    name: str = Field(default="mission", min_length=1, max_length=128)
    connection: ConnectionConfig = ConnectionConfig()
    autopilot: Literal["auto", "px4", "ardupilot"] = "auto"
    control: ControlConfig = ControlConfig()
    controller: ControllerConfig | None = Field(
        default=None, description="the law and its parameters; null: the scenario's, else default"
    )
    scenario: str | None = Field(default=None, description="scenario file, relative to this file")
    obstacles: list[ObstacleConfig] = Field(default_factory=list, max_length=1000)
    obstacle_clock: Literal["vehicle", "daemon"] = Field(
        default="vehicle",
        description="scripted obstacles' t=0: the vehicle's boot, or the daemon's start",
    )
    obstacle_t0_s: float = Field(
        default=0.0, ge=0.0, description="clock reading at which the obstacle scripts start"
    )
    limits: LimitsConfig | None = None
    vehicle_radius_m: float | None = Field(default=None, ge=0.0, le=10.0)
    vehicle: VehicleConfig = VehicleConfig()
    identification: IdentificationConfig = IdentificationConfig()
    engagement: Literal["wait", "auto"] = "wait"
    takeoff_height_m: PositiveFloat = Field(default=2.5, le=500.0)
    goals: list[GoalEntry] = Field(default_factory=list, max_length=1000)
    arrival_tolerance_m: PositiveFloat = Field(default=0.2, le=100.0)
    end_action: SafeAction = "hold"
    failsafe: FailsafeConfig = FailsafeConfig()
    geofence: GeofenceConfig | None = None
    flight_log: str | None = Field(default=None, description="per-tick CSV path")
    obstacles_from: ObstaclesFrom = Field(
        default="scripted",
        description="scripted (scenario + inline obstacles), tracks (Zenoh only) or both",
    )
    zenoh: ZenohConfig = ZenohConfig()
    tracks: TracksConfig = TracksConfig()
    # Running as a service (companion/config/service.py).
    log: LogConfig = LogConfig()
    flight_logs: FlightLogsConfig = FlightLogsConfig()
    status_socket: str | None = Field(
        default=None,
        description="status socket path; null: $RUNTIME_DIRECTORY/status.sock under systemd",
    )

    @model_validator(mode="after")
    def _backend_autopilot(self) -> MissionConfig:
        if self.connection.backend == "mavsdk" and self.autopilot == "ardupilot":
            raise ValueError(
                "connection.backend mavsdk flies PX4 only (autopilot: ardupilot needs backend "
                "pymavlink)"
            )
        return self


def _resolve(base: Path, path: str) -> Path:
    p = Path(path)
    return p if p.is_absolute() else base / p


class Mission:
    """A validated mission with its scenario loaded and paths resolved.

    Attributes:
        config: The mission file's model.
        scenario: The scenario it names (None if it names none).
        path: The mission file.
    """

    def __init__(self, config: MissionConfig, scenario: ScenarioConfig | None, path: str) -> None:
        self.config = config
        self.scenario = scenario
        self.path = path

    @property
    def goals(self) -> list[GoalEntry]:
        """The goals: the mission's, else the scenario's."""
        if self.config.goals:
            return list(self.config.goals)
        assert self.scenario is not None  # checked by load_mission
        g = self.scenario.goal
        return [GoalEntry(pos_ned_m=g.pos_ned_m, yaw_deg=g.yaw_deg, tolerance_m=g.tolerance_m)]

    @property
    def controller(self) -> ControllerConfig:
        """The control law section: the mission's, else the scenario's, else the defaults."""
        if self.config.controller is not None:
            return self.config.controller
        if self.scenario is not None:
            return self.scenario.controller
        return ControllerConfig()

    @property
    def min_height_m(self) -> float:
        """The minimum height above home: the mission's, else the scenario's, else 1 m.

        The mission's ``vehicle.min_height_m`` if the file sets it, else the scenario's (the
        paper's indoor experiments fly 1 m up: their scenarios say 0.5 m), else the default.
        The law's floor and any failsafe on it must use this one value.
        """
        vehicle = self.config.vehicle
        if "min_height_m" in vehicle.model_fields_set or self.scenario is None:
            return vehicle.min_height_m
        scenario_floor = self.scenario.vehicle.min_height_m
        return vehicle.min_height_m if scenario_floor is None else scenario_floor

    def keep_in(self) -> KeepIn:
        """The keep-in limits: `min_height_m` and the ``geofence``, if any."""
        keep_in = KeepIn.floor(self.min_height_m)
        fence = self.config.geofence
        if isinstance(fence, BoxFenceConfig):
            keep_in = keep_in & KeepIn.box(fence.min_ned_m, fence.max_ned_m)
        elif isinstance(fence, CylinderFenceConfig):
            keep_in = keep_in & KeepIn.vertical_cylinder(
                fence.center_ne_m, fence.radius_m, fence.min_height_m, fence.max_height_m
            )
        return keep_in

    def build_law(self, limits: VehicleLimits) -> ControlLaw[Any]:
        """The daemon's control law: the ``controller`` section's, for a vehicle with ``limits``.

        The default law's filter keeps the vehicle inside `keep_in` (a margin inside it). Unless
        the section sets ``backend``, plain Python: the daemon does not load numba (~100 MB
        resident) for a saving of ~0.2 % of a core at 50 Hz (README, Benchmarks).

        Raises:
            DependencyError: ``backend: compiled`` and numba is not importable.
        """
        return self.controller.build(limits, default_backend="python", keep_in=self.keep_in())

    def tolerances_m(self) -> tuple[float, ...]:
        """Arrival tolerance of each goal."""
        return tuple(g.tolerance_m or self.config.arrival_tolerance_m for g in self.goals)


def mission_from_dict(data: dict[str, object], source: str, base_dir: Path) -> Mission:
    """Validate a mission mapping; load the scenario it names relative to ``base_dir``.

    Raises:
        ConfigError: naming every bad field (``scenario`` errors name the scenario file).
    """
    cfg = validate(MissionConfig, data, source)
    if cfg.obstacles_from == "tracks" and cfg.obstacles:
        # Inline obstacles are scripted: with tracks only they would be silently ignored.
        raise ConfigError(
            source,
            [("obstacles", "inline obstacles are scripted but obstacles_from is tracks "
              "(use obstacles_from: both, or remove them)")],
        )  # fmt: skip
    scenario = None
    if cfg.scenario is not None:
        scen_path = _resolve(base_dir, cfg.scenario)
        if not scen_path.is_file():
            raise ConfigError(source, [("scenario", f"no such file: {scen_path}")])
        scenario = load_scenario(scen_path)
    if not cfg.goals and scenario is None:
        raise ConfigError(source, [("goals", "give at least one goal, or a scenario with a goal")])
    mission = Mission(cfg, scenario, source)
    problems = _unreachable_goals(mission)
    if problems:
        raise ConfigError(source, problems)
    return mission


def _unreachable_goals(mission: Mission) -> list[tuple[str, str]]:
    """Local goals the default law cannot reach: outside its keep-in limits, less the margin."""
    controller = mission.controller
    if controller.law != "default":
        return []  # only the default law's filter enforces the keep-in limits
    margin = controller.safety.keep_in_margin_m
    try:
        inner = mission.keep_in().shrunk(margin)
    except ValueError as exc:
        return [("geofence", f"{exc} (controller.safety.keep_in_margin_m)")]
    out = []
    for i, (goal, tol) in enumerate(zip(mission.goals, mission.tolerances_m(), strict=True)):
        if goal.pos_ned_m is None:
            continue  # geodetic: needs the vehicle's origin, known in flight only
        where = f"goals[{i}].pos_ned_m" if mission.config.goals else "scenario goal"
        for group, dist in inner.margins_m(list(goal.pos_ned_m)).items():
            if dist >= -tol:
                continue
            if group == "floor":
                limit = f"below vehicle.min_height_m {mission.min_height_m:g} +"
            else:
                limit = "outside the geofence less"
            out.append((
                where,
                f"{-dist:.2f} m {limit} controller.safety.keep_in_margin_m {margin:g}, where "
                f"the default law cannot fly (the goal's tolerance is {tol:g} m)",
            ))  # fmt: skip
    return out


def load_mission(path: str | Path) -> Mission:
    """Read and validate a mission YAML file.

    Raises:
        ConfigError: with the path and reason of every bad field.
    """
    p = Path(path)
    return mission_from_dict(read_yaml(p), str(p), p.parent)
