"""The simulator's exception root.

Bad input (a map that is not a water polygon, a malformed URL or fault) carries
``exit_code = 2``; failures at run time (a port that cannot be bound) ``exit_code = 1``.
"""

from __future__ import annotations

from onboard.common.errors import OnboardError


class SimError(OnboardError):
    """Root of every error the simulator raises on purpose."""

    exit_code = 1


class SimConfigError(SimError):
    """Bad input: a file, a field or a value the simulator cannot use."""

    exit_code = 2


class SimRuntimeError(SimError):
    """A failure while running: a port in use, a device that went away."""

    exit_code = 1
