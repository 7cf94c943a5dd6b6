"""The executor's exception root.

Grouped by what the caller can do: fix the input (``exit_code = 2``), or look at
the vehicle / try again (``exit_code = 1``).
"""

from __future__ import annotations

from onboard.common.errors import ConfigError, OnboardError

__all__ = ["CommandRefused", "ConfigError", "ExecutorError", "PlanRejected", "PreflightFailed",
           "UploadFailed"]


class ExecutorError(OnboardError):
    """Root of everything the mission executor raises (below ``onboard``'s one root)."""

    exit_code = 1


class PlanRejected(ExecutorError):
    """The plan file is not one the executor will fly; nothing was sent to the vehicle."""

    exit_code = 2


class CommandRefused(ExecutorError):
    """A mission command that does not apply in the current state (pause while idle, ...)."""

    exit_code = 1


class PreflightFailed(ExecutorError):
    """A pre-start check failed; the vehicle was not armed or switched to AUTO."""

    exit_code = 1


class UploadFailed(ExecutorError):
    """The mission upload or its read-back verification failed."""

    exit_code = 1
