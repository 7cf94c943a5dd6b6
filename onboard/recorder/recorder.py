"""The recorder: everything the daemon sees, synchronised, into MCAP files.

Synchronous and non-blocking except for ``fsync`` (which ``run()`` moves to a
worker thread): the daemon calls ``record_*`` from its event loop as data arrive
and ``tick()`` (or awaits ``run()``) every ~50 ms. No ``record_*`` call and no
tick ever raises: a full disk or a write error stops the recording cleanly,
raises a ``disk_full`` event through ``on_event`` and leaves the mission alone.
"""

from __future__ import annotations

import asyncio
import contextlib
import logging
import os
import re
import time
from collections import deque
from collections.abc import Callable
from pathlib import Path
from typing import Any, Literal

from onboard.common.event_kinds import EventKind
from onboard.common.repeats import RepeatLimiter, counted
from onboard.recorder import messages, schemas
from onboard.recorder.clock import BootClock, Clock, SystemClock, TimeBase
from onboard.recorder.compact import Compactor, remove_stale, statvfs_free
from onboard.recorder.diskguard import DiskGuard, Resume
from onboard.recorder.inputs import (
    AttitudeSample,
    GnssRaw,
    GpsTime,
    LogLine,
    MissionEvent,
    MissionEventKind,
    PositionFix,
    VehicleState,
)
from onboard.recorder.placement import FixVetter, Placement, Placer
from onboard.recorder.recover import RecoveryReport, recover_unfinished
from onboard.recorder.settings import RecorderSettings as RecorderSettings
from onboard.recorder.sink import Sink
from onboard.recorder.track import Track
from onboard.sensors import registry as sensor_kinds

log = logging.getLogger(__name__)

RecorderState = Literal["idle", "recording", "stopped"]
#: Events that arrive while no file is open (a plan's ``load`` before its run
#: starts, a sensor lost between runs) wait here for the next file. Overflow drops
#: the oldest, counted in ``events_dropped``; a test holds that at 0.
EVENT_BACKLOG = 1000
CLOCK_NOTE_WINDOW_S = 10.0
_RUN_ID = re.compile(r"[A-Za-z0-9][A-Za-z0-9-]{0,63}")
MiB = 1024 * 1024


