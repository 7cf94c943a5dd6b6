"""What a boat flies well (issue 14): smooth lines, few waypoints, near-ideal length.

Measured with the plan metrics: waypoints and turning per km of path, and the
path against the ideal length (water area / footprint). The full rivers are in
benchmarks/plan.py; here a rasterised strip (a bank that is a pixel staircase)
and the crops of tests/rivercrops.py.
"""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from PIL import Image
from rivercrops import CROPS, crop

from missions.planner.base import PlanParams
from missions.planner.lanes import WidthClustering
from missions.planner.pipeline import plan_path
from missions.planner.sections import ShortestSections
from missions.plans import metrics
from missions.river.maps import RiverMap, load_map

SPACING, MARGIN = 10.0, 3.0


def _measure(river: RiverMap, pattern: str) -> metrics.Metrics:
    path = plan_path(river, pattern, PlanParams(spacing_m=SPACING, margin_m=MARGIN))
    return metrics.compute(path.pts, path.roles, river.water_local, footprint_m=SPACING,
                           margin_m=MARGIN, start=river.start_local)


def _staircase_strip(tmp: Path) -> Path:
    """A straight reach ~60 m wide and 900 m long at 30° to the pixel grid, 2 m pixels.

    The banks are ragged the way a classified image's are: a few pixels in and
    out every few pixels (a pixel either way, seeded), on top of the grid's staircase.
    """
    px, w, h = 2.0, 450, 300
    yy, xx = np.mgrid[0:h, 0:w]
    x, y = (xx + 0.5) * px, (h - yy - 0.5) * px
    ang = math.radians(30.0)
    along = (x - 60.0) * math.cos(ang) + (y - 60.0) * math.sin(ang)
    across = -(x - 60.0) * math.sin(ang) + (y - 60.0) * math.cos(ang)
    rng = np.random.default_rng(7)
    knots = np.arange(-20.0, 940.0, 6.0)
    left = 30.0 + np.interp(along, knots, rng.uniform(-px, px, len(knots)))
    right = -30.0 + np.interp(along, knots, rng.uniform(-px, px, len(knots)))
    img = np.where((across <= left) & (across >= right) & (along >= 0) & (along <= 900.0), 255, 0).astype(np.uint8)
    p = tmp / "stairs.png"
    Image.fromarray(img).save(p)
    p.with_suffix(".pgw").write_text(f"{px}\n0\n0\n{-px}\n500000\n{4100000 + h * px}\n")
    return p


@pytest.mark.timeout(120)
def test_lines_on_a_pixel_staircase_are_straight(tmp_path: Path) -> None:
    p = _staircase_strip(tmp_path)
    river = load_map(p, crs="EPSG:32617")
    assert river.provenance.resolution_m == 2.0
    met = _measure(river, "lcover")
    # Seven passes and six U-turns, the whole reach swept (the passes run on to its
    # ends). Before smoothing: 62 waypoints and 893° a km, 96.5 % swept; now 22 and
    # 364° — the outer passes still follow the dents (they must stay inside the
    # margin), which is what keeps this above issue 14's 15 a km.
    assert met.covered_reachable_pct >= 98.0
    assert met.waypoints_per_km <= 30.0, f"{met.waypoints_per_km:.1f} waypoints per km"
    assert met.turning_deg_per_km <= 450.0, f"{met.turning_deg_per_km:.0f}° per km"


#: Per crop (~2 km of each river, so its ends weigh more than on the whole river):
#: (L-Cover path/ideal, waypoints/km, °/km; T-Cover path/ideal, waypoints/km), the
#: figures measured on the final issue-14 planner plus 4-8 %: a regression in any
#: of issue 14's measures fails here; the whole rivers' table is benchmarks/plan.py's.
CROP_BOUNDS = {
    "roanoke_river_va": (1.50, 27.0, 870.0, 1.24, 72.0),  # 27-31 m wide: see below
    "neckar_heidelberg_de": (1.27, 17.5, 510.0, 1.15, 19.5),
    "rhine_ketsch_mannheim_de": (1.17, 14.2, 250.0, 1.12, 10.0),
    "thames_london_uk": (1.21, 24.5, 840.0, 1.13, 10.5),
    "vistula_warsaw_pl": (1.26, 20.0, 600.0, 1.13, 8.5),
}


