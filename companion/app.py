"""Composition root of the daemon: builds every part from a mission, runs them, shuts down.

Data flows one way: vehicle link (bytes -> codec -> `estimate.fold`) -> tick: obstacles +
estimate -> control law -> `daemon.observe` -> state machine -> `daemon.limits.command_for` ->
vehicle link (setpoint, commands). The pure parts live in `companion.daemon` (goals, observation,
machine, command), the track chores in `companion.tracks.chores`; this module wires them. The
tick of the fixed-rate loop is the only place that sends setpoints. One TaskGroup owns the
long-lived tasks (``control-loop``, ``stop-watch``); signal handlers only set flags. One
AsyncExitStack undoes start-up in reverse: on a stop the loop ends first, then the configured
safe action is commanded if the daemon was in control, then the flight log is flushed and the
links closed (MAVLink, then Zenoh).

Obstacles come from the mission's ``obstacles_from``: the scripted ones, live tracks over Zenoh
(`companion.tracks.chores.TrackChores`, opened in `Daemon.run` on the running loop), or both.
With tracks the tick also runs the track chores after the setpoint went out: our own state and
a telemetry summary published (rate-limited, non-blocking), silent sources and the counters
logged.

Side work never stops the loop: the flight log, the status callback and the track chores run
after the setpoint went out, and an error in one of them is counted (`DaemonReport.side_errors`)
and logged at most once per 5 s per kind; the flight log itself stops writing on a full disk and
says so once.
"""

from __future__ import annotations

import asyncio
import contextlib
import logging
import math
import os
import signal
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from companion.commands import AutopilotTraits, State
from companion.config.mission import Mission
from companion.config.service import status_socket_path
from companion.control.base import ControlLaw, VehicleLimits
from companion.control.holonomic import HolonomicMemory, KernelLaw
from companion.control.safety import filter_tau_s, set_filter_tau
from companion.daemon.goals import resolve_goals
from companion.daemon.limits import command_for
from companion.daemon.machine import (
    Decision,
    Machine,
    MachineParams,
    Memory,
    Observation,
    Setpoint,
)
from companion.daemon.observe import Freshness, LinkView, observe
from companion.daemon.obstacles import (
    CombinedSource,
    ObstacleSource,
    ScriptedSource,
    UnavailableSource,
)
from companion.daemon.preflight import PreflightCheck
from companion.errors import CompanionError, ConfigError, LinkError
from companion.estimate import Estimate
from companion.flightlog import FlightLog, TickRecord
from companion.flights import FlightRecorder
from companion.geodesy import GeoOrigin
from companion.geometry import (
    Geofence,
    closest_clearance,
)
from companion.ident import (
    EstimateDrift,
    drift_correction,
    hold_position,
    obstacle_free,
)
from companion.loop import FixedRateLoop
from companion.mavlink.link import Backoff
from companion.mavlink.signing import (
    SigningError,
    SigningSetup,
    default_timestamp_path,
    load_key,
)
from companion.mavlink.vehicle import MavlinkVehicle
from companion.ratelimit import RateLimitedLogger
from companion.scenario import ScriptedObstacle
from companion.service.sdnotify import Notifier
from companion.service.status import StatusServer
from companion.service.systemd import ServiceNotify, status_text
from companion.timing import (
    LATE_POSE_WAIT_FRACTION,
    EarlyWake,
    PhaseLock,
    PhaseLockParams,
    TickTiming,
)
from companion.tracks.chores import TrackChores, format_counters
from companion.tracks.zenoh_io import TelemetryValue, TrackLayer
from companion.types import (
    ControlOutput,
    FloatArray,
    Goal,
    Obstacles,
    ObstacleSnapshot,
    VehicleState,
    VelocityCommand,
)
from companion.vehiclelink import VehicleLink

logger = logging.getLogger(__name__)

HOLD_POSITION_MAX_OFFSET_M = 0.5
"""A holding setpoint's position lies at most this far from the vehicle (on PX4 its position
gain, 0.95 1/s, adds at most 0.48 m/s to the law's command)."""

_LINK_LOG_PERIOD_S = 10.0
"""How often the MAVLink counters are logged at INFO, when something was dropped since."""
_LINK_DROPS = (
    "bad_data", "rejected", "foreign", "duplicate", "reordered", "out_of_bounds", "reboots",
    "unsigned", "bad_signature", "replayed", "disconnects",
)  # fmt: skip
"""The counters whose change is worth a log line."""


@dataclass(frozen=True, slots=True)
class DaemonStatus:
    """A snapshot for progress displays (the demo's live line).

    Attributes:
        t_s: Seconds since the daemon started.
        state: Daemon state.
        mode: Autopilot mode name ('' before detection).
        goal_index: Current goal.
        goal_distance_m: Distance to the current goal (nan without pose).
        closest: (obstacle id, clearance m) of the closest obstacle, or None.
        reason: Why the daemon is in failsafe / yielded ('' otherwise).
    """

    t_s: float
    state: State
    mode: str
    goal_index: int
    goal_distance_m: float
    closest: tuple[str, float] | None
    reason: str


@dataclass(slots=True)
class DaemonReport:
    """What the daemon did, returned by `Daemon.run`."""

    final_state: State = State.CONNECTING
    reason: str = ""
    states: list[tuple[float, str]] = field(default_factory=list)
    ticks: int = 0
    overruns: int = 0
    late_max_s: float = 0.0
    early_ticks: int = 0
    """Ticks that started before their deadline on a fresh pose (``control.early_wake``)."""
    setpoints_sent: int = 0
    bad_messages: int = 0
    stop_action_sent: bool = False
    log_rows: int = 0
    log_path: str | None = None
    log_error: str | None = None
    """Why the flight log stopped writing mid-flight (None: it did not)."""
    tracks: dict[str, Any] | None = None
    """Final track-layer counters (`Daemon.track_counters`), None without tracks."""
    link: dict[str, int] = field(default_factory=dict)
    """Final MAVLink counters (`VehicleLink.counters`)."""
    side_errors: dict[str, int] = field(default_factory=dict)
    """Errors of the tick's side work (flight log, status, tracks) by kind: counted, not fatal."""


