#!/usr/bin/env python3
"""Velocity step response of a real autopilot SITL (the numbers behind the filter's ``tau_s``).

Runs an EXISTING SITL build (it builds nothing): ArduCopter (``--ardupilot BIN``) or PX4 SIH
(``--px4 ROOTFS``), in a temporary directory on free ports, through the real-autopilot tier's
harness (``tests/sitl/sitl_harness.py``). The vehicle hovers at 5 m in GUIDED / OFFBOARD; the
script streams velocity + yaw-rate setpoints at 50 Hz (SET_POSITION_TARGET_LOCAL_NED, type_mask
1479, what the daemon sends) with steps 0 -> A -> 0 on north and on down, and records
LOCAL_POSITION_NED at 50 Hz on the same link (receive time, monotonic).

Per step it fits v(t) = v0 + (v1 - v0) (1 - exp(-(t - t_step - d) / tau)) for t > t_step + d
(least squares over a grid of d and tau), and reports the peak acceleration and jerk of the
measured velocity (differences smoothed over 60 ms) and the overshoot. ``--json`` prints rows.

    python scripts/sitl/step_response.py --ardupilot ~/ardupilot/build/sitl/bin/arducopter
    python scripts/sitl/step_response.py --px4 ~/PX4-Autopilot/build/px4_sitl_default/rootfs
"""

from __future__ import annotations

import argparse
import json
import math
import sys
import time
from pathlib import Path
from typing import Any

import numpy as np

ROOT = Path(__file__).resolve().parents[2]
sys.path.insert(0, str(ROOT / "tests" / "sitl"))

import sitl_harness as h  # noqa: E402

RATE_HZ = 50.0


def stream(g: h.GroundLink, vel: tuple[float, float, float], seconds: float) -> list[float]:
    """Send one setpoint every 20 ms for ``seconds``; return the send times."""
    times = []
    t_next = time.monotonic()
    end = t_next + seconds
    while time.monotonic() < end:
        g.send_velocity(vel)
        times.append(time.monotonic())
        t_next += 1.0 / RATE_HZ
        time.sleep(max(0.0, t_next - time.monotonic()))
    return times


def fit_step(t: np.ndarray, v: np.ndarray, t_step: float, v0: float, v1: float) -> dict[str, float]:
    """First order plus dead time, by grid search; and the measured peak accel and jerk."""
    before = (t >= t_step - 0.3) & (t < t_step)
    if before.any():
        # The measured velocity at the step, not the nominal one: after a slow "on" edge the
        # vehicle may not have reached the commanded speed when the "off" step comes.
        v0 = float(np.mean(v[before]))
    sel = (t >= t_step - 0.2) & (t <= t_step + 4.0)
    t, v = t[sel] - t_step, v[sel]
    best = (math.inf, 0.0, 0.0)
    for d in np.arange(0.0, 0.61, 0.01):
        for tau in np.arange(0.05, 3.01, 0.01):
            model = np.where(t > d, v0 + (v1 - v0) * (1.0 - np.exp(-(t - d) / tau)), v0)
            err = float(np.mean((model - v) ** 2))
            if err < best[0]:
                best = (err, float(d), float(tau))
    rmse, d, tau = math.sqrt(best[0]), best[1], best[2]
    # Peak acceleration / jerk from the measured velocity (central differences over ~60 ms).
    k = 3
    dt = t[2 * k :] - t[: -2 * k]
    acc = (v[2 * k :] - v[: -2 * k]) / dt
    ta = t[k:-k]
    jerk = (acc[2 * k :] - acc[: -2 * k]) / (ta[2 * k :] - ta[: -2 * k])
    sign = 1.0 if v1 >= v0 else -1.0
    # The time to 63 % and 90 % of the step (no model), and the first response (5 %).
    frac = (v - v0) / (v1 - v0)

    def first(x: float) -> float:
        idx = np.nonzero(frac >= x)[0]
        return float(t[idx[0]]) if idx.size else math.nan

    overshoot = float(np.max(sign * (v - v1))) / abs(v1 - v0) if v1 != v0 else 0.0
    return {
        "delay_s": d,
        "tau_s": tau,
        "rmse_m_s": rmse,
        "t5_s": first(0.05),
        "t63_s": first(0.632),
        "t90_s": first(0.9),
        "peak_accel_m_s2": float(np.max(sign * acc)),
        "peak_jerk_m_s3": float(np.max(np.abs(jerk))),
        "overshoot": max(overshoot, 0.0),
    }