class Recorder(DiskGuard):
    """Writes one MCAP file per mission run (split into parts), optionally an idle file."""

    def __init__(
        self,
        settings: RecorderSettings,
        clock: Clock | None = None,
        on_event: Callable[[MissionEvent], None] | None = None,
        free_bytes: Callable[[Path], int] | None = None,
    ) -> None:
        self.settings = settings
        self.clock: Clock = clock or SystemClock()
        self.on_event = on_event
        self._free_bytes = free_bytes or statvfs_free
        self.timebase = TimeBase(settings.clock_policy, settings.clock_split_threshold_s)
        self.boot_clock = BootClock()
        self.placer = Placer(settings.placement)
        self.vetter = FixVetter(settings.placement)
        self.unvouched_fixes = 0
        self.state: RecorderState = "idle"
        self.stop_reason = ""
        self._sink: Sink | None = None
        self._run_id: str | None = None
        self._run_stamp = ""
        self._part = 1
        self._plan: bytes | None = None
        self._opened_mono_ns = 0
        self._track = Track()
        self._last_state: VehicleState | None = None
        self._last_state_written_ns: int | None = None
        self._state_unwritten = False
        self.dropped = 0  # data messages received while not writing (between runs: by design)
        self._backlog: deque[MissionEvent] = deque()
        self.events_dropped = 0  # events lost for good (backlog overflow): must stay 0
        # A sped-up simulator steps the GPS clock at every SYSTEM_TIME: count, don't list.
        self._clock_notes: RepeatLimiter[str] = RepeatLimiter(CLOCK_NOTE_WINDOW_S)
        # Gets every message as it is made, recording or not (the live view).
        self.tap: Callable[[str, int, dict[str, Any]], None] | None = None
        self.files: list[Path] = []  # every file this recorder opened
        self._resume = Resume()
        self.compactor: Compactor | None = (
            Compactor(settings.min_free_bytes, self._free_bytes) if settings.compact_finished else None)

    # ------------------------------------------------------------ life cycle

    def start(self) -> list[RecoveryReport]:
        """Create the logs directory and recover any file left unfinished by a crash."""
        self.settings.logs_dir.mkdir(parents=True, exist_ok=True)
        reports = recover_unfinished(self.settings.logs_dir)
        for rep in reports:
            log.warning("recovered unfinished log %s: %s", rep.path.name, rep.summary())
        remove_stale(self.settings.logs_dir)
        if self.compactor is not None:
            # Files a shutdown did not leave time to compact (a recovered one is
            # already in large chunks: the compactor skips it after reading its summary).
            for path in sorted(self.settings.logs_dir.glob("*.mcap")):
                self.compactor.submit(path)
        self._observe_now()
        if self.settings.record_idle:
            self._open("idle", None)
        return reports

    def start_run(self, run_id: str, plan: bytes | None = None) -> Path | None:
        """Close the idle file (if any) and open the mission run's first file."""
        if not _RUN_ID.fullmatch(run_id):
            raise ValueError(f"run id {run_id!r}: expected letters, digits and '-' (<= 64)")
        self._observe_now()
        self._close_current(drain=True)
        self._resume.wanted = False
        if self.state == "stopped":
            self.state = "idle"  # try again: the disk may have been cleared
        self._open(run_id, plan)
        return self._sink.path if self._sink else None

    def end_run(self) -> None:
        """Close the run's file; reopen the idle file if configured."""
        self._observe_now()
        self._close_current(drain=True)
        self._resume.wanted = False
        if self.state != "stopped":
            self.state = "idle"
            if self.settings.record_idle:
                self._open("idle", None)

    def close(self, compact_wait_s: float | None = None) -> None:
        """Finish the current file; let compaction go on for ``compact_wait_s`` at most
        (default ``compact_shutdown_wait_s``)."""
        self._close_current(drain=True)
        self._resume.wanted = False
        if self.state != "stopped":
            self.state = "idle"
        if self.compactor is not None:
            # Bounded: what is not compacted by then stays as it is, for the next start.
            wait_s = self.settings.compact_shutdown_wait_s if compact_wait_s is None else compact_wait_s
            self.compactor.close(wait_s)
            left = [r.path.name for r in self.compactor.reports if r.action == "interrupted"]
            if left:
                log.info("not compacted (left for the next start): %s", ", ".join(left))
        # No file will take them now: they go to the daemon's own log instead.
        while self._backlog:
            ev = self._backlog.popleft()
            log.info("event not in any MCAP file: %s (run %s, item %s): %s",
                     ev.kind.value, ev.run_id, ev.item, ev.detail)

    @property
    def path(self) -> Path | None:
        return self._sink.path if self._sink else None

    @property
    def run_id(self) -> str | None:
        return self._run_id

    def status(self) -> dict[str, Any]:
        sink = self._sink
        return {
            "state": self.state,
            "stop_reason": self.stop_reason,
            "file": str(sink.path) if sink else None,
            "bytes": sink.bytes_written if sink else 0,
            "messages": sink.messages if sink else 0,
            "clock_source": self.timebase.source,
            "pending_soundings": self.placer.pending,
            "unvouched_fixes": self.unvouched_fixes,
            "dropped": self.dropped,
            "events_pending": len(self._backlog),
            "events_dropped": self.events_dropped,
        }

    # --------------------------------------------------------------- inputs

    def record_fix(self, fix: PositionFix) -> None:
        self._observe(fix.t_utc_ns, fix.t_mono_ns)
        t_fix = fix.t_mono_ns
        if fix.time_boot_ms is not None:
            self.boot_clock.observe(fix.time_boot_ms, fix.t_mono_ns)
            mapped = self.boot_clock.to_mono_ns(fix.time_boot_ms)
            if mapped is not None:
                t_fix = mapped
        why = self.vetter.check(t_fix, fix.latitude_deg, fix.longitude_deg, fix.ekf_position_ok)
        if why is not None:
            # Not a position: neither logged as one nor used to place soundings.
            self.unvouched_fixes += 1
            if not self.placer.unvouched:
                self._event(EventKind.RECORDER, f"position not vouched for by the autopilot: {why}; "
                            "soundings are not placed until it is", fix.t_mono_ns)
            self.placer.set_unvouched(True, t_fix)
            return
        if self.placer.unvouched:
            self.placer.set_unvouched(False, t_fix)
            self._event(EventKind.RECORDER, "position vouched for again", fix.t_mono_ns)
        placed = self.placer.add_fix(t_fix, fix.latitude_deg, fix.longitude_deg, fix.t_mono_ns)
        if self._sink is not None or self.tap is not None:
            self._write("/gps/fix", fix.t_mono_ns, messages.fix_message(fix, t_fix, self.stamp))
            self._track_add(fix.latitude_deg, fix.longitude_deg)
        else:
            self.dropped += 1
        self._write_placements(placed)

    def _boot_to_mono(self, time_boot_ms: int | None) -> int | None:
        """An autopilot time on the Pi's monotonic clock, mapped as the fixes' are (the
        map is fed by GLOBAL_POSITION_INT and SYSTEM_TIME); None before it has one."""
        return None if time_boot_ms is None else self.boot_clock.to_mono_ns(time_boot_ms)

    def record_attitude(self, att: AttitudeSample) -> None:
        """One ATTITUDE (``/attitude``), stamped by the autopilot's time like the fixes."""
        self._observe(att.t_utc_ns, att.t_mono_ns)
        if self._sink is None and self.tap is None:
            self.dropped += 1  # between runs: nothing to build (10 Hz on a slow CPU)
            return
        mapped = self._boot_to_mono(att.time_boot_ms)
        msg = messages.attitude_message(att, att.t_mono_ns if mapped is None else mapped, self.stamp)
        if msg is not None:
            self._write("/attitude", att.t_mono_ns, msg)

    def record_gnss_raw(self, g: GnssRaw) -> None:
        """One GPS_RAW_INT (``/gnss/raw``): the receiver's solution and its quality."""
        self._observe(g.t_utc_ns, g.t_mono_ns)
        if self._sink is None and self.tap is None:
            self.dropped += 1
            return
        self._write("/gnss/raw", g.t_mono_ns,
                    messages.gnss_raw_message(g, self._boot_to_mono(g.time_boot_ms), self.stamp))

    def record_gps_time(self, gt: GpsTime) -> None:
        self.boot_clock.observe(gt.time_boot_ms, gt.t_mono_ns)
        mapped = self.boot_clock.to_mono_ns(gt.time_boot_ms)
        if gt.time_unix_usec > 0:
            self.timebase.observe_gps(gt.time_unix_usec * 1000, mapped if mapped else gt.t_mono_ns)
        self._observe(gt.t_utc_ns, gt.t_mono_ns)

    def record_reading(self, item: Any) -> None:
        """One reading of a serial sensor, stored as its kind says (``onboard/sensors``);
        a reading of no registered kind is a bug upstream: logged, dropped."""
        kind = sensor_kinds.for_reading(item)
        if kind is None:
            log.error("recorder: no sensor kind records a %s", type(item).__name__)
            return
        kind.record(self, item)

    # The names the recorder's users have always called (each is record_reading).
    record_depth = record_sidescan = record_water_temperature = record_reading

    # The recorder as a kind's record() sees it (onboard.sensors.registry.Recording).
    def observe(self, utc_ns: int, mono_ns: int) -> None:
        self._observe(utc_ns, mono_ns)

    def stamp(self, mono_ns: int) -> dict[str, int]:
        return schemas.time_field(self.timebase.utc_ns(mono_ns))

    def write(self, topic: str, mono_ns: int, message: dict[str, Any]) -> None:
        self._write(topic, mono_ns, message)

    def place(self, reading: Any) -> None:
        self._write_placements(self.placer.add_depth(reading))

    def record_vehicle_state(self, vs: VehicleState) -> None:
        self._observe(vs.t_utc_ns, vs.t_mono_ns)
        changed = not vs.same_as(self._last_state)
        self._last_state = vs
        self._state_unwritten = True
        due = (
            self._last_state_written_ns is None
            or vs.t_mono_ns - self._last_state_written_ns >= int(self.settings.state_interval_s * 1e9)
        )
        if changed or due:
            self._write_state(vs)

    def record_event(self, ev: MissionEvent) -> None:
        """Log an event; with no file open it waits for the next one (never dropped)."""
        self._observe(ev.t_utc_ns, ev.t_mono_ns)
        if ev.kind in ("link_lost", "link_regained"):
            self.placer.set_link_lost(ev.kind == "link_lost", ev.t_mono_ns)
        self._log_event(ev)

    def _log_event(self, ev: MissionEvent) -> None:
        if self._sink is None:
            self._backlog.append(ev)
            if len(self._backlog) > EVENT_BACKLOG:
                lost = self._backlog.popleft()
                self.events_dropped += 1
                log.warning("event backlog full, lost %s: %s", lost.kind.value, lost.detail)
            return
        self._write_event(ev)

    def _write_event(self, ev: MissionEvent) -> None:
        self._write("/mission/events", ev.t_mono_ns, messages.event_message(ev, self.stamp))

    def _write_backlog(self) -> None:
        while self._backlog and self._sink is not None:
            self._write_event(self._backlog.popleft())

    def record_log(self, line: LogLine) -> None:
        self._observe(line.t_utc_ns, line.t_mono_ns)
        self._write("/log", line.t_mono_ns, messages.log_message(line, self.stamp))

    # ----------------------------------------------------------------- tick

    def tick(self, now_mono_ns: int | None = None, fsync: bool = True) -> int | None:
        """Periodic work. With ``fsync=False`` a due flush returns an fd to fsync and close."""
        now = self.clock.monotonic_ns() if now_mono_ns is None else now_mono_ns
        self._observe_now(now)
        self._write_placements(self.placer.poll(now))
        if self._resume.wanted:
            self._resume_if_room(now)
        if self._sink is None:
            return None
        if (
            self._state_unwritten
            and self._last_state is not None
            and self._last_state_written_ns is not None
            and now - self._last_state_written_ns >= int(self.settings.state_interval_s * 1e9)
        ):
            self._write_state(self._last_state, now)
        self._track_emit(now)
        sink = self._sink
        if sink is None:
            return None
        try:
            sink.release(now, self.placer.oldest_pending_mono_ns)
        except OSError as err:
            self._fail(err)
            return None
        if (
            sink.bytes_written >= self.settings.split_bytes
            or now - self._opened_mono_ns >= int(self.settings.split_s * 1e9)
        ):
            self._split("size" if sink.bytes_written >= self.settings.split_bytes else "time")
            return None
        if not sink.sync_due(now):
            return None
        try:
            if fsync:
                sink.flush(fsync=True)
                fd = None
            else:
                fd = sink.flush_no_fsync()
        except OSError as err:
            self._fail(err)
            return None
        self._disk_guard()
        return fd

    async def run(self, period_s: float = 0.05) -> None:
        """Tick forever; fsync happens in a worker thread so the loop never blocks on it."""
        while True:
            fd = self.tick(fsync=False)
            if fd is not None:
                try:
                    await asyncio.to_thread(_fsync_close, fd)
                except OSError as err:
                    self._fail(err)
            await asyncio.sleep(period_s)

    # -------------------------------------------------------------- internals

    def _observe_now(self, now: int | None = None) -> None:
        mono = self.clock.monotonic_ns() if now is None else now
        self._observe(self.clock.time_ns() + (mono - self.clock.monotonic_ns()), mono)

    def _observe(self, utc_ns: int, mono_ns: int) -> None:
        self.timebase.observe_system(utc_ns, mono_ns, self.clock.synchronised())
        for c in self.timebase.take_changes():
            if c.split:  # a new file part: always its own note
                self._event(EventKind.CLOCK, f"step back: new file part, step {c.step_ns / 1e9:+.3f} s",
                            c.t_mono_ns)
                continue
            detail = f"source {c.source}, step {c.step_ns / 1e9:+.3f} s"
            # Repeats: the same source, a step of the same order of magnitude.
            size = 0 if c.step_ns == 0 else len(str(abs(c.step_ns) // 1_000_000))
            n = self._clock_notes.offer((c.source, size), c.t_mono_ns / 1e9, detail)
            if n is not None:
                self._event(EventKind.CLOCK, counted(detail, n), c.t_mono_ns)
        for _src, n, detail in self._clock_notes.due(mono_ns / 1e9):
            self._event(EventKind.CLOCK, f"{detail} (latest of x{n})", mono_ns)
        if self.timebase.needs_split and self._sink is not None:
            self._split("clock")

    def _event(self, kind: MissionEventKind, detail: str, mono_ns: int | None = None) -> None:
        mono = self.clock.monotonic_ns() if mono_ns is None else mono_ns
        ev = MissionEvent(t_mono_ns=mono, t_utc_ns=self.clock.time_ns(), kind=kind, detail=detail,
                          run_id=self._run_id if self._sink is not None else None)
        self._log_event(ev)
        if self.on_event is not None:
            try:
                self.on_event(ev)
            except Exception:  # a broken callback must not stop the recording
                log.exception("recorder event callback failed for %s", kind)

    def _write(self, topic: str, mono_ns: int, msg: dict[str, Any]) -> None:
        sink = self._sink
        if self.tap is not None:
            try:
                self.tap(topic, self.timebase.utc_ns(mono_ns), msg)
            except Exception:  # a broken tap must not stop the recording
                log.exception("recorder tap failed for %s", topic)
        if sink is None:
            self.dropped += 1
            return
        try:
            sink.write(topic, self.timebase.utc_ns(mono_ns), msg, mono_ns)
        except OSError as err:
            self._fail(err)
        except ValueError as err:  # not JSON-serialisable (NaN): a bug upstream, keep going
            log.error("recorder: dropped a %s message: %s", topic, err)

    def _write_state(self, vs: VehicleState, now: int | None = None) -> None:
        self._last_state_written_ns = vs.t_mono_ns if now is None else now
        self._state_unwritten = False
        # A repeat (``now`` given) is logged when it is made: a state received up to
        # ``state_interval_s`` ago would otherwise land behind newer messages.
        self._write("/vehicle/state", self._last_state_written_ns,
                    messages.vehicle_state_message(vs, self.stamp))

    def _write_placements(self, placed: list[Placement]) -> None:
        for p in placed:
            kind = sensor_kinds.for_reading(p.reading)
            if kind is not None:
                kind.write_placed(self, p)

    # ---------------------------------------------------------------- track

    def _track_add(self, lat: float, lon: float) -> None:
        self._track.add(lat, lon, self.settings.track_min_step_m, self.settings.track_max_points)

    def _track_emit(self, now: int) -> None:
        geo = self._track.due(now, self.settings.track_interval_s, self._run_id)
        if geo is not None:
            self._write("/track", now, {"geojson": geo, "t_mono_ns": now})

    # ---------------------------------------------------------------- files

    def _file_name(self) -> str:
        part = "" if self._part == 1 else f"_part{self._part:02d}"
        return f"{self._run_stamp}_{self._run_id}{part}.mcap"

    def _open(self, run_id: str, plan: bytes | None) -> None:
        now = self.clock.monotonic_ns()
        self._run_id = run_id
        self._plan = plan
        self._part = 1
        self._run_stamp = time.strftime("%Y%m%dT%H%M%SZ", time.gmtime(self.timebase.utc_ns(now) / 1e9))
        self._open_part()

    def _open_part(self) -> None:
        now = self.clock.monotonic_ns()
        if not self._space_ok():
            return
        self.timebase.start_new_file(now)
        path = self.settings.logs_dir / self._file_name()
        while path.exists():  # same second, same run id: never overwrite
            self._part += 1
            path = self.settings.logs_dir / self._file_name()
        sink: Sink | None = None
        try:
            sink = Sink(
                path,
                flush_interval_s=self.settings.flush_interval_s,
                chunk_size=self.settings.chunk_size_bytes,
                compression=self.settings.compression,
                library=self.settings.software,
            )
            sink.add_metadata("riverine", {
                "format_version": "1",
                "software": self.settings.software,
                "boat_id": self.settings.boat_id,
                "run_id": self._run_id or "",
                "part": str(self._part),
                "config": self.settings.config_json,
                "clock_source": self.timebase.source,
                "clock_policy": self.settings.clock_policy,
                "flush_interval_s": repr(self.settings.flush_interval_s),
            })
            if self.settings.survey_setup:
                sink.add_metadata(schemas.SURVEY_SETUP_METADATA, dict(self.settings.survey_setup))
            if self._plan is not None:
                sink.add_attachment("plan.plan", "application/json", self._plan, self.timebase.utc_ns(now))
            sink.flush(fsync=True)
        except OSError as err:
            # Not one message in it yet: a file that could not even start is no log.
            if sink is not None:
                sink.abandon()
            with contextlib.suppress(OSError):
                path.unlink()
            self._fail(err)
            return
        self._sink = sink
        self._opened_mono_ns = now
        self._track = Track()
        self._last_state_written_ns = None
        self.files.append(path)
        self.state = "recording"
        self._write_backlog()  # what happened before the file existed, in order, first
        self._event(EventKind.RECORDER, f"open {path.name}")
        plan_geo = schemas.plan_geojson(self._plan) if self._plan is not None else None
        if plan_geo is not None:
            self._write("/mission/plan", now, {"geojson": plan_geo, "t_mono_ns": now})
        if self._last_state is not None:
            self._write_state(self._last_state, now)

    def _split(self, reason: str) -> None:
        self._event(EventKind.RECORDER, f"split ({reason})")
        self._close_current(drain=False)
        if self.state == "stopped":
            return
        self._part += 1
        self._open_part()

    def _close_current(self, drain: bool) -> None:
        if drain:
            self._write_placements(self.placer.drain())
        sink = self._sink
        if sink is None:
            return
        self._track.last_emit_ns = None
        self._track_emit(self.clock.monotonic_ns())
        for _src, n, detail in self._clock_notes.flush():  # counted repeats, before the end
            self._event(EventKind.CLOCK, f"{detail} (latest of x{n})")
        self._event(EventKind.RECORDER, f"close {sink.path.name}")
        self._sink = None
        try:
            sink.add_metadata("riverine.clock", {
                "sources_used": ",".join(sorted(self.timebase.sources_used)),
                "clock_source": self.timebase.source,
            })
            sink.close()
        except OSError as err:
            sink.abandon()
            self._fail(err)
            return
        self._compact(sink.path)

class RecorderLogHandler(logging.Handler):
    """A logging handler that sends the daemon's log lines to ``/log``."""

    def __init__(self, recorder: Recorder, level: int = logging.INFO) -> None:
        super().__init__(level)
        self.recorder = recorder

    def emit(self, record: logging.LogRecord) -> None:
        if record.name.startswith(__name__):
            return  # the recorder's own complaints would loop back into it
        try:
            clock = self.recorder.clock
            self.recorder.record_log(LogLine.from_record(record, clock.monotonic_ns(), clock.time_ns()))
        except Exception:
            self.handleError(record)


def _fsync_close(fd: int) -> None:
    try:
        os.fsync(fd)
    finally:
        os.close(fd)
