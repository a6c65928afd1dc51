"""``companion sim CONFIG [--json] [--out DIR]``: the offline closed-loop simulation."""

from __future__ import annotations

import argparse
import json
import math
import sys
from pathlib import Path
from typing import Any

import numpy as np

from companion.config.scenario import ScenarioConfig, load_scenario
from companion.control.base import VehicleLimits
from companion.flightlog import FlightLog, TickRecord
from companion.sim import SimResult, SimSeries, simulate
from companion.trace import Trace
from companion.types import Obstacles, VehicleState, VelocityCommand, vec3


def register(sub: Any) -> None:
    """Add the ``sim`` subcommand."""
    p = sub.add_parser(
        "sim",
        help="simulate a scenario offline (no vehicle, no sockets)",
        description="Fly a scenario YAML in closed loop with the configured control law.",
    )
    p.add_argument("config", type=Path, help="scenario YAML (see configs/)")
    p.add_argument("--json", action="store_true", help="print one JSON summary object")
    p.add_argument("--out", type=Path, help="write flight_log.csv and the paper's four figures")
    p.add_argument(
        "--law",
        choices=("default", "holonomic", "paper_exact", "paper_limited"),
        help="override controller.law from the file",
    )
    p.add_argument(
        "--plant", choices=("kinematic", "lagged"), help="override sim.plant from the file"
    )
    p.set_defaults(handler=run)


def summary_dict(
    scenario: ScenarioConfig, law: str, plant: str, result: SimResult
) -> dict[str, Any]:
    """The JSON summary: the issue's fields plus what produced them."""
    s = result.summary
    clearance = s.min_clearance_m if math.isfinite(s.min_clearance_m) else None
    return {
        "scenario": scenario.name,
        "law": law,
        "plant": plant,
        "reached": s.reached,
        "time_to_goal_s": None if s.time_to_goal_s is None else round(s.time_to_goal_s, 6),
        "final_distance_m": s.final_distance_m,
        "min_clearance_m": clearance,
        "collisions": s.collisions,
        "max_speed_m_s": s.max_speed_m_s,
        "max_yaw_rate_rad_s": s.max_yaw_rate_rad_s,
        "duration_s": s.duration_s,
        # Lowest height above vehicle.min_height_m (negative: below it); None without a floor.
        "min_height_margin_m": dict(s.keep_in_min_m).get("floor"),
    }


def to_trace(series: SimSeries, goal_ned_m: np.ndarray) -> Trace:
    """The simulator's series as the `Trace` the figures are drawn from."""
    return Trace(
        t_s=series.t_s,
        pos_ned_m=series.pos_ned_m,
        vel_ned_m_s=series.vel_ned_m_s,
        yaw_rad=series.yaw_rad,
        obstacle_pos_ned_m=series.obstacle_pos_ned_m,
        obstacle_radius_m=series.obstacle_radius_m,
        obstacle_ids=series.obstacle_ids,
        goal_ned_m=goal_ned_m,
    )


def write_log(path: Path, series: SimSeries, goal_ned_m: np.ndarray, law: str) -> None:
    """Write the series in the daemon's flight-log format, so ``companion plot`` reads it."""
    log = FlightLog(path, series.obstacle_ids)
    m = len(series.obstacle_ids)
    try:
        for k in range(series.t_s.shape[0]):
            pos = series.pos_ned_m[k]
            obstacles = (
                Obstacles(series.obstacle_pos_ned_m[k], series.obstacle_vel_ned_m_s[k],
                          series.obstacle_radius_m, series.obstacle_ids)
                if m else Obstacles.empty()
            )  # fmt: skip
            h = np.sum((obstacles.pos_ned_m - pos) ** 2, axis=1) - obstacles.radius_m**2
            log.write(
                TickRecord(
                    t_s=float(series.t_s[k]),
                    state="sim",
                    goal_index=0,
                    mode=law,
                    armed=True,
                    pos_ned_m=pos,
                    vel_ned_m_s=series.vel_ned_m_s[k],
                    yaw_rad=float(series.yaw_rad[k]),
                    pose_age_s=0.0,
                    goal_ned_m=goal_ned_m,
                    setpoint="control",
                    command=VelocityCommand(
                        series.cmd_vel_ned_m_s[k], float(series.cmd_yaw_rate_rad_s[k])
                    ),
                    v1=float(series.v1[k]),
                    h_min_m2=float(np.min(h)) if m else math.nan,
                    phase=series.phase[k],
                    limits_active=sorted(series.limits_active[k]),
                    obstacles=obstacles,
                    late_s=0.0,
                    compute_s=0.0,
                    overruns=0,
                )
            )
    finally:
        log.close()


