"""The exceptions of ``drivers`` (below ``drivers.shared.errors.RiverineError``), grouped by what the caller can do.

- :class:`DriverConfigError` — bad input (a URL, a mapping, a range): fix the
  configuration; ``exit_code = 2``.
- :class:`ProtocolError` — one sentence could not be decoded. The streaming
  decoder never raises these: it counts them. They surface only from the
  single-sentence functions (``parse_sentence``, ``Dpt.from_sentence`` ...).
- :class:`DriverRuntimeError` — the device failed at run time (could not be opened,
  vanished, timed out); transient, the session retries; ``exit_code = 1``.
"""

from __future__ import annotations

from drivers.shared.errors import RiverineError


class DriverError(RiverineError):
    """Every exception raised by ``drivers`` (below the one root, ``RiverineError``)."""

    exit_code = 1


class DriverConfigError(DriverError, ValueError):
    """Bad configuration or bad input given by the user."""

    exit_code = 2


class ProtocolError(DriverError, ValueError):
    """A sentence that cannot be decoded (framing, checksum, fields).

    ``reason`` names why, from :data:`REJECT_REASONS`: the sessions count every
    rejected sentence under its reason (``Statistics.rejected``).
    """

    reason = "bad_field"

    def __init__(self, message: str, reason: str | None = None) -> None:
        super().__init__(message)
        if reason is not None:
            self.reason = reason


class ChecksumError(ProtocolError):
    """The ``*hh`` checksum is wrong, malformed, or missing when it is required."""

    reason = "bad_checksum"


class SentenceFormatError(ProtocolError):
    """A sentence whose fields do not match its type."""


#: Why a sentence was rejected: every frame a session receives is either used
#: (a reading, a duplicate of one, or a valid sentence of a type the device does
#: not use: ``unknown``) or counted under one of these (docs/drivers.md).
REJECT_REASONS: dict[str, str] = {
    "overlong": "longer than max_line_bytes",
    "truncated": "cut short by the next '$'/'!' or by the port closing",
    "bad_checksum": "the *hh checksum is wrong or malformed",
    "missing_checksum": "no *hh checksum, and one is required",
    "bad_characters": "a non-ASCII or control byte",
    "bad_address": "the address field is not 3-16 letters or digits",
    "missing_fields": "fewer fields than the sentence type has",
    "non_finite": "a number that is NaN or infinite (or overflows once converted)",
    "not_decimal": "a number that is not a plain decimal (an exponent, text)",
    "bad_unit": "a unit letter that does not belong in that field",
    "bad_field": "a field that cannot be read as its type",
}


class DriverRuntimeError(DriverError):
    """A device failure at run time: open failed, device gone, timeout."""


class DeviceTimeoutError(DriverRuntimeError, TimeoutError):
    """An await on a device passed its deadline."""
