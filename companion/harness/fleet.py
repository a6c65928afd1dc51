"""A fleet flight: N mock vehicles and N daemons avoiding each other over loopback Zenoh.

The scenario's obstacles come from one world publisher (`companion.harness.world`) on a clock
every mock's ground truth shares; the pairwise separation is judged from the mocks' trajectories
(`companion.harness.separation`).
"""

from __future__ import annotations

import asyncio
import copy
import math
import tempfile
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import yaml

from companion.app import Daemon, DaemonReport
from companion.config import read_yaml
from companion.config.scenario import load_scenario
from companion.errors import CompanionError
from companion.harness.flight import DEFAULT_SCENARIO, demo_mission, fly_daemons, summarize
from companion.harness.mock import MOCK_ZENOH_JSON5, MockProcess, free_tcp_port
from companion.harness.separation import min_pairwise_separation
from companion.harness.world import RouterProcess, WorldProcess, fleet_network
from companion.tracks.keys import KeySpace

__all__ = ["FLEET_SCENARIO", "FleetResult", "fleet_scenarios", "run_fleet"]

FLEET_SCENARIO = DEFAULT_SCENARIO.with_name("fleet_circle.yaml")


@dataclass(frozen=True, slots=True)
class FleetResult:
    """What a fleet flight produced: the summary, each mock's report and each daemon's."""

    summary: dict[str, Any]
    reports: list[dict[str, Any]]
    daemons: list[DaemonReport]

    @property
    def passed(self) -> bool:
        """Every vehicle reached its goal, none entered a zone, and every pair kept apart.

        "Apart": the minimum centre distance of every pair stayed above the sum of the two
        vehicles' radii (judged from the mocks' trajectories, `min_pairwise_separation`).
        """
        s = self.summary
        sep = s["min_separation_m"]
        ok = bool(s["all_reached"]) and s["collisions"] == 0 and sep is not None
        return ok and sep > s["sum_of_radii_m"]


def fleet_scenarios(
    base_path: str | Path, count: int, radius_m: float, out_dir: Path
) -> list[Path]:
    """Write one scenario per vehicle: starts on a circle, goals at the antipodal points.

    The circle lies around the base scenario's goal at its altitude; vehicle k starts at
    ``360 k / count`` degrees (from North toward East) and faces its direction of travel.
    """
    load_scenario(base_path)  # validate the base first (clear errors with its path)
    base = read_yaml(base_path)
    cn, ce, cz = (float(v) for v in base["goal"]["pos_ned_m"])
    paths = []
    for k in range(count):
        ang = 2.0 * math.pi * k / count
        dn, de = radius_m * math.cos(ang), radius_m * math.sin(ang)
        yaw_deg = round(math.degrees(math.atan2(-de, -dn)), 6)
        data = copy.deepcopy(base)
        data["name"] = f"{base.get('name', 'fleet')}-uav{k + 1}"
        data["vehicle"]["start_ned_m"] = [round(cn + dn, 6), round(ce + de, 6), cz]
        data["vehicle"]["start_yaw_deg"] = yaw_deg
        data["goal"]["pos_ned_m"] = [round(cn - dn, 6), round(ce - de, 6), cz]
        data["goal"]["yaw_deg"] = yaw_deg
        path = out_dir / f"uav{k + 1}.yaml"
        path.write_text(yaml.safe_dump(data, sort_keys=False), encoding="utf-8")
        paths.append(path)
    return paths


