"""Which UTC goes into the log, and how it is kept from running backwards.

A Pi has no real-time clock: until NTP (or chrony with a GPS) synchronises it, its
wall clock is whatever fake-hwclock saved, and when synchronisation arrives it
jumps. The recorder therefore never uses the wall clock directly. It keeps an
*offset* from CLOCK_MONOTONIC to UTC, taken from the best source available:

``system``
    the system clock, when the kernel says it is synchronised (``adjtimex``:
    STA_UNSYNC clear and state not TIME_ERROR) or the policy says to trust it;
``gps``
    the autopilot's GPS time (SYSTEM_TIME), mapped onto the Pi's monotonic clock
    through the autopilot's boot clock;
``system_unsynchronised``
    the system clock when neither of the above is available.

``log_time = t_mono_ns + offset``. CLOCK_MONOTONIC is slewed by NTP like the wall
clock but never stepped, so the offset only changes when a source steps or when
the source changes. A forward change is applied at once; a small backward change
is slewed at ``SLEW_RATE`` (log time then runs at 90 % speed, never backwards);
a backward change larger than ``split_threshold_s`` cannot be slewed in
reasonable time, so the recorder starts a new file part (``needs_split``): every
file stays monotonic and every file's times are right.
"""

from __future__ import annotations

import ctypes
import ctypes.util
import sys
import time
from collections import deque
from dataclasses import dataclass
from typing import Literal, Protocol

ClockSourceName = Literal["system", "gps", "system_unsynchronised"]
ClockPolicy = Literal["auto", "system", "gps"]

SLEW_RATE = 0.1  # backward corrections: at most 100 ms per second
STEP_THRESHOLD_NS = 50_000_000  # a system-clock offset change above this is a step
JITTER_NS = 5_000_000  # offset changes below this are not worth a new segment


class Clock(Protocol):
    """The Pi's clocks; injectable so tests can jump the wall clock."""

    def monotonic_ns(self) -> int: ...

    def time_ns(self) -> int: ...

    def synchronised(self) -> bool | None:
        """Whether the kernel's clock is synchronised; ``None`` if it cannot tell."""
        ...


class _Timex(ctypes.Structure):
    # struct timex from <sys/timex.h> (Linux, 64-bit): natural alignment matches.
    _fields_ = [
        ("modes", ctypes.c_uint),
        ("offset", ctypes.c_long),
        ("freq", ctypes.c_long),
        ("maxerror", ctypes.c_long),
        ("esterror", ctypes.c_long),
        ("status", ctypes.c_int),
        ("constant", ctypes.c_long),
        ("precision", ctypes.c_long),
        ("tolerance", ctypes.c_long),
        ("time_sec", ctypes.c_long),
        ("time_usec", ctypes.c_long),
        ("tick", ctypes.c_long),
        ("ppsfreq", ctypes.c_long),
        ("jitter", ctypes.c_long),
        ("shift", ctypes.c_int),
        ("stabil", ctypes.c_long),
        ("jitcnt", ctypes.c_long),
        ("calcnt", ctypes.c_long),
        ("errcnt", ctypes.c_long),
        ("stbcnt", ctypes.c_long),
        ("tai", ctypes.c_int),
        ("_reserved", ctypes.c_int * 11),
    ]


STA_UNSYNC = 0x0040
TIME_ERROR = 5


def kernel_clock_synchronised() -> bool | None:
    """Ask the kernel (read-only ``adjtimex``) whether the system clock is synchronised.

    Returns ``None`` off Linux or when the call fails: the caller then follows its
    configured policy.
    """
    if not sys.platform.startswith("linux"):
        return None
    try:
        libc = ctypes.CDLL(ctypes.util.find_library("c") or "libc.so.6", use_errno=True)
        tx = _Timex()  # modes = 0: read only, needs no privilege
        state = libc.adjtimex(ctypes.byref(tx))
    except (OSError, AttributeError):
        return None
    if state < 0:
        return None
    return state != TIME_ERROR and not (tx.status & STA_UNSYNC)


class SystemClock:
    """The real clocks. The kernel's sync state is re-read at most every 10 s."""

    def __init__(self, recheck_s: float = 10.0) -> None:
        self._recheck_ns = int(recheck_s * 1e9)
        self._checked_ns: int | None = None
        self._synced: bool | None = None

    def monotonic_ns(self) -> int:
        return time.monotonic_ns()

    def time_ns(self) -> int:
        return time.time_ns()

    def synchronised(self) -> bool | None:
        now = time.monotonic_ns()
        if self._checked_ns is None or now - self._checked_ns >= self._recheck_ns:
            self._synced = kernel_clock_synchronised()
            self._checked_ns = now
        return self._synced


class BootClock:
    """Maps the autopilot's ``time_boot_ms`` onto the Pi's monotonic clock.

    The offset is the minimum of (receipt time - boot time) over a sliding window:
    transport delay is never negative, so the minimum is the least-delayed
    message's, and it tracks crystal drift (tens of ppm) through the window.
    A ``time_boot_ms`` that goes backwards means the autopilot rebooted: start over.
    """

    def __init__(self, window_s: float = 20.0) -> None:
        self._window_ns = int(window_s * 1e9)
        self._samples: deque[tuple[int, int]] = deque()  # (receipt mono, offset), offsets increasing
        self._last_boot_ms: int | None = None

    def observe(self, time_boot_ms: int, t_mono_ns: int) -> None:
        if self._last_boot_ms is not None and time_boot_ms + 1000 < self._last_boot_ms:
            self._samples.clear()
        self._last_boot_ms = time_boot_ms
        offset = t_mono_ns - time_boot_ms * 1_000_000
        # Monotonic deque: keeps the running minimum over the window in O(1).
        while self._samples and self._samples[-1][1] >= offset:
            self._samples.pop()
        self._samples.append((t_mono_ns, offset))
        while self._samples[0][0] < t_mono_ns - self._window_ns:
            self._samples.popleft()

    @property
    def offset_ns(self) -> int | None:
        return self._samples[0][1] if self._samples else None

    def to_mono_ns(self, time_boot_ms: int) -> int | None:
        off = self.offset_ns
        return None if off is None else time_boot_ms * 1_000_000 + off


