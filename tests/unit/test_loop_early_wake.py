"""Early wake of the fixed-rate loop: the pure start rule on a fake clock, the pose rule, config."""

from __future__ import annotations

import asyncio
import itertools
import math
import random
from dataclasses import dataclass
from pathlib import Path

import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from companion.config.mission import ControlConfig, mission_from_dict
from companion.errors import ConfigError
from companion.estimate import Estimate
from companion.loop import FixedRateLoop
from companion.timing import (
    LATE_POSE_WAIT_FRACTION,
    MAX_EARLY_FRACTION,
    DeadlineSchedule,
    EarlyWake,
    PhaseLock,
    PhaseLockParams,
    TickTiming,
)

PERIOD_S = 0.02
WINDOW_S = MAX_EARLY_FRACTION * PERIOD_S
EPS = 1e-12


@dataclass(frozen=True)
class _Run:
    index: int
    deadline_s: float
    start_s: float
    input_s: float | None
    """The newest input received by the start (what the tick computes with)."""


def _simulate(
    inputs_s: list[float],
    ticks: int,
    compute_s: float = 0.0004,
    lock: PhaseLock | None = None,
    early: EarlyWake | None = None,
) -> tuple[list[_Run], DeadlineSchedule]:
    """The loop on a fake clock: between ticks, inputs are fed in time order and the tick
    starts at the rule's start time, re-read after every input (as `FixedRateLoop` does)."""
    sched = DeadlineSchedule(PERIOD_S, 0.0)
    early = early or EarlyWake(PERIOD_S)
    pending = sorted(inputs_s)
    newest: float | None = None
    runs: list[_Run] = []
    for _ in range(ticks):
        deadline = sched.next_deadline_s
        start = early.start_s(deadline)
        while pending and pending[0] <= start:
            t = pending.pop(0)
            newest = t
            early.input_ready(t)
            start = early.start_s(deadline)
            if lock is not None:
                lock.observe(t)
        early.started(start)
        timing = sched.begin(start)
        runs.append(_Run(timing.index, timing.deadline_s, start, newest))
        end = start + compute_s
        sched.end(end)
        # Inputs that came during the tick are seen after it, before the next start.
        while pending and pending[0] <= end:
            t = pending.pop(0)
            newest = t
            early.input_ready(t)
            if lock is not None:
                lock.observe(t)
        if lock is not None:
            sched.slew(lock.correction(sched.next_deadline_s, end))
    return runs, sched


def _assert_safe(runs: list[_Run], early: EarlyWake) -> None:
    """The rule's promises: one tick per deadline, never before its window, never late, and
    never two ticks closer than (1 - fraction) of a period."""
    indices = [r.index for r in runs]
    assert len(set(indices)) == len(indices), "a deadline ran twice"
    for r in runs:
        assert r.start_s <= r.deadline_s + EPS, "a tick started after its deadline"
        assert r.start_s >= r.deadline_s - early.window_s - EPS, "a tick started before its window"
    for a, b in itertools.pairwise(runs):
        assert b.start_s - a.start_s >= early.period_s - early.window_s - EPS, "ticks too close"


def test_without_input_every_tick_starts_at_its_deadline() -> None:
    runs, sched = _simulate([], 50)
    assert [r.start_s for r in runs] == pytest.approx([k * PERIOD_S for k in range(50)])
    assert sched.stats.early == 0 and sched.stats.late_max_s == 0.0


def test_input_inside_the_window_starts_the_tick_at_once_and_is_recorded_as_early() -> None:
    # Poses 1 ms before every deadline from the second on.
    runs, sched = _simulate([k * PERIOD_S - 0.001 for k in range(1, 20)], 20)
    assert [r.start_s for r in runs[1:]] == pytest.approx(
        [k * PERIOD_S - 0.001 for k in range(1, 20)]
    )
    assert all(r.input_s == r.start_s for r in runs[1:])  # computed with the pose just in
    assert sched.stats.early == 19
    assert sched.stats.early_max_s == pytest.approx(0.001)
    assert sched.stats.late_max_s == 0.0  # an early tick is not late
    timing = TickTiming(3, 0.06, 0.059)
    assert timing.early_s == pytest.approx(0.001) and timing.late_s == 0.0


