"""Escape oracle (pure): could any simple open-loop manoeuvre have avoided every zone?

A collision of a law in a campaign scenario is *avoidable* if some manoeuvre of a dense,
fixed set, flown on the same plant from the same start, keeps out of every zone for the whole
horizon. The set:

    * hover: the setpoint zero from t = 0;
    * constant direction at full acceleration: the setpoint ``max_speed * d`` from t = 0, held,
      for each d of `sphere_directions` (a Fibonacci lattice, ~6 degrees apart with the default
      1000 points). On the lagged plant this accelerates at the plant's limit until the error
      drops to a_max tau, then follows the first-order response; on the kinematic plant the
      velocity is ``max_speed * d`` at once.

Each is integrated with the simulator's own plant step (`companion.sim.lag_step`, vectorised
over manoeuvres) and clearance is sampled at the simulator's 5 ms substeps, from t = 0 to the
horizon (by default the campaign's flight budget, 45 s: long after every crossing obstacle has
passed; a circling obstacle never passes, so an escape must also stay clear of its circle).

The set is an under-approximation of what a vehicle can do, so "unavoidable" means only "none
of these escapes works": a cleverer manoeuvre might. "Avoidable" is a proof by example: the
verdict carries the manoeuvre.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from companion.control.evade import sphere_directions  # the one lattice, shared with the law
from companion.scenario import ScriptedObstacle
from companion.sim import KinematicPlant, LaggedPlant, Plant, lag_step
from companion.types import FloatArray, VehicleState

DEFAULT_DIRECTIONS = 1000
DEFAULT_HORIZON_S = 45.0
DEFAULT_STEP_S = 0.005  # the simulator's substep at 50 Hz x 4


@dataclass(frozen=True, slots=True)
class EscapeVerdict:
    """What the oracle found.

    Attributes:
        avoidable: Some manoeuvre kept out of every zone over the whole horizon.
        escapes: How many of the manoeuvres did.
        manoeuvres: How many were flown (directions + hover).
        best_clearance_m: The largest, over manoeuvres, of the minimum clearance flown.
        best_direction: The unit setpoint direction of the best manoeuvre; None for hover.
    """

    avoidable: bool
    escapes: int
    manoeuvres: int
    best_clearance_m: float
    best_direction: tuple[float, float, float] | None


def _lag_step(
    pos: FloatArray, vel: FloatArray, u: FloatArray, h: float, *, tau: float, amax: float
) -> tuple[FloatArray, FloatArray]:
    """`companion.sim.lag_step` for many vehicles at once (rows), the same formulas."""
    e = u - vel
    s = np.sqrt(np.einsum("ij,ij->i", e, e))
    sat = amax * tau
    ts = np.where(s > sat, np.minimum((s - sat) / amax, h), 0.0)
    acc = np.divide(amax * e, s[:, None], out=np.zeros_like(e), where=s[:, None] > 0.0)
    pos = pos + vel * ts[:, None] + acc * (0.5 * ts * ts)[:, None]
    vel = vel + acc * ts[:, None]
    left = (h - ts)[:, None]
    decay = np.exp(-left / tau)
    k = tau * (1.0 - decay)
    pos = pos + u * left + (vel - u) * k
    vel = u + (vel - u) * decay
    return pos, vel


def _distance_profile(plant: Plant, speed: float, steps: int, step_s: float) -> FloatArray:
    """Distance flown from hover toward a held setpoint of ``speed``, at steps 0..steps."""
    out = np.empty(steps + 1)
    if isinstance(plant, KinematicPlant):
        out[:] = speed * step_s * np.arange(steps + 1)
        return out
    pos, vel, u = [0.0, 0.0, 0.0], [0.0, 0.0, 0.0], [speed, 0.0, 0.0]
    out[0] = 0.0
    for k in range(1, steps + 1):
        pos, vel = lag_step(
            pos, vel, u, step_s, tau_s=plant.tau_s, max_accel_m_s2=plant.max_accel_m_s2
        )
        out[k] = pos[0]
    return out


def _obstacle_track(
    obstacles: tuple[ScriptedObstacle, ...] | list[ScriptedObstacle], times: FloatArray
) -> FloatArray:
    """Obstacle centres at ``times``, shape (len(times), m, 3)."""
    out = np.empty((times.shape[0], len(obstacles), 3))
    for i, o in enumerate(obstacles):
        fast = getattr(o.motion, "state_lists", None)  # the same values, without arrays
        if fast is not None:
            out[:, i] = [fast(t)[0] for t in times.tolist()]
        else:
            for k, t in enumerate(times.tolist()):
                out[k, i] = o.motion.state_at(t)[0]
    return out


def escape_oracle(
    start: VehicleState,
    obstacles: tuple[ScriptedObstacle, ...] | list[ScriptedObstacle],
    plant: Plant,
    *,
    max_speed_m_s: float,
    directions: int = DEFAULT_DIRECTIONS,
    horizon_s: float = DEFAULT_HORIZON_S,
    step_s: float = DEFAULT_STEP_S,
) -> EscapeVerdict:
    """Fly hover and every constant-direction manoeuvre from ``start``; see the module docstring.

    Args:
        start: The scenario's initial state (its velocity is used as given).
        obstacles: The scenario's scripted obstacles.
        plant: The plant the law flew (`KinematicPlant` or `LaggedPlant`).
        max_speed_m_s: Setpoint speed of the directional manoeuvres (the lagged plant clips
            to its own limit as well).
        directions: Number of directions (`sphere_directions`).
        horizon_s: How long each manoeuvre must stay clear.
        step_s: Integration and clearance-sampling step.
    """
    if isinstance(plant, LaggedPlant):
        max_speed_m_s = min(max_speed_m_s, plant.max_speed_m_s)
    dirs = sphere_directions(directions)
    u = np.vstack((np.zeros((1, 3)), max_speed_m_s * dirs))
    n = u.shape[0]
    pos = np.repeat(np.asarray(start.pos_ned_m, np.float64)[None, :], n, axis=0)
    vel = np.repeat(np.asarray(start.vel_ned_m_s, np.float64)[None, :], n, axis=0)
    steps = math.ceil(horizon_s / step_s - 1e-9)
    times = np.arange(steps + 1, dtype=np.float64) * step_s
    track = _obstacle_track(obstacles, times)
    radius = np.array([o.radius_m for o in obstacles], dtype=np.float64)
    min_clear = np.full(n, math.inf)
    alive = np.ones(n, dtype=bool)
    from_hover = not np.asarray(start.vel_ned_m_s).any()
    if from_hover:
        # From hover every setpoint error keeps its direction and has the same size: one
        # distance profile along the direction serves every manoeuvre.
        along = _distance_profile(plant, max_speed_m_s, steps, step_s)
    chunk = 200  # steps whose positions are computed before their clearances
    k = 0
    unit = u / max(max_speed_m_s, 1e-300)  # rows: 0 (hover), then the unit directions
    unit_sq = np.einsum("ij,ij->i", unit, unit)
    while k <= steps:
        stop = min(k + chunk, steps + 1)
        if from_hover and radius.shape[0]:
            # p = p0 + s d: |p - o|^2 = |p0 - o|^2 + 2 s d.(p0 - o) + s^2 |d|^2, the middle
            # term one matrix product for every (step, obstacle, manoeuvre).
            q = pos[0][None, None, :] - track[k:stop]  # (t, m, 3)
            dots = (q.reshape(-1, 3) @ unit.T).reshape(q.shape[0], q.shape[1], n)
            s_k = along[k:stop, None, None]
            sq = np.einsum("tmk,tmk->tm", q, q)[:, :, None] + 2.0 * s_k * dots
            sq += s_k * s_k * unit_sq[None, None, :]
            clear = np.sqrt(np.maximum(sq, 0.0)) - radius[None, :, None]
            min_clear = np.minimum(min_clear, clear.min(axis=(0, 1)))
            alive &= min_clear >= 0.0
            if not alive.any():
                break
            k = stop
            continue
        if from_hover:
            block = pos[None, :, :] + along[k:stop, None, None] * unit[None, :, :]
        else:
            block = np.empty((stop - k, n, 3))
            for j in range(k, stop):
                if j > 0:
                    if isinstance(plant, KinematicPlant):
                        pos = pos + u * step_s
                    else:
                        pos, vel = _lag_step(
                            pos, vel, u, step_s, tau=plant.tau_s, amax=plant.max_accel_m_s2
                        )
                block[j - k] = pos
        if radius.shape[0]:
            d = block[:, :, None, :] - track[k:stop, None, :, :]
            clear = np.sqrt(np.einsum("tnmk,tnmk->tnm", d, d)) - radius
            min_clear = np.minimum(min_clear, clear.min(axis=(0, 2)))
            alive &= min_clear >= 0.0
        if not alive.any():
            break
        k = stop
    best = int(np.argmax(min_clear))
    direction: tuple[float, float, float] | None = None
    if best > 0:
        dx, dy, dz = (float(x) for x in dirs[best - 1])
        direction = (dx, dy, dz)
    return EscapeVerdict(
        avoidable=bool(alive.any()),
        escapes=int(alive.sum()),
        manoeuvres=n,
        best_clearance_m=float(min_clear[best]),
        best_direction=direction,
    )
