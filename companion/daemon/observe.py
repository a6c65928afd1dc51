"""What the daemon sees at a tick: the `Observation` the state machine decides on. Pure.

`observe` folds the tick's inputs (the vehicle's estimate, what its link reports, the obstacle
snapshot, the current goal, the freshness limits) into one `Observation`: every freshness rule
and every geometric test of a tick is here, none in the composition root.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

from companion.commands import AutopilotTraits, SafeAction
from companion.daemon.machine import Observation
from companion.daemon.preflight import PreflightCheck
from companion.estimate import Estimate
from companion.geometry import Geofence, zone_containing
from companion.types import Goal, ObstacleSnapshot


@dataclass(frozen=True, slots=True)
class LinkView:
    """What the vehicle link reports at a tick.

    Attributes:
        connected: The transport is up (a lost TCP / serial link is a lost heartbeat now).
        autopilot: The detected autopilot's traits, None until a heartbeat picked one.
        guided: The autopilot is in the mode that follows our setpoints.
        action_mode: The safe action whose mode the autopilot is in, if any.
        mode_ack_s: Receive time of the last accepted mode-change ACK addressed to us.
    """

    connected: bool
    autopilot: AutopilotTraits | None
    guided: bool
    action_mode: SafeAction | None
    mode_ack_s: float


@dataclass(frozen=True, slots=True)
class Freshness:
    """How old the autopilot's heartbeat and the pose may be, seconds."""

    heartbeat_timeout_s: float
    pose_timeout_s: float


def observe(
    now_s: float,
    est: Estimate,
    link: LinkView,
    obstacles: ObstacleSnapshot,
    goal: Goal | None,
    *,
    goals_ready: bool,
    freshness: Freshness,
    rebooted: bool,
    fence: Geofence | None,
    command_finite: bool,
    preflight: PreflightCheck | None,
    overrun_streak: int,
    reengage: bool,
) -> Observation:
    """The observation of one tick.

    Args:
        now_s: The tick's monotonic time.
        est: The vehicle's state estimate.
        link: What the vehicle link reports.
        obstacles: The obstacle source's snapshot at ``now_s``.
        goal: The current goal (None while the goals are not resolved).
        goals_ready: Every goal is resolved.
        freshness: The heartbeat and pose timeouts.
        rebooted: The autopilot restarted since the last tick (the pose counts as stale even
            if the new clock's first sample is in).
        fence: The geofence, if any.
        command_finite: The law's command this tick is finite (True when none was computed).
        preflight: The pre-flight check of ``ready``, None outside it.
        overrun_streak: Consecutive loop overruns so far.
        reengage: An operator asked to re-engage.
    """
    detected = link.autopilot is not None
    vstate = est.vehicle_state()
    pos = vstate.pos_ned_m if vstate is not None else None
    pose_age_s = est.pose_age_s(now_s)
    distance_m = (
        math.dist(pos.tolist(), goal.pos_ned_m.tolist())
        if pos is not None and goal is not None
        else math.nan
    )
    return Observation(
        now_s=now_s,
        detected=detected,
        autopilot=link.autopilot or AutopilotTraits(),
        heartbeat_fresh=link.connected
        and est.heartbeat_age_s(now_s) <= freshness.heartbeat_timeout_s,
        pose_fresh=vstate is not None and pose_age_s <= freshness.pose_timeout_s and not rebooted,
        pose_age_s=pose_age_s,
        goals_ready=goals_ready,
        guided=link.guided,
        action_mode=link.action_mode,
        mode=est.custom_mode if detected else None,
        mode_rx_s=est.heartbeat_rx_s,
        mode_ack_s=link.mode_ack_s,
        preflight_done=preflight is not None and preflight.done,
        preflight_error=preflight.error if preflight is not None else "",
        armed=est.armed,
        on_ground=est.on_ground() if vstate is not None else True,
        height_m=est.height_m(),
        goal_distance_m=distance_m,
        command_finite=command_finite,
        obstacles_fresh=obstacles.fresh,
        inside_zone=zone_containing(pos, obstacles.obstacles) if pos is not None else None,
        outside_geofence=pos is not None and fence is not None and not fence.contains(pos),
        overrun_streak=overrun_streak,
        reengage=reengage,
    )
