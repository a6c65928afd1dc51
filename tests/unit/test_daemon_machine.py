"""The pure state machine: engagement, mission progress, failsafes, override, re-engage."""

from __future__ import annotations

from dataclasses import replace

import pytest

from companion.commands import (
    Arm,
    AutopilotTraits,
    FailsafeActions,
    RequestStreams,
    SetMode,
    State,
    Takeoff,
)
from companion.daemon.machine import Machine, MachineParams, Memory, Observation, Setpoint

HEALTHY = Observation(
    now_s=0.0, detected=True, heartbeat_fresh=True, pose_fresh=True, armed=False,
    on_ground=True, height_m=0.0, goal_distance_m=10.0,
)  # fmt: skip


class Run:
    """Drives a machine tick by tick at 50 Hz."""

    def __init__(self, **params: object) -> None:
        # The autopilot's traits come with each observation, the rest is the machine's.
        traits = {k: params.pop(k) for k in ("prestream_s", "takeoff_by_command") if k in params}
        self.traits = AutopilotTraits(**traits)  # type: ignore[arg-type]
        self.m = Machine(MachineParams(**params))  # type: ignore[arg-type]
        self.mem: Memory = self.m.initial(0.0)
        self.t = 0.0
        self.notes: list[str] = []

    def tick(self, obs: Observation = HEALTHY, dt: float = 0.02, **changes: object):  # type: ignore[no-untyped-def]
        self.t += dt
        obs = replace(obs, now_s=self.t, autopilot=self.traits)
        decision, self.mem = self.m.step(self.mem, replace(obs, **changes))  # type: ignore[arg-type]
        self.notes += decision.notes
        return decision

    def until(self, state: State, limit: int = 5000, **changes: object):  # type: ignore[no-untyped-def]
        for _ in range(limit):
            d = self.tick(**changes)
            if d.state == state:
                return d
        raise AssertionError(f"never reached {state}, stuck in {self.mem.state}")


def to_ready(r: Run, **changes: object) -> None:
    assert r.tick(detected=False, heartbeat_fresh=False).state == State.CONNECTING
    d = r.tick(pose_fresh=False, **changes)
    assert d.state == State.WAITING_FOR_POSITION and RequestStreams() in d.actions
    assert r.tick(**changes).state == State.READY


def fly_auto_px4(r: Run) -> None:
    """Engage PX4-style: prestream, OFFBOARD, arm, climb; ends navigating."""
    to_ready(r)
    d = r.tick()
    assert d.state == State.ENGAGING and d.setpoint == Setpoint.NEUTRAL
    d = r.until(State.ENGAGING)
    sent = []
    for _ in range(200):
        d = r.tick()
        sent += d.actions
        if SetMode("guided") in d.actions:
            break
    assert r.t >= 1.2, "OFFBOARD must be asked only after the setpoint prestream"
    d = r.tick(guided=True)
    assert Arm() in d.actions
    d = r.tick(guided=True, armed=True)
    assert d.setpoint == Setpoint.CLIMB
    r.until(State.NAVIGATING, guided=True, armed=True, on_ground=False, height_m=2.4)


def test_auto_px4_streams_then_sets_offboard_arms_climbs_and_navigates() -> None:
    r = Run(engagement="auto", takeoff_height_m=2.5, prestream_s=1.2)
    fly_auto_px4(r)
    d = r.tick(guided=True, armed=True, on_ground=False, height_m=2.5)
    assert d.setpoint == Setpoint.CONTROL


def test_auto_ardupilot_takes_off_by_command_without_setpoints() -> None:
    r = Run(engagement="auto", takeoff_by_command=True, prestream_s=0.0, takeoff_height_m=5.0)
    to_ready(r)
    r.tick()
    d = r.tick()
    assert SetMode("guided") in d.actions
    r.tick(guided=True)
    d = r.tick(guided=True, armed=True)
    assert Takeoff(5.0) in d.actions and d.setpoint == Setpoint.NONE
    d = r.tick(guided=True, armed=True, on_ground=False, height_m=2.0)
    assert d.setpoint == Setpoint.NONE and d.state == State.ENGAGING
    r.until(State.NAVIGATING, guided=True, armed=True, on_ground=False, height_m=4.8)


def test_wait_engagement_streams_neutral_and_moves_only_after_the_pilot_switches() -> None:
    r = Run(engagement="wait")
    to_ready(r)
    for _ in range(500):
        d = r.tick()
        assert d.state == State.READY and d.setpoint == Setpoint.NEUTRAL and not d.actions
    d = r.tick(guided=True)
    assert d.state == State.ENGAGING and Arm() in d.actions


def test_wait_engagement_does_not_grab_a_vehicle_already_in_guided() -> None:
    r = Run(engagement="wait")
    to_ready(r, guided=True)
    for _ in range(100):
        assert r.tick(guided=True).state == State.READY
    r.tick(guided=False)
    assert r.tick(guided=True).state == State.ENGAGING


FLYING = replace(HEALTHY, guided=True, armed=True, on_ground=False, height_m=5.0)


def navigating(**params: object) -> Run:
    r = Run(engagement="auto", **params)
    fly_auto_px4(r)
    return r


