"""Benchmark of the track layer: decode cost, table cost, and ingestion through loopback Zenoh.

Usage: ``.venv/bin/python bench/bench_tracks.py [--duration 3] [--json]``

Part 1 (micro): per-track cost of decoding (JSON; plus, for the record, a bare ``struct.unpack``
of the same fields, the floor any compact binary encoding could reach), of ``ingest_payload``
(decode + table update), of the Zenoh-thread callback, and of ``obstacles()`` per tick.

Part 2 (end to end): a publisher in a separate process (so it does not share our GIL) sends
tracks for 100 or 1000 distinct ids over a real loopback Zenoh session (peer to peer, multicast
scouting off) at several offered rates; our side runs `TrackSubscriber` + `TrackTable` on an
asyncio loop that also ticks at 50 Hz on absolute deadlines, calling ``table.obstacles()`` like the
control loop. Reported: samples received by Zenoh callbacks, payloads ingested by the table (after
newest-wins coalescing), tracks accepted, and the tick loop's lateness and missed deadlines
(a tick that ends after the next one was due).
"""

from __future__ import annotations

import argparse
import asyncio
import contextlib
import json
import math
import multiprocessing as mp
import re
import socket
import struct
import sys
import time
import timeit
from dataclasses import dataclass
from typing import Any

from companion.config.tracks import ZenohConfig
from companion.tracks.codec import decode_track, encode_track
from companion.tracks.keys import KeySpace
from companion.tracks.schema import ID_PATTERN, LocalNed, Track, Wgs84
from companion.tracks.table import TableParams, TrackTable
from companion.tracks.zenoh_io import TrackSubscriber, open_session

KEYS = KeySpace("blfbench")
TICK_HZ = 50.0


def _us(fn: Any, n: int) -> float:
    best = min(timeit.repeat(fn, number=n, repeat=5))
    return best / n * 1e6


_LAYOUT = struct.Struct("<BB16s16s16sq3d3d9dd")  # a fixed layout of a full local_ned track
_ID = re.compile(ID_PATTERN)


def _struct_prototype_decode(data: bytes) -> Track:
    """What a compact codec would cost: unpack, then the checks the JSON codec also makes."""
    if len(data) != _LAYOUT.size:
        raise ValueError("size")
    f = _LAYOUT.unpack(data)
    if f[0] != 1:
        raise ValueError("version")
    ids = [b.rstrip(b"\0").decode("ascii") for b in f[2:5]]
    if not all(_ID.fullmatch(i) for i in ids):
        raise ValueError("id")
    if not f[5] > 0:
        raise ValueError("stamp")
    nums = f[6:]
    if not all(math.isfinite(x) for x in nums):
        raise ValueError("finite")
    pos, vel, cov, radius = nums[0:3], nums[3:6], nums[6:15], nums[15]
    if max(abs(x) for x in pos) > 1e5 or math.hypot(*vel) > 400 or not 0 < radius <= 1000:
        raise ValueError("range")
    return Track(ids[0], ids[1], f[5], LocalNed(ids[2], pos), radius, vel, cov)


