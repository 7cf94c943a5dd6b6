"""Topics and JSON schemas of the Riverine MCAP log (docs/contracts.md).

Foxglove's well-known schemas are given under Foxglove's names with the fields
Foxglove's panels read; Riverine adds ``t_mono_ns`` to every message (an extra
property, which Foxglove ignores). Riverine's own schemas list every field as
required: a field that is unknown is ``null``, never absent.
"""

from __future__ import annotations

import json
from typing import Any

from drivers.errors import REJECT_REASONS
from onboard.recorder.inputs import MISSION_EVENT_KINDS

MESSAGE_ENCODING = "json"
SCHEMA_ENCODING = "jsonschema"
PROFILE = ""

_TIME: dict[str, Any] = {
    "type": "object",
    "title": "time",
    "properties": {
        "sec": {"type": "integer", "minimum": 0},
        "nsec": {"type": "integer", "minimum": 0, "maximum": 999_999_999},
    },
    "required": ["sec", "nsec"],
}
_MONO: dict[str, Any] = {
    "type": "integer",
    "description": "the Pi's monotonic receipt time, ns (CLOCK_MONOTONIC)",
}
_NUM_OR_NULL: dict[str, Any] = {"type": ["number", "null"]}
_INT_OR_NULL: dict[str, Any] = {"type": ["integer", "null"]}


def _enum(title: str, names: list[str]) -> dict[str, Any]:
    return {
        "title": title,
        "oneOf": [{"title": name, "const": value} for value, name in enumerate(names)],
    }


LOCATION_FIX: dict[str, Any] = {
    "title": "foxglove.LocationFix",
    "description": "A navigation satellite fix for any Global Navigation Satellite System",
    "type": "object",
    "properties": {
        "timestamp": _TIME,
        "frame_id": {"type": "string"},
        "latitude": {"type": "number", "description": "degrees"},
        "longitude": {"type": "number", "description": "degrees"},
        "altitude": {"type": "number", "description": "metres"},
        "position_covariance": {
            "type": "array", "items": {"type": "number"}, "minItems": 9, "maxItems": 9,
        },
        "position_covariance_type": _enum(
            "foxglove.PositionCovarianceType",
            ["UNKNOWN", "APPROXIMATED", "DIAGONAL_KNOWN", "KNOWN"],
        ),
        "t_mono_ns": _MONO,
        "time_boot_ms": {**_INT_OR_NULL, "description": "the autopilot's time_boot_ms"},
        "t_fix_mono_ns": {
            "type": "integer",
            "description": "the fix's time on the Pi's monotonic clock (from time_boot_ms)",
        },
    },
    "required": [
        "timestamp", "frame_id", "latitude", "longitude", "altitude",
        "position_covariance", "position_covariance_type",
    ],
}

LOG: dict[str, Any] = {
    "title": "foxglove.Log",
    "description": "A log message",
    "type": "object",
    "properties": {
        "timestamp": _TIME,
        "level": _enum("foxglove.LogLevel", ["UNKNOWN", "DEBUG", "INFO", "WARNING", "ERROR", "FATAL"]),
        "message": {"type": "string"},
        "name": {"type": "string"},
        "file": {"type": "string"},
        "line": {"type": "integer", "minimum": 0},
        "t_mono_ns": _MONO,
    },
    "required": ["timestamp", "level", "message", "name", "file", "line"],
}

GEOJSON: dict[str, Any] = {
    "title": "foxglove.GeoJSON",
    "description": "GeoJSON data for annotating maps",
    "type": "object",
    "properties": {
        "geojson": {"type": "string", "description": "GeoJSON data encoded as a UTF-8 string"},
        "t_mono_ns": _MONO,
    },
    "required": ["geojson"],
}

