"""The simulator's delayed, per-axis plant and the law flying with identification in `sim`."""

from __future__ import annotations

import math

import numpy as np
import pytest

from companion import campaign
from companion.control.base import VehicleLimits
from companion.control.registry import build_law
from companion.control.safety import filter_tau_s
from companion.ident import ResponseModel
from companion.scenario import ScriptedObstacle, Static
from companion.sim import LaggedPlant, SimConfig, lag_step, lag_step_split, simulate
from companion.types import Goal, VehicleState, vec3


def test_the_split_plant_is_each_axis_group_on_its_own_time_constant() -> None:
    _, vel = lag_step_split([0.0, 0.0, 0.0], [0.0, 0.0, 0.0], [1.0, 0.0, 1.0], 0.2,
                              tau_h_s=1.0, tau_v_s=0.2, max_accel_m_s2=100.0)  # fmt: skip
    assert vel[0] == pytest.approx(1.0 - math.exp(-0.2))
    assert vel[2] == pytest.approx(1.0 - math.exp(-1.0))
    # One tau on both: the same as the 3D step.
    a = lag_step_split([0.0, 0, 0], [0.5, 0, 0], [1.0, 2.0, 1.0], 0.1,
                       tau_h_s=0.4, tau_v_s=0.4, max_accel_m_s2=100.0)  # fmt: skip
    b = lag_step([0.0, 0, 0], [0.5, 0, 0], [1.0, 2.0, 1.0], 0.1, tau_s=0.4, max_accel_m_s2=100.0)
    np.testing.assert_allclose(a, b)


def fly_straight(plant: LaggedPlant) -> np.ndarray:
    law = build_law("holonomic", VehicleLimits())
    start = VehicleState(vec3(0, 0, -2), vec3(0, 0, 0), 0.0)
    cfg = SimConfig(plant=plant, max_duration_s=2.0, arrive_tolerance_m=0.01)
    res = simulate(law, start, Goal(vec3(10, 0, -2)), [], cfg)
    assert res.series is not None
    return res.series.vel_ned_m_s[:, 0]


def test_the_plant_flies_the_command_sent_its_delay_before() -> None:
    now = fly_straight(LaggedPlant(tau_s=0.5))
    late = fly_straight(LaggedPlant(tau_s=0.5, delay_s=0.2))
    # 50 Hz ticks: 0.2 s is 10 ticks; before that the delayed plant has not moved.
    assert np.all(late[:10] == 0.0) and now[5] > 0.0
    np.testing.assert_allclose(late[10:60], now[:50], atol=0.05)


def test_the_law_identifies_a_slow_plant_in_sim_and_its_filter_slows_down() -> None:
    law = build_law("default", campaign.CAMPAIGN_LIMITS)
    response = ResponseModel(0.4)
    obstacle = ScriptedObstacle("post", 0.5, Static((6.0, 0.3, -2.0)))
    plant = LaggedPlant(tau_s=1.2, tau_v_s=0.3, delay_s=0.1)
    start = VehicleState(vec3(0, 0, -2), vec3(0, 0, 0), 0.0)
    res = simulate(law, start, Goal(vec3(12, 0, -2)), [obstacle],
                   SimConfig(plant=plant, max_duration_s=40.0), response=response)  # fmt: skip
    assert res.summary.reached and res.summary.collisions == 0
    assert response.model.tau_h_s == pytest.approx(1.2, rel=0.15)
    assert response.model.delay_s == pytest.approx(0.1, abs=0.04)
    assert filter_tau_s(law) == pytest.approx(response.model.tau_s)


@pytest.mark.parametrize("law", ["default", campaign.IDENTIFYING, campaign.TOLD_TRUTH])
def test_the_campaign_flies_every_issue_17_row(law: str) -> None:
    out = campaign.run_one(campaign.generate_scenario(0, 3), law, "tau15_d015")
    assert out.summary.duration_s > 0.0
    plant = campaign.PLANTS["tau15_d015"]
    assert isinstance(plant, LaggedPlant)
    assert (plant.tau_s, plant.tau_v_s, plant.delay_s) == (1.5, 0.3, 0.15)


def test_a_timed_identifying_run_flies_the_same_as_an_untimed_one() -> None:
    # The compute columns wrap the law in a step timer: identification must reach the filter
    # through it (it once did not, and the timed row flew on the assumed 0.4 s).
    sc = campaign.generate_scenario(0, 3)
    ticks = iter(range(10**9))
    timed = campaign.run_one(sc, campaign.IDENTIFYING, "tau15_d015", clock=lambda: next(ticks))
    plain = campaign.run_one(sc, campaign.IDENTIFYING, "tau15_d015")
    assert timed.step_times
    assert timed.summary == plain.summary


@pytest.mark.parametrize("tau", [0.5, 1.1, 1.5])
def test_leading_the_goal_by_the_lag_removes_the_overshoot_at_the_goal(tau: float) -> None:
    """PX4 SITL overshot the goal by 0.7 m and held 0.3-0.6 m off it; the same on this plant."""

    def fly(response: ResponseModel | None) -> tuple[float, float]:
        law = build_law("default", VehicleLimits())
        plant = LaggedPlant(tau_s=tau, tau_v_s=0.21, delay_s=0.05, max_accel_m_s2=2.5)
        cfg = SimConfig(plant=plant, max_duration_s=40.0, hold_s=15.0, arrive_tolerance_m=0.3,
                        arrive_speed_m_s=10.0)  # fmt: skip
        start = VehicleState(vec3(0, 0, -3), vec3(0, 0, 0), 0.0)
        res = simulate(law, start, Goal(vec3(8, 0, -3)), [], cfg, response=response)
        assert res.series is not None and res.summary.time_to_goal_s is not None
        late = res.series.t_s >= res.summary.time_to_goal_s + 2.0
        err = np.linalg.norm(res.series.pos_ned_m - [8.0, 0.0, -3.0], axis=1)
        return float(np.max(res.series.pos_ned_m[:, 0]) - 8.0), float(np.max(err[late]))

    overshoot, hold = fly(None)
    assert overshoot > 0.15 and hold > 0.05  # the law on its own rings on this lag
    overshoot, hold = fly(ResponseModel(0.4))  # identifying, configured 0.4 s
    assert overshoot < 0.05 and hold < 0.1


@pytest.mark.campaign
def test_identifying_flies_a_slow_delayed_plant_without_collision_where_assuming_0_4_collides() -> (
    None
):
    """The campaign's issue-17 rows on their first 30 scenarios (bench: 0/500 against 68/500)."""
    scenarios = [campaign.generate_scenario(0, i) for i in range(30)]
    collided = {
        law: [i for i, sc in enumerate(scenarios)
              if campaign.run_one(sc, law, "tau15_d015").summary.collisions]
        for law in ("default", campaign.IDENTIFYING)
    }  # fmt: skip
    assert collided[campaign.IDENTIFYING] == []
    assert len(collided["default"]) >= 3  # the rows keep their teeth
