"""`MavsdkVehicle`: the daemon's `VehicleLink` over MAVSDK (the native ``mavsdk`` 4.x library).

A thin edge. MAVSDK's telemetry (position and velocity NED, attitude, flight mode, armed, in
air, health) is turned into our own events and folded into the same `Estimate` with the same
checks as the pymavlink backend (`companion.estimate.fold_checked`: bounds, order on the
vehicle's clock, reboots). The state machine's actions become MAVSDK calls: the guided mode is
``offboard.start()``, the safe actions ``action.hold()`` / ``land()`` / ``return_to_launch()``,
plus ``arm()`` and ``takeoff()``. Every call is asynchronous (its result comes back on MAVSDK's
thread and is handed to the event loop); nothing here waits for the vehicle.

**MAVSDK re-sends the last offboard setpoint by itself** (every 50 ms, from its own thread, as
long as the vehicle is in OFFBOARD). A stalled daemon would therefore keep the vehicle flying its
last command. This backend makes the stream stop as the pymavlink one does:

- a tick that sends no setpoint calls `stop_setpoints`, which *silences* MAVSDK: the offboard
  plugin is destroyed (its re-send timer goes with it) without any MAVLink message, so a pilot
  override is never answered with a mode command;
- a watchdog thread silences it when no setpoint came from the tick for ``silence_after_s``
  (the loop's overrun streak: a blocked event loop cannot run anything of ours, a thread can);
- a safe action (failsafe, the daemon stopping) silences it before its mode command.

``offboard.is_active()`` is never consulted: MAVSDK says True as soon as a setpoint is set, even
while the vehicle refuses OFFBOARD. Whether we fly is the flight mode the vehicle reports; whether
MAVSDK still sends is whether its plugin still exists.

PX4 only: MAVSDK's offboard plugin decides from PX4's mode numbers whether to keep re-sending,
and its velocity setpoint with a yaw rate is PX4's ``MAV_FRAME_BODY_NED``.
"""

from __future__ import annotations

import asyncio
import contextlib
import functools
import logging
import math
import threading
import time
from collections import Counter
from collections.abc import Callable, Mapping
from typing import Any, get_args

from companion.commands import Action, Arm, RequestStreams, SetMode, State, Takeoff
from companion.errors import LinkError
from companion.estimate import Drop, Estimate, fold_checked
from companion.mavlink import events as ev
from companion.mavlink import px4
from companion.mavlink.autopilot import flavour_by_name
from companion.mavlink.flavour import AutopilotName, Flavour
from companion.mavlink.px4 import PX4
from companion.mavlink.url import LinkUrl
from companion.mavsdk_backend.convert import mavsdk_url, ned_to_heading_frame, px4_custom_mode
from companion.ratelimit import RateLimitedLogger
from companion.types import FloatArray, VelocityCommand, vec3
from companion.vehiclelink import PoseRateWatch, UpdateSignal, VehicleBasics

logger = logging.getLogger(__name__)

_COMPONENT_ID = ev.MAV_COMP_ID_ONBOARD_COMPUTER
_MAV_TYPE_QUADROTOR = 2
_WATCH_PERIOD_S = 0.01
_YAW_PREDICTION_MAX_S = 0.1
"""Longest attitude age the heading is extrapolated over (older: the pose failsafe's business)."""


