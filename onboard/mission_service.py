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
import logging
import re
from collections import deque
from collections.abc import Awaitable, Callable
from pathlib import Path
from typing import Any

from onboard.config import Config, executor_settings
from onboard.errors import OnboardError
from onboard.executor import EventBus, ExecutorConfig, MissionEvent, MissionExecutor
from onboard.executor.state import atomic_write
from onboard.vehicle.link import LinkConfig, VehicleLink

log = logging.getLogger(__name__)

EVENT_HISTORY = 20


def link_config(cfg: Config) -> LinkConfig:
    rates = dict(LinkConfig(url=cfg.vehicle.url).rates_hz)
    rates["GLOBAL_POSITION_INT"] = cfg.vehicle.position_rate_hz
    return LinkConfig(url=cfg.vehicle.url, connect_timeout_s=cfg.vehicle.connect_timeout_s,
                      heartbeat_timeout_s=cfg.link.lost_after_s,
                      gcs_heartbeats=cfg.link.gcs_heartbeats, system_id=cfg.link.system_id,
                      rates_hz=rates)


class MissionService:
    """Owns the link and the executor; the daemon's commands go through it."""

    def __init__(self, cfg: Config, sensors_check: Callable[[], list[str]] | None = None,
                 telemetry: Callable[[VehicleLink], Awaitable[None]] | None = None) -> None:
        self.cfg = cfg
        self.exec_config = ExecutorConfig.from_mapping(cfg.executor, **executor_settings(cfg))
        self.events = EventBus()
        self.recent: deque[MissionEvent] = deque(maxlen=EVENT_HISTORY)
        self.events.add_callback(self.recent.append)
        self.link: VehicleLink | None = None
        self.executor: MissionExecutor | None = None
        self.ready = asyncio.Event()
        self.plans_dir = Path(cfg.data.dir) / "plans"
        self._sensors_check = sensors_check
        self._telemetry = telemetry

    async def run(self) -> None:
        """The ``vehicle`` task."""
        link = VehicleLink(link_config(self.cfg))
        self.link = link
        executor: MissionExecutor | None = None
        try:
            await link.connect()
            log.info("vehicle link up on %s", self.cfg.vehicle.url)
            executor = MissionExecutor(link, self.exec_config, events=self.events,
                                       sensors_check=self._sensors_check)
            self.executor = executor
            executor.start_supervision()
            if await executor.attach():
                log.info("re-attached to the mission in progress: %s", executor.state.value)
            self.ready.set()
            if self._telemetry is not None:
                await self._telemetry(link)  # returns only by failing: then we restart
            else:
                await asyncio.Event().wait()
        finally:
            self.ready.clear()
            self.executor = None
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

    def _store_plan(self, plan: Any, name: str) -> Path:
        """Keep the operator's plan on the boat (atomically) for the executor to load."""
        if not isinstance(plan, dict):
            from onboard.errors import CommandError
            raise CommandError(f"{name}: the plan is not a JSON object")
        import json
        safe = re.sub(r"[^A-Za-z0-9_.-]", "_", Path(name).name)[:100] or "plan.plan"
        path = self.plans_dir / safe
        atomic_write(path, json.dumps(plan).encode("utf-8"))
        return path

    async def load(self, plan: Any, name: str) -> dict[str, Any]:
        executor = self._require("mission load")
        path = await asyncio.to_thread(self._store_plan, plan, name)
        loaded = await executor.load(path)
        return {"message": f"loaded {name}: {len(loaded.items)} items, "
                           f"{len(loaded.lines)} lines, {loaded.total_length_m:.0f} m; "
                           f"state {executor.state.value}",
                "state": executor.state.value}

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
            from onboard.errors import CommandError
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
            return {"connected": False}
        hb, gps, bat, pos = (link.heartbeat.latest, link.gps.latest, link.battery.latest,
                             link.position.latest)
        fix_names = {0: "none", 1: "no fix", 2: "2D", 3: "3D", 4: "DGPS", 5: "RTK float",
                     6: "RTK fixed"}
        return {
            "connected": link.connected,
            "url": self.cfg.vehicle.url,
            "mode": hb.mode if hb else None,
            "armed": hb.armed if hb else None,
            "fix": {"type": fix_names.get(gps.fix_type, str(gps.fix_type)),
                    "satellites": gps.satellites, "hdop": gps.hdop} if gps else {},
            "battery": {"voltage_v": bat.voltage_v, "remaining_pct": bat.remaining_pct}
            if bat else {},
            "position": {"lat": pos.lat_deg, "lon": pos.lon_deg,
                         "sog_mps": round(pos.sog_mps, 2)} if pos else None,
            # "ready to start", or the autopilot's own reason it is not (EKF, PreArm text).
            "readiness": link.readiness().to_dict(),
        }
