"""One MCAP file being written, kept durable.

The ``mcap`` writer keeps the chunk in progress in memory (1 MiB by default), so
on its own a power cut loses up to a chunk. The sink closes the chunk, flushes
and fsyncs as soon as the oldest message not yet on disk is ``flush_interval_s / 2``
old (checked on every write and every tick): whatever has been written is on
disk within the interval, and a SIGKILL or a power cut leaves a file that ends
at a chunk boundary, which ``recover`` rebuilds. Chunks are small (about half
an interval of data, ~5 kB at survey rates); zstd still compresses them ~4x.
"""

from __future__ import annotations

import fcntl
import json
import os
from pathlib import Path
from typing import IO, Any

from mcap.writer import CompressionType, Writer

from onboard.recorder import schemas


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
        for topic in schemas.TOPICS:
            sid = self._writer.register_schema(
                name=schemas.schema_name(topic),
                encoding=schemas.SCHEMA_ENCODING,
                data=schemas.schema_bytes(topic),
            )
            self._channels[topic] = self._writer.register_channel(
                topic=topic, message_encoding=schemas.MESSAGE_ENCODING, schema_id=sid
            )
            self._seq[topic] = 0
        self._oldest_unsynced_ns: int | None = None
        self.messages = 0
        self.first_log_time: int | None = None
        self.last_log_time: int | None = None
        _fsync_dir(path.parent)

    # ------------------------------------------------------------------ writing

    def add_metadata(self, name: str, data: dict[str, str]) -> None:
        self._writer.add_metadata(name, data)

    def add_attachment(self, name: str, media_type: str, data: bytes, log_time: int) -> None:
        self._writer.add_attachment(
            create_time=log_time, log_time=log_time, name=name, media_type=media_type, data=data
        )

    def write(self, topic: str, log_time: int, message: dict[str, Any], receipt_mono_ns: int) -> int:
        """Add one message; returns its encoded size."""
        data = json.dumps(message, separators=(",", ":"), allow_nan=False).encode()
        self._seq[topic] += 1
        self._writer.add_message(
            channel_id=self._channels[topic], log_time=log_time, data=data,
            publish_time=log_time, sequence=self._seq[topic],
        )
        self.messages += 1
        if self.first_log_time is None:
            self.first_log_time = log_time
        self.last_log_time = log_time if self.last_log_time is None else max(self.last_log_time, log_time)
        if self._oldest_unsynced_ns is None or receipt_mono_ns < self._oldest_unsynced_ns:
            self._oldest_unsynced_ns = receipt_mono_ns
        return len(data)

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


def _fsync_dir(path: Path) -> None:
    try:
        fd = os.open(path, os.O_RDONLY | os.O_DIRECTORY)
    except OSError:
        return
    try:
        os.fsync(fd)
    except OSError:
        pass
    finally:
        os.close(fd)
