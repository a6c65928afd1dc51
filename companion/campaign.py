"""Seeded random safety campaigns: many scenarios, several laws, two plant models (pure).

The scenario distribution is the reference one of docs/paper.md §7:

    * goal at the NED origin with a random goal yaw; start 6-12 m away in a random azimuth and
      an elevation within +-20 degrees, random heading, from hover (zero velocity);
    * 1-5 spheres, R uniform in [0.3, 1] m, each placed to cross the obstacle-free straight path:
      a crossing point at 25-80 % of the path (laterally offset by up to R/2) that the obstacle
      reaches when a vehicle at the nominal 1.5 m/s would be there;
    * motion uniformly static, straight line (direction random, perpendicular to the path) or
      horizontal circle (radius 1-3 m, either sense), speed uniform in [0.1, 0.6] m/s;
    * rejection: at t = 0 the start is at least 0.5 m outside every zone, the goal at least
      0.3 m outside every zone, and at least 0.5 m outside every static zone (so every
      scenario has a free goal at some time; moving zones may still sweep over the goal).

Scenario ``i`` of seed ``s`` is drawn from its own generator ``default_rng([s, i])``, so it is
the same whatever ``n`` is and whichever worker runs it.

The keep-in family (`generate_keep_in_scenario`, generator ``default_rng([s, i, 1])``) adds a
floor and a fence and pushes toward both:

    * a minimum height of 1 m above home; start and goal 1.5-2.5 m up, 6-12 m apart
      horizontally, from hover;
    * a geofence along the path with equal odds a corridor box (side walls parallel to the
      path, 0.5-1.2 m from it) or the wall of a wide vertical cylinder 0.5-1.2 m beside its
      ends, either 2-3.5 m above the path's higher end (`_fence`);
    * 1-5 spheres timed to cross the path as in the standard family, each with equal odds
      centred 0.2-0.9 R *above* it (its barrier pushes the vehicle down, toward the floor) or
      0.2-0.9 R beside it (toward the fence); motion static, straight line perpendicular to
      the path and sinking at up to 0.3 m/s, or horizontal circle;
    * "violation" = the vehicle was below the minimum height, or outside the fence, at any
      integration step.
"""

from __future__ import annotations

import math
import statistics
from collections.abc import Callable, Iterable, Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np

from companion.control.base import ControlLaw, VehicleLimits
from companion.control.keepin import KeepIn, Plane
from companion.control.registry import build_law
from companion.control.safety import SafetyParams, set_filter_tau
from companion.escape import escape_oracle
from companion.ident import ResponseModel
from companion.scenario import Circle, Linear, Motion, ScriptedObstacle, Static, obstacles_at
from companion.sim import KinematicPlant, LaggedPlant, Plant, SimConfig, SimSummary, simulate
from companion.types import ControlOutput, FloatArray, Goal, Obstacles, VehicleState, vec3

NOMINAL_SPEED_M_S = 1.5  # for timing the crossings; between the 2 m/s cruise and the slow end
CAMPAIGN_LIMITS = VehicleLimits(
    max_speed_m_s=3.0,
    max_accel_m_s2=3.0,
    max_yaw_rate_rad_s=1.5,
    max_pitch_rate_rad_s=1.5,
    tau_s=0.4,
)
PLANTS: dict[str, Plant] = {
    "kinematic": KinematicPlant(),
    "lagged": LaggedPlant.from_limits(CAMPAIGN_LIMITS),
    # Robustness check: a slower, weaker autopilot than the filter assumes (tau 0.4 s, 3 m/s^2).
    "lagged_slow": LaggedPlant(
        tau_s=0.6, max_accel_m_s2=2.0, max_speed_m_s=3.0, max_yaw_rate_rad_s=1.5
    ),
    # Issue 17: autopilots slower horizontally than the filter's 0.4 s, with a command delay
    # (PX4 SIH ~1-1.5 s, ArduCopter ~0.5 s and ~0.15-0.2 s delay), vertical 0.3 s.
    **{
        f"tau{round(10 * tau):02d}_d015": LaggedPlant(
            tau_s=tau,
            max_accel_m_s2=3.0,
            max_speed_m_s=3.0,
            max_yaw_rate_rad_s=1.5,
            tau_v_s=0.3,
            delay_s=0.15,
        )
        for tau in (0.4, 1.0, 1.5)
    },
}


