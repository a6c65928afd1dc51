"""One world for a fleet: a scenario's obstacles published as tracks on one shared clock.

``python -m sitl_mock.world --scenario S --epoch-utc-ns N --zenoh-connect tcp/127.0.0.1:7447``

A fleet flies N mocks, one per vehicle, each with its own process and sim clock. If each
published (or judged clearances against) the scenario's obstacles on its own clock, moving
obstacles would be in N places at once, a process-start stagger apart. Here ONE process
publishes every obstacle for every vehicle, on the world clock: script time 0 is the UTC
instant ``--epoch-utc-ns``, and every mock of the fleet runs ``--scenario-clock world`` with the
same epoch, so each mock's ground truth puts each obstacle exactly where the tracks said it was.
Before the epoch the obstacles stand still at their t = 0 state (velocity zero).

The publication is the mock's own (`sitl_mock.obstacle_publisher`: the same sampler, the same
hand-written schema-v1 payloads, measurement-time stamps, congestion control DROP), driven by a
100 Hz loop on the monotonic clock instead of a physics tick. It prints one JSON line once its
session is open, and its counters as another when it stops (SIGTERM, SIGINT or ``--duration``).
"""

from __future__ import annotations

import argparse
import asyncio
import contextlib
import json
import logging
import signal
import sys
import time
from collections.abc import Sequence
from pathlib import Path
from typing import Any

from sitl_mock.config import MockConfig
from sitl_mock.obstacle_publisher import (
    ObstaclePublisher,
    SimUtcClock,
    TrackPublishConfig,
    TrackSampler,
    ZenohOptions,
)
from sitl_mock.scenario_clock import ScenarioClock
from sitl_mock.scenario_loader import load_scenario

__all__ = ["main", "run_world"]

_TICK_S = 0.01


async def run_world(
    scenario: Path, epoch_utc_ns: int, tracks: TrackPublishConfig, duration_s: float | None
) -> dict[str, Any]:
    """Publish ``scenario``'s obstacles on the world clock until stopped; return the counters."""
    cfg = MockConfig().with_scenario(load_scenario(scenario))
    clock = ScenarioClock("world")
    clock.anchor(0.0)  # our "sim time" is seconds since the world epoch
    sampler = TrackSampler(tracks, cfg.obstacles, 0.0, cfg.vehicle_radius_m, clock=clock)
    loop = asyncio.get_running_loop()
    # World time = UTC - epoch, read once and carried on the monotonic clock (like the mock).
    utc_clock = SimUtcClock(epoch_utc_ns, 1.0)
    publisher = ObstaclePublisher(tracks, sampler, lambda: utc_clock, loop)
    stop = asyncio.Event()
    for sig in (signal.SIGINT, signal.SIGTERM):
        with contextlib.suppress(NotImplementedError):
            loop.add_signal_handler(sig, stop.set)
    publisher.open()
    try:
        print(json.dumps({"ready": True, "keys": list(sampler.keys)}), flush=True)
        t0_world_s = (time.time_ns() - epoch_utc_ns) * 1e-9
        t0_mono = loop.time()
        k = 0
        while not stop.is_set():
            k += 1
            delay = t0_mono + k * _TICK_S - loop.time()
            with contextlib.suppress(TimeoutError):
                await asyncio.wait_for(stop.wait(), max(delay, 0.0))
            now_s = t0_world_s + (loop.time() - t0_mono)
            if duration_s is not None and loop.time() - t0_mono >= duration_s:
                break
            publisher.on_tick(now_s)
    finally:
        stats = publisher.stats()
        publisher.close()
    return stats


def main(argv: Sequence[str] | None = None) -> int:
    """Command line entry (see the module docstring)."""
    p = argparse.ArgumentParser(prog="python -m sitl_mock.world", description=__doc__)
    p.add_argument("--scenario", type=Path, required=True, help="scenario YAML (its obstacles)")
    p.add_argument("--epoch-utc-ns", type=int, required=True, help="UTC ns of script time 0")
    p.add_argument("--zenoh-config", type=Path, default=None, help="full Zenoh JSON5 config")
    p.add_argument("--zenoh-mode", choices=("peer", "client"), default=None)
    p.add_argument("--zenoh-connect", action="append", default=[], metavar="ENDPOINT")
    p.add_argument("--zenoh-multicast", choices=("on", "off"), default=None)
    p.add_argument("--source", default="sim", help="track source and key chunk (sim)")
    p.add_argument("--prefix", default="blf", help="key prefix (blf)")
    p.add_argument("--rate-hz", type=float, default=20.0, help="publications per second (20)")
    p.add_argument("--duration", type=float, default=None, help="stop after this many seconds")
    p.add_argument("--log-level", default="WARNING")
    args = p.parse_args(argv)
    logging.basicConfig(level=args.log_level.upper(), stream=sys.stderr)
    try:
        tracks = TrackPublishConfig(
            zenoh=ZenohOptions(
                mode=args.zenoh_mode,
                connect_endpoints=tuple(args.zenoh_connect),
                multicast_scouting=None
                if args.zenoh_multicast is None
                else args.zenoh_multicast == "on",
                config_file=args.zenoh_config,
            ),
            rate_hz=args.rate_hz,
            key_prefix=args.prefix,
            source=args.source,
        )
        stats = asyncio.run(run_world(args.scenario, args.epoch_utc_ns, tracks, args.duration))
    except (ValueError, OSError) as exc:
        print(f"sitl_mock.world: {exc}", file=sys.stderr)
        return 2
    print(json.dumps({"stopped": True, "tracks": stats}), flush=True)
    return 0


if __name__ == "__main__":
    sys.exit(main())
