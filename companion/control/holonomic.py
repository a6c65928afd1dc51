"""Holonomic Cartesian BLF law: the paper's barrier function, flown as a point mass in NED.

A multirotor can move in any direction whatever its heading, so the paper's cylindrical,
nonholonomic construction (heading transient, rho -> 0 singularity, large yaw rates) is not
needed. This law keeps the paper's Lyapunov function and its obstacle-velocity compensation
(eq. 17) and applies them directly to the Cartesian position (see NOTES.md, "Gaps").

State / inputs / outputs / parameters:
    memory:  `HolonomicMemory` - whether the vehicle is captured at the goal (hysteresis).
    inputs:  VehicleState (position, yaw; the measured velocity is not used by this law),
             Obstacles (centres, velocities, radii in NED), Goal (position, yaw), dt_s (unused).
    outputs: VelocityCommand (NED velocity, yaw rate) and Diagnostics (V, h_i, phase, limits).
    params:  `HolonomicParams` (gains, speed profile, capture, goal margin, escape) and
             `VehicleLimits` (speed and yaw-rate clip).

The law, with e = p - g, n_i = p - o_i:
    h_i   = |n_i|^2 - R_i^2                     (vehicle clearance, > 0 outside the zone)
    hg_i  = max(|g - o_i|^2 - R_i^2, hmin_i)    (goal clearance, floored; see below)
    L_i   = ln(hg_i / h_i)
    V     = c1 |e|^2 + c2 * 1/2 * sum_i L_i^2
    dV/dp   = 2 c1 e - 2 c2 sum_i L_i n_i / h_i
    dV/do_i = c2 L_i (d ln hg_i / do_i + 2 n_i / h_i),  d ln hg_i/do_i = -2 (g - o_i) / hg_i
              (zero where the floor is active)
    S     = sum_i dV/do_i . eta_i                (how fast the obstacles change V)
    u     = -k vbar(|dV/dp|) dV/dp/|dV/dp| - clip(S/|dV/dp|, +-c_max) dV/dp/|dV/dp| + u_side
    vbar(s) = v_cruise tanh(s / (2 c1 L))
    u_side  = v_side max(0, 1 - sigma/sigma0) t,  t a unit vector perpendicular to dV/dp,
              sigma = |dV/dp| / (|2 c1 e| + |dV/dp - 2 c1 e|)  (0 at a saddle, 1 with no obstacle)

Along the loop dV/dt = dV/dp . u + S = -k vbar |dV/dp| (while the compensation is not clipped),
whatever the obstacles do; u_side is perpendicular to dV/dp and does not change dV/dt. It breaks
the symmetry at saddles of V (an obstacle exactly on the goal line, head-on), where the bare
gradient flow only pushes the vehicle back along the line and, in discrete time, chatters into
the stiff barrier. With no obstacles |dV/dp| = 2 c1 |e|, so vbar = v_cruise tanh(|e|/L):
the paper's tanh-of-distance profile (18). Using |dV/dp| instead of |e| keeps the speed non-zero
where the barrier pushes the vehicle off the goal (an obstacle crossing the goal), and makes the
command smooth at the goal (tanh(s)/s -> 1), so no direction is ever computed from a zero vector.

Defined behaviour at the edges (the paper is silent):
    * Goal floor hmin_i = (R_i + goal_margin)^2 - R_i^2. Without it V(g) = 0 and dV/dp(g) = 0
      for any obstacle position, so a vehicle holding the goal would let an obstacle run into
      it, and the law is undefined when a zone covers the goal (hg_i <= 0). With the floor, an
      obstacle whose zone comes within `goal_margin_m` of the goal (or covers it) moves the
      minimum of V off the goal: the vehicle yields to the nearest calm point outside the zone
      and returns when the obstacle leaves (phase ``goal_yield``).
    * Capture: inside `capture_radius_m` (released beyond `release_radius_m`) the phase is
      ``captured`` and the heading turns to the goal yaw; the velocity law is unchanged, so the
      hold is the gradient law's own linear position hold and keeps avoiding obstacles.
    * Inside a zone (h_i <= 0): the barrier is undefined; command the obstacle's velocity plus
      `escape_speed_m_s` along n_i (away from the centre) of the deepest zone, phase ``escape``.
      At the exact centre the direction falls back to centre -> goal, then North.
    * Non-finite or negative-radius input: hover, phase ``invalid_input``. Any non-finite
      intermediate result: hover, phase ``numeric_fallback``. The command is always finite.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import NamedTuple

import numpy as np
import numpy.typing as npt

from companion.control.base import MAX_ABS_INPUT, VehicleLimits, check_params
from companion.types import (
    ControlOutput,
    Diagnostics,
    FloatArray,
    Goal,
    Obstacles,
    VehicleState,
    VelocityCommand,
)

_TINY = 1e-12  # |dV/dp| below this is treated as zero (m); far below any physical scale.


@dataclass(frozen=True, slots=True)
class HolonomicParams:
    """Parameters of `HolonomicBLF`.

    Attributes:
        c1: Weight of the goal term c1 |p - g|^2 (the paper's c1 = 1).
        c2: Weight of the barrier term (the paper's c2 = 0.25; larger only adds rates).
        speed_gain: k in u = -k vbar grad/|grad| (the paper's k_rho = 1).
        cruise_speed_m_s: Saturation speed of the profile vbar, m/s.
        slow_radius_m: Distance scale L of vbar = v tanh(|grad V| / (2 c1 L)); near the goal
            the hold behaves like u = -(k v / L) (p - g), a time constant L / (k v).
        max_compensation_m_s: Clip of the obstacle-velocity compensation speed |S| / |grad V|,
            which diverges at saddle points of V where grad V -> 0 but S does not.
        goal_margin_m: Floor of the goal clearance: an obstacle whose zone comes closer than
            this to the goal pushes the vehicle off the goal (see module docstring).
        capture_radius_m: Distance to the goal at which the law reports ``captured``.
        release_radius_m: Distance at which a captured vehicle returns to ``navigate``.
        escape_speed_m_s: Speed away from the centre (relative to the obstacle) inside a zone.
        yaw_gain_per_s: Heading gain: yaw rate = k_yaw * wrapped heading error (clipped).
        yaw_travel_speed_m_s: Above this commanded speed the nose follows the travel
            direction; below it (and when captured) it turns to the goal yaw.
        saddle_side_speed_m_s: Largest sideways speed (perpendicular to grad V, so dV/dt is
            unchanged) added near saddles of V; 0 disables the side-step.
        saddle_ratio: The side-step fades in linearly as |grad V| / (|attraction| +
            |repulsion|) falls below this ratio (1 = no cancellation, 0 = a saddle).
        numpy_min_obstacles: From this many obstacles on, the vectorised numpy path is used;
            below it pure-Python scalar math is faster (numpy call overhead dominates; the
            crossover was measured with bench/bench_default.py).
    """

    c1: float = 1.0
    c2: float = 0.25
    speed_gain: float = 1.0
    cruise_speed_m_s: float = 2.0
    slow_radius_m: float = 1.5
    max_compensation_m_s: float = 1.5
    goal_margin_m: float = 0.75
    capture_radius_m: float = 0.15
    release_radius_m: float = 0.3
    escape_speed_m_s: float = 1.0
    yaw_gain_per_s: float = 1.5
    yaw_travel_speed_m_s: float = 0.5
    saddle_side_speed_m_s: float = 0.5
    saddle_ratio: float = 0.2
    numpy_min_obstacles: int = 30

    def __post_init__(self) -> None:
        check_params(
            self,
            positive=("c1", "speed_gain", "cruise_speed_m_s", "slow_radius_m"),
            non_negative=("c2", "max_compensation_m_s", "goal_margin_m", "capture_radius_m",
                          "escape_speed_m_s", "yaw_gain_per_s", "yaw_travel_speed_m_s",
                          "saddle_side_speed_m_s"),
        )  # fmt: skip
        if not (0.0 < self.saddle_ratio <= 1.0):
            raise ValueError("HolonomicParams.saddle_ratio must be in (0, 1]")
        if self.release_radius_m < self.capture_radius_m:
            raise ValueError("HolonomicParams.release_radius_m must be >= capture_radius_m")


@dataclass(frozen=True, slots=True)
class HolonomicMemory:
    """Memory of `HolonomicBLF` between ticks.

    Attributes:
        captured: True once the vehicle came within the capture radius (until released).
    """

    captured: bool = False


class FieldResult(NamedTuple):
    """The BLF field at one point, plain floats (a NamedTuple: cheap to build per tick).

    Attributes:
        v1: Value of V.
        grad: dV/dp, shape-3 tuple.
        s_obst: S = sum_i dV/do_i . eta_i (rate of change of V due to obstacle motion).
        h: h_i per obstacle, m^2 (a list on the scalar path, an array on the numpy path).
        floored: True if any goal clearance used its floor (obstacle near or over the goal).
        deepest: Index of the most penetrated zone (min h_i / R_i^2) if any h_i <= 0, else -1.
        attract: The goal term's share of the gradient, 2 c1 (p - g).
    """

    v1: float
    grad: tuple[float, float, float]
    s_obst: float
    h: list[float] | FloatArray
    floored: bool
    deepest: int
    attract: tuple[float, float, float] = (0.0, 0.0, 0.0)


_ONES3 = np.ones(3)


def rowdot(a: FloatArray, b: FloatArray) -> FloatArray:
    """Row-wise dot products of two (m, 3) arrays (faster than einsum for this shape)."""
    out: FloatArray = (a * b) @ _ONES3
    return out


_CAPTURED = HolonomicMemory(captured=True)
_FREE = HolonomicMemory(captured=False)
_NO_LIMITS: frozenset[str] = frozenset()


def wrap_angle_rad(angle_rad: float) -> float:
    """Wrap an angle to [-pi, pi)."""
    return (angle_rad + math.pi) % (2.0 * math.pi) - math.pi


def blf_field_scalar(
    p: list[float],
    g: list[float],
    obst_pos: list[float],
    obst_vel: list[float],
    radius: list[float],
    *,
    params: HolonomicParams,
) -> FieldResult:
    """Evaluate V, dV/dp and S with pure-Python floats (fast for a few obstacles).

    Args:
        p: Vehicle position NED, m.
        g: Goal position NED, m.
        obst_pos: Obstacle centres NED, m, flat: (x0, y0, z0, x1, ...).
        obst_vel: Obstacle velocities NED, m/s, flat like ``obst_pos``.
        radius: Zone radii, m.
        params: Law parameters (c1, c2, goal margin).

    Returns:
        The field; ``deepest >= 0`` means the vehicle is inside a zone and the gradient
        terms are not meaningful.
    """
    c1, c2, margin = params.c1, params.c2, params.goal_margin_m
    px, py, pz = p
    gx0, gy0, gz0 = g
    ex, ey, ez = px - gx0, py - gy0, pz - gz0
    gx, gy, gz = 2.0 * c1 * ex, 2.0 * c1 * ey, 2.0 * c1 * ez
    attract = (gx, gy, gz)
    bsum = 0.0  # sum of L_i^2
    s_obst = 0.0  # S / (2 c2)
    hs: list[float] = []
    floored = False
    deepest = -1
    worst = math.inf
    log = math.log
    j = 0
    for i, r in enumerate(radius):
        ox, oy, oz = obst_pos[j], obst_pos[j + 1], obst_pos[j + 2]
        r2 = r * r
        nx, ny, nz = px - ox, py - oy, pz - oz
        h = nx * nx + ny * ny + nz * nz - r2
        hs.append(h)
        if h <= 0.0:
            depth = h / r2 if r2 > 0.0 else -math.inf
            if depth < worst:
                worst, deepest = depth, i
            j += 3
            continue
        if deepest >= 0:
            j += 3
            continue  # inside some zone: only h and the deepest zone matter from here on
        qx, qy, qz = gx0 - ox, gy0 - oy, gz0 - oz
        hg = qx * qx + qy * qy + qz * qz - r2
        hmin = margin * (2.0 * r + margin)  # (r + margin)^2 - r^2
        ex_, ey_, ez_ = obst_vel[j], obst_vel[j + 1], obst_vel[j + 2]
        j += 3
        if hg < hmin or hg <= 0.0:  # hg = 0: a zero-radius obstacle at the goal
            if hmin <= 0.0:
                continue  # zero radius and zero margin at the goal: no barrier is definable
            hg = hmin
            floored = True
            kq = 0.0
        else:
            kq = (qx * ex_ + qy * ey_ + qz * ez_) / hg
        lg = log(hg / h)
        bsum += lg * lg
        inv_h = 1.0 / h
        a = lg * inv_h
        gx -= 2.0 * c2 * a * nx
        gy -= 2.0 * c2 * a * ny
        gz -= 2.0 * c2 * a * nz
        # dV/do_i . eta_i = 2 c2 L_i (n.eta / h - q.eta / hg)  (q.eta term 0 when floored)
        s_obst += lg * ((nx * ex_ + ny * ey_ + nz * ez_) * inv_h - kq)
    v1 = c1 * (ex * ex + ey * ey + ez * ez) + 0.5 * c2 * bsum
    return FieldResult(v1, (gx, gy, gz), 2.0 * c2 * s_obst, hs, floored, deepest, attract)


class RowProducts(NamedTuple):
    """Per-obstacle products shared by the law and the safety filter on the numpy path.

    Attributes:
        n: p - o_i, shape (m, 3).
        nn: |n_i|^2, shape (m,).
        ne: n_i . eta_i, shape (m,).
    """

    n: FloatArray
    nn: FloatArray
    ne: FloatArray


def row_products(p: FloatArray, obstacles: Obstacles) -> RowProducts:
    """Compute the `RowProducts` of position ``p`` against every obstacle."""
    n = p - obstacles.pos_ned_m
    return RowProducts(n, rowdot(n, n), rowdot(n, obstacles.vel_ned_m_s))


def blf_field_numpy(
    p: FloatArray,
    g: FloatArray,
    obstacles: Obstacles,
    params: HolonomicParams,
) -> FieldResult:
    """Vectorised twin of `blf_field_scalar` (faster for many obstacles); same result.

    The goal-side products use q_i = g - o_i = n_i + (g - p), so |q|^2 and q . eta come from
    the shared row products and two matrix-vector products instead of new row-wise dots.
    """
    c1, c2, margin = params.c1, params.c2, params.goal_margin_m
    eta, r = obstacles.vel_ned_m_s, obstacles.radius_m
    r2 = r * r
    n, nn, ne = row_products(p, obstacles)
    h = nn - r2
    e = p - g
    attract = 2.0 * c1 * e
    ax, ay, az = attract.tolist()  # one call instead of three index-and-float conversions
    attract_t = (ax, ay, az)
    if float(h.min()) <= 0.0:
        inside = h <= 0.0
        with np.errstate(divide="ignore", invalid="ignore"):
            depth = np.where(r2 > 0.0, h / np.where(r2 > 0.0, r2, 1.0), -np.inf)
        deepest = int(np.argmin(np.where(inside, depth, np.inf)))
        return FieldResult(math.nan, (0.0, 0.0, 0.0), 0.0, h, False, deepest, attract_t)
    d = g - p
    hg = h + 2.0 * (n @ d) + float(d @ d)
    hmin = margin * (2.0 * r + margin)
    floor_mask = (hg < hmin) | (hg <= 0.0)  # as the scalar path
    floored = bool(floor_mask.any())
    qe = ne + eta @ d
    usable: npt.NDArray[np.bool_] | None = None
    if floored:
        hg = np.where(floor_mask, hmin, hg)
        qe = np.where(floor_mask, 0.0, qe)
        if margin <= 0.0:
            usable = hg > 0.0
            hg = np.where(usable, hg, 1.0)
    lg = np.log(hg / h)
    if usable is not None:
        lg = np.where(usable, lg, 0.0)
        floored = bool((floor_mask & usable).any())
    inv_h = 1.0 / h
    grad = attract - (2.0 * c2) * ((lg * inv_h) @ n)
    s_obst = 2.0 * c2 * float(lg @ (ne * inv_h - qe / hg))
    v1 = c1 * float(e @ e) + 0.5 * c2 * float(lg @ lg)
    gx, gy, gz = grad.tolist()
    return FieldResult(
        v1,
        (gx, gy, gz),
        s_obst,
        h,
        floored,
        -1,
        attract_t,
    )


class Inputs(NamedTuple):
    """One evaluation's inputs as plain floats, checked finite (output of `prepare_inputs`).

    Attributes:
        p: Vehicle position NED, m.
        vel: Measured vehicle velocity NED, m/s.
        yaw: Vehicle heading, rad.
        g: Goal position NED, m.
        goal_yaw: Goal heading, rad.
        obstacles: The obstacle arrays (used by the numpy paths).
        obst_pos: Obstacle centres as a flat list x0, y0, z0, x1, ... (None on the numpy path).
        obst_vel: Obstacle velocities, flat like ``obst_pos`` (None on the numpy path).
        radius: Radii as a list (None when the numpy path is used).
    """

    p: list[float]
    vel: list[float]
    yaw: float
    g: list[float]
    goal_yaw: float
    obstacles: Obstacles
    obst_pos: list[float] | None
    obst_vel: list[float] | None
    radius: list[float] | None


def prepare_inputs(
    state: VehicleState, obstacles: Obstacles, goal: Goal, lists_below: int
) -> Inputs | None:
    """Convert the inputs to floats once and check them; None if any is invalid.

    Invalid means non-finite anywhere or a negative radius. Obstacle lists are made only when
    ``obstacles.count < lists_below`` (the scalar paths); otherwise numpy checks the arrays.
    """
    p = state.pos_ned_m.tolist()
    vel = state.vel_ned_m_s.tolist()
    g = goal.pos_ned_m.tolist()
    yaw, goal_yaw = float(state.yaw_rad), float(goal.yaw_rad)
    # One comparison of the sum of magnitudes rejects nan, inf and implausibly large values
    # (whose squares would overflow): `not (x <= bound)` is True for nan.
    head = p + vel + g
    if not sum(map(abs, head)) + abs(yaw) + abs(goal_yaw) <= MAX_ABS_INPUT:
        return None
    m = obstacles.count
    if m == 0:
        return Inputs(p, vel, yaw, g, goal_yaw, obstacles, [], [], [])
    if m < lists_below:
        op = obstacles.pos_ned_m.ravel().tolist()
        ov = obstacles.vel_ned_m_s.ravel().tolist()
        rad = obstacles.radius_m.tolist()
        if not sum(map(abs, op)) + sum(map(abs, ov)) + sum(rad) <= MAX_ABS_INPUT * m:
            return None  # nan, inf or an implausible magnitude (see MAX_ABS_INPUT)
        if min(rad) < 0.0:
            return None
        return Inputs(p, vel, yaw, g, goal_yaw, obstacles, op, ov, rad)
    # Largest magnitude of each array: rejects nan (max propagates it), inf and implausible
    # values whose squares would overflow, in three passes.
    pos_arr, vel_arr, rad_arr = obstacles.pos_ned_m, obstacles.vel_ned_m_s, obstacles.radius_m
    biggest = max(float(np.abs(pos_arr).max()), float(np.abs(vel_arr).max()),
                  float(np.abs(rad_arr).max()))  # fmt: skip
    if not biggest <= MAX_ABS_INPUT:
        return None
    if not float(rad_arr.min()) >= 0.0:  # also False for nan
        return None
    return Inputs(p, vel, yaw, g, goal_yaw, obstacles, None, None, None)


def hover_output(count: int, phase: str, yaw_rate_rad_s: float = 0.0) -> ControlOutput:
    """A hover command with diagnostics that carry no numbers (for invalid input)."""
    return ControlOutput(
        VelocityCommand(np.zeros(3), yaw_rate_rad_s),
        Diagnostics(
            v1=math.nan, h=np.full(count, math.nan), phase=phase, limits_active=frozenset({phase})
        ),
    )


class HolonomicBLF:
    """Cartesian gradient flow of the paper's BLF with eq.-(17)-style compensation.

    See the module docstring for the law, its edge cases and the state/inputs/outputs header.
    """

    name = "holonomic"

    def __init__(
        self, params: HolonomicParams | None = None, limits: VehicleLimits | None = None
    ) -> None:
        """Build the law.

        Args:
            params: Law parameters (defaults: `HolonomicParams()`).
            limits: Vehicle limits used to clip speed and yaw rate (defaults:
                `VehicleLimits()`).
        """
        self.params = params or HolonomicParams()
        self.limits = limits or VehicleLimits()

    def initial_memory(self, state: VehicleState, goal: Goal) -> HolonomicMemory:
        """Captured if the flight starts within the capture radius."""
        # math.dist scales internally: no overflow for implausible inputs (step rejects them).
        dist = math.dist(state.pos_ned_m.tolist(), goal.pos_ned_m.tolist())
        return HolonomicMemory(captured=bool(dist < self.params.capture_radius_m))

    def step(
        self,
        memory: HolonomicMemory,
        state: VehicleState,
        obstacles: Obstacles,
        goal: Goal,
        dt_s: float,
    ) -> tuple[ControlOutput, HolonomicMemory]:
        """Evaluate the law once (see `ControlLaw.step`)."""
        inp = prepare_inputs(state, obstacles, goal, self.params.numpy_min_obstacles)
        if inp is None:
            return hover_output(obstacles.count, "invalid_input"), memory
        cmd, yaw_rate, v1, h, phase, limits, new_memory = self.evaluate(memory, inp)
        if not (
            math.isfinite(cmd[0])
            and math.isfinite(cmd[1])
            and math.isfinite(cmd[2])
            and math.isfinite(yaw_rate)
        ):
            return hover_output(obstacles.count, "numeric_fallback"), memory
        out = ControlOutput(
            VelocityCommand(np.array(cmd), yaw_rate),
            Diagnostics(
                v1=v1, h=np.asarray(h, dtype=np.float64), phase=phase, limits_active=limits
            ),
        )
        return out, new_memory

    def evaluate(
        self, memory: HolonomicMemory, inp: Inputs
    ) -> tuple[
        list[float], float, float, list[float] | FloatArray, str, frozenset[str], HolonomicMemory
    ]:
        """Float-level core of `step` (inputs from `prepare_inputs`).

        Returns:
            (velocity NED list, yaw rate, V, h, phase, limits active, next memory).
        """
        prm = self.params
        if inp.obst_pos is None or inp.obst_vel is None or inp.radius is None:
            field = blf_field_numpy(np.array(inp.p), np.array(inp.g), inp.obstacles, prm)
        else:
            field = blf_field_scalar(
                inp.p, inp.g, inp.obst_pos, inp.obst_vel, inp.radius, params=prm
            )
        limits: set[str] = set()
        cmd, yaw_rate, v1, phase, new_memory = self.command_from_field(
            memory, field, limits, inp=inp
        )
        return (
            cmd,
            yaw_rate,
            v1,
            field.h,
            phase,
            frozenset(limits) if limits else _NO_LIMITS,
            new_memory,
        )

    def command_from_field(
        self,
        memory: HolonomicMemory,
        field: FieldResult,
        limits: set[str],
        *,
        inp: Inputs,
    ) -> tuple[list[float], float, float, str, HolonomicMemory]:
        """The command for an evaluated field: escape or navigate, speed clip, heading.

        Adds the names of the limits that acted to ``limits``. `companion.control.kernel`
        ports this function line by line: a change here must be made there too.

        Returns:
            (velocity NED list, yaw rate, V, phase, next memory).
        """
        prm = self.params
        p, g = inp.p, inp.g
        dist = math.dist(p, g)
        captured = dist < prm.release_radius_m if memory.captured else dist < prm.capture_radius_m
        if field.deepest >= 0:
            cmd = self._escape(field.deepest, p, g, inp.obstacles)
            phase = "escape"
            v1 = math.nan
        else:
            cmd = self._navigate(field, limits)
            v1 = field.v1
            phase = "captured" if captured else ("goal_yield" if field.floored else "navigate")
        speed = math.sqrt(cmd[0] * cmd[0] + cmd[1] * cmd[1] + cmd[2] * cmd[2])
        vmax = self.limits.max_speed_m_s
        if speed > vmax:
            scale = vmax / speed
            cmd = [cmd[0] * scale, cmd[1] * scale, cmd[2] * scale]
            speed = vmax
            limits.add("speed")
        # Heading: a multirotor's nose does not constrain its motion, so yaw only serves the
        # camera/tracker: along the travel direction while moving, goal yaw when slow or held.
        if phase != "captured" and speed > prm.yaw_travel_speed_m_s:
            target = math.atan2(cmd[1], cmd[0])
        else:
            target = inp.goal_yaw
        yaw_rate = prm.yaw_gain_per_s * wrap_angle_rad(target - inp.yaw)
        rmax = self.limits.max_yaw_rate_rad_s
        if abs(yaw_rate) > rmax:
            yaw_rate = math.copysign(rmax, yaw_rate)
            limits.add("yaw_rate")
        return cmd, yaw_rate, v1, phase, _CAPTURED if captured else _FREE

    def _navigate(self, field: FieldResult, limits: set[str]) -> list[float]:
        """Normalised gradient flow: saturating profile, clipped compensation, saddle side-step."""
        prm = self.params
        gx, gy, gz = field.grad
        s = math.sqrt(gx * gx + gy * gy + gz * gz)
        ax, ay, az = field.attract
        a = math.sqrt(ax * ax + ay * ay + az * az)
        rx, ry, rz = gx - ax, gy - ay, gz - az
        r = math.sqrt(rx * rx + ry * ry + rz * rz)
        u = [0.0, 0.0, 0.0]
        if s >= _TINY:
            # k v tanh(s / s0) / s: the ratio stays accurate when s is small (tanh(x)/x -> 1).
            gain = (
                prm.speed_gain
                * prm.cruise_speed_m_s
                * math.tanh(s / (2.0 * prm.c1 * prm.slow_radius_m))
                / s
            )
            comp = field.s_obst / s  # m/s along -grad/|grad| cancelling the obstacles' dV/dt
            cmax = prm.max_compensation_m_s
            if abs(comp) > cmax:
                comp = math.copysign(cmax, comp)
                limits.add("compensation")
            total = gain + comp / s
            u = [-total * gx, -total * gy, -total * gz]
        # Saddle side-step. Behind an obstacle on the goal line, attraction and repulsion cancel
        # (a saddle of V: |grad| << |attract| + |repulse|); the gradient flow then only pushes
        # the vehicle back along the line (forever, if the obstacle keeps coming head-on) and,
        # in discrete time, chatters on the stiff barrier. A component perpendicular to grad V
        # leaves dV/dt unchanged, so it is added there, fading in continuously as the
        # cancellation ratio drops below `saddle_ratio`. Not at a floored goal: that point is a
        # true minimum (the yield point) where a side-step would only orbit.
        denom = a + r
        if prm.saddle_side_speed_m_s > 0.0 and not field.floored and denom > _TINY:
            ratio = s / denom
            if ratio < prm.saddle_ratio and r > _TINY:
                dx, dy, dz = (gx, gy, gz) if s >= _TINY else (ax, ay, az)
                # t = d x Down (horizontal, perpendicular to d); d vertical -> d x North.
                tx, ty, tz = dy, -dx, 0.0
                tn = math.sqrt(tx * tx + ty * ty)
                if tn < 1e-9 * math.sqrt(dx * dx + dy * dy + dz * dz):
                    tx, ty, tz = 0.0, dz, -dy
                    tn = math.sqrt(ty * ty + tz * tz)
                if tn > 0.0:
                    k = prm.saddle_side_speed_m_s * (1.0 - ratio / prm.saddle_ratio) / tn
                    u = [u[0] + k * tx, u[1] + k * ty, u[2] + k * tz]
                    limits.add("saddle")
        return u

    def _escape(self, i: int, p: list[float], g: list[float], obstacles: Obstacles) -> list[float]:
        """Leave zone ``i`` radially at escape speed relative to the obstacle."""
        o = obstacles.pos_ned_m[i].tolist()
        eta = obstacles.vel_ned_m_s[i].tolist()
        d = [p[0] - o[0], p[1] - o[1], p[2] - o[2]]
        norm = math.sqrt(d[0] * d[0] + d[1] * d[1] + d[2] * d[2])
        if norm < 1e-9:
            d = [g[0] - o[0], g[1] - o[1], g[2] - o[2]]
            norm = math.sqrt(d[0] * d[0] + d[1] * d[1] + d[2] * d[2])
            if norm < 1e-9:
                d, norm = [1.0, 0.0, 0.0], 1.0
        k = self.params.escape_speed_m_s / norm
        return [eta[0] + k * d[0], eta[1] + k * d[1], eta[2] + k * d[2]]
