"""Exceptions of the simulator: one base class, subclasses that carry their fields."""

from __future__ import annotations

__all__ = ["SimError", "SimConfigError", "PortInUseError", "LinkError"]


class SimError(Exception):
    """Base class of every error the simulator raises on purpose."""


class SimConfigError(SimError, ValueError):
    """A simulator setting is out of range.

    Attributes: ``field`` (flag or field name), ``value``, ``expected``.
    """

    def __init__(self, field: str, value: object, expected: str) -> None:
        self.field = field
        self.value = value
        self.expected = expected
        super().__init__(f"{field} = {value!r}: expected {expected}")


class PortInUseError(SimError, OSError):
    """A port the simulator must listen on cannot be bound.

    Attributes: ``protocol`` ("UDP" or "TCP"), ``host``, ``port``, ``reason``.
    """

    def __init__(self, protocol: str, host: str, port: int, reason: str) -> None:
        self.protocol = protocol
        self.host = host
        self.port = port
        self.reason = reason
        super().__init__(f"cannot listen on {protocol} {host}:{port}: {reason}")


class LinkError(SimError):
    """A link specification cannot be used. Attributes: ``spec``, ``expected``."""

    def __init__(self, spec: str, expected: str) -> None:
        self.spec = spec
        self.expected = expected
        super().__init__(f"link {spec!r}: expected {expected}")
