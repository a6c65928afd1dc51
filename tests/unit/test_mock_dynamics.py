"""The mock's point-mass model: response time, limits, gravity, ground, wind, no NaN."""

from __future__ import annotations

import math
from dataclasses import replace

import numpy as np
import pytest
from hypothesis import example, given, settings
from hypothesis import strategies as st

from companion.types import vec3
from sitl_mock.dynamics import (
    BodyState,
    Demand,
    DynamicsParams,
    attitude_from_accel,
    step,
    wrap_pi,
)

DT = 0.01


def fly(
    state: BodyState,
    demand: Demand,
    seconds: float,
    params: DynamicsParams | None = None,
    wind: np.ndarray | None = None,
) -> list[BodyState]:
    params = params or DynamicsParams()
    out = []
    for _ in range(round(seconds / DT)):
        state = step(state, demand, params, DT, wind)
        out.append(state)
    return out


def airborne(z: float = -10.0) -> BodyState:
    return BodyState(vec3(0, 0, z), np.zeros(3), np.zeros(3), 0.0, 0.0, False)


def test_a_2_m_s_step_is_reached_in_about_1_5_s_like_arducopter() -> None:
    states = fly(airborne(), Demand(vec3(2, 0, 0), 0.0, True), 4.0)
    speed = np.array([s.vel_ned_m_s[0] for s in states])
    t90 = (np.argmax(speed >= 1.8) + 1) * DT
    t95 = (np.argmax(speed >= 1.9) + 1) * DT
    assert 1.0 <= t90 <= 1.5
    assert 1.3 <= t95 <= 2.0
    assert speed[-1] == pytest.approx(2.0, abs=0.01)
    assert speed.max() <= 2.0 + 1e-9  # first order: no overshoot


def test_horizontal_acceleration_never_exceeds_the_limit() -> None:
    params = DynamicsParams(max_accel_xy_m_s2=2.0)
    states = fly(airborne(), Demand(vec3(10, -10, 0), 0.0, True), 3.0, params)
    accel = np.array([np.linalg.norm(s.accel_ned_m_s2[:2]) for s in states])
    assert accel.max() <= 2.0 + 1e-9
    assert accel[0] == pytest.approx(2.0)


def test_yaw_rate_is_limited() -> None:
    params = DynamicsParams(max_yaw_rate_rad_s=1.0)
    states = fly(airborne(), Demand(np.zeros(3), 5.0, True), 2.0, params)
    assert max(abs(s.yaw_rate_rad_s) for s in states) <= 1.0 + 1e-12
    assert states[-1].yaw_rate_rad_s == pytest.approx(1.0, abs=1e-3)


def test_motors_off_falls_with_gravity_and_stops_on_the_ground() -> None:
    states = fly(airborne(-5.0), Demand.off(), 0.5)
    # Free fall: after 0.5 s the vertical speed is g * t (semi-implicit Euler, exact in v).
    assert states[-1].vel_ned_m_s[2] == pytest.approx(9.80665 * 0.5, rel=1e-6)
    states = fly(states[-1], Demand.off(), 2.0)
    assert states[-1].on_ground
    assert states[-1].pos_ned_m[2] == 0.0
    assert np.all(states[-1].vel_ned_m_s == 0.0)
    assert all(s.pos_ned_m[2] <= 0.0 for s in states)


def test_ground_holds_a_vehicle_commanded_down_or_sideways() -> None:
    state = BodyState.resting(vec3(1, 2, 0))
    states = fly(state, Demand(vec3(1, 1, 1), 0.0, True), 1.0)
    assert states[-1].on_ground
    np.testing.assert_allclose(states[-1].pos_ned_m, [1, 2, 0])


def test_an_upward_velocity_lifts_off() -> None:
    states = fly(BodyState.resting(vec3(0, 0, 0)), Demand(vec3(0, 0, -1), 0.0, True), 2.0)
    assert not states[-1].on_ground
    assert states[-1].pos_ned_m[2] < -1.0


def test_wind_makes_a_hovering_vehicle_drift_downwind() -> None:
    states = fly(airborne(), Demand(np.zeros(3), 0.0, True), 10.0, wind=vec3(0, 5, 0))
    vel = states[-1].vel_ned_m_s
    assert vel[1] > 0.1  # drifts East with an East wind
    assert abs(vel[0]) < 1e-9


