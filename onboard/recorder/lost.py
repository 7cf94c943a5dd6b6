"""What a recovery could not keep: a stretch of the original log, where, when and what."""

from __future__ import annotations

from collections import Counter
from dataclasses import dataclass, field
from typing import Any


@dataclass(slots=True)
class LostSpan:
    """A stretch of the original that could not be verified and is not in the rebuilt file."""

    start: int  # byte offsets in the original
    end: int
    reason: str
    chunks: int = 0  # damaged chunks in the stretch (whose extent could be told)
    # From the message indexes that followed the lost chunks (when those were readable).
    indexed: Counter[int] = field(default_factory=Counter)
    first_ns: int | None = None  # time range: exact from the indexes, else between
    last_ns: int | None = None  # the neighbouring messages that were kept
    exact_times: bool = False
    topics: dict[str, int] = field(default_factory=dict)
    item_index: int = 0  # where it falls among the kept items (internal)

    def describe(self) -> str:
        what = f"{self.chunks} damaged chunk{'s' if self.chunks != 1 else ''}" if self.chunks else "damaged data"
        span = _span_text(self.first_ns, self.last_ns, self.exact_times)
        topics = ", ".join(f"{t} {n}" for t, n in sorted(self.topics.items()))
        return (f"{what} at bytes {self.start}-{self.end}{span}"
                + (f" ({topics})" if topics else "") + f": {self.reason}")

    def to_json(self) -> dict[str, Any]:
        return {
            "start": self.start, "end": self.end, "bytes": self.end - self.start,
            "reason": self.reason, "chunks": self.chunks, "messages": dict(self.topics),
            "first_log_time": self.first_ns, "last_log_time": self.last_ns,
            "times_exact": self.exact_times,
        }


def _span_text(first: int | None, last: int | None, exact: bool) -> str:
    import time

    def fmt(ns: int) -> str:
        return time.strftime("%H:%M:%S", time.gmtime(ns / 1e9)) + f".{ns // 1_000_000 % 1000:03d}"

    if first is None and last is None:
        return ""
    word = "" if exact else "somewhere "
    if first is None:
        return f", {word}before {fmt(last)} UTC"  # type: ignore[arg-type]
    if last is None:
        return f", {word}after {fmt(first)} UTC"
    return f", {word}between {fmt(first)} and {fmt(last)} UTC"