@dataclass(frozen=True, slots=True)
class Scenario:
    """One random scenario.

    Attributes:
        seed: Campaign seed.
        index: Index within the campaign.
        start: Initial vehicle state (hover).
        goal: Goal position and yaw.
        obstacles: Scripted obstacles.
        keep_in: Keep-in limits (groups ``floor``, ``fence``), None in the standard family.
    """

    seed: int
    index: int
    start: VehicleState
    goal: Goal
    obstacles: tuple[ScriptedObstacle, ...]
    keep_in: KeepIn | None = None


def _unit(rng: np.random.Generator) -> np.ndarray[tuple[int], np.dtype[np.float64]]:
    while True:
        v = rng.normal(size=3)
        n = float(np.linalg.norm(v))
        if n > 1e-6:
            return np.asarray(v / n, dtype=np.float64)


def _motion(
    rng: np.random.Generator,
    kind: str,
    crossing: np.ndarray[tuple[int], np.dtype[np.float64]],
    path_dir: np.ndarray[tuple[int], np.dtype[np.float64]],
    t_cross_s: float,
    *,
    max_speed_m_s: float = 0.6,
) -> Motion:
    c = crossing
    if kind == "static":
        return Static((float(c[0]), float(c[1]), float(c[2])))
    speed = float(rng.uniform(0.1, max_speed_m_s))
    if kind == "line":
        d = _unit(rng)
        d = d - float(d @ path_dir) * path_dir
        norm = float(np.linalg.norm(d))
        d = d / norm if norm > 1e-6 else np.array([-path_dir[1], path_dir[0], 0.0])
        vel = d * speed
        s0 = c - vel * t_cross_s
        return Linear(
            (float(s0[0]), float(s0[1]), float(s0[2])),
            (float(vel[0]), float(vel[1]), float(vel[2])),
        )
    radius = float(rng.uniform(1.0, 3.0))
    phi = float(rng.uniform(-math.pi, math.pi))
    centre = (c[0] - radius * math.cos(phi), c[1] - radius * math.sin(phi), c[2])
    signed = speed if rng.random() < 0.5 else -speed
    omega = signed / radius
    return Circle(
        (float(centre[0]), float(centre[1]), float(centre[2])),
        radius,
        signed,
        phi - omega * t_cross_s,
    )


def _clear_at_start(
    motion: Motion,
    radius: float,
    kind: str,
    start: np.ndarray[tuple[int], np.dtype[np.float64]],
    goal: np.ndarray[tuple[int], np.dtype[np.float64]],
) -> bool:
    """The rejection test: at t = 0 the start 0.5 m and the goal 0.3 m (static: 0.5 m) clear."""
    o0, _ = motion.state_at(0.0)
    start_clear = float(np.linalg.norm(start - o0)) - radius
    goal_clear = float(np.linalg.norm(goal - o0)) - radius
    return start_clear >= 0.5 and goal_clear >= (0.5 if kind == "static" else 0.3)


#: Fastest obstacle of the standard family, m/s.
STANDARD_MAX_OBSTACLE_SPEED_M_S = 0.6
STRESS_STREAM = 2  # third word of the stress family's generator seed
#: Fastest obstacle of the stress family: the vehicle's own speed limit.
STRESS_MAX_OBSTACLE_SPEED_M_S = CAMPAIGN_LIMITS.max_speed_m_s


def generate_scenario(seed: int, index: int) -> Scenario:
    """Draw scenario ``index`` of campaign ``seed`` (see the module docstring)."""
    return _draw(np.random.default_rng([seed, index]), seed, index, STANDARD_MAX_OBSTACLE_SPEED_M_S)


def generate_stress_scenario(seed: int, index: int) -> Scenario:
    """Draw scenario ``index`` of the fast-obstacle stress family of campaign ``seed``.

    The standard family's distribution with obstacle speeds uniform in [0.1, 3] m/s (up to the
    vehicle's own maximum speed), from its own generator ``default_rng([seed, index, 2])``.
    """
    rng = np.random.default_rng([seed, index, STRESS_STREAM])
    return _draw(rng, seed, index, STRESS_MAX_OBSTACLE_SPEED_M_S)


def generate_stress(n: int, seed: int) -> list[Scenario]:
    """The first ``n`` scenarios of the stress family of campaign ``seed``."""
    return [generate_stress_scenario(seed, i) for i in range(n)]


