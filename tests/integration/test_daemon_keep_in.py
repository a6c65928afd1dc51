"""End to end: the daemon's default law keeps the vehicle above its minimum height.

A sphere sits just above the path, 2.2 m up; its barrier pushes the vehicle down, and the
scenario's floor is 1.5 m. The daemon flies it against sitl_mock over loopback; the assertions
read the mock's ground truth (where the vehicle really was). Without the floor the same scenario,
simulated offline, goes below 1.5 m: the flight has something to prove.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
import yaml

from companion.config.scenario import load_scenario
from companion.harness.flight import run_demo
from companion.sim import simulate
from companion.types import VehicleState, vec3

pytestmark = pytest.mark.integration

FLOOR_M = 1.5
SCENARIO = {
    "version": 1,
    "name": "keep-in-floor",
    "vehicle": {"start_ned_m": [-8.0, 0.0, -2.2], "min_height_m": FLOOR_M},
    "goal": {"pos_ned_m": [0.0, 0.0, -2.2], "tolerance_m": 0.3},
    "obstacles": [
        {"id": "above", "radius_m": 1.0, "motion": {"type": "static", "pos_ned_m": [-4, 0.1, -2.4]}}
    ],
    "sim": {"duration_s": 30.0},
}


def _write(tmp_path: Path, data: dict[str, object]) -> Path:
    path = tmp_path / "scenario.yaml"
    path.write_text(yaml.safe_dump(data), encoding="utf-8")
    return path


def test_without_the_floor_the_obstacle_pushes_the_vehicle_below_it(tmp_path: Path) -> None:
    free = {**SCENARIO, "vehicle": {"start_ned_m": [-8.0, 0.0, -2.2]}}  # no min_height_m
    scenario = load_scenario(_write(tmp_path, free))
    limits = scenario.vehicle.limits.build()
    start = VehicleState(vec3(*scenario.vehicle.start_ned_m), np.zeros(3), 0.0)
    result = simulate(
        scenario.controller.build(limits),
        start,
        scenario.goal.build(),
        scenario.scripted_obstacles(),
        scenario.sim.build(limits, 0.3),
    )
    assert result.series is not None
    assert float((-result.series.pos_ned_m[:, 2]).min()) < FLOOR_M - 0.2


def test_the_daemon_flies_above_the_minimum_height_past_an_obstacle_pushing_down(
    tmp_path: Path,
) -> None:
    result = run_demo(_write(tmp_path, SCENARIO), "px4", timeout_s=60.0, scripted_obstacles=True)
    s, report = result.summary, result.report
    assert s["reached"], s
    assert s["collisions"] == 0, report["collisions"]
    heights = [-p["pos_ned_m"][2] for p in report["trajectory"]]
    first_up = next(i for i, h in enumerate(heights) if h > 2.0)  # after the take-off climb
    lowest = min(heights[first_up:])
    # Above the floor, and nearly the law's whole 0.3 m margin kept.
    assert lowest > FLOOR_M + 0.2, f"lowest height {lowest:.3f} m"
