"""Helpers shared by the daemon's flight tests: a flight, waiting on a condition, setpoints.

The mock runs on its own thread and event loop (``ThreadedMockVehicle``); the daemon runs on the
test's event loop; they talk real MAVLink over loopback on free ports.
"""

from __future__ import annotations

import asyncio
import contextlib
import time
from collections.abc import AsyncIterator, Callable
from pathlib import Path
from typing import Any

from companion.app import Daemon, mission_limits
from companion.harness.flight import demo_mission
from companion.harness.mock import mock_config
from sitl_mock.threaded import ThreadedMockVehicle

CONFIGS = Path(__file__).resolve().parents[2] / "configs"


@contextlib.asynccontextmanager
async def flight(
    autopilot: str = "px4",
    scenario: str | Path = "paper_exp1",
    mission: dict[str, Any] | None = None,
    mock: dict[str, Any] | None = None,
    law: Callable[[Any], Any] | None = None,
    url: Callable[[ThreadedMockVehicle], str] | None = None,
    on_status: Callable[[Any], None] | None = None,
    daemon_options: dict[str, Any] | None = None,
) -> AsyncIterator[tuple[ThreadedMockVehicle, Daemon]]:
    """A mock of ``scenario`` and a daemon flying it (the demo's mission: ``engagement: auto``).

    Args:
        autopilot: The mock's personality.
        scenario: A scenario in ``configs/`` by name, or a scenario file.
        mission: Mission overrides (dicts merge one level deep).
        mock: `MockConfig` overrides.
        law: Wraps the mission's law (fault injection).
        url: The daemon's connection URL for the started mock (default: udpout to its port).
        on_status: The daemon's status callback.
        daemon_options: More `Daemon` keyword arguments (``notifier``, ``obstacles``...).
    """
    path = scenario if isinstance(scenario, Path) else CONFIGS / f"{scenario}.yaml"
    vehicle = ThreadedMockVehicle(mock_config(path, autopilot, **(mock or {})))
    vehicle.start()
    task: asyncio.Task[Any] | None = None
    try:
        overrides = dict(mission or {})
        if url is not None:
            overrides["connection"] = {"url": url(vehicle), **overrides.get("connection", {})}
        m = demo_mission(path, vehicle.udp_port, overrides)
        daemon = Daemon(
            m,
            law=law(m.controller.build(mission_limits(m))) if law else None,
            on_status=on_status,
            **(daemon_options or {}),
        )
        task = asyncio.create_task(daemon.run(), name="daemon")
        yield vehicle, daemon
    finally:
        if task is not None:
            daemon.stop()
            await asyncio.wait_for(task, timeout=10.0)
        vehicle.stop()


async def until(pred: Callable[[], bool], timeout_s: float, what: str) -> float:
    """Wait until ``pred()`` holds (checked every 10 ms); return the time it took."""
    start = time.monotonic()
    while not pred():
        if time.monotonic() - start > timeout_s:
            raise AssertionError(f"timed out after {timeout_s} s waiting for {what}")
        await asyncio.sleep(0.01)
    return time.monotonic() - start


def setpoints_received(vehicle: ThreadedMockVehicle) -> int:
    """SET_POSITION_TARGET_LOCAL_NED messages the mock has received so far."""
    return vehicle.counters().get("rx.SET_POSITION_TARGET_LOCAL_NED", 0)


def commands_received(vehicle: ThreadedMockVehicle) -> int:
    """COMMAND_LONG / COMMAND_INT / SET_MODE messages the mock received (mode, arm, streams...)."""
    c = vehicle.counters()
    return c.get("rx.COMMAND_LONG", 0) + c.get("rx.COMMAND_INT", 0) + c.get("rx.SET_MODE", 0)
