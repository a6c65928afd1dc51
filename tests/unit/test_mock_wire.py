"""The mock's MAVLink edge, parameters and stream scheduling: byte round trips, no sockets."""

from __future__ import annotations

import math
import struct

import numpy as np
import pytest
from pymavlink.dialects.v20 import ardupilotmega as mavlink

from companion.geodesy import GeoOrigin, frame_of_autopilot, to_local_ned
from companion.types import vec3
from sitl_mock import streams, wire
from sitl_mock.flightstack import ArduCopterStack, Px4Stack
from sitl_mock.params import ARDUPILOT_PARAMS, PX4_PARAMS, ParamStore


def roundtrip(msg: object) -> object:
    enc = mavlink.MAVLink(None, srcSystem=1, srcComponent=1)
    data = msg.pack(enc)  # type: ignore[attr-defined]
    dec = mavlink.MAVLink(None)
    (out,) = dec.parse_buffer(data)
    return out


def test_px4_heartbeat_carries_offboard_custom_mode() -> None:
    stack = Px4Stack()
    stack.mode = stack.mode_named("OFFBOARD")  # type: ignore[assignment]
    hb = roundtrip(wire.heartbeat(stack))
    assert hb.autopilot == 12 and hb.type == 2  # type: ignore[attr-defined]
    assert hb.custom_mode == 393216  # type: ignore[attr-defined]
    assert hb.base_mode & 1  # type: ignore[attr-defined]


def test_ardupilot_heartbeat_carries_guided_number() -> None:
    stack = ArduCopterStack()
    stack.mode = stack.mode_named("GUIDED")  # type: ignore[assignment]
    hb = roundtrip(wire.heartbeat(stack))
    assert hb.autopilot == 3 and hb.custom_mode == 4  # type: ignore[attr-defined]


def test_global_position_converts_to_wire_units() -> None:
    home = wire.Home(47.0, 8.0, 500.0, "ardupilot")
    msg = roundtrip(
        wire.global_position_int(
            1234, home, vec3(111.32, 0.0, -10.0), vec3(1.5, -2.0, 0.5), -math.pi / 2
        )
    )
    # ArduPilot's scaling: 111.3188 m per millidegree of latitude.
    assert msg.lat == pytest.approx(47.001e7, abs=2)  # type: ignore[attr-defined]
    assert msg.lon == 80_000_000  # type: ignore[attr-defined]
    assert msg.alt == 510_000 and msg.relative_alt == 10_000  # type: ignore[attr-defined]
    assert (msg.vx, msg.vy, msg.vz) == (150, -200, 50)  # type: ignore[attr-defined]
    assert msg.hdg == 27000  # type: ignore[attr-defined]


def test_decode_setpoint_rejects_nan_only_in_used_fields() -> None:
    def sp(mask: int, x: float = 0.0, vx: float = 0.0, yaw_rate: float = 0.0) -> object:
        return roundtrip(mavlink.MAVLink_set_position_target_local_ned_message(
            0, 1, 1, 1, mask, x, 0, 0, vx, 0, 0, 0, 0, 0, 0.0, yaw_rate))  # fmt: skip

    assert wire.decode_setpoint(sp(0x05C7, x=math.nan, vx=1.0)) is not None  # x ignored
    assert wire.decode_setpoint(sp(0x05C7, vx=math.nan)) is None
    assert wire.decode_setpoint(sp(0x05C7, vx=1e6)) is None
    assert wire.decode_setpoint(sp(0x05C7, yaw_rate=math.inf)) is None
    decoded = wire.decode_setpoint(sp(0x05C7, vx=1.25, yaw_rate=0.5))
    assert decoded is not None and decoded.vel_m_s[0] == 1.25 and decoded.yaw_rate_rad_s == 0.5


