"""A hostile peer floods the daemon's track layer over real loopback Zenoh (no ACL in the way).

The defence in depth behind access control: the hostile process (`sitl_mock.hostile`, its own
process) sprays tracks of random sources and ids right around the vehicle, with absurd radii,
speeds and covariances mixed in, while the real required source ``sim`` keeps publishing three
farther tracks. At every 50 Hz tick the required tracks are all there and fresh, and every
structure stays within its bound: the table, the last-heard sources, the hand-over's bytes.
Deadlines and memory under a 100k tracks/s flood are measured by bench/bench_hostile.py.
"""

from __future__ import annotations

import asyncio
import json
import socket
import sys
import time

import pytest

from companion.config.tracks import PublishConfig, TracksConfig, ZenohConfig
from companion.tracks.keys import KeySpace
from companion.tracks.schema import LocalNed, Track
from companion.tracks.zenoh_io import TrackPublisher, open_session, open_track_layer

pytestmark = [pytest.mark.integration, pytest.mark.timeout(60)]

KEYS = KeySpace("blfhostile")
SIM_IDS = {"sim/a", "sim/b", "sim/c"}


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


@pytest.mark.asyncio
async def test_a_flood_of_random_sources_never_displaces_the_required_source_nor_grows_memory() -> (
    None
):
    ep = f"tcp/127.0.0.1:{free_port()}"
    cfg = TracksConfig(
        key_prefix=KEYS.prefix,
        required_sources=("sim",),
        publish=PublishConfig(state_rate_hz=0.0, telemetry_rate_hz=0.0),
    )
    loop = asyncio.get_running_loop()
    layer = open_track_layer(
        ZenohConfig(listen_endpoints=(ep,), multicast_scouting=False),
        cfg,
        loop,
        vehicle_position=lambda: (0.0, 0.0, -5.0),
    )
    sim_session = open_session(ZenohConfig(connect_endpoints=(ep,), multicast_scouting=False))
    sim = TrackPublisher(sim_session, KEYS)
    hostile = None
    table, sub = layer.table, layer.subscriber
    try:

        def publish_sim() -> None:
            for i, tid in enumerate("abc"):
                pos = (20.0 + i, 0.0, -5.0)
                sim.publish(Track(tid, "sim", time.time_ns(), LocalNed("home", pos), 0.5))

        deadline = time.monotonic() + 10.0
        while not set(table.track_ids()) >= SIM_IDS:
            assert time.monotonic() < deadline, "the sim tracks never arrived"
            publish_sim()
            await asyncio.sleep(0.05)

        hostile = await asyncio.create_subprocess_exec(
            sys.executable, "-m", "sitl_mock.hostile", "--connect", ep, "--rate", "30000",
            "--duration", "4", "--prefix", KEYS.prefix, "--near", "0", "0", "-5", "--seed", "7",
            stdout=asyncio.subprocess.PIPE,
        )  # fmt: skip
        ticks, worst = 0, {"tracks": 0, "sources": 0, "pending_bytes": 0}
        start = loop.time()
        next_tick = start
        while hostile.returncode is None:
            assert loop.time() - start < 30.0, "the hostile peer did not stop"
            next_tick += 0.02
            await asyncio.sleep(max(0.0, next_tick - loop.time()))
            if ticks % 2 == 0:
                publish_sim()  # 25 Hz
            snap = layer.source.snapshot(time.monotonic())
            ticks += 1
            assert snap.fresh, layer.source.silent
            assert set(snap.obstacles.ids) >= SIM_IDS, snap.obstacles.ids
            worst["tracks"] = max(worst["tracks"], len(table))
            worst["sources"] = max(worst["sources"], len(table.source_last_recv_mono_s()))
            worst["pending_bytes"] = max(worst["pending_bytes"], sub.stats["pending_bytes"])
        out, _ = await asyncio.wait_for(hostile.communicate(), 10.0)
        sent = json.loads(out.decode().strip().splitlines()[-1])
    finally:
        if hostile is not None and hostile.returncode is None:
            hostile.kill()
            await hostile.wait()
        sim.close()
        sim_session.close()  # type: ignore[no-untyped-call]
        layer.close()

    counters, stats = table.counters, sub.stats
    assert sent["sent"] > 50_000, sent  # ~4 s at 30k/s (less on a loaded machine)
    assert ticks > 100
    # The flood reached the subscriber: every sample Zenoh delivered is either taken for the
    # loop (received) or refused before copying (overflow). How they split depends on how fast
    # the loop drains, i.e. on the machine's load, so only their sum is bounded (19,173 taken
    # + 62,726 refused was seen with the flights running beside this test).
    assert stats["received"] + stats["overflow"] > 40_000, stats
    assert stats["received"] > 5_000 and stats["callback_errors"] == 0, stats
    assert worst["tracks"] <= cfg.max_tracks
    assert worst["sources"] <= cfg.max_sources + 1  # + the required one, kept apart
    assert worst["pending_bytes"] <= cfg.max_pending_bytes
    # The absurd ones had their own reasons; the plausible ones fought for places and lost
    # against each other, never against sim.
    for reason in ("implausible_radius", "implausible_speed"):
        assert counters[f"rejected.{reason}"] > 1000, counters
    assert counters["evicted"] + counters.get("rejected.table_full", 0) > 1000, counters
    assert counters["sources_forgotten"] > 1000, counters
