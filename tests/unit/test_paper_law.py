"""PaperLaw: the exact law through the frames, the limited variant, and the practical handling."""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from companion import frames
from companion.control import paper_core as pc
from companion.control.base import VehicleLimits
from companion.control.paper import PaperLaw, PaperMemory, PaperParams
from companion.types import Goal, Obstacles, VehicleState


def state_at(x: float, y: float, z: float, yaw: float = 0.0) -> VehicleState:
    return VehicleState(np.array((x, y, z)), np.zeros(3), yaw)


def obstacles(*rows: tuple[float, ...]) -> Obstacles:
    """Rows (x, y, z, vx, vy, vz, R) in NED."""
    a = np.array(rows, dtype=float).reshape(-1, 7)
    return Obstacles(a[:, :3].copy(), a[:, 3:6].copy(), a[:, 6].copy())


GOAL = Goal(np.array((1.0, 2.0, -5.0)), yaw_rad=0.6)
OBS = obstacles((-1.0, 0.5, -4.0, 0.2, -0.1, 0.0, 0.5), (3.0, 4.0, -6.0, 0.0, 0.0, 0.1, 0.4))


def test_exact_step_is_the_core_law_seen_through_the_goal_frame() -> None:
    law = PaperLaw(PaperParams.exact())
    s = state_at(-3.0, -2.0, -3.0, yaw=0.4)
    mem = PaperMemory(beta_rad=0.0, theta_rad=0.2)
    out, nxt = law.step(mem, s, OBS, GOAL, 0.02)
    # The same law computed by hand from the frames.
    c = frames.cylindrical_from_ned(s.pos_ned_m, s.yaw_rad, GOAL.pos_ned_m, GOAL.yaw_rad)
    obs_g = pc.GoalObstacles(
        frames.goal_frame_point(OBS.pos_ned_m, GOAL.pos_ned_m, GOAL.yaw_rad),
        frames.goal_frame_vector(OBS.vel_ned_m_s, GOAL.yaw_rad),
        OBS.radius_m,
    )
    ev = pc.evaluate_exact(pc.CylState(c.rho_m, c.beta_rad, c.z_m, c.alpha_rad, 0.2), obs_g)
    v = ev.nominal.speed_m_s
    np.testing.assert_allclose(
        out.command.vel_ned_m_s, frames.ned_velocity(v, 0.2, s.yaw_rad), rtol=1e-12
    )
    assert out.command.yaw_rate_rad_s == pytest.approx(ev.rates.omega1_rad_s, rel=1e-12)
    assert nxt.theta_rad == pytest.approx(0.2 + 0.02 * ev.rates.omega2_rad_s, rel=1e-12)
    assert nxt.beta_rad == pytest.approx(c.beta_rad)
    d = out.diagnostics
    assert d.phase == "navigate"
    assert d.v1 == pytest.approx(ev.field.v1)
    assert d.alpha_star_rad == pytest.approx(ev.nominal.alpha_star_rad)
    assert d.theta_star_rad == pytest.approx(ev.nominal.theta_star_rad)
    # h_i in NED equals the cylindrical h_i (docs/paper.md §1: obstacle-minus-goal coordinates).
    expected_h = np.sum((s.pos_ned_m - OBS.pos_ned_m) ** 2, axis=1) - OBS.radius_m**2
    np.testing.assert_allclose(d.h, expected_h, rtol=1e-12)
    assert d.limits_active == frozenset()


def test_scalar_and_numpy_paths_give_the_same_step() -> None:
    s = state_at(-3.0, -2.0, -3.0, yaw=0.4)
    mem = PaperMemory(0.0, 0.1)
    a, _ = PaperLaw(PaperParams(scalar_max_obstacles=1000)).step(mem, s, OBS, GOAL, 0.02)
    b, _ = PaperLaw(PaperParams(scalar_max_obstacles=0)).step(mem, s, OBS, GOAL, 0.02)
    np.testing.assert_allclose(a.command.vel_ned_m_s, b.command.vel_ned_m_s, rtol=1e-10)
    assert a.command.yaw_rate_rad_s == pytest.approx(b.command.yaw_rate_rad_s, rel=1e-10)


def test_initial_memory_starts_level_with_the_current_bearing() -> None:
    law = PaperLaw()
    mem = law.initial_memory(state_at(-3.0, -6.0, -3.0), Goal(np.zeros(3)))
    assert mem == PaperMemory(beta_rad=math.atan2(6.0, 3.0), theta_rad=0.0, captured=False)


