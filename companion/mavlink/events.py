"""Decoded MAVLink events and the protocol numbers the daemon needs.

Our own frozen value types (SI units, NED, radians). Pure: importing this module does not import
pymavlink.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

from companion.types import FloatArray

# Identity of a companion computer (MAVLINK.md): never pose as a GCS.
MAV_TYPE_ONBOARD_CONTROLLER = 18
MAV_AUTOPILOT_INVALID = 8
MAV_AUTOPILOT_ARDUPILOTMEGA = 3
MAV_AUTOPILOT_PX4 = 12
MAV_COMP_ID_ONBOARD_COMPUTER = 191
MAV_COMP_ID_AUTOPILOT1 = 1

MAV_MODE_FLAG_SAFETY_ARMED = 128
MAV_MODE_FLAG_CUSTOM_MODE_ENABLED = 1

MAV_FRAME_LOCAL_NED = 1
# Velocity + yaw rate: ignore position (bits 0-2), acceleration (6-8) and yaw (10) -> 0x05C7.
TYPE_MASK_VELOCITY_YAW_RATE = 0x05C7
# Position + velocity (feed-forward) + yaw rate: ignore acceleration and yaw -> 0x05C0.
TYPE_MASK_POSITION_VELOCITY_YAW_RATE = 0x05C0

MAV_PARAM_TYPE_INT8 = 2
MAV_PARAM_TYPE_UINT8 = 1
MAV_PARAM_TYPE_UINT16 = 3
MAV_PARAM_TYPE_INT16 = 4
MAV_PARAM_TYPE_UINT32 = 5
MAV_PARAM_TYPE_INT32 = 6
MAV_PARAM_TYPE_REAL32 = 9

MAV_STATE_STANDBY = 3
MAV_STATE_ACTIVE = 4
MAV_STATE_CRITICAL = 5

MAV_LANDED_STATE_UNDEFINED = 0
MAV_LANDED_STATE_ON_GROUND = 1
MAV_LANDED_STATE_IN_AIR = 2

MAV_RESULT_ACCEPTED = 0

# Physical bounds of a pose we believe (a multirotor's local frame, not a rocket's): anything
# beyond is a corrupt or hostile message, rejected by the codec and again by the estimate.
MAX_POSITION_M = 100_000.0
"""Largest believable distance from the local origin (100 km), per axis."""
MAX_SPEED_M_S = 100.0
"""Largest believable speed (norm of the NED velocity)."""
MAX_ANGLE_RAD = 4.0 * math.pi
"""Largest believable |roll|, |pitch|, |yaw| (MAVLink says [-pi, pi]; wrapped values pass)."""
MAX_RATE_RAD_S = 100.0
"""Largest believable body rate."""
REBOOT_STEP_S = 1.0
"""A pose stamp going back by more than this is an autopilot reboot, not a reordered sample."""

MSG_ID_HEARTBEAT = 0
MSG_ID_ATTITUDE = 30
MSG_ID_LOCAL_POSITION_NED = 32
MSG_ID_GPS_GLOBAL_ORIGIN = 49
MSG_ID_HOME_POSITION = 242
MSG_ID_EXTENDED_SYS_STATE = 245

MAV_CMD_NAV_RETURN_TO_LAUNCH = 20
MAV_CMD_NAV_LAND = 21
MAV_CMD_NAV_TAKEOFF = 22
MAV_CMD_DO_SET_MODE = 176
MAV_CMD_COMPONENT_ARM_DISARM = 400
MAV_CMD_SET_MESSAGE_INTERVAL = 511
MAV_CMD_REQUEST_MESSAGE = 512


def position_problem(
    pos: tuple[float, float, float], vel: tuple[float, float, float]
) -> str | None:
    """Why a local position (m) and velocity (m/s) cannot be believed, or None if they can."""
    x, y, z = pos
    vx, vy, vz = vel
    if not all(map(math.isfinite, (x, y, z, vx, vy, vz))):
        return "a non-finite field"
    if max(abs(x), abs(y), abs(z)) > MAX_POSITION_M:
        return f"a position beyond {MAX_POSITION_M / 1000:g} km"
    if vx * vx + vy * vy + vz * vz > MAX_SPEED_M_S * MAX_SPEED_M_S:
        return f"a speed above {MAX_SPEED_M_S:g} m/s"
    return None


def attitude_problem(roll: float, pitch: float, yaw: float, yaw_rate: float) -> str | None:
    """Why an attitude cannot be believed, or None if it can."""
    if not all(map(math.isfinite, (roll, pitch, yaw, yaw_rate))):
        return "a non-finite field"
    if max(abs(roll), abs(pitch), abs(yaw)) > MAX_ANGLE_RAD:
        return "an angle beyond 4 pi"
    if abs(yaw_rate) > MAX_RATE_RAD_S:
        return f"a yaw rate above {MAX_RATE_RAD_S:g} rad/s"
    return None


# ---------------------------------------------------------------------------------------------
# Events: our own value types, SI units, nothing from pymavlink.


@dataclass(frozen=True, slots=True)
class Heartbeat:
    """A HEARTBEAT from any component.

    Attributes:
        system_id: Sender system id.
        component_id: Sender component id.
        mav_type: MAV_TYPE of the sender.
        autopilot: MAV_AUTOPILOT of the sender (8 = not an autopilot).
        base_mode: MAV_MODE_FLAG bits.
        custom_mode: Autopilot-specific mode number.
        system_status: MAV_STATE.
    """

    system_id: int
    component_id: int
    mav_type: int
    autopilot: int
    base_mode: int
    custom_mode: int
    system_status: int

    @property
    def armed(self) -> bool:
        """True if the safety-armed flag is set."""
        return bool(self.base_mode & MAV_MODE_FLAG_SAFETY_ARMED)

    @property
    def is_autopilot(self) -> bool:
        """True if the sender says it is an autopilot (not a GCS or a companion)."""
        return self.autopilot != MAV_AUTOPILOT_INVALID


@dataclass(frozen=True, slots=True)
class LocalPosition:
    """LOCAL_POSITION_NED: position and velocity in the autopilot's local NED frame."""

    system_id: int
    component_id: int
    time_boot_s: float
    pos_ned_m: FloatArray
    vel_ned_m_s: FloatArray


