"""Fixed-rate loop on absolute monotonic deadlines, with overrun and jitter counters.

`FixedRateLoop` runs the pure timing rules of `companion.timing` (deadlines that never drift,
skipped deadlines instead of bursts, phase lock to the pose stream, early wake on fresh input)
on asyncio.
"""

from __future__ import annotations

import asyncio
import math
import time
from collections.abc import Callable

from companion.timing import DeadlineSchedule, EarlyWake, LoopStats, PhaseLock, TickTiming


def _wake(fut: asyncio.Future[None]) -> None:
    if not fut.done():
        fut.set_result(None)


class FixedRateLoop:
    """Calls ``tick(timing)`` at ``rate_hz`` on absolute deadlines until ``stop`` is set.

    Args:
        rate_hz: Tick rate.
        clock: Monotonic clock (the same clock as the event loop's, in rate).
        phase_lock: If given, after every tick the next deadline is shifted by its
            `PhaseLock.correction` (feed it with `observe_pose`).
        early_wake: If given, a tick may start before its deadline once `input_ready` is
            called, within the `EarlyWake` window.
    """

    def __init__(
        self,
        rate_hz: float,
        clock: Callable[[], float] = time.monotonic,
        phase_lock: PhaseLock | None = None,
        early_wake: EarlyWake | None = None,
    ) -> None:
        if not (rate_hz > 0.0 and math.isfinite(rate_hz)):
            raise ValueError("rate_hz must be a positive finite number")
        self.period_s = 1.0 / rate_hz
        self._clock = clock
        self.schedule = DeadlineSchedule(self.period_s, clock())
        self.phase_lock = phase_lock
        if early_wake is not None and not math.isclose(early_wake.period_s, self.period_s):
            raise ValueError("early_wake's period must be the loop's")
        self.early_wake = early_wake
        self._waiter: asyncio.Future[None] | None = None
        self._timer: asyncio.TimerHandle | None = None

    def observe_pose(self, rx_s: float) -> None:
        """Tell the phase lock (if any) that a pose was received at ``rx_s``."""
        if self.phase_lock is not None:
            self.phase_lock.observe(rx_s)

    def input_ready(self) -> None:
        """Fresh input for the next tick is complete (call it from a receive callback).

        With early wake this may move the waiting tick's start to now, or to its window's
        opening if that is at most `EarlyWake.lead_s` away: the tick runs from the loop's task,
        never from this call. Without early wake it does nothing.
        """
        early = self.early_wake
        if early is None:
            return
        now = self._clock()
        early.input_ready(now)
        fut = self._waiter
        if fut is None or fut.done():
            return  # a tick is running or about to: the input is for the next one
        deadline = self.schedule.next_deadline_s
        start = early.start_s(deadline)
        if start >= deadline:
            return  # too early to count: the deadline timer stays
        if self._timer is not None:
            self._timer.cancel()
            self._timer = None
        if start <= now:
            fut.set_result(None)  # the window is open: the waiting tick starts now
        else:
            self._timer = asyncio.get_running_loop().call_later(start - now, _wake, fut)

    @property
    def stats(self) -> LoopStats:
        """Counters so far."""
        return self.schedule.stats

    async def _sleep(self, delay_s: float) -> None:
        """Wait ``delay_s``, or less if `input_ready` moves the start (the early wake)."""
        loop = asyncio.get_running_loop()
        fut: asyncio.Future[None] = loop.create_future()
        self._waiter = fut
        self._timer = loop.call_later(delay_s, _wake, fut)
        try:
            await fut
        finally:
            self._waiter = None
            if self._timer is not None:
                self._timer.cancel()
                self._timer = None

    async def run(self, tick: Callable[[TickTiming], None], stop: asyncio.Event) -> None:
        """Run until ``stop`` is set (checked before every tick); ``tick`` must not block."""
        sched = self.schedule
        early = self.early_wake
        sched.start_s = self._clock()
        sched.shift_s = 0.0
        sched.index = 0
        if early is not None:
            early.reset()
        while not stop.is_set():
            deadline = sched.next_deadline_s
            start = early.start_s(deadline) if early is not None else deadline
            delay = start - self._clock()
            if delay > 0.0:
                if early is None:
                    await asyncio.sleep(delay)
                else:
                    await self._sleep(delay)
                if stop.is_set():
                    break
            wake_s = self._clock()
            if early is not None:
                early.started(wake_s)
            timing = sched.begin(wake_s)
            tick(timing)
            end_s = self._clock()
            sched.end(end_s)
            if self.phase_lock is not None:
                sched.slew(self.phase_lock.correction(sched.next_deadline_s, end_s))
            if delay <= 0.0:
                # An overrunning loop still yields once per tick so I/O callbacks run.
                await asyncio.sleep(0)
