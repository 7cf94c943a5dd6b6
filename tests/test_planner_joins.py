"""L-Cover sections joined into one snake (issue 14: ≤ 300°/km of turning).

Where the river widens or narrows, the sections' pass counts differ. Turning every
pass at each section's ends costs (n − 1) U-turns per section; joined, only the
pairs of lanes that end or start where the width changes turn, the others go on.
"""

from __future__ import annotations

import numpy as np
import pytest
import shapely
from shapely.geometry import LineString, Polygon
from test_planner_passcount import _map

from missions.planner.base import PlanParams
from missions.planner.pipeline import PlannedPath, plan_path
from missions.plans import metrics
from missions.river.maps import RiverMap

SPACING, MARGIN = 10.0, 3.0


def _stepped(widths: list[float], length: float) -> Polygon:
    """A straight reach of pieces ``length`` long, each of its own width, centred on y = 0."""
    top = [(i * length + dx, w / 2) for i, w in enumerate(widths) for dx in (0.0, length)]
    bottom = [(x, -y) for x, y in top[::-1]]
    return Polygon(top + bottom)


@pytest.mark.timeout(120)
def test_passes_go_on_where_the_river_widens_instead_of_turning() -> None:
    widths, length = [44.0, 66.0, 44.0], 600.0
    river = _map(_stepped(widths, length), (0.0, 0.0), (len(widths) * length, 0.0))
    params = PlanParams(spacing_m=SPACING, margin_m=MARGIN)
    path = plan_path(river, "lcover", params)
    met = metrics.compute(path.pts, path.roles, river.water_local, footprint_m=SPACING,
                          margin_m=MARGIN, start=river.start_local)
    # 5, 7 and 5 passes: turned at every section's ends that is 4 + 6 + 4 U-turns;
    # joined, 2 at the start, 1 where a pair starts, 1 where it ends, 2 at the far end.
    uturns = sum(1 for r in path.roles if r == "turn")
    assert uturns <= 7
    assert met.turning_deg_per_km < 250.0
    assert met.covered_area_pct >= 99.0
    legal = river.water_local.buffer(-MARGIN + 1e-3)
    assert shapely.difference(LineString(path.pts), legal).length < 1e-6
    # No two survey lines cross: the lanes close in between their neighbours, not over them.
    assert _crossings(path) == 0, "survey lines cross"


def _crossings(path: PlannedPath) -> int:
    """Pairs of survey lines that cross (not merely touch end to end)."""
    roles = np.asarray(path.roles)
    lines = np.asarray([-1 if ln is None else ln for ln in path.lines])
    pts = path.pts
    runs = [LineString(pts[np.r_[idx[0] - 1, idx]]) for ln in np.unique(lines[lines >= 0])
            if len(idx := np.nonzero((lines == ln) & (roles == "survey"))[0])]
    bad = 0
    for i, a in enumerate(runs):
        for b in runs[i + 1 :]:
            x = a.intersection(b)
            bad += not (x.is_empty or x.geom_type == "Point" and x.touches(a))
    return bad


@pytest.mark.timeout(120)
@pytest.mark.parametrize("radius", [5.0, 6.0])
def test_pairs_that_end_or_start_turn_as_wide_as_the_boat_needs(radius: float) -> None:
    # 5, 7 and 5 passes: one pair starts where the reach widens, one ends where it narrows.
    widths, length = [44.0, 66.0, 44.0], 600.0
    river = _map(_stepped(widths, length), (0.0, 0.0), (len(widths) * length, 0.0))
    params = PlanParams(spacing_m=SPACING, margin_m=MARGIN, turn_radius_m=radius)
    path = plan_path(river, "lcover", params)
    met = metrics.compute(path.pts, path.roles, river.water_local, footprint_m=SPACING,
                          margin_m=MARGIN, start=river.start_local)
    uturns = metrics.uturn_widths(path.pts, path.roles)
    assert len(uturns) == 6
    # The pairs' U-turns (squeezed to a third of a gap, ~3 m, before) have the boat's 2·R across;
    # the ones at the reach's ends are between neighbouring passes (9 m: as the water allows).
    assert np.sort(uturns)[-2:].min() >= 2.0 * radius - 0.05
    assert uturns.min() >= 0.85 * SPACING
    assert met.covered_area_pct >= 99.0
    legal = river.water_local.buffer(-MARGIN + 1e-3)
    assert shapely.difference(LineString(path.pts), legal).length < 1e-6
    assert _crossings(path) == 0


