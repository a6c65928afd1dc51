"""Failsafes and pilot authority in flight: the real daemon against sitl_mock over loopback.

Every assertion about the vehicle reads the mock (its mode, its true state, its report), never
the daemon's own belief. Where a failsafe needs the vehicle to go where the default law never
takes it (into a zone, under the floor), a deliberately blind law flies it there.
"""

from __future__ import annotations

import asyncio
import math
import time
from pathlib import Path
from typing import Any

import numpy as np
import pytest
import yaml
from flying import commands_received, flight, setpoints_received, until

from companion.commands import State
from companion.daemon.machine import Step
from companion.types import ControlOutput, Diagnostics, VelocityCommand
from sitl_mock import rc
from sitl_mock.flightstack import StackConfig
from sitl_mock.threaded import ThreadedMockVehicle

pytestmark = [pytest.mark.integration, pytest.mark.asyncio]

EXTERNAL = {"px4": "OFFBOARD", "ardupilot": "GUIDED"}
HOLD = {"px4": "AUTO.LOITER", "ardupilot": "BRAKE"}
RTL = {"px4": "AUTO.RTL", "ardupilot": "RTL"}
PILOT = {"px4": "ALTCTL", "ardupilot": "ALT_HOLD"}


class Blind:
    """Straight at the goal at up to 1 m/s, ignoring every obstacle and limit (a faulty law)."""

    name = "blind"

    def __init__(self, _inner: Any) -> None:
        pass

    def initial_memory(self, state: Any, goal: Any) -> None:
        return None

    def step(self, memory: Any, state: Any, obstacles: Any, goal: Any, dt_s: float) -> Any:
        to_goal = goal.pos_ned_m - state.pos_ned_m
        dist = float(np.linalg.norm(to_goal))
        vel = to_goal / dist * min(1.0, dist) if dist > 1e-6 else np.zeros(3)
        diag = Diagnostics(v1=math.nan, h=np.zeros(0), phase="blind")
        return ControlOutput(VelocityCommand(vel, 0.0), diag), None


class Runaway(Blind):
    """One fixed velocity (NED, m/s), whatever the goal, obstacles and keep-in limits say.

    The default law flies inside the fence and above the floor (and goals outside them are
    refused at load), so a failsafe that guards them needs a law that is broken like this.
    """

    name = "runaway"

    def __init__(self, _inner: Any, vel_ned_m_s: tuple[float, float, float]) -> None:
        self.vel = np.asarray(vel_ned_m_s, dtype=float)

    def step(self, memory: Any, state: Any, obstacles: Any, goal: Any, dt_s: float) -> Any:
        diag = Diagnostics(v1=math.nan, h=np.zeros(0), phase="runaway")
        return ControlOutput(VelocityCommand(self.vel.copy(), 0.0), diag), None


def scenario(tmp: Path, start: list[float], goal: list[float], obstacles: list[Any]) -> Path:
    path = tmp / "scenario.yaml"
    data = {
        "version": 1,
        "name": "failsafe",
        "vehicle": {"start_ned_m": start},
        "goal": {"pos_ned_m": goal, "tolerance_m": 0.2},
        "obstacles": obstacles,
    }
    path.write_text(yaml.safe_dump(data), encoding="utf-8")
    return path


async def moving(vehicle: ThreadedMockVehicle, daemon: Any, speed_m_s: float = 0.5) -> None:
    await until(
        lambda: (
            daemon.memory.state == State.NAVIGATING
            and float(np.linalg.norm(vehicle.truth().vel_ned_m_s)) > speed_m_s
        ),
        30.0,
        "flying",
    )


async def stays(pred: Any, seconds: float, what: str) -> None:
    """``pred()`` holds throughout an observation window of ``seconds``."""
    end = time.monotonic() + seconds
    while time.monotonic() < end:
        assert pred(), what
        await asyncio.sleep(0.05)


async def pilot_takes_over(vehicle: ThreadedMockVehicle, daemon: Any, mode: str) -> None:
    """The pilot centres the sticks and picks ``mode``; the daemon yields and stays quiet."""
    vehicle.set_sticks(rc.centred_channels())
    vehicle.pilot_override(mode)
    await until(lambda: daemon.memory.state == State.YIELDED, 2.5, "yielded")
    commands, setpoints = commands_received(vehicle), setpoints_received(vehicle)
    await stays(lambda: vehicle.mode_name() == mode, 3.0, f"the pilot's {mode}")
    assert commands_received(vehicle) == commands  # no mode, arm or takeoff command...
    assert setpoints_received(vehicle) == setpoints  # ...and no setpoint


