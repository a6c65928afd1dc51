"""The daemon flies with obstacles delivered ONLY as tracks over real loopback Zenoh.

The mock publishes the scenario's true obstacle states (``sitl_mock.obstacle_publisher``) on the
``at-start`` scenario clock; the daemon's session listens on a free ``tcp/127.0.0.1:PORT``
(multicast scouting off) and flies ``obstacles_from: tracks`` with ``required_sources: [sim]``.
Flight outcomes are judged by the MOCK's ground-truth report; the daemon's own counters
(``Daemon.track_counters`` / ``DaemonReport.tracks``) show what it received and rejected. Every
wait is a condition with a deadline.

Radius inflation with noisy tracks: the mock sends its noise as ``pos_cov_ned_m2`` = sigma^2 per
axis, and the daemon's table adds ``covariance_sigmas`` (3) x sigma to the radius: 5 cm noise
-> +0.15 m on every obstacle (before the vehicle radius).

Track expiry on its own (a track that stops updating leaves the table ``max_age_s`` after its
last receipt) is tested at table level over real Zenoh in ``test_zenoh_tracks.py``; here the
silent-source flight checks that the daemon's table empties too.
"""

from __future__ import annotations

import asyncio
import json
import random
import subprocess
import sys
import threading
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

import pytest
import track_fuzz
import zenoh

from companion.app import Daemon
from companion.commands import State
from companion.config.tracks import ZenohConfig
from companion.harness.flight import demo_mission, run_demo
from companion.harness.mock import free_tcp_port, mock_config
from companion.tracks.codec import encode_track
from companion.tracks.keys import KeySpace
from companion.tracks.schema import LocalNed, Reject, Track
from companion.tracks.table import TrackTable
from companion.tracks.zenoh_io import open_session
from sitl_mock import ThreadedMockVehicle, TrackFaults, TrackPublishConfig, ZenohOptions

pytestmark = [pytest.mark.integration, pytest.mark.timeout(120)]

CONFIGS = Path(__file__).resolve().parents[2] / "configs"
SEC41 = CONFIGS / "paper_sec41.yaml"
KEYS = KeySpace("blf")
SIM_IDS = {"sim/sphere-1", "sim/sphere-2", "sim/sphere-3"}


def endpoint(port: int) -> str:
    return f"tcp/127.0.0.1:{port}"


def assert_clean_arrival(result: Any) -> None:
    s, report = result.summary, result.report
    assert s["obstacles_via"] == "zenoh"
    assert s["reached"], s
    assert s["collisions"] == 0, report["collisions"]
    assert s["min_clearance_m"] > 0.0
    assert s["final_distance_m"] <= report["goal"]["tolerance_m"] + 0.1
    assert result.daemon.final_state == State.HOLDING, result.daemon.reason
    # The scenario clock started at the start, so the obstacles were really in the way: each
    # came within 1.5 m of the vehicle's zone (timed to cross the straight line).
    assert s["scenario_clock"] == "at-start" and s["scenario_t0_s"] is not None
    assert max(c["clearance_m"] for c in report["min_clearance"]) < 1.5, report["min_clearance"]


def fuzz_payloads(rng: random.Random, n: int) -> list[bytes]:
    """Invalid payloads of five kinds (garbage, junk values, NaN, oversize, wrong version)."""
    valid = json.loads(
        encode_track(Track("f", "fuzz", time.time_ns(), LocalNed("home", (12.0, -3.5, -8.0)), 1.0))
    )
    return track_fuzz.fuzz_payloads(rng, n, valid)


class Fuzzer:
    """A foreign Zenoh peer listening on its own port that sprays invalid payloads on the
    obstacle keys (distinct keys, so none is coalesced away) from a thread until stopped."""

    def __init__(self, payloads: list[bytes]) -> None:
        self.endpoint = endpoint(free_tcp_port())
        self.session = open_session(
            ZenohConfig(listen_endpoints=(self.endpoint,), multicast_scouting=False)
        )
        self.payloads = payloads
        self.sent = 0
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, name="fuzzer", daemon=True)

    def _run(self) -> None:
        pubs = [
            self.session.declare_publisher(
                KEYS.obstacle("fuzz", f"f{i}"), congestion_control=zenoh.CongestionControl.DROP
            )
            for i in range(len(self.payloads))
        ]
        bad_key = self.session.declare_publisher("blf/@v1/obstacles/fuzz/a/b")
        while not self._stop.wait(0.1):
            for pub, data in zip(pubs, self.payloads, strict=True):
                pub.put(data)
            bad_key.put(self.payloads[0])
            self.sent += len(pubs) + 1

    def __enter__(self) -> Fuzzer:
        self._thread.start()
        return self

    def __exit__(self, *_: object) -> None:
        self._stop.set()
        self._thread.join(5.0)
        self.session.close()  # type: ignore[no-untyped-call]


