"""The pure estimate fold: vehicle pick, receive stamps, freshness, no NaN."""

from __future__ import annotations

import math

import numpy as np
import pytest

from companion.estimate import Estimate, fold, fold_checked
from companion.mavlink import events as ev
from companion.types import vec3


def hb(
    sysid: int = 1, compid: int = 1, autopilot: int = 12, mode: int = 0, armed: bool = False
) -> ev.Heartbeat:
    return ev.Heartbeat(sysid, compid, 2, autopilot, 128 if armed else 0, mode, 4)


def pose(sysid: int = 1, compid: int = 1, x: float = 1.0) -> ev.LocalPosition:
    return ev.LocalPosition(sysid, compid, 12.5, vec3(x, 2.0, -3.0), vec3(0.1, 0.0, 0.0))


def att(yaw: float = 0.5) -> ev.Attitude:
    return ev.Attitude(1, 1, 12.5, 0.0, 0.0, yaw, 0.0)


def test_first_autopilot_heartbeat_picks_the_vehicle_and_gcs_is_ignored() -> None:
    est = fold(Estimate(), hb(sysid=255, compid=190, autopilot=ev.MAV_AUTOPILOT_INVALID), 1.0)
    assert not est.detected
    est = fold(est, hb(sysid=3, autopilot=12, mode=0x60000, armed=True), 2.0)
    assert (est.system_id, est.component_id, est.autopilot) == (3, 1, 12)
    assert est.armed and est.custom_mode == 0x60000 and est.heartbeat_rx_s == 2.0


def test_pose_from_another_system_does_not_move_the_estimate() -> None:
    est = fold(Estimate(), hb(sysid=1), 0.0)
    est = fold(est, pose(sysid=2, x=99.0), 0.1)
    assert est.pos_ned_m is None
    est = fold(est, pose(sysid=1, x=1.0), 0.2)
    assert est.pos_ned_m is not None and est.pos_ned_m[0] == 1.0


def test_pose_before_detection_is_ignored() -> None:
    assert fold(Estimate(), pose(), 0.0).pos_ned_m is None


def test_pose_age_is_the_older_of_position_and_attitude() -> None:
    est = fold(Estimate(), hb(), 0.0)
    est = fold(fold(est, pose(), 1.0), att(), 1.5)
    assert est.has_pose
    assert math.isclose(est.pose_age_s(2.0), 1.0)
    assert est.heartbeat_age_s(2.0) == 2.0
    assert math.isinf(Estimate().pose_age_s(0.0))


def test_vehicle_state_needs_attitude_and_is_a_copy() -> None:
    est = fold(fold(Estimate(), hb(), 0.0), pose(), 0.1)
    assert est.vehicle_state() is None
    est = fold(est, att(0.7), 0.2)
    vs = est.vehicle_state()
    assert vs is not None and vs.yaw_rad == 0.7
    vs.pos_ned_m[0] = 42.0
    assert est.pos_ned_m is not None and est.pos_ned_m[0] == 1.0


def test_non_finite_values_never_enter_the_estimate() -> None:
    est = fold(fold(Estimate(), hb(), 0.0), pose(), 0.1)
    bad = ev.LocalPosition(1, 1, 0.0, vec3(math.nan, 0, 0), vec3(0, 0, 0))
    est2 = fold(est, bad, 0.2)
    assert est2 is est
    est3 = fold(est, ev.Attitude(1, 1, 0.0, 0, 0, math.nan, 0), 0.3)
    assert math.isnan(est3.yaw_rad) and est3.attitude_rx_s == -math.inf


def test_mode_changes_are_counted_and_landed_state_kept() -> None:
    est = fold(Estimate(), hb(mode=1), 0.0)
    est = fold(est, hb(mode=1), 1.0)
    est = fold(est, hb(mode=2), 2.0)
    assert est.mode_changes == 1
    est = fold(est, ev.ExtendedSysState(1, 1, ev.MAV_LANDED_STATE_IN_AIR), 2.1)
    assert not est.on_ground()


def test_on_ground_falls_back_to_height_without_landed_state() -> None:
    est = fold(fold(Estimate(), hb(), 0.0), pose(), 0.1)  # z = -3: 3 m up
    assert est.height_m() == 3.0 and not est.on_ground()


def test_global_origin_wins_over_home() -> None:
    est = fold(Estimate(), hb(), 0.0)
    est = fold(est, ev.GlobalOrigin(1, 1, 47.0, 8.0, 400.0, is_home=False), 0.1)
    est = fold(est, ev.GlobalOrigin(1, 1, 10.0, 10.0, 0.0, is_home=True), 0.2)
    assert est.has_origin and est.origin_lat_deg == 47.0
    np.testing.assert_equal(est.origin_alt_amsl_m, 400.0)


# -- pose integrity: the vehicle's clock must move forward ------------------------------------