@dataclass(frozen=True, slots=True)
class Attitude:
    """ATTITUDE: Euler angles (rad) and body rates (rad/s)."""

    system_id: int
    component_id: int
    time_boot_s: float
    roll_rad: float
    pitch_rad: float
    yaw_rad: float
    yaw_rate_rad_s: float


@dataclass(frozen=True, slots=True)
class GlobalOrigin:
    """GPS_GLOBAL_ORIGIN or HOME_POSITION: geodetic point of the local frame's origin."""

    system_id: int
    component_id: int
    lat_deg: float
    lon_deg: float
    alt_amsl_m: float
    is_home: bool


@dataclass(frozen=True, slots=True)
class ExtendedSysState:
    """EXTENDED_SYS_STATE: landed state (MAV_LANDED_STATE)."""

    system_id: int
    component_id: int
    landed_state: int


@dataclass(frozen=True, slots=True)
class CommandAck:
    """COMMAND_ACK: the result of a COMMAND_LONG (targets 0 when the sender leaves them out)."""

    system_id: int
    component_id: int
    command: int
    result: int
    target_system: int = 0
    target_component: int = 0

    @property
    def accepted(self) -> bool:
        """True if the command was accepted."""
        return self.result == MAV_RESULT_ACCEPTED


@dataclass(frozen=True, slots=True)
class StatusText:
    """STATUSTEXT: a human-readable message from the vehicle."""

    system_id: int
    component_id: int
    severity: int
    text: str


@dataclass(frozen=True, slots=True)
class ParamValue:
    """PARAM_VALUE: one parameter, its value decoded to a number by the codec's rules.

    Attributes:
        name: Parameter id (at most 16 characters).
        wire_value: The float as carried; integers are bytewise on PX4 (see `decode_param`).
        param_type: MAV_PARAM_TYPE.
    """

    system_id: int
    component_id: int
    name: str
    wire_value: float
    param_type: int


Event = (
    Heartbeat
    | LocalPosition
    | Attitude
    | GlobalOrigin
    | ExtendedSysState
    | CommandAck
    | StatusText
    | ParamValue
)
