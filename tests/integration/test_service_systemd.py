"""The daemon under a test ``NOTIFY_SOCKET``, flying sitl_mock on loopback.

A real Unix datagram socket stands in for systemd: by path (the daemon as a process, SIGTERM)
and in the abstract namespace (the daemon in-process, with a stall injected into its tick).
Every wait is a condition with a deadline.
"""

from __future__ import annotations

import asyncio
import itertools
import os
import re
import signal
import socket
import subprocess
import sys
import threading
import time
import uuid
from collections.abc import Iterator
from dataclasses import replace
from pathlib import Path
from typing import Any

import pytest
import yaml
from flying import flight, until

from companion.harness.mock import mock_config
from companion.service.sdnotify import Notifier
from companion.types import Obstacles, ObstacleSnapshot
from sitl_mock import ThreadedMockVehicle
from sitl_mock.testing import free_udp_port

ROOT = Path(__file__).resolve().parents[2]
SCENARIO = ROOT / "configs" / "paper_exp1.yaml"
WATCHDOG_S = 1.0
INTERVAL_S = WATCHDOG_S / 4  # one keep-alive per quarter of the watchdog timeout

pytestmark = pytest.mark.integration


class FakeSystemd:
    """Receives notify datagrams on a thread; each as (monotonic time, {key: value})."""

    def __init__(self, address: str | bytes) -> None:
        self.sock = socket.socket(socket.AF_UNIX, socket.SOCK_DGRAM)
        self.sock.bind(address)
        self.sock.settimeout(0.1)
        self.messages: list[tuple[float, dict[str, str]]] = []
        self._lock = threading.Lock()
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, daemon=True)
        self._thread.start()

    def _run(self) -> None:
        while not self._stop.is_set():
            try:
                data = self.sock.recv(4096)
            except TimeoutError:
                continue
            fields = dict(line.split("=", 1) for line in data.decode().split("\n"))
            with self._lock:
                self.messages.append((time.monotonic(), fields))

    def times(self, key: str, value: str | None = None) -> list[float]:
        with self._lock:
            return [t for t, f in self.messages if key in f and value in (None, f[key])]

    def values(self, key: str) -> list[str]:
        with self._lock:
            return [f[key] for _, f in self.messages if key in f]

    def close(self) -> None:
        self._stop.set()
        self._thread.join(timeout=2.0)
        self.sock.close()


@pytest.fixture
def systemd_path(tmp_path: Path) -> Iterator[tuple[str, FakeSystemd]]:
    path = str(tmp_path / "notify.sock")
    fake = FakeSystemd(path)
    yield path, fake
    fake.close()


@pytest.fixture
def systemd_abstract() -> Iterator[tuple[str, FakeSystemd]]:
    name = f"blf-test-notify-{uuid.uuid4().hex}"
    fake = FakeSystemd(b"\0" + name.encode())
    yield "@" + name, fake
    fake.close()


def wait_for(pred: Any, timeout_s: float, what: str) -> None:
    deadline = time.monotonic() + timeout_s
    while not pred():
        if time.monotonic() > deadline:
            raise AssertionError(f"timed out after {timeout_s} s waiting for {what}")
        time.sleep(0.02)


