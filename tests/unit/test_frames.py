"""Frame transforms: known points, round trips, wrapping."""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import given
from hypothesis import strategies as st

from companion import frames

finite = st.floats(-1e3, 1e3, allow_nan=False, allow_infinity=False)
angles = st.floats(-50.0, 50.0, allow_nan=False, allow_infinity=False)


@given(angles)
def test_wrap_pi_lands_in_half_open_interval_and_is_equivalent(a: float) -> None:
    w = frames.wrap_pi(a)
    assert -math.pi < w <= math.pi
    assert math.isclose(math.cos(w), math.cos(a), abs_tol=1e-9)
    assert math.isclose(math.sin(w), math.sin(a), abs_tol=1e-9)


def test_wrap_pi_maps_both_pi_boundaries_to_plus_pi() -> None:
    assert frames.wrap_pi(math.pi) == math.pi
    assert frames.wrap_pi(-math.pi) == math.pi
    assert frames.wrap_pi(3 * math.pi) == pytest.approx(math.pi)
    assert frames.wrap_pi(0.0) == 0.0


@given(angles, angles)
def test_unwrap_near_picks_the_representative_closest_to_the_reference(
    a: float, ref: float
) -> None:
    u = frames.unwrap_near(a, ref)
    assert abs(u - ref) <= math.pi + 1e-9
    k = (u - a) / (2 * math.pi)
    assert abs(k - round(k)) < 1e-9


def test_unwrap_near_keeps_beta_continuous_across_the_pi_cut() -> None:
    # A vehicle circling the goal: atan2 jumps from +pi to -pi, the unwrapped bearing does not.
    beta = 3.0
    for raw in (3.1, -3.1, -3.0):
        beta = frames.unwrap_near(raw, beta)
    assert beta == pytest.approx(2 * math.pi - 3.0)


def test_goal_frame_known_point_with_goal_yaw() -> None:
    # Goal at (10, 0, -5) facing East (psi_g = pi/2): x' points East and y' South, so a point
    # 1 m North of (and 1 m below) the goal is at (0, -1, 1) in the goal frame.
    goal = np.array((10.0, 0.0, -5.0))
    p = frames.goal_frame_point(np.array((11.0, 0.0, -4.0)), goal, math.pi / 2)
    np.testing.assert_allclose(p, (0.0, -1.0, 1.0), atol=1e-12)
    v = frames.goal_frame_vector(np.array((0.0, 2.0, 0.5)), math.pi / 2)  # flying East
    np.testing.assert_allclose(v, (2.0, 0.0, 0.5), atol=1e-12)


@given(finite, finite, finite, finite, finite, finite, angles)
def test_goal_frame_round_trip(
    x: float, y: float, z: float, gx: float, gy: float, gz: float, yaw: float
) -> None:
    goal = np.array((gx, gy, gz))
    p = np.array((x, y, z))
    back = frames.ned_point_from_goal_frame(frames.goal_frame_point(p, goal, yaw), goal, yaw)
    np.testing.assert_allclose(back, p, atol=1e-9)


def test_goal_frame_vector_rotates_stacked_vectors() -> None:
    vs = np.array(((1.0, 0.0, 0.0), (0.0, 1.0, 2.0)))
    out = frames.goal_frame_vector(vs, 0.3)
    for v, o in zip(vs, out, strict=True):
        np.testing.assert_allclose(o, frames.goal_frame_vector(v, 0.3))
    np.testing.assert_allclose(np.linalg.norm(out, axis=1), np.linalg.norm(vs, axis=1))


def test_cylindrical_known_points() -> None:
    # Vehicle 3 m South of the goal, facing North: the goal is straight ahead.
    c = frames.cylindrical_from_ned(np.array((-3.0, 0.0, 2.0)), 0.0, np.zeros(3), 0.0)
    assert c.rho_m == pytest.approx(3.0)
    assert c.beta_rad == pytest.approx(0.0)
    assert c.z_m == pytest.approx(2.0)
    assert c.alpha_rad == pytest.approx(0.0)
    # Vehicle West of the goal (y = -4), facing North: goal bearing East = +pi/2, alpha = +pi/2.
    c = frames.cylindrical_from_ned(np.array((0.0, -4.0, 0.0)), 0.0, np.zeros(3), 0.0)
    assert c.beta_rad == pytest.approx(math.pi / 2)
    assert c.alpha_rad == pytest.approx(math.pi / 2)
    # The paper's (19)-(20) convention beta = atan2(y_g - y, x_g - x) with psi_g = 0.
    p = np.array((-3.0, -6.0, -3.0))
    c = frames.cylindrical_from_ned(p, 0.0, np.zeros(3), 0.0)
    assert c.beta_rad == pytest.approx(math.atan2(6.0, 3.0))


