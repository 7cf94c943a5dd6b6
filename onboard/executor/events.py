"""Typed mission events, and a small fan-out bus for them.

The recorder logs every event to ``/mission/events``; the daemon reports them to
the operator. Subscribers get a bounded queue: when a slow subscriber's queue is
full the oldest event is dropped and counted (``dropped``), so a stuck consumer can
never stall the executor.
"""

from __future__ import annotations

import asyncio
import logging
import time
from collections.abc import Callable, Mapping
from dataclasses import dataclass, field
from typing import Any, Literal

from onboard.common.event_kinds import EventKind

__all__ = ["Boundary", "EventBus", "EventKind", "MissionEvent", "make_event"]

log = logging.getLogger(__name__)

#: A run's explicit boundaries: ``open`` (a start, or a re-attach to a run in
#: progress) opens the run's log, ``close`` (completion, abort) ends it. The
#: recorder follows these; it never guesses from kinds or states.
Boundary = Literal["open", "close"]


@dataclass(frozen=True, slots=True)
class MissionEvent:
    """One thing that happened to the mission. ``data`` holds kind-specific values."""

    kind: EventKind
    message: str
    t_mono_ns: int
    t_utc_ns: int
    data: Mapping[str, Any] = field(default_factory=dict)
    run_id: str | None = None
    """The run (a loaded plan's life, from ``load`` on) this event belongs to."""
    boundary: Boundary | None = None

    def to_dict(self) -> dict[str, Any]:
        return {
            "kind": self.kind.value,
            "run_id": self.run_id,
            "boundary": self.boundary,
            "message": self.message,
            "t_mono_ns": self.t_mono_ns,
            "t_utc_ns": self.t_utc_ns,
            "data": dict(self.data),
        }


def make_event(kind: EventKind, message: str, *, run_id: str | None = None,
               boundary: Boundary | None = None, **data: Any) -> MissionEvent:
    return MissionEvent(kind, message, time.monotonic_ns(), time.time_ns(), data, run_id, boundary)


class EventBus:
    """Fan-out of events to queues and callbacks; never blocks the publisher."""

    def __init__(self, history: int = 200) -> None:
        self._queues: list[asyncio.Queue[MissionEvent]] = []
        self._callbacks: list[Callable[[MissionEvent], None]] = []
        self._history: list[MissionEvent] = []
        self._history_len = history
        self.dropped = 0

    def subscribe(self, maxsize: int = 256) -> asyncio.Queue[MissionEvent]:
        q: asyncio.Queue[MissionEvent] = asyncio.Queue(maxsize)
        self._queues.append(q)
        return q

    def unsubscribe(self, q: asyncio.Queue[MissionEvent]) -> None:
        if q in self._queues:
            self._queues.remove(q)

    def add_callback(self, cb: Callable[[MissionEvent], None]) -> None:
        self._callbacks.append(cb)

    @property
    def history(self) -> list[MissionEvent]:
        return list(self._history)

    def publish(self, event: MissionEvent) -> None:
        log.info("mission event %s: %s", event.kind.value, event.message)
        self._history.append(event)
        del self._history[: -self._history_len]
        for q in self._queues:
            if q.full():
                q.get_nowait()
                self.dropped += 1
            q.put_nowait(event)
        for cb in self._callbacks:
            try:
                cb(event)
            except Exception as err:  # supervision point: a broken consumer must not stop the boat
                log.error("event callback %r failed: %s: %s", cb, type(err).__name__, err)
