"""Closed loop of the exact law on the continuous cylindrical model (2), integrated with RK4.

The law is evaluated at every RK4 stage, obstacles move with constant velocity (exact
positions at every stage), so the checks are on the continuous-time closed loop up to RK4's
truncation error:

* alpha~(t) = alpha~(0) e^{-k_alpha t} and theta~(t) = theta~(0) e^{-k_theta t} (the exact
  feed-forward makes the x2 subsystem (11) exactly linear);
* V1 is non-increasing along the nominal loop (alpha~ = theta~ = 0);
* without obstacles the loop is the normalised gradient flow (21), with its closed form.
"""

from __future__ import annotations

import math
from collections.abc import Callable

import numpy as np
import pytest

from companion.control import paper_core as pc

GAINS = pc.LawGains()


def model_2(y: np.ndarray, speed: float, omega1: float, omega2: float) -> np.ndarray:
    """Model (2), corrected (2b) (docs/paper.md §2): state (rho, beta, z, alpha, theta)."""
    rho, _, _, alpha, theta = y
    ct = math.cos(theta)
    beta_dot = speed * math.sin(alpha) * ct / rho
    return np.array(
        (
            -speed * math.cos(alpha) * ct,
            beta_dot,
            -speed * math.sin(theta),
            beta_dot - omega1,
            omega2,
        )
    )


def obstacles_at(
    pos0: np.ndarray, vel: np.ndarray, radius: np.ndarray, t: float
) -> pc.GoalObstacles:
    return pc.GoalObstacles(pos0 + t * vel, vel, radius)


def closed_loop_rhs(
    pos0: np.ndarray, vel: np.ndarray, radius: np.ndarray
) -> Callable[[float, np.ndarray], np.ndarray]:
    def rhs(t: float, y: np.ndarray) -> np.ndarray:
        ev = pc.evaluate_exact(pc.CylState(*y), obstacles_at(pos0, vel, radius, t), GAINS)
        assert ev.field.valid, "left the valid workspace"
        return model_2(y, ev.nominal.speed_m_s, ev.rates.omega1_rad_s, ev.rates.omega2_rad_s)

    return rhs


def rk4(
    rhs: Callable[[float, np.ndarray], np.ndarray], y0: np.ndarray, dt: float, steps: int
) -> tuple[np.ndarray, np.ndarray]:
    ys = [y0]
    ts = [0.0]
    y, t = y0, 0.0
    for _ in range(steps):
        k1 = rhs(t, y)
        k2 = rhs(t + dt / 2, y + dt / 2 * k1)
        k3 = rhs(t + dt / 2, y + dt / 2 * k2)
        k4 = rhs(t + dt, y + dt * k3)
        y = y + dt / 6 * (k1 + 2 * k2 + 2 * k3 + k4)
        t += dt
        ys.append(y)
        ts.append(t)
    return np.array(ts), np.array(ys)


def errors_along(
    ts: np.ndarray, ys: np.ndarray, pos0: np.ndarray, vel: np.ndarray, radius: np.ndarray
) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """alpha~, theta~, V1 and min h_i along a trajectory."""
    a_t, t_t, v1, h_min = [], [], [], []
    for t, y in zip(ts, ys, strict=True):
        ev = pc.evaluate_exact(pc.CylState(*y), obstacles_at(pos0, vel, radius, t), GAINS)
        a_t.append(ev.rates.alpha_tilde_rad)
        t_t.append(ev.rates.theta_tilde_rad)
        v1.append(ev.field.v1)
        h_min.append(ev.field.h.min() if ev.field.h.size else math.inf)
    return np.array(a_t), np.array(t_t), np.array(v1), np.array(h_min)


# Section 4.1's start (x, y, z, theta, psi) = (-3, -6, -3, 0, psi0), goal at the origin, with
# three moving spheres near the path (the paper does not give their trajectories).
START_XYZ = (-3.0, -6.0, -3.0)
OBS_POS = np.array(((-2.0, -4.5, -2.6), (-0.8, -2.2, -1.0), (-1.5, -1.0, -2.5)))
OBS_VEL = np.array(((0.15, 0.05, 0.0), (-0.1, 0.1, 0.05), (0.0, -0.12, 0.0)))
OBS_R = np.array((0.5, 0.4, 0.6))


def start_state(psi0: float, theta0: float = 0.0) -> np.ndarray:
    x, y, z = START_XYZ
    rho, beta = math.hypot(x, y), math.atan2(-y, -x)
    return np.array((rho, beta, z, math.remainder(beta - psi0, 2 * math.pi), theta0))


