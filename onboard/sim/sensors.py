"""The simulated depth sounder and side-scan, as they appear on their serial lines,
and what any sensor kind's simulated twin is (:class:`Twin`, from its kind's
``twin()`` in ``onboard/sensors``; :func:`run_twins` runs twins on their own clock).

**Depth sounder** (CruzPro-style NMEA 0183, talker ``SD``): every sounding produces
``$SDDPT,<depth below transducer m>,<transducer offset m>`` and
``$SDDBT,<ft>,f,<m>,M,<fathoms>,F``; once a second ``$SDMTW,<water temp>,C``. A
sounding is taken at simulated time *t* from the true position at *t*; its
sentences reach the wire ``latency_s`` later, plus the time the bytes take at the
line's baud rate (10 bits a byte). When the line cannot keep up (10 Hz of DPT+DBT
does not fit in 4800 baud) the queue is bounded at one second: the oldest
sentences are dropped and counted, as a real unit's output buffer would.

**Side-scan**: once a second ``$PRVNS,<recording>,<ping_hz>,<range_m>,<file>,<errors>``
(``docs/contracts.md``).

Ground truth of every sounding (true position and depth, times on the simulated
clock and on CLOCK_MONOTONIC) goes to a JSON-lines file when one is given.
"""

from __future__ import annotations

import json
import math
import random
import time
from collections import deque
from collections.abc import Callable
from dataclasses import dataclass
from functools import reduce
from typing import IO, Any, Protocol

from onboard.sim.clock import SimClock
from onboard.sim.serialport import Device


def nmea(body: str) -> bytes:
    """``$<body>*hh\\r\\n`` with the XOR checksum of ``body``."""
    cs = reduce(lambda a, c: a ^ ord(c), body, 0)
    return f"${body}*{cs:02X}\r\n".encode("ascii")


@dataclass(frozen=True, slots=True)
class World:
    """What a simulated sensor may measure at simulated time ``t`` (None: not simulated)."""

    t: float
    lon: float | None = None
    lat: float | None = None
    depth_m: float | None = None
    water_temperature_c: float = 12.5


class Twin(Protocol):
    """A sensor kind's simulated device (``SensorKind.twin(device, clock, **options)``):
    the next simulated time it has something to do, and doing what is due by ``t``."""

    def next_time(self) -> float: ...

    def run_due(self, t: float, world: World) -> None: ...


async def run_twins(twins: list[Twin], clock: SimClock, world: Callable[[float], World],
                    stop: Callable[[], bool], idle_s: float = 0.05) -> None:
    """Run ``twins`` on ``clock`` until ``stop()``: each due event at its simulated time,
    the wall clock followed (a sensor's twin without the boat around it)."""
    import asyncio

    while not stop():
        target = clock.target()
        while True:
            t = min((tw.next_time() for tw in twins), default=math.inf)
            if t > target:
                break
            clock.advance_to(t)
            here = world(t)
            for tw in twins:
                if tw.next_time() <= t:
                    tw.run_due(t, here)
        clock.advance_to(target)
        await asyncio.sleep(idle_s)


@dataclass
class Pending:
    t_ready: float  # simulated time it is ready to go on the wire
    data: bytes
    truth: dict[str, Any] | None = None


class Wire:
    """A serial line of finite speed with a one-second bounded output queue."""

    def __init__(self, device: Device, baud: int, max_queue_s: float = 1.0) -> None:
        self.device = device
        self.baud = baud
        self.max_queue_s = max_queue_s
        self.queue: deque[tuple[float, Pending]] = deque()  # (t_done, item)
        self.busy_until = 0.0
        self.dropped_sentences = 0

    def byte_time(self, n: int) -> float:
        return n * 10.0 / self.baud

    def put(self, item: Pending) -> Pending | None:
        """Queue ``item``; returns the item dropped to make room, if any."""
        start = max(item.t_ready, self.busy_until)
        if start - item.t_ready > self.max_queue_s:
            self.dropped_sentences += 1
            return item
        done = start + self.byte_time(len(item.data))
        self.busy_until = done
        self.queue.append((done, item))
        return None

    def next_time(self) -> float:
        return self.queue[0][0] if self.queue else math.inf

    def pop_due(self, t: float) -> list[Pending]:
        out = []
        while self.queue and self.queue[0][0] <= t:
            out.append(self.queue.popleft()[1])
        return out


