"""What the executor uses of the vehicle link, as a Protocol.

:class:`onboard.vehicle.link.VehicleLink` (MAVSDK) is the real one; tests run the
same executor on an in-process fake over the simulator on a controlled clock
(tests/inproc_link.py). Every command and transfer here has a deadline and
raises :class:`onboard.vehicle.errors.VehicleError` when it passes.
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import Protocol

from onboard.vehicle import telemetry as tm
from onboard.vehicle.broadcast import Broadcast
from onboard.vehicle.commands import RawItem
from onboard.vehicle.link import LinkState
from onboard.vehicle.modes import RoverMode
from onboard.vehicle.readiness import Readiness


class ExecutorLink(Protocol):
    position: Broadcast[tm.Position]
    gps: Broadcast[tm.GpsFix]
    battery: Broadcast[tm.Battery]
    heartbeat: Broadcast[tm.Heartbeat]
    mission_current: Broadcast[tm.MissionCurrent]
    item_reached: Broadcast[tm.ItemReached]
    home: Broadcast[tm.Home]
    statustext: Broadcast[tm.StatusText]
    link_state: Broadcast[LinkState]
    reboots: int
    """Autopilot reboots seen since the link was opened."""

    @property
    def connected(self) -> bool: ...

    async def set_mode(self, mode: RoverMode, *, confirm_timeout_s: float = 5.0) -> None: ...

    async def arm(self, *, force: bool = False, confirm_timeout_s: float = 5.0) -> None: ...

    async def disarm(self, *, confirm_timeout_s: float = 5.0) -> None: ...

    def readiness(self) -> Readiness:
        """The autopilot's own readiness now (EKF position, pre-arm checks)."""
        ...

    async def wait_ready(self, timeout_s: float) -> Readiness:
        """The autopilot's own readiness (EKF position, pre-arm checks), waited for."""
        ...

    async def set_current_item(self, seq: int, *, confirm_timeout_s: float = 5.0) -> None: ...

    async def upload_mission(self, items: Sequence[RawItem], *,
                             timeout_s: float | None = None) -> None: ...

    async def upload_geofence(self, items: Sequence[RawItem]) -> None: ...

    async def download_mission(self) -> list[RawItem]: ...
