"""The mock vehicle: flight stack + dynamics + MAVLink endpoint + ground truth, in one asyncio loop.

`MockVehicle` is the in-process API (``async with MockVehicle(cfg) as vehicle``); the
``sitl-mock`` command and `ThreadedMockVehicle` (for synchronous tests) wrap it.

Time: the physics runs at a fixed rate on absolute monotonic deadlines; sim time advances by
exactly one physics step per tick, and every autopilot rule (timeouts, streams, blackouts) uses
sim time, so ``speed_factor`` > 1 compresses a whole flight consistently. Link latency and
jitter are wall-clock delays (they model the network, not the vehicle).
"""

from __future__ import annotations

import asyncio
import contextlib
import json
import logging
import math
import time
from collections import Counter, deque
from collections.abc import Callable
from dataclasses import replace
from pathlib import Path
from typing import Any

import numpy as np
from pymavlink.dialects.v20 import ardupilotmega as mavlink

from companion.geodesy import frame_of_autopilot
from companion.ratelimit import RateLimitedLogger
from sitl_mock import streams, wire
from sitl_mock.config import MockConfig
from sitl_mock.dynamics import BodyState, Demand, step
from sitl_mock.faults import Direction, FaultConfig, FaultInjector
from sitl_mock.flightstack import (
    FORCE_ARM_MAGIC,
    ArduCopterStack,
    Cmd,
    CommandResult,
    FlightStack,
    Px4Stack,
    Result,
    make_stack,
)
from sitl_mock.groundtruth import GroundTruthRecorder
from sitl_mock.link import Link
from sitl_mock.obstacle_publisher import ObstaclePublisher, SimUtcClock, TrackFaults, TrackSampler
from sitl_mock.scenario_clock import ScenarioClock

logger = logging.getLogger(__name__)

# MAVLink spec: RADIO_STATUS may be accepted unsigned (radios cannot sign).
_RADIO_STATUS = 109
# 2015-01-01T00:00:00Z, the MAVLink signing epoch.
_SIGNING_EPOCH_S = 1420070400
_MAV_COMP_ID_AUTOPILOT = 1


