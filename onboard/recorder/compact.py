"""Rewrite a finished MCAP file into large chunks, off the event loop.

While a file is recorded a chunk closes at every flush (the loss promise: a power
cut loses at most a flush interval), so at survey rates chunks are a few kB and the
MCAP doctor advises against them (``SMALL_CHUNKS``: median under 64 kB), and a
reader seeks through thousands of them. Once the file is finished nothing more can
be lost by waiting, so it is rewritten with ``recover``'s writer in ~1 MiB chunks:
the same profile, schemas, channels, metadata, attachments and every message with
its log time, publish time and sequence.

Never at the cost of data: the copy goes to ``<name>.compacting`` beside the file,
is fsynced and verified (summary CRC, every chunk CRC read back by the ``mcap``
reader, the message count of each channel equal to the original's as the scan
counted it and as the original's own statistics say, attachments and metadata
equal), and only then renamed over the original (and the directory fsynced). If
there is not room for the copy (the file's size plus the recorder's
``min_free_bytes``), if anything fails or the daemon is shutting down, the copy is
removed and the original stays as it is; a copy left by a crash is removed on the
next start, which compacts what is still in small chunks.
"""

from __future__ import annotations

import contextlib
import json
import logging
import math
import os
import queue
import signal
import subprocess
import sys
import threading
import time
from collections import Counter
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import Literal

from drivers.shared.fileio import replace_file
from onboard.recorder.errors import FileBusyError, LogFileError
from onboard.recorder.mcapscan import DECODE_ERRORS, scan_file
from onboard.recorder.recover import (
    Interrupted,
    RecoveryReport,
    _mapped,
    _write,
    is_complete,
)

log = logging.getLogger(__name__)

COMPACT_SUFFIX = ".compacting"
CHUNK_BYTES = 1 << 20  # the mcap writer's default; zstd makes ~250 kB of it on disk
#: How long ``Compactor.close`` lets a compaction finish before interrupting it.
SHUTDOWN_WAIT_S = 10.0  # systemd's TimeoutStopSec is 20 s

Action = Literal["compacted", "skipped", "failed", "interrupted"]


@dataclass(slots=True)
class CompactReport:
    path: Path
    action: Action
    reason: str = ""
    chunks_before: int = 0
    chunks_after: int = 0
    messages: int = 0
    bytes_before: int = 0
    bytes_after: int = 0
    wall_s: float = 0.0
    cpu_s: float = 0.0  # this thread's CPU time

    def describe(self) -> str:
        if self.action != "compacted":
            return f"{self.path.name}: {self.action}: {self.reason}"
        return (f"{self.path.name}: {self.chunks_before} -> {self.chunks_after} chunks, "
                f"{self.messages} messages, {self.bytes_before} -> {self.bytes_after} bytes "
                f"in {self.wall_s:.2f} s ({self.cpu_s:.2f} s CPU)")


class _Mismatch(Exception):
    pass


_READ_ERRORS: tuple[type[BaseException], ...] = (OSError, *DECODE_ERRORS)
_COPY_ERRORS: tuple[type[BaseException], ...] = (OSError, LogFileError, _Mismatch, *DECODE_ERRORS)


def chunk_sizes(path: Path) -> list[int]:
    """Uncompressed sizes of the file's chunks, from its summary (cheap: the summary only)."""
    from mcap.reader import make_reader

    with open(path, "rb") as f:
        summary = make_reader(f).get_summary()
    if summary is None:
        return []
    return [ci.uncompressed_size for ci in summary.chunk_indexes]


