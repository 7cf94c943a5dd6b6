"""The time model against flown time: plans flown by our simulator (onboard/sim) under a
1.0 m/s current with a 2.5 m/s boat, predicted within 5 %.

The simulator runs in-process on a hand-driven clock (tests/support/inproc.py): the same
physics, autopilot and mission protocol as the simulator process, with the mission
uploaded and started over MAVLink, but no sockets and no real time (a 40-minute flight
in a few seconds of CPU, and the same figures on a loaded machine). The planner's
``profile:V`` current and the simulator's ``--current V`` are the same rule (docs/planner.md).
T-Cover's lines, across the current, are held within 3 m over the ground (the autopilot crabs).
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
from rivercrops import write_crop
from support.inproc import InProcessSim

from missions.planner.base import PlanParams
from missions.planner.pipeline import plan_path
from missions.river.maps import load_map
from onboard.sim.runner import SimConfig

BOAT, WP, CURRENT = 2.5, 4.0, 1.0


def fly(map_path: Path, pts: np.ndarray, to_wgs84: object, track: list[tuple[float, float, int]] | None = None,
        *, current: float = CURRENT, boat: float = BOAT, wp: float = WP, limit_s: float = 20000.0) -> float:
    """Simulated seconds from AUTO to "Mission Complete" over the waypoints ``pts`` (local);
    ``track``: gets the hull's true (lon, lat) and the leg it is on (k: pts[k] → pts[k + 1])
    every half second of the flight. benchmarks/flown.py flies whole plans with it."""
    lon, lat = to_wgs84(pts[:, 0], pts[:, 1])  # type: ignore[operator]
    sim = InProcessSim(SimConfig(map_path=str(map_path), home=(float(lon[0]), float(lat[0])), listen=[],
                                 current_mps=current, max_speed_mps=boat))
    try:
        gcs = sim.gcs()
        sim.run_until(30.0)  # boot, GPS fix, pre-arm checks
        sim.vehicle.params.set("WP_SPEED", wp)
        gcs.upload_mission([(float(a), float(b)) for a, b in zip(lat, lon, strict=True)])
        gcs.start_mission()
        t_start = None
        limit = sim.clock.t + limit_s
        while sim.clock.t < limit:
            sim.run_until(sim.clock.t + 0.5)
            state = sim.vehicle.mission_state
            if t_start is None and state == "running":
                t_start = sim.clock.t
            if track is not None and t_start is not None:
                b = sim.sim.boat.state
                lo, la = sim.sim.river.proj.to_wgs84(b.x, b.y)
                track.append((float(lo), float(la), sim.vehicle.cur - 2))  # seq 0 is home
            if state == "complete":
                break
        assert t_start is not None and sim.vehicle.mission_state == "complete"
        return sim.clock.t - t_start
    finally:
        sim.close()


@pytest.mark.timeout(300)
@pytest.mark.parametrize(("river", "pattern", "legs"), [
    ("rhine_ketsch_mannheim_de", "lcover", 40),
    ("roanoke_river_va", "lcover", 60),
    ("neckar_heidelberg_de", "tcover", 50),  # lines across the current: the boat crabs
])
def test_predicted_time_is_within_5pct_of_flown(river: str, pattern: str, legs: int, tmp_path: Path) -> None:
    map_path = write_crop(river, tmp_path / f"{river}.geojson")
    rmap = load_map(map_path)
    params = PlanParams(spacing_m=20.0, current=f"profile:{CURRENT}", boat_speed_mps=BOAT, wp_speed_mps=WP)
    path = plan_path(rmap, pattern, params)
    pts = path.pts[: legs + 1]
    from missions.planner.timing import predict

    predicted = predict(pts, path.current, path.boat).total_s
    track: list[tuple[float, float, int]] = []
    flown = fly(map_path, pts, rmap.projection.to_wgs84, track)
    assert abs(predicted - flown) <= 0.05 * flown, (predicted, flown)
    if pattern == "tcover":  # the lines across the current are held over the ground
        t = np.asarray(track)
        x, y = rmap.projection.to_local(t[:, 0], t[:, 1])
        off = line_offsets(pts, path.roles[: legs + 1], np.column_stack([x, y]), t[:, 2].astype(int))
        assert len(off) > 100 and float(off.max()) <= 3.0, float(off.max())


def line_offsets(pts: np.ndarray, roles: list[str], xy: np.ndarray, leg: np.ndarray,
                 trim_m: float = 10.0) -> np.ndarray:
    """Distances from the track's points on each survey leg to that leg's line (more than
    ``trim_m`` from its ends: the corners are the autopilot's to round)."""
    out = []
    for k, (a, b, role) in enumerate(zip(pts[:-1], pts[1:], roles[1:], strict=True)):
        d = b - a
        n = float(np.hypot(*d))
        if role != "survey" or n < 3 * trim_m:
            continue
        u = d / n
        rel = xy[leg == k] - a
        along = rel @ u
        across = np.abs(rel[:, 0] * u[1] - rel[:, 1] * u[0])
        pick = (along > trim_m) & (along < n - trim_m)
        out.extend(across[pick].tolist())
    return np.asarray(out)
