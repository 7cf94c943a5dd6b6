"""``riverine demo``: a whole simulated survey with one command.

1. takes a bundled reach of a real river (``onboard/data/demo/``, ODbL, with its
   attribution) or ``--map FILE``;
2. plans an L-Cover mission with ``riverine plan`` (the planner's own CLI);
3. starts ``riverine sim`` on that river at ``--speedup``;
4. starts the real ``riverine daemon`` as a process against the simulator's
   MAVLink port and its two serial ptys (sounder, side-scan), with a config file
   written beside the results;
5. loads and starts the mission over the control socket, as a crew would, and
   follows it until the autopilot reports it complete;
6. stops the daemon with SIGTERM (the MCAP file is finished) and the simulator;
7. reads the MCAP file back and prints a summary — distance, duration, soundings,
   coverage achieved, where the files are (``--json`` for JSON) — and draws the
   track over the plan to a PNG (:mod:`onboard.cli.demo_report`).

The helpers that run the real daemon against the simulator (:func:`write_config`,
:func:`load_and_start`, ...) serve the end-to-end tests and benchmarks too.
"""

from __future__ import annotations

import argparse
import json
import os
import shutil
import signal
import socket
import subprocess
import sys
import threading
import time
from pathlib import Path
from typing import Any

from onboard.cli.demo_report import DemoError, DemoSummary, format_summary, summarise

DEMO_MAP = Path(__file__).resolve().parents[1] / "data" / "demo" / "neckar_heidelberg_demo.geojson"
RIVERINE = [sys.executable, "-m", "onboard.cli"]
# Timeouts, from what each waits for, with room for a busy two-core machine (the
# demo's wall time is ~1 min idle; a loaded machine stretches everything 2-3x).
DEMO_TIMEOUT_S = 600.0  # the whole run: a cap, not the expected time
STALL_S = 60.0  # no progress for this long while flying: something is wrong
SIM_QUERY_TIMEOUT_S = 30.0
READY_TIMEOUT_S = 90.0  # the daemon's READY: link connect + sensors (its own STARTUP_WAIT_S is 20)
FIX_TIMEOUT_S = 120.0  # the simulator's 3D fix and home, in wall time at its speed-up


def register(subparsers: argparse._SubParsersAction[argparse.ArgumentParser]) -> None:
    p = subparsers.add_parser(
        "demo", help="a whole simulated survey: plan, fly, record, summarise (about a minute)",
        description="Plan an L-Cover survey of a real river reach, fly it on the simulator "
        "through the real daemon, record it to MCAP, and summarise it with a picture.")
    p.add_argument("--map", type=Path, default=DEMO_MAP,
                   help="river GeoJSON (default: a 450 m reach of the Neckar at Heidelberg)")
    p.add_argument("--spacing", type=float, default=25.0, help="pass spacing, m (default 25)")
    p.add_argument("--speedup", type=float, default=40.0,
                   help="simulated seconds per second (default 40)")
    p.add_argument("--out", type=Path, default=Path("riverine-demo"),
                   help="directory for the plan, config, logs and picture (default ./riverine-demo)")
    p.add_argument("--timeout", type=float, default=DEMO_TIMEOUT_S,
                   help=f"give up after this many seconds (default {DEMO_TIMEOUT_S:g}; the demo "
                   f"also gives up when the boat makes no progress for {STALL_S:g} s)")
    p.add_argument("--plan", type=Path,
                   help="fly this plan file instead of planning one (it must lie on --map)")
    p.add_argument("--live", type=int, metavar="PORT",
                   help="also serve the live view on ws://127.0.0.1:PORT for Foxglove "
                   "(docs/foxglove-layout.json); e.g. 8765")
    p.add_argument("--json", action="store_true", help="print the summary as JSON")
    p.set_defaults(func=_cmd_demo)


