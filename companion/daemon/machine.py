"""The daemon's state machine: engagement, mission progress, failsafes, pilot override.

State / inputs / outputs / parameters:
    memory:  `Memory`, a frozen value (state, engage step, goal index, retry stamps, ...)
    inputs:  `Observation`, what the app measured this tick (freshness, mode, distances, ...)
    outputs: `Decision`: the new state, which setpoint the tick sends (none / neutral / control /
             climb), the vehicle commands to send now, and log lines saying why
    params:  `MachineParams`

States (logged by name): connecting, waiting_for_position, ready, engaging, navigating,
arrived, holding, failsafe, yielded. Rules that make it safe:

* Setpoints are named by the decision and sent by the tick only; states that do not command the
  vehicle send nothing (the autopilot's setpoint-loss failsafe takes over if we stall).
* The pilot outranks the daemon in every state. Once the vehicle is in a mode the daemon did not
  command, the decision sends no mode, arm, takeoff or setpoint from that tick on and the state
  is ``yielded``; the daemon never re-engages by itself. Mode changes arrive in the 1 Hz
  heartbeat, so a command is judged against the mode it leaves (`Memory.cmd_from_mode`): the
  heartbeat showing our target confirms it; one showing a third mode is the pilot (or the
  autopilot's own failsafe); one showing the old mode again after ours was confirmed, or after
  the autopilot ACCEPTED our command (later than `ACK_GRACE_S` after the ACK, so a heartbeat
  overtaken by it is not mistaken), is the pilot switching back. This holds while engaging
  (from the first tick: a pilot who picks a mode during the setpoint prestream stops it), while
  navigating and holding, in failsafe (a pilot who takes over from our hold keeps the vehicle)
  and after arrival.
* A failsafe commands its configured action (hold / land / rtl as an autopilot mode, so the
  vehicle is safe without us) and stays in ``failsafe`` until an operator re-engages.
* While navigating or holding, a vehicle more than ``min_height_margin_m`` below
  ``min_height_m`` is the ``min_height`` failsafe.
* Nothing engages before the pre-flight check (the setpoint-loss parameters, read by the app)
  passed: ``ready`` streams nothing while it runs or after it failed.
* ``ready`` does not engage while the obstacle source is stale (a required track source
  silent): the vehicle never takes off blind.
* ``failsafe`` and ``yielded`` leave only on an operator's re-engage request with a healthy link
  and a fresh pose (SIGUSR1 to the daemon, or a restart); then the engagement starts over.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field, replace
from enum import StrEnum
from typing import Literal

from companion.commands import (
    Action,
    Arm,
    AutopilotTraits,
    FailsafeActions,
    RequestStreams,
    SafeAction,
    SetMode,
    State,
    Takeoff,
)

Engagement = Literal["wait", "auto"]


class Step(StrEnum):
    """Sub-steps of ``engaging``."""

    PRESTREAM = "prestream"
    SET_MODE = "set_mode"
    ARM = "arm"
    TAKEOFF = "takeoff"


class Setpoint(StrEnum):
    """What the tick sends this period."""

    NONE = "none"
    NEUTRAL = "neutral"
    CONTROL = "control"
    CLIMB = "climb"














@dataclass(frozen=True, slots=True)
class MachineParams:
    """Parameters of the state machine.

    Attributes:
        engagement: ``wait`` for the pilot's mode switch, or ``auto`` (set mode, arm, take off).
        goal_count: Number of goals in the mission (>= 1).
        tolerances_m: Arrival tolerance per goal (the last one repeats).
        end_action: After the last goal: ``hold`` (station keeping with the controller, the
            daemon keeps commanding), ``land`` or ``rtl`` (handed to the autopilot).
        failsafe: Action per failsafe.
        stop_action: Safe action commanded on a clean stop while the daemon commands the vehicle.
        takeoff_height_m: Height above home to take off to when engaging on the ground.
        takeoff_tolerance_m: How close to the takeoff height counts as done.
        retry_s: Period of command retries until the vehicle confirms.
        engage_timeout_s: Longest wait for each engage step before giving up.
        takeoff_timeout_s: Longest takeoff.
        overrun_streak_limit: Consecutive loop overruns that trigger the overrun failsafe.
        max_action_attempts: Retries of a failsafe / end-action mode command while the
            autopilot's heartbeat is fresh (those sent without it are not counted).
        stream_request_s: Period of stream requests while waiting for a position.
        min_height_m: Lowest height above home while navigating or holding (None: no limit).
        min_height_margin_m: How far below ``min_height_m`` the failsafe fires.
    """

    engagement: Engagement = "auto"
    goal_count: int = 1
    tolerances_m: tuple[float, ...] = (0.2,)
    end_action: SafeAction = "hold"
    failsafe: FailsafeActions = field(default_factory=FailsafeActions)
    stop_action: SafeAction = "hold"
    takeoff_height_m: float = 2.5
    takeoff_tolerance_m: float = 0.3
    retry_s: float = 1.0
    engage_timeout_s: float = 10.0
    takeoff_timeout_s: float = 30.0
    overrun_streak_limit: int = 5
    max_action_attempts: int = 10
    stream_request_s: float = 2.0
    min_height_m: float | None = None
    min_height_margin_m: float = 0.5


@dataclass(frozen=True, slots=True)
class Observation:
    """What the app measured at this tick.

    Attributes:
        now_s: Monotonic time of the tick.
        detected: An autopilot heartbeat picked the vehicle.
        autopilot: Its traits (the prestream and take-off of its flavour; defaults until it is
            detected).
        heartbeat_fresh: The autopilot heartbeat is younger than its timeout.
        pose_fresh: Position and attitude are younger than the pose timeout.
        pose_age_s: Age of the older of the two (for the log line), inf if never received.
        goals_ready: Every goal is resolvable (geodetic goals need the vehicle's origin).
        guided: The autopilot is in the mode that follows our setpoints.
        action_mode: The safe action whose mode the autopilot is in, if any.
        mode: The autopilot's mode number from its last heartbeat (None: not known).
        mode_rx_s: Receive time of that heartbeat.
        mode_ack_s: Receive time of the last ACCEPTED mode-change ACK addressed to us.
        preflight_done: The pre-flight check of the vehicle's parameters has finished.
        preflight_error: Why it failed ('' if it passed or is still running).
        armed: The vehicle is armed.
        on_ground: The vehicle is landed.
        height_m: Height above home (nan without pose).
        goal_distance_m: Distance to the current goal (nan without pose).
        command_finite: The controller's command is finite (True when none was computed).
        obstacles_fresh: The obstacle source is healthy.
        inside_zone: Id of an obstacle whose safety sphere contains the vehicle, or None.
        outside_geofence: The vehicle is outside the geofence.
        overrun_streak: Consecutive loop overruns so far.
        reengage: An operator asked to re-engage (consumed by the app after this tick).
    """

    now_s: float
    detected: bool = False
    autopilot: AutopilotTraits = field(default_factory=AutopilotTraits)
    heartbeat_fresh: bool = False
    pose_fresh: bool = False
    pose_age_s: float = math.inf
    goals_ready: bool = True
    guided: bool = False
    action_mode: SafeAction | None = None
    mode: int | None = None
    mode_rx_s: float = -math.inf
    mode_ack_s: float = -math.inf
    preflight_done: bool = True
    preflight_error: str = ""
    armed: bool = False
    on_ground: bool = False
    height_m: float = math.nan
    goal_distance_m: float = math.nan
    command_finite: bool = True
    obstacles_fresh: bool = True
    inside_zone: str | None = None
    outside_geofence: bool = False
    overrun_streak: int = 0
    reengage: bool = False


@dataclass(frozen=True, slots=True)
class Memory:
    """The machine's state between ticks."""

    state: State = State.CONNECTING
    since_s: float = 0.0
    step: Step = Step.PRESTREAM
    step_since_s: float = 0.0
    last_command_s: float = -math.inf
    attempts: int = 0
    goal_index: int = 0
    guided_confirmed: bool = False
    seen_not_guided: bool = False
    action: SafeAction | None = None
    reason: str = ""
    cmd_from_mode: int | None = None
    """The mode the vehicle was in when the current mode command (or engagement) began."""
    cmd_sent_s: float = -math.inf
    """When the current mode command was first sent (-inf: not yet)."""
    cmd_confirmed: bool = False
    """A heartbeat showed the current mode command's target."""

    @property
    def commanding(self) -> bool:
        """True while the daemon is in control of the vehicle (a stop must hand it over)."""
        if self.state in (State.NAVIGATING, State.HOLDING):
            return True
        return self.state == State.ENGAGING and self.guided_confirmed


@dataclass(frozen=True, slots=True)
class Decision:
    """What the tick does.

    Attributes:
        state: The state after this tick.
        setpoint: Which setpoint to send this tick.
        actions: Vehicle commands to send now.
        notes: Log lines (state changes and their reasons).
        goal_index: The current goal.
    """

    state: State
    setpoint: Setpoint
    actions: tuple[Action, ...] = ()
    notes: tuple[str, ...] = ()
    goal_index: int = 0


_WAITING_FOR_OBSTACLES = "waiting for fresh obstacle data"
ACK_GRACE_S = 0.5
"""A heartbeat received this soon after the ACK of our mode command may have been sent before it."""

ModeOwner = Literal["ours", "pending", "pilot"]


class Machine:
    """The pure state machine; `step` is the whole behaviour."""

    def __init__(self, params: MachineParams) -> None:
        if params.goal_count < 1:
            raise ValueError("a mission needs at least one goal")
        self.params = params

    def initial(self, now_s: float) -> Memory:
        """Memory at start-up."""
        return Memory(since_s=now_s, step_since_s=now_s)

    def stop_actions(self, mem: Memory) -> tuple[Action, ...]:
        """Commands to send on a clean stop: the stop action if we command the vehicle."""
        return (SetMode(self.params.stop_action),) if mem.commanding else ()

    # -- helpers ------------------------------------------------------------------------------

    @staticmethod
    def _goto(mem: Memory, state: State, now_s: float, **changes: object) -> Memory:
        return replace(mem, state=state, since_s=now_s, **changes)  # type: ignore[arg-type]

    @classmethod
    def _hand_over(
        cls, mem: Memory, obs: Observation, state: State, action: SafeAction | None, **more: object
    ) -> Memory:
        """Enter ``state``, whose mode command (``action``) is judged against the mode now."""
        return cls._goto(
            mem,
            state,
            obs.now_s,
            action=action,
            attempts=0,
            last_command_s=-math.inf,
            cmd_from_mode=obs.mode,
            cmd_sent_s=-math.inf,
            cmd_confirmed=False,
            **more,
        )

    def _retry_due(self, mem: Memory, now_s: float) -> bool:
        return now_s - mem.last_command_s >= self.params.retry_s

    @staticmethod
    def _mode_owner(mem: Memory, obs: Observation, target_here: bool) -> ModeOwner:
        """Whose mode the vehicle is in, judged against the mode our command leaves.

        ``ours``: the heartbeat shows our target. ``pilot``: it shows a third mode, or the mode
        we left after ours was confirmed or ACCEPTED (see the module docstring). ``pending``:
        still the mode we left (or no mode known yet), our command not taken.
        """
        if target_here:
            return "ours"
        if obs.mode is None or mem.cmd_from_mode is None:
            return "pending"
        if obs.mode != mem.cmd_from_mode:
            return "pilot"
        if mem.cmd_confirmed:
            return "pilot"
        if Machine._ack_since_sent(mem, obs) and obs.mode_rx_s > obs.mode_ack_s + ACK_GRACE_S:
            return "pilot"
        return "pending"

    @staticmethod
    def _ack_since_sent(mem: Memory, obs: Observation) -> bool:
        """The autopilot ACCEPTED a mode command after we first sent the current one."""
        return math.isfinite(mem.cmd_sent_s) and obs.mode_ack_s >= mem.cmd_sent_s

    def _failsafe(
        self, mem: Memory, obs: Observation, action: SafeAction | None, reason: str
    ) -> tuple[Decision, Memory]:
        mem = self._hand_over(mem, obs, State.FAILSAFE, action, reason=reason)
        note = f"failsafe: {reason} -> " + (f"commanding {action}" if action else "no action")
        decision, mem = self._in_failsafe(mem, obs)
        return replace(decision, notes=(note, *decision.notes)), mem

    def _check_failsafes(self, obs: Observation) -> tuple[SafeAction, str] | None:
        fs = self.params.failsafe
        if not obs.heartbeat_fresh:
            return fs.heartbeat_lost, "autopilot heartbeat lost"
        if not obs.pose_fresh:
            return fs.pose_stale, f"pose stale ({obs.pose_age_s:.2f} s old)"
        if not obs.command_finite:
            return fs.command_invalid, "controller output not finite"
        if not obs.obstacles_fresh:
            return fs.obstacles_stale, "obstacle data stale"
        if obs.inside_zone is not None:
            return fs.safety_zone, f"vehicle inside the safety zone of {obs.inside_zone}"
        if obs.outside_geofence:
            return fs.geofence, "geofence left"
        if obs.overrun_streak >= self.params.overrun_streak_limit:
            return fs.overrun, f"control loop overran {obs.overrun_streak} ticks in a row"
        return None

    # -- the machine --------------------------------------------------------------------------

    def step(self, mem: Memory, obs: Observation) -> tuple[Decision, Memory]:
        """Advance one tick: return what to do and the next memory."""
        handler = {
            State.CONNECTING: self._connecting,
            State.WAITING_FOR_POSITION: self._waiting,
            State.READY: self._ready,
            State.ENGAGING: self._engaging,
            State.NAVIGATING: self._navigating,
            State.HOLDING: self._navigating,
            State.ARRIVED: self._arrived,
            State.FAILSAFE: self._in_failsafe,
            State.YIELDED: self._yielded,
        }[mem.state]
        before = mem.state
        decision, new = handler(mem, obs)
        if new.state != before:
            change = f"state {before.value} -> {new.state.value}"
            decision = replace(decision, notes=(*decision.notes, change))
        return replace(decision, goal_index=new.goal_index), new

    def _connecting(self, mem: Memory, obs: Observation) -> tuple[Decision, Memory]:
        if obs.detected and obs.heartbeat_fresh:
            mem = self._goto(mem, State.WAITING_FOR_POSITION, obs.now_s, last_command_s=obs.now_s)
            return Decision(mem.state, Setpoint.NONE, (RequestStreams(),)), mem
        return Decision(mem.state, Setpoint.NONE), mem

    def _waiting(self, mem: Memory, obs: Observation) -> tuple[Decision, Memory]:
        if not obs.heartbeat_fresh:
            mem = self._goto(mem, State.CONNECTING, obs.now_s)
            return Decision(mem.state, Setpoint.NONE, notes=("autopilot heartbeat lost",)), mem
        if obs.pose_fresh and obs.goals_ready:
            mem = self._goto(mem, State.READY, obs.now_s, seen_not_guided=not obs.guided)
            checked = obs.preflight_done and not obs.preflight_error
            return Decision(mem.state, Setpoint.NEUTRAL if checked else Setpoint.NONE), mem
        actions: tuple[Action, ...] = ()
        if obs.now_s - mem.last_command_s >= self.params.stream_request_s:
            actions = (RequestStreams(),)
            mem = replace(mem, last_command_s=obs.now_s)
        return Decision(mem.state, Setpoint.NONE, actions), mem

    def _ready(self, mem: Memory, obs: Observation) -> tuple[Decision, Memory]:
        if not obs.heartbeat_fresh:
            mem = self._goto(mem, State.CONNECTING, obs.now_s)
            return Decision(mem.state, Setpoint.NONE, notes=("autopilot heartbeat lost",)), mem
        if not obs.pose_fresh:
            mem = self._goto(mem, State.WAITING_FOR_POSITION, obs.now_s, last_command_s=-math.inf)
            return Decision(mem.state, Setpoint.NONE, notes=("pose stale",)), mem
        if not obs.obstacles_fresh:
            # Never take off blind: a required obstacle source is silent. Wait (the pilot's
            # switch to the guided mode is remembered and honoured once the data flows).
            if not obs.guided:
                mem = replace(mem, seen_not_guided=True)
            first = mem.reason != _WAITING_FOR_OBSTACLES
            mem = replace(mem, reason=_WAITING_FOR_OBSTACLES)
            notes = (f"{_WAITING_FOR_OBSTACLES} before engaging",) if first else ()
            return Decision(mem.state, Setpoint.NEUTRAL, notes=notes), mem
        if mem.reason == _WAITING_FOR_OBSTACLES:
            mem = replace(mem, reason="")
        if not obs.preflight_done or obs.preflight_error:
            # No stream either: PX4 then refuses a pilot's switch to OFFBOARD by itself.
            if not obs.guided:
                mem = replace(mem, seen_not_guided=True)
            refused = f"refusing to engage: {obs.preflight_error}" if obs.preflight_error else ""
            notes = (refused,) if refused and mem.reason != refused else ()
            return Decision(mem.state, Setpoint.NONE, notes=notes), replace(mem, reason=refused)
        if mem.reason.startswith("refusing to engage"):
            mem = replace(mem, reason="")
        if self.params.engagement == "auto":
            mem = self._goto(
                mem,
                State.ENGAGING,
                obs.now_s,
                step=Step.PRESTREAM,
                step_since_s=obs.now_s,
                guided_confirmed=False,
                last_command_s=-math.inf,
                attempts=0,
                cmd_from_mode=obs.mode,
                cmd_sent_s=-math.inf,
                cmd_confirmed=False,
            )
            return Decision(mem.state, Setpoint.NEUTRAL, notes=("engaging (auto)",)), mem
        if not obs.guided:
            mem = replace(mem, seen_not_guided=True)
        elif mem.seen_not_guided:
            # The pilot switched to the guided mode: that is the consent to fly the mission.
            mem = self._goto(
                mem,
                State.ENGAGING,
                obs.now_s,
                step=Step.ARM,
                step_since_s=obs.now_s,
                guided_confirmed=True,
                last_command_s=-math.inf,
                attempts=0,
                cmd_from_mode=obs.mode,
                cmd_confirmed=True,
            )
            return self._engaging(mem, replace(obs, reengage=False))
        return Decision(mem.state, Setpoint.NEUTRAL), mem

    def _engaging(self, mem: Memory, obs: Observation) -> tuple[Decision, Memory]:
        p = self.params
        if not mem.guided_confirmed:
            if mem.cmd_from_mode is None and obs.mode is not None:
                mem = replace(mem, cmd_from_mode=obs.mode)  # the first mode we know of
            # The guided mode is what engagement aims at; any other change is not ours.
            owner = self._mode_owner(mem, obs, obs.guided)
            if owner == "pilot":
                return self._yield(mem, obs, "during engagement")
            if owner == "ours" and not mem.cmd_confirmed:
                mem = replace(mem, cmd_confirmed=True)  # leaving it again is not ours
            lost = (
                "autopilot heartbeat lost"
                if not obs.heartbeat_fresh
                else "pose stale"
                if not obs.pose_fresh
                else ""
            )
            if lost and math.isfinite(mem.cmd_sent_s):
                # Our mode command is out and may have been taken: starting over by ourselves
                # could override a pilot we cannot see. An operator re-engages.
                return self._failsafe(mem, obs, None, f"{lost} while engaging")
            # Nothing commanded yet: losing inputs just sends us back to waiting.
            if not obs.heartbeat_fresh:
                mem = self._goto(mem, State.CONNECTING, obs.now_s)
                return Decision(mem.state, Setpoint.NONE, notes=(lost,)), mem
            if not obs.pose_fresh:
                mem = self._goto(
                    mem, State.WAITING_FOR_POSITION, obs.now_s, last_command_s=-math.inf
                )
                return Decision(mem.state, Setpoint.NONE, notes=(lost,)), mem
        else:
            if not obs.guided:
                return self._yield(mem, obs)
            failed = self._check_failsafes(obs)
            if failed is not None:
                return self._failsafe(mem, obs, *failed)
        since = obs.now_s - mem.step_since_s

        if mem.step == Step.PRESTREAM:
            if since >= obs.autopilot.prestream_s:
                mem = replace(mem, step=Step.SET_MODE, step_since_s=obs.now_s)
                return self._engaging(mem, obs)
            return Decision(mem.state, Setpoint.NEUTRAL), mem

        if mem.step == Step.SET_MODE:
            if obs.guided:
                mem = replace(
                    mem,
                    step=Step.ARM,
                    step_since_s=obs.now_s,
                    guided_confirmed=True,
                    cmd_confirmed=True,
                    last_command_s=-math.inf,
                )
                return self._engaging(mem, obs)
            if since > p.engage_timeout_s:
                return self._failsafe(mem, obs, None, "the autopilot did not enter the guided mode")
            # Accepted but not yet in a heartbeat: wait for it rather than send it again.
            if self._retry_due(mem, obs.now_s) and not self._ack_since_sent(mem, obs):
                sent_s = mem.cmd_sent_s if math.isfinite(mem.cmd_sent_s) else obs.now_s
                mem = replace(mem, last_command_s=obs.now_s, cmd_sent_s=sent_s)
                return Decision(mem.state, Setpoint.NEUTRAL, (SetMode("guided"),)), mem
            return Decision(mem.state, Setpoint.NEUTRAL), mem

        if mem.step == Step.ARM:
            if obs.armed:
                mem = replace(
                    mem, step=Step.TAKEOFF, step_since_s=obs.now_s, last_command_s=-math.inf
                )
                return self._engaging(mem, obs)
            if since > p.engage_timeout_s:
                return self._failsafe(mem, obs, p.stop_action, "the vehicle did not arm")
            if self._retry_due(mem, obs.now_s):
                mem = replace(mem, last_command_s=obs.now_s)
                return Decision(mem.state, Setpoint.NEUTRAL, (Arm(),)), mem
            return Decision(mem.state, Setpoint.NEUTRAL), mem

        # TAKEOFF: only when engaging on the ground; an airborne vehicle goes straight on.
        started_on_ground = mem.attempts > 0 or obs.on_ground
        reached = obs.height_m >= p.takeoff_height_m - p.takeoff_tolerance_m
        if not started_on_ground or (reached and not obs.on_ground):
            mem = self._goto(mem, State.NAVIGATING, obs.now_s, attempts=0)
            return Decision(mem.state, Setpoint.NEUTRAL, notes=("navigating",)), mem
        if since > p.takeoff_timeout_s:
            return self._failsafe(mem, obs, "land", "takeoff did not reach its height")
        mem = replace(mem, attempts=max(1, mem.attempts))
        if not obs.autopilot.takeoff_by_command:
            return Decision(mem.state, Setpoint.CLIMB), mem
        # ArduCopter: no setpoints during the takeoff (they would cancel it).
        if obs.on_ground and self._retry_due(mem, obs.now_s) and mem.attempts <= 5:
            mem = replace(mem, last_command_s=obs.now_s, attempts=mem.attempts + 1)
            return Decision(mem.state, Setpoint.NONE, (Takeoff(p.takeoff_height_m),)), mem
        return Decision(mem.state, Setpoint.NONE), mem

    def _yield(self, mem: Memory, obs: Observation, when: str = "") -> tuple[Decision, Memory]:
        where = f" {when}" if when else ""
        reason = f"pilot override{where}"
        if mem.state == State.FAILSAFE and mem.reason:
            reason += f" (after failsafe: {mem.reason})"
        mem = self._goto(mem, State.YIELDED, obs.now_s, reason=reason, action=None)
        mode = "" if obs.mode is None else f" (mode {obs.mode})"
        return (
            Decision(
                mem.state,
                Setpoint.NONE,
                notes=(
                    f"yielded: the vehicle is in a mode the daemon did not command{mode}"
                    f"{where}; not commanding until an operator re-engages",
                ),
            ),
            mem,
        )

    def _navigating(self, mem: Memory, obs: Observation) -> tuple[Decision, Memory]:
        if not obs.guided:
            return self._yield(mem, obs)
        failed = self._check_failsafes(obs) or self._check_min_height(obs)
        if failed is not None:
            return self._failsafe(mem, obs, *failed)
        if mem.state == State.HOLDING:
            return Decision(mem.state, Setpoint.CONTROL), mem
        if math.isfinite(obs.goal_distance_m) and obs.goal_distance_m <= self._tolerance(mem):
            last = self.params.goal_count - 1
            if mem.goal_index < last:
                mem = replace(mem, goal_index=mem.goal_index + 1)
                return (
                    Decision(
                        mem.state,
                        Setpoint.CONTROL,
                        notes=(f"goal {mem.goal_index - 1} reached, next goal {mem.goal_index}",),
                    ),
                    mem,
                )
            end = self.params.end_action
            if end == "hold":
                mem = self._goto(mem, State.HOLDING, obs.now_s)
                return (
                    Decision(
                        mem.state,
                        Setpoint.CONTROL,
                        notes=("arrived at the last goal", "holding at the goal (end action hold)"),
                    ),
                    mem,
                )
            mem = self._hand_over(mem, obs, State.ARRIVED, end)
            decision, mem = self._arrived(mem, obs)
            return replace(decision, notes=(f"arrived at the last goal -> commanding {end}",)), mem
        return Decision(mem.state, Setpoint.CONTROL), mem

    def _tolerance(self, mem: Memory) -> float:
        tol = self.params.tolerances_m
        return tol[min(mem.goal_index, len(tol) - 1)]

    def _check_min_height(self, obs: Observation) -> tuple[SafeAction, str] | None:
        p = self.params
        if p.min_height_m is None or not math.isfinite(obs.height_m):
            return None
        if obs.height_m >= p.min_height_m - p.min_height_margin_m:
            return None
        return p.failsafe.min_height, (
            f"height {obs.height_m:.2f} m is below the minimum {p.min_height_m:g} m "
            f"by more than {p.min_height_margin_m:g} m"
        )

    def _command_action(
        self, mem: Memory, obs: Observation
    ) -> tuple[tuple[Action, ...], Memory, bool]:
        """Command the safe action until confirmed; the last value is True if the pilot has it."""
        action = mem.action
        if action is None:
            # Nothing commanded: any mode change from the one we stopped in is the pilot's.
            owner = self._mode_owner(mem, obs, False)
            return (), mem, owner == "pilot"
        owner = self._mode_owner(mem, obs, obs.action_mode == action)
        if owner == "ours":
            return (), (mem if mem.cmd_confirmed else replace(mem, cmd_confirmed=True)), False
        if owner == "pilot":
            return (), mem, True
        if mem.attempts >= self.params.max_action_attempts or not self._retry_due(mem, obs.now_s):
            return (), mem, False
        if self._ack_since_sent(mem, obs):
            return (), mem, False  # accepted: the next heartbeat shows it (or the pilot)
        sent_s = mem.cmd_sent_s if math.isfinite(mem.cmd_sent_s) else obs.now_s
        # A command sent while the heartbeat is stale may cross (a heartbeat-only loss) or be
        # lost with the link: it does not use up an attempt, so a long outage cannot exhaust
        # them and the action is still commanded once the vehicle is heard again.
        used = 1 if obs.heartbeat_fresh else 0
        mem = replace(
            mem, attempts=mem.attempts + used, last_command_s=obs.now_s, cmd_sent_s=sent_s
        )
        return (SetMode(action),), mem, False

    def _arrived(self, mem: Memory, obs: Observation) -> tuple[Decision, Memory]:
        actions, mem, pilot = self._command_action(mem, obs)
        if pilot:
            return self._yield(mem, obs, "after arrival")
        return Decision(mem.state, Setpoint.NONE, actions), mem

    def _reengage(self, mem: Memory, obs: Observation) -> tuple[Decision, Memory] | None:
        if not obs.reengage:
            return None
        if not (obs.heartbeat_fresh and obs.pose_fresh):
            return Decision(
                mem.state, Setpoint.NONE, notes=("re-engage refused: link or pose not healthy",)
            ), mem
        mem = self._goto(
            mem,
            State.READY,
            obs.now_s,
            seen_not_guided=not obs.guided,
            action=None,
            reason="",
            attempts=0,
            guided_confirmed=False,
            cmd_from_mode=None,
            cmd_sent_s=-math.inf,
            cmd_confirmed=False,
        )
        return Decision(
            mem.state, Setpoint.NEUTRAL, notes=("re-engaged by the operator -> ready",)
        ), mem

    def _in_failsafe(self, mem: Memory, obs: Observation) -> tuple[Decision, Memory]:
        again = self._reengage(mem, obs)
        if again is not None:
            return again
        actions, mem, pilot = self._command_action(mem, obs)
        if pilot:
            return self._yield(mem, obs, "in failsafe")
        return Decision(mem.state, Setpoint.NONE, actions), mem

    def _yielded(self, mem: Memory, obs: Observation) -> tuple[Decision, Memory]:
        again = self._reengage(mem, obs)
        if again is not None:
            return again
        return Decision(mem.state, Setpoint.NONE), mem
