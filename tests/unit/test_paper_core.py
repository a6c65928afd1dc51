"""The paper law's core: every analytic derivative against central finite differences,
the fast paths against the reference, the scalar path against the numpy path, and the guards."""

from __future__ import annotations

import math

import numpy as np
import pytest

from companion.control import paper_core as pc

C1, C2 = 1.0, 0.25
GAINS = pc.LawGains()


def random_case(
    rng: np.random.Generator, m: int, clearance: float = 0.3
) -> tuple[pc.CylState, pc.GoalObstacles]:
    """A random valid state: every h_i and h_oi comfortably positive."""
    while True:
        state = pc.CylState(
            rho_m=float(rng.uniform(0.5, 6.0)),
            beta_rad=float(rng.uniform(-4.0, 4.0)),  # continuous beta may leave (-pi, pi]
            z_m=float(rng.uniform(-4.0, 4.0)),
            alpha_rad=float(rng.uniform(-math.pi, math.pi)),
            theta_rad=float(rng.uniform(-1.2, 1.2)),
        )
        obs = pc.GoalObstacles(
            rng.uniform(-5.0, 5.0, (m, 3)), rng.uniform(-1.0, 1.0, (m, 3)), rng.uniform(0.2, 1.0, m)
        )
        d = pc.v1_derivatives(
            state.rho_m, state.beta_rad, state.z_m, obs.pos_m, obs.radius_m, c1=C1, c2=C2
        )
        if m == 0 or (d.h.min() > clearance and d.h_goal.min() > clearance):
            return state, obs


def v1_at(x1: np.ndarray, pos: np.ndarray, radius: np.ndarray) -> float:
    return pc.v1_value(x1[0], x1[1], x1[2], pos, radius, c1=C1, c2=C2)


def zeta_at(x1: np.ndarray, pos: np.ndarray, radius: np.ndarray) -> np.ndarray:
    return pc.v1_derivatives(x1[0], x1[1], x1[2], pos, radius, c1=C1, c2=C2).zeta


def x1_of(state: pc.CylState) -> np.ndarray:
    return np.array((state.rho_m, state.beta_rad, state.z_m))


SEEDS = range(12)
EPS = 1e-6


@pytest.mark.parametrize("seed", SEEDS)
def test_zeta_is_the_true_gradient_of_v1(seed: int) -> None:
    state, obs = random_case(np.random.default_rng(seed), m=1 + seed % 5)
    x1 = x1_of(state)
    fd = [
        (
            v1_at(x1 + EPS * e, obs.pos_m, obs.radius_m)
            - v1_at(x1 - EPS * e, obs.pos_m, obs.radius_m)
        )
        / (2 * EPS)
        for e in np.eye(3)
    ]
    np.testing.assert_allclose(zeta_at(x1, obs.pos_m, obs.radius_m), fd, rtol=1e-6, atol=1e-6)


def test_paper_eq_23_is_not_the_gradient() -> None:
    # docs/paper.md §2 item 2: the literal (23) has c1 x instead of 2 c1 x and flipped obstacle
    # signs in the beta and z rows. Guard against anyone "fixing" the code back to it.
    state, obs = random_case(np.random.default_rng(99), m=2)
    rho, beta, z = state.rho_m, state.beta_rad, state.z_m
    d = pc.v1_derivatives(rho, beta, z, obs.pos_m, obs.radius_m, c1=C1, c2=C2)
    xo, yo, zo = obs.pos_m.T
    lr = np.log(d.h_goal / d.h)
    eq23 = np.array(
        (
            C1 * rho
            - 2 * C2 * np.sum(lr * (rho + xo * math.cos(beta) + yo * math.sin(beta)) / d.h),
            C1 * beta
            - 2 * C2 * np.sum(lr * rho * (xo * math.sin(beta) - yo * math.cos(beta)) / d.h),
            C1 * z + 2 * C2 * np.sum(lr * (z - zo) / d.h),
        )
    )
    assert not np.allclose(eq23, d.zeta, rtol=1e-3)


@pytest.mark.parametrize("seed", SEEDS)
def test_hessian_matches_finite_differences_of_zeta(seed: int) -> None:
    state, obs = random_case(np.random.default_rng(100 + seed), m=1 + seed % 5)
    x1 = x1_of(state)
    d = pc.v1_derivatives(*x1, obs.pos_m, obs.radius_m, c1=C1, c2=C2)
    fd = np.column_stack(
        [
            (
                zeta_at(x1 + EPS * e, obs.pos_m, obs.radius_m)
                - zeta_at(x1 - EPS * e, obs.pos_m, obs.radius_m)
            )
            / (2 * EPS)
            for e in np.eye(3)
        ]
    )
    np.testing.assert_allclose(d.hessian, fd, rtol=1e-5, atol=1e-6)
    np.testing.assert_allclose(d.hessian, d.hessian.T, atol=1e-12)


