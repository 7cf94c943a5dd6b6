"""Mission transfers: the plan (or one leg of it) up, read back and compared, with
deadlines from the size and retries.
"""

from __future__ import annotations

import asyncio
import logging
import time
from collections.abc import Awaitable, Callable, Sequence
from typing import Any, TypeVar

from onboard.common.config import ExecutorSection
from onboard.executor.errors import UploadFailed
from onboard.executor.events import EventKind
from onboard.executor.machine import Decision
from onboard.executor.persistence import Persisting
from onboard.executor.upload import (
    compare_missions,
    fence_items,
    mission_items,
    refusal,
    refusal_hint,
)
from onboard.vehicle.errors import LinkTimeout, MissionTransferError, VehicleError

log = logging.getLogger(__name__)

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


class Transfers(Persisting):
    """Uploads and reads back the plan's missions and its geofence."""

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

    async def _upload(self, d: Decision) -> None:
        """The upload command's work (``d`` its decision): ready once the plan is up and
        read back identical; loaded if not."""
        try:
            await self._upload_plan()
        except UploadFailed:
            assert self.record is not None
            self.record.uploaded = False
            self._set_state(d.failed())
            await self._persist(force=True)
            raise
        self._set_state(d.done())
        await self._persist(force=True)

    async def _upload_plan(self) -> None:
        """Upload the plan's first leg (and the geofence), verified; progress starts over."""
        plan, rec = self.plan, self.record
        assert plan is not None and rec is not None
        try:
            await self._upload_leg(0, fence=True)
        except VehicleError as err:
            rec.uploaded = False
            raise UploadFailed(f"upload of {plan.source} failed: {err}") from err
        rec.uploaded = True
        rec.current_index, rec.reached_index, rec.along_m, rec.resume_index = None, -1, 0.0, None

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