class MavsdkVehicle(VehicleBasics):
    """One PX4 vehicle over MAVSDK (embedded: the library runs inside the daemon's process).

    Args:
        url: Where the vehicle is (our URL forms; converted to MAVSDK's).
        expected: ``px4`` to insist on PX4 (``ardupilot`` is refused: PX4 only), or None.
        system_id: Our system id (MAVSDK needs it before it hears the vehicle: None means 1,
            PX4's default).
        pose_rate_hz: Position and attitude rate to ask for.
        vehicle_system_id: Fly only the autopilot with this system id (None: the first one).
        silence_after_s: Silence MAVSDK's re-send when the tick sent no setpoint for this long.
        clock: Monotonic clock (receive stamps, the watchdog).
        action_modes: Per autopilot name, the mode name of each safe action (PX4's defaults
            otherwise; MAVSDK commands AUTO.LOITER, AUTO.LAND and AUTO.RTL).
    """

    def __init__(
        self,
        url: LinkUrl,
        *,
        expected: AutopilotName | None = None,
        system_id: int | None = None,
        pose_rate_hz: float = 50.0,
        vehicle_system_id: int | None = None,
        silence_after_s: float = 0.1,
        clock: Callable[[], float] = time.monotonic,
        action_modes: Mapping[str, Mapping[str, str]] | None = None,
    ) -> None:
        self.url = url
        modes = (action_modes or {}).get("px4")
        self._px4 = PX4.with_action_modes(modes) if modes else PX4
        self.flavour: Flavour | None = None
        self._expected = flavour_by_name(expected) if expected is not None else None
        self._own_system_id = system_id or 1
        self._pin = vehicle_system_id
        self._pose_rate_hz = pose_rate_hz
        self._silence_after_s = silence_after_s
        self._clock = clock
        self._estimate = Estimate()
        self._fatal: LinkError | None = None
        self._counts: Counter[str] = Counter()
        self._warn = RateLimitedLogger(logger, 5.0, clock)
        self._loop: asyncio.AbstractEventLoop | None = None
        self._mavsdk: Any = None
        self._system: Any = None
        self._system_id = 0
        self._telemetry: Any = None
        self._action: Any = None
        self._offboard: Any = None
        self._subscriptions: list[tuple[Callable[[Any], None], Any]] = []
        self._flight_mode: int | None = None
        self._armed = False
        self._health_ok: bool | None = None
        self._update = UpdateSignal()
        self._pose_listener: Callable[[], None] | None = None
        self._pending: set[str] = set()
        self._mode_ack_s = -math.inf
        self._said_no_position = False
        self._params: dict[str, float] = {}
        self._rerequest = False
        self._pose_rate = PoseRateWatch(pose_rate_hz)
        self._attitude_clock: tuple[float, float] | None = None
        """(vehicle time, receive time) of the last attitude taken: the position's clock."""
        # The offboard plugin and "MAVSDK is re-sending" are shared with the watchdog thread.
        self._lock = threading.Lock()
        self._streaming = False
        self._last_setpoint_s = -math.inf
        self._last_yaw_rate_rad_s = 0.0
        self._closing = threading.Event()
        self._watchdog: threading.Thread | None = None

    # -- VehicleLink properties ----------------------------------------------------------------

    @property
    def prestream_s(self) -> float:
        """See `VehicleLink.prestream_s`."""
        return PX4.prestream_s

    @property
    def takeoff_by_command(self) -> bool:
        """See `VehicleLink.takeoff_by_command` (PX4 climbs on setpoints)."""
        return PX4.takeoff_by_command

    @property
    def bad_messages(self) -> int:
        """See `VehicleLink.bad_messages` (MAVSDK parses; we drop what fails our checks)."""
        return self._counts["out_of_bounds"]

    @property
    def connected(self) -> bool:
        """See `VehicleLink.connected` (MAVSDK reopens its transports itself)."""
        return self._mavsdk is not None

    @property
    def mode_ack_s(self) -> float:
        """Receive time of the last mode command MAVSDK reported accepted (-inf: none)."""
        return self._mode_ack_s

    @property
    def param_values(self) -> Mapping[str, float]:
        """Autopilot parameters read since they were last requested."""
        return self._params

    def request_params(self, names: tuple[str, ...]) -> None:
        """Read these parameters through MAVSDK (blocking calls: on a worker thread)."""
        if self._system is None or self._loop is None:
            return
        from mavsdk.plugins.param import Param

        param = Param(self._system)
        for name in names:
            self._params.pop(name, None)
            logger.info("reading parameter %s", name)
            fut = self._loop.run_in_executor(None, _read_param, param, name)
            fut.add_done_callback(functools.partial(self._param_read, name))

    def _param_read(self, name: str, fut: asyncio.Future[float | None]) -> None:
        value = None if fut.cancelled() or fut.exception() else fut.result()
        if value is None:
            self._warn.warning_for(f"param-{name}", "cannot read parameter %s", name)
        else:
            self._params[name] = value

    @property
    def resending(self) -> bool:
        """True while MAVSDK holds a setpoint it would re-send on its own."""
        return self._streaming

    def counters(self) -> dict[str, int]:
        """See `VehicleLink.counters`."""
        c = self._counts
        return {
            "accepted": c["accepted"],
            "dropped": sum(c[reason] for reason in get_args(Drop)),
            "undetected": c["undetected"],
            "foreign": c["foreign"],
            "duplicate": c["duplicate"],
            "reordered": c["reordered"],
            "out_of_bounds": c["out_of_bounds"],
            "reboots": c["reboot"],
            "send_errors": c["send_errors"],
            "command_failures": c["command_failures"],
            "silenced_by_tick": c["silenced.tick"],
            "silenced_by_watchdog": c["silenced.watchdog"],
            "silenced_by_action": c["silenced.action"],
            "health_not_ok": c["health_not_ok"],
            "no_vehicle_time": c["no_vehicle_time"],
        }

    # -- I/O -----------------------------------------------------------------------------------

    async def open(self) -> None:
        """See `VehicleLink.open`: start MAVSDK on the URL; the vehicle is picked when heard."""
        try:
            from mavsdk import ComponentType, Configuration, Mavsdk
        except ImportError as exc:  # pragma: no cover - mavsdk is a dependency
            raise LinkError(f"connection.backend mavsdk needs the mavsdk package: {exc}") from exc
        self._loop = asyncio.get_running_loop()
        # An onboard computer (MAV_TYPE 18, component 191), never a GCS: the companion type
        # gives the heartbeat type; the ids are ours (MAVSDK's own would be component 195).
        config = Configuration.create_with_component_type(ComponentType.COMPANION_COMPUTER)
        config.system_id, config.component_id = self._own_system_id, _COMPONENT_ID
        self._mavsdk = Mavsdk(config)
        url = mavsdk_url(self.url)
        try:
            # A tcpout connection connects in the call: off the event loop.
            await self._loop.run_in_executor(None, self._mavsdk.add_any_connection_with_handle, url)
        except Exception as exc:
            self.close()
            raise LinkError(f"cannot open {self.url} (MAVSDK {url}): {exc}") from exc
        self._mavsdk.subscribe_on_new_system(lambda *_: self._to_loop(self._find_system))
        self._watchdog_thread_start()
        logger.info("MAVSDK %s on %s (embedded)", self._mavsdk.version(), url)

    def _watchdog_thread_start(self) -> None:
        self._watchdog = threading.Thread(
            target=self._watch, name="mavsdk-setpoint-watchdog", daemon=True
        )
        self._watchdog.start()

    def _to_loop(self, fn: Callable[..., None], *args: Any) -> None:
        """Hand a MAVSDK callback (on MAVSDK's thread) to the event loop; drop it once closed."""
        loop = self._loop
        if loop is None or self._closing.is_set():
            return
        with contextlib.suppress(RuntimeError):  # the loop closed under us
            loop.call_soon_threadsafe(fn, *args)

    def _find_system(self) -> None:
        if self._system is not None or self._mavsdk is None or self._fatal is not None:
            return
        for system in self._mavsdk.get_systems():
            if not system.has_autopilot():
                continue
            sysid = int(system.get_system_id())
            if self._pin is not None and sysid != self._pin:
                self._counts["foreign"] += 1
                continue
            self._attach(system, sysid)
            return

    def _attach(self, system: Any, sysid: int) -> None:
        from mavsdk import Autopilot
        from mavsdk.plugins.action import Action as MavAction
        from mavsdk.plugins.offboard import Offboard
        from mavsdk.plugins.telemetry import Telemetry

        kind = system.autopilot_type()
        if kind in (Autopilot.UNKNOWN, Autopilot.GENERIC):
            # MAVSDK files a component it heard before its HEARTBEAT as generic: wait for it.
            return
        if kind != Autopilot.PX4 or (self._expected is not None and self._expected is not PX4):
            name = "ardupilot" if kind == Autopilot.ARDUPILOT else str(kind.name).lower()
            self._fatal = LinkError(
                f"connection.backend mavsdk flies PX4 only; the vehicle is {name} "
                "(use connection.backend: pymavlink)"
                if self._expected is None or kind != Autopilot.PX4
                else f"expected a {self._expected.name} autopilot, the vehicle is px4"
            )
            return
        self._system, self._system_id = system, sysid
        self._telemetry, self._action = Telemetry(system), MavAction(system)
        with self._lock:
            self._offboard = Offboard(system)
        t = self._telemetry
        for subscribe, unsubscribe, handler in (
            (t.subscribe_flight_mode, t.unsubscribe_flight_mode, self._on_flight_mode),
            (t.subscribe_armed, t.unsubscribe_armed, self._on_armed),
            (t.subscribe_position_velocity_ned, t.unsubscribe_position_velocity_ned, self._on_pv),
            (t.subscribe_attitude_euler, t.unsubscribe_attitude_euler, self._on_attitude),
            (t.subscribe_in_air, t.unsubscribe_in_air, self._on_in_air),
            (t.subscribe_health, t.unsubscribe_health, self._on_health),
            (t.subscribe_status_text, t.unsubscribe_status_text, self._on_status_text),
        ):
            handle = subscribe(self._relay(handler))
            self._subscriptions.append((unsubscribe, handle))

    def _relay(self, handler: Callable[[Any, float], None]) -> Callable[..., None]:
        """A MAVSDK subscription callback that stamps on the loop and calls ``handler``."""

        def on_loop(data: Any) -> None:
            handler(data, self._clock())

        def callback(data: Any, *_user: Any) -> None:
            self._to_loop(on_loop, data)

        return callback

    # -- telemetry -> events -> estimate -------------------------------------------------------

    def _heartbeat(self, rx_s: float) -> None:
        """One MAVSDK flight-mode or armed update: it comes with each HEARTBEAT."""
        if self._flight_mode is None:
            return
        base = ev.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED
        if self._armed:
            base |= ev.MAV_MODE_FLAG_SAFETY_ARMED
        hb = ev.Heartbeat(
            self._system_id, ev.MAV_COMP_ID_AUTOPILOT1, _MAV_TYPE_QUADROTOR,
            ev.MAV_AUTOPILOT_PX4, base, px4_custom_mode(self._flight_mode), ev.MAV_STATE_ACTIVE,
        )  # fmt: skip
        if self._fold(hb, rx_s) is None:
            self._update.heartbeat()

    def _on_flight_mode(self, mode: Any, rx_s: float) -> None:
        self._flight_mode = int(mode)
        self._heartbeat(rx_s)

    def _on_armed(self, armed: Any, rx_s: float) -> None:
        self._armed = bool(armed)
        self._heartbeat(rx_s)

    def _on_pv(self, pv: Any, rx_s: float) -> None:
        # MAVSDK's position carries no vehicle time. It gets the vehicle time of the last
        # attitude plus the receive time since (PX4 sends the two together), so that it is
        # ordered, paired with its attitude and placed on the vehicle's clock like a
        # LOCAL_POSITION_NED (scripted obstacles run on that clock).
        if self._attitude_clock is None:
            self._counts["no_vehicle_time"] += 1
            return
        att_t_s, att_rx_s = self._attitude_clock
        p, v = pv.position, pv.velocity
        event = ev.LocalPosition(
            self._system_id, ev.MAV_COMP_ID_AUTOPILOT1, att_t_s + (rx_s - att_rx_s),
            vec3(p.north_m, p.east_m, p.down_m), vec3(v.north_m_s, v.east_m_s, v.down_m_s),
        )  # fmt: skip
        if self._fold(event, rx_s) is None:
            self._pose_rate.count += 1
            if self._pose_listener is not None:
                self._pose_listener()

    def _on_attitude(self, att: Any, rx_s: float) -> None:
        event = ev.Attitude(
            self._system_id, ev.MAV_COMP_ID_AUTOPILOT1, att.timestamp_us / 1e6,
            math.radians(att.roll_deg), math.radians(att.pitch_deg), math.radians(att.yaw_deg),
            0.0,
        )  # fmt: skip
        drop = self._fold(event, rx_s)
        if drop in (None, "reboot"):  # a reboot: the new clock from now on
            self._attitude_clock = (event.time_boot_s, rx_s)
        if drop is None and self._pose_listener is not None:
            self._pose_listener()

    def _on_in_air(self, in_air: Any, rx_s: float) -> None:
        landed = ev.MAV_LANDED_STATE_IN_AIR if in_air else ev.MAV_LANDED_STATE_ON_GROUND
        self._fold(ev.ExtendedSysState(self._system_id, ev.MAV_COMP_ID_AUTOPILOT1, landed), rx_s)

    def _on_health(self, health: Any, _rx_s: float) -> None:
        ok = bool(health.is_local_position_ok)
        if ok != self._health_ok:
            if not ok:
                self._counts["health_not_ok"] += 1
                logger.warning("vehicle health: local position not ok")
            elif self._health_ok is not None:
                logger.info("vehicle health: local position ok again")
            self._health_ok = ok

    def _on_status_text(self, text: Any, _rx_s: float) -> None:
        logger.info("vehicle says: %s", text.text)

    def _fold(self, event: ev.Event, rx_s: float) -> Drop | None:
        """Fold one event into the estimate; count it and say why it was dropped (None: taken)."""
        est, drop = fold_checked(self._estimate, event, rx_s, self._pin)
        self._estimate = est
        if drop is None:
            self._counts["accepted"] += 1
            return None
        self._counts[drop] += 1
        if drop == "reboot":
            self._rerequest = True
            logger.warning("autopilot rebooted? ATTITUDE time went back: pose forgotten")
        elif drop == "out_of_bounds":
            self._warn.warning_for("out-of-bounds", "dropped impossible values: %s", event)
        return drop

    def close(self) -> None:
        """See `VehicleLink.close`: silence, unsubscribe, stop MAVSDK (idempotent)."""
        self._closing.set()
        self._silence("action")
        for unsubscribe, handle in self._subscriptions:
            with contextlib.suppress(Exception):
                unsubscribe(handle)
        self._subscriptions.clear()
        if self._watchdog is not None:
            self._watchdog.join(1.0)
            self._watchdog = None
        mavsdk, self._mavsdk = self._mavsdk, None
        for plugin in (self._telemetry, self._action):
            if plugin is not None:
                plugin.destroy()
        self._telemetry = self._action = self._system = None
        if mavsdk is not None:
            mavsdk.destroy()

    # -- housekeeping --------------------------------------------------------------------------

    def poll(self, now_s: float, state: State) -> None:
        """See `VehicleLink.poll` (MAVSDK sends our heartbeat itself)."""
        if self._system is None and self._mavsdk is not None:
            self._find_system()
        if self.flavour is None and self._estimate.detected and self._fatal is None:
            self.flavour = self._px4
            logger.info(
                "vehicle detected over MAVSDK: px4, system %d, mode %s",
                self._system_id, PX4.mode_name(self._estimate.custom_mode),
            )  # fmt: skip
        if self._rerequest and self.flavour is not None:
            self._rerequest = False
            self.execute(RequestStreams())
        if self.flavour is not None and state != State.CONNECTING:
            self._watch_pose_rate(now_s)

    def _watch_pose_rate(self, now_s: float) -> None:
        """Ask for the streams again while the pose arrives much slower than requested."""
        rate_hz = self._pose_rate.slow_rate_hz(now_s)
        if rate_hz is not None:
            logger.info("pose at %.1f Hz, asking MAVSDK for %.0f Hz", rate_hz, self._pose_rate_hz)
            self.execute(RequestStreams())

    # -- sending -------------------------------------------------------------------------------

    def send_setpoint(
        self, command: VelocityCommand, now_s: float, pos_ned_m: FloatArray | None = None
    ) -> float | None:
        """See `VehicleLink.send_setpoint`: one MAVSDK body-frame velocity + yaw-rate setpoint.

        ``pos_ned_m`` is not sent: MAVSDK's setpoints with a position carry a heading, not a
        yaw rate (its re-send is silenced instead, so a lost daemon leaves PX4 no setpoint).

        The NED velocity is rotated into the heading frame with the estimate's heading (PX4
        rotates it back with its own on arrival; the two differ by the yaw turned in the
        latency, about a milliradian).
        """
        from mavsdk.plugins.offboard import Offboard, VelocityBodyYawspeed

        if self.flavour is None or self._system is None:
            return None
        if pos_ned_m is not None and not self._said_no_position:
            self._said_no_position = True
            logger.warning(
                "MAVSDK backend: velocity + yaw-rate setpoints only; the position target of "
                "control.setpoint position_velocity is not sent (MAVSDK's carry a heading)"
            )
        est = self._estimate
        yaw = est.yaw_rad if math.isfinite(est.yaw_rad) else 0.0
        handed_s = self._clock()
        # PX4 rotates by its heading when the setpoint arrives: predict it from the last
        # attitude with the yaw rate we last asked for (a 20 ms old attitude at 1.5 rad/s is
        # 0.03 rad, a 3 % sideways error that the CBF filter does not know about).
        age_s = min(max(handed_s - est.attitude_rx_s, 0.0), _YAW_PREDICTION_MAX_S)
        yaw += self._last_yaw_rate_rad_s * age_s
        v = command.vel_ned_m_s
        forward, right, down = ned_to_heading_frame((float(v[0]), float(v[1]), float(v[2])), yaw)
        setpoint = VelocityBodyYawspeed(forward, right, down, math.degrees(command.yaw_rate_rad_s))
        with self._lock:
            if self._offboard is None:
                self._offboard = Offboard(self._system)
            try:
                self._offboard.set_velocity_body(setpoint)
            except Exception as exc:
                self._counts["send_errors"] += 1
                self._warn.warning_for("send", "MAVSDK refused the setpoint: %s", exc)
                return None
            self._streaming = True
            self._last_setpoint_s = handed_s
        self._last_yaw_rate_rad_s = command.yaw_rate_rad_s
        return handed_s

    def stop_setpoints(self) -> None:
        """See `VehicleLink.stop_setpoints`: silence MAVSDK's own re-send now."""
        self._silence("tick")

    def _silence(self, why: str) -> None:
        """Stop MAVSDK re-sending the last setpoint, without sending anything.

        Destroying the offboard plugin removes its re-send timer (MAVSDK's ``deinit``); the next
        setpoint from the tick makes a new one. Safe from any thread.
        """
        with self._lock:
            if not self._streaming:
                return
            self._streaming = False
            plugin, self._offboard = self._offboard, None
            if plugin is not None:
                plugin.destroy()
        self._counts[f"silenced.{why}"] += 1

    def _watch(self) -> None:
        """Watchdog thread: silence MAVSDK when the tick stopped sending (a stalled loop)."""
        while not self._closing.wait(_WATCH_PERIOD_S):
            if self._streaming and self._clock() - self._last_setpoint_s > self._silence_after_s:
                self._silence("watchdog")
                logger.warning(
                    "no setpoint from the control loop for %.0f ms: MAVSDK's re-send of the "
                    "last setpoint stopped (the autopilot's setpoint-loss failsafe takes over)",
                    1000 * self._silence_after_s,
                )

    def execute(self, action: Action) -> None:
        """See `VehicleLink.execute` (asynchronous: the result comes back later)."""
        if self.flavour is None or self._action is None or self._telemetry is None:
            return
        act, tel = self._action, self._telemetry
        if isinstance(action, SetMode):
            if action.target == "guided":
                with self._lock:
                    offboard = self._offboard
                if offboard is None:
                    logger.warning("cannot start offboard: no setpoint streamed yet")
                    return
                logger.info("commanding mode guided (MAVSDK offboard.start)")
                self._call("offboard", offboard.start_async, mode=True)
                return
            # A safe action: whatever MAVSDK still holds must not fly on after the mode.
            self._silence("action")
            mode = self.flavour.action_mode(action.target)
            logger.info("commanding mode %s (%s)", action.target, PX4.mode_name(
                px4.custom_mode(mode.main, mode.sub)))  # fmt: skip
            # MAVSDK commands PX4's three autonomous safe modes by name, nothing else.
            start = {
                px4.AUTO_LOITER: act.hold_async, px4.AUTO_LAND: act.land_async,
                px4.AUTO_RTL: act.return_to_launch_async,
            }[mode.sub]  # fmt: skip
            self._call(action.target, start, mode=True)
        elif isinstance(action, Arm):
            logger.info("commanding arm")
            self._call("arm", act.arm_async)
        elif isinstance(action, Takeoff):
            logger.info("commanding takeoff to %.1f m", action.height_m)
            act.set_takeoff_altitude_async(action.height_m, lambda *_: None)
            self._call("takeoff", act.takeoff_async)
        elif isinstance(action, RequestStreams):
            self._pose_rate.last_request_s = self._clock()
            for set_rate, hz in (
                (tel.set_rate_position_velocity_ned_async, self._pose_rate_hz),
                (tel.set_rate_attitude_euler_async, self._pose_rate_hz),
                (tel.set_rate_in_air_async, 2.0),
            ):
                set_rate(hz, lambda *_: None)

    def _call(self, what: str, start: Callable[..., None], *, mode: bool = False) -> None:
        """Start one MAVSDK command unless the same one is still waiting for its answer."""
        if what in self._pending:
            return
        self._pending.add(what)

        def done(result: Any) -> None:
            self._pending.discard(what)
            if int(result) == 1:  # SUCCESS in both ActionResult and OffboardResult
                if mode:
                    self._mode_ack_s = self._clock()
                    self._update.accepted()
                return
            self._counts["command_failures"] += 1
            self._warn.warning_for(f"cmd-{what}", "MAVSDK %s: %s", what, result.name.lower())

        start(lambda result, *_: self._to_loop(done, result))


def _read_param(param: Any, name: str) -> float | None:
    """One PX4 parameter as a float (PX4's are typed: float first, then int), None if absent."""
    from mavsdk.plugins.param import ParamError, ParamResult

    try:
        return float(param.get_param_float(name))
    except ParamError as exc:
        if exc.result != ParamResult.WRONG_TYPE:
            return None
    try:
        return float(param.get_param_int(name))
    except ParamError:
        return None
