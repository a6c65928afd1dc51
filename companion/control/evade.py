"""Evasion backup (pure): when the filter's guarantee has lapsed, fly the best escape.

Why: the lag-aware filter keeps psi1 = dh/dt + g1 h >= 0 once it holds, but a fast obstacle
can put the vehicle outside that set (a sphere circling at 2-3 m/s that starts 1 m away, or
turns toward a vehicle still at rest). There the filter asks only for psi1 to recover at rate
g2, which a lagged, acceleration-limited vehicle may not manage before contact (stress seeds
3 and 4: 4 contacts of 1000, all in the first second, each with an open-loop escape).

The backup is a gatekeeper (in the manner of backup-set safety filters): at a tick where some
obstacle closes clearly faster than the filter allows (`kernel.evade_gate`),

1. if the filtered command, held, keeps every zone and keep-in limit ``margin_m`` clear over
   the commit time and the horizon, it stands;
2. else the command is flown, in prediction, for the commit time, and from where that leaves
   the vehicle each manoeuvre of a fixed set (full speed in each of ``directions``
   directions, and hover) for the horizon: if one keeps ``margin_m``, the command stands (an
   escape is still open after it);
3. otherwise the manoeuvre of the set (or the command) with the largest minimum clearance
   from the vehicle's present state replaces the command, counted on the modelled response
   and on an instant one (ties within 1 cm: the one nearest the command). Once it has, the
   caller keeps asking for step 3 (``committed``) while the gate stays open.

Within ``margin_m`` of a zone or limit already, half the present clearance is asked for.

Predictions: the vehicle on the filter's own response model (first order with time constant
tau, acceleration-limited: the closed form of `companion.sim.lag_step` for a held command);
each obstacle in a coordinated turn at constant speed, its turn rate from the part of its
estimated acceleration across its velocity (a straight line when it has none). The set and
the sampling are fixed arrays: a few hundred microseconds per gated tick, no iteration.
"""

from __future__ import annotations

import functools
import math
from dataclasses import dataclass, field

import numpy as np

from companion.types import FloatArray

TIE_M = 0.01  # clearances this close count as equal: then the least change of command wins


@dataclass(frozen=True, slots=True)
class EvadeModel:
    """What the backup assumes and searches.

    Attributes:
        tau_s: The vehicle's velocity time constant (0: instant response).
        max_accel_m_s2: Its acceleration limit (inf: none).
        max_speed_m_s: The escape manoeuvres' speed.
        horizon_s: How long each manoeuvre is flown in prediction.
        commit_s: How long the filtered command is flown before the escape is tried.
        step_s: Prediction sampling interval.
        margin_m: The clearance an escape must keep for the filtered command to stand.
        directions: Unit escape directions, shape (n, 3).
        escapes: Derived: the escape setpoints, full speed along each direction, then hover
            (n + 1, 3), built once with the model rather than on every gated tick.
    """

    tau_s: float
    max_accel_m_s2: float
    max_speed_m_s: float
    horizon_s: float
    commit_s: float
    step_s: float
    margin_m: float
    directions: FloatArray
    escapes: FloatArray = field(init=False, repr=False, compare=False)

    def __post_init__(self) -> None:
        escapes = np.vstack((self.directions * self.max_speed_m_s, np.zeros((1, 3))))
        escapes.flags.writeable = False
        object.__setattr__(self, "escapes", escapes)


def sphere_directions(n: int) -> FloatArray:
    """``n`` unit vectors spread evenly over the sphere (Fibonacci lattice), shape (n, 3)."""
    if n < 1:
        raise ValueError("sphere_directions needs n >= 1")
    k = np.arange(n, dtype=np.float64) + 0.5
    z = 1.0 - 2.0 * k / n
    r = np.sqrt(np.maximum(0.0, 1.0 - z * z))
    phi = math.pi * (3.0 - math.sqrt(5.0)) * k
    return np.stack((r * np.cos(phi), r * np.sin(phi), z), axis=1)


