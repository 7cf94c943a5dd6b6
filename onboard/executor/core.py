"""The executor's state and the helpers every part of it uses.

:class:`ExecutorCore` holds what the executor knows (state, plan, mission record,
the legs on the vehicle) and changes its state in one place, :meth:`_set_state`,
which takes a decision of the state machine (:mod:`onboard.executor.machine`).
The outcomes of a run (override, interruption, completion) are here too.
"""

from __future__ import annotations

import asyncio
import logging
import time
from collections.abc import Awaitable, Callable, Sequence
from pathlib import Path
from typing import Any

from missions.plans.planfile import Plan
from onboard.common.config import Config
from onboard.executor.errors import CommandRefused
from onboard.executor.events import Boundary, EventBus, EventKind, make_event
from onboard.executor.link import ExecutorLink
from onboard.executor.machine import (
    Command,
    CommandFacts,
    Decision,
    ExecState,
    Refusal,
    on_command,
)
from onboard.executor.progress import resume_point
from onboard.executor.state import MissionRecord, StateStore
from onboard.vehicle import telemetry as tm
from onboard.vehicle.modes import RoverMode, mode_name

log = logging.getLogger(__name__)

# What a sensors check returns: the problems found (empty when all required sensors are alive).
SensorsCheck = Callable[[], Sequence[str] | Awaitable[Sequence[str]]]


