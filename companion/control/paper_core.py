"""The mathematical core of the paper's law on the cylindrical model (2), corrected (docs/paper.md).

State / inputs / outputs / parameters
-------------------------------------
state:   x1 = (rho, beta, z) -- goal-frame cylindrical position (beta continuous, unwrapped);
         x2 source (alpha, theta) -- heading error beta - psi' and path pitch.
inputs:  m spherical obstacles in the goal frame: centre *minus goal* o_i = (x_oi, y_oi, z_oi),
         velocity eta_oi = d(o_i)/dt, safety radius R_i (docs/paper.md §1).
outputs: V1 (16), h_i, alpha* (19), theta* (20), speed v (17)-(18), their exact time
         derivatives alpha*_dot, theta*_dot, and the rates omega1 (6) = psi_dot, omega2 (7).
params:  c1, c2 (16), k_rho (17), k_alpha (6), k_theta (7), and the numerical guards
         ``rho_floor_m`` and ``descent_floor``.

Definitions (checked against finite differences in tests/unit/test_paper_core.py)::

    h_i   = (rho cos b + x_oi)^2 + (rho sin b + y_oi)^2 + (z - z_oi)^2 - R_i^2       (Sec. 2.2)
    h_oi  = x_oi^2 + y_oi^2 + z_oi^2 - R_i^2         (the goal's own clearance)
    L_i   = ln(h_oi / h_i)
    B     = 1/2 sum_i L_i^2                          (15), square OUTSIDE the log (docs/paper.md §1)
    V1    = c1 (rho^2 + beta^2 + z^2) + c2 B         (16)

With g_i = dh_i/dx1 = 2 (rho + a_i, rho b_i, z - z_oi), a_i = x_oi cos b + y_oi sin b,
b_i = y_oi cos b - x_oi sin b, the TRUE gradient (NOT eq. (23), docs/paper.md §2) is::

    zeta = dV1/dx1 = 2 c1 x1 - c2 sum_i (L_i / h_i) g_i
    d2V1/dx1^2     = 2 c1 I + c2 sum_i [ (1 + L_i) g_i g_i^T / h_i^2 - (L_i / h_i) d2h_i/dx1^2 ]
    zeta_oi        = dV1/do_i = c2 L_i (2 o_i / h_oi - q_i / h_i),   q_i = dh_i/do_i
    d(zeta)/d(o_i) = -c2 [ g_i (dL_i/do_i)^T / h_i + L_i (dg_i/do_i) / h_i - L_i g_i q_i^T / h_i^2 ]

and the law::

    vbar      = tanh(rho) + tanh(z)^2                                        (18)
    zeta^T f1 = -(zeta_rho^2 + zeta_beta^2 / rho + zeta_z^2) / |zeta|        (10) at (19)-(20)
    v         = k_rho vbar - (sum_i zeta_oi . eta_oi) / (zeta^T f1)          (17)
    alpha*    = atan2(-zeta_beta, zeta_rho)                                  (19)
    theta*    = atan2(zeta_z, |zeta_bar|),  zeta_bar = (zeta_rho, zeta_beta) (20)
    omega1    = k_alpha alpha~ + (v / rho) sin(alpha) cos(theta) - alpha*_dot  (6)
    omega2    = -k_theta theta~ + theta*_dot                                   (7)

Time derivatives (the feed-forward). alpha* and theta* are functions of zeta only, and zeta is a
function of x1 and of the obstacle positions, so by the chain rule::

    zeta_dot     = (d2V1/dx1^2) x1_dot + sum_i (d zeta / d o_i) eta_oi
    alpha*_dot   = (zeta_beta zeta_rho_dot - zeta_rho zeta_beta_dot) / |zeta_bar|^2
    theta*_dot   = (|zeta_bar| zeta_z_dot - zeta_z |zeta_bar|_dot) / |zeta|^2

where ``x1_dot`` is model (2) at the ACTUAL heading error and pitch and at the speed v that is
actually commanded: ``x1_dot = v (-cos a cos t, sin a cos t / rho, -sin t)``. v itself depends on
zeta (17) but it multiplies x1_dot only: zeta_dot needs v's value, not its derivative, so v is
computed first (and, in the practical variant, gated/clipped), then x1_dot, then zeta_dot. The
same v enters the (v/rho) term of (6); with both consistent, alpha~_dot = -k_alpha alpha~ exactly
(docs/paper.md §3: the check that the feed-forward is right).

Two evaluation paths give the same numbers: a scalar pure-Python loop (small m: numpy's per-call
overhead dominates) and a vectorised numpy path (large m); `field_at` picks by ``m``.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from typing import NamedTuple

import numpy as np

from companion.frames import wrap_pi
from companion.types import FloatArray

#: Up to this many obstacles the scalar path is used: bench/bench_paper.py measured the two
#: paths equal at m ~ 30 on the 2-core target (about 48 us each), numpy 3x faster at m = 100.
SCALAR_MAX_OBSTACLES = 30

#: Squared-norm threshold under which |zeta_bar| or |zeta| counts as zero (angle undefined).
_TINY_SQ = 1e-24

#: One obstacle as the scalar path consumes it, goal frame:
#: (x_oi, y_oi, z_oi, R_i, eta_x, eta_y, eta_z, h_oi, o_i . eta_oi). The last two depend on the
#: obstacle only, so whoever builds the rows computes them once (see `obstacle_rows`).
ObstacleRow = tuple[float, float, float, float, float, float, float, float, float]


class CylState(NamedTuple):
    """The state of model (2): x1 = (rho, beta, z) and the heading error and path pitch.

    Attributes:
        rho_m: Horizontal distance to the goal, >= 0.
        beta_rad: Continuous (unwrapped) bearing beta.
        z_m: Goal-frame z' (down).
        alpha_rad: Heading error alpha = beta - psi'.
        theta_rad: Path pitch theta, nose-up positive.
    """

    rho_m: float
    beta_rad: float
    z_m: float
    alpha_rad: float
    theta_rad: float


class GoalObstacles(NamedTuple):
    """Obstacles in the goal frame, as the paper's h_i uses them (docs/paper.md §1).

    Attributes:
        pos_m: Centre minus goal, goal frame, shape (m, 3).
        vel_m_s: eta_oi, the time derivative of ``pos_m``, shape (m, 3).
        radius_m: Safety radii R_i, shape (m,).
    """

    pos_m: FloatArray
    vel_m_s: FloatArray
    radius_m: FloatArray

    @staticmethod
    def empty() -> GoalObstacles:
        """Zero obstacles."""
        return GoalObstacles(np.zeros((0, 3)), np.zeros((0, 3)), np.zeros(0))


class LawGains(NamedTuple):
    """Gains of the paper's law; defaults from Section 4.1.

    Attributes:
        k_rho: Speed gain of (17).
        k_alpha: Heading-error gain of (6).
        k_theta: Pitch-error gain of (7).
        c1: Weight of the quadratic term of V1 (16).
        c2: Weight of the barrier B in V1 (16).
    """

    k_rho: float = 1.0
    k_alpha: float = 1.0
    k_theta: float = 3.0
    c1: float = 1.0
    c2: float = 0.25


#: The gains of the paper's Section 4.1 simulation.
SECTION_4_1_GAINS = LawGains()


class V1Derivatives(NamedTuple):
    """Full value, gradients and second derivatives of V1 at one point (reference form).

    Attributes:
        v1: V1 (16).
        h: h_i per obstacle, m^2, shape (m,).
        h_goal: h_oi per obstacle, m^2, shape (m,).
        zeta: dV1/dx1, x1 = (rho, beta, z), shape (3,).
        hessian: d2V1/dx1^2, shape (3, 3).
        zeta_obs: dV1/do_i, goal-frame obstacle-minus-goal coordinates, shape (m, 3).
        mixed: mixed[i, a, b] = d zeta_a / d o_i,b, shape (m, 3, 3).
    """

    v1: float
    h: FloatArray
    h_goal: FloatArray
    zeta: FloatArray
    hessian: FloatArray
    zeta_obs: FloatArray
    mixed: FloatArray


def v1_value(
    rho_m: float,
    beta_rad: float,
    z_m: float,
    obs_pos_m: FloatArray,
    radius_m: FloatArray,
    *,
    c1: float,
    c2: float,
) -> float:
    """V1 (16) with B (15), square outside the log; requires every h_i, h_oi > 0.

    Args:
        rho_m: Horizontal distance to the goal.
        beta_rad: Continuous bearing beta.
        z_m: Goal-frame z'.
        obs_pos_m: Obstacle centre minus goal, goal frame, shape (m, 3).
        radius_m: Safety radii, shape (m,).
        c1: Weight of the quadratic term.
        c2: Weight of the barrier.
    """
    return v1_derivatives(rho_m, beta_rad, z_m, obs_pos_m, radius_m, c1=c1, c2=c2).v1


def v1_derivatives(
    rho_m: float,
    beta_rad: float,
    z_m: float,
    obs_pos_m: FloatArray,
    radius_m: FloatArray,
    *,
    c1: float,
    c2: float,
) -> V1Derivatives:
    """Reference (clear, full-matrix) V1, zeta, Hessian, zeta_oi and mixed derivatives.

    This is the readable statement of the formulas in the module docstring; the fast paths
    (`field_scalar`, `field_numpy`) are tested against it, and it against finite differences.

    Args:
        rho_m: Horizontal distance to the goal.
        beta_rad: Continuous bearing beta.
        z_m: Goal-frame z'.
        obs_pos_m: Obstacle centre minus goal, goal frame, shape (m, 3).
        radius_m: Safety radii, shape (m,).
        c1: Weight of the quadratic term.
        c2: Weight of the barrier.

    Returns:
        The `V1Derivatives`; requires every h_i > 0 and h_oi > 0 (else logs are nan).
    """
    o = np.asarray(obs_pos_m, dtype=np.float64).reshape(-1, 3)
    r = np.asarray(radius_m, dtype=np.float64).reshape(-1)
    m = o.shape[0]
    cb, sb = math.cos(beta_rad), math.sin(beta_rad)
    xo, yo, zo = o[:, 0], o[:, 1], o[:, 2]
    dx = rho_m * cb + xo
    dy = rho_m * sb + yo
    dz = z_m - zo
    h = dx * dx + dy * dy + dz * dz - r * r
    h_goal = np.einsum("ij,ij->i", o, o) - r * r
    log_ratio = np.log(h_goal) - np.log(h)
    x1 = np.array((rho_m, beta_rad, z_m))
    v1 = c1 * float(x1 @ x1) + 0.5 * c2 * float(log_ratio @ log_ratio)

    a = xo * cb + yo * sb
    b = yo * cb - xo * sb
    # g_i = dh_i/dx1
    g = np.stack((2.0 * (rho_m + a), 2.0 * rho_m * b, 2.0 * dz), axis=1)
    zeta = 2.0 * c1 * x1 - c2 * ((log_ratio / h) @ g)

    # d2h_i/dx1^2: h is quadratic in rho and z, trigonometric in beta, no rho-z / beta-z terms.
    hh = np.zeros((m, 3, 3))
    hh[:, 0, 0] = 2.0
    hh[:, 0, 1] = hh[:, 1, 0] = 2.0 * b
    hh[:, 1, 1] = -2.0 * rho_m * a
    hh[:, 2, 2] = 2.0
    ggt = g[:, :, None] * g[:, None, :]
    hessian = 2.0 * c1 * np.eye(3) + c2 * (
        np.einsum("i,ijk->jk", (1.0 + log_ratio) / (h * h), ggt)
        - np.einsum("i,ijk->jk", log_ratio / h, hh)
    )

    # q_i = dh_i/do_i (o_i enters h_i as +x_oi, +y_oi, -z_oi); dL_i/do_i.
    q = np.stack((2.0 * dx, 2.0 * dy, -2.0 * dz), axis=1)
    dlog_do = 2.0 * o / h_goal[:, None] - q / h[:, None]
    zeta_obs = c2 * log_ratio[:, None] * dlog_do

    # dg_i/do_i: rows (rho, beta, z), columns (x_oi, y_oi, z_oi).
    dg_do = np.zeros((m, 3, 3))
    dg_do[:, 0, 0] = 2.0 * cb
    dg_do[:, 0, 1] = 2.0 * sb
    dg_do[:, 1, 0] = -2.0 * rho_m * sb
    dg_do[:, 1, 1] = 2.0 * rho_m * cb
    dg_do[:, 2, 2] = -2.0
    mixed = -c2 * (
        g[:, :, None] * dlog_do[:, None, :] / h[:, None, None]
        + log_ratio[:, None, None] * dg_do / h[:, None, None]
        - (log_ratio / (h * h))[:, None, None] * g[:, :, None] * q[:, None, :]
    )
    return V1Derivatives(v1, h, h_goal, zeta, hessian, zeta_obs, mixed)


class Field(NamedTuple):
    """What the law needs from V1 at one point, accumulated over obstacles (fast form).

    Attributes:
        v1: V1 (16).
        zeta_rho: dV1/drho.
        zeta_beta: dV1/dbeta.
        zeta_z: dV1/dz.
        hess_rr: d2V1/drho2.
        hess_rb: d2V1/drho dbeta.
        hess_rz: d2V1/drho dz.
        hess_bb: d2V1/dbeta2.
        hess_bz: d2V1/dbeta dz.
        hess_zz: d2V1/dz2.
        zeta_obs_eta: sum_i zeta_oi . eta_oi (the obstacle-motion rate of V1, in (17)).
        mixed_eta_rho: rho row of sum_i (d zeta / d o_i) eta_oi.
        mixed_eta_beta: beta row of the same.
        mixed_eta_z: z row of the same.
        h: h_i per obstacle, m^2, shape (m,).
        h_goal: h_oi per obstacle, m^2, shape (m,).
        valid: False if some h_i <= 0 or h_oi <= 0; those obstacles are left out of every sum
            and the caller must not use the law (inside a zone / zone covering the goal).
    """

    v1: float
    zeta_rho: float
    zeta_beta: float
    zeta_z: float
    hess_rr: float
    hess_rb: float
    hess_rz: float
    hess_bb: float
    hess_bz: float
    hess_zz: float
    zeta_obs_eta: float
    mixed_eta_rho: float
    mixed_eta_beta: float
    mixed_eta_z: float
    h: FloatArray
    h_goal: FloatArray
    valid: bool


def obstacle_rows(
    pos_m: FloatArray, vel_m_s: FloatArray, radius_m: FloatArray
) -> list[ObstacleRow]:
    """Pack goal-frame obstacle arrays into the rows `field_scalar` consumes."""
    return rows_from_lists(pos_m.tolist(), vel_m_s.tolist(), radius_m.tolist())


def rows_from_lists(
    pos_m: Sequence[Sequence[float]],
    vel_m_s: Sequence[Sequence[float]],
    radius_m: Sequence[float],
) -> list[ObstacleRow]:
    """Rows from goal-frame centres-minus-goal, velocities and radii given as plain floats.

    Adds the per-obstacle constants h_oi = |o_i|^2 - R_i^2 and o_i . eta_oi.
    """
    return [
        (x, y, z, r, ex, ey, ez, x * x + y * y + z * z - r * r, x * ex + y * ey + z * ez)
        for (x, y, z), (ex, ey, ez), r in zip(pos_m, vel_m_s, radius_m, strict=True)
    ]


def field_scalar(
    rho_m: float,
    beta_rad: float,
    z_m: float,
    rows: Sequence[ObstacleRow],
    *,
    c1: float,
    c2: float,
) -> Field:
    """Accumulate the `Field` with a pure-Python loop (fast for small m).

    The algebra is the module docstring's, rearranged to save operations: halved vectors
    u = g/2 = (rho + a, rho b, z - z_o) and q/2, s1 = 2 c2 L / h, s2 = 4 c2 (1 + L) / h^2, and
    h = h_o + rho^2 + z^2 + 2 rho a - 2 z z_o (expanding the squares of Sec. 2.2).

    Args:
        rho_m: Horizontal distance to the goal.
        beta_rad: Continuous bearing beta.
        z_m: Goal-frame z'.
        rows: One `ObstacleRow` per obstacle, goal frame.
        c1: Weight of the quadratic term.
        c2: Weight of the barrier.
    """
    log = math.log
    cb, sb = math.cos(beta_rad), math.sin(beta_rad)
    rz_sq = rho_m * rho_m + z_m * z_m
    rho2, z2 = 2.0 * rho_m, 2.0 * z_m
    c2x2, c2x4 = 2.0 * c2, 4.0 * c2
    bsum = g0 = g1 = g2 = 0.0
    h00 = h01 = h02 = h11 = h12 = h22 = 0.0
    zoe = m0 = m1 = m2 = 0.0
    hs: list[float] = []
    hos: list[float] = []
    hs_append, hos_append = hs.append, hos.append
    valid = True
    for xo, yo, zo, _, ex, ey, ez, ho, oe in rows:
        a = xo * cb + yo * sb
        h = ho + rz_sq + rho2 * a - z2 * zo
        hs_append(h)
        hos_append(ho)
        if not (h > 0.0 and ho > 0.0):  # also catches nan
            valid = False
            continue
        lr = log(ho) - log(h)  # not log(ho / h): the ratio can underflow to 0
        bsum += lr * lr
        inv_h = 1.0 / h
        # Shared left-to-right prefixes (performance; the same floats): c2x2 * lr * x is
        # (c2x2 * lr) * x and s1 * rho_m * x is (s1 * rho_m) * x.
        cl = c2x2 * lr
        s1 = cl * inv_h
        s1r = s1 * rho_m
        s2 = c2x4 * (1.0 + lr) * inv_h * inv_h
        u0 = rho_m + a
        b = yo * cb - xo * sb
        u1 = rho_m * b
        dz = z_m - zo
        g0 += s1 * u0
        g1 += s1 * u1
        g2 += s1 * dz
        t0 = s2 * u0
        t1 = s2 * u1
        t2 = s2 * dz
        # -s1 * d2h/dx1^2 / 2 = -s1 [[1, b, 0], [b, -rho a, 0], [0, 0, 1]].
        h00 += t0 * u0 - s1
        h01 += t0 * u1 - s1 * b
        h02 += t0 * dz
        h11 += t1 * u1 + s1r * a
        h12 += t1 * dz
        h22 += t2 * dz - s1
        ge0 = cb * ex + sb * ey
        qe = rho_m * ge0 + oe - z_m * ez
        zoe += cl * oe / ho - s1 * qe
        k = s2 * qe - c2x4 * oe * inv_h / ho
        m0 += k * u0 - s1 * ge0
        m1 += k * u1 - s1r * (cb * ey - sb * ex)
        m2 += k * dz + s1 * ez
    c1x2 = 2.0 * c1
    return Field(
        c1 * (rz_sq + beta_rad * beta_rad) + 0.5 * c2 * bsum,
        c1x2 * rho_m - g0,
        c1x2 * beta_rad - g1,
        c1x2 * z_m - g2,
        c1x2 + h00,
        h01,
        h02,
        c1x2 + h11,
        h12,
        c1x2 + h22,
        zoe,
        m0,
        m1,
        m2,
        np.array(hs),
        np.array(hos),
        valid,
    )


def field_numpy(
    rho_m: float,
    beta_rad: float,
    z_m: float,
    obstacles: GoalObstacles,
    *,
    c1: float,
    c2: float,
) -> Field:
    """Accumulate the `Field` with vectorised numpy (fast for large m); same maths as scalar.

    Every sum over obstacles is one dot product, which keeps the number of numpy calls (each
    about a microsecond at m = 1000) low.

    Args:
        rho_m: Horizontal distance to the goal.
        beta_rad: Continuous bearing beta.
        z_m: Goal-frame z'.
        obstacles: Goal-frame obstacles.
        c1: Weight of the quadratic term.
        c2: Weight of the barrier.
    """
    pos_m, vel_m_s, radius_m = obstacles
    cb, sb = math.cos(beta_rad), math.sin(beta_rad)
    rz_sq = rho_m * rho_m + z_m * z_m
    c2x2, c2x4 = 2.0 * c2, 4.0 * c2
    xo, yo, zo = np.ascontiguousarray(pos_m.T)
    ex, ey, ez = np.ascontiguousarray(vel_m_s.T)
    a = xo * cb + yo * sb
    ho = np.einsum("ij,ij->i", pos_m, pos_m) - radius_m * radius_m
    h = ho + (rz_sq + 2.0 * rho_m * a) - (2.0 * z_m) * zo
    h_all, ho_all = h, ho
    valid = bool(((h > 0.0) & (ho > 0.0)).all())
    if not valid:
        # Leave the offending obstacles out of every sum (as the scalar path does).
        keep = np.flatnonzero((h > 0.0) & (ho > 0.0))
        xo, yo, zo, ex, ey, ez = xo[keep], yo[keep], zo[keep], ex[keep], ey[keep], ez[keep]
        a, h, ho = a[keep], h[keep], ho[keep]
    lr = np.log(ho) - np.log(h)
    inv_h = 1.0 / h
    s1 = c2x2 * lr * inv_h
    s2 = c2x4 * (1.0 + lr) * inv_h * inv_h
    u0 = a + rho_m
    b = yo * cb - xo * sb
    u1 = rho_m * b
    dz = z_m - zo
    t0 = s2 * u0
    t1 = s2 * u1
    sum_s1 = float(s1.sum())
    ge0 = cb * ex + sb * ey
    ge1 = cb * ey - sb * ex
    oe = xo * ex + yo * ey + zo * ez
    qe = rho_m * ge0 + oe - z_m * ez
    k = s2 * qe - c2x4 * oe * inv_h / ho
    c1x2 = 2.0 * c1
    return Field(
        c1 * (rz_sq + beta_rad * beta_rad) + 0.5 * c2 * float(lr @ lr),
        c1x2 * rho_m - float(s1 @ u0),
        c1x2 * beta_rad - float(s1 @ u1),
        c1x2 * z_m - float(s1 @ dz),
        c1x2 + float(t0 @ u0) - sum_s1,
        float(t0 @ u1) - float(s1 @ b),
        float(t0 @ dz),
        c1x2 + float(t1 @ u1) + rho_m * float(s1 @ a),
        float(t1 @ dz),
        c1x2 + float((s2 * dz) @ dz) - sum_s1,
        c2x2 * float(lr @ (oe / ho)) - float(s1 @ qe),
        float(k @ u0) - float(s1 @ ge0),
        float(k @ u1) - rho_m * float(s1 @ ge1),
        float(k @ dz) + float(s1 @ ez),
        h_all,
        ho_all,
        valid,
    )


def field_at(
    rho_m: float,
    beta_rad: float,
    z_m: float,
    obstacles: GoalObstacles,
    *,
    c1: float,
    c2: float,
    scalar_max_obstacles: int = SCALAR_MAX_OBSTACLES,
) -> Field:
    """`field_scalar` for m <= ``scalar_max_obstacles``, else `field_numpy` (same result)."""
    if obstacles.radius_m.shape[0] <= scalar_max_obstacles:
        rows = obstacle_rows(*obstacles)
        return field_scalar(rho_m, beta_rad, z_m, rows, c1=c1, c2=c2)
    return field_numpy(rho_m, beta_rad, z_m, obstacles, c1=c1, c2=c2)


class Nominal(NamedTuple):
    """The virtual controls (17)-(20) at one point.

    Attributes:
        alpha_star_rad: alpha* (19); the current alpha if zeta_bar = 0 (undefined there).
        theta_star_rad: theta* (20); the current theta if zeta = 0.
        speed_m_s: v (17) with vbar (18).
        descent: zeta^T f1(x1) <= 0 (the V1 rate per unit speed), after the floor.
        guards: Names of the guards that acted (``zeta_bar_zero``, ``zeta_zero``,
            ``descent_floor``).
    """

    alpha_star_rad: float
    theta_star_rad: float
    speed_m_s: float
    descent: float
    guards: tuple[str, ...]


def nominal(
    field: Field,
    state: CylState,
    *,
    k_rho: float,
    descent_floor: float,
    rho_floor_m: float,
) -> Nominal:
    """Compute alpha* (19), theta* (20) and v (17)-(18) from the field.

    Args:
        field: The `Field` at the current point.
        state: The current state (alpha, theta are used only where alpha*, theta* are
            undefined: there the law demands no turn).
        k_rho: Speed gain of (17).
        descent_floor: Lower bound on |zeta^T f1| in the compensation term of (17); the paper's
            term diverges as zeta^T f1 -> 0 (saddles near obstacles, docs/paper.md §4).
        rho_floor_m: Lower bound on rho in the 1/rho of f1.
    """
    zr, zb, zz = field.zeta_rho, field.zeta_beta, field.zeta_z
    zbar_sq = zr * zr + zb * zb
    zeta_sq = zbar_sq + zz * zz
    guards: tuple[str, ...] = ()
    if zbar_sq > _TINY_SQ:
        alpha_star = math.atan2(-zb, zr)
    else:
        # alpha* undefined (at the goal, or at a saddle straight above/below it).
        alpha_star = state.alpha_rad
        guards += ("zeta_bar_zero",)
    rho = state.rho_m
    if zeta_sq > _TINY_SQ:
        theta_star = math.atan2(zz, math.sqrt(zbar_sq))
        inv_rho = 1.0 / (rho if rho >= rho_floor_m else rho_floor_m)
        # zeta^T f1 with cos/sin of (19)-(20) written as ratios of zeta's components.
        descent = -(zr * zr + zb * zb * inv_rho + zz * zz) / math.sqrt(zeta_sq)
    else:
        theta_star = state.theta_rad
        descent = 0.0
        guards += ("zeta_zero",)
    if descent > -descent_floor:
        descent = -descent_floor
        if field.zeta_obs_eta != 0.0:
            guards += ("descent_floor",)
    t = math.tanh(state.z_m)
    vbar = math.tanh(rho) + t * t
    # (17): the second term cancels the obstacles' contribution to dV1/dt.
    speed = k_rho * vbar - field.zeta_obs_eta / descent
    return Nominal(alpha_star, theta_star, speed, descent, guards)


def star_rates(
    field: Field,
    nom: Nominal,
    state: CylState,
    *,
    speed_m_s: float,
    rho_floor_m: float,
) -> tuple[float, float]:
    """Exact d(alpha*)/dt and d(theta*)/dt along model (2) at the given speed.

    ``zeta_dot = Hessian . x1_dot + sum_i mixed_i . eta_oi`` with
    ``x1_dot = v (-cos a cos t, sin a cos t / rho, -sin t)`` at the ACTUAL alpha, theta and the
    speed ``speed_m_s`` actually commanded; then the derivatives of the atan2 of (19), (20).

    Args:
        field: The `Field` at the current point.
        nom: The `Nominal` (tells where alpha*/theta* were undefined).
        state: The current state.
        speed_m_s: The speed v actually commanded.
        rho_floor_m: Lower bound on rho in 1/rho.

    Returns:
        ``(alpha*_dot, theta*_dot)`` in rad/s.
    """
    rho = state.rho_m
    inv_rho = 1.0 / (rho if rho >= rho_floor_m else rho_floor_m)
    ct = math.cos(state.theta_rad)
    # x1_dot from model (2) with the corrected sign of (2b) (docs/paper.md §2).
    xr = -speed_m_s * math.cos(state.alpha_rad) * ct
    xb = speed_m_s * math.sin(state.alpha_rad) * ct * inv_rho
    xz = -speed_m_s * math.sin(state.theta_rad)
    return _star_rates_along(field, xr, xb, xz)


def _star_rates_along(field: Field, xr: float, xb: float, xz: float) -> tuple[float, float]:
    """`star_rates` for a given x1_dot = (xr, xb, xz) (shared with `backstep_rates`)."""
    f = field
    dzr = f.hess_rr * xr + f.hess_rb * xb + f.hess_rz * xz + f.mixed_eta_rho
    dzb = f.hess_rb * xr + f.hess_bb * xb + f.hess_bz * xz + f.mixed_eta_beta
    dzz = f.hess_rz * xr + f.hess_bz * xb + f.hess_zz * xz + f.mixed_eta_z
    zr, zb, zz = f.zeta_rho, f.zeta_beta, f.zeta_z
    zbar_sq = zr * zr + zb * zb
    if zbar_sq > _TINY_SQ:
        # d/dt atan2(-zb, zr) and d/dt atan2(zz, |zbar|).
        alpha_star_dot = (zb * dzr - zr * dzb) / zbar_sq
        zbar = math.sqrt(zbar_sq)
        zbar_dot = (zr * dzr + zb * dzb) / zbar
        theta_star_dot = (zbar * dzz - zz * zbar_dot) / (zbar_sq + zz * zz)
    else:
        # alpha* is held at alpha (no feed-forward); |zbar| is not differentiable at 0 and
        # theta* = +-pi/2 or undefined there: take the one-sided value 0.
        alpha_star_dot = theta_star_dot = 0.0
    return alpha_star_dot, theta_star_dot


class Rates(NamedTuple):
    """Feed-forward and the angular-rate inputs (6)-(7).

    Attributes:
        alpha_star_dot_rad_s: d(alpha*)/dt, exact chain rule.
        theta_star_dot_rad_s: d(theta*)/dt, exact chain rule.
        omega1_rad_s: (6), equal to psi_dot (the yaw-rate command).
        omega2_rad_s: (7), equal to theta_dot.
        alpha_tilde_rad: wrap(alpha - alpha*).
        theta_tilde_rad: wrap(theta - theta*).
    """

    alpha_star_dot_rad_s: float
    theta_star_dot_rad_s: float
    omega1_rad_s: float
    omega2_rad_s: float
    alpha_tilde_rad: float
    theta_tilde_rad: float


def backstep_rates(
    field: Field,
    nom: Nominal,
    state: CylState,
    *,
    speed_m_s: float,
    k_alpha: float,
    k_theta: float,
    rho_floor_m: float,
) -> Rates:
    """omega1 (6) and omega2 (7) with the exact feed-forward, at the commanded speed.

    Args:
        field: The `Field` at the current point.
        nom: The `Nominal` from `nominal`.
        state: The current state.
        speed_m_s: The speed actually commanded (the same v in x1_dot and in (6)).
        k_alpha: Heading gain (6).
        k_theta: Pitch gain (7).
        rho_floor_m: Lower bound on rho in 1/rho.
    """
    # The body of `star_rates`, inlined (performance: the trigonometry is shared). Its x1_dot
    # beta component v sin(alpha) cos(theta) / rho is, operation for operation, the
    # (v / rho) sin(alpha) cos(theta) term of (6).
    alpha, theta = state.alpha_rad, state.theta_rad
    rho = state.rho_m
    inv_rho = 1.0 / (rho if rho >= rho_floor_m else rho_floor_m)
    ct = math.cos(theta)
    xr = -speed_m_s * math.cos(alpha) * ct
    beta_dot = speed_m_s * math.sin(alpha) * ct * inv_rho
    xz = -speed_m_s * math.sin(theta)
    a_dot, t_dot = _star_rates_along(field, xr, beta_dot, xz)
    # Wrap the errors (docs/paper.md §1): they are angles, the correction is the shortest turn.
    alpha_tilde = wrap_pi(alpha - nom.alpha_star_rad)
    theta_tilde = wrap_pi(theta - nom.theta_star_rad)
    omega1 = k_alpha * alpha_tilde + beta_dot - a_dot  # (6)
    omega2 = -k_theta * theta_tilde + t_dot  # (7)
    return Rates(a_dot, t_dot, omega1, omega2, alpha_tilde, theta_tilde)


class LawEval(NamedTuple):
    """One evaluation of the exact law.

    Attributes:
        field: The accumulated `Field` (V1, zeta, Hessian, ...).
        nominal: alpha*, theta*, v.
        rates: alpha*_dot, theta*_dot, omega1, omega2.
        guards: Names of every guard that acted (``zeta_bar_zero``, ``zeta_zero``,
            ``descent_floor``, ``rho_floor``).
    """

    field: Field
    nominal: Nominal
    rates: Rates
    guards: tuple[str, ...]


def evaluate_exact(
    state: CylState,
    obstacles: GoalObstacles,
    gains: LawGains = SECTION_4_1_GAINS,
    *,
    descent_floor: float = 1e-9,
    rho_floor_m: float = 1e-9,
    scalar_max_obstacles: int = SCALAR_MAX_OBSTACLES,
) -> LawEval:
    """Evaluate the paper's exact law (17)-(20), (6), (7) on the cylindrical model (2).

    No saturation; the floors only keep the numbers finite. Requires every h_i > 0 and
    h_oi > 0 (check ``result.field.valid``); `companion.control.paper.PaperLaw` handles the rest.

    Args:
        state: The current state of model (2).
        obstacles: Goal-frame obstacles.
        gains: The law's gains.
        descent_floor: Lower bound on |zeta^T f1| (a division guard here).
        rho_floor_m: Lower bound on rho in 1/rho (a division guard here).
        scalar_max_obstacles: Path switch (see `field_at`).
    """
    field = field_at(
        state.rho_m,
        state.beta_rad,
        state.z_m,
        obstacles,
        c1=gains.c1,
        c2=gains.c2,
        scalar_max_obstacles=scalar_max_obstacles,
    )
    nom = nominal(
        field, state, k_rho=gains.k_rho, descent_floor=descent_floor, rho_floor_m=rho_floor_m
    )
    rates = backstep_rates(
        field,
        nom,
        state,
        speed_m_s=nom.speed_m_s,
        k_alpha=gains.k_alpha,
        k_theta=gains.k_theta,
        rho_floor_m=rho_floor_m,
    )
    guards = nom.guards + (("rho_floor",) if state.rho_m < rho_floor_m else ())
    return LawEval(field, nom, rates, guards)
