"""What an autopilot flavour is: mode numbers, the guided mode, the safe actions' modes.

A flavour is pure data plus pure functions of HEARTBEAT fields. `companion.mavlink.px4` and
`companion.mavlink.ardupilot` each define one; `companion.mavlink.autopilot` picks one from the
autopilot id of the vehicle's heartbeat. This module sits below all three (docs/layers.md).
"""

from __future__ import annotations

from collections.abc import Callable, Mapping
from dataclasses import dataclass, replace
from typing import Literal

from companion.commands import SafeAction

AutopilotName = Literal["px4", "ardupilot"]


@dataclass(frozen=True, slots=True)
class ModeNumbers:
    """A mode as DO_SET_MODE wants it: custom main mode and sub mode."""

    main: int
    sub: int = 0


@dataclass(frozen=True, slots=True)
class Flavour:
    """Mode handling of one autopilot family.

    Attributes:
        name: ``px4`` or ``ardupilot``.
        mav_autopilot: MAV_AUTOPILOT id in its heartbeat.
        guided: The mode in which it follows our setpoints (OFFBOARD / GUIDED).
        actions: The mode for each safe action (hold, land, rtl).
        prestream_s: How long setpoints must stream before the guided mode is accepted.
        takeoff_by_command: True if it needs MAV_CMD_NAV_TAKEOFF (ArduCopter ignores velocity
            setpoints on the ground); False if it climbs on velocity setpoints (PX4 offboard).
        mode_of: Decodes ``custom_mode`` into a ModeNumbers.
        mode_name: Human name of a ``custom_mode``.
        safe_modes: The modes a safe action may command, by name: autonomous modes that do not
            fly the pilot's sticks (a safe action must be safe with nobody at them).
        stick_modes: Names of the modes that fly the sticks (refused as safe actions).
    """

    name: AutopilotName
    mav_autopilot: int
    guided: ModeNumbers
    actions: dict[str, ModeNumbers]
    prestream_s: float
    takeoff_by_command: bool
    mode_of: Callable[[int], ModeNumbers]
    mode_name: Callable[[int], str]
    safe_modes: Mapping[str, ModeNumbers]
    stick_modes: frozenset[str]

    def is_guided(self, custom_mode: int) -> bool:
        """True if ``custom_mode`` is the mode that follows our setpoints."""
        return self.mode_of(custom_mode) == self.guided

    def is_action_mode(self, custom_mode: int, action: SafeAction) -> bool:
        """True if ``custom_mode`` is the mode that performs ``action``."""
        return self.mode_of(custom_mode) == self.actions[action]

    def action_of(self, custom_mode: int) -> SafeAction | None:
        """The safe action whose mode ``custom_mode`` is, if any."""
        for action in ("hold", "land", "rtl"):
            if self.is_action_mode(custom_mode, action):
                return action
        return None

    def action_mode(self, action: SafeAction) -> ModeNumbers:
        """The mode that performs ``action``."""
        return self.actions[action]

    def with_action_modes(self, names: Mapping[str, str]) -> Flavour:
        """This flavour with the safe actions' modes chosen by name (see `check_safe_mode`)."""
        actions = dict(self.actions)
        for action, name in names.items():
            actions[action] = self.safe_modes[check_safe_mode(self, name)]
        return replace(self, actions=actions)


def check_safe_mode(flavour: Flavour, name: str) -> str:
    """Return ``name`` if it may be a safe action's mode of ``flavour``.

    Raises:
        ValueError: a stick mode (it would fly the idle sticks: an idle throttle descends)
            or a mode that is not among the flavour's safe modes.
    """
    allowed = ", ".join(flavour.safe_modes)
    if name in flavour.stick_modes:
        raise ValueError(
            f"{name} flies the pilot's sticks (with nobody at them an idle throttle "
            f"descends): a safe action needs one of {allowed}"
        )
    if name not in flavour.safe_modes:
        raise ValueError(f"{name} is not a {flavour.name} safe-action mode: use one of {allowed}")
    return name