def micro() -> list[tuple[str, float]]:
    now_ns = time.time_ns()
    full = Track(
        "intruder-7",
        "radar1",
        now_ns,
        LocalNed("home", (12.0, -3.5, -20.0)),
        1.5,
        (1.0, 0.0, 0.0),
        (0.04, 0.0, 0.0, 0.0, 0.04, 0.0, 0.0, 0.0, 0.09),
        "uav",
    )
    minimal = Track("b", "sim", now_ns, LocalNed("home", (1.0, 2.0, -3.0)), 0.5)
    geo = Track("a1b2c3", "adsb", now_ns, Wgs84(47.39, 8.54, 500.0), 30.0, (50.0, 0.0, 0.0))
    b_full, b_min, b_geo = encode_track(full), encode_track(minimal), encode_track(geo)
    layout = _LAYOUT
    b_struct = layout.pack(
        1,
        1,
        b"intruder-7",
        b"radar1",
        b"home",
        now_ns,
        12.0,
        -3.5,
        -20.0,
        1.0,
        0.0,
        0.0,
        0.04,
        0.0,
        0.0,
        0.0,
        0.04,
        0.0,
        0.0,
        0.0,
        0.09,
        1.5,
    )
    rows = [
        (f"decode JSON, full track ({len(b_full)} B)", _us(lambda: decode_track(b_full), 20000)),
        (f"decode JSON, minimal track ({len(b_min)} B)", _us(lambda: decode_track(b_min), 20000)),
        (f"decode JSON, wgs84 track ({len(b_geo)} B)", _us(lambda: decode_track(b_geo), 20000)),
        (
            f"reference: bare struct.unpack, no checks ({layout.size} B, not shipped)",
            _us(lambda: layout.unpack(b_struct), 20000),
        ),
        (
            "reference: struct prototype + the same checks (not shipped)",
            _us(lambda: _struct_prototype_decode(b_struct), 20000),
        ),
        ("encode JSON, full track", _us(lambda: encode_track(full), 20000)),
    ]
    table = TrackTable(TableParams(max_tracks=2000, max_tracks_per_source=2000))
    key = KEYS.obstacle("radar1", "intruder-7")
    counter = iter(range(10**9))

    def ingest() -> None:
        # A fresh stamp each time so every call is accepted (not out_of_order).
        t = Track(
            "intruder-7",
            "radar1",
            now_ns + next(counter),
            full.position,
            1.5,
            full.vel_ned_m_s,
            full.pos_cov_ned_m2,
        )
        table.ingest(t, 0.0, now_ns)

    rows.append(("table.ingest (decoded track, update)", _us(ingest, 20000)))
    table2 = TrackTable(TableParams(max_tracks=2000, max_tracks_per_source=2000))
    payloads = [
        encode_track(
            Track(
                "intruder-7",
                "radar1",
                now_ns + i,
                full.position,
                1.5,
                full.vel_ned_m_s,
                full.pos_cov_ned_m2,
            )
        )
        for i in range(20000)
    ]
    it = iter(payloads)
    rows.append(
        (
            "table.ingest_payload (key + decode + update)",
            _us(lambda: table2.ingest_payload(KEYS, key, next(it), 0.0, now_ns), 3000),
        )
    )

    @dataclass
    class _P:
        data: bytes

        def to_bytes(self) -> bytes:
            return self.data

    @dataclass
    class _S:
        key_expr: str
        payload: _P

    loop = asyncio.new_event_loop()
    sub = TrackSubscriber(None, TrackTable(), KEYS, loop, max_pending=10**9)  # type: ignore[arg-type]
    samples = [_S(KEYS.obstacle("radar1", f"t{i % 1000}"), _P(b_full)) for i in range(20000)]
    it_s = iter(samples)
    rows.append(
        ("Zenoh-thread callback (hand-over only)", _us(lambda: sub._on_sample(next(it_s)), 3000))
    )  # type: ignore[arg-type]
    loop.close()
    for n in (64, 1000):
        t = TrackTable(TableParams(max_tracks=n, max_tracks_per_source=n))
        for i in range(n):
            t.ingest(
                Track(
                    f"t{i}",
                    "radar1",
                    now_ns,
                    LocalNed("home", (float(i), 0.0, -5.0)),
                    1.0,
                    (1.0, 0.0, 0.0),
                ),
                0.0,
                now_ns,
            )
        rows.append(
            (
                f"table.obstacles() per tick, {n} tracks",
                _us(lambda t=t: t.obstacles(0.5, (0.0, 0.0, 0.0)), 300),
            )
        )
    return rows


def publisher_main(port: int, n_ids: int, rate_hz: float, run_s: float, prefix: str) -> None:
    """Child process: publish tracks round-robin over ``n_ids`` at ``rate_hz`` (0: flat out)."""
    import zenoh

    conf = zenoh.Config()
    conf.insert_json5("mode", '"peer"')
    conf.insert_json5("scouting/multicast/enabled", "false")
    conf.insert_json5("connect/endpoints", json.dumps([f"tcp/127.0.0.1:{port}"]))
    session = zenoh.open(conf)
    keys = KeySpace(prefix)
    pubs = [
        session.declare_publisher(
            keys.obstacle("bench", f"t{i}"), congestion_control=zenoh.CongestionControl.DROP
        )
        for i in range(n_ids)
    ]
    template = (
        '{"v":1,"id":"t%d","source":"bench","stamp_utc_ns":%d,"frame":"local_ned",'
        '"origin":"home","pos_ned_m":[%d.0,1.0,-5.0],"vel_ned_m_s":[1.0,0.0,0.0],"radius_m":1.0}'
    )
    start = time.monotonic()
    sent = 0
    while True:
        now = time.monotonic()
        if now - start > run_s:
            break
        due = n_ids * 8 if rate_hz <= 0 else int((now - start) * rate_hz) - sent
        for _ in range(max(due, 0)):
            i = sent % n_ids
            pubs[i].put((template % (i, time.time_ns(), i % 500)).encode())
            sent += 1
        if rate_hz > 0:
            time.sleep(0.001)
    session.close()


@dataclass
class Result:
    n_ids: int
    offered_hz: float
    received_hz: float
    ingested_hz: float
    accepted_hz: float
    overflow: int
    ticks: int
    missed: int
    lateness_p99_ms: float
    lateness_max_ms: float


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