def lag_positions(
    pos: FloatArray,
    vel: FloatArray,
    setpoints: FloatArray,
    times_s: FloatArray,
    *,
    tau_s: float,
    max_accel_m_s2: float,
    velocities: bool = False,
) -> tuple[FloatArray, FloatArray | None]:
    """Positions (and velocities) of the lagged response to held setpoints, in closed form.

    The response of `companion.sim.lag_step`: acceleration at the limit along the (fixed)
    error direction until |u - vel| = a_max tau, then first order.

    Args:
        pos: Start position (3,).
        vel: Start velocity (3,).
        setpoints: Held setpoints (n, 3).
        times_s: Times from the start (k,), >= 0.
        tau_s: Time constant (0: the velocity is the setpoint at once).
        max_accel_m_s2: Acceleration limit (> 0; inf for none).
        velocities: Also return the velocities (else None).

    Returns:
        (positions (n, k, 3), velocities (n, k, 3) or None).
    """
    t = times_s[None, :, None]
    u = setpoints[:, None, :]
    n = setpoints.shape[0]
    if tau_s <= 0.0:
        vels = np.broadcast_to(u, (n, times_s.shape[0], 3)) if velocities else None
        return pos + u * t, vels
    err = setpoints - vel
    s = np.sqrt(np.einsum("ij,ij->i", err, err))
    unit = err / np.where(s > 0.0, s, 1.0)[:, None]  # s = 0: err = 0, so unit = 0
    if math.isfinite(max_accel_m_s2):
        sat = max_accel_m_s2 * tau_s
        t1 = np.maximum(0.0, (s - sat) / max_accel_m_s2)[:, None, None]
        e1 = np.where((s > sat)[:, None], unit * sat, err)[:, None, :]
        acc = (unit * max_accel_m_s2)[:, None, :]
    else:  # no limit: first order from the start
        t1 = np.zeros((n, 1, 1))
        e1, acc = err[:, None, :], np.zeros((n, 1, 3))
    ta = np.minimum(t, t1)
    tb = t - ta
    decay = np.exp(-tb / tau_s)
    positions = pos + vel * ta + acc * (0.5 * ta * ta) + u * tb - e1 * (tau_s * (1.0 - decay))
    if not velocities:
        return positions, None
    return positions, np.where(t <= t1, vel + acc * ta, u - e1 * decay)


def turning_positions(
    pos: FloatArray, vel: FloatArray, accel: FloatArray, times_s: FloatArray
) -> FloatArray:
    """Obstacle centres in a coordinated turn at constant speed, shape (k, m, 3).

    Turn rate w = |a_perp| / |v| about v x a_perp, a_perp the part of the acceleration across
    the velocity: o + v sin(wt) / w + (a_perp / w^2)(1 - cos wt); a straight line where w is
    0. The part along the velocity is left out: a first-order filter's estimate of a turning
    obstacle's acceleration lags its rotation and so carries a spurious along-track part.

    Args:
        pos: Centres (m, 3).
        vel: Velocities (m, 3).
        accel: Estimated accelerations (m, 3) (zeros: straight lines).
        times_s: Times (k,).
    """
    v2 = np.einsum("ij,ij->i", vel, vel)
    moving = v2 > 1e-6
    safe_v2 = np.where(moving, v2, 1.0)
    along = np.where(moving, np.einsum("ij,ij->i", accel, vel) / safe_v2, 0.0)
    perp = accel - along[:, None] * vel
    w = np.where(moving, np.sqrt(np.einsum("ij,ij->i", perp, perp) / safe_v2), 0.0)
    t = times_s[:, None]
    turning = w > 1e-6
    if not turning.any():  # static and straight-line obstacles: no trigonometry
        line: FloatArray = pos[None, :, :] + t[:, :, None] * vel[None, :, :]
        return line
    wt = w[None, :] * t
    safe_w = np.where(turning, w, 1.0)
    s = np.where(turning[None, :], np.sin(wt) / safe_w, t)
    c = np.where(turning[None, :], (1.0 - np.cos(wt)) / (safe_w * safe_w), 0.0)
    out: FloatArray = pos[None, :, :] + s[:, :, None] * vel[None, :, :] + c[:, :, None] * perp
    return out


def _clearances(
    traj: FloatArray,
    obst: FloatArray,
    radius_m: FloatArray,
    planes: FloatArray,
    cylinder: tuple[float, float, float] | None,
) -> FloatArray:
    """Minimum over time of the clearance to every zone and keep-in limit, per manoeuvre.

    Args:
        traj: Vehicle positions (n, k, 3).
        obst: Obstacle centres at the same times (k, m, 3).
        radius_m: Radii (m,).
        planes: Keep-in planes (p, 4): inside where n.x + c >= 0.
        cylinder: Keep-in vertical cylinder (north, east, radius), or None.
    """
    best = np.full(traj.shape[0], np.inf)
    if radius_m.shape[0]:
        # |x - o|^2 = |x|^2 - 2 x.o + |o|^2, the cross terms as one batched product per time
        # (several times cheaper than the differences). The caller centres the frame on the
        # vehicle, so no large coordinates cancel.
        x = traj.transpose(1, 0, 2)  # (k, n, 3)
        d2 = (
            np.sum(x * x, axis=2)[:, :, None]
            - 2.0 * (x @ obst.transpose(0, 2, 1))
            + np.sum(obst * obst, axis=2)[:, None, :]
        )
        best = np.min(np.sqrt(np.maximum(d2, 0.0)) - radius_m, axis=(0, 2))
    if planes.shape[0]:
        inside = traj @ planes[:, :3].T + planes[:, 3]
        best = np.minimum(best, np.min(inside, axis=(1, 2)))
    if cylinder is not None:
        dn, de = traj[:, :, 0] - cylinder[0], traj[:, :, 1] - cylinder[1]
        best = np.minimum(best, np.min(cylinder[2] - np.sqrt(dn * dn + de * de), axis=1))
    return best


