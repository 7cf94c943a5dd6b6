"""Rebuild an MCAP file that was cut short or damaged (power cut, SIGKILL, full disk, a bad SD card).

An MCAP file is a sequence of length-prefixed records; the messages live in
chunks whose uncompressed content carries a CRC (the MCAP specification,
mcap.dev/spec). ``recover`` walks the records from the start. A chunk is kept
when its CRC verifies (the ``mcap`` library decompresses and checks it); a chunk
that does not verify is reported as lost, and the walk goes on after it. When a
length field itself is damaged, the walk resynchronises on the next record that
verifies (a chunk whose CRC matches, an attachment whose CRC matches), so one
flipped bit costs one chunk, never the rest of the file. Message indexes and
the summary are optional: they are rebuilt. The summary is used only when its
own CRC verifies, to name the channels of chunks that were lost and to put
times on what was lost.

The rebuilt file is written beside the target (temporary file, fsync, rename).
Rebuilding in place never drops the original: it is kept as ``<name>.orig``
(``.orig.2``, ... if that exists), whatever the flags. A finished file is
"complete" only when every chunk and the summary verify.
"""

from __future__ import annotations

import contextlib
import fcntl
import mmap
import os
from collections import Counter
from collections.abc import Callable, Iterator
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from drivers.shared.fileio import fsync_dir, replace_file
from onboard.recorder.errors import FileBusyError, LogFileError, RecorderError, RecoveryWriteError
from onboard.recorder.lost import LostSpan
from onboard.recorder.mcapscan import (
    DECODE_ERRORS,
    FOOTER_LEN,
    MAGIC,
    ChunkItem,
    Scan,
    footer_ok,
    scan_file,
)

__all__ = ["DECODE_ERRORS", "MAGIC", "LostSpan", "RecoveryReport", "is_complete", "recover",
           "recover_unfinished", "verify"]

_TMP_SUFFIX = ".recovering"
_BACKUP_SUFFIX = ".orig"


@dataclass(slots=True)
class RecoveryReport:
    """What ``recover`` found and kept."""

    path: Path
    was_complete: bool  # finished and every CRC verified: nothing to recover
    size_before: int
    bytes_kept: int = 0  # bytes of the original that verified (or were whole records)
    messages: Counter[str] = field(default_factory=Counter)
    metadata: int = 0
    attachments: int = 0
    chunks: int = 0  # chunks kept
    chunks_lost: int = 0
    first_log_time: int | None = None
    last_log_time: int | None = None
    error: str = ""  # what was wrong with the file
    lost: list[LostSpan] = field(default_factory=list)
    written: Path | None = None
    backup: Path | None = None  # where the original went when rebuilt in place
    summary_damaged: bool = False
    removed: bool = False  # it held nothing (0 bytes or the magic alone) and was removed

    @property
    def bytes_discarded(self) -> int:
        return self.size_before - self.bytes_kept

    @property
    def total_messages(self) -> int:
        return sum(self.messages.values())

    def summary(self, sep: str = "; ") -> str:
        """One line (``sep="; "``), or one line per lost stretch (``sep="\n  "``)."""
        if self.was_complete and self.written is None:
            return "complete, nothing to do (every chunk's CRC verified)"
        if self.removed:
            return "removed: it held no record (a recorder killed as it created the file)"
        span = ""
        if self.first_log_time is not None and self.last_log_time is not None:
            span = f" over {(self.last_log_time - self.first_log_time) / 1e9:.1f} s"
        topics = ", ".join(f"{t} {n}" for t, n in sorted(self.messages.items()))
        parts = [
            f"recovered {self.total_messages} messages{span} ({topics or 'none'}), "
            f"{self.metadata} metadata, {self.attachments} attachments from {self.chunks} chunks; "
            f"discarded {self.bytes_discarded} of {self.size_before} bytes"
        ]
        parts += [f"lost: {s.describe()}" for s in self.lost]
        if self.summary_damaged:
            parts.append("the summary was damaged (rebuilt)")
        if self.backup is not None:
            parts.append(f"the original is kept as {self.backup}")
        return sep.join(parts)

    def to_json(self) -> dict[str, Any]:
        return {
            "path": str(self.path), "was_complete": self.was_complete,
            "size_before": self.size_before, "bytes_kept": self.bytes_kept,
            "bytes_discarded": self.bytes_discarded, "messages": dict(self.messages),
            "total_messages": self.total_messages, "metadata": self.metadata,
            "attachments": self.attachments, "chunks": self.chunks,
            "chunks_lost": self.chunks_lost,
            "first_log_time": self.first_log_time, "last_log_time": self.last_log_time,
            "error": self.error, "lost": [s.to_json() for s in self.lost],
            "summary_damaged": self.summary_damaged, "removed": self.removed,
            "written": str(self.written) if self.written else None,
            "backup": str(self.backup) if self.backup else None,
        }


