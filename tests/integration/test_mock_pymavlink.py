"""Plain pymavlink clients fly both personalities over real loopback UDP (and TCP).

Every flight assertion reads the mock's ground truth, not the telemetry the client saw.
"""

from __future__ import annotations

import math
import socket
import struct
import time
from collections.abc import Callable

import numpy as np
import pytest
from pymavlink.dialects.v20 import ardupilotmega as mavlink

from sitl_mock import MockConfig, ThreadedMockVehicle
from sitl_mock.testing import TYPE_MASK_VEL_ONLY, MavClient, angle_close, px4_mode

MockAndClient = tuple[ThreadedMockVehicle, MavClient]

pytestmark = pytest.mark.integration

ARM, TAKEOFF, LAND, SET_MODE = 400, 22, 21, 176
SET_INTERVAL, REQUEST_MESSAGE, USER_1 = 511, 512, 31010
ACCEPTED, TEMP_REJECTED, DENIED, UNSUPPORTED, FAILED = 0, 1, 2, 3, 4
PX4_OFFBOARD, PX4_LOITER, PX4_LAND, PX4_POSCTL = (
    px4_mode(6),
    px4_mode(4, 3),
    px4_mode(4, 6),
    px4_mode(3),
)
GUIDED, LOITER, LAND_MODE, STABILIZE = 4, 5, 9, 0
NAN = math.nan
SPEED = 4.0  # sim seconds per wall second: flights stay short, timeouts stay in sim time


def px4_airborne(mock_and_client: Callable[..., MockAndClient], **cfg: object) -> MockAndClient:
    vehicle, client = mock_and_client(autopilot="px4", speed_factor=SPEED, **cfg)
    hb = client.heartbeat_msg()
    assert (hb.autopilot, hb.type) == (12, 2)
    assert client.command(ARM, 1) == ACCEPTED
    assert client.command(TAKEOFF, 0, 0, 0, NAN, NAN, NAN, NAN) == ACCEPTED
    client.wait_mode(PX4_LOITER, 10.0)
    assert vehicle.truth().pos_ned_m[2] == pytest.approx(-2.5, abs=0.3)  # MIS_TAKEOFF_ALT
    return vehicle, client


def enter_offboard(client: MavClient, vel: tuple[float, float, float]) -> Callable[[], None]:
    def stream() -> None:
        client.velocity(vel)

    # Refused before any setpoint, accepted once the stream runs.
    assert client.command(SET_MODE, 1, 6) == TEMP_REJECTED
    stream()
    assert client.command(SET_MODE, 1, 6) == ACCEPTED
    client.wait_mode(PX4_OFFBOARD, 3.0, every=stream)
    return stream


def test_px4_flow_arm_takeoff_offboard_ned_and_body_velocity_then_land(
    mock_and_client: Callable[..., MockAndClient],
) -> None:
    vehicle, client = px4_airborne(mock_and_client)
    stream = enter_offboard(client, (1.0, 0.0, 0.0))
    start = vehicle.truth().pos_ned_m.copy()
    client.wait_until(lambda: vehicle.truth().pos_ned_m[0] - start[0] > 3.0, 8.0, every=stream)
    truth = vehicle.truth()
    assert abs(truth.pos_ned_m[1] - start[1]) < 0.05 and abs(truth.pos_ned_m[2] - start[2]) < 0.1
    # The telemetry the client sees agrees with the truth (no noise configured).
    lpn = client.wait_message("LOCAL_POSITION_NED", 2.0, every=stream)
    assert lpn.x == pytest.approx(vehicle.truth().pos_ned_m[0], abs=0.3)

    # Turn to face East, then fly forward in the body frame: the vehicle goes East.
    def turn() -> None:
        client.velocity((0.0, 0.0, 0.0), yaw_rate_rad_s=0.8)

    client.wait_until(lambda: vehicle.truth().yaw_rad >= math.pi / 2 - 0.05, 6.0, every=turn)

    def hold_yaw() -> None:
        client.velocity((0.0, 0.0, 0.0), type_mask=0x09C7, yaw_rad=math.pi / 2)  # vel + yaw

    def settled() -> bool:
        truth = vehicle.truth()
        return angle_close(truth.yaw_rad, math.pi / 2, 0.02) and abs(truth.yaw_rate_rad_s) < 0.02

    client.wait_until(settled, 4.0, every=hold_yaw, what="yaw settled at East")
    start = vehicle.truth().pos_ned_m.copy()

    def forward() -> None:
        client.velocity((1.5, 0.0, 0.0), frame=8)  # MAV_FRAME_BODY_NED

    client.wait_until(lambda: vehicle.truth().pos_ned_m[1] - start[1] > 3.0, 8.0, every=forward)
    moved = vehicle.truth().pos_ned_m - start
    assert abs(moved[0]) < 0.25 * moved[1]

    assert client.command(LAND) == ACCEPTED
    client.wait_mode(PX4_LAND, 3.0)
    client.wait_until(lambda: not vehicle.armed(), 15.0, what="disarm after landing")
    assert vehicle.truth().on_ground
    report = vehicle.report()
    assert {"AUTO.TAKEOFF", "AUTO.LOITER", "OFFBOARD", "AUTO.LAND"} <= set(report["modes_visited"])
    assert report["max_height_m"] == pytest.approx(2.5, abs=0.3)


