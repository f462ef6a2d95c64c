"""Exceptions of the planner package: one base class, subclasses that carry their fields."""

from __future__ import annotations

__all__ = ["PlannerError", "ConfigError", "ScenarioError"]


class PlannerError(Exception):
    """Base class of every error the planner raises on purpose."""


class ConfigError(PlannerError, ValueError):
    """A configuration value is out of range.

    Attributes: ``field`` (name of the offending field), ``value``, ``expected``.
    """

    def __init__(self, field: str, value: object, expected: str) -> None:
        self.field = field
        self.value = value
        self.expected = expected
        super().__init__(f"{field} = {value!r}: expected {expected}")


class ScenarioError(PlannerError, ValueError):
    """A scenario file or name cannot be used.

    Attributes: ``source`` (file path or scenario name), ``field`` (dotted path of the
    offending field, or ``None`` for the whole file) and ``expected``.
    """

    def __init__(self, source: str, field: str | None, expected: str) -> None:
        self.source = source
        self.field = field
        self.expected = expected
        where = f"{source}: {field}" if field else f"{source}"
        super().__init__(f"{where}: {expected}")


class KeyFileError(PlannerError, ValueError):
    """A signing key file that cannot be used. Attributes: ``path``, ``expected`` (what
    it should be, e.g. "a regular file")."""

    def __init__(self, path: str, expected: str) -> None:
        self.path = path
        self.expected = expected
        super().__init__(f"{path}: expected {expected}")

