"""Planning for time (issue 23): under a current, L-Cover's passes go upriver where the current
is weakest (near the banks) and downriver in the thalweg; the plan is faster, predicted and
flown on our simulator, at the same coverage and with every leg in the water."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest
import shapely
from shapely.geometry import LineString, Polygon
from test_planner_current_sim import fly

from missions.planner.base import PlanParams
from missions.planner.pipeline import PlannedPath, _plan_path, plan_path
from missions.plans import metrics
from missions.river.geo import LocalProjection
from missions.river.maps import MapProvenance, RiverMap, from_polygon

PROJ = LocalProjection(10.0, 45.0)
PROV = MapProvenance("strip", "0" * 64, "polygon", "EPSG:4326", None)
W, L = 50.0, 600.0  # five passes at s = 10
PARAMS = PlanParams(spacing_m=10.0, current="profile:1.0", boat_speed_mps=2.5, wp_speed_mps=4.0)


@pytest.fixture(scope="module")
def river() -> RiverMap:
    poly = Polygon([(0, -W / 2), (L, -W / 2), (L, W / 2), (0, W / 2)])
    s, e = PROJ.to_wgs84(0.0, 0.0), PROJ.to_wgs84(L, 0.0)
    return from_polygon(PROJ.geometry_to_wgs84(poly), PROV, start=(float(s[0]), float(s[1])),
                        end=(float(e[0]), float(e[1])))


def mean_current(path: PlannedPath, upriver: bool) -> float:
    """Length-weighted current along the survey legs that run upriver (or downriver)."""
    d = np.diff(path.pts, axis=0)
    seg = np.hypot(d[:, 0], d[:, 1])
    survey = np.asarray(path.roles[1:]) == "survey"
    up = d[:, 0] < -0.5 * seg  # the strip runs west → east, downriver +x
    pick = survey & (up if upriver else d[:, 0] > 0.5 * seg)
    v = path.current.at((path.pts[:-1] + path.pts[1:])[pick] / 2)
    return float(np.hypot(v[:, 0], v[:, 1]) @ seg[pick] / seg[pick].sum())


def test_passes_go_upriver_near_the_banks_and_the_plan_is_faster(river: RiverMap) -> None:
    blind = _plan_path(river, "lcover", PARAMS)
    assert blind is not None
    best = plan_path(river, "lcover", PARAMS)
    assert best.time is not None and blind.time is not None
    assert best.blind_time_s == pytest.approx(blind.time.total_s)
    assert best.time.total_s <= 0.95 * blind.time.total_s
    assert mean_current(blind, upriver=True) > 0.85  # the snake's up passes in the fast water
    assert mean_current(best, upriver=True) < 0.75 * mean_current(blind, upriver=True)
    assert mean_current(best, upriver=False) > mean_current(blind, upriver=False)
    cov = {}
    for name, path in (("blind", blind), ("best", best)):
        m = metrics.compute(path.pts, path.roles, river.water_local, footprint_m=10.0, margin_m=3.0,
                            start=river.start_local)
        cov[name] = m.covered_area_pct
        legal = river.water_local.buffer(-3.0 + 1e-3)
        assert LineString(path.pts).difference(legal).length == pytest.approx(0.0, abs=1e-6)
    # The same lanes, in another order: the same coverage (the strip's square ends are the
    # 4 % left, beyond the lanes' turns, in still water too; the shared rivers keep ≥ 99 %).
    assert cov["best"] >= cov["blind"] - 0.1


def test_still_water_and_a_uniform_current_keep_the_plain_snake(river: RiverMap) -> None:
    plain = plan_path(river, "lcover", PlanParams(spacing_m=10.0))
    uniform = plan_path(river, "lcover", PlanParams(spacing_m=10.0, current="uniform:1.0", boat_speed_mps=2.5))
    assert np.array_equal(plain.pts, uniform.pts)  # nothing to gain where the current is the same everywhere


@pytest.mark.timeout(600)
def test_the_faster_plan_flies_faster_on_the_simulator(river: RiverMap, tmp_path: Path) -> None:
    mp = tmp_path / "strip.geojson"
    mp.write_text(json.dumps({"type": "Feature", "properties": {
        "start_lonlat": list(river.start_lonlat), "end_lonlat": list(river.end_lonlat)},
        "geometry": shapely.geometry.mapping(river.water_wgs84)}))
    blind = _plan_path(river, "lcover", PARAMS)
    assert blind is not None
    best = plan_path(river, "lcover", PARAMS)
    assert best.time is not None and blind.time is not None
    flown_blind = fly(mp, blind.pts, river.projection.to_wgs84)
    flown_best = fly(mp, best.pts, river.projection.to_wgs84)
    assert flown_best <= 0.95 * flown_blind, (flown_best, flown_blind)
    for pred, flown in ((blind.time.total_s, flown_blind), (best.time.total_s, flown_best)):
        assert abs(pred - flown) <= 0.05 * flown, (pred, flown)
