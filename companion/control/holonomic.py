"""Holonomic Cartesian BLF law: the paper's barrier function, flown as a point mass in NED.

A multirotor can move in any direction whatever its heading, so the paper's cylindrical,
nonholonomic construction (heading transient, rho -> 0 singularity, large yaw rates) is not
needed. This law keeps the paper's Lyapunov function and its obstacle-velocity compensation
(eq. 17) and applies them directly to the Cartesian position (docs/paper.md §5).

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

The arithmetic is `companion.control.kernel` (shared with the default law, which adds the
safety filter): `KernelLaw` converts the inputs for it and its outputs back.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any

import numpy as np

from companion.control import kernel
from companion.control.base import MAX_ABS_INPUT, VehicleLimits, check_params
from companion.frames import wrap_pi
from companion.types import (
    ControlOutput,
    Diagnostics,
    FloatArray,
    Goal,
    Obstacles,
    VehicleState,
    VelocityCommand,
)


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


_CAPTURED = HolonomicMemory(captured=True)
_FREE = HolonomicMemory(captured=False)
_SHAPE3 = (3,)
#: The evasion backup replaced the command (`companion.control.evade`).
EVADE = frozenset({"evade"})
#: frozenset of limit names for every bit mask the kernel can return.
LIMIT_SETS: tuple[frozenset[str], ...] = tuple(
    frozenset(name for bit, name in enumerate(kernel.LIMIT_NAMES) if mask >> bit & 1)
    for mask in range(1 << len(kernel.LIMIT_NAMES))
)


def hover_output(count: int, phase: str, yaw_rate_rad_s: float = 0.0) -> ControlOutput:
    """A hover command with diagnostics that carry no numbers (for invalid input)."""
    return ControlOutput(
        VelocityCommand(np.zeros(3), yaw_rate_rad_s),
        Diagnostics(
            v1=math.nan, h=np.full(count, math.nan), phase=phase, limits_active=frozenset({phase})
        ),
    )


def check_shapes(state: VehicleState, obstacles: Obstacles, goal: Goal) -> None:
    """Raise ValueError unless every vector has 3 components and the obstacle arrays agree.

    The compiled kernel reads without bounds checks, so a bad shape must never reach it.
    """
    m = obstacles.count
    if not (
        state.pos_ned_m.shape == _SHAPE3
        and state.vel_ned_m_s.shape == _SHAPE3
        and goal.pos_ned_m.shape == _SHAPE3
        and obstacles.pos_ned_m.shape == (m, 3)
        and obstacles.vel_ned_m_s.shape == (m, 3)
    ):
        raise ValueError(
            "expected 3-vectors and (m, 3) obstacle arrays, got position "
            f"{state.pos_ned_m.shape}, velocity {state.vel_ned_m_s.shape}, goal "
            f"{goal.pos_ned_m.shape}, obstacles {obstacles.pos_ned_m.shape} and "
            f"{obstacles.vel_ned_m_s.shape} for {m} radii"
        )


class KernelLaw:
    """A law evaluated by `kernel.default_law`: the holonomic BLF, with or without the filter.

    Converts the inputs once per tick (Python lists for the ``python`` backend, float64 arrays
    for ``compiled``) and the status word back into `ControlOutput`. The parameter vector is
    built once, and again when a parameter attribute is replaced.

    Attributes:
        params: Law parameters.
        limits: Vehicle limits.
        backend: ``compiled`` or ``python``: what evaluates the law (`kernel.kernel_for`).
    """

    name = "kernel"

    def __init__(self, params: HolonomicParams, limits: VehicleLimits, backend: str) -> None:
        self._params = params
        self._limits = limits
        self._fn, self.backend = kernel.kernel_for(backend)
        self._prm: Any = None
        self._kin: Any = None
        self._rows: FloatArray = np.empty(0)  # scratch of the compiled kernel, grown as needed

    @property
    def params(self) -> HolonomicParams:
        """Law parameters."""
        return self._params

    @params.setter
    def params(self, value: HolonomicParams) -> None:
        self._params = value
        self._prm = None

    @property
    def limits(self) -> VehicleLimits:
        """Vehicle limits."""
        return self._limits

    @limits.setter
    def limits(self, value: VehicleLimits) -> None:
        self._limits = value
        self._prm = None

    def _pack(self) -> tuple[FloatArray, list[float]]:
        """The parameter vector (`kernel.pack_params`) and the keep-in planes (none here)."""
        prm = kernel.pack_params(
            self._params,
            law_vmax_m_s=self._limits.max_speed_m_s,
            law_rmax_rad_s=self._limits.max_yaw_rate_rad_s,
            max_abs_input=MAX_ABS_INPUT,
        )
        return prm, []

    def initial_memory(self, state: VehicleState, goal: Goal) -> HolonomicMemory:
        """Captured if the flight starts within the capture radius."""
        # math.dist scales internally: no overflow for implausible inputs (step rejects them).
        dist = math.dist(state.pos_ned_m.tolist(), goal.pos_ned_m.tolist())
        return HolonomicMemory(captured=bool(dist < self._params.capture_radius_m))

    def goal_yaw_rate(self, state: VehicleState, goal: Goal) -> float:
        """The captured phase's heading command: to the goal yaw, the law's gain and rate limit.

        The daemon's hold uses it beyond the release radius too, so the nose does not follow a
        drifting hold's command round the goal.
        """
        err = wrap_pi(float(goal.yaw_rad) - float(state.yaw_rad))
        rmax = self._limits.max_yaw_rate_rad_s
        rate, _ = kernel.clip_rate(self._params.yaw_gain_per_s * err, rmax)
        return rate if math.isfinite(rate) else 0.0

    def step(
        self,
        memory: HolonomicMemory,
        state: VehicleState,
        obstacles: Obstacles,
        goal: Goal,
        dt_s: float,
    ) -> tuple[ControlOutput, HolonomicMemory]:
        """Evaluate the law once (see `ControlLaw.step`).

        Raises:
            ValueError: A vector without 3 components or obstacle arrays of other shapes.
        """
        check_shapes(state, obstacles, goal)
        m = obstacles.count
        prm, kin = self._prm, self._kin
        if prm is None:
            packed, planes = self._pack()
            if self.backend == "compiled":
                prm, kin = packed, np.array(planes, dtype=np.float64)
            else:
                prm, kin = packed.tolist(), planes
            self._prm, self._kin = prm, kin
        yaw, goal_yaw = float(state.yaw_rad), float(goal.yaw_rad)
        accel, estimate = self._obstacle_accel(memory, state, obstacles, dt_s)
        if self.backend == "compiled":
            oa: Any = np.array(accel, dtype=np.float64)
            out: Any = np.empty(kernel.N_OUT)
            h: Any = np.empty(m)
            rows = self._rows
            need = kernel.ROW * (m + kin.shape[0] // kernel.PLANE + 1)
            if rows.shape[0] < need:
                rows = self._rows = np.empty(need)
            try:
                code = self._fn(
                    state.pos_ned_m, state.vel_ned_m_s, goal.pos_ned_m, yaw, goal_yaw,
                    obstacles.pos_ned_m.reshape(-1), obstacles.vel_ned_m_s.reshape(-1),
                    oa, obstacles.radius_m, kin, prm,
                    memory.captured, out, h, rows,
                )  # fmt: skip
            except TypeError:  # not float64 or not contiguous: convert (rare, so not first)
                p, vel, g, op, ov, rad = (
                    np.ascontiguousarray(a, np.float64).reshape(-1)
                    for a in (state.pos_ned_m, state.vel_ned_m_s, goal.pos_ned_m,
                              obstacles.pos_ned_m, obstacles.vel_ned_m_s, obstacles.radius_m)
                )  # fmt: skip
                code = self._fn(p, vel, g, yaw, goal_yaw, op, ov, oa, rad, kin, prm,
                                memory.captured, out, h, rows)  # fmt: skip
        else:
            out = [0.0] * kernel.N_OUT
            h = [0.0] * m
            f64 = np.float64
            code = self._fn(
                np.asarray(state.pos_ned_m, f64).tolist(),
                np.asarray(state.vel_ned_m_s, f64).tolist(),
                np.asarray(goal.pos_ned_m, f64).tolist(),
                yaw,
                goal_yaw,
                np.asarray(obstacles.pos_ned_m, f64).ravel().tolist(),
                np.asarray(obstacles.vel_ned_m_s, f64).ravel().tolist(),
                accel,
                np.asarray(obstacles.radius_m, f64).tolist(),
                kin,
                prm,
                memory.captured,
                out,
                h,
                [0.0] * (kernel.ROW * (m + len(kin) // kernel.PLANE + 1)),
            )
        status = code & kernel.STATUS_MASK
        if status >= kernel.ST_INVALID:
            # Invalid input teaches nothing: the memory (and any estimate in it) is kept.
            return hover_output(m, kernel.PHASES[status]), memory
        if self.backend == "compiled":
            vel_cmd = out[:3]
        else:
            vel_cmd = np.array(out[:3])
            h = np.array(h)
        limits = LIMIT_SETS[code >> kernel.LIMIT_SHIFT]
        evaded = None
        if out[kernel.O_GATE] != 0.0:
            evaded = self._gated(
                memory, state, obstacles, np.asarray(vel_cmd, np.float64), estimate
            )
            if evaded is not None:
                vel_cmd, limits = evaded, limits | EVADE
        diag = Diagnostics(
            float(out[kernel.O_V1]),
            h,
            math.nan,
            math.nan,
            limits,
            kernel.PHASES[status],
        )
        command = VelocityCommand(vel_cmd, float(out[kernel.O_YAW_RATE]))
        return (
            ControlOutput(command, diag),
            self._next_memory(
                bool(code & kernel.CAPTURED_BIT), memory, obstacles, estimate, evaded is not None
            ),
        )

    def _obstacle_accel(
        self, memory: HolonomicMemory, state: VehicleState, obstacles: Obstacles, dt_s: float
    ) -> tuple[list[float], list[float]]:
        """The obstacles' accelerations the filter's rows assume and the estimate to remember.

        Both flat (3 m); none here (zeros).
        """
        zeros = [0.0] * (3 * obstacles.count)
        return zeros, zeros

    def _gated(
        self,
        memory: HolonomicMemory,
        state: VehicleState,
        obstacles: Obstacles,
        command: FloatArray,
        accel: list[float],
    ) -> FloatArray | None:
        """The evasion backup's command where the kernel's gate holds, or None (none here)."""
        return None

    def _next_memory(
        self,
        captured: bool,
        memory: HolonomicMemory,
        obstacles: Obstacles,
        accel: list[float],
        evading: bool,
    ) -> HolonomicMemory:
        """The memory for the next tick (the capture flag here)."""
        return _CAPTURED if captured else _FREE


class HolonomicBLF(KernelLaw):
    """Cartesian gradient flow of the paper's BLF with eq.-(17)-style compensation.

    See the module docstring for the law, its edge cases and the state/inputs/outputs header.
    The command is clipped to the vehicle's speed and yaw-rate limits; no safety filter.
    """

    name = "holonomic"

    def __init__(
        self,
        params: HolonomicParams | None = None,
        limits: VehicleLimits | None = None,
        *,
        backend: str = "auto",
    ) -> None:
        """Build the law.

        Args:
            params: Law parameters (defaults: `HolonomicParams()`).
            limits: Vehicle limits used to clip speed and yaw rate (defaults:
                `VehicleLimits()`).
            backend: ``auto``, ``python`` or ``compiled`` (see `kernel.kernel_for`).
        """
        super().__init__(params or HolonomicParams(), limits or VehicleLimits(), backend)