def _draw(rng: np.random.Generator, seed: int, index: int, max_speed_m_s: float) -> Scenario:
    """The standard family's draw, with obstacle speeds up to ``max_speed_m_s``."""
    goal = Goal(vec3(0.0, 0.0, 0.0), float(rng.uniform(-math.pi, math.pi)))
    dist = float(rng.uniform(6.0, 12.0))
    az = float(rng.uniform(-math.pi, math.pi))
    el = float(rng.uniform(-math.radians(20.0), math.radians(20.0)))
    path_dir = np.array([math.cos(el) * math.cos(az), math.cos(el) * math.sin(az), -math.sin(el)])
    start_pos = goal.pos_ned_m - dist * path_dir
    start = VehicleState(start_pos, np.zeros(3), float(rng.uniform(-math.pi, math.pi)))
    m = int(rng.integers(1, 6))
    obstacles: list[ScriptedObstacle] = []
    for i in range(m):
        for _ in range(100):
            radius = float(rng.uniform(0.3, 1.0))
            frac = float(rng.uniform(0.25, 0.8))
            lateral = _unit(rng)
            lateral = lateral - float(lateral @ path_dir) * path_dir
            crossing = (
                start_pos + frac * dist * path_dir + lateral * float(rng.uniform(0.0, 0.5 * radius))
            )
            kind = ("static", "line", "circle")[int(rng.integers(0, 3))]
            t_cross = frac * dist / NOMINAL_SPEED_M_S
            motion = _motion(rng, kind, crossing, path_dir, t_cross, max_speed_m_s=max_speed_m_s)
            if _clear_at_start(motion, radius, kind, start_pos, goal.pos_ned_m):
                obstacles.append(ScriptedObstacle(f"o{i}", radius, motion))
                break
    return Scenario(seed, index, start, goal, tuple(obstacles))


KEEP_IN_STREAM = 1  # third word of the keep-in family's generator seed
MIN_HEIGHT_M = 1.0  # the keep-in family's vehicle.min_height_m


def _fence(
    rng: np.random.Generator,
    start: np.ndarray[tuple[int], np.dtype[np.float64]],
    goal: np.ndarray[tuple[int], np.dtype[np.float64]],
) -> KeepIn:
    """A fence along the path: a corridor box or the wall of a wide cylinder beside it.

    The box's side walls run parallel to the path, 0.5-1.2 m from it (each side its own), its
    ends 1-2 m beyond start and goal. The cylinder (radius 20-40 m) has the path inside and its
    wall 0.5-1.2 m beside the path's ends, ~1 m more at its middle. Both reach 2-3.5 m above
    the path's higher end.
    """
    top_m = max(-float(start[2]), -float(goal[2])) + float(rng.uniform(2.0, 3.5))
    ceiling = KeepIn((Plane(0.0, 0.0, 1.0, top_m, "fence"),))  # height <= top
    along = goal[:2] - start[:2]
    length = float(np.linalg.norm(along))
    ax, ay = float(along[0]) / length, float(along[1]) / length
    side = (-ay, ax)
    if rng.random() < 0.5:
        left, right = (float(v) for v in rng.uniform(0.5, 1.2, size=2))
        back, ahead = (float(v) for v in rng.uniform(1.0, 2.0, size=2))
        sx, sy = float(start[0]), float(start[1])
        s_side = side[0] * sx + side[1] * sy
        s_along = ax * sx + ay * sy
        walls = (
            Plane(side[0], side[1], 0.0, left - s_side, "fence"),  # side.p >= s_side - left
            Plane(-side[0], -side[1], 0.0, s_side + right, "fence"),
            Plane(ax, ay, 0.0, back - s_along, "fence"),  # no further back than `back`
            Plane(-ax, -ay, 0.0, s_along + length + ahead, "fence"),
        )
        return KeepIn(walls) & ceiling
    radius = float(rng.uniform(20.0, 40.0))
    gap = float(rng.uniform(0.5, 1.2))
    offset = math.sqrt((radius - gap) ** 2 - (0.5 * length) ** 2)
    sign = 1.0 if rng.random() < 0.5 else -1.0
    mid = 0.5 * (start[:2] + goal[:2])
    centre = (float(mid[0]) + sign * side[0] * offset, float(mid[1]) + sign * side[1] * offset)
    return KeepIn.vertical_cylinder(centre, radius, -1.0, top_m)


