"""Depth readings from an NMEA sounder: the rules (pure) and the session.

Depth below the surface
    ``depth_m = raw_depth_m + offset_m``, where ``raw_depth_m`` is below the
    transducer and ``offset_m`` is, in order of precedence: the configured
    ``transducer_draft_m`` (the crew measured it on this boat), else the DPT
    sentence's offset when it is >= 0 (transducer → waterline). A negative DPT
    offset means transducer → keel, which says nothing about the surface; with no
    draft configured the reading then has ``depth_m = None`` and the flag
    ``"unknown_draft"``. DBS already is below the surface (``raw_depth_m`` is then
    ``depth_m - draft`` when a draft is configured).

One ping, one reading
    Sounders often report each ping twice or three times (DPT, then DBT, maybe
    DBS). Sources rank DPT > DBT > DBS. A sentence is *not* published (counted in
    ``Statistics.duplicates``) when

    1. a higher-ranked source was seen on this port within ``source_hold_s``
       (default 5 s): once a sounder is known to send DPT, its DBT only duplicates
       it; if DPT stops, DBT takes over after ``source_hold_s``; or
    2. the depth sentence just before it was published, came from a lower-ranked
       source less than ``same_ping_window_s`` (0.5 s) earlier, and has the same
       depth within ``same_ping_tolerance_m`` (5 cm, covering feet/metres
       rounding): the first ping after start-up (or after DPT was lost for
       ``source_hold_s``), when DBT happened to arrive before DPT. Ambiguity
       accepted: a sounder that switches from DBT-only to DPT between two pings of
       the same depth loses that one ping.

    The rule uses arrival order only, never a fixed delay, so it does not hold a
    reading back (latency) and works at 4800 baud where one burst takes longer
    than the ping interval.

Sanity range
    A reading whose depth (below the surface when known, else below the
    transducer) lies outside ``[min_depth_m, max_depth_m]`` is published with the
    flag ``"out_of_range"`` and ``valid = False``; an empty depth field (no bottom
    lock) gives the flag ``"no_bottom"``.

Rejected sentences
    A DPT, DBT or DBS sentence that framed and passed its checksum but whose
    fields cannot be used (``NaN``, ``inf``, an exponent such as ``1e308``, a
    wrong unit, too few fields, or a depth that overflows once converted) is
    never a depth: it is published as a reading with ``depth_m = raw_depth_m =
    None``, ``valid = False`` and the flags ``("rejected", REASON)``, so it is
    recorded (``/depth``, with its raw sentence) and shown as the current
    reading — never the previous depth. It does not count as the sounder's
    source for the duplicate rules, and it does not keep the link
    ``connected``. A rejected MTW clears the water temperature (no stale value
    is carried on the next depth). Both are counted in
    ``Statistics.rejected`` under the reason.

Time
    ``t_mono_ns``/``t_utc_ns`` are the arrival of the sentence's last byte batch;
    ``latency_ns`` is the configured ``sensor_latency_s`` (ping → sentence), so
    the sounding happened at ``t_sounding_mono_ns = t_mono_ns - latency_ns``.
"""

from __future__ import annotations

import math
from dataclasses import asdict, dataclass
from typing import Any

from drivers.errors import DriverConfigError, SentenceFormatError
from drivers.session import PortConfig, SerialSession, check_field_types
from drivers.sounder import Dbs, Dbt, Dpt, Mtw, decode_sounder
from drivers.transport import Received

_RANK = {"DPT": 0, "DBT": 1, "DBS": 2}


@dataclass(frozen=True, slots=True)
class DepthConfig:
    """Depth rules; validated on construction (see the module docstring)."""

    transducer_draft_m: float | None = None
    min_depth_m: float = 0.3
    max_depth_m: float = 100.0
    sensor_latency_s: float = 0.0
    source_hold_s: float = 5.0
    same_ping_window_s: float = 0.5
    same_ping_tolerance_m: float = 0.05
    temperature_max_age_s: float = 10.0

    def __post_init__(self) -> None:
        check_field_types(self, "depth")
        if self.transducer_draft_m is not None and not 0 <= self.transducer_draft_m <= 10:
            raise DriverConfigError(
                f"depth transducer_draft_m: expected 0..10 m, got {self.transducer_draft_m}"
            )
        if not self.min_depth_m < self.max_depth_m:
            raise DriverConfigError(
                f"depth min_depth_m/max_depth_m: expected min < max, got"
                f" {self.min_depth_m} and {self.max_depth_m}"
            )
        if not 0 <= self.sensor_latency_s < 5:
            raise DriverConfigError(
                f"depth sensor_latency_s: expected 0..5 s, got {self.sensor_latency_s}"
            )
        for name in ("source_hold_s", "same_ping_window_s", "same_ping_tolerance_m",
                     "temperature_max_age_s"):
            value = getattr(self, name)
            if not value >= 0:
                raise DriverConfigError(f"depth {name}: expected >= 0, got {value}")


