"""NMEA 0183 framing and generic sentences: the pure codec, no I/O.

Framing rules (what :class:`LineFramer` does with a byte stream):

- A sentence starts at ``$`` or ``!`` and ends at CR or LF (CR LF is the
  standard's terminator; a unit that sends only one of them still works, and the
  second byte of CR LF ends nothing). The terminator is not part of the frame.
- A start character inside an unterminated frame restarts framing there: the
  bytes before it are garbage. ``$`` and ``!`` are reserved characters and never
  appear inside a valid sentence, so this is how the decoder resynchronises after
  line noise, a half-sentence at power-up or a wrong baud rate.
- The standard allows 82 characters including ``$`` and CR LF; vendors exceed it
  (proprietary sentences especially), so frames are accepted up to
  :data:`MAX_LINE_BYTES` (256) bytes without the terminator. A longer frame is
  dropped whole and counted as ``overlong``; every byte up to the next start
  character is garbage. The framer's memory is therefore bounded by that limit
  whatever the input (a 10 kB line, an endless stream of NULs).
- Bytes outside a frame are counted as ``garbage_bytes``, except CR and LF.

A frame then becomes a :class:`Sentence` in :func:`parse_sentence`: printable
ASCII only, an address field of 3–16 letters/digits, and the ``*hh`` checksum
(XOR of every byte between the start character and ``*``), which is always
verified when present and is required unless ``require_checksum=False``.
"""

from __future__ import annotations

import re
from dataclasses import dataclass, field
from functools import reduce
from operator import xor

from drivers.errors import ChecksumError, SentenceFormatError

#: Longest frame accepted, in bytes, from the start character to the last
#: checksum digit (the terminator excluded). Three times the standard's 80.
MAX_LINE_BYTES = 256

_START = frozenset(b"$!")
_TOKENS = re.compile(rb"[$!][^$!\r\n]*|[\r\n]+|[^$!\r\n]+")
_ADDRESS_CHARS = frozenset("ABCDEFGHIJKLMNOPQRSTUVWXYZ0123456789")
_HEX = frozenset("0123456789ABCDEFabcdef")


def checksum(body: bytes) -> int:
    """XOR of the bytes between the start character and ``*``."""
    return reduce(xor, body, 0)


@dataclass(frozen=True, slots=True)
class Sentence:
    """One framed, checksum-verified NMEA 0183 sentence.

    ``address`` is the first field (``SDDPT``, ``PRVNS``); ``fields`` are the
    data fields after it, as text. ``raw`` is the frame as received (not compared).
    """

    address: str
    fields: tuple[str, ...]
    start: str = "$"
    has_checksum: bool = True
    raw: str = field(default="", compare=False, repr=False)

    @property
    def proprietary(self) -> bool:
        return self.address.startswith("P")

    @property
    def talker(self) -> str:
        """Two-letter talker id, or ``"P"`` for a proprietary sentence."""
        return "P" if self.proprietary else self.address[:2]

    @property
    def kind(self) -> str:
        """Sentence type without the talker: ``DPT``, or ``RVNS`` for ``PRVNS``."""
        return self.address[1:] if self.proprietary else self.address[2:]

    def to_bytes(self) -> bytes:
        """The sentence as sent on the wire, with ``*hh`` (if ``has_checksum``) and CR LF."""
        body = ",".join((self.address, *self.fields)).encode("ascii")
        if self.has_checksum:
            return b"%s%s*%02X\r\n" % (self.start.encode("ascii"), body, checksum(body))
        return self.start.encode("ascii") + body + b"\r\n"


def parse_sentence(frame: bytes, *, require_checksum: bool = True) -> Sentence:
    """Decode one frame (start character up to, not including, the terminator).

    Raises :class:`ChecksumError` or :class:`SentenceFormatError`.
    """
    if not frame or frame[0] not in _START:
        raise SentenceFormatError(
            f"expected a frame starting with '$' or '!', got {frame[:16]!r}", "bad_characters"
        )
    try:
        text = frame.decode("ascii")
    except UnicodeDecodeError as err:
        raise SentenceFormatError(
            f"non-ASCII byte at offset {err.start} in {frame[:40]!r}", "bad_characters"
        ) from err
    if not text.isprintable():
        raise SentenceFormatError(f"control character in {frame[:40]!r}", "bad_characters")
    star = text.rfind("*")
    if star >= 0:
        digits = text[star + 1 :]
        if len(digits) != 2 or not _HEX.issuperset(digits):
            raise ChecksumError(f"expected two hex digits after '*', got {digits[:8]!r}")
        expected = checksum(frame[1:star])
        if int(digits, 16) != expected:
            raise ChecksumError(
                f"checksum mismatch in {text[:40]!r}: expected {expected:02X}, got {digits.upper()}"
            )
        body = text[1:star]
    elif require_checksum:
        raise ChecksumError(f"missing checksum in {text[:40]!r}", "missing_checksum")
    else:
        body = text[1:]
    parts = body.split(",")
    address = parts[0]
    if not 3 <= len(address) <= 16 or not _ADDRESS_CHARS.issuperset(address):
        raise SentenceFormatError(
            f"bad address field {address[:20]!r} in {text[:40]!r}", "bad_address"
        )
    return Sentence(address, tuple(parts[1:]), text[0], star >= 0, text)


