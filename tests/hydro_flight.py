"""Issue 21's acceptance survey, flown for real: ``fly_hydro21(out)``.

The real ``riverine sim --scenario hydro21`` (lever arm (1.0, 0.4, 0.3) m, water at
8 °C with the sounder set to 1500 m/s, the stage rising 0.4 m during the run, a
0.2 m/km slope between two gauges, RTK fixed heights, small roll and pitch), the real
daemon against it (MAVSDK link, sounder on a pty, recorder) with the boat's geometry
in its ``[geometry]`` table, flying an L-Cover plan whose lines alternate direction.
Returns the MCAP file(s), the two gauge CSV files, the per-sounding truth and the
truth functions::

    from hydro_flight import fly_hydro21

    run = fly_hydro21(tmp_path / "h21")            # ~2-4 min of wall time here
    run.mcap                                       # [Path] the run's log (compacted)
    run.gauges                                     # [Path] gauge_upstream.csv, gauge_downstream.csv
    run.truth                                      # [dict] one per sounding (truth.jsonl)
    run.hydro.bed_elevation_lonlat(lon, lat)       # the bed on the datum, vectorised
    run.hydro.water_level(x, y, t_sim)             # the level (local metres, simulated s)
    run.transducer_truth()                         # numpy arrays: utc_s, lon, lat, bed, ...
    run.settings                                   # HydroSettings as flown (draft, lever arm, ...)

``overrides`` changes single scenario values (``{"slope_m_per_km": 0.0}``); ``config_extra``
changes what the daemon is told (e.g. a wrong lever arm) without touching the truth.
"""

from __future__ import annotations

import json
import os
import signal
import socket
import subprocess
import time
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import Any

import numpy as np

from onboard.cli.control_client import ControlClient
from onboard.cli.demo import (
    DEMO_MAP,
    FIX_TIMEOUT_S,
    READY_TIMEOUT_S,
    RIVERINE,
    _wait_ready,
    drain,
    finish_compaction,
    load_and_start,
    load_timeout_s,
)
from onboard.sim.bathymetry import SCENARIOS, Bathymetry, Hydro, HydroSettings
from onboard.sim.launcher import SimProcess

#: The scenario's cruise speed (the simulated Rover's WP_SPEED), m/s.
CRUISE_MPS = 2.0
#: The simulated sounder's latency to the end of its DPT sentence, simulated s: 0.05 s to
#: the first byte (``riverine sim --depth-latency``) and ~21 bytes at 4800 baud.
SIM_LATENCY_S = 0.05 + 21 * 10 / 4800
#: Simulated seconds from the simulator's start to the mission's start (boot, EKF, upload).
START_S = 40.0


@dataclass
class HydroRun:
    out: Path
    mcap: list[Path]
    gauges: list[Path]
    truth_path: Path
    plan: Path
    config: Path
    settings: HydroSettings
    hydro: Hydro
    sim_info: dict[str, Any]
    mission_sim_s: tuple[float, float]  # simulated start and end of the mission
    truth: list[dict[str, Any]] = field(default_factory=list)

    def transducer_truth(self) -> dict[str, np.ndarray]:
        """Per sounding that went on the wire: UTC, transducer lon/lat, bed elevation, water
        level, true depth below the surface, reported raw range, ... (numpy arrays)."""
        sent = [r for r in self.truth if r["sent"] and r.get("raw_depth_m") is not None]
        keys = ("utc_s", "t_sim_s", "lon", "lat", "transducer_lon", "transducer_lat", "bed_elevation_m",
                "water_level_m", "depth_m", "raw_depth_m", "true_range_m", "heading_deg", "roll_deg",
                "pitch_deg", "antenna_ellipsoid_height_m", "chainage_m")
        return {k: np.array([np.nan if r.get(k) is None else r[k] for r in sent], float) for k in keys}

    @property
    def stage_rise_during_mission_m(self) -> float:
        t0, t1 = self.mission_sim_s
        return float(self.settings.stage_rise(t1) - self.settings.stage_rise(t0))


