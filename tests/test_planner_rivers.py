"""Every shared river × every pattern: legal paths, coverage, return path, Z vs baseline.

The suite plans a representative crop of each river (about 2 km of it, with its
islands and side arms; tests/rivercrops.py) so that all twenty plans fit the time
budget; benchmarks/plan.py plans the full rivers and reports the same figures.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
import shapely
from rivercrops import CROPS, crop
from shapely.geometry import LineString

from missions.planner.base import PlanParams
from missions.planner.pipeline import PlannedPath, plan_path
from missions.plans import metrics
from missions.river.maps import load_map

PATTERNS = ("lcover", "tcover", "zcover", "zcover-fixed")
SPACING, MARGIN = 10.0, 3.0
DATA = Path(__file__).parent / "data" / "rivers"

_cache: dict[tuple[str, str], tuple[PlannedPath, metrics.Metrics]] = {}


def planned(river: str, pattern: str) -> tuple[PlannedPath, metrics.Metrics]:
    key = (river, pattern)
    if key not in _cache:
        m = crop(river)
        path = plan_path(m, pattern, PlanParams(spacing_m=SPACING, margin_m=MARGIN))
        met = metrics.compute(path.pts, path.roles, m.water_local, footprint_m=SPACING,
                              margin_m=MARGIN, start=m.start_local)
        _cache[key] = (path, met)
    return _cache[key]


@pytest.mark.timeout(120)
@pytest.mark.parametrize("pattern", PATTERNS)
@pytest.mark.parametrize("river", list(CROPS))
def test_path_stays_in_water_minus_margin(river: str, pattern: str) -> None:
    path, _ = planned(river, pattern)
    water = crop(river).water_local
    legal = water.buffer(-MARGIN + 1e-3)  # 1 mm of float tolerance
    line = LineString(path.pts)
    outside = line.difference(legal).length
    assert outside == 0.0, f"{outside:.3f} m of {line.length:.0f} m outside water minus margin"
    islands = [shapely.Polygon(r) for r in water.interiors]
    if islands:
        legs = shapely.linestrings(np.stack([path.pts[:-1], path.pts[1:]], axis=1))
        tree = shapely.STRtree(islands)
        hits = tree.query(legs, predicate="intersects")
        assert hits.shape[1] == 0, f"{hits.shape[1]} legs cross an island"
    assert path.roles[0] == "transit" and set(path.roles) <= {"survey", "turn", "transit"}


@pytest.mark.parametrize("pattern", ["lcover", "tcover"])
@pytest.mark.parametrize("river", list(CROPS))
def test_lcover_tcover_cover_97_percent_of_reachable_water(river: str, pattern: str) -> None:
    _, met = planned(river, pattern)
    assert met.covered_reachable_pct >= 97.0


@pytest.mark.parametrize("river", [r for r in CROPS if r != "roanoke_river_va"])
def test_lcover_return_path_at_most_8_9_percent(river: str) -> None:
    # Ending at the far end, the return is one reach length against n passes; Roanoke
    # (27 m wide, 3 passes at s = 10) cannot reach 8.9 % and is reported by the benchmark.
    path, met = planned(river, "lcover")
    assert path.roles[-1] in ("survey", "transit")
    assert met.return_path_pct <= 8.9


@pytest.mark.timeout(150)
@pytest.mark.parametrize("river", ["neckar_heidelberg_de", "rhine_ketsch_mannheim_de"])
def test_equal_triangles_beat_fixed_angle(river: str) -> None:
    """Full reaches: equal triangles give more even legs and at least the coverage."""
    m = load_map(DATA / f"{river}.geojson")
    out = {}
    for pattern in ("zcover", "zcover-fixed"):
        p = plan_path(m, pattern, PlanParams(spacing_m=SPACING, margin_m=MARGIN))
        out[pattern] = metrics.compute(p.pts, p.roles, m.water_local, footprint_m=SPACING,
                                       margin_m=MARGIN, start=m.start_local)
    assert out["zcover"].segment_length_sd_m < out["zcover-fixed"].segment_length_sd_m
    assert out["zcover"].covered_area_pct >= out["zcover-fixed"].covered_area_pct


def test_return_behaviour_ends_at_start() -> None:
    m = crop("rhine_ketsch_mannheim_de")
    p = plan_path(m, "lcover", PlanParams(spacing_m=20.0, margin_m=MARGIN, end_behaviour="return"))
    end = p.pts[-1]
    assert np.hypot(*(end - np.asarray(m.start_local))) < 0.6 * 220
    assert p.roles[-1] == "transit"


def test_narrows_are_skipped_and_reported() -> None:
    """A stretch narrower than 2 × margin is not entered; the warning says where."""
    from missions.river.geo import LocalProjection
    from missions.river.maps import MapProvenance, from_polygon

    proj = LocalProjection(10.0, 45.0)
    # 600 m long, 40 m wide, pinched to 6 m (< 2 × 5 m margin) at x = 300.
    local = shapely.Polygon([(0, -20), (290, -20), (300, -3), (310, -20), (600, -20),
                             (600, 20), (310, 20), (300, 3), (290, 20), (0, 20)])
    wgs = proj.geometry_to_wgs84(local)
    s = proj.to_wgs84(0.0, 0.0)
    e = proj.to_wgs84(600.0, 0.0)
    river = from_polygon(wgs, MapProvenance("pinch", "0" * 64, "polygon", "EPSG:4326", None),
                         start=(float(s[0]), float(s[1])), end=(float(e[0]), float(e[1])))
    p = plan_path(river, "lcover", PlanParams(spacing_m=10.0, margin_m=5.0))
    assert any("narrower than 2 × margin (10 m)" in w and "at 10.00" in w for w in p.warnings)
    assert p.pts[:, 0].max() < 300.0  # never past the pinch, in local x
    legal = river.water_local.buffer(-5.0 + 1e-3)
    assert LineString(p.pts).difference(legal).length == 0.0
