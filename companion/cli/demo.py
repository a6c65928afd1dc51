"""``companion demo [SCENARIO]``: fly a scenario against sitl_mock on loopback, end to end.

Starts the mock vehicle (PX4 or ArduPilot personality, on the scenario's start point on the
ground, with the scenario's obstacles as ground truth) as its own process, runs the daemon with
``engagement: auto`` on a loopback UDP link, lets it take off to the scenario's start altitude
and fly to the goal, stops both and prints the MOCK's ground-truth report (not what the daemon
believes). ``--json`` prints one JSON object; ``--out DIR`` also writes the flight log, the
mock's report and the paper's figures.

Obstacles reach the daemon ONLY over Zenoh by default, as in the field: the daemon's session
listens on ``tcp/127.0.0.1:PORT`` (a free port, multicast scouting off), the mock connects and
publishes the scenario's obstacles as tracks of source ``sim`` on the scenario clock
``at-start`` (the obstacles wait at t = 0 until the vehicle is at the scenario's start), and the
daemon flies ``obstacles_from: tracks`` with ``required_sources: [sim]``.
``--scripted-obstacles`` uses the daemon's own scripted copy instead (no Zenoh).

``--fleet N`` flies N vehicles at once (default scenario ``configs/fleet_circle.yaml``): N mock
processes (sysids 1..N, one home, so their NED frames agree) on a circle around the scenario's
goal, each flown by its own daemon (all in this process, one event loop) to the antipodal point.
Every daemon publishes its state as a track (``<prefix>/@v1/vehicles/uavK/state``, with the
vehicle's radius) and avoids the others through them, plus the scenario's obstacles, static or
moving, published by ONE world process on a clock every mock's ground truth shares
(`companion.harness.world`). One Zenoh network on loopback: a peer mesh, a router in a
process of its own (``--zenoh-router``), or that router with mutual TLS and access control
(``--zenoh-tls``). The summary reports each vehicle's arrival and clearance and the minimum
separation of every pair of vehicles, from the MOCKS' trajectories (10 Hz) put on one UTC time
line (`min_pairwise_separation`).
"""

from __future__ import annotations

import argparse
import json
import math
import sys
from collections.abc import Mapping
from pathlib import Path
from typing import Any

from companion.app import DaemonStatus
from companion.errors import CompanionError
from companion.harness.fleet import FLEET_SCENARIO, run_fleet
from companion.harness.flight import DEFAULT_SCENARIO, run_demo