class MockVehicle:
    """A mock PX4 / ArduCopter multirotor reachable over MAVLink 2.

    Args:
        config: What to simulate and where to listen.

    Attributes:
        config: The configuration.
        stack: The personality's flight stack (modes, arming, setpoints).
        recorder: Ground-truth recorder behind `report`.
        counters: Input accounting: ``bad_data``, ``bad_signature``, ``unknown``, ``bad_fields``,
            ``ignored``, ``not_for_us``, plus per-type counts under ``rx.<TYPE>`` / ``tx.<TYPE>``.
    """

    def __init__(self, config: MockConfig) -> None:
        self.config = config
        dyn = config.dynamics
        # The autopilot's own position loops are tuned to its airframe's velocity response.
        stack_cfg = replace(
            config.stack,
            pos_lead_s=dyn.tau_s,
            pos_lead_z_s=dyn.tau_s if dyn.tau_z_s is None else dyn.tau_z_s,
        )
        self.stack: FlightStack = make_stack(config.autopilot, stack_cfg, config.start_yaw_rad)
        self.stack.home_alt_amsl_m = config.home_alt_amsl_m
        self.stack.params.set(
            "MAV_SYS_ID" if config.autopilot == "px4" else "SYSID_THISMAV", config.system_id
        )
        for name, value in config.params.items():
            if self.stack.params.set(name, value) is None:
                raise ValueError(f"unknown {config.autopilot} parameter {name!r}")
        self.stack.prearm_failure = config.prearm_failure
        self.home = wire.Home(
            config.home_lat_deg,
            config.home_lon_deg,
            config.home_alt_amsl_m,
            frame_of_autopilot(config.autopilot),
        )
        self.scenario_clock = ScenarioClock(
            config.scenario_clock,
            t0_s=config.scenario_t0_s,
            start_pos_ned_m=config.scenario_start_ned_m,
            start_tolerance_m=config.scenario_start_tolerance_m,
        )
        """When the obstacles' script time starts (ground truth and tracks share it)."""
        self.recorder = GroundTruthRecorder(
            obstacles=tuple(config.obstacles),
            goal=config.goal,
            scenario_t0_s=config.scenario_t0_s,
            sample_period_s=1.0 / config.trajectory_rate_hz,
            clock=self.scenario_clock,
        )
        self.stack.mode_listeners.append(self.recorder.on_mode)
        self.recorder.on_mode(self.stack.mode.name, 0.0, "boot")
        self.counters: Counter[str] = Counter()
        self._truth = BodyState.resting(
            np.array(config.start_pos_ned_m, dtype=np.float64), config.start_yaw_rad
        )
        self._now_s = 0.0
        self._dt_s = 1.0 / config.physics_rate_hz
        rates: dict[int, float] = dict(streams.DEFAULT_RATES_HZ[config.autopilot])
        rates.update(config.stream_rates_hz)
        self.streams = streams.StreamScheduler(rates)
        self._rng = np.random.default_rng(config.seed)
        self._gust = np.zeros(3)
        # The autopilot's velocity-estimate error: its own stream, so that the other noises
        # draw as they did before it existed.
        self._vel_rng = np.random.default_rng([config.seed, 17])
        self._vel_error = np.zeros(3)
        self._vel_error_lagged = np.zeros(3)
        self._demands: deque[tuple[float, Demand]] = deque()
        self._tx_faults = FaultInjector(config.faults, Direction.TX)
        self._rx_faults = FaultInjector(config.faults, Direction.RX)
        self._mav = mavlink.MAVLink(
            None, srcSystem=config.system_id, srcComponent=_MAV_COMP_ID_AUTOPILOT
        )
        if config.signing_key is not None:
            signing = self._mav.signing
            signing.secret_key = config.signing_key
            signing.sign_outgoing = True
            signing.link_id = 0
            signing.timestamp = int((time.time() - _SIGNING_EPOCH_S) * 100_000)
            signing.allow_unsigned_callback = lambda _mav, msg_id: msg_id == _RADIO_STATUS
        self._link = Link(
            self._make_parser,
            self._on_message,
            self._tx_faults,
            self._rx_faults,
            lambda: self._now_s,
        )
        self._log = RateLimitedLogger(logger, 5.0)
        self._physics_task: asyncio.Task[None] | None = None
        self._waiters: list[tuple[Callable[[MockVehicle], bool], asyncio.Future[None]]] = []
        self._param_queue: list[int] = []
        self._after_ack: list[int] = []
        self._injected_parsers: dict[str, Any] = {}
        self._running = False
        self._wall_start = 0.0
        self.overruns = 0
        # Sim time -> wall clock: the k-th tick after start is due at _physics_t0_s + k * dt /
        # speed_factor; `_sim_clock` maps the same schedule to UTC (track stamps). Both move
        # together when the physics re-anchors after a stall.
        self._physics_t0_s = 0.0
        self._sim_clock = SimUtcClock(time.time_ns(), config.speed_factor)
        self._tracks: ObstaclePublisher | None = None
        self._tracks_final: dict[str, Any] | None = None
        self._no_heartbeat_s: list[tuple[float, float]] = []

    # -- lifecycle ---------------------------------------------------------------------------

    async def start(self) -> None:
        """Open the sockets and start the physics loop."""
        cfg = self.config
        await self._link.open(cfg.udp_listen, cfg.udp_targets, cfg.tcp_listen)
        loop = asyncio.get_running_loop()
        if cfg.tracks is not None:
            # Built before the clock anchor: opening a Zenoh session takes a few milliseconds.
            sampler = TrackSampler(
                cfg.tracks,
                cfg.obstacles,
                cfg.scenario_t0_s,
                cfg.vehicle_radius_m,
                clock=self.scenario_clock,
            )
            tracks = ObstaclePublisher(cfg.tracks, sampler, lambda: self._sim_clock, loop)
            try:
                tracks.open()
            except BaseException:
                await self._link.close()
                raise
            self._tracks = tracks
        self._running = True
        self._wall_start = time.monotonic()
        self._physics_t0_s = loop.time()
        utc_now_ns = time.time_ns()
        self._sim_clock = SimUtcClock(
            utc_now_ns - round(self._now_s / cfg.speed_factor * 1e9), cfg.speed_factor
        )
        self._anchor_world()
        self._physics_task = asyncio.create_task(self._physics(), name="sitl_mock.physics")
        logger.info(
            "sitl_mock %s sysid %d: udp %s:%s -> %s, tcp %s",
            cfg.autopilot,
            cfg.system_id,
            cfg.udp_listen[0],
            self.udp_port,
            ", ".join(f"{h}:{p}" for h, p in cfg.udp_targets) or "(peers only)",
            self.tcp_port if self.tcp_port is not None else "off",
        )

    def _anchor_world(self) -> None:
        """A ``world`` scenario clock: script time 0 is the world epoch, on our sim clock."""
        epoch_ns = self.config.world_epoch_utc_ns
        if epoch_ns is not None:
            self.scenario_clock.anchor(self._sim_clock.sim_s(epoch_ns))

    async def stop(self) -> None:
        """Stop the physics, close the sockets and write the report if a path was configured."""
        self._running = False
        if self._physics_task is not None:
            self._physics_task.cancel()
            with contextlib.suppress(asyncio.CancelledError):
                await self._physics_task
            self._physics_task = None
        if self._tracks is not None:
            self._tracks.close()
            self._tracks_final = self._tracks.stats()
            self._tracks = None
        await self._link.close()
        for _, fut in self._waiters:
            if not fut.done():
                fut.cancel()
        self._waiters.clear()
        if self.config.report_path is not None:
            self.write_report(self.config.report_path)

    async def __aenter__(self) -> MockVehicle:
        await self.start()
        return self

    async def __aexit__(self, *exc: object) -> None:
        await self.stop()

    # -- public API --------------------------------------------------------------------------

    @property
    def udp_port(self) -> int:
        """The bound UDP port (useful with port 0)."""
        if self._link.udp_port is None:
            raise RuntimeError("MockVehicle not started")
        return self._link.udp_port

    @property
    def tcp_port(self) -> int | None:
        """The bound TCP port, or None without TCP."""
        return self._link.tcp_port

    @property
    def now_s(self) -> float:
        """Sim seconds since start."""
        return self._now_s

    @property
    def mode_name(self) -> str:
        """Current flight mode name (``OFFBOARD``, ``AUTO.LOITER``, ``GUIDED``...)."""
        return self.stack.mode.name

    @property
    def armed(self) -> bool:
        """Motor state."""
        return self.stack.armed

    def truth(self) -> BodyState:
        """The true vehicle state now."""
        return self._truth

    def report(self) -> dict[str, Any]:
        """The ground-truth flight report so far (JSON-ready)."""
        return self.recorder.report(
            {
                "autopilot": self.config.autopilot,
                "scenario": self.config.scenario_name,
                "events": [{"t_s": round(t, 4), "event": e} for t, e in self.stack.events],
                "counters": dict(self.counters) | self.stack.counters,
                "faults": self.fault_stats(),
                "overruns": self.overruns,
                # Sim time -> UTC, to align the trajectories of several mocks (a fleet).
                "sim_clock": {
                    "utc_at_sim0_ns": self._sim_clock.utc_at_sim0_ns,
                    "speed_factor": self._sim_clock.speed_factor,
                },
                "system_id": self.config.system_id,
                "world_epoch_utc_ns": self.config.world_epoch_utc_ns,
                **({"tracks": tracks} if (tracks := self.track_stats()) is not None else {}),
            }
        )

    def write_report(self, path: Path) -> None:
        """Write `report` as JSON to ``path`` (parent directories created)."""
        path.parent.mkdir(parents=True, exist_ok=True)
        path.write_text(json.dumps(self.report(), indent=1), encoding="utf-8")
        logger.info("flight report written to %s", path)

    def pilot_override(self, mode_name: str | None = None) -> str:
        """The pilot takes over: switch to ``mode_name`` (default POSCTL / LOITER)."""
        return self.stack.pilot_override(self._now_s, self._truth, mode_name)

    def blackout(self, duration_s: float, start_in_s: float = 0.0) -> tuple[float, float]:
        """Cut the link both ways for ``duration_s`` sim seconds, ``start_in_s`` from now."""
        if not (math.isfinite(duration_s) and duration_s > 0.0 and start_in_s >= 0.0):
            raise ValueError("blackout needs duration_s > 0 and start_in_s >= 0")
        window = (self._now_s + start_in_s, self._now_s + start_in_s + duration_s)
        self._tx_faults.extra_blackouts_s.append(window)
        self._rx_faults.extra_blackouts_s.append(window)
        return window

    async def tcp_down(self, reset: bool = False) -> None:
        """Stop the TCP server and drop its clients (end of stream, or RST with ``reset``)."""
        await self._link.stop_tcp(reset)
        self.stack.events.append((self._now_s, "tcp server down" + (" (reset)" if reset else "")))

    async def tcp_up(self) -> None:
        """Serve TCP again on the same port."""
        await self._link.start_tcp()
        self.stack.events.append((self._now_s, "tcp server up"))

    def suppress_heartbeats(
        self, duration_s: float, start_in_s: float = 0.0
    ) -> tuple[float, float]:
        """Send no HEARTBEAT for ``duration_s`` sim seconds from ``start_in_s`` from now.

        Everything else keeps flowing (pose, acks): a link whose heartbeat alone is lost, as
        when a router drops or a flight stack stops only that message.
        """
        if not (math.isfinite(duration_s) and duration_s > 0.0 and start_in_s >= 0.0):
            raise ValueError("suppress_heartbeats needs duration_s > 0 and start_in_s >= 0")
        window = (self._now_s + start_in_s, self._now_s + start_in_s + duration_s)
        self._no_heartbeat_s.append(window)
        return window

    def _heartbeats_suppressed(self, now_s: float) -> bool:
        return any(start <= now_s < end for start, end in self._no_heartbeat_s)

    def set_sticks(self, channels: tuple[int, ...] | None) -> None:
        """The pilot moves the transmitter's sticks (16 channels in us; None: no transmitter).

        `sitl_mock.rc.idle_channels` (the default) has the throttle at its bottom,
        `sitl_mock.rc.centred_channels` every stick centred.
        """
        self.stack.rc.set_physical(channels)

    def set_prearm_failure(self, reason: str | None) -> None:
        """Make arming fail with ``reason`` (None clears it)."""
        self.stack.prearm_failure = reason

    def set_param(self, name: str, value: float) -> None:
        """Set an autopilot parameter as if by PARAM_SET."""
        if self.stack.params.set(name, value) is None:
            raise ValueError(f"unknown or invalid parameter {name}={value}")

    def set_faults(self, faults: FaultConfig) -> None:
        """Change the link faults from now on (counters and RNG streams continue)."""
        self._tx_faults.config = faults
        self._rx_faults.config = faults

    @property
    def sim_clock(self) -> SimUtcClock:
        """The map from sim time to the UTC stamps of published tracks (see obstacle_publisher)."""
        return self._sim_clock

    @property
    def track_publisher(self) -> ObstaclePublisher | None:
        """The Zenoh obstacle publisher, None unless ``config.tracks`` is set and started."""
        return self._tracks

    def track_stats(self) -> dict[str, Any] | None:
        """Counters of the obstacle publisher (kept after `stop`), None without tracks."""
        return self._tracks.stats() if self._tracks is not None else self._tracks_final

    def set_track_faults(self, faults: TrackFaults) -> None:
        """Change the track faults from the next publication on (the RNG stream continues)."""
        if self._tracks is None:
            raise RuntimeError("no track publisher (config.tracks is None or not started)")
        self._tracks.sampler.set_faults(faults)

    def advance(self, steps: int = 1) -> None:
        """Run ``steps`` physics steps now (sans-I/O use only: the vehicle must not be started)."""
        if self._physics_task is not None:
            raise RuntimeError("advance() is for a vehicle that is not started")
        for _ in range(steps):
            self._tick()

    def feed(self, data: bytes, peer: str = "inject") -> None:
        """Handle ``data`` as if received from ``peer`` (sans-I/O entry for fuzzing and tests)."""
        parser = self._injected_parsers.get(peer)
        if parser is None:
            parser = self._injected_parsers[peer] = self._make_parser()
        self._link.feed(parser, data, peer)

    def fault_stats(self) -> dict[str, dict[str, int]]:
        """Counters of the fault injectors per direction (plus deliveries cut by `stop`)."""
        return {
            "tx": self._tx_faults.stats.as_dict(),
            "rx": self._rx_faults.stats.as_dict(),
            "link": {"cancelled_in_flight": self._link.cancelled_in_flight},
        }

    async def wait_for(self, predicate: Callable[[MockVehicle], bool], timeout_s: float) -> None:
        """Wait until ``predicate(self)`` holds after a physics step (else TimeoutError)."""
        if predicate(self):
            return
        fut: asyncio.Future[None] = asyncio.get_running_loop().create_future()
        entry = (predicate, fut)
        self._waiters.append(entry)
        try:
            async with asyncio.timeout(timeout_s):
                await fut
        finally:
            with contextlib.suppress(ValueError):
                self._waiters.remove(entry)

    # -- physics loop ------------------------------------------------------------------------

    async def _physics(self) -> None:
        loop = asyncio.get_running_loop()
        wall_dt = self._dt_s / self.config.speed_factor
        t0 = self._physics_t0_s
        k = 0
        while True:
            k += 1
            delay = t0 + k * wall_dt - loop.time()
            if delay > 0.0:
                await asyncio.sleep(delay)
            elif delay < -0.25:
                # Far behind (a stalled host): skip the backlog instead of racing through it.
                self.overruns += 1
                new_t0 = loop.time() - k * wall_dt
                self._sim_clock = self._sim_clock.shifted(new_t0 - t0)
                t0 = self._physics_t0_s = new_t0
                self._anchor_world()  # the world did not wait for us
            try:
                self._tick()
            except Exception:
                self._log_bug("tick_errors", "physics tick failed; vehicle keeps running")

    def _delayed(self, now_s: float, demand: Demand) -> Demand:
        """The velocity and yaw-rate targets of ``delay_s`` ago (the motors switch at once)."""
        delay = self.config.dynamics.delay_s
        if delay <= 0.0:
            return demand
        queue = self._demands
        queue.append((now_s, demand))
        due = now_s - delay + 1e-9
        while len(queue) > 1 and queue[1][0] <= due:
            queue.popleft()
        old = queue[0][1]
        return Demand(old.vel_ned_m_s, old.yaw_rate_rad_s, demand.motors_on)

    def _estimated(self, demand: Demand) -> Demand:
        """The demand the vehicle really flies when the velocity loop follows a wrong estimate."""
        dyn = self.config.dynamics
        std = np.array([dyn.vel_error_std_m_s] * 2 + [dyn.vel_error_z_std_m_s])
        if not np.any(std > 0.0):
            return demand
        alpha = self._dt_s / dyn.vel_error_time_s
        self._vel_error += -alpha * self._vel_error + math.sqrt(
            2 * alpha
        ) * std * self._vel_rng.standard_normal(3)
        # The vehicle flies demand - error through its lag, so (the truth + the lagged error)
        # follows the demand with the nominal lag: that is the estimate the loop controls.
        tau = np.array([dyn.tau_s] * 2 + [dyn.tau_z_s or dyn.tau_s])
        self._vel_error_lagged += (self._vel_error - self._vel_error_lagged) * np.minimum(
            self._dt_s / tau, 1.0
        )
        if self._truth.on_ground or not demand.motors_on:
            return demand  # on the ground the estimator knows it stands still
        return replace(demand, vel_ned_m_s=demand.vel_ned_m_s - self._vel_error)

    def _reported_vel(self) -> np.ndarray[Any, np.dtype[np.float64]]:
        if self._truth.on_ground:
            return self._truth.vel_ned_m_s
        return self._truth.vel_ned_m_s + self._vel_error_lagged

    def _tick(self) -> None:
        self._now_s += self._dt_s
        now = self._now_s
        demand = self._delayed(now, self.stack.demand(now, self._truth))
        wind = np.array(self.config.wind_ned_m_s, dtype=np.float64)
        if self.config.wind_gust_std_m_s > 0.0:
            # First-order (Gauss-Markov) gust with a 2 s correlation time.
            alpha = self._dt_s / 2.0
            self._gust += alpha * (-self._gust) + math.sqrt(
                2 * alpha
            ) * self.config.wind_gust_std_m_s * self._rng.standard_normal(3)
            wind = wind + self._gust
        demand = self._estimated(demand)
        self._truth = step(self._truth, demand, self.config.dynamics, self._dt_s, wind)
        if self.scenario_clock.observe(now, self._truth.pos_ned_m, self._truth.on_ground):
            self.stack.events.append((now, "scenario clock started (vehicle at the start)"))
            logger.info("scenario clock started at sim t = %.2f s (vehicle at the start)", now)
        self.recorder.record(now, self._truth, self.stack.mode.name, self.stack.armed)
        while self.stack.texts:
            severity, text = self.stack.texts.pop(0)
            self._send(wire.statustext(severity, text))
        for msg_id in self.streams.due(now):
            self._send_stream(msg_id)
        if self._param_queue:
            # Answer PARAM_REQUEST_LIST a few per tick, as autopilots pace their parameter stream.
            for index in self._param_queue[:4]:
                param = self.stack.params.at(index)
                if param is not None:
                    self._send(wire.param_value(self.stack.params, param))
            del self._param_queue[:4]
        if self._tracks is not None:
            self._tracks.on_tick(now)  # one comparison; the publication runs after the tick
        if self._waiters:
            for predicate, fut in list(self._waiters):
                if not fut.done() and predicate(self):
                    fut.set_result(None)

    # -- outgoing ----------------------------------------------------------------------------

    def _send(self, msg: Any) -> None:
        data = msg.pack(self._mav)
        self._mav.seq = (self._mav.seq + 1) % 256
        self.counters[f"tx.{msg.get_type()}"] += 1
        self._link.send(data)

    def _time_boot_ms(self) -> int:
        return int(self._now_s * 1000.0) & 0xFFFFFFFF

    def _reported_pos(self) -> np.ndarray[Any, np.dtype[np.float64]]:
        pos = self._truth.pos_ned_m
        if self.config.pos_noise_std_m > 0.0:
            return pos + self._rng.normal(0.0, self.config.pos_noise_std_m, 3)
        return pos

    def _build(self, msg_id: int) -> Any | None:
        truth, ms, usec = self._truth, self._time_boot_ms(), int(self._now_s * 1e6)
        g = self.config.dynamics.gravity_m_s2
        if msg_id == streams.HEARTBEAT:
            return wire.heartbeat(self.stack)
        if msg_id == streams.SYS_STATUS:
            stats = self._rx_faults.stats
            drop = (
                int(10000 * (stats.lost + stats.blacked_out) / stats.offered)
                if stats.offered
                else 0
            )
            return wire.sys_status(
                self.stack.prearm_failure is None, drop, self.counters["bad_data"]
            )
        if msg_id == streams.ATTITUDE:
            return wire.attitude(ms, truth, g)
        if msg_id == streams.ATTITUDE_QUATERNION:
            return wire.attitude_quaternion(ms, truth, g)
        if msg_id == streams.LOCAL_POSITION_NED:
            if (
                self.config.autopilot == "ardupilot"
                and self._now_s < self.config.ekf_origin_delay_s
            ):
                return None  # No EKF origin yet: ArduPilot does not stream local position.
            return wire.local_position_ned(ms, self._reported_pos(), self._reported_vel())
        if msg_id == streams.GLOBAL_POSITION_INT:
            return wire.global_position_int(
                ms, self.home, self._reported_pos(), self._reported_vel(), truth.yaw_rad
            )
        if msg_id == streams.GPS_RAW_INT:
            return wire.gps_raw_int(usec, self.home, self._reported_pos(), truth.vel_ned_m_s)
        if msg_id == streams.ALTITUDE:
            return wire.altitude(usec, self.home, truth.pos_ned_m)
        if msg_id == streams.RC_CHANNELS:
            return wire.rc_channels(ms, self.stack.rc_channels(self._now_s))
        if msg_id == streams.EXTENDED_SYS_STATE:
            return wire.extended_sys_state(self.stack, truth)
        if msg_id == streams.HOME_POSITION:
            return wire.home_position(self.home, self.stack.home_ned_m, usec)
        if msg_id == streams.AUTOPILOT_VERSION:
            return wire.autopilot_version(self.config.autopilot, self.config.system_id)
        return None

    def _send_stream(self, msg_id: int) -> None:
        if msg_id == streams.HEARTBEAT and self._heartbeats_suppressed(self._now_s):
            self.counters["heartbeats_suppressed"] += 1
            return
        msg = self._build(msg_id)
        if msg is not None:
            self._send(msg)

    # -- incoming ----------------------------------------------------------------------------

    def _make_parser(self) -> Any:
        parser = mavlink.MAVLink(
            None, srcSystem=self.config.system_id, srcComponent=_MAV_COMP_ID_AUTOPILOT
        )
        parser.robust_parsing = True
        # One signing state for the whole vehicle: replay protection spans all links.
        parser.signing = self._mav.signing
        return parser

    def _on_message(self, msg: Any, peer: str) -> None:
        try:
            self._dispatch(msg, peer)
        except Exception:
            # A message that trips a bug must not take the vehicle down: count, log, carry on.
            self._log_bug("handler_errors", f"error handling {msg.get_type()} from {peer}")

    def _dispatch(self, msg: Any, peer: str) -> None:
        mtype = msg.get_type()
        if mtype == "BAD_DATA":
            reason = str(getattr(msg, "reason", ""))
            key = "bad_signature" if "signature" in reason.lower() else "bad_data"
            self.counters[key] += 1
            self._log.warning_for(key, "dropped bad input from %s: %s", peer, reason)
            return
        if mtype.startswith("UNKNOWN"):
            self.counters["unknown"] += 1
            self._log.warning_for("unknown", "dropped unknown message %s from %s", mtype, peer)
            return
        src_sys, src_comp = msg.get_srcSystem(), msg.get_srcComponent()
        if src_sys == self.config.system_id and src_comp == _MAV_COMP_ID_AUTOPILOT:
            return  # Our own traffic echoed back (e.g. a forwarding client).
        self.counters[f"rx.{mtype}"] += 1
        handler = _HANDLERS.get(mtype)
        if handler is None:
            self.counters["ignored"] += 1
            return
        handler(self, msg, src_sys, src_comp)

    def _log_bug(self, key: str, what: str) -> None:
        """Count an internal error; the first one with its traceback, later ones rate-limited."""
        if self.counters[key] == 0:
            logger.exception("%s", what)
        else:
            self._log.warning_for(key, "%s (again)", what)
        self.counters[key] += 1

    def _for_us(self, msg: Any, *, component: bool = True) -> bool:
        target_sys = int(getattr(msg, "target_system", 0))
        target_comp = int(getattr(msg, "target_component", 0)) if component else 0
        ok = target_sys in (0, self.config.system_id) and target_comp in (0, _MAV_COMP_ID_AUTOPILOT)
        if not ok:
            self.counters["not_for_us"] += 1
        return ok

    def _bad_field(self, what: str, peer_sys: int) -> None:
        self.counters["bad_fields"] += 1
        self._log.warning_for(
            "bad_fields", "dropped %s from system %d: field out of range or NaN", what, peer_sys
        )

    def _on_command(self, msg: Any, src_sys: int, src_comp: int) -> None:
        if not self._for_us(msg):
            return
        command, params = wire.command_params(msg)
        result = self._command(command, params, src_sys, src_comp)
        self._send(wire.command_ack(command, int(result.result), src_sys, src_comp))
        if result.text:
            severity = 6 if result.result is Result.ACCEPTED else 2
            self._send(wire.statustext(severity, result.text))
        # Requested messages follow the ACK, as the MAVLink command protocol asks.
        for msg_id in self._after_ack:
            self._send_stream(msg_id)
        self._after_ack.clear()

    def _command(
        self, command: int, p: tuple[float, ...], src_sys: int, src_comp: int
    ) -> CommandResult:
        now, truth, stack = self._now_s, self._truth, self.stack
        if command == Cmd.COMPONENT_ARM_DISARM:
            if not math.isfinite(p[0]) or p[0] not in (0.0, 1.0):
                self._bad_field("COMPONENT_ARM_DISARM", src_sys)
                return CommandResult(Result.DENIED)
            force = p[1] == FORCE_ARM_MAGIC
            return stack.arm(force, now, truth) if p[0] == 1.0 else stack.disarm(force, now, truth)
        if command == Cmd.DO_SET_MODE:
            if not all(math.isfinite(v) for v in p[:3]) or not int(p[0]) & 1:
                self._bad_field("DO_SET_MODE", src_sys)
                return CommandResult(Result.DENIED)
            return stack.request_mode(self._mode_from_params(int(p[1]), int(p[2])), now, truth)
        if command == Cmd.NAV_TAKEOFF:
            return stack.takeoff(p, now, truth)
        if command == Cmd.NAV_LAND:
            return stack.land(now, truth)
        if command == Cmd.NAV_RETURN_TO_LAUNCH:
            return stack.return_to_launch(now, truth)
        if command == Cmd.SET_MESSAGE_INTERVAL:
            return self._set_message_interval(p, src_sys)
        if command == Cmd.REQUEST_MESSAGE:
            if not math.isfinite(p[0]) or int(p[0]) not in streams.REQUESTABLE:
                return CommandResult(Result.DENIED)
            self._after_ack.append(int(p[0]))
            return CommandResult(Result.ACCEPTED)
        if command == Cmd.REQUEST_AUTOPILOT_CAPABILITIES:
            self._after_ack.append(streams.AUTOPILOT_VERSION)
            return CommandResult(Result.ACCEPTED)
        if command == Cmd.GET_HOME_POSITION:
            self._after_ack.append(streams.HOME_POSITION)
            return CommandResult(Result.ACCEPTED)
        if command == Cmd.USER_1:
            # The mock's MAVLink pilot-override trigger (a test harness stands in for the pilot).
            try:
                self.pilot_override(None)
            except ValueError:
                return CommandResult(Result.FAILED)
            return CommandResult(Result.ACCEPTED)
        self.counters["unsupported_commands"] += 1
        return CommandResult(Result.UNSUPPORTED)

    def _mode_from_params(self, custom: int, sub: int) -> Any:
        stack = self.stack
        if isinstance(stack, Px4Stack):
            return stack.mode_from_px4(custom, sub)
        if isinstance(stack, ArduCopterStack):
            return stack.mode_from_number(custom)
        return None

    def _set_message_interval(self, p: tuple[float, ...], src_sys: int) -> CommandResult:
        if not (math.isfinite(p[0]) and math.isfinite(p[1])):
            self._bad_field("SET_MESSAGE_INTERVAL", src_sys)
            return CommandResult(Result.DENIED)
        msg_id, interval_us = int(p[0]), p[1]
        if msg_id not in streams.STREAMABLE:
            return CommandResult(Result.DENIED)
        if interval_us == -1.0:
            self.streams.set_interval(msg_id, math.inf, self._now_s)
        elif interval_us == 0.0:
            self.streams.set_interval(msg_id, None, self._now_s)
        elif interval_us > 0.0:
            # Never faster than the physics: a faster stream would only repeat samples.
            self.streams.set_interval(msg_id, max(interval_us / 1e6, self._dt_s), self._now_s)
        else:
            return CommandResult(Result.DENIED)
        return CommandResult(Result.ACCEPTED)

    def _on_set_mode(self, msg: Any, src_sys: int, src_comp: int) -> None:
        if not self._for_us(msg, component=False):
            return
        custom = int(msg.custom_mode)
        if isinstance(self.stack, Px4Stack):
            mode = self.stack.mode_from_px4((custom >> 16) & 0xFF, (custom >> 24) & 0xFF)
        else:
            mode = self._mode_from_params(custom, 0)
        result = self.stack.request_mode(mode, self._now_s, self._truth)
        # Both autopilots answer SET_MODE with a COMMAND_ACK for DO_SET_MODE.
        self._send(wire.command_ack(Cmd.DO_SET_MODE, int(result.result), src_sys, src_comp))
        if result.text:
            self._send(wire.statustext(2, result.text))

    def _on_setpoint(self, msg: Any, src_sys: int, src_comp: int) -> None:
        if not self._for_us(msg):
            return
        sp = wire.decode_setpoint(msg)
        if sp is None:
            self._bad_field("SET_POSITION_TARGET_LOCAL_NED", src_sys)
            return
        self.stack.setpoint(sp, self._now_s, self._truth)

    def _on_rc_override(self, msg: Any, src_sys: int, src_comp: int) -> None:
        if not self._for_us(msg):
            return
        if not self.stack.rc_override(wire.decode_rc_override(msg), self._now_s, src_sys):
            self.counters["rc_override_refused"] += 1

    def _on_param_request_list(self, msg: Any, src_sys: int, src_comp: int) -> None:
        if self._for_us(msg):
            self._param_queue = list(range(len(self.stack.params)))

    def _on_param_request_read(self, msg: Any, src_sys: int, src_comp: int) -> None:
        if not self._for_us(msg):
            return
        store = self.stack.params
        index = int(msg.param_index)
        param = store.by_name(_param_id(msg.param_id)) if index < 0 else store.at(index)
        if param is None:
            self.counters["unknown_params"] += 1
            return
        self._send(wire.param_value(store, param))

    def _on_param_set(self, msg: Any, src_sys: int, src_comp: int) -> None:
        if not self._for_us(msg):
            return
        store = self.stack.params
        param = store.by_name(_param_id(msg.param_id))
        if param is None:
            self.counters["unknown_params"] += 1
            return
        value = store.decode(param, float(msg.param_value))
        if store.set(param.name, value) is None:
            self._bad_field("PARAM_SET", src_sys)
        # Echo the (possibly unchanged) value: that is how clients confirm a PARAM_SET.
        self._send(wire.param_value(store, param))

    def _on_ping(self, msg: Any, src_sys: int, src_comp: int) -> None:
        if int(msg.target_system) != 0:
            return  # A reply to someone else's ping, not a request.
        self._send(
            mavlink.MAVLink_ping_message(int(msg.time_usec), int(msg.seq), src_sys, src_comp)
        )

    def _on_timesync(self, msg: Any, src_sys: int, src_comp: int) -> None:
        if int(msg.tc1) == 0:
            now_ns = int((time.monotonic() - self._wall_start) * 1e9) + 1
            self._send(mavlink.MAVLink_timesync_message(now_ns, int(msg.ts1)))


def _param_id(raw: Any) -> str:
    text = raw.decode("ascii", errors="replace") if isinstance(raw, bytes | bytearray) else str(raw)
    return text.rstrip("\x00")


_HANDLERS: dict[str, Callable[[MockVehicle, Any, int, int], None]] = {
    "COMMAND_LONG": MockVehicle._on_command,
    "COMMAND_INT": MockVehicle._on_command,
    "SET_MODE": MockVehicle._on_set_mode,
    "SET_POSITION_TARGET_LOCAL_NED": MockVehicle._on_setpoint,
    "RC_CHANNELS_OVERRIDE": MockVehicle._on_rc_override,
    "PARAM_REQUEST_LIST": MockVehicle._on_param_request_list,
    "PARAM_REQUEST_READ": MockVehicle._on_param_request_read,
    "PARAM_SET": MockVehicle._on_param_set,
    "PING": MockVehicle._on_ping,
    "TIMESYNC": MockVehicle._on_timesync,
}

__all__ = ["MockVehicle"]
