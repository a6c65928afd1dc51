"""Each safe action's default mode is safe with nobody at the sticks, flown on the mock's model.

The mission's default mode of every action, per autopilot, flown on the mock flight stack with
its default transmitter (idle: throttle at its bottom) from 3 m while moving at 2 m/s: a hold
must stop and keep its height, land and rtl must not drop faster than their descent rate. A
default like ``hold = LOITER`` fails here, as it failed on a real ArduCopter SITL.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from companion.config.mission import MissionConfig, mission_from_dict
from companion.errors import ConfigError
from companion.mavlink.ardupilot import ARDUPILOT
from companion.mavlink.px4 import PX4
from sitl_mock.flightstack import ArduCopterStack, FlightStack, Px4Stack, SetpointMsg
from sitl_mock.testing import StackSim

MODES = MissionConfig().failsafe.modes.for_autopilot()


def airborne_and_moving(autopilot: str) -> StackSim:
    stack: FlightStack = Px4Stack() if autopilot == "px4" else ArduCopterStack()
    sim = StackSim(stack)
    fly = SetpointMsg(1, 0x05C7, (0.0, 0.0, 0.0), (2.0, 0.0, 0.0), 0.0, 0.0)
    climb = SetpointMsg(1, 0x05C7, (0.0, 0.0, 0.0), (0.0, 0.0, -1.0), 0.0, 0.0)
    sim.run(0.1, climb)
    external = "OFFBOARD" if autopilot == "px4" else "GUIDED"
    sim.mode(external)
    sim.arm()
    if autopilot == "ardupilot":
        sim.takeoff(3.0)
        sim.run(4.0)
    else:
        sim.run(3.0, climb)
    sim.run(2.5, fly)
    assert sim.height_m > 2.5 and sim.truth.vel_ned_m_s[0] > 1.5
    return sim


def enter(sim: StackSim, mode_name: str) -> None:
    assert sim.stack.request_mode(sim.stack.mode_named(mode_name), sim.t, sim.truth).result == 0


@pytest.mark.parametrize("autopilot", ["px4", "ardupilot"])
def test_the_default_hold_stops_and_keeps_its_height_with_an_idle_transmitter(
    autopilot: str,
) -> None:
    sim = airborne_and_moving(autopilot)
    height = sim.height_m
    enter(sim, MODES[autopilot]["hold"])
    lowest = height
    for _ in range(60):
        sim.run(0.1)
        lowest = min(lowest, sim.height_m)
    assert sim.speed_m_s < 0.05
    assert height - lowest < 0.1, f"{MODES[autopilot]['hold']} sank {height - lowest:.2f} m"


@pytest.mark.parametrize("autopilot", ["px4", "ardupilot"])
@pytest.mark.parametrize("action", ["land", "rtl"])
def test_the_default_land_and_rtl_descend_no_faster_than_a_landing(
    autopilot: str, action: str
) -> None:
    sim = airborne_and_moving(autopilot)
    enter(sim, MODES[autopilot][action])
    fastest = 0.0
    for _ in range(40):
        sim.run(0.1)
        fastest = max(fastest, float(sim.truth.vel_ned_m_s[2]))
    assert fastest <= 1.6  # WPNAV_SPEED_DN 1.5 m/s, MPC_LAND_SPEED 0.7 m/s


@pytest.mark.parametrize("mode", ["LOITER", "ALT_HOLD", "POSHOLD", "STABILIZE"])
def test_a_stick_mode_as_a_safe_action_is_refused_naming_the_field(mode: str) -> None:
    data = {
        "goals": [{"pos_ned_m": [0, 0, -3]}],
        "failsafe": {"modes": {"ardupilot": {"hold": mode}}},
    }
    with pytest.raises(ConfigError) as info:
        mission_from_dict(data, "m.yaml", Path("."))
    problems = dict(info.value.problems)
    assert "flies the pilot's sticks" in problems["failsafe.modes.ardupilot.hold"]


def test_the_default_hold_modes_are_brake_and_auto_loiter() -> None:
    assert MODES == {
        "px4": {"hold": "AUTO.LOITER", "land": "AUTO.LAND", "rtl": "AUTO.RTL"},
        "ardupilot": {"hold": "BRAKE", "land": "LAND", "rtl": "RTL"},
    }
    assert ARDUPILOT.action_mode("hold").main == 17
    assert PX4.with_action_modes({"hold": "AUTO.RTL"}).action_mode("hold") == PX4.action_mode("rtl")
    lander = ARDUPILOT.with_action_modes({"hold": "LAND"})
    assert lander.is_action_mode(9, "hold") and lander.is_action_mode(9, "land")
    assert np.isfinite(lander.action_mode("rtl").main)
