"""A small, real parameter set per personality, with the autopilot's on-wire encoding.

Only parameters the mock actually obeys (or that companions commonly read) are listed; their
names, types and defaults follow the real firmware. The mock reads them live, so a PARAM_SET
from a client changes the behaviour (e.g. a shorter ``COM_OF_LOSS_T`` in a test).
"""

from __future__ import annotations

import math
import struct
from dataclasses import dataclass
from enum import IntEnum


class ParamType(IntEnum):
    """MAV_PARAM_TYPE values used here."""

    INT8 = 2
    INT16 = 4
    INT32 = 6
    REAL32 = 9


@dataclass(slots=True)
class Param:
    """One parameter: name (at most 16 characters), type and current value."""

    name: str
    type: ParamType
    value: float


PX4_PARAMS: tuple[tuple[str, ParamType, float], ...] = (
    ("COM_OF_LOSS_T", ParamType.REAL32, 1.0),
    # 0 Position, 1 Altitude, 2 Manual, 3 Return, 4 Land, 5 Hold, 6 Terminate, 7 Disarm.
    ("COM_OBL_RC_ACT", ParamType.INT32, 0.0),
    ("COM_DISARM_PRFLT", ParamType.REAL32, 10.0),
    ("COM_DISARM_LAND", ParamType.REAL32, 2.0),
    ("COM_RC_IN_MODE", ParamType.INT32, 0.0),
    ("MIS_TAKEOFF_ALT", ParamType.REAL32, 2.5),
    ("MPC_TKO_SPEED", ParamType.REAL32, 1.5),
    ("MPC_LAND_SPEED", ParamType.REAL32, 0.7),
    ("MPC_XY_VEL_MAX", ParamType.REAL32, 12.0),
    # PositionControl: velocity setpoint = feed-forward + gain * position error.
    ("MPC_XY_P", ParamType.REAL32, 0.95),
    ("MPC_Z_P", ParamType.REAL32, 1.0),
    # ALTCTL / POSCTL sticks (FlightTaskManualAltitude, Sticks).
    ("MPC_Z_VEL_MAX_UP", ParamType.REAL32, 3.0),
    ("MPC_Z_VEL_MAX_DN", ParamType.REAL32, 1.5),
    ("MPC_VEL_MANUAL", ParamType.REAL32, 10.0),
    ("MPC_MAN_TILT_MAX", ParamType.REAL32, 35.0),
    ("MPC_MAN_Y_MAX", ParamType.REAL32, 150.0),
    ("MPC_THR_HOVER", ParamType.REAL32, 0.5),
    ("MAN_DEADZONE", ParamType.REAL32, 0.1),
    ("RTL_RETURN_ALT", ParamType.REAL32, 60.0),
    ("NAV_DLL_ACT", ParamType.INT32, 0.0),
    # Manual control loss: 1 Hold, 2 Return, 3 Land, 5 Terminate, 6 Disarm; also what an
    # offboard loss does with COM_OBL_RC_ACT 0-2 (a stick mode) when there is no RC.
    ("NAV_RCL_ACT", ParamType.INT32, 2.0),
    ("COM_RC_LOSS_T", ParamType.REAL32, 0.5),
    ("MAV_SYS_ID", ParamType.INT32, 1.0),
)

