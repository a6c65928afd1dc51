"""sitl_mock publishes its scripted obstacles over real loopback Zenoh; companion receives them.

The mock's payloads are built by hand (``sitl_mock.obstacle_publisher``); the receiving side here
is companion's own decoder, track table and subscriber, so each side checks the other. Every
session has multicast scouting off and meets on an explicit ``tcp/127.0.0.1:PORT`` endpoint with
a free port. Nothing syncs on a fixed sleep: tests wait on conditions with deadlines (samples put
before a subscription has propagated are legitimately lost, so counts are "at least" and gaps are
measured between the first and last sample received).

Ground truth: a sample stamped ``stamp_utc_ns`` must carry the scripted obstacle's state at the
sim time that stamp maps back to (``vehicle.sim_clock.sim_s``), whatever the delay or speed.
"""

from __future__ import annotations

import asyncio
import itertools
import json
import select
import signal
import subprocess
import sys
import threading
import time
from collections.abc import Callable, Iterator
from contextlib import contextmanager
from dataclasses import dataclass, replace
from pathlib import Path
from typing import Any

import numpy as np
import pytest
import zenoh

from companion.config.tracks import ZenohConfig
from companion.scenario import obstacles_at
from companion.tracks.keys import KeySpace
from companion.tracks.table import TableParams, TrackTable
from companion.tracks.zenoh_io import TrackSubscriber, open_session
from sitl_mock import (
    MockConfig,
    ThreadedMockVehicle,
    TrackFaults,
    TrackPublishConfig,
    ZenohOptions,
    load_scenario,
)
from sitl_mock.obstacle_publisher import SimUtcClock, ZenohOpenError
from sitl_mock.testing import free_tcp_port

pytestmark = [pytest.mark.integration, pytest.mark.timeout(60)]

ROOT = Path(__file__).resolve().parents[2]
SEC41 = load_scenario(ROOT / "configs" / "paper_sec41.yaml")
IDS = ("sphere-1", "sphere-2", "sphere-3")
KEYS = KeySpace("blf")
DEADLINE_S = 10.0
# Samples per track left out of rate statistics: the first ones after a subscriber joins can
# arrive while Zenoh is still completing the route. One CI run had a 50-tick hole, position not
# recorded; a failure now prints where the widest gap is.
WARM_UP_SAMPLES = 20


def endpoint(port: int) -> str:
    return f"tcp/127.0.0.1:{port}"


@dataclass(frozen=True)
class Received:
    key: str
    payload: bytes
    obj: dict[str, Any]
    recv_utc_ns: int
    recv_mono_s: float


class Collector:
    """A raw subscriber keeping every sample with its arrival time (stamped on the Zenoh thread)."""

    def __init__(self, session: zenoh.Session, key_expr: str = "blf/@v1/obstacles/**") -> None:
        self._cond = threading.Condition()
        self.samples: list[Received] = []
        self._sub = session.declare_subscriber(key_expr, self._on_sample)

    def _on_sample(self, sample: zenoh.Sample) -> None:
        utc_ns, mono_s = time.time_ns(), time.monotonic()
        data = sample.payload.to_bytes()
        item = Received(str(sample.key_expr), data, json.loads(data), utc_ns, mono_s)
        with self._cond:
            self.samples.append(item)
            self._cond.notify_all()

    def by_id(self) -> dict[str, list[Received]]:
        with self._cond:
            out: dict[str, list[Received]] = {}
            for s in self.samples:
                out.setdefault(s.obj["id"], []).append(s)
            return out

    def wait_per_track(self, count: int, ids: tuple[str, ...] = IDS) -> dict[str, list[Received]]:
        """Wait until every id has at least ``count`` samples (else fail at the deadline)."""

        def enough() -> bool:
            seen: dict[str, int] = {}
            for s in self.samples:
                seen[s.obj["id"]] = seen.get(s.obj["id"], 0) + 1
            return all(seen.get(i, 0) >= count for i in ids)

        with self._cond:
            ok = self._cond.wait_for(enough, DEADLINE_S)
        assert ok, f"fewer than {count} samples per track in {DEADLINE_S} s: {self.counts()}"
        return self.by_id()

    def counts(self) -> dict[str, int]:
        return {k: len(v) for k, v in self.by_id().items()}