def is_complete(path: Path) -> bool:
    """True if the file was finished: a footer, the closing magic, and a summary whose CRC verifies.

    Cheap (the summary is a small part of a log): the chunks' own CRCs are not
    checked here, ``verify`` does that.
    """
    import struct
    import zlib

    try:
        with open(path, "rb") as f:
            # The size of the file opened, not of the path: compaction may replace it meanwhile.
            size = os.fstat(f.fileno()).st_size
            if size < len(MAGIC) * 2 + FOOTER_LEN:
                return False
            at = size - 8 - FOOTER_LEN
            f.seek(at)
            tail = f.read()
            if not footer_ok(tail, 0):
                return False
            summary_start, _offsets, crc = struct.unpack_from("<QQI", tail, 9)
            start = summary_start or at
            if not len(MAGIC) <= start <= at:
                return False
            if crc == 0:
                return True  # written without a summary CRC: nothing to check
            f.seek(start)
            h = 0
            left = at + 25 - start  # the summary and the footer up to its CRC
            while left > 0:
                block = f.read(min(left, 1 << 20))
                if not block:
                    return False
                h = zlib.crc32(block, h)
                left -= len(block)
    except OSError:
        return False
    return bool(h == crc)


# ---------------------------------------------------------------------- public API


def _open_mapped(path: Path) -> tuple[Any, bytes | mmap.mmap]:
    try:
        f = open(path, "rb")
    except OSError as err:
        raise LogFileError(f"{path}: cannot read: {err.strerror}") from err
    try:
        try:
            fcntl.flock(f.fileno(), fcntl.LOCK_SH | fcntl.LOCK_NB)
        except BlockingIOError:
            raise FileBusyError(
                f"{path}: being recorded right now (a running recorder holds it); "
                "it is finished when the run ends"
            ) from None
        size = os.fstat(f.fileno()).st_size
        # Mapped, not read: a 512 MiB part must not need 512 MiB of RAM on a Pi.
        data: bytes | mmap.mmap = mmap.mmap(f.fileno(), 0, access=mmap.ACCESS_READ) if size else b""
    except BaseException:
        f.close()
        raise
    return f, data


@contextlib.contextmanager
def _mapped(path: Path) -> Iterator[bytes | mmap.mmap]:
    f, data = _open_mapped(path)
    try:
        yield data
    finally:
        if isinstance(data, mmap.mmap):
            data.close()
        f.close()


def verify(path: Path) -> str:
    """"" if ``path`` is a finished MCAP file whose every chunk and summary CRC verify, else what is wrong."""
    path = Path(path)
    with _mapped(path) as data:
        if len(data) <= len(MAGIC):
            return "empty file" if not data else "nothing after the MCAP magic"
        scan = scan_file(data)
        return _problem(scan)


def _problem(scan: Scan) -> str:
    if scan.bad_magic:
        return f"bad magic {bytes(scan.data[:8])!r}"
    if scan.lost:
        n = sum(s.chunks for s in scan.lost)
        return (f"{len(scan.lost)} damaged stretch{'es' if len(scan.lost) != 1 else ''}"
                + (f" ({n} chunk{'s' if n != 1 else ''} failing their CRC)" if n else "")
                + f", first at byte {scan.lost[0].start}: {scan.lost[0].reason}")
    if not scan.footer_or_end():
        return "unfinished (no footer)"
    if scan.summary_ok is False:
        return "summary CRC mismatch"
    repaired = [i.pos for i in scan.items if isinstance(i, ChunkItem) and i.repaired]
    if repaired:
        return (f"{len(repaired)} chunk header{'s' if len(repaired) != 1 else ''} damaged (first at byte "
                f"{repaired[0]}; the content verifies and is kept)")
    return ""


