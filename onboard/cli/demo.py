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
   track over the plan to a PNG (:mod:`onboard.cli.demo_report`);
8. makes the corrected product a hydrographer signs (issue 21): the simulator flies
   its ``hydro21`` truths (transducer 1.0, 0.4, 0.3 m from the antenna, water at 8 °C
   with the sounder set to 1500 m/s, the stage rising 0.4 m during the run, a
   0.2 m/km slope, two gauges written as CSV), the plan has crosslines, and
   ``missions.survey`` turns the log and the gauges into bed elevations on the
   gauges' datum with their TVU (GeoTIFF + BAG), the crossline check, the S-44
   orders met and the HTML report — scored against the simulator's truth.

``--boats N`` flies N boats at once, the reach split between them
(:mod:`onboard.cli.demo_fleet`, docs/fleet.md). The command's options are in
:mod:`onboard.cli.demo_cmd`.

The helpers that run the real daemon against the simulator (:func:`write_config`,
:func:`load_and_start`, ...) serve the end-to-end tests and benchmarks too.
"""

from __future__ import annotations

import json
import os
import shutil
import signal
import socket
import subprocess
import sys
import threading
import time
from dataclasses import replace
from pathlib import Path
from typing import Any

from onboard.cli.demo_report import (
    DemoError,
    DemoSummary,
    corrected_product,
    summarise,
)

DEMO_MAP = Path(__file__).resolve().parents[1] / "data" / "demo" / "neckar_heidelberg_demo.geojson"
RIVERINE = [sys.executable, "-m", "onboard.cli"]
# Timeouts, from what each waits for, with room for a busy two-core machine (the
# demo's wall time is ~1 min idle; a loaded machine stretches everything 2-3x).
DEMO_TIMEOUT_S = 600.0  # the whole run: a cap, not the expected time
STALL_S = 60.0  # no progress for this long while flying: something is wrong
SIM_QUERY_TIMEOUT_S = 30.0
READY_TIMEOUT_S = 90.0  # the daemon's READY: link connect + sensors (its own STARTUP_WAIT_S is 20)
FIX_TIMEOUT_S = 120.0  # the simulator's 3D fix and home, in wall time at its speed-up
#: Crosslines added to the demo's plan, % of the main lines' length (``plan --crosslines``).
DEMO_CROSSLINES_PCT = 8.0
#: The boat's cruise speed on the simulator (the simulated Rover's WP_SPEED), m/s.
CRUISE_MPS = 2.0
#: Simulated seconds from the simulator's start to the mission's start (boot, EKF, upload):
#: the stage starts rising then, and rises its 0.4 m over the planned mission.
STAGE_RISE_START_S = 40.0
#: The simulated sounder's latency, ping to the end of its DPT sentence, *simulated* s:
#: 0.05 s to the first byte (``riverine sim --depth-latency``) and ~21 bytes at 4800 baud.
SIM_SOUNDER_LATENCY_S = 0.05 + 21 * 10 / 4800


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


def sounder_latency_s(speedup: float) -> float:
    """The simulated sounder's latency as the daemon must be told it, in *wall* seconds.

    The depth driver subtracts its configured ``latency_s`` from each sentence's receipt
    time on the monotonic clock, which is wall time; the simulator's sounder is late by
    :data:`SIM_SOUNDER_LATENCY_S` of *its* clock, which runs ``speedup`` times faster.
    Configuring the simulated 0.05 s at 40x would place every sounding 2 simulated s
    (4 m at cruise) behind where it was taken. On a real boat (1x) the two are one."""
    return SIM_SOUNDER_LATENCY_S / speedup


def hydro_sim_args(gauges_dir: Path, *, stage_rise_s: float, draft_m: float = 0.2) -> list[str]:
    """``riverine sim`` options for the hydrographic truths (docs/simulator.md): the
    ``hydro21`` scenario with the stage rising over ``stage_rise_s`` from the mission's
    start, and the two gauges written as CSV into ``gauges_dir``."""
    return ["--scenario", "hydro21", "--draft", repr(draft_m), "--gauges", str(gauges_dir),
            "--stage-rise-time", repr(stage_rise_s), "--stage-rise-start", repr(STAGE_RISE_START_S)]


def hydro_settings(stage_rise_s: float, draft_m: float = 0.2) -> Any:
    """The simulator's :class:`~onboard.sim.bathymetry.HydroSettings` for :func:`hydro_sim_args`."""
    from onboard.sim.bathymetry import SCENARIOS, HydroSettings

    return HydroSettings(**{**SCENARIOS["hydro21"], "stage_rise_s": stage_rise_s,
                            "stage_rise_start_s": STAGE_RISE_START_S, "draft_m": draft_m})


