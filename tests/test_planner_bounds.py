"""Each plan carries its pattern's own lower bound of path length (missions/planner/bounds.py),
and `riverine metrics` prints it from the plan file."""

from __future__ import annotations

import json
import math
from pathlib import Path

import pytest
import shapely
from rivercrops import crop
from shapely.geometry import Polygon

from missions.planner.base import PlanParams
from missions.planner.bounds import lcover_crossings
from missions.planner.pipeline import plan_path
from missions.river.geo import LocalProjection
from missions.river.maps import MapProvenance, RiverMap, from_polygon
from onboard.cli.main import main

PROJ = LocalProjection(10.0, 45.0)
PROV = MapProvenance("strip", "0" * 64, "polygon", "EPSG:4326", None)


def strip(width: float, length: float) -> RiverMap:
    poly = Polygon([(0, -width / 2), (length, -width / 2), (length, width / 2), (0, width / 2)])
    wgs = PROJ.geometry_to_wgs84(poly)
    s, e = PROJ.to_wgs84(0.0, 0.0), PROJ.to_wgs84(length, 0.0)
    return from_polygon(wgs, PROV, start=(float(s[0]), float(s[1])), end=(float(e[0]), float(e[1])))


@pytest.mark.parametrize(("width", "passes"), [(30.0, 3), (40.0, 5)])  # 40 m: 4 passes, even → 5 crossings
def test_lcover_bound_is_the_passes_with_parity(width: float, passes: int) -> None:
    river = strip(width, 600.0)
    params = PlanParams(spacing_m=10.0)
    path = plan_path(river, "lcover", params)
    c, w = lcover_crossings(path.frame, params)
    assert set(c.tolist()) == {passes}
    length = float(path.frame.stations[-1].u_m - path.frame.stations[0].u_m)
    assert path.bound_m == pytest.approx(passes * length, rel=1e-6)
    plan_len = float(sum(math.hypot(*(b - a)) for a, b in zip(path.pts[:-1], path.pts[1:], strict=True)))
    # A bound: the plan is never shorter, and on a plain strip it is close to it.
    assert path.bound_m <= plan_len <= 1.10 * path.bound_m


def test_return_plans_bound_even_crossings() -> None:
    river = strip(30.0, 600.0)
    params = PlanParams(spacing_m=10.0, end_behaviour="return")
    path = plan_path(river, "lcover", params)
    c, _ = lcover_crossings(path.frame, params)
    assert set(c.tolist()) == {4}


@pytest.mark.parametrize("pattern", ["tcover", "zcover"])
def test_other_patterns_are_at_least_their_bound(pattern: str) -> None:
    river = strip(60.0, 500.0)
    path = plan_path(river, pattern, PlanParams(spacing_m=10.0))
    plan_len = float(sum(math.hypot(*(b - a)) for a, b in zip(path.pts[:-1], path.pts[1:], strict=True)))
    assert 0 < path.bound_m <= plan_len


def test_metrics_prints_the_bound_from_the_plan(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    m = crop("rhine_ketsch_mannheim_de")
    reach = tmp_path / "rhine_crop.geojson"
    reach.write_text(json.dumps({"type": "Feature", "properties": {
        "start_lonlat": list(m.start_lonlat), "end_lonlat": list(m.end_lonlat)},
        "geometry": shapely.geometry.mapping(m.water_wgs84)}))
    plan = tmp_path / "r.plan"
    assert main(["plan", str(reach), "--pattern", "lcover", "--spacing", "20", "-o", str(plan), "--json"]) == 0
    planned = json.loads(capsys.readouterr().out)["metrics"]
    assert 0 < planned["bound_length_m"] <= planned["path_length_m"]
    assert planned["path_to_bound"] == pytest.approx(planned["path_length_m"] / planned["bound_length_m"], abs=1e-3)
    stored = json.loads(plan.read_text())["riverine"]["metrics"]
    assert stored["bound_length_m"] == planned["bound_length_m"]
    assert main(["metrics", str(plan), "--json"]) == 0
    again = json.loads(capsys.readouterr().out)["metrics"]
    assert again["bound_length_m"] == planned["bound_length_m"]
    assert again["path_to_bound"] == pytest.approx(planned["path_to_bound"], abs=0.01)
    assert main(["metrics", str(plan)]) == 0
    text = capsys.readouterr().out
    assert "× its pattern's bound" in text and "× the ideal" in text