DEPTH_FLAGS = [
    # the depth driver's (drivers/depth.py) ...
    "out_of_range", "no_bottom", "unknown_draft",
    # ... a sentence it rejected ("rejected" and the reason: never a depth) ...
    "rejected", *REJECT_REASONS,
    # ... and the placement's (onboard/recorder/placement.py)
    "wide_bracket", "long_gap", "extrapolated", "no_position", "stale_link", "position_not_vouched",
]

DEPTH_SAMPLE: dict[str, Any] = {
    "title": "riverine.DepthSample",
    "description": "One sounding, placed at the boat's position at the sounding's time",
    "type": "object",
    "properties": {
        "timestamp": {**_TIME, "description": "the sounding's UTC time"},
        "t_mono_ns": _MONO,
        "t_sounding_mono_ns": {
            "type": "integer",
            "description": "receipt time minus the sounder's latency, monotonic ns",
        },
        "depth_m": {**_NUM_OR_NULL, "description": "below the water surface"},
        "raw_depth_m": {**_NUM_OR_NULL, "description": "below the transducer"},
        "offset_m": {**_NUM_OR_NULL, "description": "transducer depth below the surface"},
        "temperature_c": _NUM_OR_NULL,
        "sentence": {"type": "string", "description": "the raw NMEA sentence"},
        "talker": {"type": "string"},
        "source": {"enum": ["DPT", "DBT", "DBS"]},
        "latitude": {**_NUM_OR_NULL, "description": "degrees, at the sounding's time"},
        "longitude": {**_NUM_OR_NULL, "description": "degrees, at the sounding's time"},
        "position_age_s": {
            **_NUM_OR_NULL,
            "description": "sounding time minus the time of the earlier fix used",
        },
        "bracket_s": {**_NUM_OR_NULL, "description": "time between the bracketing fixes"},
        "flags": {"type": "array", "items": {"enum": DEPTH_FLAGS}, "uniqueItems": True},
        "valid": {"type": "boolean", "description": "usable for the depth map"},
    },
    "required": [
        "timestamp", "t_mono_ns", "t_sounding_mono_ns", "depth_m", "raw_depth_m", "offset_m",
        "temperature_c", "sentence", "talker", "source", "latitude", "longitude",
        "position_age_s", "bracket_s", "flags", "valid",
    ],
}

SIDESCAN_STATUS: dict[str, Any] = {
    "title": "riverine.SidescanStatus",
    "description": "One side-scan sonar status sentence",
    "type": "object",
    "properties": {
        "timestamp": _TIME,
        "t_mono_ns": _MONO,
        "recording": {"type": ["boolean", "null"]},
        "ping_hz": _NUM_OR_NULL,
        "range_m": {**_NUM_OR_NULL, "description": "range per side"},
        "file": {"type": ["string", "null"], "description": "current recording file"},
        "error_mask": {**_INT_OR_NULL, "description": "the sonar's error bitmask"},
        "errors": {"type": "array", "items": {"type": "string"}, "description": "error names"},
        "sentence": {"type": "string"},
    },
    "required": [
        "timestamp", "t_mono_ns", "recording", "ping_hz", "range_m", "file", "error_mask",
        "errors", "sentence",
    ],
}

VEHICLE_STATE: dict[str, Any] = {
    "title": "riverine.VehicleState",
    "description": "The autopilot's state: 1 Hz and on change",
    "type": "object",
    "properties": {
        "timestamp": _TIME,
        "t_mono_ns": _MONO,
        "mode": {"type": "string"},
        "armed": {"type": "boolean"},
        "battery_voltage_v": _NUM_OR_NULL,
        "battery_remaining_pct": _NUM_OR_NULL,
        "fix_type": _INT_OR_NULL,
        "satellites": _INT_OR_NULL,
        "hdop": _NUM_OR_NULL,
        "link_ok": {"type": "boolean"},
    },
    "required": [
        "timestamp", "t_mono_ns", "mode", "armed", "battery_voltage_v",
        "battery_remaining_pct", "fix_type", "satellites", "hdop", "link_ok",
    ],
}

