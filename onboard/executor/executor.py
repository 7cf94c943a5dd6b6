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

The decisions are the pure state machine of :mod:`onboard.executor.machine` (its
table is there and in docs/executor.md); this class does the I/O and applies them.
Every event carries the run's id; ``start`` and a re-attach to a run in progress
open the run (``boundary="open"``), ``complete`` and ``abort`` close it.
"""

from __future__ import annotations

import asyncio
import functools
import inspect
import logging
import secrets
import shutil
import time
from collections.abc import Awaitable, Callable, Sequence
from dataclasses import asdict, dataclass
from pathlib import Path
from typing import Any, TypeVar

from missions.plans.planfile import Plan
from onboard.common.config import Config, ExecutorSection
from onboard.common.repeats import RepeatLimiter, counted
from onboard.executor.errors import (
    CommandRefused,
    ExecutorError,
    PlanRejected,
    PreflightFailed,
    UploadFailed,
)
from onboard.executor.events import Boundary, EventBus, EventKind, make_event
from onboard.executor.link import ExecutorLink
from onboard.executor.machine import (
    ACTIVE,
    FOLLOWING,
    Decision,
    ExecState,
    VehicleView,
    on_heartbeat,
    on_mission_current,
    reconcile,
)
from onboard.executor.plan import load_plan, parse_plan
from onboard.executor.progress import (
    Progress,
    ResumePoint,
    along_path_latlon,
    compute_progress,
    resume_point,
)
from onboard.executor.state import MissionRecord, StateStore
from onboard.executor.upload import (
    compare_missions,
    fence_items,
    mission_items,
    refusal,
    refusal_hint,
)
from onboard.vehicle import telemetry as tm
from onboard.vehicle.broadcast import Broadcast
from onboard.vehicle.errors import CommandRejected, LinkTimeout, MissionTransferError, VehicleError
from onboard.vehicle.modes import RoverMode, mode_name
from onboard.vehicle.readiness import READY, Readiness

log = logging.getLogger(__name__)

STATUSTEXT_WINDOW_S = 10.0
#: MISSION_CURRENT may say "complete" while the item follower still has the last
#: MISSION_ITEM_REACHEDs queued (a busy machine: a dozen seen at 24 items a second).
#: The run waits up to this long for the last item, so that they and the last line's
#: ``line_finished`` land in the run's log, before ``complete`` closes it.
COMPLETE_GRACE_S = 10.0
# Mission transfers: a deadline from the size (an item is a request and an answer; a
# 57,600-baud radio needs ~10 ms, MAVSDK retransmits a lost one after ~0.5 s), and
# retries, so one slow transfer on a loaded computer is not a failed `mission load`.
# Three attempts were not enough once: a CI run (two cores, the real SITL in the next
# worker) saw three MAVSDK upload TIMEOUTs of a 22-item mission in a row.
TRANSFER_BASE_S = 15.0
TRANSFER_PER_ITEM_S = 0.25
TRANSFER_ATTEMPTS = 5
TRANSFER_RETRY_PAUSE_S = 1.0
T = TypeVar("T")


def mission_transfer_budget_s(n_items: int) -> float:
    """The longest one mission transfer may take, every retry included."""
    per_try = TRANSFER_BASE_S + TRANSFER_PER_ITEM_S * n_items
    pauses = TRANSFER_RETRY_PAUSE_S * sum(range(1, TRANSFER_ATTEMPTS))
    return TRANSFER_ATTEMPTS * per_try + pauses


def mission_load_budget_s(n_items: int) -> float:
    """The longest ``mission.load`` (or a resume that re-uploads) may take for ``n_items``
    plan items: upload and read-back of them and home, each at its deadline with every
    retry, and the plan's checks. A client waiting on the daemon waits this long."""
    return 2 * mission_transfer_budget_s(n_items + 1) + 30.0


def mission_reply_budget_s(command: str, n_items: int = 0) -> float:
    """How long a client waits for the daemon's answer to ``mission.COMMAND``: never
    less than the daemon may take. ``load`` uploads and reads back at most the plan's
    ``n_items`` (a long plan: its first leg); ``resume`` may re-upload a leg of up to the
    default capacity; ``start`` may wait for the operator to arm (120 s by default)."""
    if command == "load":
        return max(300.0, mission_load_budget_s(n_items))
    if command == "resume":
        return max(300.0, mission_load_budget_s(ExecutorSection().max_mission_items))
    return 300.0

