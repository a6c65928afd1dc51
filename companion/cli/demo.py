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
(`companion.cli.fleet_world`). One Zenoh network on loopback: a peer mesh, a router in a
process of its own (``--zenoh-router``), or that router with mutual TLS and access control
(``--zenoh-tls``). The summary reports each vehicle's arrival and clearance and the minimum
separation of every pair of vehicles, from the MOCKS' trajectories (10 Hz) put on one UTC time
line (`min_pairwise_separation`).
"""

from __future__ import annotations

import argparse
import asyncio
import copy
import json
import math
import select
import signal
import socket
import subprocess
import sys
import tempfile
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass, replace
from pathlib import Path
from typing import Any

import numpy as np
import yaml

from companion.app import Daemon, DaemonReport, DaemonStatus
from companion.config.mission import Mission, mission_from_dict
from companion.daemon.machine import State
from companion.errors import CompanionError

DEFAULT_SCENARIO = Path(__file__).resolve().parents[2] / "configs" / "paper_sec41.yaml"
FLEET_SCENARIO = DEFAULT_SCENARIO.with_name("fleet_circle.yaml")
_DONE = (State.HOLDING, State.ARRIVED, State.FAILSAFE, State.YIELDED)
# The mock's Zenoh session is started before the daemon's listener exists: retry its connect
# quickly (Zenoh's default starts at 1 s and backs off to 4 s). And listen nowhere: a peer's
# default is tcp/[::]:0, every interface, and the demo stays on loopback.
_MOCK_ZENOH_JSON5 = (
    "{ listen: { endpoints: [] }, connect: { retry: { period_init_ms: 100, "
    "period_max_ms: 500, period_increase_factor: 2 } } }"
)


def free_tcp_port() -> int:
    """A TCP port free on loopback right now (bind to 0, read it, release it)."""
    with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


def zenoh_demo_setup(
    tmp_dir: Path, port: int | None = None, source: str = "sim"
) -> tuple[list[str], dict[str, Any]]:
    """Mock flags and mission overrides for obstacles delivered only over loopback Zenoh.

    The daemon listens on ``tcp/127.0.0.1:PORT`` (multicast off); the mock connects, publishes
    the scenario's obstacles as source ``source`` on the ``at-start`` scenario clock.

    Returns:
        (extra sitl_mock arguments, mission overrides).
    """
    endpoint = f"tcp/127.0.0.1:{port or free_tcp_port()}"
    conf = tmp_dir / "mock_zenoh.json5"
    conf.write_text(_MOCK_ZENOH_JSON5, encoding="utf-8")
    mock_args = [
        "--zenoh-config", str(conf), "--zenoh-connect", endpoint, "--zenoh-multicast", "off",
        "--track-source", source, "--scenario-clock", "at-start",
    ]  # fmt: skip
    overrides: dict[str, Any] = {
        "obstacles_from": "tracks",
        "zenoh": {"mode": "peer", "listen_endpoints": [endpoint], "multicast_scouting": False},
        "tracks": {"required_sources": [source]},
    }
    return mock_args, overrides


SETUP_PARAMS: dict[str, dict[str, float]] = {
    "px4": {"COM_OBL_RC_ACT": 5.0},  # Hold when the setpoints stop (default 0 flies the sticks)
    "ardupilot": {"GUID_TIMEOUT": 1.0},  # fly on at most 1 s (default 3 s)
}
"""The autopilot set-up the README asks for (the daemon's pre-flight check refuses the firmware
defaults): the demo's mock vehicle is set up that way, as a user's vehicle would be."""


@dataclass(frozen=True, slots=True)
class DemoResult:
    """What a demo flight produced."""

    summary: dict[str, Any]
    report: dict[str, Any]
    daemon: DaemonReport


def mock_config(scenario_path: str | Path, autopilot: str, **overrides: Any) -> Any:
    """The sitl_mock config of a scenario on a free loopback port (overrides: MockConfig fields)."""
    from sitl_mock.config import MockConfig
    from sitl_mock.scenario_loader import load_scenario

    base = MockConfig(
        autopilot=autopilot,  # type: ignore[arg-type]
        udp_listen=("127.0.0.1", 0),
        udp_targets=(),
        params=SETUP_PARAMS[autopilot] | dict(overrides.pop("params", {})),
    )
    return replace(base.with_scenario(load_scenario(scenario_path)), **overrides)


def demo_mission(
    scenario_path: str | Path, vehicle_port: int, overrides: Mapping[str, Any] | None = None
) -> Mission:
    """The mission the demo flies: the scenario's goal, taking off to its start altitude."""
    from companion.config.scenario import load_scenario

    scen = load_scenario(scenario_path)
    data: dict[str, Any] = {
        "name": f"demo-{scen.name}",
        "connection": {"url": f"udpout:127.0.0.1:{vehicle_port}", "connect_timeout_s": 10.0},
        "scenario": str(Path(scenario_path).resolve()),
        "engagement": "auto",
        "takeoff_height_m": max(0.5, -scen.vehicle.start_ned_m[2]),
        "end_action": "hold",
    }
    for key, value in (overrides or {}).items():
        if isinstance(value, dict) and isinstance(data.get(key), dict):
            data[key] = {**data[key], **value}
        else:
            data[key] = value
    return mission_from_dict(data, f"demo mission for {scenario_path}", Path.cwd())


