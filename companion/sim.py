"""Offline closed-loop simulation of any `ControlLaw` against scripted obstacles (pure, no I/O).

Timing: the law runs at ``control_rate_hz`` (default 50 Hz) and its command is held constant
(zero-order hold) until the next tick. Each control interval is split into ``substeps``
integration steps (default 4, i.e. 5 ms at 50 Hz). Both plants are integrated *exactly* over a
step for a held command (closed form, no RK error), so the substeps exist only to sample the
clearance to the moving obstacles between control ticks: at 3.6 m/s closing speed a 5 ms step
moves 18 mm, so the sampled minimum clearance is within a few millimetres of the true one.

Plants:
    * `KinematicPlant`: the velocity equals the command, the heading integrates the commanded
      yaw rate (for the paper's law this is model (1), since its command is v along the nose).
    * `LaggedPlant`: an autopilot's velocity loop, d(vel)/dt = (u - vel)/tau with |d(vel)/dt|
      <= a_max, the setpoint clipped to the vehicle's speed and yaw-rate limits. For a held u the
      error u - vel keeps its direction, so the solution is piecewise closed form: constant
      acceleration a_max while |u - vel| > a_max tau, then the first-order exponential. With a
      vertical time constant of its own (``tau_v_s``) the horizontal and vertical responses
      are integrated apart (each acceleration-limited on its own), and with ``delay_s`` the
      plant flies the command sent that long before (rounded to the integration step).

Identification: ``simulate(..., response=ResponseModel(...))`` runs the daemon's own loop of
`companion.ident`: the law sees the state predicted over the model's delay, every tick feeds
the identifier, once a second the filter's tau is re-applied, and the law's goal is led by the
identified lag (`ResponseModel.lead_goal`), as in the daemon.

Entry point: `simulate(law, start, goal, obstacles, config) -> SimResult`.
"""

from __future__ import annotations

import math
from collections import deque
from collections.abc import Sequence
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from companion.control.base import ControlLaw, VehicleLimits
from companion.control.keepin import KeepIn
from companion.control.safety import set_filter_tau
from companion.frames import wrap_pi
from companion.ident import ResponseModel
from companion.scenario import ScriptedObstacle
from companion.types import FloatArray, Goal, Obstacles, VehicleState


@dataclass(frozen=True, slots=True)
class KinematicPlant:
    """The velocity follows the command exactly; the heading integrates the yaw rate."""

    @property
    def name(self) -> str:
        """Short name for tables."""
        return "kinematic"


@dataclass(frozen=True, slots=True)
class LaggedPlant:
    """First-order velocity response with an acceleration limit (a multirotor autopilot).

    Attributes:
        tau_s: Velocity time constant, s (> 0): horizontal, and vertical unless ``tau_v_s``.
        max_accel_m_s2: Acceleration limit, m/s^2 (> 0; inf for none).
        max_speed_m_s: The autopilot clips the velocity setpoint to this speed.
        max_yaw_rate_rad_s: The autopilot clips the yaw-rate setpoint to this rate.
        tau_v_s: Vertical time constant (None: ``tau_s``, one 3D response).
        delay_s: Command delay, s (>= 0).
    """

    tau_s: float = 0.4
    max_accel_m_s2: float = 3.0
    max_speed_m_s: float = 3.0
    max_yaw_rate_rad_s: float = 1.5
    tau_v_s: float | None = None
    delay_s: float = 0.0

    def __post_init__(self) -> None:
        if not (self.tau_s > 0.0 and self.max_accel_m_s2 > 0.0):
            raise ValueError("LaggedPlant needs tau_s > 0 and max_accel_m_s2 > 0")
        if self.tau_v_s is not None and not self.tau_v_s > 0.0:
            raise ValueError("LaggedPlant needs tau_v_s > 0")
        if not (math.isfinite(self.delay_s) and self.delay_s >= 0.0):
            raise ValueError("LaggedPlant needs a finite delay_s >= 0")

    @property
    def name(self) -> str:
        """Short name for tables."""
        return "lagged"

    @staticmethod
    def from_limits(limits: VehicleLimits) -> LaggedPlant:
        """A lagged plant with the time constant and limits of ``limits``."""
        return LaggedPlant(
            limits.tau_s, limits.max_accel_m_s2, limits.max_speed_m_s, limits.max_yaw_rate_rad_s
        )


