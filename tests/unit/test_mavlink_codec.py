"""Byte-level round trips of the sans-I/O codec against an independent pymavlink endpoint."""

from __future__ import annotations

import math
import struct

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from pymavlink.dialects.v20 import ardupilotmega as mavlink2

from companion.mavlink import events as ev
from companion.mavlink.codec import MavlinkCodec, decode_param
from companion.types import VelocityCommand, vec3


class _Sink:
    def __init__(self) -> None:
        self.buf = bytearray()

    def write(self, data: bytes) -> None:
        self.buf.extend(data)


def vehicle(sysid: int = 1, compid: int = 1) -> tuple[mavlink2.MAVLink, _Sink]:
    sink = _Sink()
    mav = mavlink2.MAVLink(sink, srcSystem=sysid, srcComponent=compid)
    return mav, sink


def packed(mav: mavlink2.MAVLink, sink: _Sink, msg: object) -> bytes:
    sink.buf.clear()
    mav.send(msg)
    return bytes(sink.buf)


def parse_one(data: bytes) -> object:
    mav = mavlink2.MAVLink(None)
    msgs = mav.parse_buffer(data)
    assert msgs is not None and len(msgs) == 1
    return msgs[0]


def test_heartbeat_of_an_autopilot_decodes_with_mode_and_armed_flag() -> None:
    mav, sink = vehicle(sysid=7)
    data = packed(mav, sink, mav.heartbeat_encode(2, 12, 128 | 1, 0x60000, 4))
    (hb,) = MavlinkCodec().receive_data(data)
    assert isinstance(hb, ev.Heartbeat)
    assert (hb.system_id, hb.component_id, hb.autopilot, hb.custom_mode) == (7, 1, 12, 0x60000)
    assert hb.armed and hb.is_autopilot


def test_local_position_and_attitude_decode_in_si_units() -> None:
    mav, sink = vehicle()
    data = packed(mav, sink, mav.local_position_ned_encode(1500, 1.0, -2.0, -3.0, 0.1, 0.2, -0.3))
    data += packed(mav, sink, mav.attitude_encode(1510, 0.01, 0.02, 1.5, 0.0, 0.0, 0.25))
    pos, att = MavlinkCodec().receive_data(data)
    assert isinstance(pos, ev.LocalPosition) and isinstance(att, ev.Attitude)
    assert pos.time_boot_s == pytest.approx(1.5)
    np.testing.assert_allclose(pos.pos_ned_m, [1.0, -2.0, -3.0])
    np.testing.assert_allclose(pos.vel_ned_m_s, [0.1, 0.2, -0.3], rtol=1e-6)
    assert att.yaw_rad == pytest.approx(1.5) and att.yaw_rate_rad_s == pytest.approx(0.25)


def test_origin_converts_deg_e7_and_millimetres() -> None:
    mav, sink = vehicle()
    data = packed(mav, sink, mav.gps_global_origin_encode(473977420, 85455940, 488000))
    (origin,) = MavlinkCodec().receive_data(data)
    assert isinstance(origin, ev.GlobalOrigin)
    assert origin.lat_deg == pytest.approx(47.397742)
    assert origin.lon_deg == pytest.approx(8.545594)
    assert origin.alt_amsl_m == pytest.approx(488.0)
    assert not origin.is_home


def test_bytes_split_anywhere_still_decode_in_order() -> None:
    mav, sink = vehicle()
    data = b"".join(
        packed(mav, sink, mav.local_position_ned_encode(i, float(i), 0, 0, 0, 0, 0))
        for i in range(5)
    )
    codec = MavlinkCodec()
    out = []
    for k in range(0, len(data), 7):
        out += codec.receive_data(data[k : k + 7])
    assert [float(e.pos_ned_m[0]) for e in out if isinstance(e, ev.LocalPosition)] == [
        0,
        1,
        2,
        3,
        4,
    ]


def test_non_finite_pose_is_counted_and_dropped() -> None:
    mav, sink = vehicle()
    data = packed(mav, sink, mav.local_position_ned_encode(1, math.nan, 0, 0, 0, 0, 0))
    data += packed(mav, sink, mav.attitude_encode(1, 0, 0, math.inf, 0, 0, 0))
    codec = MavlinkCodec()
    assert codec.receive_data(data) == []
    assert codec.stats.rejected == 2