def test_beta_stays_continuous_when_circling_behind_the_goal() -> None:
    law = PaperLaw()
    goal = Goal(np.zeros(3))
    # Vehicle North of the goal: the bearing to the goal is ~ -pi (just below the cut).
    mem = law.initial_memory(state_at(1.0, 0.01, 0.0), goal)
    assert mem.beta_rad == pytest.approx(math.atan2(-0.01, -1.0))
    _, mem1 = law.step(mem, state_at(1.0, -0.01, 0.0), Obstacles.empty(), goal, 0.02)
    # atan2 jumped from -pi+0.01 to pi-0.01; the memory moved by 0.02 rad only.
    assert abs(mem1.beta_rad - mem.beta_rad) == pytest.approx(0.02, abs=1e-4)


def test_no_obstacles_flies_to_the_goal() -> None:
    law = PaperLaw()
    goal = Goal(np.array((5.0, -2.0, -4.0)), yaw_rad=1.0)
    s = state_at(0.0, 0.0, -1.0, yaw=-2.0)
    mem = law.initial_memory(s, goal)
    pos, yaw = s.pos_ned_m.copy(), s.yaw_rad
    dt = 0.02
    for _ in range(1500):
        out, mem = law.step(mem, state_at(*pos, yaw=yaw), Obstacles.empty(), goal, dt)
        pos += out.command.vel_ned_m_s * dt
        yaw += out.command.yaw_rate_rad_s * dt
    assert np.linalg.norm(pos - goal.pos_ned_m) < 0.3
    assert frames.wrap_pi(yaw - goal.yaw_rad) == pytest.approx(0.0, abs=0.05)
    assert out.diagnostics.phase == "captured"


@pytest.mark.parametrize("variant", ["exact", "limited"])
def test_section_4_1_like_flight_reaches_the_goal_without_contact(variant: str) -> None:
    # Kinematic model (1) at 100 Hz with the command held over each tick.
    law = PaperLaw(PaperParams(variant=variant))  # type: ignore[arg-type]
    goal = Goal(np.zeros(3))
    pos, yaw = np.array((-3.0, -6.0, -3.0)), 0.0
    pos0 = np.array(((-2.0, -4.5, -2.6), (-0.8, -2.2, -1.0), (-1.5, -1.0, -2.5)))
    vel = np.array(((0.15, 0.05, 0.0), (-0.1, 0.1, 0.05), (0.0, -0.12, 0.0)))
    radius = np.array((0.5, 0.4, 0.6))
    mem = law.initial_memory(state_at(*pos), goal)
    dt, min_h, lim = 0.01, math.inf, VehicleLimits()
    for k in range(2500):
        o = Obstacles(pos0 + vel * k * dt, vel, radius)
        out, mem = law.step(mem, state_at(*pos, yaw=yaw), o, goal, dt)
        min_h = min(min_h, float(out.diagnostics.h.min()))
        if variant == "limited":
            assert np.linalg.norm(out.command.vel_ned_m_s) <= lim.max_speed_m_s + 1e-12
            assert abs(out.command.yaw_rate_rad_s) <= lim.max_yaw_rate_rad_s + 1e-12
        pos = pos + out.command.vel_ned_m_s * dt
        yaw += out.command.yaw_rate_rad_s * dt
    assert min_h > 0.0
    assert np.linalg.norm(pos) < 0.35