class Sounder:
    """Depth sounder: soundings at ``rate_hz`` over the synthetic bathymetry."""

    def __init__(self, device: Device, clock: SimClock, *, baud: int = 4800, rate_hz: float = 5.0,
                 latency_s: float = 0.05, draft_m: float = 0.2, noise_m: float = 0.02,
                 noise_frac: float = 0.005, temperature_c: float = 12.5,
                 truth: IO[str] | None = None, seed: int = 0,
                 boot_ms_of: Callable[[float], int] | None = None) -> None:
        self.wire = Wire(device, baud)
        self.boot_ms_of = boot_ms_of
        self.clock = clock
        self.rate_hz = rate_hz
        self.latency_s = latency_s
        self.draft_m = draft_m
        self.noise_m = noise_m
        self.noise_frac = noise_frac
        self.temperature_c = temperature_c
        self.truth = truth
        self.rng = random.Random(seed + 17)
        self.next_sounding = 1.0 / rate_hz
        self.next_mtw = 1.0
        self.seq = 0
        self.silent_until = -1.0
        self.garbage_until = -1.0
        self.sent = 0
        self.suppressed = 0

    # -- scheduling ---------------------------------------------------------------------

    def next_time(self) -> float:
        return min(self.next_sounding, self.next_mtw, self.wire.next_time())

    def mode(self, t: float) -> str:
        if not self.wire.device.present:
            return "unplugged"
        if t < self.silent_until:
            return "silent"
        if t < self.garbage_until:
            return "garbage"
        return "ok"

    def sound(self, t: float, x: float, y: float, lon: float, lat: float, depth_m: float, *,
              range_m: float | None = None, range_factor: float = 1.0,
              extra: dict[str, Any] | None = None) -> None:
        """Take a sounding at simulated time ``t`` at the true position given.

        ``depth_m`` is the true depth below the water surface there; ``range_m`` the true
        range below the transducer (default ``depth_m - draft``); the sounder reports
        ``range_m * range_factor`` (its assumed sound speed over the water's) plus noise.
        ``extra`` goes into the truth record as it is.
        """
        self.next_sounding = t + 1.0 / self.rate_hz
        self.seq += 1
        true_range = depth_m - self.draft_m if range_m is None else range_m
        valid = math.isfinite(depth_m) and math.isfinite(true_range) and true_range > 0.05
        raw = None
        if valid:
            raw = true_range * range_factor + self.rng.gauss(0.0, self.noise_m + self.noise_frac * depth_m)
            raw = max(0.05, raw)
        if raw is None:
            body_dpt = f"SDDPT,,{self.draft_m:.2f}"
            body_dbt = "SDDBT,,f,,M,,F"
        else:
            body_dpt = f"SDDPT,{raw:.2f},{self.draft_m:.2f}"
            body_dbt = f"SDDBT,{raw / 0.3048:.1f},f,{raw:.2f},M,{raw / 1.8288:.1f},F"
        dpt, dbt = nmea(body_dpt), nmea(body_dbt)
        truth = {
            "seq": self.seq, "t_sim_s": round(t, 4), "utc_s": round(self.clock.utc_of(t), 4),
            "t_mono_ns_sounding": self.clock.mono_ns_of(t),
            "t_boot_ms": self.boot_ms_of(t) if self.boot_ms_of is not None else None, "lon": round(lon, 9), "lat": round(lat, 9),
            "x_m": round(x, 3), "y_m": round(y, 3),
            "depth_m": round(depth_m, 4) if math.isfinite(depth_m) else None,
            "raw_depth_m": round(raw, 4) if raw is not None else None,
            "offset_m": self.draft_m, "temperature_c": self.temperature_c,
            "sentence": dpt.decode().strip(),
        }
        if extra:
            truth.update(extra)
            truth["true_range_m"] = round(true_range, 5) if valid else None
        mode = self.mode(t)
        if mode != "ok":
            self.suppressed += 1
            if mode == "garbage":
                self._garbage(t)
            self._write_truth(truth, sent=False, reason=mode, t_sent=None)
            return
        dropped = self.wire.put(Pending(t + self.latency_s, dpt, truth))
        if dropped is not None:
            self._write_truth(truth, sent=False, reason="overflow", t_sent=None)
            return
        self.wire.put(Pending(t + self.latency_s, dbt))

    def mtw(self, t: float) -> None:
        self.next_mtw = t + 1.0
        if self.mode(t) == "ok":
            self.wire.put(Pending(t + self.latency_s, nmea(f"SDMTW,{self.temperature_c:.1f},C")))

    def _garbage(self, t: float) -> None:
        r = self.rng
        kind = r.choice(("random", "bad_checksum", "truncated", "long_line", "nul"))
        if kind == "random":
            data = bytes(r.getrandbits(8) for _ in range(r.randint(8, 80)))
        elif kind == "bad_checksum":
            good = nmea(f"SDDPT,{r.uniform(1, 9):.2f},{self.draft_m:.2f}")
            data = good[:-4] + b"00\r\n" if not good.endswith(b"00\r\n") else good[:-4] + b"FF\r\n"
        elif kind == "truncated":
            good = nmea(f"SDDBT,{r.uniform(3, 30):.1f},f,{r.uniform(1, 9):.2f},M,1.0,F")
            data = good[: r.randint(3, len(good) - 3)]
        elif kind == "long_line":
            data = b"$SDDPT," + b"9" * 10_240 + b"\r\n"
        else:
            data = b"\0" * r.randint(1, 64)
        # Garbage skips the line's pacing queue: it models a unit spewing noise.
        self.wire.device.write(data)

    def flush_due(self, t: float) -> None:
        """Put on the wire every sentence whose last byte is due by ``t``."""
        for p in self.wire.pop_due(t):
            if self.mode(t) in ("silent", "unplugged"):
                if p.truth is not None:
                    self._write_truth(p.truth, sent=False, reason=self.mode(t), t_sent=None)
                continue
            self.wire.device.write(p.data)
            if p.truth is not None:
                self.sent += 1
                self._write_truth(p.truth, sent=True, reason=None, t_sent=t)

    def run_due(self, t: float, world: World) -> None:
        """As a :class:`Twin` (the runner sounds itself, with its hydrography): a sounding
        of ``world.depth_m`` when due, the MTW, then the wire."""
        if self.next_sounding <= t:
            depth = math.nan if world.depth_m is None else world.depth_m
            self.sound(t, 0.0, 0.0, world.lon or 0.0, world.lat or 0.0, depth)
        if self.next_mtw <= t:
            self.temperature_c = world.water_temperature_c
            self.mtw(t)
        self.flush_due(t)

    def _write_truth(self, truth: dict[str, Any], *, sent: bool, reason: str | None,
                     t_sent: float | None) -> None:
        if self.truth is None:
            return
        rec = dict(truth)
        rec["sent"] = sent
        rec["reason"] = reason
        rec["t_sim_sent_s"] = round(t_sent, 4) if t_sent is not None else None
        rec["t_mono_ns_sent"] = time.monotonic_ns() if t_sent is not None else None
        self.truth.write(json.dumps(rec, separators=(",", ":")) + "\n")
        self.truth.flush()


