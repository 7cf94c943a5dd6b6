"""T-Cover on a wide river: lines as far apart as coverage allows (issue 14: path ≤ 1.15 × ideal)."""

from __future__ import annotations

import pytest
from test_planner_passcount import curved, straight

from missions.planner.base import PlanParams
from missions.planner.pipeline import plan_path
from missions.plans import metrics
from missions.river.maps import RiverMap


def _measure(river: RiverMap) -> metrics.Metrics:
    path = plan_path(river, "tcover", PlanParams(spacing_m=10.0, margin_m=3.0))
    return metrics.compute(path.pts, path.roles, river.water_local, footprint_m=10.0, margin_m=3.0,
                           start=river.start_local)


@pytest.mark.timeout(120)
def test_tcover_lines_on_a_wide_reach_leave_little_overlap() -> None:
    # 150 m wide: a line's unswept corners are a small part of its strip, so the lines
    # go at 0.98 s (at 0.95 s everywhere: 1.088 × ideal).
    met = _measure(straight(150.0, 800.0))
    assert met.path_to_ideal <= 1.06
    assert met.covered_area_pct >= 99.0


@pytest.mark.timeout(120)
def test_tcover_lines_on_a_narrow_bend_keep_their_spacing() -> None:
    # 30 m wide: the corners are a large part of each strip; the lines stay at 0.95 s.
    met = _measure(curved(30.0))
    assert met.covered_area_pct >= 98.8