def recover(path: Path, output: Path | None = None, force: bool = False, *,
            backup_cut_files: bool = True) -> RecoveryReport:
    """Rebuild ``path`` (in place, keeping the original as ``.orig``, unless ``output`` is given).

    ``backup_cut_files=False`` (the recorder's own recovery on start) skips the backup
    when the only loss is a record cut short at the end of the file (a power cut):
    there is nothing verifiable in it, and a 512 MiB copy per power cut would fill
    the SD card. Anything damaged before the end always keeps the original.
    """
    path = Path(path)
    with _mapped(path) as data:
        return _rebuild(path, data, output, force, backup_cut_files)


def _only_cut_short(scan: Scan) -> bool:
    return (len(scan.lost) == 1 and scan.lost[0].end == scan.size and scan.lost[0].chunks == 0
            and scan.lost[0].reason.startswith("cut ") and not scan.bad_magic
            and not any(isinstance(i, ChunkItem) and i.repaired for i in scan.items)) or (
            not scan.lost and not scan.bad_magic and not scan.footer_or_end())


def _rebuild(path: Path, data: bytes | mmap.mmap, output: Path | None, force: bool,
             backup_cut_files: bool) -> RecoveryReport:
    if not data:
        raise LogFileError(f"{path}: empty file (0 bytes): nothing to recover")
    if _holds_nothing(data):
        raise LogFileError(f"{path}: only the MCAP magic ({len(data)} bytes), no records: nothing to recover")
    scan = scan_file(data)
    if scan.records_read == 0 and not scan.items:
        if scan.bad_magic:
            raise LogFileError(f"{path}: not an MCAP file (bad magic {bytes(data[:8])!r})")
        raise LogFileError(f"{path}: no readable MCAP record after the magic: nothing to recover")
    intact = scan.intact()
    report = RecoveryReport(path=path, was_complete=intact, size_before=len(data))
    report.bytes_kept = len(data) - sum(s.end - s.start for s in scan.lost)
    report.lost = scan.lost
    report.chunks_lost = sum(s.chunks for s in scan.lost)
    report.summary_damaged = scan.summary_ok is False
    report.error = _problem(scan)
    in_place = output is None or _same_file(output, path)
    if intact and not force and output is None:
        report.chunks = sum(isinstance(i, ChunkItem) for i in scan.items)
        return report

    target = path if in_place else Path(output)  # type: ignore[arg-type]
    tmp = target.with_name(target.name + _TMP_SUFFIX)
    try:
        _write(tmp, scan, report)
        if in_place and (backup_cut_files or not _only_cut_short(scan)):
            report.backup = _keep_original(path)
        replace_file(tmp, target)
    except OSError as err:
        tmp.unlink(missing_ok=True)  # e.g. no room for the copy: the original is intact
        raise RecoveryWriteError(
            f"{target}: cannot write the rebuilt file ({err.strerror or err}); {path} is unchanged"
        ) from err
    report.written = target
    return report


def _same_file(a: Path, b: Path) -> bool:
    try:
        return os.path.samefile(a, b)
    except OSError:
        return False


def _keep_original(path: Path) -> Path:
    """Give the original a second name (``.orig``) before the rebuilt file replaces it."""
    backup = path.with_name(path.name + _BACKUP_SUFFIX)
    n = 1
    while backup.exists():
        n += 1
        backup = path.with_name(f"{path.name}{_BACKUP_SUFFIX}.{n}")
    try:
        os.link(path, backup)  # no copy, no window without the original
    except OSError:
        os.rename(path, backup)  # a filesystem without hard links (FAT on an SD card)
    return backup


class Interrupted(Exception):
    """``_write`` was asked to stop (the daemon is shutting down); the target is unchanged."""


