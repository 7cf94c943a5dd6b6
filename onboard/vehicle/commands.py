"""What the vehicle link sends: COMMAND_LONG (modes, arming, rates, the current item) and
mission transfers (``mission_raw``), over the link's one MAVSDK connection.

:class:`LinkCommands` is a part of :class:`~onboard.vehicle.link.VehicleLink`, which
opens the connection and keeps the streams these wait on.
"""

from __future__ import annotations

import asyncio
import json
import logging
import time
from collections.abc import Awaitable, Sequence
from dataclasses import dataclass
from typing import Any, Protocol, TypeVar

from onboard.vehicle import telemetry as tm
from onboard.vehicle.broadcast import Broadcast
from onboard.vehicle.errors import CommandRejected, LinkTimeout, MissionTransferError, NotConnected
from onboard.vehicle.modes import RoverMode

log = logging.getLogger("onboard.vehicle.link")

T = TypeVar("T")

MAV_CMD_DO_SET_MODE = 176
MAV_CMD_COMPONENT_ARM_DISARM = 400
MAV_CMD_SET_MESSAGE_INTERVAL = 511
MAV_CMD_REQUEST_MESSAGE = 512
MAV_CMD_DO_SET_MISSION_CURRENT = 224
MAV_MODE_FLAG_CUSTOM_MODE_ENABLED = 1
FORCE_ARM_MAGIC = 21196
MAV_RESULT = {
    0: "ACCEPTED",
    1: "TEMPORARILY_REJECTED",
    2: "DENIED",
    3: "UNSUPPORTED",
    4: "FAILED",
    5: "IN_PROGRESS",
    6: "CANCELLED",
}

# Message ids for SET_MESSAGE_INTERVAL.
MESSAGE_IDS = {
    "SYS_STATUS": 1,
    "GPS_RAW_INT": 24,
    "ATTITUDE": 30,
    "GLOBAL_POSITION_INT": 33,
    "MISSION_CURRENT": 42,
    "SYSTEM_TIME": 2,
    "HOME_POSITION": 242,
    "EKF_STATUS_REPORT": 193,
}
#: What ArduPilot says while its mission storage is not up yet (first moments after boot).
STORAGE_NOT_READY_TEXT = "Only 0 items are supported"


@dataclass(frozen=True, slots=True)
class RawItem:
    """A mission item exactly as MISSION_ITEM_INT carries it."""

    seq: int
    frame: int
    command: int
    current: int
    autocontinue: int
    param1: float
    param2: float
    param3: float
    param4: float
    x: int
    y: int
    z: float
    mission_type: int = 0


class _Settings(Protocol):
    """What the commands read of the link's configuration (a ``LinkConfig``)."""

    @property
    def url(self) -> str: ...
    @property
    def target_system(self) -> int: ...
    @property
    def target_component(self) -> int: ...
    @property
    def command_timeout_s(self) -> float: ...
    @property
    def rates_hz(self) -> dict[str, float]: ...
    @property
    def boot_upload_wait_s(self) -> float: ...


