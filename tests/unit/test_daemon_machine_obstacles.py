"""The state machine never engages blind: stale obstacle data holds it in ``ready``."""

from __future__ import annotations

from dataclasses import replace

from companion.commands import State
from companion.daemon.machine import Machine, MachineParams, Memory, Observation, Setpoint

HEALTHY = Observation(
    now_s=0.0, detected=True, heartbeat_fresh=True, pose_fresh=True, on_ground=True,
    height_m=0.0, goal_distance_m=10.0,
)  # fmt: skip


def ready(engagement: str) -> tuple[Machine, Memory]:
    m = Machine(MachineParams(engagement=engagement))  # type: ignore[arg-type]
    mem = m.initial(0.0)
    for t in (0.02, 0.04):
        _, mem = m.step(mem, replace(HEALTHY, now_s=t))
    assert mem.state == State.READY
    return m, mem


def test_auto_engagement_waits_in_ready_until_the_obstacle_data_is_fresh() -> None:
    m, mem = ready("auto")
    notes: list[str] = []
    for k in range(100):
        d, mem = m.step(mem, replace(HEALTHY, now_s=0.06 + 0.02 * k, obstacles_fresh=False))
        notes += d.notes
        assert d.state == State.READY and d.setpoint == Setpoint.NEUTRAL and not d.actions
    assert notes == ["waiting for fresh obstacle data before engaging"]  # said once
    assert mem.reason == "waiting for fresh obstacle data"
    d, mem = m.step(mem, replace(HEALTHY, now_s=3.0))
    assert d.state == State.ENGAGING and mem.reason == ""


def test_a_pilot_switch_while_obstacles_are_stale_engages_once_they_are_fresh() -> None:
    m, mem = ready("wait")
    d, mem = m.step(mem, replace(HEALTHY, now_s=0.06, obstacles_fresh=False))
    d, mem = m.step(mem, replace(HEALTHY, now_s=0.08, obstacles_fresh=False, guided=True))
    assert d.state == State.READY and not d.actions  # consent given, but nothing to see yet
    d, mem = m.step(mem, replace(HEALTHY, now_s=0.10, guided=True))
    assert d.state == State.ENGAGING
