"""CPU cost of ``riverine sim`` at 1x and 20x (target: <= 10 % of one core at 1x).

Runs the real simulator as a subprocess with a realistic load: a pymavlink client
that asks for GLOBAL_POSITION_INT at 10 Hz (as the daemon does), a reader on the
depth pty, the boat armed and flying a survey mission. CPU is the child's
user+system time (from /proc) over a measurement window after a warm-up.

    python benchmarks/sim.py [--window 20] [--speedups 1,20] [--json]
"""

from __future__ import annotations

import argparse
import json
import os
import sys
import threading
import time
from pathlib import Path
from typing import Any

from pymavlink import mavutil

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT))
sys.path.insert(0, str(ROOT / "tests"))  # the test support (tests/support/)

from support.missiongen import river_survey  # noqa: E402

from onboard.sim.launcher import SimProcess  # noqa: E402
from onboard.sim.river import River  # noqa: E402

MAP = ROOT / "tests" / "data" / "rhine_ketsch_mannheim_de.geojson"
M = mavutil.mavlink
TICKS = os.sysconf("SC_CLK_TCK")


def cpu_seconds(pid: int) -> float:
    fields = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()
    return (int(fields[11]) + int(fields[12])) / TICKS  # utime, stime


def drain(path: str, stop: threading.Event, counter: list[int]) -> None:
    fd = os.open(path, os.O_RDONLY | os.O_NOCTTY | os.O_NONBLOCK)
    try:
        while not stop.is_set():
            try:
                counter[0] += len(os.read(fd, 4096))
            except BlockingIOError:
                time.sleep(0.02)
            except OSError:
                break
    finally:
        os.close(fd)


def ack(conn: Any, cmd: int, *p: float) -> None:
    conn.mav.command_long_send(1, 1, cmd, 0, *(list(p) + [0.0] * (7 - len(p))))
    deadline = time.monotonic() + 5
    while time.monotonic() < deadline:
        m = conn.recv_match(type="COMMAND_ACK", blocking=True, timeout=0.5)
        if m is not None and m.command == cmd:
            return
    raise RuntimeError(f"no COMMAND_ACK for {cmd}")


def measure(speedup: float, window_s: float) -> dict[str, Any]:
    with SimProcess.start(MAP, speedup=speedup, truth=False) as sim:
        conn = mavutil.mavlink_connection(sim.pymavlink_url, source_system=250, dialect="ardupilotmega")
        conn.wait_heartbeat(timeout=10)
        stop = threading.Event()
        nbytes = [0]
        reader = threading.Thread(target=drain, args=(sim.depth_path, stop, nbytes), daemon=True,
                                  name="depth-reader")
        reader.start()
        received = [0]
        alive = threading.Event()

        def pump() -> None:
            while not stop.is_set():
                if conn.recv_match(blocking=True, timeout=0.2) is not None:
                    received[0] += 1
                    alive.set()

        # Set up on this thread, then let a pump thread consume everything.
        while True:
            m = conn.recv_match(type="GPS_RAW_INT", blocking=True, timeout=1)
            if m is not None and m.fix_type >= 3:
                break
        ack(conn, M.MAV_CMD_SET_MESSAGE_INTERVAL, M.MAVLINK_MSG_ID_GLOBAL_POSITION_INT, 100_000)
        wps = river_survey(River.load(MAP), 100, per_line=25)
        conn.mav.mission_count_send(1, 1, len(wps) + 1, 0)
        items = [(0.0, 0.0)] + wps
        while True:
            m = conn.recv_match(type=["MISSION_REQUEST", "MISSION_ACK"], blocking=True, timeout=5)
            if m is None or m.get_type() == "MISSION_ACK":
                break
            lat, lon = items[m.seq]
            conn.mav.mission_item_int_send(1, 1, m.seq, 6, 16, 0, 1, 0, 0, 0, 0,
                                           int(lat * 1e7), int(lon * 1e7), 0, 0)
        ack(conn, M.MAV_CMD_DO_SET_MODE, 1, 4)
        ack(conn, M.MAV_CMD_COMPONENT_ARM_DISARM, 1)
        ack(conn, M.MAV_CMD_DO_SET_MODE, 1, 10)
        pumper = threading.Thread(target=pump, daemon=True, name="mavlink-pump")
        pumper.start()
        time.sleep(1.0)  # warm-up
        c0, w0, r0, b0 = cpu_seconds(sim.proc.pid), time.monotonic(), received[0], nbytes[0]
        s0 = sim.state()
        time.sleep(window_s)
        c1, w1, r1, b1 = cpu_seconds(sim.proc.pid), time.monotonic(), received[0], nbytes[0]
        s1 = sim.state()
        stop.set()
        pumper.join(2)
        reader.join(2)
        conn.close()
        wall = w1 - w0
        return {
            "speedup": speedup,
            "window_s": round(wall, 2),
            "cpu_pct_of_one_core": round(100.0 * (c1 - c0) / wall, 2),
            "mavlink_msgs_per_s": round((r1 - r0) / wall, 1),
            "depth_bytes_per_s": round((b1 - b0) / wall, 1),
            "loop_wakeups_per_s": round((s1["wakeups"] - s0["wakeups"]) / wall, 1),
            "sim_s_per_wall_s": round((s1["t_sim_s"] - s0["t_sim_s"]) / wall, 2),
            "mission_seq_reached": s1["mission_seq"],
        }


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--window", type=float, default=20.0, help="measurement window, wall seconds")
    ap.add_argument("--speedups", default="1,20")
    ap.add_argument("--json", action="store_true")
    args = ap.parse_args()
    rows = [measure(float(s), args.window) for s in args.speedups.split(",")]
    if args.json:
        print(json.dumps({"benchmark": "sim", "target_cpu_pct_at_1x": 10.0, "rows": rows}))
        return 0
    cols = list(rows[0])
    print(" | ".join(f"{c:>20}" for c in cols))
    for r in rows:
        print(" | ".join(f"{r[c]!s:>20}" for c in cols))
    print("target: <= 10 % of one core at 1x (x86-64 here; a Pi 4 core is ~4x slower)")
    return 0


if __name__ == "__main__":
    sys.exit(main())
