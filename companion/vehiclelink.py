"""The vehicle as the daemon sees it: an interface, so a MAVSDK backend can sit beside pymavlink.

Two backends implement it: `companion.mavlink.vehicle.MavlinkVehicle` (pymavlink, the default)
and `companion.mavsdk_backend.vehicle.MavsdkVehicle` (MAVSDK, ``connection.backend: mavsdk``). A
backend owns its transport, folds what it receives into an `Estimate` (receive-stamped), and
carries out the state machine's `Action` values in its autopilot's terms. It never sends a
setpoint on its own: `send_setpoint` is called by the daemon's tick only, and a tick that sends
none calls `stop_setpoints` (MAVSDK re-sends the last setpoint at 20 Hz by itself: its backend
must stop that, see MAVLINK.md).
"""

from __future__ import annotations

import asyncio
import contextlib
import math
from collections.abc import Callable, Mapping
from typing import Protocol

from companion.commands import Action, SafeAction, State
from companion.estimate import Estimate
from companion.mavlink.flavour import Flavour
from companion.types import FloatArray, VelocityCommand


class VehicleLink(Protocol):
    """A connection to one vehicle."""

    @property
    def estimate(self) -> Estimate:
        """The latest estimate (pose, mode, armed, with receive stamps)."""
        ...

    @property
    def autopilot(self) -> str | None:
        """``px4`` / ``ardupilot`` once detected, else None."""
        ...

    @property
    def fatal(self) -> Exception | None:
        """An error that makes flying impossible (wrong or unsupported autopilot), or None."""
        ...

    @property
    def prestream_s(self) -> float:
        """How long setpoints must stream before the guided mode is accepted."""
        ...

    @property
    def takeoff_by_command(self) -> bool:
        """True if the vehicle needs a takeoff command (setpoints are ignored on the ground)."""
        ...

    @property
    def bad_messages(self) -> int:
        """Received messages dropped as malformed or invalid."""
        ...

    @property
    def connected(self) -> bool:
        """The transport is up (False while a lost TCP / serial link is being reopened)."""
        ...

    @property
    def reboots(self) -> int:
        """Autopilot reboots seen so far (each one forgets the pose)."""
        ...

    def counters(self) -> dict[str, int]:
        """Link counters by name (what was dropped and why, reconnects...), for logs."""
        ...

    @property
    def mode_ack_s(self) -> float:
        """Receive time of the last ACCEPTED mode command addressed to us (-inf: none)."""
        ...

    @property
    def param_values(self) -> Mapping[str, float]:
        """Autopilot parameters received since they were last requested, decoded."""
        ...

    def request_params(self, names: tuple[str, ...]) -> None:
        """Ask the autopilot for these parameters (answers land in `param_values`)."""
        ...

    async def open(self) -> None:
        """Open the transport (raises `companion.errors.LinkError`)."""
        ...

    def set_pose_listener(self, listener: Callable[[], None] | None) -> None:
        """Call ``listener()`` on the event loop after each received position or attitude.

        The listener only looks at `estimate` and wakes the loop (early wake); it must not
        block and must never send anything.
        """
        ...

    def close(self) -> None:
        """Close the transport (idempotent)."""
        ...

    def poll(self, now_s: float, state: State) -> None:
        """Housekeeping from the tick: detection, our heartbeat (1 Hz), stream health."""
        ...

    def in_guided_mode(self) -> bool:
        """The autopilot is in the mode that follows our setpoints."""
        ...

    def action_mode(self) -> SafeAction | None:
        """The safe action whose mode the autopilot is in, if any."""
        ...

    def mode_name(self) -> str:
        """Human name of the current mode ('' before detection)."""
        ...

    def send_setpoint(
        self, command: VelocityCommand, now_s: float, pos_ned_m: FloatArray | None = None
    ) -> float | None:
        """Send one velocity + yaw-rate setpoint now (``pos_ned_m``: plus a position target).

        With a position the velocity is its feed-forward, so an autopilot that stops hearing
        from us holds (PX4) or stops at (ArduCopter, after GUID_TIMEOUT) a position target.

        Returns:
            The monotonic time the datagram was handed to the OS, or None if it was not sent.
            (The stamp is taken before the send call: on a loaded host the call itself can
            return late because the receiver was woken on our CPU, after delivery.)
        """
        ...

    def stop_setpoints(self) -> None:
        """This tick sends no setpoint: make sure none goes out by itself until the next one."""
        ...

    def execute(self, action: Action) -> None:
        """Send the commands that carry out ``action``."""
        ...

    async def wait_update(self, timeout_s: float) -> bool:
        """Wait for the next heartbeat or mode ACK; True if one came (for shutdown)."""
        ...

    def mode_accepted(self) -> bool:
        """True if a mode command was ACCEPTED since the last `wait_update` call began."""
        ...


