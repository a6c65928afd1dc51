"""When the control loop may feed systemd's watchdog: only while its ticks meet their deadlines.

systemd stops a service whose watchdog is not fed for ``WatchdogSec``. The daemon feeds it from
the control tick itself, so a loop that stops ticking stops feeding; `WatchdogGate` adds the
other half: a loop that still ticks but misses its deadlines (late wake-ups, overruns, skipped
deadlines) does not feed it either.

The gate looks at the loop in windows of ``interval_s`` (a quarter of the watchdog timeout, so
one bad window never starves the watchdog by itself but about four in a row do). A window is
healthy when at least ``min_on_time`` (90 %) of the deadlines it spans got a tick that started
at most ``late_tolerance`` (half a period) after its deadline and did not overrun, and the tick
that closes it was on time itself. Skipped deadlines count as missed, so a loop stuck in one
long tick, or running at half rate, fails its windows.

Pure: it is fed the tick timings and the loop's overrun counter, never a clock.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

__all__ = ["MIN_ON_TIME", "WatchdogGate", "Window"]

MIN_ON_TIME = 0.9
"""Fraction of a window's deadlines that must get an on-time tick."""


@dataclass(frozen=True, slots=True)
class Window:
    """The verdict on one window of ticks.

    Attributes:
        span_s: Time from the tick that opened the window to the one that closed it.
        deadlines: Deadlines the window spans (span / period).
        on_time: Ticks that started on time and did not overrun.
        overruns: Ticks that ended after the next deadline.
        healthy: Whether the watchdog may be fed.
    """

    span_s: float
    deadlines: float
    on_time: int
    overruns: int
    healthy: bool


class WatchdogGate:
    """Decides, tick by tick, whether a watchdog keep-alive is due and deserved.

    Args:
        period_s: The loop's tick period.
        interval_s: Window length: a keep-alive is considered once per window.
        min_on_time: Fraction of the window's deadlines that need an on-time tick.
        late_tolerance: Largest wake-up lateness of an on-time tick, in periods.
    """

    def __init__(
        self,
        period_s: float,
        interval_s: float,
        min_on_time: float = MIN_ON_TIME,
        late_tolerance: float = 0.5,
    ) -> None:
        if not (period_s > 0.0 and math.isfinite(period_s)):
            raise ValueError("period_s must be a positive finite number")
        if not (interval_s > 0.0 and math.isfinite(interval_s)):
            raise ValueError("interval_s must be a positive finite number")
        if not 0.0 < min_on_time <= 1.0:
            raise ValueError("min_on_time must be in (0, 1]")
        self.period_s = period_s
        self.interval_s = interval_s
        self.min_on_time = min_on_time
        self.late_max_s = late_tolerance * period_s
        self._start_s: float | None = None
        self._on_time = 0
        self._overruns_at_start = 0

    def observe(self, wake_s: float, late_s: float, overruns: int) -> Window | None:
        """Record a tick that woke at ``wake_s``, ``late_s`` after its deadline.

        Args:
            wake_s: When the tick started (monotonic).
            late_s: Its lateness after its deadline (0 for an on-time or early tick).
            overruns: The loop's overrun counter so far (ticks that ended past the next
                deadline; an overrun shows up at the tick after it).

        Returns:
            None while the window is open; the closed window's verdict when a keep-alive is
            due (the next window starts at this tick).
        """
        if self._start_s is None:
            self._start_s = wake_s
            self._overruns_at_start = overruns
            return None
        on_time = late_s <= self.late_max_s
        if on_time:
            self._on_time += 1
        span = wake_s - self._start_s
        if span < self.interval_s:
            return None
        deadlines = span / self.period_s
        overran = max(0, overruns - self._overruns_at_start)
        good = self._on_time - overran
        needed = max(1, math.floor(self.min_on_time * deadlines))
        window = Window(span, deadlines, good, overran, on_time and good >= needed)
        self._start_s = wake_s
        self._on_time = 0
        self._overruns_at_start = overruns
        return window
