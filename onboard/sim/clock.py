"""One simulated clock for the vehicle and every sensor.

Simulated time runs ``speedup`` times faster than ``time.monotonic()``. Everything
inside the simulator (physics, message rates, sounding times, fault durations)
is in simulated seconds; only protocol retry timers, which talk to a client living
in real time, use wall time.
"""

from __future__ import annotations

import time


class SimClock:
    def __init__(self, speedup: float = 1.0, max_step_wall_s: float | None = None) -> None:
        if not speedup > 0:
            raise ValueError(f"speedup must be > 0, got {speedup}")
        self.speedup = float(speedup)
        self._wall0 = time.monotonic()
        #: UTC (Unix seconds) at simulated time 0: the wall clock at start.
        self.utc0 = time.time()
        #: At most this much wall time passes between two readings; beyond it the clock
        #: slips (see :meth:`slip`): a process the machine starved does not jump ahead.
        self.max_step_wall_s = max_step_wall_s
        self.slipped_s = 0.0  # simulated seconds let pass unsimulated
        self._last = 0.0

    def now(self) -> float:
        """Simulated seconds since the simulator started (never decreasing)."""
        t = (time.monotonic() - self._wall0) * self.speedup
        if self.max_step_wall_s is not None:
            over = t - self._last - self.max_step_wall_s * self.speedup
            if over > 0:
                self.slip(over)
                self.slipped_s += over
                t -= over
        self._last = max(self._last, t)
        return self._last

    def wall_of(self, t_sim: float) -> float:
        """The ``time.monotonic()`` instant at which simulated time ``t_sim`` happens."""
        return self._wall0 + t_sim / self.speedup

    def mono_ns_of(self, t_sim: float) -> int:
        """:meth:`wall_of` in integer nanoseconds (CLOCK_MONOTONIC, shared by processes)."""
        return int(round(self.wall_of(t_sim) * 1e9))

    def slip(self, dt_sim: float) -> None:
        """Let ``dt_sim`` simulated seconds not happen: the clock stands still that long.

        A simulator the machine cannot run at full speed slows down instead of
        catching up in blocks that leave its sockets and serial ports unserved (the
        real SITL does the same on a loaded machine). Time already past keeps its
        wall instants; what follows happens later."""
        if dt_sim > 0:
            self._wall0 += dt_sim / self.speedup

    def utc_of(self, t_sim: float) -> float:
        """Simulated UTC (Unix seconds) at ``t_sim``: starts at the wall clock, runs fast."""
        return self.utc0 + t_sim
