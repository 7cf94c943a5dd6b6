"""Typed telemetry samples, decoded from MAVLink message fields.

Pure: a dict of MAVLink fields (as ``mavlink_direct`` delivers them, JSON-decoded)
in, a frozen dataclass out. Every sample carries ``t_mono_ns``, the monotonic
receipt time on this computer, so the recorder can place soundings between fixes.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any

from onboard.vehicle.modes import mode_name

MAV_MODE_FLAG_SAFETY_ARMED = 128


@dataclass(frozen=True, slots=True)
class Position:
    """GLOBAL_POSITION_INT: the EKF position (use this, not GPS_RAW_INT, to place data)."""

    t_mono_ns: int
    time_boot_ms: int
    lat_deg: float
    lon_deg: float
    alt_m: float
    relative_alt_m: float
    vn_mps: float
    ve_mps: float
    heading_deg: float | None

    @property
    def sog_mps(self) -> float:
        return math.hypot(self.vn_mps, self.ve_mps)


@dataclass(frozen=True, slots=True)
class Attitude:
    t_mono_ns: int
    time_boot_ms: int
    roll_rad: float
    pitch_rad: float
    yaw_rad: float


#: MAVLink GPS_FIX_TYPE -> the name the log uses (``/gnss/raw``'s ``fix_name``).
FIX_NAMES = ("no_gps", "no_fix", "2d", "3d", "dgps", "rtk_float", "rtk_fixed", "static", "ppp")
#: GPS_RAW_INT's time_usec below this is the autopilot's boot time (ArduPilot sends
#: the fix's time since boot: 9835000 µs in the Rover capture); above it, Unix time.
_BOOT_TIME_LIMIT_US = 10**13


def fix_name(fix_type: int) -> str:
    return FIX_NAMES[fix_type] if 0 <= fix_type < len(FIX_NAMES) else f"type_{fix_type}"


@dataclass(frozen=True, slots=True)
class GpsFix:
    """GPS_RAW_INT: the receiver's own solution and its quality (fix type 3 = 3D,
    5 = RTK float, 6 = RTK fixed). Heights and accuracies are None when not sent."""

    t_mono_ns: int
    fix_type: int
    satellites: int | None
    hdop: float | None
    vdop: float | None = None
    time_boot_ms: int | None = None
    lat_deg: float = 0.0
    lon_deg: float = 0.0
    alt_msl_m: float | None = None
    alt_ellipsoid_m: float | None = None
    h_acc_m: float | None = None
    v_acc_m: float | None = None

    @property
    def has_3d_fix(self) -> bool:
        return self.fix_type >= 3

    @property
    def fix_name(self) -> str:
        return fix_name(self.fix_type)


@dataclass(frozen=True, slots=True)
class Battery:
    """SYS_STATUS: pack voltage and remaining charge."""

    t_mono_ns: int
    voltage_v: float | None
    current_a: float | None
    remaining_pct: float | None


@dataclass(frozen=True, slots=True)
class Heartbeat:
    t_mono_ns: int
    custom_mode: int
    armed: bool
    system_status: int

    @property
    def mode(self) -> str:
        return mode_name(self.custom_mode)


@dataclass(frozen=True, slots=True)
class MissionCurrent:
    """MISSION_CURRENT: ``seq`` the item being flown to, ``total`` the last seq (ArduPilot)."""

    t_mono_ns: int
    seq: int
    total: int | None
    mission_state: int | None


@dataclass(frozen=True, slots=True)
class ItemReached:
    t_mono_ns: int
    seq: int


@dataclass(frozen=True, slots=True)
class SystemTime:
    """SYSTEM_TIME: the autopilot's UTC (from GPS; 0 until it has one) at its boot time."""

    t_mono_ns: int
    time_unix_usec: int
    time_boot_ms: int


#: EKF_STATUS_REPORT flags (ardupilotmega EKF_STATUS_FLAGS).
EKF_POS_HORIZ_ABS = 0x10
EKF_CONST_POS_MODE = 0x80
EKF_UNINITIALIZED = 0x400
EKF_GPS_GLITCHING = 0x8000
#: SYS_STATUS sensor bit: ArduPilot's pre-arm checks (health set = they pass).
MAV_SYS_STATUS_PREARM_CHECK = 0x10000000


@dataclass(frozen=True, slots=True)
class EkfStatus:
    """EKF_STATUS_REPORT: what the autopilot's estimator vouches for."""

    t_mono_ns: int
    flags: int

    @property
    def position_ok(self) -> bool:
        """An absolute horizontal position the autopilot navigates by (seen on Rover SITL:
        0xa7, constant-position mode, until "EKF3 IMU0 is using GPS", then 0x33f)."""
        f = self.flags
        return bool(f & EKF_POS_HORIZ_ABS) and not f & (EKF_CONST_POS_MODE | EKF_UNINITIALIZED)


@dataclass(frozen=True, slots=True)
class Health:
    """SYS_STATUS's pre-arm bit: None when the autopilot does not report it."""

    t_mono_ns: int
    prearm_ok: bool | None


@dataclass(frozen=True, slots=True)
class Home:
    t_mono_ns: int
    lat_deg: float
    lon_deg: float
    alt_m: float


@dataclass(frozen=True, slots=True)
class StatusText:
    t_mono_ns: int
    severity: int
    text: str


