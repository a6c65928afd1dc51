"""Frame transforms and angle wrapping: every sign flip of the project lives here.

Frames (NED end to end, see the paper's model (1) and docs/paper.md §1):

* **NED**: x North, y East, z Down; heading ``psi`` from North toward East; path pitch ``theta``
  nose-up positive, so ``z_dot = -v sin(theta)``.
* **Goal frame**: origin at the goal, rotated by the goal yaw ``psi_g``::

      p' = Rz(-psi_g) (p - p_g),   psi' = psi - psi_g

  Free vectors (velocities) rotate by ``Rz(-psi_g)`` only. Obstacle coordinates in the paper's
  ``h_i`` are *obstacle centre minus goal* in this frame.
* **Cylindrical** (the paper's model (2))::

      rho = |(x', y')|,  beta = atan2(-y', -x'),  z = z',  alpha = beta - psi'

  so the vehicle sits at ``(x', y') = (-rho cos beta, -rho sin beta)`` and ``beta`` is the
  bearing *from the vehicle to the goal* in the goal frame.

Everything here is pure (no I/O, no state) and works on plain floats or numpy arrays.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from typing import NamedTuple

import numpy as np

from companion.types import FloatArray

TAU = 2.0 * math.pi


def wrap_pi(angle_rad: float) -> float:
    """Wrap an angle to the half-open interval (-pi, pi].

    The one angle wrap of the project (the laws, the simulator and the mock use it). Exact, with
    no rounding, for |angle| <= 3 pi, which covers the difference of two wrapped angles: a
    subtraction of 2 pi from a number between pi and 4 pi is exact (Sterbenz). Beyond, it is
    Python's float modulo, within an ulp or two of exact. Plain arithmetic, so that numba also
    compiles it into the default law's kernel (`companion.control.kernel`).

    Args:
        angle_rad: Any finite angle, radians (nan gives nan).

    Returns:
        The equivalent angle in (-pi, pi].
    """
    if angle_rad > math.pi:
        wrapped = angle_rad - TAU
        if wrapped <= math.pi:
            return wrapped
    elif angle_rad > -math.pi:
        return angle_rad
    else:
        wrapped = angle_rad + TAU  # -pi itself folds onto +pi
        if wrapped > -math.pi:
            return wrapped
    wrapped = angle_rad % TAU  # [0, 2 pi]
    return wrapped - TAU if wrapped > math.pi else wrapped


def unwrap_near(angle_rad: float, reference_rad: float) -> float:
    """Return ``angle_rad + 2 k pi`` closest to ``reference_rad``.

    This keeps ``beta`` continuous along a flight: the paper's V1 (16) contains ``beta**2`` on
    the domain ``beta in R``, so a wrap from +pi to -pi would be a jump of V1 (docs/paper.md §1).

    Args:
        angle_rad: An angle known modulo 2 pi (e.g. from ``atan2``).
        reference_rad: The previous (continuous) value.

    Returns:
        The representative of ``angle_rad`` nearest to ``reference_rad``.
    """
    return reference_rad + wrap_pi(angle_rad - reference_rad)


class CylindricalPose(NamedTuple):
    """The vehicle's pose in the paper's cylindrical coordinates (model (2)).

    Attributes:
        rho_m: Horizontal distance to the goal, >= 0.
        beta_rad: Bearing from the vehicle to the goal in the goal frame, atan2(-y', -x').
        z_m: Goal-frame down coordinate z' (positive: below the goal).
        alpha_rad: Heading error beta - psi', wrapped to (-pi, pi].
    """

    rho_m: float
    beta_rad: float
    z_m: float
    alpha_rad: float


def goal_frame_rotation(goal_yaw_rad: float) -> FloatArray:
    """The matrix ``Rz(-psi_g)`` that takes NED vectors into the goal frame, shape (3, 3)."""
    c, s = math.cos(goal_yaw_rad), math.sin(goal_yaw_rad)
    return np.array(((c, s, 0.0), (-s, c, 0.0), (0.0, 0.0, 1.0)))


def goal_frame_vector(vec_ned: FloatArray, goal_yaw_rad: float) -> FloatArray:
    """Rotate free vectors (velocities) from NED into the goal frame: ``Rz(-psi_g) v``.

    Args:
        vec_ned: Shape (3,) or (m, 3).
        goal_yaw_rad: Goal yaw psi_g.

    Returns:
        The rotated vectors, same shape.
    """
    c, s = math.cos(goal_yaw_rad), math.sin(goal_yaw_rad)
    v = np.asarray(vec_ned, dtype=np.float64)
    out = np.empty_like(v)
    out[..., 0] = c * v[..., 0] + s * v[..., 1]
    out[..., 1] = -s * v[..., 0] + c * v[..., 1]
    out[..., 2] = v[..., 2]
    return out


def goal_frame_points_list(
    points_ned_m: Sequence[Sequence[float]], goal_pos_ned_m: Sequence[float], goal_yaw_rad: float
) -> list[tuple[float, float, float]]:
    """`goal_frame_point` for a few points as plain floats (no numpy per-call overhead).

    Args:
        points_ned_m: NED points, e.g. ``array.tolist()`` of shape (m, 3).
        goal_pos_ned_m: Goal position (3 floats).
        goal_yaw_rad: Goal yaw psi_g.
    """
    c, s = math.cos(goal_yaw_rad), math.sin(goal_yaw_rad)
    gx, gy, gz = goal_pos_ned_m
    return [
        (c * (x - gx) + s * (y - gy), -s * (x - gx) + c * (y - gy), z - gz)
        for x, y, z in points_ned_m
    ]


def goal_frame_vectors_list(
    vectors_ned: Sequence[Sequence[float]], goal_yaw_rad: float
) -> list[tuple[float, float, float]]:
    """`goal_frame_vector` for a few vectors as plain floats."""
    c, s = math.cos(goal_yaw_rad), math.sin(goal_yaw_rad)
    return [(c * x + s * y, -s * x + c * y, z) for x, y, z in vectors_ned]


def ned_vector_from_goal_frame(vec_goal: FloatArray, goal_yaw_rad: float) -> FloatArray:
    """Inverse of `goal_frame_vector`: ``Rz(psi_g) v'``."""
    return goal_frame_vector(vec_goal, -goal_yaw_rad)


