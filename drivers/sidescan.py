"""Side-scan sonar status: a configurable field mapping, the status, the session.

The sonar's status sentence is vendor-specific, so which field means what is
configuration (:class:`SidescanMapping`), not code. The default mapping is the
simulator's ``$PRVNS,<recording>,<ping_hz>,<range_m>,<file>,<errors>*hh`` from
``docs/contracts.md``. As TOML (``SidescanMapping.from_dict(tomllib.loads(...))``)::

    version = 1
    sentence = "PRVNS"          # address to match; "--XYZ" matches XYZ from any talker
    recording = { field = 1, type = "bool", true = ["1"] }
    ping_hz   = { field = 2, type = "float" }
    range_m   = { field = 3, type = "float", scale = 1.0 }
    file      = { field = 4, type = "text" }
    errors    = { field = 5, type = "hex" }
    [error_bits]
    "0x01" = "transducer_fault"
    "0x02" = "disk_full"

``field`` counts data fields after the address, from 1 (as NMEA tables do).
Types: ``bool`` (true when the text is one of ``true``), ``float`` (times
``scale``), ``int``, ``hex``, ``text`` (empty → ``None``). A target set to
``false`` (TOML has no null) is not in this sonar's sentence; ``recording`` is
required, the others default to the simulator's positions.

Events (:class:`~drivers.session.SessionEvent`, ``device="sidescan"``):
``not_recording`` (first status says not recording, or recording stopped),
``recording`` (it started again), ``no_status`` (no status sentence for
``status_timeout_s``, counted from the session start), ``status_resumed`` (with
``gap_s``), ``errors`` (the error bits changed; the message names them).
"""

from __future__ import annotations

import math
import re
import time
from collections.abc import Mapping
from dataclasses import asdict, dataclass, field
from typing import Any

from drivers.errors import DriverConfigError, SentenceFormatError
from drivers.nmea import Sentence
from drivers.session import PortConfig, SerialSession, SessionEvent, SessionState
from drivers.sounder import parse_number
from drivers.transport import Received

MAPPING_VERSION = 1
_TYPES = ("bool", "float", "int", "hex", "text")
_TARGETS = ("recording", "ping_hz", "range_m", "file", "errors")
# At most 64 digits: a mask or a count, never a 4,300-digit integer.
_HEX_DIGITS = re.compile(r"[0-9A-Fa-f]{1,64}")
_DEC_DIGITS = re.compile(r"[-+]?[0-9]{1,64}")


@dataclass(frozen=True, slots=True)
class FieldMap:
    """Where one status value is in the sentence and how to read it."""

    field: int
    type: str = "float"
    true: tuple[str, ...] = ("1",)
    scale: float = 1.0

    def __post_init__(self) -> None:
        if not isinstance(self.field, int) or isinstance(self.field, bool) or self.field < 1:
            raise DriverConfigError(f"field: expected an integer >= 1, got {self.field!r}")
        if self.type not in _TYPES:
            raise DriverConfigError(f"type: expected one of {', '.join(_TYPES)}, got {self.type!r}")
        if not math.isfinite(self.scale) or self.scale == 0:
            raise DriverConfigError(f"scale: expected a finite number other than 0, got {self.scale!r}")

    def read(self, s: Sentence, what: str) -> Any:
        if self.field > len(s.fields):
            raise SentenceFormatError(
                f"{s.address}: {what} is field {self.field}, but the sentence has {len(s.fields)}"
            )
        text = s.fields[self.field - 1]
        if self.type == "bool":
            return None if text == "" else text in self.true
        if self.type == "text":
            return text or None
        if text == "":
            return None
        if self.type == "float":
            value = parse_number(text, f"{self.field} ({what})", s)
            if value is None:
                return None
            scaled = value * self.scale
            if not math.isfinite(scaled):
                raise SentenceFormatError(
                    f"{s.address} field {self.field} ({what}): {text[:20]} times scale"
                    f" {self.scale:g} overflows", "non_finite")
            return scaled
        digits = _HEX_DIGITS if self.type == "hex" else _DEC_DIGITS
        if digits.fullmatch(text) is None:  # int() would take '1_0', ' 10', '0x10'
            raise SentenceFormatError(
                f"{s.address} field {self.field} ({what}): expected {self.type}, got {text[:20]!r}"
            )
        return int(text, 16 if self.type == "hex" else 10)


def _default_bits() -> tuple[tuple[int, str], ...]:
    return ((0x01, "transducer_fault"), (0x02, "disk_full"), (0x04, "over_temperature"),
            (0x08, "low_voltage"))


