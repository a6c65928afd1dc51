"""The world clock: one scenario clock for a fleet's mocks and its world publisher.

Script time 0 is a UTC instant (the world epoch); each process maps it onto its own sim clock,
so mocks booted at different times put every obstacle in the same place at the same instant,
and where the world publisher's tracks said it was.
"""

from __future__ import annotations

import json
from typing import Any

import numpy as np
import pytest

from companion.scenario import Circle, ScriptedObstacle, obstacles_at
from sitl_mock import MockConfig, MockVehicle
from sitl_mock.__main__ import build_parser, config_from_args
from sitl_mock.obstacle_publisher import SimUtcClock, TrackPublishConfig, TrackSampler
from sitl_mock.scenario_clock import ScenarioClock

EPOCH_NS = 1_765_652_400_000_000_000
ORBITER = ScriptedObstacle("orbiter", 0.4, Circle((0.0, 0.0, -5.0), 2.0, 0.35, 0.0))


def world_clock_of(sim_clock: SimUtcClock) -> ScenarioClock:
    clock = ScenarioClock("world")
    clock.anchor(sim_clock.sim_s(EPOCH_NS))
    return clock


def test_a_world_clock_stands_still_until_anchored_and_before_the_epoch() -> None:
    clock = ScenarioClock("world")
    assert not clock.started and clock.script_time(100.0) == 0.0 and not clock.moving(100.0)
    clock.anchor(10.0)
    assert clock.script_time(4.0) == 0.0 and not clock.moving(4.0)  # before the epoch
    assert clock.script_time(12.5) == 2.5 and clock.moving(12.5)
    assert not clock.observe(20.0, (0.0, 0.0, 0.0), on_ground=False)  # the vehicle is no clock
    with pytest.raises(ValueError, match="only a world clock"):
        ScenarioClock("boot").anchor(1.0)


def test_mocks_booted_at_different_times_agree_with_the_world_publisher() -> None:
    early = SimUtcClock(EPOCH_NS - 3_000_000_000)  # booted 3 s before the epoch
    late = SimUtcClock(EPOCH_NS + 1_500_000_000)  # booted 1.5 s after it
    world = ScenarioClock("world")
    world.anchor(0.0)  # the world publisher's own time: seconds since the epoch
    sampler = TrackSampler(TrackPublishConfig(), (ORBITER,), clock=world)
    for utc_s in (-1.0, 0.5, 7.25, 40.0):
        utc_ns = EPOCH_NS + round(utc_s * 1e9)
        positions = []
        for sim in (early, late):
            clock = world_clock_of(sim)
            t_script = clock.script_time(sim.sim_s(utc_ns))
            positions.append(obstacles_at((ORBITER,), t_script).pos_ned_m[0])
        ((_, payload),) = sampler.sample(utc_s, utc_ns)
        track: dict[str, Any] = json.loads(payload)
        assert track["stamp_utc_ns"] == utc_ns
        np.testing.assert_allclose(positions[0], positions[1], atol=1e-6)
        np.testing.assert_allclose(track["pos_ned_m"], positions[0], atol=1e-5)


def test_a_world_mock_needs_an_epoch_and_reports_it() -> None:
    with pytest.raises(ValueError, match="world_epoch_utc_ns"):
        MockConfig(scenario_clock="world")
    with pytest.raises(ValueError, match="world_epoch_utc_ns"):
        MockConfig(world_epoch_utc_ns=EPOCH_NS)
    with pytest.raises(ValueError, match="real time"):  # the world runs on UTC
        MockConfig(scenario_clock="world", world_epoch_utc_ns=EPOCH_NS, speed_factor=2.0)
    cfg = MockConfig(
        udp_listen=("127.0.0.1", 0), udp_targets=(), scenario_clock="world",
        world_epoch_utc_ns=EPOCH_NS,
    )  # fmt: skip
    report = MockVehicle(cfg).report()
    assert report["scenario_clock"] == "world" and report["world_epoch_utc_ns"] == EPOCH_NS


def test_the_cli_takes_a_world_epoch_only_with_the_world_clock(tmp_path: Any) -> None:
    from pathlib import Path

    scenario = Path(__file__).resolve().parents[2] / "configs" / "fleet_moving.yaml"
    parser = build_parser()
    base = ["--udp-listen", "127.0.0.1:0", "--no-udp-target", "--scenario", str(scenario)]
    cfg = config_from_args(
        parser.parse_args([*base, "--scenario-clock", "world", "--world-epoch-utc-ns", "5"])
    )
    assert cfg.scenario_clock == "world" and cfg.world_epoch_utc_ns == 5
    with pytest.raises(ValueError, match="needs --scenario-clock world"):
        config_from_args(parser.parse_args([*base, "--world-epoch-utc-ns", "5"]))