def write_config(path: Path, *, vehicle_url: str, depth: str, sidescan: str, data_dir: Path,
                 socket_path: Path, speedup: float | None = None, geometry: Any = None) -> None:
    """The daemon's config for the demo: the simulator's ports, the sounder's latency in
    wall seconds at ``speedup`` (:func:`sounder_latency_s`; without it the fixed 0.05 s
    the other callers of this helper were written with), and with ``geometry`` (the simulator's
    ``HydroSettings``) the boat's ``[geometry]``, draft and the sounder's assumed sound
    speed, as a crew would measure and configure them; everything else default."""
    if geometry is not None:
        st = geometry
        boat = f"""
[geometry]
antenna_to_transducer_m = {json.dumps([float(v) for v in st.lever_arm])}
antenna_height_above_waterline_m = {round(float(st.antenna_height_m), 6)!r}
"""
        sounder = f"offset_m = {float(st.draft_m)!r}\nsound_speed_mps = {float(st.sounder_sound_speed_mps or 1500.0)!r}\n"
    else:
        boat, sounder = "", ""
    latency = "latency_s = 0.05" if speedup is None else (
        f"# the simulated sounder's {SIM_SOUNDER_LATENCY_S:.4f} s at {speedup:g}x, in wall seconds\n"
        f"latency_s = {sounder_latency_s(speedup)!r}")
    path.write_text(f"""# Written by riverine demo: the daemon against the simulator.
version = 1
boat_id = "demo"

[vehicle]
url = "{vehicle_url}"
connect_timeout_s = 20
{boat}
[sensors.depth]
kind = "depth"
url = "{depth}"
baud = 4800
{latency}
{sounder}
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
    from drivers.shared.fileio import OutputPathError, check_distinct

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
             plan_file: Path | None = None, live_port: int | None = None,
             crosslines_pct: float = DEMO_CROSSLINES_PCT) -> DemoSummary:
    t_start = time.monotonic()
    map_path = Path(map_path)
    out, river, attribution = prepare_out(map_path, out, plan_file)
    plan_path = out / "demo.plan"
    if plan_file is not None:
        shutil.copyfile(plan_file, plan_path)
    else:
        _say(quiet, f"planning an L-Cover survey of {river.get('title', map_path.name)} "
                    f"with {crosslines_pct:g} % crosslines ...")
        plan_demo(map_path, plan_path, spacing_m, crosslines_pct)
        if not plan_path.exists():
            raise DemoError(f"riverine plan wrote no {plan_path}")
    rig = SimBoat(out, plan_path)
    settings = hydro_settings(rig.stage_rise_s)
    _say(quiet, f"starting the simulator at {speedup:g}x (hydro21: lever arm "
                f"{tuple(settings.lever_arm)} m, water {settings.water_temperature_c:g} °C, "
                f"stage +{settings.stage_rise_m:g} m, slope {settings.slope_m_per_km:g} m/km) ...")
    try:
        rig.start(map_path, speedup, settings, out / "gauges", live_port, quiet)
        rig.load_and_start()
        _say(quiet, "flying the mission ...")
        follow([rig], t_start + timeout_s, timeout_s, quiet)
        rig.stop_daemon()
    finally:
        rig.close()
    finish_compaction(out / "data" / "logs")
    summary = summarise(out, map_path, plan_path, rig.plan, rig.metrics, attribution, rig.simulated_s,
                        time.monotonic() - t_start, spacing_m, rig.daemon_log, rig.daemon_exit, rig.cfg_path)
    _say(quiet, "correcting the soundings and making the product (bed on the datum, TPU, "
                "crosslines, S-44, GeoTIFF, BAG, report) ...")
    product = make_product(out, [Path(f) for f in summary.mcap], out / "gauges", map_path, settings)
    return replace(summary, product=product, wall_s=round(time.monotonic() - t_start, 1))


def prepare_out(map_path: Path, out: Path, plan_file: Path | None) -> tuple[Path, dict[str, Any], str]:
    """The output directory, last run's data, simulator and gauges cleared (after the inputs
    are checked apart from it); the map's properties and attribution."""
    if not map_path.exists():
        raise DemoError(f"{map_path}: no such river map")
    out = out.resolve()
    _check_inputs_apart(out, map_path, plan_file)
    if out.exists():
        for sub in ("data", "gauges", "sim"):
            shutil.rmtree(out / sub, ignore_errors=True)
    out.mkdir(parents=True, exist_ok=True)
    (out / "demo.plan").unlink(missing_ok=True)
    river = json.loads(map_path.read_text())["features"][0]["properties"]
    return out, river, str(river.get("attribution") or river.get("title") or map_path.name)