def _fence(mission: Mission) -> Geofence | None:
    g = mission.config.geofence
    return g.build() if g is not None else None


def mission_limits(mission: Mission) -> VehicleLimits:
    """The vehicle limits: the mission's, else the scenario's, else the defaults."""
    if mission.config.limits is not None:
        return mission.config.limits.build()
    if mission.scenario is not None:
        return mission.scenario.vehicle.limits.build()
    return VehicleLimits()


def mission_vehicle_radius(mission: Mission) -> float:
    """The vehicle radius added to every obstacle: the mission's, else the scenario's, else 0."""
    radius = mission.config.vehicle_radius_m
    if radius is None:
        radius = mission.scenario.vehicle.radius_m if mission.scenario is not None else 0.0
    return radius


def mission_obstacles(mission: Mission) -> list[ScriptedObstacle]:
    """Scripted obstacles: the scenario's plus the mission's inline ones, radii inflated.

    Empty with ``obstacles_from: tracks`` (the scenario's obstacles then arrive as tracks, and
    using both would count them twice).
    """
    if mission.config.obstacles_from == "tracks":
        return []
    radius = mission_vehicle_radius(mission)
    configs = list(mission.scenario.obstacles) if mission.scenario is not None else []
    configs += mission.config.obstacles
    return [ScriptedObstacle(o.id, o.radius_m + radius, o.motion.build()) for o in configs]


def mission_signing(mission: Mission) -> SigningSetup | None:
    """The signing key and timestamp file of ``connection.signing`` (None: signing off).

    Relative paths are relative to the mission file.

    Raises:
        ConfigError: the key file is unreadable, not private, or not a key (the field's path).
    """
    sc = mission.config.connection.signing
    if sc is None:
        return None
    base = Path(mission.path).parent
    key_path = Path(sc.key_file) if Path(sc.key_file).is_absolute() else base / sc.key_file
    try:
        key = load_key(key_path)
    except SigningError as exc:
        raise ConfigError(mission.path, [("connection.signing.key_file", str(exc))]) from exc
    if sc.timestamp_file is None:
        ts_path = default_timestamp_path(key_path)
    else:
        ts = Path(sc.timestamp_file)
        ts_path = ts if ts.is_absolute() else base / ts
    return SigningSetup(key, ts_path, sc.link_id)


def mavlink_vehicle(
    mission: Mission, clock: Callable[[], float] = time.monotonic
) -> MavlinkVehicle:
    """The pymavlink `VehicleLink` a mission describes.

    Raises:
        ConfigError: the signing key cannot be used.
    """
    cfg = mission.config
    conn = cfg.connection
    return MavlinkVehicle(
        conn.link_url(),
        expected=None if cfg.autopilot == "auto" else cfg.autopilot,
        system_id=conn.system_id,
        pose_rate_hz=cfg.control.pose_rate_hz,
        # Geodetic goals need the origin, and so do wgs84 tracks without a configured one.
        want_origin=any(g.geodetic for g in mission.goals)
        or (cfg.obstacles_from != "scripted" and cfg.tracks.geo_origin is None),
        vehicle_system_id=conn.vehicle_system_id,
        signing=mission_signing(mission),
        backoff=Backoff(conn.reconnect_initial_s, conn.reconnect_max_s),
        clock=clock,
        action_modes=cfg.failsafe.modes.for_autopilot(),
    )


def mission_vehicle(mission: Mission, clock: Callable[[], float] = time.monotonic) -> VehicleLink:
    """The `VehicleLink` of ``connection.backend``: pymavlink, or MAVSDK (embedded).

    Raises:
        ConfigError: the signing key cannot be used (pymavlink).
    """
    cfg = mission.config
    if cfg.connection.backend == "pymavlink":
        return mavlink_vehicle(mission, clock)
    from companion.mavsdk_backend.vehicle import MavsdkVehicle

    c = cfg.connection
    return MavsdkVehicle(
        c.link_url(),
        expected=None if cfg.autopilot == "auto" else cfg.autopilot,
        system_id=c.system_id,
        pose_rate_hz=cfg.control.pose_rate_hz,
        vehicle_system_id=c.vehicle_system_id,
        # The loop's overrun streak, in time: a stalled loop stops MAVSDK's re-send that soon.
        silence_after_s=cfg.failsafe.overrun_streak / cfg.control.rate_hz,
        clock=clock,
        action_modes=cfg.failsafe.modes.for_autopilot(),
    )


def _control_loop(mission: Mission, clock: Callable[[], float]) -> FixedRateLoop:
    """The fixed-rate loop of ``control:`` (phase lock and early wake as configured)."""
    c = mission.config.control
    period_s = 1.0 / c.rate_hz
    early = EarlyWake(period_s, c.early_wake_window) if c.early_wake else None
    lock = None
    if c.phase_lock:
        # With early wake the on-time pose starts the tick at once, so the deadline can sit
        # further after the usual arrival: the offset is how long a tick waits for a late pose.
        params = (
            PhaseLockParams(offset_s=LATE_POSE_WAIT_FRACTION * early.window_s)
            if early is not None
            else PhaseLockParams()
        )
        lock = PhaseLock(period_s, params)
    return FixedRateLoop(c.rate_hz, clock, phase_lock=lock, early_wake=early)


@dataclass(frozen=True, slots=True)
class _Tick:
    """What one tick saw, decided and sent: the input of its side work."""

    timing: TickTiming
    before: Memory
    decision: Decision
    obs: Observation
    snap: ObstacleSnapshot
    goals: list[Goal] | None
    goal: Goal | None
    vstate: VehicleState | None
    output: ControlOutput | None
    command: VelocityCommand | None
    clipped: frozenset[str]
    sent_s: float