def goal_frame_point(
    pos_ned_m: FloatArray, goal_pos_ned_m: FloatArray, goal_yaw_rad: float
) -> FloatArray:
    """Express points in the goal frame: ``p' = Rz(-psi_g)(p - p_g)``.

    Args:
        pos_ned_m: Shape (3,) or (m, 3), NED metres.
        goal_pos_ned_m: Goal position, shape (3,).
        goal_yaw_rad: Goal yaw psi_g.

    Returns:
        The points in the goal frame, same shape. For obstacle centres this is the paper's
        ``(x_oi, y_oi, z_oi)`` ("obstacle minus goal", docs/paper.md §1).
    """
    return goal_frame_vector(np.asarray(pos_ned_m, dtype=np.float64) - goal_pos_ned_m, goal_yaw_rad)


def ned_point_from_goal_frame(
    pos_goal_m: FloatArray, goal_pos_ned_m: FloatArray, goal_yaw_rad: float
) -> FloatArray:
    """Inverse of `goal_frame_point`: ``p = p_g + Rz(psi_g) p'``."""
    return ned_vector_from_goal_frame(pos_goal_m, goal_yaw_rad) + goal_pos_ned_m


def cylindrical_from_goal_frame(
    x_m: float, y_m: float, z_m: float, yaw_goal_rad: float
) -> CylindricalPose:
    """Cylindrical coordinates of a goal-frame pose.

    Args:
        x_m: Goal-frame x'.
        y_m: Goal-frame y'.
        z_m: Goal-frame z' (down).
        yaw_goal_rad: Goal-frame heading psi' = psi - psi_g.

    Returns:
        ``(rho, beta, z, alpha)`` with beta in (-pi, pi] (use `unwrap_near` for continuity) and
        alpha = beta - psi' wrapped to (-pi, pi]. At rho = 0, beta = atan2(-0., -0.) is defined
        by IEEE rules but meaningless; callers guard rho -> 0.
    """
    rho = math.hypot(x_m, y_m)
    beta = math.atan2(-y_m, -x_m)
    return CylindricalPose(rho, beta, z_m, wrap_pi(beta - yaw_goal_rad))


def goal_frame_from_cylindrical(rho_m: float, beta_rad: float, z_m: float) -> FloatArray:
    """Goal-frame position of the cylindrical point: ``(-rho cos beta, -rho sin beta, z)``."""
    return np.array((-rho_m * math.cos(beta_rad), -rho_m * math.sin(beta_rad), z_m))


def cylindrical_from_ned(
    pos_ned_m: FloatArray, yaw_rad: float, goal_pos_ned_m: FloatArray, goal_yaw_rad: float
) -> CylindricalPose:
    """Cylindrical coordinates of an NED pose relative to a goal (docs/paper.md §1).

    Args:
        pos_ned_m: Vehicle position, NED, shape (3,).
        yaw_rad: Vehicle heading psi.
        goal_pos_ned_m: Goal position, NED, shape (3,).
        goal_yaw_rad: Goal heading psi_g.

    Returns:
        The `CylindricalPose`; beta in (-pi, pi].
    """
    c, s = math.cos(goal_yaw_rad), math.sin(goal_yaw_rad)
    dx = float(pos_ned_m[0] - goal_pos_ned_m[0])
    dy = float(pos_ned_m[1] - goal_pos_ned_m[1])
    dz = float(pos_ned_m[2] - goal_pos_ned_m[2])
    return cylindrical_from_goal_frame(
        c * dx + s * dy, -s * dx + c * dy, dz, yaw_rad - goal_yaw_rad
    )


def yaw_from_cylindrical(beta_rad: float, alpha_rad: float, goal_yaw_rad: float) -> float:
    """NED heading of a cylindrical pose: ``psi = psi' + psi_g = beta - alpha + psi_g``, wrapped."""
    return wrap_pi(beta_rad - alpha_rad + goal_yaw_rad)


def ned_velocity(speed_m_s: float, pitch_rad: float, yaw_rad: float) -> FloatArray:
    """Velocity of model (1): ``v (cos theta cos psi, cos theta sin psi, -sin theta)`` in NED.

    Args:
        speed_m_s: Speed along the path v (may be negative: flying backwards along the nose).
        pitch_rad: Path pitch theta, nose-up positive.
        yaw_rad: Heading psi.
    """
    ct = math.cos(pitch_rad)
    return np.array(
        (
            speed_m_s * ct * math.cos(yaw_rad),
            speed_m_s * ct * math.sin(yaw_rad),
            -speed_m_s * math.sin(pitch_rad),
        )
    )
