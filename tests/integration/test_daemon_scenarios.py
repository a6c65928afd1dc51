"""The daemon's behaviour in flight against sitl_mock: engagement, override, failsafes, faults.

The mock runs on its own thread and event loop (``ThreadedMockVehicle``); the daemon runs on the
test's event loop; they talk real MAVLink over loopback UDP on free ports. Every wait is a
condition with a deadline; assertions about the vehicle read the mock.
"""

from __future__ import annotations

import asyncio
import csv
import math
import time
from pathlib import Path
from typing import Any

import numpy as np
import pytest
from flying import flight, setpoints_received, until

from companion.commands import State
from companion.types import ControlOutput, VelocityCommand, vec3
from sitl_mock.faults import FaultConfig

CONFIGS = Path(__file__).resolve().parents[2] / "configs"
EXTERNAL = {"px4": "OFFBOARD", "ardupilot": "GUIDED"}
HOLD = {"px4": "AUTO.LOITER", "ardupilot": "BRAKE"}

pytestmark = [pytest.mark.integration, pytest.mark.asyncio]

MAVSDK = {"connection": {"backend": "mavsdk"}}
"""Mission override: the MAVSDK vehicle backend (PX4 only)."""
# (autopilot, backend): both autopilots on pymavlink, PX4 on MAVSDK. The MAVSDK duplicates of
# the slower cases are opt-in (``-m slow``); reach, pilot override, SIGKILL and SIGTERM are not.
BACKENDS = [("px4", "pymavlink"), ("ardupilot", "pymavlink"), ("px4", "mavsdk")]
# Suite time: the pilot's override stays on both backends by default (the pilot outranks us);
# ArduPilot's override is flown by default in test_daemon_failsafes.py (failsafe and arrived).
SLOW = pytest.mark.slow
WAIT_CASES = [("px4", "pymavlink"), pytest.param("ardupilot", "pymavlink", marks=SLOW),
              pytest.param("px4", "mavsdk", marks=SLOW)]  # fmt: skip
OVERRIDE_CASES = [("px4", "pymavlink"), pytest.param("ardupilot", "pymavlink", marks=SLOW),
                  ("px4", "mavsdk")]  # fmt: skip


def backend_mission(backend: str, **more: Any) -> dict[str, Any]:
    """Mission overrides selecting ``backend`` (plus ``more``)."""
    return {**(MAVSDK if backend == "mavsdk" else {}), **more}


def log_rows(path: Path) -> list[dict[str, str]]:
    with path.open() as fh:
        return list(csv.DictReader(fh))


@pytest.mark.parametrize(("autopilot", "backend"), WAIT_CASES)
async def test_wait_engagement_moves_nothing_until_the_pilot_switches_then_flies(
    autopilot: str, backend: str
) -> None:
    mission = backend_mission(backend, engagement="wait")
    async with flight(autopilot, mission=mission) as (vehicle, daemon):
        await until(lambda: daemon.memory.state == State.READY, 5.0, "ready")
        start = vehicle.truth().pos_ned_m.copy()
        mode = vehicle.mode_name()
        window_end = time.monotonic() + 1.5
        while time.monotonic() < window_end:  # an observation window, not a sync sleep
            assert daemon.memory.state == State.READY
            await asyncio.sleep(0.05)
        assert not vehicle.armed() and vehicle.mode_name() == mode
        np.testing.assert_allclose(vehicle.truth().pos_ned_m, start, atol=1e-6)
        # The neutral stream flows (PX4 needs it before it accepts OFFBOARD).
        assert setpoints_received(vehicle) > 50
        vehicle.pilot_override(EXTERNAL[autopilot])
        await until(lambda: daemon.memory.state == State.HOLDING, 40.0, "arrival")
        report = vehicle.report()
    assert report["goal"]["arrival_s"] is not None
    assert report["collisions"] == []


@pytest.mark.parametrize(("autopilot", "backend"), OVERRIDE_CASES)
async def test_pilot_override_stops_the_setpoints_within_one_tick_and_never_reengages(
    autopilot: str, backend: str, tmp_path: Path
) -> None:
    log = tmp_path / "log.csv"
    mission = backend_mission(backend, flight_log=str(log))
    async with flight(autopilot, "paper_sec41", mission=mission) as (
        vehicle,
        daemon,
    ):
        await until(lambda: daemon.memory.state == State.NAVIGATING, 30.0, "navigating")
        await until(
            lambda: (
                daemon.memory.state == State.NAVIGATING
                and float(np.linalg.norm(vehicle.truth().vel_ned_m_s)) > 0.5
            ),
            10.0,
            "moving",
        )
        pilot_mode = vehicle.pilot_override()
        await until(lambda: daemon.memory.state == State.YIELDED, 2.5, "yielded")
        count = setpoints_received(vehicle)
        # The pilot gives OFFBOARD/GUIDED back: the daemon still does not command.
        await asyncio.sleep(0.5)
        vehicle.pilot_override(EXTERNAL[autopilot])
        window_end = time.monotonic() + 1.5
        while time.monotonic() < window_end:
            assert daemon.memory.state == State.YIELDED
            await asyncio.sleep(0.05)
        assert setpoints_received(vehicle) == count
    rows = log_rows(log)
    first = next(i for i, r in enumerate(rows) if r["state"] == "yielded")
    assert rows[first]["mode"] == pilot_mode  # the tick that saw the new mode...
    assert rows[first - 1]["setpoint"] == "control"
    assert all(r["setpoint"] == "none" for r in rows[first:])  # ...sent nothing, nor any after