@pytest.mark.timeout(150)
@pytest.mark.parametrize("river", list(CROPS))
def test_crops_near_ideal_length_and_few_waypoints(river: str) -> None:
    m = crop(river)
    lc, tc = _measure(m, "lcover"), _measure(m, "tcover")
    l_path, l_wp, l_turn, t_path, t_wp = CROP_BOUNDS[river]
    # The Roanoke is 3-5 passes wide: every cross-section is crossed an odd number of
    # times, so its bound is ~1.3 × ideal before any turn; its bends alone need ~25
    # points a km at 1 m, and a transverse line every 10 m of a 30 m river has two.
    assert lc.path_to_ideal <= l_path, f"L-Cover {lc.path_to_ideal:.3f} × ideal"
    assert lc.waypoints_per_km <= l_wp, f"L-Cover {lc.waypoints_per_km:.1f} waypoints/km"
    assert lc.turning_deg_per_km <= l_turn, f"L-Cover {lc.turning_deg_per_km:.0f}°/km"
    assert tc.path_to_ideal <= t_path, f"T-Cover {tc.path_to_ideal:.3f} × ideal"
    assert tc.waypoints_per_km <= t_wp, f"T-Cover {tc.waypoints_per_km:.1f} waypoints/km"
    assert lc.covered_reachable_pct >= 97.5 and tc.covered_reachable_pct >= 98.0


@settings(max_examples=30, deadline=None)
@given(st.lists(st.integers(1, 9), min_size=5, max_size=400))
def test_sections_cover_every_cross_section_and_beat_whole_cluster_rounding(counts: list[int]) -> None:
    u = np.arange(len(counts)) * 10.0
    dp = ShortestSections(10.0, 0.0).clusters(u, counts)
    # Sections tile the stations in order and give each at least the passes it needs.
    assert dp[0][0] == 0 and dp[-1][1] == len(counts) - 1
    assert all(a[1] + 1 == b[0] for a, b in zip(dp, dp[1:], strict=False))
    for i0, i1, n in dp:
        assert n >= max(counts[i0 : i1 + 1])

    def traversals(groups: list[tuple[int, int, int]]) -> float:
        return sum((n + (n % 2 == 0)) * (i1 - i0 + 1) for i0, i1, n in groups)

    assert traversals(dp) <= traversals(WidthClustering(200.0).clusters(u, counts))


def _corner_map(width_m: float) -> RiverMap:
    """A river turning a right-angled corner, ``width_m`` wide, two 600 m arms, near 49° N."""
    import shapely
    from shapely.geometry import Polygon, box

    from missions.river.maps import MapProvenance, from_polygon

    water = shapely.union(box(0, 0, 600, width_m), box(600 - width_m, 0, 600, 600))
    lat0, lon0 = 49.4, 8.7
    m_lat, m_lon = 111_320.0, 111_320.0 * math.cos(math.radians(lat0))
    xy = shapely.get_coordinates(water.exterior)
    ll = Polygon(np.column_stack([lon0 + xy[:, 0] / m_lon, lat0 + xy[:, 1] / m_lat]))
    return from_polygon(ll, MapProvenance("corner (synthetic)", "0" * 64, "polygon", "EPSG:4326", None),
                        start=(lon0 + 5.0 / m_lon, lat0 + width_m / 2 / m_lat),
                        end=(lon0 + (600 - width_m / 2) / m_lon, lat0 + 595.0 / m_lat))


@pytest.mark.timeout(120)
def test_tcover_lines_round_a_sharp_corner_do_not_fan() -> None:
    # The centreline turns tighter than the river is wide: lines normal to it fanned
    # into the inner corner (1.27 x ideal); normal to its direction over two widths
    # they run parallel through the corner (1.22).
    river = _corner_map(160.0)
    met = _measure(river, "tcover")
    assert met.covered_area_pct >= 99.0
    assert met.path_to_ideal <= 1.24, f"{met.path_to_ideal:.3f} x ideal"
