"""The mock's transmitter: stick modes follow it as the real ones do, the others ignore it.

Modelled from ArduCopter's get_pilot_desired_climb_rate / AP_Arming and PX4's
FlightTaskManualAltitude / Commander::arm / Failsafe (see sitl_mock/rc.py). The default
transmitter lies idle with the throttle at its bottom: the state that put a real ArduCopter
SITL's LOITER into the ground.
"""

from __future__ import annotations

import math

import numpy as np
import pytest

from sitl_mock import rc
from sitl_mock.flightstack import ArduCopterStack, Px4Stack, Result, SetpointMsg, StackConfig
from sitl_mock.testing import StackSim

VEL_YAW_RATE = 0x05C7
POS_VEL_YAW_RATE = 0x05C0


def vel_sp(vx: float, vy: float = 0.0, vz: float = 0.0) -> SetpointMsg:
    return SetpointMsg(1, VEL_YAW_RATE, (0.0, 0.0, 0.0), (vx, vy, vz), 0.0, 0.0)


def ardu_airborne(alt_m: float = 3.0, config: StackConfig | None = None) -> StackSim:
    sim = StackSim(ArduCopterStack(config))
    assert sim.mode("GUIDED") is Result.ACCEPTED
    assert sim.arm() is Result.ACCEPTED
    assert sim.takeoff(alt_m) is Result.ACCEPTED
    sim.run(4.0)
    assert sim.height_m == pytest.approx(alt_m, abs=0.3)
    return sim


def px4_airborne(config: StackConfig | None = None) -> StackSim:
    sim = StackSim(Px4Stack(config))
    if config is not None and not config.rc_present:
        sim.stack.mode = sim.stack.mode_named("AUTO.LOITER")  # type: ignore[assignment]
    assert sim.arm() is Result.ACCEPTED
    assert sim.takeoff() is Result.ACCEPTED
    sim.run(5.0)
    assert sim.stack.mode.name == "AUTO.LOITER"
    return sim


def in_offboard(sim: StackSim, sp: SetpointMsg, seconds: float) -> None:
    sim.run(0.1, sp)
    assert sim.mode("OFFBOARD") is Result.ACCEPTED
    sim.run(seconds, sp)


def time_to_ground(sim: StackSim, limit_s: float = 10.0) -> tuple[float, float]:
    """Fly until touchdown: (seconds it took, fastest descent on the way in m/s)."""
    start, fastest = sim.t, 0.0
    while not sim.truth.on_ground:
        fastest = max(fastest, float(sim.truth.vel_ned_m_s[2]))
        sim.run(0.01)
        assert sim.t - start < limit_s, f"still at {sim.height_m:.2f} m"
    return sim.t - start, fastest


# -- the stick maps ---------------------------------------------------------------------------


def test_ardu_climb_rate_is_zero_in_the_throttle_deadband_and_full_at_the_ends() -> None:
    def rate(pwm: int | None) -> float:
        return rc.ardu_climb_rate_m_s(pwm, 100, 250, 0)

    assert rc.ardu_throttle_mid() == 484
    assert rate(1000) == pytest.approx(-2.5)  # PILOT_SPEED_DN 0 -> PILOT_SPEED_UP
    assert rate(2000) == pytest.approx(2.5)
    assert rate(1500) == 0.0 and rate(1410) == 0.0 and rate(1590) == 0.0
    assert rate(1390) < 0.0 < rate(1610)
    assert rate(None) == 0.0  # no RC input: the firmware returns 0
    assert rc.ardu_climb_rate_m_s(1000, 100, 250, 150) == pytest.approx(-1.5)


