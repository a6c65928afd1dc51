"""Link integrity in flight: an impostor autopilot, a faulty link, signing, a TCP restart, a
full disk. The daemon flies sitl_mock over real loopback sockets; what the vehicle did is read
from the mock's ground truth, never from the daemon's log.
"""

from __future__ import annotations

import asyncio
import contextlib
import logging
import math
import socket
import time
from pathlib import Path
from typing import Any

import numpy as np
import pytest
from flying import flight, setpoints_received, until
from pymavlink.dialects.v20 import ardupilotmega as mavlink2

from companion.app import Daemon
from companion.commands import State
from companion.harness.flight import demo_mission
from companion.harness.mock import mock_config
from sitl_mock.faults import FaultConfig
from sitl_mock.testing import MavClient, free_udp_port
from sitl_mock.threaded import ThreadedMockVehicle

CONFIGS = Path(__file__).resolve().parents[2] / "configs"
SCENARIO = CONFIGS / "paper_exp1.yaml"
KEY = bytes.fromhex("5f1b" * 16)
WRONG = bytes.fromhex("a0c3" * 16)
POSCTL = 0x30000

pytestmark = [pytest.mark.integration, pytest.mark.asyncio]


def assert_reached_safely(report: dict[str, Any]) -> None:
    assert report["goal"]["arrival_s"] is not None
    assert report["collisions"] == []
    assert all(c["clearance_m"] > 0 for c in report["min_clearance"])


class Impostor:
    """A UDP peer that claims to be an autopilot (PX4): heartbeats in POSCTL, a far-away pose."""

    def __init__(self, target_port: int, system_id: int, signing_key: bytes | None = None) -> None:
        self.sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.sock.bind(("127.0.0.1", 0))
        self.sock.setblocking(False)
        self.target = ("127.0.0.1", target_port)
        self.mav = mavlink2.MAVLink(None, srcSystem=system_id, srcComponent=1)
        if signing_key is not None:
            self.mav.signing.secret_key = signing_key
            self.mav.signing.sign_outgoing = True
            self.mav.signing.timestamp = 1 << 40
        self.t_ms = 10_000_000

    def speak(self) -> None:
        self.t_ms += 20
        for msg in (
            self.mav.heartbeat_encode(2, 12, 1 | 128, POSCTL, 4),
            self.mav.local_position_ned_encode(self.t_ms, 40.0, -30.0, -20.0, 5.0, 0.0, 0.0),
            self.mav.attitude_encode(self.t_ms, 0.0, 0.0, 3.0, 0.0, 0.0, 0.0),
        ):
            self.sock.sendto(msg.pack(self.mav), self.target)

    def heard(self) -> int:
        """Bytes the daemon sent to us (it must send nothing: no setpoint, no command)."""
        n = 0
        with contextlib.suppress(BlockingIOError):
            while True:
                n += len(self.sock.recv(4096))
        return n

    def close(self) -> None:
        self.sock.close()


async def test_an_impostor_autopilot_cannot_redirect_setpoints_change_the_mode_or_move_the_pose(
    caplog: pytest.LogCaptureFixture,
) -> None:
    port = free_udp_port()
    mock = {"udp_targets": (("127.0.0.1", port),)}
    async with flight(mock=mock, url=lambda _v: f"udpin:127.0.0.1:{port}") as (vehicle, daemon):
        await until(lambda: daemon.memory.state == State.NAVIGATING, 30.0, "navigating")
        impostors = [Impostor(port, 1), Impostor(port, 2)]  # same system id, and another one
        try:
            count = setpoints_received(vehicle)
            with caplog.at_level(logging.WARNING, logger="companion.mavlink.vehicle"):
                for _ in range(100):  # 2 s of impostor traffic at 50 Hz while flying
                    for imp in impostors:
                        imp.speak()
                    await asyncio.sleep(0.02)
                    est = daemon.estimate
                    assert est.custom_mode == 0x60000 and daemon.vehicle.mode_name() == "OFFBOARD"
                    assert est.pos_ned_m is not None
                    truth = vehicle.truth().pos_ned_m
                    assert float(np.linalg.norm(est.pos_ned_m - truth)) < 0.5
            assert daemon.memory.state in (State.NAVIGATING, State.HOLDING), daemon.memory.reason
            assert setpoints_received(vehicle) > count + 80  # the setpoints still reach the vehicle
            assert all(imp.heard() == 0 for imp in impostors)
        finally:
            for imp in impostors:
                imp.close()
        await until(lambda: daemon.memory.state == State.HOLDING, 30.0, "arrival")
        counters = daemon.vehicle.counters()
        report = vehicle.report()
    assert_reached_safely(report)
    assert counters["foreign"] >= 2 * 3 * 100 - 10 and counters["second_autopilot"] >= 190
    warnings = [r for r in caplog.records if "not our vehicle" in r.getMessage()]
    assert 1 <= len(warnings) <= 2  # once per 5 s, not 200 times


