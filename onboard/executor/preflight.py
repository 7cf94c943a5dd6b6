"""Before a start: the pre-start checks, the readiness ``riverine status`` shows, and the
start sequence (HOLD, arm, current item, AUTO).
"""

from __future__ import annotations

import inspect
import logging
import shutil
from collections.abc import Callable, Sequence
from typing import Any

from onboard.executor.errors import (
    ExecutorError,
    PreflightFailed,
)
from onboard.executor.events import EventKind
from onboard.executor.machine import (
    Command,
    Refusal,
    on_command,
)
from onboard.executor.transfers import Transfers
from onboard.vehicle.broadcast import Broadcast
from onboard.vehicle.errors import CommandRejected, VehicleError
from onboard.vehicle.modes import RoverMode
from onboard.vehicle.readiness import READY, Readiness

log = logging.getLogger(__name__)


class Preflight(Transfers):
    """The pre-start checks and the arm-and-go sequence."""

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
        d = on_command(self.state, Command.START, self._facts())
        if isinstance(d, Refusal):
            return Readiness(False, d.why)
        problems = self.start_problems()
        return Readiness(not problems, "; ".join(problems) or READY)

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