@dataclass(frozen=True, slots=True)
class _Segment:
    start_mono_ns: int
    start_offset_ns: int
    target_offset_ns: int

    def offset_at(self, mono_ns: int) -> int:
        if self.target_offset_ns >= self.start_offset_ns:
            return self.target_offset_ns
        slewed = self.start_offset_ns - int(SLEW_RATE * max(0, mono_ns - self.start_mono_ns))
        return max(self.target_offset_ns, slewed)


@dataclass(frozen=True, slots=True)
class ClockChange:
    """A change the time base made, for the mission-events channel."""

    t_mono_ns: int
    source: ClockSourceName
    step_ns: int
    split: bool


class TimeBase:
    """Monotonic receipt times -> UTC ``log_time`` that never runs backwards."""

    def __init__(
        self,
        policy: ClockPolicy = "auto",
        split_threshold_s: float = 2.0,
    ) -> None:
        self.policy = policy
        self._split_threshold_ns = int(split_threshold_s * 1e9)
        self._segments: deque[_Segment] = deque(maxlen=32)
        self._system_offset_ns: int | None = None
        self._system_synced: bool | None = None
        self._gps_offset_ns: int | None = None
        self.source: ClockSourceName = "system_unsynchronised"
        self.needs_split = False
        self._changes: list[ClockChange] = []
        self.sources_used: set[str] = set()
        self._pending_reset: tuple[ClockSourceName, int] | None = None

    # ---------------------------------------------------------------- inputs

    def observe_system(self, utc_ns: int, mono_ns: int, synced: bool | None = None) -> None:
        """A pair of system-clock readings (every input record carries one)."""
        offset = utc_ns - mono_ns
        if (
            self._system_offset_ns is None
            or abs(offset - self._system_offset_ns) > STEP_THRESHOLD_NS
        ):
            self._system_offset_ns = offset
        if synced is not None:
            self._system_synced = synced
        self._reselect(mono_ns)

    def observe_gps(self, unix_ns: int, mono_ns: int) -> None:
        """The autopilot's GPS UTC at a known Pi monotonic time."""
        if unix_ns <= 0:
            return
        offset = unix_ns - mono_ns
        if self._gps_offset_ns is None or abs(offset - self._gps_offset_ns) > STEP_THRESHOLD_NS:
            self._gps_offset_ns = offset
        else:
            # Follow slow drift of the autopilot's crystal with a light filter.
            self._gps_offset_ns += (offset - self._gps_offset_ns) // 16
        self._reselect(mono_ns)

    def _wanted(self) -> tuple[ClockSourceName, int | None]:
        sys_ok = self._system_synced is True or self.policy == "system"
        if self.policy == "system" and self._system_offset_ns is not None:
            return "system", self._system_offset_ns
        if self.policy == "gps" and self._gps_offset_ns is not None:
            return "gps", self._gps_offset_ns
        if sys_ok and self._system_offset_ns is not None:
            return "system", self._system_offset_ns
        if self._gps_offset_ns is not None:
            return "gps", self._gps_offset_ns
        return "system_unsynchronised", self._system_offset_ns

    def _reselect(self, mono_ns: int) -> None:
        source, target = self._wanted()
        if target is None:
            return
        if self._pending_reset is not None:
            # A split is due; until then the old offset holds (time keeps running).
            self._pending_reset = (source, target)
            return
        if not self._segments:
            self._segments.append(_Segment(mono_ns, target, target))
            self._note(ClockChange(mono_ns, source, 0, False))
            return
        seg = self._segments[-1]
        if source == self.source and abs(target - seg.target_offset_ns) <= JITTER_NS:
            return
        current = seg.offset_at(mono_ns)
        step = target - current
        if step < -self._split_threshold_ns:
            self._pending_reset = (source, target)
            self.needs_split = True
            self._changes.append(ClockChange(mono_ns, source, step, True))
            return
        self._segments.append(_Segment(mono_ns, current, target))
        if source != self.source or abs(step) > STEP_THRESHOLD_NS:
            self._note(ClockChange(mono_ns, source, step, False))
        self.source = source

    def take_changes(self) -> list[ClockChange]:
        """Changes since the last call (for the mission-events channel)."""
        out, self._changes = self._changes, []
        return out

    def _note(self, change: ClockChange) -> None:
        if len(self._changes) < 64:
            self._changes.append(change)
        self.source = change.source
        self.sources_used.add(change.source)

    def start_new_file(self, mono_ns: int) -> None:
        """A new file begins: a pending backward step applies from here on."""
        if self._pending_reset is not None:
            source, target = self._pending_reset
            self._segments.clear()
            self._segments.append(_Segment(mono_ns, target, target))
            self._pending_reset = None
            self.source = source
        self.needs_split = False
        self.sources_used = {self.source}

    # ---------------------------------------------------------------- output

    @property
    def ready(self) -> bool:
        return bool(self._segments)

    def utc_ns(self, mono_ns: int) -> int:
        """UTC for a monotonic time; monotone in ``mono_ns`` within a file."""
        if not self._segments:
            raise RuntimeError("no clock observation yet")
        for seg in reversed(self._segments):
            if mono_ns >= seg.start_mono_ns:
                return mono_ns + seg.offset_at(mono_ns)
        first = self._segments[0]
        return mono_ns + first.offset_at(first.start_mono_ns)
