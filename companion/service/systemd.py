"""What the daemon tells systemd, and when: readiness, status line, watchdog, stopping.

`ServiceNotify.on_tick` is called from the control tick (the watchdog must be fed by the loop
that sends the setpoints, nothing else):

* ``READY=1`` once the autopilot has been detected (the config was loaded and the link opened
  before the loop started);
* ``WATCHDOG=1`` once per window of a quarter of ``$WATCHDOG_USEC``, only if `WatchdogGate`
  finds the window's ticks on time. Before ``READY`` the same keep-alive is
  ``EXTEND_TIMEOUT_USEC``, so waiting for a vehicle that is not yet powered is not a start-up
  timeout while the loop is healthy, and a stalled start still is;
* ``STATUS=`` with the state, the goal and the distance to it: at once on a change of state or
  goal, otherwise at most once a second.

`ServiceNotify.stopping` sends ``STOPPING=1`` when the daemon starts to shut down.
"""

from __future__ import annotations

import logging
import math
import time
from collections.abc import Callable

from companion.ratelimit import RateLimitedLogger
from companion.service.sdnotify import Notifier
from companion.service.watchdog import WatchdogGate

__all__ = ["START_KEEPALIVE_S", "ServiceNotify", "status_text"]

logger = logging.getLogger(__name__)

START_KEEPALIVE_S = 5.0
"""Keep-alive window before READY when systemd set no watchdog."""
_STATUS_PERIOD_S = 1.0


def status_text(
    state: str,
    *,
    reason: str,
    goal_index: int,
    goal_count: int,
    goal_ned_m: tuple[float, float, float] | None,
    distance_m: float,
    mode: str,
) -> str:
    """The one-line status ``systemctl status`` shows, e.g.

    ``navigating, goal 1/3 (10.0, 0.0, -3.0) m NED, 4.2 m away, mode OFFBOARD``.
    """
    text = f"{state} ({reason})" if reason else state
    if goal_count:
        text += f", goal {goal_index + 1}/{goal_count}"
        if goal_ned_m is not None:
            text += " (" + ", ".join(f"{v:.1f}" for v in goal_ned_m) + ") m NED"
    if math.isfinite(distance_m):
        text += f", {distance_m:.1f} m away"
    if mode:
        text += f", mode {mode}"
    return text


class ServiceNotify:
    """The daemon's side of the systemd notify protocol (a no-op outside systemd).

    Args:
        notifier: The notify socket.
        period_s: The control loop's period.
        clock: Monotonic clock (rate limits of the status line and of the warning).
    """

    def __init__(
        self,
        notifier: Notifier,
        period_s: float,
        clock: Callable[[], float] = time.monotonic,
    ) -> None:
        self.notifier = notifier
        watchdog = notifier.watchdog_s
        self.interval_s = watchdog / 4.0 if watchdog is not None else START_KEEPALIVE_S
        self.gate = WatchdogGate(period_s, self.interval_s)
        self.ready = False
        self.keepalives = 0
        """WATCHDOG=1 sent."""
        self.withheld = 0
        """Keep-alives withheld because the loop missed its deadlines."""
        self._status_key: tuple[str, str, int] | None = None
        self._status = ""
        self._next_status_s = -math.inf
        self._log = RateLimitedLogger(logger, 5.0, clock)

    @property
    def enabled(self) -> bool:
        """True under systemd."""
        return self.notifier.enabled

    def on_tick(
        self,
        *,
        wake_s: float,
        late_s: float,
        overruns: int,
        detected: bool,
        state: str,
        reason: str,
        goal_index: int,
        status: Callable[[], str],
    ) -> None:
        """The tick's notifications (never raises, never blocks).

        Args:
            wake_s: When the tick started.
            late_s: Its lateness after its deadline.
            overruns: The loop's overrun counter.
            detected: The autopilot has been detected.
            state: The state machine's state.
            reason: Why it is in that state ('' if nothing to say).
            goal_index: The current goal.
            status: Builds the status line (called only when it is to be sent).
        """
        n = self.notifier
        if not n.enabled:
            return
        window = self.gate.observe(wake_s, late_s, overruns)
        key = (state, reason, goal_index)
        changed = key != self._status_key
        becomes_ready = detected and not self.ready
        if changed or becomes_ready or wake_s >= self._next_status_s:
            text = status()
            self._next_status_s = wake_s + _STATUS_PERIOD_S
            if becomes_ready:
                self.ready = True
                n.ready(text)
                logger.info("told systemd: ready (%s)", text)
            elif changed or text != self._status:
                n.status(text)
            self._status_key, self._status = key, text
        if window is None:
            return
        if not window.healthy:
            self.withheld += 1
            self._log.warning_for(
                "withheld",
                "control loop missed its deadlines (%d of %.0f on time, %d overruns in %.2f s): "
                "systemd watchdog not fed",
                window.on_time, window.deadlines, window.overruns, window.span_s,
            )  # fmt: skip
            return
        if self.ready:
            if n.watchdog_s is not None and n.watchdog():
                self.keepalives += 1
        else:
            # Still starting (waiting for the autopilot): push systemd's start timeout on.
            n.extend_timeout(3.0 * self.interval_s)

    def stopping(self, why: str) -> None:
        """``STOPPING=1`` with ``why`` as the status line; the watchdog's totals in the log."""
        if self.notifier.enabled:
            self.notifier.stopping(f"stopping: {why}")
            # The per-window warnings are rate-limited: the totals are the complete count.
            logger.info(
                "systemd watchdog: %d keep-alives sent, %d withheld (missed deadlines)",
                self.keepalives, self.withheld,
            )  # fmt: skip
