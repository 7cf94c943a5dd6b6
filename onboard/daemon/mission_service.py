"""The vehicle side of the daemon: the MAVSDK link and the mission executor.

One supervised task (``vehicle``) connects the link — if the autopilot is not
there yet, the connect times out and the supervisor tries again with backoff —
then creates the executor on it, re-attaches to a mission a previous daemon left
in progress, and lives as long as the link. The link reconnects by itself after
a loss; the task only restarts if something in it fails.

Stopping sends nothing to the vehicle: the executor persists its progress and the
link is closed, so a boat in AUTO keeps surveying.
"""

from __future__ import annotations

import asyncio
import json
import logging
import re
import time
from collections import deque
from collections.abc import Awaitable, Callable
from pathlib import Path
from typing import Any

from drivers.shared.fileio import OutputError, atomic_write
from missions.plans.planfile import plan_sha256
from onboard.common.config import Config, vehicle_link_config
from onboard.common.errors import CommandError, OnboardError
from onboard.executor import EventBus, MissionEvent, MissionExecutor
from onboard.executor.plan import parse_plan
from onboard.vehicle.link import VehicleLink

log = logging.getLogger(__name__)

EVENT_HISTORY = 20


class MissionService:
    """Owns the link and the executor; the daemon's commands go through it."""

    def __init__(self, cfg: Config, sensors_check: Callable[[], list[str]] | None = None,
                 telemetry: Callable[[VehicleLink], Awaitable[None]] | None = None) -> None:
        self.cfg = cfg
        self.events = EventBus()
        self.recent: deque[MissionEvent] = deque(maxlen=EVENT_HISTORY)
        self.events.add_callback(self.recent.append)
        self.link: VehicleLink | None = None
        self.last_link: dict[str, Any] | None = None
        self.executor: MissionExecutor | None = None
        self.ready = asyncio.Event()
        self.plans_dir = Path(cfg.data.dir) / "plans"
        self._sensors_check = sensors_check
        self._telemetry = telemetry

    async def run(self) -> None:
        """The ``vehicle`` task."""
        link = VehicleLink(vehicle_link_config(self.cfg))
        self.link = link
        executor: MissionExecutor | None = None
        try:
            await link.connect()
            log.info("vehicle link up on %s", self.cfg.vehicle.url)
            executor = MissionExecutor(link, self.cfg, events=self.events,
                                       sensors_check=self._sensors_check)
            self.executor = executor
            executor.start_supervision()
            if await executor.attach():
                log.info("re-attached to the mission in progress: %s", executor.state.value)
            self.ready.set()
            # Lives until the telemetry feed or one of the executor's follower tasks dies:
            # then the supervisor restarts the vehicle task (a health failure, not a log line).
            loop = asyncio.get_running_loop()
            watch: list[asyncio.Future[Any]] = [
                loop.create_task(executor.failed.wait(), name="vehicle:executor-health")]
            if self._telemetry is not None:
                watch.append(asyncio.ensure_future(self._telemetry(link)))
            try:
                done, _ = await asyncio.wait(watch, return_when=asyncio.FIRST_COMPLETED)
                for t in done:
                    t.result()  # the telemetry feed's exception
                raise OnboardError(executor.failure or "the telemetry feed ended")
            finally:
                for t in watch:
                    t.cancel()
                await asyncio.wait(watch)
        finally:
            self.ready.clear()
            self.executor = None
            self.last_link = link.link_status()
            self.link = None  # `status` must not report a closed link as connected
            if executor is not None:
                await asyncio.shield(executor.close())
            await asyncio.shield(link.close())

    # ------------------------------------------------------------------ commands

    @property
    def plan_text(self) -> str | None:
        ex = self.executor
        return ex.plan.text if ex is not None and ex.plan is not None else None

    def _require(self, what: str) -> MissionExecutor:
        if self.executor is None:
            raise OnboardError(f"{what}: no link to the autopilot on {self.cfg.vehicle.url} yet")
        return self.executor

    def _store_plan(self, plan: Any, name: str) -> tuple[Path, bytes | None]:
        """Validate the operator's plan, then keep it on the boat (atomically).

        Nothing is stored for a plan that fails validation (rejected uploads must not
        pile up, nor fill the disk). Returns the path and what it held before (None if
        it did not exist), so a load the executor then refuses can be undone.
        """
        if not isinstance(plan, dict):
            raise CommandError(f"{name}: the plan is not a JSON object")
        text = json.dumps(plan)
        parse_plan(text, source=name, max_items=self.cfg.executor.max_mission_items,
                   water_tolerance_m=self.cfg.executor.water_tolerance_m)
        safe = re.sub(r"[^A-Za-z0-9_.-]", "_", Path(name).name)[:100] or "plan.plan"
        path = self.plans_dir / safe
        try:
            previous = path.read_bytes() if path.is_file() else None
            atomic_write(path, text.encode("utf-8"), make_dirs=True)
        except OutputError as err:
            raise OnboardError(f"cannot store the plan: {err}") from err
        except OSError as err:  # reading the previous plan
            raise OnboardError(f"cannot store the plan as {path}: "
                               f"{err.strerror or err}") from err
        return path, previous

    def _unstore_plan(self, path: Path, previous: bytes | None) -> None:
        try:
            if previous is None:
                path.unlink(missing_ok=True)
            else:
                atomic_write(path, previous)
        except (OSError, OutputError) as err:
            log.warning("could not undo storing %s: %s", path, err)

    async def load(self, plan: Any, name: str) -> dict[str, Any]:
        executor = self._require("mission load")
        path, previous = await asyncio.to_thread(self._store_plan, plan, name)
        try:
            try:
                loaded = await executor.load(path)
            except BaseException:
                # Refused (a mission in progress, ...): the file the executor flies from
                # stays as it was. A plan that did load (then failed to upload) is kept.
                current = executor.plan
                if current is None or current.source != str(path) or \
                        current.sha256 != plan_sha256(json.dumps(plan)):
                    await asyncio.shield(asyncio.to_thread(self._unstore_plan, path, previous))
                raise
        except OSError as err:  # the executor's own copy of the plan (a full disk)
            raise OnboardError(f"{name}: cannot load: {err.strerror or err}") from err
        warnings = [w.replace(str(path), name) for w in loaded.warnings]
        for warning in warnings:
            log.warning("mission load: %s", warning)
        return {"message": f"loaded {name}: {len(loaded.items)} items, "
                           f"{len(loaded.lines)} lines, {loaded.total_length_m:.0f} m; "
                           f"state {executor.state.value}",
                "state": executor.state.value,
                "warnings": warnings}

    async def action(self, action: str) -> dict[str, Any]:
        executor = self._require(f"mission {action}")
        if action == "start":
            await executor.start()
        elif action == "pause":
            await executor.pause()
        elif action == "resume":
            rp = await executor.resume()
            if rp is not None:
                return {"message": f"resumed from item {rp.index}: {rp.reason}",
                        "state": executor.state.value}
        elif action == "abort":
            await executor.abort()
        else:
            raise CommandError(f"unknown mission action {action!r}")
        return {"message": f"mission {action}: {executor.state.value}",
                "state": executor.state.value}

    # ------------------------------------------------------------------ status

    def mission_status(self) -> dict[str, Any]:
        ex = self.executor
        if ex is None:
            return {"state": "no link"}
        st = ex.status().to_dict()
        total = st.get("total_items") or 0
        done = st.get("distance_done_m") or 0.0
        left = st.get("distance_left_m") or 0.0
        st["progress"] = done / (done + left) if done + left > 0 else 0.0
        st["items"] = total
        st["current_item"] = (st.get("current_index") or 0) + 1 if total else 0
        st["name"] = Path(st["plan"]).name if st.get("plan") else None
        plan = ex.plan
        if plan is not None and st.get("line") is not None:
            st["line"] = {"id": st["line"], "index": int(st["line"]) + 1,
                          "count": len(plan.lines), "role": st.get("role")}
        elif plan is not None:
            st["line"] = {"id": None, "index": 0, "count": len(plan.lines),
                          "role": st.get("role")}
        st["events"] = [{"kind": e.kind.value, "message": e.message} for e in
                        list(self.recent)[-5:]]
        return st

    def vehicle_status(self) -> dict[str, Any]:
        link = self.link
        if link is None:
            # Between attempts (a link that never came up is retried): what it last saw.
            return {"connected": False, "url": self.cfg.vehicle.url,
                    **({"link": self.last_link} if self.last_link else {})}
        self.last_link = link.link_status()
        hb, gps, bat, pos = (link.heartbeat.latest, link.gps.latest, link.battery.latest,
                             link.position.latest)
        fix_names = {0: "none", 1: "no fix", 2: "2D", 3: "3D", 4: "DGPS", 5: "RTK float",
                     6: "RTK fixed"}
        # A lost link's last heartbeat is history, not the vehicle's state: say so.
        live = link.connected and hb is not None
        return {
            "connected": link.connected,
            "url": self.cfg.vehicle.url,
            "mode": hb.mode if live and hb else None,
            "armed": hb.armed if live and hb else None,
            "last_seen": {"mode": hb.mode, "armed": hb.armed,
                          "age_s": round((time.monotonic_ns() - hb.t_mono_ns) / 1e9, 1)}
            if hb else None,
            "fix": {"type": fix_names.get(gps.fix_type, str(gps.fix_type)),
                    "satellites": gps.satellites, "hdop": gps.hdop} if gps else {},
            "battery": {"voltage_v": bat.voltage_v, "remaining_pct": bat.remaining_pct}
            if bat else {},
            "position": {"lat": pos.lat_deg, "lon": pos.lon_deg,
                         "sog_mps": round(pos.sog_mps, 2)} if pos else None,
            # "ready to start" exactly when `mission start` would go (the executor's one
            # decision: plan uploaded, autopilot ready, fix, home, battery, disk, required
            # sensors), else why not.
            "readiness": (self.executor.readiness() if self.executor is not None
                          else link.readiness()).to_dict(),
            # "up", or what is wrong with the link by name (uart-gone, uart-silent, ...).
            "link": self.last_link,
        }
