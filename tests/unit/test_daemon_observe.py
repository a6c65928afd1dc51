"""The tick's observation: freshness on the link's and the pose's stamps, goal distance, zones."""

from __future__ import annotations

import math

import numpy as np
import pytest

from companion.commands import AutopilotTraits
from companion.daemon.observe import Freshness, LinkView, observe
from companion.estimate import Estimate
from companion.geometry import BoxFence
from companion.types import Goal, Obstacles, ObstacleSnapshot, vec3

NOW = 100.0
LINK = LinkView(True, AutopilotTraits(0.0, True), False, None, -math.inf)
FRESH = Freshness(heartbeat_timeout_s=1.5, pose_timeout_s=0.5)
EST = Estimate(
    heartbeat_rx_s=NOW - 0.1, pos_ned_m=vec3(3.0, 4.0, -2.0), vel_ned_m_s=vec3(0.0, 0.0, 0.0),
    yaw_rad=0.0, pose_rx_s=NOW - 0.05, attitude_rx_s=NOW - 0.02, custom_mode=4,
)  # fmt: skip
NO_OBSTACLES = ObstacleSnapshot(Obstacles.empty())


def seen(est: Estimate = EST, link: LinkView = LINK, **kw: object):  # type: ignore[no-untyped-def]
    args: dict[str, object] = {
        "goals_ready": True, "freshness": FRESH, "rebooted": False, "fence": None,
        "command_finite": True, "preflight": None, "overrun_streak": 0, "reengage": False,
    }  # fmt: skip
    snap = kw.pop("snap", NO_OBSTACLES)
    goal = kw.pop("goal", Goal(vec3(0.0, 0.0, -2.0), 0.0))
    return observe(NOW, est, link, snap, goal, **(args | kw))  # type: ignore[arg-type]


def test_a_fresh_vehicle_is_seen_with_its_traits_mode_and_goal_distance() -> None:
    obs = seen()
    assert obs.detected and obs.heartbeat_fresh and obs.pose_fresh
    assert obs.autopilot == AutopilotTraits(0.0, True) and obs.mode == 4
    assert obs.goal_distance_m == pytest.approx(5.0)
    assert obs.pose_age_s == pytest.approx(0.05)
    assert not obs.on_ground and obs.height_m == pytest.approx(2.0)


def test_before_detection_the_traits_are_the_defaults_and_no_mode_is_known() -> None:
    obs = seen(link=LinkView(True, None, False, None, -math.inf))
    assert not obs.detected and obs.autopilot == AutopilotTraits() and obs.mode is None


def test_a_lost_transport_is_a_lost_heartbeat_at_once_and_a_reboot_a_stale_pose() -> None:
    assert not seen(link=LinkView(False, LINK.autopilot, False, None, -math.inf)).heartbeat_fresh
    assert not seen(rebooted=True).pose_fresh
    assert not seen(est=EST._replace(pose_rx_s=NOW - 0.6)).pose_fresh


def test_without_a_pose_there_is_no_distance_no_zone_and_the_vehicle_counts_as_landed() -> None:
    obs = seen(est=Estimate(heartbeat_rx_s=NOW))
    assert not obs.pose_fresh and math.isnan(obs.goal_distance_m) and obs.on_ground
    assert obs.inside_zone is None and not obs.outside_geofence


def test_zones_and_the_geofence_are_judged_at_the_vehicles_position() -> None:
    zone = Obstacles(np.array([[3.0, 4.5, -2.0]]), np.zeros((1, 3)), np.array([1.0]), ("o1",))
    obs = seen(snap=ObstacleSnapshot(zone, fresh=False))
    assert obs.inside_zone == "o1" and not obs.obstacles_fresh
    assert seen(fence=BoxFence((-1.0, -1.0, -5.0), (1.0, 1.0, 0.0))).outside_geofence
    assert not seen(fence=BoxFence((-10.0, -10.0, -5.0), (10.0, 10.0, 0.0))).outside_geofence