class ExecutorCore:
    """The executor's state, its one state change, and the run's outcomes."""

    def __init__(
        self,
        link: ExecutorLink,
        config: Config,
        *,
        sensors_check: SensorsCheck | None = None,
        events: EventBus | None = None,
        clock: Callable[[], float] = time.monotonic,
    ) -> None:
        self.link = link
        self.config = config
        """The daemon's configuration: ``[executor]``, and ``[data]`` and ``[mission]`` (modes, arming)."""
        self.events = events or EventBus()
        self.sensors_check = sensors_check
        self._now = clock  # monotonic seconds; a test rig passes its simulated clock
        self.failure: str | None = None
        """Why a follower task died (a health failure: the daemon restarts the vehicle task)."""
        self.failed = asyncio.Event()
        self.store = StateStore(self.data_dir)
        self.state = ExecState.IDLE
        self.plan: Plan | None = None
        self.record: MissionRecord | None = None
        self.uploads = 0
        self._lock = asyncio.Lock()
        self._tasks: set[asyncio.Task[None]] = set()
        self._expected_mode: RoverMode | None = None
        self._settle_until = 0.0
        self._last_persist = 0.0
        self._writer: asyncio.Task[None] | None = None
        self._saves_wanted = self._saves_done = 0
        self._complete_seen: float | None = None  # when MISSION_CURRENT first said complete
        self._last_armed: bool | None = None
        self._reboots_seen = link.reboots
        self._leg_switch: asyncio.Task[None] | None = None
        self._leg_epochs: list[tuple[int, int]] = [(0, 0)]
        """``(t_mono_ns, leg)``: from that receipt time on, telemetry is about that leg's mission."""

    def _task_done(self, task: asyncio.Task[None]) -> None:
        self._tasks.discard(task)
        if not task.cancelled() and task.exception() is not None:
            err = task.exception()
            log.error("executor task %s died: %s: %s", task.get_name(), type(err).__name__, err)
            self.failure = f"executor task {task.get_name()} died: {type(err).__name__}: {err}"
            self.failed.set()

    def _emit(self, kind: EventKind, message: str, *, boundary: Boundary | None = None,
              **data: Any) -> None:
        run_id = self.record.run_id if self.record is not None else None
        self.events.publish(make_event(kind, message, run_id=run_id, boundary=boundary, **data))

    def _set_state(self, d: Decision) -> None:
        """The one place the state changes: to a decision of the machine (machine.py)."""
        self.state = d.state
        if d.state != ExecState.RUNNING:
            self._complete_seen = None
        if self.record is not None:
            self.record.state = d.state.value

    def _facts(self) -> CommandFacts:
        hb = self._hb()
        return CommandFacts(plan_loaded=self.plan is not None, armed=hb is not None and hb.armed)

    def _decide(self, command: Command) -> Decision:
        """The machine's decision on ``command`` now; a refusal is raised (and announced)."""
        d = on_command(self.state, command, self._facts())
        if isinstance(d, Refusal):
            self._emit(EventKind.COMMAND_REFUSED, d.message, command=command.value, state=d.state.value)
            raise CommandRefused(d.message)
        return d

    async def _command_mode(self, mode: RoverMode) -> None:
        """Set a mode, marking it as the daemon's own so it is not taken for an override."""
        self._expected_mode = mode
        self._settle_until = self._now() + self.config.executor.mode_settle_s
        await self.link.set_mode(mode, confirm_timeout_s=self.config.executor.mode_command_timeout_s)
        self._settle_until = self._now() + self.config.executor.mode_settle_s

    def _hb(self) -> tm.Heartbeat | None:
        return self.link.heartbeat.latest

    def _leg_bounds(self, leg: int | None = None) -> tuple[int, int, bool]:
        """The first and last plan item of ``leg`` (default: the one on the vehicle), and
        whether it is the plan's last leg."""
        plan, rec = self.plan, self.record
        assert plan is not None and rec is not None
        leg = rec.leg if leg is None else leg
        if not plan.legs:
            return 0, len(plan.items) - 1, True
        lg = plan.legs[leg]
        return lg.first_item, lg.last_item, leg == len(plan.legs) - 1

    def _set_leg(self, leg: int) -> None:
        """Leg ``leg`` goes on the vehicle: telemetry received from now on is about it."""
        assert self.record is not None
        self.record.leg = leg
        self._leg_epochs = [*self._leg_epochs[-3:], (time.monotonic_ns(), leg)]

    def _leg_at(self, t_mono_ns: int) -> int:
        """The leg on the vehicle when a sample was received (a follower may lag behind)."""
        for t, leg in reversed(self._leg_epochs):
            if t_mono_ns > t:
                return leg
        return self._leg_epochs[0][1]

    def _leg_of(self, index: int) -> int:
        plan = self.plan
        assert plan is not None
        return next((k for k, lg in enumerate(plan.legs) if lg.first_item <= index <= lg.last_item), 0)

    @property
    def data_dir(self) -> Path:
        """Where the mission record and its plan live (``data.dir``)."""
        return Path(self.config.data.dir)

    def _override(self, d: Decision) -> None:
        why = d.why
        self._set_state(d)
        self._expected_mode = None
        hb = self._hb()
        self._emit(
            EventKind.OVERRIDE,
            f"operator override: {why}; standing down until resume",
            mode=mode_name(hb.custom_mode if hb else None),
        )

    def _interrupt(self, d: Decision) -> None:
        rec, plan, why = self.record, self.plan, d.why
        assert rec is not None and plan is not None
        self._set_state(d)
        self._expected_mode = None
        self._reboots_seen = self.link.reboots
        rp = resume_point(plan, rec.current_index or 0, rec.along_m, self.config.executor.resume_rewind_m)
        rec.resume_index = rp.index
        self._emit(
            EventKind.INTERRUPTED,
            f"mission interrupted: {why}; resume will re-seat at item {rp.index} ({rp.reason})",
            index=rp.index,
            line=rp.line,
            rewind_m=rp.rewind_m,
        )

    def _complete(self, d: Decision) -> None:
        rec = self.record
        self._set_state(d)
        self._expected_mode = None
        if rec is not None and self.plan is not None:
            # reached_index is left alone: the last MISSION_ITEM_REACHED may still be on
            # its way (MISSION_CURRENT can say "complete" first) and is reported then.
            rec.current_index = None
            rec.along_m = self.plan.total_length_m
        self._emit(EventKind.COMPLETED, "mission complete", boundary="close")