class _Progress:
    """One live status line on stderr (rich), a line per change when not a terminal."""

    def __init__(self) -> None:
        from rich.console import Console

        self.console = Console(stderr=True, soft_wrap=True)
        self.last: tuple[str, int] | None = None
        self.live: Any = None
        if self.console.is_terminal:
            from rich.live import Live

            self.live = Live(console=self.console, refresh_per_second=10, transient=False)
            self.live.start()

    def __call__(self, s: DaemonStatus) -> None:
        dist = f"{s.goal_distance_m:5.2f} m" if math.isfinite(s.goal_distance_m) else "   -   "
        near = f"{s.closest[0]} {s.closest[1]:+.2f} m" if s.closest else "-"
        line = (
            f"t={s.t_s:5.1f}s  {s.state.value:<20} mode {s.mode or '-':<12} "
            f"goal {s.goal_index} at {dist}  closest {near}"
        )
        if self.live is not None:
            self.live.update(line)
        elif self.last != (s.state.value, int(s.t_s // 2)):
            self.last = (s.state.value, int(s.t_s // 2))
            self.console.print(line, highlight=False)

    def close(self) -> None:
        if self.live is not None:
            self.live.stop()


def _print_summary(summary: Mapping[str, Any], report: Mapping[str, Any]) -> None:
    from rich.console import Console
    from rich.table import Table

    table = Table(title=f"sitl_mock ground truth: {summary['scenario']} ({summary['autopilot']})")
    table.add_column("measure")
    table.add_column("value", justify="right")
    for key in ("reached", "time_to_goal_s", "final_distance_m", "min_clearance_m",
                "collisions", "max_speed_m_s", "daemon_state"):  # fmt: skip
        table.add_row(key, str(summary[key]))
    for c in report.get("min_clearance", []):
        table.add_row(f"clearance {c['obstacle_id']}", f"{c['clearance_m']:.3f} m at {c['t_s']} s")
    Console().print(table)


def _print_fleet(summary: Mapping[str, Any]) -> None:
    from rich.console import Console
    from rich.table import Table

    table = Table(
        title=f"sitl_mock ground truth: fleet of {summary['fleet']} ({summary['autopilot']}, "
        f"zenoh {summary['zenoh']})"
    )
    for col in ("vehicle", "reached", "time_to_goal_s", "final_distance_m", "min_clearance_m",
                "collisions", "daemon_state"):  # fmt: skip
        table.add_column(col, justify="right")
    for v in summary["vehicles"]:
        table.add_row(
            v["vehicle_id"], str(v["reached"]), str(v["time_to_goal_s"]),
            str(v["final_distance_m"]), str(v["min_clearance_m"]), str(v["collisions"]),
            v["daemon_state"],
        )  # fmt: skip
    Console().print(table)
    for p in summary["pairs"]:
        a, b = p["vehicles"]
        print(f"separation {a}-{b}: {p['min_separation_m']} m at t={p['t_s']} s")
    print(
        f"minimum separation {summary['min_separation_m']} m (sum of radii "
        f"{summary['sum_of_radii_m']} m); minimum clearance to the obstacles "
        f"{summary['min_clearance_m']} m; zone entries {summary['collisions']}"
    )


def _fleet_handler(args: argparse.Namespace) -> int:
    result = run_fleet(
        args.fleet,
        args.autopilot,
        scenario_path=args.scenario or FLEET_SCENARIO,
        radius_m=args.fleet_radius,
        router=args.zenoh_router,
        tls=args.zenoh_tls,
        timeout_s=args.timeout,
        out_dir=Path(args.out) if args.out else None,
    )
    s = result.summary
    if args.json:
        print(json.dumps(s))
    else:
        _print_fleet(s)
    return 0 if result.passed else 1


def handler(args: argparse.Namespace) -> int:
    """Run the demo; exit 0 if the mock saw the goal reached without collision, else 1."""
    if args.fleet is not None:
        return _fleet_handler(args)
    if args.zenoh_router or args.zenoh_tls:
        raise CompanionError("--zenoh-router and --zenoh-tls are for --fleet")
    progress = None if args.json else _Progress()
    try:
        result = run_demo(
            args.scenario or DEFAULT_SCENARIO,
            autopilot=args.autopilot,
            out_dir=Path(args.out) if args.out else None,
            on_status=progress,
            timeout_s=args.timeout,
            scripted_obstacles=args.scripted_obstacles,
        )
    finally:
        if progress is not None:
            progress.close()
    if args.json:
        print(json.dumps(result.summary))
    else:
        _print_summary(result.summary, result.report)
        if args.out:
            print(f"flight log, report.json and figures in {args.out}")
    return 0 if result.passed else 1


def register(subparsers: Any) -> None:
    """Add the ``demo`` subcommand."""
    p = subparsers.add_parser(
        "demo",
        help="fly a scenario against sitl_mock on loopback and print the ground truth",
        description=__doc__,
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    p.add_argument(
        "scenario", nargs="?", default=None,
        help="scenario YAML (default: the paper's Section 4.1, shifted 5 m up; with --fleet: "
        "configs/fleet_circle.yaml)",
    )  # fmt: skip
    p.add_argument("--autopilot", choices=("px4", "ardupilot"), default="px4")
    p.add_argument("--json", action="store_true", help="print one JSON object")
    p.add_argument("--out", metavar="DIR", help="write flight_log.csv, report.json and figures")
    p.add_argument("--timeout", type=float, default=None, help="give up after this many seconds")
    p.add_argument(
        "--scripted-obstacles",
        action="store_true",
        help="the daemon uses its own scripted copy of the obstacles (default: the mock's "
        "tracks over loopback Zenoh only)",
    )
    p.add_argument(
        "--fleet", type=int, default=None, metavar="N",
        help="fly N vehicles (2-10) across a circle to the antipodal points at once",
    )  # fmt: skip
    p.add_argument(
        "--fleet-radius", type=float, default=4.0, metavar="M",
        help="radius of the fleet's start circle, m (4)",
    )  # fmt: skip
    p.add_argument(
        "--zenoh-router", action="store_true",
        help="fleet: meet through a Zenoh router session instead of a peer mesh",
    )  # fmt: skip
    p.add_argument(
        "--zenoh-tls", action="store_true",
        help="fleet: through a router with mutual TLS and access control (certificates made "
        "for the run; needs the cryptography package)",
    )  # fmt: skip
    p.set_defaults(handler=handler)


if __name__ == "__main__":  # pragma: no cover
    sys.exit("use: companion demo")
