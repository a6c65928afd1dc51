"""The fixed-rate loop's pure timing rules: deadlines, phase lock, early wake, tick records.

Deadlines are ``start + k * period``: a late tick does not shift the ones after it (no drift),
and a tick that overruns one or more periods skips the missed deadlines instead of bursting to
catch up (a burst of stale setpoints is worse than a gap). `DeadlineSchedule` is that
bookkeeping; `companion.loop.FixedRateLoop` runs it on asyncio. Everything here is pure (no
clock, no event loop): unit-tested with fake times.

Phase lock: a tick that runs just before a pose arrives computes with a pose one period old. The
pure `PhaseLock` watches pose receive times and, when the pose stream runs at the tick rate or
an integer multiple of it and is steady, proposes a small bounded shift of the next deadline
towards "pose arrival + a small offset". The loop stays a fixed-rate loop on absolute deadlines:
the whole grid moves by at most a few percent of a period per tick, the tick never waits for a
pose, and without (steady) poses the grid is left alone.

Early wake: a tick that waits for its timer after the pose is in adds that wait (and the
timer's wake-up jitter, up to 1 ms with asyncio's epoll) to the pose-to-setpoint latency. The
pure `EarlyWake` lets the tick due at deadline ``D`` start as soon as fresh input is complete
(`FixedRateLoop.input_ready`), but never before ``D - window`` (a bounded fraction of the
period), never sooner than ``period - window`` after the previous tick started, and never
after ``D``: each deadline still gets exactly one tick, the grid stays absolute, and without
input the loop ticks on its deadlines as before. With phase lock the deadline sits
``offset_s`` after the usual pose arrival, so the offset becomes how long a tick waits for a
late pose; the on-time pose starts the tick at once.
"""

from __future__ import annotations

import itertools
import math
from collections import deque
from dataclasses import dataclass


@dataclass(frozen=True, slots=True)
class TickTiming:
    """When a tick ran.

    Attributes:
        index: Tick number since the loop started (counts skipped deadlines too).
        deadline_s: Monotonic deadline the tick was due at.
        wake_s: Monotonic time the tick actually started.
    """

    index: int
    deadline_s: float
    wake_s: float

    @property
    def late_s(self) -> float:
        """Wake-up lateness (jitter) after the deadline, seconds (0.0 for an early tick)."""
        return max(0.0, self.wake_s - self.deadline_s)

    @property
    def early_s(self) -> float:
        """How long before its deadline the tick started (early wake), seconds, else 0.0."""
        return max(0.0, self.deadline_s - self.wake_s)


@dataclass(slots=True)
class LoopStats:
    """Counters of a fixed-rate loop (read them for logs, health and failsafes).

    Attributes:
        ticks: Ticks run.
        overruns: Ticks that ended after the next deadline.
        overrun_streak: Consecutive overrunning ticks up to now (0 after an on-time tick).
        max_overrun_streak: Longest streak seen.
        skipped: Deadlines skipped because a tick overran them.
        late_max_s: Largest wake-up lateness.
        late_sum_s: Sum of wake-up lateness (mean = late_sum_s / ticks; early ticks add 0).
        early: Ticks that started before their deadline (early wake).
        early_max_s: Largest lead of an early tick over its deadline.
        early_sum_s: Sum of those leads (mean = early_sum_s / early).
        slews: Deadline shifts applied (phase lock).
        slew_sum_s: Sum of the applied shifts, seconds (signed: > 0 moved the grid later).
    """

    ticks: int = 0
    overruns: int = 0
    overrun_streak: int = 0
    max_overrun_streak: int = 0
    skipped: int = 0
    late_max_s: float = 0.0
    late_sum_s: float = 0.0
    early: int = 0
    early_max_s: float = 0.0
    early_sum_s: float = 0.0
    slews: int = 0
    slew_sum_s: float = 0.0

    @property
    def late_mean_s(self) -> float:
        """Mean wake-up lateness."""
        return self.late_sum_s / self.ticks if self.ticks else 0.0


MAX_SLEW_FRACTION = 0.1
"""Hard bound of one deadline shift, as a fraction of the period (whatever asks for more)."""


