"""Saving the mission record: one writer, always the newest record, never waited on by a follower."""

from __future__ import annotations

import asyncio
import time
from dataclasses import asdict

from onboard.executor.core import ExecutorCore
from onboard.executor.state import MissionRecord


class Persisting(ExecutorCore):
    """Saves the mission record (:class:`~onboard.executor.state.StateStore`) in order."""

    async def _persist(self, *, force: bool = False, wait: bool = True) -> None:
        """Save the mission record: now (``force``), else at most every ``persist_interval_s``.

        One writer saves at a time, always the newest record, so saves never land out of
        order (two in flight could rename an older record over a newer one). A burst of
        changes while a save is under way costs one more save, not one each: a follower
        (``wait=False``) never waits on the disk, so a slow SD card's fsync cannot make
        it fall behind the autopilot. A command waits until a save has its change.
        """
        if self.record is None:
            return
        now = self._now()
        if not force and now - self._last_persist < self.config.executor.persist_interval_s:
            return
        self._last_persist = now
        self._saves_wanted += 1
        want = self._saves_wanted
        if self._writer is None or self._writer.done():
            self._writer = asyncio.create_task(self._write_records(), name="exec-record")
            self._writer.add_done_callback(self._task_done)
        while wait and self._saves_done < want:
            await asyncio.shield(self._writer)  # it runs until it has caught up

    async def _write_records(self) -> None:
        while self._saves_done < self._saves_wanted:
            want, rec = self._saves_wanted, self.record
            if rec is not None:
                rec.updated_utc_ns = time.time_ns()
                await asyncio.to_thread(self.store.save, MissionRecord.from_dict(asdict(rec)))
            self._saves_done = want