ARDUPILOT_PARAMS: tuple[tuple[str, ParamType, float], ...] = (
    ("GUID_TIMEOUT", ParamType.REAL32, 3.0),
    ("DISARM_DELAY", ParamType.INT8, 10.0),
    ("WPNAV_SPEED", ParamType.REAL32, 1000.0),
    ("WPNAV_SPEED_UP", ParamType.REAL32, 250.0),
    ("WPNAV_SPEED_DN", ParamType.REAL32, 150.0),
    ("LAND_SPEED", ParamType.INT32, 50.0),
    ("LAND_ALT_LOW", ParamType.INT32, 1000.0),
    ("RTL_ALT", ParamType.INT32, 1500.0),
    ("RTL_SPEED", ParamType.REAL32, 0.0),
    ("WP_YAW_BEHAVIOR", ParamType.INT8, 2.0),
    ("FS_GCS_ENABLE", ParamType.INT8, 0.0),
    # AC_PosControl position gains (GUIDED position targets, BRAKE, LOITER hold).
    ("PSC_POSXY_P", ParamType.REAL32, 1.0),
    ("PSC_POSZ_P", ParamType.REAL32, 1.0),
    # Horizontal jerk of the kinematic shaping (AC_PosControl _JERK_XY): BRAKE's stop.
    ("PSC_JERK_XY", ParamType.REAL32, 5.0),
    # Pilot sticks (Copter::get_pilot_desired_climb_rate, AC_Loiter).
    ("PILOT_SPEED_UP", ParamType.INT16, 250.0),
    ("PILOT_SPEED_DN", ParamType.INT16, 0.0),
    ("THR_DZ", ParamType.INT16, 100.0),
    ("LOIT_SPEED", ParamType.REAL32, 1250.0),
    ("ANGLE_MAX", ParamType.INT16, 3000.0),
    ("PILOT_Y_RATE", ParamType.REAL32, 202.5),
    ("MOT_THST_HOVER", ParamType.REAL32, 0.35),
    # RC_CHANNELS_OVERRIDE is taken only from this system id (ArduCopter 4.7: MAV_GCS_SYSID),
    # and expires RC_OVERRIDE_TIME seconds after its last refresh.
    ("SYSID_MYGCS", ParamType.INT16, 255.0),
    ("RC_OVERRIDE_TIME", ParamType.REAL32, 3.0),
    ("SYSID_THISMAV", ParamType.INT32, 1.0),
)


# PX4's bytewise encoding: the integer's bytes in the float field (little-endian, padded).
_BYTEWISE = {ParamType.INT8: "<b3x", ParamType.INT16: "<h2x", ParamType.INT32: "<i"}


class ParamStore:
    """Parameters by name and index, with the personality's float encoding of integers.

    PX4 sends integer parameters bytewise (the int32 bits reinterpreted as the float field),
    ArduPilot casts them to float: a client that decodes them the wrong way sees nonsense,
    exactly as with the real autopilots.
    """

    def __init__(self, table: tuple[tuple[str, ParamType, float], ...], *, bytewise: bool) -> None:
        self._params = [Param(name, ptype, value) for name, ptype, value in table]
        self._by_name = {p.name: i for i, p in enumerate(self._params)}
        self.bytewise = bytewise

    def __len__(self) -> int:
        return len(self._params)

    def get(self, name: str) -> float:
        """Return the value of ``name`` (KeyError if unknown)."""
        return self._params[self._by_name[name]].value

    def set(self, name: str, value: float) -> Param | None:
        """Set ``name`` (integers rounded); return the parameter, None if unknown or not finite."""
        idx = self._by_name.get(name)
        if idx is None or not math.isfinite(value):
            return None
        param = self._params[idx]
        param.value = float(round(value)) if param.type != ParamType.REAL32 else float(value)
        return param

    def index_of(self, name: str) -> int | None:
        """Return the index of ``name`` or None."""
        return self._by_name.get(name)

    def at(self, index: int) -> Param | None:
        """Return the parameter at ``index`` or None."""
        return self._params[index] if 0 <= index < len(self._params) else None

    def by_name(self, name: str) -> Param | None:
        """Return the parameter called ``name`` or None."""
        idx = self._by_name.get(name)
        return None if idx is None else self._params[idx]

    def encode(self, param: Param) -> float:
        """Return the float carried in PARAM_VALUE.param_value for ``param``."""
        if param.type == ParamType.REAL32 or not self.bytewise:
            return param.value
        return float(struct.unpack("<f", struct.pack(_BYTEWISE[param.type], int(param.value)))[0])

    def decode(self, param: Param, wire_value: float) -> float:
        """Return the value a PARAM_SET.param_value means for ``param``."""
        if param.type == ParamType.REAL32 or not self.bytewise:
            return wire_value
        raw = struct.pack("<f", wire_value)
        return float(struct.unpack(_BYTEWISE[param.type], raw)[0])
