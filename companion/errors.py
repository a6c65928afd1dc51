"""Small exception hierarchy: one base, specific errors that also subclass the matching builtin."""

from __future__ import annotations


class CompanionError(Exception):
    """Base of every error raised on purpose by blf-companion."""


class ConfigError(CompanionError, ValueError):
    """A configuration file is unreadable or invalid.

    Attributes:
        path: The config file.
        problems: ``(field_path, reason)`` pairs, one per invalid field.
    """

    def __init__(self, path: str, problems: list[tuple[str, str]]) -> None:
        self.path = path
        self.problems = problems
        lines = "\n".join(f"  {field}: {reason}" for field, reason in problems)
        super().__init__(f"invalid config {path}:\n{lines}")


class LinkError(CompanionError, ConnectionError):
    """A MAVLink or Zenoh link could not be opened or was lost."""


class DependencyError(CompanionError, ImportError):
    """An optional dependency that the configuration asks for is not installed."""