# -- the failsafes ------------------------------------------------------------------------------


@pytest.mark.parametrize("autopilot", ["ardupilot"])
async def test_heartbeat_loss_alone_triggers_the_hold_which_crosses_the_live_link(
    autopilot: str,
) -> None:
    mission = {"failsafe": {"heartbeat_timeout_s": 1.5}}
    async with flight(autopilot, mission=mission) as (vehicle, daemon):
        await moving(vehicle, daemon)
        vehicle.suppress_heartbeats(4.0)
        took = await until(lambda: daemon.memory.state == State.FAILSAFE, 2.5, "failsafe")
        # The last heartbeat came up to a second (1 Hz) before they stopped.
        assert 0.5 - 0.05 <= took <= 1.5 + 0.2 and "heartbeat lost" in daemon.memory.reason
        # Pose and commands still flow: the hold reaches the vehicle with its heartbeat silent.
        await until(lambda: vehicle.mode_name() == HOLD[autopilot], 3.0, "hold mode")
        await until(lambda: np.linalg.norm(vehicle.truth().vel_ned_m_s) < 0.05, 8.0, "stopped")
        assert vehicle.counters().get("heartbeats_suppressed", 0) >= 1
        count = setpoints_received(vehicle)
        await stays(lambda: daemon.memory.state == State.FAILSAFE, 3.0, "stays in failsafe")
        assert setpoints_received(vehicle) == count
        assert vehicle.mode_name() == HOLD[autopilot]


async def test_leaving_the_geofence_returns_the_vehicle_home(tmp_path: Path) -> None:
    scen = scenario(tmp_path, [0.0, 0.0, -2.0], [2.0, 0.0, -2.0], [])
    fence = {"type": "box", "min_ned_m": [-5.0, -5.0, -5.0], "max_ned_m": [3.0, 5.0, 0.5]}
    law = lambda inner: Runaway(inner, (1.0, 0.0, 0.0))  # noqa: E731
    async with flight("px4", scen, mission={"geofence": fence}, law=law) as (vehicle, daemon):
        await until(lambda: daemon.memory.state == State.FAILSAFE, 40.0, "failsafe")
        assert daemon.memory.reason == "geofence left"
        at_breach = vehicle.truth().pos_ned_m.copy()
        assert at_breach[0] > 3.0  # it did leave (ground truth), by little
        assert at_breach[0] < 3.0 + 0.4
        await until(lambda: vehicle.mode_name() == RTL["px4"], 3.0, "RTL")
        report = vehicle.report()
    assert report["modes"][-1]["mode"] == "AUTO.RTL"


@pytest.mark.parametrize("autopilot", ["px4"])
async def test_entering_a_safety_zone_holds_the_vehicle_at_once(
    autopilot: str, tmp_path: Path
) -> None:
    post = {"id": "post", "radius_m": 0.5, "motion": {"type": "static", "pos_ned_m": [3, 0, -2]}}
    scen = scenario(tmp_path, [0.0, 0.0, -2.0], [6.0, 0.0, -2.0], [post])
    async with flight(autopilot, scen, law=Blind) as (vehicle, daemon):
        await until(lambda: daemon.memory.state == State.FAILSAFE, 40.0, "failsafe")
        assert "inside the safety zone of post" in daemon.memory.reason
        await until(lambda: vehicle.mode_name() == HOLD[autopilot], 2.0, "hold mode")
        await until(lambda: np.linalg.norm(vehicle.truth().vel_ned_m_s) < 0.05, 5.0, "stopped")
        report = vehicle.report()
    assert [c["obstacle_id"] for c in report["collisions"]] == ["post"]  # the zone was entered...
    deepest = min(c["clearance_m"] for c in report["min_clearance"])
    assert deepest > -0.6  # ...and the hold stopped the vehicle short of the centre (0.5 m)


