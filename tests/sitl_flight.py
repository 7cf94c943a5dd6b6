"""Fly a list of waypoints on the real ArduPilot Rover SITL (``../shared/sitl``) over pymavlink and
time it in the autopilot's own clock (``time_boot_ms``): for the time model's check (issue 23)."""

from __future__ import annotations

import time
from typing import Any

from pymavlink import mavutil
from support.sitl import SitlProcess

M = mavutil.mavlink
ROVER_AUTO = 10


class Link:
    """A pymavlink connection to SITL with the latest time_boot_ms, position and reached item."""

    def __init__(self, sitl: SitlProcess) -> None:
        self.conn: Any = mavutil.mavlink_connection(sitl.pymavlink_url, source_system=245, source_component=190,
                                                    autoreconnect=False, dialect="ardupilotmega")
        self.boot_ms = 0
        self.reached = -1
        self.track: list[tuple[float, float, float, int]] = []  # (t s, lat, lon, current item)
        self.current_seq = 0
        self.armed = False
        self.mode = -1
        self.items: list[tuple[float, float]] = []
        self.acked: int | None = None
        self.texts: list[str] = []

    def pump(self, seconds: float) -> None:
        end = time.monotonic() + seconds
        while time.monotonic() < end:
            m = self.conn.recv_match(blocking=True, timeout=0.1)
            if m is None or m.get_srcSystem() != 1:
                continue
            t = m.get_type()
            ms = getattr(m, "time_boot_ms", None)
            if ms is not None:
                self.boot_ms = int(ms)
            if t == "GLOBAL_POSITION_INT":
                self.track.append((m.time_boot_ms / 1000.0, m.lat / 1e7, m.lon / 1e7, self.current_seq))
            elif t == "MISSION_CURRENT":
                self.current_seq = int(m.seq)
            elif t == "MISSION_ITEM_REACHED":
                self.reached = max(self.reached, int(m.seq))
            elif t == "HEARTBEAT":
                self.armed = bool(m.base_mode & M.MAV_MODE_FLAG_SAFETY_ARMED)
                self.mode = int(m.custom_mode)
            elif t in ("MISSION_REQUEST", "MISSION_REQUEST_INT") and m.seq < len(self.items):
                lat, lon = self.items[m.seq]
                self.conn.mav.mission_item_int_send(1, 1, m.seq, M.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT,
                                                    M.MAV_CMD_NAV_WAYPOINT, 0, 1, 0, 0, 0, 0,
                                                    int(round(lat * 1e7)), int(round(lon * 1e7)), 0)
            elif t == "MISSION_ACK":
                self.acked = int(m.type)
            elif t == "STATUSTEXT":
                self.texts.append(str(m.text))

    def upload(self, items: list[tuple[float, float]], within_s: float = 60.0) -> None:
        """``items``: (lat, lon), the first the home item (seq 0)."""
        self.items = items
        end = time.monotonic() + within_s
        while time.monotonic() < end:
            self.acked = None
            self.conn.mav.mission_count_send(1, 1, len(items), M.MAV_MISSION_TYPE_MISSION)
            t0 = time.monotonic()
            while self.acked is None and time.monotonic() - t0 < 10.0:
                self.pump(0.2)
            if self.acked == M.MAV_MISSION_ACCEPTED:
                return
            self.pump(1.0)  # refused early in the boot ("Only 0 items are supported"): again
        raise AssertionError(f"mission upload not accepted ({self.acked}): {self.texts[-5:]}")

    def command(self, cmd: int, *p: float) -> None:
        params = list(p) + [0.0] * (7 - len(p))
        self.conn.mav.command_long_send(1, 1, cmd, 0, *params)
        self.pump(0.3)

    def start(self, within_s: float = 120.0) -> float:
        """Arm and switch to AUTO; the autopilot's time (s) at which it is in AUTO."""
        end = time.monotonic() + within_s
        while time.monotonic() < end:
            if not self.armed:
                self.command(M.MAV_CMD_COMPONENT_ARM_DISARM, 1)
            elif self.mode != ROVER_AUTO:
                self.command(M.MAV_CMD_DO_SET_MODE, M.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED, ROVER_AUTO)
            else:
                return self.boot_ms / 1000.0
            self.pump(0.5)
        raise AssertionError(f"SITL would not arm and go to AUTO: {self.texts[-5:]}")

    def close(self) -> None:
        self.conn.close()


def fly(sitl: SitlProcess, items: list[tuple[float, float]], within_s: float) -> tuple[float, Link]:
    """Autopilot seconds from AUTO to the last item reached, over the mission ``items`` (lat, lon;
    seq 0 the home), and the link (its ``track``)."""
    link = Link(sitl)
    try:
        link.conn.mav.request_data_stream_send(1, 1, M.MAV_DATA_STREAM_ALL, 10, 1)
        link.pump(1.0)
        link.upload(items)
        t0 = link.start()
        end = time.monotonic() + within_s
        while link.reached < len(items) - 1 and time.monotonic() < end:
            link.pump(0.5)
        assert link.reached == len(items) - 1, (link.reached, len(items), link.texts[-5:])
        return link.boot_ms / 1000.0 - t0, link
    finally:
        link.close()
