"""Field overrides from the command line and the environment, validated like the file.

Operators change a few fields in the field without editing the mission file: the link URL, the
log level and format, and which mission file to fly. Each comes from the command line or from
an environment variable (``/etc/blf-companion/environment`` under systemd); the command line
wins over the environment, which wins over the file:

=========================  =====================  ==================
variable                   command line           field
=========================  =====================  ==================
``BLF_MISSION``            ``run MISSION``        (the mission file)
``BLF_CONNECTION_URL``     ``--url``              ``connection.url``
``BLF_LOG_LEVEL``          ``--log-level``        ``log.level``
``BLF_LOG_FORMAT``         ``--log-format``       ``log.format``
=========================  =====================  ==================

An override is written into the file's data before validation, so it passes the same checks
and a bad one is reported with its field path and where it came from:
``connection.url (from BLF_CONNECTION_URL): expected udpin:H:P, ...``.
"""

from __future__ import annotations

import copy
import os
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from companion.config import read_yaml
from companion.config.mission import Mission, mission_from_dict
from companion.errors import ConfigError

__all__ = [
    "ENV_FIELDS",
    "MISSION_ENV",
    "Override",
    "apply_overrides",
    "collect_overrides",
    "load_mission_with",
]

MISSION_ENV = "BLF_MISSION"
"""The mission file, when the command line names none."""

ENV_FIELDS: dict[str, tuple[str, ...]] = {
    "BLF_CONNECTION_URL": ("connection", "url"),
    "BLF_LOG_LEVEL": ("log", "level"),
    "BLF_LOG_FORMAT": ("log", "format"),
}
"""Environment variable -> the field it overrides."""

_LOWERED = {("log", "level"), ("log", "format")}
"""Fields whose values are case-insensitive (``BLF_LOG_LEVEL=DEBUG`` works)."""


@dataclass(frozen=True, slots=True)
class Override:
    """One field set from outside the file.

    Attributes:
        path: The field, e.g. ``("connection", "url")``.
        value: Its value.
        origin: Where it came from (``--url``, ``BLF_CONNECTION_URL``), for error messages.
    """

    path: tuple[str, ...]
    value: Any
    origin: str

    @property
    def field(self) -> str:
        """The field path as errors print it (``connection.url``)."""
        return ".".join(self.path)


def collect_overrides(
    cli: Mapping[tuple[str, ...], tuple[str, str | None]] | None = None,
    env: Mapping[str, str] | None = None,
) -> list[Override]:
    """The overrides in force, lowest precedence first.

    Args:
        cli: Field -> (option name, value or None if not given).
        env: The environment (``os.environ`` by default); empty variables are ignored.
    """
    env = os.environ if env is None else env
    out: list[Override] = []
    for name, path in ENV_FIELDS.items():
        value = env.get(name, "")
        if value:
            out.append(Override(path, value, name))
    for path, (option, given) in (cli or {}).items():
        if given is not None:
            out.append(Override(path, given, option))
    return [
        Override(o.path, o.value.lower() if o.path in _LOWERED else o.value, o.origin)
        for o in out
    ]


def apply_overrides(data: Mapping[str, Any], overrides: Sequence[Override]) -> dict[str, Any]:
    """A copy of ``data`` with every override written in (later ones win)."""
    out = copy.deepcopy(dict(data))
    for o in overrides:
        node: Any = out
        for key in o.path[:-1]:
            child = node.get(key) if isinstance(node, dict) else None
            if not isinstance(child, dict):
                child = {}
                node[key] = child
            node = child
        node[o.path[-1]] = o.value
    return out


def load_mission_with(path: str | Path, overrides: Sequence[Override] = ()) -> Mission:
    """Read a mission file, apply ``overrides`` and validate the result.

    Raises:
        ConfigError: naming every bad field; a field set by an override says by which.
    """
    p = Path(path)
    data = apply_overrides(read_yaml(p), overrides)
    try:
        return mission_from_dict(data, str(p), p.parent)
    except ConfigError as exc:
        origins = {o.field: o.origin for o in overrides}  # the last override of a field wins
        problems = [
            (f"{f} (from {origins[f]})" if f in origins else f, why) for f, why in exc.problems
        ]
        raise ConfigError(exc.path, problems) from exc
