"""Lag-aware CBF safety filter: half-space algebra, limits, and the head-on case it exists for."""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from companion.control import kernel
from companion.control.base import VehicleLimits
from companion.control.holonomic import HolonomicBLF, HolonomicParams
from companion.control.safety import DefaultLaw, SafetyFilter, SafetyParams
from companion.scenario import Linear, ScriptedObstacle, Static
from companion.sim import KinematicPlant, LaggedPlant, SimConfig, simulate
from companion.types import (
    ControlOutput,
    Diagnostics,
    Goal,
    Obstacles,
    VehicleState,
    VelocityCommand,
    vec3,
)


class ConstantLaw:
    """A fake inner law that always commands the same velocity and yaw rate."""

    name = "constant"

    def __init__(self, u, yaw_rate=0.0, phase="navigate"):
        self.u = np.array(u, dtype=float)
        self.yaw_rate = yaw_rate
        self.phase = phase

    def initial_memory(self, state, goal):
        return 0

    def step(self, memory, state, obstacles, goal, dt_s):
        out = ControlOutput(
            VelocityCommand(self.u.copy(), self.yaw_rate),
            Diagnostics(v1=1.0, h=np.zeros(obstacles.count), phase=self.phase),
        )
        return out, memory + 1


def _obs(pos, vel, radius) -> Obstacles:
    return Obstacles(
        np.array(pos, dtype=float).reshape(-1, 3),
        np.array(vel, dtype=float).reshape(-1, 3),
        np.array(radius, dtype=float),
    )


def _cbf_residual(p, vel, u, o, eta, r, tau, g1=1.0, g2=2.0, alpha=None):
    """d(psi1)/dt + g2 psi1 for the first-order velocity model (>= 0 means satisfied).

    ``alpha``: the obstacle's acceleration (zero if None).
    """
    n, w = p - o, vel - eta
    h = n @ n - r * r
    a = (u - vel) / tau - (np.zeros(3) if alpha is None else alpha)
    psi1 = 2 * n @ w + g1 * h
    dpsi1 = 2 * w @ w + 2 * n @ a + g1 * 2 * n @ w
    return dpsi1 + g2 * psi1


def test_head_on_the_raw_law_hits_on_the_lagged_plant_and_the_filter_does_not():
    # A 0.8 m sphere coming straight at the vehicle on the start-goal line at 0.6 m/s.
    start = VehicleState(vec3(-8.0, 0.0, 0.0), np.zeros(3), 0.0)
    goal = Goal(vec3(0.0, 0.0, 0.0))
    obstacles = [ScriptedObstacle("o", 0.8, Linear((-3.0, 0.0, 0.0), (-0.6, 0.0, 0.0)))]
    cfg = SimConfig(plant=LaggedPlant(), max_duration_s=30.0)
    raw = simulate(HolonomicBLF(), start, goal, obstacles, cfg)
    safe = simulate(DefaultLaw(), start, goal, obstacles, cfg)
    assert raw.summary.collisions == 1
    assert safe.summary.collisions == 0
    assert safe.summary.min_clearance_m > 0.05
    assert safe.summary.reached
    assert safe.series is not None
    assert any("cbf" in lim for lim in safe.series.limits_active)
    # h stays positive at every control tick, not only at the minimum.
    assert (safe.series.obstacle_clearance_m > 0).all()


def test_corrected_command_satisfies_every_half_space_it_can():
    rng = np.random.default_rng(2)
    lim = VehicleLimits(max_speed_m_s=1e6)
    for _ in range(50):
        p = rng.uniform(-3, 3, size=3)
        vel = rng.uniform(-2, 2, size=3)
        m = int(rng.integers(1, 4))
        o = rng.uniform(-3, 3, size=(m, 3))
        eta = rng.uniform(-0.6, 0.6, size=(m, 3))
        r = rng.uniform(0.3, 1.0, size=m)
        u0 = rng.uniform(-3, 3, size=3)
        f = SafetyFilter(ConstantLaw(u0), SafetyParams(sweeps=200), lim)
        out, _ = f.step(0, VehicleState(p, vel, 0.0), _obs(o, eta, r), Goal(np.zeros(3)), 0.02)
        u = out.command.vel_ned_m_s
        for i in range(m):
            res = _cbf_residual(p, vel, u, o[i], eta[i], r[i], lim.tau_s)
            assert res >= -1e-6 * (1 + abs(res))