@dataclass(frozen=True, slots=True)
class SidescanMapping:
    """Sentence fields → :class:`SidescanStatus`; the default is the simulator's."""

    sentence: str = "PRVNS"
    recording: FieldMap = FieldMap(1, "bool")
    ping_hz: FieldMap | None = FieldMap(2, "float")
    range_m: FieldMap | None = FieldMap(3, "float")
    file: FieldMap | None = FieldMap(4, "text")
    errors: FieldMap | None = FieldMap(5, "hex")
    error_bits: tuple[tuple[int, str], ...] = field(default_factory=_default_bits)
    version: int = MAPPING_VERSION

    def __post_init__(self) -> None:
        if self.version != MAPPING_VERSION:
            raise DriverConfigError(
                f"sidescan mapping version: expected {MAPPING_VERSION}, got {self.version!r}"
            )
        address = self.sentence[2:] if self.sentence.startswith("--") else self.sentence
        if not (address.isalnum() and address.isupper() and 3 <= len(self.sentence) <= 16):
            raise DriverConfigError(
                f"sidescan mapping sentence: expected an address like 'PRVNS' or '--XYZ',"
                f" got {self.sentence!r}"
            )
        if self.recording.type != "bool":
            raise DriverConfigError(
                f"sidescan mapping recording.type: expected 'bool', got {self.recording.type!r}"
            )
        if self.errors is not None and self.errors.type not in ("hex", "int"):
            raise DriverConfigError(
                f"sidescan mapping errors.type: expected 'hex' or 'int', got {self.errors.type!r}"
            )

    def matches(self, s: Sentence) -> bool:
        if self.sentence.startswith("--"):
            return not s.proprietary and s.kind == self.sentence[2:]
        return s.address == self.sentence

    @classmethod
    def from_dict(cls, data: Mapping[str, Any], where: str = "sidescan mapping") -> SidescanMapping:
        """Build from a TOML/JSON table; errors name ``where`` and the key."""
        unknown = set(data) - {*_TARGETS, "sentence", "error_bits", "version"}
        if unknown:
            raise DriverConfigError(f"{where}: unknown keys {sorted(unknown)}")
        kwargs: dict[str, Any] = {}
        if "version" in data:
            kwargs["version"] = data["version"]
        if "sentence" in data:
            if not isinstance(data["sentence"], str):
                raise DriverConfigError(f"{where} sentence: expected text, got {data['sentence']!r}")
            kwargs["sentence"] = data["sentence"]
        for target in _TARGETS:
            if target not in data:
                continue
            spec = data[target]
            if (spec is None or spec is False) and target != "recording":
                kwargs[target] = None
                continue
            if not isinstance(spec, Mapping):
                raise DriverConfigError(f"{where} {target}: expected a table, got {spec!r}")
            bad = set(spec) - {"field", "type", "true", "scale"}
            if bad:
                raise DriverConfigError(f"{where} {target}: unknown keys {sorted(bad)}")
            try:
                kwargs[target] = FieldMap(
                    field=spec.get("field", 0),
                    type=spec.get("type", "bool" if target == "recording" else "float"),
                    true=tuple(str(t) for t in spec.get("true", ("1",))),
                    scale=float(spec.get("scale", 1.0)),
                )
            except (DriverConfigError, TypeError, ValueError) as err:
                raise DriverConfigError(f"{where} {target}: {err}") from err
        if "error_bits" in data:
            bits = []
            for key, name in dict(data["error_bits"]).items():
                try:
                    mask = int(key, 0) if isinstance(key, str) else int(key)
                except ValueError as err:
                    raise DriverConfigError(
                        f"{where} error_bits: expected a mask like '0x01', got {key!r}"
                    ) from err
                bits.append((mask, str(name)))
            kwargs["error_bits"] = tuple(sorted(bits))
        return cls(**kwargs)

    def to_dict(self) -> dict[str, Any]:
        out: dict[str, Any] = {"version": self.version, "sentence": self.sentence}
        for target in _TARGETS:
            fm: FieldMap | None = getattr(self, target)
            if fm is None:
                out[target] = False
            else:
                d: dict[str, Any] = {"field": fm.field, "type": fm.type}
                if fm.type == "bool":
                    d["true"] = list(fm.true)
                if fm.type == "float" and fm.scale != 1.0:
                    d["scale"] = fm.scale
                out[target] = d
        out["error_bits"] = {f"0x{mask:02X}": name for mask, name in self.error_bits}
        return out

    def decode(self, s: Sentence, rx_mono_ns: int = 0, rx_utc_ns: int = 0, seq: int = 0) -> SidescanStatus:
        """The status in ``s`` (which must match); raises :class:`SentenceFormatError`."""
        recording = self.recording.read(s, "recording")
        mask = self.errors.read(s, "errors") if self.errors is not None else None
        names: tuple[str, ...] = ()
        if mask:
            known = 0
            found = []
            for bit, name in self.error_bits:
                known |= bit
                if mask & bit:
                    found.append(name)
            if mask & ~known:
                found.append(f"unknown_0x{mask & ~known:02X}")
            names = tuple(found)
        return SidescanStatus(
            seq=seq,
            recording=recording,
            ping_hz=self.ping_hz.read(s, "ping_hz") if self.ping_hz else None,
            range_m=self.range_m.read(s, "range_m") if self.range_m else None,
            file=self.file.read(s, "file") if self.file else None,
            error_mask=mask,
            errors=names,
            sentence=s.raw,
            t_mono_ns=rx_mono_ns,
            t_utc_ns=rx_utc_ns,
        )


