"""How often does the real Rover SITL disarm right after it armed? Prints figures.

::

    python benchmarks/sitl_arm_cycles.py --cycles 40 --speedup 50 [--burners 3] [--keep-logs DIR]

Starts one :class:`~support.sitl.SitlProcess` and repeats HOLD / arm / (watch) /
disarm over pymavlink. ``LOG_FILE_DSRMROT 1`` makes the autopilot close its
DataFlash log at every disarm, so every arm opens a new one, as the first arm of a
fresh (or rebooted) autopilot does. After the cycles the ARM messages of the
autopilot's own logs are read back (pymavlink's DFReader): their ``Method`` says who
disarmed (ArduPilot's ``AP_Arming::Method``: 0 RUDDER, 1 MAVLINK, ..., 13 CPUFAILSAFE).
``--burners N`` runs N busy-loop processes alongside (the suite's 3 xdist workers on 2
cores), ended when the script ends.
"""

from __future__ import annotations

import argparse
import shutil
import subprocess
import sys
import time
from pathlib import Path
from typing import Any

from pymavlink import DFReader, mavutil

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "tests"))  # the test support (tests/support/)

from support.sitl import SitlProcess, find_binary, wait_until_ready

HOME = (8.53, 49.36)  # (lon, lat); any open water does for arming
#: ArduPilot's AP_Arming::Method names for the numbers seen so far (AP_Arming.h).
METHODS = {0: "RUDDER", 1: "MAVLINK", 2: "AUXSWITCH", 3: "MOTORTEST", 4: "SCRIPTING",
           13: "CPUFAILSAFE", 14: "BATTERYFAILSAFE"}
HOLD = 4  # Rover custom mode


def _armed(conn: Any, timeout_s: float) -> bool | None:
    hb = conn.recv_match(type="HEARTBEAT", blocking=True, timeout=timeout_s)
    while hb is not None and hb.get_srcComponent() != 1:
        hb = conn.recv_match(type="HEARTBEAT", blocking=True, timeout=timeout_s)
    return None if hb is None else bool(hb.base_mode & mavutil.mavlink.MAV_MODE_FLAG_SAFETY_ARMED)


def _command(conn: Any, cmd: int, *p: float) -> int | None:
    q = list(p) + [0.0] * (7 - len(p))
    for _ in range(5):
        conn.mav.command_long_send(1, 1, cmd, 0, *q)
        end = time.monotonic() + 2.0
        while time.monotonic() < end:
            ack = conn.recv_match(type="COMMAND_ACK", blocking=True, timeout=0.5)
            if ack is not None and ack.command == cmd:
                return int(ack.result)
    return None


def _texts(conn: Any, wall_s: float) -> tuple[list[str], list[bool]]:
    texts: list[str] = []
    states: list[bool] = []
    end = time.monotonic() + wall_s
    while time.monotonic() < end:
        m = conn.recv_match(type=["STATUSTEXT", "HEARTBEAT"], blocking=True, timeout=0.2)
        if m is None:
            continue
        if m.get_type() == "STATUSTEXT":
            texts.append(m.text)
        elif m.get_srcComponent() == 1:
            states.append(bool(m.base_mode & mavutil.mavlink.MAV_MODE_FLAG_SAFETY_ARMED))
    return texts, states