def test_limited_variant_clips_and_names_the_limits() -> None:
    # Close to a moving obstacle the exact law asks for large speed and rates (docs/paper.md §4).
    o = obstacles((0.0, -3.0, -3.0, 0.0, 0.5, 0.0, 0.5))
    s = state_at(0.0, -3.7, -3.0, yaw=0.3)
    goal = Goal(np.array((0.0, 3.0, -3.0)))
    mem = PaperMemory(beta_rad=math.pi / 2, theta_rad=0.4)
    exact, exact_mem = PaperLaw(PaperParams.exact()).step(mem, s, o, goal, 0.02)
    speed = float(np.linalg.norm(exact.command.vel_ned_m_s))
    yaw_rate = abs(exact.command.yaw_rate_rad_s)
    pitch_rate = abs(exact_mem.theta_rad - 0.4) / 0.02
    assert min(speed, yaw_rate, pitch_rate) > 0.05
    assert exact.diagnostics.limits_active.isdisjoint(
        {"max_speed_m_s", "max_yaw_rate_rad_s", "max_pitch_rate_rad_s"}
    )
    # The rates of (6)-(7) are computed with the clipped speed, so clip them well below.
    lim = VehicleLimits(max_speed_m_s=speed / 2, max_yaw_rate_rad_s=0.01, max_pitch_rate_rad_s=0.01)
    limited, nxt = PaperLaw(PaperParams(heading_mode="none"), lim).step(mem, s, o, goal, 0.02)
    assert np.linalg.norm(limited.command.vel_ned_m_s) == pytest.approx(speed / 2)
    assert abs(limited.command.yaw_rate_rad_s) == pytest.approx(0.01)
    assert abs(nxt.theta_rad - 0.4) == pytest.approx(0.01 * 0.02)
    assert {"max_speed_m_s", "max_yaw_rate_rad_s", "max_pitch_rate_rad_s"} <= (
        limited.diagnostics.limits_active
    )


@pytest.mark.parametrize(
    ("mode", "expect_zero", "flag"),
    [
        ("align_scale", True, "heading_align"),
        ("turn_first", True, "turn_first"),
        ("none", False, None),
    ],
)
def test_heading_gating_stops_a_vehicle_facing_away(
    mode: str, expect_zero: bool, flag: str | None
) -> None:
    law = PaperLaw(PaperParams(heading_mode=mode))  # type: ignore[arg-type]
    goal = Goal(np.zeros(3))
    s = state_at(-4.0, 0.0, 0.0, yaw=math.pi)  # goal straight North, nose South
    out, _ = law.step(law.initial_memory(s, goal), s, Obstacles.empty(), goal, 0.02)
    speed = float(np.linalg.norm(out.command.vel_ned_m_s))
    assert (speed == 0.0) == expect_zero
    if flag:
        assert flag in out.diagnostics.limits_active
    assert out.command.yaw_rate_rad_s != 0.0  # it turns meanwhile


def test_align_scale_scales_speed_by_cosine_of_the_heading_error() -> None:
    goal = Goal(np.zeros(3))
    s = state_at(-4.0, 0.0, 0.0, yaw=0.5)  # 0.5 rad off the line of sight, level
    mem = PaperMemory(0.0, 0.0)
    none, _ = PaperLaw(PaperParams(heading_mode="none")).step(mem, s, Obstacles.empty(), goal, 0.02)
    scaled, _ = PaperLaw(PaperParams(heading_mode="align_scale")).step(
        mem, s, Obstacles.empty(), goal, 0.02
    )
    ratio = np.linalg.norm(scaled.command.vel_ned_m_s) / np.linalg.norm(none.command.vel_ned_m_s)
    assert ratio == pytest.approx(math.cos(0.5), rel=1e-9)


def test_capture_stops_and_turns_to_goal_yaw_with_hysteresis() -> None:
    law = PaperLaw()
    goal = Goal(np.array((0.0, 0.0, -5.0)), yaw_rad=1.0)
    s = state_at(0.05, 0.05, -5.05, yaw=0.2)
    out, mem = law.step(PaperMemory(0.3, 0.1), s, Obstacles.empty(), goal, 0.02)
    assert out.diagnostics.phase == "captured" and mem.captured
    assert "capture" in out.diagnostics.limits_active
    np.testing.assert_array_equal(out.command.vel_ned_m_s, np.zeros(3))
    assert out.command.yaw_rate_rad_s == pytest.approx(0.8)  # k_alpha (psi_g - psi)
    # Drifted to 1.5x the capture radius: still captured; to 2.5x: released, law flies back.
    out, mem = law.step(mem, state_at(0.22, 0.0, -5.0), Obstacles.empty(), goal, 0.02)
    assert out.diagnostics.phase == "captured"
    out, mem = law.step(mem, state_at(0.4, 0.0, -5.0, yaw=math.pi), Obstacles.empty(), goal, 0.02)
    assert out.diagnostics.phase == "navigate" and not mem.captured
    assert np.linalg.norm(out.command.vel_ned_m_s) > 0.0