class LineFramer:
    """Reassembles frames from arbitrary chunks of bytes (see the module docstring).

    Counters are plain integers, updated only by :meth:`feed`.
    """

    __slots__ = (
        "max_line_bytes",
        "_line",
        "frames",
        "frame_bytes",
        "garbage_bytes",
        "delimiter_bytes",
        "overlong",
        "partial_dropped",
    )

    def __init__(self, max_line_bytes: int = MAX_LINE_BYTES) -> None:
        if max_line_bytes < 8:
            raise ValueError(f"max_line_bytes: expected >= 8, got {max_line_bytes}")
        self.max_line_bytes = max_line_bytes
        self._line: bytes | None = None
        self.frames = 0
        self.frame_bytes = 0
        self.garbage_bytes = 0
        self.delimiter_bytes = 0
        self.overlong = 0
        self.partial_dropped = 0

    @property
    def pending_bytes(self) -> int:
        """Bytes of an unterminated frame held until more data arrive."""
        return 0 if self._line is None else len(self._line)

    def reset(self) -> None:
        """Forget a partial frame (the port was closed); its bytes count as garbage."""
        if self._line is not None:
            self.garbage_bytes += len(self._line)
            self.partial_dropped += 1
            self._line = None

    def feed(self, data: bytes) -> list[bytes]:
        """Consume a chunk; return the frames it completed, in order."""
        # One token per frame start (with as much body as the chunk holds), one
        # per run of CR/LF, one per run of anything else. Counters are kept in
        # locals in the loop and written back once (this is the hot path).
        out: list[bytes] = []
        line = self._line
        limit = self.max_line_bytes
        garbage = overlong = dropped = frame_bytes = delimiters = 0
        for tok in _TOKENS.findall(data):
            first = tok[0]
            if first == 0x24 or first == 0x21:  # '$' or '!'
                if line is not None:
                    garbage += len(line)
                    dropped += 1
                if len(tok) > limit:
                    garbage += len(tok)
                    overlong += 1
                    line = None
                else:
                    line = tok
            elif first == 0x0D or first == 0x0A:  # CR or LF
                if line is not None:
                    out.append(line)
                    frame_bytes += len(line)
                    line = None
                delimiters += len(tok)
            elif line is None:
                garbage += len(tok)
            elif len(line) + len(tok) > limit:
                garbage += len(line) + len(tok)
                overlong += 1
                line = None
            else:
                line += tok
        self._line = line
        self.frames += len(out)
        self.garbage_bytes += garbage
        self.overlong += overlong
        self.partial_dropped += dropped
        self.frame_bytes += frame_bytes
        self.delimiter_bytes += delimiters
        return out


class NmeaDecoder:
    """Bytes in, verified :class:`Sentence` objects out; never raises on bad input.

    Counts what it rejects: ``checksum_errors`` (wrong, malformed or, when
    required, missing ``*hh``) and ``format_errors`` (non-ASCII or control bytes,
    bad address), and each by its reason in ``rejected`` (with the last rejected
    frame in ``last_rejected``, as text); the framer's counters are under ``framer``.
    Written by one thread (the port's reader); a snapshot may be one chunk old.
    """

    __slots__ = ("framer", "require_checksum", "sentences", "checksum_errors", "format_errors",
                 "rejected", "last_rejected")

    def __init__(
        self, *, require_checksum: bool = True, max_line_bytes: int = MAX_LINE_BYTES
    ) -> None:
        self.framer = LineFramer(max_line_bytes)
        self.require_checksum = require_checksum
        self.sentences = 0
        self.checksum_errors = 0
        self.format_errors = 0
        self.rejected: dict[str, int] = {}
        self.last_rejected = ""

    def feed(self, data: bytes) -> list[Sentence]:
        out: list[Sentence] = []
        for frame in self.framer.feed(data):
            try:
                out.append(parse_sentence(frame, require_checksum=self.require_checksum))
            except ChecksumError as err:
                self.checksum_errors += 1
                self._reject(err.reason, frame)
            except SentenceFormatError as err:
                self.format_errors += 1
                self._reject(err.reason, frame)
        self.sentences += len(out)
        return out

    def _reject(self, reason: str, frame: bytes) -> None:
        # A new dict each time: the loop thread may be iterating a snapshot of it.
        self.rejected = {**self.rejected, reason: self.rejected.get(reason, 0) + 1}
        self.last_rejected = frame[:MAX_LINE_BYTES].decode("ascii", "backslashreplace")

    def reset(self) -> None:
        self.framer.reset()