def test_sections_lengthen_for_waypoints_only_when_the_budget_is_within_reach() -> None:
    from missions.planner.sections import choose_sections

    u = np.arange(0.0, 6000.0, 10.0)
    counts = [7 if k % 120 >= 100 else 9 for k in range(len(u))]  # 9 passes, narrowing to 7 for 200 m
    single = np.ones(len(u), bool)
    params = PlanParams(spacing_m=SPACING, margin_m=MARGIN)
    plain = choose_sections(u, counts, params, 0.0, single)
    few = len(plain) - 1

    def near(sections: list[tuple[int, int, int]]) -> float:  # over budget until there are `few`
        return 15.5 if len(sections) > few else 14.0

    assert len(choose_sections(u, counts, params, 0.0, single, near)) <= few
    assert choose_sections(u, counts, params, 0.0, single, lambda _: 17.0) == plain


def _planned(local: Polygon, end_x: float) -> tuple[RiverMap, PlannedPath, metrics.Metrics]:
    """The L-Cover plan of a reach from (0, 0) to (end_x, 0) at SPACING and MARGIN, and its metrics."""
    river = _map(local, (0.0, 0.0), (end_x, 0.0))
    path = plan_path(river, "lcover", PlanParams(spacing_m=SPACING, margin_m=MARGIN))
    met = metrics.compute(path.pts, path.roles, river.water_local, footprint_m=SPACING,
                          margin_m=MARGIN, start=river.start_local)
    return river, path, met


def _island_reach() -> Polygon:
    """A 3 km reach with a 1.7 km island: the channel right of it widens from 58 to 88 m half-way
    along (the other stays 48 m), so the pass count changes beside the island."""
    outer = Polygon([(0, -56), (1500, -56), (1500, -86), (3000, -86), (3000, 60), (0, 60)])
    island = Polygon([(700, 7), (800, 2), (2300, 2), (2400, 7), (2300, 12), (800, 12)])
    return outer.difference(island)


@pytest.mark.timeout(120)
def test_passes_go_on_where_the_river_widens_beside_an_island() -> None:
    river, path, met = _planned(_island_reach(), 3000.0)
    # Before, sections could not be joined beside an island: every pass turned there, so the
    # sections took the widest count all along (17 lanes, 1.28 × ideal, 38 U-turns). Joined,
    # a pair of lanes starts in the channel that widens and the others keep to their channels.
    assert met.path_to_ideal <= 1.2
    assert len(metrics.uturn_widths(path.pts, path.roles)) <= 32
    assert met.covered_area_pct >= 98.5
    legal = river.water_local.buffer(-MARGIN + 1e-3)
    assert shapely.difference(LineString(path.pts), legal).length < 1e-6
    island = Polygon(river.water_local.interiors[0])
    legs = shapely.linestrings(np.stack([path.pts[:-1], path.pts[1:]], axis=1))
    assert not shapely.intersects(legs, island).any()
    assert _crossings(path) == 0, "survey lines cross"


def _groyne_reach() -> Polygon:
    """A 2 km reach 150 m wide with three groynes off its left bank, each slanted so that the
    chords cut a narrow pocket off between it and the bank for a station or two."""
    river = Polygon([(0, -75), (2000, -75), (2000, 75), (0, 75)])
    groynes = [Polygon([(x, 30), (x + 4, 28), (x + 64, 76), (x + 58, 76)]) for x in (600, 1000, 1400)]
    return river.difference(shapely.union_all(groynes))


