"""A deterministic rig: the executor's vehicle link, in-process, on a simulated clock.

:class:`InProcLink` implements :class:`onboard.executor.link.ExecutorLink` over the
simulator of :mod:`support.inproc` (the same autopilot model the subprocess
simulator runs), talking real MAVLink messages (packed and parsed by pymavlink) but
with no sockets and no MAVSDK: a fake of the link layer, because MAVSDK needs a
real socket and a real clock. Time is the simulator's: it moves only while
:meth:`InProcLink.running` drives it, as fast as the CPU allows, and every
deadline of the link (command acks, mission transfers, heartbeats) is in
simulated seconds. A daemon "killed" here is an executor dropped without a word
to the vehicle, as SIGTERM does; the boat flies on while the test advances time.
"""

from __future__ import annotations

import asyncio
import contextlib
import time
from collections.abc import AsyncIterator, Callable, Sequence
from pathlib import Path
from typing import Any

from pymavlink.dialects.v20 import ardupilotmega as mavlink
from support.inproc import InProcessSim

from onboard.sim.runner import SimConfig
from onboard.vehicle import telemetry as tm
from onboard.vehicle.broadcast import Broadcast
from onboard.vehicle.commands import RawItem
from onboard.vehicle.errors import CommandRejected, LinkTimeout, MissionTransferError
from onboard.vehicle.link import LinkState
from onboard.vehicle.modes import RoverMode
from onboard.vehicle.readiness import Readiness, assess

STEP_S = 0.05
#: MAVLink message -> (the link's broadcast, its decoder), as VehicleLink publishes them.
_STREAMS: dict[str, tuple[str, Callable[[dict[str, Any], int], Any]]] = {
    "HEARTBEAT": ("heartbeat", tm.decode_heartbeat),
    "GLOBAL_POSITION_INT": ("position", tm.decode_position),
    "GPS_RAW_INT": ("gps", tm.decode_gps),
    "SYS_STATUS": ("battery", tm.decode_battery),
    "MISSION_CURRENT": ("mission_current", tm.decode_mission_current),
    "MISSION_ITEM_REACHED": ("item_reached", tm.decode_item_reached),
    "HOME_POSITION": ("home", tm.decode_home),
    "SYSTEM_TIME": ("system_time", tm.decode_system_time),
    "STATUSTEXT": ("statustext", tm.decode_statustext),
    "EKF_STATUS_REPORT": ("ekf", tm.decode_ekf_status),
}


