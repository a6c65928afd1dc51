"""The hold's drift: the autopilot's position estimate against its own velocity estimate.

Synthetic pose streams with a known inconsistency (PX4 SIH: the velocity estimate 0.3-0.9 m/s
off for seconds while the position follows GPS), a consistent one, jumps, gaps and a reboot;
and when the hold may correct it (never where the safety filter or an obstacle matters).
"""

from __future__ import annotations

import math

import numpy as np
import pytest

from companion.ident import (
    EstimateDrift,
    ResponseModel,
    drift_correction,
    hold_position,
    obstacle_free,
)
from companion.types import Goal, VehicleState


def feed(
    drift: EstimateDrift, seconds: float, bias: tuple[float, float, float], *, t0: float = 0.0,
    rate_hz: float = 50.0, seed: int = 0, noise_m: float = 0.0,
    offset: tuple[float, float, float] = (0.0, 0.0, 0.0),
) -> float:  # fmt: skip
    """Poses of a vehicle circling at 0.5 m/s whose reported velocity misses ``bias``."""
    rng = np.random.default_rng(seed)
    n = int(seconds * rate_hz)
    t = t0
    for k in range(n + 1):
        t = t0 + k / rate_hz
        pos = np.array([math.cos(t), math.sin(t), -3.0]) * np.array([0.5, 0.5, 1.0])
        vel_true = np.array([-math.sin(t), math.cos(t), 0.0]) * 0.5
        pos = pos + np.array(offset) + np.array(bias) * (t - t0) + rng.normal(0.0, noise_m, 3)
        drift.observe(t, pos, vel_true)  # the position moves by bias beyond the velocity
    return t


def test_a_consistent_estimate_has_no_drift() -> None:
    d = EstimateDrift()
    feed(d, 3.0, (0.0, 0.0, 0.0))
    assert d.valid
    np.testing.assert_allclose(d.drift_ned_m_s, 0.0, atol=1e-3)


def test_the_drift_is_what_the_position_moves_beyond_the_velocity() -> None:
    d = EstimateDrift()
    feed(d, 3.0, (0.3, -0.6, 0.1), noise_m=0.005, seed=3)
    np.testing.assert_allclose(d.drift_ned_m_s, [0.3, -0.6, 0.1], atol=0.05)


def test_memory_is_the_window() -> None:
    d = EstimateDrift(window_s=0.5)
    t = feed(d, 5.0, (0.5, 0.0, 0.0))
    assert d.drift_ned_m_s[0] == pytest.approx(0.5, abs=0.01)
    # The estimator agrees again (same place, no jump): the old drift is gone a window later.
    feed(d, 0.6, (0.0, 0.0, 0.0), t0=t + 0.02, offset=(2.5, 0.0, 0.0))
    assert d.valid
    np.testing.assert_allclose(d.drift_ned_m_s, 0.0, atol=0.03)
    assert len(d._t) <= 0.5 * 50 + 2  # bounded: the poses of one window


def test_a_jump_a_gap_or_a_reboot_restarts_instead_of_reading_as_drift() -> None:
    d = EstimateDrift()
    t = feed(d, 2.0, (0.0, 0.0, 0.0))
    d.observe(t + 0.02, [5.0, 0.0, -3.0], [0.0, 0.0, 0.0])  # an estimator reset: 5 m at once
    assert not d.valid
    np.testing.assert_allclose(d.drift_ned_m_s, 0.0)
    t = feed(d, 2.0, (0.0, 0.0, 0.0), t0=t + 2.0)  # a 2 s gap in the poses
    assert d.valid
    d.observe(0.5, [0.0, 0.0, -3.0], [0.0, 0.0, 0.0])  # the sender's clock went back
    assert not d.valid
    d.observe(0.6, [math.nan, 0.0, 0.0], [0.0, 0.0, 0.0])  # nothing non-finite gets in
    d.observe(0.6, [0.0, 0.0, -3.0], [0.0, 0.0, 0.0])
    d.observe(0.6, [9.0, 0.0, -3.0], [0.0, 0.0, 0.0])  # a repeated stamp is ignored
    assert not d.valid


def test_bad_parameters_are_refused() -> None:
    with pytest.raises(ValueError, match="window_s"):
        EstimateDrift(window_s=0.0)


def drifting() -> EstimateDrift:
    d = EstimateDrift()
    feed(d, 2.0, (0.0, 0.9, 0.0))
    return d


def test_the_hold_takes_the_drift_off_only_where_nothing_safety_related_acts() -> None:
    kw = {"min_clearance_m": 2.0, "max_m_s": 1.0}
    d = drifting()
    free = drift_correction(d, "captured", frozenset(), math.inf, **kw)
    np.testing.assert_allclose(free, [0.0, 0.9, 0.0], atol=0.05)
    np.testing.assert_allclose(
        drift_correction(d, "navigate", frozenset({"speed", "yaw_rate"}), 5.0, **kw), free
    )
    for phase, limits, clearance in (
        ("captured", frozenset({"cbf"}), math.inf),  # the filter (zones, floor, fence) acts
        ("captured", frozenset({"accel"}), math.inf),  # the filter's acceleration clip acts
        ("escape", frozenset(), math.inf),
        ("goal_yield", frozenset(), math.inf),
        ("invalid_input", frozenset(), math.inf),
        ("captured", frozenset(), 1.5),  # an obstacle within 2 m
    ):
        out = drift_correction(d, phase, limits, clearance, **kw)
        np.testing.assert_array_equal(out, 0.0, err_msg=f"{phase} {limits} {clearance}")
    capped = drift_correction(d, "captured", frozenset(), math.inf, min_clearance_m=2.0,
                                   max_m_s=0.3)  # fmt: skip
    assert float(np.linalg.norm(capped)) == pytest.approx(0.3)
    np.testing.assert_array_equal(
        drift_correction(EstimateDrift(), "captured", frozenset(), math.inf, **kw), 0.0
    )


def test_a_holding_setpoint_lies_on_the_goal_at_most_the_offset_away() -> None:
    here = np.array([1.0, 2.0, -3.0])
    np.testing.assert_allclose(hold_position(here, [1.2, 2.1, -3.0], 0.5), [1.2, 2.1, -3.0])
    far = hold_position(here, [4.0, 6.0, -3.0], 0.5)  # 5 m away: 0.5 m toward it
    np.testing.assert_allclose(far, [1.3, 2.4, -3.0])


def test_obstacle_free_is_the_condition_of_both_corrections() -> None:
    assert obstacle_free("captured", frozenset({"speed"}), math.inf, 2.0)
    assert not obstacle_free("captured", frozenset({"cbf"}), math.inf, 2.0)
    assert not obstacle_free("escape", frozenset(), math.inf, 2.0)
    assert not obstacle_free("navigate", frozenset(), 2.0, 2.0)
    assert not obstacle_free("navigate", frozenset(), math.nan, 2.0)


def test_the_lead_uses_the_velocity_the_position_really_moves_at() -> None:
    model = ResponseModel.known(1.0, 0.0, tau_v_s=0.5)
    state = VehicleState(np.zeros(3), np.array([0.2, 0.0, 0.0]), 0.0)
    goal = Goal(np.array([5.0, 0.0, -3.0]), 0.0)
    np.testing.assert_allclose(model.lead_goal(goal, state).pos_ned_m, [4.8, 0.0, -3.0])
    # The estimate says 0.2 m/s north, the position moves 0.5 m/s east beyond it as well.
    led = model.lead_goal(goal, state, np.array([0.0, 0.5, 0.2]))
    np.testing.assert_allclose(led.pos_ned_m, [4.8, -0.5, -3.1])
