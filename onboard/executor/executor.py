"""The mission executor: load, upload, start, pause, resume, abort, and pick up again.

One :class:`MissionExecutor` per daemon, on one link (:class:`~onboard.executor.link.ExecutorLink`:
the MAVSDK :class:`~onboard.vehicle.link.VehicleLink`, or a test rig's). Commands (``load``, ``start``, ``pause``, ``resume``, ``abort``) are serialised by a
lock; a supervisor task follows the vehicle's telemetry to track progress, persist
it, and notice what the daemon did not do itself:

- a mode change the daemon did not command (RC, a GCS, a failsafe) -> OVERRIDDEN:
  the daemon stops commanding and waits for an explicit ``resume``;
- a disarm or an autopilot reboot mid-mission (ArduPilot then resets the mission
  to its first item) -> INTERRUPTED: the resume point is computed from the
  persisted progress, and ``resume`` re-seats the mission there;
- a link loss: the autopilot carries on; the executor records it and, when the
  link returns, reconciles its state with the vehicle's.

The decisions, on commands and on what the vehicle shows, are the pure state machine
of :mod:`onboard.executor.machine` (its tables are there and in docs/executor.md); the
executor does the I/O and carries them out. It is one class built in layers, one
module each: ``core`` (state, the one state change, the run's outcomes),
``persistence`` (the mission record), ``transfers`` (upload and read-back),
``preflight`` (pre-start checks, the start sequence), ``legs`` (observation decisions,
leg after leg), ``commands`` (load ... attach), ``followers`` (the telemetry tasks),
and this module (status, lifecycle).
Every event carries the run's id; ``start`` and a re-attach to a run in progress
open the run (``boundary="open"``), ``complete`` and ``abort`` close it.
"""

from __future__ import annotations

import asyncio
from dataclasses import asdict, dataclass
from typing import Any

from onboard.executor.core import SensorsCheck
from onboard.executor.followers import COMPLETE_GRACE_S, STATUSTEXT_WINDOW_S, Followers
from onboard.executor.machine import ExecState
from onboard.executor.progress import NO_PROGRESS, Progress, compute_progress
from onboard.executor.transfers import (
    TRANSFER_ATTEMPTS,
    TRANSFER_BASE_S,
    TRANSFER_PER_ITEM_S,
    TRANSFER_RETRY_PAUSE_S,
    mission_load_budget_s,
    mission_reply_budget_s,
    mission_transfer_budget_s,
)
from onboard.vehicle.modes import mode_name

__all__ = [
    "COMPLETE_GRACE_S",
    "STATUSTEXT_WINDOW_S",
    "TRANSFER_ATTEMPTS",
    "TRANSFER_BASE_S",
    "TRANSFER_PER_ITEM_S",
    "TRANSFER_RETRY_PAUSE_S",
    "ExecutorStatus",
    "MissionExecutor",
    "SensorsCheck",
    "mission_load_budget_s",
    "mission_reply_budget_s",
    "mission_transfer_budget_s",
]


@dataclass(frozen=True, slots=True)
class ExecutorStatus(Progress):
    """A snapshot for ``riverine status`` (``to_dict`` is JSON-ready): the run's
    :class:`Progress` (its fields; none done and none to do before a plan is loaded),
    and the executor's and the vehicle's state."""

    state: str
    plan: str | None
    plan_sha256: str | None
    run_id: str | None
    current_seq: int | None
    mode: str
    armed: bool | None
    link_connected: bool
    resume_index: int | None
    last_event: str | None
    leg: int | None = None
    """The plan's leg on the autopilot (0-based), for a plan flown leg after leg."""
    legs: int = 0

    def to_dict(self) -> dict[str, Any]:
        return asdict(self)


class MissionExecutor(Followers):
    """Flies one plan at a time on ``link``; see the module docstring."""

    async def __aenter__(self) -> MissionExecutor:
        self.start_supervision()
        return self

    async def __aexit__(self, *exc: object) -> None:
        await self.close()

    async def close(self) -> None:
        tasks = list(self._tasks)
        for t in tasks:
            t.cancel()
        for t in tasks:
            try:
                await t
            except asyncio.CancelledError:
                pass
        if self.record is not None:
            await self._persist(force=True)

    def progress(self) -> Progress | None:
        plan, rec = self.plan, self.record
        if plan is None or rec is None:
            return None
        pos = self.link.position.latest
        return compute_progress(
            plan,
            rec.current_index,
            rec.reached_index,
            rec.along_m,
            pos.sog_mps if pos and self.link.connected else None,
            complete=self.state == ExecState.COMPLETE,
        )

    def status(self) -> ExecutorStatus:
        plan, rec, hb = self.plan, self.record, self._hb()
        p = self.progress()
        hist = self.events.history
        return ExecutorStatus(
            **asdict(p if p is not None else NO_PROGRESS),
            state=self.state.value,
            plan=plan.source if plan else None,
            plan_sha256=plan.sha256 if plan else None,
            run_id=rec.run_id if rec else None,
            current_seq=(p.current_index + 1) if p and p.current_index is not None else None,
            # A lost link's last heartbeat is not the vehicle's state now.
            mode=mode_name(hb.custom_mode if hb and self.link.connected else None),
            armed=hb.armed if hb and self.link.connected else None,
            link_connected=self.link.connected,
            resume_index=rec.resume_index if rec else None,
            last_event=hist[-1].message if hist else None,
            leg=rec.leg if rec and plan else None,
            legs=len(plan.legs) if plan else 0,
        )
