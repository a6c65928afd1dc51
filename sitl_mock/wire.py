"""The mock's MAVLink edge: SI state -> wire messages, wire messages -> validated SI values.

This is the only sitl_mock module that converts units (cm, mm, degE7, cdeg, microseconds) and
the only one besides the transport that touches pymavlink. It uses pymavlink directly, never
companion's codec, so that each tests the other.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any

import numpy as np
from pymavlink.dialects.v20 import ardupilotmega as mavlink

from companion.geodesy import GeoOrigin, LocalFrame, from_local_ned
from companion.types import FloatArray
from sitl_mock.dynamics import BodyState, attitude_from_accel
from sitl_mock.flightstack import FlightStack, SetpointMsg
from sitl_mock.params import Param, ParamStore

MAV_TYPE_QUADROTOR = 2
MAV_AUTOPILOT = {"px4": 12, "ardupilot": 3}
# A setpoint beyond these is garbage, not a command (protects the physics from absurd input).
MAX_ABS_POS_M = 1.0e5
MAX_ABS_VEL_M_S = 100.0
MAX_ABS_YAW_RATE_RAD_S = 20.0

# MAV_PROTOCOL_CAPABILITY: MISSION_FLOAT, PARAM_FLOAT, MISSION_INT, COMMAND_INT,
# SET_POSITION_TARGET_LOCAL_NED, SET_POSITION_TARGET_GLOBAL_INT, MAVLINK2, plus per-autopilot
# parameter encoding (PX4 bytewise, ArduPilot C cast).
_CAPS_COMMON = 1 | 2 | 4 | 8 | 128 | 256 | 8192
_CAPS = {"px4": _CAPS_COMMON | 4096, "ardupilot": _CAPS_COMMON | 16384}
# PX4 1.15.0 release / ArduCopter 4.5.7 official (FIRMWARE_VERSION_TYPE_OFFICIAL = 255).
_SW_VERSION = {
    "px4": (1 << 24) | (15 << 16) | (0 << 8) | 255,
    "ardupilot": (4 << 24) | (5 << 16) | (7 << 8) | 255,
}

# SYS_STATUS sensor bits: gyro, accel, mag, abs pressure, GPS, angular rate control, attitude
# stabilisation, yaw position, z/altitude control, xy position control, motor outputs, AHRS,
# battery; PREARM_CHECK (bit 28) is healthy only while arming would pass.
_SENSORS = 1 | 2 | 4 | 8 | 32 | 1024 | 2048 | 4096 | 8192 | 16384 | 32768 | (1 << 21) | (1 << 25)
_PREARM_CHECK = 1 << 28


@dataclass(frozen=True, slots=True)
class Home:
    """Home position: the origin of the local NED frame.

    Attributes:
        lat_deg: Latitude, degrees.
        lon_deg: Longitude, degrees.
        alt_amsl_m: Altitude AMSL, metres.
        frame: Whose projection maps local NED to latitude/longitude: the personality's own
            (PX4's azimuthal equidistant sphere or ArduPilot's scaled lat/lon), as the real
            autopilot's GLOBAL_POSITION_INT and GPS_GLOBAL_ORIGIN agree with its
            LOCAL_POSITION_NED only through that projection.
    """

    lat_deg: float
    lon_deg: float
    alt_amsl_m: float
    frame: LocalFrame = "px4"

    def to_global(self, pos_ned_m: FloatArray) -> tuple[float, float, float]:
        """Return (lat deg, lon deg, alt AMSL m) of a local NED point."""
        origin = GeoOrigin(self.lat_deg, self.lon_deg, self.alt_amsl_m)
        north, east, down = (float(v) for v in pos_ned_m)
        return from_local_ned(north, east, down, origin, self.frame)


def _i32(value: float) -> int:
    return int(max(-(2**31), min(2**31 - 1, round(value))))


def _i16(value: float) -> int:
    return int(max(-32768, min(32767, round(value))))


def heartbeat(stack: FlightStack) -> Any:
    """HEARTBEAT of the vehicle."""
    return mavlink.MAVLink_heartbeat_message(
        MAV_TYPE_QUADROTOR,
        MAV_AUTOPILOT[stack.autopilot_name],
        stack.base_mode(),
        stack.mode.custom_mode,
        stack.system_status(),
        3,
    )


def attitude(time_boot_ms: int, truth: BodyState, gravity_m_s2: float) -> Any:
    """ATTITUDE (roll/pitch from the acceleration the multirotor produces)."""
    roll, pitch = attitude_from_accel(truth.accel_ned_m_s2, truth.yaw_rad, gravity_m_s2)
    return mavlink.MAVLink_attitude_message(
        time_boot_ms, roll, pitch, truth.yaw_rad, 0.0, 0.0, truth.yaw_rate_rad_s
    )


def attitude_quaternion(time_boot_ms: int, truth: BodyState, gravity_m_s2: float) -> Any:
    """ATTITUDE_QUATERNION (ZYX Euler -> quaternion w, x, y, z)."""
    roll, pitch = attitude_from_accel(truth.accel_ned_m_s2, truth.yaw_rad, gravity_m_s2)
    cr, sr = math.cos(roll / 2), math.sin(roll / 2)
    cp, sp = math.cos(pitch / 2), math.sin(pitch / 2)
    cy, sy = math.cos(truth.yaw_rad / 2), math.sin(truth.yaw_rad / 2)
    q = (
        cr * cp * cy + sr * sp * sy,
        sr * cp * cy - cr * sp * sy,
        cr * sp * cy + sr * cp * sy,
        cr * cp * sy - sr * sp * cy,
    )
    return mavlink.MAVLink_attitude_quaternion_message(
        time_boot_ms, *q, 0.0, 0.0, truth.yaw_rate_rad_s, (0.0, 0.0, 0.0, 0.0)
    )


def local_position_ned(time_boot_ms: int, pos_ned_m: FloatArray, vel_ned_m_s: FloatArray) -> Any:
    """LOCAL_POSITION_NED (metres, m/s)."""
    return mavlink.MAVLink_local_position_ned_message(
        time_boot_ms, *(float(v) for v in pos_ned_m), *(float(v) for v in vel_ned_m_s)
    )


def global_position_int(
    time_boot_ms: int, home: Home, pos_ned_m: FloatArray, vel_ned_m_s: FloatArray, yaw_rad: float
) -> Any:
    """GLOBAL_POSITION_INT (degE7, mm, cm/s, cdeg)."""
    lat, lon, alt = home.to_global(pos_ned_m)
    hdg_cdeg = round(math.degrees(yaw_rad) * 100.0) % 36000
    return mavlink.MAVLink_global_position_int_message(
        time_boot_ms,
        _i32(lat * 1e7),
        _i32(lon * 1e7),
        _i32(alt * 1000.0),
        _i32(-float(pos_ned_m[2]) * 1000.0),
        _i16(vel_ned_m_s[0] * 100.0),
        _i16(vel_ned_m_s[1] * 100.0),
        _i16(vel_ned_m_s[2] * 100.0),
        hdg_cdeg,
    )


def gps_raw_int(time_usec: int, home: Home, pos_ned_m: FloatArray, vel_ned_m_s: FloatArray) -> Any:
    """GPS_RAW_INT with a 3D fix."""
    lat, lon, alt = home.to_global(pos_ned_m)
    speed_cm_s = float(np.hypot(vel_ned_m_s[0], vel_ned_m_s[1])) * 100.0
    cog = round(math.degrees(math.atan2(vel_ned_m_s[1], vel_ned_m_s[0])) * 100.0) % 36000
    return mavlink.MAVLink_gps_raw_int_message(
        time_usec,
        3,
        _i32(lat * 1e7),
        _i32(lon * 1e7),
        _i32(alt * 1000.0),
        80,
        120,
        int(min(speed_cm_s, 65534)),
        cog,
        12,
        0,
        0,
        0,
        0,
        0,
        0,
    )


def altitude(time_usec: int, home: Home, pos_ned_m: FloatArray) -> Any:
    """ALTITUDE (metres)."""
    height = -float(pos_ned_m[2])
    amsl = home.alt_amsl_m + height
    return mavlink.MAVLink_altitude_message(
        time_usec, amsl, amsl, height, height, math.nan, max(height, 0.0)
    )


def extended_sys_state(stack: FlightStack, truth: BodyState) -> Any:
    """EXTENDED_SYS_STATE (not a VTOL; landed state from ground contact and mode)."""
    return mavlink.MAVLink_extended_sys_state_message(0, int(stack.landed_state(truth)))


def sys_status(prearm_ok: bool, drop_rate_cpct: int, errors_comm: int) -> Any:
    """SYS_STATUS with healthy sensors and a full-ish battery."""
    health = _SENSORS | (_PREARM_CHECK if prearm_ok else 0)
    present = _SENSORS | _PREARM_CHECK
    return mavlink.MAVLink_sys_status_message(
        present,
        present,
        health,
        250,
        16200,
        -1,
        95,
        min(max(drop_rate_cpct, 0), 10000),
        min(errors_comm, 65535),
        0,
        0,
        0,
        0,
        0,
        0,
        0,
    )


def home_position(home: Home, home_ned_m: FloatArray, time_usec: int) -> Any:
    """HOME_POSITION (degE7, mm; local position of home in metres)."""
    return mavlink.MAVLink_home_position_message(
        _i32(home.lat_deg * 1e7),
        _i32(home.lon_deg * 1e7),
        _i32(home.alt_amsl_m * 1000.0),
        float(home_ned_m[0]),
        float(home_ned_m[1]),
        float(home_ned_m[2]),
        (1.0, 0.0, 0.0, 0.0),
        0.0,
        0.0,
        0.0,
        time_usec,
    )


def autopilot_version(autopilot: str, system_id: int) -> Any:
    """AUTOPILOT_VERSION of the personality."""
    uid = 0x4D4F434B00000000 | system_id  # "MOCK" + sysid: stable, recognisable.
    return mavlink.MAVLink_autopilot_version_message(
        _CAPS[autopilot],
        _SW_VERSION[autopilot],
        0,
        0,
        0,
        [0] * 8,
        [0] * 8,
        [0] * 8,
        0x26AC if autopilot == "px4" else 0x1209,
        0x0011,
        uid,
        [0] * 18,
    )


def param_value(store: ParamStore, param: Param) -> Any:
    """PARAM_VALUE of one parameter, in the personality's encoding."""
    index = store.index_of(param.name)
    return mavlink.MAVLink_param_value_message(
        param.name.encode("ascii"),
        store.encode(param),
        int(param.type),
        len(store),
        -1 if index is None else index,
    )


