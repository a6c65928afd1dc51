"""The fast-obstacle stress family, saved scenarios, and the escape oracle."""

from __future__ import annotations

import json

import numpy as np

from companion import campaign, escape
from companion.scenario import Circle, Linear, ScriptedObstacle, Static
from companion.sim import SimConfig, simulate
from companion.types import Goal

SEED = 2026


def test_stress_scenarios_reach_the_vehicles_speed_and_keep_the_standard_geometry():
    scs = campaign.generate_stress(200, SEED)
    speeds = []
    for sc in scs:
        dist = float(np.linalg.norm(sc.start.pos_ned_m - sc.goal.pos_ned_m))
        assert 6.0 <= dist <= 12.0 and not sc.start.vel_ned_m_s.any()
        for o in sc.obstacles:
            p0, v0 = o.motion.state_at(0.0)
            assert np.linalg.norm(sc.start.pos_ned_m - p0) - o.radius_m >= 0.5
            if not isinstance(o.motion, Static):
                speeds.append(float(np.linalg.norm(v0)))
    assert min(speeds) >= 0.1 and max(speeds) <= campaign.CAMPAIGN_LIMITS.max_speed_m_s
    assert max(speeds) > 2.8 and sum(s > 0.6 for s in speeds) > 0.7 * len(speeds)
    # Its own stream: not the standard scenario of the same seed and index.
    assert scs[0].obstacles != campaign.generate_scenario(SEED, 0).obstacles
    assert campaign.generate_stress(3, SEED)[2].obstacles == scs[2].obstacles  # whatever n


def test_saved_scenarios_replay_bit_identically():
    scs = [*campaign.generate_stress(4, SEED), *campaign.generate(2, SEED)]
    kinds = {type(o.motion) for sc in scs for o in sc.obstacles}
    assert kinds == {Static, Linear, Circle}
    text = json.dumps([campaign.scenario_to_dict(sc) for sc in scs])
    loaded = [campaign.scenario_from_dict(d) for d in json.loads(text)]
    for a, b in zip(scs, loaded, strict=True):
        assert a.obstacles == b.obstacles and a.goal.yaw_rad == b.goal.yaw_rad
        np.testing.assert_array_equal(a.start.pos_ned_m, b.start.pos_ned_m)
        np.testing.assert_array_equal(a.goal.pos_ned_m, b.goal.pos_ned_m)
    for plant in ("lagged", "kinematic"):
        for a, b in zip(scs[:3], loaded[:3], strict=True):
            # Dataclass equality of the summaries: every float to the last bit.
            assert campaign.run_one(a, "default", plant) == campaign.run_one(b, "default", plant)


# -- the escape oracle ----------------------------------------------------------------------


class _Constant:
    """A law that holds one setpoint (to fly the oracle's manoeuvre in the simulator)."""

    name = "constant"

    def __init__(self, u):
        self.u = np.asarray(u, dtype=np.float64)

    def initial_memory(self, state, goal):
        return None

    def step(self, memory, state, obstacles, goal, dt_s):
        from companion.types import ControlOutput, Diagnostics, VelocityCommand

        return ControlOutput(VelocityCommand(self.u, 0.0), Diagnostics(np.nan, np.zeros(0))), None


def _state(pos):
    from companion.types import VehicleState

    return VehicleState(np.asarray(pos, dtype=np.float64), np.zeros(3), 0.0)


def test_sphere_directions_cover_the_sphere_evenly():
    d = escape.sphere_directions(1000)
    np.testing.assert_allclose(np.linalg.norm(d, axis=1), 1.0)
    # Every direction of a fine random sample is within ~5 degrees of a lattice point.
    probe = np.random.default_rng(0).normal(size=(2000, 3))
    probe /= np.linalg.norm(probe, axis=1)[:, None]
    worst = float(np.degrees(np.arccos(np.max(probe @ d.T, axis=1))).max())
    assert worst < 5.0