def summarize(report: Mapping[str, Any], daemon: DaemonReport) -> dict[str, Any]:
    """The demo's JSON keys, computed from the mock's ground-truth report."""
    goal = report.get("goal") or {}
    final = report.get("final") or {}
    final_distance = math.nan
    if goal and final:
        gp, fp = goal["pos_ned_m"], final["pos_ned_m"]
        final_distance = math.dist(gp, fp)
    clearances = [c["clearance_m"] for c in report.get("min_clearance", [])]
    arrival = goal.get("arrival_s")
    return {
        "scenario": report.get("scenario"),
        "autopilot": report.get("autopilot"),
        "reached": arrival is not None,
        "time_to_goal_s": arrival,
        "final_distance_m": round(final_distance, 4) if math.isfinite(final_distance) else None,
        "min_clearance_m": min(clearances) if clearances else None,
        "collisions": len(report.get("collisions", [])),
        "max_speed_m_s": report.get("max_speed_m_s"),
        "daemon_state": daemon.final_state.value,
        "daemon_reason": daemon.reason,
        "obstacles_via": "scripted" if daemon.tracks is None else "zenoh",
        "scenario_clock": report.get("scenario_clock"),
        "scenario_t0_s": report.get("scenario_t0_s"),
        "modes_visited": report.get("modes_visited"),
        "flight_log": daemon.log_path,
    }


async def fly(daemon: Daemon, timeout_s: float, settle_s: float = 1.0) -> DaemonReport:
    """Run ``daemon`` until it is done (held ``settle_s``) or ``timeout_s`` passed."""
    (report,) = await fly_fleet([daemon], timeout_s, settle_s)
    return report


class MockProcess:
    """sitl_mock as its own process on a free loopback port, like a real vehicle on the link.

    Its own process, not a thread: the mock's physics must not share the daemon's GIL, or the
    demo would measure the two fighting over it.
    """

    def __init__(
        self,
        scenario_path: str | Path,
        autopilot: str,
        report_path: Path,
        max_s: float,
        extra_args: Sequence[str] = (),
    ) -> None:
        self.report_path = report_path
        # Closed in stop(); the mock's own log is kept next to its report.
        self._stderr = (report_path.parent / "sitl_mock.log").open("w+")
        self.proc = subprocess.Popen(
            [
                sys.executable, "-m", "sitl_mock", "--autopilot", autopilot,
                "--scenario", str(scenario_path), "--udp-listen", "127.0.0.1:0",
                "--no-udp-target", "--no-stdin", "--report", str(report_path),
                "--log-level", "warning",
                # An upper bound, so a mock orphaned by a killed demo still ends by itself.
                "--duration", f"{max_s:.0f}",
                *(f"--param={k}={v:g}" for k, v in SETUP_PARAMS[autopilot].items()),
                *extra_args,
            ],
            stdout=subprocess.PIPE, stderr=self._stderr, text=True,
        )  # fmt: skip
        self.udp_port = self._read_port(timeout_s=15.0)

    def _read_port(self, timeout_s: float) -> int:
        assert self.proc.stdout is not None
        ready, _, _ = select.select([self.proc.stdout], [], [], timeout_s)
        line = self.proc.stdout.readline() if ready else ""
        try:
            return int(json.loads(line)["udp_port"])
        except (ValueError, KeyError, TypeError):
            self.proc.kill()
            self.proc.wait()
            raise CompanionError(f"sitl_mock did not start: {self._errors() or line!r}") from None

    def _errors(self) -> str:
        self._stderr.seek(0)
        return self._stderr.read()[-2000:].strip()

    def stop(self) -> dict[str, Any]:
        """Stop the mock (SIGTERM: it writes its report) and return the ground-truth report."""
        if self.proc.poll() is None:
            self.proc.send_signal(signal.SIGTERM)
        try:
            self.proc.wait(timeout=15.0)
        except subprocess.TimeoutExpired:
            self.proc.kill()
            self.proc.wait()
        self._stderr.close()
        try:
            report: dict[str, Any] = json.loads(self.report_path.read_text(encoding="utf-8"))
        except (OSError, ValueError) as exc:
            raise CompanionError(f"sitl_mock wrote no flight report: {exc}") from exc
        return report


