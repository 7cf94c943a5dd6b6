"""Turn a planned path into the plan file's :class:`~missions.plans.planfile.Plan` (all WGS84)."""

from __future__ import annotations

from dataclasses import asdict
from typing import Any

import numpy as np
import shapely
from shapely.geometry import Polygon

from missions.planner.base import PlanParams
from missions.planner.pipeline import PlannedPath
from missions.plans.metrics import Metrics
from missions.plans.planfile import Plan, PlanItem, split_legs, survey_lines
from missions.river.maps import RiverMap

SOFTWARE = "riverine 0.1.0"


def _ring_latlon(ring: Any) -> tuple[tuple[float, float], ...]:
    xy = shapely.get_coordinates(ring)[:-1]  # QGC rings are not closed
    return tuple((float(lat), float(lon)) for lon, lat in xy)


def fence(water_wgs84: Polygon) -> tuple[tuple[tuple[tuple[float, float], ...], ...],
                                           tuple[tuple[tuple[float, float], ...], ...]]:
    return (_ring_latlon(water_wgs84.exterior),), tuple(_ring_latlon(r) for r in water_wgs84.interiors)


def to_plan(river: RiverMap, pattern: str, params: PlanParams, path: PlannedPath, metrics: Metrics,
            end_lonlat: tuple[float, float] | None) -> Plan:
    lon, lat = river.projection.to_wgs84(path.pts[:, 0], path.pts[:, 1])
    items = tuple(PlanItem(float(la), float(lo), r, ln)
                  for la, lo, r, ln in zip(lat, lon, path.roles, path.lines, strict=True))
    legs = [0.0, *np.hypot(*np.diff(path.pts, axis=0).T).tolist()]
    inc, exc = fence(river.water_wgs84)
    p = asdict(params)
    p.pop("footprint_m")
    p.pop("delta_w_m")
    p["simplify_m"] = params.tolerance_m
    capacity = p.pop("capacity")
    parameters: dict[str, Any] = {
        "spacing_m": params.spacing_m, "footprint_m": params.footprint, "margin_m": params.margin_m,
        "start_lonlat": [round(river.start_lonlat[0], 8), round(river.start_lonlat[1], 8)],
        "end_lonlat": [round(end_lonlat[0], 8), round(end_lonlat[1], 8)] if end_lonlat else None,
        "end_behaviour": params.end_behaviour,
        "delta_w_m": params.delta_w,
        **{k: v for k, v in p.items() if k not in ("spacing_m", "margin_m", "end_behaviour")},
    }
    if path.clusters:
        parameters["clusters"] = [{"u0_m": round(c.u0_m, 1), "u1_m": round(c.u1_m, 1), "passes": c.passes}
                                  for c in path.clusters]
    mj: dict[str, Any] = metrics.to_json()
    mj["warnings"] = list(path.warnings)
    lines = survey_lines(items, legs)
    return Plan(
        items=items, pattern=pattern, parameters=parameters, map=river.provenance.to_json(),
        metrics=mj, fence_inclusion=inc, fence_exclusion=exc,
        home=(items[0].lat, items[0].lon), software=SOFTWARE, lines=lines,
        legs=split_legs(items, lines, capacity), capacity=capacity,
    )
