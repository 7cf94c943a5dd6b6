"""One MCAP file being written, kept durable.

The ``mcap`` writer keeps the chunk in progress in memory (1 MiB by default), so
on its own a power cut loses up to a chunk. The sink closes the chunk, flushes
and fsyncs as soon as the oldest message not yet on disk is ``flush_interval_s / 2``
old (checked on every write and every tick): whatever has been written is on
disk within the interval, and a SIGKILL or a power cut leaves a file that ends
at a chunk boundary, which ``recover`` rebuilds. Chunks are small (about half
an interval of data, ~5 kB at survey rates); zstd still compresses them ~4x.

Messages are written in ``log_time`` order, as the MCAP spec prefers and its
doctor checks: a sounding reaches the sink only when its later fix has arrived
(up to ``placement.max_wait_s`` after it was received), so every message first
waits in a short reorder window and is written by ``release()`` once nothing
earlier can still come: at least ``REORDER_HOLD_S``, and while a sounding
received earlier still waits for its fix. The window is bounded by that wait
(<= ``flush_interval_s / 2``) and the flush deadline counts from each message's
receipt, so the window costs nothing of the loss promise. A message that comes
later still (a clock quirk) is written with the newest ``log_time`` already
written, its own time kept in ``publish_time``, and counted in ``late``.
"""

from __future__ import annotations

import contextlib
import fcntl
import heapq
import json
import os
from pathlib import Path
from typing import IO, Any

from mcap.writer import CompressionType, Writer

from drivers.shared.fileio import fsync_dir
from onboard.recorder import schemas

#: Every message waits at least this long for earlier ones (events and state
#: arrive a few milliseconds out of order across the daemon's tasks).
REORDER_HOLD_S = 0.1
#: Bound of the reorder window: beyond this many messages the oldest are written.
MAX_HELD = 20_000


