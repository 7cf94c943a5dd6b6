"""Following the vehicle: one task per telemetry stream (heartbeat, MISSION_CURRENT,
items reached, position, link state, status texts), each feeding the state machine.
"""

from __future__ import annotations

import asyncio
import functools
import logging

from onboard.common.repeats import RepeatLimiter, counted
from onboard.executor.commands import Commands
from onboard.executor.errors import ExecutorError
from onboard.executor.events import EventKind
from onboard.executor.machine import (
    ACTIVE,
    FOLLOWING,
    ExecState,
    VehicleView,
    on_heartbeat,
    on_item_reached,
    on_mission_current,
)
from onboard.executor.progress import along_path_latlon
from onboard.vehicle import telemetry as tm
from onboard.vehicle.errors import VehicleError
from onboard.vehicle.modes import RoverMode

log = logging.getLogger(__name__)

STATUSTEXT_WINDOW_S = 10.0
#: MISSION_CURRENT may say "complete" while the item follower still has the last
#: MISSION_ITEM_REACHEDs queued (a busy machine: a dozen seen at 24 items a second).
#: The run waits up to this long for the last item, so that they and the last line's
#: ``line_finished`` land in the run's log, before ``complete`` closes it.
COMPLETE_GRACE_S = 10.0


class Followers(Commands):
    """The supervisor tasks that follow the vehicle's telemetry."""

    def start_supervision(self) -> None:
        """Start following the vehicle. Call once, after the link is connected."""
        if self._tasks:
            return
        for coro, name in (
            (self._follow_heartbeat(), "exec-heartbeat"),
            (self._follow_mission_current(), "exec-mission-current"),
            (self._follow_item_reached(), "exec-item-reached"),
            (self._follow_position(), "exec-position"),
            (self._follow_link(), "exec-link"),
            (self._follow_statustext(), "exec-statustext"),
        ):
            t = asyncio.create_task(coro, name=name)
            self._tasks.add(t)
            t.add_done_callback(self._task_done)

    async def _follow_heartbeat(self) -> None:
        async for hb in self.link.heartbeat.stream():
            was_armed, self._last_armed = self._last_armed, hb.armed
            if self._lock.locked() or self.state not in FOLLOWING:
                continue
            rebooted = self.link.reboots != self._reboots_seen
            d = on_heartbeat(
                self.state,
                VehicleView(armed=hb.armed, mode=hb.custom_mode, rebooted=rebooted),
                was_armed=was_armed,
                expected_mode=None if self._expected_mode is None else int(self._expected_mode),
                settling=self._now() < self._settle_until,
            )
            if d is not None:
                self._apply(d)
                await self._persist(force=True, wait=False)

    async def _follow_mission_current(self) -> None:
        async for mc in self.link.mission_current.stream():
            rec, plan = self.record, self.plan
            if rec is None or plan is None or self._lock.locked() or self._switching_legs():
                continue
            if self._leg_at(mc.t_mono_ns) != rec.leg:
                continue  # about the previous leg's mission
            prev = rec.current_index
            first, _, last_leg = self._leg_bounds()
            d = on_mission_current(self.state, mission_state=mc.mission_state, seq=mc.seq,
                                   n_items=len(plan.items), current_index=prev,
                                   first_index=first, last_leg=last_leg)
            if d is None:
                continue
            if d.state == ExecState.COMPLETE and rec.reached_index < len(plan.items) - 1:
                # The item follower completes the run on the last item; complete here
                # only if that item is not reported within the grace.
                now = self._now()
                self._complete_seen = now if self._complete_seen is None else self._complete_seen
                if now - self._complete_seen < COMPLETE_GRACE_S:
                    continue
            if d.event == EventKind.CURRENT_ITEM and d.current_index is not None:
                idx = rec.current_index = d.current_index
                it = plan.items[idx]
                self._emit(
                    EventKind.CURRENT_ITEM,
                    f"heading to item {idx} ({it.role}{'' if it.line is None else f' line {it.line}'})",
                    index=idx, seq=idx + 1, role=it.role, line=it.line,
                )
            else:
                # A reset under us (a reboot we missed) keeps the progress we had.
                self._apply(d)
            await self._persist(force=True, wait=False)

    async def _follow_item_reached(self) -> None:
        async for r in self.link.item_reached.stream():
            rec, plan = self.record, self.plan
            if rec is None or plan is None or self.state not in (ExecState.RUNNING, ExecState.COMPLETE):
                continue
            leg = self._leg_at(r.t_mono_ns)  # a lagging follower may read the last leg's items
            first, last, last_leg = self._leg_bounds(leg)
            idx = r.seq - 1 + first
            if not first <= idx <= last or idx <= rec.reached_index and idx != 0:
                continue
            rec.reached_index = max(rec.reached_index, idx)
            rec.along_m = max(rec.along_m, float(plan.cum_m[idx]))
            self._emit(EventKind.ITEM_REACHED, f"reached item {idx}", index=idx, seq=idx + 1)
            for line in plan.lines:
                if line.first_item == idx:
                    self._emit(EventKind.LINE_STARTED, f"survey line {line.id} started", line=line.id)
                if line.last_item == idx:
                    self._emit(EventKind.LINE_FINISHED, f"survey line {line.id} finished", line=line.id)
            d = on_item_reached(self.state, index=idx, n_items=len(plan.items), leg_last_item=last,
                                last_leg=last_leg, current_leg=leg == rec.leg)
            if d is not None:
                self._apply(d)
            await self._persist(force=True, wait=False)

    async def _follow_position(self) -> None:
        async for pos in self.link.position.stream():
            rec, plan, hb = self.record, self.plan, self._hb()
            if rec is None or plan is None or self.state != ExecState.RUNNING:
                continue
            if hb is None or hb.custom_mode != RoverMode.AUTO or not hb.armed or rec.current_index is None:
                continue
            along = along_path_latlon(plan, rec.current_index, pos.lat_deg, pos.lon_deg)
            # Only forward: a boat pushed back by the current must not "un-survey" the line.
            rec.along_m = max(rec.along_m, along) if rec.current_index > 0 else along
            rec.last_lat, rec.last_lon = pos.lat_deg, pos.lon_deg
            await self._persist(wait=False)

    async def _follow_link(self) -> None:
        async for ls in self.link.link_state.stream():
            since_ns = ls.t_mono_ns
            if not ls.connected:
                self._emit(EventKind.LINK_LOST, f"link lost: {ls.reason}; the autopilot carries on")
                continue
            self._emit(EventKind.LINK_REGAINED, "link regained")
            if self.state not in FOLLOWING or self._lock.locked():
                continue
            # Judge what the vehicle did meanwhile from fresh telemetry: the next
            # heartbeat and MISSION_CURRENT after the link came back (not a fixed sleep).
            try:
                await self.link.heartbeat.next(functools.partial(_newer, since_ns),
                                               self.config.executor.mode_command_timeout_s,
                                               "a heartbeat after the link returned")
                await self.link.mission_current.next(functools.partial(_newer, since_ns),
                                                     self.config.executor.mode_command_timeout_s,
                                                     "MISSION_CURRENT after the link returned")
            except VehicleError as err:
                log.warning("judging the vehicle after the link returned: %s", err)
            if self.state not in FOLLOWING:
                continue
            rebooted = self.link.reboots != self._reboots_seen
            self._reconcile(self.state, rebooted=rebooted)
            await self._persist(force=True)
            if self.state == ExecState.RUNNING and self.config.executor.on_link_regained == "pause":
                try:
                    await self.pause()
                except ExecutorError as err:
                    log.warning("pause after link loss failed: %s", err)
                except VehicleError as err:
                    log.warning("pause after link loss failed: %s", err)

    async def _follow_statustext(self) -> None:
        # Autopilots repeat some texts many times a second: one event, then a count.
        texts: RepeatLimiter[tuple[int, str]] = RepeatLimiter(STATUSTEXT_WINDOW_S)
        try:
            async for st in self.link.statustext.stream():
                now = self._now()
                for _key, n, (severity, text) in texts.due(now):
                    self._emit(EventKind.STATUSTEXT, counted(text, n), severity=severity, repeats=n)
                if self.state in (ExecState.STARTING, *ACTIVE):
                    n_seen = texts.offer((st.severity, st.text), now, (st.severity, st.text))
                    if n_seen is not None:
                        self._emit(EventKind.STATUSTEXT, counted(st.text, n_seen),
                                   severity=st.severity, repeats=n_seen)
        finally:  # stopping (or cancelled): the repeats counted so far still get reported
            for _key, n, (severity, text) in texts.flush():
                self._emit(EventKind.STATUSTEXT, counted(text, n), severity=severity, repeats=n)


def _newer(t_mono_ns: int, sample: tm.Heartbeat | tm.MissionCurrent) -> bool:
    return sample.t_mono_ns > t_mono_ns
