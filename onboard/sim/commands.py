"""Commands, message intervals, TIMESYNC and parameters of the simulated autopilot.

A mixin of :class:`onboard.sim.endpoint.MavlinkEndpoint`, split out so that each
file holds one protocol: COMMAND_LONG / COMMAND_INT with their COMMAND_ACK (arm,
modes, mission start, home, speed, REQUEST_MESSAGE, SET_MESSAGE_INTERVAL,
reboot), REQUEST_DATA_STREAM, SET_POSITION_TARGET_GLOBAL_INT and the PARAM_*
protocol, as ArduPilot Rover answers them.
"""

from __future__ import annotations

from collections.abc import Callable
from typing import TYPE_CHECKING, Any

from pymavlink.dialects.v20 import ardupilotmega as mavlink

from onboard.sim.mission_protocol import LinkLike
from onboard.sim.modes import AUTO, GUIDED, LOITER, RTL
from onboard.sim.telemetry import (
    AUTOPILOT_VERSION,
    DEFAULT_STREAMS,
    GPS_GLOBAL_ORIGIN,
    HOME_POSITION,
    MIN_INTERVAL_S,
    STREAM_GROUPS,
)

if TYPE_CHECKING:
    from onboard.sim.clock import SimClock
    from onboard.sim.vehicle import Vehicle

FORCE_MAGIC = 21196  # param2 of MAV_CMD_COMPONENT_ARM_DISARM: force
REBOOT_FORCE_MAGIC = 20190226  # param6 of PREFLIGHT_REBOOT_SHUTDOWN: reboot even when armed (param4 is refused on Rover SITL 4.7)


