"""Rate-limiting of repeated notes with a count: "Field Elevation Set: 0m (x37)".

ArduPilot repeats some status texts many times a second after boot, and a sped-up
simulator steps the GPS clock at every SYSTEM_TIME: logged one by one they bury
the events that matter. The first occurrence of a note passes; repeats within
``window_s`` are counted, and the next report (a repeat after the window, or
:meth:`RepeatLimiter.due` when the window has passed) carries the count and the
latest text. Pure: the caller passes the time (monotonic seconds).
"""

from __future__ import annotations

from collections.abc import Hashable
from dataclasses import dataclass
from typing import Generic, TypeVar

P = TypeVar("P")


@dataclass(slots=True)
class _Seen(Generic[P]):
    last_report_s: float
    suppressed: int
    payload: P


class RepeatLimiter(Generic[P]):
    """See the module docstring. At most ``max_keys`` notes are tracked (idle ones go first)."""

    def __init__(self, window_s: float = 10.0, max_keys: int = 64) -> None:
        self.window_s = window_s
        self.max_keys = max_keys
        self._seen: dict[Hashable, _Seen[P]] = {}

    def offer(self, key: Hashable, now_s: float, payload: P) -> int | None:
        """``None``: a repeat, counted; else how many occurrences this report stands for."""
        s = self._seen.get(key)
        if s is not None and now_s - s.last_report_s < self.window_s:
            s.suppressed += 1
            s.payload = payload
            return None
        n = 1 + (s.suppressed if s is not None else 0)
        if s is None:
            self._make_room(now_s)
        self._seen[key] = _Seen(now_s, 0, payload)
        return n

    def due(self, now_s: float) -> list[tuple[Hashable, int, P]]:
        """Counted repeats whose window has passed: ``(key, count, latest payload)``, reported now."""
        out = []
        for key, s in self._seen.items():
            if s.suppressed and now_s - s.last_report_s >= self.window_s:
                out.append((key, s.suppressed, s.payload))
                s.suppressed, s.last_report_s = 0, now_s
        return out

    def flush(self) -> list[tuple[Hashable, int, P]]:
        """Every counted repeat, whatever its window (at shutdown)."""
        out = [(k, s.suppressed, s.payload) for k, s in self._seen.items() if s.suppressed]
        for s in self._seen.values():
            s.suppressed = 0
        return out

    def _make_room(self, now_s: float) -> None:
        if len(self._seen) < self.max_keys:
            return
        idle = [k for k, s in self._seen.items() if not s.suppressed]
        victims = idle or list(self._seen)
        oldest = min(victims, key=lambda k: self._seen[k].last_report_s)
        del self._seen[oldest]


def counted(text: str, n: int) -> str:
    """``text`` with its count when it stands for more than one occurrence."""
    return text if n <= 1 else f"{text} (x{n})"
