"""One flight log per flight in a directory, rotated by count and total size, with a summary.

A flight is what PX4's logger records by default: from arming to disarming. While the vehicle
is armed, `FlightRecorder.write` sends every tick's `TickRecord` to a `FlightLog` of its own,
``flight-<seq>-<UTC start>.csv`` (plus the obstacle sidecar when live tracks appear). The
sequence number, not the time, orders the files: a board without a real-time clock may start
every boot in 1970. When the vehicle disarms (or the daemon stops) the file is closed and one
summary line goes to the journal::

    flight 12 ended (disarmed) after 84.2 s: 102.5 m flown, max speed 2.9 m/s, min clearance
    0.41 m (sphere-1), states ready > engaging > navigating > holding, 0 failsafes, last goal
    1; 4210 rows in /var/log/blf-companion/flight-00012-20250101T101500Z.csv

Rotation deletes the oldest flights (file and sidecar together) until at most ``max_flights``
are kept and they take at most ``max_total_bytes``. It runs at start-up and when a flight ends,
never during one; the flight just ended is never deleted, so a single flight larger than the
limit is kept whole. A directory that cannot be written costs the log, never the flight: the
error is logged and that flight goes unrecorded.
"""

from __future__ import annotations

import logging
import math
import re
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from companion.flightlog import FlightLog, TickRecord, sidecar_path

__all__ = ["FlightRecorder", "FlightSummary", "flight_files"]

logger = logging.getLogger(__name__)

_NAME = re.compile(r"flight-(\d+)-[0-9TZ]+\.csv")
_MAX_STATES = 24


def flight_files(directory: Path) -> list[tuple[int, Path]]:
    """The flight logs in ``directory`` as (sequence number, path), oldest first."""
    found = []
    try:
        entries = list(directory.iterdir())
    except OSError:
        return []
    for p in entries:
        m = _NAME.fullmatch(p.name)
        if m:
            found.append((int(m.group(1)), p))
    return sorted(found)


def _size(p: Path) -> int:
    try:
        return p.stat().st_size
    except OSError:
        return 0


@dataclass(slots=True)
class FlightSummary:
    """What a flight did, from its tick records (the end-of-flight journal line)."""

    seq: int
    path: Path
    start_t_s: float
    end_t_s: float = math.nan
    rows: int = 0
    distance_m: float = 0.0
    max_speed_m_s: float = 0.0
    min_clearance_m: float = math.inf
    closest_id: str = ""
    states: list[str] = field(default_factory=list)
    failsafes: int = 0
    last_goal: int = 0
    ended: str = ""
    _last_pos: tuple[float, float, float] | None = None

    def add(self, rec: TickRecord) -> None:
        """Fold one tick into the summary."""
        self.rows += 1
        self.end_t_s = rec.t_s
        self.last_goal = rec.goal_index
        if not self.states or self.states[-1] != rec.state:
            if rec.state == "failsafe":
                self.failsafes += 1
            if len(self.states) < _MAX_STATES:
                self.states.append(rec.state)
        if rec.vel_ned_m_s is not None:
            self.max_speed_m_s = max(self.max_speed_m_s, float(np.linalg.norm(rec.vel_ned_m_s)))
        pos = rec.pos_ned_m
        if pos is None:
            return
        p = (float(pos[0]), float(pos[1]), float(pos[2]))
        if self._last_pos is not None:
            self.distance_m += math.dist(p, self._last_pos)
        self._last_pos = p
        o = rec.obstacles
        if o.count:
            d = np.linalg.norm(o.pos_ned_m - pos, axis=1) - o.radius_m
            k = int(np.argmin(d))
            if d[k] < self.min_clearance_m:
                self.min_clearance_m = float(d[k])
                self.closest_id = o.ids[k] if k < len(o.ids) else f"obstacle-{k}"

    def line(self) -> str:
        """The journal line."""
        clearance = (
            f"min clearance {self.min_clearance_m:.2f} m ({self.closest_id})"
            if math.isfinite(self.min_clearance_m)
            else "no obstacles"
        )
        duration = self.end_t_s - self.start_t_s if self.rows else 0.0
        return (
            f"flight {self.seq} ended ({self.ended}) after {duration:.1f} s: "
            f"{self.distance_m:.1f} m flown, max speed {self.max_speed_m_s:.1f} m/s, {clearance}, "
            f"states {' > '.join(self.states) or '-'}, {self.failsafes} failsafes, "
            f"last goal {self.last_goal + 1}; {self.rows} rows in {self.path}"
        )


