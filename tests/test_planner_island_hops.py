"""L-Cover beside a long island whose two channels swap widths (issue 14: path ≤ 1.15 × ideal).

A pass that moves from one channel to the other beside an island is routed round the
island's nearer tip. Where the channels' widths swap along the island, passes moved at
every few percent of shortfall hopped back and forth, each hop a detour of up to twice the
distance to the tip (the Vistula's braided reach: 28.5 km, 3.3 % of its ideal length). A
channel now takes a pass from its neighbour only when its own passes would be more than
SHARE_SLACK (8 %) wider apart than s within SHARE_AHEAD_M down the reach, and a donor keeps
what it will need there.
"""

from __future__ import annotations

import numpy as np
import pytest
import shapely
from shapely.geometry import LineString, Polygon
from test_planner_passcount import _map

from missions.planner.base import PlanParams
from missions.planner.pipeline import plan_path
from missions.plans import metrics

SPACING, MARGIN = 10.0, 3.0


def _swapping(period_m: float, amplitude_m: float) -> Polygon:
    """A 2 km straight reach 132 m wide, a 20 m wide island from 200 m to 1,800 m; the channel
    on its right is 56 ± amplitude m wide (a sine of ``period_m``), the left one the rest."""
    xs = np.linspace(200.0, 1800.0, 161)
    edge = 56.0 + amplitude_m * np.sin(2 * np.pi * (xs - 200.0) / period_m)
    island = Polygon(np.vstack([np.column_stack([xs, edge]), np.column_stack([xs[::-1], edge[::-1] + 20.0])]))
    return Polygon([(0, 0), (2000, 0), (2000, 132), (0, 132)]).difference(island)


@pytest.mark.timeout(120)
def test_passes_do_not_hop_back_and_forth_across_a_long_island() -> None:
    # 12 passes; each channel needs 6 or 7 of them by turns (reach 49–63 m): at 1.03 · s the
    # wider one took a pass from the other at every swap (1.74 × ideal, 72 % overlap; now 1.37, 36 %).
    river = _map(_swapping(600.0, 6.7), (0.0, 66.0), (2000.0, 66.0))
    path = plan_path(river, "lcover", PlanParams(spacing_m=SPACING, margin_m=MARGIN))
    met = metrics.compute(path.pts, path.roles, river.water_local, footprint_m=SPACING,
                          margin_m=MARGIN, start=river.start_local)
    assert met.path_to_ideal < 1.45, f"{met.path_to_ideal:.3f} x ideal"
    assert met.overlap_pct < 45.0
    # The reach's own ends leave ~3 % unswept (97.2 % with equal channels); the channels at their
    # widest, up to 8 % wider than their passes sweep, give up under 1 % more (98.2 → 97.7 %).
    assert met.covered_area_pct >= 97.0
    legal = river.water_local.buffer(-MARGIN + 1e-3)
    assert shapely.difference(LineString(path.pts), legal).length < 1e-6