def expected_reasons(payloads: list[bytes]) -> set[str]:
    """What the pure path rejects each payload for (the daemon may count only these)."""
    reference = TrackTable()
    reasons = {f"rejected.{Reject.BAD_KEY}"}
    for i, data in enumerate(payloads):
        verdict = reference.ingest_payload(
            KEYS, KEYS.obstacle("fuzz", f"f{i}"), data, 0.0, time.time_ns()
        )
        assert verdict is not None, f"payload {i} unexpectedly valid"
        reasons.add(f"rejected.{verdict[0]}")
    return reasons


def assert_tracks_flowed(result: Any) -> None:
    """Every track the daemon ingested was accepted; our own state echo was dropped unseen."""
    tracks = result.daemon.tracks
    assert tracks is not None
    table, transport = tracks["table"], tracks["transport"]
    assert tracks["rejected"] == 0, table
    assert table["accepted"] > 300  # 3 tracks at 20 Hz for > 5 s
    # Our own state comes back on our subscription and is dropped unseen (never avoided).
    assert transport["ignored"] > 50 and tracks["publish_errors"] == 0
    assert transport["ingested"] == table["accepted"]
    assert result.report["tracks"]["sent"] > 300 and result.report["tracks"]["put_errors"] == 0


# Opt-in (suite time): the noisy PX4 flight below makes the same assertions on the same
# scenario and personality (its faults are on the mock's side of the link), and ArduPilot flies
# it clean by default beside a fuzzing peer.
@pytest.mark.slow
def test_px4_flies_sec41_with_obstacles_only_over_zenoh_without_collision(tmp_path: Path) -> None:
    result = run_demo(SEC41, "px4", out_dir=tmp_path, timeout_s=60.0)
    assert_clean_arrival(result)
    assert_tracks_flowed(result)


def test_ardupilot_flies_sec41_over_zenoh_while_a_peer_fuzzes_the_obstacle_keys() -> None:
    payloads = fuzz_payloads(random.Random(20261213), 100)
    reasons = expected_reasons(payloads)
    with Fuzzer(payloads) as fuzzer:
        # The daemon listens for the mock and also connects to the fuzzer.
        result = run_demo(
            SEC41,
            "ardupilot",
            timeout_s=60.0,
            mission_overrides={"zenoh": {"connect_endpoints": [fuzzer.endpoint]}},
        )
    assert_clean_arrival(result)
    tracks = result.daemon.tracks
    assert tracks is not None
    table, transport = tracks["table"], tracks["transport"]
    rejected = {k for k in table if k.startswith("rejected.")}
    assert rejected <= reasons, rejected - reasons
    assert tracks["rejected"] > 1000, tracks  # ~20 s of 101 bad samples every 0.1 s
    assert transport["callback_errors"] == 0 and transport["overflow"] == 0
    # Every ingested sample was either accepted or counted as rejected: nothing vanished.
    assert transport["ingested"] == table["accepted"] + tracks["rejected"]
    assert fuzzer.sent > 0


def test_noisy_delayed_and_dropped_tracks_still_avoid_every_obstacle() -> None:
    # One flight with all three faults at once (runtime budget): 200 ms delay, 20 % drops,
    # 5 cm position noise sent with its covariance. The faults act before the mock's send, so
    # whatever reaches the daemon is valid and must be accepted: the clean flight's counters
    # hold here too.
    radii: dict[str, float] = {}
    flying: list[Daemon] = []

    def on_status(_status: Any) -> None:  # called from the daemon's tick
        layer = flying[0].tracks
        if layer is not None:
            obs = layer.table.obstacles(time.monotonic())
            radii.update(zip(obs.ids, obs.radius_m.tolist(), strict=True))

    result = run_demo(
        SEC41,
        "px4",
        timeout_s=60.0,
        mock_args=["--track-delay-ms", "200", "--track-drop", "0.2", "--track-noise-m", "0.05",
                   "--seed", "11"],
        on_status=on_status,
        on_daemon=flying.append,
    )  # fmt: skip
    assert_clean_arrival(result)
    mock_tracks = result.report["tracks"]
    assert 0.15 < mock_tracks["dropped"] / mock_tracks["offered"] < 0.25
    assert_tracks_flowed(result)  # nothing rejected: 200 ms is well within max_latency_s
    # 3 sigma of the 5 cm noise inflate every radius (object radii 0.5, 0.6, 0.4 m).
    assert radii == pytest.approx(
        {"sim/sphere-1": 0.65, "sim/sphere-2": 0.75, "sim/sphere-3": 0.55}
    )