class DeadlineSchedule:
    """Pure deadline bookkeeping for a loop of period ``period_s`` started at ``start_s``.

    Deadlines are ``start_s + shift_s + index * period_s``; ``shift_s`` changes only by `slew`.
    """

    def __init__(self, period_s: float, start_s: float) -> None:
        if not (period_s > 0.0 and math.isfinite(period_s)):
            raise ValueError("period_s must be a positive finite number")
        self.period_s = period_s
        self.start_s = start_s
        self.shift_s = 0.0
        self.index = 0
        self.stats = LoopStats()

    @property
    def next_deadline_s(self) -> float:
        """The deadline of the next tick."""
        return self.start_s + self.shift_s + self.index * self.period_s

    def slew(self, delta_s: float) -> float:
        """Shift the next deadline and every later one by ``delta_s``; return the shift applied.

        The shift is clipped to ``MAX_SLEW_FRACTION`` of the period, so the gap between two
        deadlines stays within 10 % of the period: a correction can neither burst ticks nor
        leave a gap that the failsafes would read as a stall. Non-finite shifts are ignored.
        """
        if not math.isfinite(delta_s) or delta_s == 0.0:
            return 0.0
        bound = MAX_SLEW_FRACTION * self.period_s
        delta_s = min(bound, max(-bound, delta_s))
        self.shift_s += delta_s
        self.stats.slews += 1
        self.stats.slew_sum_s += delta_s
        return delta_s

    def begin(self, wake_s: float) -> TickTiming:
        """Record that the tick due now woke at ``wake_s``; return its timing."""
        timing = TickTiming(self.index, self.next_deadline_s, wake_s)
        stats = self.stats
        stats.ticks += 1
        late = timing.late_s
        if late > 0.0:
            stats.late_sum_s += late
            stats.late_max_s = max(stats.late_max_s, late)
        elif wake_s < timing.deadline_s:
            early = timing.deadline_s - wake_s
            stats.early += 1
            stats.early_sum_s += early
            stats.early_max_s = max(stats.early_max_s, early)
        return timing

    def end(self, end_s: float) -> None:
        """Record that the current tick ended at ``end_s``; advance to the next deadline."""
        self.index += 1
        if end_s <= self.next_deadline_s:
            self.stats.overrun_streak = 0
            return
        self.stats.overruns += 1
        self.stats.overrun_streak += 1
        self.stats.max_overrun_streak = max(
            self.stats.max_overrun_streak, self.stats.overrun_streak
        )
        # Skip every deadline already in the past: the next tick runs at the first future one.
        behind = math.floor((end_s - self.start_s - self.shift_s) / self.period_s) + 1
        self.stats.skipped += behind - self.index
        self.index = behind


@dataclass(frozen=True, slots=True)
class PhaseLockParams:
    """Tuning of `PhaseLock` (the defaults suit 20-1000 Hz loops fed by a MAVLink pose stream).

    Attributes:
        offset_s: Where the deadline should sit after the pose's (median) receive time. Above
            the pose stream's usual jitter, so a slightly late pose still makes its tick: a
            pose stream paced by a 1 ms timer (sitl_mock, asyncio) arrives within about
            +-0.5 ms of its median. A smaller offset buys little: asyncio's epoll timers
            wake up to 1 ms late anyway (0.3 ms missed about a fifth of the poses on the bench).
        gain: Fraction of the phase error corrected per tick (< 1: smooth, never overshoots).
        max_step_fraction: Largest correction per tick as a fraction of the tick period.
        deadband_s: Errors below this are left alone (no dithering on jitter).
        window: Pose receive times kept (the estimates are medians over them).
        min_samples: Receive times needed before any correction.
        rate_tolerance: Relative mismatch allowed between the measured pose period and
            tick period / n (n a whole number >= 1).
        max_spread_fraction: Largest deviation of three quarters of the arrival phases from
            their median, as a fraction of the pose period, for the stream to count as steady.
        hold_periods: Tick periods without a new pose after which the lock lets go (and a gap
            this long restarts the estimate: the stream may come back with another phase).
    """

    offset_s: float = 0.0008
    gain: float = 0.5
    max_step_fraction: float = 0.05
    deadband_s: float = 0.00005
    window: int = 16
    min_samples: int = 8
    rate_tolerance: float = 0.05
    max_spread_fraction: float = 0.1
    hold_periods: float = 3.0

    def __post_init__(self) -> None:
        if not 0.0 < self.gain <= 1.0:
            raise ValueError("gain must be in (0, 1]")
        if not 0.0 < self.max_step_fraction <= MAX_SLEW_FRACTION:
            raise ValueError(f"max_step_fraction must be in (0, {MAX_SLEW_FRACTION}]")
        if not 3 <= self.min_samples <= self.window:
            raise ValueError("min_samples must be at least 3 and at most window")
        for name in ("offset_s", "deadband_s", "rate_tolerance", "max_spread_fraction"):
            value = getattr(self, name)
            if not (value >= 0.0 and math.isfinite(value)):
                raise ValueError(f"{name} must be a finite number >= 0")
        if not (self.hold_periods > 0.0 and math.isfinite(self.hold_periods)):
            raise ValueError("hold_periods must be a positive finite number")


