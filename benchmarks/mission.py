"""Mission upload time against the protocol's bound.

For 100, 1,000 and 3,000 items, over plain TCP and over a link throttled to
57,600 baud (8N1, as a telemetry radio), this uploads a mission with
``mission_raw`` through :class:`~onboard.vehicle.link.VehicleLink` and times it.

The MAVLink mission protocol is one request/response round trip per item (the
autopilot asks for item k with MISSION_REQUEST, the sender answers with
MISSION_ITEM_INT), so an upload cannot beat ``items x RTT``. RTT is measured on
the same link as the median of a COMMAND_LONG -> COMMAND_ACK exchange (a
similar-sized pair of messages, on a second connection through the same proxy).
The ratio column says how close the upload gets to that bound; "wire s" is the
pure serialisation time of one request and one item per item at that baud.

The vehicle is the simulator at 1x (protocol timing is wall time), or a real
SITL when ``RIVERINE_SITL_URL=tcpout://host:port`` is set.

    python benchmarks/mission.py [--sizes 100,1000,3000] [--json]
"""

from __future__ import annotations

import argparse
import asyncio
import json
import os
import statistics
import sys
import time
from pathlib import Path
from typing import Any

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "tests"))  # the test support (tests/support/)

from support.proxy import LinkProxy

from onboard.vehicle.commands import RawItem
from onboard.vehicle.link import LinkConfig, VehicleLink

MAV_CMD_SET_MESSAGE_INTERVAL = 511
# Bytes on the wire per item: MISSION_ITEM_INT (38-byte payload + 12 of MAVLink 2 framing)
# one way, MISSION_REQUEST (4 bytes after zero-trimming + 12) the other.
WIRE_BYTES_PER_ITEM = 50 + 16