def run(args: argparse.Namespace) -> int:
    """Run the simulation; exit 0 if the goal was reached without collision, else 1."""
    scenario = load_scenario(args.config)
    law_name = args.law or scenario.controller.law
    controller = scenario.controller.model_copy(update={"law": law_name})
    sim_cfg = scenario.sim.model_copy(update={"plant": args.plant} if args.plant else {})
    limits: VehicleLimits = scenario.vehicle.limits.build()
    goal = scenario.goal.build()
    start = VehicleState(
        vec3(*scenario.vehicle.start_ned_m),
        np.zeros(3),
        math.radians(scenario.vehicle.start_yaw_deg),
    )
    keep_in = scenario.keep_in()
    result = simulate(
        controller.build(limits, keep_in=keep_in),
        start,
        goal,
        scenario.scripted_obstacles(),
        sim_cfg.build(
            limits, scenario.goal.tolerance_m, record=args.out is not None, keep_in=keep_in
        ),
    )
    summary = summary_dict(scenario, law_name, sim_cfg.plant, result)
    written: list[Path] = []
    if args.out is not None and result.series is not None:
        from companion.plots import write_figures

        args.out.mkdir(parents=True, exist_ok=True)
        log_path = args.out / "flight_log.csv"
        write_log(log_path, result.series, goal.pos_ned_m, law_name)
        written = [log_path, *write_figures(to_trace(result.series, goal.pos_ned_m), args.out,
                                            title=scenario.name)]  # fmt: skip
        summary["files"] = [str(p) for p in written]
    if args.json:
        json.dump(summary, sys.stdout)
        sys.stdout.write("\n")
    else:
        print_summary(summary)
    below = summary["min_height_margin_m"]
    ok = summary["reached"] and summary["collisions"] == 0 and (below is None or below >= 0.0)
    return 0 if ok else 1


def print_summary(summary: dict[str, Any]) -> None:
    """Human-readable summary."""
    from rich.console import Console
    from rich.table import Table

    table = Table(title=f"{summary['scenario']}: law {summary['law']}, {summary['plant']} plant")
    table.add_column("metric")
    table.add_column("value", justify="right")

    def fmt(value: Any, unit: str = "") -> str:
        if value is None:
            return "-"
        if isinstance(value, float):
            return f"{value:.3f}{unit}"
        return f"{value}{unit}"

    table.add_row("reached", "yes" if summary["reached"] else "NO")
    table.add_row("time to goal", fmt(summary["time_to_goal_s"], " s"))
    table.add_row("final distance", fmt(summary["final_distance_m"], " m"))
    table.add_row("min clearance", fmt(summary["min_clearance_m"], " m"))
    table.add_row("collisions", str(summary["collisions"]))
    if summary["min_height_margin_m"] is not None:
        table.add_row("lowest above min height", fmt(summary["min_height_margin_m"], " m"))
    table.add_row("max speed", fmt(summary["max_speed_m_s"], " m/s"))
    table.add_row("max yaw rate", fmt(summary["max_yaw_rate_rad_s"], " rad/s"))
    console = Console()
    console.print(table)
    for path in summary.get("files", []):
        console.print(f"wrote {path}")
