"""``riverine daemon``: the one process on the boat.

One asyncio loop owns the control socket, the vehicle link, the sensors, the
recorder and the mission executor, each as a named task under a
:class:`~onboard.daemon.supervisor.Supervisor`. Sensor tasks are restartable (a
sounder unplugged and plugged back is a WARNING, not a restart of the daemon);
the control socket and the health task are critical.

Shutdown (SIGTERM from ``systemctl stop``, or SIGINT): the vehicle is left doing
what it was doing — no mode change is sent, so a boat in AUTO keeps surveying and
ArduPilot's own failsafes stay in charge — the sensors are closed, the MCAP file
is finished (summary and footer written), the socket is removed, and the process
exits 0.

One daemon per boat: the data directory's lock (:mod:`onboard.daemon.instance`) is
taken before anything else and held to the end; a daemon that does not get it (or the
socket's) exits 1 naming the pid that holds it, and touches nothing.
"""

from __future__ import annotations

import asyncio
import contextlib
import json
import logging
import os
import signal
import time
from pathlib import Path
from typing import Any

from onboard import __version__
from onboard.common.config import Config
from onboard.common.errors import OnboardError
from onboard.common.signals import on_signals
from onboard.daemon.control import ControlServer, Peer
from onboard.daemon.instance import LOCK_NAME, AlreadyRunning, InstanceLock
from onboard.daemon.live import LiveView, LiveViewError
from onboard.daemon.mission_service import MissionService
from onboard.daemon.recording import Recording
from onboard.daemon.sensor_hub import SensorHub
from onboard.daemon.supervisor import Supervisor
from onboard.daemon.systemd_notify import SystemdNotifier
from onboard.executor import MissionEvent
from onboard.executor.machine import ACTIVE

log = logging.getLogger(__name__)

HEALTH_PERIOD_S = 1.0
# READY waits this long for required devices, then goes on and says what is missing:
# a daemon that restarts in a loop because a sounder is unplugged helps nobody, one
# that answers `riverine status` with "depth: disconnected" does.
STARTUP_WAIT_S = 20.0
# A loop that wakes this late is not keeping up with 10 Hz soundings.
MAX_LOOP_LAG_S = 2.0
DISK_FULL = "disk full \N{EM DASH} not recording"


