"""`MavlinkVehicle`: the daemon's `VehicleLink` over pymavlink (codec + asyncio link + flavour).

Folds received events into the `Estimate`, detects the autopilot from its heartbeat, sends our
heartbeat as an onboard computer (from the daemon's tick, which knows the state), asks for the
streams again while the pose arrives too slowly, and turns the state machine's actions into
DO_SET_MODE / ARM / TAKEOFF / SET_MESSAGE_INTERVAL in the autopilot's numbers.
"""

from __future__ import annotations

import asyncio
import contextlib
import logging
import math
import time
from collections.abc import Callable

from companion.daemon.machine import (
    Action,
    Arm,
    RequestStreams,
    SafeAction,
    SetMode,
    State,
    Takeoff,
)
from companion.errors import LinkError
from companion.estimate import Estimate, fold
from companion.mavlink import events as ev
from companion.mavlink.autopilot import AutopilotName, Flavour, flavour_by_name, flavour_for
from companion.mavlink.codec import MavlinkCodec
from companion.mavlink.link import MavlinkLink
from companion.mavlink.url import LinkUrl
from companion.types import VelocityCommand

logger = logging.getLogger(__name__)

_ACTIONS: tuple[SafeAction, ...] = ("hold", "land", "rtl")
_SYSTEM_STATUS = {
    State.CONNECTING: ev.MAV_STATE_STANDBY,
    State.WAITING_FOR_POSITION: ev.MAV_STATE_STANDBY,
    State.READY: ev.MAV_STATE_STANDBY,
    State.ENGAGING: ev.MAV_STATE_ACTIVE,
    State.NAVIGATING: ev.MAV_STATE_ACTIVE,
    State.ARRIVED: ev.MAV_STATE_STANDBY,
    State.HOLDING: ev.MAV_STATE_ACTIVE,
    State.FAILSAFE: ev.MAV_STATE_CRITICAL,
    State.YIELDED: ev.MAV_STATE_STANDBY,
}