_BOOT_MS: dict[str, Any] = {**_INT_OR_NULL, "description": "the autopilot's time_boot_ms"}

ATTITUDE: dict[str, Any] = {
    "title": "riverine.Attitude",
    "description": "The boat's attitude (MAVLink ATTITUDE), for the lever-arm correction",
    "type": "object",
    "properties": {
        "timestamp": {**_TIME, "description": "the sample's UTC time"},
        "t_mono_ns": _MONO,
        "time_boot_ms": _BOOT_MS,
        "t_att_mono_ns": {
            "type": "integer",
            "description": "the sample's time on the Pi's monotonic clock (from time_boot_ms, "
            "as /gps/fix's t_fix_mono_ns)",
        },
        "roll_deg": {"type": "number", "description": "starboard down positive"},
        "pitch_deg": {"type": "number", "description": "bow up positive"},
        "heading_deg": {
            "type": "number", "minimum": 0, "exclusiveMaximum": 360,
            "description": "clockwise from true north (ATTITUDE yaw)",
        },
    },
    "required": [
        "timestamp", "t_mono_ns", "time_boot_ms", "t_att_mono_ns", "roll_deg", "pitch_deg",
        "heading_deg",
    ],
}

FIX_NAMES = ["no_gps", "no_fix", "2d", "3d", "dgps", "rtk_float", "rtk_fixed", "static", "ppp"]

GNSS_RAW: dict[str, Any] = {
    "title": "riverine.GnssRaw",
    "description": "The GNSS receiver's own solution and its quality (MAVLink GPS_RAW_INT)",
    "type": "object",
    "properties": {
        "timestamp": {**_TIME, "description": "the solution's UTC time"},
        "t_mono_ns": _MONO,
        "time_boot_ms": _BOOT_MS,
        "t_raw_mono_ns": {
            **_INT_OR_NULL,
            "description": "the solution's time on the Pi's monotonic clock, where time_usec "
            "is the autopilot's boot time; else null",
        },
        "fix_type": {"type": "integer", "minimum": 0,
                     "description": "GPS_FIX_TYPE: 3 3D, 4 DGPS, 5 RTK float, 6 RTK fixed"},
        "fix_name": {"type": "string", "description": "; ".join(
            f"{i} {n}" for i, n in enumerate(FIX_NAMES)) + "; else type_<n>"},
        "satellites": _INT_OR_NULL,
        "hdop": _NUM_OR_NULL,
        "vdop": _NUM_OR_NULL,
        "latitude": {"type": "number", "description": "degrees"},
        "longitude": {"type": "number", "description": "degrees"},
        "alt_msl_m": {**_NUM_OR_NULL, "description": "above mean sea level (the receiver's geoid)"},
        "alt_ellipsoid_m": {**_NUM_OR_NULL,
                            "description": "above the WGS84 ellipsoid; null when not sent"},
        "h_acc_m": {**_NUM_OR_NULL, "description": "horizontal accuracy (1 sigma); null when not sent"},
        "v_acc_m": {**_NUM_OR_NULL, "description": "vertical accuracy (1 sigma); null when not sent"},
    },
    "required": [
        "timestamp", "t_mono_ns", "time_boot_ms", "t_raw_mono_ns", "fix_type", "fix_name",
        "satellites", "hdop", "vdop", "latitude", "longitude", "alt_msl_m", "alt_ellipsoid_m",
        "h_acc_m", "v_acc_m",
    ],
}

WATER_TEMPERATURE: dict[str, Any] = {
    "title": "riverine.WaterTemperature",
    "description": "The water temperature at the transducer (NMEA MTW from the sounder)",
    "type": "object",
    "properties": {
        "timestamp": _TIME,
        "t_mono_ns": _MONO,
        "temperature_c": {**_NUM_OR_NULL, "description": "degrees Celsius"},
        "talker": {"type": "string"},
        "sentence": {"type": "string", "description": "the raw NMEA sentence"},
    },
    "required": ["timestamp", "t_mono_ns", "temperature_c", "talker", "sentence"],
}