def evade(
    model: EvadeModel,
    pos: FloatArray,
    vel: FloatArray,
    command: FloatArray,
    *,
    obst_pos: FloatArray,
    obst_vel: FloatArray,
    obst_accel: FloatArray,
    radius_m: FloatArray,
    planes: FloatArray,
    cylinder: tuple[float, float, float] | None = None,
    committed: bool = False,
) -> FloatArray | None:
    """The escape setpoint that replaces ``command``, or None if ``command`` stands.

    Args:
        model: What to assume and search.
        pos: Vehicle position NED (3,).
        vel: Vehicle velocity NED (3,).
        command: The filtered velocity command (3,).
        obst_pos: Obstacle centres (m, 3).
        obst_vel: Obstacle velocities (m, 3).
        obst_accel: Their estimated accelerations (m, 3).
        radius_m: Radii (m,).
        planes: Keep-in planes (p, 4), inside where n.x + c >= 0 (may be empty).
        cylinder: Keep-in vertical cylinder (north, east, radius), or None.
        committed: The backup flew last tick: skip the checks that let the command stand
            (1 and 2), choose the best manoeuvre from here.
    """
    # In a frame centred on the vehicle (`_clearances` expands the squared distances).
    obst_pos = obst_pos - pos
    if planes.shape[0]:
        planes = np.concatenate((planes[:, :3], (planes[:, 3] + planes[:, :3] @ pos)[:, None]), 1)
    if cylinder is not None:
        cylinder = (cylinder[0] - float(pos[0]), cylinder[1] - float(pos[1]), cylinder[2])
    origin = np.zeros(3)
    k, t_after, t_all = _times(model.commit_s, model.horizon_s, model.step_s)
    obst_all = turning_positions(obst_pos, obst_vel, obst_accel, t_all)
    cmd = command[None, :]
    # Within the margin of a zone or limit already, no escape can keep the margin at once:
    # then half the present clearance is asked for (a zone is still never entered).
    here = np.min(np.sqrt(np.einsum("ij,ij->i", obst_pos, obst_pos)) - radius_m, initial=np.inf)
    here = min(float(here), float(np.min(planes[:, 3], initial=np.inf)))
    if cylinder is not None:
        here = min(here, cylinder[2] - math.hypot(cylinder[0], cylinder[1]))
    need = min(model.margin_m, 0.5 * max(0.0, here))
    tau, amax = model.tau_s, model.max_accel_m_s2
    escapes = model.escapes
    if not committed:
        # 1. The command itself, held: clear, it stands (most gated ticks end here, at the
        # cost of one manoeuvre).
        held, held_vel = lag_positions(
            origin, vel, cmd, t_all, tau_s=tau, max_accel_m_s2=amax, velocities=True
        )
        assert held_vel is not None
        if _clearances(held, obst_all, radius_m, planes, cylinder)[0] >= need:
            return None
        # 2. The command for the commit time, then each escape from where it leaves the vehicle.
        if _clearances(held[:, :k], obst_all[:k], radius_m, planes, cylinder)[0] >= need:
            after, _ = lag_positions(
                held[0, k - 1], held_vel[0, k - 1], escapes, t_after, tau_s=tau,
                max_accel_m_s2=amax,
            )  # fmt: skip
            if np.max(_clearances(after, obst_all[k:], radius_m, planes, cylinder)) >= need:
                return None
    # 3. No escape left after the command: the best manoeuvre from here.
    manoeuvres = np.vstack((escapes, command))
    obst_now = turning_positions(obst_pos, obst_vel, obst_accel, t_after)
    now, _ = lag_positions(origin, vel, manoeuvres, t_after, tau_s=tau, max_accel_m_s2=amax)
    score = _clearances(now, obst_now, radius_m, planes, cylinder)
    if tau > 0.0:
        # The escape must also hold if the vehicle follows its setpoint at once: a response
        # faster than the model (a lower tau than identified) turns a coasting escape, such
        # as hover, into a stop in front of the obstacle.
        instant, _ = lag_positions(origin, vel, manoeuvres, t_after, tau_s=0.0, max_accel_m_s2=0.0)
        score = np.minimum(score, _clearances(instant, obst_now, radius_m, planes, cylinder))
    near = score >= np.max(score) - TIE_M
    change = np.sum((manoeuvres - command) ** 2, axis=1)
    pick = int(np.argmin(np.where(near, change, np.inf)))
    return np.array(manoeuvres[pick], dtype=np.float64)


@functools.lru_cache(maxsize=8)
def _times(commit_s: float, horizon_s: float, step_s: float) -> tuple[int, FloatArray, FloatArray]:
    """The prediction times: (samples in the commit time, after it, commit + after)."""
    n_commit = max(1, round(commit_s / step_s))
    t_commit = np.arange(1, n_commit + 1, dtype=np.float64) * (commit_s / n_commit)
    t_after = np.arange(1, round(horizon_s / step_s) + 1, dtype=np.float64) * step_s
    t_all = np.concatenate((t_commit, commit_s + t_after))
    t_after.flags.writeable = False
    t_all.flags.writeable = False
    return n_commit, t_after, t_all