def generate_keep_in_scenario(seed: int, index: int) -> Scenario:
    """Draw scenario ``index`` of the keep-in family (see the module docstring)."""
    rng = np.random.default_rng([seed, index, KEEP_IN_STREAM])
    goal = Goal(
        vec3(0.0, 0.0, -float(rng.uniform(1.5, 2.5))), float(rng.uniform(-math.pi, math.pi))
    )
    dist = float(rng.uniform(6.0, 12.0))
    az = float(rng.uniform(-math.pi, math.pi))
    start_pos = vec3(-dist * math.cos(az), -dist * math.sin(az), -float(rng.uniform(1.5, 2.5)))
    start = VehicleState(start_pos, np.zeros(3), float(rng.uniform(-math.pi, math.pi)))
    keep_in = KeepIn.floor(MIN_HEIGHT_M) & _fence(rng, start_pos, goal.pos_ned_m)
    path = goal.pos_ned_m - start_pos
    length = float(np.linalg.norm(path))
    path_dir = path / length
    side_dir = np.array([-path_dir[1], path_dir[0], 0.0])
    side_dir /= float(np.linalg.norm(side_dir))
    m = int(rng.integers(1, 6))
    obstacles: list[ScriptedObstacle] = []
    for i in range(m):
        for _ in range(100):
            radius = float(rng.uniform(0.3, 1.0))
            frac = float(rng.uniform(0.25, 0.8))
            if rng.random() < 0.5:  # above the path: its barrier pushes down, to the floor
                up = float(rng.uniform(0.2, 0.9)) * radius
                lateral = float(rng.uniform(-0.3, 0.3)) * radius
            else:  # beside it: pushes sideways, to the fence
                up = float(rng.uniform(-0.2, 0.2)) * radius
                lateral = float(rng.choice((-1.0, 1.0)) * rng.uniform(0.2, 0.9)) * radius
            crossing = start_pos + frac * path + lateral * side_dir - np.array([0.0, 0.0, up])
            kind = ("static", "line", "circle")[int(rng.integers(0, 3))]
            t_cross = frac * length / NOMINAL_SPEED_M_S
            motion = _motion(rng, kind, crossing, path_dir, t_cross)
            if kind == "line":
                assert isinstance(motion, Linear)
                sink = float(rng.uniform(0.0, 0.3))  # m/s down, crossing at the same point
                vel = np.array(motion.vel_ned_m_s) + np.array([0.0, 0.0, sink])
                s0 = crossing - vel * t_cross
                motion = Linear(
                    (float(s0[0]), float(s0[1]), float(s0[2])),
                    (float(vel[0]), float(vel[1]), float(vel[2])),
                )
            if _clear_at_start(motion, radius, kind, start_pos, goal.pos_ned_m):
                obstacles.append(ScriptedObstacle(f"o{i}", radius, motion))
                break
    return Scenario(seed, index, start, goal, tuple(obstacles), keep_in)


def generate_keep_in(n: int, seed: int) -> list[Scenario]:
    """The first ``n`` scenarios of the keep-in family of campaign ``seed``."""
    return [generate_keep_in_scenario(seed, i) for i in range(n)]


def obstacles_now(scenario: Scenario, t_s: float) -> Obstacles:
    """The scenario's obstacles at time ``t_s`` (what a law sees at that instant)."""
    return obstacles_at(scenario.obstacles, t_s)


def generate(n: int, seed: int) -> list[Scenario]:
    """The first ``n`` scenarios of campaign ``seed``."""
    return [generate_scenario(seed, i) for i in range(n)]


@dataclass(frozen=True, slots=True)
class Outcome:
    """Result of one (scenario, law, plant) run.

    Attributes:
        law: Law name.
        plant: Plant name.
        index: Scenario index.
        summary: What the simulated vehicle did.
        step_times: Compute time of each control step, s, as float32 bytes (`step_seconds`);
            empty unless the run was timed.
        max_obstacle_speed_m_s: The scenario's fastest obstacle at t = 0 (nan if unset).
        avoidable: For a run that collided and was classified, whether the escape oracle
            found an escape (`companion.escape`); None otherwise.
    """

    law: str
    plant: str
    index: int
    summary: SimSummary
    step_times: bytes = b""
    max_obstacle_speed_m_s: float = math.nan
    avoidable: bool | None = None

    def step_seconds(self) -> FloatArray:
        """The per-step compute times, s (empty unless timed)."""
        return np.frombuffer(self.step_times, dtype=np.float32).astype(np.float64)


