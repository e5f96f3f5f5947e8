"""The single exception tree of cellctl.

Expected outcomes (an unreachable pose, a missed detection) are values, not exceptions.
These classes are for broken contracts: a device that answers garbage, a config that
does not parse, a call that cannot be made. Each class carries the data a user needs.
"""

from __future__ import annotations


class CellError(Exception):
    """Root of every error cellctl raises on purpose."""


class ConfigError(CellError):
    """A configuration file is missing, unreadable, malformed or out of range."""

    def __init__(self, file: str, key: str, expected: str) -> None:
        self.file = file
        self.key = key
        self.expected = expected
        where = f"{file}: {key}" if key else file
        super().__init__(f"{where}: {expected}")


class DriverError(CellError):
    """A device could not do what was asked."""

    def __init__(self, message: str, device: str = "") -> None:
        self.device = device
        super().__init__(f"{device}: {message}" if device else message)


class DriverTimeout(DriverError):
    """A device did not answer within the allowed time."""

    def __init__(self, message: str, device: str = "", timeout_s: float = 0.0) -> None:
        self.timeout_s = timeout_s
        super().__init__(message, device)


class DriverProtocolError(DriverError):
    """A device answered with bytes that break its protocol; ``data`` holds them."""

    def __init__(self, message: str, device: str = "", data: bytes = b"") -> None:
        self.data = data
        super().__init__(message, device)


class DeviceUnavailable(DriverError):
    """A device is not there: unplugged, refused, or its port does not exist."""


class PlanningError(CellError):
    """Planning was called with inputs that break its contract (not: no solution found)."""


class PerceptionError(CellError):
    """Perception was called with inputs that break its contract (not: nothing detected)."""


class JobStoreError(CellError):
    """The job store cannot be opened or a transition would break a job's lifecycle."""
