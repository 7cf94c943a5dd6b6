"""The vehicle link's exception root."""

from __future__ import annotations

from onboard.common.errors import OnboardError


class VehicleError(OnboardError):
    """Root of everything the vehicle link raises."""

    exit_code = 1


class LinkConfigError(VehicleError):
    """A connection URL or link setting that cannot work."""

    exit_code = 2


class LinkTimeout(VehicleError, TimeoutError):
    """The autopilot did not answer within the deadline (a ``TimeoutError`` too)."""


class NotConnected(VehicleError):
    """A command was attempted while no autopilot is connected."""


class CommandRejected(VehicleError):
    """The autopilot answered a command with something other than ACCEPTED."""

    def __init__(self, message: str, result: int | None = None) -> None:
        super().__init__(message)
        self.result = result


class MissionTransferError(VehicleError):
    """A mission upload or download failed."""