def command_ack(command: int, result: int, target_system: int, target_component: int) -> Any:
    """COMMAND_ACK addressed to the sender."""
    return mavlink.MAVLink_command_ack_message(
        command, result, 0, 0, target_system, target_component
    )


def rc_channels(time_boot_ms: int, channels: tuple[int, ...] | None) -> Any:
    """RC_CHANNELS: what the autopilot reads from the pilot's RC (chancount 0, rssi 0: no RC)."""
    if channels is None:
        return mavlink.MAVLink_rc_channels_message(time_boot_ms, 0, *([0] * 18), 0)
    values = [int(v) for v in channels[:18]] + [0] * (18 - len(channels[:18]))
    return mavlink.MAVLink_rc_channels_message(time_boot_ms, len(channels), *values, 255)


def decode_rc_override(msg: Any) -> tuple[int, ...]:
    """RC_CHANNELS_OVERRIDE's first 16 channels as sent (0 / 65535 keep their meaning)."""
    return tuple(int(getattr(msg, f"chan{i}_raw", 0)) for i in range(1, 17))


def statustext(severity: int, text: str) -> Any:
    """STATUSTEXT (truncated to the 50-character field)."""
    return mavlink.MAVLink_statustext_message(severity, text.encode("utf-8")[:50], 0, 0)