class MavlinkVehicle:
    """One vehicle over MAVLink.

    Args:
        url: Where the vehicle is.
        expected: ``px4`` / ``ardupilot`` to refuse any other autopilot, or None.
        system_id: Our system id, or None to adopt the vehicle's.
        pose_rate_hz: LOCAL_POSITION_NED and ATTITUDE rate to ask for.
        want_origin: Also ask for GPS_GLOBAL_ORIGIN and HOME_POSITION (geodetic goals).
        clock: Monotonic clock (receive stamps).
    """

    def __init__(
        self,
        url: LinkUrl,
        *,
        expected: AutopilotName | None = None,
        system_id: int | None = None,
        pose_rate_hz: float = 50.0,
        want_origin: bool = False,
        clock: Callable[[], float] = time.monotonic,
    ) -> None:
        self.codec = MavlinkCodec(system_id=system_id or 1)
        self.link = MavlinkLink(url, self._on_events, self.codec, clock)
        self.flavour: Flavour | None = None
        self._estimate = Estimate()
        self._expected = flavour_by_name(expected) if expected is not None else None
        self._adopt_sysid = system_id is None
        self._pose_rate_hz = pose_rate_hz
        self._want_origin = want_origin
        self._clock = clock
        self._fatal: LinkError | None = None
        self._last_heartbeat_s = -math.inf
        self._pose_count = 0
        self._rate_window: tuple[float, int] | None = None
        self._last_stream_request_s = -math.inf
        self._update = asyncio.Event()
        self._mode_accepted = False
        self._pose_listener: Callable[[], None] | None = None

    # -- VehicleLink properties ----------------------------------------------------------------

    @property
    def estimate(self) -> Estimate:
        """See `VehicleLink.estimate`."""
        return self._estimate

    @property
    def autopilot(self) -> str | None:
        """See `VehicleLink.autopilot`."""
        return self.flavour.name if self.flavour else None

    @property
    def fatal(self) -> Exception | None:
        """See `VehicleLink.fatal`."""
        return self._fatal

    @property
    def prestream_s(self) -> float:
        """See `VehicleLink.prestream_s`."""
        return self.flavour.prestream_s if self.flavour else 0.0

    @property
    def takeoff_by_command(self) -> bool:
        """See `VehicleLink.takeoff_by_command`."""
        return self.flavour.takeoff_by_command if self.flavour else False

    @property
    def bad_messages(self) -> int:
        """See `VehicleLink.bad_messages`."""
        return self.codec.stats.dropped

    @property
    def url(self) -> LinkUrl:
        """The connection URL."""
        return self.link.url

    # -- I/O -----------------------------------------------------------------------------------

    async def open(self) -> None:
        """See `VehicleLink.open`."""
        await self.link.open()

    def close(self) -> None:
        """See `VehicleLink.close`."""
        self.link.close()

    def set_pose_listener(self, listener: Callable[[], None] | None) -> None:
        """See `VehicleLink.set_pose_listener`."""
        self._pose_listener = listener

    def _on_events(self, events: list[ev.Event], rx_s: float) -> None:
        est = self._estimate
        pose_in = False
        for e in events:
            est = fold(est, e, rx_s)
            if isinstance(e, ev.LocalPosition) and est.pose_rx_s == rx_s:
                self._pose_count += 1
                pose_in = True
            elif isinstance(e, ev.Attitude) and est.attitude_rx_s == rx_s:
                pose_in = True
            elif isinstance(e, ev.Heartbeat) and est.heartbeat_rx_s == rx_s:
                self._update.set()
            elif (
                isinstance(e, ev.CommandAck)
                and e.command == ev.MAV_CMD_DO_SET_MODE
                and e.accepted
                and e.system_id == est.system_id
            ):
                self._mode_accepted = True
                self._update.set()
            elif isinstance(e, ev.StatusText) and e.system_id == est.system_id:
                logger.info("vehicle says: %s", e.text)
        self._estimate = est
        if pose_in and self._pose_listener is not None:
            self._pose_listener()

    # -- housekeeping --------------------------------------------------------------------------

    def poll(self, now_s: float, state: State) -> None:
        """See `VehicleLink.poll`."""
        if self.flavour is None and self._estimate.detected and self._fatal is None:
            self._detect()
        if now_s - self._last_heartbeat_s >= 1.0:
            self._last_heartbeat_s = now_s
            self.link.send(self.codec.encode_heartbeat(_SYSTEM_STATUS[state]))
        if self.flavour is not None and state != State.CONNECTING:
            self._watch_pose_rate(now_s)

    def _detect(self) -> None:
        est = self._estimate
        try:
            flavour = flavour_for(est.autopilot)
        except LinkError as exc:
            self._fatal = exc
            return
        if self._expected is not None and flavour is not self._expected:
            self._fatal = LinkError(
                f"expected a {self._expected.name} autopilot, the vehicle is {flavour.name}"
            )
            return
        self.flavour = flavour
        if self._adopt_sysid:
            self.codec.set_system_id(est.system_id)
        logger.info(
            "vehicle detected: %s, system %d component %d, mode %s",
            flavour.name, est.system_id, est.component_id, flavour.mode_name(est.custom_mode),
        )  # fmt: skip

    def _watch_pose_rate(self, now_s: float) -> None:
        """Ask for the streams again while the pose arrives much slower than requested.

        A SET_MESSAGE_INTERVAL can be lost like any datagram, and ArduPilot streams the pose at
        a few Hz until asked: without this, one lost request would leave the pose-staleness
        failsafe a hair-trigger for the whole flight.
        """
        if self._rate_window is None:
            self._rate_window = (now_s, self._pose_count)
            return
        t0, n0 = self._rate_window
        if now_s - t0 < 1.0:
            return
        rate_hz = (self._pose_count - n0) / (now_s - t0)
        self._rate_window = (now_s, self._pose_count)
        if rate_hz < 0.6 * self._pose_rate_hz and now_s - self._last_stream_request_s >= 2.0:
            logger.info(
                "pose arrives at %.1f Hz, asking for %.0f Hz again", rate_hz, self._pose_rate_hz
            )
            self.execute(RequestStreams())

    # -- modes ---------------------------------------------------------------------------------

    def in_guided_mode(self) -> bool:
        """See `VehicleLink.in_guided_mode`."""
        return self.flavour is not None and self.flavour.is_guided(self._estimate.custom_mode)

    def action_mode(self) -> SafeAction | None:
        """See `VehicleLink.action_mode`."""
        if self.flavour is None:
            return None
        for a in _ACTIONS:
            if self.flavour.is_action_mode(self._estimate.custom_mode, a):
                return a
        return None

    def mode_name(self) -> str:
        """See `VehicleLink.mode_name`."""
        return self.flavour.mode_name(self._estimate.custom_mode) if self.flavour else ""

    # -- sending -------------------------------------------------------------------------------

    def send_setpoint(self, command: VelocityCommand, now_s: float) -> float | None:
        """See `VehicleLink.send_setpoint` (time_boot_ms is our own monotonic time)."""
        est = self._estimate
        if self.flavour is None:
            return None
        data = self.codec.encode_velocity_setpoint(command, now_s, est.system_id, est.component_id)
        handed_s = self._clock()
        return handed_s if self.link.send(data) else None

    def execute(self, action: Action) -> None:
        """See `VehicleLink.execute`."""
        fl, est = self.flavour, self._estimate
        if fl is None:
            return
        sysid, compid, c = est.system_id, est.component_id, self.codec
        if isinstance(action, SetMode):
            mode = fl.guided if action.target == "guided" else fl.action_mode(action.target)
            logger.info("commanding mode %s", action.target)
            self.link.send(c.encode_set_mode(sysid, compid, mode.main, mode.sub))
        elif isinstance(action, Arm):
            logger.info("commanding arm")
            self.link.send(c.encode_arm(sysid, compid))
        elif isinstance(action, Takeoff):
            logger.info("commanding takeoff to %.1f m", action.height_m)
            self.link.send(c.encode_takeoff(sysid, compid, action.height_m))
        elif isinstance(action, RequestStreams):
            self._last_stream_request_s = self._clock()
            # One datagram: an autopilot that starts a stream at its request then starts the
            # two pose streams on the same step, so a tick never waits for the second half of
            # a pose (the split between them adds to the pose-to-setpoint latency).
            self.link.send(
                b"".join(
                    c.encode_set_message_interval(sysid, compid, msg_id, hz)
                    for msg_id, hz in (
                        (ev.MSG_ID_LOCAL_POSITION_NED, self._pose_rate_hz),
                        (ev.MSG_ID_ATTITUDE, self._pose_rate_hz),
                        (ev.MSG_ID_EXTENDED_SYS_STATE, 2.0),
                    )
                )
            )
            if self._want_origin:
                self.link.send(c.encode_request_message(sysid, compid, ev.MSG_ID_GPS_GLOBAL_ORIGIN))
                self.link.send(c.encode_request_message(sysid, compid, ev.MSG_ID_HOME_POSITION))

    async def wait_update(self, timeout_s: float) -> bool:
        """See `VehicleLink.wait_update`."""
        self._update.clear()
        self._mode_accepted = False
        with contextlib.suppress(TimeoutError):
            async with asyncio.timeout(timeout_s):
                await self._update.wait()
                return True
        return False

    def mode_accepted(self) -> bool:
        """See `VehicleLink.mode_accepted`."""
        return self._mode_accepted
