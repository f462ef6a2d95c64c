"""Exceptions of the bridge: one base class, subclasses that carry their fields.

Every error the bridge raises on purpose is a :class:`GcsError`; its ``str`` is one line
that names what was wrong, and :mod:`gcs.cli` prints it and exits with status 2.
"""

from __future__ import annotations

__all__ = ["GcsError", "GcsConfigError", "LinkUrlError", "LinkOpenError",
           "VehiclesMissingError", "PlannerLoadError", "SitlError", "RecordingError",
           "ViewerError"]


class GcsError(Exception):
    """Base class of every error the bridge raises on purpose."""


class GcsConfigError(GcsError, ValueError):
    """A setting is out of range. Attributes: ``field``, ``value``, ``expected``."""

    def __init__(self, field: str, value: object, expected: str) -> None:
        self.field = field
        self.value = value
        self.expected = expected
        super().__init__(f"{field} = {value!r}: expected {expected}")


class LinkUrlError(GcsError, ValueError):
    """A link URL cannot be parsed. Attributes: ``url``, ``expected``."""

    def __init__(self, url: str, expected: str) -> None:
        self.url = url
        self.expected = expected
        super().__init__(f"link {url!r}: expected {expected}")


class LinkOpenError(GcsError, OSError):
    """A link cannot be opened (port in use, no such device, connection refused).

    Attributes: ``url``, ``reason``.
    """

    def __init__(self, url: str, reason: str) -> None:
        self.url = url
        self.reason = reason
        super().__init__(f"cannot open link {url}: {reason}")


class VehiclesMissingError(GcsError):
    """Fewer vehicles than expected appeared. Attributes: ``expected`` (count),
    ``seen`` (sorted sysids heard), ``missing`` (sysids expected but not heard, when the
    expected sysids are known), ``timeout`` (s)."""

    def __init__(self, expected: int, seen: list[int], missing: list[int],
                 timeout: float) -> None:
        self.expected = expected
        self.seen = seen
        self.missing = missing
        self.timeout = timeout
        names = ", ".join(map(str, missing)) if missing else "unknown sysids"
        super().__init__(f"{len(seen)} of {expected} vehicles appeared within {timeout:g} s; "
                         f"missing sysids: {names}")


class PlannerLoadError(GcsError):
    """The planner, its model or the scenario cannot be loaded.

    Attributes: ``what`` (planner name or scenario), ``reason``.
    """

    def __init__(self, what: str, reason: str) -> None:
        self.what = what
        self.reason = reason
        super().__init__(f"{what}: {reason}")


class SitlError(GcsError):
    """The built-in simulator could not be started or stopped. Attribute: ``reason``."""

    def __init__(self, reason: str) -> None:
        self.reason = reason
        super().__init__(f"flock-sim: {reason}")


class RecordingError(GcsError):
    """A recording cannot be reviewed (missing, truncated, not a rerun file).
    Attributes: ``path``, ``reason``."""

    def __init__(self, path: str, reason: str) -> None:
        self.path = path
        self.reason = reason
        super().__init__(f"{path}: {reason}")


class ViewerError(GcsError):
    """The rerun viewer cannot start or answer. Attribute: ``reason`` (with what to do)."""

    def __init__(self, reason: str) -> None:
        self.reason = reason
        super().__init__(f"rerun viewer: {reason}")
