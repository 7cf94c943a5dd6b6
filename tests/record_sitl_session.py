"""Record a conversation with the real ArduPilot Rover SITL into tests/data (not a test module).

    .venv/bin/python tests/record_sitl_session.py     # needs ../shared/sitl/ardurover

What a crew's tools ask of a freshly booted autopilot, in order, from its first
moment: a mission upload (refused while storage is not up), arming and AUTO before
the EKF uses GPS, then — once it says it is ready — upload, HOLD, arm, AUTO, a
reboot without and with the wrong and the right force magic. Both directions are
written as tlogs (``sitl_boot_gcs_to_vehicle.tlog``, ``sitl_boot_vehicle_to_gcs.tlog``)
that ``test_sim_sitl_replay.py`` replays against the simulator.
"""

from __future__ import annotations

import struct
import sys
import time
from pathlib import Path
from typing import Any

from pymavlink import mavutil

sys.path.insert(0, str(Path(__file__).resolve().parent))
from executor_backend import sim_home
from support.sitl import SitlProcess, find_binary

M = mavutil.mavlink
DATA = Path(__file__).parent / "data"
SPEEDUP = 5.0


class Recorder:
    def __init__(self, conn: Any) -> None:
        self.conn = conn
        self.out_up = open(DATA / "sitl_boot_gcs_to_vehicle.tlog", "wb")
        self.out_down = open(DATA / "sitl_boot_vehicle_to_gcs.tlog", "wb")
        self.mav = M.MAVLink(None, srcSystem=255, srcComponent=190)
        self.ekf = 0
        self.prearm = False

    @staticmethod
    def _write(f: Any, buf: bytes) -> None:
        f.write(struct.pack(">Q", int(time.time() * 1e6)) + buf)

    def send(self, msg: Any) -> None:
        buf = msg.pack(self.mav)
        self._write(self.out_up, buf)
        self.conn.write(buf)

    def pump(self, seconds: float) -> list[Any]:
        end = time.monotonic() + seconds
        got = []
        while time.monotonic() < end:
            m = self.conn.recv_match(blocking=True, timeout=0.1)
            if m is None or m.get_srcSystem() != 1:
                continue
            self._write(self.out_down, m.get_msgbuf())
            got.append(m)
            if m.get_type() == "EKF_STATUS_REPORT":
                self.ekf = m.flags
            elif m.get_type() == "SYS_STATUS":
                self.prearm = bool(m.onboard_control_sensors_health & M.MAV_SYS_STATUS_PREARM_CHECK)
            elif m.get_type() in ("MISSION_REQUEST", "MISSION_REQUEST_INT"):
                lat, lon = self.items[m.seq]
                self.send(M.MAVLink_mission_item_int_message(
                    1, 1, m.seq, 0 if m.seq == 0 else 6, 16, 0, 1, 0, 0, 0, 0,
                    int(lat * 1e7), int(lon * 1e7), 0))
        return got

    def command(self, cmd: int, *p: float, wait_s: float = 0.6) -> None:
        params = list(p) + [0.0] * (7 - len(p))
        self.send(M.MAVLink_command_long_message(1, 1, cmd, 0, *params))
        self.pump(wait_s)

    def upload(self, items: list[tuple[float, float]]) -> None:
        self.items = items
        self.send(M.MAVLink_mission_count_message(1, 1, len(items)))
        self.pump(1.0)


def main() -> None:
    binary = find_binary()
    assert binary is not None, "no SITL at ../shared/sitl/ardurover"
    lon, lat = sim_home()
    items = [(lat, lon)] + [(lat + 1e-4 * k, lon) for k in range(1, 4)]
    # Started here at 5x: the recording begins at the autopilot's first moment.
    sitl = SitlProcess.__new__(SitlProcess)
    import subprocess
    import tempfile

    from support.sitl import _claim_instance

    n, lock = _claim_instance()
    wd = Path(tempfile.mkdtemp(prefix="riverine-sitl-rec-"))
    defaults = ",".join(str(binary.parent / f) for f in ("rover.parm", "motorboat.parm"))
    proc = subprocess.Popen([str(binary), "--model", "motorboat", "-I", str(n), "--home", f"{lat},{lon},0,0",
                             "--speedup", f"{SPEEDUP:g}", "--defaults", defaults], cwd=wd,
                            stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    SitlProcess.__init__(sitl, proc, n, wd, lock, SPEEDUP)
    try:
        conn = sitl._connect(time.monotonic() + 30)
        r = Recorder(conn)
        r.pump(0.2)
        r.upload(items)  # storage not up yet
        r.pump(1.0)
        r.command(M.MAV_CMD_DO_SET_MODE, 1, 4)
        r.command(M.MAV_CMD_COMPONENT_ARM_DISARM, 1)  # too early
        r.upload(items)
        while not r.prearm:
            r.pump(0.5)
        r.command(M.MAV_CMD_COMPONENT_ARM_DISARM, 1)  # armed, EKF not using GPS yet
        r.command(M.MAV_CMD_DO_SET_MODE, 1, 10)  # AUTO refused
        r.command(M.MAV_CMD_COMPONENT_ARM_DISARM, 0)
        while not (r.ekf & 0x10 and not r.ekf & 0x80):
            r.pump(0.5)
        r.command(M.MAV_CMD_DO_SET_MODE, 1, 4)
        r.command(M.MAV_CMD_COMPONENT_ARM_DISARM, 1)
        r.command(M.MAV_CMD_DO_SET_MODE, 1, 10)
        r.pump(2.0)
        r.command(M.MAV_CMD_PREFLIGHT_REBOOT_SHUTDOWN, 1)  # refused: armed
        r.command(M.MAV_CMD_PREFLIGHT_REBOOT_SHUTDOWN, 1, 0, 0, 20190226)  # param4: refused
        r.command(M.MAV_CMD_DO_SET_MODE, 1, 4)
        r.command(M.MAV_CMD_COMPONENT_ARM_DISARM, 0)
        r.out_up.close()
        r.out_down.close()
        conn.close()
    finally:
        sitl.stop()


if __name__ == "__main__":
    main()
