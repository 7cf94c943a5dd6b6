"""Benchmark of the MCAP recorder: an hour of survey at 10 Hz depth + 10 Hz position.

The recorder is driven with a simulated clock (so an hour runs in well under an
hour) but real files, real zstd, real flushes and real fsyncs on the temporary
directory's filesystem, at the rates of the simulated hour (a flush every 0.5 s).
Also 1 Hz vehicle state and side-scan status and a log line every 10 s.
Measured: CPU seconds per hour of survey (as % of one core), bytes per hour, and
the latency of each call the daemon makes (``record_*``; ``tick`` with and
without a flush + fsync).

Target: <= 2 % of one core here (a Pi 4 is ~4x slower per core: <= 8 % there).

Then the finished file is compacted into ~1 MiB chunks (``compact.py``, what the
daemon's worker thread does after each file): its wall and CPU time, chunks
before and after, and the Pi estimate (4x the CPU time).

Usage: ``python benchmarks/recorder.py [--minutes 60] [--json]``
"""

from __future__ import annotations

import argparse
import json
import statistics
import tempfile
import time
from pathlib import Path

from onboard.recorder import (
    DepthReading,
    LogLine,
    PositionFix,
    Recorder,
    RecorderSettings,
    SidescanStatus,
    VehicleState,
)
from onboard.recorder.compact import compact


class SimClock:
    def __init__(self) -> None:
        self.mono_ns = 10**12
        self.offset_ns = 1_797_210_000 * 10**9 - self.mono_ns

    def monotonic_ns(self) -> int:
        return self.mono_ns

    def time_ns(self) -> int:
        return self.mono_ns + self.offset_ns

    def synchronised(self) -> bool | None:
        return True


def pct(xs: list[float], q: float) -> float:
    xs = sorted(xs)
    return xs[min(len(xs) - 1, int(q / 100 * len(xs)))]