def _mission_event(kinds: tuple[str, ...]) -> dict[str, Any]:
    return {
        "title": "riverine.MissionEvent",
        "description": "Something that happened to the mission, the links or the recorder",
        "type": "object",
        "properties": {
            "timestamp": _TIME,
            "t_mono_ns": _MONO,
            "kind": {"enum": list(kinds)},
            "item": {**_INT_OR_NULL, "description": "mission item index, if any"},
            "detail": {"type": "string"},
            "run_id": {"type": ["string", "null"], "description": "the mission run, if any"},
        },
        "required": ["timestamp", "t_mono_ns", "kind", "item", "detail", "run_id"],
    }


MISSION_EVENT: dict[str, Any] = _mission_event(MISSION_EVENT_KINDS)

#: topic -> JSON schema, in the order channels are registered.
TOPICS: dict[str, dict[str, Any]] = {
    "/gps/fix": LOCATION_FIX,
    "/depth": DEPTH_SAMPLE,
    "/sidescan/status": SIDESCAN_STATUS,
    "/vehicle/state": VEHICLE_STATE,
    "/mission/events": MISSION_EVENT,
    "/log": LOG,
    "/track": GEOJSON,
    "/mission/plan": GEOJSON,
    "/attitude": ATTITUDE,
    "/gnss/raw": GNSS_RAW,
    "/water/temperature": WATER_TEMPERATURE,
}

#: Channels registered at their first message rather than when a file opens: a file
#: without attitude, raw GNSS or water temperature stays what it was before they existed.
LAZY_TOPICS = frozenset({"/attitude", "/gnss/raw", "/water/temperature"})

#: The MCAP metadata record with the boat's geometry and correction settings.
SURVEY_SETUP_METADATA = "riverine.survey_setup"


def schema_name(topic: str) -> str:
    return str(TOPICS[topic]["title"])


def schema_bytes(topic: str) -> bytes:
    return json.dumps(TOPICS[topic], separators=(",", ":")).encode()


def plan_geojson(plan: bytes) -> str | None:
    """The plan's path as a GeoJSON LineString (for Foxglove's Map), or None.

    Read from the mission items of the QGroundControl ``.plan`` (``params[4:6]``
    are latitude and longitude of each navigation item), so it works for plans
    made or re-saved by another planner too.
    """
    try:
        doc = json.loads(plan)
        items = doc["mission"]["items"]
        coords = [
            [float(it["params"][5]), float(it["params"][4])]
            for it in items
            if isinstance(it, dict) and it.get("type") == "SimpleItem"
            and isinstance(it.get("params"), list) and len(it["params"]) >= 6
            and isinstance(it["params"][4], int | float) and isinstance(it["params"][5], int | float)
            and (it["params"][4], it["params"][5]) != (0, 0)
        ]
    except (ValueError, KeyError, TypeError):
        return None
    if len(coords) < 2:
        return None
    return json.dumps({
        "type": "Feature", "properties": {"name": "plan"},
        "geometry": {"type": "LineString", "coordinates": coords},
    }, separators=(",", ":"))


def time_field(utc_ns: int) -> dict[str, int]:
    """A Foxglove ``time`` ({sec, nsec}) from UTC nanoseconds."""
    sec, nsec = divmod(max(utc_ns, 0), 1_000_000_000)
    return {"sec": sec, "nsec": nsec}


def foxglove_log_level(python_level: int) -> int:
    """Python logging level -> foxglove.LogLevel."""
    if python_level >= 50:
        return 5
    if python_level >= 40:
        return 4
    if python_level >= 30:
        return 3
    if python_level >= 20:
        return 2
    if python_level >= 1:
        return 1
    return 0