def test_oracle_finds_no_escape_from_a_wall_arriving_at_the_vehicles_speed():
    # A 5 m sphere 1 m away closing at 3 m/s. The lagged vehicle needs 0.6 s to reach 1.8 m/s
    # and loses 1.26 m meanwhile: no escape. The kinematic one flees at 3 m/s at once and keeps
    # its 1 m (straight back, and only the directions close enough to it).
    wall = ScriptedObstacle("wall", 5.0, Linear((6.0, 0.0, 0.0), (-3.0, 0.0, 0.0)))
    start = _state((0.0, 0.0, 0.0))
    v = escape.escape_oracle(start, [wall], campaign.PLANTS["lagged"], max_speed_m_s=3.0)
    assert not v.avoidable and v.escapes == 0 and v.best_clearance_m < 0.0
    v = escape.escape_oracle(start, [wall], campaign.PLANTS["kinematic"], max_speed_m_s=3.0)
    assert v.avoidable and v.best_direction is not None and v.best_direction[0] < -0.99
    assert 0.0 < v.best_clearance_m <= 1.0 and v.escapes < v.manoeuvres / 2


def test_oracle_escape_is_confirmed_by_the_simulator():
    # A sphere crossing at 2.5 m/s; only some directions escape; the best one, flown by the
    # simulator on the same plant, keeps the clearance the oracle computed.
    obst = [
        ScriptedObstacle("a", 1.0, Linear((3.0, -6.0, 0.0), (0.0, 2.5, 0.0))),
        ScriptedObstacle("b", 0.8, Static((4.0, 0.5, 0.0))),
    ]
    for name in ("lagged", "kinematic"):
        plant = campaign.PLANTS[name]
        v = escape.escape_oracle(
            _state((0.0, 0.0, 0.0)), obst, plant, max_speed_m_s=3.0, horizon_s=10.0
        )
        assert v.avoidable and 0 < v.escapes < v.manoeuvres and v.best_direction is not None
        u = 3.0 * np.array(v.best_direction)
        cfg = SimConfig(plant=plant, max_duration_s=10.0, record=False)
        res = simulate(_Constant(u), _state((0.0, 0.0, 0.0)), Goal(np.zeros(3)), obst, cfg)
        assert res.summary.collisions == 0
        assert abs(res.summary.min_clearance_m - v.best_clearance_m) < 1e-9


def test_oracle_without_obstacles_lets_every_manoeuvre_escape():
    v = escape.escape_oracle(
        _state((0.0, 0.0, 0.0)), [], campaign.PLANTS["lagged"], max_speed_m_s=3.0, directions=50
    )
    assert v.avoidable and v.escapes == v.manoeuvres == 51


# -- the default law's obstacle-acceleration estimate -----------------------------------------


def test_default_law_estimates_obstacle_acceleration_from_velocity_differences():
    from companion.control.safety import DefaultLaw, FilterMemory, SafetyParams
    from companion.types import Obstacles

    law = DefaultLaw(safety=SafetyParams(obstacle_accel_filter_s=0.1), backend="python")
    state = _state((0.0, 0.0, 0.0))
    goal = Goal(np.array([10.0, 0.0, 0.0]))

    def obs(vx, ids=("a",)):
        return Obstacles(np.array([[5.0, 0.0, 0.0]]), np.array([[vx, 0.0, 0.0]]), np.ones(1), ids)

    mem = law.initial_memory(state, goal)
    assert isinstance(mem, FilterMemory) and mem.acc == ()
    _, mem = law.step(mem, state, obs(0.0), goal, 0.02)
    assert mem.acc == ()  # first sight: no estimate
    _, mem = law.step(mem, state, obs(-0.1), goal, 0.02)
    # The first difference starts the filter: raw -5 m/s^2.
    np.testing.assert_allclose(mem.acc, (-5.0, 0.0, 0.0), rtol=1e-12)
    _, mem = law.step(mem, state, obs(-0.2), goal, 0.02)
    # The next, raw -5 again, through the first-order filter (0.02 / 0.1 of the way): -5.
    np.testing.assert_allclose(mem.acc, (-5.0, 0.0, 0.0), rtol=1e-12)
    _, mem = law.step(mem, state, obs(-0.2), goal, 0.02)
    # Raw 0: a fifth of the way from -5 to 0.
    np.testing.assert_allclose(mem.acc, (-4.0, 0.0, 0.0), rtol=1e-12)
    _, mem = law.step(mem, state, obs(-1.0), goal, 0.02)  # raw -45: clipped to 10 m/s^2
    assert np.linalg.norm(mem.acc) <= 10.0 + 1e-12
    _, mem2 = law.step(mem, state, obs(-1.0, ("b",)), goal, 0.02)
    assert mem2.acc == ()  # another obstacle: no history
    # The estimate moves the command: an obstacle accelerating toward the vehicle pushes harder.
    near = Obstacles(np.array([[1.6, 0.0, 0.0]]), np.array([[-1.0, 0.0, 0.0]]), np.ones(1), ("a",))
    with_acc = FilterMemory(False, ("a",), (-0.9, 0.0, 0.0), (-8.0, 0.0, 0.0))
    still = FilterMemory(False, ("a",), (-1.0, 0.0, 0.0), (0.0, 0.0, 0.0))
    u_acc = law.step(with_acc, state, near, goal, 0.02)[0].command.vel_ned_m_s
    u_still = law.step(still, state, near, goal, 0.02)[0].command.vel_ned_m_s
    assert u_acc[0] < u_still[0] - 0.1


