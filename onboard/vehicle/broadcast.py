"""A stream of one kind of sample, for many readers: the vehicle link publishes on these."""

from __future__ import annotations

import asyncio
from collections import deque
from collections.abc import AsyncIterator, Callable
from typing import Generic, TypeVar

from onboard.vehicle.errors import LinkTimeout

T = TypeVar("T")


class Broadcast(Generic[T]):
    """The latest value of a stream, and a bounded queue per subscriber.

    Overflow policy: a subscriber that falls behind loses its oldest samples,
    counted in ``dropped``; the publisher never waits.
    """

    def __init__(self, name: str, maxlen: int = 256) -> None:
        self.name = name
        self.latest: T | None = None
        self.count = 0
        self.dropped = 0
        self._maxlen = maxlen
        self._subs: list[tuple[deque[T], asyncio.Event]] = []

    def publish(self, value: T) -> None:
        self.latest = value
        self.count += 1
        for buf, ev in self._subs:
            if len(buf) == self._maxlen:
                self.dropped += 1
            buf.append(value)
            ev.set()

    async def stream(self, *, latest_first: bool = False) -> AsyncIterator[T]:
        """Every value published from now on (and the latest one first, if asked)."""
        buf: deque[T] = deque(maxlen=self._maxlen)
        ev = asyncio.Event()
        if latest_first and self.latest is not None:
            buf.append(self.latest)
            ev.set()
        entry = (buf, ev)
        self._subs.append(entry)
        try:
            while True:
                await ev.wait()
                ev.clear()
                while buf:
                    yield buf.popleft()
        finally:
            self._subs.remove(entry)

    async def next(self, predicate: Callable[[T], bool], timeout_s: float, what: str) -> T:
        """The first value from now on for which ``predicate`` holds, within ``timeout_s``."""
        try:
            async with asyncio.timeout(timeout_s):
                async for v in self.stream(latest_first=True):
                    if predicate(v):
                        return v
        except TimeoutError as err:
            raise LinkTimeout(f"timeout waiting for {what} after {timeout_s:g} s") from err
        raise AssertionError("unreachable")
