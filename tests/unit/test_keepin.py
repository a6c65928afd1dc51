"""Keep-in limits (minimum height, geofence box or cylinder) in the default law's filter.

The geometry of `KeepIn`, the filter rows against the second-order barrier condition computed
from h alone (finite differences), and flights on both plants: nominal flight never crosses a
limit, a vehicle below the floor climbs to it, the limits hold while obstacles push toward them.
"""

from __future__ import annotations

import math

import numpy as np
import pytest

from companion.control import kernel
from companion.control.holonomic import HolonomicBLF
from companion.control.keepin import KeepIn, Plane
from companion.control.safety import DefaultLaw, SafetyParams
from companion.scenario import Linear, ScriptedObstacle, Static
from companion.sim import KinematicPlant, LaggedPlant, SimConfig, simulate
from companion.types import Goal, Obstacles, VehicleState, vec3

PLANTS = [KinematicPlant(), LaggedPlant()]


def test_margins_are_distances_to_each_group_boundary() -> None:
    keep = KeepIn.floor(1.0) & KeepIn.box((-5.0, -2.0, -10.0), (5.0, 2.0, 1.0))
    assert keep.groups == ("floor", "fence")
    margins = keep.margins_m([4.0, 0.5, -3.0])
    assert margins == pytest.approx({"floor": 2.0, "fence": 1.0})
    assert keep.margin_m([0.0, 0.0, -0.5]) == pytest.approx(-0.5)  # 0.5 m below the floor
    cyl = KeepIn.vertical_cylinder((10.0, 0.0), 3.0, -1.0, 6.0)
    assert cyl.margins_m([12.0, 0.0, -2.0])["fence"] == pytest.approx(1.0)  # wall 1 m away
    assert cyl.margins_m([10.0, 0.0, -5.5])["fence"] == pytest.approx(0.5)  # ceiling 0.5 m up
    assert KeepIn().margin_m([0.0, 0.0, 0.0]) == math.inf


def test_shrinking_moves_every_boundary_inward() -> None:
    keep = (KeepIn.floor(1.0) & KeepIn.vertical_cylinder((0.0, 0.0), 3.0, -1.0, 6.0)).shrunk(0.3)
    assert keep.margins_m([0.0, 0.0, -1.3])["floor"] == pytest.approx(0.0)
    assert keep.margins_m([2.7, 0.0, -3.0])["fence"] == pytest.approx(0.0)
    with pytest.raises(ValueError, match="no room"):
        KeepIn.vertical_cylinder((0.0, 0.0), 0.2, 0.0, 5.0).shrunk(0.3)
    with pytest.raises(ValueError, match="one cylinder"):
        _ = KeepIn.vertical_cylinder((0, 0), 3, 0, 5) & KeepIn.vertical_cylinder((1, 0), 3, 0, 5)


def _residual(h, p, vel, u, tau, g12, g1g2):
    """d2h/dt2 + (g1 + g2) dh/dt + g1 g2 h under d(vel)/dt = (u - vel)/tau, by differences."""
    eps = 1e-4
    grad = np.array([(h(p + eps * e) - h(p - eps * e)) / (2 * eps) for e in np.eye(3)])
    hess = np.array(
        [
            [
                (h(p + eps * (a + b)) - h(p + eps * (a - b)) - h(p - eps * (a - b))
                 + h(p - eps * (a + b))) / (4 * eps * eps)
                for b in np.eye(3)
            ]
            for a in np.eye(3)
        ]
    )  # fmt: skip
    accel = (u - vel) / tau
    return grad @ accel + vel @ hess @ vel + g12 * (grad @ vel) + g1g2 * h(p)


@pytest.mark.parametrize("shape", ["plane", "cylinder"])
def test_each_keep_in_row_is_the_barrier_condition_of_its_h(shape: str) -> None:
    rng = np.random.default_rng(4)
    tau, g1, g2 = 0.4, 1.0, 2.0
    if shape == "plane":
        n = rng.normal(size=3)
        n /= np.linalg.norm(n)
        c = 2.0
        keep = KeepIn((Plane(float(n[0]), float(n[1]), float(n[2]), c, "fence"),))

        def h(q):
            return float(n @ q) + c

        scale = 1.0  # the plane row is the condition itself
    else:
        keep = KeepIn.vertical_cylinder((1.0, -2.0), 6.0, -50.0, 50.0)

        def h(q):
            return 36.0 - (q[0] - 1.0) ** 2 - (q[1] + 2.0) ** 2

        scale = 0.5  # the cylinder row is halved, like the spheres'
    prm = kernel.pack_filter(
        np.zeros(kernel.N_PARAMS), SafetyParams(g1_per_s=g1, g2_per_s=g2), sweeps=5,
        tau_s=tau, vmax_m_s=3.0, rmax_rad_s=1.5, max_accel_m_s2=3.0,
        planes=len(keep.planes),
        cylinder=None if keep.cylinder is None else (1.0, -2.0, 6.0),
    ).tolist()  # fmt: skip
    for _ in range(20):
        p, vel = rng.uniform(-3, 3, size=3), rng.uniform(-2, 2, size=3)
        rows = [0.0] * (kernel.ROW * 4)
        count = kernel.keep_in_rows(p.tolist(), vel.tolist(), keep.plane_array(), prm, rows, 0)
        kernel.lag_rows(rows, count, vel.tolist(), tau)
        # The cylinder's two height planes are far away: look at its wall (the last row).
        row = np.array(rows[kernel.ROW * (count - 1) : kernel.ROW * count])
        for _ in range(3):
            u = rng.uniform(-3, 3, size=3)
            res = _residual(h, p, vel, u, tau, g1 + g2, g1 * g2)
            np.testing.assert_allclose(row[:3] @ u - row[3], scale * tau * res, atol=1e-5)