def test_after_capture_an_approaching_obstacle_reengages_the_law() -> None:
    law = PaperLaw()
    goal = Goal(np.array((0.0, 0.0, -5.0)))
    s = state_at(0.02, 0.0, -5.0)
    mem = PaperMemory(0.0, 0.0, captured=True)
    static_near = obstacles((2.0, 0.0, -5.0, 0.0, 0.0, 0.0, 1.0))  # 1 m away, not moving
    out, _ = law.step(mem, s, static_near, goal, 0.02)
    assert out.diagnostics.phase == "captured"
    coming = obstacles((2.0, 0.0, -5.0, -0.5, 0.0, 0.0, 1.0))  # closing at 0.5 m/s
    out, nxt = law.step(mem, s, coming, goal, 0.02)
    assert out.diagnostics.phase == "reengaged" and nxt.captured
    assert all(math.isfinite(x) for x in (*out.command.vel_ned_m_s, out.command.yaw_rate_rad_s))


def test_inside_a_zone_escapes_straight_away_from_the_centre() -> None:
    law = PaperLaw()
    goal = Goal(np.array((10.0, 0.0, -5.0)))
    o = obstacles((0.0, 0.0, -5.0, 0.3, 0.0, 0.0, 1.0))
    s = state_at(0.5, 0.0, -5.0)
    out, _ = law.step(law.initial_memory(s, goal), s, o, goal, 0.02)
    assert out.diagnostics.phase == "escape"
    assert "inside_zone" in out.diagnostics.limits_active
    v = out.command.vel_ned_m_s
    np.testing.assert_allclose(v / np.linalg.norm(v), (1.0, 0.0, 0.0), atol=1e-12)
    assert np.linalg.norm(v) == pytest.approx(1.0 + 0.3)  # escape speed + obstacle's follow speed
    # Exactly at the centre: a defined direction (up), never NaN.
    s = state_at(0.0, 0.0, -5.0)
    out, _ = law.step(law.initial_memory(s, goal), s, o, goal, 0.02)
    np.testing.assert_allclose(out.command.vel_ned_m_s, (0.0, 0.0, -1.0))


def test_zone_covering_the_goal_holds_outside_and_evades() -> None:
    law = PaperLaw()
    goal = Goal(np.array((0.0, 0.0, -5.0)))
    o = obstacles((0.3, 0.0, -5.0, 0.0, 0.0, 0.0, 1.0))  # the goal is inside this zone
    s = state_at(-5.0, 0.0, -5.0)
    out, _ = law.step(law.initial_memory(s, goal), s, o, goal, 0.02)
    assert out.diagnostics.phase == "goal_covered"
    assert "goal_covered_hold" in out.diagnostics.limits_active
    np.testing.assert_array_equal(out.command.vel_ned_m_s, np.zeros(3))
    # The covering obstacle comes toward the vehicle: move away from it.
    # Centre 2.3 m from the goal, R = 2.4: covers the goal, surface 0.3 m from the vehicle.
    o = obstacles((-2.3, 0.0, -5.0, -0.5, 0.0, 0.0, 2.4))
    out, _ = law.step(law.initial_memory(s, goal), s, o, goal, 0.02)
    assert out.diagnostics.phase == "goal_covered"
    assert "goal_covered_evade" in out.diagnostics.limits_active
    assert out.command.vel_ned_m_s[0] < 0.0  # away from the centre (which is North of us)


def test_shrink_policy_lets_the_law_run_with_a_smaller_zone() -> None:
    law = PaperLaw(PaperParams(goal_cover_policy="shrink"))
    goal = Goal(np.array((0.0, 0.0, -5.0)))
    o = obstacles((1.0, 0.0, -5.0, 0.0, 0.0, 0.0, 1.2))
    s = state_at(-5.0, 0.0, -5.0)
    out, _ = law.step(law.initial_memory(s, goal), s, o, goal, 0.02)
    assert out.diagnostics.phase == "navigate"
    assert "goal_covered_shrink" in out.diagnostics.limits_active
    assert np.linalg.norm(out.command.vel_ned_m_s) > 0.0
    # Diagnostics report the true zone.
    assert out.diagnostics.h[0] == pytest.approx(36.0 - 1.44)