@dataclass(frozen=True, slots=True)
class Stats:
    """Aggregate of one (law, plant) cell.

    Attributes:
        law: Law name (see `companion.control.registry`).
        plant: Plant name.
        n: Scenarios run.
        collided: Scenarios with at least one zone entered.
        contacts: Zones entered, summed over scenarios.
        reached: Scenarios that met the arrival condition.
        min_clearance_m: Smallest clearance over all scenarios.
        p05_clearance_m: 5th percentile of the per-scenario minimum clearance.
        median_time_to_goal_s: Median over reached scenarios (nan if none).
        failed_indices: Scenario indices that collided, crossed a keep-in limit or did not
            reach (for replays).
        floor_violations: Scenarios in which the vehicle went below the minimum height.
        fence_violations: Scenarios in which the vehicle left the fence.
        min_floor_margin_m: Lowest height above the minimum height over all scenarios (nan
            without keep-in limits); likewise ``min_fence_margin_m`` inside the fence.
    """

    law: str
    plant: str
    n: int
    collided: int
    contacts: int
    reached: int
    min_clearance_m: float
    p05_clearance_m: float
    median_time_to_goal_s: float
    failed_indices: tuple[int, ...]
    floor_violations: int = 0
    fence_violations: int = 0
    min_floor_margin_m: float = math.nan
    min_fence_margin_m: float = math.nan


#: A campaign-only name: the default law without its keep-in terms, flown among the same limits
#: (which the simulation still measures). Shows what the keep-in rows of the filter do.
NO_KEEP_IN = "default_no_keep_in"
IDENTIFYING = "default_ident"
"""The default law flying with identification (`companion.ident`), as the daemon does."""
TOLD_TRUTH = "default_truth"
"""The default law told the plant's horizontal tau and its delay (the best case)."""
#: Campaign-only variants of the default's obstacle prediction, to measure what it does
#: (arrival, collisions, compute) side by side with the default in one run. All of them fly
#: without the evasion backup (`companion.control.evade`), as the defaults they were did, so
#: each shows its own mechanism; ``default_no_evade`` is today's default without it.
PREDICTION_VARIANTS: dict[str, SafetyParams] = {
    # Constant-velocity obstacles: the default before its acceleration estimate.
    "default_cv": SafetyParams(obstacle_accel_max_m_s2=0.0, evade=False),
    # The estimate used as it is, without the turn factor (`kernel.turn_factor`).
    "default_raw": SafetyParams(obstacle_accel_horizon_s=0.0, evade=False),
    # The turn factor on a fixed T = 1.3 s, without the time to contact
    # (`kernel.contact_horizon`).
    "default_fixed_t": SafetyParams(
        obstacle_accel_horizon_s=1.3,
        obstacle_accel_contact_horizon=False,
        evade=False,
    ),
    # The default without the evasion backup: the default before it.
    "default_no_evade": SafetyParams(evade=False),
}


def sim_config(
    plant: str, max_duration_s: float = 45.0, keep_in: KeepIn | None = None
) -> SimConfig:
    """The campaign's simulation settings for a plant name: 50 Hz, no series recorded."""
    return SimConfig(
        plant=PLANTS[plant], max_duration_s=max_duration_s, record=False, keep_in=keep_in
    )


class _Timed:
    """Wrap a law: record the duration of each `step` on an injected clock."""

    def __init__(self, inner: ControlLaw[Any], clock: Callable[[], float]) -> None:
        self.inner = inner
        self.name = inner.name
        self.clock = clock
        self.times: list[float] = []

    def initial_memory(self, state: VehicleState, goal: Goal) -> Any:
        return self.inner.initial_memory(state, goal)

    def step(
        self, memory: Any, state: VehicleState, obstacles: Obstacles, goal: Goal, dt_s: float
    ) -> tuple[ControlOutput, Any]:
        t0 = self.clock()
        out = self.inner.step(memory, state, obstacles, goal, dt_s)
        self.times.append(self.clock() - t0)
        return out