def run_demo(
    scenario_path: str | Path,
    autopilot: str = "px4",
    *,
    out_dir: Path | None = None,
    on_status: Callable[[DaemonStatus], None] | None = None,
    mission_overrides: Mapping[str, Any] | None = None,
    timeout_s: float | None = None,
    scripted_obstacles: bool = False,
    mock_args: Sequence[str] = (),
    on_daemon: Callable[[Daemon], None] | None = None,
) -> DemoResult:
    """Fly ``scenario_path`` on a fresh mock vehicle; return the summary and the mock's report.

    Args:
        scenario_path: The scenario YAML.
        autopilot: ``px4`` or ``ardupilot``.
        out_dir: Also write the flight log, the mock's report and the figures here.
        on_status: Progress callback (`DaemonStatus`, about 10 Hz).
        mission_overrides: Mission keys over the demo's (a mapping merges one level deep).
        timeout_s: Give up after this long (default: the scenario's duration + 30 s).
        scripted_obstacles: The daemon uses its scripted copy of the obstacles (no Zenoh)
            instead of the mock's tracks.
        mock_args: More sitl_mock flags (e.g. ``--track-delay-ms 200``).
        on_daemon: Called with the daemon before it runs (tests: observe or inject faults).
    """
    overrides: dict[str, Any] = {}
    with tempfile.TemporaryDirectory(prefix="companion-demo-") as tmp:
        extra_args = list(mock_args)
        if not scripted_obstacles:
            zenoh_args, overrides = zenoh_demo_setup(Path(tmp))
            extra_args = zenoh_args + extra_args
        for key, value in (mission_overrides or {}).items():
            base = overrides.get(key)
            both_maps = isinstance(value, Mapping) and isinstance(base, dict)
            overrides[key] = {**base, **value} if both_maps else value  # type: ignore[dict-item]
        report_path = (out_dir or Path(tmp)) / "report.json"
        if out_dir is not None:
            out_dir.mkdir(parents=True, exist_ok=True)
            overrides.setdefault("flight_log", str(out_dir / "flight_log.csv"))
        limit = timeout_s
        if limit is None:
            from companion.config.scenario import load_scenario

            limit = load_scenario(scenario_path).sim.duration_s + 30.0
        mock = MockProcess(
            scenario_path, autopilot, report_path, max_s=limit + 60.0, extra_args=extra_args
        )
        try:
            mission = demo_mission(scenario_path, mock.udp_port, overrides)
            daemon = Daemon(mission, on_status=on_status)
            if on_daemon is not None:
                on_daemon(daemon)
            report_d = asyncio.run(fly(daemon, limit))
        finally:
            report = mock.stop()
    summary = summarize(report, report_d)
    if out_dir is not None and report_d.log_path and report_d.log_rows:
        from companion.flightlog import read_trace
        from companion.plots import write_figures

        write_figures(read_trace(report_d.log_path), out_dir, title=str(summary["scenario"]))
    return DemoResult(summary, report, report_d)


@dataclass(frozen=True, slots=True)
class FleetResult:
    """What a fleet flight produced: the summary, each mock's report and each daemon's."""

    summary: dict[str, Any]
    reports: list[dict[str, Any]]
    daemons: list[DaemonReport]


def fleet_scenarios(
    base_path: str | Path, count: int, radius_m: float, out_dir: Path
) -> list[Path]:
    """Write one scenario per vehicle: starts on a circle, goals at the antipodal points.

    The circle lies around the base scenario's goal at its altitude; vehicle k starts at
    ``360 k / count`` degrees (from North toward East) and faces its direction of travel.
    """
    from companion.config import read_yaml
    from companion.config.scenario import load_scenario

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


async def fly_fleet(
    daemons: Sequence[Daemon], timeout_s: float, settle_s: float = 1.0
) -> list[DaemonReport]:
    """Run every daemon until all are done (held ``settle_s``) or ``timeout_s``; stop them all.

    A daemon that arrives keeps holding (and publishing its state) until the last one is done:
    stopping it early would hand its vehicle to the autopilot and take it off the others' map.
    """
    loop = asyncio.get_running_loop()

    async def supervise() -> None:
        start = loop.time()
        done_since: float | None = None
        while loop.time() - start < timeout_s:
            await asyncio.sleep(0.05)
            if all(d.memory.state in _DONE for d in daemons):
                done_since = done_since if done_since is not None else loop.time()
                if loop.time() - done_since >= settle_s:
                    break
            else:
                done_since = None
        for d in daemons:
            d.stop()

    sup = asyncio.create_task(supervise(), name="fleet-supervisor")
    try:
        results = await asyncio.gather(*(d.run() for d in daemons), return_exceptions=True)
    finally:
        for d in daemons:
            d.stop()
        sup.cancel()
    reports = []
    for r in results:
        if isinstance(r, BaseException):
            raise r
        reports.append(r)
    return reports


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
    every mock's ground truth shares (`companion.cli.fleet_world`).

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
    import time

    from companion.cli.fleet_world import RouterProcess, WorldProcess, fleet_network
    from companion.config.scenario import load_scenario
    from companion.tracks.keys import KeySpace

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
        retry.write_text(_MOCK_ZENOH_JSON5, encoding="utf-8")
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
            daemon_reports = asyncio.run(fly_fleet(daemons, limit))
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
    sep = s["min_separation_m"]
    ok = s["all_reached"] and s["collisions"] == 0 and sep is not None
    return 0 if ok and sep > s["sum_of_radii_m"] else 1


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
    ok = result.summary["reached"] and result.summary["collisions"] == 0
    return 0 if ok else 1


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