@dataclass(frozen=True, slots=True)
class SidescanStatus:
    """One status sentence, decoded through the mapping."""

    seq: int
    recording: bool | None
    ping_hz: float | None
    range_m: float | None
    file: str | None
    error_mask: int | None
    errors: tuple[str, ...]
    sentence: str
    t_mono_ns: int
    t_utc_ns: int

    def as_dict(self) -> dict[str, Any]:
        d = asdict(self)
        d["errors"] = list(self.errors)
        return d


@dataclass(frozen=True, slots=True)
class SidescanConfig:
    mapping: SidescanMapping = field(default_factory=SidescanMapping)
    status_timeout_s: float = 3.0

    @classmethod
    def from_dict(cls, data: Mapping[str, Any], where: str = "sidescan") -> SidescanConfig:
        """``{"status_timeout_s": 3, "mapping": {...}}`` from TOML/JSON."""
        unknown = sorted(set(data) - {"mapping", "status_timeout_s"})
        if unknown:
            raise DriverConfigError(f"{where}: unknown keys {unknown}")
        mapping = SidescanMapping.from_dict(data.get("mapping", {}), f"{where} mapping")
        timeout = data.get("status_timeout_s", 3.0)
        if isinstance(timeout, bool) or not isinstance(timeout, int | float):
            raise DriverConfigError(f"{where} status_timeout_s: expected seconds, got {timeout!r}")
        return cls(mapping, float(timeout))

    def __post_init__(self) -> None:
        if not self.status_timeout_s > 0:
            raise DriverConfigError(
                f"sidescan status_timeout_s: expected > 0, got {self.status_timeout_s}"
            )


class SidescanWatch:
    """Pure: statuses and clock ticks in, side-scan events out."""

    def __init__(self, status_timeout_s: float, start_ns: int) -> None:
        self.timeout_ns = status_timeout_s * 1e9
        self.start_ns = start_ns
        self.last_status_ns: int | None = None
        self.recording: bool | None = None
        self.error_mask: int | None = 0
        self.no_status = False

    def _event(self, kind: str, msg: str, now: int, utc: int, gap_s: float | None = None,
               state: SessionState = SessionState.CONNECTED) -> SessionEvent:
        return SessionEvent("sidescan", kind, state, msg, now, utc, gap_s)

    def status(self, st: SidescanStatus) -> list[SessionEvent]:
        now, utc = st.t_mono_ns, st.t_utc_ns
        events = []
        if self.no_status:
            gap_s = (now - (self.last_status_ns or self.start_ns)) / 1e9
            events.append(self._event("status_resumed", f"side-scan status again after {gap_s:.1f} s",
                                      now, utc, gap_s))
            self.no_status = False
        if st.recording is False and self.recording is not False:
            events.append(self._event("not_recording", "side-scan is not recording", now, utc))
        elif st.recording is True and self.recording is False:
            events.append(self._event("recording", f"side-scan recording to {st.file or '?'}", now, utc))
        if st.error_mask != self.error_mask and (st.error_mask or self.error_mask):
            text = ", ".join(st.errors) if st.errors else "cleared"
            events.append(self._event("errors", f"side-scan errors: {text}", now, utc))
        self.recording = st.recording
        self.error_mask = st.error_mask
        self.last_status_ns = now
        return events

    def tick(self, now: int, utc: int, state: SessionState) -> list[SessionEvent]:
        if self.no_status:
            return []
        reference = self.last_status_ns if self.last_status_ns is not None else self.start_ns
        if now - reference < self.timeout_ns:
            return []
        self.no_status = True
        quiet_s = (now - reference) / 1e9
        return [self._event("no_status", f"no side-scan status for {quiet_s:.1f} s", now, utc,
                            state=state)]


class SidescanSession(SerialSession[SidescanStatus]):
    """The side-scan's status port: yields :class:`SidescanStatus` from ``readings()``."""

    device = "sidescan"

    def __init__(
        self, port: PortConfig, config: SidescanConfig | None = None, *, queues: bool = True
    ) -> None:
        super().__init__(port, queues=queues)
        self.config = config or SidescanConfig()
        self.watch = SidescanWatch(self.config.status_timeout_s, time.monotonic_ns())
        self._seq = 0

    def handle(self, rx: Received) -> None:
        mapping = self.config.mapping
        if not mapping.matches(rx.sentence):
            self.counters.unknown += 1
            return
        try:
            st = mapping.decode(rx.sentence, rx.t_mono_ns, rx.t_utc_ns, self._seq + 1)
        except SentenceFormatError as err:
            # Counted by reason and reported as a "rejected" event; the latest good
            # status keeps its age (status shows it), and the link is not kept alive.
            self.counters.format_errors += 1
            self.reject(err.reason, rx)
            return
        self.usable(rx)
        self._seq += 1
        self.publish(st)
        self.emit(self.watch.status(st))

    def on_tick(self, now_ns: int, utc_ns: int) -> None:
        self.emit(self.watch.tick(now_ns, utc_ns, self.monitor.state))
