"""Placing soundings: the boat's position at the time of each sounding.

A sounding happened at its receipt time minus the sounder's latency. Its position
is interpolated linearly (in latitude/longitude: over a fifth of a second the
error of that is far below a millimetre) between the two position fixes that
bracket that time, with each fix timed by the autopilot's clock
(``time_boot_ms`` mapped onto the Pi's monotonic clock, see ``BootClock``), not by
when its message happened to arrive. "Latest fix" tagging, by comparison, is late
by the fix's age plus the link's delay: tens of centimetres at survey speeds.

A sounding whose later fix has not arrived yet waits for it, at most
``max_wait_s`` of receipt time; then it is placed by extrapolating the last two
fixes (flag ``extrapolated``, if the gap is at most ``max_extrapolation_s``) or
left without a position (``no_position``). A bracket wider than
``wide_bracket_s`` is used but flagged ``wide_bracket``.

Time alone does not bound the error: what matters is how far the boat went. An
extrapolation is refused (``no_position``) once the boat, at the speed of its last
two fixes, would have gone more than ``max_extrapolation_m``; a bracket whose fixes
are more than ``max_bracket_m`` apart is a straight line drawn across a stretch
the boat may have turned in (flag ``long_gap``, not valid). At survey speeds (2–5
m/s) these bind only on real drop-outs; on a sped-up simulator, where the boat
covers tens of metres of wall-clock second, they keep the same promise.

Only positions the autopilot vouches for place soundings (:class:`FixVetter`):
after a reboot ArduPilot sends GLOBAL_POSITION_INT at latitude 0, longitude 0 until
its EKF has an origin again (seen on Rover SITL: soundings "placed" in the
Atlantic), and before its EKF uses GPS the position is not one it navigates by.
Such fixes, and a jump no boat can make, are not used; soundings timed while the
position was not vouched for are flagged ``position_not_vouched`` (not valid).
"""

from __future__ import annotations

import bisect
import math
from collections import deque
from dataclasses import dataclass, field

from onboard.recorder.inputs import DepthReading


@dataclass(frozen=True, slots=True)
class PlacementSettings:
    wide_bracket_s: float = 0.5
    max_wait_s: float = 0.5
    max_extrapolation_s: float = 1.0
    max_extrapolation_m: float = 3.0
    """An extrapolation further than this (at the last two fixes' speed) is ``no_position``."""
    max_bracket_m: float = 10.0
    """Bracketing fixes further apart than this: flagged ``long_gap``, not valid."""
    stale_link_s: float = 2.0
    max_pending: int = 256
    fix_history: int = 512
    max_boat_speed_mps: float = 15.0
    """Faster than this between two fixes (and more than ``min_jump_m``) is a jump, not the boat."""
    min_jump_m: float = 30.0
    jump_confirm_fixes: int = 10
    """After a jump, this many fixes agreeing with each other become the new track."""


@dataclass(frozen=True, slots=True)
class Placement:
    """Where and how well one sounding was placed."""

    reading: DepthReading
    t_sounding_mono_ns: int
    latitude: float | None
    longitude: float | None
    position_age_s: float | None
    bracket_s: float | None
    flags: tuple[str, ...] = field(default=())  # the driver's, then the placement's

    @property
    def valid(self) -> bool:
        """The driver's verdict on the depth, and a position that can be trusted."""
        return (
            self.reading.valid
            and self.reading.depth_m is not None
            and self.latitude is not None
            and not {"no_position", "stale_link", "position_not_vouched", "long_gap"} & set(self.flags)
        )


class FixVetter:
    """Decides whether a fix is one the autopilot vouches for; returns the reason if not."""

    def __init__(self, settings: PlacementSettings) -> None:
        self.s = settings
        self._last: tuple[int, float, float] | None = None  # the last accepted fix
        self._candidates: list[tuple[int, float, float]] = []  # fixes after a jump

    def check(self, t_ns: int, lat: float, lon: float, ekf_ok: bool | None) -> str | None:
        if abs(lat) < 1e-6 and abs(lon) < 1e-6:
            return "at latitude 0, longitude 0 (the autopilot has no origin)"
        if not (-90.0 <= lat <= 90.0 and -180.0 <= lon <= 180.0):
            return f"out of range ({lat}, {lon})"
        if ekf_ok is False:
            return "the autopilot's EKF has no position estimate"
        if self._last is not None and not self._plausible(self._last, (t_ns, lat, lon)):
            if self._candidates and not self._plausible(self._candidates[-1], (t_ns, lat, lon)):
                self._candidates.clear()
            self._candidates.append((t_ns, lat, lon))
            if len(self._candidates) < self.s.jump_confirm_fixes:
                t0, la0, lo0 = self._last
                return f"a jump of {_dist_m(la0, lo0, lat, lon):.0f} m no boat can make"
        self._candidates.clear()
        self._last = (t_ns, lat, lon)
        return None

    def _plausible(self, a: tuple[int, float, float], b: tuple[int, float, float]) -> bool:
        d = _dist_m(a[1], a[2], b[1], b[2])
        dt = abs(b[0] - a[0]) / 1e9
        return d <= self.s.min_jump_m or d <= self.s.max_boat_speed_mps * dt


