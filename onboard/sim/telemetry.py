"""What the simulated Rover reports: stream tables and message builders.

Functions of the :class:`~onboard.sim.vehicle.Vehicle`'s state, which the MAVLink
endpoint (:mod:`onboard.sim.endpoint`) sends on its links. Field values follow the
capture of a real Rover 4.7.
"""

from __future__ import annotations

import math
from typing import TYPE_CHECKING, Any

from pymavlink.dialects.v20 import ardupilotmega as mavlink

from onboard.sim.modes import _MANUAL_INPUT_MODES, _NAV_MODES, AUTO, HOLD, INITIALISING
from onboard.sim.physics import bearing_rad

if TYPE_CHECKING:
    from onboard.sim.vehicle import Vehicle

#: ArduPilot's AUTOPILOT_VERSION in the capture, without FTP (bit 5): the simulator
#: has no MAVLink FTP server and MAVSDK would try it for parameters.
CAPABILITIES = 61935 & ~mavlink.MAV_PROTOCOL_CAPABILITY_FTP
FLIGHT_SW_VERSION = 67567616  # 4.7.0-dev, as in the capture
MIN_INTERVAL_S = 0.025  # Rover sends at most at 80 % of its 50 Hz loop

# Sensors as SYS_STATUS reports them (bits of the capture).
_SENSORS_PRESENT = 322034735
_SENSORS_ENABLED = 320986159
_SENSORS_HEALTH = 322034991
_GPS_BIT = mavlink.MAV_SYS_STATUS_SENSOR_GPS

# Message ids.
HEARTBEAT = mavlink.MAVLINK_MSG_ID_HEARTBEAT
SYS_STATUS = mavlink.MAVLINK_MSG_ID_SYS_STATUS
SYSTEM_TIME = mavlink.MAVLINK_MSG_ID_SYSTEM_TIME
GPS_RAW_INT = mavlink.MAVLINK_MSG_ID_GPS_RAW_INT
ATTITUDE = mavlink.MAVLINK_MSG_ID_ATTITUDE
LOCAL_POSITION_NED = mavlink.MAVLINK_MSG_ID_LOCAL_POSITION_NED
GLOBAL_POSITION_INT = mavlink.MAVLINK_MSG_ID_GLOBAL_POSITION_INT
MISSION_CURRENT = mavlink.MAVLINK_MSG_ID_MISSION_CURRENT
NAV_CONTROLLER_OUTPUT = mavlink.MAVLINK_MSG_ID_NAV_CONTROLLER_OUTPUT
VFR_HUD = mavlink.MAVLINK_MSG_ID_VFR_HUD
BATTERY_STATUS = mavlink.MAVLINK_MSG_ID_BATTERY_STATUS
EXTENDED_SYS_STATE = mavlink.MAVLINK_MSG_ID_EXTENDED_SYS_STATE
HOME_POSITION = mavlink.MAVLINK_MSG_ID_HOME_POSITION
GPS_GLOBAL_ORIGIN = mavlink.MAVLINK_MSG_ID_GPS_GLOBAL_ORIGIN
AUTOPILOT_VERSION = mavlink.MAVLINK_MSG_ID_AUTOPILOT_VERSION
POWER_STATUS = mavlink.MAVLINK_MSG_ID_POWER_STATUS
MEMINFO = mavlink.MAVLINK_MSG_ID_MEMINFO
EKF_STATUS_REPORT = mavlink.MAVLINK_MSG_ID_EKF_STATUS_REPORT
POSITION_TARGET_GLOBAL_INT = mavlink.MAVLINK_MSG_ID_POSITION_TARGET_GLOBAL_INT
RC_CHANNELS = mavlink.MAVLINK_MSG_ID_RC_CHANNELS
SERVO_OUTPUT_RAW = mavlink.MAVLINK_MSG_ID_SERVO_OUTPUT_RAW

