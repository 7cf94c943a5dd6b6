"""What the recorder accepts: small frozen records, one per thing the daemon sees.

Every record carries the Pi's receipt times: ``t_mono_ns`` from
``time.monotonic_ns()`` (for ordering, rates and synchronisation) and ``t_utc_ns``
from ``time.time_ns()`` (the system clock at receipt, which may jump; the recorder
decides which UTC goes into the log). The daemon adapts the drivers' and the
vehicle link's outputs to these.
"""

from __future__ import annotations

import logging
import time
from dataclasses import dataclass
from typing import Literal

DepthSource = Literal["DPT", "DBT", "DBS"]


@dataclass(frozen=True, slots=True)
class PositionFix:
    """One GLOBAL_POSITION_INT from the autopilot (the EKF's position)."""

    t_mono_ns: int
    t_utc_ns: int
    latitude_deg: float
    longitude_deg: float
    altitude_m: float  # above mean sea level
    #: The autopilot's ``time_boot_ms`` of the message; lets the recorder time the
    #: fix by the autopilot's clock instead of the (jittery) receipt time.
    time_boot_ms: int | None = None
    relative_altitude_m: float | None = None
    velocity_north_mps: float | None = None
    velocity_east_mps: float | None = None
    heading_deg: float | None = None


@dataclass(frozen=True, slots=True)
class GpsTime:
    """One SYSTEM_TIME from the autopilot: its GPS-derived UTC at its boot time."""

    t_mono_ns: int
    t_utc_ns: int
    time_unix_usec: int  # 0 when the autopilot has no GPS time yet
    time_boot_ms: int


@dataclass(frozen=True, slots=True)
class DepthReading:
    """One sounding, as the depth driver decoded it.

    ``raw_depth_m`` is below the transducer; ``offset_m`` is the transducer's depth
    below the water surface (DPT's positive offset, or the configured draft), so the
    depth below the surface is their sum. A DBS sentence gives the depth below the
    surface directly: then ``raw_depth_m`` may be ``None`` and
    ``depth_below_surface_m`` is set. ``latency_s`` is the sounder's delay from the
    ping to the end of its sentence; the sounding happened at
    ``t_mono_ns - latency_s``.
    """

    t_mono_ns: int
    t_utc_ns: int
    raw_depth_m: float | None
    offset_m: float | None
    source: DepthSource
    talker: str = ""
    sentence: str = ""
    latency_s: float = 0.0
    temperature_c: float | None = None
    depth_below_surface_m: float | None = None

    @property
    def depth_m(self) -> float | None:
        """Depth below the water surface, when it is known."""
        if self.depth_below_surface_m is not None:
            return self.depth_below_surface_m
        if self.raw_depth_m is not None and self.offset_m is not None:
            return self.raw_depth_m + self.offset_m
        return None

    @property
    def t_sounding_mono_ns(self) -> int:
        return self.t_mono_ns - round(self.latency_s * 1e9)


SIDESCAN_ERROR_BITS: dict[int, str] = {
    0x01: "transducer_fault",
    0x02: "disk_full",
    0x04: "over_temperature",
    0x08: "low_voltage",
}


@dataclass(frozen=True, slots=True)
class SidescanStatus:
    """One side-scan status sentence (see docs/contracts.md, ``$PRVNS``)."""

    t_mono_ns: int
    t_utc_ns: int
    recording: bool
    ping_hz: float | None = None
    range_m: float | None = None
    file: str = ""
    errors: int = 0
    sentence: str = ""

    @property
    def error_names(self) -> list[str]:
        names = [name for bit, name in SIDESCAN_ERROR_BITS.items() if self.errors & bit]
        unknown = self.errors & ~sum(SIDESCAN_ERROR_BITS)
        if unknown:
            names.append(f"unknown_0x{unknown:02x}")
        return names


@dataclass(frozen=True, slots=True)
class VehicleState:
    """The autopilot's state as the vehicle link last saw it."""

    t_mono_ns: int
    t_utc_ns: int
    mode: str
    armed: bool
    battery_voltage_v: float | None = None
    battery_remaining_pct: float | None = None
    fix_type: int | None = None  # GPS_FIX_TYPE: 0 none ... 3 3D, 4 DGPS, 5/6 RTK
    satellites: int | None = None
    hdop: float | None = None
    link_ok: bool = True

    def same_as(self, other: VehicleState | None) -> bool:
        """Equal but for the receipt times (and small battery noise)."""
        if other is None:
            return False
        return (
            self.mode == other.mode
            and self.armed == other.armed
            and self.fix_type == other.fix_type
            and self.satellites == other.satellites
            and self.link_ok == other.link_ok
        )


MissionEventKind = Literal[
    "load", "start", "item_reached", "pause", "resume", "abort", "complete",
    "override", "link_lost", "link_regained", "sensor_lost", "sensor_regained",
    "disk_full", "clock", "recorder", "other",
]
MISSION_EVENT_KINDS: tuple[str, ...] = MissionEventKind.__args__  # type: ignore[attr-defined]


@dataclass(frozen=True, slots=True)
class MissionEvent:
    """Something that happened to the mission, the links or the recorder."""

    t_mono_ns: int
    t_utc_ns: int
    kind: MissionEventKind
    detail: str = ""
    item: int | None = None  # the mission item (index into the plan's items), if any


@dataclass(frozen=True, slots=True)
class LogLine:
    """One of the daemon's log lines (goes to ``/log`` as ``foxglove.Log``)."""

    t_mono_ns: int
    t_utc_ns: int
    level: int  # Python logging level (10 DEBUG ... 50 CRITICAL)
    message: str
    name: str = ""
    file: str = ""
    line: int = 0

    @classmethod
    def from_record(cls, record: logging.LogRecord) -> LogLine:
        return cls(
            t_mono_ns=time.monotonic_ns(),
            t_utc_ns=round(record.created * 1e9),
            level=record.levelno,
            message=record.getMessage(),
            name=record.name,
            file=record.pathname,
            line=record.lineno or 0,
        )


def now_ns() -> tuple[int, int]:
    """(monotonic, UTC) receipt times, now."""
    return time.monotonic_ns(), time.time_ns()
