"""Fleets of three on loopback: each daemon avoids the others through their state tracks.

``run_fleet`` starts three mock processes (sysids 1-3, one home) on a circle of 4 m and three
daemons flying to the antipodal points, so all paths cross the centre at the same altitude at
about the same time. One world process publishes the scenario's obstacles for every vehicle on
a clock every mock's ground truth shares; each daemon publishes its own state (radius 0.3 m)
and ingests the others' on ``blf/@v1/vehicles/<id>/state``. Judged by the MOCKS' ground truth:
every vehicle reaches its goal without entering an obstacle's zone, and the minimum distance of
every pair (trajectories aligned on UTC) stays above the sum of the two radii. Without the
vehicle tracks the static flight comes within 0.28 m (measured once while writing this test,
not asserted: the fleet would collide).

Two flights (the suite's time budget; `companion demo --fleet 5` is the documented demo): a
peer mesh around a static pylon, and a router with mutual TLS and access control through two
moving obstacles (configs/fleet_moving.yaml).
"""

from __future__ import annotations

from pathlib import Path

import pytest

from companion.harness.fleet import FleetResult, run_fleet

pytestmark = [pytest.mark.integration, pytest.mark.timeout(180)]

MOVING = Path(__file__).resolve().parents[2] / "configs" / "fleet_moving.yaml"


def assert_fleet_avoided_everything(result: FleetResult, obstacles: int) -> None:
    s = result.summary
    assert s["all_reached"], s["vehicles"]
    assert s["collisions"] == 0
    assert len(s["pairs"]) == 3
    for pair in s["pairs"]:
        assert pair["min_separation_m"] > s["sum_of_radii_m"], pair
    assert s["min_clearance_m"] > 0.0
    assert s["world_tracks"]["sent"] > 0 and s["world_tracks"]["put_errors"] == 0
    for v, report, daemon in zip(s["vehicles"], result.reports, result.daemons, strict=True):
        assert v["daemon_state"] == "holding", v
        assert v["min_clearance_m"] > 0.0  # radii inflated by the vehicle's
        assert report["system_id"] == v["system_id"]
        # One world: every mock judged the obstacles on the world publisher's clock.
        assert v["scenario_clock"] == "world"
        assert report["world_epoch_utc_ns"] == s["world_epoch_utc_ns"]
        assert len(report["min_clearance"]) == obstacles
        tracks = daemon.tracks
        assert tracks is not None and tracks["rejected"] == 0, tracks
        # The obstacles and the two other vehicles, never itself (its own key is not even
        # subscribed: the fleet's daemons list the others in allowed_vehicles).
        assert v["tracks_live"] == obstacles + 2


# Opt-in: the mutual-TLS fleet below flies the same judge through a router and moving obstacles.
@pytest.mark.slow
def test_three_vehicles_crossing_a_circle_through_a_peer_mesh_keep_apart() -> None:
    result = run_fleet(3, "px4", timeout_s=60.0)
    assert result.summary["zenoh"] == "peer-mesh"
    assert_fleet_avoided_everything(result, obstacles=1)


def test_three_vehicles_through_moving_obstacles_over_mutual_tls_keep_apart() -> None:
    result = run_fleet(3, "px4", scenario_path=MOVING, tls=True, timeout_s=90.0)
    assert result.summary["zenoh"] == "router-mtls"
    assert_fleet_avoided_everything(result, obstacles=2)
    # The world clock ran (the obstacles moved) for all of each mock's flight: at 0.3-0.35 m/s,
    # metres of motion while the fleet took off, crossed and held.
    for report in result.reports:
        assert report["duration_s"] - report["scenario_t0_s"] > 10.0
