"""The fleet summary's pairwise separation puts each mock's trajectory on one UTC time line."""

from __future__ import annotations

import math
from pathlib import Path
from typing import Any

import pytest

from companion.config.scenario import load_scenario
from companion.harness.fleet import fleet_scenarios
from companion.harness.separation import min_pairwise_separation

ROOT = Path(__file__).resolve().parents[2]


def report(utc0_s: float, path: Any, speed: float = 1.0, n: int = 201) -> dict[str, Any]:
    """A mock report sampled at 10 Hz of its own sim time, booted at UTC ``utc0_s``."""
    traj = []
    for k in range(n):
        t_s = 0.1 * k
        traj.append({"t_s": t_s, "pos_ned_m": list(path(utc0_s + t_s / speed))})
    return {
        "sim_clock": {"utc_at_sim0_ns": round(utc0_s * 1e9), "speed_factor": speed},
        "trajectory": traj,
    }


def test_two_vehicles_booted_at_different_times_meet_at_their_true_closest_point() -> None:
    # Both cross the origin along perpendicular lines at 1 m/s; B is 0.5 m late (UTC), so the
    # true minimum distance is 0.5/sqrt(2) m at UTC 1000 + 10.25 s. B's mock booted 3.3 s later.
    def a(u: float) -> tuple[float, float, float]:
        return (u - 1010.0, 0.0, -5.0)

    def b(u: float) -> tuple[float, float, float]:
        return (0.0, u - 1010.5, -5.0)

    (pair,) = min_pairwise_separation([report(1000.0, a), report(1003.3, b)])
    assert pair["pair"] == [0, 1]
    assert pair["min_separation_m"] == pytest.approx(0.5 / math.sqrt(2), abs=2e-3)
    assert pair["t_s"] == pytest.approx(10.25, abs=0.02)  # in vehicle A's sim time


def test_sim_speed_factors_are_undone_before_the_comparison() -> None:
    def a(u: float) -> tuple[float, float, float]:
        return (u - 1010.0, 0.0, -5.0)

    def b(u: float) -> tuple[float, float, float]:
        return (1010.0 - u, 1.0, -5.0)  # head-on, 1 m aside: closest 1 m at UTC 1010

    (pair,) = min_pairwise_separation([report(1000.0, a, speed=2.0, n=401), report(1001.0, b)])
    assert pair["min_separation_m"] == pytest.approx(1.0, abs=1e-3)
    assert pair["t_s"] == pytest.approx(20.0, abs=0.03)  # 10 UTC s at speed 2


def test_mocks_that_never_ran_together_have_no_separation() -> None:
    def still(_u: float) -> tuple[float, float, float]:
        return (0.0, 0.0, 0.0)

    (pair,) = min_pairwise_separation([report(1000.0, still, n=11), report(2000.0, still, n=11)])
    assert pair["min_separation_m"] is None


def test_fleet_scenarios_put_vehicles_on_a_circle_flying_to_the_antipodes(tmp_path: Path) -> None:
    paths = fleet_scenarios(ROOT / "configs" / "fleet_circle.yaml", 3, 4.0, tmp_path)
    assert len(paths) == 3
    for k, path in enumerate(paths):
        scen = load_scenario(path)
        start, goal = scen.vehicle.start_ned_m, scen.goal.pos_ned_m
        ang = 2 * math.pi * k / 3
        assert start == pytest.approx((4 * math.cos(ang), 4 * math.sin(ang), -5.0), abs=1e-6)
        assert goal == pytest.approx((-start[0], -start[1], -5.0), abs=1e-6)
        heading = math.atan2(goal[1] - start[1], goal[0] - start[0])
        off = math.radians(scen.goal.yaw_deg) - heading  # same angle, modulo 2 pi
        assert math.cos(off) == pytest.approx(1.0, abs=1e-9)
        assert [o.id for o in scen.obstacles] == ["pylon"]


def test_a_fleet_passes_only_reached_without_zone_entries_and_apart() -> None:
    from companion.harness.fleet import FleetResult

    good = {"all_reached": True, "collisions": 0, "min_separation_m": 0.5, "sum_of_radii_m": 0.4}
    assert FleetResult(good, [], []).passed
    for change in (
        {"all_reached": False},
        {"collisions": 1},
        {"min_separation_m": None},
        {"min_separation_m": 0.4},
    ):
        assert not FleetResult(good | change, [], []).passed, change
