"""The strict lower bound of any L-Cover plan's time under a current (missions/planner/timebound.py):
exact where it can be worked by hand, and never above a plan's predicted time."""

from __future__ import annotations

import pytest
from shapely.geometry import Polygon
from test_planner_bounds import PROJ, PROV, strip

from missions.planner.base import PlanParams
from missions.planner.bounds import lcover_crossings
from missions.planner.current import StillWater
from missions.planner.pipeline import _plan_path, plan_path
from missions.planner.timebound import lcover_time_lower_s
from missions.river.maps import from_polygon

V = 2.5


@pytest.mark.parametrize("end", ["far_end", "return"])
def test_still_water_bound_is_the_crossings_at_boat_speed(end: str) -> None:
    """No current: every crossing at the boat's speed, as many as the length bound's parity (more
    lanes only cost more)."""
    river = strip(40.0, 500.0)  # 4 passes: 5 crossings to the far end, 4 back to v_s
    params = PlanParams(spacing_m=10.0, boat_speed_mps=V, end_behaviour=end)
    path = _plan_path(river, "lcover", params)
    assert path is not None
    c, w = lcover_crossings(path.frame, params)
    got = lcover_time_lower_s(path.frame, params, StillWater(), path.boat)
    # Within 1 %: by the reach's ends the chords tilt (the centreline bends into the corners), and
    # a lane there is shorter than the centreline's share on one side, so the bound counts it so.
    want = float((c * w).sum()) / V
    assert 0.99 * want <= got <= want + 1e-9


def test_uniform_current_bound_counts_each_way() -> None:
    """A uniform 1 m/s current: (c + 1)/2 crossings at V + 1, (c − 1)/2 at V − 1, wherever they are."""
    river = strip(30.0, 500.0)  # 3 passes
    params = PlanParams(spacing_m=10.0, current="uniform:1.0", boat_speed_mps=V)
    path = _plan_path(river, "lcover", params)
    assert path is not None
    c, w = lcover_crossings(path.frame, params)
    assert set(c.tolist()) == {3}
    want = float((w * (2 / (V + 1.0) + 1 / (V - 1.0))).sum())
    assert 0.99 * want <= lcover_time_lower_s(path.frame, params, path.current, path.boat) <= want + 1e-9


def test_profile_bound_is_below_every_plan_and_the_lanes_best() -> None:
    """In the profile current no plan the planner makes (blind or current-aware) is faster than the
    bound; the bound is below the best assignment on the blind plan's own lanes (it lets the lanes
    lie anywhere coverage allows), and it gains on still water by sending lanes up by the banks."""
    river = strip(60.0, 800.0)
    params = PlanParams(spacing_m=10.0, current="profile:1.0", boat_speed_mps=V)
    path = plan_path(river, "lcover", params)
    assert path.time is not None and path.blind_time_s
    low = lcover_time_lower_s(path.frame, params, path.current, path.boat)
    assert 0 < low <= path.time.total_s
    assert low <= path.lanes_best_s + 1e-6
    still = lcover_time_lower_s(path.frame, params, StillWater(), path.boat)
    uniform = PlanParams(spacing_m=10.0, current="uniform:1.0", boat_speed_mps=V)
    upath = _plan_path(river, "lcover", uniform)
    assert upath is not None
    against = lcover_time_lower_s(upath.frame, uniform, upath.current, upath.boat)
    # The profile's slack water by the banks is cheaper to go up in than a uniform 1 m/s.
    assert low < against
    assert 0.5 * still < low


def test_islands_each_channel_covered() -> None:
    """Beside an island each channel needs its own lanes: the bound is at least the channels'
    fewest lanes' crossings at the boat's speed, more than the chord's pooled count gives."""
    outer = [(0, -25), (600, -25), (600, 25), (0, 25)]
    island = [(200, -4), (400, -4), (400, 4), (200, 4)]  # two channels of 21 m: 3 lanes each, 5 pooled
    wgs = PROJ.geometry_to_wgs84(Polygon(outer, [island]))
    s, e = PROJ.to_wgs84(0.0, 0.0), PROJ.to_wgs84(600.0, 0.0)
    river = from_polygon(wgs, PROV, start=(float(s[0]), float(s[1])), end=(float(e[0]), float(e[1])))
    params = PlanParams(spacing_m=10.0, boat_speed_mps=V)
    path = _plan_path(river, "lcover", params)
    assert path is not None
    c, w = lcover_crossings(path.frame, params)
    pooled = float((c * w).sum()) / V
    got = lcover_time_lower_s(path.frame, params, StillWater(), path.boat)
    assert got > pooled


@pytest.mark.parametrize("pattern", ["tcover", "zcover"])
def test_return_plan_flown_the_other_way_when_faster(pattern: str) -> None:
    """A ``return`` plan under the current goes down the middle with the thalweg's current and
    surveys on the way back, when that is faster: never slower than as proposed, the same lines,
    and it still starts and ends by v_s."""
    import numpy as np

    river = strip(60.0, 800.0)
    params = PlanParams(spacing_m=10.0, current="profile:1.0", boat_speed_mps=V, end_behaviour="return")
    fwd = _plan_path(river, pattern, params)
    assert fwd is not None and fwd.time is not None
    path = plan_path(river, pattern, params)
    assert path.time is not None
    assert path.time.total_s < 0.99 * fwd.time.total_s  # the return transit was against the thalweg
    assert path.blind_time_s == pytest.approx(fwd.time.total_s)
    survey = [i for i, r in enumerate(path.roles) if r == "survey"]
    assert len(survey) == pytest.approx(len([r for r in fwd.roles if r == "survey"]), rel=0.05)
    # Down the middle first: the first survey leg starts at the far end; the plan ends by v_s.
    start = np.asarray(river.start_local, float)
    assert np.hypot(*(path.pts[survey[0] - 1] - start)) > 600.0
    assert np.hypot(*(path.pts[-1] - start)) < 60.0
    still = plan_path(river, pattern, PlanParams(spacing_m=10.0, end_behaviour="return"))
    assert np.array_equal(still.pts, _plan_path(river, pattern, PlanParams(spacing_m=10.0, end_behaviour="return")).pts)