class Daemon:
    """The companion daemon for one mission.

    Args:
        mission: The validated mission.
        law: The control law (built from the mission's ``controller`` section if omitted).
        obstacles: The obstacle source (if omitted: the mission's ``obstacles_from``; a track
            layer is opened by `run`).
        vehicle: The vehicle link (``connection.backend`` on the mission's URL if omitted).
        clock: Monotonic clock.
        on_status: Called at about 10 Hz from the tick with a `DaemonStatus` (must not block).
        notifier: The systemd notify socket (`run_daemon` passes the environment's; default:
            none).
    """

    def __init__(
        self,
        mission: Mission,
        *,
        law: ControlLaw[Any] | None = None,
        obstacles: ObstacleSource | None = None,
        vehicle: VehicleLink | None = None,
        clock: Callable[[], float] = time.monotonic,
        on_status: Callable[[DaemonStatus], None] | None = None,
        notifier: Notifier | None = None,
    ) -> None:
        cfg = mission.config
        self.mission = mission
        self._clock = clock
        self._start_s = clock()
        self.limits = mission_limits(mission)
        self.law: ControlLaw[Any] = law or mission.build_law(self.limits)
        # Identification of the autopilot's response: the filter's model and the delay the
        # state is predicted over (configured until confident, never faster than configured).
        configured_tau = filter_tau_s(self.law)
        self.response = cfg.identification.build(
            self.limits.tau_s if configured_tau is None else configured_tau
        )
        self._applied_tau_s = self.response.model.tau_s
        # The autopilot's position estimate against its velocity estimate (the hold's drift).
        self._drift = EstimateDrift()
        self._drift_pose_s = math.nan
        # Set by a holding tick with no obstacle that matters: the setpoint's position is it.
        self._hold_goal_ned_m: FloatArray | None = None
        self._next_ident_s = -math.inf
        self._ident_warned = False
        self._scripted = mission_obstacles(mission)
        # With tracks the live part is plugged in by `run` (it needs the running loop).
        self._wants_tracks = obstacles is None and cfg.obstacles_from != "scripted"
        self.obstacles: ObstacleSource = obstacles or (
            UnavailableSource()
            if self._wants_tracks
            else ScriptedSource(self._scripted, self._scenario_time)
        )
        self._track_chores: TrackChores | None = None
        self.vehicle: VehicleLink = vehicle or mission_vehicle(mission, clock)
        self._on_status = on_status
        self.loop = _control_loop(mission, clock)
        # What the last tick used: a pose is fresh for the next one once both parts are newer
        # and from one sample (stamps within half a pose period, at least their 1 ms grain).
        self._used_pose_rx_s = -math.inf
        self._used_attitude_rx_s = -math.inf
        self._pose_skew_s = max(0.001, 0.5 / cfg.control.pose_rate_hz)
        if self.loop.early_wake is not None:
            self.vehicle.set_pose_listener(self._on_pose)
        self.fence = _fence(mission)
        fs = cfg.failsafe
        self._params = MachineParams(
            engagement=cfg.engagement,
            goal_count=len(mission.goals),
            tolerances_m=mission.tolerances_m(),
            end_action=cfg.end_action,
            failsafe=fs.actions,
            stop_action=fs.on_stop,
            takeoff_height_m=cfg.takeoff_height_m,
            takeoff_tolerance_m=min(0.3, 0.25 * cfg.takeoff_height_m),
            overrun_streak_limit=fs.overrun_streak,
            min_height_m=mission.min_height_m,  # one source of truth: mission, scenario, 1 m
            min_height_margin_m=fs.min_height_margin_m,
        )
        self.machine = Machine(self._params)
        self._freshness = Freshness(fs.heartbeat_timeout_s, fs.pose_timeout_s)
        self.memory: Memory = self.machine.initial(self._start_s)
        self.report = DaemonReport(log_path=cfg.flight_log)
        self._goals: list[Goal] | None = None
        self._law_memory: Any = None
        self._last_status_s = -math.inf
        self._reengage = False
        self._fatal: Exception | None = None
        self._halt = asyncio.Event()
        self._log: FlightLog | None = None
        self._side_log = RateLimitedLogger(logger, 5.0, clock)
        self._reboots_seen = 0
        self._next_link_log_s = -math.inf
        self._link_logged: dict[str, int] = {}
        # Service side (companion.service): systemd notify, status socket, per-flight logs.
        self.service = ServiceNotify(notifier or Notifier(None), self.loop.period_s, clock)
        self._flights: FlightRecorder | None = None
        self._status_server: StatusServer | None = None
        self._view: tuple[float, float, ObstacleSnapshot] | None = None
        self._preflight: PreflightCheck | None = None

    # -- inputs and controls ---------------------------------------------------------------------

    @property
    def estimate(self) -> Estimate:
        """The vehicle link's current estimate."""
        return self.vehicle.estimate

    def _scenario_time(self, now_s: float) -> float | None:
        t0 = self.mission.config.obstacle_t0_s
        if self.mission.config.obstacle_clock == "daemon":
            return now_s - self._start_s - t0
        est = self.vehicle.estimate
        if not (math.isfinite(est.pose_time_boot_s) and math.isfinite(est.pose_rx_s)):
            return None
        # The vehicle's clock, extrapolated from the last pose to this instant.
        return est.pose_time_boot_s + (now_s - est.pose_rx_s) - t0

    def _on_pose(self) -> None:
        """The vehicle received a position or attitude: wake the tick early if a pose is new."""
        if self.vehicle.estimate.pose_complete_since(
            self._used_pose_rx_s, self._used_attitude_rx_s, self._pose_skew_s
        ):
            self.loop.input_ready()

    def request_reengage(self) -> None:
        """Ask the state machine to leave failsafe / yielded at the next tick (operator)."""
        self._reengage = True

    def stop(self) -> None:
        """Ask the loop to stop at its next tick (then the stop action is commanded)."""
        self._halt.set()

    def _fail(self, exc: Exception) -> None:
        self._fatal = exc
        self._halt.set()

    # -- the tick ------------------------------------------------------------------------------

    def _resolve_goals(self) -> list[Goal] | None:
        if self._goals is not None:
            return self._goals
        goals = resolve_goals(self.mission.goals, self._origin(), self.vehicle.autopilot)
        if goals is not None:
            self._goals = goals
            logger.info(
                "goals (NED m): %s",
                "; ".join(f"{tuple(round(float(x), 2) for x in g.pos_ned_m)}" for g in goals),
            )
        return goals

    def _tick(self, timing: TickTiming) -> None:
        """One period: read the vehicle, decide, send the setpoint; then the side work."""
        now = timing.wake_s
        v = self.vehicle
        v.poll(now, self.memory.state)
        if self._link_failed(now):
            return
        rebooted = self._saw_reboot()
        est = v.estimate
        self._observe_drift(est, rebooted)
        # The pose is complete when the later of position and attitude is in; the phase lock
        # aims the next deadlines just after that (it ignores a stamp it has already seen).
        self.loop.observe_pose(max(est.pose_rx_s, est.attitude_rx_s))
        self._used_pose_rx_s, self._used_attitude_rx_s = est.pose_rx_s, est.attitude_rx_s
        goals = self._resolve_goals()
        goal = goals[min(self.memory.goal_index, len(goals) - 1)] if goals else None
        snap = self.obstacles.snapshot(now)
        vstate = est.vehicle_state()
        output, finite = None, True
        self._hold_goal_ned_m = None
        if self.memory.state in (State.NAVIGATING, State.HOLDING) and vstate and goal is not None:
            # The command takes effect after the autopilot's delay: the law sees that instant.
            ahead, obstacles_ahead = self.response.predict(vstate, snap.obstacles, now)
            # ...and its goal term the point the vehicle coasts to (no overshoot, no ringing).
            law_goal = self.response.lead_goal(goal, ahead, self._lead_drift())
            output, finite = self._control(ahead, obstacles_ahead, law_goal)
            if finite and output is not None:
                output = self._correct(output, vstate, goal, snap)
        obs = observe(
            now, est, self._link_view(), snap, goal, goals_ready=goals is not None,
            freshness=self._freshness, rebooted=rebooted, fence=self.fence,
            command_finite=finite, preflight=self._run_preflight(now),
            overrun_streak=self.loop.stats.overrun_streak, reengage=self._reengage,
        )  # fmt: skip
        self._reengage = False
        before = self.memory
        decision, self.memory = self.machine.step(before, obs)
        entered_nav = self.memory.state == State.NAVIGATING and (
            before.state != State.NAVIGATING or before.goal_index != self.memory.goal_index
        )
        if entered_nav and vstate is not None and goals:
            self._law_memory = self.law.initial_memory(vstate, goals[self.memory.goal_index])
        if decision.setpoint != Setpoint.CONTROL or self.memory.state != State.HOLDING:
            self._hold_goal_ned_m = None  # the goal position only for the law's holding command
        command, clipped = command_for(
            decision.setpoint, output if finite else None, self.limits,
            self.mission.config.control.climb_speed_m_s,
        )  # fmt: skip
        sent_s = self._send(command, now)
        for action in decision.actions:
            v.execute(action)
        # Side work from here on: the setpoint is out; nothing below may end the loop.
        self._side_work(
            _Tick(timing, before, decision, obs, snap, goals, goal, vstate, output, command,
                  clipped, sent_s)
        )  # fmt: skip

    def _observe_drift(self, est: Estimate, rebooted: bool) -> None:
        """Feed each new pose (its own stamp) to the drift estimate; forget it on a reboot."""
        if rebooted:
            self._drift.reset()
        if est.pos_ned_m is None or est.vel_ned_m_s is None:
            return
        if est.pose_time_boot_s != self._drift_pose_s:
            self._drift_pose_s = est.pose_time_boot_s
            self._drift.observe(est.pose_time_boot_s, est.pos_ned_m, est.vel_ned_m_s)

    def _lead_drift(self) -> FloatArray | None:
        """The drift the lead adds to the velocity (capped); None without the correction.

        Always, obstacles or not: the lead only moves the law's goal point, and the safety
        filter judges the command that comes of it.
        """
        cfg = self.mission.config.identification
        if not (cfg.correct_drift and self._drift.valid):
            return None
        return self._drift.capped(cfg.max_drift_correction_m_s)

    def _correct(
        self, output: ControlOutput, vstate: VehicleState, goal: Goal, snap: ObstacleSnapshot
    ) -> ControlOutput:
        """The law's command, with the estimate's drift taken off; holding, the nose held.

        The drift only where no obstacle matters (`drift_correction` decides from the law's
        phase, the filter's limits and the clearance); the safety filter's command is sent as is.
        """
        cfg = self.mission.config.identification
        cmd, diag = output.command, output.diagnostics
        vel, yaw_rate = cmd.vel_ned_m_s, cmd.yaw_rate_rad_s
        holding = self.memory.state == State.HOLDING
        if holding and isinstance(self.law, KernelLaw) and diag.phase == "navigate":
            # Released (0.3 m) the law steers the nose along its command; on PX4 SIH that swung
            # the yaw at 1.5 rad/s round the hold, and SIH's heading estimate went 14 deg off.
            yaw_rate = self.law.goal_yaw_rate(vstate, goal)
        closest = closest_clearance(vstate.pos_ned_m, snap.obstacles)
        clearance = closest[1] if closest is not None else math.inf
        if cfg.correct_drift:
            correction = drift_correction(
                self._drift, diag.phase, diag.limits_active, clearance,
                min_clearance_m=cfg.drift_min_clearance_m, max_m_s=cfg.max_drift_correction_m_s,
            )  # fmt: skip
            vel = vel - correction
        if (
            holding
            and self.mission.config.control.hold_goal_position
            and obstacle_free(diag.phase, diag.limits_active, clearance, cfg.drift_min_clearance_m)
        ):
            self._hold_goal_ned_m = goal.pos_ned_m
        return ControlOutput(VelocityCommand(vel, yaw_rate), diag)

    def _link_failed(self, now_s: float) -> bool:
        """End the run on a fatal link error or when no autopilot answered in time."""
        v = self.vehicle
        if v.fatal is not None:
            self._fail(v.fatal)
            return True
        conn = self.mission.config.connection
        if (
            self.memory.state == State.CONNECTING
            and conn.connect_timeout_s is not None
            and now_s - self._start_s > conn.connect_timeout_s
        ):
            self._fail(
                LinkError(
                    f"no autopilot heartbeat on {conn.url} within "
                    f"{conn.connect_timeout_s:g} s (is the vehicle connected?)"
                )
            )
            return True
        return False

    def _saw_reboot(self) -> bool:
        """True once per autopilot restart: what it said before (origin, pose) is gone."""
        v = self.vehicle
        if v.reboots == self._reboots_seen:
            return False
        self._reboots_seen = v.reboots
        if any(g.geodetic for g in self.mission.goals):
            self._goals = None  # re-resolved from the new origin
        return True

    def _link_view(self) -> LinkView:
        """What the vehicle link reports now (the autopilot's traits once it is detected)."""
        v = self.vehicle
        traits = (
            AutopilotTraits(v.prestream_s, v.takeoff_by_command)
            if v.autopilot is not None
            else None
        )
        return LinkView(v.connected, traits, v.in_guided_mode(), v.action_mode(), v.mode_ack_s)

    def _send(self, command: VelocityCommand | None, now_s: float) -> float:
        """Hand the tick's setpoint to the link; return when it went out (nan: not sent)."""
        if command is None:
            self.vehicle.stop_setpoints()
            return math.nan
        handed = self.vehicle.send_setpoint(
            command, now_s - self._start_s, self._setpoint_position(command, now_s)
        )
        if handed is None:
            return math.nan
        self.report.setpoints_sent += 1
        return handed

    def _side_work(self, tick: _Tick) -> None:
        """After the setpoint went out: status, tracks, logs. Errors are counted, never raised."""
        timing, before, decision, snap = tick.timing, tick.before, tick.decision, tick.snap
        goals = tick.goals
        now, dist = timing.wake_s, tick.obs.goal_distance_m
        self._view = (now, dist, snap)
        try:
            flown = (
                decision.setpoint == Setpoint.CONTROL
                and tick.command is not None
                and math.isfinite(tick.sent_s)
                and self.vehicle.in_guided_mode()
                and self.vehicle.estimate.armed
                and not tick.obs.on_ground
            )
            self._identify(now, tick.command if flown else None, tick.vstate)
        except Exception:
            self._side_error("identification")
        try:
            self._notify_systemd(timing, goals, dist)
        except Exception:
            self._side_error("systemd")
        if self._track_chores is not None:
            try:
                self._track_chores.after_tick(
                    now, tick.vstate if tick.obs.pose_fresh else None,  # never a stale pose
                    lambda: self._telemetry(now, dist, snap), self._origin(),
                    self.vehicle.autopilot,
                )  # fmt: skip
            except Exception:
                self._side_error("tracks")
        # Entering or leaving failsafe / yielded is what an operator must see.
        alarm = (State.FAILSAFE, State.YIELDED)
        level = (
            logging.WARNING if self.memory.state in alarm or before.state in alarm else logging.INFO
        )
        for note in decision.notes:
            logger.log(level, "%s", note)
        if self.memory.state != before.state:
            self.report.states.append((round(now - self._start_s, 3), self.memory.state.value))
        if self._log is not None or self._flights is not None:
            try:
                self._write_log(
                    timing=timing,
                    setpoint=decision.setpoint if tick.command is not None else Setpoint.NONE,
                    command=tick.command, output=tick.output, clipped=tick.clipped, snap=snap,
                    goal=tick.goal, pose_age_s=tick.obs.pose_age_s, sent_s=tick.sent_s,
                )  # fmt: skip
            except Exception:
                self._side_error("flight_log")
        if self._on_status is not None and now - self._last_status_s >= 0.1:
            self._last_status_s = now
            try:
                self._on_status(self.status(now, dist, snap))
            except Exception:
                self._side_error("status")
        if now >= self._next_link_log_s:
            self._next_link_log_s = now + _LINK_LOG_PERIOD_S
            self._log_link_counters()

    def _identify(
        self, now_s: float, flown: VelocityCommand | None, vstate: VehicleState | None
    ) -> None:
        """Fold the tick into the identifier; at 1 Hz re-fit and hand the filter its tau."""
        response = self.response
        response.observe(
            now_s,
            flown.vel_ned_m_s if flown is not None else None,
            vstate.vel_ned_m_s if vstate is not None else None,
            flown is not None,
        )
        if now_s < self._next_ident_s:
            return
        self._next_ident_s = now_s + 1.0
        model = response.refresh()
        # Re-packing the filter's parameters costs little, but not every second for noise.
        if abs(model.tau_s - self._applied_tau_s) > 0.02 * self._applied_tau_s:
            if set_filter_tau(self.law, model.tau_s):
                logger.info(
                    "identified response: tau horizontal %.2f s, vertical %.2f s, delay %.2f s;"
                    " the safety filter assumes tau %.2f s (configured %.2f s)",
                    model.tau_h_s, model.tau_v_s, model.ident_delay_s, model.tau_s,
                    response.configured_tau_s,
                )  # fmt: skip
            self._applied_tau_s = model.tau_s
        if response.warning is not None and not self._ident_warned:
            self._ident_warned = True
            logger.warning("%s", response.warning)

    def _side_error(self, kind: str) -> None:
        """Count and log (at most once per 5 s per kind) an error of the tick's side work."""
        errors = self.report.side_errors
        errors[kind] = errors.get(kind, 0) + 1
        self._side_log.warning_for(
            kind, "%s failed (%d so far); the flight goes on", kind, errors[kind], exc_info=True
        )

    def _log_link_counters(self) -> None:
        """Log the MAVLink counters when a drop counter moved since the last line."""
        try:
            c = self.vehicle.counters()
        except Exception:
            self._side_error("link_counters")
            return
        moved = any(c.get(k, 0) != self._link_logged.get(k, 0) for k in _LINK_DROPS)
        if moved:
            self._link_logged = c
            logger.info("mavlink: %s", _format_link(c))

    def _run_preflight(self, now_s: float) -> PreflightCheck | None:
        """The setpoint-loss check of the parameters, run afresh each time ``ready`` begins."""
        if self.memory.state != State.READY or self.vehicle.autopilot is None:
            self._preflight = None
            return None
        check = self._preflight
        if check is None:
            limit = self.mission.config.failsafe.max_setpoint_loss_s
            check = self._preflight = PreflightCheck(self.vehicle.autopilot, limit, now_s)
        if check.done:
            return check
        values = self.vehicle.param_values
        for name in check.names:
            if name in values and name not in check.values:
                check.answer(name, values[name])
        if not check.done:
            names = check.due(now_s)
            if names:
                self.vehicle.request_params(names)
        if check.done:
            if check.error:
                logger.error("pre-flight check failed, refusing to engage: %s", check.error)
            elif check.names:
                logger.info(
                    "pre-flight check passed: %s (limit %g s)",
                    ", ".join(f"{k} = {v:g}" for k, v in check.values.items()),
                    check.max_loss_s,
                )
        return check

    def _setpoint_position(self, command: VelocityCommand, now_s: float) -> FloatArray | None:
        """The position of a ``position_velocity`` setpoint: here now, plus the look-ahead.

        "Here now" is the last pose extrapolated with its velocity (at most 0.1 s), so that
        while setpoints flow the position term is about zero and the vehicle flies the
        velocity; once they stop, the autopilot holds (PX4) or stops at (ArduCopter) it.
        """
        c = self.mission.config.control
        est = self.vehicle.estimate
        if c.setpoint != "position_velocity" or est.pos_ned_m is None or est.vel_ned_m_s is None:
            return None
        age_s = min(max(now_s - est.pose_rx_s, 0.0), 0.1)
        here = est.pos_ned_m + est.vel_ned_m_s * age_s
        if self._hold_goal_ned_m is not None:
            # Holding, no obstacle that matters: the autopilot's own position loop on the goal.
            return hold_position(here, self._hold_goal_ned_m, HOLD_POSITION_MAX_OFFSET_M)
        return here + command.vel_ned_m_s * c.setpoint_lookahead_s

    def _telemetry(
        self, now_s: float, goal_distance_m: float, snap: ObstacleSnapshot
    ) -> dict[str, TelemetryValue]:
        status = self.status(now_s, goal_distance_m, snap)
        goals = self._goals
        goal = goals[min(status.goal_index, len(goals) - 1)].pos_ned_m if goals else None
        return {
            "state": status.state.value,
            "mode": status.mode,
            "armed": self.vehicle.estimate.armed,
            "goal_index": status.goal_index,
            "goal_count": len(self.mission.goals),
            "goal_n_m": float(goal[0]) if goal is not None else None,
            "goal_e_m": float(goal[1]) if goal is not None else None,
            "goal_d_m": float(goal[2]) if goal is not None else None,
            "dist_to_goal_m": round(goal_distance_m, 3),
            "closest_id": status.closest[0] if status.closest else None,
            "closest_clearance_m": round(status.closest[1], 3) if status.closest else None,
            "obstacles": snap.obstacles.count,
            "obstacles_fresh": snap.fresh,
            "reason": status.reason,
            "filter_tau_s": round(self._applied_tau_s, 3),
            **{
                name: round(value, 3) if math.isfinite(value) else None
                for name, value in (
                    ("ident_tau_h_s", self.response.model.tau_h_s),
                    ("ident_tau_v_s", self.response.model.tau_v_s),
                    ("ident_delay_s", self.response.model.ident_delay_s),
                )
            },
        }

    @property
    def tracks(self) -> TrackLayer | None:
        """The open Zenoh track layer (None without tracks, or before `run` opened it)."""
        return self._track_chores.layer if self._track_chores is not None else None

    def track_counters(self) -> dict[str, Any] | None:
        """Live track-layer counters (`TrackChores.counters`), None without tracks."""
        return self._track_chores.counters() if self._track_chores is not None else None

    def _control(
        self, vstate: VehicleState, obstacles: Obstacles, goal: Goal
    ) -> tuple[ControlOutput | None, bool]:
        law_memory = self._law_memory
        if (
            self.memory.state == State.HOLDING
            and isinstance(law_memory, HolonomicMemory)
            and not law_memory.captured
        ):
            # Holding: the nose stays on the goal yaw however far the vehicle drifts. Released
            # (0.3 m) the law would steer the nose along its command, and on PX4 SIH that swung
            # the yaw at 1.4 rad/s round a 0.5 m hold circle, which the yawing made worse. The
            # velocity law is the same in both phases.
            law_memory = HolonomicMemory(captured=True)
        try:
            output, memory = self.law.step(law_memory, vstate, obstacles, goal, self.loop.period_s)
        except Exception:
            logger.exception("control law %s raised; treating its output as invalid", self.law.name)
            return None, False
        cmd = output.command
        finite = bool(np.all(np.isfinite(cmd.vel_ned_m_s))) and math.isfinite(cmd.yaw_rate_rad_s)
        if finite:
            self._law_memory = memory
        return output, finite

    def status(
        self, now_s: float, goal_distance_m: float, snap: ObstacleSnapshot | None = None
    ) -> DaemonStatus:
        """The current `DaemonStatus`."""
        est = self.vehicle.estimate
        closest = None
        if snap is not None and est.pos_ned_m is not None:
            closest = closest_clearance(est.pos_ned_m, snap.obstacles)
        return DaemonStatus(
            now_s - self._start_s, self.memory.state, self.vehicle.mode_name(),
            self.memory.goal_index, goal_distance_m, closest, self.memory.reason,
        )  # fmt: skip

    def _write_log(
        self,
        *,
        timing: TickTiming,
        setpoint: Setpoint,
        command: VelocityCommand | None,
        output: ControlOutput | None,
        clipped: frozenset[str],
        snap: ObstacleSnapshot,
        goal: Goal | None,
        pose_age_s: float,
        sent_s: float,
    ) -> None:
        est = self.vehicle.estimate
        diag = output.diagnostics if output is not None else None
        h_min = float(np.min(diag.h)) if diag is not None and diag.h.size else math.nan
        ident = self.response.model
        rec = TickRecord(
            t_s=timing.wake_s - self._start_s,
            state=self.memory.state.value,
            goal_index=self.memory.goal_index,
            mode=self.vehicle.mode_name(),
            armed=est.armed,
            pos_ned_m=est.pos_ned_m,
            vel_ned_m_s=est.vel_ned_m_s,
            yaw_rad=est.yaw_rad,
            pose_age_s=pose_age_s,
            goal_ned_m=goal.pos_ned_m if goal is not None else np.full(3, math.nan),
            setpoint=setpoint.value,
            command=command,
            v1=diag.v1 if diag is not None else math.nan,
            h_min_m2=h_min,
            phase=diag.phase if diag is not None else "",
            limits_active=(tuple(diag.limits_active) if diag is not None else ()) + tuple(clipped),
            obstacles=snap.obstacles,
            late_s=timing.late_s,
            compute_s=sent_s - timing.wake_s,
            overruns=self.loop.stats.overruns,
            early_s=timing.early_s,
            filter_tau_s=self._applied_tau_s,
            ident_tau_h_s=ident.tau_h_s,
            ident_tau_v_s=ident.tau_v_s,
            ident_delay_s=ident.ident_delay_s,
        )
        if self._log is not None:
            self._log.write(rec)
        if self._flights is not None:
            self._flights.write(rec)

    # -- run and shut down ---------------------------------------------------------------------

    async def run(self, stop: asyncio.Event | None = None) -> DaemonReport:
        """Fly the mission until ``stop`` is set (or `stop` is called); return the report.

        Raises:
            LinkError: the link cannot be opened, no autopilot answered in time, or the
                autopilot is not the expected one.
        """
        self._halt = asyncio.Event()
        # Which backend evaluates the law (controller.backend): python, or compiled by numba.
        logger.info("law %s, backend: %s", self.law.name, getattr(self.law, "backend", "python"))
        # Shutdown in the reverse order of start-up: the vehicle handed over first (the safe
        # action, if we were in control), then the service, the report and the flight log and
        # MAVLink link (`_finish`), the Zenoh session last.
        async with contextlib.AsyncExitStack() as stack:
            if self._wants_tracks:
                self._open_tracks()
                stack.callback(self._close_tracks)
            await self.vehicle.open()
            with contextlib.ExitStack() as opening:  # undone only if a later step fails
                opening.callback(self.vehicle.close)
                self._open_flight_log()
                if self._log is not None:
                    opening.callback(self._log.close)
                await self._open_service()
                opening.pop_all()  # from here on `_finish` closes them
            stack.callback(self._finish)
            stack.push_async_callback(self._close_service)
            stack.push_async_callback(self._hand_over)
            async with asyncio.TaskGroup() as tg:
                loop_task = tg.create_task(
                    self.loop.run(self._tick, self._halt), name="control-loop"
                )
                if stop is not None:
                    watch = tg.create_task(_relay(stop, self._halt), name="stop-watch")
                    loop_task.add_done_callback(lambda _t: watch.cancel())
        if self._fatal is not None:
            if isinstance(self._fatal, CompanionError):
                raise self._fatal
            raise LinkError(str(self._fatal))
        return self.report

    def _open_flight_log(self) -> None:
        """Open the mission's ``flight_log`` file, if any.

        Raises:
            CompanionError: it cannot be written.
        """
        path = self.mission.config.flight_log
        if not path:
            return
        try:
            self._log = FlightLog(path, [o.id for o in self._scripted])
        except OSError as exc:
            raise CompanionError(
                f"cannot write the flight log {path}: {exc.strerror or exc}"
            ) from exc

    async def _hand_over(self) -> None:
        """On the way out, also after a crash of the loop: hand the vehicle over."""
        self.service.stopping(str(self._fatal) if self._fatal is not None else "stop requested")
        await self._goodbye()

    # -- service: systemd notify, status socket, per-flight logs (companion.service) -----------

    async def _open_service(self) -> None:
        """Start the per-flight logs and the status socket, if configured.

        Raises:
            CompanionError: the flight-log directory or the status socket cannot be made, or
                another daemon serves the status socket.
        """
        cfg = self.mission.config
        base = Path(self.mission.path).parent
        directory = cfg.flight_logs.directory(base)
        if directory is not None:
            try:
                self._flights = FlightRecorder(
                    directory,
                    [o.id for o in self._scripted],
                    max_flights=cfg.flight_logs.max_flights,
                    max_total_bytes=int(cfg.flight_logs.max_total_mb * 1e6),
                )
            except OSError as exc:
                raise CompanionError(
                    f"cannot use the flight log directory {directory}: {exc.strerror or exc}"
                ) from exc
            logger.info("flight logs in %s (one per flight, at most %d, %g MB)", directory,
                        cfg.flight_logs.max_flights, cfg.flight_logs.max_total_mb)  # fmt: skip
        path = status_socket_path(cfg.status_socket, base)
        if path is not None:
            server = StatusServer(path, self.status_snapshot)
            await server.start()
            self._status_server = server
        if self.service.enabled:
            logger.info("systemd notify on; watchdog %s", f"{self.service.notifier.watchdog_s:g} s"
                        if self.service.notifier.watchdog_s else "off")  # fmt: skip

    async def _close_service(self) -> None:
        if self._flights is not None:
            self._flights.end("daemon stopped")
        server, self._status_server = self._status_server, None
        if server is not None:
            await server.close()
        self.service.notifier.close()

    def _notify_systemd(self, timing: TickTiming, goals: list[Goal] | None, dist: float) -> None:
        """READY, STATUS and the watchdog, from the tick (`ServiceNotify.on_tick`)."""
        if not self.service.enabled:
            return
        m = self.memory

        def text() -> str:
            goal = goals[min(m.goal_index, len(goals) - 1)].pos_ned_m if goals else None
            return status_text(
                m.state.value, reason=m.reason, goal_index=m.goal_index,
                goal_count=len(self.mission.goals),
                goal_ned_m=tuple(goal.tolist()) if goal is not None else None,
                distance_m=dist, mode=self.vehicle.mode_name(),
            )  # fmt: skip

        self.service.on_tick(
            wake_s=timing.wake_s, late_s=timing.late_s, overruns=self.loop.stats.overruns,
            detected=self.vehicle.autopilot is not None, state=m.state.value, reason=m.reason,
            goal_index=m.goal_index, status=text,
        )  # fmt: skip

    def status_snapshot(self) -> dict[str, Any]:
        """The status ``companion status`` shows: the telemetry summary of the last tick."""
        cfg = self.mission.config
        view = self._view
        out: dict[str, Any] = {
            "v": 1, "vehicle_id": cfg.tracks.publish.vehicle_id, "mission": cfg.name,
            "pid": os.getpid(),
        }  # fmt: skip
        if view is None:
            out["age_s"] = None
            out["summary"] = {"state": self.memory.state.value, "mode": "", "reason": ""}
            return out
        now_s, dist, snap = view
        out["age_s"] = round(self._clock() - now_s, 3)
        out["summary"] = self._telemetry(now_s, dist, snap)
        return out

    def _open_tracks(self) -> None:
        """Open the Zenoh track layer and plug it in as (part of) the obstacle source.

        Raises:
            ConfigError: the ``zenoh:`` section is invalid for Zenoh.
            LinkError: the session cannot be opened (e.g. the listen port is taken).
        """
        cfg = self.mission.config
        chores = TrackChores.open(
            cfg.zenoh,
            cfg.tracks,
            asyncio.get_running_loop(),
            vehicle_position=self._position,
            vehicle_radius_m=mission_vehicle_radius(self.mission),
            mono_clock=self._clock,
        )
        self._track_chores = chores
        live: ObstacleSource = chores.layer.source
        self.obstacles = (
            CombinedSource([ScriptedSource(self._scripted, self._scenario_time), live])
            if cfg.obstacles_from == "both"
            else live
        )

    def _close_tracks(self) -> None:
        chores, self._track_chores = self._track_chores, None
        if chores is not None:
            chores.close()

    def _origin(self) -> GeoOrigin | None:
        """The vehicle's geodetic origin, None while it has reported none."""
        est = self.vehicle.estimate
        if not est.has_origin:
            return None
        return GeoOrigin(est.origin_lat_deg, est.origin_lon_deg, est.origin_alt_amsl_m)

    def _position(self) -> FloatArray | None:
        return self.vehicle.estimate.pos_ned_m

    async def _goodbye(self) -> None:
        """Command the stop action if we were in control, and wait briefly for it to take."""
        actions = self.machine.stop_actions(self.memory)
        if not actions or self.vehicle.autopilot is None:
            return
        target = self._params.stop_action
        logger.info("stopping while in control: commanding %s", target)
        self.report.stop_action_sent = True
        leaving = self.vehicle.estimate.custom_mode
        deadline = self._clock() + 2.0
        while self._clock() < deadline:
            for action in actions:
                self.vehicle.execute(action)
            await self.vehicle.wait_update(0.3)
            if self.vehicle.action_mode() == target:
                logger.info("vehicle confirmed %s", target)
                return
            if self.vehicle.mode_accepted():
                logger.info("vehicle accepted %s", target)
                return
            if self.vehicle.estimate.custom_mode != leaving:
                # Neither the mode we left nor ours: the pilot's. Never fight it.
                logger.info("vehicle in %s, not commanded: not sending %s again",
                            self.vehicle.mode_name(), target)  # fmt: skip
                return
        logger.warning("vehicle did not confirm %s before exit", target)

    def _finish(self) -> None:
        stats = self.loop.stats
        r = self.report
        r.final_state = self.memory.state
        r.reason = self.memory.reason
        r.ticks = stats.ticks
        r.overruns = stats.overruns
        r.late_max_s = stats.late_max_s
        r.early_ticks = stats.early
        r.bad_messages = self.vehicle.bad_messages
        r.link = self.vehicle.counters()
        logger.info("mavlink at exit: %s", _format_link(r.link))
        if r.side_errors:
            logger.warning("side-work errors during the flight: %s", r.side_errors)
        r.tracks = self.track_counters()
        if r.tracks is not None:
            logger.info("tracks at exit: %s", format_counters(r.tracks))
        if self._log is not None:
            self._log.close()
            r.log_rows = self._log.rows
            r.log_error = self._log.failed
        self.vehicle.close()
        logger.info(
            "daemon stopped in %s after %d ticks (%d overruns, max lateness %.2f ms, "
            "%d early on a fresh pose)",
            r.final_state.value, r.ticks, r.overruns, 1000 * r.late_max_s, r.early_ticks,
        )  # fmt: skip


