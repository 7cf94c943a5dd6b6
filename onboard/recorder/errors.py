"""Errors raised by the recorder and the ``riverine logs`` commands.

``exit_code`` 2 means bad input (a file that is not an MCAP log, an unknown run),
1 a failure at run time (the disk). The ``riverine`` dispatcher prints the
message and exits with the code. The root is below ``onboard.common.errors.OnboardError``
(a stdlib-only module: the recorder still needs nothing of the daemon).
"""

from __future__ import annotations

from onboard.common.errors import OnboardError


class RecorderError(OnboardError):
    """Root of every error the recorder raises on purpose."""

    exit_code = 1


class LogFileError(RecorderError):
    """A file given on the command line is missing, unreadable or not an MCAP log."""

    exit_code = 2


class RunNotFoundError(RecorderError):
    """No log file matches the run the user named."""

    exit_code = 2


class RecorderSettingsError(RecorderError):
    """The recorder's settings are out of range; the message names each field and value."""

    exit_code = 2


class RecoveryWriteError(RecorderError):
    """The rebuilt file could not be written (disk full, read-only); the original is intact."""

    exit_code = 1


class FileBusyError(RecorderError):
    """The file is being written by a running recorder."""

    exit_code = 1