@contextmanager
def subscriber_session(
    *, connect: tuple[str, ...] = (), listen: tuple[str, ...] = ()
) -> Iterator[zenoh.Session]:
    s = open_session(
        ZenohConfig(multicast_scouting=False, connect_endpoints=connect, listen_endpoints=listen)
    )
    try:
        yield s
    finally:
        s.close()  # type: ignore[no-untyped-call]


def mock_config(speed_factor: float = 1.0, **tracks: Any) -> tuple[MockConfig, str]:
    """paper_sec41 on a free UDP port, tracks listening on a free TCP endpoint."""
    ep = endpoint(free_tcp_port())
    zopts = tracks.pop("zenoh", ZenohOptions(listen_endpoints=(ep,), multicast_scouting=False))
    cfg = MockConfig(
        udp_listen=("127.0.0.1", 0),
        udp_targets=(),
        speed_factor=speed_factor,
        tracks=TrackPublishConfig(zenoh=zopts, **tracks),
    ).with_scenario(SEC41)
    return cfg, ep


@pytest.fixture
def tracked_mock() -> Iterator[Callable[..., tuple[ThreadedMockVehicle, Collector]]]:
    """Factory: a mock publishing tracks and a raw collector connected to it (both stopped)."""
    stack: list[Any] = []

    def make(speed_factor: float = 1.0, **tracks: Any) -> tuple[ThreadedMockVehicle, Collector]:
        cfg, ep = mock_config(speed_factor, **tracks)
        vehicle = ThreadedMockVehicle(cfg).start()
        stack.append(vehicle)
        cm = subscriber_session(connect=(ep,))
        session = cm.__enter__()
        stack.append(cm)
        return vehicle, Collector(session)

    yield make
    for item in reversed(stack):
        if isinstance(item, ThreadedMockVehicle):
            item.stop()
        else:
            item.__exit__(None, None, None)


def truth_of(cfg: MockConfig, clock: SimUtcClock, obj: dict[str, Any]) -> tuple[Any, Any, float]:
    """The scripted obstacle's (position, velocity, object radius) at the sample's stamp."""
    t_sim_s = clock.sim_s(obj["stamp_utc_ns"])
    truth = obstacles_at(cfg.obstacles, t_sim_s - cfg.scenario_t0_s)
    i = truth.ids.index(obj["id"])
    return truth.pos_ned_m[i], truth.vel_ned_m_s[i], truth.radius_m[i] - cfg.vehicle_radius_m


def assert_true_states(vehicle: ThreadedMockVehicle, samples: list[Received]) -> None:
    assert vehicle.report()["overruns"] == 0, "the physics re-anchored: stamps moved"
    clock, cfg = vehicle.sim_clock(), vehicle.vehicle.config
    for s in samples:
        pos, vel, radius = truth_of(cfg, clock, s.obj)
        np.testing.assert_allclose(s.obj["pos_ned_m"], pos, atol=1e-5, err_msg=str(s.obj))
        if "vel_ned_m_s" in s.obj:
            np.testing.assert_allclose(s.obj["vel_ned_m_s"], vel, atol=1e-5)
        assert s.obj["radius_m"] == pytest.approx(radius)
        assert s.key == f"blf/@v1/obstacles/sim/{s.obj['id']}"


# ------------------------------------------------------------------------ the real path


