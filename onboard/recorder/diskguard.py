"""The recorder's answer to a full disk: stop the file cleanly, raise the event, and
start a new part once there is room again (a mixin of ``Recorder``; docs/recorder.md)."""

from __future__ import annotations

import errno
import logging
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING, Literal

from onboard.common.event_kinds import EventKind

if TYPE_CHECKING:
    from onboard.recorder.compact import Compactor
    from onboard.recorder.settings import RecorderSettings
    from onboard.recorder.sink import Sink

log = logging.getLogger("onboard.recorder.recorder")  # the recorder's log (not sent to /log)

MiB = 1024 * 1024

# After a full disk: look for room again this often, and resume once this much more
# than ``min_free_bytes`` is free.
RESUME_CHECK_S = 1.0
RESUME_MARGIN_BYTES = 512 * 1024


@dataclass(slots=True)
class Resume:
    wanted: bool = False  # the run's file was stopped by a full disk
    next_check_ns: int = 0
    failures: int = 0


class DiskGuard:
    """Needs the recorder's sink, state, settings, part number and events."""

    settings: RecorderSettings
    state: Literal["idle", "recording", "stopped"]
    stop_reason: str
    compactor: Compactor | None
    _sink: Sink | None
    _part: int
    _resume: Resume
    _free_bytes: Callable[[Path], int]

    def _event(self, kind: EventKind, detail: str, mono_ns: int | None = None) -> None:
        raise NotImplementedError

    def _open_part(self) -> None:
        raise NotImplementedError

    def _compact(self, path: Path) -> None:
        if self.compactor is not None:
            self.compactor.submit(path)

    def _resume_if_room(self, now: int) -> None:
        """After a full disk stopped the run's file: a new part once there is room again."""
        if now < self._resume.next_check_ns:
            return
        # A quota or a file-size limit does not show in the free space: back off
        # after attempts that failed anyway (1, 2, 4, 8 s).
        wait_s = RESUME_CHECK_S * 2 ** min(self._resume.failures, 3)
        self._resume.next_check_ns = now + int(wait_s * 1e9)
        try:
            free = self._free_bytes(self.settings.logs_dir)
        except OSError:
            return
        # Some room above the minimum, so that one flush does not fill it at once again.
        if free < self.settings.min_free_bytes + RESUME_MARGIN_BYTES:
            return
        self._resume.wanted = False
        self.state = "idle"
        self._part += 1
        self._open_part()
        if self._sink is None:
            self._part -= 1  # the part that could not start was removed: reuse its number
            self._resume.failures += 1
        else:
            self._resume.failures = 0
            log.warning("recorder: room on the disk again (%d kB free): recording resumed in "
                        "%s", free // 1024, self._sink.path.name)
            self._event(EventKind.RECORDER, f"resumed after a full disk: {self._sink.path.name}")
            self.stop_reason = ""

    def _space_ok(self) -> bool:
        try:
            free = self._free_bytes(self.settings.logs_dir)
        except OSError:
            return True
        if free >= self.settings.min_free_bytes:
            return True
        self._stop(f"disk nearly full: {free // MiB} MiB free, "
                   f"minimum {self.settings.min_free_bytes // MiB} MiB")
        self._resume.wanted = True
        return False

    def _disk_guard(self) -> None:
        self._space_ok()

    def _stop(self, reason: str) -> None:
        """Stop writing cleanly: event into the file, summary written, file closed."""
        self.stop_reason = reason
        log.error("recorder stopped: %s", reason)
        self._event(EventKind.DISK_FULL, reason)
        sink, self._sink = self._sink, None
        self.state = "stopped"
        if sink is not None:
            try:
                sink.close()
            except OSError:
                sink.abandon()
            else:
                self._compact(sink.path)  # skipped, unless the disk has room for the copy

    def _fail(self, err: OSError) -> None:
        """A write failed: keep what is on disk (``recover`` rebuilds it), raise the event."""
        sink, self._sink = self._sink, None
        if sink is not None:
            sink.abandon()
        self.state = "stopped"
        full = err.errno in (errno.ENOSPC, errno.EFBIG, errno.EDQUOT)
        self.stop_reason = f"{'disk full' if full else 'write error'}: {err}"
        log.error("recorder stopped: %s", self.stop_reason)
        self._event(EventKind.DISK_FULL if full else EventKind.RECORDER, self.stop_reason)
        self._resume.wanted = full
