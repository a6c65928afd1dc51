"""The vocabulary between the daemon and any vehicle link: states, commands, safe actions.

The state machine (`companion.daemon.machine`) decides in these terms, the mission config
names its safe actions in them, and every vehicle link (`companion.mavlink.vehicle`, or another
backend) carries them out and reports the state in its heartbeat: each imports this module, no
link imports the machine (docs/layers.md). Pure values.
"""

from __future__ import annotations

from dataclasses import dataclass
from enum import StrEnum
from typing import Literal

SafeAction = Literal["hold", "land", "rtl"]


class State(StrEnum):
    """Daemon states, logged by value."""

    CONNECTING = "connecting"
    WAITING_FOR_POSITION = "waiting_for_position"
    READY = "ready"
    ENGAGING = "engaging"
    NAVIGATING = "navigating"
    ARRIVED = "arrived"
    HOLDING = "holding"
    FAILSAFE = "failsafe"
    YIELDED = "yielded"


@dataclass(frozen=True, slots=True)
class SetMode:
    """Command the autopilot into the guided mode or a safe action's mode."""

    target: Literal["guided", "hold", "land", "rtl"]


@dataclass(frozen=True, slots=True)
class Arm:
    """Arm the vehicle."""


@dataclass(frozen=True, slots=True)
class Takeoff:
    """MAV_CMD_NAV_TAKEOFF to ``height_m`` above home."""

    height_m: float


@dataclass(frozen=True, slots=True)
class RequestStreams:
    """Ask the autopilot for the pose, attitude and status streams."""


Action = SetMode | Arm | Takeoff | RequestStreams


@dataclass(frozen=True, slots=True)
class FailsafeActions:
    """The safe action of each failsafe."""

    pose_stale: SafeAction = "hold"
    heartbeat_lost: SafeAction = "hold"
    command_invalid: SafeAction = "hold"
    safety_zone: SafeAction = "hold"
    geofence: SafeAction = "rtl"
    overrun: SafeAction = "hold"
    obstacles_stale: SafeAction = "hold"
    min_height: SafeAction = "hold"


@dataclass(frozen=True, slots=True)
class AutopilotTraits:
    """What engaging needs to know of the detected autopilot (its flavour's answers).

    Attributes:
        prestream_s: Neutral setpoints streamed before asking for the guided mode (PX4 refuses
            OFFBOARD without a setpoint stream).
        takeoff_by_command: True for ArduPilot (MAV_CMD_NAV_TAKEOFF: ArduCopter ignores
            velocity setpoints on the ground), False for PX4 (it climbs on setpoints).
    """

    prestream_s: float = 1.2
    takeoff_by_command: bool = False