def test_px4_climb_rate_uses_the_deadzone_expo_and_the_down_limit() -> None:
    def rate(pwm: int | None) -> float:
        return rc.px4_climb_rate_m_s(pwm, 0.1, 3.0, 1.5)

    assert rate(1000) == pytest.approx(-1.5)
    assert rate(2000) == pytest.approx(3.0)
    assert rate(1500) == 0.0 and rate(1549) == 0.0
    assert rate(None) == 0.0
    # Half stick down: expo 0.6 of the rescaled 0.444 -> 0.23 of the full rate.
    assert rate(1250) == pytest.approx(-1.5 * (0.4 * 0.4444 + 0.6 * 0.4444**3), rel=1e-3)


# -- ArduCopter ---------------------------------------------------------------------------------


@pytest.mark.parametrize("mode", ["LOITER", "ALT_HOLD", "POSHOLD"])
def test_ardu_stick_modes_descend_at_the_pilot_rate_with_an_idle_transmitter(mode: str) -> None:
    sim = ardu_airborne(3.0)
    assert sim.mode(mode) is Result.ACCEPTED
    took_s, fastest = time_to_ground(sim)
    assert took_s < 2.0  # from 3 m: on the ground within 2 s of the switch
    assert fastest == pytest.approx(2.5, abs=0.1)  # PILOT_SPEED_DN 0 -> PILOT_SPEED_UP


@pytest.mark.parametrize("mode", ["LOITER", "ALT_HOLD", "POSHOLD"])
def test_ardu_stick_modes_hold_height_with_the_sticks_centred(mode: str) -> None:
    sim = ardu_airborne(3.0)
    sim.stack.rc.set_physical(rc.centred_channels())
    sim.mode(mode)
    sim.run(5.0)
    assert sim.height_m == pytest.approx(3.0, abs=0.1)


def test_ardu_loiter_holds_position_and_alt_hold_coasts() -> None:
    for mode, moved in (("LOITER", False), ("ALT_HOLD", True)):
        sim = ardu_airborne(3.0)
        sim.stack.rc.set_physical(rc.centred_channels())
        sim.run(3.0, vel_sp(2.0))
        sim.mode(mode)
        at_switch = sim.truth.pos_ned_m.copy()
        sim.run(8.0)
        travelled = float(np.linalg.norm(sim.truth.pos_ned_m[:2] - at_switch[:2]))
        assert (travelled > 4.0) is moved, (mode, travelled)  # ALT_HOLD: level, drag only


def test_ardu_brake_ignores_the_idle_throttle_stops_and_holds_height() -> None:
    sim = ardu_airborne(3.0)
    sim.run(3.0, vel_sp(2.0))
    assert sim.mode("BRAKE") is Result.ACCEPTED
    sim.run(7.0)
    assert sim.speed_m_s < 0.05
    assert sim.height_m == pytest.approx(3.0, abs=0.1)
    assert sim.stack.mode.name == "BRAKE"


def test_ardu_brake_stops_as_slowly_as_its_shaping_about_1_5_s_of_the_speed() -> None:
    # PSC_JERK_XY 5 / BRAKE_MODE_DECEL_RATE 7.5: the target decays with 1.5 s. ArduCopter 4.7
    # SITL, from 1.9 m/s: about 1.1 m/s after 1 s, halving each second, 2.7-3 m to rest.
    sim = ardu_airborne(3.0)
    sim.run(3.0, vel_sp(2.0))
    v0, at = sim.speed_m_s, sim.truth.pos_ned_m.copy()
    assert sim.mode("BRAKE") is Result.ACCEPTED
    sim.run(1.0)
    assert 0.45 * v0 < sim.speed_m_s < 0.75 * v0
    sim.run(9.0)
    travelled = float(np.linalg.norm(sim.truth.pos_ned_m[:2] - at[:2]))
    assert 1.3 * v0 < travelled < 1.7 * v0, travelled


def test_ardu_stabilize_with_the_throttle_down_falls() -> None:
    sim = ardu_airborne(5.0)
    sim.mode("STABILIZE")
    took_s, fastest = time_to_ground(sim, 2.0)
    assert took_s < 1.5 and fastest > 4.0  # little thrust: faster than any climb-rate mode


