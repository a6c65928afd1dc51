"""`MavsdkVehicle` without a vehicle: MAVSDK's telemetry into the estimate, and the silencing.

The handlers are fed MAVSDK-shaped values (its attribute names and units); the offboard plugin
is a fake that records what was done to it. The flights are in tests/integration.
"""

from __future__ import annotations

import math
import time
from types import SimpleNamespace
from typing import Any

import pytest

from companion.commands import SetMode, State
from companion.mavlink.url import parse_url
from companion.mavsdk_backend.vehicle import MavsdkVehicle
from companion.types import VelocityCommand, vec3

pytest.importorskip("mavsdk")
OFFBOARD, HOLD, POSCTL = 7, 3, 11  # MAVSDK telemetry FlightMode values


def pv(n: float, e: float, d: float, vn: float = 0.0) -> Any:
    return SimpleNamespace(
        position=SimpleNamespace(north_m=n, east_m=e, down_m=d),
        velocity=SimpleNamespace(north_m_s=vn, east_m_s=0.0, down_m_s=0.0),
    )


def attitude(yaw_deg: float, t_s: float) -> Any:
    return SimpleNamespace(roll_deg=0.0, pitch_deg=0.0, yaw_deg=yaw_deg, timestamp_us=t_s * 1e6)


def detected(mode: int = POSCTL) -> MavsdkVehicle:
    v = MavsdkVehicle(parse_url("udpin:127.0.0.1:14540"))
    v._system_id = 1
    v._on_flight_mode(mode, 10.0)
    v.poll(10.0, State.CONNECTING)
    return v


def test_the_flight_mode_update_is_the_heartbeat_that_detects_a_px4_vehicle() -> None:
    v = detected(POSCTL)
    assert v.autopilot == "px4" and v.mode_name() == "POSCTL" and not v.in_guided_mode()
    v._on_armed(True, 10.5)
    assert v.estimate.armed and v.estimate.heartbeat_age_s(11.0) == pytest.approx(0.5)
    v._on_flight_mode(OFFBOARD, 11.0)
    assert v.in_guided_mode() and v.mode_name() == "OFFBOARD"
    v._on_flight_mode(HOLD, 12.0)
    assert v.action_mode() == "hold" and not v.in_guided_mode()


def test_pose_goes_through_the_same_checks_as_pymavlink() -> None:
    v = detected()
    v._on_pv(pv(1.0, 2.0, -3.0, 0.5), 10.9)  # no attitude yet: no vehicle time to put it on
    assert v.estimate.pos_ned_m is None and v.counters()["no_vehicle_time"] == 1
    v._on_attitude(attitude(90.0, 5.0), 10.999)
    v._on_pv(pv(1.0, 2.0, -3.0, 0.5), 11.0)
    est = v.estimate
    # On the vehicle's clock: the attitude's time plus the receive time since.
    assert est.pose_time_boot_s == pytest.approx(5.001)
    assert est.pose_complete_since(10.0, 10.0, 0.01)  # paired with its attitude: early wake
    assert est.pos_ned_m is not None and est.pos_ned_m.tolist() == [1.0, 2.0, -3.0]
    assert est.yaw_rad == pytest.approx(math.pi / 2)
    assert est.pose_age_s(11.099) == pytest.approx(0.1)
    v._on_pv(pv(math.nan, 0.0, 0.0), 11.02)  # MAVSDK's "unknown" is NaN: dropped, counted
    v._on_pv(pv(1e6, 0.0, 0.0), 11.03)  # 1000 km away: dropped
    v._on_attitude(attitude(0.0, 5.0), 11.04)  # the same vehicle time: a duplicate
    assert v.estimate.pos_ned_m is not None and v.estimate.pos_ned_m[0] == 1.0
    assert v.counters()["out_of_bounds"] == 2 and v.counters()["duplicate"] == 1
    assert v.bad_messages == 2
    v._on_attitude(attitude(0.0, 1.0), 11.05)  # the vehicle's clock went back 4 s: a reboot
    assert v.reboots == 1 and v.estimate.vehicle_state() is None


class FakeOffboard:
    def __init__(self) -> None:
        self.sent: list[Any] = []
        self.destroyed = False

    def set_velocity_body(self, sp: Any) -> None:
        assert not self.destroyed
        self.sent.append(sp)

    def destroy(self) -> None:
        self.destroyed = True


def streaming(clock: Any = time.monotonic) -> tuple[MavsdkVehicle, FakeOffboard]:
    v = MavsdkVehicle(parse_url("udpin:127.0.0.1:14540"), silence_after_s=0.1, clock=clock)
    v._system_id, v._system = 1, object()
    v._on_flight_mode(OFFBOARD, 10.0)
    v.poll(10.0, State.CONNECTING)
    fake = FakeOffboard()
    v._offboard = fake
    v._on_attitude(attitude(90.0, 5.0), clock())
    assert v.send_setpoint(VelocityCommand(vec3(1.0, 0.0, 0.0), 0.0), 0.0) is not None
    return v, fake


def test_a_setpoint_is_rotated_into_the_heading_frame() -> None:
    _, fake = streaming()
    sp = fake.sent[-1]  # heading east: north is to the left
    assert sp.forward_m_s == pytest.approx(0.0, abs=1e-9) and sp.right_m_s == pytest.approx(-1.0)


def test_a_tick_without_a_setpoint_silences_mavsdk_without_a_command() -> None:
    v, fake = streaming()
    assert v.resending
    v.stop_setpoints()
    assert fake.destroyed and not v.resending and v.counters()["silenced_by_tick"] == 1
    v.stop_setpoints()  # idempotent
    assert v.counters()["silenced_by_tick"] == 1


def test_a_safe_action_silences_mavsdk_before_its_mode_command() -> None:
    v, fake = streaming()
    calls: list[str] = []
    v._action = SimpleNamespace(
        hold_async=lambda cb: calls.append(f"hold {fake.destroyed}"), land_async=None,
        return_to_launch_async=None,
    )  # fmt: skip
    v._telemetry = object()
    v.execute(SetMode("hold"))
    assert calls == ["hold True"] and v.counters()["silenced_by_action"] == 1


def test_the_watchdog_silences_mavsdk_when_the_tick_stops() -> None:
    v, fake = streaming()
    v._watchdog_thread_start()
    try:
        deadline = time.monotonic() + 2.0
        while v.resending and time.monotonic() < deadline:
            time.sleep(0.01)
    finally:
        v._closing.set()
    assert fake.destroyed and v.counters()["silenced_by_watchdog"] == 1