def test_a_fast_circling_obstacle_hits_the_constant_velocity_filter_but_not_the_default():
    # Stress scenario 30 of seed 0: one sphere circling at 2.9 m/s on a 1.07 m circle
    # (7.9 m/s^2 centripetal) across the path, lagged plant. The escape oracle has an escape.
    from companion.control.safety import DefaultLaw, SafetyParams

    sc = campaign.generate_stress_scenario(0, 30)
    cfg = campaign.sim_config("lagged")
    lim = campaign.CAMPAIGN_LIMITS
    # Constant-velocity rows, and no evasion backup (which would hide what the estimate does).
    blind = DefaultLaw(None, SafetyParams(obstacle_accel_max_m_s2=0.0, evade=False), lim)
    res = simulate(blind, sc.start, sc.goal, sc.obstacles, cfg).summary
    assert res.collisions == 1 and res.min_clearance_m < -0.1
    assert campaign.is_avoidable(sc, "lagged")
    res = simulate(DefaultLaw(None, None, lim), sc.start, sc.goal, sc.obstacles, cfg).summary
    assert res.collisions == 0 and res.min_clearance_m > 0.5


def test_turn_factor_matches_the_circle_at_the_horizon():
    import math

    from companion.control.kernel import turn_factor as tf

    def turn_factor(a, v, horizon):
        return tf(*a, *v, horizon)

    # A straight-line acceleration, or an obstacle too slow to turn: all of it.
    assert turn_factor((2.0, 0.0, 0.0), (1.0, 0.0, 0.0), 1.3) == 1.0
    assert turn_factor((0.0, 5.0, 0.0), (1e-4, 0.0, 0.0), 1.3) == 1.0
    # 3 m/s on a 1.5 m circle: w = 2 rad/s, x = w T = 2.6 (under half a turn). The scaled
    # prediction is exactly as far off the straight line at T as the circle.
    v, w, horizon = 3.0, 2.0, 1.3
    f = turn_factor((0.0, v * w, 0.0), (v, 0.0, 0.0), horizon)
    circle = (v / w) * (1.0 - math.cos(w * horizon))
    assert math.isclose(f * 0.5 * v * w * horizon**2, circle, rel_tol=1e-12)
    # Beyond half a turn: as far as the circle ever gets (2 r), continuous at x = pi.
    f_far = turn_factor((0.0, v * w, 0.0), (v, 0.0, 0.0), 3.0)
    assert math.isclose(f_far * 0.5 * v * w * 3.0**2, 2.0 * v / w, rel_tol=1e-12)
    t_half = math.pi / w
    below = turn_factor((0.0, v * w, 0.0), (v, 0.0, 0.0), t_half * (1 - 1e-9))
    above = turn_factor((0.0, v * w, 0.0), (v, 0.0, 0.0), t_half * (1 + 1e-9))
    assert math.isclose(below, 4.0 / math.pi**2, rel_tol=1e-6)
    assert math.isclose(above, 4.0 / math.pi**2, rel_tol=1e-6)
    # Only the part across the velocity turns it.
    assert turn_factor((1.0, v * w, 0.0), (v, 0.0, 0.0), horizon) == f


