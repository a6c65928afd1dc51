"""Pure fold of decoded MAVLink events into a vehicle state estimate with receive stamps.

``fold(estimate, event, rx_s)`` returns a new `Estimate`; it never does I/O and never reads a
clock: ``rx_s`` is the monotonic receive time the transport stamped. Only events from the
vehicle's autopilot (the first heartbeat with ``autopilot != INVALID`` picks it) change the
estimate, so a GCS or another companion on the same link cannot move our pose.
"""

from __future__ import annotations

import math
from typing import NamedTuple

from companion.mavlink.events import (
    MAV_LANDED_STATE_IN_AIR,
    MAV_LANDED_STATE_ON_GROUND,
    Attitude,
    CommandAck,
    Event,
    ExtendedSysState,
    GlobalOrigin,
    Heartbeat,
    LocalPosition,
    StatusText,
)
from companion.types import FloatArray, VehicleState

NEVER = -math.inf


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


def fold(est: Estimate, event: Event, rx_s: float) -> Estimate:
    """Return the estimate after ``event`` received at monotonic time ``rx_s``."""
    if isinstance(event, Heartbeat):
        if not est.detected:
            if not event.is_autopilot:
                return est  # a GCS or another companion spoke first
            est = est._replace(
                system_id=event.system_id,
                component_id=event.component_id,
                autopilot=event.autopilot,
                custom_mode=event.custom_mode,
            )
        elif not _from_vehicle(est, event.system_id, event.component_id):
            return est
        changed = event.custom_mode != est.custom_mode
        return est._replace(
            heartbeat_rx_s=rx_s,
            custom_mode=event.custom_mode,
            base_mode=event.base_mode,
            armed=event.armed,
            mode_changes=est.mode_changes + int(changed),
        )
    if not _from_vehicle(est, event.system_id, event.component_id):
        return est
    if isinstance(event, LocalPosition):
        pos, vel = event.pos_ned_m, event.vel_ned_m_s
        if not all(map(math.isfinite, (*pos.tolist(), *vel.tolist()))):
            return est  # the codec already drops these; never let NaN in
        return est._replace(
            pos_ned_m=pos, vel_ned_m_s=vel, pose_rx_s=rx_s, pose_time_boot_s=event.time_boot_s
        )
    if isinstance(event, Attitude):
        if not math.isfinite(event.yaw_rad):
            return est
        return est._replace(
            yaw_rad=event.yaw_rad, attitude_rx_s=rx_s, attitude_time_boot_s=event.time_boot_s
        )
    if isinstance(event, ExtendedSysState):
        return est._replace(landed_state=event.landed_state)
    if isinstance(event, GlobalOrigin):
        if est.has_origin and event.is_home:
            return est  # GPS_GLOBAL_ORIGIN is the local frame's origin; home only as fallback
        return est._replace(
            origin_lat_deg=event.lat_deg,
            origin_lon_deg=event.lon_deg,
            origin_alt_amsl_m=event.alt_amsl_m,
        )
    if isinstance(event, CommandAck):
        return est._replace(last_ack=(event.command, event.result))
    if isinstance(event, StatusText):
        return est._replace(last_text=event.text)
    return est
