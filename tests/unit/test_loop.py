"""Deadline bookkeeping of the fixed-rate loop, with a fake clock."""

from __future__ import annotations

import asyncio
import itertools
import math
import random
from dataclasses import dataclass

import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from companion.config.mission import ControlConfig
from companion.loop import FixedRateLoop
from companion.timing import DeadlineSchedule, PhaseLock, PhaseLockParams, TickTiming


def test_deadlines_are_absolute_so_lateness_does_not_accumulate() -> None:
    s = DeadlineSchedule(0.02, start_s=100.0)
    for k in range(10):
        t = s.begin(100.0 + 0.02 * k + 0.005)  # always 5 ms late
        assert t.deadline_s == pytest.approx(100.0 + 0.02 * k)
        s.end(t.wake_s + 0.001)
    assert s.stats.overruns == 0
    assert s.stats.late_max_s == pytest.approx(0.005)
    assert s.next_deadline_s == pytest.approx(100.2)


def test_an_overrun_skips_missed_deadlines_and_counts_a_streak() -> None:
    s = DeadlineSchedule(0.02, start_s=0.0)
    t = s.begin(0.0)
    s.end(0.065)  # ran through deadlines 0.02, 0.04, 0.06
    assert s.stats.overruns == 1 and s.stats.overrun_streak == 1
    assert s.stats.skipped == 3  # 0.02, 0.04 and 0.06 never ran
    assert s.next_deadline_s == pytest.approx(0.08)
    s.begin(0.08)
    s.end(0.105)
    assert s.stats.overrun_streak == 2 and s.stats.max_overrun_streak == 2
    s.begin(0.12)
    s.end(0.121)
    assert s.stats.overrun_streak == 0 and s.stats.max_overrun_streak == 2
    assert isinstance(t, TickTiming)


@given(st.lists(st.floats(0.0, 0.1), min_size=1, max_size=50))
def test_next_deadline_is_always_in_the_future_of_the_tick_end(durations: list[float]) -> None:
    s = DeadlineSchedule(0.02, start_s=0.0)
    now = 0.0
    for d in durations:
        now = max(now, s.next_deadline_s)
        s.begin(now)
        now += d
        s.end(now)
        assert s.next_deadline_s >= now - 1e-12
        assert (s.next_deadline_s / 0.02) == pytest.approx(round(s.next_deadline_s / 0.02))


def test_bad_rates_are_refused() -> None:
    with pytest.raises(ValueError):
        FixedRateLoop(0.0)
    with pytest.raises(ValueError):
        DeadlineSchedule(float("nan"), 0.0)


@pytest.mark.asyncio
async def test_loop_ticks_at_its_rate_until_stopped() -> None:
    loop = FixedRateLoop(200.0)
    stop = asyncio.Event()
    timings: list[TickTiming] = []

    def tick(t: TickTiming) -> None:
        timings.append(t)
        if len(timings) == 20:
            stop.set()

    await asyncio.wait_for(loop.run(tick, stop), timeout=5.0)
    assert len(timings) == 20
    # Every tick on the 5 ms grid, in order. A tick woken more than a period late (a busy
    # machine: the suite flies beside these tests) skips the deadlines it missed instead of
    # bursting, so an index may jump, but only past deadlines that were really missed.
    assert timings[0].index == 0
    for a, b in itertools.pairwise(timings):
        assert b.index > a.index
        assert b.deadline_s - a.deadline_s == pytest.approx(0.005 * (b.index - a.index))
        if b.index > a.index + 1:
            assert b.wake_s >= a.deadline_s + 0.005 * (b.index - a.index - 1) - 1e-9


# -- phase lock --------------------------------------------------------------------------------

OFFSET_S = PhaseLockParams().offset_s
DEADBAND_S = PhaseLockParams().deadband_s


@dataclass(frozen=True)
class _Tick:
    wake_s: float
    pose_rx_s: float
    step_s: float


