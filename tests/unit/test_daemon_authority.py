"""The pilot outranks the daemon in every state; keep-in and pre-flight rules of the machine.

Modes are ArduCopter numbers here (the machine only compares them): STABILIZE 0, ALT_HOLD 2,
GUIDED 4, LOITER 5, RTL 6, LAND 9, BRAKE 17.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, replace

from hypothesis import given, settings
from hypothesis import strategies as st

from companion.commands import (
    Arm,
    AutopilotTraits,
    RequestStreams,
    SafeAction,
    SetMode,
    State,
    Takeoff,
)
from companion.daemon.machine import (
    ACK_GRACE_S,
    Decision,
    Machine,
    MachineParams,
    Memory,
    Observation,
    Setpoint,
)

STABILIZE, ALT_HOLD, GUIDED, LOITER, RTL, LAND, BRAKE = 0, 2, 4, 5, 6, 9, 17
ACTION_OF: dict[int, SafeAction] = {BRAKE: "hold", LAND: "land", RTL: "rtl"}
MODE_OF = {"guided": GUIDED, "hold": BRAKE, "land": LAND, "rtl": RTL}
ARDUCOPTER = AutopilotTraits(takeoff_by_command=True)


def seen(mode: int, now_s: float, **changes: object) -> Observation:
    """A healthy observation with the vehicle in ``mode`` (guided / action flags derived)."""
    base = Observation(
        now_s=now_s, detected=True, heartbeat_fresh=True, pose_fresh=True, armed=True,
        on_ground=False, height_m=3.0, goal_distance_m=10.0, mode=mode, mode_rx_s=now_s,
        guided=mode == GUIDED, action_mode=ACTION_OF.get(mode), autopilot=ARDUCOPTER,
    )  # fmt: skip
    return replace(base, **changes)  # type: ignore[arg-type]


class Pilot:
    """Drives a machine at 50 Hz with a vehicle whose mode the test sets."""

    def __init__(self, **params: object) -> None:
        traits = {k: params.pop(k) for k in ("prestream_s", "takeoff_by_command") if k in params}
        self.traits = replace(ARDUCOPTER, **traits)  # type: ignore[arg-type]
        defaults: dict[str, object] = {"engagement": "auto"}
        self.m = Machine(MachineParams(**(defaults | params)))  # type: ignore[arg-type]
        self.mem: Memory = self.m.initial(0.0)
        self.t = 0.0
        self.mode = STABILIZE
        self.ack_s = -math.inf
        self.notes: list[str] = []

    def tick(self, dt: float = 0.02, **changes: object) -> Decision:
        self.t += dt
        obs = seen(self.mode, self.t, mode_ack_s=self.ack_s, autopilot=self.traits)
        obs = replace(obs, **changes)  # type: ignore[arg-type]
        decision, self.mem = self.m.step(self.mem, obs)
        self.notes += decision.notes
        return decision

    def ticks(self, n: int, **changes: object) -> list[Decision]:
        return [self.tick(**changes) for _ in range(n)]

    def navigating(self) -> None:
        """Auto engagement of an airborne vehicle that obeys every mode command at once."""
        for _ in range(2000):
            d = self.tick()
            for a in d.actions:
                if isinstance(a, SetMode):
                    self.mode = MODE_OF[a.target]
            if d.state == State.NAVIGATING:
                return
        raise AssertionError(f"stuck in {self.mem.state}")


def commands(decisions: list[Decision]) -> list[object]:
    return [a for d in decisions for a in d.actions if not isinstance(a, RequestStreams)]


def quiet(decisions: list[Decision]) -> bool:
    """No command and no setpoint in any of them."""
    return not commands(decisions) and all(d.setpoint == Setpoint.NONE for d in decisions)


# -- failsafe -> pilot ------------------------------------------------------------------------


def test_a_pilot_taking_over_from_our_confirmed_hold_keeps_the_vehicle() -> None:
    p = Pilot()
    p.navigating()
    d = p.tick(pose_fresh=False)
    assert d.state == State.FAILSAFE and SetMode("hold") in d.actions
    p.mode = BRAKE
    assert not commands(p.ticks(60))  # confirmed by the heartbeat: nothing more to send
    p.mode = ALT_HOLD  # the pilot
    d = p.tick()
    assert d.state == State.YIELDED and not d.actions
    assert "after failsafe: pose stale" in p.mem.reason
    assert quiet(p.ticks(500))  # not even once the mode or the inputs change again
    assert quiet(p.ticks(50, pose_fresh=False, outside_geofence=True))


def test_a_pilot_who_switches_before_our_hold_lands_is_not_overridden() -> None:
    p = Pilot()
    p.navigating()
    p.tick(pose_fresh=False)  # hold sent, the vehicle has not switched yet
    p.mode = ALT_HOLD
    d = p.tick(dt=1.5)  # retry due, but the heartbeat shows a third mode
    assert d.state == State.YIELDED and not d.actions


def test_the_old_mode_after_an_accepted_ack_is_the_pilot_switching_back() -> None:
    p = Pilot()
    p.navigating()
    p.tick(pose_fresh=False)
    p.ack_s = p.t + 0.01  # ACCEPTED; the vehicle is still shown in GUIDED
    # A heartbeat inside the grace may have been sent before the ACK: wait, and send nothing.
    assert not commands(p.ticks(int(0.9 * ACK_GRACE_S / 0.02), mode_rx_s=p.t))
    d = p.tick(dt=ACK_GRACE_S)  # a heartbeat after the grace still shows GUIDED: the pilot
    assert d.state == State.YIELDED


def test_an_unconfirmed_hold_is_retried_while_the_vehicle_stays_where_it_was() -> None:
    p = Pilot()
    p.navigating()
    p.tick(pose_fresh=False)
    sent = commands([p.tick(dt=0.5, pose_fresh=False) for _ in range(6)])
    assert sent == [SetMode("hold")] * 3  # every retry_s, the mode still GUIDED, no ACK


def test_heartbeat_loss_then_a_pilot_mode_when_it_returns_is_not_overridden() -> None:
    p = Pilot()
    p.navigating()
    d = p.tick(heartbeat_fresh=False)
    assert SetMode("hold") in d.actions
    p.ticks(100, heartbeat_fresh=False)
    p.mode = LOITER  # what the first heartbeat after the outage shows
    assert p.tick().state == State.YIELDED


def test_a_long_outage_does_not_use_up_the_hold_commands_it_comes_back_to() -> None:
    # The link is down for 30 s (30 retries into the void), then the vehicle is heard again,
    # still in GUIDED: the hold is commanded again (no attempt was used without a heartbeat).
    p = Pilot()
    p.navigating()
    p.tick(heartbeat_fresh=False)
    p.ticks(1500, heartbeat_fresh=False)
    assert p.mem.state == State.FAILSAFE and p.mode == GUIDED
    sent = commands(p.ticks(100))  # 2 s with the heartbeat back
    assert sent and set(sent) == {SetMode("hold")}
    p.mode = BRAKE
    assert not commands(p.ticks(200))  # confirmed: nothing more


def test_hold_commands_with_a_fresh_heartbeat_stop_after_max_action_attempts() -> None:
    p = Pilot(max_action_attempts=3)
    p.navigating()
    sent = commands([p.tick(dt=1.0, pose_fresh=False) for _ in range(10)])
    assert sent == [SetMode("hold")] * 3


# -- arrived -> pilot -----------------------------------------------------------------------


def test_after_arrival_a_pilot_mode_ends_our_hand_over() -> None:
    p = Pilot(end_action="land")
    p.navigating()
    d = p.tick(goal_distance_m=0.05)
    assert d.state == State.ARRIVED and SetMode("land") in d.actions
    p.mode = LAND
    assert not commands(p.ticks(100))
    p.mode = LOITER
    assert p.tick().state == State.YIELDED
    assert quiet(p.ticks(300))


# -- engaging -> pilot ----------------------------------------------------------------------


def test_auto_engagement_stops_as_soon_as_the_pilot_picks_a_mode() -> None:
    p = Pilot()
    sent = []
    for _ in range(200):
        d = p.tick()
        sent += commands([d])
        if sent:
            break
    assert sent == [SetMode("guided")]
    p.mode = LOITER  # the pilot, before our GUIDED shows in a heartbeat
    d = p.tick()
    assert d.state == State.YIELDED
    assert quiet(p.ticks(600))  # the 10 s engage window passes without a retry


def test_a_mode_change_during_the_setpoint_prestream_stops_engagement() -> None:
    p = Pilot(takeoff_by_command=False, prestream_s=1.2)
    p.ticks(5)
    assert p.mem.state == State.ENGAGING
    p.mode = ALT_HOLD
    assert p.tick().state == State.YIELDED
    assert quiet(p.ticks(200))


def test_a_vehicle_already_in_guided_is_engaged_by_auto_without_a_mode_command() -> None:
    p = Pilot()
    p.mode = GUIDED  # airborne and armed (e.g. the daemon restarted in flight)
    decisions = p.ticks(200)
    assert p.mem.state == State.NAVIGATING
    assert not any(isinstance(a, SetMode) for a in commands(decisions))


# -- keep-in: minimum height ----------------------------------------------------------------


def test_below_the_minimum_height_by_the_margin_is_a_failsafe_while_navigating() -> None:
    p = Pilot(min_height_m=1.0, min_height_margin_m=0.3)
    p.navigating()
    assert p.tick(height_m=0.75).state == State.NAVIGATING  # inside the margin
    d = p.tick(height_m=0.65)
    assert d.state == State.FAILSAFE and SetMode("hold") in d.actions
    assert "below the minimum 1 m" in p.mem.reason


def test_the_minimum_height_does_not_apply_on_the_way_up() -> None:
    p = Pilot(min_height_m=1.0)
    p.mode = GUIDED
    decisions = p.ticks(50, armed=False, on_ground=True, height_m=0.0)
    assert all(d.state != State.FAILSAFE for d in decisions)


def test_the_minimum_height_failsafe_takes_its_configured_action() -> None:
    from companion.commands import FailsafeActions

    p = Pilot(min_height_m=1.0, failsafe=FailsafeActions(min_height="rtl"))
    p.navigating()
    assert SetMode("rtl") in p.tick(height_m=0.1).actions


# -- pre-flight check -----------------------------------------------------------------------


def test_nothing_engages_or_streams_until_the_preflight_check_passed() -> None:
    p = Pilot()
    assert quiet(p.ticks(100, preflight_done=False))
    assert p.mem.state == State.READY
    decisions = p.ticks(100, preflight_done=True, preflight_error="GUID_TIMEOUT is 3 s")
    assert quiet(decisions) and p.mem.state == State.READY
    refusals = [n for n in p.notes if n.startswith("refusing to engage")]
    assert refusals == ["refusing to engage: GUID_TIMEOUT is 3 s"]  # said once
    d = p.tick()
    assert d.state == State.ENGAGING and p.mem.reason == ""


# -- the property: after an unrequested mode, nothing is commanded ----------------------------

MODES = (STABILIZE, ALT_HOLD, GUIDED, LOITER, RTL, LAND, BRAKE)


@dataclass(frozen=True)
class Step:
    dt: float
    mode_change: int | None
    ack: bool
    healthy: bool
    heartbeat_fresh: bool
    near_goal: bool
    airborne: bool
    armed: bool
    zone: bool
    reengage: bool


def mostly(value: bool, one_in: int) -> st.SearchStrategy[bool]:
    """``value``, and its opposite about once in ``one_in`` draws."""
    return st.sampled_from((value,) * (one_in - 1) + (not value,))


steps = st.builds(
    Step,
    dt=st.sampled_from((0.02,) * 6 + (0.3, 1.1)),
    mode_change=st.one_of(*(st.none(),) * 12, st.sampled_from(MODES)),
    ack=mostly(False, 8),
    healthy=mostly(True, 12),
    heartbeat_fresh=mostly(True, 25),
    near_goal=mostly(False, 6),
    airborne=mostly(True, 10),
    armed=mostly(True, 10),
    zone=mostly(False, 30),
    reengage=mostly(False, 40),
)


@settings(max_examples=200, deadline=None, derandomize=True)  # deterministic: same cases every run
@given(
    engagement=st.sampled_from(("auto", "wait")),
    end_action=st.sampled_from(("hold", "land", "rtl")),
    obey=st.booleans(),
    sequence=st.lists(steps, min_size=20, max_size=200),
)
def test_after_an_unrequested_mode_the_daemon_sends_no_command_and_no_setpoint(
    engagement: str, end_action: str, obey: bool, sequence: list[Step]
) -> None:
    m = Machine(
        MachineParams(
            engagement=engagement,  # type: ignore[arg-type]
            end_action=end_action,  # type: ignore[arg-type]
            min_height_m=1.0,
        )
    )
    mem = m.initial(0.0)
    t, mode, ack_s, mode_rx_s = 0.0, STABILIZE, -math.inf, 0.0
    requested: set[int] = set()  # modes the daemon asked for since the operator's consent
    engaged = False  # the daemon started engaging (auto) or was handed control (wait)
    overridden = False
    last_seen = mode  # what the machine's previous observation showed
    for k, s in enumerate(sequence):
        t += s.dt
        if s.mode_change is not None:
            mode = s.mode_change
            mode_rx_s = t
        if s.ack:
            ack_s = t
        obs = seen(
            mode, t, mode_rx_s=mode_rx_s, mode_ack_s=ack_s, pose_fresh=s.healthy,
            heartbeat_fresh=s.heartbeat_fresh, goal_distance_m=0.05 if s.near_goal else 5.0,
            on_ground=not s.airborne, height_m=3.0 if s.airborne else 0.0, armed=s.armed,
            inside_zone="o1" if s.zone else None, reengage=s.reengage,
        )  # fmt: skip
        if engaged and mode != last_seen and mode not in requested:
            overridden = True
        last_seen = mode
        state_before = mem.state
        decision, mem = m.step(mem, obs)
        if state_before == State.READY and mem.state == State.ENGAGING:
            engaged = True
            requested.add(GUIDED)  # auto: what engagement aims at; wait: the pilot's consent
        idle = (State.CONNECTING, State.WAITING_FOR_POSITION, State.READY)
        if mem.state in idle and requested <= {GUIDED}:
            engaged = False  # back to waiting before anything was commanded
            requested = set()
        if s.reengage and mem.state == State.READY and state_before != State.READY:
            requested, engaged, overridden = set(), False, False  # the operator re-engaged
            continue
        if overridden:
            assert decision.setpoint == Setpoint.NONE, (k, decision)
            assert not any(isinstance(a, SetMode | Arm | Takeoff) for a in decision.actions)
        for a in decision.actions:
            if isinstance(a, SetMode):
                requested.add(MODE_OF[a.target])
                if obey:  # the vehicle switches and ACKs at once
                    mode, mode_rx_s, ack_s = MODE_OF[a.target], t, t + 0.001