def test_single_violated_half_space_is_projected_onto_its_boundary():
    p, vel = np.array([-2.0, 0.1, 0.0]), np.array([2.0, 0.0, 0.0])
    o, eta, r = np.zeros(3), np.zeros(3), 1.0
    f = SafetyFilter(ConstantLaw([2.0, 0.0, 0.0]), SafetyParams(), VehicleLimits())
    out, _ = f.step(0, VehicleState(p, vel, 0.0), _obs([o], [eta], [r]), Goal(np.zeros(3)), 0.02)
    assert "cbf" in out.diagnostics.limits_active
    u = out.command.vel_ned_m_s
    assert _cbf_residual(p, vel, u, o, eta, r, 0.4) == pytest.approx(0.0, abs=1e-9)
    # The correction is the smallest one: only along n.
    n = p - o
    du = u - np.array([2.0, 0.0, 0.0])
    np.testing.assert_allclose(np.cross(du, n), 0.0, atol=1e-12)


def test_far_obstacles_leave_the_command_untouched():
    inner = ConstantLaw([1.0, 0.5, 0.0], yaw_rate=0.2)
    f = SafetyFilter(inner)
    state = VehicleState(vec3(0, 0, 0), vec3(1.0, 0.5, 0.0), 0.0)
    out, mem = f.step(0, state, _obs([[20, 0, 0]], [[0, 0, 0]], [1.0]), Goal(vec3(5, 0, 0)), 0.02)
    np.testing.assert_array_equal(out.command.vel_ned_m_s, [1.0, 0.5, 0.0])
    assert out.diagnostics.limits_active == frozenset()
    assert mem == 1  # the inner law's memory is passed through


def test_speed_and_yaw_rate_are_clipped_and_reported():
    lim = VehicleLimits(max_speed_m_s=2.0, max_yaw_rate_rad_s=0.5)
    f = SafetyFilter(ConstantLaw([3.0, 4.0, 0.0], yaw_rate=-2.0), limits=lim)
    state = VehicleState(vec3(0, 0, 0), np.zeros(3), 0.0)
    out, _ = f.step(0, state, Obstacles.empty(), Goal(vec3(5, 0, 0)), 0.02)
    np.testing.assert_allclose(out.command.vel_ned_m_s, [1.2, 1.6, 0.0])
    assert out.command.yaw_rate_rad_s == -0.5
    assert {"speed", "yaw_rate"} <= out.diagnostics.limits_active


def test_optional_accel_clip_bounds_the_step_from_the_measured_velocity():
    lim = VehicleLimits(max_accel_m_s2=2.0, tau_s=0.5)
    f = SafetyFilter(ConstantLaw([3.0, 0.0, 0.0]), SafetyParams(clip_accel=True), lim)
    out, _ = f.step(
        0,
        VehicleState(vec3(0, 0, 0), np.zeros(3), 0.0),
        Obstacles.empty(),
        Goal(vec3(5, 0, 0)),
        0.02,
    )
    np.testing.assert_allclose(out.command.vel_ned_m_s, [1.0, 0.0, 0.0])
    assert "accel" in out.diagnostics.limits_active


def test_invalid_input_from_the_inner_law_passes_through():
    f = SafetyFilter(ConstantLaw([0.0, 0.0, 0.0], phase="invalid_input"))
    state = VehicleState(vec3(math.nan, 0, 0), np.zeros(3), 0.0)
    out, _ = f.step(0, state, Obstacles.empty(), Goal(vec3(5, 0, 0)), 0.02)
    assert out.diagnostics.phase == "invalid_input"
    assert not out.command.vel_ned_m_s.any()


def test_non_finite_measured_velocity_gives_hover():
    f = SafetyFilter(ConstantLaw([1.0, 0.0, 0.0]))
    state = VehicleState(vec3(0, 0, 0), vec3(math.nan, 0, 0), 0.0)
    out, _ = f.step(0, state, _obs([[2, 0, 0]], [[0, 0, 0]], [0.5]), Goal(vec3(5, 0, 0)), 0.02)
    assert out.diagnostics.phase == "invalid_input"
    assert not out.command.vel_ned_m_s.any()