def pose_at(
    t_s: float, x: float = 1.0, vel: tuple[float, float, float] = (0.1, 0.0, 0.0)
) -> ev.LocalPosition:
    return ev.LocalPosition(1, 1, t_s, vec3(x, 2.0, -3.0), vec3(*vel))


def att_at(t_s: float, yaw: float = 0.5) -> ev.Attitude:
    return ev.Attitude(1, 1, t_s, 0.0, 0.0, yaw, 0.0)


def flying() -> Estimate:
    est = fold(Estimate(), hb(), 0.0)
    est = fold(est, pose_at(100.0), 1.0)
    return fold(est, att_at(100.0), 1.0)


def test_a_duplicated_pose_is_dropped_and_does_not_refresh_the_age() -> None:
    est = flying()
    again, drop = fold_checked(est, pose_at(100.0, x=5.0), 1.5)
    assert drop == "duplicate" and again is est
    assert est.pose_age_s(1.6) == pytest.approx(0.6)


def test_a_late_or_replayed_pose_within_a_second_is_dropped_as_reordered() -> None:
    est = fold(flying(), pose_at(100.5), 1.5)
    for t_s in (100.49, 100.0, 99.6):
        after, drop = fold_checked(est, pose_at(t_s, x=-7.0), 2.0)
        assert drop == "reordered" and after is est
    after, drop = fold_checked(est, att_at(99.9), 2.0)  # per message type: attitude too
    assert drop == "reordered" and after is est


def test_an_eight_second_old_replay_is_a_reboot_that_forgets_the_pose() -> None:
    est = fold(flying(), ev.GlobalOrigin(1, 1, 47.0, 8.0, 400.0, False), 1.0)
    assert est.has_origin
    after, drop = fold_checked(est, pose_at(92.0, x=-50.0), 2.0)
    assert drop == "reboot"
    # The replayed sample itself never enters; the pose is unknown (stale) until a new one.
    assert after.pos_ned_m is None and not after.has_pose and after.vehicle_state() is None
    assert math.isinf(after.pose_age_s(2.0)) and not after.has_origin
    assert after.reboots == 1 and after.detected and after.system_id == 1
    assert after.heartbeat_rx_s == est.heartbeat_rx_s  # the link itself is alive
    # The new clock is followed from its next sample on, both message types.
    after = fold(fold(after, pose_at(92.02, x=3.0), 2.02), att_at(92.02), 2.02)
    assert after.has_pose and after.pos_ned_m is not None and after.pos_ned_m[0] == 3.0


def test_a_real_reboot_restarts_the_pose_from_the_new_boot_clock() -> None:
    est = flying()
    after, drop = fold_checked(est, att_at(0.8), 3.0)
    assert drop == "reboot" and not after.has_pose
    after = fold(after, att_at(0.82), 3.02)
    after = fold(after, pose_at(0.82, x=0.0), 3.02)
    assert after.has_pose and after.pose_time_boot_s == 0.82 and after.reboots == 1


@pytest.mark.parametrize(
    ("pos_x", "vel"),
    [
        (1e38, (0.0, 0.0, 0.0)),
        (100_001.0, (0.0, 0.0, 0.0)),
        (math.inf, (0.0, 0.0, 0.0)),
        (1.0, (80.0, 80.0, 0.0)),  # 113 m/s
        (1.0, (0.0, 0.0, math.nan)),
    ],
)
def test_physically_impossible_poses_never_enter_the_estimate(
    pos_x: float, vel: tuple[float, float, float]
) -> None:
    est = flying()
    after, drop = fold_checked(est, pose_at(101.0, x=pos_x, vel=vel), 2.0)
    assert drop == "out_of_bounds" and after is est


def test_attitude_with_impossible_values_is_dropped() -> None:
    est = flying()
    for bad in (
        ev.Attitude(1, 1, 101.0, 0.0, 0.0, 1e9, 0.0),
        ev.Attitude(1, 1, 101.0, 0.0, 0.0, 0.1, 500.0),
        ev.Attitude(1, 1, 101.0, math.inf, 0.0, 0.1, 0.0),
    ):
        assert fold_checked(est, bad, 2.0) == (est, "out_of_bounds")


def test_a_pinned_system_id_ignores_every_other_autopilot() -> None:
    est, drop = fold_checked(Estimate(), hb(sysid=1), 0.0, pinned_system_id=7)
    assert drop == "foreign" and not est.detected
    est, drop = fold_checked(est, hb(sysid=7, mode=3), 0.1, pinned_system_id=7)
    assert drop is None and est.system_id == 7 and est.custom_mode == 3


def test_after_detection_another_autopilot_cannot_change_the_believed_mode() -> None:
    est = fold(Estimate(), hb(sysid=1, mode=0x60000), 0.0)
    for intruder in (hb(sysid=2, mode=0x30000), hb(sysid=1, compid=2, mode=0x30000)):
        after, drop = fold_checked(est, intruder, 0.5)
        assert drop == "foreign" and after is est
    assert fold_checked(est, pose(sysid=2), 0.5)[1] == "foreign"