def test_px4_leaves_offboard_and_holds_after_com_of_loss_t(
    mock_and_client: Callable[..., MockAndClient],
) -> None:
    vehicle, client = px4_airborne(mock_and_client)
    # Shorten the loss timeout over MAVLink, as a GCS would.
    client.send(mavlink.MAVLink_param_set_message(1, 1, b"COM_OF_LOSS_T", 0.5, 9))
    echo = client.wait_message("PARAM_VALUE", 2.0, lambda m: m.param_id == "COM_OF_LOSS_T")
    assert echo.param_value == pytest.approx(0.5)
    # Hold (5) on loss; the default 0 (Position) would fly the idle transmitter down.
    hold = struct.unpack("<f", struct.pack("<i", 5))[0]  # PX4 sends integers bytewise
    client.send(mavlink.MAVLink_param_set_message(1, 1, b"COM_OBL_RC_ACT", hold, 6))
    client.wait_message("PARAM_VALUE", 2.0, lambda m: m.param_id == "COM_OBL_RC_ACT")
    stream = enter_offboard(client, (2.0, 0.0, 0.0))
    client.wait_until(lambda: vehicle.truth().vel_ned_m_s[0] > 1.5, 5.0, every=stream)
    # The stream stopped: PX4 says so, then falls back to Hold.
    client.wait_message("STATUSTEXT", 3.0, lambda m: "offboard" in m.text.lower())
    client.wait_mode(PX4_LOITER, 3.0)
    events = vehicle.report()["events"]
    loss = next(e for e in events if e["event"] == "offboard loss failsafe")
    last_setpoint_s = vehicle.call(lambda v: v.stack.last_setpoint_s)
    assert loss["t_s"] - last_setpoint_s == pytest.approx(0.5, abs=0.015)  # one physics step
    client.wait_until(lambda: np.linalg.norm(vehicle.truth().vel_ned_m_s) < 0.1, 5.0)


