"""Daemon footprint: RSS and CPU of ``riverine daemon`` over a simulated mission.

Starts ``riverine sim`` at 1x (real time) on the demo river, the real daemon
against it (MAVSDK link, sounder and side-scan on ptys, recorder), loads and
starts an L-Cover plan over the control socket, and samples the daemon's
/proc/<pid> every second for ``--duration`` seconds (the issue asks for 10
minutes). Prints a table, or ``--json``. Targets: <= 80 MB RSS, <= 5 % of one core.

With ``--live`` the daemon also serves its live view (``[live] enabled``) and one
Foxglove WebSocket client, in this process, subscribes to every channel for the
whole run (targets with it on: <= 100 MB RSS, <= 5 % of one core). The client
offers ``--live-subprotocol`` (default both names; ``foxglove.websocket.v1`` alone
is what Lichtblick and the npm client offer, answered through the daemon's gate).

    .venv/bin/python benchmarks/daemon.py --duration 600
    .venv/bin/python benchmarks/daemon.py --duration 600 --live
    .venv/bin/python benchmarks/daemon.py --duration 600 --live --live-subprotocol foxglove.websocket.v1
"""

from __future__ import annotations

import argparse
import json
import os
import signal
import socket
import subprocess
import sys
import tempfile
import threading
import time
from pathlib import Path
from typing import Any

from onboard.cli.control_client import ControlClient
from onboard.cli.demo import (
    DEMO_MAP,
    RIVERINE,
    _wait_ready,
    drain,
    load_and_start,
    write_config,
)

TICK = os.sysconf("SC_CLK_TCK")


def proc_sample(pid: int) -> tuple[float, int, int]:
    """(CPU seconds, RSS bytes, peak RSS bytes) of ``pid``."""
    fields = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()
    cpu = (int(fields[11]) + int(fields[12])) / TICK
    rss = hwm = 0
    for line in Path(f"/proc/{pid}/status").read_text().splitlines():
        if line.startswith("VmRSS:"):
            rss = int(line.split()[1]) * 1024
        elif line.startswith("VmHWM:"):
            hwm = int(line.split()[1]) * 1024
    return cpu, rss, hwm


def live_client(url: str, stop: threading.Event, counts: dict[str, int],
                offer: list[str], answered: list[str]) -> None:
    """One Foxglove WebSocket client subscribed to every channel, counting messages."""
    from websockets.sync.client import connect

    with connect(url, subprotocols=offer, open_timeout=20) as ws:  # type: ignore[arg-type]
        answered.append(str(ws.subprotocol))
        topics: dict[int, str] = {}
        while not stop.is_set():
            try:
                frame = ws.recv(timeout=0.5)
            except TimeoutError:
                continue
            if isinstance(frame, str):
                op = json.loads(frame)
                if op.get("op") == "advertise":
                    subs = [{"id": ch["id"], "channelId": ch["id"]} for ch in op["channels"]]
                    topics.update({ch["id"]: ch["topic"] for ch in op["channels"]})
                    ws.send(json.dumps({"op": "subscribe", "subscriptions": subs}))
            elif frame[:1] == b"\x01":
                topic = topics.get(int.from_bytes(frame[1:5], "little"), "?")
                counts[topic] = counts.get(topic, 0) + 1