def test_the_turn_factor_lets_the_default_reach_past_a_fast_circling_sphere():
    # Stress scenario 30 of seed 0 (lagged): with the raw second-order prediction
    # (obstacle_accel_horizon_s = 0) the rows hold the vehicle more than 1.5 m off the circling
    # sphere for the whole 45 s, the goal never reached although the sphere never comes
    # within 1.4 m of it; the default (T = 1.3 s) reaches it, without contact.
    sc = campaign.generate_stress_scenario(0, 30)
    res = campaign.run_one(sc, "default_raw", "lagged").summary
    assert not res.reached and res.collisions == 0 and res.min_clearance_m > 1.5
    res = campaign.run_one(sc, "default", "lagged").summary
    assert res.reached and res.collisions == 0 and res.min_clearance_m > 0.5


def test_contact_horizon_is_the_time_to_contact_when_sooner():
    from companion.control.kernel import contact_horizon

    # Receding or moving across: the full horizon.
    assert contact_horizon(2.0, 0.0, 0.0, 1.0, 0.0, 0.0, 1.5, 2.0) == 2.0
    assert contact_horizon(2.0, 0.0, 0.0, 0.0, 3.0, 0.0, 1.5, 2.0) == 2.0
    # Closing at 3 m/s (the vehicle's 1 m/s toward it, its 2 m/s toward the vehicle), 1.5 m
    # out: 0.5 s; from 9 m out the horizon is the sooner.
    assert contact_horizon(2.0, 0.0, 0.0, -3.0, 0.0, 0.0, 1.5, 2.0) == 0.5
    assert contact_horizon(9.5, 0.0, 0.0, -3.0, 0.0, 0.0, 9.0, 2.0) == 2.0
    # Only the closing part of the relative velocity counts; inside the zone: 0 (all of it).
    assert contact_horizon(0.0, 2.0, 0.0, 5.0, -3.0, 0.0, 1.5, 2.0) == 0.5
    assert contact_horizon(0.5, 0.0, 0.0, 1.0, 0.0, 0.0, -0.1, 2.0) == 0.0


def test_the_time_to_contact_keeps_a_fast_sphere_turning_toward_the_vehicle_out():
    # Stress seed 1, scenario 263 (lagged): a sphere circling at 2.9 m/s on a 1.2 m circle
    # closes on the vehicle while its acceleration (7 m/s^2) points at it. On a fixed horizon
    # the turn factor keeps 0.4 of it in the row, which wakes ~1 s late; the lagged vehicle
    # then cannot open the gap (the previous default, T = 1.3 s: 21 mm deep; T = 2 s: 0.3 m).
    # Shortened to the time to contact (the default), no contact and the goal reached.
    from companion.control.registry import build_law
    from companion.control.safety import SafetyParams

    sc = campaign.generate_stress_scenario(1, 263)
    res = campaign.run_one(sc, "default_fixed_t", "lagged").summary
    assert res.collisions == 1 and res.min_clearance_m < -0.01
    # The default's T, fixed; no evasion backup (it would hide what the horizon does).
    fixed = SafetyParams(obstacle_accel_contact_horizon=False, evade=False)
    law = build_law("default", campaign.CAMPAIGN_LIMITS, safety=fixed)
    cfg = campaign.sim_config("lagged")
    res = simulate(law, sc.start, sc.goal, sc.obstacles, cfg).summary
    assert res.collisions == 1 and res.min_clearance_m < -0.1
    res = campaign.run_one(sc, "default", "lagged").summary
    assert res.reached and res.collisions == 0 and res.min_clearance_m > 0.4
