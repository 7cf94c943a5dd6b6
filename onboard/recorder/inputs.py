"""What the recorder accepts: small frozen records, one per thing the daemon sees.

Every record carries the Pi's receipt times: ``t_mono_ns`` from
``time.monotonic_ns()`` (for ordering, rates and synchronisation) and ``t_utc_ns``
from ``time.time_ns()`` (the system clock at receipt, which may jump; the recorder
decides which UTC goes into the log). The depth and side-scan records are the
drivers' own (``drivers.depth.DepthReading``, ``drivers.sidescan.SidescanStatus``,
see docs/drivers.md): the recorder accepts them as the drivers publish them. The
daemon adapts the vehicle link's and the executor's outputs to the others.
"""

from __future__ import annotations

import logging
import time
from dataclasses import dataclass

from drivers.depth import DepthReading, TemperatureReading
from drivers.sidescan import SidescanStatus
from onboard.common.event_kinds import MISSION_EVENT_KINDS, EventKind

__all__ = [
    "AttitudeSample", "DepthReading", "GnssRaw", "GpsTime", "TemperatureReading", "LogLine", "MissionEvent", "MISSION_EVENT_KINDS", "PositionFix",
    "SidescanStatus", "VehicleState", "now_ns",
]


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
    #: Whether the autopilot's EKF vouched for a position when this fix arrived
    #: (EKF_STATUS_REPORT); None when it does not say.
    ekf_position_ok: bool | None = None


@dataclass(frozen=True, slots=True)
class AttitudeSample:
    """One ATTITUDE from the autopilot, in degrees (roll starboard down, pitch bow up,
    heading 0..360 clockwise from true north)."""

    t_mono_ns: int
    t_utc_ns: int
    roll_deg: float
    pitch_deg: float
    heading_deg: float
    time_boot_ms: int | None = None


@dataclass(frozen=True, slots=True)
class GnssRaw:
    """One GPS_RAW_INT: the receiver's solution and its quality (None = not sent)."""

    t_mono_ns: int
    t_utc_ns: int
    fix_type: int  # MAVLink GPS_FIX_TYPE: 3 3D, 4 DGPS, 5 RTK float, 6 RTK fixed
    fix_name: str
    latitude_deg: float
    longitude_deg: float
    time_boot_ms: int | None = None
    satellites: int | None = None
    hdop: float | None = None
    vdop: float | None = None
    alt_msl_m: float | None = None
    alt_ellipsoid_m: float | None = None
    h_acc_m: float | None = None
    v_acc_m: float | None = None


@dataclass(frozen=True, slots=True)
class GpsTime:
    """One SYSTEM_TIME from the autopilot: its GPS-derived UTC at its boot time."""

    t_mono_ns: int
    t_utc_ns: int
    time_unix_usec: int  # 0 when the autopilot has no GPS time yet
    time_boot_ms: int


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


# One vocabulary with the executor's events (no mapping, no copy): see onboard/common/event_kinds.py.
MissionEventKind = EventKind


@dataclass(frozen=True, slots=True)
class MissionEvent:
    """Something that happened to the mission, the links or the recorder."""

    t_mono_ns: int
    t_utc_ns: int
    kind: EventKind
    detail: str = ""
    item: int | None = None  # the mission item (index into the plan's items), if any
    run_id: str | None = None  # the mission run it belongs to, if any

    def __post_init__(self) -> None:
        # Accept the kind's text (``"item_reached"``); refuse what is not in the vocabulary.
        if not isinstance(self.kind, EventKind):
            object.__setattr__(self, "kind", EventKind(self.kind))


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
    def from_record(
        cls, record: logging.LogRecord, t_mono_ns: int | None = None, t_utc_ns: int | None = None
    ) -> LogLine:
        """A log line from a ``logging`` record, received now (or at the times given)."""
        return cls(
            t_mono_ns=time.monotonic_ns() if t_mono_ns is None else t_mono_ns,
            t_utc_ns=time.time_ns() if t_utc_ns is None else t_utc_ns,
            level=record.levelno,
            message=record.getMessage(),
            name=record.name,
            file=record.pathname,
            line=record.lineno or 0,
        )


def now_ns() -> tuple[int, int]:
    """(monotonic, UTC) receipt times, now."""
    return time.monotonic_ns(), time.time_ns()