def test_corrupted_bytes_are_counted_and_the_next_message_still_decodes() -> None:
    mav, sink = vehicle()
    good = packed(mav, sink, mav.heartbeat_encode(2, 3, 0, 4, 4))
    bad = bytearray(good)
    bad[12] ^= 0xFF  # payload byte: the CRC must catch it
    codec = MavlinkCodec()
    events = codec.receive_data(b"\x00garbage" + bytes(bad) + good)
    assert len(events) == 1 and isinstance(events[0], ev.Heartbeat)
    assert codec.stats.bad_data >= 2


def test_companion_heartbeat_is_an_onboard_computer_not_a_gcs() -> None:
    codec = MavlinkCodec(system_id=1)
    msg = parse_one(codec.encode_heartbeat(ev.MAV_STATE_ACTIVE))
    assert msg.get_type() == "HEARTBEAT"
    assert (msg.type, msg.autopilot, msg.system_status) == (18, 8, 4)
    assert msg.get_srcComponent() == 191


@settings(max_examples=60, deadline=None)
@given(
    st.floats(-20, 20),
    st.floats(-20, 20),
    st.floats(-20, 20),
    st.floats(-3, 3),
    st.floats(0, 1e6),
)
def test_velocity_setpoint_round_trips_with_mask_1479_and_local_ned(
    vn: float, ve: float, vd: float, yaw_rate: float, t_s: float
) -> None:
    codec = MavlinkCodec(system_id=1)
    data = codec.encode_velocity_setpoint(VelocityCommand(vec3(vn, ve, vd), yaw_rate), t_s, 1, 1)
    msg = parse_one(data)
    assert msg.get_type() == "SET_POSITION_TARGET_LOCAL_NED"
    assert msg.type_mask == 1479 and msg.coordinate_frame == 1
    assert (msg.target_system, msg.target_component) == (1, 1)
    np.testing.assert_allclose([msg.vx, msg.vy, msg.vz], [vn, ve, vd], rtol=1e-6, atol=1e-6)
    assert msg.yaw_rate == pytest.approx(yaw_rate, rel=1e-6, abs=1e-6)
    assert msg.time_boot_ms == int(t_s * 1000)


def test_non_finite_setpoint_is_refused_before_the_wire() -> None:
    codec = MavlinkCodec()
    with pytest.raises(ValueError, match="non-finite"):
        codec.encode_velocity_setpoint(VelocityCommand(vec3(math.nan, 0, 0), 0.0), 0.0, 1, 1)


def test_commands_carry_the_documented_params() -> None:
    codec = MavlinkCodec()
    mode = parse_one(codec.encode_set_mode(1, 1, 6, 0))
    assert (mode.command, mode.param1, mode.param2) == (176, 1.0, 6.0)
    arm = parse_one(codec.encode_arm(1, 1))
    assert (arm.command, arm.param1) == (400, 1.0)
    takeoff = parse_one(codec.encode_takeoff(1, 1, 5.0))
    assert (takeoff.command, takeoff.param7) == (22, 5.0)
    interval = parse_one(codec.encode_set_message_interval(1, 1, 32, 50.0))
    assert (interval.command, interval.param1, interval.param2) == (511, 32.0, 20000.0)


def test_sequence_numbers_increase_per_sent_message() -> None:
    codec = MavlinkCodec()
    seqs = [parse_one(codec.encode_heartbeat(3)).get_seq() for _ in range(3)]
    assert seqs == [0, 1, 2]


def test_physically_impossible_poses_are_rejected_with_the_reason() -> None:
    mav, sink = vehicle()
    codec = MavlinkCodec()
    data = packed(mav, sink, mav.local_position_ned_encode(1, 1e38, 0, 0, 0, 0, 0))
    assert codec.receive_data(data) == []
    assert "beyond 100 km" in codec.stats.last_error
    data = packed(mav, sink, mav.local_position_ned_encode(2, 0, 0, 0, 0, 101.0, 0))
    assert codec.receive_data(data) == []
    assert "speed above 100 m/s" in codec.stats.last_error
    data = packed(mav, sink, mav.attitude_encode(3, 0, 0, 1e6, 0, 0, 0))
    assert codec.receive_data(data) == []
    assert codec.stats.rejected == 3
    ok = packed(mav, sink, mav.local_position_ned_encode(4, 99_999.0, 0, -50, 60, 0, 0))
    assert len(codec.receive_data(ok)) == 1


