"""One demo flight: a mock vehicle process, a daemon on a loopback link, the mock's verdict.

`run_demo` flies a scenario end to end and summarises the MOCK's ground-truth report (not what
the daemon believes); `fly_daemons` is the supervisor that runs daemons until every one is done
(also the fleet's); `demo_mission` is the mission a demo flies.
"""

from __future__ import annotations

import asyncio
import math
import tempfile
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from companion.app import Daemon, DaemonReport, DaemonStatus
from companion.commands import State
from companion.config.mission import Mission, mission_from_dict
from companion.harness.mock import MockProcess, zenoh_demo_setup

__all__ = [
    "DEFAULT_SCENARIO",
    "DemoResult",
    "demo_mission",
    "fly",
    "fly_daemons",
    "run_demo",
    "summarize",
]

DEFAULT_SCENARIO = Path(__file__).resolve().parents[2] / "configs" / "paper_sec41.yaml"
_DONE = (State.HOLDING, State.ARRIVED, State.FAILSAFE, State.YIELDED)


@dataclass(frozen=True, slots=True)
class DemoResult:
    """What a demo flight produced."""

    summary: dict[str, Any]
    report: dict[str, Any]
    daemon: DaemonReport

    @property
    def passed(self) -> bool:
        """The mock saw the goal reached and no zone entered."""
        return bool(self.summary["reached"]) and self.summary["collisions"] == 0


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
    (report,) = await fly_daemons([daemon], timeout_s, settle_s)
    return report


async def fly_daemons(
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