def _cmd_demo(args: argparse.Namespace) -> int:
    summary = run_demo(args.map, args.out, spacing_m=args.spacing, speedup=args.speedup,
                       timeout_s=args.timeout, quiet=args.json, plan_file=args.plan,
                       live_port=args.live)
    if args.json:
        print(json.dumps(summary.to_dict(), indent=2))
    else:
        print(format_summary(summary))
    return 0


def _say(quiet: bool, text: str) -> None:
    if not quiet:
        print(text, file=sys.stderr, flush=True)


def _wait_ready(notify: socket.socket, proc: subprocess.Popen[bytes], timeout_s: float) -> None:
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        if proc.poll() is not None:
            raise DemoError(f"the daemon exited with {proc.returncode} before READY")
        notify.settimeout(0.5)
        try:
            msg = notify.recv(4096).decode()
        except TimeoutError:
            continue
        if "READY=1" in msg.split("\n"):
            return
    raise DemoError(f"the daemon was not READY after {timeout_s:.0f} s")


def drain(notify: socket.socket) -> threading.Thread:
    """Keep reading the notify socket after READY, as systemd does."""
    def run() -> None:
        notify.settimeout(None)
        while True:
            try:
                if not notify.recv(4096):
                    return
            except OSError:
                return
    t = threading.Thread(target=run, name="notify-drain", daemon=True)
    t.start()
    return t


def write_config(path: Path, *, vehicle_url: str, depth: str, sidescan: str, data_dir: Path,
                 socket_path: Path) -> None:
    """The daemon's config for the demo: the simulator's ports, everything else default."""
    path.write_text(f"""# Written by riverine demo: the daemon against the simulator.
version = 1
boat_id = "demo"

[vehicle]
url = "{vehicle_url}"
connect_timeout_s = 20

[sensors.depth]
kind = "depth"
url = "{depth}"
baud = 4800
latency_s = 0.05

[sensors.sidescan]
kind = "sidescan"
url = "{sidescan}"
required = false

[data]
dir = "{data_dir}"
min_free_mb = 50

[control]
socket = "{socket_path}"
group = ""

[mission]
arming = "daemon"

[recorder]
flush_interval_s = 1.0
""")


def _check_inputs_apart(out: Path, map_path: Path, plan_file: Path | None) -> None:
    """Before anything is removed or written: no input is one of the demo's files (exit 2).

    The demo replaces ``OUT/demo.plan`` and clears ``OUT/data`` and ``OUT/sim``; a
    ``--plan OUT/demo.plan`` (last run's plan, given back) would be deleted before it
    was copied.
    """
    from missions.fileio import OutputPathError, check_distinct

    inputs = [("--map", map_path), *([("--plan", plan_file)] if plan_file is not None else [])]
    names = ("demo.plan", "demo.png", "riverine.toml", "daemon.log", "control.sock", "notify.sock")
    check_distinct(inputs, [(f"--out (its {n})", out / n) for n in names])
    for what, path in inputs:
        real = Path(path).resolve()
        for sub in ("data", "sim"):
            if real.is_relative_to(out / sub):
                raise OutputPathError(f"{what} {path} is inside {out / sub}, which the demo clears or writes into: "
                                      "copy it elsewhere first; nothing was removed")