def _fly(law, start, goal, obstacles, plant, keep_in, duration_s=30.0):
    cfg = SimConfig(plant=plant, max_duration_s=duration_s, keep_in=keep_in)
    return simulate(law, start, goal, obstacles, cfg)


@pytest.mark.parametrize("plant", PLANTS, ids=lambda p: p.name)
def test_an_obstacle_sinking_onto_the_path_pushes_through_the_floor_without_it(plant) -> None:
    # A 1 m sphere sinking at 0.4 m/s, 0.3 m above the path 1.8 m up when the vehicle is
    # below it, floor 1 m (the law's: 1.3 m). Its barrier pushes the vehicle down.
    floor = KeepIn.floor(1.0)
    start = VehicleState(vec3(-8.0, 0.0, -1.8), np.zeros(3), 0.0)
    goal = Goal(vec3(0.0, 0.0, -1.8))
    t_cross = 4.0 / 1.5
    obs = [ScriptedObstacle("o", 1.0, Linear((-4.0, 0.1, -2.1 - 0.4 * t_cross), (0, 0, 0.4)))]
    without = _fly(DefaultLaw(), start, goal, obs, plant, floor)
    assert without.summary.keep_in_violated("floor")  # the test has teeth
    with_floor = _fly(DefaultLaw(keep_in=floor), start, goal, obs, plant, floor)
    s = with_floor.summary
    assert not s.keep_in_violated("floor") and s.collisions == 0 and s.reached
    assert dict(s.keep_in_min_m)["floor"] > 0.25  # the 0.3 m margin, barely dented
    assert with_floor.series is not None
    assert any("cbf" in lim for lim in with_floor.series.limits_active)


@pytest.mark.parametrize("plant", PLANTS, ids=lambda p: p.name)
@pytest.mark.parametrize("fence", ["box", "cylinder"])
def test_a_goal_beyond_the_fence_stops_the_vehicle_at_its_margin(plant, fence: str) -> None:
    keep = KeepIn.floor(1.0) & (
        KeepIn.box((-20.0, -5.0, -10.0), (3.0, 5.0, 1.0))
        if fence == "box"
        else KeepIn.vertical_cylinder((-5.0, 0.0), 8.0, -1.0, 10.0)
    )
    start = VehicleState(vec3(-8.0, 0.0, -3.0), np.zeros(3), 0.0)
    res = _fly(DefaultLaw(keep_in=keep), start, Goal(vec3(10.0, 0.0, -3.0)), [], plant, keep)
    margin = dict(res.summary.keep_in_min_m)["fence"]
    assert 0.25 < margin < 0.35  # flew to the fence less the 0.3 m margin, no further
    assert res.series is not None
    assert np.linalg.norm(res.series.vel_ned_m_s[-1]) < 0.05  # and holds there


@pytest.mark.parametrize("plant", PLANTS, ids=lambda p: p.name)
def test_a_vehicle_below_the_floor_climbs_to_it_without_overshoot(plant) -> None:
    floor = KeepIn.floor(2.0)
    start = VehicleState(vec3(0.0, 0.0, -1.0), np.zeros(3), 0.0)  # 1 m below the floor
    law = DefaultLaw(keep_in=floor)
    goal = Goal(vec3(5.0, 0.0, -1.0))
    out, _ = law.step(law.initial_memory(start, goal), start, Obstacles.empty(), goal, 0.02)
    # At hover the row asks for a climb of at least tau g1 g2 (1.3 m below the law's floor).
    assert -out.command.vel_ned_m_s[2] >= 0.4 * 2.0 * 1.3 - 1e-9
    res = _fly(law, start, goal, [], plant, floor, duration_s=15.0)
    assert res.series is not None
    height = -res.series.pos_ned_m[:, 2]
    assert height[-1] == pytest.approx(2.3, abs=0.05)  # at the law's floor, short of the goal
    assert height.max() < 2.3 + 0.05  # no overshoot
    assert np.isfinite(res.series.cmd_vel_ned_m_s).all()


def test_without_the_filter_the_holonomic_law_ignores_keep_in() -> None:
    # Only the default law's filter enforces keep-in limits: documented, and checked here.
    floor = KeepIn.floor(1.0)
    start = VehicleState(vec3(-5.0, 0.0, -2.0), np.zeros(3), 0.0)
    res = _fly(HolonomicBLF(), start, Goal(vec3(0.0, 0.0, -0.5)), [], KinematicPlant(), floor)
    assert res.summary.keep_in_violated("floor") and res.summary.reached


def test_static_clutter_by_the_floor_is_passed_inside_every_limit() -> None:
    keep = KeepIn.floor(1.0) & KeepIn.box((-12.0, -1.6, -6.0), (2.0, 1.6, 1.0))
    obs = [
        ScriptedObstacle("a", 0.8, Static((-5.0, 0.2, -2.3))),
        ScriptedObstacle("b", 0.6, Static((-2.5, -0.5, -1.9))),
    ]
    start = VehicleState(vec3(-9.0, 0.0, -1.8), np.zeros(3), 0.0)
    for plant in PLANTS:
        res = _fly(DefaultLaw(keep_in=keep), start, Goal(vec3(0.0, 0.0, -1.8)), obs, plant, keep)
        s = res.summary
        assert s.reached and s.collisions == 0
        assert min(d for _, d in s.keep_in_min_m) > 0.25
