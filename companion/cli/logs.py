"""Log output of every command: human-readable text by default, JSON lines on request.

Under systemd, stderr is a stream into the journal (``$JOURNAL_STREAM`` names it). journald
stamps every line itself, so the text format then carries no timestamp, and each line starts
with its syslog priority (``<4>`` for a warning), which journald turns into the entry's
priority: ``journalctl -u blf-companion -p warning`` shows warnings and worse. On a terminal
the text format starts with the local time.

JSON (``log.format: json``) is one object per line from python-json-logger: ``time``,
``level``, ``logger``, ``message`` and, for an exception, ``exc_info``.

Every record passes a `RepeatFilter` (at most 5 identical records per 10 s, then a count), a
safety net over the per-message rate limits of the daemon's noisy paths: a flood would
otherwise make journald drop messages, the important ones too.
"""

from __future__ import annotations

import logging
import os
import sys
from typing import TextIO

from pythonjsonlogger.json import JsonFormatter

from companion.ratelimit import RepeatFilter

__all__ = ["JournalFormatter", "configure_logging", "stream_is_journal"]

_LEVELS = {"debug": logging.DEBUG, "info": logging.INFO, "warning": logging.WARNING,
           "error": logging.ERROR}  # fmt: skip
_HANDLER = "blf-companion"
_TEXT = "%(levelname)s %(name)s: %(message)s"


def stream_is_journal(stream: TextIO, env: dict[str, str] | None = None) -> bool:
    """True if ``stream`` is the journal stream systemd gave us (``$JOURNAL_STREAM``)."""
    value = (os.environ if env is None else env).get("JOURNAL_STREAM", "")
    dev, _, ino = value.partition(":")
    try:
        st = os.fstat(stream.fileno())
        return bool(value) and st.st_dev == int(dev) and st.st_ino == int(ino)
    except (OSError, ValueError, AttributeError):
        return False


def _priority(levelno: int) -> int:
    """The syslog priority of a logging level (err 3, warning 4, info 6, debug 7)."""
    if levelno >= logging.CRITICAL:
        return 2
    if levelno >= logging.ERROR:
        return 3
    if levelno >= logging.WARNING:
        return 4
    if levelno >= logging.INFO:
        return 6
    return 7


class JournalFormatter(logging.Formatter):
    """Prefixes every line of a formatted record with its syslog priority (``<4>``).

    Args:
        inner: The formatter that makes the text.
    """

    def __init__(self, inner: logging.Formatter) -> None:
        super().__init__()
        self._inner = inner

    def format(self, record: logging.LogRecord) -> str:
        """The record as ``<N>`` prefixed lines (a traceback keeps the record's priority)."""
        prefix = f"<{_priority(record.levelno)}>"
        return "\n".join(prefix + line for line in self._inner.format(record).splitlines())


class _StderrHandler(logging.StreamHandler):  # type: ignore[type-arg]
    """Writes to whatever ``sys.stderr`` is at the time (tests swap it)."""

    def emit(self, record: logging.LogRecord) -> None:
        self.stream = sys.stderr
        super().emit(record)


def configure_logging(
    level: str = "warning",
    fmt: str = "text",
    verbose: int = 0,
    stream: TextIO | None = None,
) -> logging.Handler:
    """(Re)configure the root handler: the companion loggers at ``level``, others at warning.

    Args:
        level: ``debug`` / ``info`` / ``warning`` / ``error`` for ``companion.*``.
        fmt: ``text`` or ``json``.
        verbose: ``-v`` count: 1 also lets other libraries' info through, 2 their debug.
        stream: Where to write (stderr by default).

    Returns:
        The installed handler.
    """
    journal = stream_is_journal(sys.stderr if stream is None else stream)
    formatter: logging.Formatter
    if fmt == "json":
        formatter = JsonFormatter(
            "{asctime}{levelname}{name}{message}", style="{",
            rename_fields={"asctime": "time", "levelname": "level", "name": "logger"},
        )  # fmt: skip
    else:
        formatter = logging.Formatter(_TEXT if journal else "%(asctime)s " + _TEXT)
    if journal:
        formatter = JournalFormatter(formatter)
    handler = logging.StreamHandler(stream) if stream is not None else _StderrHandler()
    handler.set_name(_HANDLER)
    handler.setFormatter(formatter)
    handler.addFilter(RepeatFilter())
    root = logging.getLogger()
    for old in list(root.handlers):
        if old.get_name() == _HANDLER:
            root.removeHandler(old)
    root.addHandler(handler)
    root.setLevel(logging.WARNING - 10 * min(verbose, 2))
    ours = _LEVELS.get(level, logging.INFO)
    logging.getLogger("companion").setLevel(min(ours, root.level) if verbose else ours)
    return handler
