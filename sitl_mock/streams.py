"""Telemetry stream scheduling: which message is due when (pure, sim time).

Rates follow each autopilot's habits: PX4 streams pose at tens of Hz on its onboard link;
ArduPilot streams slowly until asked (SRx_* defaults), so a companion must send
MAV_CMD_SET_MESSAGE_INTERVAL, as on the real thing.
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from dataclasses import dataclass, field

HEARTBEAT = 0
SYS_STATUS = 1
GPS_RAW_INT = 24
ATTITUDE = 30
ATTITUDE_QUATERNION = 31
LOCAL_POSITION_NED = 32
GLOBAL_POSITION_INT = 33
RC_CHANNELS = 65
ALTITUDE = 141
AUTOPILOT_VERSION = 148
HOME_POSITION = 242
EXTENDED_SYS_STATE = 245

# Messages that may be streamed (SET_MESSAGE_INTERVAL) or requested once (REQUEST_MESSAGE).
STREAMABLE: frozenset[int] = frozenset(
    {
        HEARTBEAT,
        SYS_STATUS,
        GPS_RAW_INT,
        ATTITUDE,
        ATTITUDE_QUATERNION,
        LOCAL_POSITION_NED,
        GLOBAL_POSITION_INT,
        RC_CHANNELS,
        ALTITUDE,
        HOME_POSITION,
        EXTENDED_SYS_STATE,
    }
)
REQUESTABLE: frozenset[int] = STREAMABLE | {AUTOPILOT_VERSION}

DEFAULT_RATES_HZ: dict[str, dict[int, float]] = {
    "px4": {
        HEARTBEAT: 1.0,
        SYS_STATUS: 1.0,
        GPS_RAW_INT: 1.0,
        ATTITUDE: 20.0,
        LOCAL_POSITION_NED: 20.0,
        GLOBAL_POSITION_INT: 10.0,
        ALTITUDE: 5.0,
        EXTENDED_SYS_STATE: 2.0,
        HOME_POSITION: 0.5,
        RC_CHANNELS: 2.0,
    },
    "ardupilot": {
        HEARTBEAT: 1.0,
        SYS_STATUS: 1.0,
        GPS_RAW_INT: 1.0,
        ATTITUDE: 4.0,
        LOCAL_POSITION_NED: 4.0,
        GLOBAL_POSITION_INT: 4.0,
        EXTENDED_SYS_STATE: 1.0,
        RC_CHANNELS: 2.0,
    },
}


@dataclass(slots=True)
class StreamScheduler:
    """Per-message intervals and next due times.

    Attributes:
        defaults_hz: Default rate per message id (0 or absent: not streamed).
    """

    defaults_hz: Mapping[int, float]
    _interval_s: dict[int, float] = field(default_factory=dict)
    _next_s: dict[int, float] = field(default_factory=dict)

    def __post_init__(self) -> None:
        for msg_id, rate in self.defaults_hz.items():
            if rate > 0.0:
                self._interval_s[msg_id] = 1.0 / rate
                self._next_s[msg_id] = 0.0

    def set_interval(self, msg_id: int, interval_s: float | None, now_s: float) -> None:
        """Stream ``msg_id`` every ``interval_s``; None restores the default; <= 0 or inf stops."""
        if interval_s is None:
            rate = self.defaults_hz.get(msg_id, 0.0)
            interval_s = 1.0 / rate if rate > 0.0 else math.inf
        if interval_s <= 0.0 or math.isinf(interval_s):
            self._interval_s.pop(msg_id, None)
            self._next_s.pop(msg_id, None)
            return
        self._interval_s[msg_id] = interval_s
        self._next_s[msg_id] = now_s

    def interval_s(self, msg_id: int) -> float | None:
        """Current interval of ``msg_id`` or None if not streamed."""
        return self._interval_s.get(msg_id)

    def due(self, now_s: float) -> list[int]:
        """Return the messages due at ``now_s`` and schedule their next emission."""
        out: list[int] = []
        for msg_id, next_s in self._next_s.items():
            if now_s + 1e-9 >= next_s:
                out.append(msg_id)
                interval = self._interval_s[msg_id]
                # Stay on the absolute grid; if far behind (e.g. a stall), restart from now.
                nxt = next_s + interval
                self._next_s[msg_id] = nxt if nxt > now_s else now_s + interval
        return out
