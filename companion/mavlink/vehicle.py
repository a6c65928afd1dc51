"""`MavlinkVehicle`: the daemon's `VehicleLink` over pymavlink (codec + asyncio link + flavour).

Folds received events into the `Estimate`, detects the autopilot from its heartbeat, sends our
heartbeat as an onboard computer (from the daemon's tick, which knows the state), asks for the
streams again while the pose arrives too slowly, and turns the state machine's actions into
DO_SET_MODE / ARM / TAKEOFF / SET_MESSAGE_INTERVAL in the autopilot's numbers.

Identity: the first autopilot heartbeat (of ``vehicle_system_id`` if pinned) locks the vehicle's
system and component id and, on ``udpin``, its source address. Everything else is counted and
ignored (``foreign``); a second autopilot is logged at most once per 5 s and never followed.
Pose samples that do not advance on the vehicle's clock are counted and dropped; a reboot of the
autopilot (its clock going back) forgets the pose and asks for the streams again.

Signing (optional): every packet sent is signed, only packets signed with our key are read,
and the signing timestamp is saved every 10 s (off the event loop) and at close, so a restart
never signs with an old one.
"""

from __future__ import annotations

import asyncio
import logging
import math
import time
from collections import Counter
from collections.abc import Callable, Mapping
from typing import get_args

from companion.commands import Action, Arm, RequestStreams, SafeAction, SetMode, State, Takeoff
from companion.errors import LinkError
from companion.estimate import Drop, Estimate, fold_checked
from companion.mavlink import events as ev
from companion.mavlink.autopilot import flavour_by_name, flavour_for
from companion.mavlink.codec import MavlinkCodec, decode_param
from companion.mavlink.flavour import AutopilotName, Flavour
from companion.mavlink.link import Address, Backoff, MavlinkLink
from companion.mavlink.signing import (
    SigningError,
    SigningSetup,
    start_timestamp,
    timestamp_from_unix,
)
from companion.mavlink.url import LinkUrl
from companion.ratelimit import RateLimitedLogger
from companion.types import FloatArray, VelocityCommand
from companion.vehiclelink import PoseRateWatch, UpdateSignal, VehicleBasics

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
_SIGNING_SAVE_PERIOD_S = 10.0
"""How often the signing timestamp is saved (a restart signs from one minute past it)."""


def _action_mode_name(flavour: Flavour, action: SafeAction) -> str:
    mode = flavour.action_mode(action)
    return next((n for n, m in flavour.safe_modes.items() if m == mode), str(mode))


