"""Depth-sounder sentences: DPT, DBT, DBS, MTW as frozen dataclasses (pure codec).

Talker-agnostic: ``SDDPT``, ``IIDPT``, ``GPDPT`` ... all decode; the talker is kept.
Empty numeric fields decode to ``None`` (a sounder without bottom lock sends
``$SDDPT,,0.5*hh``). Numbers must be plain decimals (``12``, ``-0.5``, ``.7``):
``nan`` and ``inf`` are :class:`SentenceFormatError` with reason ``non_finite``,
exponents and other text ``not_decimal``, so a decoded value is finite (a plain
decimal too long for a float, only possible with a raised ``max_line_bytes``, is
``non_finite`` as well).

Round trip: ``decode_sounder(parse_sentence(m.to_bytes()[:-2])) == m``.
"""

from __future__ import annotations

import math
import re
from dataclasses import dataclass
from decimal import Decimal
from typing import ClassVar, Self

from drivers.errors import SentenceFormatError
from drivers.nmea import Sentence

FEET_M = 0.3048
FATHOM_M = 1.8288

_NUMBER = re.compile(r"[-+]?(?:\d+(?:\.\d*)?|\.\d+)")
_NON_FINITE = re.compile(r"[-+]?(?:nan|inf|infinity)", re.IGNORECASE)


def parse_number(text: str, what: str, sentence: Sentence) -> float | None:
    """A decimal field, ``None`` when empty; names the field in the error."""
    if not text:
        return None
    if _NUMBER.fullmatch(text) is None:
        reason = "non_finite" if _NON_FINITE.fullmatch(text) else "not_decimal"
        raise SentenceFormatError(
            f"{sentence.address} field {what}: expected a decimal number, got {text[:20]!r}",
            reason,
        )
    value = float(text)
    if not math.isfinite(value):
        raise SentenceFormatError(
            f"{sentence.address} field {what}: {text[:20]}... overflows a float", "non_finite"
        )
    return value


def format_number(value: float | None) -> str:
    """Shortest text that parses back to exactly ``value``; never an exponent."""
    if value is None:
        return ""
    if not math.isfinite(value):
        raise SentenceFormatError(f"expected a finite number, got {value!r}")
    text = repr(float(value))
    if "e" in text or "E" in text:
        text = format(Decimal(text), "f")
    return text


def _unit(text: str, expected: str, what: str, sentence: Sentence) -> None:
    if text and text.upper() != expected:
        raise SentenceFormatError(
            f"{sentence.address} field {what}: expected unit {expected!r}, got {text[:8]!r}",
            "bad_unit",
        )


def _need(sentence: Sentence, n: int) -> tuple[str, ...]:
    if len(sentence.fields) < n:
        raise SentenceFormatError(
            f"{sentence.address}: expected at least {n} fields, got {len(sentence.fields)}",
            "missing_fields",
        )
    return sentence.fields


@dataclass(frozen=True, slots=True)
class Dpt:
    """DPT: depth below the transducer, transducer offset, maximum range.

    ``offset_m`` > 0 is the distance from the transducer to the waterline (depth
    below surface = depth + offset); < 0 from the transducer to the keel.
    """

    KIND: ClassVar[str] = "DPT"
    talker: str
    depth_m: float | None
    offset_m: float | None = None
    max_range_m: float | None = None

    @classmethod
    def from_sentence(cls, s: Sentence) -> Dpt:
        f = _need(s, 1)
        return cls(
            s.talker,
            parse_number(f[0], "1 (depth)", s),
            parse_number(f[1], "2 (offset)", s) if len(f) > 1 else None,
            parse_number(f[2], "3 (max range)", s) if len(f) > 2 else None,
        )

    def to_sentence(self) -> Sentence:
        fields = [format_number(self.depth_m), format_number(self.offset_m)]
        if self.max_range_m is not None:
            fields.append(format_number(self.max_range_m))
        return Sentence(self.talker + "DPT", tuple(fields))

    def to_bytes(self) -> bytes:
        return self.to_sentence().to_bytes()


@dataclass(frozen=True, slots=True)
class _DepthFeetMetresFathoms:
    talker: str
    depth_ft: float | None
    depth_m: float | None
    depth_fathoms: float | None

    KIND: ClassVar[str] = ""

    @classmethod
    def from_sentence(cls, s: Sentence) -> Self:
        f = _need(s, 6)
        _unit(f[1], "F", "2", s)
        _unit(f[3], "M", "4", s)
        _unit(f[5], "F", "6", s)
        return cls(
            s.talker,
            parse_number(f[0], "1 (feet)", s),
            parse_number(f[2], "3 (metres)", s),
            parse_number(f[4], "5 (fathoms)", s),
        )

    def metres(self) -> float | None:
        """Depth in metres: the metres field, else feet, else fathoms, converted."""
        if self.depth_m is not None:
            return self.depth_m
        if self.depth_ft is not None:
            return self.depth_ft * FEET_M
        if self.depth_fathoms is not None:
            return self.depth_fathoms * FATHOM_M
        return None

    def to_sentence(self) -> Sentence:
        return Sentence(
            self.talker + self.KIND,
            (
                format_number(self.depth_ft),
                "f",
                format_number(self.depth_m),
                "M",
                format_number(self.depth_fathoms),
                "F",
            ),
        )

    def to_bytes(self) -> bytes:
        return self.to_sentence().to_bytes()


@dataclass(frozen=True, slots=True)
class Dbt(_DepthFeetMetresFathoms):
    """DBT: depth below the transducer in feet, metres and fathoms."""

    KIND: ClassVar[str] = "DBT"


@dataclass(frozen=True, slots=True)
class Dbs(_DepthFeetMetresFathoms):
    """DBS: depth below the water surface in feet, metres and fathoms."""

    KIND: ClassVar[str] = "DBS"


@dataclass(frozen=True, slots=True)
class Mtw:
    """MTW: water temperature, degrees Celsius."""

    KIND: ClassVar[str] = "MTW"
    talker: str
    temperature_c: float | None

    @classmethod
    def from_sentence(cls, s: Sentence) -> Mtw:
        f = _need(s, 1)
        if len(f) > 1:
            _unit(f[1], "C", "2", s)
        return cls(s.talker, parse_number(f[0], "1 (temperature)", s))

    def to_sentence(self) -> Sentence:
        return Sentence(self.talker + "MTW", (format_number(self.temperature_c), "C"))

    def to_bytes(self) -> bytes:
        return self.to_sentence().to_bytes()


SounderMessage = Dpt | Dbt | Dbs | Mtw

_TYPES: dict[str, type[Dpt] | type[Dbt] | type[Dbs] | type[Mtw]] = {
    "DPT": Dpt,
    "DBT": Dbt,
    "DBS": Dbs,
    "MTW": Mtw,
}


def decode_sounder(s: Sentence) -> SounderMessage | None:
    """The sounder message in ``s``; ``None`` if its type is not a sounder's.

    Raises :class:`SentenceFormatError` if the type is known but its fields are bad.
    """
    if s.proprietary:
        return None
    cls = _TYPES.get(s.kind)
    if cls is None:
        return None
    return cls.from_sentence(s)
