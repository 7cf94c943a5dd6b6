"""Control-socket latency under a crowd of idle connections (issue 16's target: 1 s).

Starts the real ``riverine daemon`` (no autopilot: the control socket is what is
measured), then, for each crowd size, holds that many connections that never send
a byte (reopening any the daemon closes, once a second) and times, for
``--seconds``:

- ``riverine status`` as a crew member types it (a new process: start-up included);
- the daemon's share: connect + one ``status`` round trip with the client library.

Prints a table, or ``--json``. Target: ``riverine status`` within 1 s throughout.

    .venv/bin/python benchmarks/control.py --crowd 0 200 --seconds 12
"""

from __future__ import annotations

import argparse
import json
import os
import socket
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path
from typing import Any

sys.path.insert(0, str(Path(__file__).resolve().parent.parent / "tests"))

from test_daemon_control_starve import IdleCrowd

from onboard.cli.control_client import ControlClient
from onboard.cli.demo import RIVERINE


def _free_udp_port() -> int:
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


def _measure(sock: Path, seconds: float) -> dict[str, Any]:
    cli, lib = [], []
    end = time.monotonic() + seconds
    while time.monotonic() < end:
        t0 = time.monotonic()
        out = subprocess.run([*RIVERINE, "status", "--socket", str(sock)], capture_output=True,
                             text=True, timeout=60, check=False)
        cli.append(time.monotonic() - t0)
        if out.returncode != 0:
            raise SystemExit(f"riverine status failed: {out.stderr.strip()}")
        t0 = time.monotonic()
        with ControlClient(sock, timeout_s=30) as c:
            c.request("status")
        lib.append(time.monotonic() - t0)
    return {"calls": len(cli), "cli_median_s": statistics.median(cli), "cli_max_s": max(cli),
            "round_trip_median_s": statistics.median(lib), "round_trip_max_s": max(lib)}


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--crowd", type=int, nargs="+", default=[0, 200])
    ap.add_argument("--seconds", type=float, default=12.0)
    ap.add_argument("--json", action="store_true")
    args = ap.parse_args()
    with tempfile.TemporaryDirectory(prefix="riverine-bench-ctl-") as tmp:
        work = Path(tmp)
        sock = work / "control.sock"
        log = open(work / "daemon.log", "wb")
        proc = subprocess.Popen(
            [*RIVERINE, "daemon", "--data-dir", str(work / "data"), "--socket", str(sock),
             "--set", "control.group=", "--set", "vehicle.connect_timeout_s=1",
             "--vehicle-url", f"udpin://127.0.0.1:{_free_udp_port()}"],
            stdout=log, stderr=subprocess.STDOUT, env=dict(os.environ))
        rows = []
        try:
            deadline = time.monotonic() + 60
            while not sock.exists() and time.monotonic() < deadline:
                time.sleep(0.1)
            time.sleep(2.0)  # past the vehicle wait: the daemon is READY
            for n in args.crowd:
                if n:
                    with IdleCrowd(sock, n) as crowd:
                        row = _measure(sock, args.seconds)
                        row["reopened"] = crowd.reopened
                else:
                    row = _measure(sock, args.seconds)
                    row["reopened"] = 0
                rows.append({"idle_connections": n, **row})
        finally:
            proc.terminate()
            proc.wait(15)
            log.close()
    if args.json:
        print(json.dumps(rows, indent=2))
        return 0
    print(f"{'idle conns':>10} {'calls':>6} {'status median':>14} {'status max':>11} "
          f"{'round trip med':>15} {'round trip max':>15} {'reopened':>9}")
    for r in rows:
        print(f"{r['idle_connections']:>10} {r['calls']:>6} {r['cli_median_s']:>13.3f}s "
              f"{r['cli_max_s']:>10.3f}s {r['round_trip_median_s']:>14.3f}s "
              f"{r['round_trip_max_s']:>14.3f}s {r['reopened']:>9}")
    print("target: riverine status within 1 s throughout")
    return 0


if __name__ == "__main__":
    sys.exit(main())