class MavlinkVehicle(VehicleBasics):
    """One vehicle over MAVLink.

    Args:
        url: Where the vehicle is.
        expected: ``px4`` / ``ardupilot`` to refuse any other autopilot, or None.
        system_id: Our system id, or None to adopt the vehicle's.
        pose_rate_hz: LOCAL_POSITION_NED and ATTITUDE rate to ask for.
        want_origin: Also ask for GPS_GLOBAL_ORIGIN and HOME_POSITION (geodetic goals).
        vehicle_system_id: Fly only the autopilot with this system id (None: the first one).
        signing: Sign with this key and accept only packets signed with it (None: no signing).
        backoff: Waits between attempts to reopen a lost TCP / serial link.
        clock: Monotonic clock (receive stamps).
        wall_clock: Unix time (the signing timestamp follows it).
        action_modes: Per autopilot name, the mode name of each safe action (the flavour's
            defaults otherwise).
    """

    def __init__(
        self,
        url: LinkUrl,
        *,
        expected: AutopilotName | None = None,
        system_id: int | None = None,
        pose_rate_hz: float = 50.0,
        want_origin: bool = False,
        vehicle_system_id: int | None = None,
        signing: SigningSetup | None = None,
        backoff: Backoff | None = None,
        clock: Callable[[], float] = time.monotonic,
        wall_clock: Callable[[], float] = time.time,
        action_modes: Mapping[str, Mapping[str, str]] | None = None,
    ) -> None:
        self.codec = MavlinkCodec(system_id=system_id or vehicle_system_id or 1)
        self.link = MavlinkLink(url, self._on_events, self.codec, clock, backoff=backoff)
        self.flavour: Flavour | None = None
        self._estimate = Estimate()
        self._expected = flavour_by_name(expected) if expected is not None else None
        self._adopt_sysid = system_id is None
        self._pose_rate_hz = pose_rate_hz
        self._want_origin = want_origin
        self._clock = clock
        self._fatal: LinkError | None = None
        self._last_heartbeat_s = -math.inf
        self._pose_rate = PoseRateWatch(pose_rate_hz)
        self._update = UpdateSignal()
        self._pose_listener: Callable[[], None] | None = None
        self._pin = vehicle_system_id
        self._vehicle_addr: Address | None = None
        self._counts: Counter[str] = Counter()
        self._warn = RateLimitedLogger(logger, 5.0, clock)
        self._rerequest = False
        self._signing = signing
        self._wall_clock = wall_clock
        self._next_signing_save_s = -math.inf
        self._signing_save: asyncio.Future[None] | None = None
        self._action_modes = action_modes or {}
        self._mode_ack_s = -math.inf
        self._params: dict[str, float] = {}
        self._raw_params: dict[str, tuple[float, int]] = {}

    # -- VehicleLink properties ----------------------------------------------------------------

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
    def mode_ack_s(self) -> float:
        """See `VehicleLink.mode_ack_s`."""
        return self._mode_ack_s

    @property
    def param_values(self) -> Mapping[str, float]:
        """See `VehicleLink.param_values`."""
        return self._params

    @property
    def connected(self) -> bool:
        """See `VehicleLink.connected`."""
        return self.link.connected

    def counters(self) -> dict[str, int]:
        """See `VehicleLink.counters`."""
        d, k, c = self.codec.stats, self.link.stats, self._counts
        return {
            "messages": d.messages,
            "accepted": c["accepted"],
            "dropped": sum(c[reason] for reason in get_args(Drop)),
            "bad_data": d.bad_data,
            "bad_chunks": d.bad_chunks,
            "rejected": d.rejected,
            "ignored": d.ignored,
            "undetected": c["undetected"],
            "foreign": c["foreign"],
            "second_autopilot": c["second_autopilot"],
            "duplicate": c["duplicate"],
            "reordered": c["reordered"],
            "out_of_bounds": c["out_of_bounds"],
            "reboots": c["reboot"],
            "unsigned": d.unsigned,
            "bad_signature": d.bad_signature,
            "replayed": d.replayed,
            "signing_save_errors": c["signing_save_errors"],
            "disconnects": k.disconnects,
            "reconnect_attempts": k.reconnect_attempts,
            "reconnects": k.reconnects,
            "send_dropped": k.send_dropped,
            "send_errors": k.send_errors,
        }

    @property
    def url(self) -> LinkUrl:
        """The connection URL."""
        return self.link.url

    # -- I/O -----------------------------------------------------------------------------------

    async def open(self) -> None:
        """See `VehicleLink.open` (also raises `SigningError`: the timestamp cannot be kept)."""
        if self._signing is not None:
            self._start_signing(self._signing)
        await self.link.open()

    def _start_signing(self, signing: SigningSetup) -> None:
        stored, why = signing.store.load()
        if stored is None and why != "no timestamp file yet":
            logger.warning("signing: %s (%s); starting from the clock", why, signing.store.path)
        first = start_timestamp(stored, self._wall_clock())
        try:
            # Saved before anything is signed: a daemon that cannot keep its timestamp must not
            # start, or its next restart could sign with timestamps the autopilot already saw.
            signing.store.save(first)
        except OSError as exc:
            raise SigningError(
                f"cannot write the signing timestamp file {signing.store.path}: "
                f"{exc.strerror or exc} (set connection.signing.timestamp_file)"
            ) from exc
        self.codec.setup_signing(signing.key, first, signing.link_id)
        logger.info(
            "MAVLink signing on (link id %d): unsigned and wrongly signed packets are dropped; "
            "timestamp kept in %s",
            signing.link_id, signing.store.path,
        )  # fmt: skip

    def close(self) -> None:
        """See `VehicleLink.close` (the signing timestamp is saved one last time)."""
        self.link.close()
        if self._signing is not None and self.codec.signing:
            try:
                self._signing.store.save(self.codec.signing_timestamp)
            except OSError as exc:
                logger.warning("signing: cannot save the timestamp at exit: %s", exc)

    def _on_events(self, events: list[ev.Event], rx_s: float, addr: Address | None) -> None:
        est = self._estimate
        counts = self._counts
        # udpin: once locked, a datagram from any other address is not the vehicle's.
        elsewhere = self._vehicle_addr is not None and addr != self._vehicle_addr
        pose_in = False
        for e in events:
            if elsewhere:
                self._ignore(e, "foreign", addr)
                continue
            detected = est.detected
            est, drop = fold_checked(est, e, rx_s, self._pin)
            if drop is not None:
                self._ignore(e, drop, addr)
                continue
            counts["accepted"] += 1
            if not detected and est.detected and addr is not None:
                self._vehicle_addr = addr
                self.link.lock_peer(addr)
            if isinstance(e, ev.LocalPosition):
                self._pose_rate.count += 1
                pose_in = True
            elif isinstance(e, ev.Attitude):
                pose_in = True
            elif isinstance(e, ev.Heartbeat):
                self._update.heartbeat()
            elif (
                isinstance(e, ev.CommandAck)
                and e.command == ev.MAV_CMD_DO_SET_MODE
                and e.accepted
                and self._ack_is_ours(e)
            ):
                self._mode_ack_s = rx_s
                self._update.accepted()
            elif isinstance(e, ev.ParamValue):
                self._raw_params[e.name] = (e.wire_value, e.param_type)
                self._decode_params()
            elif isinstance(e, ev.StatusText):
                logger.info("vehicle says: %s", e.text)
        self._estimate = est
        if pose_in and self._pose_listener is not None:
            self._pose_listener()

    def _ack_is_ours(self, ack: ev.CommandAck) -> bool:
        """An ACK for our command, not for a ground station's (targets 0: not filled in)."""
        if ack.target_system == 0 and ack.target_component == 0:
            return True
        return (ack.target_system, ack.target_component) == (
            self.codec.system_id,
            self.codec.component_id,
        )

    def _decode_params(self) -> None:
        if self.flavour is None:
            return  # the encoding (PX4 bytewise, ArduPilot cast) is known once detected
        bytewise = self.flavour.name == "px4"
        for name, (wire, ptype) in self._raw_params.items():
            self._params[name] = decode_param(wire, ptype, bytewise)

    def request_params(self, names: tuple[str, ...]) -> None:
        """See `VehicleLink.request_params`."""
        est = self._estimate
        if self.flavour is None:
            return
        for name in names:
            self._raw_params.pop(name, None)
            self._params.pop(name, None)
            logger.info("reading parameter %s", name)
            self.link.send(
                self.codec.encode_param_request_read(est.system_id, est.component_id, name)
            )

    def _ignore(self, e: ev.Event, drop: Drop, addr: Address | None) -> None:
        """Count an event the estimate did not take; say so when it matters."""
        self._counts[drop] += 1
        est = self._estimate
        if (
            drop == "foreign"
            and isinstance(e, ev.Heartbeat)
            and e.is_autopilot
            and (est.detected or self._pin is not None)
        ):
            self._counts["second_autopilot"] += 1
            where = f" from {addr[0]}:{addr[1]}" if addr is not None else ""
            ours = (
                f"system {est.system_id} component {est.component_id}"
                if est.detected
                else f"system {self._pin} (connection.vehicle_system_id)"
            )
            self._warn.warning_for(
                "second-autopilot",
                "ignoring an autopilot that is not our vehicle: system %d component %d%s "
                "(we fly %s)",
                e.system_id, e.component_id, where, ours,
            )  # fmt: skip
        elif drop == "reboot":
            self._rerequest = True
            what = "LOCAL_POSITION_NED" if isinstance(e, ev.LocalPosition) else "ATTITUDE"
            last = (
                est.pose_time_boot_s
                if isinstance(e, ev.LocalPosition)
                else est.attitude_time_boot_s
            )
            logger.warning(
                "autopilot rebooted? %s time went back from %.3f s to %.3f s: pose and origin "
                "forgotten, streams requested again",
                what, last, getattr(e, "time_boot_s", math.nan),
            )  # fmt: skip
        elif drop == "out_of_bounds":
            self._warn.warning_for("out-of-bounds", "dropped a pose with impossible values: %s", e)

    # -- housekeeping --------------------------------------------------------------------------

    def poll(self, now_s: float, state: State) -> None:
        """See `VehicleLink.poll`."""
        if self.flavour is None and self._estimate.detected and self._fatal is None:
            self._detect()
        if now_s - self._last_heartbeat_s >= 1.0:
            self._last_heartbeat_s = now_s
            if self.codec.signing:
                # Sign on the real clock's time when it is ahead (pymavlink only counts packets).
                self.codec.advance_signing_timestamp(timestamp_from_unix(self._wall_clock()))
            self.link.send(self.codec.encode_heartbeat(_SYSTEM_STATUS[state]))
        if self._signing is not None and now_s >= self._next_signing_save_s:
            self._next_signing_save_s = now_s + _SIGNING_SAVE_PERIOD_S
            self._save_signing_timestamp()
        if self._rerequest and self.flavour is not None:
            # A rebooted autopilot forgot our SET_MESSAGE_INTERVALs (and maybe its origin).
            self._rerequest = False
            self.execute(RequestStreams())
        if self.flavour is not None and state != State.CONNECTING:
            self._watch_pose_rate(now_s)

    def _save_signing_timestamp(self) -> None:
        """Save the signing timestamp on a worker thread (an SD card can stall for 100 ms)."""
        if self._signing is None or not self.codec.signing:
            return
        if self._signing_save is not None and not self._signing_save.done():
            return
        fut = asyncio.get_running_loop().run_in_executor(
            None, self._signing.store.save, self.codec.signing_timestamp
        )
        fut.add_done_callback(self._saved)
        self._signing_save = fut

    def _saved(self, fut: asyncio.Future[None]) -> None:
        exc = None if fut.cancelled() else fut.exception()
        if exc is not None:
            self._counts["signing_save_errors"] += 1
            self._warn.warning_for(
                "signing-save", "signing: cannot save the timestamp (%d failures): %s",
                self._counts["signing_save_errors"], exc,
            )  # fmt: skip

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
        modes = self._action_modes.get(flavour.name)
        self.flavour = flavour.with_action_modes(modes) if modes else flavour
        self._decode_params()
        if self._adopt_sysid:
            self.codec.set_system_id(est.system_id)
        logger.info(
            "vehicle detected: %s, system %d component %d, mode %s; safe actions: %s",
            flavour.name, est.system_id, est.component_id, flavour.mode_name(est.custom_mode),
            ", ".join(f"{a} = {_action_mode_name(self.flavour, a)}" for a in _ACTIONS),
        )  # fmt: skip

    def _watch_pose_rate(self, now_s: float) -> None:
        """Ask for the streams again while the pose arrives much slower than requested."""
        rate_hz = self._pose_rate.slow_rate_hz(now_s)
        if rate_hz is not None:
            logger.info(
                "pose arrives at %.1f Hz, asking for %.0f Hz again", rate_hz, self._pose_rate_hz
            )
            self.execute(RequestStreams())

    # -- sending -------------------------------------------------------------------------------

    def send_setpoint(
        self, command: VelocityCommand, now_s: float, pos_ned_m: FloatArray | None = None
    ) -> float | None:
        """See `VehicleLink.send_setpoint` (time_boot_ms is our own monotonic time)."""
        est = self._estimate
        if self.flavour is None:
            return None
        sysid, compid = est.system_id, est.component_id
        if pos_ned_m is None:
            data = self.codec.encode_velocity_setpoint(command, now_s, sysid, compid)
        else:
            data = self.codec.encode_position_velocity_setpoint(
                command, pos_ned_m, now_s, sysid, compid
            )
        handed_s = self._clock()
        return handed_s if self.link.send(data) else None

    def stop_setpoints(self) -> None:
        """See `VehicleLink.stop_setpoints` (nothing to do: only the tick sends setpoints)."""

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
            self._pose_rate.last_request_s = self._clock()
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
