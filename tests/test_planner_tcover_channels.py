"""T-Cover beside a long island whose channel has bars along its bank (issue 14).

Between each bar and the bank a sliver of free water opens, so the cross-sections
beside the island flicker between two and three channels. Cut into sections by their
number of channels, every sliver made a section of its own: down one channel and back
up the other, the boat sent round the island's head at each (2.02 x ideal, 14 km of
transit on this 1.4 km reach). Followed channel by channel, the island is flown down
one side and up the other.
"""

from __future__ import annotations

import numpy as np
import pytest
from shapely.geometry import Polygon
from test_planner_passcount import _map

from missions.planner.base import PlanParams
from missions.planner.frame import ReachFrame, Station
from missions.planner.pipeline import plan_path
from missions.planner.tcover import TANGENT_WIDTHS
from missions.plans import metrics
from missions.river.maps import RiverMap

ISLAND_HALF_M = 500.0  # the island spans x in ±500 m (local metres, centred)


@pytest.mark.timeout(120)
def test_tcover_flies_a_long_island_down_one_side_and_up_the_other_despite_slivers() -> None:
    w, length = 120.0, 1400.0
    island = [(200, -8), (1200, -8), (1200, 8), (200, 8)]
    # Bars 40 m x 4 m, 9 m off the right bank: a 2 m sliver of free water behind each.
    bars = [[(x, -51), (x + 40, -51), (x + 40, -47), (x, -47)] for x in range(240, 1200, 80)]
    poly = Polygon([(0, -w / 2), (length, -w / 2), (length, w / 2), (0, w / 2)], [island, *bars])
    river = _map(poly, (0.0, 0.0), (length, 0.0))
    assert {len(st.intervals) for st in _frame_stations(river)} >= {2, 3}  # the chords do flicker
    params = PlanParams(spacing_m=10.0, margin_m=3.0)
    path = plan_path(river, "tcover", params)
    met = metrics.compute(path.pts, path.roles, river.water_local, footprint_m=10.0, margin_m=3.0,
                          start=river.start_local)
    assert met.covered_area_pct >= 99.0
    assert met.path_to_ideal <= 1.25, f"{met.path_to_ideal:.3f} x ideal"  # old code: 2.02
    legs = np.hypot(*np.diff(path.pts, axis=0).T)
    transit = float(legs[np.asarray(path.roles[1:]) == "transit"].sum())
    assert transit <= 1.5 * 2 * ISLAND_HALF_M, f"{transit:.0f} m of transit"  # old code: 14 km
    # Switches between the two sides of the island: once round its tail, once back round
    # its head (old code: at every sliver).
    beside = path.pts[np.abs(path.pts[:, 0]) < ISLAND_HALF_M]
    side = np.sign(beside[:, 1])
    switches = int(np.count_nonzero(side[1:] != side[:-1]))
    assert switches <= 3, f"{switches} channel switches"


def _frame_stations(river: RiverMap) -> list[Station]:
    return ReachFrame.build(river.water_local, river.start_local, river.end_local, margin_m=3.0, step_m=2.5,
                            extend_ends=True, tangent_widths=TANGENT_WIDTHS).stations