def test_pilot_override_yields_at_once_and_never_reengages_alone() -> None:
    r = navigating()
    d = r.tick(FLYING, guided=False)
    assert d.state == State.YIELDED and d.setpoint == Setpoint.NONE and not d.actions
    for _ in range(500):
        d = r.tick(FLYING)  # even back in OFFBOARD: no command
        assert d.state == State.YIELDED and d.setpoint == Setpoint.NONE and not d.actions


@pytest.mark.parametrize(
    ("changes", "reason", "action"),
    [
        ({"pose_fresh": False}, "pose stale", "land"),
        ({"heartbeat_fresh": False}, "heartbeat lost", "hold"),
        ({"command_finite": False}, "not finite", "hold"),
        ({"inside_zone": "sphere-2"}, "sphere-2", "hold"),
        ({"outside_geofence": True}, "geofence", "rtl"),
        ({"overrun_streak": 5}, "overran", "hold"),
        ({"obstacles_fresh": False}, "obstacle data stale", "hold"),
    ],
)
def test_each_failsafe_commands_its_action_and_says_why(
    changes: dict[str, object], reason: str, action: str
) -> None:
    r = navigating(failsafe=FailsafeActions(pose_stale="land"))
    d = r.tick(FLYING, **changes)
    assert d.state == State.FAILSAFE and d.setpoint == Setpoint.NONE
    assert SetMode(action) in d.actions  # type: ignore[arg-type]
    assert any(reason in n for n in d.notes)


def test_failsafe_retries_its_action_until_confirmed_then_stays() -> None:
    r = navigating()
    r.tick(FLYING, pose_fresh=False)
    retries = sum(
        SetMode("hold") in r.tick(FLYING, pose_fresh=False, dt=0.5).actions for _ in range(4)
    )
    assert retries == 2  # every retry_s = 1 s
    for _ in range(200):
        d = r.tick(FLYING, guided=False, action_mode="hold")
        assert d.state == State.FAILSAFE and not d.actions and d.setpoint == Setpoint.NONE
    # Link and pose back: still failsafe until an operator asks.
    for _ in range(200):
        assert r.tick(FLYING).state == State.FAILSAFE


def test_operator_reengage_leaves_failsafe_only_when_healthy() -> None:
    r = navigating()
    r.tick(FLYING, pose_fresh=False)
    d = r.tick(FLYING, pose_fresh=False, reengage=True)
    assert d.state == State.FAILSAFE and any("refused" in n for n in d.notes)
    d = r.tick(FLYING, action_mode="hold", guided=False, reengage=True)
    assert d.state == State.READY


def test_goals_advance_in_order_and_the_last_one_holds() -> None:
    r = navigating(goal_count=3, tolerances_m=(0.5, 0.5, 0.2))
    assert r.tick(FLYING, goal_distance_m=0.4).goal_index == 1
    assert r.tick(FLYING, goal_distance_m=3.0).goal_index == 1
    assert r.tick(FLYING, goal_distance_m=0.4).goal_index == 2
    assert r.tick(FLYING, goal_distance_m=0.3).state == State.NAVIGATING
    d = r.tick(FLYING, goal_distance_m=0.1)
    assert d.state == State.HOLDING and d.setpoint == Setpoint.CONTROL
    assert any("arrived" in n for n in r.notes)


def test_end_action_land_hands_over_and_stops_streaming() -> None:
    r = navigating(end_action="land")
    d = r.tick(FLYING, goal_distance_m=0.1)
    assert d.state == State.ARRIVED and SetMode("land") in d.actions and d.setpoint == Setpoint.NONE
    d = r.tick(FLYING, guided=False, action_mode="land")
    assert d.state == State.ARRIVED and not d.actions  # our own hand-over is not an override


def test_engagement_refused_by_the_autopilot_ends_in_failsafe_without_action() -> None:
    r = Run(engagement="auto", engage_timeout_s=2.0)
    to_ready(r)
    d = r.until(State.FAILSAFE)
    assert not any(isinstance(a, SetMode) and a.target != "guided" for a in d.actions)
    assert any("did not enter the guided mode" in n for n in r.notes)


def test_losing_the_pose_before_engagement_just_waits_again() -> None:
    r = Run(engagement="wait")
    to_ready(r)
    assert r.tick(pose_fresh=False).state == State.WAITING_FOR_POSITION
    assert r.tick(heartbeat_fresh=False).state == State.CONNECTING


def test_stop_commands_the_stop_action_only_while_in_control() -> None:
    r = Run(engagement="wait", stop_action="land")
    to_ready(r)
    assert r.m.stop_actions(r.mem) == ()
    r2 = navigating(stop_action="land")
    assert r2.m.stop_actions(r2.mem) == (SetMode("land"),)
    r2.tick(FLYING, guided=False)
    assert r2.m.stop_actions(r2.mem) == ()  # yielded: the pilot has it


def test_every_state_change_is_logged() -> None:
    r = navigating()
    changes = [n for n in r.notes if n.startswith("state ")]
    assert changes[:4] == [
        "state connecting -> waiting_for_position",
        "state waiting_for_position -> ready",
        "state ready -> engaging",
        "state engaging -> navigating",
    ]