def _wrap(x: float, period: float) -> float:
    """``x`` folded into [-period / 2, period / 2)."""
    return (x + 0.5 * period) % period - 0.5 * period


class PhaseLock:
    """Pure estimator of the pose stream's phase against a tick grid of period ``period_s``.

    Feed it pose receive times (`observe`); after each tick ask `correction` how far to shift
    the next deadline. It answers 0.0 unless the stream is steady and its rate is the tick
    rate or a whole multiple of it (then every tick can sit just after a pose); otherwise the
    answer moves the deadline towards "arrival + ``offset_s``" by ``gain`` of the error, at
    most ``max_step_fraction`` of a period per tick. Medians make lost, late and duplicated
    poses harmless, and the target is estimated from arrivals alone (never from our own
    deadlines), so the correction cannot feed on itself and oscillate.
    """

    def __init__(self, period_s: float, params: PhaseLockParams | None = None) -> None:
        if not (period_s > 0.0 and math.isfinite(period_s)):
            raise ValueError("period_s must be a positive finite number")
        self.period_s = period_s
        self.params = params or PhaseLockParams()
        self._rx: deque[float] = deque(maxlen=self.params.window)

    def observe(self, rx_s: float) -> None:
        """Record a pose receive time (repeats and times going backwards are ignored)."""
        if not math.isfinite(rx_s):
            return
        if self._rx:
            last = self._rx[-1]
            if rx_s <= last:
                return  # the same pose seen by a second tick, or a reordered stamp
            if rx_s - last > self.params.hold_periods * self.period_s:
                self._rx.clear()  # a resumed stream may run at another phase
        self._rx.append(rx_s)

    def reset(self) -> None:
        """Forget every receive time."""
        self._rx.clear()

    def pose_period_s(self) -> float | None:
        """The pose stream's period (tick period / n) if it is steady and matches, else None."""
        found = self._estimate()
        return found[0] if found is not None else None

    def arrival_s(self) -> float | None:
        """A time on the pose stream's phase (near the newest pose), or None if not steady."""
        found = self._estimate()
        return found[1] if found is not None else None

    def _estimate(self) -> tuple[float, float] | None:
        """(pose period, a time on the arrival phase), or None unless the stream is locked."""
        rx = self._rx
        count = len(rx)
        if count < self.params.min_samples:
            return None
        # Plain comprehensions and sorts instead of statistics: this runs every tick, right
        # after a wake-up, where each extra call layer costs several times its hot price.
        times = list(rx)
        intervals = [b - a for a, b in itertools.pairwise(times)]
        intervals.sort()
        # The (low) median interval ignores a minority of lost poses (doubled intervals) and,
        # unlike the plain median, never averages two different intervals into a false match.
        measured = intervals[(len(intervals) - 1) // 2]
        if measured <= 0.0:
            return None
        ratio = self.period_s / measured
        n = round(ratio)
        if n < 1 or abs(ratio - n) > self.params.rate_tolerance * n:
            return None  # slower than the loop, or no whole multiple of its rate
        period = self.period_s / n
        half = 0.5 * period
        last = times[-1]
        phases = sorted([(t - last + half) % period - half for t in times])
        mid = count // 2
        centre = phases[mid] if count % 2 else 0.5 * (phases[mid - 1] + phases[mid])
        # Three quarters of the arrivals must agree on the phase: a few delayed poses pass,
        # a stream at a near-miss rate (its phase drifts or alternates) does not.
        spread = sorted([abs((p - centre + half) % period - half) for p in phases])
        if spread[(3 * count) // 4 - 1] > self.params.max_spread_fraction * period:
            return None
        return period, last + centre

    def error_s(self, deadline_s: float, now_s: float) -> float | None:
        """How far ``deadline_s`` lies after its target (negative: before), None if unlocked."""
        if not self._rx or now_s - self._rx[-1] > self.params.hold_periods * self.period_s:
            return None  # poses stopped: leave the grid where it is
        found = self._estimate()
        if found is None:
            return None
        period, arrival = found
        return _wrap(deadline_s - arrival - self.params.offset_s, period)

    def correction(self, deadline_s: float, now_s: float) -> float:
        """The shift to apply to the next deadline ``deadline_s``, seen at ``now_s`` (0.0: none).

        Bounded by ``max_step_fraction`` of the tick period, and never moves the deadline
        before ``now_s`` (which would run the next tick at once, a burst).
        """
        error = self.error_s(deadline_s, now_s)
        if error is None or abs(error) <= self.params.deadband_s:
            return 0.0
        bound = self.params.max_step_fraction * self.period_s
        step = min(bound, max(-bound, -self.params.gain * error))
        if deadline_s + step < now_s:
            step = min(0.0, now_s - deadline_s)
        return step


MAX_EARLY_FRACTION = 0.2
"""Hard bound of the early-wake window, as a fraction of the period."""

LATE_POSE_WAIT_FRACTION = 0.8
"""With early wake and phase lock: the lock's offset as a fraction of the early window.

The deadline then sits this far after the usual (median) pose arrival: a pose up to that late
still makes its tick, and one arriving up to the rest of the window early (plus
`EarlyWake.lead_s`) starts it at once or at the window's opening. A late pose costs a period
(the tick uses the previous one), an early one only its earliness, hence the lean to the late
side. Measured on the bench (bench/bench_latency.py): 0.6 left 2-3 % of the 200 Hz ticks on a
pose one period old (the mock's poses arrive spread over about 1.5 ms), 0.8 left 0.3-0.7 %.
"""


class EarlyWake:
    """Pure rule for when a tick may start before its deadline because fresh input is in.

    The tick due at ``deadline_s`` may start early only inside its window, which opens at
    ``max(deadline_s - window_s, previous start + period_s - window_s)``: if fresh input
    becomes complete (`input_ready`) inside the window, the tick starts then; if it became
    complete at most ``lead_s`` before the window opened, the tick starts at the opening;
    otherwise it starts at its deadline. So a tick never starts more than ``window_s`` before
    its deadline, never later than its deadline, never sooner than ``period_s - window_s``
    after the previous tick started, and (since `started` closes the window until the next
    deadline's) never twice per deadline, however many inputs arrive. Input completed earlier
    than ``lead_s`` before the opening does not count: it came soon after the previous tick
    (a late pose, or the off-grid half of a stream at twice the rate), and starting on it would
    run the tick on a pose most of a period old just before the on-time one arrives. Without
    input, every start is the deadline.

    Args:
        period_s: Tick period.
        fraction: Window as a fraction of the period, in (0, `MAX_EARLY_FRACTION`].
        lead_fraction: ``lead_s`` as a fraction of the window, in [0, 1].
    """

    def __init__(
        self, period_s: float, fraction: float = MAX_EARLY_FRACTION, lead_fraction: float = 0.5
    ) -> None:
        if not (period_s > 0.0 and math.isfinite(period_s)):
            raise ValueError("period_s must be a positive finite number")
        if not 0.0 < fraction <= MAX_EARLY_FRACTION:
            raise ValueError(f"fraction must be in (0, {MAX_EARLY_FRACTION}]")
        if not 0.0 <= lead_fraction <= 1.0:
            raise ValueError("lead_fraction must be in [0, 1]")
        self.period_s = period_s
        self.window_s = fraction * period_s
        self.lead_s = lead_fraction * self.window_s
        self._last_start_s = -math.inf
        self._ready_s: float | None = None

    @property
    def ready_s(self) -> float | None:
        """When fresh input for the next tick was last complete, or None (not since a tick)."""
        return self._ready_s

    def input_ready(self, now_s: float) -> None:
        """Fresh input for the next tick is complete at ``now_s`` (times going back ignored)."""
        if math.isfinite(now_s) and (self._ready_s is None or now_s > self._ready_s):
            self._ready_s = now_s

    def opens_s(self, deadline_s: float) -> float:
        """The earliest start of the tick due at ``deadline_s``."""
        return max(deadline_s - self.window_s, self._last_start_s + self.period_s - self.window_s)

    def start_s(self, deadline_s: float) -> float:
        """When the tick due at ``deadline_s`` should start, given the input so far."""
        ready = self._ready_s
        opens = self.opens_s(deadline_s)
        if ready is None or ready < opens - self.lead_s:
            return deadline_s
        return min(deadline_s, max(ready, opens))

    def started(self, wake_s: float) -> None:
        """A tick started at ``wake_s``: it consumes the input; the next needs fresh input."""
        self._last_start_s = wake_s
        self._ready_s = None

    def reset(self) -> None:
        """Forget the previous start and any pending input (the loop restarts)."""
        self._last_start_s = -math.inf
        self._ready_s = None
