"""T-Cover beside an island: each channel's lines start at the bank the boat is on (issue 14)."""

from __future__ import annotations

import numpy as np
import pytest
from shapely.geometry import Polygon
from test_planner_passcount import _map

from missions.planner.base import PlanParams
from missions.planner.pipeline import plan_path
from missions.plans import metrics


@pytest.mark.timeout(120)
def test_tcover_lines_beside_an_island_start_at_the_near_bank() -> None:
    # 80 m wide, an island 200 m long in mid-river: down one channel, back up the other.
    # The line parity ran on across channels, so a channel's first line started on the
    # far bank and the boat crossed the channel to fly it back (1.145 x ideal, 54 m of
    # transit; now 1.134, 31 m).
    w = 80.0
    poly = Polygon([(0, -w / 2), (800, -w / 2), (800, w / 2), (0, w / 2)],
                   [[(300, -10), (500, -10), (500, 10), (300, 10)]])
    river = _map(poly, (0.0, 0.0), (800.0, 0.0))
    path = plan_path(river, "tcover", PlanParams(spacing_m=10.0, margin_m=3.0))
    met = metrics.compute(path.pts, path.roles, river.water_local, footprint_m=10.0, margin_m=3.0,
                          start=river.start_local)
    assert met.covered_area_pct >= 99.0
    assert met.path_to_ideal <= 1.14, f"{met.path_to_ideal:.3f} x ideal"
    # Every line starts at its end nearer to where the boat was (the previous line's end).
    lines: dict[int, list[int]] = {}
    for k, (role, line) in enumerate(zip(path.roles, path.lines, strict=True)):
        if role == "survey" and line is not None:
            lines.setdefault(line, []).append(k)
    order = sorted(lines.values(), key=lambda ks: ks[0])
    far = []
    for prev, cur in zip(order, order[1:], strict=False):
        here = path.pts[prev[-1]]
        start, end = path.pts[cur[0] - 1], path.pts[cur[-1]]
        if np.hypot(*(start - here)) > np.hypot(*(end - here)) + 1.0:
            far.append(cur[0])
    assert not far, f"{len(far)} lines start at the far end from the boat"