class Sink:
    """An open MCAP log file with every Riverine channel registered."""

    def __init__(
        self,
        path: Path,
        *,
        flush_interval_s: float,
        chunk_size: int = 256 * 1024,
        compression: str = "zstd",
        library: str = "riverine",
    ) -> None:
        self.path = path
        self._flush_after_ns = int(flush_interval_s * 1e9 / 2)
        self._file: IO[bytes] | None = open(path, "xb")
        # While this file is being written, `riverine logs recover` must not replace it
        # (the recorder would go on writing into the replaced inode): it checks this lock.
        fcntl.flock(self._file.fileno(), fcntl.LOCK_EX | fcntl.LOCK_NB)
        comp = {"zstd": CompressionType.ZSTD, "lz4": CompressionType.LZ4, "none": CompressionType.NONE}[compression]
        self._writer = Writer(self._file, chunk_size=chunk_size, compression=comp)
        self._writer.start(profile=schemas.PROFILE, library=library)
        self._channels: dict[str, int] = {}
        self._seq: dict[str, int] = {}
        for topic in schemas.TOPICS.all().values():
            if not topic.lazy:
                self._register(topic.name)
        self._oldest_unsynced_ns: int | None = None
        # The reorder window: (log_time, arrival number, receipt, topic, data), a heap.
        self._held: list[tuple[int, int, int, str, bytes]] = []
        self._arrivals = 0
        self._hold_ns = int(REORDER_HOLD_S * 1e9)
        self._last_written_log_time: int | None = None
        self.late = 0  # messages written with a later log_time than their own
        self.messages = 0
        self.first_log_time: int | None = None
        self.last_log_time: int | None = None
        _fsync_dir(path.parent)

    def _register(self, topic: str) -> int:
        sid = self._writer.register_schema(
            name=schemas.schema_name(topic),
            encoding=schemas.SCHEMA_ENCODING,
            data=schemas.schema_bytes(topic),
        )
        cid = self._channels[topic] = self._writer.register_channel(
            topic=topic, message_encoding=schemas.MESSAGE_ENCODING, schema_id=sid
        )
        self._seq[topic] = 0
        return cid

    # ------------------------------------------------------------------ writing

    def add_metadata(self, name: str, data: dict[str, str]) -> None:
        self._writer.add_metadata(name, data)

    def add_attachment(self, name: str, media_type: str, data: bytes, log_time: int) -> None:
        self._writer.add_attachment(
            create_time=log_time, log_time=log_time, name=name, media_type=media_type, data=data
        )

    def write(self, topic: str, log_time: int, message: dict[str, Any], receipt_mono_ns: int) -> int:
        """Add one message to the reorder window; returns its encoded size.

        ``receipt_mono_ns`` is the monotonic time the message stands for (a sounding's
        receipt, not when it was placed): the flush deadline counts from it.
        """
        data = json.dumps(message, separators=(",", ":"), allow_nan=False).encode()
        if topic not in schemas.TOPICS:
            raise ValueError(f"unknown topic {topic!r}")
        self._arrivals += 1
        heapq.heappush(self._held, (log_time, self._arrivals, receipt_mono_ns, topic, data))
        self.messages += 1
        if len(self._held) > MAX_HELD:
            self._write_held(1)
        return len(data)

    def release(self, now_mono_ns: int, waiting_since_mono_ns: int | None = None) -> None:
        """Write what no earlier message can still precede.

        Messages received up to ``now - REORDER_HOLD_S`` are written, in ``log_time``
        order, but none received after ``waiting_since_mono_ns`` (the oldest sounding
        still waiting for its fix) while it waits.
        """
        until = now_mono_ns - self._hold_ns
        if waiting_since_mono_ns is not None:
            until = min(until, waiting_since_mono_ns - 1)
        held = self._held
        while held and held[0][2] <= until:
            self._write_one(heapq.heappop(held))

    def _write_held(self, count: int | None = None) -> None:
        held = self._held
        for _ in range(len(held) if count is None else min(count, len(held))):
            self._write_one(heapq.heappop(held))

    def _write_one(self, item: tuple[int, int, int, str, bytes]) -> None:
        log_time, _, receipt_mono_ns, topic, data = item
        written = log_time
        if self._last_written_log_time is not None and log_time < self._last_written_log_time:
            written = self._last_written_log_time
            self.late += 1
        cid = self._channels.get(topic)
        if cid is None:
            cid = self._register(topic)
        self._seq[topic] += 1
        self._writer.add_message(
            channel_id=cid, log_time=written, data=data,
            publish_time=log_time, sequence=self._seq[topic],
        )
        self._last_written_log_time = written
        if self.first_log_time is None:
            self.first_log_time = written
        self.last_log_time = written
        if self._oldest_unsynced_ns is None or receipt_mono_ns < self._oldest_unsynced_ns:
            self._oldest_unsynced_ns = receipt_mono_ns

    @property
    def held(self) -> int:
        """Messages in the reorder window (not yet written)."""
        return len(self._held)

    def sync_due(self, now_mono_ns: int) -> bool:
        return (
            self._oldest_unsynced_ns is not None
            and now_mono_ns - self._oldest_unsynced_ns >= self._flush_after_ns
        )

    def flush(self, fsync: bool = True) -> None:
        """Close the chunk in progress, write it out and (by default) fsync."""
        assert self._file is not None
        self._writer.flush()  # type: ignore[no-untyped-call]
        if fsync:
            os.fsync(self._file.fileno())
        self._oldest_unsynced_ns = None

    def flush_no_fsync(self) -> int:
        """Write out the chunk; returns a duplicate fd for the caller to fsync and close."""
        assert self._file is not None
        self._writer.flush()  # type: ignore[no-untyped-call]
        self._oldest_unsynced_ns = None
        return os.dup(self._file.fileno())

    @property
    def bytes_written(self) -> int:
        return 0 if self._file is None else self._file.tell()

    @property
    def closed(self) -> bool:
        return self._file is None

    def close(self) -> None:
        """Write the summary and footer, fsync, close. Raises ``OSError`` if the disk refuses."""
        if self._file is None:
            return
        self._write_held()
        f, self._file = self._file, None
        try:
            self._writer.finish()  # type: ignore[no-untyped-call]
            f.flush()
            os.fsync(f.fileno())
        finally:
            try:
                f.close()
            except OSError:
                pass
        _fsync_dir(self.path.parent)

    def abandon(self) -> None:
        """Close the file without a summary (after a write error): ``recover`` fixes it."""
        if self._file is None:
            return
        f, self._file = self._file, None
        try:
            f.close()
        except OSError:
            pass


def _fsync_dir(directory: Path) -> None:
    """Best effort: the data are already fsynced; a directory that refuses is not an error here."""
    with contextlib.suppress(OSError):
        fsync_dir(directory)