def max_obstacle_speed(scenario: Scenario) -> float:
    """The speed of the scenario's fastest obstacle at t = 0, m/s (0 without obstacles)."""
    speeds = [float(np.linalg.norm(o.motion.state_at(0.0)[1])) for o in scenario.obstacles]
    return max(speeds, default=0.0)


def run_one(
    scenario: Scenario,
    law: str,
    plant: str,
    max_duration_s: float = 45.0,
    *,
    clock: Callable[[], float] | None = None,
    classify: bool = False,
) -> Outcome:
    """Fly one scenario with a fresh law on one plant (picklable for process pools).

    The default law gets the scenario's keep-in limits; `NO_KEEP_IN` is the default law
    without them; the other laws have no filter to enforce them.

    Args:
        scenario: What to fly.
        law: A name of `registry.available_laws`, `registry.baseline_laws`, `NO_KEEP_IN`,
            `IDENTIFYING`, `TOLD_TRUTH` or `PREDICTION_VARIANTS`.
        plant: A name of `PLANTS`.
        max_duration_s: Flight budget.
        clock: If given (e.g. ``time.perf_counter``), each control step is timed on it.
        classify: Run the escape oracle on a collision (`Outcome.avoidable`).
    """
    response: ResponseModel | None = None
    if law == NO_KEEP_IN:
        control: ControlLaw[Any] = build_law("default", CAMPAIGN_LIMITS)
    elif law in (IDENTIFYING, TOLD_TRUTH):
        control = build_law("default", CAMPAIGN_LIMITS, keep_in=scenario.keep_in)
        model = PLANTS[plant]
        if law == IDENTIFYING:
            response = ResponseModel(CAMPAIGN_LIMITS.tau_s)
        elif isinstance(model, LaggedPlant):
            response = ResponseModel.known(model.tau_s, model.delay_s, tau_v_s=model.tau_v_s)
            set_filter_tau(control, model.tau_s)
    elif law in PREDICTION_VARIANTS:
        safety = PREDICTION_VARIANTS[law]
        control = build_law("default", CAMPAIGN_LIMITS, safety=safety, keep_in=scenario.keep_in)
    else:
        control = build_law(law, CAMPAIGN_LIMITS, keep_in=scenario.keep_in)
    timed = _Timed(control, clock) if clock is not None else None
    result = simulate(
        timed or control,
        scenario.start,
        scenario.goal,
        scenario.obstacles,
        sim_config(plant, max_duration_s, scenario.keep_in),
        response=response,
    )
    avoidable = None
    if classify and result.summary.collisions > 0:
        avoidable = is_avoidable(scenario, plant, max_duration_s)
    return Outcome(
        law,
        plant,
        scenario.index,
        result.summary,
        step_times=b"" if timed is None else np.array(timed.times, np.float32).tobytes(),
        max_obstacle_speed_m_s=max_obstacle_speed(scenario),
        avoidable=avoidable,
    )


def is_avoidable(scenario: Scenario, plant: str, horizon_s: float = 45.0) -> bool:
    """The escape oracle's verdict for a scenario on a plant (`companion.escape`)."""
    verdict = escape_oracle(
        scenario.start,
        scenario.obstacles,
        PLANTS[plant],
        max_speed_m_s=CAMPAIGN_LIMITS.max_speed_m_s,
        horizon_s=horizon_s,
    )
    return verdict.avoidable


def run(
    scenarios: Sequence[Scenario],
    cells: Iterable[tuple[str, str]],
    progress: Callable[[Outcome], None] | None = None,
) -> list[Outcome]:
    """Run every scenario for every (law, plant) cell, serially.

    Args:
        scenarios: From `generate`.
        cells: (law name, plant name) pairs.
        progress: Called after each run (e.g. to advance a progress bar).
    """
    outcomes: list[Outcome] = []
    for law, plant in cells:
        for sc in scenarios:
            out = run_one(sc, law, plant)
            outcomes.append(out)
            if progress is not None:
                progress(out)
    return outcomes