@pytest.mark.parametrize("psi0", [0.0, -1.0, 2.0])
def test_heading_and_pitch_errors_decay_exactly_exponentially(psi0: float) -> None:
    y0 = start_state(psi0)
    ts, ys = rk4(closed_loop_rhs(OBS_POS, OBS_VEL, OBS_R), y0, dt=0.005, steps=600)
    a_t, t_t, _, h_min = errors_along(ts, ys, OBS_POS, OBS_VEL, OBS_R)
    assert abs(a_t[0]) > 0.05 and abs(t_t[0]) > 0.05  # a real transient to check
    np.testing.assert_allclose(a_t, a_t[0] * np.exp(-GAINS.k_alpha * ts), atol=1e-6)
    np.testing.assert_allclose(t_t, t_t[0] * np.exp(-GAINS.k_theta * ts), atol=1e-6)
    assert np.all(h_min > 0)


def nominal_start(pos0: np.ndarray, vel: np.ndarray, radius: np.ndarray) -> np.ndarray:
    y0 = start_state(0.0)
    ev = pc.evaluate_exact(pc.CylState(*y0), obstacles_at(pos0, vel, radius, 0.0), GAINS)
    y0[3], y0[4] = ev.nominal.alpha_star_rad, ev.nominal.theta_star_rad
    return y0


@pytest.mark.parametrize("moving", [False, True])
def test_v1_is_non_increasing_along_the_nominal_loop(moving: bool) -> None:
    # Static obstacles as the paper's analysis; moving ones too, since v (17) cancels their
    # contribution to dV1/dt.
    vel = OBS_VEL if moving else np.zeros_like(OBS_VEL)
    y0 = nominal_start(OBS_POS, vel, OBS_R)
    ts, ys = rk4(closed_loop_rhs(OBS_POS, vel, OBS_R), y0, dt=0.01, steps=800)
    a_t, t_t, v1, h_min = errors_along(ts, ys, OBS_POS, vel, OBS_R)
    np.testing.assert_allclose(a_t, 0.0, atol=1e-7)
    np.testing.assert_allclose(t_t, 0.0, atol=1e-7)
    assert np.all(np.diff(v1) <= 1e-9)
    assert v1[-1] < 0.1 * v1[0]  # and it actually goes somewhere
    assert np.all(h_min > 0)


def gradient_flow_21(y: np.ndarray) -> np.ndarray:
    """(21) with no obstacles: zeta = 2 c1 x1, v = k_rho vbar."""
    rho, beta, z = y
    zeta = 2 * GAINS.c1 * np.array((rho, beta, z))
    v = GAINS.k_rho * (math.tanh(rho) + math.tanh(z) ** 2)
    return -v / float(np.linalg.norm(zeta)) * np.array((zeta[0], zeta[1] / rho, zeta[2]))


def test_without_obstacles_the_loop_is_the_normalised_gradient_flow_21() -> None:
    none = np.zeros((0, 3))
    y0 = np.array((4.0, 0.8, -2.0, 0.0, 0.0))
    ev = pc.evaluate_exact(pc.CylState(*y0), pc.GoalObstacles.empty(), GAINS)
    y0[3], y0[4] = ev.nominal.alpha_star_rad, ev.nominal.theta_star_rad
    dt, steps = 0.01, 500
    _, ys = rk4(closed_loop_rhs(none, none, np.zeros(0)), y0, dt, steps)
    _, xs = rk4(lambda _t, x: gradient_flow_21(x), y0[:3], dt, steps)
    np.testing.assert_allclose(ys[:, :3], xs, atol=1e-8)
    rho, beta, z = ys[:, 0], ys[:, 1], ys[:, 2]
    # Closed form of (21) with zeta = 2 c1 x1: d(beta)/d(rho) = beta / rho^2 and z/rho constant,
    # so beta = beta0 exp(1/rho0 - 1/rho).
    np.testing.assert_allclose(z / rho, z[0] / rho[0], rtol=1e-7)
    np.testing.assert_allclose(beta, beta[0] * np.exp(1 / rho[0] - 1 / rho), rtol=1e-5, atol=1e-9)
    assert rho[-1] < 0.5 * rho[0]
    # theta follows theta* -> elevation of the approach (docs/paper.md §4), not 0.
    np.testing.assert_allclose(
        ys[-1, 4], math.atan2(z[-1], math.hypot(rho[-1], beta[-1])), atol=1e-7
    )