@pytest.mark.asyncio
async def test_every_obstacle_of_paper_sec41_reaches_companions_track_table_at_its_truth() -> None:
    cfg, ep = mock_config()
    vehicle = ThreadedMockVehicle(cfg).start()
    try:
        with subscriber_session(connect=(ep,)) as session:
            table = TrackTable(TableParams())
            raw = Collector(session)
            sub = TrackSubscriber(session, table, KEYS, asyncio.get_running_loop())
            with sub:
                async with asyncio.timeout(DEADLINE_S):
                    while (
                        len(table) < 3
                        or min(raw.counts().values(), default=0) < 20
                        or sub.stats["received"] < 60
                    ):
                        sub.updated.clear()
                        await sub.updated.wait()
                now_mono_s, now_utc_ns = time.monotonic(), time.time_ns()
                seen = table.obstacles(now_mono_s)
                transport = dict(sub.stats)
            samples = raw.by_id()
        assert table.track_ids() == tuple(f"sim/{i}" for i in IDS)
        assert table.rejected_total() == 0, table.counters
        # Newest-wins handover: a sample superseded before the loop drained it is coalesced,
        # never lost to the table, so what was handed over is what was accepted.
        assert transport["overflow"] == transport["callback_errors"] == 0, transport
        assert table.counters["accepted"] == transport["ingested"] >= 3, transport
        assert transport["ingested"] + transport["pending"] <= transport["received"], transport
        assert sorted(samples) == sorted(IDS)
        assert_true_states(vehicle, [s for per_id in samples.values() for s in per_id])
        clock = vehicle.sim_clock()
    finally:
        vehicle.stop()
    for per_id in samples.values():
        t_sim = [clock.sim_s(s.obj["stamp_utc_ns"]) for s in per_id]
        # 20 Hz in sim time, in order, none missing.
        np.testing.assert_allclose(np.diff(t_sim), 0.05, atol=1e-6)
        for s in per_id:
            assert s.obj["frame"] == "local_ned" and s.obj["origin"] == "home"
            assert 0 < s.recv_utc_ns - s.obj["stamp_utc_ns"] < 2_000_000_000
    # What the daemon would fly around now is where the obstacles really are now.
    truth_now = obstacles_at(cfg.obstacles, clock.sim_s(now_utc_ns) - cfg.scenario_t0_s)
    for oid, pos in zip(seen.ids, seen.pos_ned_m, strict=True):
        i = truth_now.ids.index(oid.removeprefix("sim/"))
        np.testing.assert_allclose(pos, truth_now.pos_ned_m[i], atol=0.05)
    assert seen.radius_m.tolist() == pytest.approx(
        [truth_now.radius_m[truth_now.ids.index(i.removeprefix("sim/"))] for i in seen.ids]
    )


# ------------------------------------------------------------------------ faults


def test_the_drop_rate_acts_as_configured_and_stamps_follow_sim_time_at_speed_2(
    tracked_mock: Callable[..., tuple[ThreadedMockVehicle, Collector]],
) -> None:
    rate_hz = 100.0
    vehicle, raw = tracked_mock(
        speed_factor=2.0, rate_hz=rate_hz, faults=TrackFaults(drop_rate=0.2, seed=1)
    )
    samples = raw.wait_per_track(150 + WARM_UP_SAMPLES)
    clock = vehicle.sim_clock()
    missing = expected = 0
    widest: tuple[int, str, int] = (0, "", 0)  # (gap in ticks, id, sample index): diagnostics
    for oid, per_id in samples.items():
        ticks = [round(clock.sim_s(s.obj["stamp_utc_ns"]) * rate_hz) for s in per_id]
        assert ticks == sorted(set(ticks))  # in order, no duplicates
        ticks = ticks[WARM_UP_SAMPLES:]
        expected += ticks[-1] - ticks[0] + 1
        missing += ticks[-1] - ticks[0] + 1 - len(ticks)
        gaps = [(b - a, oid, i) for i, (a, b) in enumerate(itertools.pairwise(ticks))]
        widest = max([widest, *gaps])
    # >= 450 received of ~560 offered: sigma of the fraction ~0.017.
    stats = vehicle.track_stats()
    assert stats is not None
    why = f"missing {missing}/{expected}; widest gap {widest}; mock {stats}"
    assert 0.12 < missing / expected < 0.28, why
    assert_true_states(vehicle, [s for v in samples.values() for s in v])
    assert 0.12 < stats["dropped"] / stats["offered"] < 0.28
    assert stats["invalid"] == stats["put_errors"] == stats["skipped_cycles"] == 0
    # Faults can change at run time: everything is dropped from now on.
    vehicle.set_track_faults(TrackFaults(drop_rate=1.0))
    before = vehicle.track_stats()
    assert before is not None
    vehicle.wait_for(lambda v: (v.track_stats() or {})["offered"] >= before["offered"] + 60, 5.0)
    after = vehicle.track_stats()
    assert after is not None and after["sent"] == before["sent"]


