"""Safety layer: lag-aware second-order CBF correction and command limits, behind any law.

Why: a kinematic law (any velocity command is met instantly) flown on a real autopilot, whose
velocity follows the setpoint with a time constant of ~0.4 s and bounded acceleration, keeps full
speed until the log barrier dominates (0.1-0.3 m from the zone) and then cannot turn in time
(858/2000 collisions for the bare holonomic law, docs/paper.md §7). This filter accounts for
the lag.

State / inputs / outputs / parameters:
    memory:  the inner law's memory, passed through unchanged (the filter itself is stateless).
    inputs:  VehicleState (the *measured* velocity matters here), Obstacles, Goal, dt_s.
    outputs: the inner law's ControlOutput with the command corrected and limited; the names of
             the corrections that changed it are added to Diagnostics.limits_active.
    params:  `SafetyParams` (g1, g2, sweeps, optional tau override, optional accel clip) and
             `VehicleLimits` (speed, yaw rate, acceleration, tau).

For each obstacle i, with n = p - o_i, w = vel - eta_i, h = |n|^2 - R_i^2 and the assumed
autopilot response d(vel)/dt = (u - vel)/tau (obstacle acceleration neglected):
    psi1 = dh/dt + g1 h = 2 n.w + g1 h
    d(psi1)/dt + g2 psi1 = 2|w|^2 + 2 n.(u - vel)/tau + 2 (g1 + g2) n.w + g1 g2 h >= 0
which is the half-space  n.u >= b,  b = n.vel - tau (|w|^2 + (g1 + g2) n.w + g1 g2 h / 2).
The half-spaces are met by cyclic projection (each violated one in turn moves u the shortest way
onto its boundary; a few sweeps), then the speed is clipped. The CBF keeps psi1 >= 0 and hence
h >= 0 for the modelled plant; it is an empirical result on one scenario distribution (0/2000 in
docs/paper.md §7), not a proof for the saturated plant.

The rows, the projection and the clips are `companion.control.kernel`'s: `DefaultLaw` runs them
inside the kernel after the holonomic law (one call per tick); `SafetyFilter` runs the same
functions in Python after any other law.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, replace
from typing import Any, Generic, TypeVar

import numpy as np

from companion.control import evade, kernel
from companion.control.base import MAX_ABS_INPUT, ControlLaw, VehicleLimits, check_params
from companion.control.holonomic import (
    EVADE,
    LIMIT_SETS,
    HolonomicMemory,
    HolonomicParams,
    KernelLaw,
    check_shapes,
    hover_output,
)
from companion.control.keepin import KeepIn
from companion.types import (
    ControlOutput,
    Diagnostics,
    FloatArray,
    Goal,
    Obstacles,
    VehicleState,
    VelocityCommand,
)

M = TypeVar("M")


@dataclass(frozen=True, slots=True)
class SafetyParams:
    """Parameters of `SafetyFilter`.

    Attributes:
        g1_per_s: Class-K gain of the first barrier condition psi1 = dh/dt + g1 h.
        g2_per_s: Gain of the second condition d(psi1)/dt + g2 psi1 >= 0.
        sweeps: Cyclic-projection sweeps over the half-spaces (stops early when all hold).
        keep_in_sweeps: The same with keep-in limits (the keep-in rows are projected first, the
            obstacles last, so a zone wins a conflict and a limit gives up some of its margin).
            A floor under an obstacle that sinks onto the vehicle is a narrow wedge of commands,
            crossed by cyclic projection in small steps. In the 2000-scenario keep-in campaign
            (seed 1) 20 sweeps left 1 kinematic run in a zone (1 cm), 50 none; the extra sweeps
            cost only while a pass still moves the command.
        keep_in_margin_m: How far inside its keep-in limits (minimum height, geofence) the
            filter keeps the vehicle, so that the daemon's failsafes at the limits themselves
            are never reached in nominal flight: the barrier's approach is asymptotic for the
            modelled response, and a real one overshoots a little.
        obstacle_accel_max_m_s2: Clip of the obstacles' estimated acceleration (`DefaultLaw`
            only); 0 turns the estimate off (constant-velocity obstacles, as before). The rows
            predict each obstacle's motion to second order: without it, an obstacle circling
            at 2-3 m/s (centripetal 2-8 m/s^2) out-turns the constant-velocity prediction
            (9/500 lagged collisions on the stress campaign).
        obstacle_accel_filter_s: Time constant of the first-order filter on the velocity
            differences that estimate it (tracks update slower than the loop: their velocity
            steps become the average acceleration over this time, not a spike).
        obstacle_accel_horizon_s: Horizon T over which the rows' second-order prediction is
            made to agree with a turning obstacle (`kernel.turn_factor`); 0 uses the estimate
            as it is.
            The constant-acceleration prediction of an obstacle turning at rate w drifts off
            its circle after a fraction of a turn (at 2-3 m/s on a 1-2 m circle, w ~ 2 rad/s),
            and the rows then hold the vehicle 1-2 m off a sphere circling near the goal for
            the whole flight (9/500 lagged and 3/500 kinematic stress scenarios not reached
            with T = 0). With T = 2.0 s on the time to contact (below): 500/500 reached and 0
            collisions on both plants (stress seeds 0-2 in the README).
        obstacle_accel_contact_horizon: Shorten T, per obstacle, to its time to contact
            (`kernel.contact_horizon`: clearance / closing speed; T while it recedes). With a
            fixed T, a sphere closing fast while it turns toward the vehicle kept only 0.4 of
            its acceleration in its row, the row woke 1 s late and the lagged vehicle could not
            follow (1 contact, 21 mm, stress seed 1, scenario 263).
        evade: The evasion backup (`kernel.evade_gate`, `evade.evade`). Why: the rows only
            ask psi1 to recover, and a fast obstacle that starts (or turns) outside
            psi1 >= 0 near a vehicle still at rest was reached before it could (stress seeds 3
            and 4: 4 lagged contacts of 1000, all in the first second, each with an escape).
        evade_gain_per_s: The gate's gain g: it opens when, for some obstacle,
            dh/dt + g h < 0 (so contact within 2 / g at the present closing speed). The
            filter holds dh/dt + g1 h at 0 where it acts, so g = g1 would run the backup on
            every tick the filter holds a boundary (16 % of kinematic stress ticks); twice g1
            runs it where the obstacle closes clearly faster than the filter allows.
        evade_horizon_s: How long each escape manoeuvre is flown in prediction.
        evade_commit_s: How long the filtered command is flown in prediction before an
            escape must still be open for it to stand.
        evade_margin_m: The clearance that escape must keep (to every zone and keep-in
            limit) over the horizon.
        evade_directions: Escape directions (full speed each; plus hover), evenly spread.
        evade_step_s: The predictions' sampling interval.
    """

    g1_per_s: float = 1.0
    g2_per_s: float = 2.0
    sweeps: int = 5
    keep_in_sweeps: int = 50
    tau_s: float | None = None
    clip_accel: bool = False
    keep_in_margin_m: float = 0.3
    obstacle_accel_max_m_s2: float = 10.0
    obstacle_accel_filter_s: float = 0.1
    obstacle_accel_horizon_s: float = 2.0
    obstacle_accel_contact_horizon: bool = True
    evade: bool = True
    evade_gain_per_s: float = 2.0
    evade_horizon_s: float = 2.0
    evade_commit_s: float = 0.1
    evade_margin_m: float = 0.1
    evade_directions: int = 100
    evade_step_s: float = 0.04

    def __post_init__(self) -> None:
        check_params(self, positive=("g1_per_s", "g2_per_s"))
        check_params(
            self,
            non_negative=(
                "obstacle_accel_max_m_s2",
                "obstacle_accel_filter_s",
                "obstacle_accel_horizon_s",
                "evade_commit_s",
                "evade_margin_m",
            ),
        )
        check_params(self, positive=("evade_horizon_s", "evade_step_s", "evade_gain_per_s"))
        if self.evade_step_s > self.evade_horizon_s:
            raise ValueError("SafetyParams.evade_step_s must not exceed evade_horizon_s")
        if not 1 <= self.evade_directions <= 1000:
            # Each gated tick holds directions x horizon / step x obstacles points.
            raise ValueError("SafetyParams.evade_directions must be in 1..1000")
        if self.sweeps < 1 or self.keep_in_sweeps < 1:
            raise ValueError("SafetyParams.sweeps and keep_in_sweeps must be >= 1")
        if self.tau_s is not None:
            check_params(self, non_negative=("tau_s",))
        check_params(self, non_negative=("keep_in_margin_m",))


def _filter_params(
    params: SafetyParams, limits: VehicleLimits, keep_in: KeepIn | None, prm: FloatArray
) -> tuple[FloatArray, list[float]]:
    """The filter's part of the parameter vector, and the keep-in planes moved in by the margin."""
    tau = params.tau_s
    inner = (keep_in or KeepIn()).shrunk(params.keep_in_margin_m)
    cyl = inner.cylinder
    has_keep_in = bool(inner.planes) or cyl is not None
    kernel.pack_filter(
        prm,
        params,
        sweeps=max(params.sweeps, params.keep_in_sweeps) if has_keep_in else params.sweeps,
        tau_s=limits.tau_s if tau is None else tau,
        vmax_m_s=limits.max_speed_m_s,
        rmax_rad_s=limits.max_yaw_rate_rad_s,
        max_accel_m_s2=limits.max_accel_m_s2,
        planes=len(inner.planes),
        cylinder=None if cyl is None else (cyl.north_m, cyl.east_m, cyl.radius_m),
    )
    return prm, inner.plane_array()