def test_a_datagram_that_ends_inside_a_message_cannot_swallow_the_next_one() -> None:
    mav, sink = vehicle()
    first = bytearray(packed(mav, sink, mav.heartbeat_encode(2, 3, 0, 4, 4)))
    first[1] = 200  # length byte: the parser would wait for 200 payload bytes
    second = packed(mav, sink, mav.heartbeat_encode(2, 3, 0, 5, 4))
    stream = MavlinkCodec()
    assert stream.receive_data(bytes(first)) == [] and stream.receive_data(second) == []
    datagrams = MavlinkCodec()
    assert datagrams.receive_data(bytes(first), datagram=True) == []
    events = datagrams.receive_data(second, datagram=True)
    assert len(events) == 1 and isinstance(events[0], ev.Heartbeat)
    assert datagrams.stats.bad_chunks == 1


KEY = bytes(range(32))
WRONG = bytes(range(1, 33))
T0 = 400_000_000_000  # a signing timestamp (10 us ticks since 2015)


def signed_vehicle(key: bytes | None, timestamp: int = T0) -> tuple[mavlink2.MAVLink, _Sink]:
    mav, sink = vehicle()
    if key is not None:
        mav.signing.secret_key = key
        mav.signing.sign_outgoing = True
        mav.signing.link_id = 0
        mav.signing.timestamp = timestamp
    return mav, sink


def signed_codec() -> MavlinkCodec:
    codec = MavlinkCodec()
    codec.setup_signing(KEY, T0, link_id=3)
    return codec


def test_signing_accepts_only_packets_signed_with_our_key_and_counts_each_kind() -> None:
    codec = signed_codec()
    good_mav, good_sink = signed_vehicle(KEY)
    assert (
        len(
            codec.receive_data(
                packed(good_mav, good_sink, good_mav.heartbeat_encode(2, 3, 0, 4, 4))
            )
        )
        == 1
    )
    unsigned_mav, unsigned_sink = signed_vehicle(None)
    wrong_mav, wrong_sink = signed_vehicle(WRONG)
    for _ in range(3):
        assert (
            codec.receive_data(
                packed(unsigned_mav, unsigned_sink, unsigned_mav.heartbeat_encode(2, 3, 0, 4, 4))
            )
            == []
        )
    for _ in range(2):
        assert (
            codec.receive_data(
                packed(wrong_mav, wrong_sink, wrong_mav.heartbeat_encode(2, 3, 0, 4, 4))
            )
            == []
        )
    replay = packed(good_mav, good_sink, good_mav.heartbeat_encode(2, 3, 0, 4, 4))
    assert len(codec.receive_data(replay)) == 1
    assert codec.receive_data(replay) == []  # the same signed packet again
    s = codec.stats
    assert (s.unsigned, s.bad_signature, s.replayed) == (3, 2, 1)
    assert s.bad_data == 6 and s.events == 2


def test_what_we_send_is_signed_with_our_key_and_a_growing_timestamp() -> None:
    codec = signed_codec()
    peer = mavlink2.MAVLink(None)
    peer.signing.secret_key = KEY
    stamps = []
    for _ in range(3):
        msg = peer.parse_buffer(codec.encode_heartbeat(ev.MAV_STATE_ACTIVE))
        assert msg is not None and msg[0].get_type() == "HEARTBEAT" and msg[0]._signed
        stamps.append(peer.signing.stream_timestamps[(3, 1, 191)])
    assert stamps[0] >= T0 and stamps == sorted(stamps) and len(set(stamps)) == 3
    stranger = mavlink2.MAVLink(None)
    stranger.signing.secret_key = WRONG
    stranger.robust_parsing = True
    bad = stranger.parse_buffer(codec.encode_heartbeat(ev.MAV_STATE_ACTIVE))
    assert bad is not None and bad[0].get_type() == "BAD_DATA"


