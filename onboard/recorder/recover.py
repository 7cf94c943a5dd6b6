"""Rebuild an MCAP file that was cut short (power cut, SIGKILL, full disk).

A truncated file has no summary and no footer, and its last record may be cut in
the middle. ``recover`` reads records from the start for as long as they are
whole and their CRCs match, then writes a new file with everything that was
readable (schemas, channels, messages, metadata, attachments) plus a fresh index
and summary, and replaces the original atomically (temporary file, fsync,
rename). Nothing that was readable is lost; the cut tail is reported.
"""

from __future__ import annotations

import contextlib
import fcntl
import itertools
import mmap
import os
import struct
import zlib
from collections import Counter
from collections.abc import Iterator
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from onboard.recorder.errors import FileBusyError, LogFileError, RecorderError, RecoveryWriteError

MAGIC = b"\x89MCAP0\r\n"
_OP_FOOTER = 0x02
_TMP_SUFFIX = ".recovering"


@dataclass(slots=True)
class RecoveryReport:
    """What ``recover`` found and kept."""

    path: Path
    was_complete: bool
    size_before: int
    bytes_kept: int = 0  # length of the readable prefix of the original
    messages: Counter[str] = field(default_factory=Counter)
    metadata: int = 0
    attachments: int = 0
    chunks: int = 0
    first_log_time: int | None = None
    last_log_time: int | None = None
    error: str = ""  # why reading stopped
    written: Path | None = None

    @property
    def bytes_discarded(self) -> int:
        return self.size_before - self.bytes_kept

    @property
    def total_messages(self) -> int:
        return sum(self.messages.values())

    def summary(self) -> str:
        if self.was_complete and self.written is None:
            return "complete, nothing to do"
        span = ""
        if self.first_log_time is not None and self.last_log_time is not None:
            span = f" over {(self.last_log_time - self.first_log_time) / 1e9:.1f} s"
        topics = ", ".join(f"{t} {n}" for t, n in sorted(self.messages.items()))
        return (
            f"recovered {self.total_messages} messages{span} ({topics or 'none'}), "
            f"{self.metadata} metadata, {self.attachments} attachments from {self.chunks} chunks; "
            f"discarded {self.bytes_discarded} of {self.size_before} bytes"
            + (f" ({self.error})" if self.error else "")
        )

    def to_json(self) -> dict[str, Any]:
        return {
            "path": str(self.path), "was_complete": self.was_complete,
            "size_before": self.size_before, "bytes_kept": self.bytes_kept,
            "bytes_discarded": self.bytes_discarded, "messages": dict(self.messages),
            "total_messages": self.total_messages, "metadata": self.metadata,
            "attachments": self.attachments, "chunks": self.chunks,
            "first_log_time": self.first_log_time, "last_log_time": self.last_log_time,
            "error": self.error, "written": str(self.written) if self.written else None,
        }


def is_complete(path: Path) -> bool:
    """True if the file ends with a footer and the closing magic (i.e. it was finished)."""
    try:
        size = path.stat().st_size
        if size < len(MAGIC) * 2 + 29:
            return False
        with open(path, "rb") as f:
            f.seek(size - 8 - 29)
            tail = f.read()
    except OSError:
        return False
    if tail[-8:] != MAGIC or tail[0] != _OP_FOOTER:
        return False
    (length,) = struct.unpack_from("<Q", tail, 1)
    return bool(length == 20)


def recover(path: Path, output: Path | None = None, force: bool = False) -> RecoveryReport:
    """Rebuild ``path`` (in place unless ``output`` is given) and say what was kept."""
    path = Path(path)
    try:
        with open(path, "rb") as f:
            try:
                fcntl.flock(f.fileno(), fcntl.LOCK_SH | fcntl.LOCK_NB)
            except BlockingIOError:
                raise FileBusyError(
                    f"{path}: being recorded right now (a running recorder holds it); "
                    "it is finished when the run ends"
                ) from None
            size = os.fstat(f.fileno()).st_size
            # Mapped, not read: a 512 MiB part must not need 512 MiB of RAM on a Pi.
            data: bytes | mmap.mmap = (
                mmap.mmap(f.fileno(), 0, access=mmap.ACCESS_READ) if size else b""
            )
    except OSError as err:
        raise LogFileError(f"{path}: cannot read: {err.strerror}") from err
    try:
        return _rebuild(path, data, output, force)
    finally:
        if isinstance(data, mmap.mmap):
            data.close()


def _rebuild(path: Path, data: bytes | mmap.mmap, output: Path | None, force: bool) -> RecoveryReport:
    complete = is_complete(path)
    report = RecoveryReport(path=path, was_complete=complete, size_before=len(data))
    if complete and not force and output is None:
        report.bytes_kept = len(data)
        return report
    if len(data) >= len(MAGIC) and data[: len(MAGIC)] != MAGIC:
        raise LogFileError(f"{path}: not an MCAP file (bad magic {bytes(data[:8])!r})")

    target = output or path
    tmp = target.with_name(target.name + _TMP_SUFFIX)
    try:
        _write(tmp, _scan(data, report), report)
        os.replace(tmp, target)
    except OSError as err:
        tmp.unlink(missing_ok=True)  # e.g. no room for the copy: the original is intact
        raise RecoveryWriteError(
            f"{target}: cannot write the rebuilt file ({err.strerror or err}); {path} is unchanged"
        ) from err
    with contextlib.suppress(OSError):
        fd = os.open(target.parent, os.O_RDONLY | os.O_DIRECTORY)
        try:
            os.fsync(fd)
        finally:
            os.close(fd)
    report.written = target
    return report


