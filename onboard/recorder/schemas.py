"""Topics and JSON schemas of the Riverine MCAP log (docs/contracts.md).

Foxglove's well-known schemas are given under Foxglove's names with the fields
Foxglove's panels read; Riverine adds ``t_mono_ns`` to every message (an extra
property, which Foxglove ignores). Riverine's own schemas list every field as
required: a field that is unknown is ``null``, never absent.
"""

from __future__ import annotations

import json
from collections.abc import Iterator, Mapping
from typing import Any

from onboard.common.event_kinds import MISSION_EVENT_KINDS
from onboard.sensors import registry as sensor_kinds
from onboard.sensors.registry import INT_OR_NULL, MONO, NUM_OR_NULL, TIME, Topic

MESSAGE_ENCODING = "json"
SCHEMA_ENCODING = "jsonschema"
PROFILE = ""

_TIME = TIME
_MONO = MONO
_NUM_OR_NULL = NUM_OR_NULL
_INT_OR_NULL = INT_OR_NULL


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

#: The topics that are no sensor kind's (the kinds' are in onboard/sensors), by their
#: place among the log's channels: channels are registered in ``order`` (the sensor
#: kinds' slot in: /depth 20, /sidescan/status 30, /water/temperature 110, a new kind
#: after all of these), lazy ones at their first message.
CORE_TOPICS = (
    Topic("/gps/fix", LOCATION_FIX, order=10, lazy=False),
    Topic("/vehicle/state", VEHICLE_STATE, order=40, lazy=False, latched=True),
    Topic("/mission/events", MISSION_EVENT, order=50, lazy=False),
    Topic("/log", LOG, order=60, lazy=False),
    Topic("/track", GEOJSON, order=70, lazy=False, latched=True),
    Topic("/mission/plan", GEOJSON, order=80, lazy=False, latched=True),
    Topic("/attitude", ATTITUDE, order=90),
    Topic("/gnss/raw", GNSS_RAW, order=100),
)


class _Topics(Mapping[str, dict[str, Any]]):
    """topic -> JSON schema, in the order channels are registered: the core topics and
    every registered sensor kind's (read again when a kind is registered)."""

    def __init__(self) -> None:
        self._generation = -1
        self._topics: dict[str, Topic] = {}

    def all(self) -> dict[str, Topic]:
        if self._generation != sensor_kinds.generation():
            merged = sorted((*CORE_TOPICS, *sensor_kinds.topics()), key=lambda t: t.order)
            self._topics = {t.name: t for t in merged}
            self._generation = sensor_kinds.generation()
        return self._topics

    def __getitem__(self, topic: str) -> dict[str, Any]:
        return self.all()[topic].schema

    def __iter__(self) -> Iterator[str]:
        return iter(self.all())

    def __len__(self) -> int:
        return len(self.all())


TOPICS = _Topics()


def topic(name: str) -> Topic:
    """The topic called ``name`` (KeyError if there is none)."""
    return TOPICS.all()[name]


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


time_field = sensor_kinds.time_field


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
