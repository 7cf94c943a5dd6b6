"""What the throttling ``LinkProxy`` really carries when its line is full.

A source offers more than the line carries (60-byte messages, ``--offered`` B/s);
the proxy throttles to ``--baud`` (10 bits a byte); the figure is what arrives per
second, against the nominal baud / 10. Run it beside CPU burners (``yes > /dev/null``)
to see the effect of late wake-ups: before the proxy's line clock kept running while
bytes waited, a "19200 baud" radio carried 89 % of that on a loaded machine (this
script, load 10), and the telemetry queued behind MISSION_REQUESTs made uploads time out.

    .venv/bin/python benchmarks/link_proxy_rate.py --seconds 10
"""

from __future__ import annotations

import argparse
import asyncio
import json
import sys
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "tests"))  # the test support (tests/support/)

from support.proxy import LinkProxy


async def measure(baud: int, offered: float, seconds: float) -> dict[str, float]:
    message = b"x" * 60
    stop = asyncio.Event()

    async def source(reader: asyncio.StreamReader, writer: asyncio.StreamWriter) -> None:
        try:
            while not stop.is_set():
                writer.write(message)
                await writer.drain()
                await asyncio.sleep(len(message) / offered)
        except (ConnectionError, OSError):
            pass
        finally:
            writer.close()

    srv = await asyncio.start_server(source, "127.0.0.1", 0)
    port = srv.sockets[0].getsockname()[1]
    proxy = LinkProxy("127.0.0.1", port, baud=baud)
    await proxy.start()
    reader, writer = await asyncio.open_connection("127.0.0.1", proxy.port)
    got = 0
    t0 = time.monotonic()
    while time.monotonic() - t0 < seconds:
        got += len(await reader.read(4096))
    dt = time.monotonic() - t0
    stop.set()
    await asyncio.sleep(0.2)
    writer.close()
    await proxy.close()
    srv.close()
    nominal = baud / 10.0
    return {"baud": baud, "nominal_Bps": nominal, "carried_Bps": round(got / dt, 1),
            "carried_pct": round(got / dt / nominal * 100, 1), "dropped_bytes": proxy.dropped_bytes}


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--baud", type=int, default=19200)
    ap.add_argument("--offered", type=float, default=6000.0, help="bytes/s the source offers")
    ap.add_argument("--seconds", type=float, default=10.0)
    ap.add_argument("--json", action="store_true")
    args = ap.parse_args()
    r = asyncio.run(measure(args.baud, args.offered, args.seconds))
    if args.json:
        print(json.dumps(r))
    else:
        print(f"{r['carried_Bps']:.0f} B/s of {r['nominal_Bps']:.0f} nominal "
              f"({r['carried_pct']:.0f} %) at {args.baud} baud; {r['dropped_bytes']} B dropped "
              "(the line was full, as intended)")


if __name__ == "__main__":
    main()