class CommandProtocol:
    """COMMAND_*, intervals, TIMESYNC, PARAM_*. Uses the endpoint's names declared below;
    what a command does to the boat is the vehicle's."""

    if TYPE_CHECKING:
        vehicle: Vehicle
        clock: SimClock

        def _send(self, msg: Any, link: LinkLike | None = None) -> None: ...
        def _ack(self, link: LinkLike, msg: Any, command: int, result: int) -> None: ...
        def statustext(self, severity: int, text: str) -> None: ...
        def _set_current(self, seq: int) -> None: ...
        def home_msg(self) -> Any | None: ...
        def heartbeat_msg(self) -> Any: ...
        def build(self, msgid: int, t: float) -> Any | None: ...

    def _on_heartbeat(self, link: LinkLike, msg: Any) -> None:
        pass

    def _on_timesync(self, link: LinkLike, msg: Any) -> None:
        if msg.tc1 == 0:
            now_ns = int((self.clock.now() - self.vehicle.boot_t) * 1e9)
            self._send(mavlink.MAVLink_timesync_message(now_ns, msg.ts1), link)

    # commands
    def _on_command_long(self, link: LinkLike, msg: Any) -> None:
        p = [msg.param1, msg.param2, msg.param3, msg.param4, msg.param5, msg.param6, msg.param7]
        self._command(link, msg, msg.command, p, frame=None)

    def _on_command_int(self, link: LinkLike, msg: Any) -> None:
        p = [msg.param1, msg.param2, msg.param3, msg.param4, msg.x / 1e7, msg.y / 1e7, msg.z]
        self._command(link, msg, msg.command, p, frame=msg.frame)

    def _command(self, link: LinkLike, msg: Any, cmd: int, p: list[float], frame: int | None) -> None:
        A = mavlink
        result = A.MAV_RESULT_ACCEPTED
        after: Callable[[], None] | None = None
        if cmd == A.MAV_CMD_COMPONENT_ARM_DISARM:
            force = int(round(p[1])) == FORCE_MAGIC
            if p[0] >= 0.5:
                ok, why = self.vehicle.arm(force)
                if not ok:
                    result = A.MAV_RESULT_FAILED
                    self.statustext(A.MAV_SEVERITY_CRITICAL, why)
            else:
                self.vehicle.disarm()
        elif cmd == A.MAV_CMD_DO_SET_MODE:
            if not int(p[0]) & A.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED:
                result = A.MAV_RESULT_UNSUPPORTED
            elif not self.vehicle.set_mode(int(p[1])):
                result = A.MAV_RESULT_FAILED
        elif cmd == A.MAV_CMD_MISSION_START:
            if len(self.vehicle.missions[0]) <= 1:
                result = A.MAV_RESULT_FAILED
            elif self.vehicle.mode != AUTO and not self.vehicle.set_mode(AUTO):
                result = A.MAV_RESULT_FAILED
            elif self.vehicle.mode == AUTO and self.vehicle.mission_state != "running":
                self.vehicle.start_or_resume()
        elif cmd == A.MAV_CMD_NAV_RETURN_TO_LAUNCH:
            if not self.vehicle.set_mode(RTL):
                result = A.MAV_RESULT_FAILED
        elif cmd == A.MAV_CMD_DO_SET_HOME:
            if p[0] >= 1:
                self.vehicle.set_home_here()
            else:
                self.vehicle.set_home(p[5], p[4])
        elif cmd == A.MAV_CMD_DO_CHANGE_SPEED:
            if p[1] > 0:
                self.vehicle.speed_override = float(p[1])
            else:
                result = A.MAV_RESULT_DENIED
        elif cmd == A.MAV_CMD_DO_SET_MISSION_CURRENT:
            seq = int(p[0])
            if not 0 <= seq < len(self.vehicle.missions[0]):
                result = A.MAV_RESULT_DENIED
            else:
                self._set_current(seq)
        elif cmd == A.MAV_CMD_DO_REPOSITION:
            if frame is None:
                result = A.MAV_RESULT_UNSUPPORTED  # COMMAND_INT only, as in ArduPilot
            elif self.vehicle.mode != GUIDED and not (int(p[1]) & 1 and self.vehicle.set_mode(GUIDED)):
                result = A.MAV_RESULT_DENIED
            else:
                self.vehicle.guided_to(p[5], p[4])
        elif cmd in (A.MAV_CMD_REQUEST_MESSAGE, A.MAV_CMD_REQUEST_AUTOPILOT_CAPABILITIES,
                     A.MAV_CMD_GET_MESSAGE_INTERVAL):
            result, after = self._request(link, cmd, p)
        elif cmd == A.MAV_CMD_SET_MESSAGE_INTERVAL:
            result = self._set_interval(link, int(p[0]), p[1])
        elif cmd == A.MAV_CMD_PREFLIGHT_REBOOT_SHUTDOWN:
            if int(p[0]) not in (1, 3):
                result = A.MAV_RESULT_UNSUPPORTED
            elif self.vehicle.armed and int(p[5]) != REBOOT_FORCE_MAGIC:
                result = A.MAV_RESULT_FAILED
            else:
                after = self.vehicle.reboot
        elif cmd == A.MAV_CMD_NAV_LOITER_UNLIM:
            if not self.vehicle.set_mode(LOITER):
                result = A.MAV_RESULT_FAILED
        else:
            result = A.MAV_RESULT_UNSUPPORTED
        self._ack(link, msg, cmd, result)
        if cmd == A.MAV_CMD_DO_SET_MODE and result == A.MAV_RESULT_ACCEPTED:
            # Rover announces a mode change with an immediate HEARTBEAT (the capture).
            self._send(self.heartbeat_msg())
        if after is not None:
            after()

    def _request(self, link: LinkLike, cmd: int, p: list[float]) -> tuple[int, Callable[[], None] | None]:
        """A command asking for a message (sent after the ACK): the result, and what to send."""
        A = mavlink
        result = A.MAV_RESULT_ACCEPTED
        after: Callable[[], None] | None = None
        if cmd == A.MAV_CMD_REQUEST_MESSAGE:
            mid = int(p[0])
            if mid == HOME_POSITION:
                after = (lambda: self._send(self.home_msg(), link)) if self.vehicle.home is not None else None
            elif mid in (AUTOPILOT_VERSION, *DEFAULT_STREAMS, GPS_GLOBAL_ORIGIN):
                built = self.build(mid, self.clock.now())
                after = (lambda: self._send(built, link)) if built is not None else None
            else:
                result = A.MAV_RESULT_DENIED
        elif cmd == A.MAV_CMD_REQUEST_AUTOPILOT_CAPABILITIES:
            built = self.build(AUTOPILOT_VERSION, self.clock.now())
            after = lambda: self._send(built, link)  # noqa: E731
        elif cmd == A.MAV_CMD_GET_MESSAGE_INTERVAL:
            mid = int(p[0])
            iv = link.streams.get(mid, 0.0)
            after = lambda: self._send(mavlink.MAVLink_message_interval_message(  # noqa: E731
                mid, int(iv * 1e6) if iv > 0 else -1), link)
        return result, after

    def _set_interval(self, link: LinkLike, mid: int, interval_us: float) -> int:
        known = set(DEFAULT_STREAMS) | {HOME_POSITION, GPS_GLOBAL_ORIGIN, AUTOPILOT_VERSION}
        if mid not in known:
            self.statustext(mavlink.MAV_SEVERITY_INFO, f"No ap_message for mavlink id ({mid})")
            return int(mavlink.MAV_RESULT_DENIED)
        iv = int(interval_us)
        if iv == 0:
            interval = DEFAULT_STREAMS.get(mid, 0.0)
        elif iv < 0:
            interval = 0.0
        else:
            # ArduPilot clamps (it does not refuse): at most 80 % of its loop rate.
            interval = max(MIN_INTERVAL_S, min(60.0, iv / 1e6))
        link.streams[mid] = interval
        link.next_due[mid] = self.clock.now()
        return int(mavlink.MAV_RESULT_ACCEPTED)

    def _on_request_data_stream(self, link: LinkLike, msg: Any) -> None:
        groups = list(STREAM_GROUPS) if msg.req_stream_id == mavlink.MAV_DATA_STREAM_ALL else \
            [msg.req_stream_id]
        for g in groups:
            for mid in STREAM_GROUPS.get(g, ()):
                if msg.start_stop and msg.req_message_rate > 0:
                    link.streams[mid] = max(MIN_INTERVAL_S, 1.0 / msg.req_message_rate)
                else:
                    link.streams[mid] = 0.0
                link.next_due[mid] = self.clock.now()

    def _on_set_position_target_global_int(self, link: LinkLike, msg: Any) -> None:
        if self.vehicle.mode == GUIDED and not (msg.type_mask & 0b111):
            self.vehicle.guided_to(msg.lon_int / 1e7, msg.lat_int / 1e7)

    # parameters
    def _param_msg(self, index: int, name: str, value: float, ptype: int) -> Any:
        return mavlink.MAVLink_param_value_message(name.encode(), value, ptype, len(self.vehicle.params), index)

    def _on_param_request_list(self, link: LinkLike, msg: Any) -> None:
        for i, p in enumerate(self.vehicle.params):
            self._send(self._param_msg(i, p.name, p.value, p.ptype), link)

    def _on_param_request_read(self, link: LinkLike, msg: Any) -> None:
        if msg.param_index >= 0:
            p = self.vehicle.params.by_index(msg.param_index)
            if p is not None:
                self._send(self._param_msg(msg.param_index, p.name, p.value, p.ptype), link)
            return
        name = _param_name(msg.param_id)
        found = self.vehicle.params.by_name(name)
        if found is not None:
            i, p = found
            self._send(self._param_msg(i, p.name, p.value, p.ptype), link)

    def _on_param_set(self, link: LinkLike, msg: Any) -> None:
        name = _param_name(msg.param_id)
        p = self.vehicle.params.set(name, float(msg.param_value))
        if p is None:
            self.statustext(mavlink.MAV_SEVERITY_WARNING, f"Param write denied ({name})"[:50])
            return
        if name == "WP_SPEED":
            self.vehicle.speed_override = None
        self._send(self._param_msg(65535, p.name, p.value, p.ptype))


def _param_name(raw: Any) -> str:
    if isinstance(raw, bytes):
        raw = raw.decode("ascii", "replace")
    return str(raw).split("\x00", 1)[0]