def test_input_just_before_the_window_starts_the_tick_at_the_opening() -> None:
    early = EarlyWake(PERIOD_S)
    lead = early.lead_s
    arrival = PERIOD_S - WINDOW_S - 0.5 * lead
    runs, _ = _simulate([arrival], 3, early=early)
    assert runs[1].start_s == pytest.approx(PERIOD_S - WINDOW_S)
    assert runs[1].input_s == arrival


def test_a_late_pose_of_the_previous_tick_does_not_start_the_next_one_early() -> None:
    # The tick at 0.02 ran just before its pose (0.0205); that pose must not start the tick
    # due at 0.04 at its window's opening: the tick waits for the on-time pose at 0.0395.
    runs, _ = _simulate([0.0205, 0.0395], 3)
    assert runs[1].start_s == pytest.approx(0.02) and runs[1].input_s is None
    assert runs[2].start_s == pytest.approx(0.0395) and runs[2].input_s == 0.0395


def test_a_burst_of_poses_gives_one_tick_per_deadline() -> None:
    burst = [0.0161 + 0.00001 * k for k in range(1000)]  # 1000 poses within 10 ms
    burst += [0.03 + 0.0001 * k for k in range(30)]
    runs, sched = _simulate(burst, 5)
    _assert_safe(runs, EarlyWake(PERIOD_S))
    assert [r.index for r in runs] == [0, 1, 2, 3, 4]
    assert sched.stats.skipped == 0 and sched.stats.ticks == 5


def test_when_poses_stop_the_loop_keeps_ticking_on_its_deadlines() -> None:
    poses = [k * PERIOD_S - 0.002 for k in range(1, 10)]  # then nothing
    runs, _ = _simulate(poses, 30)
    assert all(r.start_s < r.deadline_s for r in runs[1:10])
    assert [r.start_s for r in runs[10:]] == pytest.approx([r.deadline_s for r in runs[10:]])
    gaps = [b.start_s - a.start_s for a, b in itertools.pairwise(runs[10:])]
    assert gaps == pytest.approx([PERIOD_S] * len(gaps))


@settings(max_examples=200, deadline=None)
@given(
    st.lists(st.floats(0.0, 0.5, allow_nan=False), max_size=300),
    st.floats(0.0, 0.05),
    st.floats(0.01, MAX_EARLY_FRACTION),
)
def test_any_input_pattern_keeps_the_schedule_safe(
    inputs: list[float], compute_s: float, fraction: float
) -> None:
    early = EarlyWake(PERIOD_S, fraction)
    runs, _ = _simulate(inputs, 25, compute_s=compute_s, early=early)
    _assert_safe(runs, early)


@pytest.mark.parametrize("seed", [1, 2, 3])
def test_with_phase_lock_a_jittery_pose_stream_starts_nearly_every_tick_on_its_fresh_pose(
    seed: int,
) -> None:
    rng = random.Random(seed)
    early = EarlyWake(PERIOD_S)
    lock = PhaseLock(PERIOD_S, PhaseLockParams(offset_s=LATE_POSE_WAIT_FRACTION * WINDOW_S))
    # 50 Hz poses at an arbitrary phase, +-1 ms of jitter, 2 % lost.
    poses = [
        0.0137 + k * PERIOD_S + rng.uniform(-0.001, 0.001)
        for k in range(500)
        if rng.random() > 0.02
    ]
    runs, _ = _simulate(poses, 500, lock=lock, early=early)
    _assert_safe(runs, early)
    steady = [(r.start_s, r.input_s) for r in runs[100:] if r.input_s is not None]
    fresh = [s for s, i in steady if s - i <= early.lead_s + EPS]
    assert len(fresh) >= 0.95 * len(steady)


def test_early_wake_parameters_are_checked() -> None:
    with pytest.raises(ValueError):
        EarlyWake(PERIOD_S, 0.0)
    with pytest.raises(ValueError):
        EarlyWake(PERIOD_S, MAX_EARLY_FRACTION + 0.01)
    with pytest.raises(ValueError):
        EarlyWake(math.inf)
    with pytest.raises(ValueError):
        EarlyWake(PERIOD_S, lead_fraction=1.5)
    with pytest.raises(ValueError):
        FixedRateLoop(50.0, early_wake=EarlyWake(0.01))


# -- the asyncio loop ---------------------------------------------------------------------------


