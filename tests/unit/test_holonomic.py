"""Holonomic Cartesian BLF law: oracle tests against finite differences and limiting cases."""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from companion.control import kernel
from companion.control.base import MAX_ABS_INPUT, VehicleLimits
from companion.control.holonomic import HolonomicBLF, HolonomicMemory, HolonomicParams
from companion.scenario import Linear, ScriptedObstacle, Static
from companion.sim import KinematicPlant, SimConfig, simulate
from companion.types import Goal, Obstacles, VehicleState, vec3

FAST = VehicleLimits(max_speed_m_s=100.0, max_yaw_rate_rad_s=100.0)


def _obstacles(pos, vel, radius) -> Obstacles:
    return Obstacles(
        np.array(pos, dtype=float).reshape(-1, 3),
        np.array(vel, dtype=float).reshape(-1, 3),
        np.array(radius, dtype=float),
        tuple(f"o{i}" for i in range(len(radius))),
    )


DEFAULT = HolonomicParams()


class Field:
    """The BLF field at one point, from the kernel's `blf_field` (plain Python)."""

    def __init__(self, p, g, obs: Obstacles, params: HolonomicParams) -> None:
        prm = kernel.pack_params(
            params, law_vmax_m_s=3.0, law_rmax_rad_s=1.5, max_abs_input=MAX_ABS_INPUT
        ).tolist()
        h = [0.0] * obs.count
        v1, gx, gy, gz, _, _, _, s_obst, floored, deepest = kernel.blf_field(
            list(map(float, p)), list(map(float, g)), obs.pos_ned_m.ravel().tolist(),
            obs.vel_ned_m_s.ravel().tolist(), obs.radius_m.tolist(), prm, h,
        )  # fmt: skip
        self.v1, self.grad, self.s_obst = v1, (gx, gy, gz), s_obst
        self.h, self.floored, self.deepest = h, floored, deepest


def _field(p, g, obs: Obstacles, params=DEFAULT) -> Field:
    return Field(p, g, obs, params)


def _state(p, yaw=0.0) -> VehicleState:
    return VehicleState(np.array(p, dtype=float), np.zeros(3), yaw)


def _random_obstacles(rng, m, goal, p):
    pos, rad = [], []
    while len(rad) < m:
        o = rng.uniform(-6, 6, size=3)
        r = rng.uniform(0.3, 1.0)
        if np.linalg.norm(o - p) > r + 0.2 and np.linalg.norm(o - goal) > r + 0.2:
            pos.append(o)
            rad.append(r)
    return _obstacles(pos, rng.uniform(-0.6, 0.6, size=(m, 3)), rad)


def test_without_obstacles_the_command_points_at_the_goal_with_the_tanh_profile():
    prm = HolonomicParams()
    law = HolonomicBLF(prm, FAST)
    p, g = np.array([3.0, -4.0, 1.0]), np.array([0.0, 0.0, -1.0])
    out, _ = law.step(HolonomicMemory(), _state(p), Obstacles.empty(), Goal(g), 0.02)
    d = float(np.linalg.norm(g - p))
    expected = (
        (g - p) / d * prm.speed_gain * prm.cruise_speed_m_s * math.tanh(d / prm.slow_radius_m)
    )
    np.testing.assert_allclose(out.command.vel_ned_m_s, expected, rtol=1e-12)
    assert out.diagnostics.phase == "navigate"
    np.testing.assert_allclose(out.diagnostics.v1, prm.c1 * d * d)


def test_the_command_is_clipped_to_the_vehicle_speed_limit():
    law = HolonomicBLF(HolonomicParams(cruise_speed_m_s=5.0), VehicleLimits(max_speed_m_s=1.0))
    out, _ = law.step(
        HolonomicMemory(), _state([50, 0, 0]), Obstacles.empty(), Goal(vec3(0, 0, 0)), 0.02
    )
    assert np.linalg.norm(out.command.vel_ned_m_s) == pytest.approx(1.0)
    assert "speed" in out.diagnostics.limits_active