def plan_demo(map_path: Path, plan_path: Path, spacing_m: float, crosslines_pct: float,
              extra: tuple[str, ...] = ()) -> None:
    """``riverine plan`` of the demo's L-Cover survey (``extra``: e.g. ``--boats 2``)."""
    cross = ["--crosslines", repr(crosslines_pct)] if crosslines_pct > 0 else []
    planned = subprocess.run(
        [*RIVERINE, "plan", str(map_path), "--pattern", "lcover", "--spacing",
         str(spacing_m), *cross, *extra, "-o", str(plan_path)],
        capture_output=True, text=True, timeout=120, check=False)
    if planned.returncode != 0:
        raise DemoError(f"riverine plan failed ({planned.returncode}): "
                        f"{(planned.stderr or planned.stdout).strip()[-800:]}")


def make_product(out: Path, runs: list[Path], gauges_dir: Path, map_path: Path, settings: Any) -> dict[str, Any]:
    """The corrected product (issue 21) of the runs, with the simulator's gauges and truth."""
    from onboard.sim.bathymetry import Bathymetry, Hydro

    gauges = sorted(gauges_dir.glob("gauge_*.csv"), reverse=True)  # upstream, downstream
    if len(gauges) < 2:
        raise DemoError(f"{gauges_dir}: the simulator wrote {len(gauges)} gauge file(s), expected 2")
    return corrected_product(out, runs, [Path(f) for f in gauges], map_path,
                             Hydro(Bathymetry.from_map(map_path, 0), settings))


