"""A fake sensor kind, declared in this one module and nowhere else: a water thermometer
on its own serial port, sending NMEA 0183 MTW (``$YXMTW,<deg C>,C``).

Everything the product needs of a kind is here: its own key (``max_temperature_c``,
checked like every config key), its driver session, its topic and schema, how the
recorder stores a reading, its status line and its simulated twin. Importing the module
registers it (``tests/test_sensor_registry.py`` imports it, and removes it after).
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass, field
from typing import Any

from drivers.errors import SentenceFormatError
from drivers.session import PortConfig, SerialSession
from drivers.sounder import Mtw, decode_sounder
from drivers.transport import Received
from onboard.common.config_checks import in_range, meta
from onboard.sensors.registry import (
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
from onboard.sim.sensors import Pending, Wire, World, nmea


@dataclass(frozen=True, slots=True)
class ThermometerSettings:
    """The kind's own keys under ``[sensors.<name>]``."""

    max_temperature_c: float = field(default=35.0, metadata=meta(
        "a reading above this is shown as HOT in the status", in_range(0, 60)))


@dataclass(frozen=True, slots=True)
class ThermometerReading:
    seq: int
    temperature_c: float | None
    sentence: str
    t_mono_ns: int
    t_utc_ns: int


class ThermometerSession(SerialSession[ThermometerReading]):
    device = "thermometer"

    def __init__(self, port: PortConfig) -> None:
        super().__init__(port)
        self._seq = 0

    def handle(self, rx: Received) -> None:
        try:
            msg = decode_sounder(rx.sentence)
        except SentenceFormatError as err:
            self.counters.format_errors += 1
            self.reject(err.reason, rx)
            return
        if not isinstance(msg, Mtw):
            self.counters.unknown += 1
            return
        self.usable(rx)
        self._seq += 1
        self.publish(ThermometerReading(self._seq, msg.temperature_c, rx.sentence.raw,
                                        rx.t_mono_ns, rx.t_utc_ns))


SCHEMA: dict[str, Any] = {
    "title": "riverine.test.Thermometer",
    "description": "One water temperature from the test's thermometer",
    "type": "object",
    "properties": {
        "timestamp": TIME,
        "t_mono_ns": MONO,
        "temperature_c": {**NUM_OR_NULL, "description": "degrees Celsius"},
        "sentence": {"type": "string"},
    },
    "required": ["timestamp", "t_mono_ns", "temperature_c", "sentence"],
}


class ThermometerTwin:
    """The simulated thermometer: an MTW of the world's water temperature at ``rate_hz``."""

    def __init__(self, device: Any, clock: Any, *, rate_hz: float = 2.0, baud: int = 4800) -> None:
        self.wire = Wire(device, baud)
        self.period_s = 1.0 / rate_hz
        self.next_reading = self.period_s

    def next_time(self) -> float:
        return min(self.next_reading, self.wire.next_time())

    def run_due(self, t: float, world: World) -> None:
        if self.next_reading <= t:
            self.next_reading = t + self.period_s
            self.wire.put(Pending(t, nmea(f"YXMTW,{world.water_temperature_c:.2f},C")))
        for p in self.wire.pop_due(t):
            self.wire.device.write(p.data)


class ThermometerKind(SensorKind):
    name = "thermometer"
    doc = "a water thermometer (NMEA MTW; the test's kind)"
    settings = ThermometerSettings
    topics = (Topic("/thermometer", SCHEMA),)
    status_key = "thermometer"

    def session(self, cfg: SensorConfig) -> SerialSession[Any]:
        return ThermometerSession(PortConfig(cfg.url, baudrate=cfg.baud))

    def reading_types(self) -> tuple[type[Any], ...]:
        return (ThermometerReading,)

    def record(self, rec: Recording, item: Any) -> None:
        rec.observe(item.t_utc_ns, item.t_mono_ns)
        rec.write("/thermometer", item.t_mono_ns, {
            "timestamp": rec.stamp(item.t_mono_ns), "t_mono_ns": item.t_mono_ns,
            "temperature_c": finite(item.temperature_c), "sentence": item.sentence})

    def latest_fields(self, latest: Any, cfg: SensorConfig) -> dict[str, Any]:
        t = latest.temperature_c
        return {"temperature_c": t, "hot": t is not None and t > cfg.settings.max_temperature_c}

    def status_line(self, d: Mapping[str, Any]) -> str:
        if "temperature_c" not in d:
            return f"therm {d.get('state', '--') if d else '--'}"
        hot = "  HOT" if d.get("hot") else ""
        return (f"therm {fmt_num(d.get('temperature_c'), '.1f', ' C')}  "
                f"{fmt_num(d.get('age_s'), '.1f', ' s ago', '')}{hot}")

    def twin(self, device: Any, clock: Any, **options: Any) -> Any:
        return ThermometerTwin(device, clock, **options)


KIND = register(ThermometerKind())