def compact(
    path: Path,
    *,
    min_free_bytes: int,
    free_bytes: Callable[[Path], int] | None = None,
    stop: Callable[[], bool] | None = None,
    chunk_bytes: int = CHUNK_BYTES,
) -> CompactReport:
    """Rewrite the finished file ``path`` in large chunks, in place, or leave it as it is.

    Never raises for a file it cannot or need not compact: the report says why
    (``skipped``, ``failed``, ``interrupted``), and the original is untouched then.
    """
    path = Path(path)
    t0, c0 = time.monotonic(), time.thread_time()
    rep = CompactReport(path, "skipped")

    def done(action: Action, reason: str = "") -> CompactReport:
        rep.action, rep.reason = action, reason
        rep.wall_s, rep.cpu_s = time.monotonic() - t0, time.thread_time() - c0
        return rep

    try:
        rep.bytes_before = path.stat().st_size
        if not is_complete(path):
            return done("skipped", "unfinished (recovered on the next start)")
        sizes = chunk_sizes(path)
        rep.chunks_before = len(sizes)
        if len(sizes) <= math.ceil(sum(sizes) / chunk_bytes) + 1:
            return done("skipped", f"already in large chunks ({len(sizes)})")
        free = (free_bytes or statvfs_free)(path.parent)
    except _READ_ERRORS as err:
        return done("skipped", f"cannot read it: {err}")
    need = rep.bytes_before + min_free_bytes
    if free < need:
        return done("skipped", f"not enough room for the copy: {free} bytes free, {need} needed "
                               f"(the file's size plus min_free_bytes)")
    tmp = path.with_name(path.name + COMPACT_SUFFIX)
    try:
        with _mapped(path) as data:
            scan = scan_file(data)
            if not scan.intact():
                return done("skipped", "damaged: `riverine logs recover` it first")
            copied = RecoveryReport(path=path, was_complete=True, size_before=len(data))
            try:
                _write(tmp, scan, copied, chunk_size=chunk_bytes, stop=stop)
                rep.chunks_after = _check(tmp, path, copied)
            except BaseException:
                with contextlib.suppress(OSError):
                    tmp.unlink()
                raise
            replace_file(tmp, path)
    except Interrupted:
        return done("interrupted", "stopped (shutting down); the original is kept")
    except FileBusyError:
        return done("skipped", "being recorded")
    except _COPY_ERRORS as err:
        return done("failed", f"{err}; the original is kept")
    rep.messages = copied.total_messages
    with contextlib.suppress(OSError):
        rep.bytes_after = path.stat().st_size
    return done("compacted")


def _check(tmp: Path, original: Path, copied: RecoveryReport) -> int:
    """Read the copy back as a reader would; the copy's chunk count if it holds everything."""
    from mcap.reader import make_reader

    if not is_complete(tmp):
        raise _Mismatch(f"{tmp}: the copy's summary does not verify")
    with open(original, "rb") as f:
        osum = make_reader(f).get_summary()
    with open(tmp, "rb") as f:
        reader = make_reader(f, validate_crcs=True)
        summary = reader.get_summary()
        got: Counter[str] = Counter(ch.topic for _s, ch, _m in reader.iter_messages(log_time_order=False))
    if summary is None or osum is None:
        raise _Mismatch(f"{tmp}: no summary")
    want = Counter({t: n for t, n in copied.messages.items() if n})
    if got != want:
        raise _Mismatch(f"{tmp}: message counts differ from the original: {dict(got)} vs {dict(want)}")
    if osum.statistics is not None:
        stated = Counter({osum.channels[c].topic: n for c, n in osum.statistics.channel_message_counts.items()
                          if n and c in osum.channels})
        if stated != got:
            raise _Mismatch(f"{tmp}: the original's statistics say {dict(stated)}, the copy has {dict(got)}")
    if (len(summary.attachment_indexes), len(summary.metadata_indexes)) != (
            len(osum.attachment_indexes), len(osum.metadata_indexes)):
        raise _Mismatch(f"{tmp}: attachments or metadata differ from the original")
    return len(summary.chunk_indexes)


def remove_stale(logs_dir: Path) -> None:
    """Remove copies left by a compaction a crash interrupted (the originals are intact)."""
    for stale in logs_dir.glob("*.mcap" + COMPACT_SUFFIX):
        with contextlib.suppress(OSError):
            stale.unlink()


