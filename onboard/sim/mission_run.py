"""The simulated vehicle's mission: storage (a complete upload replaces what is stored) and
execution (start or resume, DO commands at once, items reached, complete), as ArduPilot
Rover 4.7 does it. :class:`MissionRunner` is a part of :class:`~onboard.sim.vehicle.Vehicle`.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass
from typing import TYPE_CHECKING

from pymavlink.dialects.v20 import ardupilotmega as mavlink

from onboard.sim.modes import ACRO, AUTO, LOITER, MANUAL
from onboard.sim.params import ParamTable

_CMD_NAMES = {16: "WP", 17: "LoitUnlim", 19: "LoitTime", 20: "RTL", 177: "Jump", 178: "ChangeSpeed",
              179: "SetHome"}



@dataclass
class MissionItem:
    """One stored mission item, as MISSION_ITEM_INT carries it."""

    seq: int
    frame: int
    command: int
    current: int
    autocontinue: int
    p1: float
    p2: float
    p3: float
    p4: float
    x: int  # latitude * 1e7 for global frames
    y: int
    z: float
    mission_type: int = 0

    @property
    def lat(self) -> float:
        return self.x / 1e7

    @property
    def lon(self) -> float:
        return self.y / 1e7


class MissionRunner:
    """The mission's storage and execution; the vehicle (a subclass) holds the state and
    what the mission calls of it (declared here for the type checker)."""

    missions: dict[int, list[MissionItem]]
    mission_state: str
    cur: int
    mode: int
    jump_counts: dict[int, int]
    speed_override: float | None
    nav_origin: tuple[float, float] | None
    nav_target: tuple[float, float] | None
    loiter_point: tuple[float, float] | None
    hold_until: float | None
    reached_destination: bool
    home: tuple[float, float] | None
    params: ParamTable
    on_item_reached: list[Callable[[int], None]]
    to_xy: Callable[[float, float], tuple[float, float]]

    if TYPE_CHECKING:
        def statustext(self, severity: int, text: str) -> None: ...
        def ekf_xy(self) -> tuple[float, float]: ...
        def set_home_here(self) -> None: ...
        def set_home(self, lon: float, lat: float) -> None: ...
        def set_mode(self, mode: int, reason: str = "gcs") -> bool: ...
        def home_item(self) -> MissionItem: ...

    def start_or_resume(self) -> None:
        items = self.missions[0]
        if self.mission_state == "complete" or self.cur == 0 or self.cur >= len(items):
            self.start_item(1)
        else:
            self.start_item(self.cur)
        self.mission_state = "running"

    def start_item(self, seq: int) -> None:
        items = self.missions[0]
        hops = 0
        while True:
            hops += 1
            if seq >= len(items) or hops > 1000:
                self._mission_complete()
                return
            it = items[seq]
            self.cur = seq
            name = _CMD_NAMES.get(it.command, f"Cmd{it.command}")
            if it.command == 177:  # DO_JUMP
                target, repeat = int(it.p1), int(it.p2)
                done = self.jump_counts.get(seq, 0)
                if repeat < 0 or done < repeat:
                    self.jump_counts[seq] = done + 1
                    self.statustext(mavlink.MAV_SEVERITY_INFO, f"Mission: {seq} {name}")
                    seq = max(1, target)
                    continue
                seq += 1
                continue
            self.statustext(mavlink.MAV_SEVERITY_INFO, f"Mission: {seq} {name}")
            if it.command == 178:  # DO_CHANGE_SPEED
                if it.p2 > 0:
                    self.speed_override = float(it.p2)
                seq += 1
                continue
            if it.command == 179:  # DO_SET_HOME
                if it.p1 >= 1:
                    self.set_home_here()
                else:
                    self.set_home(it.lon, it.lat)
                seq += 1
                continue
            if it.command in (16, 17, 19, 21, 31):
                x, y = self.ekf_xy()
                self.nav_origin = self.nav_target if self.nav_target is not None else (x, y)
                if it.x == 0 and it.y == 0:
                    self.nav_target = (x, y)  # no position: here
                else:
                    self.nav_target = self.to_xy(it.lon, it.lat)
                self.hold_until = None
                self.reached_destination = False
                return
            if it.command == 20:  # NAV_RETURN_TO_LAUNCH
                x, y = self.ekf_xy()
                self.nav_origin = (x, y)
                self.nav_target = self.to_xy(*self.home) if self.home else (x, y)
                self.reached_destination = False
                return
            # Any other DO command: executed instantly (no effect on the simulated boat).
            seq += 1

    def _mission_complete(self) -> None:
        self.mission_state = "complete"
        self.statustext(mavlink.MAV_SEVERITY_NOTICE, "Mission Complete")
        behave = int(self.params.get("MIS_DONE_BEHAVE"))
        x, y = self.ekf_xy()
        last = self.nav_target
        self.nav_target = None
        if behave == 1:
            self.set_mode(LOITER, "mission done")
        elif behave == 2:
            self.set_mode(ACRO, "mission done")
        elif behave == 3:
            self.set_mode(MANUAL, "mission done")
        else:
            # Stays in AUTO holding position at the last waypoint.
            self.loiter_point = last if last is not None else (x, y)

    def _reached(self, it: MissionItem) -> None:
        for cb in self.on_item_reached:
            cb(it.seq)
        self.statustext(mavlink.MAV_SEVERITY_INFO, f"Reached waypoint #{it.seq}")
        self.start_item(it.seq + 1)

    # -- mission storage ----------------------------------------------------------------

    def store_mission(self, mtype: int, items: list[MissionItem]) -> None:
        """A complete upload of ``mtype`` (0 mission, 1 fence, 2 rally) replaces what is stored."""
        if mtype == 0:
            items[0] = self.home_item()  # whatever came at seq 0 is replaced by home
            self.params.set("MIS_TOTAL", len(items))
            running = self.mode == AUTO and self.mission_state == "running"
            self.missions[0] = items
            self.jump_counts.clear()
            if running:
                self.start_item(min(max(1, self.cur), len(items) - 1) if len(items) > 1 else 1)
            else:
                self.mission_state = "stopped"
                if self.cur >= len(items):
                    self.cur = 0
        else:
            self.missions[mtype] = items

    def clear_mission(self, mtype: int) -> None:
        if mtype == 0:
            self.missions[0] = [self.home_item()]
            self.params.set("MIS_TOTAL", 1)
            self.cur = 0
            self.mission_state = "stopped"
        else:
            self.missions[mtype] = []
