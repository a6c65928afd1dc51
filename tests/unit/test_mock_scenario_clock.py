"""The mock's scenario clock: obstacles wait at t = 0 until the vehicle is at the scenario start.

With ``at-start`` the ground truth (clearances), the published tracks and the report all follow
one clock that starts when the vehicle is first airborne within 0.5 m of the scenario's start;
``boot`` (default) keeps script time = sim time - ``scenario_t0_s``.
"""

from __future__ import annotations

import json
import math
from dataclasses import replace
from pathlib import Path
from typing import Any

import numpy as np
import pytest

from companion.scenario import Linear, ScriptedObstacle, obstacles_at
from sitl_mock import MockConfig, MockVehicle, load_scenario
from sitl_mock.__main__ import build_parser, config_from_args
from sitl_mock.obstacle_publisher import TrackPublishConfig, TrackSampler
from sitl_mock.scenario_clock import ScenarioClock

ROOT = Path(__file__).resolve().parents[2]
SEC41 = ROOT / "configs" / "paper_sec41.yaml"
START = (-3.0, -6.0, -8.0)
MOVER = ScriptedObstacle("lin", 0.5, Linear((1.0, 2.0, -3.0), (0.5, -0.25, 0.0)))


def test_a_boot_clock_runs_from_mock_start_shifted_by_t0() -> None:
    clock = ScenarioClock("boot", t0_s=2.0)
    assert clock.started and clock.moving(0.0)
    assert clock.script_time(5.0) == 3.0
    assert clock.script_time(1.0) == -1.0  # as before: negative script times extrapolate
    assert not clock.observe(1.0, START, on_ground=False)  # nothing to latch


def test_an_at_start_clock_waits_for_the_vehicle_airborne_at_the_start() -> None:
    clock = ScenarioClock("at-start", start_pos_ned_m=START)
    assert not clock.started and clock.t0_s is None
    assert clock.script_time(10.0) == 0.0 and not clock.moving(10.0)
    # On the ground below the start, or in the air but too far: still waiting.
    assert not clock.observe(1.0, (-3.0, -6.0, 0.0), on_ground=True)
    assert not clock.observe(2.0, (-3.0, -6.0, -7.45), on_ground=False)  # 0.55 m below
    assert not clock.observe(2.5, START, on_ground=True)  # (a ground at that height)
    assert clock.observe(3.0, (-3.0, -6.3, -7.7), on_ground=False)  # 0.42 m: starts
    assert clock.t0_s == 3.0 and clock.started
    assert not clock.observe(4.0, START, on_ground=False)  # latched once
    assert clock.script_time(4.5) == pytest.approx(1.5) and clock.moving(4.5)
    # A sample measured before the start but handled after it stays at t = 0, never negative.
    assert clock.script_time(2.9) == 0.0 and not clock.moving(3.0)


def test_bad_clock_settings_are_refused() -> None:
    with pytest.raises(ValueError, match="start position"):
        ScenarioClock("at-start")
    with pytest.raises(ValueError, match="scenario_t0_s must be 0"):
        ScenarioClock("at-start", t0_s=1.0, start_pos_ned_m=START)
    with pytest.raises(ValueError, match="boot, at-start or world"):
        ScenarioClock("later")  # type: ignore[arg-type]
    with pytest.raises(ValueError, match="scenario_t0_s must be 0"):
        MockConfig(scenario_clock="at-start", scenario_t0_s=2.0)
    with pytest.raises(ValueError, match="start position"):
        MockVehicle(MockConfig(scenario_clock="at-start"))  # no scenario: no start position


def test_published_tracks_hold_still_at_t0_then_follow_the_clock() -> None:
    clock = ScenarioClock("at-start", start_pos_ned_m=START)
    sampler = TrackSampler(TrackPublishConfig(), (MOVER,), clock=clock)
    stamp_ns = 1_765_652_400_000_000_000

    def sample(t_sim_s: float) -> dict[str, Any]:
        ((_, payload),) = sampler.sample(t_sim_s, stamp_ns + round(t_sim_s * 1e9))
        obj: dict[str, Any] = json.loads(payload)
        return obj

    before = sample(7.0)
    assert before["pos_ned_m"] == [1.0, 2.0, -3.0]  # the t = 0 state...
    assert before["vel_ned_m_s"] == [0.0, 0.0, 0.0]  # ...standing still
    assert before["stamp_utc_ns"] == stamp_ns + 7_000_000_000  # stamps stay true times
    clock.observe(8.0, START, on_ground=False)
    after = sample(10.0)
    np.testing.assert_allclose(after["pos_ned_m"], [2.0, 1.5, -3.0], atol=1e-9)  # t = 2 s
    assert after["vel_ned_m_s"] == [0.5, -0.25, 0.0]


def test_the_mock_ground_truth_and_report_follow_an_at_start_clock() -> None:
    # A vehicle released 1 m above the start falls through it: airborne within 0.5 m after
    # 0.5 m of free fall (~0.32 s). Sans-I/O: the physics is stepped by hand.
    cfg = replace(
        MockConfig(udp_listen=("127.0.0.1", 0), udp_targets=()).with_scenario(load_scenario(SEC41)),
        start_pos_ned_m=(-3.0, -6.0, -9.0),
        scenario_clock="at-start",
        trajectory_rate_hz=100.0,
    )
    vehicle = MockVehicle(cfg)
    assert cfg.scenario_start_ned_m == START
    vehicle.advance(20)  # 0.2 s: still above the start band
    assert vehicle.scenario_clock.t0_s is None
    vehicle.advance(80)
    t0 = vehicle.scenario_clock.t0_s
    assert t0 is not None
    assert t0 == pytest.approx(math.sqrt(2 * 0.5 / 9.81), abs=0.03)
    report = vehicle.report()
    assert report["scenario_clock"] == "at-start"
    assert report["scenario_t0_s"] == pytest.approx(t0, abs=1e-4)
    assert any("scenario clock started" in e["event"] for e in report["events"])
    # Every recorded clearance is against the obstacles at the clock's script time.
    for sample in report["trajectory"]:
        t_script = max(0.0, sample["t_s"] - t0)
        truth = obstacles_at(cfg.obstacles, t_script)
        expected = np.linalg.norm(truth.pos_ned_m - sample["pos_ned_m"], axis=1) - truth.radius_m
        np.testing.assert_allclose(sample["clearance_m"], expected, atol=2e-3)


def test_a_boot_mock_reports_its_fixed_t0() -> None:
    cfg = MockConfig(udp_listen=("127.0.0.1", 0), udp_targets=()).with_scenario(
        load_scenario(SEC41)
    )
    vehicle = MockVehicle(replace(cfg, scenario_t0_s=1.5))
    vehicle.advance(10)
    report = vehicle.report()
    assert report["scenario_clock"] == "boot" and report["scenario_t0_s"] == 1.5


def test_the_cli_flag_selects_the_clock_and_needs_a_scenario() -> None:
    parser = build_parser()
    base = ["--udp-listen", "127.0.0.1:0", "--no-udp-target"]
    cfg = config_from_args(parser.parse_args([*base, "--scenario", str(SEC41)]))
    assert cfg.scenario_clock == "boot"
    cfg = config_from_args(
        parser.parse_args([*base, "--scenario", str(SEC41), "--scenario-clock", "at-start"])
    )
    assert cfg.scenario_clock == "at-start" and cfg.scenario_start_ned_m == START
    with pytest.raises(ValueError, match="needs --scenario"):
        config_from_args(parser.parse_args([*base, "--scenario-clock", "at-start"]))
