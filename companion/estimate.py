"""Pure fold of decoded MAVLink events into a vehicle state estimate with receive stamps.

``fold(estimate, event, rx_s)`` returns a new `Estimate`; it never does I/O and never reads a
clock: ``rx_s`` is the monotonic receive time the transport stamped. Only events from the
vehicle's autopilot (the first heartbeat with ``autopilot != INVALID``, of the pinned system id
if there is one, picks it) change the estimate, so a GCS, another companion or a second
autopilot on the same link cannot move our pose or change the mode we believe.

A pose sample counts only if it is new on the vehicle's own clock: per message type
(LOCAL_POSITION_NED, ATTITUDE) its ``time_boot`` must be later than the last one taken, so a
duplicated, reordered or replayed sample never refreshes the pose's age. A stamp going back by
more than `REBOOT_STEP_S` is an autopilot reboot: the pose and the origin are forgotten (a fresh
detection; the stale pose trips the failsafe) and the new clock is followed from its next
sample. `fold_checked` says why a sample was dropped, so the caller can count it.
"""

from __future__ import annotations

import math
from typing import Literal, NamedTuple

from companion.mavlink.events import (
    MAV_LANDED_STATE_IN_AIR,
    MAV_LANDED_STATE_ON_GROUND,
    REBOOT_STEP_S,
    Attitude,
    CommandAck,
    Event,
    ExtendedSysState,
    GlobalOrigin,
    Heartbeat,
    LocalPosition,
    StatusText,
    attitude_problem,
    position_problem,
)
from companion.types import FloatArray, VehicleState

NEVER = -math.inf

Drop = Literal["undetected", "foreign", "duplicate", "reordered", "reboot", "out_of_bounds"]
"""Why `fold_checked` did not take an event.

``undetected``: a message other than a heartbeat before any vehicle was detected;
``foreign``: not from the vehicle (another system or component, a GCS heartbeat, an autopilot
other than the pinned one); ``duplicate``: a pose sample with the same vehicle time
as the last one taken; ``reordered``: an older one (late, replayed); ``reboot``: older by more
than `REBOOT_STEP_S` (the pose was reset); ``out_of_bounds``: non-finite or physically
impossible values.
"""