class FlightRecorder:
    """Writes one `FlightLog` per armed period into ``directory`` and rotates the old ones.

    Args:
        directory: Where the flights go (created if missing).
        obstacle_ids: The obstacles with fixed columns (the scripted ones).
        max_flights: Flights kept after a rotation (the one just ended included).
        max_total_bytes: Total size the kept flights may take.
        utc_clock: Wall clock for the file names (seconds since the epoch).
    """

    def __init__(
        self,
        directory: str | Path,
        obstacle_ids: Sequence[str],
        *,
        max_flights: int,
        max_total_bytes: int,
        utc_clock: Callable[[], float] = time.time,
    ) -> None:
        self.directory = Path(directory)
        self.obstacle_ids = tuple(obstacle_ids)
        self.max_flights = max_flights
        self.max_total_bytes = max_total_bytes
        self._utc = utc_clock
        self._log: FlightLog | None = None
        self.current: FlightSummary | None = None
        self.flights = 0
        """Flights recorded by this recorder."""
        self.failed: str | None = None
        """Why the last flight could not be recorded (None: it was)."""
        self.directory.mkdir(parents=True, exist_ok=True)
        self.rotate()

    def write(self, rec: TickRecord) -> None:
        """Record one tick: opens a flight when armed, closes it when disarmed. Never raises."""
        if self._log is None:
            if not rec.armed:
                self.current = None  # a flight that could not be opened ends at its disarm
                return
            if self.current is not None:
                return  # armed, and this flight's file could not be opened: no retry per tick
            self._begin(rec.t_s)
            if self._log is None:
                return
        assert self._log is not None and self.current is not None
        self._log.write(rec)
        self.current.add(rec)
        if not rec.armed:
            self.end("disarmed")

    def _begin(self, t_s: float) -> None:
        files = flight_files(self.directory)
        seq = files[-1][0] + 1 if files else 1
        stamp = time.strftime("%Y%m%dT%H%M%SZ", time.gmtime(self._utc()))
        path = self.directory / f"flight-{seq:05d}-{stamp}.csv"
        self.current = FlightSummary(seq, path, t_s)
        try:
            self._log = FlightLog(path, self.obstacle_ids)
        except OSError as exc:
            self.failed = exc.strerror or str(exc)
            logger.error("flight %d cannot be recorded: %s: %s", seq, path, self.failed)
            return
        self.failed = None
        self.flights += 1
        logger.info("flight %d: recording to %s", seq, path)

    def end(self, why: str) -> FlightSummary | None:
        """Close the current flight (if any), log its summary, rotate; return the summary."""
        log, summary = self._log, self.current
        self._log, self.current = None, None
        if log is None or summary is None:
            return None
        log.close()
        summary.ended = why
        if log.failed is not None:
            summary.ended += f"; the log stopped writing: {log.failed}"
        logger.info("%s", summary.line())
        self.rotate(keep=summary.path)
        return summary

    def rotate(self, keep: Path | None = None) -> list[Path]:
        """Delete the oldest flights beyond the count and size limits; return what went."""
        files = flight_files(self.directory)
        sizes = [_size(p) + _size(sidecar_path(p)) for _, p in files]
        total = sum(sizes)
        removed: list[Path] = []
        for (_, p), size in zip(files, sizes, strict=True):
            if len(files) - len(removed) <= self.max_flights and total <= self.max_total_bytes:
                break
            if p == keep:
                continue
            for f in (p, sidecar_path(p)):
                try:
                    f.unlink(missing_ok=True)
                except OSError as exc:
                    logger.warning("cannot delete old flight log %s: %s", f, exc.strerror or exc)
            removed.append(p)
            total -= size
        if removed:
            logger.info("flight logs: deleted %d old flight(s), %s", len(removed),
                        ", ".join(p.name for p in removed))  # fmt: skip
        return removed