@pytest.mark.parametrize(
    "bad",
    [
        {"pos": (math.nan, 0.0, 0.0)},
        {"yaw": math.inf},
        {"obs_pos": (math.nan, 1.0, 1.0)},
        {"obs_vel": (math.inf, 0.0, 0.0)},
        {"radius": math.nan},
        {"dt": math.nan},
        {"goal": (0.0, math.inf, 0.0)},
    ],
)
def test_non_finite_inputs_give_a_hover_command(bad: dict[str, object]) -> None:
    law = PaperLaw()
    pos = bad.get("pos", (-3.0, 0.0, -2.0))
    s = VehicleState(np.array(pos, dtype=float), np.zeros(3), float(bad.get("yaw", 0.0)))  # type: ignore[arg-type]
    o = Obstacles(
        np.array([bad.get("obs_pos", (5.0, 5.0, -2.0))], dtype=float),
        np.array([bad.get("obs_vel", (0.0, 0.0, 0.0))], dtype=float),
        np.array([bad.get("radius", 0.5)], dtype=float),
    )
    goal = Goal(np.array(bad.get("goal", (0.0, 0.0, -2.0)), dtype=float))
    mem = PaperMemory(0.0, 0.0)
    out, nxt = law.step(mem, s, o, goal, float(bad.get("dt", 0.02)))  # type: ignore[arg-type]
    assert out.diagnostics.phase == "invalid_input"
    np.testing.assert_array_equal(out.command.vel_ned_m_s, np.zeros(3))
    assert out.command.yaw_rate_rad_s == 0.0
    assert nxt == mem


def test_params_are_validated() -> None:
    with pytest.raises(ValueError, match="c2"):
        PaperParams(c2=0.0)
    with pytest.raises(ValueError, match="variant"):
        PaperParams(variant="fast")  # type: ignore[arg-type]
    assert PaperLaw(PaperParams.exact()).name == "paper_exact"
    assert PaperLaw().name == "paper_limited"


any_float = st.floats(allow_nan=True, allow_infinity=True, width=64)
coord = st.one_of(st.floats(-50.0, 50.0), any_float)


@pytest.mark.filterwarnings("error")  # no RuntimeWarning (overflow, invalid value) either
@settings(max_examples=400, deadline=None, derandomize=True)
@given(
    variant=st.sampled_from(["exact", "limited"]),
    scalar_max=st.sampled_from([0, 30]),  # numpy path, scalar path
    pos=st.tuples(coord, coord, coord),
    yaw=coord,
    beta=st.one_of(st.floats(-20.0, 20.0), any_float),
    theta=st.one_of(st.floats(-3.0, 3.0), any_float),
    captured=st.booleans(),
    obs=st.lists(
        st.tuples(
            coord, coord, coord, coord, coord, coord, st.one_of(st.floats(0.0, 5.0), any_float)
        ),
        max_size=4,
    ),
    goal=st.tuples(st.floats(-10.0, 10.0), st.floats(-10.0, 10.0), st.floats(-10.0, 10.0)),
    goal_yaw=st.floats(-7.0, 7.0),
    dt=st.one_of(st.just(0.02), any_float),
)
def test_output_is_always_finite(
    variant: str,
    scalar_max: int,
    pos: tuple[float, float, float],
    yaw: float,
    beta: float,
    theta: float,
    captured: bool,
    obs: list[tuple[float, ...]],
    goal: tuple[float, float, float],
    goal_yaw: float,
    dt: float,
) -> None:
    law = PaperLaw(PaperParams(variant=variant, scalar_max_obstacles=scalar_max))  # type: ignore[arg-type]
    o = obstacles(*obs) if obs else Obstacles.empty()
    out, mem = law.step(
        PaperMemory(beta, theta, captured),
        VehicleState(np.array(pos), np.zeros(3), yaw),
        o,
        Goal(np.array(goal), goal_yaw),
        dt,
    )
    cmd = out.command
    assert np.all(np.isfinite(cmd.vel_ned_m_s)) and math.isfinite(cmd.yaw_rate_rad_s)
    assert out.diagnostics.h.shape == (len(obs),)
    if out.diagnostics.phase != "invalid_input":
        assert math.isfinite(mem.beta_rad) and math.isfinite(mem.theta_rad)