async def end_to_end(n_ids: int, rate_hz: float, duration_s: float) -> Result:
    port = free_port()
    session = open_session(
        ZenohConfig(listen_endpoints=(f"tcp/127.0.0.1:{port}",), multicast_scouting=False)
    )
    # One source with every id: no per-source quota in the way of what is measured here.
    table = TrackTable(
        TableParams(max_tracks=n_ids, max_tracks_per_source=n_ids, max_latency_s=5.0)
    )
    loop = asyncio.get_running_loop()
    sub = TrackSubscriber(
        session, table, KEYS, loop, max_pending=max(4096, 2 * n_ids), log_interval_s=60.0
    )
    sub.start()
    ctx = mp.get_context("spawn")
    warmup_s = 1.0
    proc = ctx.Process(
        target=publisher_main, args=(port, n_ids, rate_hz, warmup_s + duration_s + 2.0, KEYS.prefix)
    )
    proc.start()
    try:
        # Wait (deadline) for the first sample, then let the rate settle.
        deadline = loop.time() + 20.0
        while sub.stats["received"] == 0:
            if loop.time() > deadline:
                raise RuntimeError("publisher never connected")
            sub.updated.clear()
            with contextlib.suppress(TimeoutError):
                await asyncio.wait_for(sub.updated.wait(), 0.1)
        period_s = 1.0 / TICK_HZ
        lateness: list[float] = []
        missed = 0
        t_next = loop.time() + period_s
        t_warm_end = loop.time() + warmup_s
        s0: dict[str, int] = {}
        a0 = 0
        t_start = t_end = 0.0
        while True:
            await asyncio.sleep(max(0.0, t_next - loop.time()))
            now = loop.time()
            if not s0 and now >= t_warm_end:
                s0, a0, t_start = dict(sub.stats), table.counters.get("accepted", 0), now
            table.obstacles(time.monotonic(), (0.0, 0.0, -5.0))
            done = loop.time()
            if s0:
                lateness.append(now - t_next)
                if done > t_next + period_s:
                    missed += 1
            t_next += period_s
            if s0 and now - t_start >= duration_s:
                t_end = now
                break
        s1, a1 = dict(sub.stats), table.counters.get("accepted", 0)
    finally:
        proc.join(timeout=10)
        if proc.is_alive():
            proc.terminate()
            proc.join()
        sub.close()
        session.close()
    span = t_end - t_start
    lat_ms = sorted(x * 1e3 for x in lateness)
    return Result(
        n_ids=n_ids,
        offered_hz=rate_hz,
        received_hz=(s1["received"] - s0["received"]) / span,
        ingested_hz=(s1["ingested"] - s0["ingested"]) / span,
        accepted_hz=(a1 - a0) / span,
        overflow=s1["overflow"],
        ticks=len(lateness),
        missed=missed,
        lateness_p99_ms=lat_ms[int(0.99 * (len(lat_ms) - 1))] if lat_ms else 0.0,
        lateness_max_ms=max(lat_ms, default=0.0),
    )


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--duration", type=float, default=3.0, help="measured seconds per run")
    parser.add_argument(
        "--rates",
        type=float,
        nargs="*",
        default=[1000.0, 10000.0, 20000.0, 0.0],
        help="offered tracks/s per run (0: as fast as the publisher can)",
    )
    parser.add_argument("--json", action="store_true", help="machine-readable output")
    parser.add_argument(
        "--switch-interval-ms",
        type=float,
        default=None,
        help="sys.setswitchinterval for our process (GIL hand-over; Python's default is 5 ms)",
    )
    args = parser.parse_args()
    if args.switch_interval_ms is not None:
        sys.setswitchinterval(args.switch_interval_ms / 1000.0)
    rows = micro()
    results = [
        asyncio.run(end_to_end(n, rate, args.duration)) for n in (100, 1000) for rate in args.rates
    ]
    if args.json:
        print(json.dumps({"micro_us": dict(rows), "end_to_end": [r.__dict__ for r in results]}))
        return
    print(f"python {sys.version.split()[0]}, {time.strftime('%Y-%m-%d')}")
    print()
    print("| operation | cost per call (us) |")
    print("|---|---:|")
    for name, us in rows:
        print(f"| {name} | {us:.2f} |")
    print()
    print(
        f"Ingestion through loopback Zenoh, {args.duration:.0f} s per run, tick loop at "
        f"{TICK_HZ:.0f} Hz calling table.obstacles():"
    )
    print()
    print(
        "| ids | offered /s | received /s | ingested /s | accepted /s | overflow | ticks "
        "| missed deadlines | tick lateness p99 / max (ms) |"
    )
    print("|---:|---:|---:|---:|---:|---:|---:|---:|---:|")
    for r in results:
        offered = "max" if r.offered_hz <= 0 else f"{r.offered_hz:.0f}"
        print(
            f"| {r.n_ids} | {offered} | {r.received_hz:.0f} | {r.ingested_hz:.0f} "
            f"| {r.accepted_hz:.0f} | {r.overflow} | {r.ticks} | {r.missed} "
            f"| {r.lateness_p99_ms:.2f} / {r.lateness_max_ms:.2f} |"
        )


if __name__ == "__main__":
    main()