def test_px4_integer_params_are_bytewise_and_ardupilot_ones_cast() -> None:
    px4 = ParamStore(PX4_PARAMS, bytewise=True)
    param = px4.by_name("COM_OBL_RC_ACT")
    assert param is not None
    px4.set("COM_OBL_RC_ACT", 5)
    wire_value = px4.encode(param)
    assert struct.unpack("<i", struct.pack("<f", wire_value))[0] == 5
    assert px4.decode(param, wire_value) == 5
    ardu = ParamStore(ARDUPILOT_PARAMS, bytewise=False)
    delay = ardu.by_name("DISARM_DELAY")
    assert delay is not None and ardu.encode(delay) == 10.0
    assert ardu.set("GUID_TIMEOUT", math.nan) is None
    assert ardu.set("NO_SUCH", 1.0) is None


def test_param_value_message_round_trips() -> None:
    store = ParamStore(PX4_PARAMS, bytewise=True)
    param = store.by_name("COM_OF_LOSS_T")
    assert param is not None
    msg = roundtrip(wire.param_value(store, param))
    assert msg.param_id == "COM_OF_LOSS_T"  # type: ignore[attr-defined]
    assert msg.param_value == pytest.approx(1.0) and msg.param_type == 9  # type: ignore[attr-defined]
    assert msg.param_count == len(store) and msg.param_index == 0  # type: ignore[attr-defined]


def test_stream_scheduler_keeps_rates_and_obeys_intervals() -> None:
    sched = streams.StreamScheduler({streams.HEARTBEAT: 1.0, streams.ATTITUDE: 10.0})
    counts = {streams.HEARTBEAT: 0, streams.ATTITUDE: 0, streams.ALTITUDE: 0}
    for k in range(1, 1000):  # 0.01 .. 9.99 s at 100 Hz
        for msg_id in sched.due(k * 0.01):
            counts[msg_id] += 1
    assert counts[streams.HEARTBEAT] == 10 and counts[streams.ATTITUDE] == 100
    sched.set_interval(streams.ALTITUDE, 0.5, 10.0)
    sched.set_interval(streams.ATTITUDE, math.inf, 10.0)
    later = [m for k in range(1, 100) for m in sched.due(10.0 + k * 0.01)]
    assert later.count(streams.ALTITUDE) == 2 and streams.ATTITUDE not in later
    sched.set_interval(streams.ATTITUDE, None, 11.0)  # back to the default
    assert sched.interval_s(streams.ATTITUDE) == pytest.approx(0.1)


def test_attitude_quaternion_is_unit_and_matches_yaw() -> None:
    from sitl_mock.dynamics import BodyState

    state = BodyState(np.zeros(3), np.zeros(3), np.zeros(3), 1.0, 0.0, False)
    msg = roundtrip(wire.attitude_quaternion(0, state, 9.81))
    q = np.array([msg.q1, msg.q2, msg.q3, msg.q4])  # type: ignore[attr-defined]
    assert np.linalg.norm(q) == pytest.approx(1.0, abs=1e-6)
    assert 2 * math.atan2(q[3], q[0]) == pytest.approx(1.0, abs=1e-6)


@pytest.mark.parametrize("autopilot", ["px4", "ardupilot"])
def test_global_position_is_in_the_personalitys_own_projection(autopilot: str) -> None:
    # The daemon converts geodetic goals with the connected autopilot's projection, so the
    # mock's GLOBAL_POSITION_INT must use that personality's, as the real autopilot does.
    home = wire.Home(47.397742, 8.545594, 488.0, frame_of_autopilot(autopilot))
    pos = vec3(812.0, -640.0, -30.0)
    msg = roundtrip(wire.global_position_int(0, home, pos, vec3(0, 0, 0), 0.0))
    ned = to_local_ned(
        msg.lat / 1e7,  # type: ignore[attr-defined]
        msg.lon / 1e7,  # type: ignore[attr-defined]
        msg.alt / 1e3,  # type: ignore[attr-defined]
        GeoOrigin(47.397742, 8.545594, 488.0),
        frame_of_autopilot(autopilot),
    )
    np.testing.assert_allclose(ned, pos, atol=0.02)  # degE7 quantisation: 1.1 cm