#: What Rover sends unrequested on a fresh link, 1 Hz each (the capture).
DEFAULT_STREAMS: dict[int, float] = {
    m: 1.0 for m in (HEARTBEAT, SYS_STATUS, POWER_STATUS, MEMINFO, MISSION_CURRENT, GPS_RAW_INT,
                     NAV_CONTROLLER_OUTPUT, GLOBAL_POSITION_INT, LOCAL_POSITION_NED, ATTITUDE,
                     VFR_HUD, SYSTEM_TIME, BATTERY_STATUS, EXTENDED_SYS_STATE, EKF_STATUS_REPORT,
                     RC_CHANNELS, SERVO_OUTPUT_RAW, POSITION_TARGET_GLOBAL_INT)
}
#: REQUEST_DATA_STREAM groups (ArduPilot's SRn_ streams) -> message ids.
STREAM_GROUPS: dict[int, tuple[int, ...]] = {
    mavlink.MAV_DATA_STREAM_EXTENDED_STATUS: (SYS_STATUS, POWER_STATUS, MEMINFO, MISSION_CURRENT,
                                              GPS_RAW_INT, NAV_CONTROLLER_OUTPUT),
    mavlink.MAV_DATA_STREAM_POSITION: (GLOBAL_POSITION_INT, LOCAL_POSITION_NED),
    mavlink.MAV_DATA_STREAM_EXTRA1: (ATTITUDE,),
    mavlink.MAV_DATA_STREAM_EXTRA2: (VFR_HUD,),
    mavlink.MAV_DATA_STREAM_EXTRA3: (SYSTEM_TIME, BATTERY_STATUS, EKF_STATUS_REPORT, EXTENDED_SYS_STATE),
    mavlink.MAV_DATA_STREAM_RC_CHANNELS: (RC_CHANNELS, SERVO_OUTPUT_RAW),
    mavlink.MAV_DATA_STREAM_RAW_CONTROLLER: (POSITION_TARGET_GLOBAL_INT,),
}
_NAV_ONLY = {NAV_CONTROLLER_OUTPUT, POSITION_TARGET_GLOBAL_INT}


def mission_current_msg(v: Vehicle) -> Any:
    items = v.missions[0]
    total = len(items) - 1
    if total <= 0:
        state = mavlink.MISSION_STATE_NO_MISSION
    elif v.mission_state == "running":
        state = mavlink.MISSION_STATE_ACTIVE
    elif v.mission_state == "complete":
        state = mavlink.MISSION_STATE_COMPLETE
    else:
        state = mavlink.MISSION_STATE_NOT_STARTED
    return mavlink.MAVLink_mission_current_message(v.cur, total, state, 1 if v.mode == AUTO else 0)

def heartbeat_msg(v: Vehicle) -> Any:
    base = mavlink.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED
    if v.mode in _MANUAL_INPUT_MODES or v.mode == INITIALISING:
        base |= mavlink.MAV_MODE_FLAG_MANUAL_INPUT_ENABLED
    if v.mode in _NAV_MODES:
        base |= mavlink.MAV_MODE_FLAG_GUIDED_ENABLED
    if v.armed:
        base |= mavlink.MAV_MODE_FLAG_SAFETY_ARMED
    if v.mode == INITIALISING:
        status = mavlink.MAV_STATE_CALIBRATING
    elif v.batt_failsafe or v.ekf_failsafe:
        status = mavlink.MAV_STATE_CRITICAL
    elif v.mode == HOLD:
        status = mavlink.MAV_STATE_STANDBY
    else:
        status = mavlink.MAV_STATE_ACTIVE
    return mavlink.MAVLink_heartbeat_message(mavlink.MAV_TYPE_SURFACE_BOAT,
                                             mavlink.MAV_AUTOPILOT_ARDUPILOTMEGA,
                                             base, v.mode, status, 3)

def sys_status_msg(v: Vehicle) -> Any:
    health = _SENSORS_HEALTH if v.has_fix else _SENSORS_HEALTH & ~_GPS_BIT
    if not v.prearm_ok:
        health &= ~mavlink.MAV_SYS_STATUS_PREARM_CHECK
    return mavlink.MAVLink_sys_status_message(
        _SENSORS_PRESENT, _SENSORS_ENABLED, health, 0, int(v.voltage() * 1000),
        int(getattr(v, "current_a", 0.8) * 100), v.battery_remaining(),
        0, 0, 0, 0, 0, 0, 0, 0, 0)

