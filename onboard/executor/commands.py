"""The operator's commands: load, upload, start, pause, resume, abort, and attach after
a restart. Each asks the state machine first (:func:`~onboard.executor.machine.on_command`):
a refusal changes nothing; a decision is carried out.
"""

from __future__ import annotations

import asyncio
import logging
import secrets
from pathlib import Path

from missions.plans.planfile import Plan
from onboard.executor.errors import (
    ExecutorError,
    PlanRejected,
    PreflightFailed,
    UploadFailed,
)
from onboard.executor.events import EventKind
from onboard.executor.legs import Legs
from onboard.executor.machine import (
    Command,
    ExecState,
    attached,
)
from onboard.executor.plan import load_plan, parse_plan
from onboard.executor.progress import (
    ResumePoint,
    resume_point,
)
from onboard.executor.state import MissionRecord
from onboard.vehicle.errors import VehicleError
from onboard.vehicle.modes import RoverMode

log = logging.getLogger(__name__)


class Commands(Legs):
    """The commands, serialised by the executor's lock."""

    async def load(self, path: str | Path, *, upload: bool = True) -> Plan:
        """Validate a plan (nothing is sent if it fails), then upload and verify it."""
        async with self._lock:
            d = self._decide(Command.LOAD)
            try:
                plan = await asyncio.to_thread(
                    load_plan,
                    path,
                    max_items=self.config.executor.max_mission_items,
                    water_tolerance_m=self.config.executor.water_tolerance_m,
                )
            except PlanRejected as err:
                self._emit(EventKind.REJECTED, str(err), path=str(path))
                raise
            self.plan = plan
            self.record = MissionRecord(plan.sha256, plan.source, len(plan.items), secrets.token_hex(4))
            self._leg_epochs = [(0, 0)]
            self._set_state(d.done())
            await asyncio.to_thread(self.store.save_plan, plan.text)
            await self._persist(force=True)
            self._emit(
                EventKind.LOADED,
                f"plan {plan.source}: {len(plan.items)} items, {len(plan.lines)} lines, "
                f"{plan.total_length_m:.0f} m",
                path=plan.source,
                sha256=plan.sha256,
                items=len(plan.items),
                lines=len(plan.lines),
                length_m=plan.total_length_m,
            )
            if upload:
                await self._upload(self._decide(Command.UPLOAD))
            return plan

    async def upload(self) -> None:
        async with self._lock:
            await self._upload(self._decide(Command.UPLOAD))

    async def start(self) -> None:
        """Pre-start checks, arm (or wait for the operator to arm), then AUTO from item 1."""
        async with self._lock:
            d = self._decide(Command.START)
            problems = await self.preflight()
            if problems:
                msg = "pre-start checks failed: " + "; ".join(problems)
                self._emit(EventKind.PREFLIGHT_FAILED, msg, problems=problems)
                raise PreflightFailed(msg)
            self._set_state(d)
            try:
                await self._arm_and_go(seq=1)
            except (VehicleError, ExecutorError):
                self._set_state(d.failed())
                self._expected_mode = None
                raise
            rec = self.record
            assert rec is not None
            rec.current_index, rec.reached_index, rec.along_m = 0, -1, 0.0
            self._set_state(d.done())
            self._emit(EventKind.STARTED, f"mission started, run {rec.run_id}", boundary="open")
            await self._persist(force=True)

    async def pause(self) -> None:
        async with self._lock:
            d = self._decide(Command.PAUSE)
            mode = RoverMode.LOITER if self.config.mission.pause == "loiter" else RoverMode.HOLD
            await self._command_mode(mode)
            self._set_state(d.done())
            pos = self.link.position.latest
            self._emit(
                EventKind.PAUSED,
                f"paused in {mode.name}",
                mode=mode.name,
                lat=pos.lat_deg if pos else None,
                lon=pos.lon_deg if pos else None,
            )
            await self._persist(force=True)

    async def resume(self) -> ResumePoint | None:
        """Continue the mission: at the same item after a pause; from the resume point otherwise."""
        async with self._lock:
            rec, plan = self.record, self.plan
            d = self._decide(Command.RESUME)
            assert rec is not None and plan is not None
            if d.event == EventKind.RESUMED:  # paused and armed: AUTO at the same item
                await self._command_mode(RoverMode.AUTO)
                self._set_state(d.done())
                self._emit(EventKind.RESUMED, "resumed in AUTO at the same item", index=rec.current_index)
                await self._persist(force=True)
                return None
            rp = resume_point(plan, rec.current_index or 0, rec.along_m, self.config.executor.resume_rewind_m)
            leg = self._leg_of(rp.index)
            if leg != rec.leg or not await self._vehicle_has_plan():
                if len(plan.legs) > 1:
                    try:
                        await self._upload_leg(leg, fence=False)
                    except VehicleError as err:
                        raise UploadFailed(f"upload of leg {leg + 1} of {plan.source} failed: {err}") from err
                else:
                    await self._upload_plan()
            rec.resume_index = rp.index
            await self._arm_and_go(seq=rp.index - self._leg_bounds()[0] + 1)
            # Progress rewinds with the boat: the items from the resume point are flown again.
            rec.current_index = rp.index
            rec.reached_index = min(rec.reached_index, rp.index - 1)
            rec.along_m = float(plan.cum_m[rp.index - 1]) if rp.index > 0 else 0.0
            self._set_state(d.done())
            self._emit(
                EventKind.RESEATED,
                f"re-seated at item {rp.index} (seq {rp.seq}): {rp.reason}",
                index=rp.index,
                seq=rp.seq,
                line=rp.line,
                rewind_m=rp.rewind_m,
            )
            self._emit(EventKind.RESUMED, f"resumed in AUTO from item {rp.index}", index=rp.index)
            await self._persist(force=True)
            return rp

    async def abort(self) -> None:
        async with self._lock:
            d = self._decide(Command.ABORT)
            mode = {"rtl": RoverMode.RTL, "hold": RoverMode.HOLD, "smart_rtl": RoverMode.SMART_RTL}[
                self.config.mission.abort
            ]
            await self._command_mode(mode)
            self._set_state(d.done())
            self._expected_mode = None
            self._emit(EventKind.ABORTED, f"aborted: {mode.name}", boundary="close", mode=mode.name)
            await self._persist(force=True)

    async def attach(self) -> bool:
        """Re-attach to a mission this daemon left in progress; never re-uploads.

        Returns ``True`` if a persisted run was found and re-attached (in whatever
        state the vehicle is now: running, paused, overridden or interrupted).
        """
        async with self._lock:
            self._decide(Command.ATTACH)
            rec = await asyncio.to_thread(self.store.load)
            if rec is None or rec.state in ("complete", "aborted", "idle"):
                return False
            try:
                text = self.store.plan_path.read_text(encoding="utf-8")
                plan = parse_plan(
                    text,
                    source=rec.plan_source,
                    max_items=self.config.executor.max_mission_items,
                    water_tolerance_m=self.config.executor.water_tolerance_m,
                )
            except (OSError, PlanRejected) as err:
                log.warning("cannot re-attach: persisted plan unusable: %s", err)
                return False
            if plan.sha256 != rec.plan_sha256:
                log.warning("cannot re-attach: persisted plan does not match the record")
                return False
            self.plan, self.record = plan, rec
            self._leg_epochs = [(0, rec.leg)]
            try:
                await self.link.mission_current.next(lambda _: True, 5.0, "MISSION_CURRENT")
            except VehicleError:
                pass
            on_vehicle = await self._vehicle_has_plan()
            if rec.state in ("loaded", "ready"):
                self._apply(attached(ExecState(rec.state), on_vehicle=on_vehicle, v=self._view()))
                await self._persist(force=True)
                self._emit(EventKind.REATTACHED,
                           f"re-attached: plan {'on' if on_vehicle else 'not on'} the vehicle",
                           state=self.state.value)
                return True
            # A run in progress: announce the re-attach first (it re-opens the run's log),
            # then whatever happened while no daemon ran (complete, interrupted, ...).
            was = ExecState(rec.state)
            mc = self.link.mission_current.latest
            # Where the boat is now (it may have flown on while no daemon ran).
            at = (mc.seq - 1 + self._leg_bounds()[0] if on_vehicle and mc is not None and mc.seq >= 1
                  else rec.current_index)
            self._emit(
                EventKind.REATTACHED,
                f"re-attached to run {rec.run_id} at item {at} (was {was.value})",
                boundary="open",
                state=was.value,
                index=at,
                leg=rec.leg,
            )
            self._apply(attached(was, on_vehicle=on_vehicle, v=self._view()))
            await self._persist(force=True)
            return True