@pytest.mark.parametrize("seed", SEEDS)
def test_zeta_obs_and_mixed_derivatives_match_finite_differences(seed: int) -> None:
    m = 1 + seed % 4
    state, obs = random_case(np.random.default_rng(200 + seed), m=m)
    x1 = x1_of(state)
    d = pc.v1_derivatives(*x1, obs.pos_m, obs.radius_m, c1=C1, c2=C2)
    for i in range(m):
        fd_v = np.zeros(3)
        fd_z = np.zeros((3, 3))
        for b, e in enumerate(np.eye(3)):
            plus, minus = obs.pos_m.copy(), obs.pos_m.copy()
            plus[i] += EPS * e
            minus[i] -= EPS * e
            fd_v[b] = (v1_at(x1, plus, obs.radius_m) - v1_at(x1, minus, obs.radius_m)) / (2 * EPS)
            fd_z[:, b] = (zeta_at(x1, plus, obs.radius_m) - zeta_at(x1, minus, obs.radius_m)) / (
                2 * EPS
            )
        np.testing.assert_allclose(d.zeta_obs[i], fd_v, rtol=1e-5, atol=1e-6)
        np.testing.assert_allclose(d.mixed[i], fd_z, rtol=1e-5, atol=1e-6)


def reference_field_values(state: pc.CylState, obs: pc.GoalObstacles) -> np.ndarray:
    d = pc.v1_derivatives(
        state.rho_m, state.beta_rad, state.z_m, obs.pos_m, obs.radius_m, c1=C1, c2=C2
    )
    hs = d.hessian
    return np.array(
        (
            d.v1,
            *d.zeta,
            hs[0, 0],
            hs[0, 1],
            hs[0, 2],
            hs[1, 1],
            hs[1, 2],
            hs[2, 2],
            float(np.sum(d.zeta_obs * obs.vel_m_s)),
            *np.einsum("iab,ib->a", d.mixed, obs.vel_m_s),
        )
    )


def field_values(f: pc.Field) -> np.ndarray:
    return np.array(f[:14], dtype=float)


@pytest.mark.parametrize("m", [0, 1, 2, 5, 40])
def test_scalar_and_numpy_paths_match_the_reference(m: int) -> None:
    rng = np.random.default_rng(300 + m)
    for _ in range(5):
        state, obs = random_case(rng, m=m, clearance=0.05) if m < 40 else random_far(rng, m)
        ref = reference_field_values(state, obs)
        fs = pc.field_scalar(
            state.rho_m, state.beta_rad, state.z_m, pc.obstacle_rows(*obs), c1=C1, c2=C2
        )
        fn = pc.field_numpy(state.rho_m, state.beta_rad, state.z_m, obs, c1=C1, c2=C2)
        scale = np.maximum(1.0, np.abs(ref))
        np.testing.assert_allclose(field_values(fs) / scale, ref / scale, atol=1e-10)
        np.testing.assert_allclose(field_values(fn) / scale, ref / scale, atol=1e-10)
        np.testing.assert_allclose(fs.h, fn.h, rtol=1e-12, atol=1e-9)
        np.testing.assert_allclose(fs.h_goal, fn.h_goal, rtol=1e-12, atol=1e-9)
        assert fs.valid and fn.valid


def random_far(rng: np.random.Generator, m: int) -> tuple[pc.CylState, pc.GoalObstacles]:
    """Many obstacles spread out (a dense random cloud would put the vehicle inside one)."""
    state = pc.CylState(2.0, 0.4, -1.0, 0.1, 0.2)
    pos = rng.uniform(-30.0, 30.0, (m, 3))
    pos[:, 2] = rng.uniform(-10.0, 10.0, m)
    obs = pc.GoalObstacles(pos, rng.uniform(-1.0, 1.0, (m, 3)), rng.uniform(0.2, 0.6, m))
    d = pc.v1_derivatives(state.rho_m, state.beta_rad, state.z_m, pos, obs.radius_m, c1=C1, c2=C2)
    keep = (d.h > 0.05) & (d.h_goal > 0.05)
    return state, pc.GoalObstacles(pos[keep], obs.vel_m_s[keep], obs.radius_m[keep])


