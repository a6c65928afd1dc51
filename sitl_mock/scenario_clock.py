"""The scenario clock: when the scripted obstacles' time starts (pure, no I/O).

Three modes:

* ``boot`` (default): script time is ``t_sim - scenario_t0_s``, running from the mock's start.
* ``at-start``: the obstacles stay at their t = 0 state (not moving: velocity zero) until the
  vehicle is first airborne within ``start_tolerance_m`` of the scenario's start position (in the
  air, where the scenario begins); that physics step is script time 0. A demo spends several
  seconds arming and climbing, so obstacles timed for the scenario (paper Section 4.1's cross
  the path 1.4-3.3 s after the start) would otherwise have long passed.
* ``world``: one clock shared by several processes (a fleet's mocks and its world publisher,
  `sitl_mock.world`): script time 0 is a UTC instant, the world epoch. Each process maps it to
  its own sim time with `anchor` (and again whenever its sim-to-UTC map moves); before the epoch
  the obstacles stand still at their t = 0 state, as with ``at-start``.

The ground truth (clearances), the published tracks and the report all read the same clock; the
tracks' stamps stay the true measurement times (only what is measured changes).
"""

from __future__ import annotations

import math
from collections.abc import Iterable, Sequence
from typing import Literal

__all__ = ["ClockMode", "ScenarioClock"]

ClockMode = Literal["boot", "at-start", "world"]


class ScenarioClock:
    """Maps mock sim time to the obstacles' script time.

    Args:
        mode: ``boot``, ``at-start`` or ``world`` (see the module docstring).
        t0_s: ``boot`` only: sim time at which script time reads zero.
        start_pos_ned_m: ``at-start`` only: the scenario's start position (in the air), NED m.
        start_tolerance_m: ``at-start`` only: how close to it counts as "at the start".

    Raises:
        ValueError: ``at-start`` without a start position, or bad values.
    """

    def __init__(
        self,
        mode: ClockMode = "boot",
        *,
        t0_s: float = 0.0,
        start_pos_ned_m: Sequence[float] | None = None,
        start_tolerance_m: float = 0.5,
    ) -> None:
        if mode not in ("boot", "at-start", "world"):
            raise ValueError(f"scenario_clock must be boot, at-start or world, got {mode!r}")
        if not (math.isfinite(start_tolerance_m) and start_tolerance_m > 0.0):
            raise ValueError(f"start_tolerance_m must be > 0, got {start_tolerance_m}")
        self.mode: ClockMode = mode
        self.start_tolerance_m = start_tolerance_m
        self.start_pos_ned_m: tuple[float, float, float] | None = None
        if mode == "at-start":
            if start_pos_ned_m is None:
                raise ValueError("scenario_clock at-start needs the scenario's start position")
            if t0_s != 0.0:
                raise ValueError("scenario_clock at-start sets t0 itself: scenario_t0_s must be 0")
            x, y, z = (float(v) for v in start_pos_ned_m)
            self.start_pos_ned_m = (x, y, z)
        self.t0_s: float | None = t0_s if mode == "boot" else None
        """Sim time of script time 0 (None while an ``at-start`` clock waits for the start, or
        a ``world`` clock for its `anchor`)."""

    def anchor(self, t0_s: float) -> None:
        """``world`` only: the sim time at which the world epoch is (again) reached."""
        if self.mode != "world":
            raise ValueError(f"only a world clock is anchored, this one is {self.mode}")
        if not math.isfinite(t0_s):
            raise ValueError(f"world clock anchor must be finite, got {t0_s}")
        self.t0_s = t0_s

    @property
    def started(self) -> bool:
        """True once script time runs (always for ``boot``)."""
        return self.t0_s is not None

    def observe(self, now_s: float, pos_ned_m: Iterable[float], on_ground: bool) -> bool:
        """Fold in one physics step of the vehicle's true state; True on the step that starts it."""
        if self.mode != "at-start" or self.t0_s is not None or on_ground:
            return False
        assert self.start_pos_ned_m is not None
        if math.dist([float(v) for v in pos_ned_m], self.start_pos_ned_m) > self.start_tolerance_m:
            return False
        self.t0_s = now_s
        return True

    def script_time(self, now_s: float) -> float:
        """Script time at sim time ``now_s`` (0 while waiting for, or before, the start)."""
        if self.t0_s is None:
            return 0.0
        if self.mode == "boot":
            return now_s - self.t0_s
        return max(0.0, now_s - self.t0_s)

    def moving(self, now_s: float) -> bool:
        """False while an ``at-start`` or ``world`` clock holds the obstacles at t = 0."""
        if self.mode == "boot":
            return True
        return self.t0_s is not None and now_s > self.t0_s