def test_a_delayed_track_arrives_late_but_carries_its_measurement_time(
    tracked_mock: Callable[..., tuple[ThreadedMockVehicle, Collector]],
) -> None:
    vehicle, raw = tracked_mock(faults=TrackFaults(delay_s=0.2))
    samples = raw.wait_per_track(15)
    every = [s for v in samples.values() for s in v]
    latency_s = np.array([(s.recv_utc_ns - s.obj["stamp_utc_ns"]) * 1e-9 for s in every])
    assert latency_s.min() >= 0.2 - 0.002  # stamps are the (earlier) measurement instants
    assert np.median(latency_s) < 0.2 + 0.3  # generous: a loaded host delays timers
    # Positions are those at the stamp, not at the send time (0.5 m/s x 0.2 s = 0.1 m off).
    assert_true_states(vehicle, every)
    # Companion's table takes them (latency well below max_latency_s).
    table = TrackTable(TableParams())
    for s in every:
        assert table.ingest_payload(KEYS, s.key, s.payload, s.recv_mono_s, s.recv_utc_ns) is None


def test_position_noise_has_the_configured_std_and_inflates_the_receivers_radius(
    tracked_mock: Callable[..., tuple[ThreadedMockVehicle, Collector]],
) -> None:
    sigma = 0.05
    vehicle, raw = tracked_mock(
        speed_factor=2.0, rate_hz=100.0, faults=TrackFaults(pos_noise_std_m=sigma, seed=2)
    )
    samples = raw.wait_per_track(200)
    clock, cfg = vehicle.sim_clock(), vehicle.vehicle.config
    residuals = []
    table = TrackTable(TableParams(covariance_sigmas=3.0))
    for s in (s for v in samples.values() for s in v):
        pos, vel, _ = truth_of(cfg, clock, s.obj)
        residuals.append(np.array(s.obj["pos_ned_m"]) - pos)
        np.testing.assert_allclose(s.obj["vel_ned_m_s"], vel, atol=1e-5)
        assert s.obj["pos_cov_ned_m2"] == pytest.approx([sigma**2] * 3)
        assert table.ingest_payload(KEYS, s.key, s.payload, s.recv_mono_s, s.recv_utc_ns) is None
    # The table is read as of the last sample's arrival, not of now: checking 600 residuals
    # on a loaded machine can take longer than the tracks' freshness limit.
    last_recv_mono_s = max(s.recv_mono_s for v in samples.values() for s in v)
    r = np.array(residuals)  # >= 600 x 3
    np.testing.assert_allclose(r.std(axis=0), sigma, rtol=0.12)
    np.testing.assert_allclose(r.mean(axis=0), 0.0, atol=0.008)
    seen = table.obstacles(last_recv_mono_s)
    radius = dict(zip(seen.ids, seen.radius_m.tolist(), strict=True))
    assert radius == pytest.approx(
        {"sim/sphere-1": 0.65, "sim/sphere-2": 0.75, "sim/sphere-3": 0.55}
    )


