"""Carrying out what the vehicle's telemetry decides, and a plan longer than the
autopilot holds flown leg after leg (a leg's end puts up the next one).
"""

from __future__ import annotations

import asyncio
import logging

from onboard.executor.errors import ExecutorError
from onboard.executor.events import EventKind
from onboard.executor.machine import (
    Decision,
    ExecState,
    VehicleView,
    leg_failed,
    reconcile,
)
from onboard.executor.preflight import Preflight
from onboard.vehicle.errors import VehicleError
from onboard.vehicle.modes import RoverMode

log = logging.getLogger(__name__)


class Legs(Preflight):
    """Applies the machine's observation decisions; switches legs."""

    def _view(self, *, rebooted: bool = False) -> VehicleView:
        hb, mc = self._hb(), self.link.mission_current.latest
        first, _, last_leg = self._leg_bounds()
        return VehicleView(
            armed=bool(hb and hb.armed),
            mode=hb.custom_mode if hb else None,
            mission_state=mc.mission_state if mc else None,
            mission_seq=mc.seq if mc else None,
            rebooted=rebooted,
            first_index=first,
            last_leg=last_leg,
        )

    def _reconcile(self, was: ExecState, *, rebooted: bool = False) -> None:
        """Decide our state from what the vehicle is doing now (after a restart or link loss)."""
        self._apply(reconcile(was, self._view(rebooted=rebooted)))

    def _apply(self, d: Decision) -> None:
        """Carry out a decision of the state machine (onboard/executor/machine.py)."""
        rec = self.record
        if d.event == EventKind.COMPLETED:
            self._complete(d)
        elif d.event == EventKind.INTERRUPTED:
            self._interrupt(d)
        elif d.event == EventKind.OVERRIDE:
            self._override(d)
        elif d.event == EventKind.LEG:
            self._set_state(d)
            self._begin_next_leg()
        else:
            self._set_state(d)
            if d.expected_mode is not None:
                self._expected_mode = RoverMode(d.expected_mode)
            if d.current_index is not None and rec is not None:
                rec.current_index = d.current_index

    def _switching_legs(self) -> bool:
        return self._leg_switch is not None and not self._leg_switch.done()

    def _begin_next_leg(self) -> None:
        """The vehicle finished a leg that is not the plan's last: put up the next one."""
        if self._switching_legs():
            return
        t = asyncio.create_task(self._next_leg(), name="exec-next-leg")
        self._leg_switch = t
        self._tasks.add(t)
        t.add_done_callback(self._task_done)

    async def _next_leg(self) -> None:
        """Hold station (the pause mode), upload and verify the next leg, start it at seq 1.

        The run goes on (same run id, state ``running``); progress stays in plan items.
        A failure interrupts the run at the next leg's first item: ``resume`` uploads it again.
        """
        async with self._lock:
            plan, rec = self.plan, self.record
            if plan is None or rec is None or self.state != ExecState.RUNNING or rec.leg + 1 >= len(plan.legs):
                return
            done, nxt, n_legs = plan.legs[rec.leg], rec.leg + 1, len(plan.legs)
            lg = plan.legs[nxt]
            mode = RoverMode.LOITER if self.config.mission.pause == "loiter" else RoverMode.HOLD
            try:
                await self._command_mode(mode)
            except VehicleError as err:  # ArduPilot holds in AUTO at the end of a mission anyway
                log.warning("holding station between legs: %s", err)
            rec.current_index = lg.first_item  # items reached are the vehicle's to report
            self._emit(
                EventKind.LEG,
                f"leg {nxt} of {n_legs} done at item {done.last_item}; holding station in {mode.name} "
                f"while leg {nxt + 1} (items {lg.first_item}..{lg.last_item}) goes up",
                index=lg.first_item, leg=nxt, legs=n_legs, last_item=lg.last_item, phase="upload",
            )
            t0 = self._now()
            try:
                await self._upload_leg(nxt, fence=False)
                await self._persist(force=True)
                await self._arm_and_go(seq=1)
            except (VehicleError, ExecutorError) as err:
                self._apply(leg_failed(f"leg {nxt + 1} of {n_legs} could not be started: {err}"))
                await self._persist(force=True)
                return
            self._emit(
                EventKind.LEG,
                f"leg {nxt + 1} of {n_legs} started at item {lg.first_item} after {self._now() - t0:.1f} s",
                index=lg.first_item, leg=nxt, legs=n_legs, last_item=lg.last_item, phase="start",
                seconds=self._now() - t0,
            )
            await self._persist(force=True)