def _dist_m(lat1: float, lon1: float, lat2: float, lon2: float) -> float:
    dy = (lat2 - lat1) * 111_320.0
    dx = _dlon(lon1, lon2) * 111_320.0 * math.cos(math.radians((lat1 + lat2) / 2))
    return math.hypot(dx, dy)


class Placer:
    """Holds recent fixes and soundings that wait for their later fix."""

    def __init__(self, settings: PlacementSettings | None = None) -> None:
        self.s = settings or PlacementSettings()
        self._t: list[int] = []  # fix times, monotonic ns, increasing
        self._lat: list[float] = []
        self._lon: list[float] = []
        self._last_fix_receipt_ns: int | None = None
        self._pending: deque[DepthReading] = deque()
        # Periods the daemon reported the vehicle link lost: (from, to or None), monotonic ns.
        self._link_lost: deque[tuple[int, int | None]] = deque(maxlen=16)
        # Periods the autopilot did not vouch for its position (see FixVetter).
        self._unvouched: deque[tuple[int, int | None]] = deque(maxlen=16)
        self.pending_overflow = 0

    # ------------------------------------------------------------------ fixes

    def add_fix(self, t_fix_mono_ns: int, lat: float, lon: float, t_receipt_ns: int) -> list[Placement]:
        """Add a fix; returns the soundings it completes."""
        self._last_fix_receipt_ns = t_receipt_ns
        if self._t and t_fix_mono_ns <= self._t[-1]:
            if t_fix_mono_ns == self._t[-1]:
                return []  # a repeated fix
            # Out of order (rare): insert in place.
            i = bisect.bisect_left(self._t, t_fix_mono_ns)
            self._t.insert(i, t_fix_mono_ns)
            self._lat.insert(i, lat)
            self._lon.insert(i, lon)
        else:
            self._t.append(t_fix_mono_ns)
            self._lat.append(lat)
            self._lon.append(lon)
        if len(self._t) > 2 * self.s.fix_history:
            cut = len(self._t) - self.s.fix_history
            del self._t[:cut], self._lat[:cut], self._lon[:cut]
        done: list[Placement] = []
        while self._pending and self._pending[0].t_sounding_mono_ns <= self._t[-1]:
            done.append(self.place(self._pending.popleft()))
        return done

    # -------------------------------------------------------------- soundings

    def add_depth(self, reading: DepthReading) -> list[Placement]:
        """Add a sounding; returns it placed if its bracket is already complete."""
        if self._t and reading.t_sounding_mono_ns <= self._t[-1] and not self._pending:
            return [self.place(reading)]
        self._pending.append(reading)
        out: list[Placement] = []
        while len(self._pending) > self.s.max_pending:
            self.pending_overflow += 1
            out.append(self.place(self._pending.popleft()))
        return out

    def poll(self, now_mono_ns: int) -> list[Placement]:
        """Soundings that waited ``max_wait_s`` are placed with what there is."""
        limit = now_mono_ns - int(self.s.max_wait_s * 1e9)
        out: list[Placement] = []
        while self._pending and self._pending[0].t_mono_ns <= limit:
            out.append(self.place(self._pending.popleft()))
        return out

    def drain(self) -> list[Placement]:
        """Everything still waiting (the file is closing)."""
        out = [self.place(r) for r in self._pending]
        self._pending.clear()
        return out

    @property
    def pending(self) -> int:
        return len(self._pending)

    @property
    def oldest_pending_mono_ns(self) -> int | None:
        """Receipt time of the oldest sounding still waiting for its fix."""
        return self._pending[0].t_mono_ns if self._pending else None

    def set_link_lost(self, lost: bool, t_mono_ns: int) -> None:
        """The vehicle link was lost (or regained) at ``t_mono_ns``."""
        open_ = bool(self._link_lost) and self._link_lost[-1][1] is None
        if lost and not open_:
            self._link_lost.append((t_mono_ns, None))
        elif not lost and open_:
            self._link_lost[-1] = (self._link_lost[-1][0], t_mono_ns)

    @property
    def link_lost(self) -> bool:
        return bool(self._link_lost) and self._link_lost[-1][1] is None

    def _link_lost_at(self, t_mono_ns: int) -> bool:
        return _within(self._link_lost, t_mono_ns)

    def set_unvouched(self, unvouched: bool, t_mono_ns: int) -> None:
        """From ``t_mono_ns`` (fix time) the autopilot does (not) vouch for its position."""
        _set_period(self._unvouched, unvouched, t_mono_ns)

    @property
    def unvouched(self) -> bool:
        return bool(self._unvouched) and self._unvouched[-1][1] is None

    # ---------------------------------------------------------------- placing

    def position_at(
        self, ts: int
    ) -> tuple[float | None, float | None, float | None, float | None, list[str]]:
        """(lat, lon, age_s, bracket_s, flags) at monotonic time ``ts``."""
        t = self._t
        n = len(t)
        if n == 0:
            return None, None, None, None, ["no_position"]
        i = bisect.bisect_right(t, ts)  # t[i-1] <= ts < t[i]
        if i == n and ts == t[-1] and n >= 2:
            i = n - 1
        if 1 <= i < n:
            a, b, flags = i - 1, i, []
            bracket: float | None = (t[b] - t[a]) / 1e9
            if bracket is not None and bracket > self.s.wide_bracket_s:
                flags.append("wide_bracket")
            if self._span_m(a, b) > self.s.max_bracket_m:
                flags.append("long_gap")
            ref = a
        else:
            max_x = int(self.s.max_extrapolation_s * 1e9)
            if n == 1:
                if abs(ts - t[0]) <= max_x // 5:  # one fix, very close: use it as it is
                    return self._lat[0], self._lon[0], (ts - t[0]) / 1e9, None, ["extrapolated"]
                return None, None, None, None, ["no_position"]
            a, b = (n - 2, n - 1) if i == n else (0, 1)
            ref = b if i == n else a
            if abs(ts - t[ref]) > max_x:
                return None, None, None, None, ["no_position"]
            speed = self._span_m(a, b) / ((t[b] - t[a]) / 1e9)
            if speed * abs(ts - t[ref]) / 1e9 > self.s.max_extrapolation_m:
                return None, None, None, None, ["no_position"]
            bracket, flags = None, ["extrapolated"]
        frac = (ts - t[a]) / (t[b] - t[a])
        lat = self._lat[a] + frac * (self._lat[b] - self._lat[a])
        lon = self._lon[a] + frac * _dlon(self._lon[a], self._lon[b])
        return lat, _wrap(lon), (ts - t[ref]) / 1e9, bracket, flags

    def _span_m(self, a: int, b: int) -> float:
        return _dist_m(self._lat[a], self._lon[a], self._lat[b], self._lon[b])

    def place(self, r: DepthReading) -> Placement:
        ts = r.t_sounding_mono_ns
        lat, lon, age, bracket, flags = self.position_at(ts)
        last = self._last_fix_receipt_ns
        if self._link_lost_at(r.t_mono_ns) or (
            last is not None and r.t_mono_ns - last > int(self.s.stale_link_s * 1e9)
        ):
            flags.append("stale_link")
        if _within(self._unvouched, ts):
            flags.append("position_not_vouched")
        return Placement(
            reading=r, t_sounding_mono_ns=ts, latitude=lat, longitude=lon,
            position_age_s=age, bracket_s=bracket,
            flags=tuple(dict.fromkeys([*r.flags, *flags])),
        )

    def latest_fix_before(self, t_mono_ns: int) -> tuple[float, float] | None:
        """The newest fix timed at or before ``t_mono_ns`` ("latest fix" tagging)."""
        i = bisect.bisect_right(self._t, t_mono_ns)
        return None if i == 0 else (self._lat[i - 1], self._lon[i - 1])


def _set_period(periods: deque[tuple[int, int | None]], on: bool, t_mono_ns: int) -> None:
    open_ = bool(periods) and periods[-1][1] is None
    if on and not open_:
        periods.append((t_mono_ns, None))
    elif not on and open_:
        periods[-1] = (periods[-1][0], t_mono_ns)


def _within(periods: deque[tuple[int, int | None]], t_mono_ns: int) -> bool:
    return any(a <= t_mono_ns and (b is None or t_mono_ns < b) for a, b in periods)


def _dlon(a: float, b: float) -> float:
    d = b - a
    if d > 180.0:
        d -= 360.0
    elif d < -180.0:
        d += 360.0
    return d


def _wrap(lon: float) -> float:
    return (lon + 180.0) % 360.0 - 180.0 if not -180.0 <= lon <= 180.0 else lon
