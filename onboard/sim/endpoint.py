"""The simulated autopilot's MAVLink side: links, streams, commands and missions.

Transport-free: :meth:`MavlinkEndpoint.handle` takes a decoded message and the
link it came on; replies and streams go out through :class:`LinkLike` objects.
The handlers live in the mixins (commands, intervals and parameters in
:mod:`onboard.sim.commands`, the mission protocol in
:mod:`onboard.sim.mission_protocol`); what they do to the boat is the
:class:`~onboard.sim.vehicle.Vehicle`'s, and what the streams report is built from
its state by :mod:`onboard.sim.telemetry`. As on ArduPilot, nothing goes out
while the link is down (a fault) or the vehicle is still booting. (The transports
under it, URLs and their channels, are :mod:`onboard.sim.mavlink_io`'s.)
"""

from __future__ import annotations

import math
from typing import Any

from pymavlink.dialects.v20 import ardupilotmega as mavlink

from onboard.sim import telemetry
from onboard.sim.commands import CommandProtocol
from onboard.sim.mission_protocol import LinkLike, MissionProtocol, Upload
from onboard.sim.telemetry import DEFAULT_STREAMS, GPS_GLOBAL_ORIGIN, HEARTBEAT
from onboard.sim.vehicle import Vehicle


class MavlinkEndpoint(CommandProtocol, MissionProtocol):
    """Speaks MAVLink for one :class:`Vehicle` on any number of links."""

    def __init__(self, vehicle: Vehicle) -> None:
        self.vehicle = vehicle
        self.clock = vehicle.clock
        self.links: list[LinkLike] = []
        self._reset()
        vehicle.on_boot.append(self._on_boot)
        vehicle.on_statustext.append(self.statustext)
        vehicle.on_item_reached.append(self._on_item_reached)

    def _reset(self) -> None:
        self.uploads: dict[int, Upload] = {}
        self._home_sent: tuple[float, float] | None = None
        self.last_timesync_t = self.clock.now()

    def _on_boot(self) -> None:
        """The vehicle (re)booted: transfers gone, fresh streams, home announced anew."""
        self._reset()
        for link in self.links:
            reset_streams(link, self.last_timesync_t)

    def add_link(self, link: LinkLike) -> None:
        reset_streams(link, self.clock.now())
        self.links.append(link)

    def remove_link(self, link: LinkLike) -> None:
        if link in self.links:
            self.links.remove(link)
        self.uploads = {k: u for k, u in self.uploads.items() if u.link is not link}

    @property
    def link_up(self) -> bool:
        return self.clock.now() >= self.vehicle.faults.link_down_until

    def snapshot(self) -> dict[str, Any]:
        return self.vehicle.snapshot(link_up=self.link_up, links=len(self.links))

    # -- sending ------------------------------------------------------------------------

    def _send(self, msg: Any, link: LinkLike | None = None) -> None:
        if not self.link_up or not self.vehicle.booted:
            return
        for lk in (self.links if link is None else [link]):
            lk.send(msg)

    def statustext(self, severity: int, text: str) -> None:
        self._send(mavlink.MAVLink_statustext_message(severity, text.encode()[:50], 0, 0))

    def _ack(self, link: LinkLike, msg: Any, command: int, result: int) -> None:
        self._send(mavlink.MAVLink_command_ack_message(
            command, result, 0, 0, msg.get_srcSystem(), msg.get_srcComponent()), link)

    def _on_item_reached(self, seq: int) -> None:
        self._send(mavlink.MAVLink_mission_item_reached_message(seq))

    def _set_current(self, seq: int) -> None:
        self.vehicle.set_current(seq)
        self._send(self.mission_current_msg())

    # -- periodic messages --------------------------------------------------------------

    def mission_current_msg(self) -> Any:
        return telemetry.mission_current_msg(self.vehicle)

    def heartbeat_msg(self) -> Any:
        return telemetry.heartbeat_msg(self.vehicle)

    def build(self, msgid: int, t: float) -> Any | None:
        """The message ``msgid`` as it stands at simulated time ``t`` (None: not now)."""
        return telemetry.build(self.vehicle, msgid, t)

    def home_msg(self) -> Any | None:
        return telemetry.home_msg(self.vehicle)

    def periodic(self, t: float) -> None:
        """Send whatever is due on every link."""
        v = self.vehicle
        if not self.link_up or not v.booted:
            for link in self.links:
                for mid, due in link.next_due.items():
                    if due <= t:
                        link.next_due[mid] = t + link.streams.get(mid, 1.0)
            return
        if v.home is not None and v.home != self._home_sent:
            self._home_sent = v.home
            msg = self.home_msg()
            origin = self.build(GPS_GLOBAL_ORIGIN, t)
            if origin is not None:
                self._send(origin)
            self._send(msg)
        if t - self.last_timesync_t >= 10.0:
            self.last_timesync_t = t
            self._send(mavlink.MAVLink_timesync_message(0, int((t - v.boot_t) * 1e9)))
        cache: dict[int, Any] = {}
        for link in self.links:
            due_now = []
            for mid, interval in link.streams.items():
                if interval <= 0:
                    continue
                due = link.next_due.get(mid, t)
                if due > t:
                    continue
                nxt = due + interval
                link.next_due[mid] = nxt if nxt > t else t + interval
                due_now.append(mid)
            # On a link without room some are skipped: the one sent longest ago goes
            # first, so that no stream starves behind the others (ArduPilot takes its
            # streams in turn too).
            sent_at = link.last_sent
            for mid in sorted(due_now, key=lambda k: sent_at.get(k, -math.inf)):
                if mid not in cache:
                    cache[mid] = self.build(mid, t)
                m = cache[mid]
                if m is None:
                    continue
                if mid == HEARTBEAT:  # never skipped: a link without it is a link lost
                    link.send(m)
                    sent_at[mid] = t
                elif link.send_stream(m):
                    sent_at[mid] = t

    def next_stream_time(self) -> float:
        """Earliest simulated time at which some stream is due."""
        best = math.inf
        for link in self.links:
            for mid, interval in link.streams.items():
                if interval > 0:
                    best = min(best, link.next_due.get(mid, 0.0))
        return best

    # -- incoming -----------------------------------------------------------------------

    def handle(self, link: LinkLike, msg: Any) -> None:
        """Process one message received on ``link``."""
        if not self.link_up or not self.vehicle.booted:
            return  # not listening: link down or still booting
        name = msg.get_type()
        tgt_sys = getattr(msg, "target_system", None)
        if tgt_sys not in (None, 0, 1):
            return
        handler = getattr(self, f"_on_{name.lower()}", None)
        if handler is not None:
            handler(link, msg)


def reset_streams(link: LinkLike, t: float) -> None:
    """Back to the rates a fresh link gets (after connect or reboot)."""
    link.streams.clear()
    link.streams.update(DEFAULT_STREAMS)
    link.next_due.clear()
    link.last_sent.clear()
    for mid in link.streams:
        # One burst a second, as Rover sends its 1 Hz group (and one wake-up here).
        link.next_due[mid] = t