def test_scalar_and_numpy_paths_agree_when_some_obstacles_are_invalid() -> None:
    rng = np.random.default_rng(7)
    state, obs = random_case(rng, m=6)
    pos = obs.pos_m.copy()
    # The vehicle sits at (-rho cos beta, -rho sin beta, z): put obstacle 1's centre there.
    pos[1] = (
        -state.rho_m * math.cos(state.beta_rad),
        -state.rho_m * math.sin(state.beta_rad),
        state.z_m,
    )
    pos[4] = (0.1, 0.0, 0.0)  # obstacle 4's zone covers the goal
    bad = pc.GoalObstacles(pos, obs.vel_m_s, obs.radius_m)
    fs = pc.field_scalar(
        state.rho_m, state.beta_rad, state.z_m, pc.obstacle_rows(*bad), c1=C1, c2=C2
    )
    fn = pc.field_numpy(state.rho_m, state.beta_rad, state.z_m, bad, c1=C1, c2=C2)
    assert not fs.valid and not fn.valid
    assert fs.h[1] < 0 and fs.h_goal[4] < 0
    np.testing.assert_allclose(field_values(fs), field_values(fn), rtol=1e-10, atol=1e-12)
    assert np.all(np.isfinite(field_values(fs)))
    # The invalid ones are left out of the sums: same as without them.
    keep = [0, 2, 3, 5]
    fk = pc.field_scalar(
        state.rho_m,
        state.beta_rad,
        state.z_m,
        pc.obstacle_rows(pos[keep], obs.vel_m_s[keep], obs.radius_m[keep]),
        c1=C1,
        c2=C2,
    )
    np.testing.assert_allclose(field_values(fs), field_values(fk), rtol=1e-12)


def test_field_at_switches_path_without_changing_the_result() -> None:
    state, obs = random_case(np.random.default_rng(11), m=5)
    a = pc.evaluate_exact(state, obs, scalar_max_obstacles=100)
    b = pc.evaluate_exact(state, obs, scalar_max_obstacles=0)
    np.testing.assert_allclose(field_values(a.field), field_values(b.field), rtol=1e-12)
    np.testing.assert_allclose(a.rates, b.rates, rtol=1e-10, atol=1e-12)


def stars(state: pc.CylState, obs: pc.GoalObstacles) -> tuple[float, float]:
    e = pc.evaluate_exact(state, obs)
    return e.nominal.alpha_star_rad, e.nominal.theta_star_rad


def moved(
    state: pc.CylState, obs: pc.GoalObstacles, x1_dot: np.ndarray, t: float
) -> tuple[pc.CylState, pc.GoalObstacles]:
    s = pc.CylState(
        state.rho_m + t * x1_dot[0],
        state.beta_rad + t * x1_dot[1],
        state.z_m + t * x1_dot[2],
        state.alpha_rad,
        state.theta_rad,
    )
    return s, pc.GoalObstacles(obs.pos_m + t * obs.vel_m_s, obs.vel_m_s, obs.radius_m)


def model_2_x1_dot(state: pc.CylState, speed: float) -> np.ndarray:
    ct = math.cos(state.theta_rad)
    return speed * np.array(
        (
            -math.cos(state.alpha_rad) * ct,
            math.sin(state.alpha_rad) * ct / state.rho_m,
            -math.sin(state.theta_rad),
        )
    )


@pytest.mark.parametrize("seed", SEEDS)
def test_star_rates_match_finite_differences_along_the_motion(seed: int) -> None:
    # Move the state along x1_dot (model (2) at the actual alpha, theta and commanded speed) and
    # the obstacles along eta; difference alpha*, theta*.
    state, obs = random_case(np.random.default_rng(400 + seed), m=seed % 5)
    ev = pc.evaluate_exact(state, obs)
    for speed in (ev.nominal.speed_m_s, 0.37):  # the law's v, and an arbitrary (gated) speed
        a_dot, t_dot = pc.star_rates(ev.field, ev.nominal, state, speed_m_s=speed, rho_floor_m=1e-9)
        x1_dot = model_2_x1_dot(state, speed)
        dt = 1e-6
        ap, tp = stars(*moved(state, obs, x1_dot, dt))
        am, tm = stars(*moved(state, obs, x1_dot, -dt))
        fd_a = math.remainder(ap - am, 2 * math.pi) / (2 * dt)
        np.testing.assert_allclose(a_dot, fd_a, rtol=1e-5, atol=1e-5)
        np.testing.assert_allclose(t_dot, (tp - tm) / (2 * dt), rtol=1e-5, atol=1e-5)


def test_without_obstacles_the_law_is_goal_seeking() -> None:
    state = pc.CylState(2.0, 0.5, -1.5, 0.2, 0.1)
    ev = pc.evaluate_exact(state, pc.GoalObstacles.empty())
    assert ev.field.v1 == pytest.approx(C1 * (2.0**2 + 0.5**2 + 1.5**2))
    np.testing.assert_allclose(
        (ev.field.zeta_rho, ev.field.zeta_beta, ev.field.zeta_z), (4.0, 1.0, -3.0)
    )
    assert ev.nominal.alpha_star_rad == pytest.approx(math.atan2(-0.5, 2.0))
    assert ev.nominal.theta_star_rad == pytest.approx(math.atan2(-1.5, math.hypot(2.0, 0.5)))
    assert ev.nominal.speed_m_s == pytest.approx(math.tanh(2.0) + math.tanh(-1.5) ** 2)
    assert ev.field.h.shape == (0,)
    assert ev.guards == ()


