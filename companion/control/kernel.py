"""Compiled kernel of the default law (holonomic BLF + lag-aware CBF filter + limits).

Why: the default law is ~70 float operations per obstacle plus a fixed tail (heading, clips).
In pure Python the tail alone costs ~7 us and each obstacle ~1.5 us; numpy pays ~3 us per call
of overhead. Both miss the budget of 10 us per evaluation for m <= 10 and 100 us for m = 1000.
numba compiles this module's loop to machine code once (cached on disk beside the module, or
in ``NUMBA_CACHE_DIR``); a call then costs well under a microsecond plus a few nanoseconds per
obstacle.

This is a line-by-line port of the pure-Python reference: `HolonomicBLF.step` on its scalar path
(`blf_field_scalar`, `command_from_field`) followed by `SafetyFilter.filter_command` on its
scalar path (`halfspaces_scalar`, `project_cyclic`, the clips). Same expressions in the same
order, so the results are bit for bit the reference's (tests/unit/test_kernel.py compares the
two on random states, every phase and every limit). A change to the law must be made in both
places.

The kernel is pure: arrays in, numbers out, no I/O. `load_kernel` returns None when numba is
not importable, and the caller then uses the Python reference.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from typing import Any

import numpy as np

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
N_PARAMS = 26

# Layout of the output vector ``out``.
O_UX, O_UY, O_UZ, O_YAW_RATE, O_V1 = 0, 1, 2, 3, 4
N_OUT = 5

# Status (return value): the phase, or an error.
PHASES = ("navigate", "captured", "goal_yield", "escape", "invalid_input", "numeric_fallback")
ST_NAVIGATE, ST_CAPTURED, ST_GOAL_YIELD, ST_ESCAPE, ST_INVALID, ST_NUMERIC = range(6)

# Bits of the limits mask (the return value's bits 8 and up).
LIMIT_NAMES = ("speed", "yaw_rate", "compensation", "saddle", "cbf", "accel")
L_SPEED, L_YAW_RATE, L_COMP, L_SADDLE, L_CBF, L_ACCEL = (1 << i for i in range(6))
LIMIT_SHIFT = 8
CAPTURED_BIT = 1 << 7

_TINY = 1e-12  # as holonomic._TINY


def default_law(  # noqa: PLR0917  (a numba kernel takes positional arguments only)
    p: Any,
    vel: Any,
    g: Any,
    yaw: float,
    goal_yaw: float,
    op: Any,
    ov: Any,
    rad: Any,
    prm: Any,
    was_captured: bool,
    out: Any,
    h_out: Any,
) -> int:
    """One evaluation of the default law.

    Args:
        p: Vehicle position NED (3,).
        vel: Measured velocity NED (3,).
        g: Goal position NED (3,).
        yaw: Vehicle heading, rad.
        goal_yaw: Goal heading, rad.
        op: Obstacle centres (m, 3).
        ov: Obstacle velocities (m, 3).
        rad: Radii (m,).
        prm: Parameters, see `pack_params`.
        was_captured: The law's memory.
        out: Written: ux, uy, uz, yaw rate, V (length `N_OUT`).
        h_out: Written: h_i (m,).

    Returns:
        status | CAPTURED_BIT (next memory) | limits mask << LIMIT_SHIFT, status in `PHASES`.
    """
    m = rad.shape[0]
    px, py, pz = p[0], p[1], p[2]
    vx, vy, vz = vel[0], vel[1], vel[2]
    gx0, gy0, gz0 = g[0], g[1], g[2]
    # The checks of prepare_inputs: nan, inf and implausible magnitudes are invalid.
    head = abs(px) + abs(py) + abs(pz) + abs(vx) + abs(vy) + abs(vz)
    head = head + abs(gx0) + abs(gy0) + abs(gz0)
    if not head + abs(yaw) + abs(goal_yaw) <= prm[P_MAX_ABS]:
        return ST_INVALID
    if m > 0:
        total = 0.0
        rmin = math.inf
        for i in range(m):
            total += abs(op[i, 0]) + abs(op[i, 1]) + abs(op[i, 2])
            total += abs(ov[i, 0]) + abs(ov[i, 1]) + abs(ov[i, 2])
            total += rad[i]
            rmin = min(rmin, rad[i])
        if not total <= prm[P_MAX_ABS] * m or not rmin >= 0.0:
            return ST_INVALID

    c1 = prm[P_C1]
    c2x2 = prm[P_C2X2]
    margin = prm[P_MARGIN]
    tau_s = prm[P_TAU]
    g12 = prm[P_G12]
    half_g1g2 = prm[P_HALF_G1G2]
    c1x2 = prm[P_C1X2]
    ex, ey, ez = px - gx0, py - gy0, pz - gz0
    gx, gy, gz = c1x2 * ex, c1x2 * ey, c1x2 * ez
    ax, ay, az = gx, gy, gz
    bsum = 0.0
    s_obst = 0.0
    floored = False
    deepest = -1
    worst = math.inf
    hs_n = 0
    # Half-spaces n.u >= b, rows (nx, ny, nz, b, |n|^2), degenerate ones (n = 0) omitted.
    hsp = np.empty((m, 5))
    for i in range(m):
        ox, oy, oz = op[i, 0], op[i, 1], op[i, 2]
        evx, evy, evz = ov[i, 0], ov[i, 1], ov[i, 2]
        r = rad[i]
        nx, ny, nz = px - ox, py - oy, pz - oz
        nn = nx * nx + ny * ny + nz * nz
        r2 = r * r
        h = nn - r2
        h_out[i] = h
        if nn > 1e-18:
            wx, wy, wz = vx - evx, vy - evy, vz - evz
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
                    + half_g1g2 * h
                )
            )
            hsp[hs_n, 0] = nx
            hsp[hs_n, 1] = ny
            hsp[hs_n, 2] = nz
            hsp[hs_n, 3] = b
            hsp[hs_n, 4] = nn
            hs_n += 1
        if h <= 0.0:
            depth = h / r2 if r2 > 0.0 else -math.inf
            if depth < worst:
                worst, deepest = depth, i
            continue
        if deepest >= 0:
            continue
        qx, qy, qz = gx0 - ox, gy0 - oy, gz0 - oz
        hg = qx * qx + qy * qy + qz * qz - r2
        hmin = margin * (2.0 * r + margin)
        if hg < hmin or hg <= 0.0:  # hg = 0: a zero-radius obstacle at the goal
            if hmin <= 0.0:
                continue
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
        s_obst += lg * ((nx * evx + ny * evy + nz * evz) * inv_h - kq)
    v1_field = c1 * (ex * ex + ey * ey + ez * ez) + prm[P_HALF_C2] * bsum
    s_obst = c2x2 * s_obst

    # command_from_field
    limits = 0
    dx_, dy_, dz_ = px - gx0, py - gy0, pz - gz0
    dist = math.sqrt(dx_ * dx_ + dy_ * dy_ + dz_ * dz_)
    captured = dist < prm[P_RELEASE] if was_captured else dist < prm[P_CAPTURE]
    if deepest >= 0:
        # _escape: leave zone `deepest` radially at escape speed relative to the obstacle.
        ox, oy, oz = op[deepest, 0], op[deepest, 1], op[deepest, 2]
        d0, d1, d2 = px - ox, py - oy, pz - oz
        norm = math.sqrt(d0 * d0 + d1 * d1 + d2 * d2)
        if norm < 1e-9:
            d0, d1, d2 = gx0 - ox, gy0 - oy, gz0 - oz
            norm = math.sqrt(d0 * d0 + d1 * d1 + d2 * d2)
            if norm < 1e-9:
                d0, d1, d2, norm = 1.0, 0.0, 0.0, 1.0
        k = prm[P_ESCAPE_SPEED] / norm
        ux = ov[deepest, 0] + k * d0
        uy = ov[deepest, 1] + k * d1
        uz = ov[deepest, 2] + k * d2
        status = ST_ESCAPE
        v1 = math.nan
    else:
        # _navigate: normalised gradient flow, clipped compensation, saddle side-step.
        s = math.sqrt(gx * gx + gy * gy + gz * gz)
        a = math.sqrt(ax * ax + ay * ay + az * az)
        rx, ry, rz = gx - ax, gy - ay, gz - az
        rr = math.sqrt(rx * rx + ry * ry + rz * rz)
        ux, uy, uz = 0.0, 0.0, 0.0
        if s >= _TINY:
            gain = prm[P_GAIN_V] * math.tanh(s / prm[P_SLOW_S]) / s
            comp = s_obst / s
            cmax = prm[P_CMAX]
            if abs(comp) > cmax:
                comp = math.copysign(cmax, comp)
                limits |= L_COMP
            total = gain + comp / s
            ux, uy, uz = -total * gx, -total * gy, -total * gz
        denom = a + rr
        if prm[P_SIDE_SPEED] > 0.0 and not floored and denom > _TINY:
            ratio = s / denom
            if ratio < prm[P_SADDLE_RATIO] and rr > _TINY:
                if s >= _TINY:
                    dx, dy, dz = gx, gy, gz
                else:
                    dx, dy, dz = ax, ay, az
                tx, ty, tz = dy, -dx, 0.0
                tn = math.sqrt(tx * tx + ty * ty)
                if tn < 1e-9 * math.sqrt(dx * dx + dy * dy + dz * dz):
                    tx, ty, tz = 0.0, dz, -dy
                    tn = math.sqrt(ty * ty + tz * tz)
                if tn > 0.0:
                    k = prm[P_SIDE_SPEED] * (1.0 - ratio / prm[P_SADDLE_RATIO]) / tn
                    ux, uy, uz = ux + k * tx, uy + k * ty, uz + k * tz
                    limits |= L_SADDLE
        v1 = v1_field
        if captured:
            status = ST_CAPTURED
        elif floored:
            status = ST_GOAL_YIELD
        else:
            status = ST_NAVIGATE
    speed = math.sqrt(ux * ux + uy * uy + uz * uz)
    vmax = prm[P_LAW_VMAX]
    if speed > vmax:
        scale = vmax / speed
        ux, uy, uz = ux * scale, uy * scale, uz * scale
        speed = vmax
        limits |= L_SPEED
    moving = status != ST_CAPTURED and speed > prm[P_YAW_TRAVEL]
    target = math.atan2(uy, ux) if moving else goal_yaw
    # holonomic.wrap_angle_rad inlined (numba follows Python's float modulo).
    yaw_rate = prm[P_YAW_GAIN] * ((target - yaw + math.pi) % (2.0 * math.pi) - math.pi)
    rmax = prm[P_LAW_RMAX]
    if abs(yaw_rate) > rmax:
        yaw_rate = math.copysign(rmax, yaw_rate)
        limits |= L_YAW_RATE
    if not math.isfinite(ux + uy + uz + yaw_rate):
        return ST_NUMERIC

    # The filter: cyclic projection onto the half-spaces, then the clips.
    if m > 0:
        sweeps = int(prm[P_SWEEPS])
        changed = False
        for _ in range(sweeps):
            moved = False
            for j in range(hs_n):
                nx, ny, nz, b, nn = hsp[j, 0], hsp[j, 1], hsp[j, 2], hsp[j, 3], hsp[j, 4]
                gap = b - (nx * ux + ny * uy + nz * uz)
                if gap > 0.0:
                    k = gap / nn
                    ux += k * nx
                    uy += k * ny
                    uz += k * nz
                    moved = True
            if not moved:
                break
            changed = True
        if changed:
            limits |= L_CBF
    if prm[P_CLIP_ACCEL] != 0.0:
        dmax = prm[P_DMAX]
        d0, d1, d2 = ux - vx, uy - vy, uz - vz
        dn = math.sqrt(d0 * d0 + d1 * d1 + d2 * d2)
        if dn > dmax:
            k = dmax / dn
            ux, uy, uz = vx + k * d0, vy + k * d1, vz + k * d2
            limits |= L_ACCEL
    speed = math.sqrt(ux * ux + uy * uy + uz * uz)
    if speed > prm[P_VMAX]:
        k = prm[P_VMAX] / speed
        ux, uy, uz = ux * k, uy * k, uz * k
        limits |= L_SPEED
    if abs(yaw_rate) > prm[P_RMAX]:
        yaw_rate = math.copysign(prm[P_RMAX], yaw_rate)
        limits |= L_YAW_RATE
    if not (math.isfinite(ux) and math.isfinite(uy) and math.isfinite(uz)):
        return ST_NUMERIC
    out[O_UX] = ux
    out[O_UY] = uy
    out[O_UZ] = uz
    out[O_YAW_RATE] = yaw_rate
    out[O_V1] = v1
    return status | (CAPTURED_BIT if captured else 0) | (limits << LIMIT_SHIFT)


_SIGNATURE = (
    "int64(float64[:], float64[:], float64[:], float64, float64, float64[:, :],"
    " float64[:, :], float64[:], float64[::1], boolean, float64[::1], float64[::1])"
)

KernelFn = Callable[..., int]


def _jit(numba: Any, *, cache: bool) -> KernelFn:
    """Compile `default_law`.

    error_model="numpy": a division by zero gives inf/nan, which the finite checks turn into a
    hover, instead of raising in the middle of a tick.
    """
    jitted: KernelFn = numba.njit(_SIGNATURE, cache=cache, nogil=True, error_model="numpy")(
        default_law
    )
    return jitted


_compiled: list[KernelFn | None] = []


def load_kernel() -> KernelFn | None:
    """The compiled `default_law`, or None if numba is not importable (compiled once).

    The first call in a fresh install compiles (about 1.5 s on this machine) and writes numba's
    cache beside this module or in ``NUMBA_CACHE_DIR``; later processes load it (~0.1 s
    after numba's own ~0.2 s import). Without a writable cache location it compiles in
    memory in every process.
    """
    if not _compiled:
        try:
            # Imported here, not at the top: numba costs ~0.2 s to import and only the default
            # law needs it.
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


def pack_params(
    law: Any,
    *,
    law_vmax_m_s: float,
    law_rmax_rad_s: float,
    safety: Any,
    tau_s: float,
    vmax_m_s: float,
    rmax_rad_s: float,
    max_accel_m_s2: float,
    max_abs_input: float,
) -> Any:
    """The parameter vector of `default_law`.

    Each product is the sub-expression the Python reference evaluates first (Python multiplies
    left to right), so precomputing it changes no rounding.

    Args:
        law: `HolonomicParams`.
        law_vmax_m_s: The inner law's speed limit.
        law_rmax_rad_s: The inner law's yaw-rate limit.
        safety: `SafetyParams`.
        tau_s: Velocity time constant assumed by the filter.
        vmax_m_s: The filter's speed limit.
        rmax_rad_s: The filter's yaw-rate limit.
        max_accel_m_s2: The filter's acceleration limit (used with ``clip_accel``).
        max_abs_input: Largest plausible input magnitude (`base.MAX_ABS_INPUT`).
    """
    g1, g2 = safety.g1_per_s, safety.g2_per_s
    prm = np.zeros(N_PARAMS)
    prm[P_C1] = law.c1
    prm[P_C1X2] = 2.0 * law.c1
    prm[P_HALF_C2] = 0.5 * law.c2
    prm[P_C2X2] = 2.0 * law.c2
    prm[P_MARGIN] = law.goal_margin_m
    prm[P_TAU] = tau_s
    prm[P_G12] = g1 + g2
    prm[P_HALF_G1G2] = 0.5 * g1 * g2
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
    prm[P_SWEEPS] = safety.sweeps
    prm[P_CLIP_ACCEL] = 1.0 if safety.clip_accel else 0.0
    prm[P_DMAX] = max_accel_m_s2 * tau_s
    prm[P_VMAX] = vmax_m_s
    prm[P_RMAX] = rmax_rad_s
    prm[P_MAX_ABS] = max_abs_input
    return prm
