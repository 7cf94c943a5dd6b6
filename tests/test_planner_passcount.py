"""Property: a strip of constant width W gets n = ceil((W − 2·max(0, margin − s/2)) / s) passes."""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import HealthCheck, assume, given, settings
from hypothesis import strategies as st
from shapely.geometry import Polygon

from missions.planner.base import PlanParams
from missions.planner.frame import INSET_M, ReachFrame
from missions.planner.lcover import LCover
from missions.river.geo import LocalProjection
from missions.river.maps import MapProvenance, RiverMap, from_polygon

PROJ = LocalProjection(10.0, 45.0)
PROV = MapProvenance("strip", "0" * 64, "polygon", "EPSG:4326", None)


def _map(local: Polygon, start: tuple[float, float], end: tuple[float, float]) -> RiverMap:
    wgs = PROJ.geometry_to_wgs84(local)
    s = PROJ.to_wgs84(*start)
    e = PROJ.to_wgs84(*end)
    return from_polygon(wgs, PROV, start=(float(s[0]), float(s[1])), end=(float(e[0]), float(e[1])))


def straight(width: float, length: float = 400.0) -> RiverMap:
    poly = Polygon([(0, -width / 2), (length, -width / 2), (length, width / 2), (0, width / 2)])
    return _map(poly, (0.0, 0.0), (length, 0.0))


def curved(width: float) -> RiverMap:
    r = max(3.0 * width, 150.0)
    ang = np.linspace(0, math.pi / 2, 400)
    outer = np.column_stack([(r + width / 2) * np.cos(ang), (r + width / 2) * np.sin(ang)])
    inner = np.column_stack([(r - width / 2) * np.cos(ang), (r - width / 2) * np.sin(ang)])[::-1]
    return _map(Polygon(np.vstack([outer, inner])), (r, 0.0), (0.0, r))


def expected(width: float, spacing: float, margin: float) -> int:
    return math.ceil((width - 2 * max(0.0, margin - spacing / 2)) / spacing)


def survey_passes(river: RiverMap, spacing: float, margin: float) -> int:
    params = PlanParams(spacing_m=spacing, margin_m=margin)
    frame = ReachFrame.build(river.water_local, river.start_local, river.end_local,
                             margin_m=margin, step_m=params.delta_w)
    proposal = LCover().propose(frame, params)
    return sum(1 for r in proposal.runs if r.role == "survey")


cases = st.tuples(st.floats(8.0, 90.0), st.floats(2.0, 20.0), st.floats(0.0, 6.0))


def _usable(width: float, spacing: float, margin: float) -> bool:
    x = (width - 2 * max(0.0, margin - spacing / 2)) / spacing
    return width - 2 * (margin + INSET_M) > 1.0 and x <= 10 and abs(x - round(x)) > 0.05


@pytest.mark.timeout(120)
@settings(max_examples=12, deadline=None, suppress_health_check=[HealthCheck.filter_too_much])
@given(cases)
def test_straight_strip_pass_count(case: tuple[float, float, float]) -> None:
    width, spacing, margin = case
    assume(_usable(width, spacing, margin))
    assert survey_passes(straight(width), spacing, margin) == expected(width, spacing, margin)


@pytest.mark.timeout(120)
@settings(max_examples=8, deadline=None, suppress_health_check=[HealthCheck.filter_too_much])
@given(cases)
def test_curved_strip_pass_count(case: tuple[float, float, float]) -> None:
    width, spacing, margin = case
    assume(_usable(width, spacing, margin))
    assert survey_passes(curved(width), spacing, margin) == expected(width, spacing, margin)


def test_known_strip() -> None:
    # 40 m wide, s = 10, margin 3 (< s/2): the footprint reaches the banks, 4 passes.
    assert survey_passes(straight(40.0), 10.0, 3.0) == 4
    # margin 8 (> s/2): 3 m of each bank is out of reach, (40 − 6)/10 → 4 passes.
    assert survey_passes(straight(40.0), 10.0, 8.0) == 4
    assert survey_passes(straight(25.0), 10.0, 8.0) == 2
