"""The mission's service sections: daemon log output, per-flight logs, the status socket.

Example (the defaults)::

    log:
      level: info                # debug | info | warning | error (the daemon's own loggers)
      format: text               # text (journal-friendly) | json (one JSON object a line)
    flight_logs:
      dir: null                  # null: $LOGS_DIRECTORY under systemd, else no per-flight logs
      max_flights: 100           # oldest deleted beyond this many...
      max_total_mb: 500          # ...or beyond this total size
    status_socket: null          # null: $RUNTIME_DIRECTORY/status.sock under systemd, else none
"""

from __future__ import annotations

import os
from collections.abc import Mapping
from pathlib import Path
from typing import Literal

from pydantic import Field

from companion.config import Strict

__all__ = ["FlightLogsConfig", "LogConfig", "status_socket_path"]

LogLevel = Literal["debug", "info", "warning", "error"]


class LogConfig(Strict):
    """The daemon's log output (stderr, which systemd sends to the journal)."""

    level: LogLevel = Field(default="info", description="level of the companion.* loggers")
    format: Literal["text", "json"] = Field(
        default="text", description="text: human-readable; json: one JSON object per line"
    )


class FlightLogsConfig(Strict):
    """One CSV flight log per flight (arming to disarming) in a directory, rotated."""

    dir: str | None = Field(
        default=None,
        description="null: $LOGS_DIRECTORY under systemd (LogsDirectory=), else off; "
        "relative paths are relative to the mission file",
    )
    max_flights: int = Field(default=100, ge=1, le=100_000, description="flights kept")
    max_total_mb: float = Field(
        default=500.0, gt=0, le=1_000_000, description="total size the kept flights may take"
    )

    def directory(self, base: Path, env: Mapping[str, str] | None = None) -> Path | None:
        """Where the flights go, or None (per-flight logs off)."""
        env = os.environ if env is None else env
        if self.dir is not None:
            p = Path(self.dir)
            return p if p.is_absolute() else base / p
        logs = env.get("LOGS_DIRECTORY", "").split(":")[0]
        return Path(logs) if logs else None


def status_socket_path(
    configured: str | None, base: Path, env: Mapping[str, str] | None = None
) -> Path | None:
    """The daemon's status socket: the configured path, else the systemd runtime dir's."""
    env = os.environ if env is None else env
    if configured is not None:
        p = Path(configured)
        return p if p.is_absolute() else base / p
    runtime = env.get("RUNTIME_DIRECTORY", "").split(":")[0]
    return Path(runtime) / "status.sock" if runtime else None