class Daemon:
    """Owns every long-running part; ``run()`` returns the exit code."""

    def __init__(self, cfg: Config, notifier: SystemdNotifier | None = None) -> None:
        self.cfg = cfg
        self.notifier = notifier or SystemdNotifier()
        self.supervisor = Supervisor()
        self.control = ControlServer(cfg.control, self.handle)
        data_dir = Path(cfg.data.dir)
        self.instance = InstanceLock(data_dir / LOCK_NAME, f"the boat's data directory {data_dir}")
        self.started_mono = time.monotonic()
        self.stop_event = asyncio.Event()
        self.stop_reason = ""
        self.loop_lag_s = 0.0
        self.last_health: tuple[bool, str] = (False, "starting")
        self.watchdog_pings = 0
        self.sensors = SensorHub(cfg.sensors)
        self.recording = Recording(cfg)
        self.sensors.add_sink(self.recording.on_sensor)
        self.mission = MissionService(cfg, sensors_check=self.sensors_problems,
                                      telemetry=self.recording.follow_link)
        self.mission.events.add_callback(self._on_exec_event)
        self.missing_at_start: list[str] = []
        self.live = LiveView(cfg.live, cfg.boat_id) if cfg.live.enabled else None
        self.live_error = ""

    # ------------------------------------------------------------------ lifecycle

    def request_stop(self, reason: str) -> None:
        if not self.stop_event.is_set():
            log.info("stopping: %s", reason)
            self.stop_reason = reason
            self.stop_event.set()

    async def run(self) -> int:
        loop = asyncio.get_running_loop()
        undo_signals = on_signals(loop, (signal.SIGTERM, signal.SIGINT), self.request_stop)
        exit_code = 0
        try:
            self._hold_boat()
        except AlreadyRunning as err:
            log.error("%s", err)
            undo_signals()
            return err.exit_code
        except OSError as err:  # a data directory we may not write
            log.error("cannot start: %s: %s", type(err).__name__, err)
            undo_signals()
            return 1
        stop: asyncio.Future[Any] = asyncio.ensure_future(self.stop_event.wait())
        try:
            self._prepare_dirs()
            await self.control.start()
            await self.recording.start()
            self._start_live()
            self.supervisor.start("recorder", self.recording.run, critical=True)
            assert self.supervisor.fatal is not None
            fatal: asyncio.Future[Any] = self.supervisor.fatal
            # SIGTERM or a critical failure while the devices open ends the wait at once.
            opening: asyncio.Future[Any] = asyncio.ensure_future(self.open_devices())
            done, _ = await asyncio.wait({opening, stop, fatal},
                                         return_when=asyncio.FIRST_COMPLETED)
            if opening in done:
                opening.result()
                self.supervisor.start("control", self._control_task, critical=True)
                self.supervisor.start("health", self._health_task, critical=True)
                self.notifier.ready(self.sentence())
                log.info("riverine %s ready: %s", __version__, self.sentence())
                done, _ = await asyncio.wait({stop, fatal},
                                             return_when=asyncio.FIRST_COMPLETED)
            else:
                opening.cancel()
                await asyncio.wait({opening})
            if fatal in done:
                log.error("stopping: %s", fatal.result())
                self.stop_reason = fatal.result()
                exit_code = 1
        except OnboardError as err:
            log.error("%s", err)
            self.stop_reason = str(err)
            exit_code = err.exit_code
        except OSError as err:  # a directory or socket path we cannot create
            log.error("cannot start: %s: %s", type(err).__name__, err)
            self.stop_reason = str(err)
            exit_code = 1
        finally:
            stop.cancel()
            self.notifier.stopping(f"Stopping: {self.stop_reason or 'shutdown'}.")
            await self.shutdown()
            self.instance.release()  # last: the socket is gone, a successor may start
            undo_signals()
        log.info("stopped (exit %d)", exit_code)
        return exit_code

    def _start_live(self) -> None:
        """The optional live view; a failure to serve it does not stop the survey."""
        if self.live is None:
            return
        try:
            self.live.start()
        except LiveViewError as err:
            self.live_error = str(err)
            log.error("%s; going on without the live view", err)
            self.live = None
            return
        self.recording.recorder.tap = self.live.publish

    def _hold_boat(self) -> None:
        """The data directory's lock, before anything else: a second daemon must not touch
        the running one's socket, files or logs, not even to tidy up on its way out."""
        Path(self.cfg.data.dir).mkdir(parents=True, exist_ok=True)
        self.instance.acquire(socket=str(self.control.path))

    def _prepare_dirs(self) -> None:
        Path(self.cfg.data.dir).mkdir(parents=True, exist_ok=True)
        self.cfg.logs_dir.mkdir(parents=True, exist_ok=True)

    async def open_devices(self) -> None:
        """Open the vehicle link and the sensors (before READY)."""
        for name in self.sensors.states:
            self.supervisor.start(f"sensor:{name}", self.sensors.task(name))
        self.supervisor.start("vehicle", self.mission.run)
        vehicle_wait = min(self.cfg.vehicle.connect_timeout_s, STARTUP_WAIT_S)
        sensors, vehicle = await asyncio.gather(
            self.sensors.wait_required(STARTUP_WAIT_S), self._wait_vehicle(vehicle_wait))
        self.missing_at_start = sensors + ([] if vehicle else ["vehicle"])
        for name in self.missing_at_start:
            log.warning("%s is not connected after %.0f s; going on, it is retried", name,
                        vehicle_wait if name == "vehicle" else STARTUP_WAIT_S)

    async def _wait_vehicle(self, timeout_s: float) -> bool:
        try:
            async with asyncio.timeout(timeout_s):
                await self.mission.ready.wait()
        except TimeoutError:
            return False
        return True

    def sensors_problems(self) -> list[str]:
        """For the executor's pre-start check: required sensors that are not delivering."""
        return [f"{n} is {st.state}" for n, st in self.sensors.states.items()
                if st.cfg.required and st.state != "connected"]

    async def shutdown(self) -> None:
        # Sensors and the link first (nothing is sent to the vehicle), then the MCAP
        # file is finished with everything they delivered, then the socket goes.
        # A mission under way flies on without us and nothing records it until a
        # daemon is back (a restart): then compacting the file waits for the next start.
        ex = self.mission.executor
        mid_mission = ex is not None and ex.state in ACTIVE
        await self.supervisor.stop()
        try:
            self.recording.close(compact_wait_s=0.0 if mid_mission else None)
        except OSError as err:
            log.error("finishing the log file failed: %s: %s", type(err).__name__, err)
        if self.live is not None:
            self.recording.recorder.tap = None
            self.live.stop()
        await self.control.close()

    def _on_exec_event(self, ev: MissionEvent) -> None:
        try:
            self.recording.on_exec_event(ev, self.mission.plan_text)
        except Exception as err:  # supervision point: the executor must not see our bugs
            log.error("recording mission event %s failed: %s: %s", ev.kind, type(err).__name__,
                      err)

    # ------------------------------------------------------------------ tasks

    async def _control_task(self) -> None:
        while True:
            if not self.control.serving:
                raise OnboardError("the control socket stopped serving")
            await asyncio.sleep(HEALTH_PERIOD_S)

    async def _health_task(self) -> None:
        loop = asyncio.get_running_loop()
        interval = self.notifier.watchdog_interval_s
        # Check at least as often as systemd wants pings (half of WATCHDOG_USEC).
        period = min(HEALTH_PERIOD_S, interval) if interval else HEALTH_PERIOD_S
        last_ping = -1e9
        last_status = ""
        while True:
            t0 = loop.time()
            await asyncio.sleep(period)
            self.loop_lag_s = max(0.0, loop.time() - t0 - period)
            self.last_health = await self.health_check()
            ok, why = self.last_health
            if not ok:
                log.warning("health check failed: %s", why)
            if interval is not None and ok and loop.time() - last_ping >= interval * 0.9:
                if self.notifier.watchdog_ping():
                    self.watchdog_pings += 1
                last_ping = loop.time()
            sentence = self.sentence()
            if sentence != last_status:  # STATUS= only when it changes
                self.notifier.status(sentence)
                last_status = sentence

    async def health_check(self) -> tuple[bool, str]:
        """The check behind every WATCHDOG=1: loop, tasks, and a real socket round trip."""
        if self.loop_lag_s > MAX_LOOP_LAG_S:
            return False, f"event loop lagging {self.loop_lag_s:.1f} s"
        ok, why = self.supervisor.healthy()
        if not ok:
            return False, why
        try:
            async with asyncio.timeout(2.0):
                reader, writer = await asyncio.open_unix_connection(str(self.control.path))
            try:
                writer.write(b'{"id":0,"cmd":"ping"}\n')
                async with asyncio.timeout(2.0):
                    line = await reader.readline()
            finally:
                writer.close()
                with contextlib.suppress(Exception):
                    await writer.wait_closed()
            if not json.loads(line).get("ok"):
                return False, "control socket answered ping with an error"
        except (OSError, TimeoutError, ValueError) as err:
            return False, f"control socket round trip failed: {type(err).__name__}: {err}"
        return True, "ok"

    # ------------------------------------------------------------------ status

    def sentence(self) -> str:
        """One human sentence for systemd's STATUS= and the log."""
        m = self.mission.mission_status()
        parts = [f"Mission {m.get('state')}"]
        if m.get("name"):
            parts[0] += f" ({m['name']}, {m['progress'] * 100:.0f} %)"
        if not self.mission.ready.is_set():
            parts.append(f"no autopilot on {self.cfg.vehicle.url}")
        down = [f"{n} {st.state}" for n, st in self.sensors.states.items()
                 if st.state != "connected"]
        if down:
            parts.append("sensors: " + ", ".join(down))
        elif self.sensors.states:
            parts.append(f"{len(self.sensors.states)} sensor(s) connected")
        problem = self.disk_problem()
        if problem:
            parts.append(problem)
        ok, why = self.last_health
        if not ok and why != "starting":
            parts.append(f"unhealthy: {why}")
        return "; ".join(parts) + "."

    def disk_problem(self) -> str | None:
        """What a full disk (or a failing one) is costing, if anything.

        Not a health-check failure: the watchdog keeps being petted, since a restart
        frees no space and the mission goes on; the recorder resumes in a new part
        and the mission record is saved again as soon as there is room.
        """
        rec = self.recording.recorder
        ex = self.mission.executor
        store = ex.store if ex is not None else None
        if rec.state == "stopped" and rec.stop_reason.startswith("disk"):
            return DISK_FULL
        if store is not None and store.disk_full:
            # The recorder may already have room again: the record's retry comes next.
            return "disk full \N{EM DASH} mission record not saved"
        if store is not None and store.problem:
            return f"mission record not saved: {store.problem}"
        return None

    def status(self) -> dict[str, Any]:
        return {
            "boat_id": self.cfg.boat_id,
            "version": __version__,
            "pid": os.getpid(),  # the one that holds the boat: its locks are in "locks"
            "locks": [str(self.instance.path), str(self.control.lock_path)],
            "uptime_s": round(time.monotonic() - self.started_mono, 1),
            "sentence": self.sentence(),
            "health": self._health_status(),
            "mission": self.mission.mission_status(),
            "vehicle": self.mission.vehicle_status(),
            "tasks": {n: t.as_dict() for n, t in self.supervisor.tasks.items()},
            **self.sensors.kind_status(),
            "sensors": self.sensors.as_dict(),
            "recorder": self.recording.status(),
            "live": self.live_status(),
        }

    def live_status(self) -> dict[str, Any]:
        if self.live is None:
            return {"enabled": self.cfg.live.enabled, "error": self.live_error or None}
        return {"enabled": True, "url": f"ws://{self.cfg.live.bind}:{self.live.port}",
                "port": self.live.port, "sent": self.live.sent,
                "clients": self.live.clients, "refused": self.live.refused}

    def _health_status(self) -> dict[str, Any]:
        ok, detail = self.last_health
        problem = self.disk_problem()
        return {"ok": ok and problem is None, "detail": problem if ok and problem else detail,
                "alive": ok,  # what the watchdog goes by
                "loop_lag_s": round(self.loop_lag_s, 3), "watchdog_pings": self.watchdog_pings}

    def logs(self) -> dict[str, Any]:
        files = []
        for p in sorted(self.cfg.logs_dir.glob("*.mcap*")):
            with contextlib.suppress(OSError):
                st = p.stat()
                files.append({"name": p.name, "bytes": st.st_size,
                              "modified_utc": time.strftime("%Y-%m-%dT%H:%M:%SZ",
                                                            time.gmtime(st.st_mtime))})
        return {"dir": str(self.cfg.logs_dir), "files": files}

    # ------------------------------------------------------------------ commands

    async def handle(self, cmd: str, req: dict[str, Any], peer: Peer) -> dict[str, Any]:
        if cmd == "ping":
            return {"pong": True}
        if cmd == "status":
            return self.status()
        if cmd == "logs":
            return self.logs()
        if cmd == "mission.load":
            return await self.mission.load(req.get("plan"), str(req.get("name") or "plan"))
        return await self.mission.action(cmd.removeprefix("mission."))


async def run_daemon(cfg: Config, notifier: SystemdNotifier | None = None) -> int:
    """Run the daemon until SIGTERM/SIGINT or a critical failure; the exit code."""
    return await Daemon(cfg, notifier).run()