def _simulate(
    period_s: float,
    pose_rx_s: list[float],
    ticks: int,
    start_s: float = 0.0,
    compute_s: float = 0.0004,
) -> tuple[list[_Tick], DeadlineSchedule]:
    """The loop's bookkeeping on a fake clock: each tick wakes at its deadline, sees the newest
    pose received by then (as the daemon does) and applies the lock's correction."""
    sched = DeadlineSchedule(period_s, start_s)
    lock = PhaseLock(period_s)
    poses = sorted(pose_rx_s)
    seen, newest = 0, -math.inf
    out: list[_Tick] = []
    for _ in range(ticks):
        wake = sched.next_deadline_s
        while seen < len(poses) and poses[seen] <= wake:
            newest = poses[seen]
            seen += 1
        sched.begin(wake)
        lock.observe(newest)
        end = wake + compute_s
        sched.end(end)
        step = sched.slew(lock.correction(sched.next_deadline_s, end))
        out.append(_Tick(wake, newest, step))
    return out, sched


def _stream(period_s: float, phase_s: float, duration_s: float) -> list[float]:
    return [phase_s + k * period_s for k in range(int(duration_s / period_s) + 1)]


@settings(max_examples=60, deadline=None)
@given(
    st.sampled_from([50.0, 200.0]),
    st.floats(0.0, 1.0),
    st.sampled_from([1, 2]),
    st.floats(0.0, 1.0),
)
def test_phase_lock_converges_from_any_initial_phase(
    rate_hz: float, phase_frac: float, multiple: int, start_frac: float
) -> None:
    period = 1.0 / rate_hz
    poses = _stream(period / multiple, phase_frac * period, 200 * period)
    ticks, sched = _simulate(period, poses, 150, start_s=start_frac * period)
    for t in ticks[-30:]:
        # Every tick runs just after the newest pose: within offset +- deadband of it.
        age = t.wake_s - t.pose_rx_s
        assert OFFSET_S - DEADBAND_S - 1e-9 <= age <= OFFSET_S + DEADBAND_S + 1e-9
    assert sched.stats.skipped == 0


@settings(max_examples=60, deadline=None)
@given(st.floats(0.0, 1.0), st.floats(0.0, 0.0005), st.integers(0, 2**32 - 1))
def test_phase_lock_never_moves_a_deadline_by_more_than_its_step_bound(
    phase_frac: float, jitter_s: float, seed: int
) -> None:
    period = 0.02
    rng = random.Random(seed)
    poses = [t + rng.uniform(0.0, jitter_s) for t in _stream(period, phase_frac * period, 4.0)]
    ticks, sched = _simulate(period, poses, 150)
    bound = PhaseLockParams().max_step_fraction * period
    for a, b in itertools.pairwise(ticks):
        gap = b.wake_s - a.wake_s
        assert period - bound - 1e-12 <= gap <= period + bound + 1e-12  # no burst, no gap
    assert all(abs(t.step_s) <= bound + 1e-15 for t in ticks)
    assert sched.stats.skipped == 0 and sched.stats.overruns == 0


def test_schedule_slew_is_clipped_to_a_tenth_of_the_period_and_keeps_skipping_right() -> None:
    s = DeadlineSchedule(0.02, start_s=0.0)
    assert s.slew(0.5) == pytest.approx(0.002)
    assert s.slew(math.nan) == 0.0
    assert s.next_deadline_s == pytest.approx(0.002)
    s.begin(0.002)
    s.end(0.047)  # ran through the shifted deadlines 0.022 and 0.042
    assert s.stats.skipped == 2
    assert s.next_deadline_s == pytest.approx(0.062)
    assert s.stats.slews == 1 and s.stats.slew_sum_s == pytest.approx(0.002)


