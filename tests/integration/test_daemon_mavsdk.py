"""The MAVSDK backend's own safety property: a stalled loop does not keep the vehicle flying.

MAVSDK re-sends the last offboard setpoint every 50 ms from its own thread. The law below
blocks the daemon's event loop once for 1.2 s mid-flight (a stall: no tick, no asyncio task of
ours runs); the setpoints the mock receives during the stall are counted from inside it. The
backend's watchdog thread must silence MAVSDK within the overrun streak (5 ticks = 100 ms), so
the autopilot's own setpoint-loss failsafe (COM_OF_LOSS_T, 1 s on the mock) takes the vehicle,
as with pymavlink. With the watchdog disabled (opt-in case) MAVSDK keeps streaming, PX4 keeps
flying the stale setpoint, and the test shows that.
"""

from __future__ import annotations

import math
import time
from typing import Any

import pytest
from flying import flight, setpoints_received, until

from companion.commands import State
from sitl_mock.threaded import ThreadedMockVehicle

pytestmark = [pytest.mark.integration, pytest.mark.asyncio]

MAVSDK = {"connection": {"backend": "mavsdk"}}
STALL_S = 1.2


class StallOnce:
    """The real law, which after ``after`` steps blocks the loop once for `STALL_S`."""

    def __init__(self, inner: Any, after: int) -> None:
        self.inner, self.after, self.steps = inner, after, 0
        self.name = f"stall-once-{inner.name}"
        self.vehicle: ThreadedMockVehicle | None = None
        self.counts: list[int] = []
        self.mode_at_end = ""

    def initial_memory(self, state: Any, goal: Any) -> Any:
        return self.inner.initial_memory(state, goal)

    def step(self, memory: Any, state: Any, obstacles: Any, goal: Any, dt_s: float) -> Any:
        out = self.inner.step(memory, state, obstacles, goal, dt_s)
        self.steps += 1
        if self.steps == self.after and self.vehicle is not None:
            # Counted on the mock's thread while our loop is blocked (time.sleep: a real stall).
            self.counts.append(setpoints_received(self.vehicle))
            time.sleep(0.25)
            self.counts.append(setpoints_received(self.vehicle))
            time.sleep(STALL_S - 0.25)
            self.counts.append(setpoints_received(self.vehicle))
            self.mode_at_end = self.vehicle.mode_name()
        return out


async def stalled_flight(watchdog: bool) -> tuple[StallOnce, str, State]:
    law: StallOnce | None = None

    def make(inner: Any) -> StallOnce:
        nonlocal law
        law = StallOnce(inner, 100)
        return law

    async with flight("px4", law=make, mission=MAVSDK) as (vehicle, daemon):
        assert law is not None
        law.vehicle = vehicle
        if not watchdog:
            daemon.vehicle._silence_after_s = math.inf  # type: ignore[attr-defined]
        await until(lambda: len(law.counts) == 3, 40.0, "the stall")
        await until(lambda: daemon.memory.state != State.NAVIGATING, 3.0, "the daemon's reaction")
        return law, vehicle.mode_name(), daemon.memory.state


async def test_a_stalled_loop_silences_mavsdk_and_the_autopilot_failsafe_takes_over() -> None:
    law, mode, state = await stalled_flight(watchdog=True)
    before, early, end = law.counts
    # The tick's last setpoint, at most one MAVSDK re-send at 50 ms, then silence (at 100 ms).
    assert early - before <= 2, law.counts
    assert end == early, f"MAVSDK kept sending during the stall: {law.counts}"
    # COM_OF_LOSS_T (1 s) passed without setpoints: PX4 left OFFBOARD for Hold by itself...
    assert law.mode_at_end == "AUTO.LOITER"
    # ...and the daemon, back from the stall, did not take it again: a mode it did not ask for
    # (yielded) or, if the stale pose was seen first, its pose failsafe, whose action is Hold.
    assert mode == "AUTO.LOITER" and state in (State.YIELDED, State.FAILSAFE)


@pytest.mark.slow
async def test_without_the_watchdog_mavsdk_flies_the_stale_setpoint_through_the_stall() -> None:
    law, _, _ = await stalled_flight(watchdog=False)
    before, _, end = law.counts
    assert end - before >= 15, law.counts  # ~20 Hz for 1.2 s, none of it from our tick
    assert law.mode_at_end == "OFFBOARD"  # COM_OF_LOSS_T never fires while setpoints arrive
