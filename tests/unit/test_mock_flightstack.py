"""The two personalities' autopilot rules, flown without sockets (flight stack + dynamics)."""

from __future__ import annotations

import math

import numpy as np
import pytest

from sitl_mock import rc
from sitl_mock.flightstack import (
    ArduCopterStack,
    Behaviour,
    Frame,
    LandedState,
    Px4Stack,
    Result,
    SetpointMsg,
    StackConfig,
    make_stack,
)
from sitl_mock.testing import StackSim as Sim

VEL_YAW_RATE = 0x05C7
VEL_ONLY = 0x0DC7
POS_ONLY = 0x0DF8
NAN7 = (math.nan,) * 7


def vel_sp(
    vx: float,
    vy: float = 0.0,
    vz: float = 0.0,
    frame: int = Frame.LOCAL_NED,
    mask: int = VEL_YAW_RATE,
    yaw_rate: float = 0.0,
    yaw: float = 0.0,
) -> SetpointMsg:
    return SetpointMsg(frame, mask, (0.0, 0.0, 0.0), (vx, vy, vz), yaw, yaw_rate)


def px4_hovering(alt_m: float = 2.5) -> Sim:
    sim = Sim(Px4Stack())
    assert sim.arm() is Result.ACCEPTED
    assert sim.takeoff() is Result.ACCEPTED
    sim.run(5.0)
    assert sim.stack.mode.name == "AUTO.LOITER"
    assert sim.truth.pos_ned_m[2] == pytest.approx(-alt_m, abs=0.3)
    return sim


def ardu_hovering(alt_m: float = 3.0) -> Sim:
    sim = Sim(ArduCopterStack())
    assert sim.mode("GUIDED") is Result.ACCEPTED
    assert sim.arm() is Result.ACCEPTED
    assert sim.takeoff(alt_m) is Result.ACCEPTED
    sim.run(4.0)
    assert sim.truth.pos_ned_m[2] == pytest.approx(-alt_m, abs=0.3)
    return sim


# -- PX4 ------------------------------------------------------------------------------------


def test_px4_takeoff_uses_mis_takeoff_alt_and_ends_in_hold() -> None:
    sim = Sim(Px4Stack())
    seen: list[str] = []
    sim.stack.mode_listeners.append(lambda name, _t, _why: seen.append(name))
    sim.arm()
    sim.takeoff()
    sim.run(0.5)
    assert sim.stack.landed_state(sim.truth) is LandedState.TAKEOFF
    sim.run(4.5)
    assert seen == ["AUTO.TAKEOFF", "AUTO.LOITER"]
    assert sim.truth.pos_ned_m[2] == pytest.approx(-2.5, abs=0.3)
    assert sim.stack.landed_state(sim.truth) is LandedState.IN_AIR


def test_px4_takeoff_param7_is_amsl() -> None:
    sim = Sim(Px4Stack())
    sim.stack.home_alt_amsl_m = 400.0
    sim.arm()
    assert sim.takeoff(405.0) is Result.ACCEPTED
    sim.run(6.0)
    assert sim.truth.pos_ned_m[2] == pytest.approx(-5.0, abs=0.3)


def test_px4_refuses_offboard_without_a_setpoint_stream_and_accepts_with_one() -> None:
    sim = px4_hovering()
    assert sim.mode("OFFBOARD") is Result.TEMPORARILY_REJECTED
    sim.run(0.2, vel_sp(0.0))
    assert sim.mode("OFFBOARD") is Result.ACCEPTED


def test_px4_offboard_min_stream_option_models_stricter_firmware() -> None:
    from sitl_mock.flightstack import StackConfig

    sim = Sim(Px4Stack(StackConfig(offboard_min_stream_s=1.0)))
    sim.run(0.5, vel_sp(0.0))
    assert sim.mode("OFFBOARD") is Result.TEMPORARILY_REJECTED
    sim.run(0.6, vel_sp(0.0))
    assert sim.mode("OFFBOARD") is Result.ACCEPTED


def test_px4_flies_ned_velocity_in_offboard() -> None:
    sim = px4_hovering()
    sim.run(0.1, vel_sp(0.0))
    sim.mode("OFFBOARD")
    start = sim.truth.pos_ned_m.copy()
    sim.run(5.0, vel_sp(1.0, -0.5))
    moved = sim.truth.pos_ned_m - start
    # 5 s at (1, -0.5) minus the ~0.5 s lag of the first-order response.
    assert moved[0] == pytest.approx(4.5, abs=0.3)
    assert moved[1] == pytest.approx(-2.25, abs=0.2)
    assert abs(moved[2]) < 0.1


