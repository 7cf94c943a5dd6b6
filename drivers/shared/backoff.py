"""Capped exponential backoff: the one helper for every retry loop.

The drivers' port session, the daemon's task supervisor and the vehicle link's
reconnect all wait ``initial_s``, then twice as long each time up to ``max_s``,
and start again from ``initial_s`` after a success. It lives in ``drivers`` (stdlib
only) because ``drivers`` may import nothing from ``onboard`` and ``onboard`` may
import ``drivers``.
"""

from __future__ import annotations

from dataclasses import dataclass, field


@dataclass(slots=True)
class Backoff:
    """The delays of one retry loop; ``delay_s`` is the one the next ``take()`` returns."""

    initial_s: float
    max_s: float
    delay_s: float = field(init=False)

    def __post_init__(self) -> None:
        self.delay_s = self.initial_s

    def take(self) -> float:
        """The delay to wait now; the next one is twice as long, at most ``max_s``."""
        delay = self.delay_s
        self.delay_s = min(delay * 2.0, self.max_s)
        return delay

    def reset(self) -> None:
        """After a success: the next failure waits ``initial_s`` again."""
        self.delay_s = self.initial_s