@dataclass(frozen=True, slots=True)
class DepthReading:
    """One sounding, as published by :class:`DepthSession` (fields as in the MCAP
    contract's ``riverine.DepthSample`` where they overlap)."""

    seq: int
    source: str  # "DPT", "DBT" or "DBS"
    talker: str
    depth_m: float | None  # below the water surface
    raw_depth_m: float | None  # below the transducer
    offset_m: float | None  # transducer → surface used for depth_m
    temperature_c: float | None  # latest MTW, if younger than temperature_max_age_s
    flags: tuple[str, ...]  # "out_of_range", "no_bottom", "unknown_draft"; "rejected", REASON
    valid: bool
    sentence: str  # the raw NMEA text
    t_mono_ns: int  # arrival, time.monotonic_ns()
    t_utc_ns: int  # arrival, time.time_ns() (the Pi's clock: may jump)
    latency_ns: int  # configured ping → sentence latency

    @property
    def t_sounding_mono_ns(self) -> int:
        return self.t_mono_ns - self.latency_ns

    @property
    def t_sounding_utc_ns(self) -> int:
        return self.t_utc_ns - self.latency_ns

    def as_dict(self) -> dict[str, Any]:
        d = asdict(self)
        d["flags"] = list(self.flags)
        d["t_sounding_mono_ns"] = self.t_sounding_mono_ns
        d["t_sounding_utc_ns"] = self.t_sounding_utc_ns
        return d


@dataclass(frozen=True, slots=True)
class TemperatureReading:
    """Water temperature (MTW), published by :class:`DepthSession` too."""

    seq: int
    talker: str
    temperature_c: float | None
    sentence: str
    t_mono_ns: int
    t_utc_ns: int

    def as_dict(self) -> dict[str, Any]:
        return asdict(self)


SounderReading = DepthReading | TemperatureReading


