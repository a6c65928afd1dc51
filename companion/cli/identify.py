"""``companion identify LOG [--json]``: the autopilot's velocity response fitted from a flight log.

The same recursive identifier the daemon runs in flight (`companion.ident`), over the whole log
(memory: the flight), on the ticks whose setpoint the autopilot flew.
"""

from __future__ import annotations

import argparse
import json
import math
from typing import Any

from companion.flightlog import read_response
from companion.ident import AxisEstimate, identify_series


def _num(x: float, digits: int = 3) -> float | None:
    return round(x, digits) if math.isfinite(x) else None


def _group(g: AxisEstimate) -> dict[str, Any]:
    return {
        "tau_s": _num(g.tau_s),
        "delay_s": _num(g.delay_s),
        "accel_limit_m_s2": _num(g.accel_limit_m_s2, 2),
        "accel_peak_m_s2": _num(g.accel_peak_m_s2, 2),
        "rel_se": _num(g.rel_se, 4),
        "blocks": round(g.blocks, 1),
        "confident": g.confident,
        "confidence": round(g.confidence, 3),
    }


def suggested_tau_s(
    horizontal: AxisEstimate, vertical: AxisEstimate, *, fitted: bool = False
) -> float | None:
    """What to put in ``limits.tau_s``: the slower confident group, rounded up to 0.05 s.

    With ``fitted``, groups that are not confident but rest on enough blocks count too (a
    response that is not one lag never gets confident, however long the flight).
    """
    known = [
        g.tau_s
        for g in (horizontal, vertical)
        if g.confident or (fitted and g.blocks >= MIN_FIT_BLOCKS and math.isfinite(g.tau_s))
    ]
    return math.ceil(max(known) / 0.05 - 1e-9) * 0.05 if known else None


MIN_FIT_BLOCKS = 15.0
"""Blocks behind a fit that is worth suggesting even when not confident."""


def _text(g: AxisEstimate) -> str:
    if not math.isfinite(g.tau_s):
        return "no excitation (the autopilot flew no velocity change of ours)"
    accel = (
        f"accel limit {g.accel_limit_m_s2:.2f} m/s^2"
        if math.isfinite(g.accel_limit_m_s2)
        else f"no accel limit reached (peak {g.accel_peak_m_s2:.2f} m/s^2)"
    )
    verdict = "confident" if g.confident else "NOT confident"
    return (
        f"tau {g.tau_s:.2f} s, delay {g.delay_s:.2f} s, {accel}; "
        f"rel. error {100.0 * g.rel_se:.1f} %, {g.blocks:.0f} blocks, {verdict}"
    )


def handler(args: argparse.Namespace) -> int:
    """Fit and print; 0 when at least one axis group is confident, 1 otherwise."""
    series = read_response(args.log)
    est = identify_series(series.t_s, series.cmd_vel_ned_m_s, series.vel_ned_m_s, series.followed)
    tau = suggested_tau_s(est.horizontal, est.vertical)
    best_fit = suggested_tau_s(est.horizontal, est.vertical, fitted=True)
    if args.json:
        print(json.dumps({
            "log": str(args.log),
            "ticks": len(series.t_s),
            "flown_ticks": series.flown_ticks,
            "horizontal": _group(est.horizontal),
            "vertical": _group(est.vertical),
            "delay_s": _num(est.delay_s),
            "suggested": {"limits.tau_s": _num(tau, 2) if tau is not None else None},
            "best_fit_tau_s": _num(best_fit, 2) if best_fit is not None else None,
        }))  # fmt: skip
    else:
        print(f"{args.log}: {len(series.t_s)} ticks, {series.flown_ticks} flown on our setpoints")
        print(f"  horizontal: {_text(est.horizontal)}")
        print(f"  vertical:   {_text(est.vertical)}")
        if tau is None and best_fit is not None:
            print(
                f"  not confident, with enough data: the response is not one first-order lag; "
                f"the best single lag, limits.tau_s: {best_fit:.2f}, is a starting point"
            )
        elif tau is None:
            print("  too little excitation to be confident: fly legs with speed changes")
        else:
            print(
                f"  set in the mission: limits.tau_s: {tau:.2f} (the slower group, rounded up); "
                f"command delay {est.delay_s:.2f} s (identified in flight, not configured)"
            )
    return 0 if tau is not None else 1


def register(subparsers: Any) -> None:
    """Add the ``identify`` subcommand."""
    p = subparsers.add_parser(
        "identify", help="fit the autopilot's velocity response (tau, delay) from a flight log"
    )
    p.add_argument("log", help="flight log CSV written by `companion run` or `companion demo`")
    p.add_argument("--json", action="store_true", help="one JSON object instead of text")
    p.set_defaults(handler=handler)
