"""A geodetic goal far from the EKF origin lands where the autopilot's own projection puts it.

The vehicle starts ~2 km from the mock's home (the EKF origin) and flies to a latitude/
longitude goal 11 m away. The goal's coordinates are made with the personality's projection, so
the vehicle must end at that NED point. Any other projection is off by ~0.11 % of 2 km, about
2.3 m. The PX4 sphere is 6 371 km, ArduPilot's scaling 6 378.1 km, and the exact ellipsoid
differs from both by as much. That is far outside the 0.2 m arrival tolerance.
"""

from __future__ import annotations

import asyncio
import time
from pathlib import Path

import numpy as np
import pytest
import yaml

from companion.app import Daemon
from companion.commands import State
from companion.geodesy import GeoOrigin, frame_of_autopilot, from_local_ned
from companion.harness.flight import demo_mission
from companion.harness.mock import mock_config
from sitl_mock.threaded import ThreadedMockVehicle

pytestmark = [pytest.mark.integration, pytest.mark.asyncio]

START_NED_M = (1500.0, 1500.0, -3.0)
GOAL_NED_M = (1509.0, 1506.0, -3.0)


# The frame handling differs per autopilot only in the origin message; ArduPilot is opt-in.
@pytest.mark.parametrize(
    "autopilot", ["px4", pytest.param("ardupilot", marks=pytest.mark.slow)]
)
async def test_a_geodetic_goal_2_km_from_the_origin_is_flown_to_in_the_autopilots_frame(
    autopilot: str, tmp_path: Path
) -> None:
    scenario = tmp_path / "far.yaml"
    scenario.write_text(
        yaml.safe_dump(
            {
                "version": 1,
                "name": "far-from-origin",
                "vehicle": {"start_ned_m": list(START_NED_M)},
                "goal": {"pos_ned_m": list(GOAL_NED_M)},
                "obstacles": [],
            }
        ),
        encoding="utf-8",
    )
    cfg = mock_config(scenario, autopilot)
    vehicle = ThreadedMockVehicle(cfg).start()
    try:
        home = GeoOrigin(cfg.home_lat_deg, cfg.home_lon_deg, cfg.home_alt_amsl_m)
        lat, lon, alt = from_local_ned(*GOAL_NED_M, home, frame_of_autopilot(autopilot))
        goal = {"lat_deg": lat, "lon_deg": lon, "alt_amsl_m": alt, "tolerance_m": 0.2}
        mission = demo_mission(scenario, vehicle.udp_port, {"goals": [goal]})
        daemon = Daemon(mission)
        task = asyncio.create_task(daemon.run(), name="daemon")
        try:
            deadline = time.monotonic() + 60.0
            while daemon.memory.state != State.HOLDING:
                assert not task.done(), "the daemon stopped before arriving"
                assert time.monotonic() < deadline, f"no arrival; state {daemon.memory.state}"
                await asyncio.sleep(0.05)
            final = vehicle.truth().pos_ned_m.copy()
        finally:
            daemon.stop()
            await asyncio.wait_for(task, timeout=10.0)
    finally:
        vehicle.stop()
    assert float(np.linalg.norm(final - np.array(GOAL_NED_M))) < 0.35