class Sidescan:
    """Side-scan status sentence once a second (recording, ping rate, range, file, errors)."""

    def __init__(self, device: Device, clock: SimClock, *, ping_hz: float = 15.0, range_m: int = 30,
                 baud: int = 9600) -> None:
        self.wire = Wire(device, baud)
        self.clock = clock
        self.ping_hz = ping_hz
        self.range_m = range_m
        self.errors = 0
        self.recording = False
        self.file = ""
        self.next_status = 1.0
        self.start_recording(0.0)

    def start_recording(self, t: float) -> None:
        self.recording = True
        stamp = time.strftime("%Y%m%dT%H%M%S", time.gmtime(self.clock.utc_of(t)))
        self.file = f"SS_{stamp}.xtf"

    def stop_recording(self, errors: int = 0) -> None:
        self.recording = False
        self.file = ""
        self.errors = errors

    def next_time(self) -> float:
        return min(self.next_status, self.wire.next_time())

    def status(self, t: float) -> None:
        self.next_status = t + 1.0
        body = (f"PRVNS,{1 if self.recording else 0},{self.ping_hz:.1f},{self.range_m},"
                f"{self.file},{self.errors:02X}")
        self.wire.put(Pending(t, nmea(body)))

    def flush_due(self, t: float) -> None:
        for p in self.wire.pop_due(t):
            self.wire.device.write(p.data)

    def run_due(self, t: float, world: World) -> None:
        """As a :class:`Twin`: the status sentence when due, then the wire."""
        if self.next_status <= t:
            self.status(t)
        self.flush_due(t)


class Gauges:
    """River gauges on the bank: each writes its water level on the datum to a CSV file.

    Format (docs/contracts.md, contract of issue 21)::

        # gauge: NAME, lat, lon, chainage_m
        time,level_m
        2026-06-01T10:00:00+00:00,101.234

    One row every ``interval_s`` simulated seconds from t = 0, flushed as written; on
    close one more row at the next interval after the end, so the series brackets every
    sounding. Levels are the truth (no gauge error), in millimetres.
    """

    def __init__(self, directory: str, clock: SimClock, gauges: list[dict[str, Any]],
                 level: Callable[[float, float], float], interval_s: float = 60.0) -> None:
        import pathlib

        self.clock = clock
        self.interval_s = interval_s
        self.level = level  # (chainage_m, t) -> level on the datum
        self.gauges = gauges
        d = pathlib.Path(directory)
        d.mkdir(parents=True, exist_ok=True)
        self.paths = [str(d / f"gauge_{g['name']}.csv") for g in gauges]
        self._files: list[IO[str]] = []
        for g, path in zip(gauges, self.paths, strict=True):
            f = open(path, "w", encoding="utf-8")
            f.write(f"# gauge: {g['name']}, {g['lat']:.8f}, {g['lon']:.8f}, {g['chainage_m']:.2f}\n")
            f.write("time,level_m\n")
            f.flush()
            self._files.append(f)
        self.next_row = 0.0

    def next_time(self) -> float:
        return self.next_row if self._files else math.inf

    def _iso(self, t: float) -> str:
        import datetime

        when = datetime.datetime.fromtimestamp(self.clock.utc_of(t), datetime.UTC)
        return when.isoformat(timespec="milliseconds" if when.microsecond else "seconds")

    def write(self, t: float) -> None:
        """The rows at simulated time ``t``."""
        for g, f in zip(self.gauges, self._files, strict=True):
            f.write(f"{self._iso(t)},{self.level(g['chainage_m'], t):.3f}\n")
            f.flush()
        self.next_row = t + self.interval_s

    def close(self, t_now: float) -> None:
        if not self._files:
            return
        while self.next_row <= t_now + self.interval_s:
            self.write(self.next_row)
        for f in self._files:
            f.close()
        self._files = []