Plant = KinematicPlant | LaggedPlant


@dataclass(frozen=True, slots=True)
class SimConfig:
    """How to run one closed-loop simulation.

    Attributes:
        plant: Vehicle model.
        control_rate_hz: Rate of the law; the command is held between ticks.
        substeps: Integration (and clearance-sampling) steps per control interval.
        max_duration_s: Stop after this simulated time.
        arrive_tolerance_m: Arrival needs the distance to the goal below this (above the
            laws' capture radii: the paper law stops at 0.15 m horizontally and vertically)...
        arrive_speed_m_s: ...and the vehicle speed below this, at a control tick.
        hold_s: Keep flying this long after the first arrival (to test holding at the goal
            while obstacles pass); 0 stops at arrival.
        record: Keep the time series (off for campaigns, which only need the summary).
        keep_in: Limits the vehicle must stay inside (minimum height, geofence): the summary
            reports how close it came to each, at every integration step. Only measured here;
            the law has its own (`DefaultLaw(keep_in=...)`).
    """

    plant: Plant = field(default_factory=KinematicPlant)
    control_rate_hz: float = 50.0
    substeps: int = 4
    max_duration_s: float = 60.0
    arrive_tolerance_m: float = 0.25
    arrive_speed_m_s: float = 0.2
    hold_s: float = 0.0
    record: bool = True
    keep_in: KeepIn | None = None

    def __post_init__(self) -> None:
        if not (self.control_rate_hz > 0.0 and self.substeps >= 1 and self.max_duration_s > 0):
            raise ValueError("SimConfig needs control_rate_hz > 0, substeps >= 1, duration > 0")


@dataclass(frozen=True, slots=True)
class SimSummary:
    """Outcome of one simulation.

    Attributes:
        reached: The arrival condition held at some control tick.
        time_to_goal_s: Time of the first arrival, None if never reached.
        final_distance_m: Distance to the goal at the end.
        min_clearance_m: Minimum over integration steps and obstacles of centre distance minus
            radius (negative: inside a zone); inf without obstacles.
        collisions: Number of obstacles whose zone was entered at least once.
        max_speed_m_s: Largest vehicle speed.
        max_yaw_rate_rad_s: Largest absolute heading rate flown.
        duration_s: Simulated time.
        keep_in_min_m: Per keep-in group (``floor``, ``fence``), the smallest distance inside
            its boundary over the flight (negative: it was crossed); empty without keep-in.
    """

    reached: bool
    time_to_goal_s: float | None
    final_distance_m: float
    min_clearance_m: float
    collisions: int
    max_speed_m_s: float
    max_yaw_rate_rad_s: float
    duration_s: float
    keep_in_min_m: tuple[tuple[str, float], ...] = ()

    def keep_in_violated(self, group: str) -> bool:
        """Whether the vehicle was ever outside keep-in ``group``."""
        return any(name == group and dist < 0.0 for name, dist in self.keep_in_min_m)


@dataclass(frozen=True, slots=True)
class SimSeries:
    """Time series sampled at every control tick (k samples, m obstacles).

    Attributes:
        t_s: Tick times, shape (k,).
        pos_ned_m: Vehicle position, (k, 3).
        vel_ned_m_s: Vehicle velocity, (k, 3).
        yaw_rad: Heading, (k,).
        cmd_vel_ned_m_s: Commanded velocity (as output by the law), (k, 3).
        cmd_yaw_rate_rad_s: Commanded yaw rate, (k,).
        obstacle_pos_ned_m: Obstacle centres, (k, m, 3).
        obstacle_vel_ned_m_s: Obstacle velocities, (k, m, 3).
        obstacle_clearance_m: Centre distance minus radius, (k, m).
        obstacle_radius_m: Radii, (m,).
        obstacle_ids: Identifiers, m entries.
        v1: The law's Lyapunov value (nan where undefined), (k,).
        alpha_star_rad: The paper law's alpha* (nan for others), (k,).
        theta_star_rad: The paper law's theta* (nan for others), (k,).
        phase: The law's phase per tick.
        limits_active: Limits and fallbacks active per tick.
    """

    t_s: FloatArray
    pos_ned_m: FloatArray
    vel_ned_m_s: FloatArray
    yaw_rad: FloatArray
    cmd_vel_ned_m_s: FloatArray
    cmd_yaw_rate_rad_s: FloatArray
    obstacle_pos_ned_m: FloatArray
    obstacle_vel_ned_m_s: FloatArray
    obstacle_clearance_m: FloatArray
    obstacle_radius_m: FloatArray
    obstacle_ids: tuple[str, ...]
    v1: FloatArray
    alpha_star_rad: FloatArray
    theta_star_rad: FloatArray
    phase: tuple[str, ...]
    limits_active: tuple[frozenset[str], ...]