def run_demo(map_path: Path, out: Path, *, spacing_m: float = 25.0, speedup: float = 40.0,
             timeout_s: float = DEMO_TIMEOUT_S, quiet: bool = False,
             plan_file: Path | None = None, live_port: int | None = None) -> DemoSummary:
    from onboard.cli.control_client import ControlClient
    from onboard.sim.harness import SimProcess

    t_start = time.monotonic()
    map_path = Path(map_path)
    if not map_path.exists():
        raise DemoError(f"{map_path}: no such river map")
    out = out.resolve()
    _check_inputs_apart(out, map_path, plan_file)
    if out.exists():
        shutil.rmtree(out / "data", ignore_errors=True)
    out.mkdir(parents=True, exist_ok=True)
    river = json.loads(map_path.read_text())["features"][0]["properties"]
    attribution = str(river.get("attribution") or river.get("title") or map_path.name)

    plan_path = out / "demo.plan"
    plan_path.unlink(missing_ok=True)
    if plan_file is not None:
        shutil.copyfile(plan_file, plan_path)
    else:
        _say(quiet, f"planning an L-Cover survey of {river.get('title', map_path.name)} ...")
        planned = subprocess.run(
            [*RIVERINE, "plan", str(map_path), "--pattern", "lcover", "--spacing",
             str(spacing_m), "-o", str(plan_path)],
            capture_output=True, text=True, timeout=120, check=False)
        if planned.returncode != 0 or not plan_path.exists():
            raise DemoError(f"riverine plan failed ({planned.returncode}): "
                            f"{(planned.stderr or planned.stdout).strip()[-800:]}")
    plan = json.loads(plan_path.read_text())
    meta = plan.get("riverine", {})
    metrics = meta.get("metrics", {})

    start = (meta.get("parameters") or {}).get("start_lonlat") or river.get("start_lonlat")
    home = (float(start[0]), float(start[1])) if start else None
    _say(quiet, f"starting the simulator at {speedup:g}x ...")
    sim = SimProcess.start(map_path, speedup=speedup, workdir=out / "sim", home=home)
    daemon: subprocess.Popen[bytes] | None = None
    notify = socket.socket(socket.AF_UNIX, socket.SOCK_DGRAM)
    notify_path = out / "notify.sock"
    notify_path.unlink(missing_ok=True)
    notify.bind(str(notify_path))
    daemon_log = out / "daemon.log"
    try:
        cfg_path = out / "riverine.toml"
        sock_path = out / "control.sock"
        write_config(cfg_path, vehicle_url=sim.mavsdk_url, depth=sim.depth_path,
                     sidescan=sim.sidescan_path, data_dir=out / "data", socket_path=sock_path)
        if live_port is not None:
            with cfg_path.open("a") as f:
                f.write(f"\n[live]\nenabled = true\nport = {int(live_port)}\n")
            _say(quiet, f"live view for Foxglove on ws://127.0.0.1:{live_port}")
        _say(quiet, "starting the daemon ...")
        env = dict(os.environ, NOTIFY_SOCKET=str(notify_path))
        with open(daemon_log, "wb") as logf:
            daemon = subprocess.Popen([*RIVERINE, "daemon", "--config", str(cfg_path)],
                                      stdout=logf, stderr=subprocess.STDOUT, env=env)
        _wait_ready(notify, daemon, READY_TIMEOUT_S)
        drain(notify)
        n_items = len(plan.get("mission", {}).get("items", []))
        # `mission.load` answers after the upload and its read-back, each with retries.
        with ControlClient(sock_path, timeout_s=load_timeout_s(n_items)) as client:
            load_and_start(client, plan, plan_path.name, fix_timeout_s=FIX_TIMEOUT_S)
            t_sim_start = _sim_time(sim)
            _say(quiet, "flying the mission ...")
            deadline = t_start + timeout_s
            last = ""
            best, best_t = -1.0, time.monotonic()
            while True:
                st = client.request("status")
                m = st.get("mission", {})
                if m.get("state") == "complete":
                    simulated_s = _sim_time(sim) - t_sim_start
                    break
                if m.get("state") in ("aborted", "overridden", "interrupted", "idle"):
                    raise DemoError(f"the mission ended {m.get('state')}: {m.get('last_event')}")
                progress = float(m.get("progress") or 0.0)
                if progress > best:
                    best, best_t = progress, time.monotonic()
                if time.monotonic() > deadline:
                    raise DemoError(f"the mission did not complete within {timeout_s:.0f} s "
                                    f"(at {progress * 100:.0f} %)")
                if time.monotonic() - best_t > STALL_S:
                    raise DemoError(f"no progress for {STALL_S:.0f} s (at {progress * 100:.0f} %, "
                                    f"state {m.get('state')}: {m.get('last_event')})")
                line = f"  {m.get('progress', 0) * 100:3.0f} %  item {m.get('current_item')}/" \
                       f"{m.get('items')}  depth {st.get('depth', {}).get('depth_m')}"
                if line != last:
                    _say(quiet, line)
                    last = line
                time.sleep(0.5)
        daemon.send_signal(signal.SIGTERM)
        daemon_exit = daemon.wait(30)
    finally:
        if daemon is not None and daemon.poll() is None:
            daemon.kill()
            daemon.wait()
        sim.stop()
        notify.close()
        notify_path.unlink(missing_ok=True)
    if daemon_exit != 0:
        raise DemoError(f"the daemon exited {daemon_exit} on SIGTERM; see {daemon_log}")
    finish_compaction(out / "data" / "logs")
    wall_s = time.monotonic() - t_start
    return summarise(out, map_path, plan_path, plan, metrics, attribution, simulated_s, wall_s,
                     spacing_m, daemon_log, daemon_exit, cfg_path)


