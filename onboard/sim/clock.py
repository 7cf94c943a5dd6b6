"""One simulated clock for the vehicle and every sensor.

Simulated time runs ``speedup`` times faster than ``time.monotonic()``. Everything
inside the simulator (physics, message rates, sounding times, fault durations)
is in simulated seconds; only protocol retry timers, which talk to a client living
in real time, use wall time.
"""

from __future__ import annotations

import time


class SimClock:
    def __init__(self, speedup: float = 1.0) -> None:
        if not speedup > 0:
            raise ValueError(f"speedup must be > 0, got {speedup}")
        self.speedup = float(speedup)
        self._wall0 = time.monotonic()
        #: UTC (Unix seconds) at simulated time 0: the wall clock at start.
        self.utc0 = time.time()
        self._present = 0.0

    def target(self) -> float:
        """Simulated seconds since start by the wall clock: where the simulation should be."""
        return (time.monotonic() - self._wall0) * self.speedup

    def now(self) -> float:
        """The simulated present: the time of the event being run, else of the last one.

        Not :meth:`target`: on a busy machine the simulator runs behind the wall clock,
        catching up in slices, and everything it does (a reply, a reboot, a fault) must
        happen at the time its physics and messages are at. A reboot timed by the wall
        clock 40 s ahead of the physics gave the next position message a negative
        ``time_boot_ms``, and the simulator died of it."""
        return self._present

    def advance_to(self, t_sim: float) -> None:
        """The simulator's loop moves the present on (never back)."""
        if t_sim > self._present:
            self._present = t_sim

    def wall_of(self, t_sim: float) -> float:
        """The ``time.monotonic()`` instant at which simulated time ``t_sim`` happens."""
        return self._wall0 + t_sim / self.speedup

    def mono_ns_of(self, t_sim: float) -> int:
        """:meth:`wall_of` in integer nanoseconds (CLOCK_MONOTONIC, shared by processes)."""
        return int(round(self.wall_of(t_sim) * 1e9))

    def utc_of(self, t_sim: float) -> float:
        """Simulated UTC (Unix seconds) at ``t_sim``: starts at the wall clock, runs fast."""
        return self.utc0 + t_sim
