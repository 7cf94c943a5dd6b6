"""One MAVSDK connection to the autopilot, shared by the whole daemon.

:class:`VehicleLink` opens a connection URL as MAVSDK spells it, waits for the
autopilot with a deadline, and turns the autopilot's messages into typed samples
(:mod:`onboard.vehicle.telemetry`) published on :class:`Broadcast` streams. It
watches the heartbeat: no heartbeat for ``heartbeat_timeout_s`` means the link is
lost (``link_state`` publishes ``False``, positions become stale); after
``reconnect_after_s`` more the connection is removed and added again with capped
exponential backoff, until heartbeats return.

Telemetry comes from ``mavlink_direct`` subscriptions to the raw messages, not
from MAVSDK's telemetry plugin, because the recorder needs ``time_boot_ms`` and
the exact ArduPilot mode number (MAVSDK's flight-mode enum has no LOITER).
Commands go out as COMMAND_LONG through ``mavlink_direct.send_command`` on the same
connection; missions through ``mission_raw``.
"""

from __future__ import annotations

import asyncio
import ctypes
import json
import logging
import time
from collections import deque
from collections.abc import AsyncIterator, Awaitable, Callable, Sequence
from dataclasses import dataclass, field
from typing import Any, Generic, TypeVar

from drivers.shared.backoff import Backoff
from onboard.vehicle import telemetry as tm
from onboard.vehicle.errors import (
    CommandRejected,
    LinkConfigError,
    LinkTimeout,
    MissionTransferError,
    NotConnected,
)
from onboard.vehicle.modes import RoverMode, mode_name
from onboard.vehicle.readiness import Readiness, assess
from onboard.vehicle.urls import url_problem

log = logging.getLogger(__name__)

T = TypeVar("T")

MAV_CMD_DO_SET_MODE = 176
MAV_CMD_COMPONENT_ARM_DISARM = 400
MAV_CMD_SET_MESSAGE_INTERVAL = 511
MAV_CMD_REQUEST_MESSAGE = 512
MAV_CMD_DO_SET_MISSION_CURRENT = 224
MAV_MODE_FLAG_CUSTOM_MODE_ENABLED = 1
FORCE_ARM_MAGIC = 21196
# The longest close() waits for MAVSDK calls still in flight: MAVSDK ends each by its own
# retries (a few message timeouts); a mission transfer can take longer, and then MAVSDK is
# left alive rather than destroyed under it.
CLOSE_CALLS_TIMEOUT_S = 15.0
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


class Broadcast(Generic[T]):
    """The latest value of a stream, and a bounded queue per subscriber.

    Overflow policy: a subscriber that falls behind loses its oldest samples,
    counted in ``dropped``; the publisher never waits.
    """

    def __init__(self, name: str, maxlen: int = 256) -> None:
        self.name = name
        self.latest: T | None = None
        self.count = 0
        self.dropped = 0
        self._maxlen = maxlen
        self._subs: list[tuple[deque[T], asyncio.Event]] = []

    def publish(self, value: T) -> None:
        self.latest = value
        self.count += 1
        for buf, ev in self._subs:
            if len(buf) == self._maxlen:
                self.dropped += 1
            buf.append(value)
            ev.set()

    async def stream(self, *, latest_first: bool = False) -> AsyncIterator[T]:
        """Every value published from now on (and the latest one first, if asked)."""
        buf: deque[T] = deque(maxlen=self._maxlen)
        ev = asyncio.Event()
        if latest_first and self.latest is not None:
            buf.append(self.latest)
            ev.set()
        entry = (buf, ev)
        self._subs.append(entry)
        try:
            while True:
                await ev.wait()
                ev.clear()
                while buf:
                    yield buf.popleft()
        finally:
            self._subs.remove(entry)

    async def next(self, predicate: Callable[[T], bool], timeout_s: float, what: str) -> T:
        """The first value from now on for which ``predicate`` holds, within ``timeout_s``."""
        try:
            async with asyncio.timeout(timeout_s):
                async for v in self.stream(latest_first=True):
                    if predicate(v):
                        return v
        except TimeoutError as err:
            raise LinkTimeout(f"timeout waiting for {what} after {timeout_s:g} s") from err
        raise AssertionError("unreachable")