@pytest.mark.timeout(120)
def test_passes_go_past_a_groyne_pocket_instead_of_into_it() -> None:
    river, path, met = _planned(_groyne_reach(), 2000.0)
    # Before, the lanes by the left bank went into each pocket where the chord split and back out
    # round the groyne's tip: 152°/km of line turning; past the pockets, 131.
    assert met.line_turning_deg_per_km <= 140.0
    assert met.covered_area_pct >= 97.0  # the pockets' corners behind the slanted groynes
    assert met.path_to_ideal <= 1.16
    legal = river.water_local.buffer(-MARGIN + 1e-3)
    assert shapely.difference(LineString(path.pts), legal).length < 1e-6
    # Where the lanes squeeze past the groynes' tips some still cross (10 pairs before, 6 now).
    assert _crossings(path) <= 6, "more survey lines cross"


@pytest.mark.timeout(120)
def test_lanes_end_before_a_wedge_at_the_far_end_instead_of_fanning_into_its_point() -> None:
    # A 1.4 km reach 300 m wide whose far end closes as a wedge 120 m long (both banks at ~51°).
    # Before, all ~30 lanes fanned into the wedge's point and U-turned there about 2 m apart
    # (267°/km, 1.087 × ideal); now they U-turn where the wedge starts and gap fill sweeps it.
    reach = Polygon([(0, -150), (1400, -150), (1520, 0), (1400, 150), (0, 150)])
    river, path, met = _planned(reach, 1520.0)
    widths = metrics.uturn_widths(path.pts, path.roles)
    assert min(widths) >= 0.5 * SPACING, "U-turns squeezed into the wedge's point"
    assert met.turning_deg_per_km <= 240.0
    assert met.path_to_ideal <= 1.08
    assert met.covered_area_pct >= 99.0
    legal = river.water_local.buffer(-MARGIN + 1e-3)
    assert shapely.difference(LineString(path.pts), legal).length < 1e-6


def _bend_near_the_end() -> tuple[Polygon, tuple[float, float]]:
    """A reach 400 m wide, straight for 1.5 km, that turns 20° for its last 300 m: the centreline's
    straight run on to the far end (frame._extend_ends) meets it at a corner."""
    a = np.radians(20.0)
    end = (1500.0 + 300.0 * float(np.cos(a)), 300.0 * float(np.sin(a)))
    return LineString([(0.0, 0.0), (1500.0, 0.0), end]).buffer(200.0, cap_style="flat", join_style="mitre"), end


@pytest.mark.timeout(120)
def test_lanes_do_not_zigzag_where_the_chords_turn_fast() -> None:
    local, end = _bend_near_the_end()
    river = _map(local, (0.0, 0.0), end)
    path = plan_path(river, "lcover", PlanParams(spacing_m=SPACING, margin_m=MARGIN))
    met = metrics.compute(path.pts, path.roles, river.water_local, footprint_m=SPACING,
                          margin_m=MARGIN, start=river.start_local)
    # Before, the chords 10 m apart turned by up to 3.5° at the corner, so they crossed ~160 m out
    # from the centreline, inside the water: every lane out there went forwards, back and forwards
    # again (132°/km of line turning, 235°/km in all). Now no two neighbouring chords cross in the
    # water, and the lanes turn 93°/km (196 in all).
    sts = path.frame.stations
    th = np.unwrap([np.arctan2(st.normal[1], st.normal[0]) for st in sts])
    half = np.asarray([max(-st.intervals[0][0], st.intervals[-1][1]) for st in sts])
    du = np.diff([st.u_m for st in sts])
    assert (np.maximum(half[:-1], half[1:]) * np.abs(np.diff(th)) < du).all(), "neighbouring chords cross"
    assert met.line_turning_deg_per_km <= 110.0
    assert met.turning_deg_per_km <= 215.0
    assert met.covered_area_pct >= 99.0
    assert met.path_to_ideal <= 1.11
    legal = river.water_local.buffer(-MARGIN + 1e-3)
    assert shapely.difference(LineString(path.pts), legal).length < 1e-6