@given(finite, finite, finite, angles, angles)
def test_cylindrical_round_trip(x: float, y: float, z: float, yaw: float, gyaw: float) -> None:
    goal = np.array((1.0, -2.0, 0.5))
    p = np.array((x, y, z))
    c = frames.cylindrical_from_ned(p, yaw, goal, gyaw)
    if c.rho_m < 1e-6:
        return  # beta is meaningless at the goal axis
    pg = frames.goal_frame_from_cylindrical(c.rho_m, c.beta_rad, c.z_m)
    np.testing.assert_allclose(frames.ned_point_from_goal_frame(pg, goal, gyaw), p, atol=1e-8)
    assert frames.wrap_pi(
        frames.yaw_from_cylindrical(c.beta_rad, c.alpha_rad, gyaw) - yaw
    ) == pytest.approx(0.0, abs=1e-9)


def test_ned_velocity_follows_model_1_signs() -> None:
    np.testing.assert_allclose(frames.ned_velocity(2.0, 0.0, 0.0), (2.0, 0.0, 0.0), atol=1e-12)
    np.testing.assert_allclose(
        frames.ned_velocity(2.0, 0.0, math.pi / 2), (0.0, 2.0, 0.0), atol=1e-12
    )
    # Nose up (theta > 0) climbs: z (down) decreases.
    np.testing.assert_allclose(
        frames.ned_velocity(2.0, math.pi / 2, 0.0), (0.0, 0.0, -2.0), atol=1e-12
    )


def test_model_2_matches_model_1_kinematics() -> None:
    # Moving along model (1) for a short time changes (rho, beta, z) as model (2) says,
    # with the corrected sign of (2b) (docs/paper.md §2): beta_dot = +(v/rho) sin(alpha) cos(theta).
    goal, gyaw = np.array((1.0, 2.0, -3.0)), 0.7
    p, yaw, theta, v, dt = np.array((-2.0, 5.0, -1.0)), 2.0, 0.3, 1.5, 1e-6
    c0 = frames.cylindrical_from_ned(p, yaw, goal, gyaw)
    c1 = frames.cylindrical_from_ned(p + dt * frames.ned_velocity(v, theta, yaw), yaw, goal, gyaw)
    a, ct = c0.alpha_rad, math.cos(theta)
    assert (c1.rho_m - c0.rho_m) / dt == pytest.approx(-v * math.cos(a) * ct, rel=1e-5)
    assert (c1.beta_rad - c0.beta_rad) / dt == pytest.approx(
        v / c0.rho_m * math.sin(a) * ct, rel=1e-5
    )
    assert (c1.z_m - c0.z_m) / dt == pytest.approx(-v * math.sin(theta), rel=1e-5)


def test_goal_frame_rotation_matrix_matches_goal_frame_vector() -> None:
    rot = frames.goal_frame_rotation(1.3)
    vs = np.array(((1.0, 2.0, 3.0), (-0.5, 0.1, 0.0)))
    np.testing.assert_allclose((rot @ vs.T).T, frames.goal_frame_vector(vs, 1.3), atol=1e-15)


def test_list_transforms_match_the_array_transforms() -> None:
    rng = np.random.default_rng(3)
    pts, vecs, goal, yaw = rng.normal(size=(5, 3)), rng.normal(size=(5, 3)), rng.normal(size=3), 2.1
    np.testing.assert_allclose(
        frames.goal_frame_points_list(pts.tolist(), goal.tolist(), yaw),
        frames.goal_frame_point(pts, goal, yaw),
        atol=1e-14,
    )
    np.testing.assert_allclose(
        frames.goal_frame_vectors_list(vecs.tolist(), yaw),
        frames.goal_frame_vector(vecs, yaw),
        atol=1e-14,
    )