def test_ardupilot_flow_with_takeoff_rule_guided_velocity_and_guid_timeout(
    mock_and_client: Callable[..., MockAndClient],
) -> None:
    vehicle, client = mock_and_client(
        autopilot="ardupilot", speed_factor=SPEED, params={"GUID_TIMEOUT": 1.0}
    )
    hb = client.heartbeat_msg()
    assert (hb.autopilot, hb.custom_mode) == (3, STABILIZE)
    # Takeoff outside a takeoff mode fails; so does one before arming.
    assert client.command(ARM, 1) == ACCEPTED
    assert client.command(TAKEOFF, 0, 0, 0, 0, 0, 0, 3.0) == FAILED
    # SET_MODE (the message) works as well as DO_SET_MODE.
    client.send(mavlink.MAVLink_set_mode_message(1, 1, GUIDED))
    client.wait_mode(GUIDED, 3.0)

    def climb_stream() -> None:
        client.velocity((1.0, 0.0, -1.0))

    # On the ground GUIDED ignores velocity setpoints.
    client.wait_until(
        lambda: vehicle.call(lambda v: v.stack.counters["setpoints_ignored"]) >= 5,
        3.0,
        every=climb_stream,
    )
    assert vehicle.truth().on_ground
    assert client.command(TAKEOFF, 0, 0, 0, 0, 0, 0, 3.0) == ACCEPTED  # param7: metres above home
    client.wait_until(lambda: vehicle.truth().pos_ned_m[2] < -2.9, 6.0)

    def east() -> None:
        client.velocity((0.0, 1.5, 0.0))

    start = vehicle.truth().pos_ned_m.copy()
    client.wait_until(lambda: vehicle.truth().pos_ned_m[1] - start[1] > 3.0, 8.0, every=east)
    assert vehicle.truth().vel_ned_m_s[1] == pytest.approx(1.5, abs=0.1)
    # Stop streaming: within GUID_TIMEOUT (1 s here) the vehicle keeps going, then brakes in GUIDED.
    client.wait_until(lambda: np.linalg.norm(vehicle.truth().vel_ned_m_s) < 0.05, 6.0, what="brake")
    assert vehicle.mode_name() == "GUIDED"
    events = [e["event"] for e in vehicle.report()["events"]]
    assert "guided timeout: velocity zeroed" in events

    assert client.command(LAND) == ACCEPTED
    client.wait_until(lambda: not vehicle.armed(), 15.0, what="LAND disarms at touchdown")
    assert vehicle.truth().on_ground


def test_ardupilot_disarms_if_not_taken_off_within_disarm_delay(
    mock_and_client: Callable[..., MockAndClient],
) -> None:
    vehicle, client = mock_and_client(
        autopilot="ardupilot", speed_factor=SPEED, params={"DISARM_DELAY": 2}
    )
    client.heartbeat_msg()
    assert client.command(SET_MODE, 1, GUIDED) == ACCEPTED
    assert client.command(ARM, 1) == ACCEPTED
    client.wait_message("HEARTBEAT", 3.0, lambda m: m.base_mode & 128)
    client.wait_message("HEARTBEAT", 5.0, lambda m: not m.base_mode & 128)
    assert client.command(TAKEOFF, 0, 0, 0, 0, 0, 0, 3.0) == FAILED
    armed_at = next(e["t_s"] for e in vehicle.report()["events"] if e["event"] == "armed")
    disarmed_at = next(
        e["t_s"] for e in vehicle.report()["events"] if "auto-disarmed" in e["event"]
    )
    assert disarmed_at - armed_at == pytest.approx(2.0, abs=0.05)


def test_pilot_override_from_the_api_and_from_mavlink_ends_external_control(
    mock_and_client: Callable[..., MockAndClient],
) -> None:
    vehicle, client = px4_airborne(mock_and_client)
    stream = enter_offboard(client, (1.0, 0.0, 0.0))
    client.wait_until(lambda: vehicle.truth().vel_ned_m_s[0] > 0.9, 5.0, every=stream)
    assert vehicle.pilot_override() == "POSCTL"
    client.wait_message("STATUSTEXT", 2.0, lambda m: "override" in m.text.lower(), every=stream)
    client.wait_mode(PX4_POSCTL, 3.0, every=stream)
    # The setpoints keep coming but are no longer flown: the vehicle brakes and holds.
    client.wait_until(lambda: np.linalg.norm(vehicle.truth().vel_ned_m_s) < 0.05, 5.0, every=stream)
    held = vehicle.truth().pos_ned_m.copy()
    until_s = vehicle.call(lambda v: v.now_s) + 2.0
    client.wait_until(lambda: vehicle.call(lambda v: v.now_s) >= until_s, 3.0, every=stream)
    assert np.linalg.norm(vehicle.truth().pos_ned_m - held) < 0.1  # 2 s of ignored setpoints

    ardu, ardu_client = mock_and_client(autopilot="ardupilot", speed_factor=SPEED)
    ardu_client.heartbeat_msg()
    assert ardu_client.command(SET_MODE, 1, GUIDED) == ACCEPTED
    assert ardu_client.command(USER_1) == ACCEPTED  # the mock's MAVLink override trigger
    ardu_client.wait_mode(LOITER, 3.0)
    assert ardu.report()["modes"][-1]["reason"] == "pilot override"


