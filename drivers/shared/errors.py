"""The one exception root of Riverine: every error raised on purpose below it.

Grouped by what the caller can do about it: ``exit_code`` 2 means the input was
wrong (fix the file or the command line), 1 means something failed at run time
(a device, the link, the disk). The ``riverine`` dispatcher and the control server
catch ``RiverineError`` and turn it into an exit code or an error answer.

Each package names its own errors below it: ``onboard.common.errors.OnboardError``,
``missions.errors.MissionsError``, ``drivers.errors.DriverError``; the atomic file
output's ``OutputError`` (``drivers.shared.fileio``) is below it directly.
"""

from __future__ import annotations


class RiverineError(Exception):
    """Root of every error raised on purpose by ``onboard``, ``missions`` or ``drivers``."""

    exit_code = 1
