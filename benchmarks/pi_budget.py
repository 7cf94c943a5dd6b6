"""The daemon on a Raspberry Pi's budget, over TCP and over the autopilot's UART.

``--links uart-mavsdk`` gives the UART to MAVSDK's own reader (``link.serial_relay =
false``) for comparison.

Flies an L-Cover plan on the simulator at 1x (10 Hz GLOBAL_POSITION_INT, 10 Hz
soundings at 38400 baud) through the real daemon, its link either
``tcpout://`` or ``serial://`` (the simulator's own pty at 921600 baud, read by the
daemon's UART relay), each either unlimited or in a cgroup v1 cage: 25 % of one core
(``cpu.cfs_quota_us`` 25000 of 100000), 384 MB (``memory.limit_in_bytes``) and writes
throttled to 8 MB/s on the data directory's disk (``blkio.throttle.write_bps_device``).
The daemon and its MAVSDK (a library in the same process) are all in the cage; the
simulator is not.

Prints, per run: CPU (% of one core, and % of the cage), throttled periods, sounding
stamp lag (the daemon's receipt stamp minus the simulator's time of the sentence's
last byte on the wire; median, p99), placement error (each recorded sounding's
position against the autopilot's own position stream, as recorded, interpolated at
the sounding's true time in the autopilot's clock; median, p99), and what was dropped
(soundings the simulator sent that are not in the log, Broadcast overflows).
``--json`` too. Needs root and the cgroup v1 controllers cpu, cpuacct, memory and
blkio mounted under /sys/fs/cgroup; without them the caged runs are skipped, saying
why.

    sudo .venv/bin/python benchmarks/pi_budget.py --duration 120
    .venv/bin/python benchmarks/pi_budget.py --links uart --budgets free --json
"""

from __future__ import annotations

import argparse
import bisect
import contextlib
import json
import math
import os
import signal
import socket
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path
from typing import Any

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO))

from onboard.cli.control_client import ControlClient  # noqa: E402
from onboard.cli.demo import DEMO_MAP, RIVERINE, _wait_ready, drain, load_and_start, write_config  # noqa: E402

CG = Path("/sys/fs/cgroup")
CONTROLLERS = ("cpu", "cpuacct", "memory", "blkio")
PERIOD_US, QUOTA_US = 100_000, 25_000
MEM_BYTES = 384 * 1024 * 1024
WRITE_BPS = 8 * 1024 * 1024
DEPTH_BAUD = 38400  # 10 Hz of DPT+DBT does not fit 4800 baud
SIM_DEPTH_LATENCY_S = 0.05
TICK = os.sysconf("SC_CLK_TCK")
TARGETS = {"cpu_pct_of_cage": 60.0, "stamp_lag_median_ms": 1.0, "stamp_lag_p99_ms": 10.0,
           "placement_median_m": 0.02, "placement_p99_m": 0.05, "uart_vs_tcp_cpu": 1.5}


def cage_problem() -> str | None:
    """Why no cage can be made here (None: it can)."""
    if os.geteuid() != 0:
        return "needs root (cgroup v1 files are root's)"
    for c in CONTROLLERS:
        if not (CG / c / "cgroup.procs").exists():
            return f"cgroup v1 controller {c} is not mounted at {CG / c}"
    return None


