"""Keep-in limits: where the vehicle must stay (a minimum height, a geofence box or cylinder).

A `KeepIn` is a set of half-spaces of position, each inside where n.p + c >= 0 with |n| = 1 (so
n.p + c is the distance to its boundary), and at most one vertical cylinder, inside where the
horizontal distance to its axis is at most its radius. Every part carries a group name
(``floor``, ``fence``) so that a simulation can tell which limit was crossed.

The default law's safety filter keeps the vehicle inside with the same lag-aware second-order
barrier as the obstacles (`companion.control.kernel.keep_in_rows`), a margin inside the limits
(`SafetyParams.keep_in_margin_m`): the daemon's failsafes at the limits themselves stay the
last resort. Heights are above home: NED z = -height. Pure.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

from companion.types import FloatArray


@dataclass(frozen=True, slots=True)
class Plane:
    """The half-space n.p + c >= 0 of NED positions p (|n| = 1; n.p + c is a distance, m)."""

    nx: float
    ny: float
    nz: float
    c: float
    group: str


@dataclass(frozen=True, slots=True)
class Cylinder:
    """The vertical cylinder of radius ``radius_m`` around the axis at (north, east)."""

    north_m: float
    east_m: float
    radius_m: float
    group: str


@dataclass(frozen=True, slots=True)
class KeepIn:
    """Where the vehicle must stay: half-spaces and at most one vertical cylinder.

    Build with `floor`, `box`, `cylinder` and combine with ``&``.
    """

    planes: tuple[Plane, ...] = ()
    cylinder: Cylinder | None = None

    @staticmethod
    def floor(min_height_m: float, group: str = "floor") -> KeepIn:
        """At least ``min_height_m`` above home (NED z <= -min_height_m)."""
        return KeepIn((Plane(0.0, 0.0, -1.0, -min_height_m, group),))

    @staticmethod
    def box(
        min_ned_m: tuple[float, float, float],
        max_ned_m: tuple[float, float, float],
        group: str = "fence",
    ) -> KeepIn:
        """Inside an axis-aligned NED box."""
        planes = []
        for axis in range(3):
            n = [0.0, 0.0, 0.0]
            n[axis] = 1.0
            planes.append(Plane(n[0], n[1], n[2], -min_ned_m[axis], group))  # p >= min
            planes.append(Plane(-n[0], -n[1], -n[2], max_ned_m[axis], group))  # p <= max
        return KeepIn(tuple(planes))

    @staticmethod
    def vertical_cylinder(
        center_ne_m: tuple[float, float],
        radius_m: float,
        min_height_m: float,
        max_height_m: float,
        group: str = "fence",
    ) -> KeepIn:
        """Inside a vertical cylinder between two heights above home."""
        bottom = Plane(0.0, 0.0, -1.0, -min_height_m, group)  # height >= min
        top = Plane(0.0, 0.0, 1.0, max_height_m, group)  # height <= max
        return KeepIn((bottom, top), Cylinder(center_ne_m[0], center_ne_m[1], radius_m, group))

    def __and__(self, other: KeepIn) -> KeepIn:
        """Inside both (at most one of them may have a cylinder)."""
        if self.cylinder is not None and other.cylinder is not None:
            raise ValueError("a keep-in takes at most one cylinder")
        return KeepIn(self.planes + other.planes, self.cylinder or other.cylinder)

    @property
    def groups(self) -> tuple[str, ...]:
        """The group names, in order of first appearance."""
        names = [p.group for p in self.planes]
        if self.cylinder is not None:
            names.append(self.cylinder.group)
        return tuple(dict.fromkeys(names))

    def margins_m(self, pos_ned_m: FloatArray | list[float]) -> dict[str, float]:
        """Per group, the distance from ``pos_ned_m`` to the nearest boundary (< 0: outside)."""
        x, y, z = (float(v) for v in pos_ned_m)
        out: dict[str, float] = {}
        for p in self.planes:
            d = p.nx * x + p.ny * y + p.nz * z + p.c
            out[p.group] = min(out.get(p.group, math.inf), d)
        cyl = self.cylinder
        if cyl is not None:
            d = cyl.radius_m - math.hypot(x - cyl.north_m, y - cyl.east_m)
            out[cyl.group] = min(out.get(cyl.group, math.inf), d)
        return out

    def margin_m(self, pos_ned_m: FloatArray | list[float]) -> float:
        """Distance to the nearest boundary of any group (< 0: outside; inf: no limits)."""
        return min(self.margins_m(pos_ned_m).values(), default=math.inf)

    def shrunk(self, margin_m: float) -> KeepIn:
        """The same limits moved ``margin_m`` inward.

        Raises:
            ValueError: The cylinder is not wider than twice the margin.
        """
        planes = tuple(Plane(p.nx, p.ny, p.nz, p.c - margin_m, p.group) for p in self.planes)
        cyl = self.cylinder
        if cyl is not None:
            if cyl.radius_m <= margin_m:
                raise ValueError(f"a keep-in cylinder of radius {cyl.radius_m} m has no room "
                                 f"inside a {margin_m} m margin")  # fmt: skip
            cyl = Cylinder(cyl.north_m, cyl.east_m, cyl.radius_m - margin_m, cyl.group)
        return KeepIn(planes, cyl)

    def plane_array(self) -> list[float]:
        """The planes flat, ``nx, ny, nz, c`` each (the kernel's layout)."""
        return [v for p in self.planes for v in (p.nx, p.ny, p.nz, p.c)]