async def until(pred: Callable[[], bool], timeout_s: float, what: str) -> None:
    deadline = time.monotonic() + timeout_s
    while not pred():
        if time.monotonic() > deadline:
            raise AssertionError(f"timed out after {timeout_s} s waiting for {what}")
        await asyncio.sleep(0.01)


@pytest.mark.asyncio
async def test_a_required_source_going_silent_mid_flight_triggers_its_failsafe_on_time() -> None:
    ep = endpoint(free_tcp_port())
    tracks_cfg = TrackPublishConfig(
        zenoh=ZenohOptions(connect_endpoints=(ep,), multicast_scouting=False)
    )
    vehicle = ThreadedMockVehicle(
        mock_config(SEC41, "px4", tracks=tracks_cfg, scenario_clock="at-start")
    ).start()
    timeout_s = 0.5
    mission = demo_mission(
        SEC41,
        vehicle.udp_port,
        {
            "obstacles_from": "tracks",
            "zenoh": {"listen_endpoints": [ep], "multicast_scouting": False},
            "tracks": {"required_sources": ["sim"], "source_timeout_s": timeout_s},
            "failsafe": {"actions": {"obstacles_stale": "land"}},
        },
    )
    daemon = Daemon(mission)
    task = asyncio.create_task(daemon.run(), name="daemon")
    try:
        await until(lambda: daemon.memory.state == State.NAVIGATING, 30.0, "navigating")
        assert daemon.tracks is not None
        table = daemon.tracks.table
        assert set(table.track_ids()) == SIM_IDS
        # The radar dies: the mock keeps flying but sends nothing from now on.
        vehicle.set_track_faults(TrackFaults(drop_rate=1.0))
        await until(lambda: daemon.memory.state == State.FAILSAFE, 5.0, "failsafe")
        assert daemon.memory.reason == "obstacle data stale"
        silent_for_s = daemon.memory.since_s - table.source_last_recv_mono_s()["sim"]
        # Within the timeout plus one 20 ms tick (and a little scheduling slack).
        assert timeout_s < silent_for_s <= timeout_s + 0.02 + 0.03, silent_for_s
        await until(lambda: vehicle.mode_name() == "AUTO.LAND", 3.0, "the land action")
        # The silent tracks expire max_age_s after their last receipt.
        await until(lambda: daemon.tracks is not None and len(table) == 0, 2.0, "expiry")
        assert table.counters["expired"] == 3
        daemon.stop()
        report_d = await asyncio.wait_for(task, timeout=10.0)
        report = vehicle.report()
    finally:
        if not task.done():
            daemon.stop()
            await asyncio.wait_for(task, timeout=10.0)
        vehicle.stop()
    assert report["collisions"] == []
    assert report_d.final_state == State.FAILSAFE


def test_a_taken_zenoh_port_is_a_clear_start_up_error_exit_2(tmp_path: Path) -> None:
    port = free_tcp_port()
    mission = tmp_path / "mission.yaml"
    mission.write_text(
        f"goals: [{{pos_ned_m: [0, 0, -2]}}]\n"
        f"connection: {{url: 'udpin:127.0.0.1:{free_tcp_port()}', connect_timeout_s: 5}}\n"
        "obstacles_from: tracks\n"
        f"zenoh: {{listen_endpoints: ['{endpoint(port)}'], multicast_scouting: false}}\n",
        encoding="utf-8",
    )
    with open_session(ZenohConfig(listen_endpoints=(endpoint(port),), multicast_scouting=False)):
        proc = subprocess.run(
            [sys.executable, "-m", "companion", "run", str(mission)],
            capture_output=True, text=True, timeout=30, check=False,
        )  # fmt: skip
    assert proc.returncode == 2, proc.stderr
    assert "cannot open zenoh session" in proc.stderr and "Address already in use" in proc.stderr
    assert "Traceback" not in proc.stderr
