"""The paper's BLF backstepping law as a `ControlLaw`: exact and limited variants.

State / inputs / outputs / parameters
-------------------------------------
memory:  `PaperMemory` -- the continuous (unwrapped) bearing beta, the path pitch theta (the
         vehicle state has no path pitch: theta is the law's own integrator,
         theta += omega2 dt, starting at 0 = level flight from hover), and the capture flag.
inputs:  `VehicleState` (NED position, heading), `Obstacles` (NED centres, velocities, radii),
         `Goal` (NED position, goal yaw), tick length dt_s.
outputs: `ControlOutput`: NED velocity v (cos theta cos psi, cos theta sin psi, -sin theta)
         and yaw rate omega1 (= psi_dot, docs/paper.md §1), plus `Diagnostics` (V1, h_i, alpha*,
         theta*, the guards/limits that acted, the phase).
params:  `PaperParams` (gains of Section 4.1 and the practical handling) and `VehicleLimits`.

The maths (true gradient, Hessian, exact feed-forward) is in `companion.control.paper_core`;
the frames in `companion.frames`. This module adds what a real system needs and the paper
leaves open (docs/paper.md §5): capture at the goal, an obstacle zone covering the goal, the
vehicle inside a zone, the heading transient, saturation and non-finite inputs.

Phases reported in ``Diagnostics.phase``: ``navigate`` (the law), ``reengaged`` (the law, run
again after capture because an obstacle came near), ``captured`` (at the goal: no translation,
turn to the goal yaw), ``escape`` (inside a zone: straight out), ``goal_covered`` (a zone covers
the goal: hold outside, evade what comes near), ``invalid_input`` (NaN/inf in: hover).

Names in ``Diagnostics.limits_active``: ``max_speed_m_s``, ``max_yaw_rate_rad_s``,
``max_pitch_rate_rad_s`` (clipped to `VehicleLimits`), ``heading_align`` / ``turn_first``
(heading gating), ``descent_floor`` (compensation term bounded), ``zeta_bar_zero`` /
``zeta_zero`` (alpha* / theta* undefined, held), ``rho_floor``, ``capture``, ``inside_zone``,
``goal_covered_hold`` / ``goal_covered_evade`` / ``goal_covered_shrink``, ``invalid_input``,
``numerical_guard``.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Literal

import numpy as np
import numpy.typing as npt

from companion.control.base import MAX_ABS_INPUT, VehicleLimits, check_params
from companion.control.kernel import clip_rate, clip_speed
from companion.control.paper_core import (
    SCALAR_MAX_OBSTACLES,
    CylState,
    Field,
    GoalObstacles,
    LawGains,
    Nominal,
    ObstacleRow,
    backstep_rates,
    field_at,
    field_scalar,
    nominal,
)
from companion.frames import (
    goal_frame_rotation,
    unwrap_near,
    wrap_pi,
)
from companion.types import (
    ControlOutput,
    Diagnostics,
    FloatArray,
    Goal,
    Obstacles,
    VehicleState,
    VelocityCommand,
)

Variant = Literal["exact", "limited"]
HeadingMode = Literal["align_scale", "turn_first", "none"]
GoalCoverPolicy = Literal["hold", "shrink"]

#: The exact variant's division guard on |zeta^T f1| (only keeps (17) finite).
EXACT_DESCENT_FLOOR = 1e-9

# MAX_ABS_INPUT (from base): inputs whose magnitudes (m, m/s, rad) sum beyond it are rejected as
# invalid (the vehicle + goal + memory; the obstacles' sum is bounded by it times m).

#: Longest tick accepted (s); a longer one means the loop has stalled.
MAX_DT_S = 10.0

_NO_LIMITS: frozenset[str] = frozenset()


@dataclass(frozen=True, slots=True)
class PaperParams:
    """Parameters of `PaperLaw`.

    The gains default to the paper's Section 4.1. ``variant`` selects:

    * ``"exact"``: the paper's law (17)-(20), (6), (7) with no saturation, no heading gating
      and the compensation term of (17) guarded only against division by zero. The handling
      without which the law is undefined stays on (capture near rho = 0, escape from inside a
      zone, goal covered, invalid input): there the paper gives no command at all.
    * ``"limited"`` (default): additionally bounds the compensation term (``descent_floor``),
      slows down where the rates would exceed their limits (``rate_aware_speed``), optionally
      gates the speed by heading alignment (``heading_mode``), and clips speed, yaw rate and
      pitch rate to `VehicleLimits`. Safety wins over the idealised law.

    Attributes:
        k_rho: Speed gain of (17).
        k_alpha: Heading-error gain of (6); also the yaw gain when captured.
        k_theta: Pitch-error gain of (7).
        c1: Weight of the quadratic term of V1 (16).
        c2: Weight of the barrier in V1 (16).
        variant: ``"exact"`` or ``"limited"``.
        capture_radius_m: Capture when rho <= this ...
        capture_height_m: ... and |z'| <= this: stop translating, turn to the goal yaw.
        capture_release_factor: Leave capture when rho or |z'| exceeds factor x the capture
            size (hysteresis against chattering at the boundary).
        reengage_margin_m: While captured (and while holding outside a covered goal), an
            obstacle is a threat if its zone surface is closer than this, or ...
        reengage_time_s: ... if it closes on the (hovering) vehicle fast enough to come within
            the margin in this time. A threat re-engages the law (resp. the evasion); a static
            obstacle near the goal does not (the goal is outside every zone, h_oi > 0).
        heading_mode: Limited variant only. ``"none"`` (default) is the paper's behaviour;
            ``"align_scale"`` multiplies v by the cosine of the angle between the path
            direction (alpha, theta) and the desired one (alpha*, theta*), clipped at 0;
            ``"turn_first"`` sets v = 0 while that angle exceeds ``turn_first_threshold_rad``.
            Reported as ``heading_align`` when it removes more than 1 % of the speed,
            ``turn_first`` when it holds the vehicle. Why "none": in 1000 seeded campaign
            scenarios (bench/campaign.py, seed 1, 50 Hz, 3 m/s, 1.5 rad/s) gating cut
            contacts on the kinematic plant (12 -> 8) but added them on the lagged plant
            (137 -> 194). Our reading, not verified: slowing down while turning keeps the
            vehicle where a moving obstacle reaches it, and a lagged vehicle cannot speed up
            again in time.
        turn_first_threshold_rad: See ``heading_mode``.
        descent_floor: Limited variant only: lower bound on |zeta^T f1| in (17); bounds the
            compensation term where zeta -> 0 (saddles near obstacles).
        rho_floor_m: Lower bound on rho in every 1/rho (both variants; keeps (2b) finite if the
            law runs at rho ~ 0 after re-engagement).
        goal_clearance_min_m: An obstacle whose zone surface is closer to the goal than this
            "covers the goal": h_oi -> 0 makes v diverge and h_oi <= 0 leaves V1 undefined.
        goal_cover_policy: ``"hold"`` (default): stop approaching, hover, evade obstacles that
            threaten (``reengage_margin_m``, ``reengage_time_s``). ``"shrink"``: the law sees
            the covering obstacle with radius |o_i - goal| - goal_clearance_min_m (the vehicle
            will enter the true zone to reach the goal); an obstacle centred that close to the
            goal falls back to ``"hold"``.
        escape_speed_m_s: Speed straight away from the centre when inside a zone (plus the
            obstacle's own speed along that direction), and of the hold evasion.
        rate_aware_speed: Limited variant only: where (6)-(7) would exceed the yaw- or
            pitch-rate limit, first reduce the speed (the rates are affine in v) to the largest
            value that keeps them feasible, and clip only if no speed does.
        scalar_max_obstacles: Pure-Python path for m <= this, numpy above (measured).
    """

    k_rho: float = 1.0
    k_alpha: float = 1.0
    k_theta: float = 3.0
    c1: float = 1.0
    c2: float = 0.25
    variant: Variant = "limited"
    capture_radius_m: float = 0.15
    capture_height_m: float = 0.15
    capture_release_factor: float = 2.0
    reengage_margin_m: float = 0.5
    reengage_time_s: float = 2.0
    heading_mode: HeadingMode = "none"
    turn_first_threshold_rad: float = 0.35
    descent_floor: float = 0.05
    rho_floor_m: float = 1e-3
    goal_clearance_min_m: float = 0.1
    goal_cover_policy: GoalCoverPolicy = "hold"
    escape_speed_m_s: float = 1.0
    rate_aware_speed: bool = True
    scalar_max_obstacles: int = SCALAR_MAX_OBSTACLES

    def __post_init__(self) -> None:
        check_params(
            self,
            positive=("k_rho", "k_alpha", "k_theta", "c1", "c2", "rho_floor_m", "descent_floor",
                      "escape_speed_m_s"),
            non_negative=("capture_radius_m", "capture_height_m", "reengage_margin_m",
                          "reengage_time_s", "turn_first_threshold_rad", "goal_clearance_min_m"),
        )  # fmt: skip
        if not self.capture_release_factor >= 1.0:
            raise ValueError("PaperParams.capture_release_factor must be >= 1")
        if self.variant not in ("exact", "limited"):
            raise ValueError(
                f"PaperParams.variant must be 'exact' or 'limited', got {self.variant!r}"
            )
        if self.heading_mode not in ("align_scale", "turn_first", "none"):
            raise ValueError(f"PaperParams.heading_mode is invalid: {self.heading_mode!r}")
        if self.goal_cover_policy not in ("hold", "shrink"):
            raise ValueError(
                f"PaperParams.goal_cover_policy is invalid: {self.goal_cover_policy!r}"
            )

    @property
    def gains(self) -> LawGains:
        """The gains as `paper_core` takes them."""
        return LawGains(self.k_rho, self.k_alpha, self.k_theta, self.c1, self.c2)

    @staticmethod
    def exact() -> PaperParams:
        """The exact variant with Section 4.1's gains."""
        return PaperParams(variant="exact")

    @staticmethod
    def limited() -> PaperParams:
        """The limited variant (the default) with Section 4.1's gains."""
        return PaperParams(variant="limited")


@dataclass(frozen=True, slots=True)
class PaperMemory:
    """What `PaperLaw` carries between ticks.

    Attributes:
        beta_rad: Continuous (unwrapped) bearing beta; V1 contains beta^2 on beta in R, so a
            wrap would be a jump of V1 (docs/paper.md §1).
        theta_rad: Path pitch theta of model (1)/(2). The vehicle state has no path pitch (a
            multirotor's attitude is not its path angle), so the law integrates its own:
            theta += omega2 dt, starting at 0 (level, as from hover).
        captured: True after capture at the goal (with hysteresis).
    """

    beta_rad: float
    theta_rad: float = 0.0
    captured: bool = False


class PaperLaw:
    """The paper's law with the practical handling of `PaperParams` (a `ControlLaw`)."""

    def __init__(
        self, params: PaperParams | None = None, limits: VehicleLimits | None = None
    ) -> None:
        """Build the law.

        Args:
            params: Law parameters; `PaperParams()` (limited variant) if omitted.
            limits: Vehicle limits used by the limited variant; `VehicleLimits()` if omitted.
        """
        self.params = params if params is not None else PaperParams()
        self.limits = limits if limits is not None else VehicleLimits()
        self.name = f"paper_{self.params.variant}"
        self._gains = self.params.gains
        self._limited = self.params.variant == "limited"
        self._descent_floor = self.params.descent_floor if self._limited else EXACT_DESCENT_FLOOR

    def initial_memory(self, state: VehicleState, goal: Goal) -> PaperMemory:
        """Memory for a flight from ``state``: beta from the position, theta = 0 (hover)."""
        dx, dy = _goal_frame_xy(state.pos_ned_m, goal)
        beta = math.atan2(-dy, -dx) if math.isfinite(dx + dy) else 0.0
        return PaperMemory(beta_rad=beta, theta_rad=0.0, captured=False)

    def step(
        self,
        memory: PaperMemory,
        state: VehicleState,
        obstacles: Obstacles,
        goal: Goal,
        dt_s: float,
    ) -> tuple[ControlOutput, PaperMemory]:
        """Evaluate the law once (see the module docstring for the phases)."""
        m = obstacles.count
        px, py, pz = state.pos_ned_m.tolist()
        gx, gy, gz = goal.pos_ned_m.tolist()
        # One comparison rejects NaN, inf and implausible magnitudes (which could overflow).
        scalars = (
            abs(px) + abs(py) + abs(pz) + abs(gx) + abs(gy) + abs(gz)
            + abs(state.yaw_rad) + abs(goal.yaw_rad) + abs(memory.beta_rad)
            + abs(memory.theta_rad)
        )  # fmt: skip
        if not (scalars <= MAX_ABS_INPUT and 0.0 <= dt_s <= MAX_DT_S):
            return _hover(m, "invalid_input", frozenset({"invalid_input"})), memory
        prepared = self._prepare_obstacles(obstacles, goal)
        if prepared is None:
            return _hover(m, "invalid_input", frozenset({"invalid_input"})), memory
        out, mem = self._step_valid(
            memory, state, obstacles, goal, dt_s, xyz=(px - gx, py - gy, pz - gz), obs=prepared
        )
        cmd = out.command
        v = cmd.vel_ned_m_s.tolist()
        if not math.isfinite(v[0] + v[1] + v[2] + cmd.yaw_rate_rad_s):
            # Belt and braces: the bounds above should make this unreachable.
            return _hover(m, "invalid_input", frozenset({"numerical_guard"})), memory
        return out, mem

    # ----------------------------------------------------------------------------------------

    def _prepare_obstacles(
        self, obstacles: Obstacles, goal: Goal
    ) -> tuple[list[ObstacleRow] | GoalObstacles, bool] | None:
        """Goal-frame obstacles and whether a zone covers the goal.

        Rows for the scalar path, arrays for numpy; None if some obstacle number is non-finite
        or implausible. Covering, with d = goal_clearance_min_m:
        h_oi <= d (2 R + d)  <=>  |o_i - goal| - R_i <= d.
        """
        m = obstacles.count
        d = self.params.goal_clearance_min_m
        gyaw = goal.yaw_rad
        if m <= self.params.scalar_max_obstacles:
            return _goal_rows(obstacles, goal, d)
        pos, vel, radius = obstacles.pos_ned_m, obstacles.vel_ned_m_s, obstacles.radius_m
        big = MAX_ABS_INPUT
        # max/min are NaN if any element is: the comparisons then fail, as they should.
        if not (
            float(pos.max()) <= big
            and float(pos.min()) >= -big
            and float(vel.max()) <= big
            and float(vel.min()) >= -big
            and float(radius.min()) >= 0.0
            and float(radius.max()) <= big
        ):
            return None
        rot = goal_frame_rotation(gyaw)
        # (3, m) products, returned as (m, 3) views whose transposes are contiguous rows: the
        # numpy path then reads x_oi, y_oi, z_oi without copying.
        pos_g = (rot @ (pos - goal.pos_ned_m).T).T
        vel_g = (rot @ vel.T).T
        h_goal = np.einsum("ij,ij->i", pos_g, pos_g) - radius * radius
        covered_any = bool((h_goal <= d * (2.0 * radius + d)).any())
        return GoalObstacles(pos_g, vel_g, radius), covered_any

    def _step_valid(
        self,
        memory: PaperMemory,
        state: VehicleState,
        obstacles: Obstacles,
        goal: Goal,
        dt_s: float,
        *,
        xyz: tuple[float, float, float],
        obs: tuple[list[ObstacleRow] | GoalObstacles, bool],
    ) -> tuple[ControlOutput, PaperMemory]:
        p = self.params
        limits: set[str] = set()

        # Goal frame and cylindrical coordinates (conventions of companion.frames).
        c, s = math.cos(goal.yaw_rad), math.sin(goal.yaw_rad)
        dx, dy = c * xyz[0] + s * xyz[1], -s * xyz[0] + c * xyz[1]
        z = xyz[2]
        rho = math.hypot(dx, dy)
        yaw_goal = state.yaw_rad - goal.yaw_rad
        if rho >= p.rho_floor_m:
            beta = unwrap_near(math.atan2(-dy, -dx), memory.beta_rad)
        else:
            beta = memory.beta_rad  # atan2 is meaningless at rho ~ 0: keep the last bearing
        alpha = wrap_pi(beta - yaw_goal)
        theta = memory.theta_rad
        cyl = CylState(rho, beta, z, alpha, theta)

        goal_obs, covered = obs
        field = self._field(cyl, goal_obs)
        h_true = field.h

        if covered:
            # A zone covers the goal: h_oi -> 0 makes (17) diverge, h_oi <= 0 leaves V1
            # undefined. Hold outside (default) or shrink the zone for the law.
            arrays = _as_arrays(goal_obs)
            d = p.goal_clearance_min_m
            radius = arrays.radius_m
            centre = np.sqrt(np.einsum("ij,ij->i", arrays.pos_m, arrays.pos_m))
            is_cov = field.h_goal <= d * (2.0 * radius + d)
            if p.goal_cover_policy == "shrink" and bool((centre[is_cov] > d).all()):
                shrunk = np.where(is_cov, centre - d, radius)
                field = self._field(cyl, arrays._replace(radius_m=shrunk))
                limits.add("goal_covered_shrink")
            else:
                limits.add("goal_covered_hold")
                out = self._hold(state, obstacles, h_true, limits)
                return out, PaperMemory(beta, theta, False)

        # Inside a zone (h_i <= 0, with the effective radii): straight out, never NaN.
        if not field.valid:
            limits.add("inside_zone")
            cmd = self._escape(state, obstacles, field.h <= 0.0)
            diag = Diagnostics(math.nan, h_true, limits_active=frozenset(limits), phase="escape")
            return ControlOutput(cmd, diag), PaperMemory(beta, theta, memory.captured)

        # Capture at the goal, with hysteresis; re-engage the law if an obstacle threatens.
        captured = memory.captured
        f = p.capture_release_factor
        if captured and (rho > f * p.capture_radius_m or abs(z) > f * p.capture_height_m):
            captured = False
        elif not captured and rho <= p.capture_radius_m and abs(z) <= p.capture_height_m:
            captured = True
        phase = "navigate"
        if captured:
            if not self._threats(state, obstacles, h_true).any():
                limits.add("capture")
                yaw_rate = self._clip_yaw(p.k_alpha * wrap_pi(-yaw_goal), limits)
                diag = Diagnostics(
                    field.v1, h_true, limits_active=frozenset(limits), phase="captured"
                )
                cmd = VelocityCommand(np.zeros(3), yaw_rate)
                return ControlOutput(cmd, diag), PaperMemory(beta, theta, True)
            phase = "reengaged"

        return self._navigate(
            field,
            cyl,
            state,
            h_true=h_true,
            dt_s=dt_s,
            limits=limits,
            phase=phase,
            captured=captured,
        )

    def _field(self, cyl: CylState, obs: list[ObstacleRow] | GoalObstacles) -> Field:
        g = self._gains
        if isinstance(obs, list):
            return field_scalar(cyl.rho_m, cyl.beta_rad, cyl.z_m, obs, c1=g.c1, c2=g.c2)
        return field_at(
            cyl.rho_m,
            cyl.beta_rad,
            cyl.z_m,
            obs,
            c1=g.c1,
            c2=g.c2,
            scalar_max_obstacles=self.params.scalar_max_obstacles,
        )

    def _navigate(
        self,
        field: Field,
        cyl: CylState,
        state: VehicleState,
        *,
        h_true: FloatArray,
        dt_s: float,
        limits: set[str],
        phase: str,
        captured: bool,
    ) -> tuple[ControlOutput, PaperMemory]:
        p, g, lim = self.params, self._gains, self.limits
        nom = nominal(
            field, cyl, k_rho=g.k_rho, descent_floor=self._descent_floor, rho_floor_m=p.rho_floor_m
        )
        limits.update(nom.guards)
        if cyl.rho_m < p.rho_floor_m:
            limits.add("rho_floor")
        speed = nom.speed_m_s
        if self._limited:
            speed = self._gate_heading(speed, cyl, nom.alpha_star_rad, nom.theta_star_rad, limits)
            speed, clipped = clip_rate(speed, lim.max_speed_m_s)  # a signed speed along the nose
            if clipped:
                limits.add("max_speed_m_s")
        # The feed-forward uses the speed actually commanded (paper_core.star_rates).
        rates = backstep_rates(
            field,
            nom,
            cyl,
            speed_m_s=speed,
            k_alpha=g.k_alpha,
            k_theta=g.k_theta,
            rho_floor_m=p.rho_floor_m,
        )
        if (
            self._limited
            and p.rate_aware_speed
            and speed != 0.0
            and (
                abs(rates.omega1_rad_s) > lim.max_yaw_rate_rad_s
                or abs(rates.omega2_rad_s) > lim.max_pitch_rate_rad_s
            )
        ):
            scale = self._rate_feasible_scale(
                field, nom, cyl, rates.omega1_rad_s, rates.omega2_rad_s
            )
            if scale < 1.0:
                limits.add("rate_aware_speed")
                speed *= scale
                rates = backstep_rates(
                    field,
                    nom,
                    cyl,
                    speed_m_s=speed,
                    k_alpha=g.k_alpha,
                    k_theta=g.k_theta,
                    rho_floor_m=p.rho_floor_m,
                )
        yaw_rate = self._clip_yaw(rates.omega1_rad_s, limits)
        pitch_rate = rates.omega2_rad_s
        if self._limited:
            pitch_rate, clipped = clip_rate(pitch_rate, lim.max_pitch_rate_rad_s)
            if clipped:
                limits.add("max_pitch_rate_rad_s")
        theta = cyl.theta_rad
        ct = math.cos(theta)
        yaw = state.yaw_rad
        # Model (1): the velocity is along the path direction (theta, psi), NED z down.
        vel = np.array(
            (speed * ct * math.cos(yaw), speed * ct * math.sin(yaw), -speed * math.sin(theta))
        )
        # Positional: keyword construction of the frozen dataclass costs ~0.2 us more.
        diag = Diagnostics(
            field.v1,
            h_true,
            nom.alpha_star_rad,
            nom.theta_star_rad,
            frozenset(limits) if limits else _NO_LIMITS,
            phase,
        )
        # theta is the law's own integrator (zero-order hold over the tick).
        next_mem = PaperMemory(cyl.beta_rad, wrap_pi(theta + pitch_rate * dt_s), captured)
        return ControlOutput(VelocityCommand(vel, yaw_rate), diag), next_mem

    def _rate_feasible_scale(
        self, field: Field, nom: Nominal, cyl: CylState, omega1: float, omega2: float
    ) -> float:
        """Largest s in [0, 1] such that speed s*v keeps (6)-(7) within the rate limits.

        With alpha*, theta* fixed by the position, x1_dot is linear in v, so alpha*_dot,
        theta*_dot and hence omega1, omega2 are affine in v: omega(s) = omega(0) + s (omega(v)
        - omega(0)). Flying slower instead of clipping the rates keeps the backstepping exact
        (alpha~, theta~ still decay as e^{-k t}). Returns 1 if no s in [0, 1] is feasible
        (then the rates are clipped as usual).
        """
        g, lim = self._gains, self.limits
        at_zero = backstep_rates(
            field,
            nom,
            cyl,
            speed_m_s=0.0,
            k_alpha=g.k_alpha,
            k_theta=g.k_theta,
            rho_floor_m=self.params.rho_floor_m,
        )
        lo, hi = 0.0, 1.0
        for w0, w1, cap in (
            (at_zero.omega1_rad_s, omega1, lim.max_yaw_rate_rad_s),
            (at_zero.omega2_rad_s, omega2, lim.max_pitch_rate_rad_s),
        ):
            slope = w1 - w0
            # |w0 + slope s| <= cap  <=>  (-cap - w0) <= slope s <= (cap - w0)
            if slope > 0.0:
                lo, hi = max(lo, (-cap - w0) / slope), min(hi, (cap - w0) / slope)
            elif slope < 0.0:
                lo, hi = max(lo, (cap - w0) / slope), min(hi, (-cap - w0) / slope)
            elif abs(w0) > cap:
                return 1.0
        return hi if lo <= hi else 1.0

    def _gate_heading(
        self,
        speed: float,
        cyl: CylState,
        alpha_star: float,
        theta_star: float,
        limits: set[str],
    ) -> float:
        """Reduce the speed while the path direction is far from the desired one.

        The nominal loop (21) flies at k_rho vbar whatever the heading error, so a vehicle
        facing away travels about a metre before it has turned, outside the safety argument
        (docs/paper.md §4). The alignment is the cosine of the 3D angle between (alpha, theta) and
        (alpha*, theta*); it reduces to cos(alpha~) when both pitches are 0.
        """
        mode = self.params.heading_mode
        if mode == "none":
            return speed
        align = math.cos(cyl.theta_rad) * math.cos(theta_star) * math.cos(
            cyl.alpha_rad - alpha_star
        ) + math.sin(cyl.theta_rad) * math.sin(theta_star)
        if mode == "align_scale":
            factor = align if align > 0.0 else 0.0
            if factor < 0.99:  # report only when it changes the speed noticeably
                limits.add("heading_align")
            return speed * factor
        if align < math.cos(self.params.turn_first_threshold_rad):
            limits.add("turn_first")
            return 0.0
        return speed

    def _threats(
        self, state: VehicleState, obstacles: Obstacles, h_true: FloatArray
    ) -> npt.NDArray[np.bool_]:
        """Obstacles that threaten a hovering vehicle: near, or closing in soon.

        With n = p - o_i, the surface distance is |n| - R_i and the closing speed of a
        stationary vehicle is eta_i . n / |n|.
        """
        p = self.params
        if obstacles.count == 0:
            return np.zeros(0, dtype=bool)
        r = obstacles.radius_m
        n = state.pos_ned_m - obstacles.pos_ned_m
        norm = np.sqrt(np.maximum(h_true + r * r, 0.0))
        dist = norm - r
        closing = np.einsum("ij,ij->i", obstacles.vel_ned_m_s, n) / np.maximum(norm, 1e-9)
        margin = p.reengage_margin_m
        threat: npt.NDArray[np.bool_] = (dist < margin) | (
            (closing > 0.0) & (dist - margin < closing * p.reengage_time_s)
        )
        return threat

    def _clip_yaw(self, yaw_rate: float, limits: set[str]) -> float:
        if not self._limited:
            return yaw_rate
        yaw_rate, clipped = clip_rate(yaw_rate, self.limits.max_yaw_rate_rad_s)
        if clipped:
            limits.add("max_yaw_rate_rad_s")
        return yaw_rate

    def _clip_speed(self, vel: FloatArray, limits: set[str]) -> FloatArray:
        if not self._limited:
            return vel
        ux, uy, uz = vel.tolist()
        ux, uy, uz, _, clipped = clip_speed(ux, uy, uz, self.limits.max_speed_m_s)
        if not clipped:
            return vel
        limits.add("max_speed_m_s")
        return np.array((ux, uy, uz))

    def _escape(
        self,
        state: VehicleState,
        obstacles: Obstacles,
        inside: npt.NDArray[np.bool_],
    ) -> VelocityCommand:
        """Straight away from the centres of the zones the vehicle is in.

        Direction: the sum of the unit vectors from each such centre to the vehicle (straight
        up if they cancel, e.g. exactly at a centre). Speed: ``escape_speed_m_s`` plus the
        largest speed at which one of those obstacles follows along that direction.
        """
        n = state.pos_ned_m - obstacles.pos_ned_m[inside]
        norms = np.linalg.norm(n, axis=1)
        units = n[norms > 1e-9] / norms[norms > 1e-9, None]
        direction = units.sum(axis=0) if units.shape[0] else np.zeros(3)
        dn = float(np.linalg.norm(direction))
        direction = direction / dn if dn > 1e-9 else np.array((0.0, 0.0, -1.0))
        follow = obstacles.vel_ned_m_s[inside] @ direction
        speed = self.params.escape_speed_m_s + max(0.0, float(follow.max()))
        return VelocityCommand(self._clip_speed(speed * direction, set()), 0.0)

    def _hold(
        self,
        state: VehicleState,
        obstacles: Obstacles,
        h_true: FloatArray,
        limits: set[str],
    ) -> ControlOutput:
        """A zone covers the goal: hover; evade obstacles whose surface comes within margin.

        Each threat (see `PaperParams.reengage_time_s`) pushes straight away from its centre with
        weight (margin - distance) / margin times ``escape_speed_m_s``, plus its own approach
        speed; inside a zone this is the escape. Yaw is held.
        """
        p = self.params
        r = obstacles.radius_m
        dist = np.sqrt(np.maximum(h_true + r * r, 0.0)) - r
        margin = p.reengage_margin_m
        near = self._threats(state, obstacles, h_true)
        if not near.any():
            diag = Diagnostics(
                math.nan, h_true, limits_active=frozenset(limits), phase="goal_covered"
            )
            return ControlOutput(VelocityCommand.hover(), diag)
        n = state.pos_ned_m - obstacles.pos_ned_m[near]
        norms = np.linalg.norm(n, axis=1)
        safe = np.where(norms > 1e-9, norms, 1.0)
        units = np.where((norms > 1e-9)[:, None], n / safe[:, None], np.array((0.0, 0.0, -1.0)))
        weight = np.clip((margin - dist[near]) / margin, 0.0, 1.0) if margin > 0.0 else 1.0
        approach = np.maximum(0.0, np.einsum("ij,ij->i", obstacles.vel_ned_m_s[near], units))
        vel = ((weight * p.escape_speed_m_s + approach)[:, None] * units).sum(axis=0)
        limits.add("goal_covered_evade")
        if bool((h_true <= 0.0).any()):
            limits.add("inside_zone")
        vel = self._clip_speed(vel, limits)
        diag = Diagnostics(math.nan, h_true, limits_active=frozenset(limits), phase="goal_covered")
        return ControlOutput(VelocityCommand(vel, 0.0), diag)


def _goal_rows(obstacles: Obstacles, goal: Goal, d: float) -> tuple[list[ObstacleRow], bool] | None:
    """Scalar path of `PaperLaw._prepare_obstacles`: checked goal-frame rows, goal covered.

    Performance: one pass over flat lists does the input check, the goal-frame transform
    (`goal_frame_points_list`, `goal_frame_vectors_list`), the row constants (`rows_from_lists`)
    and the covering test, with the same expressions in the same order (so the same floats):
    at m = 10 this is about 4 us cheaper than the four separate passes.
    """
    pos_f = obstacles.pos_ned_m.ravel().tolist()
    vel_f = obstacles.vel_ned_m_s.ravel().tolist()
    r_l = obstacles.radius_m.tolist()
    m = len(r_l)
    if m:
        # sum() propagates NaN/inf; bounding the total bounds every term.
        total = sum(map(abs, pos_f)) + sum(map(abs, vel_f)) + sum(r_l)
        if not (total <= MAX_ABS_INPUT * m and min(r_l) >= 0.0):
            return None
    gyaw = goal.yaw_rad
    c, s = math.cos(gyaw), math.sin(gyaw)
    ns = -s  # -s * dx parses as (-s) * dx: the same product
    gx, gy, gz = goal.pos_ned_m.tolist()
    rows: list[ObstacleRow] = []
    append = rows.append
    covered = False
    ip, iv = iter(pos_f), iter(vel_f)
    # zip over the same iterator three times groups the flat lists into (x, y, z) triples.
    for xn, yn, zn, vxn, vyn, vz, r in zip(ip, ip, ip, iv, iv, iv, r_l):  # noqa: B905
        dx, dy = xn - gx, yn - gy
        x = c * dx + s * dy
        y = ns * dx + c * dy
        z = zn - gz
        ex = c * vxn + s * vyn
        ey = ns * vxn + c * vyn
        ho = x * x + y * y + z * z - r * r
        append((x, y, z, r, ex, ey, vz, ho, x * ex + y * ey + z * vz))
        # Covering, with d = goal_clearance_min_m: h_oi <= d (2 R + d).
        if ho <= d * (2.0 * r + d):
            covered = True
    return rows, covered


def _goal_frame_xy(pos_ned_m: FloatArray, goal: Goal) -> tuple[float, float]:
    """Horizontal goal-frame coordinates (x', y') of a point (Rz(-psi_g)(p - p_g))."""
    c, s = math.cos(goal.yaw_rad), math.sin(goal.yaw_rad)
    ex = float(pos_ned_m[0]) - float(goal.pos_ned_m[0])
    ey = float(pos_ned_m[1]) - float(goal.pos_ned_m[1])
    return c * ex + s * ey, -s * ex + c * ey


def _as_arrays(obs: list[ObstacleRow] | GoalObstacles) -> GoalObstacles:
    """Goal-frame obstacles as arrays, whichever form the fast path used."""
    if isinstance(obs, GoalObstacles):
        return obs
    a = np.array(obs, dtype=np.float64).reshape(-1, 9)
    return GoalObstacles(a[:, :3].copy(), a[:, 4:7].copy(), a[:, 3].copy())


def _hover(m: int, phase: str, limits: frozenset[str]) -> ControlOutput:
    diag = Diagnostics(math.nan, np.full(m, math.nan), limits_active=limits, phase=phase)
    return ControlOutput(VelocityCommand.hover(), diag)