def aggregate(outcomes: Iterable[Outcome]) -> list[Stats]:
    """Group outcomes by (law, plant), in first-seen order."""
    groups: dict[tuple[str, str], list[Outcome]] = {}
    for o in outcomes:
        groups.setdefault((o.law, o.plant), []).append(o)
    stats: list[Stats] = []
    for (law, plant), outs in groups.items():
        clear = sorted(o.summary.min_clearance_m for o in outs)
        times = [o.summary.time_to_goal_s for o in outs if o.summary.time_to_goal_s is not None]
        floor = [o.summary.keep_in_violated("floor") for o in outs]
        fence = [o.summary.keep_in_violated("fence") for o in outs]
        failed = tuple(
            sorted(
                o.index
                for o, below, out in zip(outs, floor, fence, strict=True)
                if o.summary.collisions > 0 or not o.summary.reached or below or out
            )
        )
        margins = [dict(o.summary.keep_in_min_m) for o in outs]
        stats.append(
            Stats(
                law=law,
                plant=plant,
                n=len(outs),
                collided=sum(1 for o in outs if o.summary.collisions > 0),
                contacts=sum(o.summary.collisions for o in outs),
                reached=sum(1 for o in outs if o.summary.reached),
                min_clearance_m=clear[0],
                p05_clearance_m=clear[int(0.05 * (len(clear) - 1))],
                median_time_to_goal_s=statistics.median(times) if times else math.nan,
                failed_indices=failed,
                floor_violations=sum(floor),
                fence_violations=sum(fence),
                min_floor_margin_m=min(
                    (d["floor"] for d in margins if "floor" in d), default=math.nan
                ),
                min_fence_margin_m=min(
                    (d["fence"] for d in margins if "fence" in d), default=math.nan
                ),
            )
        )
    return stats


@dataclass(frozen=True, slots=True)
class MethodStats:
    """One row of the methods table: a (law, plant) cell.

    Attributes:
        law: Law name.
        plant: Plant name.
        n: Scenarios run.
        reached: Scenarios that met the arrival condition.
        collided: Scenarios with a zone entered.
        stuck: Scenarios not reached within the budget (with or without a collision).
        avoidable: Collisions the escape oracle classified avoidable (None: not classified).
        median_time_s: Median time to goal over reached scenarios (nan if none); likewise
            ``p95_time_s``.
        min_clearance_m: Smallest clearance over all scenarios.
        p05_clearance_m: 5th percentile of the per-scenario minimum clearance.
        step_median_s: Median compute time per control step over every step (nan if untimed);
            likewise ``step_p99_s``.
        step_ratio: ``step_median_s`` over the reference law's on the same plant, same run.
    """

    law: str
    plant: str
    n: int
    reached: int
    collided: int
    stuck: int
    avoidable: int | None
    median_time_s: float
    p95_time_s: float
    min_clearance_m: float
    p05_clearance_m: float
    step_median_s: float
    step_p99_s: float
    step_ratio: float


def _quantile(sorted_values: Sequence[float], q: float) -> float:
    """The campaign's percentile: the element at index floor(q (n - 1)) (nan if empty)."""
    if not sorted_values:
        return math.nan
    return float(sorted_values[int(q * (len(sorted_values) - 1))])


def method_stats(outcomes: Iterable[Outcome], reference: str = "default") -> list[MethodStats]:
    """Group outcomes by (law, plant), in first-seen order, with the compute ratio to ``reference``.

    Args:
        outcomes: From `run_one` (timed with ``clock`` for the compute columns, classified
            with ``classify`` for ``avoidable``).
        reference: The law whose median step time is the ratio's denominator.
    """
    groups: dict[tuple[str, str], list[Outcome]] = {}
    for o in outcomes:
        groups.setdefault((o.law, o.plant), []).append(o)
    medians: dict[tuple[str, str], tuple[float, float]] = {}
    for key, outs in groups.items():
        steps = np.concatenate([o.step_seconds() for o in outs]) if outs else np.zeros(0)
        if steps.size:
            medians[key] = (float(np.median(steps)), float(np.quantile(steps, 0.99)))
        else:
            medians[key] = (math.nan, math.nan)
    rows: list[MethodStats] = []
    for (law, plant), outs in groups.items():
        times = sorted(
            o.summary.time_to_goal_s for o in outs if o.summary.time_to_goal_s is not None
        )
        clear = sorted(o.summary.min_clearance_m for o in outs)
        collided = [o for o in outs if o.summary.collisions > 0]
        classified = [o.avoidable for o in collided]
        med, p99 = medians[(law, plant)]
        ref = medians.get((reference, plant), (math.nan, math.nan))[0]
        rows.append(
            MethodStats(
                law=law,
                plant=plant,
                n=len(outs),
                reached=sum(o.summary.reached for o in outs),
                collided=len(collided),
                stuck=sum(not o.summary.reached for o in outs),
                avoidable=(
                    None if any(c is None for c in classified) else sum(bool(c) for c in classified)
                ),
                median_time_s=statistics.median(times) if times else math.nan,
                p95_time_s=_quantile(times, 0.95),
                min_clearance_m=clear[0] if clear else math.nan,
                p05_clearance_m=_quantile(clear, 0.05),
                step_median_s=med,
                step_p99_s=p99,
                step_ratio=med / ref if ref > 0.0 else math.nan,
            )
        )
    return rows


