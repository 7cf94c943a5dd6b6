"""A recorder at survey rates, for the kill tests: ``python recorder_kill_child.py DIR``.

Runs the daemon's way (``Recorder.run()`` ticking, fsync in a worker thread):
10 Hz soundings, 5 Hz fixes, 1 Hz state and side-scan status, a log line a
second, and a new part every 1.5 s so that kills also land on splits. Prints
``READY`` once recording; each sounding's sentence carries its number ``k``.

``python recorder_kill_child.py DIR FLUSH_S FED`` also keeps, in the file FED, the
number and receipt time of the last (and the first) sounding handed to the recorder
(``pwrite`` into the page cache: it survives SIGKILL). A loaded machine may starve
this process for a while; what it never handed over is not data the recorder lost.
"""

from __future__ import annotations

import asyncio
import os
import struct
import sys
import time
from pathlib import Path

from recorder_helpers import depth_reading, sidescan_status

from onboard.recorder import (
    LogLine,
    PositionFix,
    Recorder,
    RecorderSettings,
    VehicleState,
)


async def feed(rec: Recorder, fed_fd: int | None) -> None:
    k = 0
    start = time.monotonic()
    while True:
        mono, utc = time.monotonic_ns(), time.time_ns()
        if k % 2 == 0:
            rec.record_fix(PositionFix(mono, utc, 33.8 + k * 1e-6, -80.85, 0.0,
                                       time_boot_ms=(mono // 1_000_000) - 5))
        rec.record_depth(depth_reading(mono, utc, 3.0, 0.2, "DPT", "SD", f"$SDDPT,3.0,0.2 k={k}",
                                      latency_s=0.05))
        if fed_fd is not None:  # the last one at offset 0, the first at 16
            os.pwrite(fed_fd, struct.pack("<qq", k, mono), 0)
            if k == 0:
                os.pwrite(fed_fd, struct.pack("<qq", k, mono), 16)
        if k % 10 == 0:
            rec.record_vehicle_state(VehicleState(mono, utc, "AUTO", True, 12.0, 80.0, 3, 12, 0.8))
            rec.record_sidescan(sidescan_status(mono, utc, True, 15.0, 30.0, "SS.xtf", 0))
            rec.record_log(LogLine(mono, utc, 20, f"tick {k}", "child"))
        k += 1
        await asyncio.sleep(max(0.0, start + k * 0.1 - time.monotonic()))


async def main(logs_dir: Path, flush_s: float, fed: Path | None) -> None:
    fed_fd = os.open(fed, os.O_WRONLY | os.O_CREAT | os.O_TRUNC) if fed is not None else None
    rec = Recorder(RecorderSettings(logs_dir=logs_dir, min_free_bytes=0, flush_interval_s=flush_s,
                                    split_s=1.5))
    rec.start()
    rec.start_run("kill")
    print("READY", flush=True)
    async with asyncio.TaskGroup() as tg:
        tg.create_task(rec.run(0.05), name="recorder")
        tg.create_task(feed(rec, fed_fd), name="feed")


if __name__ == "__main__":
    asyncio.run(main(Path(sys.argv[1]), float(sys.argv[2]) if len(sys.argv) > 2 else 1.0,
                     Path(sys.argv[3]) if len(sys.argv) > 3 else None))
