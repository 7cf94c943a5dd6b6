"""log_time: from a synchronised clock or GPS time, and never backwards in a file."""

from __future__ import annotations

import ctypes
from pathlib import Path

import pytest
from mcap.reader import make_reader
from recorder_helpers import T0_MONO_NS, UTC0_NS, FakeClock, depth_reading, read_log

from onboard.recorder import (
    GpsTime,
    PositionFix,
    Recorder,
    RecorderSettings,
)
from onboard.recorder.clock import BootClock, TimeBase, _Timex, kernel_clock_synchronised

HOUR_NS = 3600 * 10**9


def run(tmp_path: Path, clock: FakeClock, seconds: float, jump_at_s: float | None = None,
        jump_ns: int = 0, gps_offset_ns: int | None = None, **kw: object) -> Recorder:
    """10 Hz depth + 5 Hz fixes (+ 1 Hz SYSTEM_TIME if gps_offset_ns) through ``rec``."""
    rec = Recorder(RecorderSettings(logs_dir=tmp_path, min_free_bytes=0, **kw), clock=clock)  # type: ignore[arg-type]
    rec.start()
    rec.start_run("clk")
    for k in range(int(seconds * 10)):
        mono = T0_MONO_NS + k * 100_000_000
        clock.advance_to(mono)
        if jump_at_s is not None and k == int(jump_at_s * 10):
            clock.utc_offset_ns += jump_ns
        utc = clock.time_ns()
        boot_ms = 60_000 + k * 100
        if gps_offset_ns is not None and k % 10 == 0:
            rec.record_gps_time(GpsTime(mono, utc, (mono + gps_offset_ns) // 1000, boot_ms))
        if k % 2 == 0:
            rec.record_fix(PositionFix(mono, utc, 33.8 + k * 1e-6, -80.85, 0.0, time_boot_ms=boot_ms))
        rec.record_depth(depth_reading(mono, utc, 3.0, 0.2, "DPT", sentence=str(k)))
        rec.tick()
    rec.end_run()
    return rec


def assert_monotonic(path: Path) -> list[tuple[int, int]]:
    """(t_mono_ns, log_time) of every message, ordered by receipt: log_time must not decrease."""
    pairs = []
    for msgs in read_log(path).values():
        pairs += [(m["t_mono_ns"], lt) for lt, m in msgs if "t_mono_ns" in m]
    pairs.sort()
    for (_m0, a), (m1, b) in zip(pairs, pairs[1:], strict=False):
        assert b >= a, f"log_time ran backwards by {(a - b) / 1e9:.3f} s at mono {m1}"
    return pairs


def test_forward_jump_is_followed_and_time_stays_monotonic(tmp_path: Path) -> None:
    clock = FakeClock()
    rec = run(tmp_path, clock, 6, jump_at_s=3, jump_ns=HOUR_NS)
    (path,) = rec.files
    pairs = assert_monotonic(path)
    last_mono, last_lt = pairs[-1]
    assert last_lt == last_mono + clock.utc_offset_ns, "after the jump, the new (right) time"
    first_mono, first_lt = pairs[0]
    assert first_lt == first_mono + UTC0_NS - T0_MONO_NS
    events = [m for _lt, m in read_log(path)["/mission/events"] if m["kind"] == "clock"]
    assert any("+3600.000" in e["detail"] for e in events)


def test_backward_jump_starts_a_new_part_and_each_file_is_monotonic(tmp_path: Path) -> None:
    clock = FakeClock()
    rec = run(tmp_path, clock, 6, jump_at_s=3, jump_ns=-HOUR_NS)
    assert [p.name for p in rec.files] == [
        "20261214T010000Z_clk.mcap", "20261214T010000Z_clk_part02.mcap"]
    before, after = (assert_monotonic(p) for p in rec.files)
    assert all(lt == mono + UTC0_NS - T0_MONO_NS for mono, lt in before)
    assert all(lt == mono + clock.utc_offset_ns for mono, lt in after if mono >= T0_MONO_NS + 3 * 10**9)
    depth = sum(len(read_log(p)["/depth"]) for p in rec.files)
    assert depth == 60, "no sounding lost at the split"
    events = [m for _lt, m in read_log(rec.files[0])["/mission/events"] if m["kind"] == "clock"]
    assert any("step back" in e["detail"] for e in events)


def test_small_backward_step_is_slewed_not_split(tmp_path: Path) -> None:
    clock = FakeClock()
    rec = run(tmp_path, clock, 10, jump_at_s=2, jump_ns=-300_000_000)
    (path,) = rec.files
    pairs = assert_monotonic(path)
    # Slewed out at 10 %: 0.3 s takes 3 s; by the end the log follows the clock again.
    mono, lt = pairs[-1]
    assert lt == mono + clock.utc_offset_ns
    mid = [lt - (m + clock.utc_offset_ns) for m, lt in pairs if m == T0_MONO_NS + 3_500_000_000]
    assert mid and 0 < mid[0] < 300_000_000


def test_unsynchronised_clock_uses_gps_time_and_says_so(tmp_path: Path) -> None:
    clock = FakeClock(synced=False)
    clock.utc_offset_ns -= 86_400 * 10**9  # fake-hwclock: a day behind
    gps = UTC0_NS - T0_MONO_NS  # the autopilot knows the real time
    rec = run(tmp_path, clock, 4, gps_offset_ns=gps)
    files = rec.files
    # The first observation (before SYSTEM_TIME) may open with the wrong clock; GPS is
    # ahead by a day, a forward step, applied in place.
    (path,) = files
    pairs = assert_monotonic(path)
    assert all(abs(lt - (m + gps)) < 2_000_000 for m, lt in pairs if m > T0_MONO_NS)
    with open(path, "rb") as f:
        meta = {m.name: m.metadata for m in make_reader(f).iter_metadata()}
    assert meta["riverine.clock"]["clock_source"] == "gps"
    assert "gps" in meta["riverine.clock"]["sources_used"]


def test_synchronised_system_clock_wins_over_gps_in_auto() -> None:
    tb = TimeBase("auto")
    tb.observe_system(UTC0_NS, T0_MONO_NS, synced=True)
    tb.observe_gps(UTC0_NS + 5_000_000_000, T0_MONO_NS)
    assert tb.source == "system"
    assert tb.utc_ns(T0_MONO_NS + 1) == UTC0_NS + 1
    tb2 = TimeBase("gps")
    tb2.observe_system(UTC0_NS, T0_MONO_NS, synced=True)
    tb2.observe_gps(UTC0_NS + 5_000_000_000, T0_MONO_NS)
    assert tb2.source == "gps"


def test_boot_clock_takes_the_least_delayed_message_and_survives_a_reboot() -> None:
    bc = BootClock(window_s=20)
    delays_ms = [12, 3, 25, 1, 9, 30]
    for i, d in enumerate(delays_ms):
        bc.observe(1000 + i * 200, T0_MONO_NS + (i * 200 + d) * 1_000_000)
    assert bc.to_mono_ns(1000) == T0_MONO_NS + 1_000_000  # 1 ms: the smallest delay
    bc.observe(50, T0_MONO_NS + 5 * 10**9)  # the autopilot rebooted
    assert bc.to_mono_ns(50) == T0_MONO_NS + 5 * 10**9


def test_timex_matches_the_kernel_abi() -> None:
    if ctypes.sizeof(ctypes.c_long) != 8:
        pytest.skip("struct timex layout checked for 64-bit Linux")
    assert ctypes.sizeof(_Timex) == 208  # sizeof(struct timex) on x86-64 and aarch64
    assert kernel_clock_synchronised() in (True, False, None)


def test_a_sped_up_gps_clock_is_noted_with_a_count_not_step_by_step(tmp_path: Path) -> None:
    # A simulator at 20x: SYSTEM_TIME's UTC runs 20 times faster than the Pi's clock,
    # so every message is a step. 60 of them must not be 60 notes.
    clock = FakeClock(synced=False)
    rec = Recorder(RecorderSettings(logs_dir=tmp_path, min_free_bytes=0), clock=clock)
    rec.start()
    rec.start_run("fast")
    gps0 = UTC0_NS
    for k in range(600):
        mono = T0_MONO_NS + k * 100_000_000
        clock.advance_to(mono)
        if k % 10 == 0:
            sim_s = k // 10 * 20  # 20 simulated seconds per Pi second
            rec.record_gps_time(GpsTime(mono, clock.time_ns(), (gps0 + sim_s * 10**9) // 1000,
                                        60_000 + k * 100))
        rec.tick()
    rec.end_run()
    notes = [m["detail"] for f in rec.files for _lt, m in read_log(f)["/mission/events"]
             if m["kind"] == "clock"]
    steps = [d for d in notes if "step +" in d and "+0.000" not in d]
    assert 1 <= len(steps) <= 12, notes
    assert any("(x" in d for d in notes), "the repeats are counted"
    assert rec.events_dropped == 0