def test_a_forged_far_future_packet_does_not_block_the_vehicle_stream() -> None:
    # pymavlink's own check would record the forged timestamp before comparing the signature,
    # and every genuine packet after it would look like a replay.
    codec = signed_codec()
    forger, forger_sink = signed_vehicle(WRONG, timestamp=(1 << 48) - 10)
    assert (
        codec.receive_data(packed(forger, forger_sink, forger.heartbeat_encode(2, 3, 0, 4, 4)))
        == []
    )
    good_mav, good_sink = signed_vehicle(KEY)
    events = codec.receive_data(
        packed(good_mav, good_sink, good_mav.heartbeat_encode(2, 3, 0, 4, 4))
    )
    assert len(events) == 1 and codec.stats.bad_signature == 1 and codec.stats.replayed == 0


def test_a_new_stream_more_than_a_minute_behind_us_is_a_replay() -> None:
    codec = signed_codec()
    old_mav, old_sink = signed_vehicle(KEY, timestamp=T0 - 61 * 100_000)
    assert (
        codec.receive_data(packed(old_mav, old_sink, old_mav.heartbeat_encode(2, 3, 0, 4, 4))) == []
    )
    assert codec.stats.replayed == 1
    recent, recent_sink = signed_vehicle(KEY, timestamp=T0 - 59 * 100_000)
    assert (
        len(codec.receive_data(packed(recent, recent_sink, recent.heartbeat_encode(2, 3, 0, 4, 4))))
        == 1
    )


def test_position_velocity_setpoint_carries_both_with_mask_0x05c0() -> None:
    cmd = VelocityCommand(vec3(1.0, -0.5, 0.25), 0.3)
    data = MavlinkCodec(system_id=1).encode_position_velocity_setpoint(
        cmd, vec3(10.0, -2.0, -3.0), 1.234, 1, 1
    )
    msg = parse_one(data)
    assert msg.type_mask == 0x05C0 and msg.coordinate_frame == 1  # type: ignore[attr-defined]
    assert (msg.x, msg.y, msg.z) == pytest.approx((10.0, -2.0, -3.0))  # type: ignore[attr-defined]
    assert (msg.vx, msg.vy, msg.vz) == pytest.approx((1.0, -0.5, 0.25))  # type: ignore[attr-defined]
    assert msg.yaw_rate == pytest.approx(0.3)  # type: ignore[attr-defined]
    with pytest.raises(ValueError, match="non-finite"):
        MavlinkCodec().encode_position_velocity_setpoint(cmd, vec3(math.nan, 0, 0), 0.0, 1, 1)


def test_param_request_read_asks_by_name_and_param_value_decodes_both_encodings() -> None:
    msg = parse_one(MavlinkCodec().encode_param_request_read(1, 1, "GUID_TIMEOUT"))
    assert msg.param_id == "GUID_TIMEOUT" and msg.param_index == -1  # type: ignore[attr-defined]
    with pytest.raises(ValueError):
        MavlinkCodec().encode_param_request_read(1, 1, "A" * 17)
    mav, sink = vehicle()
    five_bytewise = struct.unpack("<f", struct.pack("<i", 5))[0]
    data = packed(mav, sink, mav.param_value_encode(b"COM_OBL_RC_ACT", five_bytewise, 6, 40, 3))
    (pv,) = MavlinkCodec().receive_data(data)
    assert isinstance(pv, ev.ParamValue) and pv.name == "COM_OBL_RC_ACT" and pv.param_type == 6
    assert decode_param(pv.wire_value, pv.param_type, bytewise=True) == 5.0  # PX4
    assert decode_param(3.0, 6, bytewise=False) == 3.0  # ArduPilot casts
    assert decode_param(0.75, 9, bytewise=True) == 0.75  # floats are floats


def test_command_ack_keeps_its_target_to_tell_our_acks_from_a_gcs_one() -> None:
    mav, sink = vehicle()
    data = packed(mav, sink, mav.command_ack_encode(176, 0, 0, 0, 255, 190))
    (ack,) = MavlinkCodec().receive_data(data)
    assert isinstance(ack, ev.CommandAck) and (ack.target_system, ack.target_component) == (
        255,
        190,
    )