def assert_keepalive_rate(times: list[float], withheld: int = 0) -> None:
    gaps = [b - a for a, b in itertools.pairwise(times)]
    assert len(gaps) >= 4, times
    # At the configured rate: a window is a quarter of WATCHDOG_USEC, closed by the first tick
    # at or after its end (50 Hz: up to a period later, plus scheduling noise on a busy box).
    # A window in which the loop really missed a deadline withholds its keep-alive (the
    # daemon counts it): on a loaded box that happens, and each such window may leave one
    # long gap, never more, and never a short one.
    assert all(g >= INTERVAL_S - 0.03 for g in gaps), gaps
    late = [g for g in gaps if g > INTERVAL_S + 0.12]
    assert len(late) <= withheld, (gaps, withheld)
    assert sorted(gaps)[len(gaps) // 2] == pytest.approx(INTERVAL_S, abs=0.03)


def test_ready_after_detection_keepalives_while_ticking_and_stopping_on_sigterm(
    systemd_path: tuple[str, FakeSystemd], tmp_path: Path
) -> None:
    address, systemd = systemd_path
    port = free_udp_port()
    mission = tmp_path / "mission.yaml"
    mission.write_text(yaml.safe_dump({
        "name": "notify-test", "scenario": str(SCENARIO), "engagement": "wait",
        "connection": {"url": f"udpout:127.0.0.1:{port}", "connect_timeout_s": 20.0},
    }))  # fmt: skip
    env = {**os.environ, "NOTIFY_SOCKET": address, "WATCHDOG_USEC": str(int(WATCHDOG_S * 1e6))}
    proc = subprocess.Popen(
        [sys.executable, "-m", "companion", "run", str(mission)],
        cwd=ROOT, env=env, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
    )  # fmt: skip
    vehicle: ThreadedMockVehicle | None = None
    try:
        # No vehicle yet: the loop ticks and extends the start timeout, but is not ready.
        wait_for(lambda: len(systemd.times("EXTEND_TIMEOUT_USEC")) >= 3, 20.0, "start keep-alives")
        assert systemd.times("READY") == [] and systemd.times("WATCHDOG") == []
        assert all(int(v) > 0 for v in systemd.values("EXTEND_TIMEOUT_USEC"))
        assert [s.split(",")[0] for s in systemd.values("STATUS")] == ["connecting"]
        vehicle = ThreadedMockVehicle(
            replace(mock_config(SCENARIO, "px4"), udp_listen=("127.0.0.1", port))
        )
        vehicle.start()
        started = time.monotonic()
        wait_for(lambda: systemd.times("READY"), 10.0, "READY=1")
        (ready,) = systemd.times("READY")
        assert ready > started
        wait_for(lambda: len(systemd.times("WATCHDOG")) >= 7, 5.0, "keep-alives")
        assert min(systemd.times("WATCHDOG")) > ready  # the watchdog starts with READY
        keepalives = systemd.times("WATCHDOG")  # their rate is checked against the daemon's count
        wait_for(lambda: any(s.startswith("ready, goal 1/1") for s in systemd.values("STATUS")),
                 10.0, "the status line of the ready state")  # fmt: skip
        proc.send_signal(signal.SIGTERM)
        _, err = proc.communicate(timeout=10.0)
    finally:
        if proc.poll() is None:
            proc.kill()
        if vehicle is not None:
            vehicle.stop()
    assert proc.returncode == 0, err
    (stopping,) = systemd.times("STOPPING", "1")
    assert stopping > systemd.times("WATCHDOG")[-1]
    assert systemd.values("STATUS")[-1] == "stopping: stop requested"
    # STOPPING came after the last keep-alive (one socket, in order): all of them are counted.
    totals = re.findall(r"systemd watchdog: (\d+) keep-alives sent, (\d+) withheld", err)
    assert len(totals) == 1, err
    sent, withheld = (int(v) for v in totals[0])
    assert sent == len(systemd.times("WATCHDOG"))
    assert_keepalive_rate(keepalives, withheld)


class StallingObstacles:
    """No obstacles; while ``stall`` is set, every snapshot blocks the tick for 30 ms."""

    def __init__(self) -> None:
        self.stall = threading.Event()

    def snapshot(self, now_s: float) -> ObstacleSnapshot:
        if self.stall.is_set():
            time.sleep(0.03)  # longer than the 20 ms period: every tick overruns
        return ObstacleSnapshot(Obstacles.empty(), fresh=True)


@pytest.mark.asyncio
async def test_no_keepalive_while_the_loop_misses_its_deadlines(
    systemd_abstract: tuple[str, FakeSystemd],
) -> None:
    address, systemd = systemd_abstract
    env = {"NOTIFY_SOCKET": address, "WATCHDOG_USEC": str(int(WATCHDOG_S * 1e6))}
    obstacles = StallingObstacles()
    options = {"notifier": Notifier.from_env(env), "obstacles": obstacles}
    async with flight("px4", "paper_exp1", daemon_options=options) as (_vehicle, daemon):
        await until(lambda: len(systemd.times("WATCHDOG")) >= 5, 20.0, "keep-alives")
        assert_keepalive_rate(systemd.times("WATCHDOG"), daemon.service.withheld)
        assert systemd.times("READY")
        ticks, overruns = daemon.loop.stats.ticks, daemon.loop.stats.overruns
        obstacles.stall.set()
        stalled = time.monotonic()
        await asyncio.sleep(2.0)  # twice the watchdog timeout: systemd would have stopped us
        obstacles.stall.clear()
        resumed = time.monotonic()
        # The loop kept ticking (at ~30 ms a tick), every tick late: no keep-alive at all
        # after the window that was open when the stall began.
        assert daemon.loop.stats.ticks - ticks > 40
        assert daemon.loop.stats.overruns - overruns > 40
        during = [t for t in systemd.times("WATCHDOG") if stalled + INTERVAL_S + 0.05 < t < resumed]
        assert during == []
        assert daemon.service.withheld >= 6
        # A healthy loop earns them back.
        await until(lambda: any(t > resumed for t in systemd.times("WATCHDOG")), 2.0, "recovery")
    assert systemd.times("STOPPING", "1")