@pytest.mark.asyncio
async def test_input_ready_starts_the_waiting_tick_early_from_the_loop_task_only() -> None:
    loop = FixedRateLoop(50.0, early_wake=EarlyWake(PERIOD_S))
    stop = asyncio.Event()
    timings: list[TickTiming] = []
    aio = asyncio.get_running_loop()
    in_callback = False

    def tick(t: TickTiming) -> None:
        assert not in_callback, "a tick ran from input_ready"
        timings.append(t)
        if t.early_s > 0.0 or len(timings) >= 100:
            stop.set()
            return
        # Fresh input 2 ms before the next deadline (inside its 4 ms window).
        aio.call_at(t.deadline_s + PERIOD_S - 0.002, feed)

    def feed() -> None:
        nonlocal in_callback
        in_callback = True
        loop.input_ready()
        in_callback = False

    await asyncio.wait_for(loop.run(tick, stop), timeout=10.0)
    assert timings[-1].early_s > 0.0, "no tick ever started early"
    assert loop.stats.early >= 1
    for a, b in itertools.pairwise(timings):
        assert b.index > a.index
        assert b.wake_s - a.wake_s >= PERIOD_S - WINDOW_S - 1e-6
    assert all(t.early_s <= WINDOW_S + 1e-9 for t in timings)


@pytest.mark.asyncio
async def test_without_input_the_early_wake_loop_ticks_on_its_deadlines() -> None:
    loop = FixedRateLoop(200.0, early_wake=EarlyWake(0.005))
    stop = asyncio.Event()
    timings: list[TickTiming] = []

    def tick(t: TickTiming) -> None:
        timings.append(t)
        if len(timings) == 20:
            stop.set()

    await asyncio.wait_for(loop.run(tick, stop), timeout=5.0)
    # A loaded machine may miss a 5 ms deadline (the loop then skips it: the index jumps);
    # what this checks is that no tick ever started early without a pose to wake it.
    indices = [t.index for t in timings]
    assert indices[0] == 0 and all(b > a for a, b in itertools.pairwise(indices))
    assert all(t.early_s == 0.0 for t in timings) and loop.stats.early == 0


# -- the pose rule and the config --------------------------------------------------------------


def _est(pos_rx: float, pos_boot: float, att_rx: float, att_boot: float) -> Estimate:
    return Estimate(
        pose_rx_s=pos_rx, pose_time_boot_s=pos_boot,
        attitude_rx_s=att_rx, attitude_time_boot_s=att_boot,
    )  # fmt: skip


def test_a_pose_is_complete_once_both_halves_of_one_sample_are_newer_than_the_last_tick() -> None:
    skew = 0.01
    # The last tick used position and attitude received at 1.0 (sample 10.00 s).
    assert not _est(1.02, 10.02, 1.0, 10.0).pose_complete_since(1.0, 1.0, skew)  # attitude old
    assert _est(1.02, 10.02, 1.0201, 10.02).pose_complete_since(1.0, 1.0, skew)
    # A tick ran between the halves (attitude 1.02 in, position 1.02 not yet): the next
    # attitude and that position are both newer, but one period apart: not one pose.
    assert not _est(1.0202, 10.02, 1.04, 10.04).pose_complete_since(1.0, 1.02, skew)
    assert _est(1.0402, 10.04, 1.04, 10.04).pose_complete_since(1.0, 1.02, skew)
    assert not Estimate().pose_complete_since(-math.inf, -math.inf, skew)


def test_early_wake_is_a_documented_control_option_on_by_default() -> None:
    c = ControlConfig()
    assert c.early_wake is True and c.early_wake_window == MAX_EARLY_FRACTION
    described = ControlConfig.model_fields["early_wake"].description or ""
    assert "never twice per deadline" in described and "never later than the deadline" in described


@pytest.mark.parametrize("window", [0.0, 0.5, -0.1])
def test_an_early_wake_window_out_of_range_names_the_field(tmp_path: Path, window: float) -> None:
    data: dict[str, object] = {
        "connection": {"url": "udpin:127.0.0.1:14540"},
        "goals": [{"pos_ned_m": [1, 0, -2]}],
        "control": {"early_wake_window": window},
    }
    with pytest.raises(ConfigError) as info:
        mission_from_dict(data, "m.yaml", tmp_path)
    assert "control.early_wake_window" in dict(info.value.problems)
