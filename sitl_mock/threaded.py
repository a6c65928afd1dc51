"""`ThreadedMockVehicle`: the asyncio `MockVehicle` hosted on its own thread, for sync tests.

Every call is marshalled onto the vehicle's event loop, so reading the truth or triggering an
override never races the physics step.
"""

from __future__ import annotations

import asyncio
import threading
from collections.abc import Callable, Coroutine
from typing import Any, TypeVar

from sitl_mock.config import MockConfig
from sitl_mock.dynamics import BodyState
from sitl_mock.faults import FaultConfig
from sitl_mock.obstacle_publisher import SimUtcClock, TrackFaults
from sitl_mock.vehicle import MockVehicle

T = TypeVar("T")


class ThreadedMockVehicle:
    """Run a `MockVehicle` on a background thread (``with ThreadedMockVehicle(cfg) as v:``).

    Args:
        config: The vehicle configuration.
    """

    def __init__(self, config: MockConfig) -> None:
        self.vehicle = MockVehicle(config)
        self._loop: asyncio.AbstractEventLoop | None = None
        self._thread: threading.Thread | None = None
        self._stopped: asyncio.Event | None = None
        self._ready = threading.Event()
        self._error: BaseException | None = None

    def start(self, timeout_s: float = 10.0) -> ThreadedMockVehicle:
        """Start the thread and wait until the sockets are bound."""
        self._thread = threading.Thread(target=self._run, name="sitl_mock", daemon=True)
        self._thread.start()
        if not self._ready.wait(timeout_s):
            raise TimeoutError("sitl_mock did not start in time")
        if self._error is not None:
            raise self._error
        return self

    def _run(self) -> None:
        asyncio.run(self._main())

    async def _main(self) -> None:
        self._loop = asyncio.get_running_loop()
        self._stopped = asyncio.Event()
        try:
            await self.vehicle.start()
        except BaseException as exc:
            self._error = exc
            self._ready.set()
            return
        self._ready.set()
        try:
            await self._stopped.wait()
        finally:
            await self.vehicle.stop()

    def stop(self, timeout_s: float = 10.0) -> None:
        """Stop the vehicle (writes the report if configured) and join the thread."""
        if self._loop is not None and self._stopped is not None and self._thread is not None:
            if self._thread.is_alive():
                self._loop.call_soon_threadsafe(self._stopped.set)
            self._thread.join(timeout_s)

    def __enter__(self) -> ThreadedMockVehicle:
        return self.start()

    def __exit__(self, *exc: object) -> None:
        self.stop()

    def call(self, fn: Callable[[MockVehicle], T], timeout_s: float = 5.0) -> T:
        """Run ``fn(vehicle)`` on the vehicle's loop and return its result."""

        async def run() -> T:
            return fn(self.vehicle)

        return self._submit(run(), timeout_s)

    def _submit(self, coro: Coroutine[Any, Any, T], timeout_s: float) -> T:
        if self._loop is None:
            coro.close()
            raise RuntimeError("ThreadedMockVehicle not started")
        return asyncio.run_coroutine_threadsafe(coro, self._loop).result(timeout_s)

    def wait_for(self, predicate: Callable[[MockVehicle], bool], timeout_s: float) -> None:
        """Block until ``predicate(vehicle)`` holds after a physics step (else TimeoutError)."""
        self._submit(self.vehicle.wait_for(predicate, timeout_s), timeout_s + 5.0)

    @property
    def udp_port(self) -> int:
        """The vehicle's bound UDP port."""
        return self.vehicle.udp_port

    @property
    def tcp_port(self) -> int | None:
        """The vehicle's bound TCP port (None without TCP)."""
        return self.vehicle.tcp_port

    def truth(self) -> BodyState:
        """The true state now."""
        return self.call(lambda v: v.truth())

    def report(self) -> dict[str, Any]:
        """The ground-truth report so far."""
        return self.call(lambda v: v.report())

    def mode_name(self) -> str:
        """Current flight mode name."""
        return self.call(lambda v: v.mode_name)

    def armed(self) -> bool:
        """Motor state."""
        return self.call(lambda v: v.armed)

    def pilot_override(self, mode_name: str | None = None) -> str:
        """See `MockVehicle.pilot_override`."""
        return self.call(lambda v: v.pilot_override(mode_name))

    def blackout(self, duration_s: float, start_in_s: float = 0.0) -> tuple[float, float]:
        """See `MockVehicle.blackout`; returns the window in sim seconds."""
        return self.call(lambda v: v.blackout(duration_s, start_in_s))

    def tcp_down(self, reset: bool = False) -> None:
        """See `MockVehicle.tcp_down`."""
        self._submit(self.vehicle.tcp_down(reset), 5.0)

    def tcp_up(self) -> None:
        """See `MockVehicle.tcp_up`."""
        self._submit(self.vehicle.tcp_up(), 5.0)

    def suppress_heartbeats(
        self, duration_s: float, start_in_s: float = 0.0
    ) -> tuple[float, float]:
        """See `MockVehicle.suppress_heartbeats`; returns the window in sim seconds."""
        return self.call(lambda v: v.suppress_heartbeats(duration_s, start_in_s))

    def set_sticks(self, channels: tuple[int, ...] | None) -> None:
        """See `MockVehicle.set_sticks`."""
        self.call(lambda v: v.set_sticks(channels))

    def set_param(self, name: str, value: float) -> None:
        """See `MockVehicle.set_param`."""
        self.call(lambda v: v.set_param(name, value))

    def set_faults(self, faults: FaultConfig) -> None:
        """See `MockVehicle.set_faults`."""
        self.call(lambda v: v.set_faults(faults))

    def fault_stats(self) -> dict[str, dict[str, int]]:
        """See `MockVehicle.fault_stats` (works after `stop` too)."""
        if self._thread is not None and self._thread.is_alive():
            return self.call(lambda v: v.fault_stats())
        return self.vehicle.fault_stats()

    def track_stats(self) -> dict[str, Any] | None:
        """See `MockVehicle.track_stats` (works after `stop` too)."""
        if self._thread is not None and self._thread.is_alive():
            return self.call(lambda v: v.track_stats())
        return self.vehicle.track_stats()

    def sim_clock(self) -> SimUtcClock:
        """See `MockVehicle.sim_clock`."""
        return self.call(lambda v: v.sim_clock)

    def set_track_faults(self, faults: TrackFaults) -> None:
        """See `MockVehicle.set_track_faults`."""
        self.call(lambda v: v.set_track_faults(faults))

    def counters(self) -> dict[str, int]:
        """Input/output counters."""
        return self.call(lambda v: dict(v.counters))