class Estimate(NamedTuple):
    """Everything the daemon knows about the vehicle, each part with its receive time.

    A NamedTuple rather than a frozen dataclass: the fold runs for every received message and
    ``_replace`` is an order of magnitude cheaper than `dataclasses.replace`.

    Attributes:
        system_id: Vehicle system id (0 until detected).
        component_id: Autopilot component id (0 until detected).
        autopilot: MAV_AUTOPILOT id of the vehicle (0 until detected).
        heartbeat_rx_s: Monotonic receive time of the last autopilot heartbeat.
        custom_mode: Autopilot-specific mode from the last heartbeat.
        base_mode: MAV_MODE_FLAG bits from the last heartbeat.
        armed: Armed flag from the last heartbeat.
        pos_ned_m: Local NED position, m.
        vel_ned_m_s: Local NED velocity, m/s.
        pose_rx_s: Receive time of the last LOCAL_POSITION_NED.
        pose_time_boot_s: Vehicle boot time stamp of that message.
        yaw_rad: Heading from ATTITUDE.
        attitude_rx_s: Receive time of the last ATTITUDE.
        landed_state: MAV_LANDED_STATE (0 unknown).
        origin_lat_deg: Latitude of the local origin (nan until known).
        origin_lon_deg: Longitude of the local origin (nan until known).
        origin_alt_amsl_m: Altitude AMSL of the local origin (nan until known).
        last_ack: Last COMMAND_ACK (command, result) from the vehicle.
        last_text: Last STATUSTEXT from the vehicle.
        mode_changes: Number of heartbeats whose custom_mode differed from the previous one.
        attitude_time_boot_s: Vehicle boot time stamp of the last ATTITUDE.
        reboots: Autopilot reboots seen (a pose stamp went back by more than a second).

    After a reboot ``pose_time_boot_s`` / ``attitude_time_boot_s`` hold the new clock's first
    stamp while the pose itself is unknown (``pose_rx_s`` / ``attitude_rx_s`` are `NEVER`).
    """

    system_id: int = 0
    component_id: int = 0
    autopilot: int = 0
    heartbeat_rx_s: float = NEVER
    custom_mode: int = 0
    base_mode: int = 0
    armed: bool = False
    pos_ned_m: FloatArray | None = None
    vel_ned_m_s: FloatArray | None = None
    pose_rx_s: float = NEVER
    pose_time_boot_s: float = math.nan
    yaw_rad: float = math.nan
    attitude_rx_s: float = NEVER
    landed_state: int = 0
    origin_lat_deg: float = math.nan
    origin_lon_deg: float = math.nan
    origin_alt_amsl_m: float = math.nan
    last_ack: tuple[int, int] | None = None
    last_text: str = ""
    mode_changes: int = 0
    attitude_time_boot_s: float = math.nan
    reboots: int = 0

    @property
    def detected(self) -> bool:
        """True once an autopilot heartbeat picked the vehicle."""
        return self.system_id != 0

    @property
    def has_pose(self) -> bool:
        """True once position, velocity and heading are all known."""
        return self.pos_ned_m is not None and math.isfinite(self.yaw_rad)

    @property
    def has_origin(self) -> bool:
        """True once the geodetic origin of the local frame is known."""
        return math.isfinite(self.origin_lat_deg)

    def pose_age_s(self, now_s: float) -> float:
        """Age of the older of position and attitude at ``now_s`` (inf if either is missing)."""
        return now_s - min(self.pose_rx_s, self.attitude_rx_s)

    def pose_complete_since(
        self, pose_rx_s: float, attitude_rx_s: float, max_skew_s: float
    ) -> bool:
        """True if a complete pose came in since a tick used parts received at those times.

        Complete: position and attitude both received after those times, and from one sample
        (vehicle time stamps at most ``max_skew_s`` apart). Newer parts alone are not enough:
        after a tick that ran between the two halves of a sample, the next attitude and the
        previous position are both "newer" but one period apart.
        """
        return (
            self.pose_rx_s > pose_rx_s
            and self.attitude_rx_s > attitude_rx_s
            and abs(self.pose_time_boot_s - self.attitude_time_boot_s) <= max_skew_s
        )

    def heartbeat_age_s(self, now_s: float) -> float:
        """Age of the last autopilot heartbeat at ``now_s`` (inf before the first)."""
        return now_s - self.heartbeat_rx_s

    def height_m(self) -> float:
        """Height above the local origin (-z), nan without a pose."""
        return -float(self.pos_ned_m[2]) if self.pos_ned_m is not None else math.nan

    def on_ground(self, ground_height_m: float = 0.3) -> bool:
        """True if the vehicle says it is landed, else if it is below ``ground_height_m``."""
        if self.landed_state == MAV_LANDED_STATE_ON_GROUND:
            return True
        if self.landed_state == MAV_LANDED_STATE_IN_AIR:
            return False
        return self.height_m() < ground_height_m

    def vehicle_state(self) -> VehicleState | None:
        """The controller's view (copies), or None until the pose is complete."""
        if self.pos_ned_m is None or self.vel_ned_m_s is None or not math.isfinite(self.yaw_rad):
            return None
        return VehicleState(self.pos_ned_m.copy(), self.vel_ned_m_s.copy(), self.yaw_rad)


def _from_vehicle(est: Estimate, system_id: int, component_id: int) -> bool:
    return est.detected and system_id == est.system_id and component_id == est.component_id


def _order(last_s: float, t_s: float) -> Drop | None:
    """How a pose stamp ``t_s`` relates to the last one taken (None: it is newer)."""
    if not t_s < last_s:  # also: no stamp taken yet (nan)
        return None if t_s != last_s else "duplicate"
    return "reboot" if last_s - t_s > REBOOT_STEP_S else "reordered"


def _not_newer(
    est: Estimate, last_s: float, t_s: float, *, position: bool
) -> tuple[Estimate, Drop] | None:
    """The outcome for a sample stamped ``t_s`` that is not newer than ``last_s``, else None."""
    order = _order(last_s, t_s)
    if order is None:
        return None
    if order == "reboot":
        return _rebooted(est, t_s if position else math.nan, math.nan if position else t_s), order
    return est, order


