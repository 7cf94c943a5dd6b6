"""One MAVSDK connection to the autopilot, shared by the whole daemon.

:class:`VehicleLink` opens a connection URL as MAVSDK spells it, waits for the
autopilot with a deadline, and turns the autopilot's messages into typed samples
(:mod:`onboard.vehicle.telemetry`) published on :class:`~onboard.vehicle.broadcast.Broadcast` streams. It
watches the heartbeat: no heartbeat for ``heartbeat_timeout_s`` means the link is
lost (``link_state`` publishes ``False``, positions become stale); after
``reconnect_after_s`` more the connection is removed and added again with capped
exponential backoff, until heartbeats return.

Telemetry comes from ``mavlink_direct`` subscriptions to the raw messages, not
from MAVSDK's telemetry plugin, because the recorder needs ``time_boot_ms`` and
the exact ArduPilot mode number (MAVSDK's flight-mode enum has no LOITER).
Commands go out as COMMAND_LONG through ``mavlink_direct.send_command`` on the same
connection; missions through ``mission_raw`` (both :mod:`onboard.vehicle.commands`).
"""

from __future__ import annotations

import asyncio
import ctypes
import json
import logging
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any, TypeVar

from drivers.shared.backoff import Backoff
from onboard.vehicle import telemetry as tm
from onboard.vehicle.broadcast import Broadcast
from onboard.vehicle.commands import STORAGE_NOT_READY_TEXT, LinkCommands
from onboard.vehicle.errors import (
    LinkConfigError,
    LinkTimeout,
)
from onboard.vehicle.modes import mode_name
from onboard.vehicle.readiness import Readiness, assess
from onboard.vehicle.urls import url_problem

log = logging.getLogger(__name__)

T = TypeVar("T")

# The longest close() waits for MAVSDK calls still in flight: MAVSDK ends each by its own
# retries (a few message timeouts); a mission transfer can take longer, and then MAVSDK is
# left alive rather than destroyed under it.
CLOSE_CALLS_TIMEOUT_S = 15.0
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


class VehicleLink(LinkCommands):
    """The autopilot, as typed streams and awaitable commands (:class:`LinkCommands`). Use ``async with``."""

    config: LinkConfig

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
