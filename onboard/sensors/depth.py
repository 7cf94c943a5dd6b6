"""The depth sounder (``kind = "depth"``): NMEA 0183 DPT/DBT/DBS soundings and MTW.

Driver ``drivers.depth.DepthSession`` (docs/drivers.md); each sounding is placed on the
boat's track by the recorder and logged as ``/depth`` (``riverine.DepthSample``), the
water temperature as ``/water/temperature`` (``riverine.WaterTemperature``, the
sound-speed correction's input; also carried on the next sounding). ``riverine
status`` shows the latest sounding; the simulator's twin is ``onboard.sim.sensors.Sounder``.
Its keys beyond the common ones (``offset_m``, ``sound_speed_mps``) predate the
registry and stay on ``SensorConfig``, so the log's ``config`` metadata is unchanged.
"""

from __future__ import annotations

from collections.abc import Mapping
from typing import TYPE_CHECKING, Any

from drivers.errors import REJECT_REASONS
from onboard.sensors.registry import (
    MONO,
    NUM_OR_NULL,
    TIME,
    Recording,
    SensorConfig,
    SensorKind,
    SensorLike,
    Topic,
    finite,
    fmt_num,
    register,
)

if TYPE_CHECKING:
    from drivers.session import SerialSession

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
        "timestamp": {**TIME, "description": "the sounding's UTC time"},
        "t_mono_ns": MONO,
        "t_sounding_mono_ns": {
            "type": "integer",
            "description": "receipt time minus the sounder's latency, monotonic ns",
        },
        "depth_m": {**NUM_OR_NULL, "description": "below the water surface"},
        "raw_depth_m": {**NUM_OR_NULL, "description": "below the transducer"},
        "offset_m": {**NUM_OR_NULL, "description": "transducer depth below the surface"},
        "temperature_c": NUM_OR_NULL,
        "sentence": {"type": "string", "description": "the raw NMEA sentence"},
        "talker": {"type": "string"},
        "source": {"enum": ["DPT", "DBT", "DBS"]},
        "latitude": {**NUM_OR_NULL, "description": "degrees, at the sounding's time"},
        "longitude": {**NUM_OR_NULL, "description": "degrees, at the sounding's time"},
        "position_age_s": {
            **NUM_OR_NULL,
            "description": "sounding time minus the time of the earlier fix used",
        },
        "bracket_s": {**NUM_OR_NULL, "description": "time between the bracketing fixes"},
        "flags": {"type": "array", "items": {"enum": DEPTH_FLAGS}, "uniqueItems": True},
        "valid": {"type": "boolean", "description": "usable for the depth map"},
    },
    "required": [
        "timestamp", "t_mono_ns", "t_sounding_mono_ns", "depth_m", "raw_depth_m", "offset_m",
        "temperature_c", "sentence", "talker", "source", "latitude", "longitude",
        "position_age_s", "bracket_s", "flags", "valid",
    ],
}

WATER_TEMPERATURE: dict[str, Any] = {
    "title": "riverine.WaterTemperature",
    "description": "The water temperature at the transducer (NMEA MTW from the sounder)",
    "type": "object",
    "properties": {
        "timestamp": TIME,
        "t_mono_ns": MONO,
        "temperature_c": {**NUM_OR_NULL, "description": "degrees Celsius"},
        "talker": {"type": "string"},
        "sentence": {"type": "string", "description": "the raw NMEA sentence"},
    },
    "required": ["timestamp", "t_mono_ns", "temperature_c", "talker", "sentence"],
}


class DepthKind(SensorKind):
    name = "depth"
    doc = "NMEA 0183 sounder (DPT/DBT/DBS/MTW)"
    topics = (Topic("/depth", DEPTH_SAMPLE, order=20, lazy=False),
              Topic("/water/temperature", WATER_TEMPERATURE, order=110))
    status_key = "depth"
    sounder = True

    def session(self, cfg: SensorConfig) -> SerialSession[Any]:
        from drivers.depth import DepthConfig, DepthSession
        from drivers.session import PortConfig

        return DepthSession(PortConfig(cfg.url, baudrate=cfg.baud),
                            DepthConfig(transducer_draft_m=cfg.offset_m,
                                        sensor_latency_s=cfg.latency_s))

    def reading_types(self) -> tuple[type[Any], ...]:
        from drivers.depth import DepthReading, TemperatureReading

        return (DepthReading, TemperatureReading)

    def counts(self, item: Any) -> bool:
        # A rejected sentence's record (flags "rejected", REASON) is not a reading, but it
        # is the latest thing the sounder said: status shows it, never the depth before it.
        return "rejected" not in getattr(item, "flags", ())

    def is_latest(self, item: Any) -> bool:
        return hasattr(item, "depth_m")  # the temperature rides on the next sounding

    def record(self, rec: Recording, item: Any) -> None:
        rec.observe(item.t_utc_ns, item.t_mono_ns)
        if hasattr(item, "depth_m"):
            rec.place(item)
            return
        # MTW: its own channel (the sound-speed correction).
        rec.write("/water/temperature", item.t_mono_ns, {
            "timestamp": rec.stamp(item.t_mono_ns),
            "t_mono_ns": item.t_mono_ns,
            "temperature_c": finite(item.temperature_c),
            "talker": item.talker,
            "sentence": item.sentence,
        })

    def write_placed(self, rec: Recording, placement: Any) -> None:
        p, r = placement, placement.reading
        rec.write("/depth", r.t_mono_ns, {
            "timestamp": rec.stamp(p.t_sounding_mono_ns),
            "t_mono_ns": r.t_mono_ns,
            "t_sounding_mono_ns": p.t_sounding_mono_ns,
            "depth_m": finite(r.depth_m),
            "raw_depth_m": finite(r.raw_depth_m),
            "offset_m": finite(r.offset_m),
            "temperature_c": finite(r.temperature_c),
            "sentence": r.sentence,
            "talker": r.talker,
            "source": r.source,
            "latitude": p.latitude,
            "longitude": p.longitude,
            "position_age_s": p.position_age_s,
            "bracket_s": p.bracket_s,
            "flags": list(p.flags),
            "valid": p.valid,
        })

    def status(self, sensors: list[SensorLike], now_ns: int) -> dict[str, Any]:
        for st in sensors:
            r = st.latest
            if r is not None:
                return {"depth_m": r.depth_m, "valid": r.valid, "flags": list(r.flags),
                        "temperature_c": r.temperature_c, "source": r.source,
                        "age_s": round((now_ns - st.latest_mono_ns) / 1e9, 1),
                        "sensor": st.cfg.name, "state": st.state}
        for st in sensors:
            return {"sensor": st.cfg.name, "state": st.state}
        return {}

    def status_line(self, d: Mapping[str, Any]) -> str:
        depth = fmt_num(d.get("depth_m"), ".2f", " m")
        age = fmt_num(d.get("age_s"), ".1f", " s ago", "")
        temp = fmt_num(d.get("temperature_c"), ".1f", " C", "")
        if d and "depth_m" not in d:
            depth = str(d.get("state", "--"))
        flags = d.get("flags") or []
        if "rejected" in flags:  # the sounder's last sentence was unusable: no depth, and why
            depth = "rejected " + (str(flags[1]) if len(flags) > 1 else "")
        if d.get("state") not in (None, "connected") and "depth_m" in d:
            age = f"{age} {d['state']}".strip()
        return f"depth {depth}  {age}  {temp}".rstrip()

    def twin(self, device: Any, clock: Any, **options: Any) -> Any:
        from onboard.sim.sensors import Sounder

        return Sounder(device, clock, **options)


KIND = register(DepthKind())