def finish_compaction(logs_dir: Path) -> None:
    """Compact what the daemon's shutdown left for its next start (a busy machine: its
    compacting child runs at nice 19 and gets ~10 s); the demo has no next start. The
    recorder's own rules: a file already in large chunks is skipped, a failure keeps
    the original."""
    from onboard.recorder.compact import compact
    from onboard.recorder.recorder import RecorderSettings

    min_free = RecorderSettings(logs_dir=logs_dir).min_free_bytes
    for path in sorted(logs_dir.glob("*.mcap")):
        rep = compact(path, min_free_bytes=min_free)
        if rep.action not in ("compacted", "skipped"):
            print(f"riverine demo: {path.name}: not compacted ({rep.action}: {rep.reason})",
                  file=sys.stderr)


def _sim_time(sim: Any) -> float:
    """The simulator's clock. A simulator at 40x on a busy two-core machine answers its
    control socket late (seen: > 5 s at a load average of 3); it is a query, not a race."""
    return float(sim.request({"cmd": "state"}, timeout_s=SIM_QUERY_TIMEOUT_S).get("t_sim_s", 0.0))


def _wait_state(client: Any, states: tuple[str, ...], timeout_s: float) -> None:
    deadline = time.monotonic() + timeout_s
    while True:
        st = client.request("status").get("mission", {}).get("state")
        if st in states:
            return
        if time.monotonic() > deadline:
            raise DemoError(f"mission state {st!r}, expected {' or '.join(states)}")
        time.sleep(0.2)


def _wait_fix(client: Any, timeout_s: float) -> None:
    """Until the autopilot has a 3D fix and a home position (the pre-start checks' needs)."""
    deadline = time.monotonic() + timeout_s
    while True:
        v = client.request("status").get("vehicle", {})
        if (v.get("fix") or {}).get("type") in ("3D", "DGPS", "RTK float", "RTK fixed") \
                and v.get("position"):
            return
        if time.monotonic() > deadline:
            raise DemoError(f"no 3D GPS fix from the autopilot after {timeout_s:.0f} s")
        time.sleep(0.2)


def load_timeout_s(n_items: int) -> float:
    """How long ``mission.load`` may take: upload and read-back, each at its deadline,
    with every retry (onboard/executor/executor.py), and the plan's checks."""
    from onboard.executor.executor import mission_load_budget_s

    return mission_load_budget_s(n_items)


def load_and_start(client: Any, plan: dict[str, Any], name: str, fix_timeout_s: float) -> None:
    """Load a plan over the control socket, wait for a 3D fix, start the mission."""
    client.request("mission.load", plan=plan, name=name)
    _wait_state(client, ("ready",), 30.0)
    _wait_fix(client, fix_timeout_s)
    client.request("mission.start")