def test_omega1_and_omega2_follow_eqs_6_and_7() -> None:
    state, obs = random_case(np.random.default_rng(5), m=3)
    ev = pc.evaluate_exact(state, obs)
    r, n = ev.rates, ev.nominal
    v = n.speed_m_s
    beta_dot = v / state.rho_m * math.sin(state.alpha_rad) * math.cos(state.theta_rad)
    a_t = math.remainder(state.alpha_rad - n.alpha_star_rad, 2 * math.pi)
    t_t = state.theta_rad - n.theta_star_rad
    assert r.omega1_rad_s == pytest.approx(GAINS.k_alpha * a_t + beta_dot - r.alpha_star_dot_rad_s)
    assert r.omega2_rad_s == pytest.approx(-GAINS.k_theta * t_t + r.theta_star_dot_rad_s)


def test_speed_17_cancels_the_obstacle_motion_in_v1_dot() -> None:
    # On the nominal manifold (alpha = alpha*, theta = theta*): dV1/dt = k_rho vbar zeta^T f1.
    state, obs = random_case(np.random.default_rng(6), m=3)
    ev = pc.evaluate_exact(state, obs)
    s = state._replace(alpha_rad=ev.nominal.alpha_star_rad, theta_rad=ev.nominal.theta_star_rad)
    x1_dot = model_2_x1_dot(s, ev.nominal.speed_m_s)
    zeta = np.array((ev.field.zeta_rho, ev.field.zeta_beta, ev.field.zeta_z))
    v1_dot = float(zeta @ x1_dot) + ev.field.zeta_obs_eta
    vbar = math.tanh(state.rho_m) + math.tanh(state.z_m) ** 2
    assert v1_dot == pytest.approx(vbar * ev.nominal.descent, rel=1e-9)
    assert v1_dot < 0


def make_field(zeta: tuple[float, float, float], zeta_obs_eta: float) -> pc.Field:
    return pc.Field(
        1.0, *zeta, 2.0, 0.1, 0.0, 2.0, 0.0, 2.0, zeta_obs_eta, 0.3, -0.2, 0.1,
        np.ones(1), np.ones(1), True,
    )  # fmt: skip


@pytest.mark.parametrize(
    ("zeta", "expected"),
    [
        ((0.0, 0.0, 0.0), {"zeta_bar_zero", "zeta_zero", "descent_floor"}),
        ((0.0, 0.0, 0.7), {"zeta_bar_zero"}),
        ((1e-13, 0.0, 0.0), {"zeta_bar_zero", "zeta_zero", "descent_floor"}),
    ],
)
def test_guards_keep_the_law_finite_where_zeta_vanishes(
    zeta: tuple[float, float, float], expected: set[str]
) -> None:
    field = make_field(zeta, zeta_obs_eta=0.8)
    state = pc.CylState(1.0, 0.2, 0.3, 0.4, 0.1)
    nom = pc.nominal(field, state, k_rho=1.0, descent_floor=1e-9, rho_floor_m=1e-9)
    rates = pc.backstep_rates(
        field, nom, state, speed_m_s=nom.speed_m_s, k_alpha=1.0, k_theta=3.0, rho_floor_m=1e-9
    )
    assert set(nom.guards) == expected
    assert all(math.isfinite(x) for x in (*nom[:4], *rates))


def test_descent_floor_bounds_the_compensation_term() -> None:
    field = make_field((1e-3, 0.0, 0.0), zeta_obs_eta=0.5)
    state = pc.CylState(1.0, 0.0, 0.0, 0.0, 0.0)
    loose = pc.nominal(field, state, k_rho=1.0, descent_floor=1e-9, rho_floor_m=1e-9)
    tight = pc.nominal(field, state, k_rho=1.0, descent_floor=0.05, rho_floor_m=1e-9)
    assert loose.speed_m_s == pytest.approx(math.tanh(1.0) + 0.5 / 1e-3)
    assert tight.speed_m_s == pytest.approx(math.tanh(1.0) + 0.5 / 0.05)
    assert "descent_floor" in tight.guards and "descent_floor" not in loose.guards


def test_rho_floor_keeps_the_rates_finite_at_the_goal_axis() -> None:
    state = pc.CylState(0.0, 0.3, -0.5, 1.0, 0.0)
    ev = pc.evaluate_exact(state, pc.GoalObstacles.empty(), rho_floor_m=1e-3)
    assert "rho_floor" in ev.guards
    assert all(math.isfinite(x) for x in (*ev.nominal[:4], *ev.rates))