class PoseRateWatch:
    """When to ask for the pose streams again: they arrive much slower than requested.

    A SET_MESSAGE_INTERVAL can be lost like any datagram, and ArduPilot streams the pose at a
    few Hz until asked: without this, one lost request would leave the pose-staleness failsafe
    a hair-trigger for the whole flight. Shared by the backends; `count` is bumped per pose.
    """

    def __init__(self, rate_hz: float) -> None:
        self.rate_hz = rate_hz
        self.count = 0
        self.last_request_s = -math.inf
        self._window: tuple[float, int] | None = None

    def slow_rate_hz(self, now_s: float) -> float | None:
        """The measured rate if the streams should be requested now, else None."""
        if self._window is None:
            self._window = (now_s, self.count)
            return None
        t0, n0 = self._window
        if now_s - t0 < 1.0:
            return None
        rate_hz = (self.count - n0) / (now_s - t0)
        self._window = (now_s, self.count)
        if rate_hz < 0.6 * self.rate_hz and now_s - self.last_request_s >= 2.0:
            return rate_hz
        return None


class UpdateSignal:
    """`VehicleLink.wait_update` and `mode_accepted` for a backend: heartbeats and mode ACKs."""

    def __init__(self) -> None:
        self._event = asyncio.Event()
        self.mode_accepted = False

    def heartbeat(self) -> None:
        """A heartbeat came."""
        self._event.set()

    def accepted(self) -> None:
        """A mode command was accepted."""
        self.mode_accepted = True
        self._event.set()

    async def wait(self, timeout_s: float) -> bool:
        """Wait for the next heartbeat or acceptance; True if one came."""
        self._event.clear()
        self.mode_accepted = False
        with contextlib.suppress(TimeoutError):
            async with asyncio.timeout(timeout_s):
                await self._event.wait()
                return True
        return False


class VehicleBasics:
    """What every backend answers the same way, from its estimate, flavour and signals.

    Mixed into a backend that keeps ``flavour`` (None until detected), ``_estimate``,
    ``_fatal``, ``_update`` (an `UpdateSignal`) and ``_pose_listener``.
    """

    flavour: Flavour | None
    _estimate: Estimate
    _fatal: Exception | None
    _update: UpdateSignal
    _pose_listener: Callable[[], None] | None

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
    def reboots(self) -> int:
        """See `VehicleLink.reboots`."""
        return self._estimate.reboots

    def set_pose_listener(self, listener: Callable[[], None] | None) -> None:
        """See `VehicleLink.set_pose_listener`."""
        self._pose_listener = listener

    def in_guided_mode(self) -> bool:
        """See `VehicleLink.in_guided_mode` (the reported mode, nothing else)."""
        return self.flavour is not None and self.flavour.is_guided(self._estimate.custom_mode)

    def action_mode(self) -> SafeAction | None:
        """See `VehicleLink.action_mode`."""
        return self.flavour.action_of(self._estimate.custom_mode) if self.flavour else None

    def mode_name(self) -> str:
        """See `VehicleLink.mode_name`."""
        return self.flavour.mode_name(self._estimate.custom_mode) if self.flavour else ""

    async def wait_update(self, timeout_s: float) -> bool:
        """See `VehicleLink.wait_update`."""
        return await self._update.wait(timeout_s)

    def mode_accepted(self) -> bool:
        """See `VehicleLink.mode_accepted`."""
        return self._update.mode_accepted