def synthetic_plan(map_path: Path) -> dict[str, Any]:
    """Lawn-mower passes in the middle of the reach, shrunk until every item is in the water."""
    from shapely.geometry import Point, shape

    sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "tests"))
    from executor_plans import make_plan_doc

    feature = json.loads(map_path.read_text())["features"][0]
    water = shape(feature["geometry"])
    (lon_a, lat_a), (lon_b, lat_b) = (feature["properties"]["start_lonlat"],
                                      feature["properties"]["end_lonlat"])
    for length, width in ((300, 60), (260, 50), (220, 40), (160, 36)):
        doc = make_plan_doc(length_m=length, width_m=width, spacing_m=10, margin_m=5,
                            vertex_step_m=40, lon0=(lon_a + lon_b) / 2, lat0=(lat_a + lat_b) / 2,
                            origin_xy=(-length / 2, -width / 2))
        if all(water.contains(Point(it["params"][5], it["params"][4]))
               for it in doc["mission"]["items"]):
            return dict(doc)
    raise SystemExit(f"{map_path}: no synthetic plan fits in the water")


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--duration", type=float, default=600.0, help="seconds to measure (600)")
    ap.add_argument("--speedup", type=float, default=1.0, help="simulator speedup (1)")
    ap.add_argument("--spacing", type=float, default=25.0)
    ap.add_argument("--map", type=Path, default=DEMO_MAP)
    ap.add_argument("--plan", type=Path, help="a plan file (default: riverine plan lcover)")
    ap.add_argument("--live", action="store_true",
                    help="live view on, one Foxglove WebSocket client connected")
    ap.add_argument("--live-subprotocol", action="append", metavar="NAME",
                    help="with --live: the subprotocol the client offers (repeat for more; "
                    "default foxglove.sdk.v1 and foxglove.websocket.v1)")
    ap.add_argument("--json", action="store_true")
    args = ap.parse_args(argv)
    live_offer = args.live_subprotocol or ["foxglove.sdk.v1", "foxglove.websocket.v1"]

    from onboard.sim.launcher import SimProcess

    work = Path(tempfile.mkdtemp(prefix="riverine-bench-daemon-"))
    plan_path = work / "bench.plan"
    if args.plan is not None:
        plan = json.loads(args.plan.read_text())
        plan_source = str(args.plan)
    else:
        planned = subprocess.run([*RIVERINE, "plan", str(args.map), "--pattern", "lcover",
                                  "--spacing", str(args.spacing), "-o", str(plan_path)],
                                 capture_output=True, check=False)
        if planned.returncode == 0:
            plan = json.loads(plan_path.read_text())
            plan_source = "riverine plan (L-Cover)"
        else:
            # Without the planner: parallel passes in the same reach (tests' helper).
            plan = synthetic_plan(args.map)
            plan_source = "synthetic passes (riverine plan unavailable)"
    plan_path.write_text(json.dumps(plan))
    start = plan.get("riverine", {}).get("parameters", {}).get("start_lonlat")
    sim = SimProcess.start(args.map, speedup=args.speedup, workdir=work / "sim",
                           home=(float(start[0]), float(start[1])) if start else None)
    notify_path = work / "notify.sock"
    notify = socket.socket(socket.AF_UNIX, socket.SOCK_DGRAM)
    notify.bind(str(notify_path))
    cfg = work / "riverine.toml"
    sock = work / "control.sock"
    write_config(cfg, vehicle_url=sim.mavsdk_url, depth=sim.depth_path,
                 sidescan=sim.sidescan_path, data_dir=work / "data", socket_path=sock)
    if args.live:
        with cfg.open("a") as f:
            f.write("\n[live]\nenabled = true\nport = 0\n")
    stop_client = threading.Event()
    live_counts: dict[str, int] = {}
    live_answered: list[str] = []
    client_thread: threading.Thread | None = None
    log = open(work / "daemon.log", "wb")
    daemon = subprocess.Popen([*RIVERINE, "daemon", "--config", str(cfg)], stdout=log,
                              stderr=subprocess.STDOUT,
                              env=dict(os.environ, NOTIFY_SOCKET=str(notify_path)))
    samples: list[tuple[float, float, int]] = []
    state = "?"
    progress = 0.0
    try:
        _wait_ready(notify, daemon, 60.0)
        drain(notify)
        with ControlClient(sock, timeout_s=60) as client:
            load_and_start(client, plan, plan_path.name, fix_timeout_s=180.0)
            if args.live:
                url = client.request("status")["live"]["url"]
                client_thread = threading.Thread(target=live_client, name="live-client",
                                                 args=(url, stop_client, live_counts,
                                                       live_offer, live_answered))
                client_thread.start()
            t0 = time.monotonic()
            cpu0, _, _ = proc_sample(daemon.pid)
            while time.monotonic() - t0 < args.duration:
                time.sleep(1.0)
                cpu, rss, _hwm = proc_sample(daemon.pid)
                samples.append((time.monotonic() - t0, cpu - cpu0, rss))
                m = client.request("status").get("mission", {})
                state, progress = m.get("state", "?"), float(m.get("progress") or 0)
                if state == "complete":
                    break
            _, _, hwm = proc_sample(daemon.pid)
            mcap_bytes = client.request("status").get("recorder", {}).get("bytes", 0)
    finally:
        stop_client.set()
        if client_thread is not None:
            client_thread.join(10)
        daemon.send_signal(signal.SIGTERM)
        exit_code = daemon.wait(30)
        log.close()
        sim.stop()
        notify.close()
    elapsed, cpu_s, _ = samples[-1]
    rss_vals = [r for *_x, r in samples]
    result: dict[str, Any] = {
        "measured_s": round(elapsed, 1), "requested_s": args.duration,
        "speedup": args.speedup, "plan": plan_source, "mission_state": state, "mission_progress": round(progress, 3),
        "cpu_pct_one_core": round(100 * cpu_s / elapsed, 2),
        "rss_mean_mb": round(sum(rss_vals) / len(rss_vals) / 1e6, 1),
        "rss_max_mb": round(max(rss_vals) / 1e6, 1), "rss_peak_hwm_mb": round(hwm / 1e6, 1),
        "mcap_bytes": mcap_bytes, "daemon_exit_on_sigterm": exit_code,
        "live_view": args.live, "live_offered": live_offer if args.live else None,
        "live_answered": live_answered[0] if live_answered else None,
        "live_messages_received": sum(live_counts.values()),
        "live_messages_by_topic": live_counts,
        "targets": {"rss_mb": 100 if args.live else 80, "cpu_pct": 5},
    }
    if args.json:
        print(json.dumps(result, indent=2))
    else:
        print(f"daemon over {result['measured_s']:.0f} s of a simulated mission at "
              f"{args.speedup:g}x ({state}, {progress * 100:.0f} %; plan: {plan_source})")
        print(f"{'metric':28} {'measured':>10} {'target':>8}")
        print(f"{'CPU, % of one core':28} {result['cpu_pct_one_core']:>10.2f} {'<= 5':>8}")
        print(f"{'RSS mean, MB':28} {result['rss_mean_mb']:>10.1f} {'':>8}")
        rss_target = f"<= {result['targets']['rss_mb']}"
        print(f"{'RSS max, MB':28} {result['rss_max_mb']:>10.1f} {rss_target:>8}")
        print(f"{'RSS peak (VmHWM), MB':28} {result['rss_peak_hwm_mb']:>10.1f} {rss_target:>8}")
        if args.live:
            print(f"{'live messages received':28} {result['live_messages_received']:>10d}"
                  f"  ({result['live_answered']})")
        print(f"{'MCAP written, bytes':28} {mcap_bytes:>10d}")
        print(f"{'exit code on SIGTERM':28} {exit_code:>10d} {'0':>8}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
