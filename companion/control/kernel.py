"""The default law's arithmetic, written once: holonomic BLF, lag-aware CBF filter, limits.

Plain functions on floats and flat float sequences, each one job: the BLF field, the command
(navigate / escape / heading), the filter's rows (one function per barrier shape, one for the
assumed velocity response), cyclic projection and the clips. `default_law` chains them.

Two backends run the very same functions (see `kernel_for`):

* ``python``: called as they are, on Python lists (``ndarray.tolist()`` once per tick; list
  indexing and float arithmetic are several times cheaper than numpy scalars).
* ``compiled``: numba compiles them, once per installation (cached beside this module or in
  ``NUMBA_CACHE_DIR``), with float64 arrays. numba is an optional dependency: `load_compiled`
  imports it only when asked, and returns None if it is missing.

Both follow IEEE double arithmetic in the order written, so they agree bit for bit
(tests/unit/test_kernel.py). Rules for this module, so that both backends accept it: scalar
math only (``math`` functions numba supports), fixed-size tuples, arrays and lists indexed
with ``[i]``, sizes from ``len``, no objects. Pure: no I/O, clocks or logging.

Layouts, all flat (in a loop, numba's row views of a 2-D array cost ~15 ns each): obstacle
centres and velocities ``x0, y0, z0, x1, ...`` (3 m values); keep-in planes ``nx, ny, nz, c``
each (inside where n.p + c >= 0, |n| = 1, see `companion.control.keepin`); filter rows 5 values,
``gx, gy, gz, drift, |g|^2`` as the barrier functions write them, ``nx, ny, nz, b, |n|^2`` (the
half-space n.u >= b) after `lag_rows`.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from typing import Any

import numpy as np

from companion.errors import DependencyError
from companion.frames import wrap_pi
from companion.types import FloatArray

# Layout of the parameter vector ``prm`` (built by `pack_params`).
P_C1 = 0
P_C1X2 = 1
P_HALF_C2 = 2
P_C2X2 = 3
P_MARGIN = 4
P_TAU = 5
P_G12 = 6
P_HALF_G1G2 = 7
P_CAPTURE = 8
P_RELEASE = 9
P_LAW_VMAX = 10
P_GAIN_V = 11  # speed_gain * cruise_speed_m_s
P_SLOW_S = 12  # 2 c1 slow_radius_m
P_CMAX = 13
P_SIDE_SPEED = 14
P_SADDLE_RATIO = 15
P_ESCAPE_SPEED = 16
P_YAW_GAIN = 17
P_YAW_TRAVEL = 18
P_LAW_RMAX = 19
P_SWEEPS = 20
P_CLIP_ACCEL = 21
P_DMAX = 22  # max_accel * tau
P_VMAX = 23
P_RMAX = 24
P_MAX_ABS = 25
P_FILTER = 26  # 1: the CBF filter and its limits run after the law; 0: the law alone
P_G1G2 = 27
P_PLANES = 28  # number of keep-in planes in ``kin``
P_CYL = 29  # 1: a keep-in vertical cylinder (P_CYL_N, P_CYL_E, P_CYL_R2)
P_CYL_N = 30
P_CYL_E = 31
P_CYL_R2 = 32
P_EVADE = 33  # 1: the evasion gate (`evade_gate`) runs; 0: it does not
P_EVADE_G = 34  # the evasion gate's gain
N_PARAMS = 35

# Layout of the output vector ``out``.
O_UX, O_UY, O_UZ, O_YAW_RATE, O_V1, O_GATE = 0, 1, 2, 3, 4, 5
N_OUT = 6

ROW = 5  # values per filter row
PLANE = 4  # values per keep-in plane

# Status (return value): the phase, or an error.
PHASES = ("navigate", "captured", "goal_yield", "escape", "invalid_input", "numeric_fallback")
ST_NAVIGATE, ST_CAPTURED, ST_GOAL_YIELD, ST_ESCAPE, ST_INVALID, ST_NUMERIC = range(6)

# Bits of the limits mask (the return value's bits 8 and up).
LIMIT_NAMES = ("speed", "yaw_rate", "compensation", "saddle", "cbf", "accel")
L_SPEED, L_YAW_RATE, L_COMP, L_SADDLE, L_CBF, L_ACCEL = (1 << i for i in range(6))
LIMIT_SHIFT = 8
CAPTURED_BIT = 1 << 7
STATUS_MASK = CAPTURED_BIT - 1

TINY = 1e-12  # |dV/dp| below this is treated as zero (m); far below any physical scale.


# -- the limits ---------------------------------------------------------------------------------


def clip_speed(
    ux: float, uy: float, uz: float, vmax: float
) -> tuple[float, float, float, float, bool]:
    """Scale (ux, uy, uz) down to speed ``vmax`` if it is faster, keeping the direction.

    Returns:
        (ux, uy, uz, speed after the clip, True if it clipped).
    """
    speed = math.sqrt(ux * ux + uy * uy + uz * uz)
    if speed > vmax:
        k = vmax / speed
        return ux * k, uy * k, uz * k, vmax, True
    return ux, uy, uz, speed, False


def clip_rate(rate: float, rmax: float) -> tuple[float, bool]:
    """Clip a rate to +-``rmax``; returns (rate, True if it clipped)."""
    if abs(rate) > rmax:
        return math.copysign(rmax, rate), True
    return rate, False


# -- the filter's rows: one half-space n.u >= b per barrier ---------------------------------------


def keep_in_rows(p: Any, vel: Any, kin: Any, prm: Any, rows: Any, k: int) -> int:
    """Append the keep-in rows (planes, then the cylinder) after row ``k``; return the count.

    Plane h = n.p + c (|n| = 1): dh/dt = n.vel, d2h/dt2 = n.a; grad n, drift
    (g1 + g2) n.vel + g1 g2 h. Cylinder h = r^2 - |d|^2, d the horizontal offset from its axis:
    dh/dt = -2 d.vel, d2h/dt2 = -2 |vel_xy|^2 - 2 d.a; halved: grad -d, drift
    -|vel_xy|^2 - (g1 + g2) d.vel + g1 g2 h / 2 (moving along the wall leaves the disc). On the
    axis (d = 0) no direction decreases h, and the wall is a radius away: no row.
    """
    px, py, pz = p[0], p[1], p[2]
    vx, vy, vz = vel[0], vel[1], vel[2]
    g12 = prm[P_G12]
    for i in range(int(prm[P_PLANES])):
        j = PLANE * i
        nx, ny, nz = kin[j], kin[j + 1], kin[j + 2]
        h = nx * px + ny * py + nz * pz + kin[j + 3]
        r = ROW * k
        rows[r] = nx
        rows[r + 1] = ny
        rows[r + 2] = nz
        rows[r + 3] = g12 * (nx * vx + ny * vy + nz * vz) + prm[P_G1G2] * h
        rows[r + 4] = nx * nx + ny * ny + nz * nz
        k += 1
    if prm[P_CYL] != 0.0:
        dx, dy = px - prm[P_CYL_N], py - prm[P_CYL_E]
        dd = dx * dx + dy * dy
        if dd > 1e-18:
            h = prm[P_CYL_R2] - dd
            r = ROW * k
            rows[r] = -dx
            rows[r + 1] = -dy
            rows[r + 2] = 0.0
            rows[r + 3] = -(vx * vx + vy * vy) - g12 * (dx * vx + dy * vy) + prm[P_HALF_G1G2] * h
            rows[r + 4] = dd
            k += 1
    return k


def lag_rows(rows: Any, count: int, vel: Any, tau_s: float) -> None:
    """Turn barrier rows (grad, drift) into half-spaces (n, b) under the assumed response.

    The filter models the autopilot as d(vel)/dt = (u - vel)/tau. A barrier h >= 0 is kept with
    the second-order condition d2h/dt2 + (g1 + g2) dh/dt + g1 g2 h >= 0; the barrier functions
    write it as ``grad . a + drift >= 0`` (a = d(vel)/dt; grad and drift scaled alike), which
    the model makes the half-space grad . u >= grad . vel - tau drift. This is the one place
    the response model enters: a per-axis time constant or a command delay changes only this.
    """
    vx, vy, vz = vel[0], vel[1], vel[2]
    for k in range(count):
        j = ROW * k
        rows[j + 3] = rows[j] * vx + rows[j + 1] * vy + rows[j + 2] * vz - tau_s * rows[j + 3]


def turn_factor(
    ax: float, ay: float, az: float, vx: float, vy: float, vz: float, horizon_s: float
) -> float:
    """How much of a turning obstacle's acceleration the filter's rows use (0 to 1).

    An obstacle at speed v whose acceleration has a part a_perp across its velocity turns at
    w = |a_perp| / v, on a circle of radius v / w. After t it is (v / w)(1 - cos wt) off the
    straight line, never more than 2 v / w (half a turn); the constant-acceleration
    prediction says v w t^2 / 2, growing without bound. Scaling the acceleration by the ratio
    of the two at the horizon T, x = w T:

        f = 2 (1 - cos x) / x^2 = sinc^2(x / 2)   for x <= pi,   4 / x^2 beyond

    makes the prediction as far off the line at T as the circle is (beyond half a turn: as
    far as the circle ever gets; 4 / pi^2 = 0.405 at half a turn). A straight-line
    acceleration (a_perp = 0), or an obstacle too slow to have a turn rate, keeps all of it.
    Called by `safety.DefaultLaw` on its estimate, once per obstacle and tick (plain Python).
    """
    v2 = vx * vx + vy * vy + vz * vz
    if v2 < 1e-6:
        return 1.0
    along = ax * vx + ay * vy + az * vz
    across2 = ax * ax + ay * ay + az * az - along * along / v2
    x = math.sqrt(max(0.0, across2) / v2) * horizon_s
    if x < 1e-6:
        return 1.0
    if x <= math.pi:
        s = math.sin(0.5 * x) / (0.5 * x)
        return s * s
    return 4.0 / (x * x)


def contact_horizon(
    nx: float,
    ny: float,
    nz: float,
    wx: float,
    wy: float,
    wz: float,
    clearance_m: float,
    horizon_s: float,
) -> float:
    """The turn factor's horizon for one obstacle: T, or the time to contact if sooner.

    n = p - o (vehicle from the obstacle's centre), w = vel - eta (the vehicle's velocity
    relative to it), clearance = |n| - R. Closing at c = -n.w / |n| > 0, the zone is reached
    after clearance / c at the latest straight-line rate; then min(T, clearance / c). Receding
    (c <= 0): T. Inside the zone (clearance <= 0): 0, the whole acceleration. Why: over the
    time to contact a constant-acceleration prediction is accurate (a 2.9 m/s sphere turning
    at 2.4 rad/s and closing at 3 m/s from 2 m needs all of its acceleration toward the
    vehicle, not the 0.4 that a 1.3 s horizon keeps: stress seed 1, scenario 263).
    """
    if clearance_m <= 0.0:
        return 0.0
    nn = nx * nx + ny * ny + nz * nz
    closing = -(nx * wx + ny * wy + nz * wz)
    if closing <= 0.0 or nn <= 0.0:
        return horizon_s
    # clearance / c = clearance |n| / (-n.w); compared without dividing by a tiny closing speed.
    reach = clearance_m * math.sqrt(nn)
    return reach / closing if reach < horizon_s * closing else horizon_s


def sphere_rows(
    p: Any, vel: Any, op: Any, ov: Any, oa: Any, rad: Any, prm: Any, rows: Any, k: int
) -> int:
    """Write one row per obstacle after row ``k``; return the count (n = 0 gets none).

    Sphere i: h = |n|^2 - R^2 with n = p - o_i and w = vel - eta_i; dh/dt = 2 n.w and
    d2h/dt2 = 2 |w|^2 + 2 n.(a - alpha_i), alpha_i the obstacle's acceleration (``oa``, the
    law's estimate; zeros where it has none). Both halved: grad n, drift |w|^2 - n.alpha_i +
    (g1 + g2) n.w + g1 g2 h / 2 (see `lag_rows`). At the centre (n = 0) no direction increases
    h: no row; the law's escape handles it.
    """
    px, py, pz = p[0], p[1], p[2]
    vx, vy, vz = vel[0], vel[1], vel[2]
    g12, half_g1g2 = prm[P_G12], prm[P_HALF_G1G2]
    for i in range(len(rad)):
        j = 3 * i
        nx, ny, nz = px - op[j], py - op[j + 1], pz - op[j + 2]
        nn = nx * nx + ny * ny + nz * nz
        if nn > 1e-18:
            r = rad[i]
            wx, wy, wz = vx - ov[j], vy - ov[j + 1], vz - ov[j + 2]
            j = ROW * k
            rows[j] = nx
            rows[j + 1] = ny
            rows[j + 2] = nz
            rows[j + 3] = (
                wx * wx
                + wy * wy
                + wz * wz
                + g12 * (nx * wx + ny * wy + nz * wz)
                + half_g1g2 * (nn - r * r)
            ) - (nx * oa[3 * i] + ny * oa[3 * i + 1] + nz * oa[3 * i + 2])
            rows[j + 4] = nn
            k += 1
    return k


def project_cyclic(
    ux: float, uy: float, uz: float, rows: Any, count: int, sweeps: int
) -> tuple[float, float, float, bool]:
    """Move u into the intersection of the half-spaces by cyclic projection.

    Each violated row in turn moves u the shortest way onto its boundary; at most ``sweeps``
    passes, stopping early when a pass moves nothing.

    Returns:
        (ux, uy, uz, True if u changed).
    """
    changed = False
    for _ in range(sweeps):
        moved = False
        for k in range(count):
            j = ROW * k
            nx, ny, nz, b, nn = rows[j], rows[j + 1], rows[j + 2], rows[j + 3], rows[j + 4]
            gap = b - (nx * ux + ny * uy + nz * uz)
            if gap > 0.0:
                t = gap / nn
                ux += t * nx
                uy += t * ny
                uz += t * nz
                moved = True
        if not moved:
            break
        changed = True
    return ux, uy, uz, changed


def evade_gate(p: Any, vel: Any, op: Any, ov: Any, rad: Any, prm: Any) -> bool:
    """True when some obstacle is well outside the filter's guarantee.

    The filter keeps psi1 = dh/dt + g1 h >= 0 once it holds (for the modelled response); a
    fast obstacle can start, or turn, outside that set. The gate: for some obstacle, the
    vehicle outside its zone and dh/dt + g h = 2 n.w + g h < 0, with the gate's gain
    g = ``prm[P_EVADE_G]`` above g1 (closing faster than the filter lets it, by a margin: not
    on the boundary the filter holds). That implies contact within 2 / g at the present
    closing speed. `companion.control.evade` then checks that an escape stays open.
    """
    px, py, pz = p[0], p[1], p[2]
    vx, vy, vz = vel[0], vel[1], vel[2]
    gain = prm[P_EVADE_G]
    for i in range(len(rad)):
        j = 3 * i
        nx, ny, nz = px - op[j], py - op[j + 1], pz - op[j + 2]
        nw = nx * (vx - ov[j]) + ny * (vy - ov[j + 1]) + nz * (vz - ov[j + 2])
        if nw >= 0.0:
            continue
        nn = nx * nx + ny * ny + nz * nz
        r = rad[i]
        if nn > r * r and 2.0 * nw + gain * (nn - r * r) < 0.0:
            return True
    return False


def filter_command(
    ux: float,
    uy: float,
    uz: float,
    yaw_rate: float,
    vel: Any,
    rows: Any,
    count: int,
    prm: Any,
) -> tuple[float, float, float, float, int]:
    """The filter: rows to half-spaces, cyclic projection, acceleration, speed and rate clips.

    The rows are turned into half-spaces in place (`lag_rows`); the acceleration clip is
    optional (``prm[P_CLIP_ACCEL]``).

    Returns:
        (ux, uy, uz, yaw rate, limits mask).
    """
    limits = 0
    if count > 0:
        lag_rows(rows, count, vel, prm[P_TAU])
        ux, uy, uz, changed = project_cyclic(ux, uy, uz, rows, count, int(prm[P_SWEEPS]))
        if changed:
            limits |= L_CBF
    if prm[P_CLIP_ACCEL] != 0.0:
        vx, vy, vz = vel[0], vel[1], vel[2]
        d0, d1, d2, _, clipped = clip_speed(ux - vx, uy - vy, uz - vz, prm[P_DMAX])
        if clipped:
            ux, uy, uz = vx + d0, vy + d1, vz + d2
            limits |= L_ACCEL
    ux, uy, uz, _, clipped = clip_speed(ux, uy, uz, prm[P_VMAX])
    if clipped:
        limits |= L_SPEED
    yaw_rate, clipped = clip_rate(yaw_rate, prm[P_RMAX])
    if clipped:
        limits |= L_YAW_RATE
    return ux, uy, uz, yaw_rate, limits


# -- the law ------------------------------------------------------------------------------------


def inputs_valid(
    p: Any, vel: Any, g: Any, yaw: float, goal_yaw: float, op: Any, ov: Any, rad: Any, bound: float
) -> bool:
    """False for nan, inf, implausible magnitudes (beyond ``bound``) or a negative radius.

    One comparison of a sum of magnitudes checks them all: ``not (x <= bound)`` is True for nan.
    """
    head = abs(p[0]) + abs(p[1]) + abs(p[2]) + abs(vel[0]) + abs(vel[1]) + abs(vel[2])
    head = head + abs(g[0]) + abs(g[1]) + abs(g[2])
    if not head + abs(yaw) + abs(goal_yaw) <= bound:
        return False
    m = len(rad)
    if m > 0:
        total = 0.0
        rmin = math.inf
        for i in range(m):
            j, r = 3 * i, rad[i]
            total += abs(op[j]) + abs(op[j + 1]) + abs(op[j + 2])
            total += abs(ov[j]) + abs(ov[j + 1]) + abs(ov[j + 2])
            total += r
            rmin = min(rmin, r)
        if not total <= bound * m or not rmin >= 0.0:
            return False
    return True


def blf_field(
    p: Any,
    g: Any,
    op: Any,
    ov: Any,
    rad: Any,
    prm: Any,
    h_out: Any,
) -> tuple[float, float, float, float, float, float, float, float, bool, int]:
    """V, dV/dp and S of the holonomic BLF (see `companion.control.holonomic`), h_i into ``h_out``.

    Returns:
        (V, dV/dp x, y, z, its goal term 2 c1 (p - g) x, y, z, S, goal clearance floored,
        index of the deepest zone entered or -1).
    """
    m = len(rad)
    px, py, pz = p[0], p[1], p[2]
    gx0, gy0, gz0 = g[0], g[1], g[2]
    c2x2 = prm[P_C2X2]
    margin = prm[P_MARGIN]
    c1x2 = prm[P_C1X2]
    ex, ey, ez = px - gx0, py - gy0, pz - gz0
    gx, gy, gz = c1x2 * ex, c1x2 * ey, c1x2 * ez
    ax, ay, az = gx, gy, gz
    bsum = 0.0  # sum of L_i^2
    s_obst = 0.0  # S / (2 c2)
    floored = False
    deepest = -1
    worst = math.inf
    for i in range(m):
        j = 3 * i
        ox, oy, oz = op[j], op[j + 1], op[j + 2]
        evx, evy, evz = ov[j], ov[j + 1], ov[j + 2]
        r = rad[i]
        nx, ny, nz = px - ox, py - oy, pz - oz
        nn = nx * nx + ny * ny + nz * nz
        r2 = r * r
        h = nn - r2
        h_out[i] = h
        if h <= 0.0:
            depth = h / r2 if r2 > 0.0 else -math.inf
            if depth < worst:
                worst, deepest = depth, i
            continue
        if deepest >= 0:
            continue  # inside some zone: only h and the deepest zone matter from here on
        qx, qy, qz = gx0 - ox, gy0 - oy, gz0 - oz
        hg = qx * qx + qy * qy + qz * qz - r2
        hmin = margin * (2.0 * r + margin)  # (r + margin)^2 - r^2
        if hg < hmin or hg <= 0.0:  # hg = 0: a zero-radius obstacle at the goal
            if hmin <= 0.0:
                continue  # zero radius and zero margin at the goal: no barrier is definable
            hg = hmin
            floored = True
            kq = 0.0
        else:
            kq = (qx * evx + qy * evy + qz * evz) / hg
        lg = math.log(hg / h)
        bsum += lg * lg
        inv_h = 1.0 / h
        t = c2x2 * (lg * inv_h)
        gx -= t * nx
        gy -= t * ny
        gz -= t * nz
        # dV/do_i . eta_i = 2 c2 L_i (n.eta / h - q.eta / hg)  (q.eta term 0 when floored)
        s_obst += lg * ((nx * evx + ny * evy + nz * evz) * inv_h - kq)
    v1 = prm[P_C1] * (ex * ex + ey * ey + ez * ez) + prm[P_HALF_C2] * bsum
    return v1, gx, gy, gz, ax, ay, az, c2x2 * s_obst, floored, deepest


def navigate(
    gx: float,
    gy: float,
    gz: float,
    ax: float,
    ay: float,
    az: float,
    s_obst: float,
    floored: bool,
    prm: Any,
) -> tuple[float, float, float, int]:
    """Normalised gradient flow: saturating profile, clipped compensation, saddle side-step.

    Returns:
        (ux, uy, uz, limits mask).
    """
    limits = 0
    s = math.sqrt(gx * gx + gy * gy + gz * gz)
    a = math.sqrt(ax * ax + ay * ay + az * az)
    rx, ry, rz = gx - ax, gy - ay, gz - az
    rr = math.sqrt(rx * rx + ry * ry + rz * rz)
    ux, uy, uz = 0.0, 0.0, 0.0
    if s >= TINY:
        # k v tanh(s / s0) / s: the ratio stays accurate when s is small (tanh(x)/x -> 1).
        gain = prm[P_GAIN_V] * math.tanh(s / prm[P_SLOW_S]) / s
        comp = s_obst / s  # m/s along -grad/|grad| cancelling the obstacles' dV/dt
        comp, clipped = clip_rate(comp, prm[P_CMAX])
        if clipped:
            limits |= L_COMP
        total = gain + comp / s
        ux, uy, uz = -total * gx, -total * gy, -total * gz
    # Saddle side-step. Behind an obstacle on the goal line, attraction and repulsion cancel
    # (a saddle of V: |grad| << |attract| + |repulse|); the gradient flow then only pushes the
    # vehicle back along the line (forever, if the obstacle keeps coming head-on) and, in
    # discrete time, chatters on the stiff barrier. A component perpendicular to grad V leaves
    # dV/dt unchanged, so it is added there, fading in continuously as the cancellation ratio
    # drops below `saddle_ratio`. Not at a floored goal: that point is a true minimum (the
    # yield point) where a side-step would only orbit.
    denom = a + rr
    if prm[P_SIDE_SPEED] > 0.0 and not floored and denom > TINY:
        ratio = s / denom
        if ratio < prm[P_SADDLE_RATIO] and rr > TINY:
            if s >= TINY:
                dx, dy, dz = gx, gy, gz
            else:
                dx, dy, dz = ax, ay, az
            # t = d x Down (horizontal, perpendicular to d); d vertical -> d x North.
            tx, ty, tz = dy, -dx, 0.0
            tn = math.sqrt(tx * tx + ty * ty)
            if tn < 1e-9 * math.sqrt(dx * dx + dy * dy + dz * dz):
                tx, ty, tz = 0.0, dz, -dy
                tn = math.sqrt(ty * ty + tz * tz)
            if tn > 0.0:
                k = prm[P_SIDE_SPEED] * (1.0 - ratio / prm[P_SADDLE_RATIO]) / tn
                ux, uy, uz = ux + k * tx, uy + k * ty, uz + k * tz
                limits |= L_SADDLE
    return ux, uy, uz, limits


def escape(p: Any, g: Any, op: Any, ov: Any, i: int, prm: Any) -> tuple[float, float, float]:
    """Leave zone ``i`` radially at escape speed relative to the obstacle.

    At the exact centre the direction falls back to centre -> goal, then North.
    """
    j = 3 * i
    ox, oy, oz = op[j], op[j + 1], op[j + 2]
    d0, d1, d2 = p[0] - ox, p[1] - oy, p[2] - oz
    norm = math.sqrt(d0 * d0 + d1 * d1 + d2 * d2)
    if norm < 1e-9:
        d0, d1, d2 = g[0] - ox, g[1] - oy, g[2] - oz
        norm = math.sqrt(d0 * d0 + d1 * d1 + d2 * d2)
        if norm < 1e-9:
            d0, d1, d2, norm = 1.0, 0.0, 0.0, 1.0
    k = prm[P_ESCAPE_SPEED] / norm
    return ov[j] + k * d0, ov[j + 1] + k * d1, ov[j + 2] + k * d2


def default_law(
    p: Any,
    vel: Any,
    g: Any,
    yaw: float,
    goal_yaw: float,
    op: Any,
    ov: Any,
    oa: Any,
    rad: Any,
    kin: Any,
    prm: Any,
    was_captured: bool,
    out: Any,
    h_out: Any,
    rows: Any,
) -> int:
    """One evaluation of the law, and of the filter if ``prm[P_FILTER]`` is set.

    Args:
        p: Vehicle position NED (3).
        vel: Measured velocity NED (3).
        g: Goal position NED (3).
        yaw: Vehicle heading, rad.
        goal_yaw: Goal heading, rad.
        op: Obstacle centres, flat (3 m).
        ov: Obstacle velocities, flat (3 m).
        oa: Obstacle accelerations, flat (3 m): the filter's estimate (zeros: none).
        rad: Radii (m).
        kin: Keep-in planes, flat (`PLANE` values each; their number is ``prm[P_PLANES]``).
        prm: Parameters, see `pack_params`.
        was_captured: The law's memory.
        out: Written: ux, uy, uz, yaw rate, V, and 1.0 where `evade_gate` holds (`N_OUT`).
        h_out: Written: h_i (m).
        rows: Scratch for the filter rows (`ROW` values per obstacle, plane and cylinder).

    Returns:
        status | CAPTURED_BIT (next memory) | limits mask << LIMIT_SHIFT, status in `PHASES`.
    """
    if not inputs_valid(p, vel, g, yaw, goal_yaw, op, ov, rad, prm[P_MAX_ABS]):
        return ST_INVALID
    v1, gx, gy, gz, ax, ay, az, s_obst, floored, deepest = blf_field(p, g, op, ov, rad, prm, h_out)
    limits = 0
    dx_, dy_, dz_ = p[0] - g[0], p[1] - g[1], p[2] - g[2]
    dist = math.sqrt(dx_ * dx_ + dy_ * dy_ + dz_ * dz_)
    captured = dist < prm[P_RELEASE] if was_captured else dist < prm[P_CAPTURE]
    if deepest >= 0:
        ux, uy, uz = escape(p, g, op, ov, deepest, prm)
        status = ST_ESCAPE
        v1 = math.nan
    else:
        ux, uy, uz, limits = navigate(gx, gy, gz, ax, ay, az, s_obst, floored, prm)
        if captured:
            status = ST_CAPTURED
        elif floored:
            status = ST_GOAL_YIELD
        else:
            status = ST_NAVIGATE
    ux, uy, uz, speed, clipped = clip_speed(ux, uy, uz, prm[P_LAW_VMAX])
    if clipped:
        limits |= L_SPEED
    # Heading: a multirotor's nose does not constrain its motion, so yaw only serves the
    # camera/tracker: along the travel direction while moving, goal yaw when slow or held.
    moving = status != ST_CAPTURED and speed > prm[P_YAW_TRAVEL]
    target = math.atan2(uy, ux) if moving else goal_yaw
    yaw_rate, clipped = clip_rate(prm[P_YAW_GAIN] * wrap_pi(target - yaw), prm[P_LAW_RMAX])
    if clipped:
        limits |= L_YAW_RATE
    if not math.isfinite(ux + uy + uz + yaw_rate):
        return ST_NUMERIC
    if prm[P_FILTER] != 0.0:
        # Keep-in rows first, obstacles last: where a limit and a zone conflict (an obstacle
        # sinking onto a vehicle at the floor), the last projection wins, and the limits have
        # their margin to give.
        count = keep_in_rows(p, vel, kin, prm, rows, 0)
        count = sphere_rows(p, vel, op, ov, oa, rad, prm, rows, count)
        ux, uy, uz, yaw_rate, more = filter_command(ux, uy, uz, yaw_rate, vel, rows, count, prm)
        limits |= more
        if not (math.isfinite(ux) and math.isfinite(uy) and math.isfinite(uz)):
            return ST_NUMERIC
        gate = prm[P_EVADE] != 0.0 and evade_gate(p, vel, op, ov, rad, prm)
    else:
        gate = False
    out[O_GATE] = 1.0 if gate else 0.0
    out[O_UX] = ux
    out[O_UY] = uy
    out[O_UZ] = uz
    out[O_YAW_RATE] = yaw_rate
    out[O_V1] = v1
    return status | (CAPTURED_BIT if captured else 0) | (limits << LIMIT_SHIFT)


# -- backends -----------------------------------------------------------------------------------

#: numba's cache is keyed on this file's content, but `frames.wrap_pi` (the one angle wrap,
#: compiled into the kernel) lives in frames.py: a change there would leave a stale kernel in
#: every cache. So this file carries the hash of its source; test_kernel.py fails until it is
#: updated, and updating it changes this file, which invalidates the caches.
WRAP_PI_SOURCE_SHA256 = "ec94d4cf9f2e418ca48b251efb2a52a36c86046a9688673caed81f9d7ed07298"

#: Called by `default_law`: compiled into it.
_HELPERS = (
    clip_speed,
    clip_rate,
    wrap_pi,
    sphere_rows,
    keep_in_rows,
    lag_rows,
    project_cyclic,
    evade_gate,
    filter_command,
    inputs_valid,
    blf_field,
    navigate,
    escape,
)

_SIGNATURE = (
    "int64(float64[::1], float64[::1], float64[::1], float64, float64, float64[::1],"
    " float64[::1], float64[::1], float64[::1], float64[::1], float64[::1], boolean,"
    " float64[::1],"
    " float64[::1], float64[::1])"
)

KernelFn = Callable[..., int]

_compiled: list[KernelFn | None] = []
_registered: list[bool] = []


def _jit(numba: Any, *, cache: bool) -> KernelFn:
    """Compile `default_law` and the functions it calls.

    error_model="numpy": a division by zero gives inf/nan, which the finite checks turn into a
    hover, instead of raising in the middle of a tick. numba's cache checks this file's
    timestamp, so every function compiled into the kernel lives in this file.
    """
    if not _registered:
        from numba.extending import register_jitable

        for fn in _HELPERS:
            # A compiled twin for calls from compiled code; `fn` itself stays plain Python.
            register_jitable(error_model="numpy")(fn)
        _registered.append(True)
    jitted: KernelFn = numba.njit(_SIGNATURE, cache=cache, nogil=True, error_model="numpy")(
        default_law
    )
    return jitted


def load_compiled() -> KernelFn | None:
    """`default_law` compiled by numba, or None if numba is not importable (compiled once).

    The first call in a fresh install compiles (a few seconds) and writes numba's cache beside
    this module or in ``NUMBA_CACHE_DIR``; later processes load it (~0.1 s after numba's own
    ~0.2 s import). Without a writable cache location it compiles in memory in every process.
    """
    if not _compiled:
        try:
            # Imported here, not at the top: numba costs ~90 MB and ~0.2 s to import, and only
            # the compiled backend needs it.
            import numba
        except ImportError:
            _compiled.append(None)
        else:
            try:
                fn: KernelFn = _jit(numba, cache=True)
            except RuntimeError:
                # No writable cache location (a read-only install without NUMBA_CACHE_DIR):
                # compile in memory, once per process.
                fn = _jit(numba, cache=False)
            _compiled.append(fn)
    return _compiled[0]


def kernel_for(backend: str) -> tuple[KernelFn, str]:
    """The `default_law` to call for a backend, and the backend it really is.

    ``python``: the plain functions. ``compiled``: numba's, or `DependencyError` if numba is
    not importable. ``auto``: numba's where it is importable, else the plain functions.
    """
    if backend == "python":
        return default_law, "python"
    if backend not in ("auto", "compiled"):
        raise ValueError(f"unknown backend {backend!r}; choose from auto, python, compiled")
    fn = load_compiled()
    if fn is not None:
        return fn, "compiled"
    if backend == "compiled":
        raise DependencyError(
            "the compiled backend needs numba, which is not importable here: install "
            "blf-companion[fast], or choose backend auto or python"
        )
    return default_law, "python"


def pack_params(
    law: Any,
    *,
    law_vmax_m_s: float,
    law_rmax_rad_s: float,
    max_abs_input: float,
) -> FloatArray:
    """The parameter vector of `default_law` for the law alone (`pack_filter` adds the filter).

    Each product is the sub-expression the law would otherwise evaluate first (Python
    multiplies left to right), so precomputing it changes no rounding.

    Args:
        law: `HolonomicParams`.
        law_vmax_m_s: The law's speed limit.
        law_rmax_rad_s: The law's yaw-rate limit.
        max_abs_input: Largest plausible input magnitude (`base.MAX_ABS_INPUT`).
    """
    prm = np.zeros(N_PARAMS)
    prm[P_C1] = law.c1
    prm[P_C1X2] = 2.0 * law.c1
    prm[P_HALF_C2] = 0.5 * law.c2
    prm[P_C2X2] = 2.0 * law.c2
    prm[P_MARGIN] = law.goal_margin_m
    prm[P_CAPTURE] = law.capture_radius_m
    prm[P_RELEASE] = law.release_radius_m
    prm[P_LAW_VMAX] = law_vmax_m_s
    prm[P_GAIN_V] = law.speed_gain * law.cruise_speed_m_s
    prm[P_SLOW_S] = 2.0 * law.c1 * law.slow_radius_m
    prm[P_CMAX] = law.max_compensation_m_s
    prm[P_SIDE_SPEED] = law.saddle_side_speed_m_s
    prm[P_SADDLE_RATIO] = law.saddle_ratio
    prm[P_ESCAPE_SPEED] = law.escape_speed_m_s
    prm[P_YAW_GAIN] = law.yaw_gain_per_s
    prm[P_YAW_TRAVEL] = law.yaw_travel_speed_m_s
    prm[P_LAW_RMAX] = law_rmax_rad_s
    prm[P_MAX_ABS] = max_abs_input
    return prm


def pack_filter(
    prm: FloatArray,
    safety: Any,
    *,
    sweeps: int,
    tau_s: float,
    vmax_m_s: float,
    rmax_rad_s: float,
    max_accel_m_s2: float,
    planes: int = 0,
    cylinder: tuple[float, float, float] | None = None,
) -> FloatArray:
    """Switch the filter on in ``prm`` (in place) and set its parameters; returns ``prm``.

    Args:
        prm: From `pack_params` (or zeros, for the filter behind another law).
        safety: `SafetyParams` (gains, acceleration clip).
        sweeps: Most cyclic-projection sweeps.
        tau_s: Velocity time constant assumed by the filter.
        vmax_m_s: The filter's speed limit.
        rmax_rad_s: The filter's yaw-rate limit.
        max_accel_m_s2: The filter's acceleration limit (used with ``clip_accel``).
        planes: Number of keep-in planes (``kin`` holds them).
        cylinder: The keep-in cylinder (north, east, radius), or None.
    """
    g1, g2 = safety.g1_per_s, safety.g2_per_s
    prm[P_FILTER] = 1.0
    prm[P_EVADE] = 1.0 if safety.evade else 0.0
    prm[P_EVADE_G] = safety.evade_gain_per_s
    prm[P_G1G2] = g1 * g2
    prm[P_PLANES] = planes
    if cylinder is not None:
        prm[P_CYL] = 1.0
        prm[P_CYL_N], prm[P_CYL_E] = cylinder[0], cylinder[1]
        prm[P_CYL_R2] = cylinder[2] * cylinder[2]
    prm[P_TAU] = tau_s
    prm[P_G12] = g1 + g2
    prm[P_HALF_G1G2] = 0.5 * g1 * g2
    prm[P_SWEEPS] = sweeps
    prm[P_CLIP_ACCEL] = 1.0 if safety.clip_accel else 0.0
    prm[P_DMAX] = max_accel_m_s2 * tau_s
    prm[P_VMAX] = vmax_m_s
    prm[P_RMAX] = rmax_rad_s
    return prm
