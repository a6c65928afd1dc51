"""The Zenoh-thread -> asyncio hand-over of `TrackSubscriber`, driven by fake samples.

The callback is called from a real second thread exactly as Zenoh would call it; only the
Zenoh sample object is faked (it is a plain value holder). The loop is kept busy while the
thread delivers, so what the drain sees is deterministic.
"""

from __future__ import annotations

import asyncio
import threading
import time
from dataclasses import dataclass
from typing import Any, cast

import pytest

from companion.tracks.codec import encode_track
from companion.tracks.keys import KeySpace
from companion.tracks.schema import LocalNed, Track
from companion.tracks.table import TableParams, TrackTable
from companion.tracks.zenoh_io import TrackSubscriber

KEYS = KeySpace("blf")


@dataclass
class FakePayload:
    data: bytes

    def to_bytes(self) -> bytes:
        return self.data


@dataclass
class FakeSample:
    key_expr: str
    payload: FakePayload


def sample(track_id: str, north_m: float, stamp_offset_ns: int = 0) -> FakeSample:
    t = Track(
        track_id, "radar1", time.time_ns() + stamp_offset_ns, LocalNed("home", (north_m, 0, 0)), 1.0
    )
    return FakeSample(KEYS.obstacle("radar1", track_id), FakePayload(encode_track(t)))


def deliver_from_zenoh_thread(sub: TrackSubscriber, samples: list[FakeSample]) -> None:
    on_sample = sub._on_sample  # the callback handed to declare_subscriber
    thread = threading.Thread(target=lambda: [on_sample(cast(Any, s)) for s in samples])
    thread.start()
    thread.join()  # blocks the loop on purpose: the drain cannot run before all are delivered


@pytest.mark.asyncio
async def test_the_newest_sample_of_a_key_wins_and_a_burst_costs_one_decode_per_key() -> None:
    table = TrackTable()
    sub = TrackSubscriber(cast(Any, None), table, KEYS, asyncio.get_running_loop())
    burst = [sample("a", float(n), n) for n in range(50)] + [sample("b", 7.0)]
    deliver_from_zenoh_thread(sub, burst)
    assert sub.stats["pending"] == 2
    await asyncio.wait_for(sub.updated.wait(), 5.0)
    assert sub.stats == {
        "received": 51,
        "overflow": 0,
        "callback_errors": 0,
        "ignored": 0,
        "pending": 0,
        "pending_bytes": 0,
        "ingested": 2,
        "priority_received": 0,
        "priority_overflow": 0,
    }
    obs = table.obstacles(time.monotonic())
    assert sorted(zip(obs.ids, obs.pos_ned_m[:, 0].tolist(), strict=True)) == [
        ("radar1/a", 49.0),
        ("radar1/b", 7.0),
    ]
    assert table.counters["accepted"] == 2


@pytest.mark.asyncio
async def test_beyond_max_pending_new_keys_are_dropped_and_counted_but_known_keys_update() -> None:
    table = TrackTable()
    sub = TrackSubscriber(cast(Any, None), table, KEYS, asyncio.get_running_loop(), max_pending=2)
    deliver_from_zenoh_thread(
        sub, [sample("a", 1.0), sample("b", 2.0), sample("c", 3.0), sample("a", 4.0, 1000)]
    )
    await asyncio.wait_for(sub.updated.wait(), 5.0)
    assert sub.stats["overflow"] == 1
    assert table.track_ids() == ("radar1/a", "radar1/b")
    obs = table.obstacles(time.monotonic(), vehicle_pos_ned_m=(0, 0, 0))
    assert obs.pos_ned_m[:, 0].tolist() == [2.0, 4.0]


@pytest.mark.asyncio
async def test_a_large_backlog_is_ingested_in_slices_that_let_other_tasks_run() -> None:
    table = TrackTable(TableParams(max_tracks_per_source=64))  # 35 tracks of one source
    loop = asyncio.get_running_loop()
    sub = TrackSubscriber(cast(Any, None), table, KEYS, loop, batch=10, budget_s=0.0)
    deliver_from_zenoh_thread(sub, [sample(f"t{i}", float(i)) for i in range(35)])
    progress: list[int] = []

    async def observer() -> None:
        while len(table) < 35:
            progress.append(len(table))
            await asyncio.sleep(0)

    await asyncio.wait_for(observer(), 5.0)
    assert sorted(set(progress)) == [10, 20, 30]  # the observer ran between the slices
    assert sub.stats["ingested"] == 35


