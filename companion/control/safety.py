"""Safety layer: lag-aware second-order CBF correction and command limits, behind any law.

Why: a kinematic law (any velocity command is met instantly) flown on a real autopilot, whose
velocity follows the setpoint with a time constant of ~0.4 s and bounded acceleration, keeps full
speed until the log barrier dominates (0.1-0.3 m from the zone) and then cannot turn in time
(858/2000 collisions for the bare holonomic law in NOTES.md). This filter accounts for the lag.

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
NOTES.md), not a proof for the saturated plant.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass
from typing import Generic, TypeVar, cast

import numpy as np

from companion.control import kernel
from companion.control.base import MAX_ABS_INPUT, ControlLaw, VehicleLimits, check_params
from companion.control.holonomic import (
    _CAPTURED,
    _FREE,
    HolonomicBLF,
    HolonomicMemory,
    Inputs,
    hover_output,
    prepare_inputs,
    row_products,
    rowdot,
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

M = TypeVar("M")

_SHAPE3 = (3,)
_STATUS_MASK = kernel.CAPTURED_BIT - 1
#: frozenset of limit names for every bit mask the kernel can return.
_LIMIT_SETS: tuple[frozenset[str], ...] = tuple(
    frozenset(name for bit, name in enumerate(kernel.LIMIT_NAMES) if mask >> bit & 1)
    for mask in range(1 << len(kernel.LIMIT_NAMES))
)


@dataclass(frozen=True, slots=True)
class SafetyParams:
    """Parameters of `SafetyFilter`.

    Attributes:
        g1_per_s: Class-K gain of the first barrier condition psi1 = dh/dt + g1 h.
        g2_per_s: Gain of the second condition d(psi1)/dt + g2 psi1 >= 0.
        sweeps: Cyclic-projection sweeps over the half-spaces (stops early when all hold).
        tau_s: Velocity-response time constant assumed by the correction; None uses
            `VehicleLimits.tau_s`.
        clip_accel: If true, also clip |u - vel| <= a_max tau so that the assumed first-order
            response never demands more than the vehicle's acceleration (off by default: the
            clip fights the correction when the vehicle is already too fast toward a zone).
        numpy_min_obstacles: From this many obstacles on, the half-spaces are built with numpy.
        compiled: Evaluate the default law (this filter around `HolonomicBLF`) with the
            compiled kernel of `companion.control.kernel` when numba is importable. False
            (or numba missing) uses the pure-Python/numpy reference, which gives the same
            commands (bit for bit below `numpy_min_obstacles`) but is 3-5 times slower.
    """

    g1_per_s: float = 1.0
    g2_per_s: float = 2.0
    sweeps: int = 5
    tau_s: float | None = None
    clip_accel: bool = False
    numpy_min_obstacles: int = 30
    compiled: bool = True

    def __post_init__(self) -> None:
        check_params(self, positive=("g1_per_s", "g2_per_s"))
        if self.sweeps < 1:
            raise ValueError("SafetyParams.sweeps must be >= 1")
        if self.tau_s is not None:
            check_params(self, non_negative=("tau_s",))


def halfspaces_scalar(
    p: list[float],
    vel: list[float],
    obst_pos: list[float],
    obst_vel: list[float],
    radius: list[float],
    *,
    tau_s: float,
    g1: float,
    g2: float,
) -> list[tuple[float, float, float, float, float]]:
    """Build the half-spaces n.u >= b with pure-Python floats.

    Args:
        p: Vehicle position NED, m.
        vel: Measured vehicle velocity NED, m/s.
        obst_pos: Obstacle centres, flat (x0, y0, z0, x1, ...).
        obst_vel: Obstacle velocities, flat like ``obst_pos``.
        radius: Zone radii, m.
        tau_s: Assumed velocity time constant.
        g1: Gain of psi1 = dh/dt + g1 h.
        g2: Gain of d(psi1)/dt + g2 psi1 >= 0.

    Returns:
        One ``(nx, ny, nz, b, |n|^2)`` per obstacle (degenerate ones with n = 0 omitted).
    """
    out: list[tuple[float, float, float, float, float]] = []
    half_g1g2 = 0.5 * g1 * g2
    g12 = g1 + g2
    px, py, pz = p
    vx, vy, vz = vel
    j = 0
    for r in radius:
        nx, ny, nz = px - obst_pos[j], py - obst_pos[j + 1], pz - obst_pos[j + 2]
        wx, wy, wz = vx - obst_vel[j], vy - obst_vel[j + 1], vz - obst_vel[j + 2]
        j += 3
        nn = nx * nx + ny * ny + nz * nz
        if nn <= 1e-18:
            continue  # at the centre no direction increases h; the inner law's escape handles it
        b = (
            nx * vx
            + ny * vy
            + nz * vz
            - tau_s
            * (
                wx * wx
                + wy * wy
                + wz * wz
                + g12 * (nx * wx + ny * wy + nz * wz)
                + half_g1g2 * (nn - r * r)
            )
        )
        out.append((nx, ny, nz, b, nn))
    return out


def halfspaces_numpy(
    p: FloatArray,
    vel: FloatArray,
    obstacles: Obstacles,
    *,
    tau_s: float,
    g1: float,
    g2: float,
) -> tuple[FloatArray, FloatArray, FloatArray]:
    """Vectorised twin of `halfspaces_scalar`.

    Args:
        p: Vehicle position NED, m.
        vel: Measured vehicle velocity NED, m/s.
        obstacles: The obstacles.
        tau_s: Assumed velocity time constant.
        g1: Gain of psi1.
        g2: Gain of the second condition.

    Returns:
        (normals n, shape (m, 3); bounds b, shape (m,); |n|^2, shape (m,)) for every obstacle,
        degenerate ones (n = 0) included with |n|^2 = 0 (the caller drops them).
    """
    n, nn, ne = row_products(p, obstacles)
    w = vel - obstacles.vel_ned_m_s
    nv = n @ vel
    nw = nv - ne
    ww = rowdot(w, w)
    h = nn - obstacles.radius_m**2
    b = nv - tau_s * (ww + (g1 + g2) * nw + 0.5 * g1 * g2 * h)
    return n, b, nn


def project_cyclic(
    u: list[float],
    halfspaces: Sequence[Sequence[float]],
    sweeps: int,
) -> tuple[list[float], bool]:
    """Move ``u`` into the intersection of half-spaces n.u >= b by cyclic projection.

    Returns:
        (corrected command, True if it changed).
    """
    out, changed, _ = _project_cyclic_path(u, halfspaces, sweeps)
    return out, changed


def _project_cyclic_path(
    u: list[float],
    halfspaces: Sequence[Sequence[float]],
    sweeps: int,
) -> tuple[list[float], bool, float]:
    """`project_cyclic` that also returns the path length travelled by u (sum of steps)."""
    ux, uy, uz = u
    changed = False
    path = 0.0
    for _ in range(sweeps):
        moved = False
        for nx, ny, nz, b, nn in halfspaces:
            gap = b - (nx * ux + ny * uy + nz * uz)
            if gap > 0.0:
                k = gap / nn
                ux += k * nx
                uy += k * ny
                uz += k * nz
                path += gap / math.sqrt(nn)
                moved = True
        if not moved:
            break
        changed = True
    return [ux, uy, uz], changed, path


class SafetyFilter(Generic[M]):
    """Wrap any `ControlLaw`: lag-aware CBF correction, then speed/accel/yaw-rate limits.

    See the module docstring for the correction and the state/inputs/outputs header.
    """

    def __init__(
        self,
        inner: ControlLaw[M],
        params: SafetyParams | None = None,
        limits: VehicleLimits | None = None,
    ) -> None:
        """Build the filter.

        Args:
            inner: The law whose command is corrected.
            params: Correction parameters (defaults: `SafetyParams()`).
            limits: Vehicle limits: speed, yaw rate, acceleration and tau (defaults:
                `VehicleLimits()`).
        """
        self.inner = inner
        self.params = params or SafetyParams()
        self.limits = limits or VehicleLimits()
        self.name = f"{inner.name}+cbf"
        tau = self.params.tau_s
        self.tau_s = self.limits.tau_s if tau is None else tau
        self._packed_key: tuple[object, ...] = ()
        self._packed: FloatArray = np.zeros(0)
        self._kernel = (
            kernel.load_kernel()
            if self.params.compiled and isinstance(inner, HolonomicBLF)
            else None
        )

    @property
    def backend(self) -> str:
        """How the default law is evaluated: ``compiled`` (numba kernel) or ``python``."""
        return "compiled" if self._kernel is not None and self.params.compiled else "python"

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
        if (
            self._kernel is not None
            and self.params.compiled
            and isinstance(self.inner, HolonomicBLF)
            and isinstance(memory, HolonomicMemory)
        ):
            # The default law in one compiled call; None for inputs the kernel cannot take.
            fast = self._step_kernel(self.inner, memory, state, obstacles, goal)
            if fast is not None:
                return fast[0], cast(M, fast[1])
        out, new_memory = self.inner.step(memory, state, obstacles, goal, dt_s)
        diag = out.diagnostics
        if diag.phase in ("invalid_input", "numeric_fallback"):
            return out, new_memory
        cmd = out.command
        inp = prepare_inputs(state, obstacles, goal, self.params.numpy_min_obstacles)
        u = cmd.vel_ned_m_s.tolist()
        if inp is None or not all(math.isfinite(x) for x in (*u, cmd.yaw_rate_rad_s)):
            return hover_output(obstacles.count, "invalid_input"), new_memory
        u, yaw_rate, added = self.filter_command(u, cmd.yaw_rate_rad_s, inp)
        if not (math.isfinite(u[0]) and math.isfinite(u[1]) and math.isfinite(u[2])):
            return hover_output(obstacles.count, "numeric_fallback"), new_memory
        if not added:
            return out, new_memory
        return (
            ControlOutput(
                VelocityCommand(np.array(u), yaw_rate),
                Diagnostics(
                    v1=diag.v1,
                    h=diag.h,
                    alpha_star_rad=diag.alpha_star_rad,
                    theta_star_rad=diag.theta_star_rad,
                    limits_active=diag.limits_active | added,
                    phase=diag.phase,
                ),
            ),
            new_memory,
        )

    def _step_kernel(
        self,
        inner: HolonomicBLF,
        memory: HolonomicMemory,
        state: VehicleState,
        obstacles: Obstacles,
        goal: Goal,
    ) -> tuple[ControlOutput, HolonomicMemory] | None:
        """The default law through the compiled kernel; None if the inputs need the reference.

        The kernel reads exactly three components per vector and (m, 3) obstacle rows without
        bounds checks, so shapes are checked here; arrays it cannot take (not float64) go to
        the Python reference, which converts them.
        """
        fn = self._kernel
        if fn is None:
            return None
        m = obstacles.count
        p, vel, g = state.pos_ned_m, state.vel_ned_m_s, goal.pos_ned_m
        op, ov, rad = obstacles.pos_ned_m, obstacles.vel_ned_m_s, obstacles.radius_m
        if not (
            p.shape == _SHAPE3
            and vel.shape == _SHAPE3
            and g.shape == _SHAPE3
            and op.shape == (m, 3)
            and ov.shape == (m, 3)
        ):
            return None
        # Identity, not equality: comparing four dataclasses field by field costs ~1 us a tick.
        key = self._packed_key
        prm = self._packed
        if not (
            key
            and key[0] is inner.params
            and key[1] is inner.limits
            and key[2] is self.params
            and key[3] is self.limits
            and key[4] == self.tau_s
        ):
            lim, inner_lim = self.limits, inner.limits
            prm = self._packed = kernel.pack_params(
                inner.params,
                law_vmax_m_s=inner_lim.max_speed_m_s,
                law_rmax_rad_s=inner_lim.max_yaw_rate_rad_s,
                safety=self.params,
                tau_s=self.tau_s,
                vmax_m_s=lim.max_speed_m_s,
                rmax_rad_s=lim.max_yaw_rate_rad_s,
                max_accel_m_s2=lim.max_accel_m_s2,
                max_abs_input=MAX_ABS_INPUT,
            )
            self._packed_key = (inner.params, inner.limits, self.params, self.limits, self.tau_s)
        out = np.empty(kernel.N_OUT)
        h = np.empty(m)
        try:
            code = fn(p, vel, g, state.yaw_rad, goal.yaw_rad, op, ov, rad, prm,
                      memory.captured, out, h)  # fmt: skip
        except TypeError:  # e.g. integer arrays: numba takes float64 only
            return None
        status = code & _STATUS_MASK
        if status >= kernel.ST_INVALID:
            return hover_output(m, kernel.PHASES[status]), memory
        diag = Diagnostics(
            float(out[kernel.O_V1]),
            h,
            math.nan,
            math.nan,
            _LIMIT_SETS[code >> kernel.LIMIT_SHIFT],
            kernel.PHASES[status],
        )
        new_memory = _CAPTURED if code & kernel.CAPTURED_BIT else _FREE
        return (
            ControlOutput(VelocityCommand(out[:3], float(out[kernel.O_YAW_RATE])), diag),
            new_memory,
        )

    def _clip(
        self, u: list[float], yaw_rate_rad_s: float, vel: list[float], added: set[str]
    ) -> tuple[list[float], float]:
        """Optional acceleration clip, then speed and yaw-rate clips (names into ``added``)."""
        lim = self.limits
        if self.params.clip_accel:
            dmax = lim.max_accel_m_s2 * self.tau_s
            d = [u[0] - vel[0], u[1] - vel[1], u[2] - vel[2]]
            dn = math.sqrt(d[0] * d[0] + d[1] * d[1] + d[2] * d[2])
            if dn > dmax:
                k = dmax / dn
                u = [vel[0] + k * d[0], vel[1] + k * d[1], vel[2] + k * d[2]]
                added.add("accel")
        speed = math.sqrt(u[0] * u[0] + u[1] * u[1] + u[2] * u[2])
        if speed > lim.max_speed_m_s:
            k = lim.max_speed_m_s / speed
            u = [u[0] * k, u[1] * k, u[2] * k]
            added.add("speed")
        if abs(yaw_rate_rad_s) > lim.max_yaw_rate_rad_s:
            yaw_rate_rad_s = math.copysign(lim.max_yaw_rate_rad_s, yaw_rate_rad_s)
            added.add("yaw_rate")
        return u, yaw_rate_rad_s

    def filter_command(
        self,
        u: list[float],
        yaw_rate_rad_s: float,
        inp: Inputs,
    ) -> tuple[list[float], float, frozenset[str]]:
        """Float-level core: correct ``u`` for every obstacle, then clip.

        Returns:
            (command, yaw rate, names of the corrections that changed it).
        """
        prm = self.params
        added: set[str] = set()
        p, vel, obstacles = inp.p, inp.vel, inp.obstacles
        m = obstacles.count
        if m:
            if m >= prm.numpy_min_obstacles:
                u, changed = self._project_many(u, p, vel, obstacles)
            else:
                op, ov, rad = inp.obst_pos, inp.obst_vel, inp.radius
                if op is None or ov is None or rad is None:
                    op = obstacles.pos_ned_m.tolist()
                    ov = obstacles.vel_ned_m_s.tolist()
                    rad = obstacles.radius_m.tolist()
                hs = halfspaces_scalar(
                    p, vel, op, ov, rad, tau_s=self.tau_s, g1=prm.g1_per_s, g2=prm.g2_per_s
                )
                u, changed = project_cyclic(u, hs, prm.sweeps)
            if changed:
                added.add("cbf")
        u, yaw_rate_rad_s = self._clip(u, yaw_rate_rad_s, vel, added)
        return u, yaw_rate_rad_s, frozenset(added)

    def _project_many(
        self,
        u: list[float],
        p: list[float],
        vel: list[float],
        obstacles: Obstacles,
    ) -> tuple[list[float], bool]:
        """Numpy path for many obstacles: project only on the rows that can bind.

        Row i's gap b_i - n_i.u changes by at most |n_i| * (path length of u), so rows with
        gap_i(u0) < -|n_i| * slack cannot become violated while u travels less than ``slack``:
        they are skipped, and the scalar projection runs on the few near rows. If u travelled
        farther, the projection is redone with a larger slack, so the result is exactly the
        one of projecting on every row (the scalar path).
        """
        prm = self.params
        n, b, nn = halfspaces_numpy(
            np.array(p),
            np.array(vel),
            obstacles,
            tau_s=self.tau_s,
            g1=prm.g1_per_s,
            g2=prm.g2_per_s,
        )
        gap = b - n @ np.array(u)
        valid = nn > 1e-18
        violated = valid & (gap > 0.0)
        if not bool(violated.any()):
            return u, False
        norm = np.sqrt(nn)
        n_valid = int(np.count_nonzero(valid))
        # Start from the largest single correction (a lower bound on the path length).
        slack = 1.5 * float((gap[violated] / norm[violated]).max())
        while True:
            keep = valid & (gap > norm * -slack)  # (-norm) * slack == norm * (-slack): one pass
            # Rows as tuples via a C-level zip of column lists: several times cheaper than
            # column_stack(...).tolist() for a few dozen rows.
            idx = np.flatnonzero(keep)
            table = list(zip(*n[idx].T.tolist(), b[idx].tolist(), nn[idx].tolist(), strict=True))
            out, changed, path = _project_cyclic_path(u, table, prm.sweeps)
            if path <= slack or idx.shape[0] == n_valid:
                return out, changed
            slack = 2.0 * path