class LinkCommands:
    """Commands and mission transfers; the link (a subclass) connects and keeps the streams."""

    config: _Settings
    heartbeat: Broadcast[tm.Heartbeat]
    mission_current: Broadcast[tm.MissionCurrent]
    storage_not_ready_mono_ns: int | None
    _direct: Any
    _mission: Any
    _calls: set[asyncio.Future[Any]]

    async def _call(self, coro: Awaitable[T]) -> T:
        """Await one MAVSDK call; if the caller gives up, the call still runs to its end
        (it holds a thread) and close() waits for it."""
        fut = asyncio.ensure_future(coro)
        self._calls.add(fut)
        fut.add_done_callback(self._call_done)
        return await asyncio.shield(fut)

    def _call_done(self, fut: asyncio.Future[Any]) -> None:
        self._calls.discard(fut)
        if not fut.cancelled():
            fut.exception()  # retrieved: a caller that gave up has already been told

    # -- commands --------------------------------------------------------------------

    def _require(self) -> None:
        if self._direct is None:
            raise NotConnected(f"not connected to {self.config.url}")

    async def command_long(self, command: int, *params: float, what: str = "") -> None:
        """Send COMMAND_LONG and require MAV_RESULT_ACCEPTED."""
        from mavsdk.asyncio.plugins.mavlink_direct import MavlinkDirectError, MavlinkMessage

        self._require()
        c = self.config
        p = list(params) + [0.0] * (7 - len(params))
        fields = {
            "target_system": c.target_system,
            "target_component": c.target_component,
            "command": command,
            "confirmation": 0,
            **{f"param{i + 1}": float(p[i]) for i in range(7)},
        }
        msg = MavlinkMessage(
            message_name="COMMAND_LONG",
            target_system_id=c.target_system,
            target_component_id=c.target_component,
            fields_json=json.dumps(fields),
        )
        label = what or f"command {command}"
        try:
            async with asyncio.timeout(c.command_timeout_s):
                ack = await self._call(self._direct.send_command(msg))
        except TimeoutError as err:
            raise LinkTimeout(f"timeout waiting for COMMAND_ACK to {label} after {c.command_timeout_s:g} s") from err
        except MavlinkDirectError as err:
            raise LinkTimeout(f"no COMMAND_ACK to {label}: {err.result.name}") from err
        result = int(json.loads(ack.fields_json).get("result", -1))
        if result != 0:
            raise CommandRejected(
                f"autopilot refused {label}: {MAV_RESULT.get(result, result)}", result
            )

    async def set_mode(self, mode: RoverMode, *, confirm_timeout_s: float = 5.0) -> None:
        """DO_SET_MODE with the custom mode, then wait for the heartbeat to show it."""
        await self.command_long(
            MAV_CMD_DO_SET_MODE, MAV_MODE_FLAG_CUSTOM_MODE_ENABLED, int(mode), what=f"set mode {mode.name}"
        )
        await self.heartbeat.next(
            lambda hb: hb.custom_mode == int(mode), confirm_timeout_s, f"mode {mode.name} in HEARTBEAT"
        )

    async def arm(self, *, force: bool = False, confirm_timeout_s: float = 5.0) -> None:
        # Sent by hand: mavsdk 4.1's action.arm_force() sends a forced *disarm*.
        await self.command_long(
            MAV_CMD_COMPONENT_ARM_DISARM, 1.0, FORCE_ARM_MAGIC if force else 0.0, what="arm"
        )
        await self.heartbeat.next(lambda hb: hb.armed, confirm_timeout_s, "armed in HEARTBEAT")

    async def disarm(self, *, confirm_timeout_s: float = 5.0) -> None:
        await self.command_long(MAV_CMD_COMPONENT_ARM_DISARM, 0.0, what="disarm")
        await self.heartbeat.next(lambda hb: not hb.armed, confirm_timeout_s, "disarmed in HEARTBEAT")

    async def set_current_item(self, seq: int, *, confirm_timeout_s: float = 5.0) -> None:
        """Make ``seq`` the mission's current item (MAV_CMD_DO_SET_MISSION_CURRENT)."""
        await self.command_long(MAV_CMD_DO_SET_MISSION_CURRENT, float(seq), what=f"set current item {seq}")
        await self.mission_current.next(
            lambda mc: mc.seq == seq, confirm_timeout_s, f"MISSION_CURRENT seq {seq}"
        )

    async def request_rates(self) -> None:
        # The autopilot's readiness (and the recorder's trust in positions) needs its EKF status.
        rates = {"EKF_STATUS_REPORT": 1.0, **self.config.rates_hz}
        for name, hz in rates.items():
            mid = MESSAGE_IDS.get(name)
            if mid is None or hz <= 0:
                continue
            try:
                await self.command_long(
                    MAV_CMD_SET_MESSAGE_INTERVAL, mid, 1e6 / hz, what=f"set {name} rate {hz:g} Hz"
                )
            except (CommandRejected, LinkTimeout) as err:
                log.warning("%s", err)
        # ArduPilot sends HOME_POSITION when home is set and when asked: a link opened to an
        # autopilot that set its home long ago (a daemon restarted, a warm SITL) must ask.
        try:
            await self.command_long(MAV_CMD_REQUEST_MESSAGE, MESSAGE_IDS["HOME_POSITION"],
                                    what="request HOME_POSITION")
        except (CommandRejected, LinkTimeout) as err:
            log.debug("%s", err)  # no home yet (a booting autopilot): it sends it once set

    # -- missions --------------------------------------------------------------------

    async def upload_mission(self, items: Sequence[RawItem], *, timeout_s: float | None = None) -> None:
        from mavsdk.asyncio.plugins.mission_raw import MissionItem, MissionRawError

        self._require()
        mitems = [MissionItem(**_item_kwargs(it)) for it in items]
        boot_deadline = time.monotonic() + self.config.boot_upload_wait_s
        while True:
            try:
                if timeout_s is None:
                    await self._call(self._mission.upload_mission(mitems))
                else:
                    async with asyncio.timeout(timeout_s):
                        await self._call(self._mission.upload_mission(mitems))
                return
            except TimeoutError as err:
                raise MissionTransferError(f"mission upload of {len(items)} items timed out after {timeout_s:g} s") from err
            except MissionRawError as err:
                if not await self._storage_starting(err.result.name):
                    raise MissionTransferError(f"mission upload of {len(items)} items failed: {err.result.name}") from err
                if time.monotonic() >= boot_deadline:
                    raise MissionTransferError(
                        f"mission upload of {len(items)} items refused: the autopilot is still starting "
                        f"(it says {STORAGE_NOT_READY_TEXT!r}) after {self.config.boot_upload_wait_s:g} s; "
                        "try again when it has booted") from err
                log.info("autopilot still starting (%s); retrying the upload", STORAGE_NOT_READY_TEXT)
                await asyncio.sleep(1.0)

    async def _storage_starting(self, result: str) -> bool:
        """Was an upload refused because the autopilot's mission storage is not up yet?"""
        if result not in ("TOO_MANY_MISSION_ITEMS", "NO_SPACE"):
            return False
        await asyncio.sleep(0.3)  # the STATUSTEXT may come just after the MISSION_ACK
        seen = self.storage_not_ready_mono_ns
        return seen is not None and time.monotonic_ns() - seen < 5e9

    async def upload_geofence(self, items: Sequence[RawItem]) -> None:
        from mavsdk.asyncio.plugins.mission_raw import MissionItem, MissionRawError

        self._require()
        try:
            await self._call(self._mission.upload_geofence([MissionItem(**_item_kwargs(it)) for it in items]))
        except MissionRawError as err:
            raise MissionTransferError(f"geofence upload of {len(items)} items failed: {err.result.name}") from err

    async def download_mission(self) -> list[RawItem]:
        from mavsdk.asyncio.plugins.mission_raw import MissionRawError

        self._require()
        try:
            got = await self._call(self._mission.download_mission())
        except MissionRawError as err:
            raise MissionTransferError(f"mission download failed: {err.result.name}") from err
        return [
            RawItem(
                int(m.seq), int(m.frame), int(m.command), int(m.current), int(m.autocontinue),
                float(m.param1), float(m.param2), float(m.param3), float(m.param4),
                int(m.x), int(m.y), float(m.z), int(m.mission_type),
            )
            for m in got
        ]


def _item_kwargs(it: RawItem) -> dict[str, Any]:
    return {
        "seq": it.seq, "frame": it.frame, "command": it.command, "current": it.current,
        "autocontinue": it.autocontinue, "param1": it.param1, "param2": it.param2,
        "param3": it.param3, "param4": it.param4, "x": it.x, "y": it.y, "z": it.z,
        "mission_type": it.mission_type,
    }