@pytest.mark.parametrize(("autopilot", "refusal"), [("px4", TEMP_REJECTED), ("ardupilot", FAILED)])
def test_arming_is_refused_with_the_autopilots_result_and_reason(
    mock_and_client: Callable[..., MockAndClient], autopilot: str, refusal: int
) -> None:
    vehicle, client = mock_and_client(
        autopilot=autopilot, speed_factor=SPEED, prearm_failure="GPS not ready"
    )
    status = client.wait_message("SYS_STATUS", 3.0)
    assert not status.onboard_control_sensors_health & (1 << 28)  # PREARM_CHECK unhealthy
    assert client.command(ARM, 1) == refusal
    text = client.wait_message("STATUSTEXT", 2.0)
    assert "GPS not ready" in text.text
    assert not vehicle.armed()
    if autopilot == "ardupilot":
        vehicle.call(lambda v: v.set_prearm_failure(None))
        assert client.command(SET_MODE, 1, LAND_MODE) == ACCEPTED
        assert client.command(ARM, 1) == FAILED  # LAND is not an armable mode
        assert "not armable" in client.wait_message("STATUSTEXT", 2.0).text


def test_streams_requests_params_ping_and_unknown_commands(
    mock_and_client: Callable[..., MockAndClient],
) -> None:
    vehicle, client = mock_and_client(autopilot="ardupilot", speed_factor=SPEED)
    client.heartbeat_msg()
    # ArduPilot streams LOCAL_POSITION_NED slowly until asked; ask for 50 Hz.
    client.keep_log = True
    assert client.command(SET_INTERVAL, 32, 20_000) == ACCEPTED
    after_ms = vehicle.call(lambda v: v.now_s) * 1000.0  # samples stamped later use the new rate

    def new_rate_stamps() -> list[int]:
        return [
            m.time_boot_ms
            for _, m in client.log
            if m.get_type() == "LOCAL_POSITION_NED" and m.time_boot_ms > after_ms
        ]

    client.wait_until(lambda: len(new_rate_stamps()) > 120, 5.0)
    stamps = new_rate_stamps()
    rate_hz = (len(stamps) - 1) / ((stamps[-1] - stamps[0]) / 1000.0)
    assert rate_hz == pytest.approx(50.0, rel=0.05)  # in sim time
    assert client.command(SET_INTERVAL, 32, -1) == ACCEPTED
    assert client.command(SET_INTERVAL, 99999, 1000) == DENIED

    assert client.command(REQUEST_MESSAGE, 148) == ACCEPTED
    version = client.wait_message("AUTOPILOT_VERSION", 2.0)
    assert version.capabilities & 8192  # MAVLINK2
    assert client.command(REQUEST_MESSAGE, 242) == ACCEPTED
    home = client.wait_message("HOME_POSITION", 2.0)
    assert home.latitude == round(47.397742e7)

    client.send(mavlink.MAVLink_param_request_list_message(1, 1))
    names = set()
    client.wait_until(
        lambda: len(names) >= 12,
        3.0,
        every=lambda: names.update(
            m.param_id for _, m in client.log if m.get_type() == "PARAM_VALUE"
        ),
    )
    assert {"GUID_TIMEOUT", "DISARM_DELAY"} <= names
    client.send(mavlink.MAVLink_param_request_read_message(1, 1, b"GUID_TIMEOUT", -1))
    value = client.wait_message("PARAM_VALUE", 2.0, lambda m: m.param_id == "GUID_TIMEOUT")
    assert value.param_value == pytest.approx(3.0)

    client.send(mavlink.MAVLink_ping_message(123456, 7, 0, 0))
    pong = client.wait_message("PING", 2.0, lambda m: m.seq == 7)
    assert (pong.time_usec, pong.target_system) == (123456, client.mav.srcSystem)
    assert client.command(42424) == UNSUPPORTED


