"""The side-scan sonar's status port (``kind = "sidescan"``).

Driver ``drivers.sidescan.SidescanSession`` (docs/drivers.md: the status sentence and
its mapping); logged as ``/sidescan/status`` (``riverine.SidescanStatus``); ``riverine
status`` shows its ``sonar`` line; the simulator's twin is ``onboard.sim.sensors.Sidescan``.
The session's ``not_recording``, ``no_status`` and ``errors`` events mark the sensor lost
in the log's events, ``recording`` and ``status_resumed`` regained.
"""

from __future__ import annotations

from collections.abc import Mapping
from typing import TYPE_CHECKING, Any

from onboard.sensors.registry import (
    INT_OR_NULL,
    MONO,
    NUM_OR_NULL,
    TIME,
    Recording,
    SensorConfig,
    SensorKind,
    Topic,
    finite,
    fmt_num,
    register,
)

if TYPE_CHECKING:
    from drivers.session import SerialSession

SIDESCAN_STATUS: dict[str, Any] = {
    "title": "riverine.SidescanStatus",
    "description": "One side-scan sonar status sentence",
    "type": "object",
    "properties": {
        "timestamp": TIME,
        "t_mono_ns": MONO,
        "recording": {"type": ["boolean", "null"]},
        "ping_hz": NUM_OR_NULL,
        "range_m": {**NUM_OR_NULL, "description": "range per side"},
        "file": {"type": ["string", "null"], "description": "current recording file"},
        "error_mask": {**INT_OR_NULL, "description": "the sonar's error bitmask"},
        "errors": {"type": "array", "items": {"type": "string"}, "description": "error names"},
        "sentence": {"type": "string"},
    },
    "required": [
        "timestamp", "t_mono_ns", "recording", "ping_hz", "range_m", "file", "error_mask",
        "errors", "sentence",
    ],
}


class SidescanKind(SensorKind):
    name = "sidescan"
    doc = "side-scan status sentence"
    topics = (Topic("/sidescan/status", SIDESCAN_STATUS, order=30, lazy=False),)
    status_key = "sonar"
    lost_events = frozenset({"not_recording", "no_status", "errors"})
    regained_events = frozenset({"recording", "status_resumed"})

    def session(self, cfg: SensorConfig) -> SerialSession[Any]:
        from drivers.session import PortConfig
        from drivers.sidescan import SidescanSession

        return SidescanSession(PortConfig(cfg.url, baudrate=cfg.baud))

    def reading_types(self) -> tuple[type[Any], ...]:
        from drivers.sidescan import SidescanStatus

        return (SidescanStatus,)

    def record(self, rec: Recording, item: Any) -> None:
        rec.observe(item.t_utc_ns, item.t_mono_ns)
        rec.write("/sidescan/status", item.t_mono_ns, {
            "timestamp": rec.stamp(item.t_mono_ns),
            "t_mono_ns": item.t_mono_ns,
            "recording": item.recording,
            "ping_hz": finite(item.ping_hz),
            "range_m": finite(item.range_m),
            "file": item.file,
            "error_mask": item.error_mask,
            "errors": list(item.errors),
            "sentence": item.sentence,
        })

    def latest_fields(self, latest: Any, cfg: SensorConfig) -> dict[str, Any]:
        s = latest
        return {"recording": s.recording, "ping_hz": s.ping_hz, "range_m": s.range_m,
                "file": s.file, "errors": list(s.errors)}

    def status_line(self, d: Mapping[str, Any]) -> str:
        if d and "recording" not in d:
            return f"sonar {d.get('state', '--')}"
        if not d:
            return "sonar --"
        rec = "REC" if d.get("recording") else "idle"
        errs = ",".join(d.get("errors") or []) or "ok"
        return (f"sonar {rec} {fmt_num(d.get('ping_hz'), '.0f', ' Hz')} "
                f"{fmt_num(d.get('range_m'), '.0f', ' m')} {errs}")

    def twin(self, device: Any, clock: Any, **options: Any) -> Any:
        from onboard.sim.sensors import Sidescan

        return Sidescan(device, clock, **options)


KIND = register(SidescanKind())