class Cage:
    """A cgroup v1 group in every controller, with the Pi's limits."""

    def __init__(self, name: str, data_dir: Path) -> None:
        self.dirs = {c: CG / c / name for c in CONTROLLERS}
        for d in dict.fromkeys(p.resolve() for p in self.dirs.values()):
            d.mkdir(exist_ok=True)
        self._w("cpu", "cpu.cfs_period_us", PERIOD_US)
        self._w("cpu", "cpu.cfs_quota_us", QUOTA_US)
        self._w("memory", "memory.limit_in_bytes", MEM_BYTES)
        st = os.stat(data_dir)
        dev = f"{os.major(st.st_dev)}:{os.minor(st.st_dev)}"
        self.blkio = "set"
        try:
            self._w("blkio", "blkio.throttle.write_bps_device", f"{dev} {WRITE_BPS}")
        except OSError as err:  # an overlay / tmpfs has no block device to throttle
            self.blkio = f"not set for device {dev}: {err.strerror or err}"

    def _w(self, c: str, f: str, v: object) -> None:
        (self.dirs[c] / f).write_text(f"{v}\n")

    def enter_argv(self, argv: list[str]) -> list[str]:
        """``argv`` run inside the cage (the child moves itself in, then execs)."""
        procs = [str(d / "cgroup.procs") for d in self.dirs.values()]
        code = ("import os,sys\nfor p in sys.argv[1].split(','):\n"
                "    open(p,'w').write(str(os.getpid()))\nos.execvp(sys.argv[2], sys.argv[2:])")
        return [sys.executable, "-c", code, ",".join(procs), *argv]

    def cpu_stat(self) -> dict[str, int]:
        out = {}
        for line in (self.dirs["cpu"] / "cpu.stat").read_text().splitlines():
            k, v = line.split()
            out[k] = int(v)
        return out

    def usage_ns(self) -> int:
        return int((self.dirs["cpuacct"] / "cpuacct.usage").read_text())

    def max_mem(self) -> int:
        return int((self.dirs["memory"] / "memory.max_usage_in_bytes").read_text())

    def remove(self) -> None:
        for d in dict.fromkeys(p.resolve() for p in self.dirs.values()):
            for _ in range(50):
                try:
                    d.rmdir()
                    break
                except OSError:
                    time.sleep(0.1)


def proc_cpu_s(pid: int) -> float:
    fields = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()
    return (int(fields[11]) + int(fields[12])) / TICK


def pct(xs: list[float], q: float) -> float:
    s = sorted(xs)
    return s[min(len(s) - 1, max(0, math.ceil(q * len(s)) - 1))]