def decode_setpoint(msg: Any) -> SetpointMsg | None:
    """Validate a SET_POSITION_TARGET_LOCAL_NED; None if a used field is NaN or absurd."""
    mask = int(msg.type_mask)
    pos = (float(msg.x), float(msg.y), float(msg.z))
    vel = (float(msg.vx), float(msg.vy), float(msg.vz))
    for i, value in enumerate(pos):
        if not mask & (1 << i) and not (math.isfinite(value) and abs(value) <= MAX_ABS_POS_M):
            return None
    for i, value in enumerate(vel):
        if not mask & (1 << (3 + i)) and not (
            math.isfinite(value) and abs(value) <= MAX_ABS_VEL_M_S
        ):
            return None
    yaw, yaw_rate = float(msg.yaw), float(msg.yaw_rate)
    if not mask & (1 << 10) and not math.isfinite(yaw):
        return None
    if not mask & (1 << 11) and not (
        math.isfinite(yaw_rate) and abs(yaw_rate) <= MAX_ABS_YAW_RATE_RAD_S
    ):
        return None
    return SetpointMsg(int(msg.coordinate_frame), mask, pos, vel, yaw, yaw_rate)


def command_params(msg: Any) -> tuple[int, tuple[float, ...]]:
    """Return (command, seven params) of a COMMAND_LONG or COMMAND_INT (x/y as plain numbers)."""
    if msg.get_type() == "COMMAND_INT":
        return int(msg.command), (
            float(msg.param1),
            float(msg.param2),
            float(msg.param3),
            float(msg.param4),
            float(msg.x),
            float(msg.y),
            float(msg.z),
        )
    return int(msg.command), (
        float(msg.param1),
        float(msg.param2),
        float(msg.param3),
        float(msg.param4),
        float(msg.param5),
        float(msg.param6),
        float(msg.param7),
    )
