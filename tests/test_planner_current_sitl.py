"""The time model against the real ArduPilot Rover SITL (``../shared/sitl``) in a 1.0 m/s tide.

SITL's tide is uniform: ``SIM_TIDE_SPEED`` m/s coming FROM ``SIM_TIDE_DIR`` (degrees), applied
while armed; no banks. The plan is made with ``--current uniform:1.0`` on a crop of the Rhine
whose downstream direction (v_s → far end) is set as the tide's (SIM_TIDE_DIR = that bearing +
180°), and its predicted time (missions/planner/timing.py) is checked against the autopilot's own
clock from AUTO to the last waypoint reached: within 10 % (issue 23). The boat: the motorboat at
``MOT_THR_MAX`` 30 (the lowest the parameter takes) with ``WP_SPEED`` 30 so the throttle, not the
speed loop, is the limit: 5.47 m/s through the water, measured on a 600 m leg north and back in
a 1 m/s tide from the north (4.47 and 6.47 m/s over the ground). Wind and waves off.
"""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import pytest
from rivercrops import write_crop
from sitl_flight import fly
from support.sitl import SitlProcess, find_binary

from missions.planner.base import PlanParams
from missions.planner.pipeline import plan_path
from missions.planner.timing import predict
from missions.river.maps import load_map

pytestmark = pytest.mark.skipif(find_binary() is None, reason="no ArduPilot SITL (../shared/sitl/ardurover)")

#: The motorboat's speed through the water at MOT_THR_MAX 30 (measured, see above).
BOAT_MPS = 5.47
TIDE_MPS = 1.0
LEGS = 40


@pytest.mark.timeout(900)
def test_predicted_time_within_10pct_of_sitl_in_a_tide(tmp_path: Path) -> None:
    map_path = write_crop("rhine_ketsch_mannheim_de", tmp_path / "rhine.geojson")
    rmap = load_map(map_path)
    params = PlanParams(spacing_m=20.0, current=f"uniform:{TIDE_MPS:g}", boat_speed_mps=BOAT_MPS)
    path = plan_path(rmap, "lcover", params)
    pts = path.pts[: LEGS + 1]
    # The tide flows along the reach's downstream direction where these legs are.
    sts = path.frame.stations
    down = np.asarray(sts[-1].point(0.5 * (sts[-1].intervals[0][0] + sts[-1].intervals[-1][1]))) - \
        np.asarray(sts[0].point(0.5 * (sts[0].intervals[0][0] + sts[0].intervals[-1][1])))
    bearing = math.degrees(math.atan2(down[0], down[1])) % 360.0  # clockwise from north
    predicted = predict(pts, path.current, path.boat).total_s
    lon, lat = rmap.projection.to_wgs84(pts[:, 0], pts[:, 1])
    items = [(float(lat[0]), float(lon[0]))] + [(float(a), float(b)) for a, b in zip(lat, lon, strict=True)]
    sim_params = {"SIM_TIDE_SPEED": TIDE_MPS, "SIM_TIDE_DIR": (bearing + 180.0) % 360.0, "SIM_WIND_SPD": 0.0,
                  "SIM_WAVE_ENABLE": 0.0, "WP_SPEED": 30.0, "MOT_THR_MAX": 30.0}
    binary = find_binary()
    assert binary is not None
    with SitlProcess.start(binary, home=(float(lon[0]), float(lat[0])), speedup=10, params=sim_params) as sitl:
        flown, _ = fly(sitl, items, within_s=1200.0)
    assert abs(predicted - flown) <= 0.10 * flown, (predicted, flown, bearing)
