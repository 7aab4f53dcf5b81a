"""Errors of the teleop layer: one line naming the problem, printed by the CLI."""

from twin.errors import TwinError


class SessionError(TwinError):
    """A session file that cannot be written or read as asked."""


class DeviceError(TwinError):
    """An input device that is missing or misconfigured."""
