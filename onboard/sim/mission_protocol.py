"""The mission protocol of the simulated autopilot: upload, download, clear, set-current.

A mixin of :class:`onboard.sim.endpoint.MavlinkEndpoint`, split out so that each
file holds one protocol; what is stored, and what storing it does to a running
mission, is the vehicle's (:meth:`~onboard.sim.vehicle.Vehicle.store_mission`). ArduPilot pulls an upload item by item (MISSION_REQUEST),
answers every error with a MISSION_ACK, keeps item 0 as home and runs one
transfer at a time; the retry timers run on wall time (``time.monotonic``)
because they talk to a client that lives in real time.
"""

from __future__ import annotations

import time
from dataclasses import dataclass, field
from typing import TYPE_CHECKING, Any, Protocol

from pymavlink.dialects.v20 import ardupilotmega as mavlink

from onboard.sim.mission_run import MissionItem
from onboard.sim.modes import GUIDED
from onboard.sim.vehicle import Vehicle

if TYPE_CHECKING:
    from onboard.sim.clock import SimClock

_SUPPORTED_ITEM_CMDS = {16, 17, 19, 20, 21, 22, 31, 93, 112, 113, 114, 177, 178, 179, 181, 183, 184,
                        189, 200, 201, 203, 205, 206, 211, 214, 215, 216, 217, 218, 3000, 3001}
_GLOBAL_FRAMES = {mavlink.MAV_FRAME_GLOBAL, mavlink.MAV_FRAME_GLOBAL_RELATIVE_ALT,
                  mavlink.MAV_FRAME_GLOBAL_INT, mavlink.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT,
                  mavlink.MAV_FRAME_GLOBAL_TERRAIN_ALT, mavlink.MAV_FRAME_GLOBAL_TERRAIN_ALT_INT,
                  mavlink.MAV_FRAME_MISSION}
_INT_TO_FLOAT_FRAME = {mavlink.MAV_FRAME_GLOBAL_INT: mavlink.MAV_FRAME_GLOBAL,
                       mavlink.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT: mavlink.MAV_FRAME_GLOBAL_RELATIVE_ALT,
                       mavlink.MAV_FRAME_GLOBAL_TERRAIN_ALT_INT: mavlink.MAV_FRAME_GLOBAL_TERRAIN_ALT}


class LinkLike(Protocol):
    """One MAVLink channel (a TCP client, a UDP peer)."""

    name: str
    streams: dict[int, float]
    next_due: dict[int, float]
    last_sent: dict[int, float]  # stream message id -> simulated time it last went out

    def send(self, msg: Any) -> None: ...

    def send_stream(self, msg: Any) -> bool:
        """A periodic telemetry message: skipped while the link has no room (ArduPilot's
        rule); whether it went."""


@dataclass
class Upload:
    """An upload in progress on one link (ArduPilot pulls items one by one)."""

    link: LinkLike
    sysid: int
    compid: int
    mission_type: int
    count: int
    items: list[MissionItem] = field(default_factory=list)
    last_request_wall: float = 0.0
    started_wall: float = 0.0
    retries: int = 0


