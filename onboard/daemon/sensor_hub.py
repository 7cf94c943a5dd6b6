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

from drivers.session import SerialSession, SessionEvent, SessionState
from onboard.common.config import SensorConfig
from onboard.sensors import registry as sensor_kinds

log = logging.getLogger(__name__)

#: What a sensor's session publishes: a reading of its kind (``onboard/sensors``).
Reading = Any
Sink = Callable[[str, Reading | SessionEvent], None]


def make_session(cfg: SensorConfig) -> SerialSession[Any]:
    """The session of the sensor's kind (``onboard/sensors``)."""
    return sensor_kinds.get(cfg.kind).session(cfg)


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
        kind = sensor_kinds.get(st.cfg.kind)
        async for item in session.readings():
            if kind.counts(item):
                st.readings += 1
            if kind.is_latest(item):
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

    def kind_status(self) -> dict[str, dict[str, Any]]:
        """Each kind's entry in the status (``depth``, ``sonar``, ...), ``{}`` when the
        kind has no sensor configured."""
        now = time.monotonic_ns()
        return {k.status_key: k.status([st for st in self.states.values() if st.cfg.kind == name], now)
                for name, k in sensor_kinds.kinds().items()}

    def depth_status(self) -> dict[str, Any]:
        """The depth sounder's entry alone (``kind_status()["depth"]``)."""
        return self.kind_status()[sensor_kinds.get("depth").status_key]

    def as_dict(self) -> dict[str, Any]:
        return {n: st.as_dict() for n, st in self.states.items()}