class DepthRules:
    """Pure: sounder messages with arrival times in, :class:`DepthReading` out."""

    def __init__(self, config: DepthConfig) -> None:
        self.config = config
        self._last_seen_ns: dict[str, int] = {}
        # The previous depth sentence, if it was published (rule 2 looks one back).
        self._previous_published: DepthReading | None = None
        self._temperature: tuple[float | None, int] | None = None
        self._seq = 0
        self.duplicates = 0
        self.out_of_range = 0

    def temperature(self, msg: Mtw, rx: Received) -> TemperatureReading:
        self._temperature = (msg.temperature_c, rx.t_mono_ns)
        self._seq += 1
        return TemperatureReading(
            self._seq, msg.talker, msg.temperature_c, rx.sentence.raw, rx.t_mono_ns, rx.t_utc_ns
        )

    def rejected_temperature(self) -> None:
        """An MTW was rejected: no temperature is carried on the next depths."""
        self._temperature = None

    def rejected(self, source: str, reason: str, rx: Received) -> DepthReading:
        """The record of a depth sentence whose fields were rejected (never a depth)."""
        self._previous_published = None
        self._seq += 1
        return DepthReading(
            seq=self._seq, source=source, talker=rx.sentence.talker, depth_m=None,
            raw_depth_m=None, offset_m=None, temperature_c=None, flags=("rejected", reason),
            valid=False, sentence=rx.sentence.raw, t_mono_ns=rx.t_mono_ns,
            t_utc_ns=rx.t_utc_ns, latency_ns=round(self.config.sensor_latency_s * 1e9),
        )

    def depth(self, msg: Dpt | Dbt | Dbs, rx: Received) -> DepthReading | None:
        """The reading for ``msg``, or ``None`` if it duplicates a published ping."""
        cfg = self.config
        source = msg.KIND
        rank = _RANK[source]
        now = rx.t_mono_ns
        hold_ns = cfg.source_hold_s * 1e9
        self._last_seen_ns[source] = now
        previous, self._previous_published = self._previous_published, None
        for other, other_rank in _RANK.items():
            seen = self._last_seen_ns.get(other)
            if other_rank < rank and seen is not None and now - seen < hold_ns:
                self.duplicates += 1
                return None

        flags: list[str] = []
        draft = cfg.transducer_draft_m
        if isinstance(msg, Dpt):
            raw = msg.depth_m
            offset = draft if draft is not None else (
                msg.offset_m if msg.offset_m is not None and msg.offset_m >= 0 else None
            )
            depth = None if raw is None or offset is None else raw + offset
        elif isinstance(msg, Dbt):
            raw = msg.metres()
            offset = draft
            depth = None if raw is None or offset is None else raw + offset
        else:
            depth = msg.metres()
            offset = draft
            raw = None if depth is None or offset is None else depth - offset
        if any(v is not None and not math.isfinite(v) for v in (raw, depth)):
            # Finite fields whose sum or unit conversion overflows (fathoms near
            # 1e308, only with a raised max_line_bytes): a rejection, not a depth.
            return self.rejected(source, "non_finite", rx)
        if raw is None and depth is None:
            flags.append("no_bottom")
        elif depth is None:  # below the transducer only: the surface is unknown
            flags.append("unknown_draft")
        checked = depth if depth is not None else raw
        if checked is not None and not cfg.min_depth_m <= checked <= cfg.max_depth_m:
            flags.append("out_of_range")

        last = previous
        if (
            last is not None
            and _RANK[last.source] > rank
            and now - last.t_mono_ns < cfg.same_ping_window_s * 1e9
            and _same_depth(last, raw, depth, cfg.same_ping_tolerance_m)
        ):
            self.duplicates += 1
            return None

        if "out_of_range" in flags:
            self.out_of_range += 1
        temperature = None
        if self._temperature is not None:
            value, t_ns = self._temperature
            if now - t_ns <= cfg.temperature_max_age_s * 1e9:
                temperature = value
        self._seq += 1
        reading = DepthReading(
            seq=self._seq,
            source=source,
            talker=msg.talker,
            depth_m=depth,
            raw_depth_m=raw,
            offset_m=offset,
            temperature_c=temperature,
            flags=tuple(flags),
            valid=not flags,
            sentence=rx.sentence.raw,
            t_mono_ns=rx.t_mono_ns,
            t_utc_ns=rx.t_utc_ns,
            latency_ns=round(cfg.sensor_latency_s * 1e9),
        )
        self._previous_published = reading
        return reading


def _same_depth(last: DepthReading, raw: float | None, depth: float | None, tol: float) -> bool:
    if last.raw_depth_m is not None and raw is not None:
        return abs(last.raw_depth_m - raw) <= tol
    if last.depth_m is not None and depth is not None:
        return abs(last.depth_m - depth) <= tol
    return False


class DepthSession(SerialSession[SounderReading]):
    """The sounder on one port: yields :class:`DepthReading` and
    :class:`TemperatureReading` from ``readings()``."""

    device = "depth"

    def __init__(
        self, port: PortConfig, config: DepthConfig | None = None, *, queues: bool = True
    ) -> None:
        super().__init__(port, queues=queues)
        self.rules = DepthRules(config or DepthConfig())

    def handle(self, rx: Received) -> None:
        try:
            msg = decode_sounder(rx.sentence)
        except SentenceFormatError as err:
            self.counters.format_errors += 1
            self.reject(err.reason, rx)
            kind = rx.sentence.kind
            if kind in _RANK:  # recorded as an invalid reading: never a depth, never lost
                self.publish(self.rules.rejected(kind, err.reason, rx), count=False)
            elif kind == "MTW":
                self.rules.rejected_temperature()
            return
        if msg is None:
            self.counters.unknown += 1
            return
        if isinstance(msg, Mtw):
            self.usable(rx)
            self.publish(self.rules.temperature(msg, rx))
            return
        reading = self.rules.depth(msg, rx)
        self.counters.duplicates = self.rules.duplicates
        self.counters.out_of_range = self.rules.out_of_range
        if reading is not None and "rejected" in reading.flags:
            self.counters.format_errors += 1
            self.reject(reading.flags[1], rx)
            self.publish(reading, count=False)
            return
        self.usable(rx)
        if reading is not None:
            self.publish(reading)
