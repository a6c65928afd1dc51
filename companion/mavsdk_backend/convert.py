"""Pure conversions between MAVSDK's telemetry and setpoint types and ours (no MAVSDK import).

MAVSDK reports PX4's mode as its own ``FlightMode`` enum and its attitude in degrees; our
`Estimate` keeps PX4's HEARTBEAT ``custom_mode`` and radians, so the rest of the daemon (the
PX4 flavour, the state machine, the flight log) sees one vehicle whichever backend reads it.
MAVSDK's only offboard setpoint with a yaw *rate* is ``VelocityBodyYawspeed``
(``MAV_FRAME_BODY_NED``: PX4 rotates it by its own heading when it arrives), so a NED velocity
is rotated into the heading frame here, with the heading of the estimate.
"""

from __future__ import annotations

import math

from companion.mavlink import px4
from companion.mavlink.url import LinkUrl

# MAVSDK's telemetry FlightMode values (mavsdk.plugins.telemetry.FlightMode, stable since 1.0).
FLIGHT_MODE_TO_PX4: dict[int, int] = {
    1: px4.custom_mode(px4.MAIN_AUTO, px4.AUTO_READY),  # READY
    2: px4.custom_mode(px4.MAIN_AUTO, px4.AUTO_TAKEOFF),  # TAKEOFF
    3: px4.custom_mode(px4.MAIN_AUTO, px4.AUTO_LOITER),  # HOLD
    4: px4.custom_mode(px4.MAIN_AUTO, px4.AUTO_MISSION),  # MISSION
    5: px4.custom_mode(px4.MAIN_AUTO, px4.AUTO_RTL),  # RETURN_TO_LAUNCH
    6: px4.custom_mode(px4.MAIN_AUTO, px4.AUTO_LAND),  # LAND
    7: px4.custom_mode(px4.MAIN_OFFBOARD),  # OFFBOARD
    9: px4.custom_mode(px4.MAIN_MANUAL),  # MANUAL
    10: px4.custom_mode(px4.MAIN_ALTCTL),  # ALTCTL
    11: px4.custom_mode(px4.MAIN_POSCTL),  # POSCTL
    12: px4.custom_mode(px4.MAIN_ACRO),  # ACRO
    13: px4.custom_mode(px4.MAIN_STABILIZED),  # STABILIZED
}
UNKNOWN_CUSTOM_MODE = 0xFF << 16
"""A main mode PX4 never uses: MAVSDK's UNKNOWN, FOLLOW_ME, RATTITUDE... (never guided)."""


def px4_custom_mode(flight_mode: int) -> int:
    """The PX4 HEARTBEAT ``custom_mode`` of a MAVSDK ``FlightMode`` value."""
    return FLIGHT_MODE_TO_PX4.get(int(flight_mode), UNKNOWN_CUSTOM_MODE)


def mavsdk_url(url: LinkUrl) -> str:
    """MAVSDK's URL for ours (``udpin:H:P`` -> ``udpin://H:P``, ``tcp`` -> ``tcpout``)."""
    if url.kind == "serial":
        return f"serial://{url.device}:{url.baud}"
    scheme = "tcpout" if url.kind == "tcp" else url.kind
    host = f"[{url.host}]" if ":" in url.host else url.host
    return f"{scheme}://{host}:{url.port}"


def ned_to_heading_frame(
    vel_ned_m_s: tuple[float, float, float], yaw_rad: float
) -> tuple[float, float, float]:
    """A NED velocity in the vehicle's heading frame (forward, right, down), m/s."""
    n, e, d = vel_ned_m_s
    c, s = math.cos(yaw_rad), math.sin(yaw_rad)
    return (c * n + s * e, -s * n + c * e, d)