def run(minutes: float) -> dict[str, float]:
    clock = SimClock()
    with tempfile.TemporaryDirectory(prefix="riverine-bench-") as d:
        # Compacted below, measured on its own (the daemon does it in a worker thread).
        rec = Recorder(RecorderSettings(logs_dir=Path(d), min_free_bytes=0, compact_finished=False),
                       clock=clock)
        rec.start()
        rec.start_run("bench", b'{"fileType": "Plan"}' * 100)
        record_lat: list[float] = []
        tick_lat: list[float] = []
        flush_lat: list[float] = []
        steps = int(minutes * 60 * 20)  # 50 ms steps: data at 10 Hz, ticks at 20 Hz
        cpu0, wall0 = time.process_time(), time.perf_counter()
        seq = 0
        for i in range(steps):
            clock.mono_ns += 50_000_000
            mono, utc = clock.mono_ns, clock.time_ns()
            t = i * 0.05
            if i % 2 == 0:
                k = i // 2
                seq += 1
                depth = 4.0 + (k % 200) / 100
                fix = PositionFix(mono - 30_000_000, utc - 30_000_000, 33.8 + k * 2e-6,
                                  -80.85 + k * 1e-6, 21.3, time_boot_ms=600_000 + round(t * 1000),
                                  velocity_north_mps=1.8, velocity_east_mps=0.9, heading_deg=27.0)
                reading = DepthReading(
                    seq=seq, source="DPT", talker="SD", depth_m=depth + 0.3, raw_depth_m=depth,
                    offset_m=0.3, temperature_c=14.2, flags=(), valid=True,
                    sentence=f"$SDDPT,{depth:.2f},0.30*4B", t_mono_ns=mono, t_utc_ns=utc,
                    latency_ns=80_000_000,
                )
                a = time.perf_counter()
                rec.record_fix(fix)
                b = time.perf_counter()
                rec.record_depth(reading)
                c = time.perf_counter()
                record_lat += [b - a, c - b]
                if k % 10 == 0:
                    state = VehicleState(mono, utc, "AUTO", True, 12.4, 80.0 - t / 360, 3, 14, 0.7)
                    side = SidescanStatus(seq, True, 15.0, 30.0, "SS_0001.xtf", 0, (),
                                          "$PRVNS,1,15.0,30,SS_0001.xtf,00*3A", mono, utc)
                    a = time.perf_counter()
                    rec.record_vehicle_state(state)
                    rec.record_sidescan(side)
                    record_lat.append((time.perf_counter() - a) / 2)
                if k % 100 == 0:
                    rec.record_log(LogLine(mono, utc, 20, f"line {k // 100} progress", "executor"))
            flushed = rec._sink is not None and rec._sink.sync_due(mono)
            a = time.perf_counter()
            rec.tick()
            dt = time.perf_counter() - a
            (flush_lat if flushed else tick_lat).append(dt)
        rec.end_run()
        cpu, wall = time.process_time() - cpu0, time.perf_counter() - wall0
        size = sum(p.stat().st_size for p in rec.files)
        reports = [compact(p, min_free_bytes=0) for p in rec.files]
        assert all(r.action in ("compacted", "skipped") for r in reports), [r.describe() for r in reports]
        reports = [r for r in reports if r.action == "compacted"]  # not a part already in one chunk
    hours = minutes / 60
    return {
        "simulated_minutes": minutes,
        "cpu_s_per_hour": cpu / hours,
        "cpu_pct_one_core": 100 * cpu / (minutes * 60),
        "wall_s": wall,
        "mib_per_hour": size / hours / 2**20,
        "files": len(rec.files),
        "record_call_p50_us": statistics.median(record_lat) * 1e6,
        "record_call_p99_us": pct(record_lat, 99) * 1e6,
        "tick_p99_us": pct(tick_lat, 99) * 1e6,
        "flush_fsync_p50_ms": statistics.median(flush_lat) * 1e3,
        "flush_fsync_p99_ms": pct(flush_lat, 99) * 1e3,
        "flushes_per_hour": len(flush_lat) / hours,
        "compact_wall_s": sum(r.wall_s for r in reports),
        "compact_cpu_s": sum(r.cpu_s for r in reports),
        "compact_cpu_s_pi_estimate": 4 * sum(r.cpu_s for r in reports),
        "chunks_before": sum(r.chunks_before for r in reports),
        "chunks_after": sum(r.chunks_after for r in reports),
        "mib_after_compaction": sum(r.bytes_after for r in reports) / 2**20,
        "messages": sum(r.messages for r in reports),
    }


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--minutes", type=float, default=60.0, help="simulated survey time")
    ap.add_argument("--json", action="store_true")
    args = ap.parse_args()
    res = run(args.minutes)
    if args.json:
        print(json.dumps(res, indent=1))
        return
    rows = [
        ("CPU per hour of survey", f"{res['cpu_s_per_hour']:.1f} s", f"{res['cpu_pct_one_core']:.2f} % of one core (target <= 2 %)"),
        ("bytes per hour", f"{res['mib_per_hour']:.1f} MiB", f"{res['files']} file(s)"),
        ("record_* call", f"p50 {res['record_call_p50_us']:.0f} us", f"p99 {res['record_call_p99_us']:.0f} us"),
        ("tick (no flush)", f"p99 {res['tick_p99_us']:.0f} us", ""),
        ("tick with flush+fsync", f"p50 {res['flush_fsync_p50_ms']:.2f} ms", f"p99 {res['flush_fsync_p99_ms']:.2f} ms, {res['flushes_per_hour']:.0f}/h"),
        ("compact finished file", f"{res['compact_wall_s']:.2f} s wall",
         f"{res['compact_cpu_s']:.2f} s CPU (Pi ~{res['compact_cpu_s_pi_estimate']:.1f} s), "
         f"{res['chunks_before']} -> {res['chunks_after']} chunks, {res['messages']} messages, "
         f"{res['mib_after_compaction']:.1f} MiB after"),
    ]
    print(f"recorder: {args.minutes:g} simulated minutes in {res['wall_s']:.1f} s")
    for name, a, b in rows:
        print(f"  {name:<24} {a:>16}  {b}")


if __name__ == "__main__":
    main()
