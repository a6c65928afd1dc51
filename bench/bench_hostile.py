"""A hostile peer floods a flying daemon with tracks: memory, deadlines, the required source.

Usage: ``.venv/bin/python bench/bench_hostile.py [--rate 100000] [--duration 60]
[--flooders 2] [--variants any,allowed] [--json]`` (run it under the flight lock).

The real path, on loopback: sitl_mock (its own process) flies as a PX4 vehicle and publishes the
scenario's obstacle (``configs/fleet_circle.yaml``'s static pylon) as the required source
``sim``; the daemon (`companion.app.Daemon`, in this process) flies to the goal and holds there,
its Zenoh session listening on a free ``tcp/127.0.0.1`` port with no access control in the way.
Once it holds, ``--flooders`` processes of `sitl_mock.hostile` connect to that port and flood
``--rate`` tracks/s in all (random sources and ids around the vehicle, 30 % absurd radii,
speeds or covariances) for ``--duration`` s.

Measured: this process's resident memory (``VmRSS``, once a second) before, during and after
the flood; the control loop's missed deadlines (ticks that ended after the next deadline:
``overruns``) and its worst wake-up lateness during the flood; whether the daemon stayed in
``holding`` (a crowded-out or starved required source would have been ``obstacles_stale``);
the track counters. Variants: ``any`` (the default ``tracks:`` config, any source accepted) and
``allowed`` (``allowed_sources: [sim]``: the daemon subscribes to sim's keys only, so Zenoh
drops the flood before Python sees it).
"""

from __future__ import annotations

import argparse
import asyncio
import json
import sys
import tempfile
import time
from pathlib import Path
from typing import Any

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from companion.app import Daemon  # noqa: E402
from companion.commands import State  # noqa: E402
from companion.harness.flight import demo_mission  # noqa: E402
from companion.harness.mock import MockProcess, zenoh_demo_setup  # noqa: E402

SCENARIO = ROOT / "configs" / "fleet_circle.yaml"


def rss_mb() -> float:
    with open("/proc/self/status", encoding="ascii") as f:
        for line in f:
            if line.startswith("VmRSS:"):
                return int(line.split()[1]) / 1024.0
    raise RuntimeError("no VmRSS in /proc/self/status")


async def wait_for(pred: Any, timeout_s: float, what: str) -> None:
    deadline = time.monotonic() + timeout_s
    while not pred():
        if time.monotonic() > deadline:
            raise RuntimeError(f"timed out waiting for {what}")
        await asyncio.sleep(0.1)


async def flood_a_holding_daemon(
    daemon: Daemon, endpoint: str, goal: list[float], args: argparse.Namespace
) -> dict[str, Any]:
    task = asyncio.create_task(daemon.run(), name="daemon")
    try:
        await wait_for(lambda: daemon.memory.state == State.HOLDING, 60.0, "holding at the goal")
        rss_hold = []
        for _ in range(5):
            await asyncio.sleep(1.0)
            rss_hold.append(rss_mb())
        stats = daemon.loop.stats
        overruns0, ticks0 = stats.overruns, stats.ticks
        stats.late_max_s = 0.0  # from here on: the flood's worst
        received0 = (daemon.track_counters() or {}).get("transport", {}).get("received", 0)
        rate = args.rate / args.flooders
        procs = [
            await asyncio.create_subprocess_exec(
                sys.executable,
                "-m",
                "sitl_mock.hostile",
                "--connect",
                endpoint,
                "--rate",
                str(rate),
                "--duration",
                str(args.duration),
                "--near",
                *(str(v) for v in goal),
                "--seed",
                str(k),
                stdout=asyncio.subprocess.PIPE,
            )
            for k in range(args.flooders)
        ]
        t0 = time.monotonic()
        rss_flood, states, reasons = [], set(), set()
        while any(p.returncode is None for p in procs):
            await asyncio.sleep(1.0)
            rss_flood.append(rss_mb())
            states.add(daemon.memory.state.value)
            if daemon.memory.reason:
                reasons.add(daemon.memory.reason)
            if time.monotonic() - t0 > args.duration + 30.0:
                raise RuntimeError("the flooders did not stop")
        flood_s = time.monotonic() - t0
        sent = [json.loads((await p.communicate())[0].decode().strip()) for p in procs]
        overruns, ticks = stats.overruns - overruns0, stats.ticks - ticks0
        late_max_ms = stats.late_max_s * 1e3
        rss_after = []
        for _ in range(5):
            await asyncio.sleep(1.0)
            rss_after.append(rss_mb())
        counters = daemon.track_counters() or {}
        state = daemon.memory.state.value
    finally:
        daemon.stop()
        await asyncio.wait_for(task, 15.0)
    start = rss_hold[-1]
    return {
        "offered_hz": round(sum(s["sent"] for s in sent) / flood_s),
        "flood_s": round(flood_s, 1),
        "rss_start_mb": round(start, 1),
        "rss_max_mb": round(max(rss_flood), 1),
        "rss_growth_max_mb": round(max(rss_flood) - start, 1),
        "rss_after_mb": round(rss_after[-1], 1),
        "ticks": ticks,
        "missed_deadlines": overruns,
        "late_max_ms": round(late_max_ms, 2),
        "states_during_flood": sorted(states),
        "failsafe_reasons": sorted(reasons),
        "state_after": state,
        "received_hz": round(
            (counters.get("transport", {}).get("received", 0) - received0) / flood_s
        ),
        "overflow": counters.get("transport", {}).get("overflow"),
        "priority_received": counters.get("transport", {}).get("priority_received"),
        "table": {k: v for k, v in counters.get("table", {}).items() if v},
    }


