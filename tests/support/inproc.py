"""The simulator in-process with a hand-driven clock: fast, deterministic tests.

::

    sim = InProcessSim(SimConfig(map_path=MAP))
    gcs = sim.gcs()                      # a fake MAVLink channel, messages go both ways
    sim.run_until(5.0)                   # boot, GPS fix
    gcs.send(gcs.mav.command_long_encode(1, 1, 176, 0, 1, 4, 0, 0, 0, 0, 0))
    ack = gcs.wait_for("COMMAND_ACK", 1.0)

Simulated time only moves when the test moves it (:meth:`InProcessSim.run_until`),
so nothing sleeps and every run is the same. Sensors write to ptys as usual.
"""

from __future__ import annotations

from collections.abc import Callable
from typing import Any

from pymavlink.dialects.v20 import ardupilotmega as mavlink

from onboard.sim.clock import SimClock
from onboard.sim.endpoint import MavlinkEndpoint
from onboard.sim.runner import SimConfig, Simulator
from onboard.sim.vehicle import Vehicle


class ManualClock(SimClock):
    """A :class:`SimClock` whose simulated time is set by the test."""

    def __init__(self) -> None:
        super().__init__(1.0)
        self.t = 0.0

    def now(self) -> float:
        return self.t

    def target(self) -> float:
        return self.t

    def advance_to(self, t_sim: float) -> None:
        pass  # the test moves this clock


class FakeGcs:
    """A MAVLink channel wired straight into the autopilot (sysid 245, compid 190 like MAVSDK)."""

    def __init__(self, sim: InProcessSim, sysid: int = 245, compid: int = 190) -> None:
        self.sim = sim
        self.name = f"fake-gcs-{sysid}"
        self.streams: dict[int, float] = {}
        self.next_due: dict[int, float] = {}
        self.last_sent: dict[int, float] = {}
        self.mav = mavlink.MAVLink(None, srcSystem=sysid, srcComponent=compid)
        self._vehicle_mav = mavlink.MAVLink(None, srcSystem=1, srcComponent=1)
        self._decoder = mavlink.MAVLink(None)
        self.inbox: list[tuple[float, Any]] = []  # (t_sim, message) from the vehicle
        self._read = 0
        sim.sim.mavlink.add_link(self)

    # LinkLike: the vehicle's side
    def send(self, msg: Any) -> None:
        # Round-trip through bytes so tests see exactly what goes on the wire.
        data = msg.pack(self._vehicle_mav)
        for m in self._decoder.parse_buffer(data) or []:
            self.inbox.append((self.sim.clock.t, m))

    def send_stream(self, msg: Any) -> bool:
        self.send(msg)  # no wire, no congestion
        return True

    # the test's side
    def send_to_vehicle(self, msg: Any) -> None:
        data = msg.pack(self.mav)
        for m in self._decoder.parse_buffer(data) or []:
            self.sim.sim.mavlink.handle(self, m)

    def received(self, type_: str | None = None) -> list[Any]:
        return [m for _, m in self.inbox if type_ is None or m.get_type() == type_]

    def wait_for(self, type_: str, within_s: float, pred: Callable[[Any], bool] | None = None,
                 step_s: float = 0.05) -> Any:
        """Advance simulated time until a new ``type_`` message (matching ``pred``) arrives."""
        deadline = self.sim.clock.t + within_s
        while True:
            while self._read < len(self.inbox):
                _, m = self.inbox[self._read]
                self._read += 1
                if m.get_type() == type_ and (pred is None or pred(m)):
                    return m
            if self.sim.clock.t >= deadline:
                raise AssertionError(f"no {type_} within {within_s} simulated s")
            self.sim.run_until(min(deadline, self.sim.clock.t + step_s))

    def upload_mission(self, waypoints: list[tuple[float, float]]) -> None:
        """Upload NAV_WAYPOINTs ``(lat, lon)`` after a placeholder home item, as a GCS does."""
        items = [(0.0, 0.0), *waypoints]
        self.send_to_vehicle(mavlink.MAVLink_mission_count_message(1, 1, len(items), 0))
        for _ in items:
            m = self.wait_for("MISSION_REQUEST", 1.0)
            lat, lon = items[m.seq]
            self.send_to_vehicle(mavlink.MAVLink_mission_item_int_message(
                1, 1, m.seq, mavlink.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT, mavlink.MAV_CMD_NAV_WAYPOINT,
                0, 1, 0, 0, 0, 0, int(lat * 1e7), int(lon * 1e7), 0, 0))
        ack = self.wait_for("MISSION_ACK", 1.0)
        if ack.type != mavlink.MAV_MISSION_ACCEPTED:
            raise AssertionError(f"mission upload refused: MISSION_ACK type {ack.type}")

    def start_mission(self) -> None:
        """HOLD, arm, AUTO: what a GCS sends to start an uploaded mission."""
        for p1, p2, cmd in ((1, 4, mavlink.MAV_CMD_DO_SET_MODE), (1, 0, mavlink.MAV_CMD_COMPONENT_ARM_DISARM),
                            (1, 10, mavlink.MAV_CMD_DO_SET_MODE)):
            self.send_to_vehicle(mavlink.MAVLink_command_long_message(1, 1, cmd, 0, p1, p2, 0, 0, 0, 0, 0))

    def mark(self) -> None:
        """Forget what was received so far (for :meth:`wait_for`)."""
        self._read = len(self.inbox)


class InProcessSim:
    def __init__(self, cfg: SimConfig) -> None:
        self.clock = ManualClock()
        self.sim = Simulator(cfg, clock=self.clock)

    def gcs(self, sysid: int = 245, compid: int = 190) -> FakeGcs:
        return FakeGcs(self, sysid, compid)

    def run_until(self, t: float, step_s: float = 0.05) -> None:
        """Advance simulated time to ``t`` in steps (events run in order inside each)."""
        while self.clock.t < t:
            nxt = self.clock.t + step_s
            self.clock.t = t if nxt >= t - 1e-9 else nxt
            self.sim.run_due(self.clock.t)

    def close(self) -> None:
        import asyncio

        asyncio.run(self.sim.close())

    @property
    def vehicle(self) -> Vehicle:
        return self.sim.vehicle

    @property
    def mavlink(self) -> MavlinkEndpoint:
        return self.sim.mavlink