def _format_link(c: dict[str, int]) -> str:
    """The MAVLink counters in one line (zeros left out)."""
    return ", ".join(f"{k} {v}" for k, v in c.items() if v) or "nothing yet"


async def _relay(source: asyncio.Event, target: asyncio.Event) -> None:
    await source.wait()
    target.set()


async def run_daemon(
    mission: Mission, on_status: Callable[[DaemonStatus], None] | None = None
) -> DaemonReport:
    """Run the daemon with signal handling: SIGINT/SIGTERM stop it, SIGUSR1 re-engages.

    The handlers only set flags; the loop sees them at its next tick. Under systemd
    (``$NOTIFY_SOCKET``) the daemon reports readiness, status and watchdog keep-alives.
    """
    daemon = Daemon(mission, on_status=on_status, notifier=Notifier.from_env())
    loop = asyncio.get_running_loop()
    stop = asyncio.Event()
    installed: list[signal.Signals] = []
    handlers: tuple[tuple[signal.Signals, Callable[[], None]], ...] = (
        (signal.SIGINT, stop.set),
        (signal.SIGTERM, stop.set),
        (signal.SIGUSR1, daemon.request_reengage),
    )
    for sig, handler in handlers:
        with contextlib.suppress(NotImplementedError, RuntimeError):
            loop.add_signal_handler(sig, handler)
            installed.append(sig)
    try:
        return await daemon.run(stop)
    finally:
        for sig in installed:
            loop.remove_signal_handler(sig)


__all__ = [
    "Daemon",
    "DaemonReport",
    "DaemonStatus",
    "mavlink_vehicle",
    "mission_vehicle",
    "mission_vehicle_radius",
    "run_daemon",
]