def test_rate_aware_speed_slows_down_instead_of_clipping_the_rates() -> None:
    o = obstacles((0.0, -3.0, -3.0, 0.0, 0.05, 0.0, 0.5))
    goal = Goal(np.array((0.0, 3.0, -3.0)))
    mem = PaperMemory(beta_rad=math.pi / 2, theta_rad=0.0)
    free = VehicleLimits(max_speed_m_s=100.0, max_yaw_rate_rad_s=100.0, max_pitch_rate_rad_s=100.0)
    # Heading on alpha* (alpha~ = 0): the yaw rate (6) is then almost all speed-driven.
    probe, _ = PaperLaw(PaperParams.exact()).step(mem, state_at(0.3, -3.8, -3.0), o, goal, 0.02)
    s = state_at(0.3, -3.8, -3.0, yaw=math.atan2(6.8, -0.3) - probe.diagnostics.alpha_star_rad)
    base, _ = PaperLaw(PaperParams(heading_mode="none"), free).step(mem, s, o, goal, 0.02)
    yaw_cap = abs(base.command.yaw_rate_rad_s) / 2
    lim = VehicleLimits(max_speed_m_s=100.0, max_yaw_rate_rad_s=yaw_cap, max_pitch_rate_rad_s=100.0)
    law = PaperLaw(PaperParams(heading_mode="none"), lim)
    out, _ = law.step(mem, s, o, goal, 0.02)
    d = out.diagnostics
    assert "rate_aware_speed" in d.limits_active
    assert "max_yaw_rate_rad_s" not in d.limits_active  # feasible by slowing down
    assert abs(out.command.yaw_rate_rad_s) == pytest.approx(yaw_cap, rel=1e-9)
    scale = np.linalg.norm(out.command.vel_ned_m_s) / np.linalg.norm(base.command.vel_ned_m_s)
    assert 0.0 < scale < 1.0
    # The yaw rate is still the exact backstepping value (6) at the reduced speed.
    c = frames.cylindrical_from_ned(s.pos_ned_m, s.yaw_rad, goal.pos_ned_m, goal.yaw_rad)
    cyl = pc.CylState(c.rho_m, c.beta_rad, c.z_m, c.alpha_rad, 0.0)
    obs_g = pc.GoalObstacles(
        frames.goal_frame_point(o.pos_ned_m, goal.pos_ned_m, goal.yaw_rad),
        frames.goal_frame_vector(o.vel_ned_m_s, goal.yaw_rad),
        o.radius_m,
    )
    ev = pc.evaluate_exact(cyl, obs_g, rho_floor_m=1e-3)
    rates = pc.backstep_rates(
        ev.field, ev.nominal, cyl, speed_m_s=ev.nominal.speed_m_s * scale,
        k_alpha=1.0, k_theta=3.0, rho_floor_m=1e-3,
    )  # fmt: skip
    assert out.command.yaw_rate_rad_s == pytest.approx(rates.omega1_rad_s, rel=1e-9)
    assert abs(rates.alpha_tilde_rad) < 1e-9


@pytest.mark.filterwarnings("error")
@pytest.mark.parametrize("variant", ["exact", "limited"])
@pytest.mark.parametrize("scalar_max", [0, 30])
def test_seeded_sweep_of_cramped_scenes_is_finite_and_visits_every_phase(
    variant: str, scalar_max: int
) -> None:
    # Everything within a few metres: inside zones, zones over the goal, rho ~ 0, capture.
    rng = np.random.default_rng(2024)
    law = PaperLaw(PaperParams(variant=variant, scalar_max_obstacles=scalar_max))  # type: ignore[arg-type]
    phases: set[str] = set()
    for _ in range(600):
        m = int(rng.integers(0, 4))
        o = Obstacles(
            rng.uniform(-2.0, 2.0, (m, 3)), rng.uniform(-1.0, 1.0, (m, 3)), rng.uniform(0.0, 1.5, m)
        )
        pos = rng.uniform(-2.0, 2.0, 3) * (rng.random() < 0.8) + rng.normal(0.0, 0.05, 3)
        mem = PaperMemory(
            float(rng.uniform(-7, 7)), float(rng.uniform(-1.5, 1.5)), rng.random() < 0.5
        )
        out, nxt = law.step(
            mem,
            VehicleState(pos, np.zeros(3), float(rng.uniform(-4, 4))),
            o,
            Goal(np.zeros(3), float(rng.uniform(-4, 4))),
            0.02,
        )
        assert np.all(np.isfinite(out.command.vel_ned_m_s))
        assert math.isfinite(out.command.yaw_rate_rad_s)
        assert math.isfinite(nxt.beta_rad) and math.isfinite(nxt.theta_rad)
        phases.add(out.diagnostics.phase)
    assert phases == {"navigate", "reengaged", "captured", "escape", "goal_covered"}