def arm_methods(logdir: Path) -> tuple[list[tuple[str, int, str]], list[int]]:
    """(log file, ArmState, Method name) of every ARM message in the autopilot's logs, and
    each log's first PM.MaxT (the longest main loop, us, in the first PM record: the arm)."""
    out = []
    max_loop = []
    for bin_path in sorted(logdir.glob("*.BIN")):
        log = DFReader.DFReader_binary(str(bin_path))
        first_pm = None
        while (m := log.recv_match(type=["ARM", "PM"])) is not None:
            if m.get_type() == "PM":
                first_pm = int(m.MaxT) if first_pm is None else first_pm
                continue
            method = int(getattr(m, "Method", -1))
            out.append((bin_path.name, int(m.ArmState), METHODS.get(method, str(method))))
        if first_pm is not None:
            max_loop.append(first_pm)
    return out, max_loop


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--cycles", type=int, default=30)
    ap.add_argument("--speedup", type=float, default=50.0)
    ap.add_argument("--burners", type=int, default=0)
    ap.add_argument("--param", action="append", default=[], metavar="NAME=VALUE",
                    help="a boot parameter for SitlProcess.start (repeatable)")
    ap.add_argument("--reboot", action="store_true",
                    help="reboot the autopilot after every cycle (no LOG_FILE_DSRMROT: the disarm's "
                         "ARM record reaches the log, as in a test's first arm or an arm after a reboot)")
    ap.add_argument("--keep-logs", type=Path, help="copy the autopilot's logs/ here")
    a = ap.parse_args()
    binary = find_binary()
    if binary is None:
        print("no SITL binary", file=sys.stderr)
        return 2
    burners = [subprocess.Popen([sys.executable, "-c", "while True: pass"]) for _ in range(a.burners)]
    boot = {k: float(v) for k, v in (p.split("=", 1) for p in a.param)}
    undone = 0
    try:
        with SitlProcess.start(binary, home=HOME, speedup=a.speedup,
                               params={} if a.reboot else {"LOG_FILE_DSRMROT": 1}, boot_params=boot
                               ) as sitl:
            print(f"SITL I{sitl.instance}, measured speed-up {sitl.measured_speedup:.1f}, boot params {boot}")
            conn = mavutil.mavlink_connection(sitl.pymavlink_url, source_system=245, source_component=190,
                                              autoreconnect=False, dialect="ardupilotmega")
            m = mavutil.mavlink
            for k in range(1, a.cycles + 1):
                _command(conn, m.MAV_CMD_DO_SET_MODE, 1, HOLD)
                r = _command(conn, m.MAV_CMD_COMPONENT_ARM_DISARM, 1)
                texts, states = _texts(conn, 1.0)
                disarmed_after = "Throttle armed" in texts and "Throttle disarmed" in texts
                undone += disarmed_after
                print(f"cycle {k:3d}: arm ack {r}, armed states {''.join('A' if s else '-' for s in states)}"
                      f"{'  <-- DISARMED RIGHT AFTER ARMING' if disarmed_after else ''}  {texts}")
                _command(conn, m.MAV_CMD_COMPONENT_ARM_DISARM, 0)
                _texts(conn, 0.5)
                if a.reboot and k < a.cycles:
                    time.sleep(1.0)  # the autopilot's IO thread writes the ARM records
                    conn.mav.command_long_send(1, 1, m.MAV_CMD_PREFLIGHT_REBOOT_SHUTDOWN, 0,
                                               1, 0, 0, 0, 0, 20190226, 0)
                    time.sleep(2.0)
                    conn.close()
                    conn = sitl._connect(time.monotonic() + 60)
                    wait_until_ready(conn, time.monotonic() + 120, "rebooted SITL")
            conn.close()
            logdir = sitl.workdir / "logs"
            if a.keep_logs:
                shutil.copytree(logdir, a.keep_logs, dirs_exist_ok=True)
            arms, max_loop = arm_methods(logdir) if logdir.is_dir() else ([], [])
    finally:
        for b in burners:
            b.kill()
            b.wait()
    disarms = [meth for _, state, meth in arms if state == 0]
    print(f"\n{undone} of {a.cycles} arms undone at once by the autopilot "
          f"(speed-up {a.speedup:g}, {a.burners} CPU burners)")
    print("DataFlash ARM disarm methods:", {x: disarms.count(x) for x in sorted(set(disarms))})
    if max_loop:
        print(f"logs whose first PM.MaxT (longest main loop) is over Rover's 200 ms lockup limit: "
              f"{sum(t > 200_000 for t in max_loop)} of {len(max_loop)}; "
              f"MaxT ms: {sorted(round(t / 1000) for t in max_loop)}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