def binomial_ok(observed: int, n: float, p: float, slack: float = 0.0) -> bool:
    """``observed`` within 4.5 sigma (plus ``slack``) of Binomial(n, p)."""
    sigma = math.sqrt(max(n * p * (1.0 - p), 1.0))
    return abs(observed - n * p) <= 4.5 * sigma + slack


async def test_duplicated_reordered_late_and_corrupted_datagrams_are_counted_and_flown() -> None:
    p_dup, p_reorder, p_corrupt = 0.10, 0.05, 0.02
    faults = FaultConfig(
        duplicate_rate=p_dup,
        reorder_rate=p_reorder,
        reorder_delay_s=0.05,
        latency_s=0.02,
        corrupt_rate=p_corrupt,
        seed=11,
    )
    async with flight(mock={"faults": faults}) as (vehicle, daemon):
        await until(lambda: daemon.memory.state == State.HOLDING, 40.0, "arrival")
        assert daemon.memory.state == State.HOLDING, daemon.memory.reason
        # Both sides counted at one instant (a handful of datagrams are in flight).
        sent, c = vehicle.counters(), daemon.vehicle.counters()
        tx = vehicle.fault_stats()["tx"]
        report = vehicle.report()
    assert_reached_safely(report)
    poses = sent["tx.LOCAL_POSITION_NED"] + sent["tx.ATTITUDE"]
    assert poses > 500
    print("pose datagrams", poses, "daemon", c, "mock tx", tx)
    # Each pose datagram that is not corrupted reaches the daemon once, late if reordered (held
    # 50 ms behind two newer ones) and twice if duplicated; a duplicate of a held-back sample
    # arrives first and the sample itself is then the late one.
    clean = poses * (1 - p_corrupt)
    assert binomial_ok(c["reordered"], clean, p_reorder, slack=8), c
    assert binomial_ok(c["duplicate"], clean, p_dup * (1 - p_reorder), slack=8), c
    assert c["reboots"] == 0 and c["out_of_bounds"] == 0
    # Every corrupted datagram is one bad datagram at the daemon (two when it was duplicated).
    corrupted = tx["corrupted"]
    assert binomial_ok(corrupted, tx["offered"], p_corrupt)
    assert binomial_ok(c["bad_chunks"] - corrupted, corrupted, p_dup, slack=6), (c, tx)


def key_file(tmp_path: Path, key: bytes, name: str = "signing.key") -> str:
    path = tmp_path / name
    path.write_text(key.hex() + "\n")
    path.chmod(0o600)
    return str(path)


async def test_with_signing_an_unsigned_or_wrongly_keyed_peer_can_neither_command_nor_feed(
    tmp_path: Path,
) -> None:
    port = free_udp_port()
    mock = {"udp_targets": (("127.0.0.1", port),), "signing_key": KEY}
    mission = {"connection": {"signing": {"key_file": key_file(tmp_path, KEY)}}}
    url = f"udpin:127.0.0.1:{port}"
    async with flight(mission=mission, mock=mock, url=lambda _v: url) as (vehicle, daemon):
        await until(lambda: daemon.memory.state == State.NAVIGATING, 30.0, "navigating")
        intruders = [Impostor(port, 1), Impostor(port, 1, signing_key=WRONG)]
        commanders = [MavClient(vehicle.udp_port), MavClient(vehicle.udp_port, signing_key=WRONG)]
        try:
            for _ in range(50):  # 1 s: fake poses to the daemon, takeovers to the vehicle
                for imp in intruders:
                    imp.speak()
                for cmd in commanders:
                    cmd.command_long(176, 1, 3)  # DO_SET_MODE POSCTL: the daemon would yield
                    cmd.command_long(400, 0, 21196)  # force disarm
                await asyncio.sleep(0.02)
                est = daemon.estimate
                assert est.pos_ned_m is not None and abs(float(est.pos_ned_m[0])) < 5.0
        finally:
            for imp in intruders:
                imp.close()
            for cmd in commanders:
                cmd.close()
        await until(lambda: daemon.memory.state == State.HOLDING, 30.0, "arrival")
        c = daemon.vehicle.counters()
        mock_counters = vehicle.counters()
        report = vehicle.report()
    assert_reached_safely(report)
    assert not [e for e in report["events"] if "left OFFBOARD" in e["event"]], report["events"]
    assert all(s not in ("yielded", "failsafe") for _, s in daemon.report.states)
    assert c["unsigned"] >= 3 * 50 and c["bad_signature"] >= 3 * 50, c
    assert mock_counters["bad_signature"] >= 2 * 2 * 50
    stored = int((tmp_path / "signing.key.timestamp").read_text())
    assert stored > 0  # saved at exit, next to the key (no STATE_DIRECTORY here)