class InProcLink:
    """The vehicle, for the executor, with no sockets: see the module docstring."""

    def __init__(self, sim: InProcessSim, heartbeat_timeout_s: float = 3.0) -> None:
        self.sim = sim
        self.gcs = sim.gcs()
        self.heartbeat_timeout_s = heartbeat_timeout_s
        self.broadcasts: dict[str, Broadcast[Any]] = {}
        for attr, _ in _STREAMS.values():
            self.broadcasts[attr] = Broadcast(attr)
            setattr(self, attr, self.broadcasts[attr])
        self.link_state: Broadcast[LinkState] = Broadcast("link_state")
        self.reboots = 0
        self.uploads = 0  # missions uploaded through this link
        self._health: tm.Health | None = None
        self._prearm_text: tm.StatusText | None = None
        self._connected = False
        self._last_hb_t = -1e9
        self._last_boot_ms: int | None = None
        self._read = 0
        self._mission_inbox: list[Any] = []
        self._acks: list[Any] = []

    # -- the clock ---------------------------------------------------------------------

    def now(self) -> float:
        """Simulated seconds: the executor's clock in this rig."""
        return self.sim.clock.t

    def _ns(self) -> int:
        # Receipt times are the computer's monotonic clock, as on the boat (the recorder
        # orders and synchronises by it); only the executor's decisions run on sim time.
        return time.monotonic_ns()

    def step(self, dt: float = STEP_S) -> None:
        self.sim.run_until(self.sim.clock.t + dt)
        self._pump()

    @contextlib.asynccontextmanager
    async def running(self) -> AsyncIterator[InProcLink]:
        """Drive simulated time in the background, yielding to the loop at every step."""
        async def drive() -> None:
            while True:
                self.step()
                for _ in range(3):
                    await asyncio.sleep(0)

        task = asyncio.get_running_loop().create_task(drive(), name="inproc-clock")
        try:
            yield self
        finally:
            task.cancel()
            with contextlib.suppress(asyncio.CancelledError):
                await task

    async def until(self, pred: Callable[[], bool], within_s: float, what: str) -> None:
        """Wait (in simulated time; the clock must be running) until ``pred()`` holds."""
        deadline = self.now() + within_s
        while not pred():
            if self.now() > deadline:
                raise LinkTimeout(f"timeout waiting for {what} after {within_s:g} simulated s")
            await asyncio.sleep(0)

    # -- receive -----------------------------------------------------------------------

    def _pump(self) -> None:
        inbox = self.gcs.inbox
        while self._read < len(inbox):
            _, msg = inbox[self._read]
            self._read += 1
            name = msg.get_type()
            if name == "COMMAND_ACK":
                self._acks.append(msg)
                continue
            if name.startswith("MISSION_") and name not in ("MISSION_CURRENT", "MISSION_ITEM_REACHED"):
                self._mission_inbox.append(msg)
                continue
            if name not in _STREAMS:
                continue
            attr, fn = _STREAMS[name]
            fields = msg.to_dict()
            if name == "HEARTBEAT":
                self._last_hb_t = self.now()
                if not self._connected:
                    self._connected = True
                    self.link_state.publish(LinkState(self._ns(), True, "heartbeat received"))
            elif name == "GLOBAL_POSITION_INT":
                boot = int(fields["time_boot_ms"])
                if self._last_boot_ms is not None and boot + 2000 < self._last_boot_ms:
                    self.reboots += 1
                self._last_boot_ms = boot
            if name == "STATUSTEXT" and isinstance(fields.get("text"), bytes):
                fields["text"] = fields["text"].decode(errors="replace")
            if name == "SYS_STATUS":
                self._health = tm.decode_health(fields, self._ns())
            sample = fn(fields, self._ns())
            if name == "STATUSTEXT" and sample.text.startswith(("PreArm:", "Arm:")):
                self._prearm_text = sample
            self.broadcasts[attr].publish(sample)
        if self._connected and self.now() - self._last_hb_t > self.heartbeat_timeout_s:
            self._connected = False
            self.link_state.publish(
                LinkState(self._ns(), False, f"no heartbeat for {self.heartbeat_timeout_s:g} s"))

    @property
    def connected(self) -> bool:
        return self._connected

    # -- commands ----------------------------------------------------------------------

    async def _command(self, command: int, *params: float, what: str, timeout_s: float = 5.0) -> None:
        p = [*params, *[0.0] * (7 - len(params))]
        self._acks.clear()
        self.gcs.send_to_vehicle(mavlink.MAVLink_command_long_message(1, 1, command, 0, *p))
        await self.until(lambda: any(a.command == command for a in self._acks), timeout_s,
                         f"COMMAND_ACK to {what}")
        ack = next(a for a in self._acks if a.command == command)
        if ack.result != 0:
            raise CommandRejected(f"autopilot refused {what}: result {ack.result}", ack.result)

    async def set_mode(self, mode: RoverMode, *, confirm_timeout_s: float = 5.0) -> None:
        await self._command(mavlink.MAV_CMD_DO_SET_MODE, 1, int(mode), what=f"set mode {mode.name}")
        await self.until(lambda: (hb := self.heartbeat.latest) is not None
                         and hb.custom_mode == int(mode), confirm_timeout_s, f"mode {mode.name}")

    async def arm(self, *, force: bool = False, confirm_timeout_s: float = 5.0) -> None:
        await self._command(mavlink.MAV_CMD_COMPONENT_ARM_DISARM, 1, 21196 if force else 0, what="arm")
        await self.until(lambda: (hb := self.heartbeat.latest) is not None and hb.armed,
                         confirm_timeout_s, "armed in HEARTBEAT")

    async def disarm(self, *, confirm_timeout_s: float = 5.0) -> None:
        await self._command(mavlink.MAV_CMD_COMPONENT_ARM_DISARM, 0, what="disarm")
        await self.until(lambda: (hb := self.heartbeat.latest) is not None and not hb.armed,
                         confirm_timeout_s, "disarmed in HEARTBEAT")

    def readiness(self) -> Readiness:
        """As VehicleLink.readiness: the same verdict from the same messages."""
        return assess(connected=self._connected, ekf=self.broadcasts["ekf"].latest,
                      health=self._health, prearm_text=self._prearm_text, now_mono_ns=self._ns())

    def link_status(self) -> dict[str, Any]:
        """As VehicleLink.link_status: the link's named state (no UART relay in process)."""
        ls = self.link_state.latest
        if self._connected:
            return {"state": "up", "detail": "heartbeat received", "since_mono_ns": None}
        if ls is not None:
            return {"state": ls.state or "down", "detail": ls.reason, "since_mono_ns": ls.t_mono_ns}
        return {"state": "connecting", "detail": "in-process link", "since_mono_ns": None}

    async def wait_ready(self, timeout_s: float) -> Readiness:
        try:
            await self.until(lambda: self.readiness().ready, timeout_s, "the autopilot ready")
        except LinkTimeout:
            pass
        return self.readiness()

    async def set_current_item(self, seq: int, *, confirm_timeout_s: float = 5.0) -> None:
        await self._command(mavlink.MAV_CMD_DO_SET_MISSION_CURRENT, seq, what=f"set current {seq}")
        await self.until(lambda: (mc := self.mission_current.latest) is not None and mc.seq == seq,
                         confirm_timeout_s, f"MISSION_CURRENT seq {seq}")

    # -- missions ----------------------------------------------------------------------

    async def _mission_msg(self, types: tuple[str, ...], timeout_s: float, what: str) -> Any:
        await self.until(lambda: any(m.get_type() in types for m in self._mission_inbox),
                         timeout_s, what)
        for i, m in enumerate(self._mission_inbox):
            if m.get_type() in types:
                del self._mission_inbox[: i + 1]
                return m
        raise AssertionError("unreachable")

    async def upload_mission(self, items: Sequence[RawItem], *, timeout_s: float | None = None,
                             mission_type: int = 0) -> None:
        self._mission_inbox.clear()
        self.gcs.send_to_vehicle(mavlink.MAVLink_mission_count_message(1, 1, len(items), mission_type))
        try:
            while True:
                m = await self._mission_msg(("MISSION_REQUEST", "MISSION_REQUEST_INT", "MISSION_ACK"),
                                            timeout_s or 5.0, "the next mission request")
                if m.get_type() == "MISSION_ACK":
                    if m.type != mavlink.MAV_MISSION_ACCEPTED:
                        raise MissionTransferError(f"mission upload refused: MISSION_ACK {m.type}")
                    break
                it = items[m.seq]
                self.gcs.send_to_vehicle(mavlink.MAVLink_mission_item_int_message(
                    1, 1, it.seq, it.frame, it.command, it.current, it.autocontinue, it.param1,
                    it.param2, it.param3, it.param4, it.x, it.y, it.z, mission_type))
        except LinkTimeout as err:
            raise MissionTransferError(f"mission upload of {len(items)} items: {err}") from err
        if mission_type == 0:
            self.uploads += 1

    async def upload_geofence(self, items: Sequence[RawItem]) -> None:
        await self.upload_mission(items, mission_type=mavlink.MAV_MISSION_TYPE_FENCE)

    async def download_mission(self) -> list[RawItem]:
        self._mission_inbox.clear()
        self.gcs.send_to_vehicle(mavlink.MAVLink_mission_request_list_message(1, 1, 0))
        try:
            count = await self._mission_msg(("MISSION_COUNT",), 5.0, "MISSION_COUNT")
            out: list[RawItem] = []
            for seq in range(count.count):
                self.gcs.send_to_vehicle(mavlink.MAVLink_mission_request_int_message(1, 1, seq, 0))
                m = await self._mission_msg(("MISSION_ITEM_INT",), 5.0, f"mission item {seq}")
                out.append(RawItem(m.seq, m.frame, m.command, m.current, m.autocontinue, m.param1,
                                   m.param2, m.param3, m.param4, m.x, m.y, m.z, m.mission_type))
        except LinkTimeout as err:
            raise MissionTransferError(f"mission download: {err}") from err
        self.gcs.send_to_vehicle(mavlink.MAVLink_mission_ack_message(1, 1, 0, 0))
        return out

    # -- what the test does to the boat ------------------------------------------------

    def inject(self, fault: str, arg: float | None = None) -> None:
        """A simulator fault (``reboot``, ``link_drop``, ``mode_manual``...), now."""
        self.sim.sim.inject(fault, arg)

    def disarm_by_operator(self) -> None:
        self.sim.vehicle.disarm()


def make_sim(map_path: Path, home_lonlat: tuple[float, float], **kw: Any) -> InProcessSim:
    return InProcessSim(SimConfig(map_path=str(map_path), home=home_lonlat, listen=[], **kw))