def test_tcp_clients_get_telemetry_and_can_command(
    mock_vehicle: Callable[[MockConfig], ThreadedMockVehicle], tcp_port: Callable[[], int]
) -> None:
    port = tcp_port()
    vehicle = mock_vehicle(
        MockConfig(
            autopilot="ardupilot",
            udp_listen=("127.0.0.1", 0),
            udp_targets=(),
            tcp_listen=("127.0.0.1", port),
        )
    )
    assert vehicle.tcp_port == port
    with socket.create_connection(("127.0.0.1", port), timeout=5.0) as sock:
        mav = mavlink.MAVLink(None, srcSystem=246, srcComponent=191)
        mav.robust_parsing = True
        seen: list[str] = []
        deadline = time.monotonic() + 5.0
        sock.sendall(
            mavlink.MAVLink_command_long_message(1, 1, ARM, 0, 1, 0, 0, 0, 0, 0, 0).pack(mav)
        )
        ack = None
        while (ack is None or "HEARTBEAT" not in seen) and time.monotonic() < deadline:
            for msg in mav.parse_buffer(sock.recv(4096)) or []:
                seen.append(msg.get_type())
                if msg.get_type() == "COMMAND_ACK":
                    ack = msg
        assert "HEARTBEAT" in seen
        assert ack is not None and ack.command == ARM and ack.result == ACCEPTED
    assert vehicle.armed()


def test_velocity_only_setpoint_keeps_px4_heading(
    mock_and_client: Callable[..., MockAndClient],
) -> None:
    vehicle, client = px4_airborne(mock_and_client)

    def stream() -> None:
        client.velocity((0.0, 1.5, 0.0), type_mask=TYPE_MASK_VEL_ONLY)

    stream()
    assert client.command(SET_MODE, 1, 6) == ACCEPTED
    client.wait_until(lambda: vehicle.truth().pos_ned_m[1] > 2.0, 6.0, every=stream)
    assert angle_close(vehicle.truth().yaw_rad, 0.0, 0.02)


def test_configured_system_id_is_used_and_other_targets_are_ignored(
    mock_and_client: Callable[..., MockAndClient],
) -> None:
    vehicle, client = mock_and_client(autopilot="px4", system_id=7)
    hb = client.heartbeat_msg()
    assert hb.get_srcSystem() == 7 and hb.get_srcComponent() == 1
    client.command_long(ARM, 1, target_system=1)  # not us
    client.wait_until(lambda: vehicle.counters().get("not_for_us", 0) >= 1, 2.0)
    assert not vehicle.armed()
    client.command_long(ARM, 1, target_system=7)
    ack = client.wait_message("COMMAND_ACK", 2.0)
    assert ack.result == ACCEPTED and ack.target_system == client.mav.srcSystem
    client.send(mavlink.MAVLink_param_request_read_message(7, 1, b"MAV_SYS_ID", -1))
    value = client.wait_message("PARAM_VALUE", 2.0, lambda m: m.param_id == "MAV_SYS_ID")
    # PX4 sends integer parameters bytewise: the float field carries the int32 bits.
    assert struct.unpack("<i", struct.pack("<f", value.param_value))[0] == 7


def test_position_noise_shows_in_telemetry_but_not_in_the_truth(
    mock_and_client: Callable[..., MockAndClient],
) -> None:
    vehicle, client = mock_and_client(
        autopilot="px4", speed_factor=5.0, pos_noise_std_m=0.5, seed=3, stream_rates_hz={32: 100.0}
    )
    client.keep_log = True
    client.wait_until(lambda: client.received["LOCAL_POSITION_NED"] >= 300, 5.0)
    xs = np.array([m.x for _, m in client.log if m.get_type() == "LOCAL_POSITION_NED"])
    assert np.std(xs) == pytest.approx(0.5, rel=0.15)  # 300 samples: std error ~4 %
    assert abs(np.mean(xs)) < 0.15
    np.testing.assert_array_equal(vehicle.truth().pos_ned_m, [0.0, 0.0, 0.0])
