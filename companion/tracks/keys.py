"""Zenoh key expressions of the track layer (pure string work, no zenoh import).

Layout, with a configurable ``prefix`` (default ``blf``)::

    <prefix>/@v1/obstacles/<source>/<id>        one obstacle track (schema v1, JSON)
    <prefix>/@v1/vehicles/<vehicle_id>/state     a vehicle's own state, as a v1 track
    <prefix>/@v1/vehicles/<vehicle_id>/telemetry a vehicle's telemetry summary (JSON)

Subscribers use ``<prefix>/@v1/obstacles/**``. ``@v1`` is a Zenoh *verbatim* chunk: wildcards
never match it, so ``<prefix>/**`` does not mix schema versions and a future ``@v2`` lives beside
``@v1`` without confusing old subscribers.
"""

from __future__ import annotations

import re
from dataclasses import dataclass
from enum import StrEnum
from typing import Final

from companion.tracks.schema import ID_PATTERN, SCHEMA_VERSION

__all__ = ["PREFIX_PATTERN", "KeyKind", "KeySpace", "ParsedKey"]

PREFIX_PATTERN: Final = r"^[A-Za-z0-9_.-]+(/[A-Za-z0-9_.-]+)*$"
"""A prefix: one or more plain chunks (no wildcards, no verbatim ``@`` chunks)."""

_ID_RE = re.compile(ID_PATTERN)
_PREFIX_RE = re.compile(PREFIX_PATTERN)
VERSION_CHUNK: Final = f"@v{SCHEMA_VERSION}"


class KeyKind(StrEnum):
    """What a key expression addresses."""

    OBSTACLE = "obstacle"
    VEHICLE_STATE = "vehicle_state"
    VEHICLE_TELEMETRY = "vehicle_telemetry"


@dataclass(frozen=True, slots=True)
class ParsedKey:
    """A parsed key expression.

    Attributes:
        kind: Obstacle track, vehicle state or vehicle telemetry.
        source: The obstacle source, or the vehicle id for vehicle keys.
        id: The track id, or the vehicle id for vehicle keys.
    """

    kind: KeyKind
    source: str
    id: str


@dataclass(frozen=True, slots=True)
class KeySpace:
    """Builds and parses the key expressions under one prefix.

    Args:
        prefix: Leading chunks, e.g. ``blf`` or ``site3/blf``.

    Raises:
        ValueError: the prefix is not a plain key expression (``PREFIX_PATTERN``).
    """

    prefix: str = "blf"

    def __post_init__(self) -> None:
        if not _PREFIX_RE.fullmatch(self.prefix):
            raise ValueError(f"invalid key prefix {self.prefix!r}")

    @property
    def root(self) -> str:
        """``<prefix>/@v1``."""
        return f"{self.prefix}/{VERSION_CHUNK}"

    def obstacle(self, source: str, track_id: str) -> str:
        """Key of one obstacle track."""
        _check_chunk(source)
        _check_chunk(track_id)
        return f"{self.root}/obstacles/{source}/{track_id}"

    def obstacles_wildcard(self) -> str:
        """Every obstacle of every source."""
        return f"{self.root}/obstacles/**"

    def obstacles_of(self, source: str) -> str:
        """Every obstacle of one source."""
        _check_chunk(source)
        return f"{self.root}/obstacles/{source}/*"

    def vehicle_state(self, vehicle_id: str) -> str:
        """Key of a vehicle's own state track."""
        _check_chunk(vehicle_id)
        return f"{self.root}/vehicles/{vehicle_id}/state"

    def vehicles_state_wildcard(self) -> str:
        """Every vehicle's state (for a fleet: other members as obstacles)."""
        return f"{self.root}/vehicles/*/state"

    def vehicle_telemetry(self, vehicle_id: str) -> str:
        """Key of a vehicle's telemetry summary."""
        _check_chunk(vehicle_id)
        return f"{self.root}/vehicles/{vehicle_id}/telemetry"

    def parse(self, key_expr: str) -> ParsedKey | None:
        """Parse a concrete key expression under this prefix, or return None if it is not one."""
        head = self.root + "/"
        if not key_expr.startswith(head):
            return None
        parts = key_expr[len(head) :].split("/")
        if len(parts) == 3 and parts[0] == "obstacles":
            kind, source, track_id = KeyKind.OBSTACLE, parts[1], parts[2]
        elif len(parts) == 3 and parts[0] == "vehicles" and parts[2] == "state":
            kind, source, track_id = KeyKind.VEHICLE_STATE, parts[1], parts[1]
        elif len(parts) == 3 and parts[0] == "vehicles" and parts[2] == "telemetry":
            kind, source, track_id = KeyKind.VEHICLE_TELEMETRY, parts[1], parts[1]
        else:
            return None
        if not (_ID_RE.fullmatch(source) and _ID_RE.fullmatch(track_id)):
            return None
        return ParsedKey(kind, source, track_id)


def _check_chunk(chunk: str) -> None:
    if not _ID_RE.fullmatch(chunk):
        raise ValueError(f"invalid key chunk {chunk!r} (expected {ID_PATTERN})")