def test_gradient_and_obstacle_rate_match_finite_differences():
    rng = np.random.default_rng(3)
    prm = HolonomicParams()
    eps = 1e-6
    for _ in range(20):
        g = rng.uniform(-1, 1, size=3)
        p = rng.uniform(-5, 5, size=3)
        obs = _random_obstacles(rng, 3, g, p)
        f = _field(p, g, obs, prm)
        fd = np.zeros(3)
        for k in range(3):
            dp = np.zeros(3)
            dp[k] = eps
            fd[k] = (_field(p + dp, g, obs, prm).v1 - _field(p - dp, g, obs, prm).v1) / (2 * eps)
        np.testing.assert_allclose(f.grad, fd, rtol=1e-5, atol=1e-6)
        # S = dV/dt caused by obstacle motion: move the obstacles along eta for +-eps seconds.
        ahead = _obstacles(obs.pos_ned_m + eps * obs.vel_ned_m_s, obs.vel_ned_m_s, obs.radius_m)
        behind = _obstacles(obs.pos_ned_m - eps * obs.vel_ned_m_s, obs.vel_ned_m_s, obs.radius_m)
        s_fd = (_field(p, g, ahead, prm).v1 - _field(p, g, behind, prm).v1) / (2 * eps)
        np.testing.assert_allclose(f.s_obst, s_fd, rtol=1e-5, atol=1e-6)


def test_floored_goal_clearance_gradient_matches_finite_differences():
    # An obstacle 0.3 m from the goal uses the floor: its hg no longer depends on its position.
    prm = HolonomicParams()
    g = np.zeros(3)
    obs = _obstacles([[0.0, 1.0, 0.0]], [[0.2, -0.3, 0.1]], [0.7])
    p = np.array([2.0, -1.0, 0.5])
    f = _field(p, g, obs, prm)
    assert f.floored
    eps = 1e-6
    ahead = _obstacles(obs.pos_ned_m + eps * obs.vel_ned_m_s, obs.vel_ned_m_s, obs.radius_m)
    behind = _obstacles(obs.pos_ned_m - eps * obs.vel_ned_m_s, obs.vel_ned_m_s, obs.radius_m)
    s_fd = (_field(p, g, ahead, prm).v1 - _field(p, g, behind, prm).v1) / (2 * eps)
    np.testing.assert_allclose(f.s_obst, s_fd, rtol=1e-5)


def test_closed_loop_decrease_of_v_does_not_depend_on_obstacle_motion():
    # dV/dt = grad . u + S must equal -k vbar |grad| (compensation unclipped, no speed clip).
    rng = np.random.default_rng(5)
    prm = HolonomicParams(max_compensation_m_s=1e9)
    law = HolonomicBLF(prm, FAST)
    for _ in range(20):
        g = np.zeros(3)
        p = rng.uniform(-5, 5, size=3)
        obs = _random_obstacles(rng, 2, g, p)
        out, _ = law.step(HolonomicMemory(), _state(p), obs, Goal(g), 0.02)
        f = _field(p, g, obs, prm)
        grad = np.array(f.grad)
        s = float(np.linalg.norm(grad))
        vbar = prm.cruise_speed_m_s * math.tanh(s / (2 * prm.c1 * prm.slow_radius_m))
        vdot = float(grad @ out.command.vel_ned_m_s) + f.s_obst
        np.testing.assert_allclose(vdot, -prm.speed_gain * vbar * s, rtol=1e-9, atol=1e-9)


def test_the_deepest_zone_is_the_most_penetrated_one():
    obs = _obstacles([[0, 0, 0], [0.5, 0, 0]], np.zeros((2, 3)), [1.0, 1.0])
    p = np.array([0.4, 0.0, 0.0])
    f = _field(p, np.array([5.0, 0, 0]), obs)
    assert f.deepest == 1  # h/R^2: -0.84 in zone 0, -0.99 in zone 1
    np.testing.assert_allclose(f.h, [0.16 - 1.0, 0.01 - 1.0])