def test_px4_body_frame_velocity_is_rotated_by_heading() -> None:
    sim = px4_hovering()
    sim.run(0.1, vel_sp(0.0))
    sim.mode("OFFBOARD")
    sim.run(3.0, vel_sp(0.0, yaw_rate=0.5))  # turn to about 1.5 rad (East-ish)
    sim.run(1.0, vel_sp(0.0))  # let the turn settle
    yaw = sim.truth.yaw_rad
    assert yaw == pytest.approx(1.5, abs=0.15)
    start = sim.truth.pos_ned_m.copy()
    sim.run(4.0, vel_sp(1.0, frame=Frame.BODY_NED))
    moved = sim.truth.pos_ned_m - start
    heading = math.atan2(moved[1], moved[0])
    assert abs(math.remainder(heading - yaw, math.tau)) < 0.02
    assert np.linalg.norm(moved[:2]) > 3.0


def test_px4_ignores_offset_frames_and_body_positions() -> None:
    sim = px4_hovering()
    sim.run(0.1, vel_sp(0.0))
    sim.mode("OFFBOARD")
    assert not sim.stack.setpoint(vel_sp(1.0, frame=Frame.LOCAL_OFFSET_NED), sim.t, sim.truth)
    body_pos = SetpointMsg(Frame.BODY_NED, POS_ONLY, (5.0, 0.0, 0.0), (0, 0, 0), 0.0, 0.0)
    assert not sim.stack.setpoint(body_pos, sim.t, sim.truth)


def test_px4_leaves_offboard_for_hold_after_com_of_loss_t() -> None:
    sim = px4_hovering()
    sim.stack.params.set("COM_OBL_RC_ACT", 5)  # Hold
    sim.run(0.1, vel_sp(0.0))
    sim.mode("OFFBOARD")
    sim.run(2.0, vel_sp(1.0))
    sim.run(0.9)  # stream stops: still within COM_OF_LOSS_T = 1 s
    assert sim.stack.mode.name == "OFFBOARD"
    sim.run(0.2)
    assert sim.stack.mode.name == "AUTO.LOITER"
    sim.run(3.0)
    assert np.linalg.norm(sim.truth.vel_ned_m_s) < 0.1  # braked and holds


def test_px4_offboard_loss_action_follows_com_obl_rc_act() -> None:
    sim = px4_hovering()
    sim.stack.params.set("COM_OBL_RC_ACT", 4)  # Land
    sim.run(0.1, vel_sp(0.0))
    sim.mode("OFFBOARD")
    sim.run(1.2)
    assert sim.stack.mode.name == "AUTO.LAND"


def test_px4_keeps_setpoints_outside_offboard_but_does_not_fly_them() -> None:
    sim = px4_hovering()
    start = sim.truth.pos_ned_m.copy()
    sim.run(2.0, vel_sp(2.0))
    assert np.linalg.norm(sim.truth.pos_ned_m - start) < 0.2
    assert sim.stack.counters["setpoints_ignored"] > 0


def test_px4_holds_heading_when_setpoint_has_neither_yaw_nor_rate() -> None:
    sim = px4_hovering()
    sim.run(0.1, vel_sp(0.0))
    sim.mode("OFFBOARD")
    sim.run(4.0, vel_sp(0.0, 2.0, mask=VEL_ONLY))
    assert abs(sim.truth.yaw_rad) < 0.01


def test_px4_refuses_disarm_in_flight_and_takeoff_when_disarmed() -> None:
    sim = px4_hovering()
    assert sim.stack.disarm(False, sim.t, sim.truth).result is Result.TEMPORARILY_REJECTED
    assert sim.stack.armed
    ground = Sim(Px4Stack())
    assert ground.takeoff() is Result.TEMPORARILY_REJECTED


def test_px4_prearm_failure_refuses_arming_unless_forced() -> None:
    sim = Sim(Px4Stack())
    sim.stack.prearm_failure = "GPS not ready"
    res = sim.stack.arm(False, sim.t, sim.truth)
    assert res.result is Result.TEMPORARILY_REJECTED and "GPS not ready" in (res.text or "")
    assert sim.arm(force=True) is Result.ACCEPTED


def test_px4_auto_disarms_on_the_ground_after_com_disarm_prflt() -> None:
    sim = Sim(Px4Stack())
    sim.arm()
    sim.run(9.9)
    assert sim.stack.armed
    sim.run(0.2)
    assert not sim.stack.armed