@pytest.mark.asyncio
async def test_bad_payloads_are_counted_and_logged_at_most_once_per_reason_and_interval(
    caplog: pytest.LogCaptureFixture,
) -> None:
    table = TrackTable()
    sub = TrackSubscriber(cast(Any, None), table, KEYS, asyncio.get_running_loop())
    bad = [FakeSample(KEYS.obstacle("radar1", f"x{i}"), FakePayload(b"{oops")) for i in range(20)]
    with caplog.at_level("WARNING", logger="companion.tracks.zenoh_io"):
        deliver_from_zenoh_thread(sub, bad)
        await asyncio.wait_for(sub.updated.wait(), 5.0)
    assert table.counters["rejected.not_json"] == 20
    assert len(caplog.records) == 1
    assert "not_json" in caplog.records[0].getMessage()


def test_a_sample_after_the_loop_closed_is_counted_not_raised() -> None:
    loop = asyncio.new_event_loop()
    sub = TrackSubscriber(cast(Any, None), TrackTable(), KEYS, loop)
    loop.close()
    deliver_from_zenoh_thread(sub, [sample("a", 1.0)])
    assert sub.stats["callback_errors"] == 1


@pytest.mark.asyncio
async def test_the_hand_over_is_bounded_in_bytes_as_well_as_in_keys() -> None:
    table = TrackTable(TableParams(max_tracks_per_source=64))
    sub = TrackSubscriber(
        cast(Any, None), table, KEYS, asyncio.get_running_loop(), max_pending_bytes=4096
    )
    samples = [sample(f"t{i}", float(i)) for i in range(40)]  # ~200 B each: ~8 KB in all
    deliver_from_zenoh_thread(sub, samples)
    stats = sub.stats
    assert 0 < stats["pending_bytes"] <= 4096
    assert stats["overflow"] == 40 - stats["pending"] and stats["overflow"] > 0
    # A newer sample of a waiting key replaces it in place without counting twice.
    deliver_from_zenoh_thread(sub, [sample("t0", 100.0, stamp_offset_ns=1)])
    assert sub.stats["pending"] == stats["pending"]
    await asyncio.wait_for(sub.updated.wait(), 5.0)
    assert sub.stats["pending_bytes"] == 0 and len(table) == stats["pending"]


@pytest.mark.asyncio
async def test_a_full_bulk_lane_never_crowds_out_the_priority_lane() -> None:
    table = TrackTable(TableParams(max_tracks_per_source=64))
    sub = TrackSubscriber(
        cast(Any, None),
        table,
        KEYS,
        asyncio.get_running_loop(),
        max_pending=8,
        priority_key_exprs=(KEYS.obstacles_of("sim"),),
    )
    flood = [sample(f"t{i}", float(i)) for i in range(50)]  # radar1, the bulk lane: 8 fit
    sim_track = Track("a", "sim", time.time_ns(), LocalNed("home", (1.0, 0.0, 0.0)), 1.0)
    real = FakeSample(KEYS.obstacle("sim", "a"), FakePayload(encode_track(sim_track)))
    deliver_from_zenoh_thread(sub, flood)
    # Zenoh hands a sim sample to both subscriptions: the bulk one skips it.
    on_priority = sub._on_priority_sample
    thread = threading.Thread(
        target=lambda: (sub._on_sample(cast(Any, real)), on_priority(cast(Any, real)))
    )
    thread.start()
    thread.join()
    stats = sub.stats
    assert stats["overflow"] == 42 and stats["priority_received"] == 1
    assert stats["received"] == 9
    await asyncio.wait_for(sub.updated.wait(), 5.0)
    assert "sim/a" in table.track_ids() and table.counters["accepted"] == 9