class _Evasion:
    """The evasion backup (`companion.control.evade`) of one filter.

    Its model is rebuilt when the parameters, limits or keep-in are replaced.
    """

    def __init__(self) -> None:
        self._key: tuple[object, ...] = ()
        self._model: evade.EvadeModel | None = None
        self._planes: FloatArray = np.zeros((0, 4))
        self._cylinder: tuple[float, float, float] | None = None

    def __call__(
        self,
        params: SafetyParams,
        limits: VehicleLimits,
        keep_in: KeepIn | None,
        *,
        state: VehicleState,
        obstacles: Obstacles,
        command: FloatArray,
        accel: list[float],
        committed: bool = False,
    ) -> FloatArray | None:
        """The escape setpoint that replaces ``command``, or None (see `evade.evade`)."""
        key = self._key
        if not (key and key[0] is params and key[1] is limits and key[2] is keep_in):
            tau = limits.tau_s if params.tau_s is None else params.tau_s
            self._model = evade.EvadeModel(
                tau_s=tau,
                max_accel_m_s2=limits.max_accel_m_s2,
                max_speed_m_s=limits.max_speed_m_s,
                horizon_s=params.evade_horizon_s,
                commit_s=params.evade_commit_s,
                step_s=params.evade_step_s,
                margin_m=params.evade_margin_m,
                directions=evade.sphere_directions(params.evade_directions),
            )
            # The limits themselves, not the filter's shrunk ones: an escape may use the margin.
            limit = keep_in or KeepIn()
            self._planes = np.array(limit.plane_array(), np.float64).reshape(-1, 4)
            cyl = limit.cylinder
            self._cylinder = None if cyl is None else (cyl.north_m, cyl.east_m, cyl.radius_m)
            self._key = (params, limits, keep_in)
        assert self._model is not None
        m = obstacles.count
        acc = np.array(accel, np.float64).reshape(m, 3) if len(accel) == 3 * m else np.zeros((m, 3))
        f64 = np.float64
        return evade.evade(
            self._model,
            np.asarray(state.pos_ned_m, f64),
            np.asarray(state.vel_ned_m_s, f64),
            command,
            obst_pos=np.asarray(obstacles.pos_ned_m, f64).reshape(m, 3),
            obst_vel=np.asarray(obstacles.vel_ned_m_s, f64).reshape(m, 3),
            obst_accel=acc,
            radius_m=np.asarray(obstacles.radius_m, f64).reshape(m),
            planes=self._planes,
            cylinder=self._cylinder,
            committed=committed,
        )


