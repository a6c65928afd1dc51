"""`TrackSource`: the live track table as the daemon's `ObstacleSource` (pure, no clocks).

``snapshot(now_s)`` returns the tracks predicted to the tick and ``fresh=False`` when any
required source has been silent for longer than its timeout, so the daemon's failsafe
(``obstacles_stale``) fires on a dead radar link instead of flying on an empty table.
Without required sources there is no way to tell "no obstacles" from "no link": the snapshot
is then always fresh, which is only right when obstacle tracks are advisory.
"""

from __future__ import annotations

from collections.abc import Callable, Iterable

from companion.tracks.table import TrackTable
from companion.types import Obstacles, ObstacleSnapshot

__all__ = ["TrackSource"]


class TrackSource:
    """Adapts a `TrackTable` to ``companion.daemon.obstacles.ObstacleSource``.

    ``now_s`` must be on the same monotonic clock the subscriber stamps receipts with
    (``time.monotonic``, which is also asyncio's ``loop.time()`` on Linux).

    Args:
        table: The table fed by `companion.tracks.zenoh_io.TrackSubscriber`.
        required_sources: Sources that must keep delivering for the snapshot to be fresh.
        source_timeout_s: Longest silence of a required source, seconds.
        vehicle_position: Returns the vehicle's NED position (or None if unknown), used to keep
            the nearest tracks and order them.
        vehicle_radius_m: Added to every radius, as for scripted obstacles, so the controller
            can treat the vehicle as a point (track radii describe the object alone).
    """

    def __init__(
        self,
        table: TrackTable,
        *,
        required_sources: Iterable[str] = (),
        source_timeout_s: float = 1.0,
        vehicle_position: Callable[[], Iterable[float] | None] = lambda: None,
        vehicle_radius_m: float = 0.0,
    ) -> None:
        if not vehicle_radius_m >= 0.0:
            raise ValueError(f"vehicle_radius_m must be >= 0, got {vehicle_radius_m!r}")
        self.table = table
        self.required_sources = tuple(required_sources)
        self.source_timeout_s = source_timeout_s
        self._vehicle_position = vehicle_position
        self.vehicle_radius_m = vehicle_radius_m
        self.silent: tuple[str, ...] = ()
        """The required sources found silent by the last snapshot (for logs and telemetry)."""

    def snapshot(self, now_s: float) -> ObstacleSnapshot:
        """Obstacles predicted to monotonic ``now_s``; fresh iff no required source is silent."""
        obstacles = self.table.obstacles(now_s, self._vehicle_position())
        if self.vehicle_radius_m > 0.0 and obstacles.count:
            obstacles = Obstacles(
                obstacles.pos_ned_m,
                obstacles.vel_ned_m_s,
                obstacles.radius_m + self.vehicle_radius_m,
                obstacles.ids,
            )
        self.silent = self.table.silent_sources(self.required_sources, now_s, self.source_timeout_s)
        return ObstacleSnapshot(obstacles, fresh=not self.silent)
