"""Shared helpers for the recorder tests: a controllable clock and a log reader."""

from __future__ import annotations

import json
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from mcap.reader import make_reader

from drivers.depth import DepthReading
from drivers.sidescan import SidescanStatus

T0_MONO_NS = 1_000_000_000_000  # 1000 s after the Pi booted
UTC0_NS = 1_797_210_000_000_000_000  # 2026-12-14T01:00:00Z


@dataclass
class FakeClock:
    """The Pi's clocks under test control: the wall clock can jump, monotonic cannot."""

    mono_ns: int = T0_MONO_NS
    utc_offset_ns: int = UTC0_NS - T0_MONO_NS
    synced: bool | None = True

    def monotonic_ns(self) -> int:
        return self.mono_ns

    def time_ns(self) -> int:
        return self.mono_ns + self.utc_offset_ns

    def synchronised(self) -> bool | None:
        return self.synced

    def advance_to(self, mono_ns: int) -> None:
        assert mono_ns >= self.mono_ns
        self.mono_ns = mono_ns


def tick_until(rec: Any, clock: FakeClock, next_tick_ns: int, mono_ns: int,
               period_ns: int = 50_000_000) -> int:
    """Run ``rec.tick()`` every ``period_ns`` up to ``mono_ns`` (as ``Recorder.run`` does),
    leave the clock at ``mono_ns``; returns the next tick's time."""
    while next_tick_ns <= mono_ns:
        clock.advance_to(next_tick_ns)
        rec.tick()
        next_tick_ns += period_ns
    clock.advance_to(mono_ns)
    return next_tick_ns


def read_log(path: Path) -> dict[str, list[tuple[int, dict[str, Any]]]]:
    """topic -> [(log_time, message)] in file order, read with the mcap reader."""
    out: dict[str, list[tuple[int, dict[str, Any]]]] = {}
    with open(path, "rb") as f:
        reader = make_reader(f)
        for _schema, channel, msg in reader.iter_messages(log_time_order=False):
            out.setdefault(channel.topic, []).append((msg.log_time, json.loads(msg.data)))
    return out


_seq = iter(range(1, 10**9))


def depth_reading(
    mono: int, utc: int, raw: float | None, offset: float | None, source: str = "DPT",
    talker: str = "SD", sentence: str = "", *, latency_s: float = 0.0,
    temperature_c: float | None = None, min_depth_m: float = 0.3, max_depth_m: float = 100.0,
) -> DepthReading:
    """A reading as ``drivers.depth.DepthSession`` publishes it (its rules, simplified)."""
    depth = raw + offset if raw is not None and offset is not None else None
    flags: list[str] = []
    if raw is None:
        flags.append("no_bottom")
    elif offset is None:
        flags.append("unknown_draft")
    elif depth is not None and not min_depth_m <= depth <= max_depth_m:
        flags.append("out_of_range")
    return DepthReading(
        seq=next(_seq), source=source, talker=talker, depth_m=depth, raw_depth_m=raw,
        offset_m=offset, temperature_c=temperature_c, flags=tuple(flags), valid=not flags,
        sentence=sentence, t_mono_ns=mono, t_utc_ns=utc, latency_ns=round(latency_s * 1e9),
    )


def sidescan_status(mono: int, utc: int, recording: bool, ping_hz: float, range_m: float,
                    file: str, mask: int, sentence: str = "") -> SidescanStatus:
    names = {1: "transducer_fault", 2: "disk_full", 4: "over_temperature", 8: "low_voltage"}
    return SidescanStatus(
        seq=next(_seq), recording=recording, ping_hz=ping_hz, range_m=range_m, file=file,
        error_mask=mask, errors=tuple(n for b, n in names.items() if mask & b),
        sentence=sentence, t_mono_ns=mono, t_utc_ns=utc,
    )


def mcap_doctor(path: Path) -> tuple[dict[str, Any], list[dict[str, Any]]]:
    """Run pymcap-cli's ``doctor`` (the MCAP spec's checks) on a file, out of order an error.

    Returns its summary and its findings (every severity, info included).
    """
    import subprocess
    import sys

    out = subprocess.run(
        [sys.executable, "-c", "from pymcap_cli.cli import main; main()", "doctor",
         "--strict-message-order", "--format", "jsonl", str(path)],
        capture_output=True, text=True, timeout=120, check=False,
    )
    lines = [json.loads(line) for line in out.stdout.splitlines() if line.startswith("{")]
    summaries = [r for r in lines if r.get("type") == "summary"]
    assert summaries, f"pymcap-cli doctor printed no summary: {out.stdout[-500:]} {out.stderr[-2000:]}"
    return summaries[0], [r for r in lines if r.get("type") == "finding"]
