"""The one exception root of ``drivers``, grouped by what the caller can do.

- :class:`DriverConfigError` — bad input (a URL, a mapping, a range): fix the
  configuration; ``exit_code = 2``.
- :class:`ProtocolError` — one sentence could not be decoded. The streaming
  decoder never raises these: it counts them. They surface only from the
  single-sentence functions (``parse_sentence``, ``Dpt.from_sentence`` ...).
- :class:`DriverRuntimeError` — the device failed at run time (could not be opened,
  vanished, timed out); transient, the session retries; ``exit_code = 1``.
"""

from __future__ import annotations


class DriverError(Exception):
    """Root of every exception raised by ``drivers``."""

    exit_code = 1


class DriverConfigError(DriverError, ValueError):
    """Bad configuration or bad input given by the user."""

    exit_code = 2


class ProtocolError(DriverError, ValueError):
    """A sentence that cannot be decoded (framing, checksum, fields)."""


class ChecksumError(ProtocolError):
    """The ``*hh`` checksum is wrong, malformed, or missing when it is required."""


class SentenceFormatError(ProtocolError):
    """A sentence whose fields do not match its type."""


class DriverRuntimeError(DriverError):
    """A device failure at run time: open failed, device gone, timeout."""


class DeviceTimeoutError(DriverRuntimeError, TimeoutError):
    """An await on a device passed its deadline."""