@pytest.mark.parametrize(
    ("autopilot", "action", "backend"),
    [
        ("px4", "land", "pymavlink"),
        # ArduPilot's hold after a lost link is flown by default in test_daemon_failsafes.py.
        pytest.param("ardupilot", "hold", "pymavlink", marks=pytest.mark.slow),
        pytest.param("px4", "land", "mavsdk", marks=pytest.mark.slow),
    ],
)
async def test_pose_blackout_triggers_the_failsafe_action_and_it_stays_until_reengaged(
    autopilot: str, action: str, backend: str
) -> None:
    # With the set-up's 1 s COM_OF_LOSS_T, PX4's own offboard-loss hold starts during the 2 s
    # blackout, before our retried command can cross, and the daemon rightly yields to it. This
    # case is about our action, so PX4 gets a 3 s timeout here (allowed by the mission).
    loss = {"px4": 3.0, "ardupilot": 1.0}[autopilot]
    mission = backend_mission(
        backend, failsafe={"actions": {"pose_stale": action}, "max_setpoint_loss_s": loss}
    )
    mock = {"params": {"COM_OF_LOSS_T": loss}} if autopilot == "px4" else None
    action_mode = {"land": {"px4": "AUTO.LAND"}, "hold": HOLD}[action][autopilot]
    async with flight(autopilot, mission=mission, mock=mock) as (vehicle, daemon):
        await until(lambda: daemon.memory.state == State.NAVIGATING, 30.0, "navigating")
        vehicle.blackout(2.0)
        cut = time.monotonic()
        await until(lambda: daemon.memory.state == State.FAILSAFE, 2.0, "failsafe")
        latency = time.monotonic() - cut
        assert latency <= 0.3 + 0.15, f"failsafe {latency:.3f} s after the blackout"
        assert "pose stale" in daemon.memory.reason
        # Our action crosses once the link is back.
        await until(lambda: vehicle.mode_name() == action_mode, 5.0, f"mode {action_mode}")
        count = setpoints_received(vehicle)
        window_end = time.monotonic() + 2.0
        while time.monotonic() < window_end:
            assert daemon.memory.state == State.FAILSAFE  # healthy again, still failsafe
            await asyncio.sleep(0.05)
        assert setpoints_received(vehicle) == count
        assert vehicle.mode_name() == action_mode
        # The operator re-engages (SIGUSR1 in `companion run`): the mission resumes.
        daemon.request_reengage()
        await until(lambda: daemon.memory.state == State.HOLDING, 45.0, "arrival after re-engage")
        report = vehicle.report()
    assert report["collisions"] == []
    assert report["goal"]["arrival_s"] is not None


# One personality by default: the link faults are the mock's, not the autopilot's.
@pytest.mark.parametrize("autopilot", ["px4", pytest.param("ardupilot", marks=pytest.mark.slow)])
async def test_twenty_percent_loss_and_20ms_jitter_still_reach_without_collision(
    autopilot: str,
) -> None:
    faults = FaultConfig(loss_rate=0.2, jitter_s=0.02, seed=7)
    async with flight(autopilot, "paper_exp2", mock={"faults": faults}) as (vehicle, daemon):
        await until(
            lambda: daemon.memory.state in (State.HOLDING, State.FAILSAFE, State.YIELDED),
            45.0,
            "the end of the flight",
        )
        assert daemon.memory.state == State.HOLDING, daemon.memory.reason
        report = vehicle.report()
    for way in ("tx", "rx"):  # the faults really hit both directions
        stats = report["faults"][way]
        assert stats["offered"] > 300 and 0.15 < stats["lost"] / stats["offered"] < 0.25
    assert report["goal"]["arrival_s"] is not None
    assert report["collisions"] == []
    assert all(c["clearance_m"] > 0 for c in report["min_clearance"])
    assert not math.isnan(report["max_speed_m_s"])


class Faulty:
    """The real law, which after ``after`` steps returns NaN or blocks the loop for 40 ms."""

    def __init__(self, inner: Any, after: int, fault: str) -> None:
        self.inner, self.after, self.fault, self.steps = inner, after, fault, 0
        self.name = f"faulty-{inner.name}"

    def initial_memory(self, state: Any, goal: Any) -> Any:
        return self.inner.initial_memory(state, goal)

    def step(self, memory: Any, state: Any, obstacles: Any, goal: Any, dt_s: float) -> Any:
        out, memory = self.inner.step(memory, state, obstacles, goal, dt_s)
        self.steps += 1
        if self.steps > self.after:
            if self.fault == "nan":
                nan = VelocityCommand(vec3(math.nan, 0.0, 0.0), 0.0)
                return ControlOutput(nan, out.diagnostics), memory
            time.sleep(0.04)  # a stalled computation: two 20 ms periods per tick
        return out, memory


@pytest.mark.parametrize(
    ("fault", "reason", "backend"),
    [
        ("nan", "not finite", "pymavlink"),
        ("stall", "overran 5 ticks in a row", "pymavlink"),
        pytest.param("nan", "not finite", "mavsdk", marks=pytest.mark.slow),
        pytest.param("stall", "overran 5 ticks in a row", "mavsdk", marks=pytest.mark.slow),
    ],
)
async def test_a_faulty_law_triggers_its_failsafe_and_nothing_invalid_reaches_the_wire(
    fault: str, reason: str, backend: str
) -> None:
    def make(inner: Any) -> Faulty:
        return Faulty(inner, 50, fault)

    async with flight("px4", law=make, mission=backend_mission(backend)) as (vehicle, daemon):
        await until(lambda: daemon.memory.state == State.FAILSAFE, 30.0, "failsafe")
        assert reason in daemon.memory.reason
        await until(lambda: vehicle.mode_name() == "AUTO.LOITER", 3.0, "hold")
        counters = vehicle.counters()
    assert counters.get("bad_fields", 0) == 0
