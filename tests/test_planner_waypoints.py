"""Few waypoints on smooth lines (issue 14): where the plan's tolerance can grow, and where not.

Real geometry throughout (shapely polygons, the real planner and metrics); no mocks.
"""

from __future__ import annotations

import math

import numpy as np
import pytest
import shapely
from shapely.geometry import Polygon

from missions.planner.base import PlanParams
from missions.planner.pipeline import plan_path
from missions.planner.routing import Router
from missions.plans import metrics
from missions.river.maps import MapProvenance, RiverMap, from_polygon


def _sector(r0: float, r1: float, deg: float, n: int = 400) -> Polygon:
    """Water between radii r0 and r1 (m) over ``deg`` degrees of arc, centred on the origin."""
    a = np.radians(np.linspace(0.0, deg, n))
    outer = np.column_stack([r1 * np.cos(a), r1 * np.sin(a)])
    inner = np.column_stack([r0 * np.cos(a), r0 * np.sin(a)])[::-1]
    return Polygon(np.vstack([outer, inner]))


@pytest.mark.timeout(60)
def test_a_pass_along_the_bank_keeps_a_few_points_not_every_station() -> None:
    free = _sector(100.0, 150.0, 90.0)
    router = Router(free, free)
    # A line 0.3 m inside the inner bank, a point every degree: Douglas-Peucker at
    # 1 m cuts across the bank, so the shortcut is illegal and was once replaced
    # by every point it skipped (all 89).
    a = np.radians(np.arange(1.0, 89.5, 1.0))
    line = np.column_stack([100.3 * np.cos(a), 100.3 * np.sin(a)])
    thin = router.simplify(line, 1.0)
    assert router.legal_legs(thin).all()
    assert len(thin) <= 30, f"{len(thin)} of {len(line)} points kept"
    assert np.allclose(thin[0], line[0]) and np.allclose(thin[-1], line[-1])


def _bend_map() -> RiverMap:
    """A wide bend (79.5 m across: 9 passes where 8.05 would do, 270 m inner radius, 150°) in WGS84 near 49° N."""
    water = _sector(270.0, 349.5, 150.0)
    lat0, lon0 = 49.4, 8.7
    m_lat, m_lon = 111_320.0, 111_320.0 * math.cos(math.radians(lat0))
    xy = shapely.get_coordinates(water.exterior)
    ll = Polygon(np.column_stack([lon0 + xy[:, 0] / m_lon, lat0 + xy[:, 1] / m_lat]))
    start = (lon0 + 310.0 / m_lon, lat0 + 0.5 / m_lat)
    end_a = math.radians(149.8)
    end = (lon0 + 310.0 * math.cos(end_a) / m_lon, lat0 + 310.0 * math.sin(end_a) / m_lat)
    return from_polygon(ll, MapProvenance("bend (synthetic)", "0" * 64, "polygon", "EPSG:4326", None),
                        start=start, end=end)


def _plan(river: RiverMap, params: PlanParams) -> tuple[metrics.Metrics, float]:
    path = plan_path(river, "lcover", params)
    m = metrics.compute(path.pts, path.roles, river.water_local, footprint_m=params.footprint,
                        margin_m=params.margin_m, start=river.start_local)
    legal = river.water_local.buffer(-params.margin_m + 1e-3)
    return m, float(shapely.LineString(path.pts).difference(legal).length)


@pytest.mark.timeout(120)
def test_inner_passes_of_a_bend_take_fewer_waypoints_and_the_bend_stays_swept() -> None:
    river = _bend_map()
    fixed, out_fixed = _plan(river, PlanParams(spacing_m=10.0, simplify_m=1.0))
    auto, out_auto = _plan(river, PlanParams(spacing_m=10.0))
    print(f"1 m everywhere: {fixed.waypoints_per_km:.1f}/km {fixed.covered_reachable_pct:.2f} %; "
          f"default: {auto.waypoints_per_km:.1f}/km {auto.covered_reachable_pct:.2f} %")
    assert out_fixed == 0.0 and out_auto == 0.0
    # Each inner pass takes the fewer waypoints of Douglas-Peucker at its larger
    # tolerance and of straddling its line at 1 m (which alone is ~0.8 x what
    # Douglas-Peucker kept at 1 m here before), so the default never keeps more.
    assert auto.waypoints_per_km <= fixed.waypoints_per_km * 1.001
    assert auto.covered_reachable_pct >= fixed.covered_reachable_pct - 0.3


@pytest.mark.timeout(60)
def test_waypoints_straddle_a_bend_so_legs_are_longer_within_the_same_tolerance() -> None:
    free = _sector(200.0, 330.0, 120.0)
    router = Router(free, free)
    # A pass along a 265 m bend, a point every 10 m (as L-Cover's stations).
    a = np.arange(0.02, np.radians(118.0), 10.0 / 265.0)
    line = np.column_stack([265.0 * np.cos(a), 265.0 * np.sin(a)])
    on_line = router.simplify_on_line(line, 1.0)  # Douglas-Peucker: every leg cuts inwards
    thin = router.simplify(line, 1.0)
    print(f"{len(line)} points: Douglas-Peucker keeps {len(on_line)}, straddling {len(thin)}")
    assert router.legal_legs(thin).all()
    assert np.allclose(thin[0], line[0]) and np.allclose(thin[-1], line[-1])
    # The tolerance still holds: every point of the planned line within 1 m of the legs.
    far = shapely.distance(shapely.LineString(thin), shapely.points(line)).max()
    assert far <= 1.0 + 1e-6
    assert len(thin) <= 0.75 * len(on_line)