# -- saved scenarios ----------------------------------------------------------------------------

SCENARIO_FORMAT = 1


def _motion_to_dict(motion: Motion) -> dict[str, Any]:
    if isinstance(motion, Static):
        return {"type": "static", "pos_ned_m": list(motion.pos_ned_m)}
    if isinstance(motion, Linear):
        return {
            "type": "linear",
            "start_ned_m": list(motion.start_ned_m),
            "vel_ned_m_s": list(motion.vel_ned_m_s),
        }
    if isinstance(motion, Circle):
        return {
            "type": "circle",
            "center_ned_m": list(motion.center_ned_m),
            "radius_m": motion.radius_m,
            "speed_m_s": motion.speed_m_s,
            "phase_rad": motion.phase_rad,
        }
    raise ValueError(f"campaign scenarios have static, linear or circle motion, not {motion!r}")


def _triple(values: Any) -> tuple[float, float, float]:
    x, y, z = (float(v) for v in values)
    return x, y, z


def _motion_from_dict(d: dict[str, Any]) -> Motion:
    kind = d["type"]
    if kind == "static":
        return Static(_triple(d["pos_ned_m"]))
    if kind == "linear":
        return Linear(_triple(d["start_ned_m"]), _triple(d["vel_ned_m_s"]))
    if kind == "circle":
        return Circle(
            _triple(d["center_ned_m"]),
            float(d["radius_m"]),
            float(d["speed_m_s"]),
            float(d["phase_rad"]),
        )
    raise ValueError(f"unknown motion type {kind!r}")


def scenario_to_dict(scenario: Scenario) -> dict[str, Any]:
    """A JSON-ready copy of a standard or stress scenario (floats exact: JSON keeps repr).

    Raises:
        ValueError: For a keep-in scenario (its limits are regenerated from seed and index).
    """
    if scenario.keep_in is not None:
        raise ValueError("keep-in scenarios are replayed from their seed and index")
    st, goal = scenario.start, scenario.goal
    return {
        "format": SCENARIO_FORMAT,
        "seed": scenario.seed,
        "index": scenario.index,
        "start": {
            "pos_ned_m": st.pos_ned_m.tolist(),
            "vel_ned_m_s": st.vel_ned_m_s.tolist(),
            "yaw_rad": float(st.yaw_rad),
        },
        "goal": {"pos_ned_m": goal.pos_ned_m.tolist(), "yaw_rad": float(goal.yaw_rad)},
        "obstacles": [
            {"id": o.id, "radius_m": o.radius_m, "motion": _motion_to_dict(o.motion)}
            for o in scenario.obstacles
        ],
    }


def scenario_from_dict(d: dict[str, Any]) -> Scenario:
    """The scenario `scenario_to_dict` wrote, bit for bit.

    Raises:
        ValueError: An unknown format or motion type.
        KeyError: A missing field.
    """
    if d.get("format") != SCENARIO_FORMAT:
        raise ValueError(f"unknown scenario format {d.get('format')!r}")
    st, goal = d["start"], d["goal"]
    return Scenario(
        seed=int(d["seed"]),
        index=int(d["index"]),
        start=VehicleState(
            np.array(_triple(st["pos_ned_m"])),
            np.array(_triple(st["vel_ned_m_s"])),
            float(st["yaw_rad"]),
        ),
        goal=Goal(np.array(_triple(goal["pos_ned_m"])), float(goal["yaw_rad"])),
        obstacles=tuple(
            ScriptedObstacle(str(o["id"]), float(o["radius_m"]), _motion_from_dict(o["motion"]))
            for o in d["obstacles"]
        ),
    )