def battery_status_msg(v: Vehicle) -> Any:
    mv = int(v.voltage() * 1000)
    return mavlink.MAVLink_battery_status_message(
        0, 0, 0, 32767, [mv] + [65535] * 9, int(getattr(v, "current_a", 0.8) * 100),
        int(v.consumed_mah), int(v.consumed_mah * 0.012 * 36), v.battery_remaining(),
        0, 3 if v.batt_failsafe else 1, [0, 0, 0, 0], 0, 0)

def gps_raw_msg(v: Vehicle, t: float) -> Any:
    if not v.has_fix or v.gps_sample is None or v.gps_sample[0] < v.fix_t - 0.2:
        return mavlink.MAVLink_gps_raw_int_message(
            0, 1 if t >= v.fix_t else 0, 0, 0, 0, 65535, 65535, 0, 0, 0 if t < v.fix_t else 3,
            0, 0, 0, 0, 0, 0)
    gt, gx, gy, gvx, gvy = v.gps_sample
    lon, lat = v.to_lonlat(gx, gy)
    vel = math.hypot(gvx, gvy)
    cog = (math.degrees(math.atan2(gvx, gvy)) + 360.0) % 360.0
    h = v.hydro
    if h is not None and h.settings.gnss_heights and v.gps_height is not None:
        # As Rover SITL: the fix type, alt (MSL: here the datum), alt_ellipsoid, h_acc, v_acc.
        st = h.settings
        return mavlink.MAVLink_gps_raw_int_message(
            max(0, int((gt - v.boot_t) * 1e6)), st.gnss_fix_type,
            int(round(lat * 1e7)), int(round(lon * 1e7)),
            int(round((v.gps_height - st.geoid_separation_m) * 1000)), 121, 200, int(vel * 100),
            int(cog * 100) if vel > 0.2 else 0, 17, int(round(v.gps_height * 1000)),
            max(1, int(round(1000 * v.gps_noise_m))), max(1, int(round(1000 * st.gnss_v_sigma_m))),
            0, 0, 0)
    return mavlink.MAVLink_gps_raw_int_message(
        max(0, int((gt - v.boot_t) * 1e6)), mavlink.GPS_FIX_TYPE_3D_FIX,
        int(round(lat * 1e7)), int(round(lon * 1e7)), 0, 121, 200, int(vel * 100),
        int(cog * 100) if vel > 0.2 else 0, 10, 0, int(1000 * max(0.3, v.gps_noise_m)), 300, 0, 0, 0)

def ekf_status_msg(v: Vehicle, t: float) -> Any:
    # As Rover SITL: uninitialised, then constant-position mode (0xa7) until the EKF
    # uses GPS (0x33f); back to 0xa7 when it loses it.
    if t < v.alive_t + 1.0:
        flags = 0x400
    elif t < v.ekf_t or v.ekf_failsafe:
        flags = 0x0A7
    else:
        flags = 0x33F
    var = 0.1 if not v.ekf_failsafe else 1.2
    return mavlink.MAVLink_ekf_status_report_message(flags, var, var, var, 0.05, 0.0, 0.0)

def nav_msg(v: Vehicle, msgid: int, tb: int) -> Any | None:
    if v.mode not in _NAV_MODES or not v.armed:
        return None
    x, y = v.ekf_xy()
    target = v.nav_target or v.loiter_point or (x, y)
    brg = int(round(math.degrees(bearing_rad(x, y, *target)))) % 360
    if msgid == NAV_CONTROLLER_OUTPUT:
        dist = int(min(65535, math.hypot(target[0] - x, target[1] - y)))
        return mavlink.MAVLink_nav_controller_output_message(0.0, 0.0, brg, brg, dist, 0.0, 0.0, 0.0)
    lon, lat = v.to_lonlat(*target)
    return mavlink.MAVLink_position_target_global_int_message(
        tb, 0, 65016, int(round(lat * 1e7)), int(round(lon * 1e7)), 0.0, 0, 0, 0, 0, 0, 0, 0, 0)