def test_px4_land_touches_down_and_disarms_after_com_disarm_land() -> None:
    sim = px4_hovering()
    assert sim.stack.land(sim.t, sim.truth).result is Result.ACCEPTED
    sim.run(2.5 / 0.7 + 1.0)
    assert sim.truth.on_ground and sim.stack.armed
    sim.run(2.2)
    assert not sim.stack.armed


def test_px4_offboard_on_the_ground_can_lift_off() -> None:
    sim = Sim(Px4Stack())
    sim.run(0.1, vel_sp(0.0))
    sim.mode("OFFBOARD")
    sim.arm()
    sim.run(2.0, vel_sp(0.0, vz=-1.0))
    assert sim.truth.pos_ned_m[2] < -1.0


def test_pilot_override_leaves_the_external_mode() -> None:
    sim = px4_hovering()
    sim.run(0.1, vel_sp(0.0))
    sim.mode("OFFBOARD")
    sim.stack.rc.set_physical(rc.centred_channels())  # a pilot at the sticks
    assert sim.stack.pilot_override(sim.t, sim.truth) == "POSCTL"
    assert sim.stack.mode.behaviour is Behaviour.PILOT
    start = sim.truth.pos_ned_m.copy()
    sim.run(2.0, vel_sp(2.0))
    assert np.linalg.norm(sim.truth.pos_ned_m - start) < 0.2
    with pytest.raises(ValueError):
        sim.stack.pilot_override(sim.t, sim.truth, "NOPE")


# -- ArduCopter -----------------------------------------------------------------------------


def test_ardu_guided_ignores_velocity_on_the_ground_until_takeoff() -> None:
    sim = Sim(ArduCopterStack())
    sim.mode("GUIDED")
    sim.arm()
    sim.run(2.0, vel_sp(1.0, vz=-1.0))
    assert sim.truth.on_ground
    np.testing.assert_allclose(sim.truth.pos_ned_m, 0.0)


def test_ardu_takeoff_needs_armed_and_a_takeoff_mode() -> None:
    sim = Sim(ArduCopterStack())
    assert sim.takeoff(3.0) is Result.FAILED  # disarmed
    sim.arm()
    assert sim.takeoff(3.0) is Result.FAILED  # STABILIZE has no user takeoff
    sim.mode("GUIDED")
    assert sim.takeoff(3.0) is Result.ACCEPTED


def test_ardu_auto_disarms_if_no_takeoff_within_disarm_delay() -> None:
    sim = Sim(ArduCopterStack())
    sim.mode("GUIDED")
    sim.arm()
    sim.run(10.1)
    assert not sim.stack.armed
    assert sim.takeoff(3.0) is Result.FAILED


def test_ardu_takeoff_param7_is_relative_and_guided_then_flies_velocity() -> None:
    sim = ardu_hovering(3.0)
    start = sim.truth.pos_ned_m.copy()
    sim.run(3.0, vel_sp(0.0, 1.0))
    assert sim.truth.pos_ned_m[1] - start[1] == pytest.approx(2.5, abs=0.3)


def test_ardu_guid_timeout_zeroes_velocity_and_stays_guided() -> None:
    sim = ardu_hovering()
    sim.run(2.0, vel_sp(1.0))
    sim.run(2.9)  # within GUID_TIMEOUT = 3 s the last velocity is still flown
    assert sim.truth.vel_ned_m_s[0] == pytest.approx(1.0, abs=0.05)
    sim.run(2.0)
    assert sim.stack.mode.name == "GUIDED"
    assert np.linalg.norm(sim.truth.vel_ned_m_s) < 0.05


def test_ardu_accepts_offset_and_body_frames() -> None:
    sim = ardu_hovering()
    start = sim.truth.pos_ned_m.copy()
    offset = SetpointMsg(Frame.LOCAL_OFFSET_NED, POS_ONLY, (2.0, 0.0, 0.0), (0, 0, 0), 0.0, 0.0)
    assert sim.stack.setpoint(offset, sim.t, sim.truth)
    sim.run(5.0)
    np.testing.assert_allclose(sim.truth.pos_ned_m - start, [2.0, 0.0, 0.0], atol=0.1)
    assert sim.stack.setpoint(vel_sp(1.0, frame=Frame.BODY_OFFSET_NED), sim.t, sim.truth)


def test_ardu_invalid_frame_stops_the_vehicle() -> None:
    sim = ardu_hovering()
    sim.run(2.0, vel_sp(2.0))
    assert not sim.stack.setpoint(vel_sp(2.0, frame=6), sim.t, sim.truth)  # GLOBAL_RELATIVE_ALT_INT
    sim.run(4.0)
    assert np.linalg.norm(sim.truth.vel_ned_m_s) < 0.1