def takeoff(f: h.Flight, height_m: float) -> None:
    """Arm and climb to ``height_m`` in the guided mode."""
    g = f.ground
    if f.sitl.autopilot == "ardupilot":
        g.set_mode("GUIDED")
        g.wait_mode(("GUIDED",), 10.0)
        h.wait_for(lambda: g.command(400, 1.0) or g.armed, 20.0, "armed", poll_s=1.0)
        g.command(22, 0, 0, 0, 0, 0, 0, height_m)
        h.wait_for(lambda: g.height_m() > height_m - 0.2, 40.0, "takeoff")
    else:
        stream(g, (0.0, 0.0, 0.0), 1.5)
        g.set_mode("OFFBOARD")
        t_end = time.monotonic() + 20.0
        while not (g.armed and g.mode == "OFFBOARD"):
            if time.monotonic() > t_end:
                raise TimeoutError(f"PX4 not armed in OFFBOARD: {g.mode}")
            g.command(400, 1.0)
            g.set_mode("OFFBOARD")
            stream(g, (0.0, 0.0, 0.0), 0.5)
        while g.height_m() < height_m - 0.2:
            stream(g, (0.0, 0.0, -1.0), 0.2)
    stream(f.ground, (0.0, 0.0, 0.0), 4.0)


def go_back(g: h.GroundLink, target: tuple[float, float, float], timeout_s: float = 30.0) -> None:
    """Fly back to ``target`` at up to 1.5 m/s (proportional), then hover 2 s."""
    end = time.monotonic() + timeout_s
    while time.monotonic() < end:
        err = [t - p for t, p in zip(target, g.last().pos, strict=True)]
        if math.hypot(*err) < 0.2:
            break
        cmd = [0.8 * e for e in err]
        norm = math.hypot(*cmd)
        if norm > 1.5:
            cmd = [c * 1.5 / norm for c in cmd]
        stream(g, (cmd[0], cmd[1], cmd[2]), 0.1)
    stream(g, (0.0, 0.0, 0.0), 2.0)


def measure(f: h.Flight, amplitudes: list[float], settle_s: float) -> list[dict[str, Any]]:
    """The step sequence on north (each amplitude) and down (+-0.5 m/s), fitted afterwards.

    Nothing slow runs between setpoints (PX4 leaves OFFBOARD after COM_OF_LOSS_T, 1 s): the
    fits run once the sequence is over.
    """
    g = f.ground
    plan: list[tuple[str, int, float]] = [("north", 0, a) for a in amplitudes]
    plan += [("down", 2, 0.5), ("down", 2, -0.5)]
    home = g.last().pos
    steps = []
    for axis, i, amp in plan:
        vel = [0.0, 0.0, 0.0]
        vel[i] = amp
        t_on = stream(g, (vel[0], vel[1], vel[2]), settle_s)[0]
        t_off = stream(g, (0.0, 0.0, 0.0), settle_s)[0]
        steps.append((axis, i, amp, t_on, t_off))
        # Back over the start point (a proportional return), so the next step has room.
        go_back(g, home)
    rows: list[dict[str, Any]] = []
    for axis, i, amp, t_on, t_off in steps:
        samples = g.rec.between(t_on - 1.0, t_off + settle_s)
        t = np.array([s.t for s in samples])
        v = np.array([s.vel[i] for s in samples])
        for edge, t_step, v0, v1 in (("on", t_on, 0.0, amp), ("off", t_off, amp, 0.0)):
            row = {"autopilot": f.sitl.name, "version": f.sitl.version, "axis": axis,
                   "step_m_s": amp, "edge": edge, **fit_step(t, v, t_step, v0, v1),
                   "t_s": [round(x - t_step, 3) for x in t.tolist()],
                   "v_m_s": [round(x, 3) for x in v.tolist()]}  # fmt: skip
            rows.append(row)
            print(json.dumps({k: round(x, 3) if isinstance(x, float) else x
                              for k, x in row.items() if k not in ("t_s", "v_m_s")}),
                  flush=True)  # fmt: skip
    return rows


def main() -> int:
    """CLI."""
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawTextHelpFormatter)
    h.add_sitl_arguments(p)
    p.add_argument("--amplitudes", type=float, nargs="+", default=[1.0, 2.0, 3.0])
    p.add_argument("--settle-s", type=float, default=6.0)
    p.add_argument("--param", action="append", default=[], metavar="NAME=VALUE")
    p.add_argument("--json", type=Path, help="write all rows to this file")
    args = p.parse_args()
    sitl = h.sitl_from_arguments(args, "blf-step-")
    f = h.Flight(sitl)
    try:
        # ArduCopter arms in GUIDED only with the throttle low; GUIDED ignores the sticks.
        f.boot(sticks=h.STICKS_AT_REST if args.ardupilot else None)
        f.ground.request_streams(RATE_HZ)
        for item in args.param:
            name, value = item.split("=", 1)
            f.ground.set_param(name, float(value))
        print(f"# {sitl.name} {sitl.version}: armable after {f.armable_after_s:.1f} s", flush=True)
        takeoff(f, 5.0)
        rows = measure(f, args.amplitudes, args.settle_s)
        if args.json is not None:
            args.json.write_text(json.dumps(rows, indent=1), encoding="utf-8")
    finally:
        f.close()
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