def test_ardu_arming_needs_the_throttle_at_its_bottom_in_every_mode() -> None:
    for mode in ("GUIDED", "LOITER", "STABILIZE"):
        sim = StackSim(ArduCopterStack())
        sim.mode(mode)
        sim.stack.rc.set_physical(rc.centred_channels())
        res = sim.stack.arm(False, sim.t, sim.truth)
        assert res.result is Result.FAILED and res.text == "Arm: Throttle (RC3) is not neutral"
        sim.stack.rc.set_physical(rc.idle_channels())
        assert sim.arm() is Result.ACCEPTED
    yawing = list(rc.idle_channels())
    yawing[rc.YAW] = 1800
    sim = StackSim(ArduCopterStack())
    sim.stack.rc.set_physical(tuple(yawing))
    assert "Yaw (RC4) is not neutral" in (sim.stack.arm(False, sim.t, sim.truth).text or "")


def test_ardu_rc_override_is_taken_only_from_the_gcs_system_id_and_expires() -> None:
    sim = ardu_airborne(3.0)
    sim.mode("LOITER")
    centred = (1500,) * 8
    assert not sim.stack.rc_override(centred, sim.t, 245)  # a companion is not the GCS
    assert sim.stack.rc_override(centred, sim.t, 255)  # SYSID_MYGCS
    sim.run(2.5)  # RC_OVERRIDE_TIME 3 s: the override still holds the height
    assert sim.height_m == pytest.approx(3.0, abs=0.1)
    sim.run(1.0)  # expired: back to the idle transmitter
    assert sim.truth.vel_ned_m_s[2] > 1.0
    released = sim.stack.rc_channels(sim.t)
    assert released is not None and released[rc.THROTTLE] == 1000


def test_ardu_rc_override_zero_releases_a_channel_and_uint16_max_ignores_it() -> None:
    tx = rc.Transmitter()
    tx.override((1500, 1500, 1500, 1500, 1500, 1500, 1500, 1500), 0.0)
    tx.override((65535, 65535, 0, 65535, 65535, 65535, 65535, 65535), 0.1)
    channels = tx.channels(0.2, 3.0)
    assert channels is not None
    assert channels[rc.THROTTLE] == 1000  # released to the transmitter
    assert channels[rc.ROLL] == 1500  # kept


def test_ardu_position_velocity_target_advances_until_guid_timeout_then_returns() -> None:
    sim = ardu_airborne(3.0)
    sim.stack.params.set("GUID_TIMEOUT", 1.0)
    sim.run(3.0, vel_sp(1.0))
    sent_at = sim.truth.pos_ned_m.copy()
    sp = SetpointMsg(1, POS_VEL_YAW_RATE, tuple(sent_at.tolist()), (1.0, 0.0, 0.0), 0.0, 0.0)
    sim.stack.setpoint(sp, sim.t, sim.truth)  # type: ignore[arg-type]
    sim.run(0.9)
    assert sim.truth.vel_ned_m_s[0] == pytest.approx(1.0, abs=0.1)  # flies on: target advances
    sim.run(6.0)
    # Stopped where the target had advanced to at the timeout: sent position + 1 m/s * 1 s.
    assert sim.truth.pos_ned_m[0] - sent_at[0] == pytest.approx(1.0, abs=0.05)
    assert sim.speed_m_s < 0.05


# -- PX4 ------------------------------------------------------------------------------------------


@pytest.mark.parametrize("mode", ["POSCTL", "ALTCTL"])
def test_px4_stick_modes_descend_at_mpc_z_vel_max_dn_with_an_idle_transmitter(mode: str) -> None:
    sim = px4_airborne()
    assert sim.mode(mode) is Result.ACCEPTED
    took_s, fastest = time_to_ground(sim)
    assert took_s < 2.5  # from 2.5 m
    assert fastest == pytest.approx(1.5, abs=0.1)  # MPC_Z_VEL_MAX_DN


