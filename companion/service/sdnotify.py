"""The systemd notify protocol (``sd_notify(3)``): datagrams to ``$NOTIFY_SOCKET``.

A service of ``Type=notify`` tells systemd it is up (``READY=1``), what it is doing
(``STATUS=...``), that it is shutting down (``STOPPING=1``) and that it is alive
(``WATCHDOG=1``, expected at least every ``$WATCHDOG_USEC``). Each message is one datagram of
newline-separated ``KEY=VALUE`` lines on a Unix datagram socket whose address systemd puts in
``$NOTIFY_SOCKET``: a path, or ``@name`` for a name in Linux's abstract namespace. Outside
systemd the variable is unset and every call here does nothing.

Why not a library: ``sdnotify`` (2017) is unmaintained; ``systemd-python`` and ``cysystemd`` build
against libsystemd's headers, which not every companion board has; the protocol itself is one
``sendto``. This module is that ``sendto`` plus the parts flight software needs: it never blocks
(the control tick calls it) and never raises (a dead notify socket must not stop the loop); a
failed send is counted and logged at most once per 30 s.
"""

from __future__ import annotations

import errno
import logging
import os
import socket
import time
from collections.abc import Callable, Mapping

from companion.ratelimit import RateLimitedLogger

__all__ = ["Notifier", "notify_address", "watchdog_interval_s"]

logger = logging.getLogger(__name__)


def notify_address(value: str | None) -> str | bytes | None:
    """The socket address of a ``$NOTIFY_SOCKET`` value, or None if it names none we can use.

    ``/path`` is a filesystem socket; ``@name`` is ``name`` in the abstract namespace (a NUL
    byte, then the name: what systemd itself sets for services). Anything else (unset, empty,
    relative, ``vsock:...``) is None.
    """
    if not value:
        return None
    if value.startswith("/"):
        return value
    if value.startswith("@") and len(value) > 1:
        return b"\0" + value[1:].encode()
    return None


def watchdog_interval_s(env: Mapping[str, str], pid: int) -> float | None:
    """The watchdog timeout systemd expects, from ``$WATCHDOG_USEC`` (None: no watchdog).

    As ``sd_watchdog_enabled(3)``: ``$WATCHDOG_PID``, when set, must be our PID (the variables
    were meant for another process otherwise).
    """
    raw = env.get("WATCHDOG_USEC", "")
    owner = env.get("WATCHDOG_PID", "")
    if owner and owner != str(pid):
        return None
    try:
        usec = int(raw)
    except ValueError:
        return None
    return usec / 1e6 if usec > 0 else None


class Notifier:
    """Sends notify messages to systemd; a no-op without a notify socket.

    Args:
        address: The socket address (`notify_address`), or None for a notifier that does
            nothing.
        watchdog_s: The watchdog timeout systemd enforces (`watchdog_interval_s`), or None.
        clock: Monotonic clock (for the rate limit of error logs).
    """

    def __init__(
        self,
        address: str | bytes | None,
        watchdog_s: float | None = None,
        clock: Callable[[], float] = time.monotonic,
    ) -> None:
        self.address = address
        self.watchdog_s = watchdog_s if address is not None else None
        self.sent = 0
        """Messages handed to the socket."""
        self.errors = 0
        """Messages that could not be sent (counted, never raised)."""
        self._sock: socket.socket | None = None
        self._log = RateLimitedLogger(logger, 30.0, clock)
        if address is not None:
            sock = socket.socket(socket.AF_UNIX, socket.SOCK_DGRAM | socket.SOCK_CLOEXEC)
            sock.setblocking(False)
            self._sock = sock

    @classmethod
    def from_env(cls, env: Mapping[str, str] | None = None) -> Notifier:
        """The notifier systemd's environment describes (``os.environ`` by default)."""
        env = os.environ if env is None else env
        address = notify_address(env.get("NOTIFY_SOCKET"))
        if address is None and env.get("NOTIFY_SOCKET"):
            logger.warning("NOTIFY_SOCKET=%s is not a socket this daemon can use; "
                           "systemd notifications are off", env["NOTIFY_SOCKET"])  # fmt: skip
        return cls(address, watchdog_interval_s(env, os.getpid()))

    @property
    def enabled(self) -> bool:
        """True under systemd (a notify socket is set)."""
        return self._sock is not None

    def send(self, **fields: str | int) -> bool:
        """Send one message of ``KEY=VALUE`` lines (keys as given, e.g. ``READY=1``).

        Returns:
            True if the datagram was handed to the socket; False if disabled or it failed.
        """
        sock = self._sock
        if sock is None or self.address is None:
            return False
        # A value may not contain a newline: it would start a new assignment.
        text = "\n".join(f"{k}={str(v).replace(chr(10), ' ')}" for k, v in fields.items())
        try:
            sock.sendto(text.encode(), self.address)
        except OSError as exc:
            self.errors += 1
            why = errno.errorcode.get(exc.errno or 0, str(exc))
            self._log.warning_for(why, "systemd notify to %r failed: %s (%d so far)",
                                  self.address, exc.strerror or exc, self.errors)  # fmt: skip
            return False
        self.sent += 1
        return True

    def ready(self, status: str | None = None) -> bool:
        """``READY=1`` (with a status line if given)."""
        return self.send(READY=1, **({"STATUS": status} if status is not None else {}))

    def status(self, text: str) -> bool:
        """``STATUS=text`` (shown by ``systemctl status``)."""
        return self.send(STATUS=text)

    def stopping(self, status: str | None = None) -> bool:
        """``STOPPING=1`` (with a status line if given)."""
        return self.send(STOPPING=1, **({"STATUS": status} if status is not None else {}))

    def watchdog(self) -> bool:
        """``WATCHDOG=1``: the service is alive."""
        return self.send(WATCHDOG=1)

    def extend_timeout(self, seconds: float) -> bool:
        """``EXTEND_TIMEOUT_USEC``: still starting; wait at least ``seconds`` more."""
        return self.send(EXTEND_TIMEOUT_USEC=max(1, int(seconds * 1e6)))

    def close(self) -> None:
        """Close the socket (idempotent); later sends do nothing."""
        sock, self._sock = self._sock, None
        if sock is not None:
            sock.close()
