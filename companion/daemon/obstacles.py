"""Where the daemon's obstacles come from: the interface, and the scripted source.

Every source answers ``snapshot(now_s) -> ObstacleSnapshot``: the obstacles at the tick's
monotonic time, and whether the source is healthy (fresh). The scripted source (obstacles from
the config, moving by the closed-form motions of `companion.scenario`) is always fresh; the live
Zenoh track table (`companion.tracks.source.TrackSource`) implements the same method and reports
``fresh=False`` when a required source falls silent. `CombinedSource` merges several sources
(``obstacles_from: both``); `UnavailableSource` stands in until a live source is open.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Sequence
from typing import Protocol

import numpy as np

from companion.scenario import ScriptedObstacle, obstacles_at
from companion.types import Obstacles, ObstacleSnapshot


class ObstacleSource(Protocol):
    """Anything that tells the controller where the obstacles are now."""

    def snapshot(self, now_s: float) -> ObstacleSnapshot:
        """Obstacles at monotonic time ``now_s``."""
        ...


class ScriptedSource:
    """Scripted obstacles on a scenario clock.

    Args:
        obstacles: The scripted obstacles (radii already inflated by the vehicle's radius).
        scenario_clock: Maps the tick's monotonic time to scenario time, or returns None while
            the clock is not yet known (then the snapshot is empty and not fresh).
    """

    def __init__(
        self,
        obstacles: Sequence[ScriptedObstacle],
        scenario_clock: Callable[[float], float | None],
    ) -> None:
        self.obstacles = tuple(obstacles)
        self._clock = scenario_clock

    def snapshot(self, now_s: float) -> ObstacleSnapshot:
        """See `ObstacleSource.snapshot`."""
        t = self._clock(now_s)
        if t is None:
            return ObstacleSnapshot(Obstacles.empty(), fresh=not self.obstacles)
        return ObstacleSnapshot(obstacles_at(self.obstacles, t), fresh=True, scenario_t_s=t)


class UnavailableSource:
    """A source that is not open (yet): no obstacles, never fresh (a failsafe input)."""

    def snapshot(self, now_s: float) -> ObstacleSnapshot:
        """See `ObstacleSource.snapshot`."""
        return ObstacleSnapshot(Obstacles.empty(), fresh=False)


class CombinedSource:
    """Several sources as one: their obstacles stacked, fresh only if every part is fresh.

    Args:
        parts: The sources, in the order their obstacles are stacked.
    """

    def __init__(self, parts: Sequence[ObstacleSource]) -> None:
        self.parts = tuple(parts)

    def snapshot(self, now_s: float) -> ObstacleSnapshot:
        """See `ObstacleSource.snapshot`."""
        snaps = [p.snapshot(now_s) for p in self.parts]
        fresh = all(s.fresh for s in snaps)
        scenario_t = next(
            (s.scenario_t_s for s in snaps if math.isfinite(s.scenario_t_s)), math.nan
        )
        full = [s.obstacles for s in snaps if s.obstacles.count]
        if len(full) <= 1:
            obstacles = full[0] if full else Obstacles.empty()
            return ObstacleSnapshot(obstacles, fresh=fresh, scenario_t_s=scenario_t)
        merged = Obstacles(
            np.concatenate([o.pos_ned_m for o in full]),
            np.concatenate([o.vel_ned_m_s for o in full]),
            np.concatenate([o.radius_m for o in full]),
            tuple(i for o in full for i in o.ids),
        )
        return ObstacleSnapshot(merged, fresh=fresh, scenario_t_s=scenario_t)