@dataclass(frozen=True, slots=True)
class SimResult:
    """Summary and (if recorded) time series of one simulation."""

    summary: SimSummary
    series: SimSeries | None


def lag_step(
    pos: list[float],
    vel: list[float],
    u: list[float],
    h_s: float,
    *,
    tau_s: float,
    max_accel_m_s2: float,
) -> tuple[list[float], list[float]]:
    """Advance the lagged plant exactly by ``h_s`` for a held command ``u``.

    Returns:
        (position, velocity) after the step.
    """
    px, py, pz = pos
    vx, vy, vz = vel
    ex, ey, ez = u[0] - vx, u[1] - vy, u[2] - vz
    s = math.sqrt(ex * ex + ey * ey + ez * ez)
    left = h_s
    sat = max_accel_m_s2 * tau_s
    if s > sat:
        # Saturated: constant acceleration along the (fixed) error direction until
        # |u - vel| = a_max tau, where the first-order law takes over.
        ts = min((s - sat) / max_accel_m_s2, left)
        ax, ay, az = max_accel_m_s2 * ex / s, max_accel_m_s2 * ey / s, max_accel_m_s2 * ez / s
        half = 0.5 * ts * ts
        px += vx * ts + ax * half
        py += vy * ts + ay * half
        pz += vz * ts + az * half
        vx += ax * ts
        vy += ay * ts
        vz += az * ts
        left -= ts
    if left > 0.0:
        decay = math.exp(-left / tau_s)
        k = tau_s * (1.0 - decay)
        px += u[0] * left + (vx - u[0]) * k
        py += u[1] * left + (vy - u[1]) * k
        pz += u[2] * left + (vz - u[2]) * k
        vx = u[0] + (vx - u[0]) * decay
        vy = u[1] + (vy - u[1]) * decay
        vz = u[2] + (vz - u[2]) * decay
    return [px, py, pz], [vx, vy, vz]


def lag_step_split(
    pos: list[float],
    vel: list[float],
    u: list[float],
    h_s: float,
    *,
    tau_h_s: float,
    tau_v_s: float,
    max_accel_m_s2: float,
) -> tuple[list[float], list[float]]:
    """`lag_step` with horizontal and vertical responses of their own (each exact, each limited).

    Each call of `lag_step` sees an error in its own axes only (the other axes' command is
    their current velocity, which it then keeps), so the two are exact and independent.
    """
    ph, vh = lag_step(pos, vel, [u[0], u[1], vel[2]], h_s, tau_s=tau_h_s,
                      max_accel_m_s2=max_accel_m_s2)  # fmt: skip
    pv, vv = lag_step(pos, vel, [vel[0], vel[1], u[2]], h_s, tau_s=tau_v_s,
                      max_accel_m_s2=max_accel_m_s2)  # fmt: skip
    return [ph[0], ph[1], pv[2]], [vh[0], vh[1], vv[2]]


def _obstacle_states(
    scripted: Sequence[ScriptedObstacle], t_s: float
) -> tuple[list[list[float]], list[list[float]]]:
    pos: list[list[float]] = []
    vel: list[list[float]] = []
    for o in scripted:
        fast = getattr(o.motion, "state_lists", None)
        if fast is not None:  # plain floats: no numpy arrays per obstacle and substep
            p, v = fast(t_s)
            pos.append(p)
            vel.append(v)
        else:
            pa, va = o.motion.state_at(t_s)
            pos.append(pa.tolist())
            vel.append(va.tolist())
    return pos, vel