def _rebooted(est: Estimate, pose_t_s: float, attitude_t_s: float) -> Estimate:
    """The estimate after an autopilot reboot: the same vehicle, nothing known of its pose."""
    return est._replace(
        pos_ned_m=None,
        vel_ned_m_s=None,
        pose_rx_s=NEVER,
        pose_time_boot_s=pose_t_s,
        yaw_rad=math.nan,
        attitude_rx_s=NEVER,
        attitude_time_boot_s=attitude_t_s,
        landed_state=0,
        origin_lat_deg=math.nan,
        origin_lon_deg=math.nan,
        origin_alt_amsl_m=math.nan,
        reboots=est.reboots + 1,
    )


def fold(est: Estimate, event: Event, rx_s: float, pinned_system_id: int | None = None) -> Estimate:
    """Return the estimate after ``event`` received at monotonic time ``rx_s``.

    Args:
        est: The estimate so far.
        event: A decoded message.
        rx_s: Its monotonic receive time.
        pinned_system_id: Detect only an autopilot with this system id (None: the first).
    """
    return fold_checked(est, event, rx_s, pinned_system_id)[0]


def fold_checked(
    est: Estimate, event: Event, rx_s: float, pinned_system_id: int | None = None
) -> tuple[Estimate, Drop | None]:
    """`fold`, also returning why ``event`` was not taken (None if it was)."""
    if isinstance(event, Heartbeat):
        if not est.detected:
            if not event.is_autopilot or (
                pinned_system_id is not None and event.system_id != pinned_system_id
            ):
                return est, "foreign"  # a GCS or another companion spoke first
            est = est._replace(
                system_id=event.system_id,
                component_id=event.component_id,
                autopilot=event.autopilot,
                custom_mode=event.custom_mode,
            )
        elif not _from_vehicle(est, event.system_id, event.component_id):
            return est, "foreign"
        changed = event.custom_mode != est.custom_mode
        return est._replace(
            heartbeat_rx_s=rx_s,
            custom_mode=event.custom_mode,
            base_mode=event.base_mode,
            armed=event.armed,
            mode_changes=est.mode_changes + int(changed),
        ), None
    if not _from_vehicle(est, event.system_id, event.component_id):
        return est, "foreign" if est.detected else "undetected"
    if isinstance(event, LocalPosition):
        pos, vel = event.pos_ned_m, event.vel_ned_m_s
        # The codec already drops these; never let NaN or 1e38 m in whoever made the event.
        if position_problem(tuple(pos.tolist()), tuple(vel.tolist())) is not None:
            return est, "out_of_bounds"
        late = _not_newer(est, est.pose_time_boot_s, event.time_boot_s, position=True)
        if late is not None:
            return late
        return est._replace(
            pos_ned_m=pos, vel_ned_m_s=vel, pose_rx_s=rx_s, pose_time_boot_s=event.time_boot_s
        ), None
    if isinstance(event, Attitude):
        if (
            attitude_problem(event.roll_rad, event.pitch_rad, event.yaw_rad, event.yaw_rate_rad_s)
            is not None
        ):
            return est, "out_of_bounds"
        late = _not_newer(est, est.attitude_time_boot_s, event.time_boot_s, position=False)
        if late is not None:
            return late
        return est._replace(
            yaw_rad=event.yaw_rad, attitude_rx_s=rx_s, attitude_time_boot_s=event.time_boot_s
        ), None
    if isinstance(event, ExtendedSysState):
        return est._replace(landed_state=event.landed_state), None
    if isinstance(event, GlobalOrigin):
        if est.has_origin and event.is_home:
            return est, None  # GPS_GLOBAL_ORIGIN is the local frame's origin; home only as fallback
        return est._replace(
            origin_lat_deg=event.lat_deg,
            origin_lon_deg=event.lon_deg,
            origin_alt_amsl_m=event.alt_amsl_m,
        ), None
    if isinstance(event, CommandAck):
        return est._replace(last_ack=(event.command, event.result)), None
    if isinstance(event, StatusText):
        return est._replace(last_text=event.text), None
    return est, None