def test_without_velocity_companion_estimates_it_from_the_stamped_positions(
    tracked_mock: Callable[..., tuple[ThreadedMockVehicle, Collector]],
) -> None:
    vehicle, raw = tracked_mock(faults=TrackFaults(omit_velocity=True))
    samples = raw.wait_per_track(6)
    table = TrackTable(TableParams())
    for s in sorted((s for v in samples.values() for s in v), key=lambda s: s.recv_mono_s):
        assert "vel_ned_m_s" not in s.obj
        assert table.ingest_payload(KEYS, s.key, s.payload, s.recv_mono_s, s.recv_utc_ns) is None
    assert table.counters["velocity_estimated"] > 0
    # As of the last arrival (not of now, which a loaded machine can put past the freshness limit).
    seen = table.obstacles(max(s.recv_mono_s for v in samples.values() for s in v))
    linear = seen.ids.index("sim/sphere-1")  # constant velocity: the difference is exact
    np.testing.assert_allclose(seen.vel_ned_m_s[linear], [0.447, -0.224, 0.0], atol=1e-3)
    assert_true_states(vehicle, [s for v in samples.values() for s in v])


def test_after_a_stalled_host_the_stamps_follow_the_re_anchored_physics(
    tracked_mock: Callable[..., tuple[ThreadedMockVehicle, Collector]],
) -> None:
    vehicle, raw = tracked_mock()
    raw.wait_per_track(3)
    before = vehicle.sim_clock()
    vehicle.call(lambda v: time.sleep(0.5))  # blocks the mock's loop: the physics skips ahead
    after = vehicle.sim_clock()
    assert vehicle.report()["overruns"] >= 1
    assert after.utc_at_sim0_ns - before.utc_at_sim0_ns >= 250_000_000
    n = len(raw.samples)
    raw.wait_per_track(3 + n // 3 + 3)
    cfg = vehicle.vehicle.config
    # Samples measured after the stall map back to sim time with the shifted clock.
    for s in raw.samples[n + 3 :]:
        pos, _, _ = truth_of(cfg, after, s.obj)
        np.testing.assert_allclose(s.obj["pos_ned_m"], pos, atol=1e-5)


# ------------------------------------------------------------------------ sessions


@pytest.mark.parametrize("mode", ["peer", "client"])
def test_the_mock_can_connect_to_a_listening_receiver_as_peer_or_client(
    mode: str, mock_vehicle: Callable[[MockConfig], ThreadedMockVehicle]
) -> None:
    ep = endpoint(free_tcp_port())
    with subscriber_session(listen=(ep,)) as session:
        raw = Collector(session)
        cfg, _ = mock_config(
            zenoh=ZenohOptions(mode=mode, connect_endpoints=(ep,), multicast_scouting=False)  # type: ignore[arg-type]
        )
        vehicle = mock_vehicle(cfg)
        samples = raw.wait_per_track(3)
        assert_true_states(vehicle, [s for v in samples.values() for s in v])


def test_a_zenoh_json5_file_configures_the_session(
    tmp_path: Path, mock_vehicle: Callable[[MockConfig], ThreadedMockVehicle]
) -> None:
    ep = endpoint(free_tcp_port())
    conf = tmp_path / "mock.json5"
    conf.write_text(
        "{ // the mock's session, as an operator would write it\n"
        f'  mode: "peer", listen: {{ endpoints: ["{ep}"] }},\n'
        "  scouting: { multicast: { enabled: false } },\n}\n",
        encoding="utf-8",
    )
    cfg, _ = mock_config(zenoh=ZenohOptions(config_file=conf), source="sim")
    vehicle = mock_vehicle(cfg)
    with subscriber_session(connect=(ep,)) as session:
        samples = Collector(session).wait_per_track(3)
    assert_true_states(vehicle, [s for v in samples.values() for s in v])


def test_a_mock_without_zenoh_options_opens_no_session(
    monkeypatch: pytest.MonkeyPatch, mock_vehicle: Callable[[MockConfig], ThreadedMockVehicle]
) -> None:
    opened: list[object] = []
    real_open = zenoh.open

    def spy(conf: zenoh.Config) -> zenoh.Session:
        opened.append(conf)
        return real_open(conf)

    monkeypatch.setattr(zenoh, "open", spy)
    plain = replace(mock_config()[0], tracks=None)
    vehicle = mock_vehicle(plain)
    vehicle.wait_for(lambda v: v.now_s >= 0.2, 5.0)  # it runs (the publisher would have put)
    assert opened == []
    assert vehicle.vehicle.track_publisher is None and vehicle.track_stats() is None
    assert "tracks" not in vehicle.report()
    # The spy does see a session when one is configured.
    tracked = mock_vehicle(mock_config()[0])
    assert len(opened) == 1
    assert tracked.vehicle.track_publisher is not None


def test_a_taken_listen_endpoint_fails_start_up_clearly(tcp_port: Callable[[], int]) -> None:
    ep = endpoint(tcp_port())
    with subscriber_session(listen=(ep,)):
        cfg, _ = mock_config(zenoh=ZenohOptions(listen_endpoints=(ep,), multicast_scouting=False))
        vehicle = ThreadedMockVehicle(cfg)
        with pytest.raises(ZenohOpenError, match="zenoh session"):
            vehicle.start()
        vehicle.stop()


def test_the_sitl_mock_command_publishes_faulted_tracks_from_its_flags(tmp_path: Path) -> None:
    ep = endpoint(free_tcp_port())
    report = tmp_path / "report.json"
    proc = subprocess.Popen(
        [
            sys.executable, "-m", "sitl_mock",
            "--scenario", str(ROOT / "configs" / "paper_sec41.yaml"), "--udp-listen", "127.0.0.1:0",
            "--no-udp-target", "--no-stdin", "--log-level", "WARNING",
            "--report", str(report), "--zenoh-listen", ep, "--zenoh-multicast", "off",
            "--track-rate-hz", "50", "--track-source", "radar9", "--track-drop", "0.5",
            "--track-no-velocity", "--seed", "3",
        ],
        stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
    )  # fmt: skip
    try:
        assert proc.stdout is not None
        ready_fds, _, _ = select.select([proc.stdout], [], [], DEADLINE_S)
        assert ready_fds, "no ready line"
        ready = json.loads(proc.stdout.readline())
        assert ready["tracks"] == {
            "key_expr": "blf/@v1/obstacles/radar9/*",
            "listen": [ep],
            "connect": [],
            "rate_hz": 50.0,
        }
        with subscriber_session(connect=(ep,)) as session:
            samples = Collector(session).wait_per_track(10)
    finally:
        proc.send_signal(signal.SIGTERM)
        proc.wait(10.0)
    assert proc.returncode == 0
    every = [s for v in samples.values() for s in v]
    assert all(s.key.startswith("blf/@v1/obstacles/radar9/") for s in every)
    assert all("vel_ned_m_s" not in s.obj and s.obj["source"] == "radar9" for s in every)
    # The process's sim clock, recovered from the linear obstacle: pos = start + vel * t.
    first = samples["sphere-1"][0].obj
    t_s = (first["pos_ned_m"][0] - (-2.876)) / 0.447
    clock = SimUtcClock(first["stamp_utc_ns"] - round(t_s * 1e9))
    cfg = MockConfig().with_scenario(SEC41)
    for s in every:
        pos, _, radius = truth_of(cfg, clock, s.obj)
        np.testing.assert_allclose(s.obj["pos_ned_m"], pos, atol=1e-4)
        assert s.obj["radius_m"] == pytest.approx(radius)
    tracks = json.loads(report.read_text("utf-8"))["tracks"]
    assert 0.4 < tracks["dropped"] / tracks["offered"] < 0.6
    assert tracks["sent"] == tracks["offered"] - tracks["dropped"]