def simulate(
    law: ControlLaw[Any],
    start: VehicleState,
    goal: Goal,
    obstacles: Sequence[ScriptedObstacle],
    config: SimConfig | None = None,
    *,
    response: ResponseModel | None = None,
) -> SimResult:
    """Fly ``law`` from ``start`` to ``goal`` among scripted obstacles.

    Args:
        law: Any control law (e.g. `HolonomicBLF`, `SafetyFilter(...)`, the paper law).
        start: Initial vehicle state (its velocity is used as given: zeros = from hover).
        goal: Goal position and yaw.
        obstacles: Scripted spherical obstacles (closed-form motion of time).
        config: Plant, rates and stop conditions (defaults: `SimConfig()`).
        response: Fly with identification (a fresh model per flight, configured with the
            law's filter tau); None: the law as built.

    Returns:
        The summary and, if ``config.record``, the time series at control ticks.
    """
    cfg = config or SimConfig()
    plant = cfg.plant
    lagged = isinstance(plant, LaggedPlant)
    dt = 1.0 / cfg.control_rate_hz
    h = dt / cfg.substeps
    n_ticks_max = math.ceil(cfg.max_duration_s / dt - 1e-9)
    radius = [o.radius_m for o in obstacles]
    radius_arr = np.array(radius, dtype=np.float64)
    ids = tuple(o.id for o in obstacles)
    m = len(obstacles)
    g = goal.pos_ned_m.tolist()

    pos = start.pos_ned_m.tolist()
    vel = start.vel_ned_m_s.tolist()
    yaw = float(start.yaw_rad)
    memory = law.initial_memory(start, goal)

    entered = [False] * m
    min_clear = math.inf
    max_speed = math.sqrt(vel[0] ** 2 + vel[1] ** 2 + vel[2] ** 2)
    max_rate = 0.0
    time_to_goal: float | None = None

    def clearance(obst_pos: list[list[float]]) -> list[float]:
        nonlocal min_clear
        out = []
        for i in range(m):
            o = obst_pos[i]
            c = math.dist(pos, o) - radius[i]
            out.append(c)
            if c < 0.0:
                entered[i] = True
            min_clear = min(min_clear, c)
        return out

    keep_in = cfg.keep_in
    keep_min: dict[str, float] = {}

    def keep_in_check() -> None:
        assert keep_in is not None
        for group, dist in keep_in.margins_m(pos).items():
            keep_min[group] = min(keep_min.get(group, math.inf), dist)

    obst_pos, obst_vel = _obstacle_states(obstacles, 0.0)
    clear_now = clearance(obst_pos)
    if keep_in is not None:
        keep_in_check()

    rec: dict[str, list[Any]] = {
        key: []
        for key in (
            "t",
            "pos",
            "vel",
            "yaw",
            "cmd",
            "rate",
            "opos",
            "ovel",
            "oclear",
            "v1",
            "alpha",
            "theta",
            "phase",
            "limits",
        )
    }

    t = 0.0
    k = 0
    stop_at = math.inf
    sent: deque[tuple[float, list[float]]] = deque()
    start_u = list(vel)
    ident_every = max(1, round(cfg.control_rate_hz))  # re-fit once a second, as the daemon
    applied_tau = response.model.tau_s if response is not None else math.nan
    while k < n_ticks_max and t < stop_at - 1e-9:
        if m:
            obs = Obstacles(np.array(obst_pos), np.array(obst_vel), radius_arr, ids)
        else:
            obs = Obstacles.empty()
        state = VehicleState(np.array(pos), np.array(vel), yaw)
        law_goal = goal
        if response is not None:
            state, obs = response.predict(state, obs, t)
            law_goal = response.lead_goal(goal, state)
        out, memory = law.step(memory, state, obs, law_goal, dt)
        u = out.command.vel_ned_m_s.tolist()
        r = float(out.command.yaw_rate_rad_s)
        if cfg.record:
            d = out.diagnostics
            rec["t"].append(t)
            rec["pos"].append(pos)
            rec["vel"].append(vel)
            rec["yaw"].append(yaw)
            rec["cmd"].append(u)
            rec["rate"].append(r)
            rec["opos"].append(obst_pos)
            rec["ovel"].append(obst_vel)
            rec["oclear"].append(clear_now)
            rec["v1"].append(d.v1)
            rec["alpha"].append(d.alpha_star_rad)
            rec["theta"].append(d.theta_star_rad)
            rec["phase"].append(d.phase)
            rec["limits"].append(d.limits_active)
        speed = math.sqrt(vel[0] ** 2 + vel[1] ** 2 + vel[2] ** 2)
        if (
            time_to_goal is None
            and math.dist(pos, g) < cfg.arrive_tolerance_m
            and speed < cfg.arrive_speed_m_s
        ):
            time_to_goal = t
            stop_at = t + cfg.hold_s
            if cfg.hold_s <= 0.0:
                break
        if not all(math.isfinite(x) for x in (u[0], u[1], u[2], r)):
            # A law that emits a non-finite command is treated like a dead link: hover.
            u, r = [0.0, 0.0, 0.0], 0.0
        if lagged:
            assert isinstance(plant, LaggedPlant)
            us = math.sqrt(u[0] ** 2 + u[1] ** 2 + u[2] ** 2)
            if us > plant.max_speed_m_s:
                u = [x * plant.max_speed_m_s / us for x in u]
            r = max(-plant.max_yaw_rate_rad_s, min(plant.max_yaw_rate_rad_s, r))
        max_rate = max(max_rate, abs(r))
        if response is not None:
            response.observe(t, u, vel, True)
            if k % ident_every == 0:
                tau = response.refresh().tau_s
                if abs(tau - applied_tau) > 0.02 * applied_tau:
                    set_filter_tau(law, tau)
                    applied_tau = tau
        sent.append((t, u))
        for j in range(cfg.substeps):
            if lagged:
                assert isinstance(plant, LaggedPlant)
                ua = u
                if plant.delay_s > 0.0:
                    # The command sent delay_s before this step started (hover before any).
                    due = k * dt + j * h - plant.delay_s + 1e-9
                    while len(sent) > 1 and sent[1][0] <= due:
                        sent.popleft()
                    ua = sent[0][1] if sent[0][0] <= due else start_u
                if plant.tau_v_s is None:
                    pos, vel = lag_step(
                        pos, vel, ua, h, tau_s=plant.tau_s, max_accel_m_s2=plant.max_accel_m_s2
                    )
                else:
                    pos, vel = lag_step_split(
                        pos, vel, ua, h, tau_h_s=plant.tau_s, tau_v_s=plant.tau_v_s,
                        max_accel_m_s2=plant.max_accel_m_s2,
                    )  # fmt: skip
            else:
                pos = [pos[0] + u[0] * h, pos[1] + u[1] * h, pos[2] + u[2] * h]
                vel = u
            yaw = wrap_pi(yaw + r * h)
            speed = math.sqrt(vel[0] ** 2 + vel[1] ** 2 + vel[2] ** 2)
            max_speed = max(max_speed, speed)
            if keep_in is not None:
                keep_in_check()
            t_sub = (k + 1) * dt if j == cfg.substeps - 1 else k * dt + (j + 1) * h
            if m:
                obst_pos, obst_vel = _obstacle_states(obstacles, t_sub)
                clear_now = clearance(obst_pos)
        k += 1
        t = k * dt

    summary = SimSummary(
        reached=time_to_goal is not None,
        time_to_goal_s=time_to_goal,
        final_distance_m=math.dist(pos, g),
        min_clearance_m=min_clear,
        collisions=sum(entered),
        max_speed_m_s=max_speed,
        max_yaw_rate_rad_s=max_rate,
        duration_s=t,
        keep_in_min_m=tuple(keep_min.items()),
    )
    series = _series(rec, m, radius_arr, ids) if cfg.record else None
    return SimResult(summary, series)


def _series(
    rec: dict[str, list[Any]], m: int, radius: FloatArray, ids: tuple[str, ...]
) -> SimSeries:
    k = len(rec["t"])

    def arr(key: str, shape: tuple[int, ...]) -> FloatArray:
        return np.array(rec[key], dtype=np.float64).reshape(shape)

    return SimSeries(
        t_s=arr("t", (k,)),
        pos_ned_m=arr("pos", (k, 3)),
        vel_ned_m_s=arr("vel", (k, 3)),
        yaw_rad=arr("yaw", (k,)),
        cmd_vel_ned_m_s=arr("cmd", (k, 3)),
        cmd_yaw_rate_rad_s=arr("rate", (k,)),
        obstacle_pos_ned_m=arr("opos", (k, m, 3)),
        obstacle_vel_ned_m_s=arr("ovel", (k, m, 3)),
        obstacle_clearance_m=arr("oclear", (k, m)),
        obstacle_radius_m=radius,
        obstacle_ids=ids,
        v1=arr("v1", (k,)),
        alpha_star_rad=arr("alpha", (k,)),
        theta_star_rad=arr("theta", (k,)),
        phase=tuple(rec["phase"]),
        limits_active=tuple(rec["limits"]),
    )
