"""The time model against flown time: plans flown by our simulator (onboard/sim) under a
1.0 m/s current with a 2.5 m/s boat, predicted within 5 %.

The simulator runs in-process on a hand-driven clock (onboard/sim/inproc.py): the same
physics, autopilot and mission protocol as the simulator process, with the mission
uploaded and started over MAVLink, but no sockets and no real time (a 40-minute flight
in a few seconds of CPU, and the same figures on a loaded machine). The planner's
``profile:V`` current and the simulator's ``--current V`` are the same rule (docs/planner.md).
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
from rivercrops import write_crop

from missions.maps import load_map
from missions.planner.base import PlanParams
from missions.planner.pipeline import plan_path
from onboard.sim.inproc import InProcessSim
from onboard.sim.runner import SimConfig

BOAT, WP, CURRENT = 2.5, 4.0, 1.0


def fly(map_path: Path, pts: np.ndarray, to_wgs84: object) -> float:
    """Simulated seconds from AUTO to "Mission Complete" over the waypoints ``pts`` (local)."""
    lon, lat = to_wgs84(pts[:, 0], pts[:, 1])  # type: ignore[operator]
    sim = InProcessSim(SimConfig(map_path=str(map_path), home=(float(lon[0]), float(lat[0])), listen=[],
                                 current_mps=CURRENT, max_speed_mps=BOAT))
    try:
        gcs = sim.gcs()
        sim.run_until(30.0)  # boot, GPS fix, pre-arm checks
        sim.vehicle.params.set("WP_SPEED", WP)
        gcs.upload_mission([(float(a), float(b)) for a, b in zip(lat, lon, strict=True)])
        gcs.start_mission()
        t_start = None
        limit = sim.clock.t + 20000.0
        while sim.clock.t < limit:
            sim.run_until(sim.clock.t + 0.5)
            state = sim.vehicle.mission_state
            if t_start is None and state == "running":
                t_start = sim.clock.t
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
    flown = fly(map_path, pts, rmap.projection.to_wgs84)
    assert abs(predicted - flown) <= 0.05 * flown, (predicted, flown)
