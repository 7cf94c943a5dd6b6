"""Sections of the daemon's configuration (``onboard/common/config.py`` loads them):
the vehicle, the sensors' common keys, the boat's geometry, the data directory.
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass, field
from typing import Any

from onboard.common.config_checks import (
    MAX_LEVER_ARM_M,
    absolute,
    baud_rate,
    in_range,
    lever_arm,
    meta,
    optional,
    serial_url,
    vehicle_url,
)
from onboard.sensors import registry as sensor_kinds


@dataclass(frozen=True, slots=True)
class VehicleConfig:
    url: str = field(default="serial:///dev/ttyAMA0:921600",
                     metadata=meta("MAVSDK connection URL of the autopilot", vehicle_url))
    connect_timeout_s: float = field(default=30.0, metadata=meta(
        "how long to wait for the autopilot's first heartbeat", in_range(1, 600)))
    position_rate_hz: float = field(default=10.0, metadata=meta(
        "GLOBAL_POSITION_INT rate; Rover refuses intervals under 25 ms", in_range(1, 40)))


def _sensor_kind(v: str) -> str | None:
    return sensor_kinds.kind_problem(v)


@dataclass(frozen=True, slots=True)
class SensorConfig:
    """``[sensors.<name>]``: the keys every kind has; a kind's own keys (its ``settings``
    in ``onboard/sensors``) are in ``settings``, None for a kind without any."""

    name: str
    kind: str = field(default="depth", metadata={
        **meta("the sensor's kind (onboard/sensors)", _sensor_kind),
        # `riverine config keys` lists the registered kinds and what each is
        "choices": sensor_kinds.names,
        "doc_of": lambda: "; ".join(f"{k.name}: {k.doc}" for k in sensor_kinds.kinds().values())})
    url: str = field(default="/dev/ttyUSB0", metadata=meta(
        "serial device or pyserial URL", serial_url))
    baud: int = field(default=4800, metadata=meta("baud rate", baud_rate))
    latency_s: float = field(default=0.0, metadata=meta(
        "fixed delay from measurement to the end of its sentence, subtracted when "
        "placing a sample", in_range(0, 4.9)))
    offset_m: float = field(default=0.0, metadata=meta(
        "transducer depth below the water surface, added to DBT (depth sensors)",
        in_range(0, 10)))
    required: bool = field(default=True, metadata=meta(
        "a required sensor must open before the daemon reports READY"))
    sound_speed_mps: float = field(default=1500.0, metadata=meta(
        "the sound speed the sounder assumes (its setting; depth sensors): the processing "
        "rescales its ranges to the water's true speed", in_range(1300, 1700)))
    settings: Any = field(default=None, metadata={"internal": True})

    def as_dict(self) -> dict[str, Any]:
        """The keys as the file has them (the kind's own keys beside the common ones)."""
        d = {f.name: getattr(self, f.name) for f in dataclasses.fields(self)
             if f.name not in ("name", "settings")}
        if self.settings is not None:
            d.update(dataclasses.asdict(self.settings))
        return d


@dataclass(frozen=True, slots=True)
class GeometryConfig:
    """The ``[geometry]`` table, recorded in every MCAP file (``riverine.survey_setup``)."""

    antenna_to_transducer_m: tuple[float, float, float] = field(default=(0.0, 0.0, 0.0), metadata=meta(
        "from the GNSS antenna's phase centre to the transducer face, in the boat's frame: "
        "[forward, starboard, down] metres", lever_arm))
    antenna_height_above_waterline_m: float | None = field(default=None, metadata=meta(
        "the antenna's phase centre above the waterline, boat at rest (for GNSS heights); "
        "unset = unknown", optional(in_range(0, MAX_LEVER_ARM_M))))
    measured_sound_speed_mps: float | None = field(default=None, metadata=meta(
        "a sound speed the crew measured (a probe cast), used instead of the logged water "
        "temperature; unset = none", optional(in_range(1300, 1700))))


@dataclass(frozen=True, slots=True)
class DataConfig:
    dir: str = field(default="/var/lib/riverine", metadata=meta(
        "state, plans and MCAP logs (logs under <dir>/logs)", absolute))
    min_free_mb: int = field(default=200, metadata=meta(
        "stop recording new files below this much free space", in_range(0, 1_000_000)))