class SimBoat:
    """One simulated boat: its simulator, its real daemon (config, control socket, data
    directory and notify socket all under ``work``) and the plan it flies."""

    def __init__(self, work: Path, plan_path: Path, label: str = "") -> None:
        self.work = work
        self.label = label  # "boat 1: " in a fleet's messages
        self.plan_path = plan_path
        self.plan: dict[str, Any] = json.loads(plan_path.read_text())
        meta = self.plan.get("riverine", {})
        self.metrics: dict[str, Any] = meta.get("metrics", {})
        start = (meta.get("parameters") or {}).get("start_lonlat")
        self.home = (float(start[0]), float(start[1])) if start else None
        self.cfg_path, self.sock_path = work / "riverine.toml", work / "control.sock"
        self.daemon_log = work / "daemon.log"
        self.sim: Any = None
        self.daemon: subprocess.Popen[bytes] | None = None
        self.notify: socket.socket | None = None
        self.client: Any = None
        self.simulated_s = 0.0
        self.t_sim_start = 0.0
        self.daemon_exit = -1
        self.done = False

    @property
    def stage_rise_s(self) -> float:
        """The stage rises its 0.4 m over the mission as planned (its length at cruise speed)."""
        return max(60.0, float(self.metrics.get("path_length_m") or 2000.0) / CRUISE_MPS)

    def start(self, map_path: Path, speedup: float, settings: Any, gauges_dir: Path,
              live_port: int | None, quiet: bool) -> None:
        from onboard.sim.launcher import SimProcess

        self.sim = SimProcess.start(map_path, speedup=speedup, workdir=self.work / "sim", home=self.home,
                                    extra_args=hydro_sim_args(gauges_dir, stage_rise_s=settings.stage_rise_s,
                                                              draft_m=settings.draft_m))
        notify_path = self.work / "notify.sock"
        notify_path.unlink(missing_ok=True)
        self.notify = socket.socket(socket.AF_UNIX, socket.SOCK_DGRAM)
        self.notify.bind(str(notify_path))
        write_config(self.cfg_path, vehicle_url=self.sim.mavsdk_url, depth=self.sim.depth_path,
                     sidescan=self.sim.sidescan_path, data_dir=self.work / "data", socket_path=self.sock_path,
                     speedup=speedup, geometry=settings)
        if live_port is not None:
            with self.cfg_path.open("a") as f:
                f.write(f"\n[live]\nenabled = true\nport = {int(live_port)}\n")
            _say(quiet, f"live view for Foxglove on ws://127.0.0.1:{live_port}")
        _say(quiet, "starting the daemon ...")
        env = dict(os.environ, NOTIFY_SOCKET=str(notify_path))
        with open(self.daemon_log, "wb") as logf:
            self.daemon = subprocess.Popen([*RIVERINE, "daemon", "--config", str(self.cfg_path)],
                                           stdout=logf, stderr=subprocess.STDOUT, env=env)
        _wait_ready(self.notify, self.daemon, READY_TIMEOUT_S)
        drain(self.notify)

    def load_and_start(self) -> None:
        from onboard.cli.control_client import ControlClient

        n_items = len(self.plan.get("mission", {}).get("items", []))
        # `mission.load` answers after the upload and its read-back, each with retries.
        self.client = ControlClient(self.sock_path, timeout_s=load_timeout_s(n_items))
        load_and_start(self.client, self.plan, self.plan_path.name, fix_timeout_s=FIX_TIMEOUT_S)
        self.t_sim_start = _sim_time(self.sim)

    def poll(self) -> dict[str, Any]:
        """The daemon's status; marks the boat done (and when) once its mission is complete."""
        st: dict[str, Any] = self.client.request("status")
        m = st.get("mission", {})
        if m.get("state") == "complete" and not self.done:
            self.simulated_s = _sim_time(self.sim) - self.t_sim_start
            self.done = True
        elif m.get("state") in ("aborted", "overridden", "interrupted", "idle"):
            raise DemoError(f"{self.label}the mission ended {m.get('state')}: {m.get('last_event')}")
        return st

    def stop_daemon(self) -> None:
        assert self.daemon is not None
        self.daemon.send_signal(signal.SIGTERM)
        self.daemon_exit = self.daemon.wait(30)
        if self.daemon_exit != 0:
            raise DemoError(f"the daemon exited {self.daemon_exit} on SIGTERM; see {self.daemon_log}")

    def close(self) -> None:
        if self.client is not None:
            self.client.close()
        if self.daemon is not None and self.daemon.poll() is None:
            self.daemon.kill()
            self.daemon.wait()
        if self.sim is not None:
            self.sim.stop()
        if self.notify is not None:
            self.notify.close()
            (self.work / "notify.sock").unlink(missing_ok=True)


def follow(rigs: list[SimBoat], deadline: float, timeout_s: float, quiet: bool) -> None:
    """Until every boat's mission is complete; a stall or the deadline is an error."""
    last = ""
    best, best_t = -1.0, time.monotonic()
    while True:
        sts = [rig.poll() for rig in rigs]
        if all(rig.done for rig in rigs):
            return
        progress = sum(float(st.get("mission", {}).get("progress") or 0.0) for st in sts)
        if progress > best:
            best, best_t = progress, time.monotonic()
        if time.monotonic() > deadline:
            raise DemoError(f"the mission did not complete within {timeout_s:.0f} s "
                            f"(at {progress / len(rigs) * 100:.0f} %)")
        if time.monotonic() - best_t > STALL_S:
            m = sts[0].get("mission", {})
            raise DemoError(f"no progress for {STALL_S:.0f} s (at {progress / len(rigs) * 100:.0f} %, "
                            f"state {m.get('state')}: {m.get('last_event')})")
        line = "  ".join(f"{st.get('mission', {}).get('progress', 0) * 100:3.0f} %  item "
                         f"{st.get('mission', {}).get('current_item')}/{st.get('mission', {}).get('items')}  "
                         f"depth {_metres(st.get('depth', {}).get('depth_m'))}" for st in sts)
        if line != last:
            _say(quiet, "  " + line)
            last = line
        time.sleep(0.5)


def _metres(value: Any) -> str:
    """A depth as the crew reads it: ``2.82 m`` (the status gives a float: 2.8200000000000003)."""
    return f"{value:.2f} m" if isinstance(value, int | float) else "-"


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