def run_variant(variant: str, args: argparse.Namespace) -> dict[str, Any]:
    with tempfile.TemporaryDirectory(prefix="bench-hostile-") as tmp:
        mock_args, overrides = zenoh_demo_setup(Path(tmp))
        if variant == "allowed":
            overrides["tracks"] = {**overrides["tracks"], "allowed_sources": ["sim"]}
        endpoint = overrides["zenoh"]["listen_endpoints"][0]
        mock = MockProcess(
            SCENARIO, "px4", Path(tmp) / "report.json", args.duration + 180.0, mock_args
        )
        try:
            mission = demo_mission(SCENARIO, mock.udp_port, overrides)
            goal = list(mission.goals[0].pos_ned_m or (0.0, 0.0, -5.0))
            result = asyncio.run(flood_a_holding_daemon(Daemon(mission), endpoint, goal, args))
        finally:
            report = mock.stop()
    result["variant"] = variant
    result["collisions"] = len(report.get("collisions", []))
    return result


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--rate", type=float, default=100_000.0, help="tracks/s offered in all")
    p.add_argument("--duration", type=float, default=60.0, help="seconds of flood")
    p.add_argument("--flooders", type=int, default=2, help="flooding processes")
    p.add_argument("--variants", default="any,allowed")
    p.add_argument("--json", action="store_true")
    args = p.parse_args()
    results = [run_variant(v, args) for v in args.variants.split(",")]
    if args.json:
        print(json.dumps(results))
        return
    print(f"python {sys.version.split()[0]}, {time.strftime('%Y-%m-%d')}, rate {args.rate:.0f}/s")
    print()
    print(
        "| config | offered /s | received /s | RSS at start / max / growth (MB) | ticks "
        "| missed deadlines | late max (ms) | daemon state | collisions |"
    )
    print("|---|---:|---:|---|---:|---:|---:|---|---:|")
    for r in results:
        print(
            f"| {r['variant']} | {r['offered_hz']} | {r['received_hz']} | {r['rss_start_mb']} / "
            f"{r['rss_max_mb']} / {r['rss_growth_max_mb']:+} | {r['ticks']} "
            f"| {r['missed_deadlines']} | {r['late_max_ms']} | "
            f"{','.join(r['states_during_flood'])} -> {r['state_after']} | {r['collisions']} |"
        )
    print()
    for r in results:
        print(
            f"{r['variant']}: failsafe reasons {r['failsafe_reasons']}, overflow {r['overflow']}, "
            f"priority lane received {r['priority_received']}, table {r['table']}"
        )


if __name__ == "__main__":
    main()