def _f(d: dict[str, Any], key: str, default: float = 0.0) -> float:
    v = d.get(key, default)
    try:
        return float(v)
    except (TypeError, ValueError):
        return default


def _i(d: dict[str, Any], key: str, default: int = 0) -> int:
    v = d.get(key, default)
    try:
        return int(v)
    except (TypeError, ValueError):
        return default


def decode_position(d: dict[str, Any], t_mono_ns: int) -> Position:
    hdg = _i(d, "hdg", 65535)
    return Position(
        t_mono_ns=t_mono_ns,
        time_boot_ms=_i(d, "time_boot_ms"),
        lat_deg=_i(d, "lat") * 1e-7,
        lon_deg=_i(d, "lon") * 1e-7,
        alt_m=_i(d, "alt") * 1e-3,
        relative_alt_m=_i(d, "relative_alt") * 1e-3,
        vn_mps=_i(d, "vx") * 1e-2,
        ve_mps=_i(d, "vy") * 1e-2,
        heading_deg=None if hdg == 65535 else hdg * 1e-2,
    )


def decode_attitude(d: dict[str, Any], t_mono_ns: int) -> Attitude:
    return Attitude(t_mono_ns, _i(d, "time_boot_ms"), _f(d, "roll"), _f(d, "pitch"), _f(d, "yaw"))


def decode_gps(d: dict[str, Any], t_mono_ns: int) -> GpsFix:
    sats = _i(d, "satellites_visible", 255)
    eph = _i(d, "eph", 65535)
    epv = _i(d, "epv", 65535)
    fix = _i(d, "fix_type")
    usec = _i(d, "time_usec")
    # MAVLink 2 zero-fills extensions an autopilot does not send: accuracies of 0 are "not
    # sent", and so is an alt_ellipsoid of 0 unless an accuracy shows the extensions were
    # filled in (Rover SITL at a home altitude of 0 sends 0 with h_acc/v_acc 300 mm).
    # No height at all without a 3D fix.
    has_3d = fix >= 3
    alt_ell = _i(d, "alt_ellipsoid")
    h_acc = _i(d, "h_acc")
    v_acc = _i(d, "v_acc")
    ell_sent = alt_ell != 0 or h_acc > 0 or v_acc > 0
    return GpsFix(
        t_mono_ns,
        fix,
        None if sats == 255 else sats,
        None if eph == 65535 else eph / 100.0,
        None if epv == 65535 else epv / 100.0,
        usec // 1000 if 0 < usec < _BOOT_TIME_LIMIT_US else None,
        _i(d, "lat") * 1e-7,
        _i(d, "lon") * 1e-7,
        _i(d, "alt") * 1e-3 if has_3d else None,
        alt_ell * 1e-3 if has_3d and ell_sent else None,
        h_acc * 1e-3 if h_acc > 0 else None,
        v_acc * 1e-3 if v_acc > 0 else None,
    )


def decode_battery(d: dict[str, Any], t_mono_ns: int) -> Battery:
    mv = _i(d, "voltage_battery", 65535)
    ca = _i(d, "current_battery", -1)
    rem = _i(d, "battery_remaining", -1)
    return Battery(
        t_mono_ns,
        None if mv in (65535, 0xFFFF) else mv / 1000.0,
        None if ca == -1 else ca / 100.0,
        None if rem < 0 else float(rem),
    )


def decode_ekf_status(d: dict[str, Any], t_mono_ns: int) -> EkfStatus:
    return EkfStatus(t_mono_ns, _i(d, "flags"))


def decode_health(d: dict[str, Any], t_mono_ns: int) -> Health:
    bit = MAV_SYS_STATUS_PREARM_CHECK
    if not _i(d, "onboard_control_sensors_present") & bit:
        return Health(t_mono_ns, None)
    return Health(t_mono_ns, bool(_i(d, "onboard_control_sensors_health") & bit))


def decode_heartbeat(d: dict[str, Any], t_mono_ns: int) -> Heartbeat:
    return Heartbeat(
        t_mono_ns,
        _i(d, "custom_mode"),
        bool(_i(d, "base_mode") & MAV_MODE_FLAG_SAFETY_ARMED),
        _i(d, "system_status"),
    )


def decode_mission_current(d: dict[str, Any], t_mono_ns: int) -> MissionCurrent:
    total = d.get("total")
    state = d.get("mission_state")
    return MissionCurrent(
        t_mono_ns,
        _i(d, "seq"),
        None if total is None or int(total) == 65535 else int(total),
        None if state is None else int(state),
    )


def decode_item_reached(d: dict[str, Any], t_mono_ns: int) -> ItemReached:
    return ItemReached(t_mono_ns, _i(d, "seq"))


def decode_system_time(d: dict[str, Any], t_mono_ns: int) -> SystemTime:
    return SystemTime(t_mono_ns, _i(d, "time_unix_usec"), _i(d, "time_boot_ms"))


def decode_home(d: dict[str, Any], t_mono_ns: int) -> Home:
    return Home(t_mono_ns, _i(d, "latitude") * 1e-7, _i(d, "longitude") * 1e-7, _i(d, "altitude") * 1e-3)


def decode_statustext(d: dict[str, Any], t_mono_ns: int) -> StatusText:
    text = d.get("text", "")
    return StatusText(t_mono_ns, _i(d, "severity"), str(text).rstrip("\x00"))