def test_px4_hold_ignores_the_idle_transmitter() -> None:
    sim = px4_airborne()
    in_offboard(sim, vel_sp(2.0), 3.0)
    assert sim.mode("AUTO.LOITER") is Result.ACCEPTED
    sim.run(4.0)
    assert sim.speed_m_s < 0.05
    assert sim.height_m == pytest.approx(2.5, abs=0.1)


def test_px4_arming_in_a_climb_rate_mode_needs_the_throttle_not_above_centre() -> None:
    sim = StackSim(Px4Stack())
    sim.stack.rc.set_physical(tuple(1700 if i == rc.THROTTLE else 1500 for i in range(16)))
    res = sim.stack.arm(False, sim.t, sim.truth)
    assert res.result is Result.TEMPORARILY_REJECTED and "throttle above center" in (res.text or "")
    sim.run(0.1, vel_sp(0.0))
    sim.mode("OFFBOARD")
    assert sim.arm() is Result.ACCEPTED  # no stick check outside the manual modes


def test_px4_offboard_loss_to_position_mode_follows_the_idle_throttle_down() -> None:
    sim = px4_airborne()  # COM_OBL_RC_ACT 0 (Position), an RC present
    in_offboard(sim, vel_sp(0.0), 1.0)
    sim.run(1.2)
    assert sim.stack.mode.name == "POSCTL"
    assert time_to_ground(sim)[0] < 3.0


def test_px4_without_rc_refuses_stick_modes_and_offboard_loss_runs_nav_rcl_act() -> None:
    sim = px4_airborne(StackConfig(rc_present=False))
    assert sim.mode("POSCTL") is Result.TEMPORARILY_REJECTED
    in_offboard(sim, vel_sp(0.0), 1.0)
    sim.run(1.2)
    assert sim.stack.mode.name == "AUTO.RTL"  # NAV_RCL_ACT 2: Return
    sim = px4_airborne(StackConfig(rc_present=False))
    sim.stack.params.set("NAV_RCL_ACT", 3)
    in_offboard(sim, vel_sp(0.0), 1.0)
    sim.run(1.2)
    assert sim.stack.mode.name == "AUTO.LAND"


def test_px4_stick_mode_losing_its_only_rc_runs_nav_rcl_act() -> None:
    sim = px4_airborne(StackConfig(rc_present=False))
    assert sim.stack.rc_override(rc.centred_channels(), sim.t, 200)
    assert sim.mode("POSCTL") is Result.ACCEPTED
    sim.run(0.4)
    assert sim.stack.mode.name == "POSCTL"
    sim.run(0.7)  # override gone for COM_RC_LOSS_T (0.5 s) after it expired
    assert sim.stack.mode.name == "AUTO.RTL"


def test_px4_position_velocity_setpoint_is_held_as_sent_until_com_of_loss_t() -> None:
    sim = px4_airborne()
    sim.stack.params.set("COM_OF_LOSS_T", 10.0)
    in_offboard(sim, vel_sp(1.0), 3.0)
    here = sim.truth.pos_ned_m.copy()
    sp = SetpointMsg(1, POS_VEL_YAW_RATE, tuple(here.tolist()), (1.0, 0.0, 0.0), 0.0, 0.0)
    sim.stack.setpoint(sp, sim.t, sim.truth)  # type: ignore[arg-type]
    sim.run(8.0)
    # PositionControl: feed-forward 1 m/s + MPC_XY_P (0.95) * error = 0 at 1/0.95 m past it.
    assert sim.truth.pos_ned_m[0] - here[0] == pytest.approx(1.0 / 0.95, abs=0.05)
    assert sim.stack.mode.name == "OFFBOARD"
    assert math.isclose(sim.speed_m_s, 0.0, abs_tol=0.05)