class DefaultLaw(KernelLaw):
    """The default law: `HolonomicBLF`, then this module's filter, in one kernel call.

    The same as ``SafetyFilter(HolonomicBLF(params, limits), safety, limits)``, bit for bit,
    with one call into the kernel per tick instead of two passes.
    """

    name = "holonomic+cbf"

    def __init__(
        self,
        params: HolonomicParams | None = None,
        safety: SafetyParams | None = None,
        limits: VehicleLimits | None = None,
        *,
        keep_in: KeepIn | None = None,
        backend: str = "auto",
    ) -> None:
        """Build the law.

        Args:
            params: Parameters of the holonomic BLF (defaults: `HolonomicParams()`).
            safety: Parameters of the filter (defaults: `SafetyParams()`).
            limits: Vehicle limits of the law and the filter (defaults: `VehicleLimits()`).
            keep_in: Where the filter keeps the vehicle (minimum height, geofence), or None.
            backend: ``auto``, ``python`` or ``compiled`` (see `kernel.kernel_for`).
        """
        self._safety = safety or SafetyParams()
        self._keep_in = keep_in
        self._evasion = _Evasion()
        super().__init__(params or HolonomicParams(), limits or VehicleLimits(), backend)

    @property
    def safety(self) -> SafetyParams:
        """Parameters of the filter."""
        return self._safety

    @safety.setter
    def safety(self, value: SafetyParams) -> None:
        self._safety = value
        self._prm = None

    @property
    def keep_in(self) -> KeepIn | None:
        """Where the filter keeps the vehicle (minimum height, geofence), or None."""
        return self._keep_in

    @keep_in.setter
    def keep_in(self, value: KeepIn | None) -> None:
        self._keep_in = value
        self._prm = None

    def _pack(self) -> tuple[FloatArray, list[float]]:
        return _filter_params(self._safety, self.limits, self._keep_in, super()._pack()[0])

    def initial_memory(self, state: VehicleState, goal: Goal) -> FilterMemory:
        """Captured if the flight starts within the capture radius; no obstacle seen yet."""
        return FilterMemory(super().initial_memory(state, goal).captured)

    def _obstacle_accel(
        self, memory: HolonomicMemory, state: VehicleState, obstacles: Obstacles, dt_s: float
    ) -> tuple[list[float], list[float]]:
        """First-order filtered velocity differences of the obstacles seen last tick (by id).

        An obstacle new this tick (or any, after a change of ids or count, or from a memory
        without history) gets zero and no estimate is remembered; the next tick's difference
        starts the filter. The estimate is clipped to ``obstacle_accel_max_m_s2``.
        The rows get it scaled by `kernel.turn_factor` (``obstacle_accel_horizon_s``, shortened
        to each obstacle's time to contact by `kernel.contact_horizon` unless
        ``obstacle_accel_contact_horizon`` is off), the memory keeps it unscaled. Plain floats:
        a few microseconds per tick for a few obstacles.

        Returns:
            (the accelerations for the rows, flat (3 m); the estimate to remember, flat (3 m),
            or empty where there is none yet).
        """
        m = obstacles.count
        amax = self._safety.obstacle_accel_max_m_s2
        prev = memory.vel if isinstance(memory, FilterMemory) else ()
        if not (amax > 0.0 and m and len(prev) == 3 * m and dt_s > 0.0):
            return [0.0] * (3 * m), []
        assert isinstance(memory, FilterMemory)
        if memory.ids != obstacles.ids:
            return [0.0] * (3 * m), []
        tf = self._safety.obstacle_accel_filter_s
        old = memory.acc
        if len(old) == 3 * m:
            k = min(1.0, dt_s / tf) if tf > 0.0 else 1.0
        else:
            # The first difference starts the filter (an obstacle circling at 2.6 m/s 0.6 m
            # from the vehicle cannot wait the filter's rise time: stress seed 6, scenario 85).
            old, k = (0.0,) * (3 * m), 1.0
        horizon = self._safety.obstacle_accel_horizon_s
        contact = self._safety.obstacle_accel_contact_horizon
        vel = obstacles.vel_ned_m_s.ravel().tolist()
        pos: list[float] = []  # fetched at the first accelerating obstacle (most have none)
        rad: list[float] = []
        here: list[float] = []  # the vehicle's position and velocity
        acc = [0.0] * (3 * m)
        rows = acc if horizon <= 0.0 else [0.0] * (3 * m)
        for i in range(m):
            j = 3 * i
            ax = old[j] + k * ((vel[j] - prev[j]) / dt_s - old[j])
            ay = old[j + 1] + k * ((vel[j + 1] - prev[j + 1]) / dt_s - old[j + 1])
            az = old[j + 2] + k * ((vel[j + 2] - prev[j + 2]) / dt_s - old[j + 2])
            norm = math.sqrt(ax * ax + ay * ay + az * az)
            if not math.isfinite(norm):
                ax = ay = az = 0.0
            elif norm > amax:
                ax, ay, az = ax * amax / norm, ay * amax / norm, az * amax / norm
            acc[j], acc[j + 1], acc[j + 2] = ax, ay, az
            # A zero estimate (static and straight-line obstacles: exactly zero) scales to zero.
            if horizon > 0.0 and (ax != 0.0 or ay != 0.0 or az != 0.0):
                t_i = horizon
                if contact:
                    if not pos:
                        pos = obstacles.pos_ned_m.ravel().tolist()
                        rad = obstacles.radius_m.tolist()
                        here = state.pos_ned_m.tolist() + state.vel_ned_m_s.tolist()
                    nx, ny, nz = here[0] - pos[j], here[1] - pos[j + 1], here[2] - pos[j + 2]
                    t_i = kernel.contact_horizon(
                        nx, ny, nz, here[3] - vel[j], here[4] - vel[j + 1], here[5] - vel[j + 2],
                        math.sqrt(nx * nx + ny * ny + nz * nz) - rad[i], horizon,
                    )  # fmt: skip
                f = kernel.turn_factor(ax, ay, az, vel[j], vel[j + 1], vel[j + 2], t_i)
                rows[j], rows[j + 1], rows[j + 2] = ax * f, ay * f, az * f
        return rows, acc

    def _gated(
        self,
        memory: HolonomicMemory,
        state: VehicleState,
        obstacles: Obstacles,
        command: FloatArray,
        accel: list[float],
    ) -> FloatArray | None:
        """The evasion backup, with this tick's acceleration estimate (unscaled).

        Once it has replaced the command it keeps replacing it while the gate stays open
        (`FilterMemory.evading`): handing back to the filter at every tick that an escape
        looks open again made the two alternate, and on the kinematic plant the vehicle
        followed each (stress seed 7, scenario 150: 71 mm into a zone).
        """
        return self._evasion(
            self._safety, self.limits, self._keep_in,
            state=state, obstacles=obstacles, command=command, accel=accel,
            committed=isinstance(memory, FilterMemory) and memory.evading,
        )  # fmt: skip

    def _next_memory(
        self,
        captured: bool,
        memory: HolonomicMemory,
        obstacles: Obstacles,
        accel: list[float],
        evading: bool,
    ) -> FilterMemory:
        vel = tuple(obstacles.vel_ned_m_s.ravel().tolist())
        return FilterMemory(captured, obstacles.ids, vel, tuple(accel), evading)