async def test_a_daemon_without_the_key_or_with_another_one_cannot_command_a_signing_vehicle(
    tmp_path: Path,
) -> None:
    vehicle = ThreadedMockVehicle(mock_config(SCENARIO, "px4", signing_key=KEY)).start()
    tasks: list[asyncio.Task[Any]] = []
    daemons: list[Daemon] = []
    try:
        for signing in (None, {"key_file": key_file(tmp_path, WRONG, "wrong.key")}):
            conn: dict[str, Any] = {"connect_timeout_s": None}
            if signing is not None:
                conn["signing"] = signing
            m = demo_mission(SCENARIO, vehicle.udp_port, {"connection": conn})
            daemons.append(Daemon(m))
            tasks.append(asyncio.create_task(daemons[-1].run()))
        await until(lambda: vehicle.counters().get("bad_signature", 0) > 20, 5.0, "rejections")
        await asyncio.sleep(3.0)  # long enough to arm and switch mode, were they obeyed
        assert not vehicle.armed() and vehicle.mode_name() != "OFFBOARD"
        assert setpoints_received(vehicle) == 0
        no_key, wrong_key = daemons
        # Without a key the vehicle can be heard but not commanded; with another key not even
        # heard: our parser rejects every packet the vehicle signs.
        assert no_key.memory.state != State.CONNECTING
        assert wrong_key.memory.state == State.CONNECTING
        assert wrong_key.vehicle.counters()["bad_signature"] > 20
    finally:
        for d in daemons:
            d.stop()
        for t in tasks:
            with contextlib.suppress(Exception):
                await asyncio.wait_for(t, 10.0)
        vehicle.stop()


async def test_the_mock_tcp_server_restarted_mid_flight_fails_safe_and_never_reengages_alone() -> (
    None
):
    mock = {"tcp_listen": ("127.0.0.1", 0)}
    mission = {"connection": {"reconnect_initial_s": 0.1, "reconnect_max_s": 0.5}}

    def url(v: ThreadedMockVehicle) -> str:
        return f"tcp:127.0.0.1:{v.tcp_port}"

    async with flight(mission=mission, mock=mock, url=url) as (vehicle, daemon):
        await until(lambda: daemon.memory.state == State.NAVIGATING, 30.0, "navigating")
        vehicle.tcp_down(reset=True)  # a crashed server: RST, not a clean end of stream
        # The link's state is the heartbeat: failsafe at once, not after the 5 s timeout.
        lag = await until(lambda: daemon.memory.state == State.FAILSAFE, 1.0, "failsafe")
        assert "heartbeat lost" in daemon.memory.reason and lag < 0.5
        await asyncio.sleep(1.0)
        vehicle.tcp_up()
        await until(lambda: daemon.vehicle.connected, 3.0, "reconnected")
        assert daemon.vehicle.counters()["reconnects"] == 1
        await until(lambda: vehicle.mode_name() == "AUTO.LOITER", 5.0, "the failsafe hold")
        count = setpoints_received(vehicle)
        window_end = time.monotonic() + 2.0
        while time.monotonic() < window_end:  # link healthy again: still in failsafe
            assert daemon.memory.state == State.FAILSAFE
            await asyncio.sleep(0.05)
        assert setpoints_received(vehicle) == count
        daemon.request_reengage()  # the operator (SIGUSR1)
        await until(lambda: daemon.memory.state == State.HOLDING, 40.0, "arrival after re-engage")
        report = vehicle.report()
    assert_reached_safely(report)


def full_disk() -> Any:
    """A file on which every write fails with ENOSPC, as on a full card."""
    return Path("/dev/full").open("w", encoding="utf-8")


async def test_a_full_disk_and_a_failing_status_callback_do_not_stop_the_flight(
    tmp_path: Path,
) -> None:
    calls = {"n": 0}

    def status(_s: Any) -> None:
        calls["n"] += 1
        if calls["n"] > 20:
            raise RuntimeError("display went away")

    log = tmp_path / "flight.csv"
    async with flight(mission={"flight_log": str(log)}, on_status=status) as (vehicle, daemon):
        await until(lambda: daemon.memory.state == State.NAVIGATING, 30.0, "navigating")
        assert daemon._log is not None
        # The card fills up mid-flight: every write from now on fails with ENOSPC.
        daemon._log._file = full_disk()
        ticks = daemon.loop.stats.ticks
        await until(lambda: daemon.memory.state == State.HOLDING, 30.0, "arrival")
        assert daemon.loop.stats.ticks > ticks + 50
        report = vehicle.report()
    assert_reached_safely(report)
    r = daemon.report
    assert r.log_error is not None and "space" in r.log_error.lower()
    assert r.side_errors.get("status", 0) > 5 and "flight_log" not in r.side_errors
    assert r.final_state == State.HOLDING
