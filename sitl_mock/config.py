"""Configuration of one mock vehicle (frozen; built by the CLI and tests, reads no files)."""

from __future__ import annotations

import hashlib
import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import Literal

from companion.scenario import ScriptedObstacle
from sitl_mock.dynamics import PERSONALITY_DYNAMICS, DynamicsParams
from sitl_mock.faults import FaultConfig
from sitl_mock.flightstack import StackConfig
from sitl_mock.groundtruth import GoalSpec
from sitl_mock.obstacle_publisher import TrackPublishConfig
from sitl_mock.params import ARDUPILOT_PARAMS, PX4_PARAMS
from sitl_mock.scenario_clock import ClockMode
from sitl_mock.scenario_loader import MockScenario

Autopilot = Literal["px4", "ardupilot"]
Address = tuple[str, int]


PERSONALITY = DynamicsParams()
"""Marks `MockConfig.dynamics` as not given: the personality's own response is used."""


@dataclass(frozen=True, slots=True)
class MockConfig:
    """Everything that defines one mock vehicle run.

    Attributes:
        autopilot: Personality, ``px4`` or ``ardupilot``.
        system_id: MAVLink system id of the vehicle (component id is always 1, the autopilot).
        udp_listen: Address the UDP socket binds (port 0: pick a free one, see ``udp_port``).
        udp_targets: Where telemetry is sent (PX4 SITL habit: 127.0.0.1:14540). Every peer that
            sends to the mock is added as a target as well, as real autopilots answer the last
            sender.
        tcp_listen: Address of the TCP server, or None for no TCP (port 0: pick a free one).
        physics_rate_hz: Fixed physics rate (sim time).
        speed_factor: Sim seconds per wall second (1.0: real time, the default).
        home_lat_deg: Home latitude (PX4 SITL's default home).
        home_lon_deg: Home longitude.
        home_alt_amsl_m: Home altitude above mean sea level.
        start_pos_ned_m: Where the vehicle rests at start (z = 0 is the ground at home).
        start_yaw_rad: Initial heading.
        dynamics: Point-mass parameters (default `PERSONALITY`: the personality's response,
            `sitl_mock.dynamics.PERSONALITY_DYNAMICS`).
        stack: Flight-stack knobs that are not autopilot parameters.
        params: Autopilot parameter overrides (name -> value), applied at start.
        wind_ned_m_s: Constant wind.
        wind_gust_std_m_s: Standard deviation of a slowly varying gust added to the wind.
        pos_noise_std_m: Gaussian noise on the *reported* position (the truth stays exact).
        faults: Link faults.
        seed: Seed of the noise and gust RNG.
        signing_key: 32-byte MAVLink 2 signing key; with it unsigned/badly signed input is dropped.
        stream_rates_hz: Overrides of the default stream rates (message id -> Hz, 0 disables).
        ekf_origin_delay_s: ArduPilot only: LOCAL_POSITION_NED is withheld this long after boot
            (the real EKF needs ~40 s in SITL; 0 by default to keep tests fast).
        obstacles: Scripted obstacles for the ground-truth clearances.
        goal: Goal for the ground-truth arrival time.
        scenario_name: Name copied into the report.
        scenario_t0_s: Sim time at which the obstacles' script clock reads zero (``boot``).
        scenario_clock: ``boot`` (default: script time runs from mock start, shifted by
            ``scenario_t0_s``) or ``at-start`` (obstacles held at their t = 0 state until the
            vehicle is first airborne within ``scenario_start_tolerance_m`` of
            ``scenario_start_ned_m``) or ``world`` (script time 0 at the UTC instant
            ``world_epoch_utc_ns``, shared with a fleet's other mocks and its world publisher;
            see `sitl_mock.scenario_clock`).
        world_epoch_utc_ns: ``world`` only: UTC (ns since the epoch) of script time 0.
        scenario_start_ned_m: The scenario's start position in the air (set by
            `with_scenario`), needed by ``at-start``.
        scenario_start_tolerance_m: How close to the start position starts the clock.
        trajectory_rate_hz: Sampling rate of the report's trajectory.
        report_path: Where ``stop()`` writes the JSON flight report (None: not written).
        prearm_failure: If set, arming is refused with this reason until cleared.
        vehicle_radius_m: The vehicle radius included in the ``obstacles`` radii (scenario files
            inflate them by it): clearances use the inflated radii, published tracks the object
            alone (the receiver adds its own vehicle radius).
        tracks: Publish the obstacles' true states as tracks over Zenoh
            (`sitl_mock.obstacle_publisher`); None (default): no Zenoh session at all.
    """

    autopilot: Autopilot = "px4"
    system_id: int = 1
    udp_listen: Address = ("127.0.0.1", 14580)
    udp_targets: tuple[Address, ...] = (("127.0.0.1", 14540),)
    tcp_listen: Address | None = None
    physics_rate_hz: float = 100.0
    speed_factor: float = 1.0
    home_lat_deg: float = 47.397742
    home_lon_deg: float = 8.545594
    home_alt_amsl_m: float = 488.0
    start_pos_ned_m: tuple[float, float, float] = (0.0, 0.0, 0.0)
    start_yaw_rad: float = 0.0
    dynamics: DynamicsParams = PERSONALITY
    stack: StackConfig = field(default_factory=StackConfig)
    params: Mapping[str, float] = field(default_factory=dict)
    wind_ned_m_s: tuple[float, float, float] = (0.0, 0.0, 0.0)
    wind_gust_std_m_s: float = 0.0
    pos_noise_std_m: float = 0.0
    faults: FaultConfig = field(default_factory=FaultConfig)
    seed: int = 0
    signing_key: bytes | None = None
    stream_rates_hz: Mapping[int, float] = field(default_factory=dict)
    ekf_origin_delay_s: float = 0.0
    obstacles: Sequence[ScriptedObstacle] = ()
    goal: GoalSpec | None = None
    scenario_name: str | None = None
    scenario_t0_s: float = 0.0
    scenario_clock: ClockMode = "boot"
    world_epoch_utc_ns: int | None = None
    scenario_start_ned_m: tuple[float, float, float] | None = None
    scenario_start_tolerance_m: float = 0.5
    trajectory_rate_hz: float = 10.0
    report_path: Path | None = None
    prearm_failure: str | None = None
    vehicle_radius_m: float = 0.0
    tracks: TrackPublishConfig | None = None

    def __post_init__(self) -> None:
        if self.autopilot not in ("px4", "ardupilot"):
            raise ValueError(f"autopilot must be px4 or ardupilot, got {self.autopilot!r}")
        if self.dynamics is PERSONALITY:
            object.__setattr__(self, "dynamics", PERSONALITY_DYNAMICS[self.autopilot])
        if not 1 <= self.system_id <= 255:
            raise ValueError(f"system_id must be in 1..255, got {self.system_id}")
        for name in ("physics_rate_hz", "speed_factor", "trajectory_rate_hz"):
            value = getattr(self, name)
            if not (math.isfinite(value) and value > 0.0):
                raise ValueError(f"{name} must be finite and > 0, got {value}")
        if self.physics_rate_hz > 1000.0:
            raise ValueError("physics_rate_hz above 1000 Hz is not supported")
        if not (math.isfinite(self.vehicle_radius_m) and self.vehicle_radius_m >= 0.0):
            raise ValueError(
                f"vehicle_radius_m must be finite and >= 0, got {self.vehicle_radius_m}"
            )
        if self.scenario_clock not in ("boot", "at-start", "world"):
            raise ValueError(
                f"scenario_clock must be boot, at-start or world, got {self.scenario_clock!r}"
            )
        if self.scenario_clock != "boot" and self.scenario_t0_s != 0.0:
            raise ValueError(
                f"scenario_clock {self.scenario_clock} sets t0 itself: scenario_t0_s must be 0"
            )
        if (self.scenario_clock == "world") != (self.world_epoch_utc_ns is not None):
            raise ValueError("scenario_clock world needs world_epoch_utc_ns (and only it does)")
        if self.scenario_clock == "world" and self.speed_factor != 1.0:
            raise ValueError("scenario_clock world runs in real time (speed_factor 1): it is UTC")
        if not (
            math.isfinite(self.scenario_start_tolerance_m) and self.scenario_start_tolerance_m > 0
        ):
            raise ValueError("scenario_start_tolerance_m must be finite and > 0")
        if self.signing_key is not None and len(self.signing_key) != 32:
            raise ValueError("signing_key must be exactly 32 bytes")
        if not (-90.0 <= self.home_lat_deg <= 90.0 and -180.0 <= self.home_lon_deg <= 180.0):
            raise ValueError("home latitude/longitude out of range")
        table = PX4_PARAMS if self.autopilot == "px4" else ARDUPILOT_PARAMS
        known = {name for name, _, _ in table}
        for name, value in self.params.items():
            if name not in known:
                raise ValueError(f"unknown {self.autopilot} parameter {name!r}")
            if not math.isfinite(value):
                raise ValueError(f"parameter {name} must be finite, got {value}")

    def with_scenario(self, scenario: MockScenario) -> MockConfig:
        """Return a copy that starts, measures and reports against ``scenario``."""
        return replace(
            self,
            start_pos_ned_m=tuple(float(v) for v in scenario.start_pos_ned_m),  # type: ignore[arg-type]
            start_yaw_rad=scenario.start_yaw_rad,
            scenario_start_ned_m=(
                float(scenario.start_ne_m[0]),
                float(scenario.start_ne_m[1]),
                float(scenario.start_alt_ned_m),
            ),
            obstacles=scenario.obstacles,
            goal=scenario.goal,
            scenario_name=scenario.name,
            vehicle_radius_m=scenario.vehicle_radius_m,
        )


def read_signing_key(path: str | Path) -> bytes:
    """Read a signing key file: 32 raw bytes, 64 hex digits, or a passphrase (SHA-256 of it).

    The passphrase rule matches MAVProxy's ``signing setup`` so one file can serve both.
    """
    raw = Path(path).read_bytes()
    if len(raw) == 32:
        return raw
    text = raw.decode("utf-8", errors="strict").strip()
    if len(text) == 64:
        try:
            return bytes.fromhex(text)
        except ValueError:
            pass
    if not text:
        raise ValueError(f"signing key file {path} is empty")
    return hashlib.sha256(text.encode("utf-8")).digest()