class Compactor:
    """One low-priority worker thread compacting finished files, one at a time, in order."""

    def __init__(self, min_free_bytes: int, free_bytes: Callable[[Path], int] | None = None,
                 chunk_bytes: int = CHUNK_BYTES) -> None:
        self.min_free_bytes = min_free_bytes
        self._free_bytes = free_bytes
        self.chunk_bytes = chunk_bytes
        self._queue: queue.SimpleQueue[Path | None] = queue.SimpleQueue()
        self._stop = threading.Event()
        self._thread: threading.Thread | None = None
        self._lock = threading.Lock()
        self.reports: list[CompactReport] = []
        self._pending = 0
        self._idle = threading.Condition(self._lock)

    def submit(self, path: Path) -> None:
        with self._lock:
            if self._stop.is_set():
                return
            self._pending += 1
            if self._thread is None:
                self._thread = threading.Thread(target=self._run, name="mcap-compactor", daemon=True)
                self._thread.start()
        self._queue.put(path)

    def wait_idle(self, timeout_s: float) -> bool:
        """Wait until every submitted file is done (tests, benchmarks); False on timeout."""
        with self._idle:
            return self._idle.wait_for(lambda: self._pending == 0, timeout_s)

    def close(self, wait_s: float = SHUTDOWN_WAIT_S) -> None:
        """Let the queue finish for up to ``wait_s``, then interrupt (the originals are kept)."""
        with self._lock:
            thread = self._thread
        if thread is None:
            self._stop.set()
            return
        self._queue.put(None)
        thread.join(wait_s)
        self._stop.set()
        thread.join(2.0)  # an interrupted copy stops at its next chunk

    def _run(self) -> None:
        while True:
            path = self._queue.get()
            if path is None:
                return
            try:
                if self._stop.is_set():
                    self.reports.append(CompactReport(path, "interrupted", "shutting down; not compacted"))
                    continue
                try:
                    rep = self._compact(path)
                except Exception as err:  # a bug must not take the daemon down: log it
                    log.exception("compacting %s failed", path)
                    rep = CompactReport(path, "failed", f"{type(err).__name__}: {err}")
                self.reports.append(rep)
                level = logging.WARNING if rep.action == "failed" else logging.INFO
                log.log(level, "compact %s", rep.describe())
            finally:
                with self._idle:
                    self._pending -= 1
                    self._idle.notify_all()

    def _compact(self, path: Path) -> CompactReport:
        """In a child process at nice 19: its own GIL, so the daemon's loop never waits on it.

        (A low-priority thread would hold the daemon's GIL while the kernel lets it
        wait behind busier processes: the loop would stall for as long.)
        """
        try:
            free = (self._free_bytes or statvfs_free)(path.parent)
            size = path.stat().st_size
        except OSError as err:
            return CompactReport(path, "skipped", f"cannot read it: {err}")
        if free < size + self.min_free_bytes:
            return CompactReport(path, "skipped", f"not enough room for the copy: {free} bytes free, "
                                 f"{size + self.min_free_bytes} needed (the file's size plus min_free_bytes)")
        proc = subprocess.Popen(
            [sys.executable, "-m", "onboard.recorder.compact", str(path), str(self.min_free_bytes),
             str(self.chunk_bytes)],
            stdin=subprocess.DEVNULL, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
        while True:
            try:
                out, errtext = proc.communicate(timeout=0.2)
                break
            except subprocess.TimeoutExpired:
                if self._stop.is_set():
                    proc.terminate()  # it stops at its next chunk and removes its copy
        lines = [line for line in out.splitlines() if line.startswith("{")]
        if proc.returncode != 0 or not lines:
            action: Action = "interrupted" if self._stop.is_set() else "failed"
            return CompactReport(path, action, f"compacting process exited {proc.returncode}: "
                                               f"{errtext.strip()[-300:]}; the original is kept")
        d = json.loads(lines[-1])
        d["path"] = Path(d["path"])
        return CompactReport(**d)


def main(argv: list[str]) -> int:
    """``python -m onboard.recorder.compact FILE MIN_FREE_BYTES CHUNK_BYTES``: one JSON line."""
    with contextlib.suppress(OSError):
        os.nice(19)
    stop = threading.Event()
    signal.signal(signal.SIGTERM, lambda _sig, _frame: stop.set())
    rep = compact(Path(argv[0]), min_free_bytes=int(argv[1]), stop=stop.is_set, chunk_bytes=int(argv[2]))
    d = {k: getattr(rep, k) for k in rep.__slots__}
    d["path"] = str(rep.path)
    print(json.dumps(d), flush=True)
    return 0


def statvfs_free(path: Path) -> int:
    st = os.statvfs(path)
    return st.f_bavail * st.f_frsize


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