def _set_message_timeout(mavsdk: Any, timeout_s: float) -> None:
    """``Mavsdk::set_timeout_s``: the C library has it, the Python package does not wrap it
    (mavsdk 4.1), so call it through the package's own handle; a package without it keeps
    MAVSDK's default and says so."""
    try:
        inner = mavsdk._mavsdk
        fn = inner._lib.mavsdk_set_timeout_s
    except AttributeError:
        log.warning("this mavsdk package cannot set its message timeout; keeping its default")
        return
    fn.argtypes = [ctypes.c_void_p, ctypes.c_double]
    fn.restype = None
    fn(inner._handle, float(timeout_s))


@dataclass(frozen=True, slots=True)
class LinkConfig:
    url: str
    connect_timeout_s: float = 30.0
    heartbeat_timeout_s: float = 3.0
    reconnect_after_s: float = 3.0
    reconnect_backoff_max_s: float = 30.0
    command_timeout_s: float = 5.0
    message_timeout_s: float = 1.5
    """How long MAVSDK waits for the answer to one MAVLink message of a transfer (a
    mission item, a command) before it sends it again. MAVSDK's own default, 0.5 s, is for
    a computer beside the autopilot; a telemetry radio, or a loaded two-core computer
    running the simulator, answers later, and a whole upload then fails with TIMEOUT."""
    gcs_heartbeats: bool = False
    """Send 1 Hz GCS heartbeats (MAV_TYPE_GCS) so ArduPilot's GCS failsafe means something;
    set the autopilot's MAV_GCS_SYSID / SYSID_MYGCS to ``system_id``."""
    system_id: int = 245
    component_id: int = 191
    target_system: int = 1
    target_component: int = 1
    rates_hz: dict[str, float] = field(
        default_factory=lambda: {
            "GLOBAL_POSITION_INT": 10.0,
            # Roll, pitch and heading for the lever-arm correction (issue 21): >= 10 Hz.
            "ATTITUDE": 10.0,
            # Every GNSS solution's quality and ellipsoid height (a 5 Hz receiver).
            "GPS_RAW_INT": 5.0,
            "SYS_STATUS": 1.0,
            "MISSION_CURRENT": 2.0,
            "SYSTEM_TIME": 1.0,
            "EKF_STATUS_REPORT": 1.0,
        }
    )
    serial_relay: bool = True
    """With a ``serial://`` URL, own the UART in a reader thread and hand MAVLink to MAVSDK
    over loopback (:mod:`onboard.vehicle.uart`): MAVSDK 4.1's own serial reader spins a
    core. False: MAVSDK opens the port itself."""
    boot_upload_wait_s: float = 30.0
    """An upload the autopilot refuses while it is still starting ("Only 0 items are
    supported", MAV_MISSION_NO_SPACE) is retried for this long."""

    def __post_init__(self) -> None:
        problem = url_problem(self.url)
        if problem is not None:
            raise LinkConfigError(f"vehicle.url: {problem}, got {self.url!r}")


@dataclass(frozen=True, slots=True)
class LinkState:
    t_mono_ns: int
    connected: bool
    reason: str
    state: str = ""
    """A name for it: ``up``, ``no-heartbeat``, or on a serial link the UART relay's
    ``uart-gone``, ``uart-silent``, ``uart-not-mavlink``, ``relay-stopped``."""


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