def grid_items(n: int, lat0: float, lon0: float) -> list[RawItem]:
    """Home + n waypoints on a 1 m lattice around (lat0, lon0)."""
    items = [RawItem(0, 0, 16, 1, 1, 0, 0, 0, 0, int(lat0 * 1e7), int(lon0 * 1e7), 0.0)]
    for k in range(1, n):
        dlat, dlon = (k % 50) * 9e-6, (k // 50) * 1.4e-5
        items.append(
            RawItem(k, 3, 16, 0, 1, 0, 0, 0, 0, int((lat0 + dlat) * 1e7), int((lon0 + dlon) * 1e7), 0.0)
        )
    return items


async def measure_rtt(host: str, port: int, n: int = 21) -> float:
    """Median MAVLink round trip on its own connection through the same link.

    Raw sockets and pymavlink, not MAVSDK: a MAVSDK ``send_command`` adds its own
    queueing (~0.3 ms), which its mission transfer, running in C++, does not pay.
    COMMAND_LONG + COMMAND_ACK are 45 + 22 bytes on the wire, close to one
    MISSION_REQUEST + MISSION_ITEM_INT (16 + 50).
    """
    from pymavlink.dialects.v20 import ardupilotmega as mavlink

    reader, writer = await asyncio.open_connection(host, port)
    enc = mavlink.MAVLink(None, srcSystem=250, srcComponent=190)
    dec = mavlink.MAVLink(None)
    dec.robust_parsing = True
    rtts = []
    try:
        for _ in range(n):
            msg = mavlink.MAVLink_command_long_message(1, 1, MAV_CMD_SET_MESSAGE_INTERVAL, 0, 33, 1e6, 0, 0, 0, 0, 0)
            t0 = time.perf_counter()
            writer.write(msg.pack(enc))
            await writer.drain()
            acked = False
            while not acked:
                data = await asyncio.wait_for(reader.read(4096), 10)
                for m in dec.parse_buffer(data) or []:
                    if m.get_type() == "COMMAND_ACK" and m.command == MAV_CMD_SET_MESSAGE_INTERVAL:
                        acked = True
            rtts.append(time.perf_counter() - t0)
    finally:
        writer.close()
    return statistics.median(rtts)


async def bench_one(proxy: LinkProxy, sizes: list[int], label: str, baud: int | None) -> list[dict[str, Any]]:
    rows = []
    cfg = LinkConfig(url=proxy.url, connect_timeout_s=20, command_timeout_s=10, heartbeat_timeout_s=10)
    async with VehicleLink(cfg) as link:
        pos = await link.position.next(lambda _: True, 10.0, "a position")
        rtt = await measure_rtt(proxy.listen_host, proxy.port)
        for n in sizes:
            items = grid_items(n, pos.lat_deg, pos.lon_deg)
            t0 = time.perf_counter()
            await link.upload_mission(items, timeout_s=max(120.0, n * rtt * 20))
            dt = time.perf_counter() - t0
            bound = n * rtt
            wire = n * WIRE_BYTES_PER_ITEM * 10.0 / baud if baud else 0.0
            rows.append(
                {"link": label, "items": n, "upload_s": round(dt, 3), "rtt_ms": round(rtt * 1e3, 2),
                 "bound_s": round(bound, 3), "ratio": round(dt / bound, 2) if bound > 0 else None,
                 "wire_bound_s": round(wire, 3), "items_per_s": round(n / dt, 1)}
            )
    return rows


MAP = Path(__file__).resolve().parents[1] / "tests" / "data" / "rhine_ketsch_mannheim_de.geojson"
# The simulator caps missions at 700 items (a SITL-like figure; it has no flag for it
# yet). ArduPilot with missions on the SD card (BRD_SD_MISSION) takes thousands, so
# the benchmark lifts the cap in its own simulator process.
_SIM_BOOT = (
    "import sys, onboard.sim.vehicle as a; a.MAX_MISSION_ITEMS = 10000; "
    "from onboard.cli.main import main; sys.exit(main(['sim', *sys.argv[1:]]))"
)


class _Sim:
    def __init__(self, proc: asyncio.subprocess.Process, host: str, port: int) -> None:
        self.proc, self.host, self.port = proc, host, port

    async def close(self) -> None:
        if self.proc.returncode is None:
            self.proc.terminate()
            await self.proc.wait()


async def start_sim() -> tuple[_Sim, str, int]:
    """The simulator at 1x (protocol timing is wall time); returns (handle, host, port)."""
    proc = await asyncio.create_subprocess_exec(
        sys.executable, "-c", _SIM_BOOT, "--map", str(MAP), "--listen", "tcpin://127.0.0.1:0",
        "--speedup", "1", stdout=asyncio.subprocess.PIPE, stderr=asyncio.subprocess.DEVNULL,
    )
    assert proc.stdout is not None
    info = json.loads(await asyncio.wait_for(proc.stdout.readline(), 60))
    host, port = info["mavlink"][0]["client_url"].split("://", 1)[1].rsplit(":", 1)
    return _Sim(proc, host, int(port)), host, int(port)


async def main_async(sizes: list[int], baud: int) -> list[dict[str, Any]]:
    sitl = os.environ.get("RIVERINE_SITL_URL")
    sim = None
    if sitl:
        hostport = sitl.split("://", 1)[1]
        host, port = hostport.rsplit(":", 1)
        upstream = (host, int(port))
    else:
        sim, h, p = await start_sim()
        upstream = (h, p)
    rows: list[dict[str, Any]] = []
    try:
        async with LinkProxy(*upstream) as direct:
            rows += await bench_one(direct, sizes, "tcp", None)
        async with LinkProxy(*upstream, baud=baud) as slow:
            rows += await bench_one(slow, sizes, f"{baud} baud", baud)
    finally:
        if sim is not None:
            await sim.close()
    return rows


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--sizes", default="100,1000,3000")
    ap.add_argument("--baud", type=int, default=57600)
    ap.add_argument("--json", action="store_true")
    args = ap.parse_args(argv)
    sizes = [int(s) for s in args.sizes.split(",")]
    rows = asyncio.run(main_async(sizes, args.baud))
    if args.json:
        print(json.dumps(rows, indent=1))
        return 0
    print(
        f"{'link':>12} {'items':>6} {'upload s':>9} {'RTT ms':>7} {'items*RTT s':>11} "
        f"{'ratio':>6} {'wire s':>7} {'items/s':>8}"
    )
    for r in rows:
        print(
            f"{r['link']:>12} {r['items']:>6} {r['upload_s']:>9.2f} {r['rtt_ms']:>7.2f} "
            f"{r['bound_s']:>11.2f} {r['ratio']:>6} {r['wire_bound_s']:>7.2f} {r['items_per_s']:>8.1f}"
        )
    return 0


if __name__ == "__main__":
    sys.exit(main())