def _write(tmp: Path, scan: Scan, report: RecoveryReport, *, chunk_size: int = 1 << 20,
           stop: Callable[[], bool] | None = None) -> None:
    """Write what verified into a new file (memory: one chunk at a time).

    ``stop`` is asked before each chunk of the original; when it says so, ``Interrupted``
    is raised (the caller removes ``tmp``).
    """
    from mcap.records import Message
    from mcap.writer import CompressionType, Writer

    with open(tmp, "wb") as f:
        w = Writer(f, chunk_size=chunk_size, compression=CompressionType.ZSTD)
        w.start(profile=scan.profile, library=scan.library)
        schema_ids = {sid: w.register_schema(s.name, s.encoding, s.data)
                      for sid, s in sorted(scan.schemas.items())}
        channel_ids: dict[int, int] = {}
        topics: dict[int, str] = {}
        encodings = Counter(c.message_encoding for c in scan.channels.values())
        for cid, c in sorted(scan.channels.items()):
            channel_ids[cid] = w.register_channel(c.topic, c.message_encoding, schema_ids.get(c.schema_id, 0),
                                                  c.metadata)
            topics[cid] = c.topic

        def channel(cid: int) -> int:
            if cid not in channel_ids:
                # Its channel record was in a lost chunk and the summary is gone too: keep
                # the messages under a name that says so rather than drop them.
                topics[cid] = f"/recovered/channel-{cid}"
                enc = encodings.most_common(1)[0][0] if encodings else "unknown"
                channel_ids[cid] = w.register_channel(topics[cid], enc, 0, {"recovered": "channel record lost"})
            return channel_ids[cid]

        def add(m: Any) -> None:
            w.add_message(channel(m.channel_id), m.log_time, m.data, m.publish_time, m.sequence)
            report.messages[topics[m.channel_id]] += 1
            t = m.log_time
            report.first_log_time = t if report.first_log_time is None else min(report.first_log_time, t)
            report.last_log_time = t if report.last_log_time is None else max(report.last_log_time, t)

        for item in scan.items:
            if stop is not None and stop():
                raise Interrupted(f"{tmp}: stopped before it was finished")
            if isinstance(item, ChunkItem):
                records = scan.chunk_records(item)
                if records is None:
                    raise OSError(f"chunk at byte {item.pos} changed while recovering")
                report.chunks += 1
                for rec in records:
                    if isinstance(rec, Message):
                        add(rec)
            elif item.kind == "message":
                add(item.record)
            elif item.kind == "metadata":
                w.add_metadata(item.record.name, item.record.metadata)
                report.metadata += 1
            elif item.kind == "attachment":
                a = item.record
                w.add_attachment(a.create_time, a.log_time, a.name, a.media_type, a.data)
                report.attachments += 1
        w.finish()  # type: ignore[no-untyped-call]
        f.flush()
        os.fsync(f.fileno())


def _holds_nothing(data: bytes | mmap.mmap) -> bool:
    """0 bytes, or the MCAP magic (or a piece of it) alone: a recorder killed as it
    created the file."""
    return len(data) <= len(MAGIC) and bytes(data) == MAGIC[: len(data)]


def _remove_if_empty(path: Path) -> bool:
    """Remove a part that holds nothing (``_holds_nothing``): nothing is lost, and left
    there it would stay "unfinished" for ever. Any other file is left to ``recover``;
    a part a recorder is writing raises ``FileBusyError`` (the lock, as ``recover``'s)."""
    with _mapped(path) as data:
        if not _holds_nothing(data):
            return False
        path.unlink()
    fsync_dir(path.parent)
    return True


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
            if _remove_if_empty(path):
                reports.append(RecoveryReport(path=path, was_complete=False, size_before=0,
                                              removed=True))
                continue
            reports.append(recover(path, backup_cut_files=False))
        except FileBusyError:
            continue  # another recorder is writing it (a second daemon would be a bug)
        except (RecorderError, OSError) as err:
            rep = RecoveryReport(path=path, was_complete=False, size_before=0, error=str(err))
            reports.append(rep)
    return reports