def build(v: Vehicle, msgid: int, t: float) -> Any | None:
    """The message ``msgid`` as it stands at simulated time ``t`` (None: not now)."""
    s = v.boat.state
    tb = v.time_boot_ms(t)
    if msgid == HEARTBEAT:
        return heartbeat_msg(v)
    if msgid == MISSION_CURRENT:
        return mission_current_msg(v)
    if msgid == SYS_STATUS:
        return sys_status_msg(v)
    if msgid == BATTERY_STATUS:
        return battery_status_msg(v)
    if msgid == POWER_STATUS:
        return mavlink.MAVLink_power_status_message(5000, 0, 0)
    if msgid == MEMINFO:
        return mavlink.MAVLink_meminfo_message(0, 65535, 131072)
    if msgid == GPS_RAW_INT:
        return gps_raw_msg(v, t)
    if msgid == GLOBAL_POSITION_INT:
        if t < v.fix_t:
            return mavlink.MAVLink_global_position_int_message(tb, 0, 0, 0, 0, 0, 0, 0, 0)
        x, y = v.ekf_xy()
        lon, lat = v.to_lonlat(x, y)
        hdg = int((math.degrees(s.heading_rad) % 360.0) * 100)
        return mavlink.MAVLink_global_position_int_message(
            tb, int(round(lat * 1e7)), int(round(lon * 1e7)), 0, 0,
            int(round(s.vy * 100)), int(round(s.vx * 100)), 0, hdg)
    if msgid == LOCAL_POSITION_NED:
        if v.home is None:
            return None
        hx, hy = v.to_xy(*v.home)
        x, y = v.ekf_xy()
        return mavlink.MAVLink_local_position_ned_message(tb, y - hy, x - hx, 0.0, s.vy, s.vx, 0.0)
    if msgid == ATTITUDE:
        yaw = (s.heading_rad + math.pi) % (2 * math.pi) - math.pi
        roll = pitch = 0.0
        if v.hydro is not None:
            roll, pitch = v.hydro.settings.attitude(t)
        return mavlink.MAVLink_attitude_message(tb, roll, pitch, yaw, 0.0, 0.0, s.yaw_rate_rps)
    if msgid == VFR_HUD:
        gs = math.hypot(s.vx, s.vy)
        hdg = int(round(math.degrees(s.heading_rad) % 360.0)) % 360
        return mavlink.MAVLink_vfr_hud_message(abs(s.speed_mps), gs, hdg, int(v.throttle_pct), 0.0, 0.0)
    if msgid == SYSTEM_TIME:
        utc_us = int(v.clock.utc_of(t) * 1e6) if v.has_fix else 0
        return mavlink.MAVLink_system_time_message(utc_us, tb)
    if msgid == EXTENDED_SYS_STATE:
        return mavlink.MAVLink_extended_sys_state_message(0, 0)
    if msgid == HOME_POSITION:
        return home_msg(v)
    if msgid == EKF_STATUS_REPORT:
        return ekf_status_msg(v, t)
    if msgid == RC_CHANNELS:
        return mavlink.MAVLink_rc_channels_message(tb, 16, *([1500] * 18), 0)
    if msgid == SERVO_OUTPUT_RAW:
        thr = int(1500 + 5 * v.throttle_pct) if v.armed else 1500
        return mavlink.MAVLink_servo_output_raw_message(int(t * 1e6) & 0xFFFFFFFF, 0, 1500, 0, thr,
                                                        *([0] * 13))
    if msgid in _NAV_ONLY:
        return nav_msg(v, msgid, tb)
    if msgid == AUTOPILOT_VERSION:
        return mavlink.MAVLink_autopilot_version_message(
            CAPABILITIES, FLIGHT_SW_VERSION, 0, 0, 0, list(b"riverine"), [0] * 8, [0] * 8, 0, 0, 0,
            list(b"riverine-sim-0001\x00"))
    if msgid == GPS_GLOBAL_ORIGIN:
        if v.home is None:
            return None
        lon, lat = v.home
        return mavlink.MAVLink_gps_global_origin_message(int(round(lat * 1e7)), int(round(lon * 1e7)), 0,
                                                         int(t * 1e6))
    return None

def home_msg(v: Vehicle) -> Any | None:
    if v.home is None:
        return None
    lon, lat = v.home
    return mavlink.MAVLink_home_position_message(
        int(round(lat * 1e7)), int(round(lon * 1e7)), 0, 0.0, 0.0, 0.0,
        [math.nan] * 4, 0.0, 0.0, 0.0, int(v.clock.now() * 1e6))