@dataclass(frozen=True, slots=True)
class FilterMemory(HolonomicMemory):
    """Memory of `DefaultLaw`: the capture flag, and what estimates the obstacles' accelerations.

    Attributes:
        ids: The obstacles' identifiers last tick.
        vel: Their velocities last tick, flat (3 m).
        acc: Their estimated accelerations, flat (3 m), or empty before the first estimate.
        evading: The evasion backup replaced the command last tick.
    """

    ids: tuple[str, ...] = ()
    vel: tuple[float, ...] = ()
    acc: tuple[float, ...] = ()
    evading: bool = False


class SafetyFilter(Generic[M]):
    """Wrap any `ControlLaw`: lag-aware CBF correction, then speed/accel/yaw-rate limits.

    See the module docstring for the correction and the state/inputs/outputs header. The
    filter runs the kernel's functions as plain Python.
    """

    def __init__(
        self,
        inner: ControlLaw[M],
        params: SafetyParams | None = None,
        limits: VehicleLimits | None = None,
        keep_in: KeepIn | None = None,
    ) -> None:
        """Build the filter.

        Args:
            inner: The law whose command is corrected.
            params: Correction parameters (defaults: `SafetyParams()`).
            limits: Vehicle limits: speed, yaw rate, acceleration and tau (defaults:
                `VehicleLimits()`).
            keep_in: Where the filter keeps the vehicle (minimum height, geofence), or None.
        """
        self.inner = inner
        self.keep_in = keep_in
        self.params = params or SafetyParams()
        self.limits = limits or VehicleLimits()
        self.name = f"{inner.name}+cbf"
        self._key: tuple[object, ...] = ()
        self._prm: list[float] = []
        self._kin: list[float] = []
        self._evasion = _Evasion()

    def _packed(self) -> tuple[list[float], list[float]]:
        key = self._key
        if not (key and key[0] is self.params and key[1] is self.limits and key[2] is self.keep_in):
            prm = np.zeros(kernel.N_PARAMS)
            prm[kernel.P_MAX_ABS] = MAX_ABS_INPUT
            packed, self._kin = _filter_params(self.params, self.limits, self.keep_in, prm)
            self._prm = packed.tolist()
            self._key = (self.params, self.limits, self.keep_in)
        return self._prm, self._kin

    def initial_memory(self, state: VehicleState, goal: Goal) -> M:
        """The inner law's initial memory."""
        return self.inner.initial_memory(state, goal)

    def step(
        self,
        memory: M,
        state: VehicleState,
        obstacles: Obstacles,
        goal: Goal,
        dt_s: float,
    ) -> tuple[ControlOutput, M]:
        """Evaluate the inner law, then correct and limit its command."""
        out, new_memory = self.inner.step(memory, state, obstacles, goal, dt_s)
        diag = out.diagnostics
        if diag.phase in ("invalid_input", "numeric_fallback"):
            return out, new_memory
        check_shapes(state, obstacles, goal)
        m = obstacles.count
        prm, kin = self._packed()
        f64 = np.float64
        p = np.asarray(state.pos_ned_m, f64).tolist()
        vel = np.asarray(state.vel_ned_m_s, f64).tolist()
        op = np.asarray(obstacles.pos_ned_m, f64).ravel().tolist()
        ov = np.asarray(obstacles.vel_ned_m_s, f64).ravel().tolist()
        rad = np.asarray(obstacles.radius_m, f64).tolist()
        ux, uy, uz = np.asarray(out.command.vel_ned_m_s, f64).tolist()
        yaw_rate = float(out.command.yaw_rate_rad_s)
        g = np.asarray(goal.pos_ned_m, f64).tolist()
        if not (
            kernel.inputs_valid(
                p, vel, g, float(state.yaw_rad), float(goal.yaw_rad), op, ov, rad, MAX_ABS_INPUT
            )
            and math.isfinite(ux + uy + uz + yaw_rate)
        ):
            return hover_output(m, "invalid_input"), new_memory
        rows: Any = [0.0] * (kernel.ROW * (m + len(kin) // kernel.PLANE + 1))
        count = kernel.keep_in_rows(p, vel, kin, prm, rows, 0)
        # Stateless: no estimate of the obstacles' accelerations (DefaultLaw keeps one).
        oa = [0.0] * (3 * m)
        count = kernel.sphere_rows(p, vel, op, ov, oa, rad, prm, rows, count)
        ux, uy, uz, yaw_rate, mask = kernel.filter_command(
            ux, uy, uz, yaw_rate, vel, rows, count, prm
        )
        if not (math.isfinite(ux) and math.isfinite(uy) and math.isfinite(uz)):
            return hover_output(m, "numeric_fallback"), new_memory
        limits = LIMIT_SETS[mask]
        vel_cmd = np.array((ux, uy, uz))
        if prm[kernel.P_EVADE] != 0.0 and kernel.evade_gate(p, vel, op, ov, rad, prm):
            evaded = self._evasion(
                self.params, self.limits, self.keep_in,
                state=state, obstacles=obstacles, command=vel_cmd, accel=oa,
            )  # fmt: skip
            if evaded is not None:
                vel_cmd, limits = evaded, limits | EVADE
        if not limits:
            return out, new_memory
        return (
            ControlOutput(
                VelocityCommand(vel_cmd, yaw_rate),
                Diagnostics(
                    v1=diag.v1,
                    h=diag.h,
                    alpha_star_rad=diag.alpha_star_rad,
                    theta_star_rad=diag.theta_star_rad,
                    limits_active=diag.limits_active | limits,
                    phase=diag.phase,
                ),
            ),
            new_memory,
        )


def filter_tau_s(law: object) -> float | None:
    """The time constant the law's lag-aware filter assumes (None: the law has no filter)."""
    if isinstance(law, DefaultLaw):
        tau = law.safety.tau_s
        return law.limits.tau_s if tau is None else tau
    if isinstance(law, SafetyFilter):
        tau = law.params.tau_s
        return law.limits.tau_s if tau is None else tau
    return None


def set_filter_tau(law: object, tau_s: float) -> bool:
    """Make the law's lag-aware filter assume ``tau_s`` (identification); False: no filter.

    Only the filter's model changes (``SafetyParams.tau_s``); the law and its limits do not.
    A wrapper that keeps the wrapped law in ``inner`` (the campaign's step timer) is seen
    through, so a timed identifying run identifies like an untimed one.
    """
    inner = getattr(law, "inner", None)
    if inner is not None:
        return set_filter_tau(inner, tau_s)
    if isinstance(law, DefaultLaw):
        law.safety = replace(law.safety, tau_s=tau_s)
        return True
    if isinstance(law, SafetyFilter):
        law.params = replace(law.params, tau_s=tau_s)
        return True
    return False