def run_once(link: str, caged: bool, args: argparse.Namespace) -> dict[str, Any]:
    from onboard.recorder.catalog import iter_topic
    from onboard.sim.launcher import SimProcess

    work = Path(tempfile.mkdtemp(prefix=f"riverine-pi-{link}-"))
    plan_path = work / "bench.plan"
    planned = subprocess.run([*RIVERINE, "plan", str(DEMO_MAP), "--pattern", "lcover", "--spacing",
                              str(args.spacing), "-o", str(plan_path)], capture_output=True, check=False)
    if planned.returncode != 0:
        raise SystemExit(f"riverine plan failed: {planned.stderr.decode()[-500:]}")
    plan = json.loads(plan_path.read_text())
    start = plan["riverine"]["parameters"]["start_lonlat"]
    listen = ["tcpin://127.0.0.1:0"] if link == "tcp" else [f"serial://{work}/ttyAMA0:921600"]
    # uart-mavsdk: the same UART opened by MAVSDK itself (link.serial_relay = false), the
    # way it was before the relay: the figure the relay is measured against.
    relay = "false" if link == "uart-mavsdk" else "true"
    sim = SimProcess.start(DEMO_MAP, speedup=1.0, workdir=work / "sim", listen=listen,
                           home=(float(start[0]), float(start[1])),
                           extra_args=["--depth-rate", "10", "--depth-baud", str(DEPTH_BAUD),
                                       "--depth-latency", str(SIM_DEPTH_LATENCY_S)])
    cfg = work / "riverine.toml"
    sock = work / "control.sock"
    data = work / "data"
    data.mkdir()
    write_config(cfg, vehicle_url=sim.mavsdk_url, depth=sim.depth_path, sidescan=sim.sidescan_path,
                 data_dir=data, socket_path=sock)
    # The crew's calibration: ping to the end of the DPT sentence (the simulator's
    # latency plus ~22 bytes at 38400 baud).
    text = cfg.read_text().replace("baud = 4800\nlatency_s = 0.05",
                                   f"baud = {DEPTH_BAUD}\nlatency_s = "
                                   f"{SIM_DEPTH_LATENCY_S + 22 * 10 / DEPTH_BAUD:.4f}")
    cfg.write_text(text + f"\n[link]\nlost_after_s = 3.0\nserial_relay = {relay}\n")
    notify_path = work / "notify.sock"
    notify = socket.socket(socket.AF_UNIX, socket.SOCK_DGRAM)
    notify.bind(str(notify_path))
    cage = Cage(f"riverine-pi-{os.getpid()}-{link}", data) if caged else None
    argv = [*RIVERINE, "daemon", "--config", str(cfg)]
    if cage is not None:
        argv = cage.enter_argv(argv)
    log = open(work / "daemon.log", "wb")
    daemon = subprocess.Popen(argv, stdout=log, stderr=subprocess.STDOUT,
                              env=dict(os.environ, NOTIFY_SOCKET=str(notify_path)))
    state, progress = "?", 0.0
    try:
        _wait_ready(notify, daemon, 90.0)
        drain(notify)
        with ControlClient(sock, timeout_s=60) as client:
            load_and_start(client, plan, plan_path.name, fix_timeout_s=180.0)
            t0 = time.monotonic()
            cpu0 = proc_cpu_s(daemon.pid)
            stat0 = cage.cpu_stat() if cage else {}
            while time.monotonic() - t0 < args.duration:
                time.sleep(1.0)
                m = client.request("status").get("mission", {})
                state, progress = m.get("state", "?"), float(m.get("progress") or 0)
                if state == "complete":
                    break
            elapsed = time.monotonic() - t0
            cpu_s = proc_cpu_s(daemon.pid) - cpu0
            stat1 = cage.cpu_stat() if cage else {}
            vstat = client.request("status").get("vehicle", {})
    finally:
        daemon.send_signal(signal.SIGTERM)
        try:
            daemon.wait(60)
        except subprocess.TimeoutExpired:
            daemon.kill()
            daemon.wait()
        log.close()
        sim.stop()
        notify.close()
        max_mem = cage.max_mem() if cage else None
        if cage is not None:
            cage.remove()

    # -- score the log against the simulator's truth -----------------------------------
    truth = [json.loads(x) for x in Path(sim.truth_path).read_text().splitlines() if x.strip()]
    sent = [r for r in truth if r.get("sent")]
    by_sentence: dict[str, list[dict[str, Any]]] = {}
    for r in sent:
        by_sentence.setdefault(r["sentence"], []).append(r)
    files = sorted((data / "logs").glob("*.mcap"))
    fixes: list[tuple[int, float, float]] = []
    depth: list[dict[str, Any]] = []
    for f in files:
        fixes += [(int(m["time_boot_ms"]), m["latitude"], m["longitude"])
                  for _, m in iter_topic(f, "/gps/fix") if m.get("time_boot_ms") is not None]
        depth += [m for _, m in iter_topic(f, "/depth") if m.get("source") == "DPT"]
    fixes.sort()
    boot = [b for b, _, _ in fixes]
    lags, errs, matched = [], [], set()
    for m in depth:
        cands = by_sentence.get(m["sentence"].strip(), [])
        if not cands:
            continue
        # The simulator's CLOCK_MONOTONIC when it wrote the sentence's bytes to the pty.
        r = min(cands, key=lambda r: abs(r["t_mono_ns_sent"] - m["t_mono_ns"]))
        t_sent_ns = r["t_mono_ns_sent"]
        if abs(m["t_mono_ns"] - t_sent_ns) > 2e9:
            continue
        matched.add(r["seq"])
        lags.append((m["t_mono_ns"] - t_sent_ns) / 1e6)
        if m.get("latitude") is None or r.get("t_boot_ms") is None:
            continue
        tb = float(r["t_boot_ms"])
        i = bisect.bisect_left(boot, tb)
        if i == 0 or i >= len(boot) or boot[i] - boot[i - 1] > 500:
            continue
        b0, la0, lo0 = fixes[i - 1]
        b1, la1, lo1 = fixes[i]
        w = (tb - b0) / (b1 - b0) if b1 > b0 else 0.0
        lat, lon = la0 + w * (la1 - la0), lo0 + w * (lo1 - lo0)
        dn = (m["latitude"] - lat) * 111_320.0
        de = (m["longitude"] - lon) * 111_320.0 * math.cos(math.radians(lat))
        errs.append(math.hypot(dn, de))
    # Dropped: sent between the first and the last sounding in the log, and not in it.
    first_rx = min((m["t_mono_ns"] for m in depth), default=0)
    last_rx = max((m["t_mono_ns"] for m in depth), default=0)
    in_window = [r for r in sent if first_rx <= r["t_mono_ns_sent"] <= last_rx - 1e9]
    dropped = len({r["seq"] for r in in_window} - matched)
    cpu_pct = 100 * cpu_s / elapsed
    out: dict[str, Any] = {
        "link": link, "budget": "cage" if caged else "unlimited", "measured_s": round(elapsed, 1),
        "mission": f"{state} {progress * 100:.0f} %",
        "cpu_pct_one_core": round(cpu_pct, 2),
        "cpu_pct_of_cage": round(cpu_pct / (QUOTA_US / PERIOD_US), 1) if caged else None,
        "throttled_periods": (stat1["nr_throttled"] - stat0["nr_throttled"]) if caged else None,
        "periods": (stat1["nr_periods"] - stat0["nr_periods"]) if caged else None,
        "max_mem_mb": round(max_mem / 1e6, 1) if max_mem else None,
        "soundings_scored": len(lags), "placed_scored": len(errs),
        "stamp_lag_median_ms": round(statistics.median(lags), 2) if lags else None,
        "stamp_lag_p99_ms": round(pct(lags, 0.99), 2) if lags else None,
        "placement_median_m": round(statistics.median(errs), 4) if errs else None,
        "placement_p99_m": round(pct(errs, 0.99), 4) if errs else None,
        "soundings_dropped": dropped,
        "link_state_at_end": (vstat.get("link") or {}).get("state"),
        "blkio": cage.blkio if cage else None,
    }
    with contextlib.suppress(OSError):
        import shutil
        if not args.keep:
            shutil.rmtree(work)
    return out


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--duration", type=float, default=120.0, help="seconds of mission per run (120)")
    ap.add_argument("--links", nargs="+", choices=("tcp", "uart", "uart-mavsdk"),
                    default=["tcp", "uart"],
                    help="tcp, uart (the daemon's relay), uart-mavsdk (MAVSDK's own serial reader)")
    ap.add_argument("--budgets", nargs="+", choices=("free", "cage"), default=["free", "cage"])
    ap.add_argument("--repeat", type=int, default=1, help="runs of each combination (1)")
    ap.add_argument("--spacing", type=float, default=25.0)
    ap.add_argument("--keep", action="store_true", help="keep the work directories")
    ap.add_argument("--json", action="store_true")
    args = ap.parse_args(argv)
    problem = cage_problem()
    runs: list[dict[str, Any]] = []
    skipped: list[str] = []
    for budget in args.budgets:
        if budget == "cage" and problem is not None:
            skipped.append(f"cage runs skipped: {problem}")
            continue
        for link in args.links:
            for _ in range(args.repeat):
                r = run_once(link, budget == "cage", args)
                runs.append(r)
                if not args.json:
                    print(json.dumps(r), file=sys.stderr)
    free = {ln: [r["cpu_pct_one_core"] for r in runs if r["link"] == ln and r["budget"] == "unlimited"]
            for ln in ("tcp", "uart")}
    ratio = (statistics.median(free["uart"]) / statistics.median(free["tcp"])
             if free["uart"] and free["tcp"] and statistics.median(free["tcp"]) > 0 else None)
    result = {"runs": runs, "skipped": skipped, "targets": TARGETS,
              "uart_vs_tcp_cpu_unlimited": round(ratio, 2) if ratio else None,
              "load_average_1m": round(os.getloadavg()[0], 2)}
    if args.json:
        print(json.dumps(result, indent=2))
        return 0
    cols = ("link", "budget", "cpu_pct_one_core", "cpu_pct_of_cage", "throttled_periods", "periods",
            "stamp_lag_median_ms", "stamp_lag_p99_ms", "placement_median_m", "placement_p99_m",
            "soundings_dropped", "soundings_scored", "mission")
    print(" | ".join(cols))
    for r in runs:
        print(" | ".join(str(r.get(c)) for c in cols))
    print(f"targets: {TARGETS}")
    print(f"UART/TCP CPU, unlimited: {result['uart_vs_tcp_cpu_unlimited']} (target <= 1.5)")
    for s in skipped:
        print(s)
    return 0


if __name__ == "__main__":
    sys.exit(main())