class VehicleLink:
    """The autopilot, as typed streams and awaitable commands. Use ``async with``."""

    # Telemetry messages subscribed to, and how each is decoded and published.
    _MESSAGES = (
        "HEARTBEAT",
        "GLOBAL_POSITION_INT",
        "ATTITUDE",
        "GPS_RAW_INT",
        "SYS_STATUS",
        "MISSION_CURRENT",
        "MISSION_ITEM_REACHED",
        "HOME_POSITION",
        "STATUSTEXT",
        "SYSTEM_TIME",
        "EKF_STATUS_REPORT",
    )

    def __init__(self, config: LinkConfig) -> None:
        self.config = config
        self.position: Broadcast[tm.Position] = Broadcast("position")
        self.attitude: Broadcast[tm.Attitude] = Broadcast("attitude")
        self.gps: Broadcast[tm.GpsFix] = Broadcast("gps")
        self.battery: Broadcast[tm.Battery] = Broadcast("battery")
        self.heartbeat: Broadcast[tm.Heartbeat] = Broadcast("heartbeat")
        self.mission_current: Broadcast[tm.MissionCurrent] = Broadcast("mission_current")
        self.item_reached: Broadcast[tm.ItemReached] = Broadcast("item_reached")
        self.home: Broadcast[tm.Home] = Broadcast("home")
        # GPS time for the recorder's clock when the Pi's clock is not synchronised.
        self.system_time: Broadcast[tm.SystemTime] = Broadcast("system_time")
        self.statustext: Broadcast[tm.StatusText] = Broadcast("statustext")
        # The autopilot's own readiness: its EKF, its pre-arm bit, its last "PreArm:" text.
        self.ekf: Broadcast[tm.EkfStatus] = Broadcast("ekf")
        self.health: Broadcast[tm.Health] = Broadcast("health")
        self.prearm_text: tm.StatusText | None = None
        self.storage_not_ready_mono_ns: int | None = None
        self.link_state: Broadcast[LinkState] = Broadcast("link_state")
        self.reboots = 0
        self._mavsdk: Any = None
        self._system: Any = None
        self._direct: Any = None
        self._mission: Any = None
        self._conn_handle: Any = None
        self._tasks: set[asyncio.Task[None]] = set()
        # MAVSDK's Python calls block a thread each until MAVSDK answers; a caller that gives
        # up (a deadline) leaves the thread waiting. Destroying MAVSDK under such a thread
        # leaves it waiting for ever, and the event loop's shutdown with it (the daemon would
        # hang on SIGTERM), so every call is tracked and close() lets them finish first.
        self._calls: set[asyncio.Future[Any]] = set()
        self._connected = False
        self._last_hb_mono = 0.0
        # Per message stream: each stream arrives in order, but two streams' pump tasks
        # interleave, and at a simulator's speedup tens of ms of wall time are seconds
        # of time_boot_ms (seen at 40x: a "reboot" of 3.5 s backwards).
        self._last_boot_ms: dict[str, int] = {}
        self._closing = False
        self._relay: Any = None

    # -- lifecycle -------------------------------------------------------------------

    async def __aenter__(self) -> VehicleLink:
        await self.connect()
        return self

    async def __aexit__(self, *exc: object) -> None:
        await self.close()

    async def connect(self) -> None:
        """Open the connection and wait for the autopilot's heartbeat (deadline ``connect_timeout_s``)."""
        from mavsdk.asyncio import ComponentType, Configuration, Mavsdk
        from mavsdk.asyncio.plugins.mavlink_direct import MavlinkDirectAsync
        from mavsdk.asyncio.plugins.mission_raw import MissionRawAsync

        c = self.config
        kind = ComponentType.GROUND_STATION if c.gcs_heartbeats else ComponentType.COMPANION_COMPUTER
        cfg = Configuration.create_with_component_type(kind)
        cfg.system_id = c.system_id
        cfg.component_id = c.component_id
        self._start_relay()
        try:
            self._mavsdk = Mavsdk(cfg)
            _set_message_timeout(self._mavsdk, c.message_timeout_s)
            await self._add_connection()
        except BaseException:
            await self.close()  # the relay's threads hold the UART: never leave them behind
            raise
        system = await self._mavsdk.first_autopilot(timeout_s=c.connect_timeout_s)
        if system is None:
            why = ""
            if self._relay is not None:
                state, detail = self._relay.status()
                why = f" ({state}: {detail})"
            await self.close()
            raise LinkTimeout(
                f"timeout waiting for an autopilot on {c.url} after {c.connect_timeout_s:g} s{why}"
            )
        self._system = system
        self._direct = MavlinkDirectAsync(system)
        self._mission = MissionRawAsync(system)
        for name in self._MESSAGES:
            self._spawn(self._pump(name), f"link-rx-{name}")
        await self.heartbeat.next(lambda _: True, c.connect_timeout_s, f"HEARTBEAT on {c.url}")
        self._spawn(self._watchdog(), "link-watchdog")
        await self.request_rates()

    async def close(self) -> None:
        self._closing = True
        for t in list(self._tasks):
            t.cancel()
        for t in list(self._tasks):
            try:
                await t
            except asyncio.CancelledError:
                pass
        if self._calls:
            _, pending = await asyncio.wait(set(self._calls), timeout=CLOSE_CALLS_TIMEOUT_S)
            if pending:
                # Leave MAVSDK alive rather than strand the threads: its own timeouts end them.
                log.warning("%d MAVSDK call(s) still unanswered after %g s; not destroying MAVSDK",
                            len(pending), CLOSE_CALLS_TIMEOUT_S)
                self._direct = self._mission = self._mavsdk = None
                await self._stop_relay()
                return
        for plugin in (self._direct, self._mission):
            if plugin is not None:
                plugin.destroy()
        self._direct = self._mission = None
        if self._mavsdk is not None:
            self._mavsdk.destroy()
            self._mavsdk = None
        await self._stop_relay()

    async def _stop_relay(self) -> None:
        if self._relay is not None:
            relay, self._relay = self._relay, None
            await asyncio.to_thread(relay.close)

    def _start_relay(self) -> None:
        """On a ``serial://`` URL: the UART relay, and a task naming what it sees."""
        c = self.config
        if not (c.url.startswith("serial://") and c.serial_relay) or self._relay is not None:
            return
        from onboard.vehicle.uart import UartRelay, parse_serial_url

        device, baud = parse_serial_url(c.url)
        try:
            relay = UartRelay(device, baud, silent_after_s=min(2.0, c.heartbeat_timeout_s))
        except ValueError as err:
            raise LinkConfigError(f"vehicle.url {c.url!r}: {err}") from err
        try:
            self._relay = relay.start()
        except OSError as err:
            raise LinkConfigError(f"cannot start the UART relay for {c.url!r}: {err}") from err
        self._spawn(self._relay_watch(), "link-uart")

    async def _relay_watch(self) -> None:
        """Publish the UART's state as soon as it changes: over a serial line silence
        and noise are the only signs of a lost link, and they have names."""
        from onboard.vehicle.uart import BAD_STATES, STOPPED, UartRelay

        last = ""
        while self._relay is not None:
            state, detail = self._relay.status()
            if state != last:
                last = state
                if state in BAD_STATES:
                    self._connected = False
                    self.link_state.publish(LinkState(time.monotonic_ns(), False, detail, state))
            if state == STOPPED and not self._closing and self._mavsdk is not None:
                # Supervised: a relay that died (a bug) is replaced and MAVSDK moved to it.
                log.error("%s; starting a new one", detail)
                dead = self._relay
                await asyncio.to_thread(dead.close)
                self._relay = UartRelay(dead.device, dead.baud, silent_after_s=dead.silent_after_s).start()
                await self._reconnect()
            await asyncio.sleep(0.1)

    @property
    def mavsdk_url(self) -> str:
        """What MAVSDK is told to open: the relay's loopback port on a relayed UART."""
        return self._relay.url if self._relay is not None else self.config.url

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

    def _spawn(self, coro: Any, name: str) -> None:
        task = asyncio.create_task(coro, name=name)
        self._tasks.add(task)
        task.add_done_callback(self._task_done)

    def _task_done(self, task: asyncio.Task[None]) -> None:
        self._tasks.discard(task)
        if not task.cancelled() and task.exception() is not None:
            err = task.exception()
            log.error("link task %s died: %s: %s", task.get_name(), type(err).__name__, err)

    async def _add_connection(self) -> None:
        from mavsdk.asyncio import MavsdkConnectionError

        try:
            self._conn_handle = await self._mavsdk.add_any_connection(self.mavsdk_url)
        except MavsdkConnectionError as err:
            raise LinkConfigError(f"cannot open {self.config.url!r}: {err}") from err

    @property
    def connected(self) -> bool:
        return self._connected

    # -- receive ---------------------------------------------------------------------

    async def _pump(self, name: str) -> None:
        decode: dict[str, Callable[[dict[str, Any], int], Any]] = {
            "HEARTBEAT": tm.decode_heartbeat,
            "GLOBAL_POSITION_INT": tm.decode_position,
            "ATTITUDE": tm.decode_attitude,
            "GPS_RAW_INT": tm.decode_gps,
            "SYS_STATUS": tm.decode_battery,
            "MISSION_CURRENT": tm.decode_mission_current,
            "MISSION_ITEM_REACHED": tm.decode_item_reached,
            "HOME_POSITION": tm.decode_home,
            "SYSTEM_TIME": tm.decode_system_time,
            "STATUSTEXT": tm.decode_statustext,
            "EKF_STATUS_REPORT": tm.decode_ekf_status,
        }
        target: dict[str, Broadcast[Any]] = {
            "HEARTBEAT": self.heartbeat,
            "GLOBAL_POSITION_INT": self.position,
            "ATTITUDE": self.attitude,
            "GPS_RAW_INT": self.gps,
            "SYS_STATUS": self.battery,
            "MISSION_CURRENT": self.mission_current,
            "MISSION_ITEM_REACHED": self.item_reached,
            "HOME_POSITION": self.home,
            "SYSTEM_TIME": self.system_time,
            "STATUSTEXT": self.statustext,
            "EKF_STATUS_REPORT": self.ekf,
        }
        fn, out = decode[name], target[name]
        async for msg in self._direct.subscribe_message(name):
            if msg.system_id != self.config.target_system or msg.component_id != self.config.target_component:
                continue
            t = time.monotonic_ns()
            try:
                fields = json.loads(msg.fields_json)
            except ValueError:
                log.debug("undecodable %s: %r", name, msg.fields_json[:80])
                continue
            if name == "HEARTBEAT":
                if fields.get("type") == 6:  # a GCS forwarded through the autopilot, not it
                    continue
                self._on_heartbeat()
            elif name in ("GLOBAL_POSITION_INT", "ATTITUDE"):
                self._check_reboot(int(fields.get("time_boot_ms", 0)), name)
            elif name == "SYS_STATUS":
                self.health.publish(tm.decode_health(fields, t))
            sample = fn(fields, t)
            if name == "STATUSTEXT":
                self._note_text(sample)
            out.publish(sample)

    def _note_text(self, st: tm.StatusText) -> None:
        if st.text.startswith("PreArm:") or st.text.startswith("Arm:"):
            self.prearm_text = st
        elif st.text.startswith(STORAGE_NOT_READY_TEXT):
            self.storage_not_ready_mono_ns = st.t_mono_ns
        elif "is using GPS" in st.text:
            self.prearm_text = None  # what it said before the EKF had a position is moot

    def readiness(self) -> Readiness:
        """The autopilot's own verdict: "ready to start", or its reason it is not."""
        return assess(
            connected=self._connected,
            ekf=self.ekf.latest,
            health=self.health.latest,
            prearm_text=self.prearm_text,
            now_mono_ns=time.monotonic_ns(),
        )

    def position_vouched(self) -> bool | None:
        """Does the autopilot's EKF vouch for the position it sends? None: it has not said
        (no EKF_STATUS_REPORT on this link yet); False after a reboot until it says again."""
        if self.ekf.count == 0:
            return None
        latest = self.ekf.latest
        return latest is not None and latest.position_ok

    async def wait_ready(self, timeout_s: float) -> Readiness:
        """Wait (at most ``timeout_s``) for the autopilot to say it is ready; returns the last verdict."""
        deadline = time.monotonic() + timeout_s
        while True:
            r = self.readiness()
            if r.ready or time.monotonic() >= deadline:
                return r
            await asyncio.sleep(min(0.1, max(0.0, deadline - time.monotonic())))

    def _on_heartbeat(self) -> None:
        self._last_hb_mono = time.monotonic()
        if not self._connected:
            self._connected = True
            self.link_state.publish(LinkState(time.monotonic_ns(), True, "heartbeat received", "up"))

    def _check_reboot(self, boot_ms: int, stream: str = "") -> None:
        # time_boot_ms going backwards by more than jitter means the autopilot rebooted.
        last = self._last_boot_ms.get(stream)
        self._last_boot_ms[stream] = boot_ms
        if last is not None and boot_ms + 2000 < last:
            # One reboot, counted once: the other streams start afresh from here.
            self._last_boot_ms = {stream: boot_ms}
            self.reboots += 1
            # What it said about itself before the reboot no longer holds.
            self.ekf.latest = None
            self.health.latest = None
            self.prearm_text = None
            log.warning("autopilot rebooted (time_boot_ms %d -> %d)", last, boot_ms)
            # It forgot the rates we asked for (MAVSDK may have reconnected its TCP link
            # before our heartbeat watchdog noticed anything, so that path is not taken).
            if not self._closing:
                self._spawn(self._rates_when_back(), "link-rates-after-reboot")

    async def _watchdog(self) -> None:
        """Heartbeat supervision and the reconnect state machine."""
        c = self.config
        backoff = Backoff(1.0, c.reconnect_backoff_max_s)
        lost_since: float | None = None
        warned = False
        while True:
            await asyncio.sleep(0.25)
            now = time.monotonic()
            if now - self._last_hb_mono <= c.heartbeat_timeout_s:
                lost_since, warned = None, False
                backoff.reset()
                continue
            if self._connected:
                self._connected = False
                state, why = "no-heartbeat", f"no heartbeat for {c.heartbeat_timeout_s:g} s"
                if self._relay is not None:
                    from onboard.vehicle.uart import BAD_STATES

                    rs, detail = self._relay.status()
                    if rs in BAD_STATES:
                        state, why = rs, detail
                self.link_state.publish(LinkState(time.monotonic_ns(), False, why, state))
                lost_since = now
            if lost_since is None:
                lost_since = now
            if now - lost_since >= c.reconnect_after_s:
                if not warned:
                    log.warning("link lost on %s; reconnecting", c.url)
                    warned = True
                else:
                    log.debug("still no heartbeat on %s; reconnecting (backoff %.0f s)", c.url, backoff.delay_s)
                await self._reconnect()
                lost_since = time.monotonic() + backoff.take() - c.reconnect_after_s

    async def _reconnect(self) -> None:
        if self._conn_handle is not None:
            await self._mavsdk.remove_connection(self._conn_handle)
            self._conn_handle = None
        try:
            await self._add_connection()
        except LinkConfigError as err:
            log.debug("reconnect failed: %s", err)
        else:
            # The autopilot may have rebooted meanwhile and forgotten our rates.
            self._spawn(self._rates_when_back(), "link-rates")

    async def _rates_when_back(self) -> None:
        try:
            await self.heartbeat.next(lambda _: True, 60.0, "heartbeat after reconnect")
            await self.request_rates()
        except Exception as err:  # supervision point: rates are best effort
            log.debug("re-requesting rates failed: %s: %s", type(err).__name__, err)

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

    def describe(self) -> dict[str, Any]:
        hb = self.heartbeat.latest
        return {
            "url": self.config.url,
            "connected": self._connected,
            "mode": mode_name(hb.custom_mode if hb else None),
            "armed": bool(hb.armed) if hb else None,
            "heartbeat_age_s": (time.monotonic() - self._last_hb_mono) if self._last_hb_mono else None,
            "reboots_seen": self.reboots,
            **self.link_status(),
        }

    def link_status(self) -> dict[str, Any]:
        """The link's named state and why (``riverine status`` shows it)."""
        ls = self.link_state.latest
        since = ls.t_mono_ns if ls is not None else None
        if self._connected:
            state, detail = "up", "heartbeat received"
        elif ls is not None:
            state, detail = ls.state or "down", ls.reason
        else:
            state, detail = "connecting", f"waiting for the autopilot on {self.config.url}"
        if self._relay is not None and not self._connected:
            rs, rd = self._relay.status()
            if rs != "uart-up" and rs != state:
                state, detail, since = rs, rd, self._relay.changed_mono_ns
        # CLOCK_MONOTONIC of the change: a client on the boat can tell how long it has held.
        out: dict[str, Any] = {"state": state, "detail": detail, "since_mono_ns": since}
        if self._relay is not None:
            st = self._relay.stats
            out["uart"] = {"device": self._relay.device, "baud": self._relay.baud,
                           "relay": self._relay.url, "bytes_in": st.bytes_in,
                           "bytes_out": st.bytes_out, "junk_bytes": st.junk_bytes,
                           "opens": st.opens}
        return out


def _item_kwargs(it: RawItem) -> dict[str, Any]:
    return {
        "seq": it.seq, "frame": it.frame, "command": it.command, "current": it.current,
        "autocontinue": it.autocontinue, "param1": it.param1, "param2": it.param2,
        "param3": it.param3, "param4": it.param4, "x": it.x, "y": it.y, "z": it.z,
        "mission_type": it.mission_type,
    }
