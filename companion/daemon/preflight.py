"""Pre-flight check of the autopilot's setpoint-loss parameters (pure: no I/O, no clock).

If the daemon dies, the autopilot alone decides how long the vehicle flies on: ArduCopter keeps
flying the last velocity for ``GUID_TIMEOUT`` (3 s by default: 9 m at 3 m/s), PX4 holds the last
setpoint for ``COM_OF_LOSS_T`` and then runs ``COM_OBL_RC_ACT``. The daemon reads them with
PARAM_REQUEST_READ before it engages and refuses, naming the parameter, if the vehicle would
fly on longer than the mission's ``failsafe.max_setpoint_loss_s`` or would then hand itself to
the sticks or switch its motors off.

`PreflightCheck` is the request/answer bookkeeping (the app sends what `due` asks for and feeds
each PARAM_VALUE to `answer`); `setpoint_loss_problem` is the rule.
"""

from __future__ import annotations

import math
import struct
from collections.abc import Mapping
from dataclasses import dataclass, field

SETPOINT_LOSS_PARAMS: dict[str, tuple[str, ...]] = {
    "ardupilot": ("GUID_TIMEOUT",),
    "px4": ("COM_OF_LOSS_T", "COM_OBL_RC_ACT"),
}
"""The parameters read per autopilot."""

# Failsafe::fromOffboardLossActParam.
_PX4_LOSS_ACTIONS = {
    0: "Position mode",
    1: "Altitude mode",
    2: "Stabilized mode",
    3: "Return",
    4: "Land",
    5: "Hold",
    6: "Terminate",
    7: "Disarm",
}
_PX4_STICK_ACTIONS = (0, 1, 2)
_PX4_MOTORS_OFF = (6, 7)


def _within(value_s: float, limit_s: float) -> bool:
    """``value_s <= limit_s``, the limit as the float32 a PARAM_VALUE carries.

    0.3 arrives as 0.30000001: a parameter set to the limit must pass. NaN is never within.
    """
    as_f32: float = struct.unpack("<f", struct.pack("<f", limit_s))[0]
    return value_s <= as_f32


def setpoint_loss_problem(
    autopilot: str, values: Mapping[str, float], max_loss_s: float
) -> str | None:
    """Why these parameters are not safe for a companion that may die, or None.

    Args:
        autopilot: ``px4`` or ``ardupilot``.
        values: The parameters of `SETPOINT_LOSS_PARAMS` (decoded numbers).
        max_loss_s: The longest the vehicle may fly on without our setpoints.
    """
    limit = f"failsafe.max_setpoint_loss_s = {max_loss_s:g} s"
    if autopilot == "ardupilot":
        timeout_s = values["GUID_TIMEOUT"]
        if not _within(timeout_s, max_loss_s):
            return (
                f"GUID_TIMEOUT is {timeout_s:g} s: if the daemon dies, ArduCopter flies the last "
                f"velocity that long; the mission allows {limit} (set GUID_TIMEOUT to at most that)"
            )
        return None
    loss_s = values["COM_OF_LOSS_T"]
    if not _within(loss_s, max_loss_s):
        return (
            f"COM_OF_LOSS_T is {loss_s:g} s: if the daemon dies, PX4 holds the last setpoint "
            f"that long; the mission allows {limit} (set COM_OF_LOSS_T to at most that)"
        )
    action = round(values["COM_OBL_RC_ACT"])
    name = _PX4_LOSS_ACTIONS.get(action, "unknown")
    if action in _PX4_STICK_ACTIONS:
        return (
            f"COM_OBL_RC_ACT is {action} ({name}): when the setpoints stop PX4 hands the vehicle "
            "to the pilot's sticks (an idle throttle descends; without RC it runs NAV_RCL_ACT); "
            "set 5 (Hold), 4 (Land) or 3 (Return)"
        )
    if action in _PX4_MOTORS_OFF:
        return (
            f"COM_OBL_RC_ACT is {action} ({name}): when the setpoints stop PX4 stops the motors "
            "in the air; set 5 (Hold), 4 (Land) or 3 (Return)"
        )
    if action not in _PX4_LOSS_ACTIONS:
        return f"COM_OBL_RC_ACT is {action}, not a PX4 offboard-loss action"
    return None


@dataclass(slots=True)
class PreflightCheck:
    """Reading the parameters of one autopilot and judging them.

    Attributes:
        autopilot: ``px4`` or ``ardupilot``.
        max_loss_s: The mission's limit (None: nothing to check, done at once).
        started_s: When the check began.
        retry_s: How often an unanswered request is repeated.
        timeout_s: Give up (and refuse) after this long without every answer.
        values: Answers so far.
        error: Why the check failed ('' while running or after it passed).
    """

    autopilot: str
    max_loss_s: float | None
    started_s: float
    retry_s: float = 0.5
    timeout_s: float = 10.0
    values: dict[str, float] = field(default_factory=dict)
    error: str = ""
    _asked_s: float = -math.inf

    @property
    def names(self) -> tuple[str, ...]:
        """The parameters this check reads."""
        return () if self.max_loss_s is None else SETPOINT_LOSS_PARAMS[self.autopilot]

    @property
    def done(self) -> bool:
        """Finished: passed, or failed with `error`."""
        return bool(self.error) or all(n in self.values for n in self.names)

    def due(self, now_s: float) -> tuple[str, ...]:
        """The names to request now (unanswered ones, every ``retry_s``); fails on timeout."""
        if self.done:
            return ()
        missing = tuple(n for n in self.names if n not in self.values)
        if now_s - self.started_s > self.timeout_s:
            self.error = (
                f"the autopilot did not answer for {', '.join(missing)} within "
                f"{self.timeout_s:g} s (PARAM_REQUEST_READ)"
            )
            return ()
        if now_s - self._asked_s < self.retry_s:
            return ()
        self._asked_s = now_s
        return missing

    def answer(self, name: str, value: float) -> None:
        """A PARAM_VALUE arrived; judge once every value is in."""
        if name not in self.names or self.error:
            return
        if not math.isfinite(value):
            self.error = f"{name} is not a number ({value})"
            return
        self.values[name] = value
        if self.done and self.max_loss_s is not None:
            self.error = setpoint_loss_problem(self.autopilot, self.values, self.max_loss_s) or ""
