"""Rate limits for log output: at most a few records per key and interval, the rest counted.

Bad network input can arrive thousands of times a second; logging each one would flood the
journal (journald then drops messages, important ones too) and cost more CPU than the input
itself. One mechanism, `RateLimiter`, serves two front ends:

* `RateLimitedLogger`, used where a message is known to repeat (per-reason rejection logs):
  the first record of each key passes, the following ones are suppressed for ``interval_s``
  and counted, and the count is reported on the next record that passes;
* `RepeatFilter`, a `logging.Filter` on the daemon's log handler: a safety net for every
  other message, which lets ``burst`` identical records (same logger, level and text) through
  per ``interval_s`` and suppresses the rest the same way.
"""

from __future__ import annotations

import logging
import threading
import time
from collections import OrderedDict
from collections.abc import Callable

__all__ = ["RateLimitedLogger", "RateLimiter", "RepeatFilter"]


class RateLimiter:
    """Per key, lets ``burst`` events through per window of ``interval_s``; counts the rest.

    A key's window opens at its first event and, once ``interval_s`` has passed, the next
    event opens a new one. Not thread-safe by itself (`RepeatFilter` locks around it).

    Args:
        interval_s: Window length, seconds.
        burst: Events let through per window.
        clock: Monotonic clock in seconds (injected so tests control time).
        max_keys: Keys remembered; the least recently seen is forgotten beyond it.
    """

    def __init__(
        self,
        interval_s: float,
        burst: int = 1,
        clock: Callable[[], float] = time.monotonic,
        max_keys: int = 4096,
    ) -> None:
        if not interval_s >= 0.0:
            raise ValueError(f"interval_s must be >= 0, got {interval_s!r}")
        if burst < 1:
            raise ValueError(f"burst must be >= 1, got {burst!r}")
        self.interval_s = interval_s
        self.burst = burst
        self._clock = clock
        self._max_keys = max_keys
        # key -> [window start, events passed in the window, suppressed since the last pass]
        self._keys: OrderedDict[object, list[float]] = OrderedDict()

    @property
    def suppressed_total(self) -> int:
        """Events suppressed so far and not yet reported, over all keys."""
        return int(sum(v[2] for v in self._keys.values()))

    def allow(self, key: object) -> tuple[bool, int]:
        """Record an event of ``key``.

        Returns:
            (passes, suppressed): whether it passes, and if so how many events of the key were
            suppressed since the last one that passed (0 when it does not pass).
        """
        now_s = self._clock()
        entry = self._keys.get(key)
        if entry is None:
            if len(self._keys) >= self._max_keys:
                self._keys.popitem(last=False)
            self._keys[key] = [now_s, 1.0, 0.0]
            return True, 0
        self._keys.move_to_end(key)
        if now_s - entry[0] >= self.interval_s:
            entry[0], entry[1] = now_s, 0.0
        if entry[1] >= self.burst:
            entry[2] += 1
            return False, 0
        entry[1] += 1
        suppressed, entry[2] = int(entry[2]), 0.0
        return True, suppressed


class RateLimitedLogger:
    """Wraps a `logging.Logger`, emitting at most one record per key every ``interval_s``.

    Not thread-safe: call it from one thread (the asyncio loop).

    Args:
        logger: Where records go.
        interval_s: Minimum time between two records of the same key, seconds.
        clock: Monotonic clock in seconds (injected so tests control time).
    """

    def __init__(
        self,
        logger: logging.Logger,
        interval_s: float = 5.0,
        clock: Callable[[], float] = time.monotonic,
    ) -> None:
        self._logger = logger
        self._limiter = RateLimiter(interval_s, 1, clock)

    @property
    def suppressed_total(self) -> int:
        """Records suppressed so far and not yet reported, over all keys."""
        return self._limiter.suppressed_total

    def log_for(
        self, level: int, key: str, msg: str, *args: object, exc_info: bool = False
    ) -> bool:
        """Log ``msg % args`` unless a record with the same ``key`` passed recently.

        Args:
            level: A `logging` level.
            key: What "the same kind of message" means (e.g. a rejection reason).
            msg: %-style format string (formatted lazily by `logging`).
            *args: Format arguments.
            exc_info: Attach the exception being handled (traceback), as in `logging`.

        Returns:
            True if the record was emitted, False if it was suppressed.
        """
        passes, suppressed = self._limiter.allow(key)
        if not passes:
            return False
        if not self._logger.isEnabledFor(level):
            return True
        if suppressed:
            self._logger.log(
                level, msg + " (%d similar suppressed)", *args, suppressed, exc_info=exc_info
            )
        else:
            self._logger.log(level, msg, *args, exc_info=exc_info)
        return True

    def warning_for(self, key: str, msg: str, *args: object, exc_info: bool = False) -> bool:
        """`log_for` at WARNING level."""
        return self.log_for(logging.WARNING, key, msg, *args, exc_info=exc_info)


class RepeatFilter(logging.Filter):
    """A handler filter that passes ``burst`` identical records per ``interval_s``.

    Records are identical when logger name, level and formatted message match; the first one
    through after a suppression says how many were dropped. Thread-safe (Zenoh and worker
    threads log too).

    Args:
        interval_s: Window length, seconds.
        burst: Identical records let through per window.
        clock: Monotonic clock.
    """

    def __init__(
        self,
        interval_s: float = 10.0,
        burst: int = 5,
        clock: Callable[[], float] = time.monotonic,
    ) -> None:
        super().__init__()
        self._limiter = RateLimiter(interval_s, burst, clock, max_keys=1024)
        self._lock = threading.Lock()

    def filter(self, record: logging.LogRecord) -> bool:
        """Pass or drop ``record`` (a passing record may get a suppression note)."""
        message = record.getMessage()
        with self._lock:
            passes, suppressed = self._limiter.allow((record.name, record.levelno, message))
        if passes and suppressed:
            record.msg = f"{message} ({suppressed} identical suppressed)"
            record.args = None
        return passes