def daemon_config(path: Path, *, sim: SimProcess, data_dir: Path, socket_path: Path,
                  settings: HydroSettings, speedup: float, extra: dict[str, Any] | None = None) -> None:
    """The daemon's config: the simulator's ports and the boat's true geometry. The
    sounder's latency is the simulator's (0.05 simulated s) in the daemon's wall seconds."""
    geo: dict[str, Any] = {
        "antenna_to_transducer_m": list(settings.lever_arm),
        "antenna_height_above_waterline_m": round(settings.antenna_height_m, 6),
        "offset_m": settings.draft_m,
        "sound_speed_mps": settings.sounder_sound_speed_mps or 1500.0,
        "latency_s": SIM_LATENCY_S / speedup,
        **(extra or {}),
    }
    path.write_text(f"""# Written by tests/hydro_flight.py: the daemon against riverine sim --scenario hydro21.
version = 1
boat_id = "hydro21"

[vehicle]
url = "{sim.mavsdk_url}"
connect_timeout_s = 20

[geometry]
antenna_to_transducer_m = {json.dumps(geo["antenna_to_transducer_m"])}
antenna_height_above_waterline_m = {geo["antenna_height_above_waterline_m"]}

[sensors.depth]
kind = "depth"
url = "{sim.depth_path}"
baud = 4800
latency_s = {geo["latency_s"]!r}
offset_m = {geo["offset_m"]}
sound_speed_mps = {geo["sound_speed_mps"]}

[sensors.sidescan]
kind = "sidescan"
url = "{sim.sidescan_path}"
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


def fly_hydro21(out: Path, *, map_path: Path = DEMO_MAP, plan: Path | None = None, spacing_m: float = 25.0,
                speedup: float = 20.0, timeout_s: float = 900.0, seed: int = 0,
                overrides: dict[str, Any] | None = None, config_extra: dict[str, Any] | None = None,
                gauge_interval_s: float = 60.0) -> HydroRun:
    """Fly the acceptance scenario; see the module docstring."""
    out = Path(out).resolve()
    out.mkdir(parents=True, exist_ok=True)
    plan_path = out / "hydro21.plan"
    if plan is not None:
        plan_path.write_bytes(Path(plan).read_bytes())
    else:
        subprocess.run([*RIVERINE, "plan", str(map_path), "--pattern", "lcover", "--spacing", str(spacing_m),
                        "-o", str(plan_path)], check=True, capture_output=True, timeout=180)
    doc = json.loads(plan_path.read_text())
    meta = doc.get("riverine", {})
    length_m = float(meta.get("metrics", {}).get("path_length_m") or 2000.0)
    start = (meta.get("parameters") or {}).get("start_lonlat")
    # The stage rises 0.4 m over the mission (as planned: its length at cruise speed).
    rise_s = max(60.0, length_m / CRUISE_MPS)
    base = {**SCENARIOS["hydro21"], "stage_rise_s": rise_s, "stage_rise_start_s": START_S,
            **(overrides or {})}
    settings = HydroSettings(**{**base, "draft_m": 0.2})
    args = ["--scenario", "hydro21", "--seed", str(seed), "--draft", str(settings.draft_m),
            "--gauges", str(out / "gauges"), "--gauge-interval", str(gauge_interval_s),
            "--stage-rise-time", repr(settings.stage_rise_s), "--stage-rise-start", repr(settings.stage_rise_start_s),
            "--lever-arm", ",".join(repr(v) for v in settings.lever_arm),
            "--stage-rise", repr(settings.stage_rise_m), "--slope", repr(settings.slope_m_per_km),
            "--water-temp", repr(settings.water_temperature_c),
            "--geoid-separation", repr(settings.geoid_separation_m),
            "--roll", repr(settings.roll_amplitude_deg), "--pitch", repr(settings.pitch_amplitude_deg),
            "--gnss-v-sigma", repr(settings.gnss_v_sigma_m), "--level0", repr(settings.level0_m)]
    if settings.sounder_sound_speed_mps is not None:
        args += ["--sounder-sound-speed", repr(settings.sounder_sound_speed_mps)]
    home = (float(start[0]), float(start[1])) if start else None
    sim = SimProcess.start(map_path, speedup=speedup, workdir=out / "sim", home=home, extra_args=args)
    daemon: subprocess.Popen[bytes] | None = None
    notify_path = out / "notify.sock"
    notify_path.unlink(missing_ok=True)
    notify = socket.socket(socket.AF_UNIX, socket.SOCK_DGRAM)
    notify.bind(str(notify_path))
    cfg_path, sock_path = out / "riverine.toml", out / "control.sock"
    t_wall0 = time.monotonic()
    try:
        daemon_config(cfg_path, sim=sim, data_dir=out / "data", socket_path=sock_path, settings=settings,
                      speedup=speedup, extra=config_extra)
        with open(out / "daemon.log", "wb") as logf:
            daemon = subprocess.Popen([*RIVERINE, "daemon", "--config", str(cfg_path)], stdout=logf,
                                      stderr=subprocess.STDOUT, env=dict(os.environ, NOTIFY_SOCKET=str(notify_path)))
        _wait_ready(notify, daemon, READY_TIMEOUT_S)
        drain(notify)
        n_items = len(doc.get("mission", {}).get("items", []))
        with ControlClient(sock_path, timeout_s=load_timeout_s(n_items)) as client:
            load_and_start(client, doc, plan_path.name, fix_timeout_s=FIX_TIMEOUT_S)
            t_start = float(sim.request({"cmd": "state"}, timeout_s=30.0).get("t_sim_s", 0.0))
            while True:
                m = client.request("status").get("mission", {})
                if m.get("state") == "complete":
                    break
                if m.get("state") in ("aborted", "overridden", "interrupted", "idle"):
                    raise RuntimeError(f"the mission ended {m.get('state')}: {m.get('last_event')}; "
                                       f"see {out / 'daemon.log'}")
                if time.monotonic() - t_wall0 > timeout_s:
                    raise RuntimeError(f"the mission did not complete within {timeout_s:.0f} s "
                                       f"(at {float(m.get('progress') or 0) * 100:.0f} %)")
                time.sleep(0.5)
            t_end = float(sim.request({"cmd": "state"}, timeout_s=30.0).get("t_sim_s", 0.0))
        daemon.send_signal(signal.SIGTERM)
        if daemon.wait(60) != 0:
            raise RuntimeError(f"the daemon exited {daemon.returncode}; see {out / 'daemon.log'}")
    finally:
        if daemon is not None and daemon.poll() is None:
            daemon.kill()
            daemon.wait()
        sim.stop()  # the gauges get their last row
        notify.close()
        notify_path.unlink(missing_ok=True)
    logs = out / "data" / "logs"
    finish_compaction(logs)
    info = sim.info
    truth_path = Path(sim.truth_path or out / "sim" / "truth.jsonl")
    truth = [json.loads(line) for line in truth_path.read_text().splitlines() if line.strip()]
    hydro = Hydro(Bathymetry.from_map(map_path, seed), settings)
    sim_settings = info.get("hydro") or {}
    assert sim_settings.get("lever_arm_m") == list(settings.lever_arm), (sim_settings, settings)
    return HydroRun(out=out, mcap=sorted(logs.glob("*.mcap")),
                    gauges=sorted((out / "gauges").glob("gauge_*.csv"), reverse=True),
                    truth_path=truth_path, plan=plan_path, config=cfg_path, settings=replace(settings),
                    hydro=hydro, sim_info=info, mission_sim_s=(t_start, t_end), truth=truth)


def main(argv: list[str] | None = None) -> int:
    """``python tests/hydro_flight.py OUT [--speedup N]``: fly it, print where things are (JSON)."""
    import argparse

    ap = argparse.ArgumentParser(description="fly issue 21's acceptance scenario (sim + daemon)")
    ap.add_argument("out", type=Path)
    ap.add_argument("--speedup", type=float, default=20.0)
    ap.add_argument("--map", type=Path, default=DEMO_MAP)
    ap.add_argument("--spacing", type=float, default=25.0)
    a = ap.parse_args(argv)
    run = fly_hydro21(a.out, map_path=a.map, speedup=a.speedup, spacing_m=a.spacing)
    print(json.dumps({"mcap": [str(p) for p in run.mcap], "gauges": [str(p) for p in run.gauges],
                      "truth": str(run.truth_path), "config": str(run.config), "plan": str(run.plan),
                      "mission_sim_s": run.mission_sim_s,
                      "stage_rise_during_mission_m": round(run.stage_rise_during_mission_m, 4),
                      "soundings": len(run.transducer_truth()["utc_s"]),
                      "hydro": run.sim_info.get("hydro")}, indent=2))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
