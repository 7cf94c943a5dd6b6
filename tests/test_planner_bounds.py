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
from missions.planner.bounds import lcover_crossings, lcover_lanes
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
    # The passes, and the U-turns joining them at both ends: (passes - 1) / 2 at each, each across
    # the gap between neighbouring lanes (the free chord less the outer lanes' inset, over passes - 1).
    e0 = 10.0 / 2 - params.margin_m - 0.5 - params.tolerance_m
    free = path.frame.stations[0].free_length_m
    assert path.bound_m == pytest.approx(passes * length + (free - 2 * e0), rel=1e-4)
    plan_len = float(sum(math.hypot(*(b - a)) for a, b in zip(path.pts[:-1], path.pts[1:], strict=True)))
    # A bound: the plan is never shorter, and on a plain strip it is close to it.
    assert path.bound_m <= plan_len <= 1.10 * path.bound_m


def test_lcover_bound_charges_lanes_that_end() -> None:
    """A strip 40 m wide for 300 m and 20 m wide for 300 m: the bound's lanes go from 5 to 3 (the
    two that end are joined by a U-turn), not 5 all the way, and the bound is at least the passes'."""
    poly = Polygon([(0, -20), (300, -20), (300, -10), (600, -10), (600, 10), (300, 10), (300, 20), (0, 20)])
    wgs = PROJ.geometry_to_wgs84(poly)
    s, e = PROJ.to_wgs84(0.0, 0.0), PROJ.to_wgs84(600.0, 0.0)
    river = from_polygon(wgs, PROV, start=(float(s[0]), float(s[1])), end=(float(e[0]), float(e[1])))
    params = PlanParams(spacing_m=10.0)
    path = plan_path(river, "lcover", params)
    k, total = lcover_lanes(path.frame, params)
    c, w = lcover_crossings(path.frame, params)
    assert (k >= c).all() and set(k.tolist()) == {5, 3}
    assert float((c * w).sum()) < total == path.bound_m
    plan_len = float(sum(math.hypot(*(b - a)) for a, b in zip(path.pts[:-1], path.pts[1:], strict=True)))
    assert path.bound_m <= plan_len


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


def test_lane_assignment_bound_under_a_current() -> None:
    """The blind plan's lanes with their directions chosen for the current: no plan on them is
    faster than the best assignment, the alternating one is what the blind plan's lanes take, and
    with no current the two are the same."""
    from missions.planner.bounds import lane_assignment_s
    from missions.planner.current import StillWater

    river = strip(60.0, 800.0)  # 6 passes (7 crossings): 3 upstream, in the slack water by the banks
    params = PlanParams(spacing_m=10.0, current="profile:1.0", boat_speed_mps=2.5)
    path = plan_path(river, "lcover", params)
    best, alt = lane_assignment_s(path.frame, params, path.current, path.boat)
    assert 0 < best < 0.95 * alt
    still = lane_assignment_s(path.frame, params, StillWater(), path.boat)
    assert still[0] == pytest.approx(still[1])
    ratio = path.best_ratio
    assert ratio is not None and 0.5 < ratio < 1.0
    assert path.time is not None and path.time.total_s >= ratio * path.blind_time_s - 1e-6


def test_narrow_reach_sections_end_at_any_station() -> None:
    """On a narrow reach (3 passes, a 20 m wide spot of 5) the wide section is only as long as the
    wide spot: its boundaries are not rounded out to 50 m blocks (each spare metre there is two
    more lanes of a three-lane river)."""
    import numpy as np

    from missions.planner.sections import SECTION_BLOCK_M, ShortestSections, section_block_m

    counts = [3] * 103 + [5] * 2 + [3] * 100
    u = np.arange(len(counts)) * 10.0
    assert section_block_m(counts, 10.0) == 10.0
    assert section_block_m([12] * 50, 10.0) == SECTION_BLOCK_M
    for block, longest in ((10.0, 20.0), (SECTION_BLOCK_M, 50.0)):
        secs = ShortestSections(10.0, 5.0, block).clusters(u, counts)
        wide = [(u[i1] - u[i0] + 10.0) for i0, i1, n in secs if n == 5]
        assert len(wide) == 1 and wide[0] >= 20.0 and (wide[0] <= longest if block == 10.0 else wide[0] >= longest)