def test_each_row_is_the_cbf_condition_itself():
    # n.u - b must be the CBF residual d(psi1)/dt + g2 psi1 scaled by tau / 2, for any u:
    # the rows are exactly the condition of the module docstring, not an approximation.
    rng = np.random.default_rng(9)
    tau, g1, g2 = 0.4, 1.0, 2.0
    prm = kernel.pack_filter(
        np.zeros(kernel.N_PARAMS), SafetyParams(g1_per_s=g1, g2_per_s=g2), sweeps=5,
        tau_s=tau, vmax_m_s=3.0, rmax_rad_s=1.5, max_accel_m_s2=3.0,
    ).tolist()  # fmt: skip
    for m in (1, 5, 40):
        p, vel = rng.uniform(-1, 1, size=3), rng.uniform(-2, 2, size=3)
        o = rng.uniform(-8, 8, size=(m, 3))
        eta = rng.uniform(-0.6, 0.6, size=(m, 3))
        alpha = rng.uniform(-5.0, 5.0, size=(m, 3))  # the obstacles' accelerations
        r = rng.uniform(0.3, 1.0, size=m)
        rows = [0.0] * (kernel.ROW * m)
        count = kernel.sphere_rows(
            p.tolist(),
            vel.tolist(),
            o.ravel().tolist(),
            eta.ravel().tolist(),
            alpha.ravel().tolist(),
            r.tolist(),
            prm,
            rows,
            0,
        )
        assert count == m
        kernel.lag_rows(rows, count, vel.tolist(), tau)
        table = np.array(rows).reshape(m, kernel.ROW)
        for _ in range(5):
            u = rng.uniform(-3, 3, size=3)
            for i in range(m):
                n, b = table[i, :3], table[i, 3]
                res = _cbf_residual(p, vel, u, o[i], eta[i], r[i], tau, g1, g2, alpha[i])
                np.testing.assert_allclose(n @ u - b, res * tau / 2, rtol=1e-9, atol=1e-9)
                np.testing.assert_array_equal(n, p - o[i])
                assert table[i, 4] == pytest.approx(float(n @ n))


def test_a_vehicle_at_a_centre_gets_no_row():
    rows = [0.0] * kernel.ROW
    prm = [0.0] * kernel.N_PARAMS
    assert kernel.sphere_rows([1.0, 2.0, 3.0], [0.0] * 3, [1.0, 2.0, 3.0], [0.0] * 3,
                              [0.0] * 3, [0.5], prm, rows, 0) == 0  # fmt: skip


def test_project_cyclic_reports_no_change_when_feasible():
    ux, uy, uz, changed = kernel.project_cyclic(1.0, 0.0, 0.0, [1.0, 0.0, 0.0, 0.5, 1.0], 1, 3)
    assert (ux, uy, uz) == (1.0, 0.0, 0.0) and not changed


def test_filter_behind_holonomic_law_holds_the_goal_while_an_obstacle_crosses_it_lagged():
    law = DefaultLaw()
    start = VehicleState(vec3(0.05, 0, 0), np.zeros(3), 0.0)
    obs = [ScriptedObstacle("o", 0.6, Linear((0.0, -6.0, 0.0), (0.0, 0.5, 0.0)))]
    cfg = SimConfig(plant=LaggedPlant(), max_duration_s=30.0, hold_s=30.0)
    res = simulate(law, start, Goal(vec3(0, 0, 0)), obs, cfg)
    assert res.summary.collisions == 0
    assert res.summary.final_distance_m < 0.05


def test_filter_on_kinematic_plant_in_static_clutter_keeps_clear():
    law = DefaultLaw()
    obs = [
        ScriptedObstacle("a", 0.8, Static((-4.0, 0.1, 0.0))),
        ScriptedObstacle("b", 0.5, Static((-2.0, -0.6, 0.2))),
    ]
    res = simulate(
        law,
        VehicleState(vec3(-8, 0, 0), np.zeros(3), 0.0),
        Goal(vec3(0, 0, 0)),
        obs,
        SimConfig(plant=KinematicPlant()),
    )
    assert res.summary.collisions == 0 and res.summary.reached


def test_params_reject_nonsense():
    with pytest.raises(ValueError, match="g1"):
        SafetyParams(g1_per_s=0.0)
    with pytest.raises(ValueError, match="sweeps"):
        SafetyParams(sweeps=0)


finite = st.floats(min_value=-1e3, max_value=1e3, allow_nan=False, allow_infinity=False)
vec = st.tuples(finite, finite, finite)


@settings(max_examples=200, deadline=None)
@given(
    p=vec,
    vel=st.tuples(*(st.floats(-5, 5),) * 3),
    obst=st.lists(
        st.tuples(vec, st.tuples(*(st.floats(-3, 3),) * 3), st.floats(0.0, 20.0)), max_size=5
    ),
    at_centre=st.booleans(),
)
def test_default_law_command_is_always_finite_and_within_limits(p, vel, obst, at_centre):
    if at_centre and obst:
        obst[0] = (p, obst[0][1], obst[0][2])
    lim = VehicleLimits()
    law = DefaultLaw(HolonomicParams(), SafetyParams(), lim)
    obs = _obs([o[0] for o in obst], [o[1] for o in obst], [o[2] for o in obst])
    state = VehicleState(np.array(p), np.array(vel), 0.3)
    out, _ = law.step(
        law.initial_memory(state, Goal(np.zeros(3))), state, obs, Goal(np.zeros(3)), 0.02
    )
    u = out.command.vel_ned_m_s
    assert np.isfinite(u).all() and math.isfinite(out.command.yaw_rate_rad_s)
    assert np.linalg.norm(u) <= lim.max_speed_m_s + 1e-9
    assert abs(out.command.yaw_rate_rad_s) <= lim.max_yaw_rate_rad_s