def test_ardu_drops_setpoints_outside_guided() -> None:
    sim = ardu_hovering()
    sim.mode("LOITER")
    assert not sim.stack.setpoint(vel_sp(2.0), sim.t, sim.truth)


def test_ardu_faces_the_direction_of_travel_when_yaw_is_unspecified() -> None:
    sim = ardu_hovering()
    sim.run(4.0, vel_sp(0.0, 2.0, mask=VEL_ONLY))
    assert sim.truth.yaw_rad == pytest.approx(math.pi / 2, abs=0.05)


def test_ardu_refuses_arming_in_land_and_rtl() -> None:
    for mode in ("LAND", "RTL", "BRAKE"):
        sim = Sim(ArduCopterStack())
        sim.mode(mode)
        res = sim.stack.arm(False, sim.t, sim.truth)
        assert res.result is Result.FAILED and "not armable" in (res.text or "")


def test_ardu_land_disarms_at_touchdown() -> None:
    sim = ardu_hovering(3.0)
    sim.stack.land(sim.t, sim.truth)
    sim.run(3.0 / 0.5 + 1.0)
    assert sim.truth.on_ground
    sim.run(1.1)
    assert not sim.stack.armed


def test_rtl_climbs_to_rtl_alt_returns_home_and_lands() -> None:
    sim = ardu_hovering(3.0)
    sim.run(3.0, vel_sp(2.0, 1.0))
    assert sim.stack.return_to_launch(sim.t, sim.truth).result is Result.ACCEPTED
    sim.run(8.0)
    assert sim.truth.pos_ned_m[2] == pytest.approx(-15.0, abs=0.3)  # RTL_ALT 1500 cm
    sim.run(30.0)
    assert sim.truth.on_ground
    np.testing.assert_allclose(sim.truth.pos_ned_m[:2], 0.0, atol=0.35)


def test_make_stack_rejects_unknown_autopilots() -> None:
    assert isinstance(make_stack("px4"), Px4Stack)
    with pytest.raises(ValueError, match="inav"):
        make_stack("inav")


def test_ardu_wp_yaw_behavior_zero_keeps_the_heading() -> None:
    sim = ardu_hovering()
    sim.stack.params.set("WP_YAW_BEHAVIOR", 0)
    sim.run(4.0, vel_sp(0.0, 2.0, mask=VEL_ONLY))
    assert abs(sim.truth.yaw_rad) < 0.01


def test_ardu_a_velocity_target_during_the_takeoff_climb_ends_the_climb() -> None:
    sim = Sim(ArduCopterStack())
    sim.mode("GUIDED")
    sim.arm()
    sim.takeoff(10.0)
    sim.run(1.5)
    assert sim.truth.pos_ned_m[2] < -0.5
    sim.run(4.0, vel_sp(0.0))  # a companion streaming "hover" too early
    assert sim.truth.pos_ned_m[2] > -5.0  # stopped well short of 10 m
    assert abs(sim.truth.vel_ned_m_s[2]) < 0.05


@pytest.mark.parametrize("lead", [True, False])
def test_the_hold_of_a_slow_personality_settles_because_its_loops_lead_by_its_lag(
    lead: bool,
) -> None:
    from dataclasses import replace

    from sitl_mock.dynamics import PERSONALITY_DYNAMICS

    dyn = PERSONALITY_DYNAMICS["px4"]  # horizontal tau 1.1 s
    cfg = StackConfig(pos_lead_s=dyn.tau_s, pos_lead_z_s=dyn.tau_z_s or dyn.tau_s) if lead else None
    sim = Sim(Px4Stack(cfg))
    sim.params = replace(dyn, delay_s=0.0)  # the delay is the vehicle's (not modelled here)
    assert sim.arm() is Result.ACCEPTED and sim.takeoff() is Result.ACCEPTED
    sim.run(8.0)
    sim.run(0.1, vel_sp(0.0))
    sim.mode("OFFBOARD")
    sim.run(3.0, vel_sp(1.0))
    sim.mode("AUTO.LOITER")
    sim.run(5.0)
    held = sim.truth.pos_ned_m.copy()
    speed = float(np.linalg.norm(sim.truth.vel_ned_m_s))
    sim.run(2.0)
    drift = float(np.linalg.norm(sim.truth.pos_ned_m - held))
    if lead:
        assert speed < 0.05 and drift < 0.05
    else:
        assert speed > 0.05 or drift > 0.05  # without it the hold still rings
