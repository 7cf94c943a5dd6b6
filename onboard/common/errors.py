"""The errors of the ``onboard`` package, below the one root ``RiverineError``.

Grouped by what the caller can do about it: ``exit_code`` 2 means the input was
wrong (fix the file or the command line), 1 means something failed at run time
(a device, the link, the disk). The ``riverine`` dispatcher prints the message and
exits with the code.

``OnboardError`` holds the executor's, the vehicle link's, the recorder's and the
simulator's errors; it, ``missions.errors.MissionsError`` and
``drivers.errors.DriverError`` are below ``drivers.shared.errors.RiverineError``, the
one class the two places that turn an error into an exit code or an answer (the CLI
and the control server) catch.
"""

from __future__ import annotations

from drivers.shared.errors import RiverineError


class OnboardError(RiverineError):
    """Every error raised on purpose by ``onboard``."""

    exit_code = 1


class ConfigError(OnboardError):
    """The configuration is invalid; the message names every bad key and value."""

    exit_code = 2

    def __init__(self, problems: list[str], source: str = "configuration") -> None:
        self.problems = list(problems)
        self.source = source
        lines = "\n  ".join(self.problems)
        super().__init__(f"{source}: {len(self.problems)} error(s):\n  {lines}")


class ControlError(OnboardError):
    """The control socket could not be reached or answered with an error."""

    exit_code = 1


class CommandError(OnboardError):
    """The daemon refused a command because of its arguments (bad input)."""

    exit_code = 2

