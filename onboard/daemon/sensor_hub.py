"""The daemon's serial sensors: one supervised task per configured sensor.

Each task owns a :mod:`drivers` session (which reopens its port by itself when a
device is unplugged) and consumes its readings and events, keeping the latest for
``riverine status`` and handing each to the daemon's sinks (the recorder). If the
task fails — a bug in a sink, a session that dies — the supervisor restarts it
with backoff; the session is closed and made anew, and the daemon stays up.
"""

from __future__ import annotations

import asyncio
import logging
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any

from drivers.depth import DepthConfig, DepthReading, DepthSession, TemperatureReading
from drivers.session import PortConfig, SerialSession, SessionEvent, SessionState
from drivers.sidescan import SidescanSession, SidescanStatus
from onboard.common.config import SensorConfig

log = logging.getLogger(__name__)

Reading = DepthReading | TemperatureReading | SidescanStatus
Sink = Callable[[str, Reading | SessionEvent], None]


def make_session(cfg: SensorConfig) -> SerialSession[Any]:
    port = PortConfig(cfg.url, baudrate=cfg.baud)
    if cfg.kind == "depth":
        return DepthSession(port, DepthConfig(transducer_draft_m=cfg.offset_m,
                                              sensor_latency_s=cfg.latency_s))
    return SidescanSession(port)


@dataclass(slots=True)
class SensorState:
    """What status shows about one sensor."""

    cfg: SensorConfig
    session: SerialSession[Any] | None = None
    latest: Reading | None = None
    latest_mono_ns: int = 0
    readings: int = 0
    opened: asyncio.Event = field(default_factory=asyncio.Event)

    @property
    def state(self) -> str:
        return str(self.session.status.state) if self.session else "stopped"

    def as_dict(self) -> dict[str, Any]:
        d: dict[str, Any] = {"kind": self.cfg.kind, "url": self.cfg.url,
                             "required": self.cfg.required, "state": self.state,
                             "readings": self.readings}
        if self.session is not None:
            d["message"] = self.session.status.message
            stats = self.session.statistics()
            d["checksum_errors"] = stats.checksum_errors
            d["format_errors"] = stats.format_errors
            d["unknown"] = stats.unknown
            d["rejected"] = stats.rejected  # by reason: every sentence accounted for
            d["rejected_total"] = stats.rejected_total
            d["reconnects"] = stats.reconnects
            d["dropped"] = stats.dropped
        return d


class SensorHub:
    """Every configured sensor, its latest reading and where readings go."""

    def __init__(self, sensors: tuple[SensorConfig, ...],
                 session_factory: Callable[[SensorConfig], SerialSession[Any]] = make_session
                 ) -> None:
        self.states = {s.name: SensorState(s) for s in sensors}
        self.sinks: list[Sink] = []
        self._factory = session_factory

    def add_sink(self, sink: Sink) -> None:
        self.sinks.append(sink)

    def task(self, name: str) -> Callable[[], Any]:
        """The coroutine factory the supervisor runs (and re-runs) for ``name``."""
        async def run() -> None:
            await self._run(name)
        return run

    async def _run(self, name: str) -> None:
        st = self.states[name]
        session = self._factory(st.cfg)
        st.session = session
        await session.start()
        loop = asyncio.get_running_loop()
        consumers = [
            loop.create_task(self._readings(name, session), name=f"sensor:{name}:readings"),
            loop.create_task(self._events(name, session), name=f"sensor:{name}:events"),
        ]
        try:
            done, _ = await asyncio.wait(consumers, return_when=asyncio.FIRST_EXCEPTION)
            for t in done:
                exc = None if t.cancelled() else t.exception()
                if exc is not None:
                    raise exc
        finally:
            for t in consumers:
                t.cancel()
            await asyncio.wait(consumers)
            # Not cancellable half-way: a port left open would block the restart.
            await asyncio.shield(session.close())

    async def _readings(self, name: str, session: SerialSession[Any]) -> None:
        st = self.states[name]
        async for item in session.readings():
            # A rejected sentence's record (flags "rejected", REASON) is not a reading,
            # but it is the latest thing the sensor said: status shows it, never the
            # depth before it.
            if not (isinstance(item, DepthReading) and "rejected" in item.flags):
                st.readings += 1
            if not isinstance(item, TemperatureReading):
                st.latest = item
                st.latest_mono_ns = item.t_mono_ns
            self._fan_out(name, item)

    async def _events(self, name: str, session: SerialSession[Any]) -> None:
        st = self.states[name]
        if session.status.state == SessionState.CONNECTED:
            st.opened.set()
        async for ev in session.events():
            if ev.kind == "state" and ev.state == SessionState.CONNECTED:
                st.opened.set()
            self._fan_out(name, ev)

    def _fan_out(self, name: str, item: Reading | SessionEvent) -> None:
        for sink in self.sinks:
            sink(name, item)  # a failing sink fails this task: the supervisor restarts it

    async def wait_required(self, timeout_s: float) -> list[str]:
        """Wait until every required sensor's port is open; the names still closed."""
        waits = [st.opened.wait() for st in self.states.values() if st.cfg.required]
        if waits:
            try:
                async with asyncio.timeout(timeout_s):
                    await asyncio.gather(*waits)
            except TimeoutError:
                pass
        return [n for n, st in self.states.items() if st.cfg.required and not st.opened.is_set()]

    # ------------------------------------------------------------------ status

    def depth_status(self) -> dict[str, Any]:
        now = time.monotonic_ns()
        for st in self.states.values():
            if st.cfg.kind == "depth" and isinstance(st.latest, DepthReading):
                r = st.latest
                return {"depth_m": r.depth_m, "valid": r.valid, "flags": list(r.flags),
                        "temperature_c": r.temperature_c, "source": r.source,
                        "age_s": round((now - st.latest_mono_ns) / 1e9, 1),
                        "sensor": st.cfg.name, "state": st.state}
        for st in self.states.values():
            if st.cfg.kind == "depth":
                return {"sensor": st.cfg.name, "state": st.state}
        return {}

    def sonar_status(self) -> dict[str, Any]:
        now = time.monotonic_ns()
        for st in self.states.values():
            if st.cfg.kind == "sidescan":
                d: dict[str, Any] = {"sensor": st.cfg.name, "state": st.state}
                if isinstance(st.latest, SidescanStatus):
                    s = st.latest
                    d.update(recording=s.recording, ping_hz=s.ping_hz, range_m=s.range_m,
                             file=s.file, errors=list(s.errors),
                             age_s=round((now - st.latest_mono_ns) / 1e9, 1))
                return d
        return {}

    def as_dict(self) -> dict[str, Any]:
        return {n: st.as_dict() for n, st in self.states.items()}