def test_attitude_tilts_the_nose_down_to_accelerate_forward() -> None:
    roll, pitch = attitude_from_accel(vec3(2, 0, 0), 0.0, 9.81)
    assert pitch < 0 and abs(roll) < 1e-12
    roll, pitch = attitude_from_accel(vec3(0, 2, 0), 0.0, 9.81)
    assert roll > 0 and abs(pitch) < 1e-12
    # Heading East, an East acceleration is forward.
    roll, pitch = attitude_from_accel(vec3(0, 2, 0), math.pi / 2, 9.81)
    assert pitch < 0 and abs(roll) < 1e-9


def test_wrap_pi_maps_to_the_half_open_interval() -> None:
    assert wrap_pi(math.pi) == math.pi
    assert wrap_pi(-math.pi) == math.pi
    assert wrap_pi(3 * math.pi / 2) == pytest.approx(-math.pi / 2)


def test_invalid_parameters_are_rejected() -> None:
    with pytest.raises(ValueError, match="tau_s"):
        DynamicsParams(tau_s=0.0)
    with pytest.raises(ValueError, match="max_accel_xy"):
        DynamicsParams(max_accel_xy_m_s2=math.nan)


finite = st.floats(-50, 50, allow_nan=False)
anything = st.floats(allow_nan=True, allow_infinity=True)


@settings(max_examples=200, deadline=None)
# Touchdown while sliding: the ground's stop once counted as a 30 m/s^2 motor acceleration.
@example(vx=0.0, vy=1.0, vz=1.0, yaw_rate=0.0, on=True, z=-0.03125)
@given(vx=anything, vy=finite, vz=finite, yaw_rate=anything, on=st.booleans(), z=st.floats(-100, 0))
def test_any_demand_keeps_the_state_finite_and_within_limits(
    vx: float, vy: float, vz: float, yaw_rate: float, on: bool, z: float
) -> None:
    params = DynamicsParams()
    state = BodyState(vec3(0, 0, z), np.zeros(3), np.zeros(3), 0.0, 0.0, z >= 0)
    for _ in range(20):
        state = step(state, Demand(np.array([vx, vy, vz]), yaw_rate, on), params, DT)
        assert np.all(np.isfinite(state.pos_ned_m)) and np.all(np.isfinite(state.vel_ned_m_s))
        assert math.isfinite(state.yaw_rad) and -math.pi < state.yaw_rad <= math.pi
        assert state.pos_ned_m[2] <= 0.0
        if on:
            assert np.linalg.norm(state.accel_ned_m_s2[:2]) <= params.max_accel_xy_m_s2 + 1e-9


def test_the_vertical_time_constant_can_differ_from_the_horizontal() -> None:
    params = DynamicsParams(tau_s=1.0, tau_z_s=0.2, max_accel_xy_m_s2=100.0, max_accel_z_m_s2=100.0)
    state = BodyState.resting(np.array([0.0, 0.0, -5.0]))
    state = replace(state, on_ground=False)
    demand = Demand(np.array([1.0, 0.0, 1.0]), 0.0, True)
    for _ in range(20):  # 0.2 s
        state = step(state, demand, params, 0.01)
    vn, _, vd = state.vel_ned_m_s
    assert vn == pytest.approx(1.0 - math.exp(-0.2), abs=0.02)
    assert vd == pytest.approx(1.0 - math.exp(-1.0), abs=0.03)


def test_each_personality_has_its_own_response_unless_one_is_given() -> None:
    from sitl_mock.config import MockConfig

    px4, ap = MockConfig(autopilot="px4").dynamics, MockConfig(autopilot="ardupilot").dynamics
    assert (px4.tau_s, px4.tau_z_s, px4.delay_s) == (1.1, 0.21, 0.05)
    assert (ap.tau_s, ap.tau_z_s, ap.delay_s) == (0.5, 0.34, 0.18)
    assert MockConfig(autopilot="px4", dynamics=DynamicsParams(tau_s=0.7)).dynamics.tau_s == 0.7
    with pytest.raises(ValueError, match="delay_s"):
        DynamicsParams(delay_s=-0.1)