def run_fleet(
    count: int,
    autopilot: str = "px4",
    *,
    scenario_path: str | Path = FLEET_SCENARIO,
    radius_m: float = 4.0,
    router: bool = False,
    tls: bool = False,
    timeout_s: float | None = None,
    out_dir: Path | None = None,
) -> FleetResult:
    """Fly ``count`` vehicles across a circle at once, avoiding each other over Zenoh.

    The scenario's obstacles (static or moving) come from one world publisher on a clock that
    every mock's ground truth shares (`companion.harness.world`).

    Args:
        count: Number of vehicles (2..10).
        autopilot: ``px4`` or ``ardupilot`` (every vehicle).
        scenario_path: Base scenario (see `fleet_scenarios`).
        radius_m: Radius of the start circle, metres.
        router: Meet through a Zenoh router (its own process) instead of a peer mesh.
        tls: The router with mutual TLS and access control (implies ``router``).
        timeout_s: Give up after this long (default: the scenario's duration + 30 s).
        out_dir: Keep the per-vehicle scenarios, reports and mock logs here.
    """
    if not 2 <= count <= 10:
        raise CompanionError(f"--fleet takes 2 to 10 vehicles, got {count}")
    router = router or tls
    base = load_scenario(scenario_path)
    vehicle_radius_m = base.vehicle.radius_m
    limit = timeout_s if timeout_s is not None else base.sim.duration_s + 30.0
    vehicle_ids = [f"uav{k + 1}" for k in range(count)]
    with tempfile.TemporaryDirectory(prefix="companion-fleet-") as tmp:
        work = out_dir or Path(tmp)
        work.mkdir(parents=True, exist_ok=True)
        scenarios = fleet_scenarios(scenario_path, count, radius_m, work)
        retry = work / "world_zenoh.json5"
        retry.write_text(MOCK_ZENOH_JSON5, encoding="utf-8")
        ports = [free_tcp_port() for _ in range(1 if router else count)]
        net = fleet_network(
            work, ports, count, router=router, tls=tls, keys=KeySpace(), retry=retry
        )
        hub = None
        if net.router_file is not None:
            hub = RouterProcess(net.router_file, work / "router.log", max_s=limit + 120.0)
        # The world clock starts now: the obstacles move from the start (fleet scenarios use
        # motions that do not depend on when the vehicles take off, e.g. circles or loops).
        epoch_ns = time.time_ns()
        world: WorldProcess | None = None
        mocks: list[MockProcess] = []
        try:
            world = WorldProcess(
                Path(scenario_path), epoch_ns, net.world_args, work / "world.log", max_s=limit + 60
            )
            for k, scen in enumerate(scenarios):
                extra = ["--sysid", str(k + 1), "--scenario-clock", "world",
                         "--world-epoch-utc-ns", str(epoch_ns)]  # fmt: skip
                report_dir = work / vehicle_ids[k]
                report_dir.mkdir(exist_ok=True)
                mocks.append(
                    MockProcess(scen, autopilot, report_dir / "report.json", limit + 60.0, extra)
                )
            daemons = []
            for k, (scen, mock) in enumerate(zip(scenarios, mocks, strict=True)):
                overrides = {
                    "name": f"fleet-{vehicle_ids[k]}",
                    "obstacles_from": "tracks",
                    "zenoh": net.daemon_zenoh[k],
                    "tracks": {
                        "required_sources": ["sim"],
                        # Only the fleet is listened to (and sim's and the others' keys are
                        # all the daemon subscribes to).
                        "allowed_sources": ["sim"],
                        "allowed_vehicles": vehicle_ids,
                        "publish": {
                            "vehicle_id": vehicle_ids[k],
                            "radius_m": max(vehicle_radius_m, 0.05),
                            "state_rate_hz": 20.0,
                        },
                    },
                }
                daemons.append(Daemon(demo_mission(scen, mock.udp_port, overrides)))
            daemon_reports = asyncio.run(fly_daemons(daemons, limit))
        finally:
            reports = [m.stop() for m in mocks]
            world_stats = world.stop() if world is not None else None
            if hub is not None:
                hub.stop()
    vehicles: list[dict[str, Any]] = []
    for k, (report, d_report) in enumerate(zip(reports, daemon_reports, strict=True)):
        entry = {"vehicle_id": vehicle_ids[k], "system_id": k + 1} | summarize(report, d_report)
        # Tracks in the daemon's table at the end: the obstacles and the other vehicles.
        entry["tracks_live"] = d_report.tracks["live"] if d_report.tracks else None
        vehicles.append(entry)
    pairs = min_pairwise_separation(reports)
    for p in pairs:
        p["vehicles"] = [vehicles[i]["vehicle_id"] for i in p["pair"]]
    seps = [p["min_separation_m"] for p in pairs if p["min_separation_m"] is not None]
    clearances = [v["min_clearance_m"] for v in vehicles if v["min_clearance_m"] is not None]
    summary = {
        "fleet": count,
        "autopilot": autopilot,
        "scenario": base.name,
        "zenoh": net.kind,
        "world_epoch_utc_ns": epoch_ns,
        "world_tracks": world_stats,
        "circle_radius_m": radius_m,
        "vehicle_radius_m": vehicle_radius_m,
        "sum_of_radii_m": 2 * vehicle_radius_m,
        "all_reached": all(v["reached"] for v in vehicles),
        "collisions": sum(v["collisions"] for v in vehicles),
        "min_separation_m": min(seps) if seps else None,
        "min_clearance_m": min(clearances) if clearances else None,
        "pairs": pairs,
        "vehicles": vehicles,
    }
    return FleetResult(summary, reports, daemon_reports)