@pytest.mark.parametrize("seed", [1, 2, 3])
def test_phase_lock_holds_steady_through_loss_jitter_and_outliers(seed: int) -> None:
    period, phase = 0.02, 0.0123
    rng = random.Random(seed)
    poses = []
    for sent in _stream(period, phase, 12.0):
        if rng.random() < 0.2:
            continue  # 20 % of the poses are lost
        rx = sent + abs(rng.gauss(0.0, 0.0001))  # receive jitter
        if rng.random() < 0.03:
            rx += rng.uniform(0.002, 0.008)  # a host stall delays a few a lot
        poses.append(rx)
    ticks, sched = _simulate(period, poses, 600)
    settled = ticks[100:]
    for t in settled:
        # The grid stays at arrival + offset of the undisturbed stream, within a quarter ms.
        assert abs(_wrap_to(t.wake_s - phase - OFFSET_S, period)) < 0.00025
    # No hunting: the steady corrections add up to (much) less than one millisecond.
    assert sum(abs(t.step_s) for t in settled) < 0.001
    assert sched.stats.skipped == 0


def _wrap_to(x: float, period: float) -> float:
    return (x + 0.5 * period) % period - 0.5 * period


def test_phase_lock_lets_go_when_poses_stop_and_the_loop_keeps_its_rate() -> None:
    period = 0.02
    poses = _stream(period, 0.007, 1.0)  # one second of poses, then nothing
    ticks, sched = _simulate(period, poses, 200)
    quiet = [t for t in ticks if t.wake_s > 1.0 + 3 * period + 0.001]
    assert len(quiet) > 100  # the loop kept ticking without poses
    assert all(t.step_s == 0.0 for t in quiet)
    gaps = [b.wake_s - a.wake_s for a, b in itertools.pairwise(quiet)]
    assert all(g == pytest.approx(period) for g in gaps)
    assert sched.stats.skipped == 0


@pytest.mark.parametrize("pose_hz", [25.0, 35.0, 47.0, 53.0, 75.0, 110.0])
def test_phase_lock_does_nothing_when_the_rates_do_not_match(pose_hz: float) -> None:
    # 50 Hz ticks: slower poses, or poses at no whole multiple of the loop rate, are not locked.
    ticks, sched = _simulate(0.02, _stream(1.0 / pose_hz, 0.003, 5.0), 200, start_s=0.0)
    assert all(t.step_s == 0.0 for t in ticks)
    assert sched.stats.slews == 0


def test_phase_lock_ignores_repeats_and_waits_for_enough_samples() -> None:
    lock = PhaseLock(0.02)
    for k in range(7):
        lock.observe(0.005 + 0.02 * k)
        lock.observe(0.005 + 0.02 * k)  # a second tick seeing the same pose
        lock.observe(math.nan)
    assert lock.pose_period_s() is None  # 7 < min_samples
    assert lock.correction(0.15, 0.14) == 0.0
    lock.observe(0.005 + 0.02 * 7)
    assert lock.pose_period_s() == pytest.approx(0.02)
    # Deadline 0.16 sits 5.3 ms before the next target (pose at 0.165 + offset): one step later.
    assert lock.correction(0.16, 0.146) == pytest.approx(0.001)
    # Deadline 0.148 is 2.7 ms after the target 0.1453: one step earlier.
    assert lock.correction(0.148, 0.146) == pytest.approx(-0.001)
    lock.reset()
    assert lock.pose_period_s() is None


def test_phase_lock_never_pulls_a_deadline_into_the_past() -> None:
    lock = PhaseLock(0.02)
    for k in range(10):
        lock.observe(0.02 * k)
    # Target 0.1803; the deadline 0.185 is due in 0.3 ms: the step stops at "now".
    step = lock.correction(0.185, 0.1847)
    assert step == pytest.approx(-0.0003)


def test_phase_lock_params_are_checked() -> None:
    with pytest.raises(ValueError):
        PhaseLockParams(max_step_fraction=0.2)
    with pytest.raises(ValueError):
        PhaseLockParams(gain=0.0)
    with pytest.raises(ValueError):
        PhaseLockParams(min_samples=20, window=16)
    with pytest.raises(ValueError):
        PhaseLock(0.0)


def test_phase_lock_is_a_documented_control_option_on_by_default() -> None:
    field = ControlConfig.model_fields["phase_lock"]
    assert ControlConfig().phase_lock is True
    assert field.description and "never waits for a pose" in field.description
    assert FixedRateLoop(50.0).phase_lock is None  # the loop itself only locks when asked