def _write(tmp: Path, records: Iterator[tuple[Any, ...]], report: RecoveryReport) -> None:
    """Stream the readable records into a new file (memory: one chunk at a time)."""
    from mcap.writer import CompressionType, Writer

    with open(tmp, "wb") as f:
        w = Writer(f, compression=CompressionType.ZSTD)
        first = next(records, None)
        if first is not None and first[0] == "header":
            w.start(profile=first[1], library=first[2])
        else:
            w.start(profile="", library="riverine recover")
            records = itertools.chain([first] if first is not None else [], records)
        schema_ids: dict[int, int] = {}
        channel_ids: dict[int, int] = {}
        pending_channels: dict[int, Any] = {}
        for rec in records:
            kind = rec[0]
            if kind == "schema":
                s = rec[1]
                if s.id not in schema_ids:
                    schema_ids[s.id] = w.register_schema(s.name, s.encoding, s.data)
            elif kind == "channel":
                c = rec[1]
                if c.id not in channel_ids:
                    sid = schema_ids.get(c.schema_id, 0)
                    channel_ids[c.id] = w.register_channel(c.topic, c.message_encoding, sid, c.metadata)
                    pending_channels[c.id] = c
            elif kind == "message":
                m, chunk_no = rec[1], rec[2]
                cid = channel_ids.get(m.channel_id)
                if cid is None:
                    continue  # a message without its channel cannot be read by anyone
                w.add_message(cid, m.log_time, m.data, m.publish_time, m.sequence)
                report.messages[pending_channels[m.channel_id].topic] += 1
                report.first_log_time = m.log_time if report.first_log_time is None else min(report.first_log_time, m.log_time)
                report.last_log_time = m.log_time if report.last_log_time is None else max(report.last_log_time, m.log_time)
                report.chunks = max(report.chunks, chunk_no)
            elif kind == "metadata":
                w.add_metadata(rec[1].name, rec[1].metadata)
                report.metadata += 1
            elif kind == "attachment":
                a = rec[1]
                w.add_attachment(a.create_time, a.log_time, a.name, a.media_type, a.data)
                report.attachments += 1
        w.finish()  # type: ignore[no-untyped-call]
        f.flush()
        os.fsync(f.fileno())


def _scan(data: bytes | mmap.mmap, report: RecoveryReport) -> Iterator[tuple[Any, ...]]:
    """Whole, CRC-checked records from the start; sets the readable length and why it stopped."""
    from io import BytesIO

    from mcap.data_stream import ReadDataStream
    from mcap.records import Attachment, Channel, Chunk, Header, Message, Metadata, Schema
    from mcap.stream_reader import breakup_chunk

    if len(data) < len(MAGIC):
        report.bytes_kept, report.error = 0, "shorter than the MCAP magic"
        return
    pos = len(MAGIC)
    good = pos
    chunks = 0
    readers: dict[int, tuple[str, Any]] = {
        0x01: ("header", Header), 0x03: ("schema", Schema), 0x04: ("channel", Channel),
        0x05: ("message", Message), 0x06: ("chunk", Chunk), 0x09: ("attachment", Attachment),
        0x0C: ("metadata", Metadata),
    }
    while True:
        if pos + 9 > len(data):
            cut = "" if pos == len(data) else "cut inside a record header"
            report.bytes_kept, report.error = good, cut
            return
        op = data[pos]
        (length,) = struct.unpack_from("<Q", data, pos + 1)
        end = pos + 9 + length
        if end > len(data):
            report.bytes_kept = good
            report.error = f"cut inside a record (opcode 0x{op:02x}, {length} bytes)"
            return
        body = data[pos + 9 : end]
        if op in (0x0F, _OP_FOOTER):  # data end / footer: the summary is rebuilt anyway
            report.bytes_kept, report.error = end, ""
            return
        try:
            if op in readers:
                kind, cls = readers[op]
                stream = ReadDataStream(BytesIO(body))
                rec = cls.read(stream, length) if cls is Message else cls.read(stream)
                if kind == "header":
                    yield ("header", rec.profile, rec.library)
                elif kind == "chunk":
                    inner_records = breakup_chunk(rec, validate_crc=True)  # raises on a bad CRC
                    chunks += 1
                    for inner in inner_records:
                        if isinstance(inner, Message):
                            yield ("message", inner, chunks)
                        elif isinstance(inner, Schema):
                            yield ("schema", inner)
                        elif isinstance(inner, Channel):
                            yield ("channel", inner)
                elif kind == "message":
                    yield ("message", rec, chunks)
                elif kind == "attachment":
                    (crc,) = struct.unpack_from("<I", body, len(body) - 4)
                    if crc and zlib.crc32(body[: len(body) - 4]) != crc:
                        report.bytes_kept, report.error = good, "attachment CRC mismatch"
                        return
                    yield ("attachment", rec)
                else:
                    yield (kind, rec)
        except Exception as err:  # any decoding failure ends the readable prefix
            report.bytes_kept = good
            report.error = f"unreadable record at byte {pos}: {type(err).__name__}: {err}"
            return
        pos = end
        good = end


def recover_unfinished(logs_dir: Path) -> list[RecoveryReport]:
    """Recover every unfinished ``*.mcap`` in ``logs_dir`` (the recorder does this on start)."""
    reports: list[RecoveryReport] = []
    for stale in logs_dir.glob("*" + _TMP_SUFFIX):
        with contextlib.suppress(OSError):
            stale.unlink()  # a recovery that was itself interrupted; the original is intact
    for path in sorted(logs_dir.glob("*.mcap")):
        if is_complete(path):
            continue
        try:
            reports.append(recover(path))
        except FileBusyError:
            continue  # another recorder is writing it (a second daemon would be a bug)
        except (RecorderError, OSError) as err:
            rep = RecoveryReport(path=path, was_complete=False, size_before=0, error=str(err))
            reports.append(rep)
    return reports