def test_inside_a_zone_the_law_escapes_away_from_the_centre():
    law = HolonomicBLF()
    obs = _obstacles([[0.0, 0.0, 0.0]], [[0.1, 0.0, 0.0]], [1.0])
    out, _ = law.step(HolonomicMemory(), _state([0.0, 0.5, 0.0]), obs, Goal(vec3(5, 0, 0)), 0.02)
    assert out.diagnostics.phase == "escape"
    u = out.command.vel_ned_m_s
    np.testing.assert_allclose(u, [0.1, HolonomicParams().escape_speed_m_s, 0.0])


def test_at_the_exact_centre_the_escape_is_finite_and_heads_for_the_goal():
    law = HolonomicBLF()
    obs = _obstacles([[1.0, 1.0, 1.0]], [[0.0, 0.0, 0.0]], [1.0])
    out, _ = law.step(HolonomicMemory(), _state([1.0, 1.0, 1.0]), obs, Goal(vec3(1, 4, 1)), 0.02)
    assert out.diagnostics.phase == "escape"
    np.testing.assert_allclose(out.command.vel_ned_m_s, [0.0, 1.0, 0.0])
    out, _ = law.step(HolonomicMemory(), _state([1.0, 1.0, 1.0]), obs, Goal(vec3(1, 1, 1)), 0.02)
    assert np.isfinite(out.command.vel_ned_m_s).all()


@pytest.mark.parametrize("bad", ["pos", "vel", "yaw", "goal", "obstacle", "radius"])
def test_non_finite_or_invalid_input_gives_hover(bad):
    p, v, yaw = np.array([1.0, 2, 3]), np.zeros(3), 0.0
    g = np.zeros(3)
    opos, ovel, rad = np.array([[5.0, 5, 5]]), np.zeros((1, 3)), np.array([0.5])
    if bad == "pos":
        p[1] = math.nan
    elif bad == "vel":
        v[0] = math.inf
    elif bad == "yaw":
        yaw = math.nan
    elif bad == "goal":
        g[2] = -math.inf
    elif bad == "obstacle":
        ovel[0, 1] = math.nan
    else:
        rad[0] = -1.0
    law = HolonomicBLF()
    out, mem = law.step(
        HolonomicMemory(), VehicleState(p, v, yaw), Obstacles(opos, ovel, rad), Goal(g), 0.02
    )
    assert out.diagnostics.phase == "invalid_input"
    assert not out.command.vel_ned_m_s.any()
    assert out.command.yaw_rate_rad_s == 0.0
    assert mem == HolonomicMemory()


def test_goal_covered_by_a_zone_is_defined_and_the_vehicle_waits_outside():
    law = HolonomicBLF()
    obs = [ScriptedObstacle("o", 1.0, Static((0.0, 0.3, 0.0)))]
    out, _ = law.step(
        HolonomicMemory(),
        _state([5, 0, 0]),
        _obstacles([[0.0, 0.3, 0.0]], [[0, 0, 0]], [1.0]),
        Goal(vec3(0, 0, 0)),
        0.02,
    )
    assert out.diagnostics.phase == "goal_yield"
    assert np.isfinite(out.command.vel_ned_m_s).all()
    res = simulate(law, _state([5, 0, 0]), Goal(vec3(0, 0, 0)), obs, SimConfig(max_duration_s=20))
    assert res.summary.collisions == 0
    assert not res.summary.reached
    # It settles close to the zone boundary, on the goal side.
    assert res.summary.final_distance_m < 2.0
    assert res.series is not None
    assert np.linalg.norm(res.series.vel_ned_m_s[-1]) < 0.05


def test_holding_vehicle_yields_to_an_obstacle_crossing_the_goal_and_returns():
    law = HolonomicBLF()
    start = _state([0.05, 0.0, 0.0])
    obs = [ScriptedObstacle("o", 0.6, Linear((0.0, -6.0, 0.0), (0.0, 0.5, 0.0)))]
    res = simulate(
        law, start, Goal(vec3(0, 0, 0)), obs, SimConfig(max_duration_s=30.0, hold_s=30.0)
    )
    assert res.series is not None
    assert res.summary.collisions == 0
    assert "goal_yield" in res.series.phase
    # Pushed off the goal while the obstacle passes, back at the goal afterwards.
    dist = np.linalg.norm(res.series.pos_ned_m, axis=1)
    assert dist.max() > 0.5
    assert dist[-1] < 0.05