# What a sensors check returns: the problems found (empty when all required sensors are alive).
SensorsCheck = Callable[[], Sequence[str] | Awaitable[Sequence[str]]]


@dataclass(frozen=True, slots=True)
class ExecutorStatus:
    """A snapshot for ``riverine status`` (``to_dict`` is JSON-ready)."""

    state: str
    plan: str | None
    plan_sha256: str | None
    run_id: str | None
    current_index: int | None
    current_seq: int | None
    role: str | None
    line: int | None
    items_reached: int
    total_items: int
    distance_done_m: float
    distance_left_m: float
    eta_s: float | None
    sog_mps: float | None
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


class MissionExecutor:
    """Flies one plan at a time on ``link``; see the module docstring."""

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

    # -- lifecycle -------------------------------------------------------------------

    async def __aenter__(self) -> MissionExecutor:
        self.start_supervision()
        return self

    async def __aexit__(self, *exc: object) -> None:
        await self.close()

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

    def _task_done(self, task: asyncio.Task[None]) -> None:
        self._tasks.discard(task)
        if not task.cancelled() and task.exception() is not None:
            err = task.exception()
            log.error("executor task %s died: %s: %s", task.get_name(), type(err).__name__, err)
            self.failure = f"executor task {task.get_name()} died: {type(err).__name__}: {err}"
            self.failed.set()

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

    # -- helpers ---------------------------------------------------------------------

    def _emit(self, kind: EventKind, message: str, *, boundary: Boundary | None = None,
              **data: Any) -> None:
        run_id = self.record.run_id if self.record is not None else None
        self.events.publish(make_event(kind, message, run_id=run_id, boundary=boundary, **data))

    def _set_state(self, state: ExecState) -> None:
        self.state = state
        if state != ExecState.RUNNING:
            self._complete_seen = None
        if self.record is not None:
            self.record.state = state.value

    def _refuse(self, command: str, why: str) -> CommandRefused:
        msg = f"{command} refused: {why} (state {self.state.value})"
        self._emit(EventKind.COMMAND_REFUSED, msg, command=command, state=self.state.value)
        return CommandRefused(msg)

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

    # -- load and upload -------------------------------------------------------------

    async def load(self, path: str | Path, *, upload: bool = True) -> Plan:
        """Validate a plan (nothing is sent if it fails), then upload and verify it."""
        async with self._lock:
            if self.state in (ExecState.STARTING, *ACTIVE):
                raise self._refuse("load", "a mission is in progress; abort it first")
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
            self._set_state(ExecState.LOADED)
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
                await self._upload()
            return plan

    async def upload(self) -> None:
        async with self._lock:
            if self.plan is None:
                raise self._refuse("upload", "no plan loaded")
            if self.state in (ExecState.STARTING, *ACTIVE):
                raise self._refuse("upload", "a mission is in progress; abort it first")
            await self._upload()

    async def _upload_leg(self, leg: int, *, fence: bool) -> None:
        """Upload (and verify) leg ``leg`` of the plan; the record names it as on the vehicle."""
        plan, rec = self.plan, self.record
        assert plan is not None and rec is not None
        self._set_leg(leg)
        items = mission_items(plan, leg)
        of = (f" (leg {leg + 1} of {len(plan.legs)}: items {plan.legs[leg].first_item}.."
              f"{plan.legs[leg].last_item})" if len(plan.legs) > 1 else "")
        t0 = time.monotonic()
        await self._transfer("mission upload", len(items), lambda: self.link.upload_mission(items))
        self.uploads += 1
        self._emit(
            EventKind.UPLOADED,
            f"uploaded {len(items)} items (home + {len(items) - 1}){of} in {time.monotonic() - t0:.1f} s",
            items=len(items),
            seconds=time.monotonic() - t0,
            leg=leg,
        )
        if self.config.executor.verify_upload:
            await self._verify(items)
        if fence and self.config.executor.upload_geofence:
            fitems = fence_items(plan)
            await self._transfer("geofence upload", len(fitems),
                                 lambda: self.link.upload_geofence(fitems))
            self._emit(EventKind.GEOFENCE_UPLOADED, f"uploaded geofence, {len(fitems)} vertices")

    async def _upload(self) -> None:
        plan, rec = self.plan, self.record
        assert plan is not None and rec is not None
        try:
            await self._upload_leg(0, fence=True)
        except VehicleError as err:
            self._set_state(ExecState.LOADED)
            rec.uploaded = False
            await self._persist(force=True)
            raise UploadFailed(f"upload of {plan.source} failed: {err}") from err
        rec.uploaded = True
        rec.current_index, rec.reached_index, rec.along_m, rec.resume_index = None, -1, 0.0, None
        self._set_state(ExecState.READY)
        await self._persist(force=True)

    async def _transfer(self, what: str, n_items: int, op: Callable[[], Awaitable[T]]) -> T:
        """A mission transfer with a deadline from its size, retried: a busy autopilot, a
        lossy radio or a loaded computer time out one transfer, rarely three."""
        timeout_s = TRANSFER_BASE_S + TRANSFER_PER_ITEM_S * n_items
        err: VehicleError | None = None
        for attempt in range(1, TRANSFER_ATTEMPTS + 1):
            try:
                async with asyncio.timeout(timeout_s):
                    return await op()
            except (MissionTransferError, LinkTimeout) as e:  # before TimeoutError: LinkTimeout is one
                err = e
                refused = refusal(e, autopilot_starting=self._autopilot_starting())
                if refused is not None:  # the same answer every time: not retried
                    raise MissionTransferError(
                        f"{what} of {n_items} items refused by the autopilot: {refused}"
                        f" (not retried); {refusal_hint(refused, n_items)}") from e
            except TimeoutError as e:
                err = MissionTransferError(f"{what} of {n_items} items: no answer within {timeout_s:.0f} s")
                err.__cause__ = e
            if attempt < TRANSFER_ATTEMPTS:
                log.warning("%s failed (attempt %d of %d), retrying: %s", what, attempt,
                            TRANSFER_ATTEMPTS, err)
                await asyncio.sleep(TRANSFER_RETRY_PAUSE_S * attempt)
        assert err is not None
        raise err

    def _autopilot_starting(self) -> bool:
        """Did the autopilot say its mission storage is not up yet, within the last minute?"""
        seen = getattr(self.link, "storage_not_ready_mono_ns", None)
        return isinstance(seen, int) and time.monotonic_ns() - seen < 60e9

    async def _verify(self, items: Sequence[Any]) -> None:
        got = await self._transfer("mission download", len(items), self.link.download_mission)
        problems = compare_missions(items, got)
        if problems:
            raise UploadFailed("read-back differs from the upload: " + "; ".join(problems))
        self._emit(EventKind.VERIFIED, f"read back {len(got)} items: identical")

    # -- start -----------------------------------------------------------------------

    async def preflight(self) -> list[str]:
        """The pre-start checks; returns the problems (empty = go)."""
        # Right after connecting some telemetry may not have arrived yet: wait a little
        # for it (and for a 3D fix) rather than refuse a start that would succeed.
        wait = self.config.executor.preflight_wait_s
        waits: list[tuple[Broadcast[Any], Callable[[Any], bool], str]] = [
            (self.link.gps, lambda g: g.has_3d_fix, "a 3D fix"),
            (self.link.home, lambda _: True, "home"),
            (self.link.battery, lambda _: True, "battery status"),
        ]
        for stream, pred, what in waits:
            if stream.latest is None or not pred(stream.latest):
                try:
                    await stream.next(pred, wait, what)
                except VehicleError:
                    pass
        ready: Readiness | None = None
        if self.link.connected:
            # The autopilot's own word (EKF position, pre-arm checks): a 3D fix is not enough.
            ready = await self.link.wait_ready(self.config.executor.ready_wait_s)
        sensors: list[str] = []
        if self.sensors_check is not None:
            res = self.sensors_check()
            if inspect.isawaitable(res):
                res = await res
            sensors = list(res)
        if self.plan is not None and self.record is not None:
            first, last, _ = self._leg_bounds()
            n = last - first + 1
            try:
                # MISSION_CURRENT arrives at ~2 Hz; the one before the upload may still be the latest.
                await self.link.mission_current.next(
                    lambda mc: mc.total is None or mc.total == n, 3.0, f"MISSION_CURRENT total {n}"
                )
            except VehicleError:
                pass  # said by start_problems below
        return self.start_problems(ready, sensors)

    def start_problems(self, autopilot: Readiness | None = None,
                       sensors: Sequence[str] | None = None) -> list[str]:
        """Why ``start`` would refuse now (empty: it would go), from what is known now.

        The one decision behind both ``mission start`` (through :meth:`preflight`,
        which first waits a little for telemetry) and the "ready to start" of
        ``riverine status``. ``autopilot``: the link's readiness (default: now);
        ``sensors``: the sensors check's problems (default: asked now, when it
        answers at once).
        """
        problems: list[str] = []
        gps, home, bat = self.link.gps.latest, self.link.home.latest, self.link.battery.latest
        if not self.link.connected:
            problems.append("no heartbeat from the autopilot")
        else:
            ready = autopilot if autopilot is not None else self.link.readiness()
            if not ready.ready:
                problems.append(f"autopilot not ready: {ready.reason}")
        if gps is None or not gps.has_3d_fix:
            problems.append(f"GPS: need a 3D fix, have fix type {gps.fix_type if gps else 'none'}")
        if home is None:
            problems.append("home position not set")
        if self.config.executor.min_battery_pct > 0:
            if bat is None or bat.remaining_pct is None:
                problems.append("battery: remaining charge unknown")
            elif bat.remaining_pct < self.config.executor.min_battery_pct:
                problems.append(
                    f"battery: {bat.remaining_pct:.0f} % < required {self.config.executor.min_battery_pct:.0f} %"
                )
        try:
            free_mb = shutil.disk_usage(self.data_dir).free / 1e6
        except OSError as err:
            problems.append(f"disk: cannot check {self.data_dir}: {err.strerror}")
        else:
            if free_mb < self.config.data.min_free_mb:
                problems.append(
                    f"disk: {free_mb:.0f} MB free in {self.data_dir} < required "
                    f"{self.config.data.min_free_mb:.0f} MB"
                )
        if sensors is None and self.sensors_check is not None:
            res = self.sensors_check()
            if inspect.isawaitable(res):  # cannot wait here: preflight asks it
                if inspect.iscoroutine(res):
                    res.close()
                res = []
            sensors = list(res)
        problems.extend(f"sensors: {p}" for p in sensors or ())
        if self.plan is not None and self.record is not None:
            first, last, _ = self._leg_bounds()
            n = last - first + 1
            mc = self.link.mission_current.latest
            if mc is None or not (mc.total is None or mc.total == n):
                problems.append(
                    f"autopilot mission has last seq {mc.total if mc else 'unknown'}, the plan needs {n}"
                )
        return problems

    def readiness(self) -> Readiness:
        """What ``riverine status`` shows: "ready to start" exactly when ``start`` would go
        (the state allows it and :meth:`start_problems` finds nothing)."""
        why = self._start_refusal()
        if why is not None:
            return Readiness(False, why)
        problems = self.start_problems()
        return Readiness(not problems, "; ".join(problems) or READY)

    def _start_refusal(self) -> str | None:
        if self.state == ExecState.READY:
            return None
        return {
            ExecState.IDLE: "no plan loaded",
            ExecState.LOADED: "the plan is not uploaded",
        }.get(self.state, "a mission is already in progress")

    async def start(self) -> None:
        """Pre-start checks, arm (or wait for the operator to arm), then AUTO from item 1."""
        async with self._lock:
            why = self._start_refusal()
            if why is not None:
                raise self._refuse("start", why)
            problems = await self.preflight()
            if problems:
                msg = "pre-start checks failed: " + "; ".join(problems)
                self._emit(EventKind.PREFLIGHT_FAILED, msg, problems=problems)
                raise PreflightFailed(msg)
            self._set_state(ExecState.STARTING)
            try:
                await self._arm_and_go(seq=1)
            except (VehicleError, ExecutorError):
                self._set_state(ExecState.READY)
                self._expected_mode = None
                raise
            rec = self.record
            assert rec is not None
            rec.current_index, rec.reached_index, rec.along_m = 0, -1, 0.0
            self._set_state(ExecState.RUNNING)
            self._emit(EventKind.STARTED, f"mission started, run {rec.run_id}", boundary="open")
            await self._persist(force=True)

    async def _arm_and_go(self, seq: int) -> None:
        """The start sequence: HOLD, arm, current item, AUTO — and never armed after a refusal.

        Order (decided on Rover SITL 4.7): HOLD before arming so nothing moves; the
        pre-start readiness check keeps AUTO from being refused for want of a position
        estimate; if any step after the daemon sent "arm" still fails, the daemon
        disarms what it armed before reporting the refusal.
        """
        self._reboots_seen = self.link.reboots
        hb = self._hb()
        armed_here = False
        if hb is None or not hb.armed:
            # After a reboot too: arm only once the autopilot says it can navigate.
            ready = await self.link.wait_ready(self.config.executor.ready_wait_s)
            if not ready.ready:
                raise PreflightFailed(f"autopilot not ready: {ready.reason}")
        try:
            if hb is None or not hb.armed:
                # Rover boots into MANUAL: be in HOLD before arming so nothing moves.
                await self._command_mode(RoverMode.HOLD)
                if self.config.mission.arming == "daemon":
                    armed_here = True
                    try:
                        await self.link.arm(confirm_timeout_s=self.config.executor.mode_command_timeout_s)
                    except CommandRejected:
                        armed_here = False  # refused: nothing armed
                        raise
                    self._emit(EventKind.ARMED, "armed by the daemon")
                else:
                    self._emit(EventKind.ARMED, "waiting for the operator to arm")
                    await self.link.heartbeat.next(
                        lambda h: h.armed, self.config.executor.operator_arm_timeout_s, "the operator to arm"
                    )
            await self.link.set_current_item(seq)
            await self._command_mode(RoverMode.AUTO)
        except (VehicleError, ExecutorError) as err:
            if armed_here:
                await self._disarm_after_refusal(err)
            raise

    async def _disarm_after_refusal(self, err: Exception) -> None:
        self._expected_mode = None
        try:
            await self.link.disarm(confirm_timeout_s=self.config.executor.mode_command_timeout_s)
        except VehicleError as derr:
            log.error("start refused (%s) and the disarm after it failed: %s", err, derr)
            self._emit(EventKind.COMMAND_REFUSED, f"start refused ({err}); disarm FAILED: {derr}", command="start")
            return
        log.warning("start refused (%s): disarmed what the daemon had armed", err)
        self._emit(EventKind.COMMAND_REFUSED, f"start refused ({err}); disarmed again", command="start")

    # -- pause, resume, abort --------------------------------------------------------

    async def pause(self) -> None:
        async with self._lock:
            if self.state != ExecState.RUNNING:
                raise self._refuse("pause", "the mission is not running")
            mode = RoverMode.LOITER if self.config.mission.pause == "loiter" else RoverMode.HOLD
            await self._command_mode(mode)
            self._set_state(ExecState.PAUSED)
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
            if self.state not in (ExecState.PAUSED, ExecState.OVERRIDDEN, ExecState.INTERRUPTED):
                raise self._refuse("resume", "nothing to resume")
            assert rec is not None and plan is not None
            hb = self._hb()
            if self.state == ExecState.PAUSED and hb is not None and hb.armed:
                await self._command_mode(RoverMode.AUTO)
                self._set_state(ExecState.RUNNING)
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
                    await self._upload()
            rec.resume_index = rp.index
            await self._arm_and_go(seq=rp.index - self._leg_bounds()[0] + 1)
            # Progress rewinds with the boat: the items from the resume point are flown again.
            rec.current_index = rp.index
            rec.reached_index = min(rec.reached_index, rp.index - 1)
            rec.along_m = float(plan.cum_m[rp.index - 1]) if rp.index > 0 else 0.0
            self._set_state(ExecState.RUNNING)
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

    # -- a plan longer than the autopilot holds: leg after leg -------------------------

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
                self._interrupt(f"leg {nxt + 1} of {n_legs} could not be started: {err}")
                await self._persist(force=True)
                return
            self._emit(
                EventKind.LEG,
                f"leg {nxt + 1} of {n_legs} started at item {lg.first_item} after {self._now() - t0:.1f} s",
                index=lg.first_item, leg=nxt, legs=n_legs, last_item=lg.last_item, phase="start",
                seconds=self._now() - t0,
            )
            await self._persist(force=True)

    async def abort(self) -> None:
        async with self._lock:
            if self.state not in (ExecState.STARTING, *ACTIVE):
                raise self._refuse("abort", "no mission in progress")
            mode = {"rtl": RoverMode.RTL, "hold": RoverMode.HOLD, "smart_rtl": RoverMode.SMART_RTL}[
                self.config.mission.abort
            ]
            await self._command_mode(mode)
            self._set_state(ExecState.ABORTED)
            self._expected_mode = None
            self._emit(EventKind.ABORTED, f"aborted: {mode.name}", boundary="close", mode=mode.name)
            await self._persist(force=True)

    async def _vehicle_has_plan(self) -> bool:
        """Whether the autopilot still holds our mission (download and compare)."""
        plan = self.plan
        assert plan is not None
        first, last, _ = self._leg_bounds()
        mc = self.link.mission_current.latest
        if mc is not None and mc.total is not None and mc.total != last - first + 1:
            return False
        if not self.config.executor.verify_on_attach:
            return mc is not None
        items = mission_items(plan, self.record.leg if self.record else 0)
        try:
            got = await self._transfer("mission download", len(items), self.link.download_mission)
        except VehicleError as err:
            log.warning("mission download for comparison failed: %s", err)
            return False
        return not compare_missions(items, got)

    # -- re-attach after a daemon restart --------------------------------------------

    async def attach(self) -> bool:
        """Re-attach to a mission this daemon left in progress; never re-uploads.

        Returns ``True`` if a persisted run was found and re-attached (in whatever
        state the vehicle is now: running, paused, overridden or interrupted).
        """
        async with self._lock:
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
                self._set_state(ExecState.READY if on_vehicle else ExecState.LOADED)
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
            if on_vehicle:
                self._reconcile(was)
            else:
                self._interrupt("the mission is no longer on the vehicle")
            await self._persist(force=True)
            return True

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
            self._complete()
        elif d.event == EventKind.INTERRUPTED:
            self._interrupt(d.why)
        elif d.event == EventKind.OVERRIDE:
            self._override(d.why)
        elif d.event == EventKind.LEG:
            self._set_state(d.state)
            self._begin_next_leg()
        else:
            self._set_state(d.state)
            if d.expected_mode is not None:
                self._expected_mode = RoverMode(d.expected_mode)
            if d.current_index is not None and rec is not None:
                rec.current_index = d.current_index

    # -- supervision -----------------------------------------------------------------

    def _override(self, why: str) -> None:
        self._set_state(ExecState.OVERRIDDEN)
        self._expected_mode = None
        hb = self._hb()
        self._emit(
            EventKind.OVERRIDE,
            f"operator override: {why}; standing down until resume",
            mode=mode_name(hb.custom_mode if hb else None),
        )

    def _interrupt(self, why: str) -> None:
        rec, plan = self.record, self.plan
        assert rec is not None and plan is not None
        self._set_state(ExecState.INTERRUPTED)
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

    def _complete(self) -> None:
        rec = self.record
        self._set_state(ExecState.COMPLETE)
        self._expected_mode = None
        if rec is not None and self.plan is not None:
            # reached_index is left alone: the last MISSION_ITEM_REACHED may still be on
            # its way (MISSION_CURRENT can say "complete" first) and is reported then.
            rec.current_index = None
            rec.along_m = self.plan.total_length_m
        self._emit(EventKind.COMPLETED, "mission complete", boundary="close")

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
            if idx == len(plan.items) - 1 and self.state == ExecState.RUNNING:
                self._complete()
            elif idx == last and not last_leg and leg == rec.leg and self.state == ExecState.RUNNING:
                self._begin_next_leg()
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

    # -- status ----------------------------------------------------------------------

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
            state=self.state.value,
            plan=plan.source if plan else None,
            plan_sha256=plan.sha256 if plan else None,
            run_id=rec.run_id if rec else None,
            current_index=p.current_index if p else None,
            current_seq=(p.current_index + 1) if p and p.current_index is not None else None,
            role=p.role if p else None,
            line=p.line if p else None,
            items_reached=p.items_reached if p else 0,
            total_items=p.total_items if p else 0,
            distance_done_m=p.distance_done_m if p else 0.0,
            distance_left_m=p.distance_left_m if p else 0.0,
            eta_s=p.eta_s if p else None,
            sog_mps=p.sog_mps if p else None,
            # A lost link's last heartbeat is not the vehicle's state now.
            mode=mode_name(hb.custom_mode if hb and self.link.connected else None),
            armed=hb.armed if hb and self.link.connected else None,
            link_connected=self.link.connected,
            resume_index=rec.resume_index if rec else None,
            last_event=hist[-1].message if hist else None,
            leg=rec.leg if rec and plan else None,
            legs=len(plan.legs) if plan else 0,
        )


def _newer(t_mono_ns: int, sample: tm.Heartbeat | tm.MissionCurrent) -> bool:
    return sample.t_mono_ns > t_mono_ns
