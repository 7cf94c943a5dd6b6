"""Shared helpers for the recorder tests: a controllable clock and a log reader."""

from __future__ import annotations

import json
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from mcap.reader import make_reader

T0_MONO_NS = 1_000_000_000_000  # 1000 s after the Pi booted
UTC0_NS = 1_797_210_000_000_000_000  # 2026-12-14T00:20Z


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


def read_log(path: Path) -> dict[str, list[tuple[int, dict[str, Any]]]]:
    """topic -> [(log_time, message)] in file order, read with the mcap reader."""
    out: dict[str, list[tuple[int, dict[str, Any]]]] = {}
    with open(path, "rb") as f:
        reader = make_reader(f)
        for _schema, channel, msg in reader.iter_messages(log_time_order=False):
            out.setdefault(channel.topic, []).append((msg.log_time, json.loads(msg.data)))
    return out