def test_capture_turns_the_nose_to_the_goal_yaw_with_hysteresis():
    prm = HolonomicParams()
    law = HolonomicBLF(prm)
    goal = Goal(vec3(0, 0, 0), yaw_rad=1.0)
    out, mem = law.step(
        HolonomicMemory(), _state([0.1, 0, 0], yaw=0.0), Obstacles.empty(), goal, 0.02
    )
    assert mem.captured and out.diagnostics.phase == "captured"
    assert out.command.yaw_rate_rad_s == pytest.approx(min(prm.yaw_gain_per_s, 1.5))
    # Between capture and release radius: still captured; beyond release: navigating again.
    _, mem = law.step(mem, _state([0.25, 0, 0]), Obstacles.empty(), goal, 0.02)
    assert mem.captured
    _, mem = law.step(mem, _state([0.35, 0, 0]), Obstacles.empty(), goal, 0.02)
    assert not mem.captured


def test_nose_follows_the_travel_direction_when_moving_fast():
    law = HolonomicBLF()
    out, _ = law.step(
        HolonomicMemory(),
        _state([0, -10, 0], yaw=0.0),
        Obstacles.empty(),
        Goal(vec3(0, 0, 0), yaw_rad=-2.0),
        0.02,
    )
    # Travel is East (+pi/2): positive yaw rate, clipped to the limit.
    assert out.command.yaw_rate_rad_s == pytest.approx(VehicleLimits().max_yaw_rate_rad_s)


def test_no_obstacles_kinematic_flight_goes_straight_to_the_goal():
    law = HolonomicBLF()
    start, goal = _state([-6, 4, -2]), Goal(vec3(1, 1, -3))
    res = simulate(law, start, goal, [], SimConfig(plant=KinematicPlant()))
    assert res.summary.reached
    assert res.series is not None
    d = goal.pos_ned_m - start.pos_ned_m
    rel = res.series.pos_ned_m - start.pos_ned_m
    lateral = np.linalg.norm(np.cross(rel, d / np.linalg.norm(d)), axis=1)
    assert lateral.max() < 1e-9


def test_params_reject_nonsense():
    with pytest.raises(ValueError, match="c1"):
        HolonomicParams(c1=0.0)
    with pytest.raises(ValueError, match="release"):
        HolonomicParams(capture_radius_m=0.5, release_radius_m=0.1)


finite = st.floats(min_value=-1e4, max_value=1e4, allow_nan=False, allow_infinity=False)
vec = st.tuples(finite, finite, finite)


@settings(max_examples=300, deadline=None)
@given(
    p=vec,
    g=vec,
    yaw=st.floats(-100, 100),
    obst=st.lists(
        st.tuples(vec, st.tuples(*(st.floats(-5, 5),) * 3), st.floats(0.0, 50.0)),
        max_size=6,
    ),
    near=st.booleans(),
)
def test_command_is_always_finite_and_within_limits(p, g, yaw, obst, near):
    pos = np.array(p)
    if near and obst:
        # Put the first obstacle right at the vehicle or goal to hit the edge cases.
        obst[0] = (p if len(obst) % 2 else g, obst[0][1], obst[0][2])
    obs = _obstacles([o[0] for o in obst], [o[1] for o in obst], [o[2] for o in obst])
    lim = VehicleLimits()
    law = HolonomicBLF(HolonomicParams(), lim)
    out, _ = law.step(
        HolonomicMemory(), VehicleState(pos, np.zeros(3), yaw), obs, Goal(np.array(g)), 0.02
    )
    u = out.command.vel_ned_m_s
    assert np.isfinite(u).all() and math.isfinite(out.command.yaw_rate_rad_s)
    assert np.linalg.norm(u) <= lim.max_speed_m_s + 1e-9
    assert abs(out.command.yaw_rate_rad_s) <= lim.max_yaw_rate_rad_s + 1e-12


