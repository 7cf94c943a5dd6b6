"""The messages of the core topics (schemas in ``onboard/recorder/schemas.py``; the
sensor kinds build theirs in ``onboard/sensors``). Pure: the recorder passes each
sample's time on its clock and ``stamp``, the Foxglove time of a monotonic instant."""

from __future__ import annotations

import logging
from collections.abc import Callable
from typing import Any

from onboard.recorder.inputs import (
    AttitudeSample,
    GnssRaw,
    LogLine,
    MissionEvent,
    PositionFix,
    VehicleState,
)
from onboard.recorder.schemas import foxglove_log_level
from onboard.sensors.registry import finite

log = logging.getLogger(__name__)

Stamp = Callable[[int], dict[str, int]]


def heading(deg: float) -> float:
    """0 <= heading < 360 (``-1e-17 % 360`` is 360.0 in floating point)."""
    h = deg % 360.0
    return 0.0 if h >= 360.0 else h


def attitude_message(att: AttitudeSample, t_att: int, stamp: Stamp) -> dict[str, Any] | None:
    """``/attitude``, or None when a value is not finite (not logged)."""
    roll, pitch, hdg = finite(att.roll_deg), finite(att.pitch_deg), finite(att.heading_deg)
    if roll is None or pitch is None or hdg is None:
        log.debug("attitude not finite, not logged: %r", att)
        return None
    return {
        "timestamp": stamp(t_att),
        "t_mono_ns": att.t_mono_ns,
        "time_boot_ms": att.time_boot_ms,
        "t_att_mono_ns": t_att,
        "roll_deg": roll,
        "pitch_deg": pitch,
        "heading_deg": heading(hdg),
    }


def gnss_raw_message(g: GnssRaw, t_raw: int | None, stamp: Stamp) -> dict[str, Any]:
    """``/gnss/raw``; ``t_raw`` is None before the autopilot's clock is mapped."""
    return {
        "timestamp": stamp(g.t_mono_ns if t_raw is None else t_raw),
        "t_mono_ns": g.t_mono_ns,
        "time_boot_ms": g.time_boot_ms,
        "t_raw_mono_ns": t_raw,
        "fix_type": max(0, g.fix_type),
        "fix_name": g.fix_name,
        "satellites": g.satellites,
        "hdop": finite(g.hdop),
        "vdop": finite(g.vdop),
        "latitude": finite(g.latitude_deg) or 0.0,
        "longitude": finite(g.longitude_deg) or 0.0,
        "alt_msl_m": finite(g.alt_msl_m),
        "alt_ellipsoid_m": finite(g.alt_ellipsoid_m),
        "h_acc_m": finite(g.h_acc_m),
        "v_acc_m": finite(g.v_acc_m),
    }


def fix_message(fix: PositionFix, t_fix: int, stamp: Stamp) -> dict[str, Any]:
    """``/gps/fix`` (``foxglove.LocationFix``); ``t_fix`` from the autopilot's time_boot_ms."""
    return {
        "timestamp": stamp(t_fix),
        "frame_id": "wgs84",
        "latitude": fix.latitude_deg,
        "longitude": fix.longitude_deg,
        "altitude": fix.altitude_m,
        "position_covariance": [0.0] * 9,
        "position_covariance_type": 0,
        "t_mono_ns": fix.t_mono_ns,
        "time_boot_ms": fix.time_boot_ms,
        "t_fix_mono_ns": t_fix,
    }


def vehicle_state_message(vs: VehicleState, stamp: Stamp) -> dict[str, Any]:
    return {
        "timestamp": stamp(vs.t_mono_ns),
        "t_mono_ns": vs.t_mono_ns,
        "mode": vs.mode,
        "armed": vs.armed,
        "battery_voltage_v": finite(vs.battery_voltage_v),
        "battery_remaining_pct": finite(vs.battery_remaining_pct),
        "fix_type": vs.fix_type,
        "satellites": vs.satellites,
        "hdop": finite(vs.hdop),
        "link_ok": vs.link_ok,
    }


def event_message(ev: MissionEvent, stamp: Stamp) -> dict[str, Any]:
    return {
        "timestamp": stamp(ev.t_mono_ns),
        "t_mono_ns": ev.t_mono_ns,
        "kind": ev.kind.value,
        "item": ev.item,
        "detail": ev.detail,
        "run_id": ev.run_id,
    }


def log_message(line: LogLine, stamp: Stamp) -> dict[str, Any]:
    return {
        "timestamp": stamp(line.t_mono_ns),
        "level": foxglove_log_level(line.level),
        "message": line.message,
        "name": line.name,
        "file": line.file,
        "line": max(0, line.line),
        "t_mono_ns": line.t_mono_ns,
    }