class MissionProtocol:
    """MISSION_* messages. Uses the endpoint's names declared below."""

    if TYPE_CHECKING:
        vehicle: Vehicle
        clock: SimClock
        uploads: dict[int, Upload]

        def _send(self, msg: Any, link: LinkLike | None = None) -> None: ...
        def statustext(self, severity: int, text: str) -> None: ...
        def _set_current(self, seq: int) -> None: ...
        def _param_msg(self, index: int, name: str, value: float, ptype: int) -> Any: ...

    # mission protocol
    def _mission_ack(self, link: LinkLike, sysid: int, compid: int, result: int, mtype: int) -> None:
        self._send(mavlink.MAVLink_mission_ack_message(sysid, compid, result, mtype), link)

    def _on_mission_count(self, link: LinkLike, msg: Any) -> None:
        mtype = getattr(msg, "mission_type", 0)
        sysid, compid = msg.get_srcSystem(), msg.get_srcComponent()
        if mtype not in self.vehicle.missions:
            self._mission_ack(link, sysid, compid, mavlink.MAV_MISSION_UNSUPPORTED, mtype)
            return
        if self.clock.now() < self.vehicle.storage_t:
            # Rover SITL in its first moments: mission storage not up yet.
            self.statustext(mavlink.MAV_SEVERITY_WARNING, "Only 0 items are supported")
            self._mission_ack(link, sysid, compid, mavlink.MAV_MISSION_NO_SPACE, mtype)
            return
        if msg.count > self.vehicle.max_mission_items:
            self._mission_ack(link, sysid, compid, mavlink.MAV_MISSION_NO_SPACE, mtype)
            return
        if msg.count == 0:
            if mtype in self.uploads and self.uploads[mtype].link is link:
                del self.uploads[mtype]
            self.vehicle.clear_mission(mtype)
            self._mission_ack(link, sysid, compid, mavlink.MAV_MISSION_ACCEPTED, mtype)
            return
        busy = self.uploads.get(mtype)
        if busy is not None and (busy.link is not link or busy.sysid != sysid):
            # One transfer at a time, as ArduPilot: the other ground station is refused.
            self._mission_ack(link, sysid, compid, mavlink.MAV_MISSION_DENIED, mtype)
            return
        now = time.monotonic()
        self.uploads[mtype] = Upload(link, sysid, compid, mtype, msg.count, [], now, now)
        self._request_next(self.uploads[mtype])

    def _request_next(self, up: Upload) -> None:
        up.last_request_wall = time.monotonic()
        # ArduPilot asks with MISSION_REQUEST (not _INT) and accepts either item form.
        self._send(mavlink.MAVLink_mission_request_message(up.sysid, up.compid, len(up.items),
                                                           up.mission_type), up.link)

    def _on_mission_item_int(self, link: LinkLike, msg: Any) -> None:
        self._receive_item(link, msg, int(msg.x), int(msg.y))

    def _on_mission_item(self, link: LinkLike, msg: Any) -> None:
        self._receive_item(link, msg, int(round(msg.x * 1e7)), int(round(msg.y * 1e7)))

    def _receive_item(self, link: LinkLike, msg: Any, x: int, y: int) -> None:
        mtype = getattr(msg, "mission_type", 0)
        up = self.uploads.get(mtype)
        if up is None or up.link is not link:
            if msg.current == 2 and self.vehicle.mode == GUIDED:  # guided-mode waypoint (legacy GCS)
                self.vehicle.guided_to(y / 1e7, x / 1e7)
                self._mission_ack(link, msg.get_srcSystem(), msg.get_srcComponent(),
                                  mavlink.MAV_MISSION_ACCEPTED, mtype)
            return
        if msg.seq != len(up.items):
            # Out of sequence: ask again for the one we need (ArduPilot does the same).
            self._request_next(up)
            return
        err = None
        if mtype == 0 and msg.seq > 0:
            if msg.command not in _SUPPORTED_ITEM_CMDS:
                err = mavlink.MAV_MISSION_UNSUPPORTED
            elif msg.frame not in _GLOBAL_FRAMES:
                err = mavlink.MAV_MISSION_UNSUPPORTED_FRAME
            elif msg.command in (16, 17, 19, 21, 31, 179) and not (-900000000 <= x <= 900000000):
                err = mavlink.MAV_MISSION_INVALID_PARAM5_X
            elif msg.command in (16, 17, 19, 21, 31, 179) and not (-1800000000 <= y <= 1800000000):
                err = mavlink.MAV_MISSION_INVALID_PARAM6_Y
        if err is not None:
            del self.uploads[mtype]
            self._mission_ack(link, up.sysid, up.compid, err, mtype)
            return
        frame = _INT_TO_FLOAT_FRAME.get(msg.frame, msg.frame)
        up.items.append(MissionItem(msg.seq, frame, msg.command, 0, msg.autocontinue, msg.param1,
                                    msg.param2, msg.param3, msg.param4, x, y, msg.z, mtype))
        if len(up.items) < up.count:
            up.retries = 0
            self._request_next(up)
            return
        del self.uploads[mtype]
        self.vehicle.store_mission(mtype, up.items)
        self._mission_ack(link, up.sysid, up.compid, mavlink.MAV_MISSION_ACCEPTED, mtype)
        if mtype == 0:
            self.statustext(mavlink.MAV_SEVERITY_INFO, "Flight plan received")
            self._send(self._param_msg(65535, "MIS_TOTAL", float(len(up.items)), 4))

    def _on_mission_clear_all(self, link: LinkLike, msg: Any) -> None:
        mtype = getattr(msg, "mission_type", 0)
        types = list(self.vehicle.missions) if mtype == mavlink.MAV_MISSION_TYPE_ALL else [mtype]
        for mt in types:
            if mt in self.vehicle.missions:
                self.vehicle.clear_mission(mt)
        self._mission_ack(link, msg.get_srcSystem(), msg.get_srcComponent(), mavlink.MAV_MISSION_ACCEPTED,
                          mtype)

    def _on_mission_request_list(self, link: LinkLike, msg: Any) -> None:
        mtype = getattr(msg, "mission_type", 0)
        if mtype not in self.vehicle.missions:
            self._mission_ack(link, msg.get_srcSystem(), msg.get_srcComponent(),
                              mavlink.MAV_MISSION_UNSUPPORTED, mtype)
            return
        self._send(mavlink.MAVLink_mission_count_message(msg.get_srcSystem(), msg.get_srcComponent(),
                                                         len(self.vehicle.missions[mtype]), mtype), link)

    def _on_mission_request_int(self, link: LinkLike, msg: Any) -> None:
        self._send_item(link, msg, as_int=True)

    def _on_mission_request(self, link: LinkLike, msg: Any) -> None:
        self._send_item(link, msg, as_int=False)

    def _send_item(self, link: LinkLike, msg: Any, as_int: bool) -> None:
        mtype = getattr(msg, "mission_type", 0)
        items = self.vehicle.missions.get(mtype)
        if items is None or not 0 <= msg.seq < len(items):
            self._mission_ack(link, msg.get_srcSystem(), msg.get_srcComponent(),
                              mavlink.MAV_MISSION_INVALID_SEQUENCE, mtype)
            return
        it = items[msg.seq]
        current = 1 if (mtype == 0 and msg.seq == self.vehicle.cur and self.vehicle.cur > 0) else 0
        if as_int:
            out = mavlink.MAVLink_mission_item_int_message(
                msg.get_srcSystem(), msg.get_srcComponent(), it.seq, it.frame, it.command, current,
                it.autocontinue, it.p1, it.p2, it.p3, it.p4, it.x, it.y, it.z, mtype)
        else:
            out = mavlink.MAVLink_mission_item_message(
                msg.get_srcSystem(), msg.get_srcComponent(), it.seq, it.frame, it.command, current,
                it.autocontinue, it.p1, it.p2, it.p3, it.p4, it.x / 1e7, it.y / 1e7, it.z, mtype)
        self._send(out, link)

    def _on_mission_set_current(self, link: LinkLike, msg: Any) -> None:
        if 0 <= msg.seq < len(self.vehicle.missions[0]):
            self._set_current(msg.seq)

    def _on_mission_ack(self, link: LinkLike, msg: Any) -> None:
        pass  # end of a download

    def protocol_timers(self) -> None:
        """Re-request missing upload items; give up after 8 s of silence (wall time)."""
        now = time.monotonic()
        for mtype, up in list(self.uploads.items()):
            if now - up.last_request_wall < 1.0:
                continue
            up.retries += 1
            if up.retries > 8:
                del self.uploads[mtype]
                self._mission_ack(up.link, up.sysid, up.compid, mavlink.MAV_MISSION_OPERATION_CANCELLED, mtype)
                continue
            self._request_next(up)
