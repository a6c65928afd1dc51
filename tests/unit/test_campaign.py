"""Seeded safety campaign: the scenario distribution, and the default law's safety record.

The campaign tests fly 200 seeded random scenarios (the distribution of docs/paper.md §7) and
assert on what the simulated vehicle did. Every scenario is reachable by construction (static
zones are kept 0.5 m off the goal; moving zones sweep over the goal only part of the time and the
45 s budget is 5x the median flight), so the default must reach all of them.
"""

from __future__ import annotations

import math

import numpy as np
import pytest

from companion import campaign
from companion.scenario import Circle, Linear, Static

N = 200
SEED = 2026


@pytest.fixture(scope="module")
def scenarios() -> list[campaign.Scenario]:
    return campaign.generate(N, SEED)


def test_scenarios_are_deterministic_and_independent_of_n():
    a = campaign.generate(5, 7)
    b = campaign.generate(12, 7)
    for x, y in zip(a, b[:5], strict=True):
        np.testing.assert_array_equal(x.start.pos_ned_m, y.start.pos_ned_m)
        assert x.obstacles == y.obstacles
    assert campaign.generate(3, 8)[0].obstacles != a[0].obstacles


def test_scenario_distribution_matches_the_notes(scenarios):
    kinds = set()
    counts = []
    for sc in scenarios:
        counts.append(len(sc.obstacles))
        assert not sc.start.vel_ned_m_s.any()  # from hover
        dist = float(np.linalg.norm(sc.start.pos_ned_m - sc.goal.pos_ned_m))
        assert 6.0 <= dist <= 12.0
        for o in sc.obstacles:
            assert 0.3 <= o.radius_m <= 1.0
            p0, v0 = o.motion.state_at(0.0)
            assert np.linalg.norm(v0) <= 0.6 + 1e-12
            assert np.linalg.norm(sc.start.pos_ned_m - p0) - o.radius_m >= 0.5
            kinds.add(type(o.motion))
            if isinstance(o.motion, Static):
                assert np.linalg.norm(sc.goal.pos_ned_m - p0) - o.radius_m >= 0.5
    assert kinds == {Static, Linear, Circle}
    assert min(counts) >= 1 and max(counts) == 5


def _check(stats: campaign.Stats, *, reached_all: bool = True) -> None:
    assert stats.n == N
    assert stats.collided == 0, f"collisions in scenarios {stats.failed_indices}"
    if reached_all:
        assert stats.reached == N, f"not reached: {stats.failed_indices}"
    assert stats.min_clearance_m > 0.0
    assert math.isfinite(stats.median_time_to_goal_s)


@pytest.mark.campaign
@pytest.mark.parametrize("plant", ["lagged", "kinematic"])
def test_default_law_never_collides_and_always_arrives(scenarios, plant):
    (stats,) = campaign.aggregate(campaign.run(scenarios, [("default", plant)]))
    _check(stats)


@pytest.mark.campaign
def test_holonomic_law_without_the_filter_is_safe_on_the_kinematic_model(scenarios):
    (stats,) = campaign.aggregate(campaign.run(scenarios, [("holonomic", "kinematic")]))
    _check(stats)


@pytest.mark.campaign
def test_holonomic_law_without_the_filter_collides_on_the_lagged_model(scenarios):
    # Why the default carries the filter: the bare law is kinematic and the autopilot lags.
    (stats,) = campaign.aggregate(campaign.run(scenarios[:40], [("holonomic", "lagged")]))
    assert stats.collided >= 20


KEEP_IN_N = 150


@pytest.fixture(scope="module")
def keep_in_scenarios() -> list[campaign.Scenario]:
    return campaign.generate_keep_in(KEEP_IN_N, SEED)


def test_keep_in_scenarios_push_toward_the_floor_and_the_fence(keep_in_scenarios):
    above = beside = statics = 0
    for sc in keep_in_scenarios:
        statics += sum(isinstance(o.motion, Static) for o in sc.obstacles)
        assert sc.keep_in is not None and set(sc.keep_in.groups) == {"floor", "fence"}
        for p in (sc.start.pos_ned_m, sc.goal.pos_ned_m):
            assert 1.5 <= -p[2] <= 2.5  # 0.5-1.5 m above the 1 m floor
            margins = sc.keep_in.margins_m(p)
            assert margins["fence"] >= 0.5  # starts and ends inside the fence
        assert 6.0 <= float(np.linalg.norm((sc.goal.pos_ned_m - sc.start.pos_ned_m)[:2])) <= 12.0
        path = sc.goal.pos_ned_m - sc.start.pos_ned_m
        for o in sc.obstacles:
            if not isinstance(o.motion, Static):
                continue  # a static sphere sits where the others cross: above or beside
            rel = o.motion.state_at(0.0)[0] - sc.start.pos_ned_m
            off = rel - float(rel @ path) / float(path @ path) * path
            above += bool(-off[2] >= 0.19 * o.radius_m)  # centre 0.2-0.9 R up
            beside += bool(abs(-off[2]) <= 0.21 * o.radius_m)  # 0.2-0.9 R sideways
    assert above + beside >= statics > 50 and above > 0.3 * statics and beside > 0.3 * statics


def _keep_in_ok(stats: campaign.Stats) -> None:
    assert stats.n == KEEP_IN_N
    assert stats.collided == 0, f"collisions in scenarios {stats.failed_indices}"
    assert stats.floor_violations == 0 and stats.fence_violations == 0, stats.failed_indices
    # The 0.3 m margin gives way where an obstacle wins a conflict, never all of it.
    assert stats.min_floor_margin_m > 0.15 and stats.min_fence_margin_m > 0.15
    # Some scenarios hover in front of a static sphere at the floor (the law does not see the
    # limits; the filter stops it): 2-3 of 150 with this seed. Safe, but short of the goal.
    assert stats.reached >= KEEP_IN_N - 5, f"not reached: {stats.failed_indices}"


@pytest.mark.campaign
@pytest.mark.parametrize("plant", ["lagged", "kinematic"])
def test_default_law_never_leaves_its_keep_in_limits(keep_in_scenarios, plant):
    (stats,) = campaign.aggregate(campaign.run(keep_in_scenarios, [("default", plant)]))
    _keep_in_ok(stats)


@pytest.mark.campaign
def test_without_its_keep_in_terms_the_default_law_leaves_floor_and_fence(keep_in_scenarios):
    # The same filter without the keep-in rows: the obstacles push the vehicle below the floor
    # and through the fence (the keep-in campaign keeps its teeth).
    run = campaign.run(keep_in_scenarios[:60], [(campaign.NO_KEEP_IN, "lagged")])
    (stats,) = campaign.aggregate(run)
    assert stats.floor_violations >= 10 and stats.fence_violations >= 10
    assert stats.min_floor_margin_m < -0.3 and stats.min_fence_margin_m < -0.3


def test_registry_builds_every_available_law_and_rejects_unknown_names():
    from companion.control.registry import available_laws, build_law

    names = available_laws()
    assert {"default", "holonomic"} <= set(names)
    sc = campaign.generate_scenario(SEED, 0)
    for name in names:
        law = build_law(name, campaign.CAMPAIGN_LIMITS)
        memory = law.initial_memory(sc.start, sc.goal)
        out, _ = law.step(memory, sc.start, campaign.obstacles_now(sc, 0.0), sc.goal, 0.02)
        assert np.isfinite(out.command.vel_ned_m_s).all()
    assert build_law("default").name == "holonomic+cbf"
    with pytest.raises(ValueError, match="unknown law"):
        build_law("nope")