@pytest.mark.parametrize("with_filter", [False, True])
def test_exact_head_on_obstacle_is_passed_by_the_saddle_side_step(with_filter):
    # Obstacle exactly on the start-goal line, coming head-on: without the side-step the
    # gradient flow only retreats along the line (a saddle of V) and chatters into the zone.
    from companion.control.safety import DefaultLaw

    law = DefaultLaw() if with_filter else HolonomicBLF()
    obs = [ScriptedObstacle("o", 0.8, Linear((-3.0, 0.0, 0.0), (-0.6, 0.0, 0.0)))]
    res = simulate(law, _state([-8, 0, 0]), Goal(vec3(0, 0, 0)), obs, SimConfig(max_duration_s=30))
    assert res.summary.collisions == 0
    assert res.summary.reached
    assert res.series is not None
    assert any("saddle" in lim for lim in res.series.limits_active)
    side = HolonomicBLF(HolonomicParams(saddle_side_speed_m_s=0.0))
    stuck = simulate(
        side, _state([-8, 0, 0]), Goal(vec3(0, 0, 0)), obs, SimConfig(max_duration_s=30)
    )
    assert not stuck.summary.reached


@pytest.mark.parametrize("law_name", ["holonomic", "default"])
@pytest.mark.parametrize("m", [0, 2, 40])
@pytest.mark.parametrize("where", ["position", "velocity", "goal", "obstacle"])
def test_huge_finite_inputs_give_a_hover_not_an_exception(law_name: str, m: int, where: str):
    # |x| ~ 1e300 is finite, but its square overflows: the law must refuse it like NaN.
    from companion.control.registry import build_law

    huge = 1e300
    law = build_law(law_name)
    pos = vec3(huge, 0.0, -5.0) if where == "position" else vec3(0.0, 0.0, -5.0)
    vel = vec3(0.0, huge, 0.0) if where == "velocity" else vec3(0.0, 0.0, 0.0)
    goal = Goal(vec3(huge, 1.0, -5.0) if where == "goal" else vec3(10.0, 0.0, -5.0), 0.0)
    o_pos = np.tile([5.0, 3.0, -5.0], (m, 1)) + np.arange(m)[:, None]
    if where == "obstacle" and m:
        o_pos[0, 1] = huge
    obstacles = (
        Obstacles(o_pos, np.zeros((m, 3)), np.full(m, 0.5), tuple(f"o{i}" for i in range(m)))
        if m else Obstacles.empty()
    )  # fmt: skip
    state = VehicleState(pos, vel, 0.0)
    memory = law.initial_memory(state, goal)
    out, _ = law.step(memory, state, obstacles, goal, 0.02)
    if where == "obstacle" and not m:
        return  # nothing huge was given
    assert out.diagnostics.phase == "invalid_input"
    assert np.all(np.isfinite(out.command.vel_ned_m_s))
    np.testing.assert_array_equal(out.command.vel_ned_m_s, 0.0)


@pytest.mark.parametrize("backend", ["python", "auto"])
def test_zero_radius_obstacle_on_the_goal_without_margin_is_finite(backend: str) -> None:
    # Found by the kernel's hypothesis test: the goal clearance hg is exactly 0 here, and the
    # law divided by it (ZeroDivisionError) before hg <= 0 took the "no barrier" branch.
    law = HolonomicBLF(HolonomicParams(goal_margin_m=0.0), backend=backend)
    goal = Goal(vec3(1.0, 0.0, 0.0))
    state = VehicleState(vec3(0.0, 0.0, 0.0), vec3(0.0, 0.0, 0.0), 0.0)
    obs = Obstacles(np.array([[1.0, 0.0, 0.0]] * 2), np.zeros((2, 3)), np.zeros(2))
    out, _ = law.step(law.initial_memory(state, goal), state, obs, goal, 0.02)
    assert out.diagnostics.phase == "navigate"
    assert out.command.vel_ned_m_s[0] > 0.1 and np.isfinite(out.command.vel_ned_m_s).all()
