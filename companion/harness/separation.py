"""The fleet's separation judge: the closest approach of every pair, from the mocks' truth."""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from typing import Any

import numpy as np

__all__ = ["min_pairwise_separation"]


def min_pairwise_separation(
    reports: Sequence[Mapping[str, Any]], step_s: float = 0.01
) -> list[dict[str, Any]]:
    """Minimum centre distance of every pair of vehicles, from the mocks' ground truth.

    Alignment: each mock samples its true position at 10 Hz of ITS sim time since ITS start;
    ``report["sim_clock"]`` maps that to UTC (``utc_at_sim0_ns + t_s / speed_factor``). Both
    trajectories are interpolated linearly onto one UTC grid (``step_s``) over the time both
    mocks ran, and the distance is taken at every grid point. At the demo's speeds (< 2 m/s,
    accelerations < 3 m/s^2) the interpolation is within a few millimetres of the truth.

    Returns:
        One entry per pair ``(i, j)``, i < j: ``{"pair": [i, j], "min_separation_m",
        "t_s"}`` with ``t_s`` the instant in vehicle i's sim time.
    """
    lines = []
    for r in reports:
        clock = r["sim_clock"]
        t0_s = clock["utc_at_sim0_ns"] * 1e-9
        traj = r["trajectory"]
        t_utc = t0_s + np.array([s["t_s"] for s in traj], dtype=np.float64) / clock["speed_factor"]
        pos = np.array([s["pos_ned_m"] for s in traj], dtype=np.float64).reshape(-1, 3)
        lines.append((t0_s, clock["speed_factor"], t_utc, pos))
    out: list[dict[str, Any]] = []
    for i in range(len(lines)):
        for j in range(i + 1, len(lines)):
            t0_i, speed_i, ti, pi = lines[i]
            _, _, tj, pj = lines[j]
            lo, hi = max(ti[0], tj[0]), min(ti[-1], tj[-1])
            if not hi > lo:
                out.append({"pair": [i, j], "min_separation_m": None, "t_s": None})
                continue
            grid = np.arange(lo, hi, step_s)
            a = np.column_stack([np.interp(grid, ti, pi[:, k]) for k in range(3)])
            b = np.column_stack([np.interp(grid, tj, pj[:, k]) for k in range(3)])
            d = np.linalg.norm(a - b, axis=1)
            k_min = int(np.argmin(d))
            out.append(
                {
                    "pair": [i, j],
                    "min_separation_m": round(float(d[k_min]), 4),
                    "t_s": round(float((grid[k_min] - t0_i) * speed_i), 3),
                }
            )
    return out