@pytest.mark.parametrize("autopilot", ["ardupilot"])
async def test_sinking_below_the_minimum_height_holds_the_vehicle_above_the_ground(
    autopilot: str, tmp_path: Path
) -> None:
    scen = scenario(tmp_path, [0.0, 0.0, -2.5], [8.0, 0.0, -2.5], [])
    mission = {"vehicle": {"min_height_m": 1.5}, "failsafe": {"min_height_margin_m": 0.5}}
    law = lambda inner: Runaway(inner, (0.87, 0.0, 0.5))  # noqa: E731  (1 m/s, 30 deg down)
    async with flight(autopilot, scen, mission=mission, law=law) as (vehicle, daemon):
        await until(lambda: daemon.memory.state == State.FAILSAFE, 40.0, "failsafe")
        failsafe_at_s = vehicle.call(lambda v: v.now_s)
        assert "below the minimum 1.5 m" in daemon.memory.reason
        await until(lambda: vehicle.mode_name() == HOLD[autopilot], 2.0, "hold mode")
        await until(lambda: np.linalg.norm(vehicle.truth().vel_ned_m_s) < 0.05, 8.0, "stopped")
        await asyncio.sleep(1.0)
        truth = vehicle.truth()
        report = vehicle.report()
    lowest = min(-p["pos_ned_m"][2] for p in report["trajectory"] if p["t_s"] >= failsafe_at_s)
    assert not truth.on_ground
    assert lowest > 0.4, f"sank to {lowest:.2f} m"  # 1.0 m trigger minus the braking
    assert -truth.pos_ned_m[2] == pytest.approx(lowest, abs=0.05)  # and holds there


# -- pilot authority ----------------------------------------------------------------------------


@pytest.mark.parametrize(
    "autopilot",
    # PX4 repeats the same rule with its own mode numbers (the pure machine's property test
    # covers every state): opt-in.
    ["ardupilot", pytest.param("px4", marks=pytest.mark.slow)],
)
async def test_a_pilot_who_takes_over_after_a_failsafe_keeps_the_vehicle(autopilot: str) -> None:
    async with flight(autopilot) as (vehicle, daemon):
        await moving(vehicle, daemon)
        vehicle.blackout(1.0)
        await until(lambda: vehicle.mode_name() == HOLD[autopilot], 5.0, "our hold")
        await until(lambda: daemon.memory.cmd_confirmed, 2.5, "hold confirmed")
        await pilot_takes_over(vehicle, daemon, PILOT[autopilot])
        assert "after failsafe: pose stale" in daemon.memory.reason


async def test_a_pilot_who_takes_over_after_arrival_is_not_overridden() -> None:
    mission = {"end_action": "land"}
    async with flight("ardupilot", "paper_exp2", mission=mission) as (vehicle, daemon):
        await until(lambda: daemon.memory.state == State.ARRIVED, 40.0, "arrival")
        await until(lambda: vehicle.mode_name() == "LAND", 3.0, "landing")
        await until(lambda: daemon.memory.cmd_confirmed, 2.5, "land confirmed")
        await pilot_takes_over(vehicle, daemon, "LOITER")
        assert not vehicle.truth().on_ground  # LOITER with centred sticks holds


async def test_a_pilot_who_picks_a_mode_during_engagement_stops_it() -> None:
    # A PX4 that wants a long setpoint stream before OFFBOARD: SET_MODE is refused for a while.
    mock = {"stack": StackConfig(offboard_min_stream_s=30.0)}
    async with flight("px4", mock=mock) as (vehicle, daemon):
        await until(lambda: daemon.memory.step == Step.SET_MODE, 15.0, "asking for OFFBOARD")
        await asyncio.sleep(2.0)  # refused and retried
        assert daemon.memory.state == State.ENGAGING and vehicle.mode_name() == "POSCTL"
        await pilot_takes_over(vehicle, daemon, "ALTCTL")
        assert not vehicle.armed()


# -- the pre-flight check -----------------------------------------------------------------------


@pytest.mark.parametrize(
    ("autopilot", "params", "named"),
    [
        ("ardupilot", {"GUID_TIMEOUT": 3.0}, "GUID_TIMEOUT is 3 s"),
        ("px4", {"COM_OBL_RC_ACT": 0.0}, "COM_OBL_RC_ACT is 0 (Position mode)"),
        ("px4", {"COM_OF_LOSS_T": 2.5}, "COM_OF_LOSS_T is 2.5 s"),
    ],
)
async def test_the_daemon_refuses_to_engage_a_vehicle_that_would_fly_on_naming_the_parameter(
    autopilot: str, params: dict[str, float], named: str
) -> None:
    async with flight(autopilot, mock={"params": params}) as (vehicle, daemon):
        await until(lambda: named in daemon.memory.reason, 5.0, "the refusal")
        assert daemon.memory.state == State.READY
        await stays(lambda: daemon.memory.state == State.READY, 2.0, "stays ready")
        counters = vehicle.counters()
        assert counters.get("rx.PARAM_REQUEST_READ", 0) >= 1
        assert counters.get("rx.SET_POSITION_TARGET_LOCAL_NED", 0) == 0  # not even neutral
        assert not vehicle.armed()
        assert vehicle.mode_name() != EXTERNAL[autopilot]
